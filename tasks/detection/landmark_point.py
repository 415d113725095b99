"""Second-stage landmark point refiner: fine heatmaps over full-resolution crops.

RinkNet's landmark head works at stride 4 of a 640×352 input (8 px per cell at 1280 px wide):
landmarks of one group closer than about two cells — a faceoff circle's extreme and its two
hash-mark feet in a wide view — share a peak, and the head holds one sub-cell offset per cell
(docs/benchmarks/detection.md, "Landmarks"). This stage looks again at the **full-resolution**
frame wherever RinkNet (or the fitted camera) says a landmark may be:

1. *candidates* (:func:`heat_candidates`): RinkNet's landmark points, the cells of its heat
   before peak masking above a low threshold (their decoded positions), and, when the geometry
   pass fitted a camera, the template landmarks it projects inside the image (``located``);
2. *crops* (:func:`crop_centres`, :func:`point_regions`): a greedy cover of the candidates by
   fixed-size windows (``crop`` px at the 1280-px scale; a candidate within ``cover_px`` of a
   window's centre is covered), each cut twice — at full resolution and, for context,
   ``context_factor``× larger and downscaled;
3. one batched onnxruntime call for all crops of a batch of frames
   (:mod:`tasks.detection.landmark_point_model`, shipped as ``models/landmarks.onnx``): a
   stride-2 heatmap per landmark group plus sub-cell offsets;
4. *decoding* (:func:`decode_crops`): peaks above ``threshold`` in each crop's interior, mapped
   back to frame pixels, then per-group NMS at ``nms_px`` across crops;
5. *merging* (:func:`merge_points`): inside the crops the refiner's points replace RinkNet's
   (``merge="replace"``), outside them RinkNet's points stay.

Only points of the refiner's heatmap are detections; candidates and projections never are.
Detections keep group labels only (names empty), as the first pass.
All pixel settings are at the 1280-px-wide scale and scale with the frame width.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tasks.detection.base import Frame
from tasks.detection.refine import extract_crops
from tasks.detection.rinknet import (
    load_manifest,
    ort_session,
    second_stage_runner,
    verified_path,
)
from tasks.detection.types import DetectionError, LandmarkDetections
from tasks.errors import InvalidArgumentError, ModelError
from tasks.rink import LANDMARK_GROUPS, group_values

LANDMARK_POINT_MANIFEST = "landmarks.json"
LANDMARK_POINT_WEIGHTS = "landmarks.safetensors"
LANDMARK_POINT_ONNX = "landmarks.onnx"
MERGES = ("replace", "union", "fallback")
CORROBORATE = ("located", "first", "both")

FloatArray = npt.NDArray[np.float64]


class LandmarkPointError(DetectionError):
    """Input of the landmark point refiner is malformed (shapes, dtypes, sizes)."""


@dataclass(frozen=True)
class LandmarkPointDecodeConfig:
    """How candidates become crops and refiner heatmaps become points (px at 1280 px wide).

    Attributes:
        candidate_threshold: lowest pre-mask RinkNet heat of a cell that becomes a candidate.
        threshold: lowest refiner peak score of a detection.
        nms_px: same-group refiner peaks closer than this are one point (the higher kept).
        cover_px: a candidate within this distance (per axis) of a crop centre is covered by it.
        interior_px: peaks closer than this to a crop's edge are ignored (another crop covers them).
        max_crops: crops per frame at most (highest-scored candidates first).
        use_located: projections of the fitted camera (the geometry pass's ``located``) are
            candidates too.
        merge: ``replace``: inside the crops' interiors the refiner's points replace RinkNet's;
            ``union``: RinkNet's points are kept unless a refiner point of their group lies
            within ``merge_px``.
            ``fallback``: as ``replace``, but a RinkNet point inside a crop stays when no refiner
            point of its group lies within ``fallback_px`` (the refiner found nothing there).
        merge_px: see ``merge``.
        group_threshold: per-group overrides of ``threshold``, ``((group, threshold), ...)``
            (a JSON object or list of pairs in the manifest).
        corroborated_threshold: when set, a peak below its threshold but ≥ this is kept if an
            *anchor* of its group lies within ``corroborate_px`` (None: off).
        corroborate: the anchors: ``located`` (the fitted camera's projections of landmarks
            RinkNet missed), ``first`` (RinkNet's points), or ``both``.
        corroborate_px: see ``corroborated_threshold``.
        fallback_px: see ``merge``.
        geometry_threshold: when set (Round 7), after merging, a camera is fitted to the frame's
            points (:func:`tasks.homography.measure_frame`, identities from the geometry pass's
            fit, no cold start) and a refiner peak below its threshold but ≥ this is kept when
            the fitted camera projects a template landmark of its group within ``geometry_px``
            that has no point yet (one peak per projection, nearest first). None: off.
        geometry_px: see ``geometry_threshold``.
        geometry_min_inliers: fewest inliers of that fit before weak peaks are added.
        geometry_max_rmse_m: largest inlier reprojection RMS (m on the ice) of that fit.
        geometry_drop_px: when set (and the fit holds), a point of the merged set farther than
            this from every in-image projection of its group is dropped. None: off.
        geometry_cold_start: that fit may search identities without a prior (the bounded search
            of the geometry pass) when neither the geometry pass nor the previous frame's fit
            gives one.
        weak_threshold: when set (Round 8), :meth:`LandmarkPointRefiner.refine` also keeps, per
            frame, the refiner peaks ≥ this that are not among its points (``last_records``), for
            the step after localisation (:mod:`tasks.homography.landmarks_after`). None: off.
        circle_extremes: when True (Round 10, needs ``geometry_threshold``), after the check the
            faceoff-circle extremes are measured on the painted arc
            (:func:`tasks.detection.circle_extremes.refine_circle_extremes`: the arc's ridge in the
            image, the point where its tangent meets the vanishing point of the rink axis; only
            that direction comes from the check's camera fit). False: off.
        circle_extremes_options: overrides of
            :class:`~tasks.detection.circle_extremes.CircleExtremeConfig` for that step, e.g.
            ``{"add": false}`` (only move detections, add none) or ``{"min_move_px": 1.0}`` (a JSON
            object or list of pairs in the manifest).
        temporal_camera: when True (Round 11, needs ``geometry_threshold``), the refiner carries
            the check's last fit from frame to frame through an image registration of its own
            (:class:`tasks.detection.temporal_camera.TemporalCamera`); a frame with no prior of
            its own (neither the geometry pass's fit nor the previous frame's check fit) gets the
            carried camera as the check's identity prior, and the check may then accept a fit with
            fewer inliers (the options' ``min_inliers``) that agrees with the carried camera. The
            reported points stay the refiner's peaks and the arc measurements. False: off.
        temporal_camera_options: overrides of
            :class:`~tasks.detection.temporal_camera.TemporalCameraConfig`, e.g.
            ``{"max_age": 15}`` (a JSON object or list of pairs in the manifest).
        hash_feet: when True (Round 12, needs ``geometry_threshold``), after the extremes the
            faceoff circles' hash-mark feet are measured as the crossing of the measured hash
            line and the measured arc (:func:`tasks.detection.hash_feet.refine_hash_feet`; only
            the search guides and the y axis's vanishing point come from the check's fit), in
            frames where the check has a fit. False: off.
        hash_feet_options: overrides of :class:`~tasks.detection.hash_feet.HashFootConfig`.
        spot_centres: when True (Round 12), last, each ``faceoff_spot`` point is moved onto the
            centre of the red disc's outline measured in the image
            (:func:`tasks.detection.spot_centre.refine_spots`; camera-free: it runs in frames
            with no fit too, the fit only corrects the perspective offset). False: off.
        spot_centre_options: overrides of :class:`~tasks.detection.spot_centre.SpotCentreConfig`.
        crease_apexes: when True (Round 12, needs ``geometry_threshold``), after the extremes the
            goal creases' apex detections are moved onto the apex measured on the painted arc
            (:func:`tasks.detection.crease_apex.refine_crease_apexes`, frames with a fit). False: off.
        crease_apex_options: overrides of :class:`~tasks.detection.crease_apex.CreaseApexConfig`.
        local_extremes: when True (Round 13), after the spots, in frames where the check has no
            camera fit, the faceoff-circle extremes are measured camera-free: each measured spot's
            circle is fitted on its painted arc, the circle's image and its centre's image give a
            local homography up to a rotation, the refiner's ``circle_point`` peaks on the arc fix
            the rotation, and the extremes are measured on the arc with it
            (:func:`tasks.detection.local_extremes.refine_local_extremes`). False: off.
        local_extremes_options: overrides of
            :class:`~tasks.detection.local_extremes.LocalExtremeConfig`.
        circle_refit: when True (Round 14), last, in frames where the check has a fit whose
            arcs disagree with the paint, the fit is refitted to the large faceoff circles'
            measured arcs, the refiner's peaks at their hash feet and the measured spot centres
            (all circles together), and the circles' extremes are measured on the arc with the
            refitted camera (:func:`tasks.detection.circle_refit.refine_refit_extremes`; the
            module defaults are the Round-14 candidate). False: off.
        circle_refit_options: overrides of :class:`~tasks.detection.circle_refit.CircleRefitConfig`.
        geometry_cold_min_margin: when set (Round 11), the check's cold start (no prior) accepts
            the best identity hypothesis when it explains at least this many more landmarks than
            the runner-up (the identity search's ``min_margin``, 1.0 by default; 0: also mirror-
            symmetric twins, which project the same landmark groups to the same pixels). None: the
            identity search's default.
    """

    candidate_threshold: float = 0.15
    threshold: float = 0.3
    nms_px: float = 2.0
    cover_px: float = 20.0
    interior_px: float = 4.0
    max_crops: int = 96
    use_located: bool = True
    merge: str = "replace"
    merge_px: float = 3.0
    group_threshold: tuple[tuple[str, float], ...] = ()
    corroborated_threshold: float | None = None
    corroborate: str = "located"
    corroborate_px: float = 3.0
    fallback_px: float = 16.0
    geometry_threshold: float | None = None
    geometry_px: float = 2.0
    geometry_min_inliers: int = 6
    geometry_max_rmse_m: float = 0.3
    geometry_drop_px: float | None = None
    geometry_cold_start: bool = False
    weak_threshold: float | None = None
    circle_extremes: bool = False
    circle_extremes_options: tuple[tuple[str, Any], ...] = ()
    temporal_camera: bool = False
    temporal_camera_options: tuple[tuple[str, Any], ...] = ()
    geometry_cold_min_margin: float | None = None
    hash_feet: bool = False
    hash_feet_options: tuple[tuple[str, Any], ...] = ()
    spot_centres: bool = False
    spot_centre_options: tuple[tuple[str, Any], ...] = ()
    crease_apexes: bool = False
    crease_apex_options: tuple[tuple[str, Any], ...] = ()
    local_extremes: bool = False
    local_extremes_options: tuple[tuple[str, Any], ...] = ()
    circle_refit: bool = False
    circle_refit_options: tuple[tuple[str, Any], ...] = ()

    def group_thresholds(self) -> FloatArray:
        """(G,) the detection threshold of each landmark group (``threshold`` unless overridden)."""
        t = np.full(len(LANDMARK_GROUPS), self.threshold, np.float64)
        for g, v in self.group_threshold:
            t[LANDMARK_GROUPS.index(g)] = v
        return t

    def __post_init__(self) -> None:
        opts = self.circle_extremes_options
        items = opts.items() if isinstance(opts, dict) else opts
        opts_norm = tuple(sorted((str(k), tuple(v) if isinstance(v, list) else v) for k, v in items))
        object.__setattr__(self, "circle_extremes_options", opts_norm)
        if opts_norm:
            from tasks.detection.circle_extremes import CircleExtremeConfig

            kw: dict[str, Any] = dict(opts_norm)
            try:
                CircleExtremeConfig(**kw)
            except TypeError as exc:
                raise InvalidArgumentError("circle_extremes_options", dict(opts_norm), "fields of CircleExtremeConfig") from exc
        topts = self.temporal_camera_options
        titems = topts.items() if isinstance(topts, dict) else topts
        topts_norm = tuple(sorted((str(k), v) for k, v in titems))
        object.__setattr__(self, "temporal_camera_options", topts_norm)
        if topts_norm:
            from tasks.detection.temporal_camera import TemporalCameraConfig

            try:
                TemporalCameraConfig(**dict(topts_norm))
            except TypeError as exc:
                raise InvalidArgumentError("temporal_camera_options", dict(topts_norm), "fields of TemporalCameraConfig") from exc
        for field_name, cls_path in (("hash_feet_options", "tasks.detection.hash_feet:HashFootConfig"),
                                     ("spot_centre_options", "tasks.detection.spot_centre:SpotCentreConfig"),
                                     ("crease_apex_options", "tasks.detection.crease_apex:CreaseApexConfig"),
                                     ("local_extremes_options", "tasks.detection.local_extremes:LocalExtremeConfig"),
                                     ("circle_refit_options", "tasks.detection.circle_refit:CircleRefitConfig")):
            o = getattr(self, field_name)
            oitems = o.items() if isinstance(o, dict) else o
            o_norm = tuple(sorted((str(k), v) for k, v in oitems))
            object.__setattr__(self, field_name, o_norm)
            if o_norm:
                import importlib

                mod, _, cls_name = cls_path.partition(":")
                try:
                    getattr(importlib.import_module(mod), cls_name)(**dict(o_norm))
                except TypeError as exc:
                    raise InvalidArgumentError(field_name, dict(o_norm), f"fields of {cls_name}") from exc
        if self.geometry_cold_min_margin is not None and not self.geometry_cold_min_margin >= 0:
            raise InvalidArgumentError("geometry_cold_min_margin", self.geometry_cold_min_margin, "None or a number >= 0")
        norm = group_values("group_threshold", self.group_threshold, float)
        object.__setattr__(self, "group_threshold", norm)
        for _g, t in norm:
            if not 0.0 < t < 1.0:
                raise InvalidArgumentError("group_threshold", t, "thresholds in (0, 1)")
        optional = tuple(n for n in ("corroborated_threshold", "geometry_threshold", "weak_threshold") if getattr(self, n) is not None)
        for name in ("candidate_threshold", "threshold", *optional):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise InvalidArgumentError(name, v, "a number in (0, 1)")
        if self.corroborate not in CORROBORATE:
            raise InvalidArgumentError("corroborate", self.corroborate, " or ".join(CORROBORATE))
        for name in ("nms_px", "cover_px", "merge_px", "corroborate_px", "fallback_px", "geometry_px", "geometry_max_rmse_m"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        if self.geometry_drop_px is not None and not self.geometry_drop_px > 0:
            raise InvalidArgumentError("geometry_drop_px", self.geometry_drop_px, "None or a number > 0")
        if self.geometry_min_inliers < 4:
            raise InvalidArgumentError("geometry_min_inliers", self.geometry_min_inliers, "an integer >= 4")
        if self.interior_px < 0:
            raise InvalidArgumentError("interior_px", self.interior_px, "a number >= 0")
        if self.max_crops < 1:
            raise InvalidArgumentError("max_crops", self.max_crops, "an integer >= 1")
        if self.merge not in MERGES:
            raise InvalidArgumentError("merge", self.merge, " or ".join(MERGES))


# --- candidates and crops ------------------------------------------------------------------


def heat_candidates(
    heat: npt.ArrayLike,
    reg: npt.ArrayLike,
    scale_xy: tuple[float, float],
    stride: int,
    threshold: float,
) -> tuple[FloatArray, npt.NDArray[np.float32]]:
    """Cells of a landmark heatmap above ``threshold`` as frame-pixel candidates.

    heat: (G, h, w) float (RinkNet's landmark heat before peak masking); reg: (2, h, w) float
    sub-cell offsets; scale_xy: (sx, sy) network-input size / frame size. Returns (K, 2) decoded
    positions (cell + offset, frame pixels) and (K,) their heat, any group.
    """
    h = np.asarray(heat)
    r = np.asarray(reg)
    if h.ndim != 3 or r.shape != (2, *h.shape[1:]):
        raise LandmarkPointError(f"heat_candidates: heat must be (G, h, w) and reg (2, h, w); got {h.shape} and {r.shape}")
    for name, a in (("heat", h), ("reg", r)):
        if not np.issubdtype(a.dtype, np.floating):
            raise LandmarkPointError(f"heat_candidates: {name} must be a float array, got dtype {a.dtype}")
    # one candidate per cell (the groups share the offset map)
    top = h.max(axis=0)
    iy, ix = np.nonzero(top >= threshold)
    score = top[iy, ix].astype(np.float32)
    sx, sy = scale_xy
    u = (ix + r[0, iy, ix]) * stride / sx
    v = (iy + r[1, iy, ix]) * stride / sy
    return np.stack([u, v], axis=1).astype(np.float64), score


def crop_centres(
    cand_uv: npt.ArrayLike, cand_score: npt.ArrayLike, image_wh: tuple[int, int], cover_px: float, max_crops: int
) -> npt.NDArray[np.int64]:
    """Greedy cover of candidates (K, 2) frame px, scores (K,) by crop centres (C, 2) int px.

    The highest-scored uncovered candidate inside the image opens a crop centred on it (the
    mean of the uncovered candidates within ``cover_px / 2``, rounded); every candidate within
    ``cover_px`` of the centre on both axes is covered. At most ``max_crops`` centres."""
    uv = np.asarray(cand_uv, np.float64).reshape(-1, 2)
    sc = np.asarray(cand_score, np.float64).reshape(-1)
    if len(sc) != len(uv):
        raise LandmarkPointError(f"crop_centres: {len(uv)} candidates but {len(sc)} scores")
    W, H = image_wh
    ok = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    uv, sc = uv[ok], sc[ok]
    covered = np.zeros(len(uv), bool)
    centres: list[tuple[int, int]] = []
    ux, uy = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])  # per axis: max(|du|, |dv|) <= t
    half = cover_px / 2
    for i in np.argsort(-sc, kind="stable"):
        if covered[i]:
            continue
        near = ~covered & (np.abs(ux - ux[i]) <= half) & (np.abs(uy - uy[i]) <= half)
        c = np.round(uv[near].mean(axis=0))
        centres.append((int(c[0]), int(c[1])))
        covered |= (np.abs(ux - c[0]) <= cover_px) & (np.abs(uy - c[1]) <= cover_px)
        covered[i] = True
        if len(centres) >= max_crops:
            break
    return np.asarray(centres, np.int64).reshape(-1, 2)


def crop_side_px(crop: int, image_w: int) -> int:
    """Fine-crop side in frame pixels: ``crop`` at 1280 px wide, scaled with the width (even)."""
    return max(2, 2 * round(crop * image_w / 1280.0 / 2))


def point_regions(centres: npt.ArrayLike, side_px: int) -> npt.NDArray[np.int64]:
    """Square windows (C, 4) x0, y0, x1, y1 (pixel edges) of side ``side_px`` (even) centred on
    integer ``centres`` (C, 2)."""
    c = np.asarray(centres, np.int64).reshape(-1, 2)
    half = side_px // 2
    return np.concatenate([c - half, c + half], axis=1).astype(np.int64)


def extract_point_crops(
    frame: Frame, centres: npt.ArrayLike, crop: int, context_factor: int
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
    """Fine and context crops of ``frame`` (H, W, 3) uint8 at ``centres`` (C, 2): fine (C, crop,
    crop, 3) from a window of :func:`crop_side_px` px, context (C, crop, crop, 3) from a window
    ``context_factor``× larger (black beyond the image), and the fine windows (C, 4)."""
    side = crop_side_px(crop, frame.shape[1])
    fine_reg = point_regions(centres, side)
    ctx_reg = point_regions(centres, side * context_factor)
    integral: list[npt.NDArray[np.int32]] = []  # the frame's integral image, made once when needed
    fine = area_crops(frame, fine_reg, crop, integral)
    ctx = area_crops(frame, ctx_reg, crop, integral)
    return fine, ctx, fine_reg


#: block size k → whether :func:`block_mean_crops` reproduces ``cv2.resize(INTER_AREA)`` bit
#: for bit on this OpenCV build (checked once per process, see :func:`_block_mean_exact`)
_BLOCK_MEAN_EXACT: dict[int, bool] = {}


def block_mean_crops(
    integral: npt.NDArray[np.int32], regions: npt.NDArray[np.int64], k: int, n: int
) -> npt.NDArray[np.uint8]:
    """Crops (C, n, n, ch) uint8: the means of k×k pixel blocks of square windows ``regions``
    (C, 4) of side ``k * n`` (pixels beyond the image count as black), from ``integral``
    (H+1, W+1, ch) int32 — ``cv2.integral`` of the (H, W, ch) uint8 frame. The mean is rounded as
    OpenCV's integer-factor area resize rounds it (float32 ``sum * (1/k²)``, to nearest even),
    so the crops equal :func:`tasks.detection.refine.extract_crops`'s where
    :func:`_block_mean_exact` holds for ``k``."""
    reg = np.asarray(regions, np.int64).reshape(-1, 4)
    H, W = integral.shape[0] - 1, integral.shape[1] - 1
    steps = np.arange(n + 1, dtype=np.int64) * k
    ys = np.clip(reg[:, 1:2] + steps, 0, H)  # (C, n + 1) block edges, clipped to the image
    xs = np.clip(reg[:, 0:1] + steps, 0, W)
    g = integral[ys[:, :, None], xs[:, None, :]]  # (C, n + 1, n + 1, ch)
    sums = g[:, 1:, 1:] - g[:, :-1, 1:] - g[:, 1:, :-1] + g[:, :-1, :-1]
    mean = np.multiply(sums, np.float32(1.0 / (k * k)), dtype=np.float32)
    return np.rint(mean, out=mean).astype(np.uint8)


def _block_mean_exact(k: int) -> bool:
    """Whether :func:`block_mean_crops` equals ``cv2.resize(..., INTER_AREA)`` for block size ``k``
    on a random image (both rounding ties and the saturation at 255 occur in it)."""
    if k not in _BLOCK_MEAN_EXACT:
        import cv2

        n = 16
        img = np.random.default_rng(k).integers(0, 256, (k * n + 2, k * n + 3, 3), dtype=np.uint8)
        img[:k, :] = 255
        ref = cv2.resize(np.ascontiguousarray(img[1 : 1 + k * n, 2 : 2 + k * n]), (n, n), interpolation=cv2.INTER_AREA)
        got = block_mean_crops(np.asarray(cv2.integral(img), np.int32), np.array([[2, 1, 2 + k * n, 1 + k * n]]), k, n)[0]
        _BLOCK_MEAN_EXACT[k] = bool(np.array_equal(ref, got))
    return _BLOCK_MEAN_EXACT[k]


def area_crops(
    frame: Frame, regions: npt.NDArray[np.int64], crop: int, integral: list[npt.NDArray[np.int32]] | None = None
) -> npt.NDArray[np.uint8]:
    """:func:`tasks.detection.refine.extract_crops` of square ``regions`` (C, 4) to (C, crop,
    crop, 3), the same pixels, faster where the window side is a whole multiple k of ``crop``
    (the refiner's crops at 1280 px wide: k = 1, plain copies; context k = 8): block means over
    the frame's integral image (``integral``: an empty list to fill, or holding it, so that several
    calls on one frame share it) instead of one resize per crop. Other sizes: ``extract_crops``."""
    reg = np.asarray(regions, np.int64).reshape(-1, 4)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise LandmarkPointError(f"area_crops: frame must be (H, W, 3) uint8; got {frame.shape} {frame.dtype}")
    sides = np.concatenate([reg[:, 2] - reg[:, 0], reg[:, 3] - reg[:, 1]])
    side = int(sides[0]) if len(sides) else 0
    if not len(reg) or not (sides == side).all() or side < crop or side % crop:
        return extract_crops(frame, reg, (crop, crop))
    k = side // crop
    if k == 1:  # same size: the window's pixels (black beyond the image)
        H, W = frame.shape[:2]
        out = np.zeros((len(reg), crop, crop, 3), np.uint8)
        for i, (x0, y0, x1, y1) in enumerate(reg.tolist()):
            ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
            if ix1 > ix0 and iy1 > iy0:
                out[i, iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0] = frame[iy0:iy1, ix0:ix1]
        return out
    if not _block_mean_exact(k) or frame.shape[0] * frame.shape[1] * 255 >= 2**31:  # int32 sums
        return extract_crops(frame, reg, (crop, crop))
    if integral is None:
        integral = []
    if not integral:
        import cv2

        integral.append(np.asarray(cv2.integral(np.ascontiguousarray(frame)), np.int32))
    return block_mean_crops(integral[0], reg, k, crop)


# --- decoding ------------------------------------------------------------------------------


def nms_points(uv: npt.ArrayLike, score: npt.ArrayLike, group: npt.ArrayLike, radius: float) -> npt.NDArray[np.int64]:
    """Indices kept by per-group greedy NMS: points (N, 2), scores (N,), groups (N,) — a point is
    dropped when a higher-scored one of its group lies within ``radius``. Sorted by score."""
    p = np.asarray(uv, np.float64).reshape(-1, 2)
    s = np.asarray(score, np.float64).reshape(-1)
    g = np.asarray(group).reshape(-1)
    order = np.argsort(-s, kind="stable")
    keep = np.zeros(len(s), bool)
    for grp in np.unique(g):  # groups are independent: greedy per group, in score order
        idx = order[g[order] == grp]
        qx, qy = p[idx, 0], p[idx, 1]
        # pairwise distances at once for a small group, else one row per kept point
        close = np.hypot(qx[:, None] - qx[None, :], qy[:, None] - qy[None, :]) <= radius if len(idx) <= 512 else None
        suppressed = np.zeros(len(idx), bool)
        for a in range(len(idx)):
            if not suppressed[a]:  # kept: it suppresses its group's points within the radius
                keep[idx[a]] = True
                suppressed |= close[a] if close is not None else np.hypot(qx[a] - qx, qy[a] - qy) <= radius
    return order[keep[order]].astype(np.int64)


@dataclass(frozen=True)
class CropPeaks:
    """One frame's refiner peaks at or above a per-group floor, in the crops' interiors
    (:func:`crop_peaks`): decoded once and shared by the decodes at higher thresholds
    (:func:`decode_crops`' ``peaks``). In ``np.nonzero`` order of (crop, group, row, column).

    Attributes:
        uv: (N, 2) float64 frame pixels; score: (N,) float32 heat; group: (N,) group indices;
        floor: (G,) the per-group floor they were taken at.
    """

    uv: FloatArray
    score: npt.NDArray[np.float32]
    group: npt.NDArray[np.intp]
    floor: FloatArray


def _check_crop_outputs(
    heat: npt.ArrayLike, offset: npt.ArrayLike, regions: npt.ArrayLike
) -> tuple[npt.NDArray[Any], npt.NDArray[Any], npt.NDArray[np.int64]]:
    hm = np.asarray(heat)
    off = np.asarray(offset)
    reg = np.asarray(regions, np.int64).reshape(-1, 4)
    if hm.ndim != 4 or hm.shape[1] != len(LANDMARK_GROUPS) or hm.shape[2] != hm.shape[3]:
        raise LandmarkPointError(f"decode_crops: heat must be (C, G={len(LANDMARK_GROUPS)}, n, n); got shape {hm.shape}")
    if off.shape != (hm.shape[0], 2, *hm.shape[2:]):
        raise LandmarkPointError(f"decode_crops: offset must be {(hm.shape[0], 2, *hm.shape[2:])}; got shape {off.shape}")
    if len(reg) != hm.shape[0]:
        raise LandmarkPointError(f"decode_crops: {hm.shape[0]} crops but {len(reg)} regions")
    for name, a in (("heat", hm), ("offset", off)):
        if not np.issubdtype(a.dtype, np.floating):
            raise LandmarkPointError(f"decode_crops: {name} must be a float array, got dtype {a.dtype}")
    return hm, off, reg


def crop_peaks(
    heat: npt.ArrayLike, offset: npt.ArrayLike, regions: npt.ArrayLike, crop: int, floor: npt.ArrayLike,
    interior_px: float,
) -> CropPeaks:
    """The cells of ``heat`` (C, G, n, n) ≥ ``floor`` (G,) of their group whose decoded position
    (``offset`` (C, 2, n, n), crop pixels) lies farther than ``interior_px`` from the crop edge,
    mapped to frame pixels through ``regions`` (C, 4) (see :func:`decode_crops`)."""
    hm, off, reg = _check_crop_outputs(heat, offset, regions)
    low = np.asarray(floor, np.float64).reshape(-1)
    n = hm.shape[2]
    stride = crop / n
    c, g, iy, ix = np.nonzero(hm >= low[None, :, None, None])
    uc = (ix + off[c, 0, iy, ix]) * stride  # crop pixels
    vc = (iy + off[c, 1, iy, ix]) * stride
    margin = interior_px  # crop pixels are pixels at the 1280-px scale
    inner = (uc >= margin) & (uc < crop - margin) & (vc >= margin) & (vc < crop - margin)
    c, g, iy, ix, uc, vc = c[inner], g[inner], iy[inner], ix[inner], uc[inner], vc[inner]
    side = (reg[c, 2] - reg[c, 0]).astype(np.float64)
    u = reg[c, 0] + uc * side / crop
    v = reg[c, 1] + vc * side / crop
    uv = np.stack([u, v], axis=1).reshape(-1, 2)
    return CropPeaks(uv, hm[c, g, iy, ix].astype(np.float32), g, low)


def decode_crops(
    heat: npt.ArrayLike,
    offset: npt.ArrayLike,
    regions: npt.ArrayLike,
    crop: int,
    config: LandmarkPointDecodeConfig,
    image_w: int,
    anchors: LandmarkDetections | None = None,
    peaks: CropPeaks | None = None,
) -> LandmarkDetections:
    """One frame's refiner outputs → points in frame pixels.

    heat: (C, G, n, n) peak-masked scores; offset: (C, 2, n, n) sub-cell offsets (cells, from
    the cell's corner); regions: (C, 4) the fine windows (:func:`point_regions`); crop: the
    network's crop side (the output stride is ``crop / n``). Peaks ≥ ``config.threshold`` farther
    than ``interior_px`` from the crop edge, per-group NMS at ``nms_px`` across crops.
    ``group_threshold`` overrides the threshold per group; with ``corroborated_threshold`` set,
    weaker peaks (≥ it) are kept within ``corroborate_px`` of an ``anchors`` point of their group.
    ``peaks``: :func:`crop_peaks` of the same outputs and ``config.interior_px`` at a floor no
    higher than this decode's thresholds (the same result, without decoding the heat again)."""
    hm, off, reg = _check_crop_outputs(heat, offset, regions)
    px = image_w / 1280.0
    thr = config.group_thresholds()
    low = thr.copy()
    use_anchors = config.corroborated_threshold is not None and anchors is not None and len(anchors) > 0
    if use_anchors:
        low = np.minimum(low, float(config.corroborated_threshold or 0.0))
    sel: Any = slice(None)
    if peaks is None or len(peaks.floor) != len(low) or not (peaks.floor <= low).all():
        peaks = crop_peaks(hm, off, reg, crop, low, config.interior_px)
    else:  # shared peaks at a lower floor (float32 heat: the same test as ``hm >= low``)
        sel = np.flatnonzero(peaks.score >= low[peaks.group])
    g = peaks.group[sel]
    if len(g) == 0:
        return LandmarkDetections.empty()
    uv, score = peaks.uv[sel], peaks.score[sel]
    groups = np.asarray(LANDMARK_GROUPS)[g]
    ok = score >= thr[g]
    if use_anchors and anchors is not None and not ok.all():
        weak = np.flatnonzero(~ok)
        near = np.hypot(uv[weak, None, 0] - anchors.uv[None, :, 0], uv[weak, None, 1] - anchors.uv[None, :, 1])
        same = groups[weak, None] == np.asarray(anchors.group)[None, :]
        ok[weak] = (np.where(same, near, np.inf) <= config.corroborate_px * px).any(axis=1)
    uv, score, groups = uv[ok], score[ok], groups[ok]
    if len(uv) == 0:
        return LandmarkDetections.empty()
    keep = nms_points(uv, score, groups, config.nms_px * px)
    return LandmarkDetections(uv[keep].astype(np.float32), np.clip(score[keep], 0, 1), groups[keep])


def interior_mask(uv: npt.ArrayLike, regions: npt.ArrayLike, interior_px: float, px: float) -> npt.NDArray[np.bool_]:
    """(N,) whether each point (N, 2) lies inside the interior of any window (C, 4)."""
    p = np.asarray(uv, np.float64).reshape(-1, 2)
    r = np.asarray(regions, np.float64).reshape(-1, 4)
    if not len(p) or not len(r):
        return np.zeros(len(p), bool)
    m = interior_px * px
    inside = (
        (p[:, None, 0] >= r[None, :, 0] + m) & (p[:, None, 0] < r[None, :, 2] - m)
        & (p[:, None, 1] >= r[None, :, 1] + m) & (p[:, None, 1] < r[None, :, 3] - m)
    )
    return np.asarray(inside.any(axis=1), bool)


def merge_points(
    first: LandmarkDetections,
    refined: LandmarkDetections,
    regions: npt.ArrayLike,
    config: LandmarkPointDecodeConfig,
    image_w: int,
) -> LandmarkDetections:
    """RinkNet's points ``first`` + the refiner's ``refined`` of one frame (see ``config.merge``),
    sorted by score."""
    px = image_w / 1280.0
    if config.merge in ("replace", "fallback"):
        keep = ~interior_mask(first.uv, regions, config.interior_px, px)
        if config.merge == "fallback":
            for i in np.flatnonzero(~keep):
                same = refined.group == first.group[i]
                if not same.any() or np.hypot(*(refined.uv[same] - first.uv[i]).T).min() > config.fallback_px * px:
                    keep[i] = True
    else:
        keep = np.ones(len(first), bool)
        for i in np.flatnonzero(keep):
            same = refined.group == first.group[i]
            if same.any() and np.hypot(*(refined.uv[same] - first.uv[i]).T).min() <= config.merge_px * px:
                keep[i] = False
    idx = np.flatnonzero(keep)
    uv = np.concatenate([first.uv[idx], refined.uv]).astype(np.float32)
    sc = np.concatenate([first.score[idx], refined.score]).astype(np.float32)
    gr = np.concatenate([first.group[idx], refined.group]) if len(uv) else np.zeros(0, dtype=str)
    order = np.argsort(-sc, kind="stable")
    return LandmarkDetections(uv[order], sc[order], gr[order])


def nearest_first_matches(d: npt.NDArray[np.float64], radius: float) -> tuple[npt.NDArray[np.bool_], list[int]]:
    """Greedy one-to-one matching on an (R, C) distance matrix: pairs within ``radius`` are
    taken nearest first, each row and each column at most once. Returns the (R,) mask of
    matched rows and the matched columns in the order they were taken."""
    a, b = np.nonzero(d <= radius)
    rows = np.zeros(d.shape[0], bool)
    used: list[int] = []
    seen: set[int] = set()
    for j in np.argsort(d[a, b], kind="stable"):
        if rows[a[j]] or int(b[j]) in seen:
            continue
        seen.add(int(b[j]))
        used.append(int(b[j]))
        rows[a[j]] = True
    return rows, used


def geometry_check(
    merged: LandmarkDetections,
    weak: LandmarkDetections,
    prior_H: npt.ArrayLike | None,
    image_wh: tuple[int, int],
    config: LandmarkPointDecodeConfig,
    allow_cold_start: bool = False,
    cold_min_margin: float | None = None,
) -> tuple[LandmarkDetections, npt.NDArray[np.float64] | None]:
    """Round 7's geometric consistency step (``config.geometry_threshold``) for one frame.

    Fits a camera to ``merged`` (identities from ``prior_H``, the geometry pass's image→rink
    homography of this frame; no cold start), projects the template's landmarks, and adds the
    ``weak`` peaks (below their threshold) that lie within ``geometry_px`` of an in-image
    projection of their group which has no ``merged`` point within ``merge_px`` (one peak per
    projection, nearest pairs first); with ``geometry_drop_px``, drops ``merged`` points
    farther than that from every in-image projection of their group. Returns the points
    (sorted by score) and the fit's homography (None when there was no acceptable fit; the
    points are then ``merged`` unchanged). ``cold_min_margin``: the identity search's ``min_margin``
    for a cold start (``prior_H`` None; see :attr:`LandmarkPointDecodeConfig.geometry_cold_min_margin`)."""
    from dataclasses import replace

    from tasks.detection.landmark_refine import _REFINE_IDENTITY
    from tasks.homography.camera_fit import project
    from tasks.homography.identity import catalogue
    from tasks.homography.measure import MeasureConfig, measure_frame
    from tasks.rink import NHL

    if (prior_H is None and not allow_cold_start) or len(merged) < config.geometry_min_inliers:
        return merged, None
    W, H = int(image_wh[0]), int(image_wh[1])
    px = W / 1280.0
    identity = _REFINE_IDENTITY
    if prior_H is None and cold_min_margin is not None:  # cold start: the ambiguity margin asked for
        identity = replace(_REFINE_IDENTITY, min_margin=float(cold_min_margin))
    fit = measure_frame(merged, NHL, prior_H, image_wh=(W, H), config=MeasureConfig(identity=identity),
                        allow_cold_start=allow_cold_start)
    if fit.H is None or fit.camera is None or fit.n_inliers < config.geometry_min_inliers or not (
        fit.reproj_rmse_m <= config.geometry_max_rmse_m
    ):
        return merged, None
    cat = catalogue(NHL)
    uv, depth = project(fit.camera, cat.xy, (W, H))
    inimg = (depth > 0) & np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    puv = uv[inimg]
    pgr = np.asarray(cat.group_of)[inimg]
    keep = np.ones(len(merged), bool)
    if config.geometry_drop_px is not None and len(merged):
        d = np.hypot(merged.uv[:, None, 0] - puv[None, :, 0], merged.uv[:, None, 1] - puv[None, :, 1])
        d = np.where(np.asarray(merged.group)[:, None] == pgr[None, :], d, np.inf)
        keep = d.min(axis=1, initial=np.inf) <= config.geometry_drop_px * px
    base = merged[np.flatnonzero(keep)]
    add = np.zeros(len(weak), bool)
    if len(weak) and len(puv):
        if len(base):
            db = np.hypot(base.uv[:, None, 0] - puv[None, :, 0], base.uv[:, None, 1] - puv[None, :, 1])
            db = np.where(np.asarray(base.group)[:, None] == pgr[None, :], db, np.inf)
            taken: npt.NDArray[np.bool_] = np.asarray((db <= config.merge_px * px).any(axis=0), bool)
        else:
            taken = np.zeros(len(puv), bool)
        dw = np.hypot(weak.uv[:, None, 0] - puv[None, :, 0], weak.uv[:, None, 1] - puv[None, :, 1])
        dw = np.where((np.asarray(weak.group)[:, None] == pgr[None, :]) & ~taken[None, :], dw, np.inf)
        add, _ = nearest_first_matches(dw, config.geometry_px * px)
    w = weak[np.flatnonzero(add)]
    uv_all = np.concatenate([base.uv, w.uv]).astype(np.float32)
    sc = np.concatenate([base.score, w.score]).astype(np.float32)
    gr = np.concatenate([np.asarray(base.group), np.asarray(w.group)]) if len(uv_all) else np.zeros(0, dtype=str)
    order = np.argsort(-sc, kind="stable")
    return LandmarkDetections(uv_all[order], sc[order], gr[order]), fit.H


# --- model files and runtime ---------------------------------------------------------------


def load_point_manifest(model_dir: str | Path | None = None) -> dict[str, Any]:
    """Read ``landmarks.json`` from ``model_dir`` (default: the repository's ``models/``)."""
    return load_manifest(model_dir, LANDMARK_POINT_MANIFEST, "landmark refiner",
                         hint="; train it with `rinkflow train --stage landmarks` or pass landmark_points=False")


def verified_point_path(model_dir: str | Path | None, name: str) -> Path:
    """Path of landmark refiner file ``name`` after checking its sha256 against ``landmarks.json``."""
    return verified_path(model_dir, name, LANDMARK_POINT_MANIFEST, "landmark refiner")


PointOutputs = tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]


class _OrtPoints:
    def __init__(self, onnx_path: Path, num_threads: int | None) -> None:
        self.session = ort_session(onnx_path, num_threads, label="landmark refiner model")
        names = [i.name for i in self.session.get_inputs()]
        if len(names) != 2:
            raise ModelError(f"landmark refiner model file {onnx_path}: expected 2 inputs (fine, context), found {names}")
        self.names = names

    def __call__(self, fine: npt.NDArray[np.uint8], context: npt.NDArray[np.uint8]) -> PointOutputs:
        heat, off = self.session.run(None, {self.names[0]: fine, self.names[1]: context})
        return np.asarray(heat, np.float32), np.asarray(off, np.float32)


class _TorchPoints:
    def __init__(self, net: Any) -> None:
        import torch

        from tasks.detection.landmark_point_model import LandmarkPointExport

        self.torch = torch
        self.graph = LandmarkPointExport(net.eval()).eval()

    def __call__(self, fine: npt.NDArray[np.uint8], context: npt.NDArray[np.uint8]) -> PointOutputs:
        with self.torch.inference_mode():
            heat, off = self.graph(self.torch.from_numpy(np.ascontiguousarray(fine)),
                                   self.torch.from_numpy(np.ascontiguousarray(context)))
        return heat.numpy().astype(np.float32), off.numpy().astype(np.float32)




@dataclass(frozen=True)
class FrameLandmarkInput:
    """What the refiner needs of one frame besides its pixels.

    Attributes:
        first: RinkNet's landmark points (after the geometry pass, when it ran), frame pixels.
        heat: (G, h, w) float RinkNet landmark heat before peak masking (or None).
        reg: (2, h, w) float RinkNet sub-cell offsets (or None with ``heat``).
        scale_xy: (sx, sy) RinkNet input size / frame size.
        stride: RinkNet's output stride.
        located: template landmarks projected by the geometry pass's camera (or None).
        prior_H: (3, 3) image→rink homography of the geometry pass's fit of this frame (or None):
            the identity prior of ``geometry_threshold``'s fit.
        person_xyxy: (N, 4) the frame's person boxes (frame pixels) or None: masked out of
            ``temporal_camera``'s registration (players move; the ice does not).
    """

    first: LandmarkDetections
    heat: npt.NDArray[np.float32] | None = None
    reg: npt.NDArray[np.float32] | None = None
    scale_xy: tuple[float, float] = (1.0, 1.0)
    stride: int = 4
    located: LandmarkDetections | None = None
    prior_H: npt.NDArray[np.float64] | None = None
    person_xyxy: npt.NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        if (self.heat is None) != (self.reg is None):
            raise LandmarkPointError("FrameLandmarkInput: give heat and reg together (or neither)")
        if self.heat is not None and self.reg is not None and (
            self.heat.ndim != 3 or self.heat.shape[0] != len(LANDMARK_GROUPS) or self.reg.shape != (2, *self.heat.shape[1:])
        ):
            raise LandmarkPointError(
                f"FrameLandmarkInput: heat must be (G={len(LANDMARK_GROUPS)}, h, w) and reg (2, h, w); "
                f"got {self.heat.shape} and {self.reg.shape}"
            )
        if len(self.scale_xy) != 2 or min(self.scale_xy) <= 0:
            raise LandmarkPointError(f"FrameLandmarkInput: scale_xy must be (sx, sy) > 0, got {self.scale_xy}")
        if self.stride < 1:
            raise LandmarkPointError(f"FrameLandmarkInput: stride must be >= 1, got {self.stride}")


@dataclass(frozen=True)
class RefinerRecord:
    """What the refiner saw and kept of one frame (:attr:`LandmarkPointRefiner.last_records`).

    Attributes:
        first: its input points (RinkNet's, after the geometry pass).
        unchecked: its points before the geometric check (= its output without the check).
        weak: refiner peaks ≥ ``weak_threshold`` that are not refiner points (empty when off).
        fit_H: (3, 3) image→rink homography of the geometric check's fit of this frame (None
            when the check is off or found no acceptable fit).
        carried_H: (3, 3) image→rink homography carried to this frame by ``temporal_camera``
            (None when off or none is carried); carried_age: registrations since its fit.
    """

    first: LandmarkDetections
    unchecked: LandmarkDetections
    weak: LandmarkDetections
    fit_H: npt.NDArray[np.float64] | None = None
    carried_H: npt.NDArray[np.float64] | None = None
    carried_age: int = 0


class LandmarkPointRefiner:
    """Runs the shipped landmark point refiner (``models/landmarks.*``) over frames.

    Args:
        model_dir: folder with ``landmarks.json`` and ``landmarks.onnx`` (default: ``models/``);
            a missing or corrupt file raises :class:`ModelError` naming it.
        num_threads: onnxruntime intra-op threads (default 1, as RinkNet).
        config: decoding (:class:`LandmarkPointDecodeConfig`; default: the manifest's ``decode``).
        net: an in-memory torch :class:`~tasks.detection.landmark_point_model.LandmarkPointNet`
            (training, tests; skips the files).
        max_batch: crops per runtime call.
    """

    def __init__(
        self,
        model_dir: str | Path | None = None,
        num_threads: int | None = 1,
        config: LandmarkPointDecodeConfig | None = None,
        net: Any = None,
        max_batch: int = 512,
    ) -> None:
        self.runner: _OrtPoints | _TorchPoints
        self.runner, manifest, arch = second_stage_runner(
            model_dir, num_threads, "landmark points", load_point_manifest,
            lambda d: _OrtPoints(verified_point_path(d, LANDMARK_POINT_ONNX), num_threads), net, _TorchPoints,
            max_batch)
        self.max_batch = max_batch
        try:
            self.crop = int(arch["crop"])
            self.context_factor = int(arch["context_factor"])
            n_groups = int(arch["n_groups"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"landmark refiner manifest config {arch!r}: missing or invalid key ({exc})") from exc
        if n_groups != len(LANDMARK_GROUPS):
            raise ModelError(f"landmark refiner has {n_groups} groups; expected {len(LANDMARK_GROUPS)} ({LANDMARK_GROUPS})")
        self.config = config or LandmarkPointDecodeConfig(**manifest.get("decode", {}))
        self._prev_fit_H: npt.NDArray[np.float64] | None = None  # geometry_threshold's last fit
        self._temporal: Any = None  # temporal_camera's TemporalCamera (made on first use, per view)
        self._carried: npt.NDArray[np.float64] | None = None  # the camera it carried to the current frame
        #: per frame of the last :meth:`refine` call: input, unchecked points, weak peaks
        self.last_records: list[RefinerRecord] = []

    def centres(self, frame_wh: tuple[int, int], inp: FrameLandmarkInput) -> npt.NDArray[np.int64]:
        """Crop centres (C, 2) of one frame from its candidates."""
        cfg = self.config
        parts_uv = [inp.first.uv.astype(np.float64)]
        parts_s = [inp.first.score.astype(np.float64) + 1.0]  # RinkNet's points open crops first
        if inp.heat is not None and inp.reg is not None:
            uv, s = heat_candidates(inp.heat, inp.reg, inp.scale_xy, inp.stride, cfg.candidate_threshold)
            parts_uv.append(uv)
            parts_s.append(s.astype(np.float64))
        if cfg.use_located and inp.located is not None and len(inp.located):
            parts_uv.append(inp.located.uv.astype(np.float64))
            parts_s.append(np.zeros(len(inp.located)))
        px = frame_wh[0] / 1280.0
        return crop_centres(np.concatenate(parts_uv), np.concatenate(parts_s), frame_wh, cfg.cover_px * px, cfg.max_crops)

    def anchors(self, inp: FrameLandmarkInput) -> LandmarkDetections | None:
        """Points that corroborate weak refiner peaks (``config.corroborate``), or None when off."""
        cfg = self.config
        if cfg.corroborated_threshold is None:
            return None
        parts = []
        if cfg.corroborate in ("located", "both") and inp.located is not None:
            parts.append(inp.located)
        if cfg.corroborate in ("first", "both"):
            parts.append(inp.first)
        parts = [p for p in parts if len(p)]
        if not parts:
            return None
        return LandmarkDetections(
            np.concatenate([p.uv for p in parts]).astype(np.float32),
            np.concatenate([p.score for p in parts]).astype(np.float32),
            np.concatenate([np.asarray(p.group) for p in parts]),
        )

    def predict(self, fine: npt.NDArray[np.uint8], context: npt.NDArray[np.uint8]) -> PointOutputs:
        """Crops (N, c, c, 3) uint8 twice → heat (N, G, n, n), offset (N, 2, n, n), ``max_batch`` at a time."""
        c = self.crop
        for name, a in (("fine", fine), ("context", context)):
            if a.ndim != 4 or a.shape[1:] != (c, c, 3) or a.dtype != np.uint8:
                raise LandmarkPointError(f"landmark refiner {name} crops must be (N, {c}, {c}, 3) uint8; got {a.shape} {a.dtype}")
        if len(fine) != len(context):
            raise LandmarkPointError(f"landmark refiner: {len(fine)} fine crops but {len(context)} context crops")
        if len(fine) == 0:
            n = c // 2
            return np.zeros((0, len(LANDMARK_GROUPS), n, n), np.float32), np.zeros((0, 2, n, n), np.float32)
        hs, os_ = [], []
        for b0 in range(0, len(fine), self.max_batch):
            h, o = self.runner(np.ascontiguousarray(fine[b0 : b0 + self.max_batch]),
                               np.ascontiguousarray(context[b0 : b0 + self.max_batch]))
            hs.append(h)
            os_.append(o)
        return np.concatenate(hs), np.concatenate(os_)

    def refine(self, frames: Sequence[Frame], inputs: Sequence[FrameLandmarkInput]) -> list[LandmarkDetections]:
        """Refined landmark points of each frame; all crops of ``frames`` go through one runtime
        call (``max_batch`` permitting). ``frames``: the full-resolution images."""
        if len(frames) != len(inputs):
            raise LandmarkPointError(f"refine: {len(frames)} frames but {len(inputs)} landmark inputs")
        fines, ctxs, regs = [], [], []
        for f, inp in zip(frames, inputs, strict=True):
            if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
                raise LandmarkPointError(f"refine: frames must be (H, W, 3) uint8; got {f.shape} {f.dtype}")
            cen = self.centres((f.shape[1], f.shape[0]), inp)
            fi, cx, rg = extract_point_crops(f, cen, self.crop, self.context_factor)
            fines.append(fi)
            ctxs.append(cx)
            regs.append(rg)
        heat, off = self.predict(np.concatenate(fines), np.concatenate(ctxs))
        out = []
        records = []
        s = 0
        cfg = self.config
        for f, inp, rg in zip(frames, inputs, regs, strict=True):
            e = s + len(rg)
            W = f.shape[1]
            # the weak peaks, decoded once at the lower of the two thresholds that need them
            lows = [t for t in (cfg.geometry_threshold, cfg.weak_threshold) if t is not None]
            # the heat's peaks, decoded once at the lowest threshold of the decodes below
            peaks = crop_peaks(heat[s:e], off[s:e], rg, self.crop, np.minimum(cfg.group_thresholds(), min(
                [*lows, *([cfg.corroborated_threshold] if cfg.corroborated_threshold is not None else []), 1.0])),
                cfg.interior_px) if heat.dtype == np.float32 else None
            refined = decode_crops(heat[s:e], off[s:e], rg, self.crop, cfg, W, self.anchors(inp), peaks)
            merged = unchecked = merge_points(inp.first, refined, rg, cfg, W)
            allweak = self._weak(refined, heat[s:e], off[s:e], rg, W, min(lows), peaks) if lows \
                else LandmarkDetections.empty()
            fit_H = None
            carried, age = None, 0
            if cfg.geometry_threshold is not None:
                temporal = self._temporal_camera()
                if temporal is not None:
                    carried, age = temporal.step(f, inp.person_xyxy)
                self._carried = carried  # read by _geometry (the check's prior when the frame has none)
                merged = self._geometry(merged, allweak[np.flatnonzero(allweak.score >= cfg.geometry_threshold)], inp,
                                        (W, f.shape[0]))
                fit_H = self._prev_fit_H
                guide = fit_H
                if temporal is not None:
                    temporal.update(fit_H)
                    tc = temporal.config
                    if guide is None and tc.guide and carried is not None and age <= tc.guide_max_age:
                        guide = carried  # the extremes' search guide only (the check found no fit)
                if cfg.circle_extremes and guide is not None:
                    from tasks.detection import circle_extremes as ce

                    merged = ce.refine_circle_extremes(f, merged, guide,
                                                       config=ce.CircleExtremeConfig(**dict(cfg.circle_extremes_options)))
                if cfg.hash_feet and guide is not None:
                    from tasks.detection import hash_feet as hf

                    merged = hf.refine_hash_feet(f, merged, guide, config=hf.HashFootConfig(**dict(cfg.hash_feet_options)))
                if cfg.crease_apexes and guide is not None:
                    from tasks.detection import crease_apex as ca

                    merged = ca.refine_crease_apexes(f, merged, guide, config=ca.CreaseApexConfig(**dict(cfg.crease_apex_options)))
            if cfg.spot_centres:
                from tasks.detection import spot_centre as sc

                merged = sc.refine_spots(f, merged, fit_H, config=sc.SpotCentreConfig(**dict(cfg.spot_centre_options)))
            if cfg.local_extremes:
                from tasks.detection import local_extremes as le

                merged = le.refine_local_extremes(f, merged, fit_H,
                                                  config=le.LocalExtremeConfig(**dict(cfg.local_extremes_options)))
            if cfg.circle_refit and fit_H is not None:
                from tasks.detection import circle_refit as cr

                merged = cr.refine_refit_extremes(f, merged, fit_H,
                                                  config=cr.CircleRefitConfig(**dict(cfg.circle_refit_options)))
            weak = LandmarkDetections.empty() if cfg.weak_threshold is None else \
                allweak[np.flatnonzero(allweak.score >= cfg.weak_threshold)]
            records.append(RefinerRecord(inp.first, unchecked, weak, fit_H, carried, age))
            out.append(merged)
            s = e
        self.last_records = records
        return out

    def _weak(
        self, refined: LandmarkDetections, heat: npt.NDArray[np.float32], off: npt.NDArray[np.float32],
        regions: npt.NDArray[np.int64], image_w: int, threshold: float, peaks: CropPeaks | None = None,
    ) -> LandmarkDetections:
        """The refiner peaks ≥ ``threshold`` of one frame that are not (within ``nms_px`` of a
        same-group) refiner point (``peaks``: see :func:`decode_crops`)."""
        from dataclasses import replace

        cfg = self.config
        low = replace(cfg, threshold=threshold, group_threshold=(), corroborated_threshold=None)
        allp = decode_crops(heat, off, regions, self.crop, low, image_w, peaks=peaks)
        px = image_w / 1280.0
        if not len(allp) or not len(refined):
            return allp
        d = np.hypot(allp.uv[:, None, 0] - refined.uv[None, :, 0], allp.uv[:, None, 1] - refined.uv[None, :, 1])
        near = (np.asarray(allp.group)[:, None] == np.asarray(refined.group)[None, :]) & (d <= cfg.nms_px * px)
        return allp[np.flatnonzero(~near.any(axis=1))]

    def _geometry(
        self, merged: LandmarkDetections, weak: LandmarkDetections, inp: FrameLandmarkInput, image_wh: tuple[int, int],
    ) -> LandmarkDetections:
        """``merged`` after :func:`geometry_check` with the frame's weak refiner peaks ``weak``
        (≥ ``geometry_threshold``, see :meth:`_weak`). With ``temporal_camera``, the camera carried
        to this frame (``self._carried``) is the identity prior when the geometry pass gave none
        (the fit may then have ``min_inliers`` inliers and must agree with it, see
        :class:`~tasks.detection.temporal_camera.TemporalCameraConfig`)."""
        cfg = self.config
        carried = self._carried
        prior = inp.prior_H if inp.prior_H is not None else self._prev_fit_H
        # no fit of the geometry pass: the carried camera (the previous fit moved through the
        # registration, or an older one) is the prior, and the fit may have fewer inliers
        use_carried = inp.prior_H is None and carried is not None and self._temporal is not None
        fit_cfg = cfg
        if use_carried:
            from dataclasses import replace

            prior = carried
            fit_cfg = replace(cfg, geometry_min_inliers=min(cfg.geometry_min_inliers, self._temporal.config.min_inliers))
        pts, H = geometry_check(merged, weak, prior, image_wh, fit_cfg,
                                allow_cold_start=cfg.geometry_cold_start, cold_min_margin=cfg.geometry_cold_min_margin)
        if use_carried and H is not None and carried is not None:
            from tasks.detection.temporal_camera import image_disagreement_px

            # drift / identity guard: a fit that contradicts the carried camera is not trusted
            if image_disagreement_px(H, carried, merged.uv) > self._temporal.config.consistency_px * image_wh[0] / 1280.0:
                pts, H = merged, None
        self._prev_fit_H = H
        return pts

    def _temporal_camera(self) -> Any:
        """This view's :class:`~tasks.detection.temporal_camera.TemporalCamera` (``temporal_camera``;
        made on first use, after :meth:`reset` / :meth:`for_video` a fresh one), or None when off."""
        cfg = self.config
        if not cfg.temporal_camera:
            return None
        from tasks.detection.temporal_camera import TemporalCamera, TemporalCameraConfig

        tcfg = TemporalCameraConfig(**dict(cfg.temporal_camera_options))
        if self._temporal is None or self._temporal.config != tcfg:
            self._temporal = TemporalCamera(tcfg)
        return self._temporal

    def reset(self) -> None:
        """Forget the previous frame's camera fit (``geometry_threshold``; call between videos)."""
        self._prev_fit_H = None
        self._temporal = None
        self._carried = None
        self.last_records = []

    def for_video(self) -> LandmarkPointRefiner:
        """A view for one video segment: the same loaded model and config, its own
        previous-frame state (so concurrent segments do not share a camera fit)."""
        view = copy.copy(self)
        view.reset()
        return view
