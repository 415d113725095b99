"""Landmark identity resolution: grouped detector classes → named template instances.

Two routes:

* **tracking** (a previous homography is known): project every template instance into the
  image and give each detection the nearest instance of its group, if that is clearly nearer
  than the runner-up; conflicts are settled by a global assignment (Hungarian).
* **cold start** (no prior): hypothesise assignments for a few well-spread quadruples of
  detections, keep those that preserve orientation (the camera sees the ice from above, so no
  mirror image) and whose decomposed camera satisfies the broadcast prior (near side, above
  the ice, level horizon), and score each hypothesis by how many of *all* detections it
  explains. A hypothesis that does not clearly beat a different runner-up is left out.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from tasks.detection.types import LandmarkDetections
from tasks.homography.geometry import (
    apply_h_w,
    decompose_batch,
    fit_h4_batch,
    orientation_area,
    orientation_sign,
    plausible_batch,
)
from tasks.homography.types import CameraPrior, LocalisationError
from tasks.rink import LANDMARK_GROUPS, Landmark, RinkTemplate, landmarks

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class IdentityConfig:
    """Tuning of identity resolution (pixel values are for a 1280-px-wide image, scaled).

    Attributes:
        gate_px: max distance between a detection and its projected instance (tracking).
        ambiguity_ratio: the runner-up instance must be this much farther than the nearest.
        score_px: inlier distance when scoring cold-start hypotheses.
        max_quads: detection quadruples tried at cold start.
        max_hypotheses: instance assignments enumerated per quadruple (larger ones are skipped).
        max_total_hypotheses: budget over all quadruples of one cold start (bounds its time).
        min_margin: a cold-start winner must explain this many more detections than any
            different runner-up, else the frame is left unresolved.
        min_explained: ... and at least this share of all detections.
        min_support: ... and this many beyond the 4 points that made it.
    """

    gate_px: float = 40.0
    ambiguity_ratio: float = 1.6
    score_px: float = 12.0
    max_quads: int = 40
    max_hypotheses: int = 300_000
    max_total_hypotheses: int = 1_000_000
    min_margin: float = 1.0
    min_explained: float = 0.45
    min_support: float = 0.8

    def __post_init__(self) -> None:
        if not (self.gate_px > 0 and self.score_px > 0 and self.ambiguity_ratio >= 1):
            raise LocalisationError(f"IdentityConfig: gate_px, score_px > 0 and ambiguity_ratio >= 1 required, got {self}")
        if self.max_quads < 1 or self.max_hypotheses < 1 or self.min_margin < 0:
            raise LocalisationError(f"IdentityConfig: max_quads, max_hypotheses >= 1 and min_margin >= 0 required, got {self}")


@dataclass(frozen=True)
class Catalogue:
    """Template landmarks indexed by group (cached per rink)."""

    names: tuple[str, ...]
    xy: FloatArray  # (L, 2)
    group_of: tuple[str, ...]
    by_group: dict[str, npt.NDArray[np.intp]]
    index: dict[str, int]


_CATALOGUES: dict[RinkTemplate, Catalogue] = {}


def catalogue(rink: RinkTemplate) -> Catalogue:
    """The landmark catalogue of ``rink``."""
    cat = _CATALOGUES.get(rink)
    if cat is None:
        lms: list[Landmark] = landmarks(rink)
        by_group = {g: np.array([i for i, lm in enumerate(lms) if lm.group == g], dtype=np.intp) for g in LANDMARK_GROUPS}
        cat = Catalogue(
            names=tuple(lm.name for lm in lms),
            xy=np.array([[lm.x_m, lm.y_m] for lm in lms], dtype=np.float64),
            group_of=tuple(lm.group for lm in lms),
            by_group=by_group,
            index={lm.name: i for i, lm in enumerate(lms)},
        )
        _CATALOGUES[rink] = cat
    return cat


def candidate_lists(dets: LandmarkDetections, cat: Catalogue) -> list[npt.NDArray[np.intp]]:
    """Per detection, the catalogue indices it may be (its name if given, else its group)."""
    out: list[npt.NDArray[np.intp]] = []
    for g, n in zip(dets.group.tolist(), dets.name.tolist(), strict=True):
        if n:
            if n not in cat.index:
                raise LocalisationError(f"landmark name {n!r} is not in the rink template; known: {len(cat.names)} names")
            if cat.group_of[cat.index[n]] != g:
                raise LocalisationError(f"landmark {n!r} belongs to group {cat.group_of[cat.index[n]]!r}, detection says {g!r}")
            out.append(np.array([cat.index[n]], dtype=np.intp))
        else:
            if g not in cat.by_group:
                raise LocalisationError(f"landmark group {g!r} unknown; valid: {list(LANDMARK_GROUPS)}")
            out.append(cat.by_group[g])
    return out


def _nearest_assignment(
    uv: FloatArray, cands: list[npt.NDArray[np.intp]], proj: FloatArray, front: npt.NDArray[np.bool_], gate: float, ratio: float
) -> npt.NDArray[np.intp]:
    """Catalogue index per detection (−1 = unresolved) from projected instances ``proj`` (L, 2)."""
    n = len(uv)
    L = len(proj)
    big = 1e9
    cost = np.full((n, L), big)
    for i, c in enumerate(cands):
        c = c[front[c]]
        if len(c) == 0:
            continue
        d = np.linalg.norm(proj[c] - uv[i], axis=1)
        order = np.argsort(d)
        if d[order[0]] > gate:
            continue
        if len(order) > 1 and d[order[1]] < ratio * d[order[0]] + 0.25 * gate:
            continue  # ambiguous between two instances: leave out
        cost[i, c[order[0]]] = d[order[0]]
    out = np.full(n, -1, dtype=np.intp)
    rows = np.flatnonzero((cost < big).any(axis=1))
    if len(rows) == 0:
        return out
    r, c = linear_sum_assignment(cost[rows])
    good = cost[rows[r], c] < big
    out[rows[r[good]]] = c[good]
    return out


def assign_with_prior(
    dets: LandmarkDetections, rink: RinkTemplate, H_i2r: npt.ArrayLike, config: IdentityConfig, image_w: int
) -> npt.NDArray[np.intp]:
    """(N,) catalogue index per detection (−1 = unresolved) using a prior image→rink homography."""
    cat = catalogue(rink)
    if len(dets) == 0:
        return np.zeros(0, dtype=np.intp)
    H = np.asarray(H_i2r, dtype=np.float64)
    try:
        Hr2i = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.full(len(dets), -1, dtype=np.intp)
    proj, w = apply_h_w(Hr2i, cat.xy)
    # instances in front of the camera have the same sign of w as the image→rink mapping gives
    _, w_img = apply_h_w(H, dets.uv.astype(np.float64))
    s = np.sign(np.median(w_img)) if len(w_img) else 1.0
    front = (w * s > 0) & np.isfinite(proj).all(axis=1)
    scale = image_w / 1280.0
    return _nearest_assignment(
        dets.uv.astype(np.float64), candidate_lists(dets, cat), proj, front, config.gate_px * scale, config.ambiguity_ratio
    )


@dataclass(frozen=True)
class ColdStartResult:
    """Outcome of a cold-start search."""

    assignment: npt.NDArray[np.intp]  # (N,) catalogue index or −1
    H_i2r: FloatArray | None
    score: float
    runner_up: float
    reason: str


def _score_hypotheses(
    H_r2i: FloatArray, uv: FloatArray, cands: list[npt.NDArray[np.intp]], cat_xy: FloatArray, tau: float
) -> FloatArray:
    """(B,) soft inlier count of all detections under each rink→image hypothesis."""
    B = len(H_r2i)
    L = len(cat_xy)
    ph = np.concatenate([cat_xy, np.ones((L, 1))], axis=1)  # (L, 3)
    proj = np.einsum("bij,lj->bli", H_r2i, ph)  # (B, L, 3)
    w = proj[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        puv = proj[..., :2] / w[..., None]
    puv[~(w > 0)] = np.inf
    score = np.zeros(B)
    for i, c in enumerate(cands):
        d = np.linalg.norm(puv[:, c, :] - uv[i], axis=2).min(axis=1)  # (B,)
        score += np.clip(1.0 - (d / tau) ** 2, 0.0, 1.0)
    return score


_BATCH = 40_000


def loosened(prior: CameraPrior) -> CameraPrior:
    """The prior widened for screening exact 4-point hypotheses, whose decomposition is noisy
    in zoomed views (the final fit is checked against the strict prior), without the aim
    check."""
    # the aim check (Round 10) is for final fits only: screening with it would remove
    # runner-up hypotheses and so weaken the cold start's ambiguity test
    return dataclasses.replace(
        prior,
        aim_margin_m=None,
        max_abs_roll_rad=max(prior.max_abs_roll_rad, 0.35),
        max_ortho_err=max(prior.max_ortho_err, 0.8),
        focal_range_w=(prior.focal_range_w[0] / 2, prior.focal_range_w[1] * 2),
        z_range_m=(prior.z_range_m[0] / 2, prior.z_range_m[1] * 1.5),
        tilt_range_rad=(prior.tilt_range_rad[0] / 2, min(prior.tilt_range_rad[1] * 1.1, 1.55)),
    )


def _instance_grids(lists: list[npt.NDArray[np.intp]], batch: int) -> Iterator[npt.NDArray[np.intp]]:
    """All 4-tuples of distinct catalogue indices from the candidate lists, in (B, 4) batches."""
    a, b, c, d = lists
    # enumerate the first index in slices so that each batch stays below ``batch`` rows
    per_first = len(b) * len(c) * len(d)
    step = max(1, batch // max(per_first, 1))
    for start in range(0, len(a), step):
        g = np.stack(np.meshgrid(a[start : start + step], b, c, d, indexing="ij"), axis=-1).reshape(-1, 4)
        distinct = np.ones(len(g), dtype=bool)
        for i, j in itertools.combinations(range(4), 2):
            distinct &= g[:, i] != g[:, j]
        if distinct.any():
            yield g[distinct]


def _plausible_hypotheses(
    grids: npt.NDArray[np.intp], U: FloatArray, cat_xy: FloatArray, rink: RinkTemplate,
    image_wh: tuple[int, int], prior: CameraPrior,
) -> FloatArray:
    """(K, 3, 3) rink→image homographies of the instance 4-tuples that survive the checks."""
    X = cat_xy[grids]  # (B, 4, 2)
    Ui = U * [1.0, -1.0]  # image with v up: same orientation as rink (x right, y far)
    ok = np.ones(len(grids), dtype=bool)
    for a, b, c in itertools.combinations(range(4), 3):
        ok &= orientation_sign(X[:, a], X[:, b], X[:, c]) == orientation_sign(Ui[a], Ui[b], Ui[c])
    X = X[ok]
    if len(X) == 0:
        return np.zeros((0, 3, 3))
    H_r2i, solvable = fit_h4_batch(X, np.broadcast_to(U, X.shape))
    H_r2i, X = H_r2i[solvable], X[solvable]
    if len(H_r2i) == 0:
        return np.zeros((0, 3, 3))
    params = decompose_batch(H_r2i, image_wh, X.mean(axis=1))
    return H_r2i[plausible_batch(params, rink, loosened(prior), image_wh[0])]


_REFINE_TOP = 6


def _refine_hypothesis(
    H_r2i: FloatArray, score: float, dets: LandmarkDetections, uv: FloatArray, cands: list[npt.NDArray[np.intp]],
    cat_xy: FloatArray, rink: RinkTemplate, image_wh: tuple[int, int], prior: CameraPrior, config: IdentityConfig,
    tau: float,
) -> tuple[FloatArray, float]:
    """Re-assign all detections under a hypothesis and refit (twice); keep it if it scores higher."""
    W = image_wh[0]
    loose = IdentityConfig(gate_px=config.score_px * 3.0, ambiguity_ratio=config.ambiguity_ratio)
    best_H, best_s = H_r2i, score
    H = H_r2i
    for _ in range(2):
        assignment = assign_with_prior(dets, rink, np.linalg.inv(H), loose, W)
        sel = np.flatnonzero(assignment >= 0)
        if len(sel) < 5:
            break
        Hcv, _ = cv2.findHomography(cat_xy[assignment[sel]], uv[sel], cv2.RANSAC, tau * 0.5)
        if Hcv is None or not np.isfinite(Hcv).all():
            break
        Hn = np.asarray(Hcv, dtype=np.float64)
        params = decompose_batch(Hn[None], image_wh, cat_xy[assignment[sel]].mean(axis=0)[None])
        if not plausible_batch(params, rink, loosened(prior), W)[0]:
            break
        sn = float(_score_hypotheses(Hn[None], uv, cands, cat_xy, tau)[0])
        H = Hn
        if sn > best_s:
            best_H, best_s = Hn, sn
    return best_H, best_s


def cold_start(
    dets: LandmarkDetections, rink: RinkTemplate, image_wh: tuple[int, int], prior: CameraPrior, config: IdentityConfig
) -> ColdStartResult:
    """Resolve identities without a prior homography (see module docstring)."""
    cat = catalogue(rink)
    n = len(dets)
    none = np.full(n, -1, dtype=np.intp)
    if n < 4:
        return ColdStartResult(none, None, 0.0, 0.0, f"cold start needs >= 4 landmarks, got {n}")
    uv = dets.uv.astype(np.float64)
    cands = candidate_lists(dets, cat)
    W = image_wh[0]
    tau = max(config.score_px * W / 1280.0, 8.0)
    # quadruples of detections: few candidates, well spread, high score
    mult = np.array([len(c) for c in cands], dtype=float)
    order = np.lexsort((-dets.score, mult))[:12]  # rare groups first, then confident
    quads: list[tuple[float, tuple[int, ...]]] = []
    for q4 in itertools.combinations(order.tolist(), 4):
        q: tuple[int, ...] = tuple(q4)
        pts = uv[list(q)]
        tri = [abs(float(orientation_area(pts[a], pts[b], pts[c]))) / 2 for a, b, c in itertools.combinations(range(4), 3)]
        min_area = min(tri) / (W * W)
        if min_area < 2e-4:
            continue
        n_hyp = math.prod(len(cands[i]) for i in q)
        if n_hyp > config.max_hypotheses:
            continue
        quads.append((math.log(n_hyp) - 2.0 * math.log(min_area), q))
    quads.sort()
    all_H: list[FloatArray] = []
    all_s: list[FloatArray] = []
    spent = 0
    for n_done, (_, q) in enumerate(quads[: config.max_quads], start=1):
        spent += math.prod(len(cands[i]) for i in q)
        if spent > config.max_total_hypotheses and n_done > 1:
            break
        U = uv[list(q)]
        for grids in _instance_grids([cands[i] for i in q], _BATCH):
            Hk = _plausible_hypotheses(grids, U, cat.xy, rink, image_wh, prior)
            if len(Hk):
                all_H.append(Hk)
                all_s.append(_score_hypotheses(Hk, uv, cands, cat.xy, tau))
        if all_s and n_done >= 3 and max(float(s.max()) for s in all_s) >= max(6.0, 0.8 * n):
            break  # a hypothesis already explains nearly everything
    if not all_H:
        return ColdStartResult(none, None, 0.0, 0.0, "no plausible camera hypothesis")
    Hs = np.concatenate(all_H)
    ss = np.concatenate(all_s)
    # the image point (centre, lower half) on the ice under each hypothesis: tells poses apart
    probe = np.array([image_wh[0] / 2.0, image_wh[1] * 0.75, 1.0])
    g = np.linalg.pinv(Hs) @ probe
    with np.errstate(divide="ignore", invalid="ignore"):
        gxy = g[:, :2] / g[:, 2:3]
    # refine the best few distinct hypotheses (exact 4-point fits extrapolate noise badly)
    picked: list[int] = []
    for k in np.argsort(-ss).tolist():
        if len(picked) >= _REFINE_TOP:
            break
        if all(not (np.linalg.norm(gxy[k] - gxy[j]) < 2.0) for j in picked):
            picked.append(k)
    refined: list[tuple[float, FloatArray, FloatArray]] = []
    for k in picked:
        Hr, sc = _refine_hypothesis(Hs[k], float(ss[k]), dets, uv, cands, cat.xy, rink, image_wh, prior, config, tau)
        gk = np.linalg.pinv(Hr) @ probe
        refined.append((sc, Hr, gk[:2] / gk[2]))
    refined.sort(key=lambda r: -r[0])
    best_score, best_H, best_g = refined[0]
    others = [r[0] for r in refined[1:] if not (np.linalg.norm(r[2] - best_g) < 2.0)]
    runner = max(others) if others else 0.0
    # a 4-point hypothesis always explains its own 4 points: demand support beyond them
    if best_score < max(4.0 + config.min_support, config.min_explained * n) - 1e-9:
        return ColdStartResult(
            none, None, best_score, runner, f"no hypothesis explains enough landmarks: best {best_score:.1f} of {n}"
        )
    if best_score - runner < config.min_margin:
        return ColdStartResult(
            none, None, best_score, runner, f"ambiguous cold start: best explains {best_score:.1f}, runner-up {runner:.1f}"
        )
    H_i2r = np.asarray(np.linalg.inv(best_H), dtype=np.float64)
    H_i2r /= H_i2r[2, 2]
    assignment = assign_with_prior(dets, rink, H_i2r, IdentityConfig(gate_px=config.score_px * 1.5, ambiguity_ratio=config.ambiguity_ratio), W)
    return ColdStartResult(assignment, H_i2r, best_score, runner, "")
