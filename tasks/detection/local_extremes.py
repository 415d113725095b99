"""Camera-free faceoff-circle extremes from the circle's own paint (Round 13, issue 3).

The extremes step (:mod:`tasks.detection.circle_extremes`) needs the frame's camera fit for three
things: the identity of each extreme, the arc's search guide and the vanishing point of the rink
axis the extreme's tangent is parallel to. In zoomed-in frames the check often has no fit
(docs/benchmarks/detection.md, Round 12 §1: 132 of 254 zoom misses), and there the step cannot act.
A single faceoff circle carries enough of its own geometry to replace the fit locally:

1. *centre*: the faceoff spot's centre, measured camera-free on the red disc
   (:func:`tasks.detection.spot_centre.measure_spot`); the disc's moment ellipse, scaled by the
   ratio of the circle's radius to the spot's (15 on an NHL rink), predicts the circle's image;
2. *conic*: the painted circle's ridge (:func:`tasks.detection.circle_extremes.ridge_offsets`),
   first along rays from the spot around that prediction, then along the normals of the first
   ellipse, fitted by a robust direct least-squares ellipse (``cv2.fitEllipseDirect``);
3. *local homography up to a rotation*: the image of a circle and the image of its centre fix the
   circle-to-image homography up to a rotation about the centre (the polar of the centre's image
   is the vanishing line; sending it to infinity and the ellipse to the unit circle rectifies the
   plane, :func:`rectify`);
4. *rotation*: the refiner's own ``circle_point`` detections on the fitted arc (hash-mark feet and
   extremes, whose angles on the circle are known from :mod:`tasks.rink`) vote for the rotation
   (:func:`rotation_from_points`; each vote weighs its peak's score: the feet are strong peaks,
   the stray weak peaks along an arc agree with wrong rotations by chance); the pattern of the eight points is symmetric under the circle's
   reflections, so the four extremes' *set* is fixed even though their names are not;
5. *extremes*: the local homography is handed to :func:`circle_extremes.measure_extreme`
   unchanged (the guide, the stroke width and the vanishing points are the local ones); the
   detection nearest each extreme's projection is moved onto the measured point, or the point is
   added when there is none (:func:`refine_local_extremes`).

What is measured and what is borrowed: the centre, the arc, and the rotation all come from the
paint and the refiner's peaks of this frame; nothing comes from another frame or from a fit.
By default the step acts only in frames with no camera fit (``only_no_fit``), and only on circles
at least ``min_radius_px`` in the image. All pixel settings are at the 1280-px-wide scale.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.circle_extremes import (
    CircleExtreme,
    CircleExtremeConfig,
    _apply,
    circle_extremes,
    circle_radius_px,
    measure_extreme,
    ridge_offsets,
    rink_to_image,
    with_added_circle_points,
)
from tasks.detection.spot_centre import SpotCentreConfig, _ellipse_distance, measure_spot
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LocalExtremeConfig:
    """Settings of :func:`refine_local_extremes` (px at 1280 px wide).

    Attributes:
        only_no_fit: act only in frames where the check has no camera fit.
        spot_min_score: ``faceoff_spot`` detections below this score are not used as centres.
        rays: rays from the spot for the first arc search.
        search_share: the first search covers ± this share of the predicted radius along each ray.
        min_contrast: least height of the red ridge above its profile's minimum (``R − G``).
        refine_search_px: the second search, along the first ellipse's normals, ± this far.
        outlier_px: arc points farther than this (or 3 robust σ) from the ellipse are dropped.
        min_points: fewest arc points kept for the ellipse.
        min_span_deg: the kept arc points must span at least this angle seen from the spot.
        max_rms_px: the kept points' RMS distance from the ellipse must not exceed this.
        max_size_ratio: the ellipse's mean radius must be within this factor of the prediction.
        min_radius_px: circles smaller in the image are left alone (wide views have a fit).
        rot_min_score: ``circle_point`` detections below this score do not vote for the rotation.
        rot_arc_px: detections farther than this from the fitted ellipse do not vote.
        rot_tol_px: a vote agrees with a rotation when it lies this close (along the arc) to a
            template point rotated by it.
        min_rot_points: fewest agreeing votes for a rotation.
        min_rot_margin: the best rotation must have this much more support than any other one
            (the 180° twin aside): votes, or the votes' scores with ``rot_weighted``.
        rot_weighted: a vote counts its peak's score (the hash feet are the refiner's strong
            peaks; stray weak peaks along the arc agree with wrong rotations by chance).
        min_side: ``CircleExtremeConfig.min_side`` of the extreme's measurement (the arc may leave
            the frame on one side).
        max_shift_px: ``CircleExtremeConfig.max_shift_px`` (measured point vs local projection).
        match_px: a detection farther than this from the extreme's projection is not that extreme.
        max_move_px: a detection is moved only when the measured extreme is this close to it.
        add: an extreme with no detection gets the measured point (score ``add_score``).
        add_score: see ``add``.
        fit_disagree_px: with ``only_no_fit`` False, in a frame with a fit a circle is measured
            only when the fit's projections of the extremes lie farther than this from the local
            homography's (median over the circle's extremes in the image): where the two agree, the
            fit's own extremes step has measured them. None: every circle.
    """

    only_no_fit: bool = True
    spot_min_score: float = 0.0
    rays: int = 180
    search_share: float = 0.3
    min_contrast: float = 20.0
    refine_search_px: float = 6.0
    outlier_px: float = 1.0
    min_points: int = 40
    min_span_deg: float = 90.0
    max_rms_px: float = 0.8
    max_size_ratio: float = 1.35
    min_radius_px: float = 110.0
    rot_min_score: float = 0.1
    rot_arc_px: float = 2.0
    rot_tol_px: float = 1.5
    min_rot_points: int = 2
    min_rot_margin: float = 0.3
    rot_weighted: bool = True
    min_side: float = 0.15
    max_shift_px: float = 10.0
    match_px: float = 10.0
    max_move_px: float = 12.0
    add: bool = True
    add_score: float = 0.3
    fit_disagree_px: float | None = None

    def __post_init__(self) -> None:
        for name in ("search_share", "refine_search_px", "outlier_px", "max_rms_px", "rot_arc_px", "rot_tol_px",
                     "max_shift_px", "match_px", "max_move_px"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        for name in ("spot_min_score", "min_contrast", "min_span_deg", "min_radius_px", "rot_min_score"):
            if not getattr(self, name) >= 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number >= 0")
        if not self.max_size_ratio >= 1.0:
            raise InvalidArgumentError("max_size_ratio", self.max_size_ratio, "a number >= 1")
        if self.rays < 16:
            raise InvalidArgumentError("rays", self.rays, "an integer >= 16")
        if self.min_points < 6:
            raise InvalidArgumentError("min_points", self.min_points, "an integer >= 6")
        if self.min_rot_points < 1 or self.min_rot_margin < 0:
            raise InvalidArgumentError("min_rot_points/min_rot_margin", (self.min_rot_points, self.min_rot_margin),
                                       "integers >= 1 / >= 0")
        if not 0.0 <= self.min_side <= 1.0:
            raise InvalidArgumentError("min_side", self.min_side, "a share in [0, 1]")
        if not 0.0 < self.add_score < 1.0:
            raise InvalidArgumentError("add_score", self.add_score, "a number in (0, 1)")
        if self.fit_disagree_px is not None and not self.fit_disagree_px >= 0:
            raise InvalidArgumentError("fit_disagree_px", self.fit_disagree_px, "None or a number >= 0")


def ellipse_conic(ell: tuple[Sequence[float], Sequence[float], float]) -> FloatArray:
    """The (3, 3) symmetric conic matrix (x^T C x = 0 on the outline, < 0 inside) of a
    ``cv2.fitEllipse`` rotated rectangle ``((cx, cy), (width, height), angle_deg)``."""
    (cx, cy), (w, h), ang = ell
    a, b = 0.5 * w, 0.5 * h
    t = math.radians(ang)
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    Q = R @ np.diag([1.0 / a**2, 1.0 / b**2]) @ R.T
    c = np.array([cx, cy])
    C = np.zeros((3, 3))
    C[:2, :2] = Q
    C[:2, 2] = C[2, :2] = -Q @ c
    C[2, 2] = float(c @ Q @ c) - 1.0
    return C


def rectify(C: npt.ArrayLike, centre_uv: npt.ArrayLike) -> FloatArray | None:
    """(3, 3) image → plane homography K that maps the conic ``C`` (an ellipse, the image of a
    circle) onto the unit circle and ``centre_uv`` (the image of the circle's centre, inside it)
    onto the origin: the rink circle's plane up to a rotation (and reflection) about its centre.
    None when the point is not inside the conic or the result is degenerate."""
    Cm = np.asarray(C, np.float64)
    s = np.asarray(centre_uv, np.float64).reshape(2)
    sh = np.array([s[0], s[1], 1.0])
    if not float(sh @ Cm @ sh) < 0:
        return None
    # normalise: the centre at the origin, unit ≈ the ellipse's size
    scale = float(np.sqrt(np.abs(np.linalg.det(Cm[:2, :2])))) ** -0.5
    N = np.array([[1.0 / scale, 0.0, -s[0] / scale], [0.0, 1.0 / scale, -s[1] / scale], [0.0, 0.0, 1.0]])
    Ni = np.linalg.inv(N)
    C1 = Ni.T @ Cm @ Ni
    # the polar of the centre (the vanishing line) sent to infinity; the origin stays put
    if C1[2, 2] == 0:
        return None
    P = np.eye(3)
    P[2] = C1[:, 2] / C1[2, 2]
    try:
        Pi = np.linalg.inv(P)
    except np.linalg.LinAlgError:
        return None
    C2 = Pi.T @ C1 @ Pi
    if not C2[2, 2] < 0:
        return None
    M = C2[:2, :2] / -C2[2, 2]
    M = 0.5 * (M + M.T)
    ev, V = np.linalg.eigh(M)
    if not (ev > 0).all():
        return None
    A = np.eye(3)
    A[:2, :2] = V @ np.diag(np.sqrt(ev)) @ V.T
    K = A @ P @ N
    return K if np.isfinite(K).all() else None


def local_homography(K: FloatArray, theta: float, centre_xy: tuple[float, float], radius_m: float) -> FloatArray | None:
    """(3, 3) rink → image homography of one circle from its rectification ``K``
    (:func:`rectify`) and the rotation ``theta`` (rad) of the rectified frame in the rink; w > 0
    at the circle's centre. None when singular."""
    c, s = math.cos(theta), math.sin(theta)
    Mr = np.array([[radius_m * c, -radius_m * s, centre_xy[0]], [radius_m * s, radius_m * c, centre_xy[1]], [0.0, 0.0, 1.0]])
    try:
        G = np.linalg.inv(Mr @ K)
    except np.linalg.LinAlgError:
        return None
    w = (G @ np.array([centre_xy[0], centre_xy[1], 1.0]))[2]
    if not np.isfinite(G).all() or w == 0:
        return None
    return np.asarray(G if w > 0 else -G, np.float64)


def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray((a + math.pi) % (2 * math.pi) - math.pi, np.float64)


def rotation_from_points(phi: npt.ArrayLike, template: npt.ArrayLike, tol: npt.ArrayLike,
                         min_points: int = 2, min_margin: float = 1.0, weights: npt.ArrayLike | None = None) -> float | None:
    """The rotation θ (rad) with ``template`` angle ≈ ``phi`` + θ for the most points: each
    observed angle (N,) votes θ = template_j − phi_i for every template angle; a vote agrees with
    θ when some rotated template angle lies within its ``tol`` (N,) rad. θ and θ + π are the same
    hypothesis (the circle's point pattern is symmetric under a half turn). Returns the least-
    squares θ over the best hypothesis's agreeing points, or None when it has fewer than
    ``min_points`` votes or less than ``min_margin`` more support than any other hypothesis
    (support: the agreeing votes' ``weights`` (N,), e.g. the peaks' scores; None: 1 each)."""
    ph = np.asarray(phi, np.float64).reshape(-1)
    tp = np.asarray(template, np.float64).reshape(-1)
    tl = np.broadcast_to(np.asarray(tol, np.float64), ph.shape)
    wt = np.ones(len(ph)) if weights is None else np.broadcast_to(np.asarray(weights, np.float64), ph.shape)
    if len(ph) < min_points or len(tp) == 0:
        return None
    cand = _wrap((tp[None, :] - ph[:, None]).reshape(-1))

    def support(th: float) -> tuple[float, int, FloatArray]:
        r = _wrap(tp[None, :] - ph[:, None] - th)  # (N, T)
        j = np.argmin(np.abs(r), axis=1)
        rr = r[np.arange(len(ph)), j]
        agree = np.abs(rr) <= tl
        return float(wt[agree].sum()), int(agree.sum()), rr

    sup = [support(float(t)) for t in cand]
    scores = np.array([x[0] for x in sup])
    order = np.argsort(-scores, kind="stable")
    best = float(cand[order[0]])
    if sup[order[0]][1] < min_points:
        return None
    tmin = float(tl.min()) if len(tl) else 0.0
    runner = 0.0
    for k in order[1:]:
        d = abs(float(_wrap(np.array([cand[k] - best]))[0]))
        if min(d, abs(math.pi - d)) > 2.0 * tmin:
            runner = float(scores[k])
            break
    if float(scores[order[0]]) - runner < min_margin - 1e-9:
        return None
    _, _, rr = support(best)
    ok = np.abs(rr) <= tl
    return float(_wrap(np.array([best + float(np.mean(rr[ok]))]))[0])


def _spot_shape(image_bgr: npt.NDArray[np.uint8], uv: FloatArray, config: SpotCentreConfig) -> FloatArray | None:
    """(2, 2) matrix S with the disc's outline ≈ {uv + S (cos t, sin t)}: the red component's
    moment ellipse around the measured spot centre ``uv`` (a uniform ellipse's second moments are
    a²/4 along its axes). None when there is no such component."""
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    half = config.window_px * px
    u0, v0 = float(uv[0]), float(uv[1])
    x0, x1 = max(0, math.floor(u0 - half)), min(Ww, math.ceil(u0 + half) + 1)
    y0, y1 = max(0, math.floor(v0 - half)), min(Hh, math.ceil(v0 + half) + 1)
    crop = image_bgr[y0:y1, x0:x1].astype(np.float32)
    if crop.shape[0] < 5 or crop.shape[1] < 5:
        return None
    resp = crop[:, :, 2] - crop[:, :, 1]
    sm = cv2.GaussianBlur(resp, (0, 0), 1.0)
    cu, cv = u0 - x0 - 0.5, v0 - y0 - 0.5
    rr, cc = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
    near = (cc - cu) ** 2 + (rr - cv) ** 2 <= (config.seed_px * px) ** 2
    if not near.any():
        return None
    level = 0.5 * (float(sm[near].max()) + float(np.median(resp)))
    mask = (resp > level).astype(np.uint8)
    _, lab, _, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    labs = lab[near & (mask > 0)]
    if len(labs) == 0:
        return None
    ys, xs = np.nonzero(lab == int(np.bincount(labs).argmax()))
    if len(xs) < 6:
        return None
    cov = np.cov(np.vstack([xs, ys]).astype(np.float64))
    ev, V = np.linalg.eigh(cov)
    if not (ev > 0).all():
        return None
    return np.asarray(V @ np.diag(2.0 * np.sqrt(ev)), np.float64)


def fit_circle_image(
    image_bgr: npt.NDArray[np.uint8], spot_uv: FloatArray, spot_S: FloatArray, ratio: float, stroke_share: float,
    config: LocalExtremeConfig = LocalExtremeConfig(),
) -> tuple[tuple[tuple[float, float], tuple[float, float], float], FloatArray] | None:
    """The painted circle's image around a measured spot: ``(ellipse, kept arc points (N, 2))``,
    the ellipse as ``cv2.fitEllipse`` returns it, or None when the arc is not measured well
    enough. ``spot_S``: the spot disc's shape (:func:`_spot_shape`); ``ratio``: circle radius /
    spot radius; ``stroke_share``: the painted stroke's width / the circle's radius."""
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    ang = np.linspace(0.0, 2 * math.pi, config.rays, endpoint=False)
    vec = ratio * (spot_S @ np.vstack([np.cos(ang), np.sin(ang)])).T  # (R, 2) predicted offsets
    dist = np.hypot(vec[:, 0], vec[:, 1])
    pred_r = float(dist.mean())
    if pred_r < 0.75 * config.min_radius_px * px:
        return None  # a small circle (its final size gate is min_radius_px)
    dirs = vec / dist[:, None]
    guide = spot_uv[None, :] + vec
    inside = (guide[:, 0] >= 0) & (guide[:, 0] < Ww) & (guide[:, 1] >= 0) & (guide[:, 1] < Hh)
    max_w = 2.0 * stroke_share * pred_r + 3.0 * px
    off = np.full(len(ang), np.nan)
    # the search length differs with the predicted radius: rays in bins of ±7 % length, one search each
    search = config.search_share * dist
    bins = np.round(np.log(np.maximum(search, 1e-6)) / math.log(1.15)).astype(np.int64)
    for b in np.unique(bins[inside]):
        sel = np.flatnonzero(inside & (bins == b))
        off[sel] = ridge_offsets(image_bgr, guide[sel], dirs[sel], float(search[sel].max()), config.min_contrast, max_w)
    ok = np.isfinite(off)
    if ok.sum() < max(6, config.min_points // 4):
        return None
    pts = guide[ok] + dirs[ok] * off[ok, None]
    fit = _robust_ellipse(pts, config.outlier_px * px, max(6, config.min_points // 4))
    if fit is None:
        return None
    ell, _ = fit
    # second pass: along the first ellipse's normals, every ~2 px of its outline
    (ecx, ecy), (ew, eh), ea = ell
    n = int(np.clip(math.pi * (ew + eh) / (2.0 * px), 64, 1440))
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ca, sa = math.cos(math.radians(ea)), math.sin(math.radians(ea))
    lx, ly = 0.5 * ew * np.cos(t), 0.5 * eh * np.sin(t)
    g2 = np.column_stack([ecx + ca * lx - sa * ly, ecy + sa * lx + ca * ly])
    dx, dy = -0.5 * ew * np.sin(t), 0.5 * eh * np.cos(t)
    tang = np.column_stack([ca * dx - sa * dy, sa * dx + ca * dy])
    tang /= np.hypot(tang[:, 0], tang[:, 1])[:, None]
    nrm = np.column_stack([tang[:, 1], -tang[:, 0]])
    ins = (g2[:, 0] >= 0) & (g2[:, 0] < Ww) & (g2[:, 1] >= 0) & (g2[:, 1] < Hh)
    if ins.sum() < config.min_points:
        return None
    o2 = np.full(n, np.nan)
    o2[ins] = ridge_offsets(image_bgr, g2[ins], nrm[ins], config.refine_search_px * px, config.min_contrast, max_w)
    ok2 = np.isfinite(o2)
    if ok2.sum() < config.min_points:
        return None
    pts2 = g2[ok2] + nrm[ok2] * o2[ok2, None]
    fit2 = _robust_ellipse(pts2, config.outlier_px * px, config.min_points)
    if fit2 is None:
        return None
    ell2, keep2 = fit2
    kept = pts2[keep2]
    d = _ellipse_distance(kept, ell2)
    if float(np.sqrt(np.mean(d**2))) > config.max_rms_px * px:
        return None
    # span of the kept points seen from the spot (largest angular gap)
    a = np.sort(np.arctan2(kept[:, 1] - spot_uv[1], kept[:, 0] - spot_uv[0]))
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * math.pi]))
    if 2 * math.pi - float(gaps.max()) < math.radians(config.min_span_deg):
        return None
    r_e = 0.25 * (ell2[1][0] + ell2[1][1])
    if not 1.0 / config.max_size_ratio <= r_e / pred_r <= config.max_size_ratio:
        return None
    return ell2, kept


def _robust_ellipse(pts: FloatArray, outlier: float, min_points: int,
                    ) -> tuple[tuple[tuple[float, float], tuple[float, float], float], npt.NDArray[np.bool_]] | None:
    """Direct least-squares ellipse through ``pts`` (N, 2) refitted without the points farther
    than max(``outlier``, 3 robust σ); (ellipse, kept mask) or None."""
    keep = np.ones(len(pts), bool)
    ell = None
    for _ in range(6):
        if keep.sum() < min_points:
            return None
        e = cv2.fitEllipseDirect(pts[keep].astype(np.float32))
        if not all(np.isfinite(x) for x in (*e[0], *e[1])) or min(e[1]) <= 0:
            return None
        ell = ((float(e[0][0]), float(e[0][1])), (float(e[1][0]), float(e[1][1])), float(e[2]))
        d = _ellipse_distance(pts, ell)
        tol = max(outlier, 3.0 * 1.4826 * float(np.median(d[keep])))
        new = d <= tol
        if (new == keep).all():
            break
        keep = new
    if ell is None or keep.sum() < min_points:
        return None
    return ell, keep


@dataclass(frozen=True)
class LocalCircle:
    """One circle measured camera-free (:func:`local_circles`): the spot centre, the fitted
    ellipse, the local rink → image homography ``G`` of the template circle ``extremes[0]``'s
    circle, its size in the image and the number of rotation votes."""

    spot_uv: FloatArray
    ellipse: tuple[tuple[float, float], tuple[float, float], float]
    G: FloatArray
    extremes: tuple[CircleExtreme, ...]
    radius_px: float
    votes: int


def _small_or_neutral(G: FloatArray, uv: FloatArray, rink: RinkTemplate, min_radius: float, px: float) -> bool:
    """With a fit (rink → image ``G``): whether the spot detection at ``uv`` is a neutral-zone spot
    (no circle) or an end spot whose circle is smaller than ``min_radius`` in the image, by the
    fit's projections (a spot not within 20 px of a projected spot is kept)."""
    from tasks.homography.identity import catalogue

    cat = catalogue(rink)
    sel = np.asarray(cat.group_of) == "faceoff_spot"
    names = np.asarray(cat.names)[sel]
    puv, pw = _apply(G, np.asarray(cat.xy, np.float64)[sel])
    d = np.where((pw > 0) & np.isfinite(puv).all(axis=1), np.hypot(*(puv - uv).T), np.inf)
    j = int(np.argmin(d))
    if not d[j] <= 20.0 * px:
        return False
    if not str(names[j]).startswith("faceoff_end_"):
        return True
    e = next(e for e in circle_extremes(rink) if abs(e.centre_xy[0] - cat.xy[sel][j][0]) < 1e-6
             and abs(e.centre_xy[1] - cat.xy[sel][j][1]) < 1e-6)
    return circle_radius_px(G, e) < min_radius


def local_circles(
    image_bgr: npt.NDArray[np.uint8], points: LandmarkDetections, rink: RinkTemplate = NHL,
    config: LocalExtremeConfig = LocalExtremeConfig(), spot_config: SpotCentreConfig = SpotCentreConfig(),
    G_fit: FloatArray | None = None,
) -> list[LocalCircle]:
    """The faceoff circles of one frame measured around its measured spot centres, each with a
    local homography (see the module docstring). ``G_fit``: the frame's fit (rink → image), when
    it has one: spots it places in the neutral zone or on circles smaller than 0.9 ×
    ``min_radius_px`` in the image are skipped (a CPU gate; the size gate proper is the local one)."""
    Ww = image_bgr.shape[1]
    px = Ww / 1280.0
    group = np.asarray(points.group)
    uv = points.uv.astype(np.float64)
    spots = np.flatnonzero((group == "faceoff_spot") & (points.score >= config.spot_min_score))
    if G_fit is not None:
        spots = np.array([i for i in spots if not _small_or_neutral(G_fit, uv[i], rink, 0.9 * config.min_radius_px * px, px)],
                         np.int64)
    cp = np.flatnonzero((group == "circle_point") & (points.score >= config.rot_min_score))
    tmpl = [e for e in circle_extremes(rink) if e.name.startswith("circle_left_near_")]
    e0 = tmpl[0]
    tangles = np.array([*(e.angle_rad for e in tmpl), *e0.feet_rad])
    ratio = rink.faceoff_circle_radius_m / (0.5 * rink.faceoff_spot_diameter_m)
    stroke_share = (2 * 0.0254) / rink.faceoff_circle_radius_m
    out: list[LocalCircle] = []
    seen: list[FloatArray] = []
    for i in spots:
        s = measure_spot(image_bgr, uv[i], spot_config)
        if s is None or any(float(np.hypot(*(s - q))) < 3.0 * px for q in seen):
            continue
        seen.append(s)
        S = _spot_shape(image_bgr, s, spot_config)
        if S is None:
            continue
        fit = fit_circle_image(image_bgr, s, S, ratio, stroke_share, config)
        if fit is None:
            continue
        ell, _ = fit
        K = rectify(ellipse_conic(ell), s)
        if K is None or not len(cp):
            continue
        d = _ellipse_distance(uv[cp], ell)
        on = cp[d <= config.rot_arc_px * px]
        if len(on) < config.min_rot_points:
            continue
        q = np.column_stack([uv[on], np.ones(len(on))]) @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            u = q[:, :2] / q[:, 2:3]
        phi = np.arctan2(u[:, 1], u[:, 0])
        # the votes' angular tolerance: rot_tol_px over the local image radius at each vote
        Ki = np.linalg.inv(K)
        step = 1e-3
        a1 = np.column_stack([np.cos(phi + step), np.sin(phi + step), np.ones(len(on))]) @ Ki.T
        a0 = np.column_stack([np.cos(phi - step), np.sin(phi - step), np.ones(len(on))]) @ Ki.T
        ds = np.hypot(*(a1[:, :2] / a1[:, 2:3] - a0[:, :2] / a0[:, 2:3]).T) / (2 * step)
        tol = config.rot_tol_px * px / np.maximum(ds, 1e-6)
        theta = rotation_from_points(phi, tangles, tol, config.min_rot_points, config.min_rot_margin,
                                     points.score[on].astype(np.float64) if config.rot_weighted else None)
        if theta is None:
            continue
        G = local_homography(K, theta, e0.centre_xy, e0.radius_m)
        if G is None:
            continue
        # the votes agreeing with theta
        r = _wrap(tangles[None, :] - phi[:, None] - theta)
        votes = int((np.abs(r).min(axis=1) <= tol).sum())
        rad = circle_radius_px(G, e0)
        out.append(LocalCircle(s, ell, G, tuple(tmpl), rad, votes))
    return out


def refine_local_extremes(
    image_bgr: npt.NDArray[np.uint8],
    points: LandmarkDetections,
    H_image_to_rink: npt.ArrayLike | None = None,
    rink: RinkTemplate = NHL,
    config: LocalExtremeConfig = LocalExtremeConfig(),
    spot_config: SpotCentreConfig = SpotCentreConfig(),
) -> LandmarkDetections:
    """One frame's landmark ``points`` with the extremes of the circles measured camera-free
    (:func:`local_circles`) moved onto or added at the arc (see the module docstring).
    ``H_image_to_rink``: the frame's camera fit or None; with ``config.only_no_fit`` a frame with
    a fit is returned unchanged. The result is sorted by score."""
    if config.only_no_fit and H_image_to_rink is not None:
        return points
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    G_fit = None if H_image_to_rink is None else rink_to_image(H_image_to_rink, (Ww, Hh))
    circles = local_circles(image_bgr, points, rink, config, spot_config, G_fit)
    if not circles:
        return points
    ecfg = CircleExtremeConfig(min_side=config.min_side, max_shift_px=config.max_shift_px)
    uv = points.uv.astype(np.float64).copy()
    score = points.score.astype(np.float32).copy()
    group = np.asarray(points.group)
    name = np.asarray(points.name)
    is_cp = group == "circle_point"
    moved = np.zeros(len(points), bool)
    add_uv: list[FloatArray] = []
    m = 4.0 * px
    fit_uv = None
    if G_fit is not None and config.fit_disagree_px is not None:
        Gf = G_fit
        if Gf is not None:
            exs = circle_extremes(rink)
            fuv, fw = _apply(Gf, np.array([[e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad),
                                            e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad)] for e in exs]))
            fit_uv = fuv[(fw > 0) & np.isfinite(fuv).all(axis=1)]
    for c in circles:
        if c.radius_px < config.min_radius_px * px:
            continue
        e0 = c.extremes[0]
        # the circle's eight template points (extremes and feet), projected: the match radius
        th = np.array([*(e.angle_rad for e in c.extremes), *e0.feet_rad])
        allp, _ = _apply(c.G, np.column_stack([e0.centre_xy[0] + e0.radius_m * np.cos(th),
                                               e0.centre_xy[1] + e0.radius_m * np.sin(th)]))
        if fit_uv is not None and config.fit_disagree_px is not None:
            vis = [p for p in allp[:4] if np.isfinite(p).all() and 0 <= p[0] < Ww and 0 <= p[1] < Hh]
            if vis and len(fit_uv):
                dis = float(np.median([float(np.hypot(*(fit_uv - p).T).min()) for p in vis]))
                if dis <= config.fit_disagree_px * px:
                    continue  # the fit agrees here: its extremes step has measured this circle
        for k, e in enumerate(c.extremes):
            p = allp[k]
            if not (np.isfinite(p).all() and m <= p[0] < Ww - m and m <= p[1] < Hh - m):
                continue
            d_other = float(np.hypot(*(np.delete(allp, k, axis=0) - p).T).min())
            radius = min(config.match_px * px, 0.5 * d_other)
            d = np.where(is_cp & ~moved, np.hypot(uv[:, 0] - p[0], uv[:, 1] - p[1]), np.inf)
            j = int(np.argmin(d)) if len(d) else -1
            has = j >= 0 and d[j] <= radius
            if not has and not config.add:
                continue
            q = measure_extreme(image_bgr, c.G, e, ecfg)
            if q is None:
                continue
            if has:
                if float(np.hypot(*(q - uv[j]))) <= config.max_move_px * px:
                    uv[j] = q
                    moved[j] = True
            else:
                near = np.where(is_cp, np.hypot(uv[:, 0] - q[0], uv[:, 1] - q[1]), np.inf)
                near_add = min((float(np.hypot(*(q - a))) for a in add_uv), default=np.inf)
                if (not len(near) or float(near.min()) > radius) and near_add > radius:
                    add_uv.append(q)
    return with_added_circle_points(uv, score, group, name, add_uv, config.add_score)
