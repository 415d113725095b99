"""Geometry-guided second pass of landmark decoding.

The first pass (:func:`tasks.detection.rinknet.decode_landmarks`) keeps only 3×3 local maxima
of the landmark heatmap. On the stride-4 grid that merges landmarks of one group that lie
within about two cells (8 px at 1280 px wide): the hash-mark feet and circle extremes of a
faceoff circle in a wide view, spots and circle points at the frame edge, a point beside a
stronger neighbour. The heatmap still holds them (measured: docs/benchmarks/detection.md,
"Landmark misses"), only the peak mask hides them.

This pass fits the frame's camera from the first-pass points (identity resolution, RANSAC and
pinhole refit of :func:`tasks.homography.measure_frame`), projects every template landmark into
the image, and looks for *image evidence* near each projection: a heatmap cell of the
landmark's group, before peak masking, above a lower threshold, whose own regressed sub-cell
position lies within ``search_px`` of the projection. The reported position is that decoded
network position (not the projection), so a recovered point carries the network's own
measurement. Projections without such evidence are returned separately as *located by the
model fit* and are never counted as detections.

All pixel values of :class:`LandmarkRefineConfig` are for a 1280-px-wide frame and scale with width.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from tasks.detection.types import DetectionError, LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.homography.camera_fit import project
from tasks.homography.identity import IdentityConfig, catalogue
from tasks.homography.measure import MeasureConfig, measure_frame
from tasks.homography.types import FrameHomography
from tasks.rink import LANDMARK_GROUPS, NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


#: identity search budget of the second pass's cold starts (see LandmarkRefineConfig.measure)
_REFINE_IDENTITY = IdentityConfig(max_quads=10, max_total_hypotheses=100_000)


class LandmarkRefineError(DetectionError):
    """Input of the landmark second pass is malformed (shapes, dtypes, sizes)."""


@dataclass(frozen=True)
class LandmarkRefineConfig:
    """Tuning of the geometry-guided pass (pixel values for a 1280-px-wide frame, scaled).

    Attributes:
        evidence_threshold: lowest pre-peak-mask heat of a cell accepted as evidence.
        search_px: largest distance between a template landmark's projection and the decoded
            position of a cell that supports it.
        window_cells: half-size of the cell window searched around each projection (stride
            cells of the network output).
        min_inliers: fewest first-pass inliers of the camera fit before the pass runs (3 only
            works with a prior camera, which fixes the camera position).
        max_rmse_m: largest inlier reprojection RMS (m on the ice) of that fit.
        dedup_px: a first-pass point within this distance of a recovered point of its group is
            the same point.
        prefer_first: ... and keeps its first-pass position (True; measured better: the first
            pass refines peaks over 3×3 cells) rather than the recovered cell's, except where
            another landmark of the group projects within two cells (the 3×3 mean then mixes
            the two).
        rounds: fit → search rounds (a second round refits on the recovered points).
        drop_unexplained_px: when set, a first-pass point farther than this from every
            in-image projection of its group is dropped (the fit calls it a false positive);
            None keeps every first-pass point.
        crowded_peak_position: first-pass points whose nearest projection has another
            landmark of its group within two cells take their peak cell's own position instead
            of the 3×3 mean (needs ``first_peak_uv``). Off: measured no gain (tuning frames
            fixed 0.776 → 0.779 within 3 px, localisation unchanged; docs/benchmarks/detection.md).
        cold_start_every: in a sequence (:class:`~tasks.detection.rinknet.RinkNetDetector`),
            after a frame without a fit the next fits without a prior camera (cold starts, the
            costly part) run only every this many frames.
        measure: settings of the camera fit (:class:`tasks.homography.MeasureConfig`); the
            default bounds the cold-start search tighter than the localisation stage does
            (10 quadruples, 10⁵ hypotheses: measured as accurate on the tuning frames, faster).
    """

    evidence_threshold: float = 0.1
    search_px: float = 4.0
    window_cells: int = 2
    min_inliers: int = 5
    max_rmse_m: float = 0.5
    dedup_px: float = 3.0
    rounds: int = 1
    drop_unexplained_px: float | None = None
    prefer_first: bool = True
    crowded_peak_position: bool = False
    cold_start_every: int = 4
    measure: MeasureConfig = field(default_factory=lambda: MeasureConfig(identity=_REFINE_IDENTITY))

    def __post_init__(self) -> None:
        if not 0.0 < self.evidence_threshold < 1.0:
            raise InvalidArgumentError("evidence_threshold", self.evidence_threshold, "a number in (0, 1)")
        if self.drop_unexplained_px is not None and not self.drop_unexplained_px > 0:
            raise InvalidArgumentError("drop_unexplained_px", self.drop_unexplained_px, "None or a number > 0")
        for name in ("search_px", "dedup_px", "max_rmse_m"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        if self.window_cells < 0:
            raise InvalidArgumentError("window_cells", self.window_cells, "an integer >= 0")
        if self.min_inliers < 3:
            raise InvalidArgumentError("min_inliers", self.min_inliers, "an integer >= 3")
        if self.rounds < 1:
            raise InvalidArgumentError("rounds", self.rounds, "an integer >= 1")
        if self.cold_start_every < 1:
            raise InvalidArgumentError("cold_start_every", self.cold_start_every, "an integer >= 1")


@dataclass(frozen=True)
class LandmarkRefineResult:
    """Outcome of :func:`refine_landmarks` for one frame.

    Attributes:
        detections: evidence-backed points: first-pass points plus recovered ones (group
            labels, names empty, like the first pass).
        located: template landmarks projected inside the image by the fit but without heatmap
            evidence (uv, score 0, group, instance name). Not detections.
        fit: the camera fit used for the last round (``H`` None when the pass did not run).
        n_recovered: points in ``detections`` that the first pass did not have.
    """

    detections: LandmarkDetections
    located: LandmarkDetections
    fit: FrameHomography
    n_recovered: int


def _check_maps(heat: npt.ArrayLike, reg: npt.ArrayLike) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    h = np.asarray(heat)
    r = np.asarray(reg)
    if h.ndim != 3 or h.shape[0] != len(LANDMARK_GROUPS):
        raise LandmarkRefineError(
            f"refine_landmarks: heat must be (G={len(LANDMARK_GROUPS)}, h, w), got shape {h.shape}"
        )
    if r.shape != (2, *h.shape[1:]):
        raise LandmarkRefineError(f"refine_landmarks: reg must be (2, {h.shape[1]}, {h.shape[2]}), got shape {r.shape}")
    for name, a in (("heat", h), ("reg", r)):
        if not np.issubdtype(a.dtype, np.floating):
            raise LandmarkRefineError(f"refine_landmarks: {name} must be a float array, got dtype {a.dtype}")
    return h.astype(np.float32, copy=False), r.astype(np.float32, copy=False)


def search_evidence(
    proj_uv: npt.ArrayLike,
    group_idx: npt.ArrayLike,
    heat: npt.NDArray[np.float32],
    reg: npt.NDArray[np.float32],
    scale_xy: tuple[float, float],
    stride: int,
    threshold: float,
    search_px: float,
    window_cells: int,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float32]]:
    """Heatmap evidence near projected landmarks.

    Args:
        proj_uv: (K, 2) projections in original-frame pixels; group_idx: (K,) their group ids.
        heat: (G, h, w) landmark heat before peak masking; reg: (2, h, w) sub-cell offsets.
        scale_xy: (sx, sy) network-input size / original size per axis.
    Returns:
        (K, 2) decoded positions (NaN where no evidence) and (K,) their heat (0 where none).
        Each heat cell supports at most one landmark (the one whose projection is nearest to
        the cell's decoded position).
    """
    uv = np.asarray(proj_uv, dtype=np.float64).reshape(-1, 2)
    gi = np.asarray(group_idx, dtype=np.intp).reshape(-1)
    sx, sy = scale_xy
    _, h, w = heat.shape
    k = len(uv)
    out_uv = np.full((k, 2), np.nan)
    out_s = np.zeros(k, np.float32)
    if k == 0:
        return out_uv, out_s
    d = np.arange(-window_cells, window_cells + 1)
    dy, dx = (a.reshape(-1) for a in np.meshgrid(d, d, indexing="ij"))
    cx = np.floor(uv[:, 0] * sx / stride).astype(np.int64)
    cy = np.floor(uv[:, 1] * sy / stride).astype(np.int64)
    ix = cx[:, None] + dx[None, :]  # (K, C)
    iy = cy[:, None] + dy[None, :]
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    ixc, iyc = np.clip(ix, 0, w - 1), np.clip(iy, 0, h - 1)
    score = heat[gi[:, None], iyc, ixc]
    du = (ixc + reg[0, iyc, ixc]) * stride / sx
    dv = (iyc + reg[1, iyc, ixc]) * stride / sy
    dist = np.hypot(du - uv[:, 0:1], dv - uv[:, 1:2])
    ok = inside & (score >= threshold) & (dist <= search_px)
    # greedy one-to-one: nearest (landmark, cell) pairs first; a cell serves one landmark of its group
    cand_k, cand_c = np.nonzero(ok)
    order = np.argsort(dist[cand_k, cand_c], kind="stable")
    used_cells: set[tuple[int, int, int]] = set()
    done = np.zeros(k, dtype=bool)
    for j in order:
        a, c = int(cand_k[j]), int(cand_c[j])
        cell = (int(gi[a]), int(iyc[a, c]), int(ixc[a, c]))
        if done[a] or cell in used_cells:
            continue
        used_cells.add(cell)
        done[a] = True
        out_uv[a] = (du[a, c], dv[a, c])
        out_s[a] = score[a, c]
    return out_uv, out_s


def refine_landmarks(
    first: LandmarkDetections,
    heat: npt.ArrayLike,
    reg: npt.ArrayLike,
    scale_xy: tuple[float, float],
    image_wh: tuple[int, int],
    rink: RinkTemplate = NHL,
    *,
    prev_H: npt.ArrayLike | None = None,
    fit_candidates: LandmarkDetections | None = None,
    first_peak_uv: npt.ArrayLike | None = None,
    stride: int = 4,
    config: LandmarkRefineConfig = LandmarkRefineConfig(),
) -> LandmarkRefineResult:
    """Recover landmarks hidden by the first pass's peak mask, guided by the fitted camera.

    Args:
        first: the first-pass detections of the frame (original-frame pixels).
        heat: (G, h, w) float landmark heat *before* peak masking (a peak-masked map also
            works, with less to recover); reg: (2, h, w) float sub-cell offsets.
        scale_xy: (sx, sy) network-input size / original size per axis.
        image_wh: original (width, height).
        prev_H: (3, 3) image→rink homography of a nearby frame, used as identity prior (a cold
            start runs when it does not fit).
        fit_candidates: points the camera fit starts from, when they should differ from
            ``first`` (e.g. a lower-threshold decode, so that zoomed views with few confident
            points still get a fit); they never become detections by themselves.
        first_peak_uv: (N, 2) the peak cells' own decoded positions of ``first`` when its
            positions are 3×3 means: with ``config.crowded_peak_position`` a first-pass point
            whose nearest projection has another landmark of the group within two cells takes
            its peak position (the mean mixes the two there).
        stride: network output stride (input px per cell).
    Returns:
        A :class:`LandmarkRefineResult`; with too few first-pass points or no trustworthy fit, its
        detections are ``first`` unchanged.
    """
    hm, rg = _check_maps(heat, reg)
    if len(image_wh) != 2 or min(image_wh) <= 0:
        raise LandmarkRefineError(f"refine_landmarks: image_wh must be (width, height) > 0, got {image_wh}")
    if len(scale_xy) != 2 or min(scale_xy) <= 0:
        raise LandmarkRefineError(f"refine_landmarks: scale_xy must be (sx, sy) > 0, got {scale_xy}")
    W, H = int(image_wh[0]), int(image_wh[1])
    px = W / 1280.0
    none = LandmarkRefineResult(first, LandmarkDetections.empty(), FrameHomography.none(len(first), ""), 0)
    current = first if fit_candidates is None else fit_candidates
    if len(current) < config.min_inliers:
        return dataclass_replace_fit(none, f"{len(current)} landmarks to fit, need >= {config.min_inliers}")
    cat = catalogue(rink)
    group_idx = np.array([LANDMARK_GROUPS.index(g) for g in cat.group_of], dtype=np.intp)
    result = none
    for _ in range(config.rounds):
        fit = measure_frame(current, rink, prev_H, image_wh=(W, H), config=config.measure)
        if fit.H is None or fit.camera is None or fit.n_inliers < config.min_inliers or not (
            fit.reproj_rmse_m <= config.max_rmse_m
        ):
            reason = fit.reason or f"fit with {fit.n_inliers} inliers, RMS {fit.reproj_rmse_m:.2f} m"
            return result if result.n_recovered else dataclass_replace_fit(none, reason)
        uv, depth = project(fit.camera, cat.xy, (W, H))
        inimg = (depth > 0) & np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        idx = np.flatnonzero(inimg)
        found_uv, found_s = search_evidence(
            uv[idx], group_idx[idx], hm, rg, scale_xy, stride, config.evidence_threshold, config.search_px * px,
            config.window_cells,
        )
        has = np.isfinite(found_uv).all(axis=1)
        rec_idx = idx[has]
        rec = LandmarkDetections(found_uv[has].astype(np.float32), found_s[has], np.asarray(cat.group_of)[rec_idx])
        # crowded: another projection of the group within two cells, where the first pass's
        # 3×3 mean mixes two landmarks (the recovered cell's own position is then better)
        cell_px = 2.0 * stride / min(scale_xy)
        same = np.asarray(cat.group_of)[idx][None, :] == np.asarray(cat.group_of)[rec_idx][:, None]
        dproj = np.linalg.norm(uv[rec_idx][:, None, :] - uv[idx][None, :, :], axis=2)
        crowded = ((dproj <= cell_px) & same & (rec_idx[:, None] != idx[None, :])).any(axis=1)
        # a recovered point within dedup_px of a first-pass point of its group is that point
        # (one-to-one, nearest pairs first): one of the two is kept, per config.prefer_first
        keep = np.ones(len(first), dtype=bool)
        keep_rec = np.ones(len(rec), dtype=bool)
        for g in np.unique(rec.group):
            pi = np.flatnonzero(first.group == g)
            ri = np.flatnonzero(rec.group == g)
            if len(pi) == 0:
                continue
            dd = np.linalg.norm(first.uv[pi, None, :].astype(np.float64) - rec.uv[None, ri, :], axis=2)
            a, b = np.nonzero(dd <= config.dedup_px * px)
            used_p: set[int] = set()
            used_r: set[int] = set()
            for j in np.argsort(dd[a, b], kind="stable"):
                if int(a[j]) in used_p or int(b[j]) in used_r:
                    continue
                used_p.add(int(a[j]))
                used_r.add(int(b[j]))
                if config.prefer_first and not crowded[ri[b[j]]]:
                    keep_rec[ri[b[j]]] = False
                else:
                    keep[pi[a[j]]] = False
        n_new = int(keep_rec.sum()) - int((~keep).sum())
        rec = rec[np.flatnonzero(keep_rec)]
        if config.drop_unexplained_px is not None:
            for g in np.unique(first.group):
                pi = np.flatnonzero(first.group == g)
                qi = idx[np.asarray(cat.group_of)[idx] == g]
                if len(qi) == 0:
                    keep[pi] = False
                    continue
                dd = np.linalg.norm(first.uv[pi, None, :].astype(np.float64) - uv[None, qi, :], axis=2)
                keep[pi[dd.min(axis=1) > config.drop_unexplained_px * px]] = False
        first_uv = first.uv
        if config.crowded_peak_position and first_peak_uv is not None and len(first) and len(idx):
            peak_uv = np.asarray(first_peak_uv, dtype=np.float32).reshape(-1, 2)
            if len(peak_uv) != len(first):
                raise LandmarkRefineError(f"refine_landmarks: first_peak_uv has {len(peak_uv)} rows for {len(first)} points")
            gid = np.asarray(cat.group_of)[idx]
            dpp = np.linalg.norm(uv[idx][:, None, :] - uv[idx][None, :, :], axis=2)
            crowd_all = ((dpp <= cell_px) & (gid[:, None] == gid[None, :]) & ~np.eye(len(idx), dtype=bool)).any(axis=1)
            dfp = np.linalg.norm(first.uv[:, None, :].astype(np.float64) - uv[idx][None, :, :], axis=2)
            dfp[first.group[:, None] != gid[None, :]] = np.inf
            near = dfp.argmin(axis=1)
            use_peak = (dfp[np.arange(len(first)), near] <= config.search_px * px * 2) & crowd_all[near]
            first_uv = np.where(use_peak[:, None], peak_uv, first.uv)
        merged = LandmarkDetections(
            np.concatenate([first_uv[keep], rec.uv]),
            np.concatenate([first.score[keep], rec.score]),
            np.concatenate([first.group[keep], rec.group]),
        )
        order = np.argsort(-merged.score, kind="stable")
        merged = merged[order]
        lost = idx[~has]
        located = LandmarkDetections(
            uv[lost].astype(np.float32), np.zeros(len(lost), np.float32), np.asarray(cat.group_of)[lost],
            np.asarray(cat.names)[lost],
        )
        result = LandmarkRefineResult(merged, located, fit, n_new)
        current = merged
    return result


def dataclass_replace_fit(result: LandmarkRefineResult, reason: str) -> LandmarkRefineResult:
    """``result`` with an empty fit that records ``reason`` (why the pass did not run)."""
    return LandmarkRefineResult(result.detections, result.located, FrameHomography.none(len(result.detections), reason), 0)
