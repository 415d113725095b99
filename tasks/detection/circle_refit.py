"""Faceoff-circle extremes on a refit of the frame's camera to the circles' own paint (Round 14, issue 3).

In zoomed-in frames with a camera fit, a good share of the circle-extreme misses sit where the fit
is locally off (docs/benchmarks/detection.md, Round 14 §1: the fit projects the extreme 3–8 px or
more than 8 px from it; with the true camera the extremes step measures most of them), and most of
those circles show no faceoff spot, so the camera-free step (:mod:`tasks.detection.local_extremes`)
cannot help. The large circles in the image are measured well enough to correct the fit there:

1. *arc*: the fit's image of each circle, sampled every ``step_px`` where it lies in the frame
   (``feet_gap_deg`` around the hash-mark feet skipped), and the red ridge across it
   (:func:`tasks.detection.circle_extremes.ridge_offsets`, ± ``search_px``); with
   ``min_fit_residual_px``, the circles are refitted only when the median radial distance of these
   ridge points from the fit's circles exceeds it (elsewhere the fit and the paint agree);
2. *feet and centres*: the refiner's ``circle_point`` peaks (score ≥ ``foot_min_score``) nearest the
   fit's projections of the circles' hash-mark feet (≤ ``foot_match_px``, and nearer to that foot's
   projection than to any other template point), and with ``spots`` the ``faceoff_spot`` points
   (the spot step's measured disc centres) nearest the projected circle centres;
3. *refit*: a homography correction ``G' = T⁻¹ (I + Δ) T G`` (``T`` normalises the image around the
   first circle's projected centre by its image radius; Δ has eight entries) by robust least
   squares (``scipy.optimize.least_squares``, soft-L1 loss at 1 px) over the arc points' radial
   distances from their circles (image px), the feet's and centres' image residuals, and a weak
   prior ``Δ ≈ 0`` (a deviation of ``prior_px`` at the circle's radius costs as much as 1 px of one
   residual); arc points beyond max(``outlier_px``, 3 robust σ) are dropped and the ridge is
   measured again around ``G'`` (``extra_passes`` more times at ± ``search_px``, each reaching
   further along an arc the fit had misplaced, then ± ``mid_search_px`` and ± ``refine_search_px``).
   One circle's arc and two feet leave one projective degree of freedom open (the extremes slide
   along the arc with it), so with ``joint`` all the frame's large circles are refitted together:
   the rink plane's vanishing line is common to them, and a circle whose spot is in view fixes it;
4. *extremes*: ``G'`` goes to :func:`circle_extremes.measure_extreme` unchanged (the guide, the stroke
   width and the vanishing points). The ``circle_point`` detection nearest each extreme's ``G'``
   projection (within min(``match_px``, half the distance to the next template point)) is moved onto
   the measured point if that is ≤ ``max_move_px`` away; an extreme with no detection gets the
   measured point at ``add_score``. With ``feet``, the hash feet are measured on ``G'`` too.

What is measured and what is borrowed: every reported point is a ridge measurement of this frame's
paint (``measure_extreme``, ``measure_foot``); the refitted homography is only the measurement's
guide and vanishing points, and it is itself fitted to the measured arcs, the refiner's own peaks
and the measured spot centres. The fit gives the circles' identities and the starting point.
Frames without a fit are returned unchanged. Pixel settings are at the 1280-px-wide scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from tasks.detection.circle_extremes import (
    CircleExtreme,
    CircleExtremeConfig,
    _apply,
    _circle_uv,
    circle_extremes,
    circle_radius_px,
    measure_extreme,
    ridge_offsets,
    rink_to_image,
    with_added_circle_points,
)
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CircleRefitConfig:
    """Settings of :func:`refit_circle` / :func:`refine_refit_extremes` (px at 1280 px wide).

    The defaults are the Round-14 candidate (tuned on the ten tuning context caches: joint refit
    with the spot centres, a wide first search refined in four more passes, a weak prior, and only
    where the fit's arc disagrees with the ridge by more than 1.5 px).

    Attributes:
        min_radius_px: circles smaller than this in the fit's image are left alone.
        step_px: spacing of the arc samples along the circle's image.
        feet_gap_deg: arc samples closer than this (degrees of the circle) to a hash foot are skipped.
        margin_px: arc samples must lie this far inside the frame.
        search_px: the first ridge search, this far either side of the fit's arc.
        mid_search_px / refine_search_px: the last two ridge searches, around the refitted arc.
        extra_passes: this many more searches at ``search_px`` around the refitted arc before them
            (each one reaches further along an arc the fit had misplaced).
        min_contrast: least height of the red ridge above its profile's minimum (``R − G``).
        max_width_factor / max_width_extra_px: a ridge run wider than factor × the projected stroke
            (2 in) + extra is not the stroke.
        foot_min_score: ``circle_point`` peaks below this score are not used as feet.
        foot_match_px: a peak farther than this from a foot's projection is not that foot.
        foot_weight: weight of a foot's image residual relative to one arc point's.
        prior_px: the prior's scale (see the module docstring).
        outlier_px: arc points farther than this (or 3 robust σ) from the refitted circle are dropped.
        min_points: fewest arc points kept.
        min_span_deg: the kept arc points must span at least this many degrees of the circle.
        min_feet: fewest matched feet.
        max_rms_px: the kept arc points' RMS radial residual must not exceed this.
        max_correction_px: the refit may move the circle's projected points (those in the frame) at
            most this far.
        min_fit_residual_px: the circle is refitted only when the fit's own arc disagrees with the
            measured ridge: the median |radial residual| of the first search's ridge points from the
            fit's circle exceeds this (where they agree, the fit's extremes step has measured the
            circle). 0: every circle.
        min_side / max_shift_px: ``CircleExtremeConfig`` settings of the extremes' measurement.
        match_px: a detection farther than this from an extreme's projection is not that extreme.
        max_move_px: a detection is moved only when the measured extreme is this close to it.
        add: an extreme with no detection gets the measured point (score ``add_score``).
        add_score: see ``add``.
        joint: refit one homography to all the frame's large circles together
            (:func:`refit_circles`; False: one refit per circle).
        spots: the ``faceoff_spot`` points (measured disc centres after the spot step) nearest the
            circles' projected centres (≤ ``spot_match_px``) join the refit as the centres' images.
        spot_match_px: see ``spots``.
        feet: the circles' hash-mark feet are measured too, with the refitted camera as the guide
            (:func:`tasks.detection.hash_feet.measure_foot` at its defaults): the ``circle_point``
            detection nearest a foot's projection is moved onto the measured foot (≤ ``max_move_px``)
            on circles ≥ 160 px, and a foot with no detection gets the measured point.
    """

    min_radius_px: float = 110.0
    step_px: float = 2.0
    feet_gap_deg: float = 3.0
    margin_px: float = 2.0
    search_px: float = 24.0
    mid_search_px: float = 8.0
    extra_passes: int = 4
    refine_search_px: float = 4.0
    min_contrast: float = 20.0
    max_width_factor: float = 2.0
    max_width_extra_px: float = 3.0
    foot_min_score: float = 0.3
    foot_match_px: float = 16.0
    foot_weight: float = 3.0
    prior_px: float = 100.0
    outlier_px: float = 1.5
    min_points: int = 40
    min_span_deg: float = 60.0
    min_feet: int = 1
    max_rms_px: float = 0.8
    max_correction_px: float = 100.0
    min_fit_residual_px: float = 1.5
    min_side: float = 0.15
    max_shift_px: float = 10.0
    match_px: float = 10.0
    max_move_px: float = 12.0
    add: bool = True
    add_score: float = 0.3
    joint: bool = True
    spots: bool = True
    spot_match_px: float = 40.0
    feet: bool = False

    def __post_init__(self) -> None:
        for name in ("step_px", "search_px", "mid_search_px", "refine_search_px", "foot_match_px", "foot_weight", "prior_px",
                     "outlier_px", "max_rms_px", "max_correction_px", "max_shift_px", "match_px", "max_move_px",
                     "max_width_factor", "spot_match_px"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        for name in ("min_radius_px", "feet_gap_deg", "margin_px", "min_contrast", "max_width_extra_px",
                     "foot_min_score", "min_span_deg", "min_fit_residual_px"):
            if not getattr(self, name) >= 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number >= 0")
        if self.min_points < 8:
            raise InvalidArgumentError("min_points", self.min_points, "an integer >= 8")
        if self.extra_passes < 0:
            raise InvalidArgumentError("extra_passes", self.extra_passes, "an integer >= 0")
        if self.min_feet < 0:
            raise InvalidArgumentError("min_feet", self.min_feet, "an integer >= 0")
        if not 0.0 <= self.min_side <= 1.0:
            raise InvalidArgumentError("min_side", self.min_side, "a share in [0, 1]")
        if not 0.0 < self.add_score < 1.0:
            raise InvalidArgumentError("add_score", self.add_score, "a number in (0, 1)")


def _circles(rink: RinkTemplate) -> list[tuple[CircleExtreme, ...]]:
    """The template's faceoff circles, each as its four extremes."""
    by: dict[tuple[float, float], list[CircleExtreme]] = {}
    for e in circle_extremes(rink):
        by.setdefault(e.centre_xy, []).append(e)
    return [tuple(v) for v in by.values()]


def _radial_px(Gi: FloatArray, uv: FloatArray, cx: float, cy: float, r: float, scale: float) -> FloatArray:
    """Radial residual (px at the circle's image scale ``scale`` px/m) of image points (N, 2)
    mapped to the rink through ``Gi`` (image → rink) from the circle (cx, cy, r)."""
    h = np.column_stack([uv, np.ones(len(uv))]) @ Gi.T
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = h[:, :2] / h[:, 2:3]
    return np.asarray((np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) - r) * scale, np.float64)


def _arc_points(image_bgr: npt.NDArray[np.uint8], G: FloatArray, e0: CircleExtreme, search_px: float,
                config: CircleRefitConfig) -> FloatArray:
    """Ridge points (N, 2) of the circle's stroke around its image through ``G``."""
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    cx, cy = e0.centre_xy
    r = e0.radius_m
    coarse, _, cw = _circle_uv(G, cx, cy, r, np.linspace(0.0, 2 * math.pi, 73))
    if not (cw > 0).all() or not np.isfinite(coarse).all():
        return np.zeros((0, 2))
    length = float(np.hypot(*np.diff(coarse, axis=0).T).sum())
    n = int(np.clip(length / (config.step_px * px), 64, 2400))
    th = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    guv, tang, _ = _circle_uv(G, cx, cy, r, th)
    normal = np.column_stack([-tang[:, 1], tang[:, 0]])
    m = config.margin_px * px + search_px
    keep = (guv[:, 0] >= m) & (guv[:, 0] < Ww - m) & (guv[:, 1] >= m) & (guv[:, 1] < Hh - m)
    gap = math.radians(config.feet_gap_deg)
    for f in e0.feet_rad:
        keep &= np.abs(np.angle(np.exp(1j * (th - f)))) > gap
    if not keep.any():
        return np.zeros((0, 2))
    c_uv, _ = _apply(G, np.array([[cx, cy]]))
    scale = float(np.hypot(*(coarse - c_uv[0]).T).mean()) / r
    max_w = config.max_width_factor * 0.0508 * scale + config.max_width_extra_px * px
    off = ridge_offsets(image_bgr, guv[keep], normal[keep], search_px, config.min_contrast, max_w)
    ok = np.isfinite(off)
    return np.asarray(guv[keep][ok] + normal[keep][ok] * off[ok, None], np.float64)


def refit_circle(
    image_bgr: npt.NDArray[np.uint8], points: LandmarkDetections, G: FloatArray, extremes: tuple[CircleExtreme, ...],
    config: CircleRefitConfig = CircleRefitConfig(),
) -> FloatArray | None:
    """The rink → image homography ``G`` (w > 0 in front of the camera) refitted to one circle's
    measured arc and the refiner's peaks at its hash feet (see the module docstring), or None when
    the arc or the feet are not measured well enough."""
    return refit_circles(image_bgr, points, G, [extremes], config)


def refit_circles(
    image_bgr: npt.NDArray[np.uint8], points: LandmarkDetections, G: FloatArray,
    circles: list[tuple[CircleExtreme, ...]], config: CircleRefitConfig = CircleRefitConfig(),
    first_arcs: list[FloatArray] | None = None,
) -> FloatArray | None:
    """:func:`refit_circle` on several circles at once (one homography for all their arcs and feet,
    and, with ``config.spots``, the measured spot centres at their centres): the rink plane's
    vanishing line is common to all of them, so a circle whose spot is in the frame fixes the
    projective part of the others'. None when a circle's arc is not measured well enough.
    ``first_arcs``: the circles' ridge points of the first search (:func:`_arc_points` with ``G`` at
    ``search_px``), when the caller has them already."""
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    cs = []
    for ext in circles:
        e0 = ext[0]
        rad = circle_radius_px(G, e0)
        c_uv, cw = _apply(G, np.array([e0.centre_xy]))
        if not (rad >= config.min_radius_px * px and cw[0] > 0 and np.isfinite(c_uv).all()):
            return None
        cs.append((ext, e0, rad, c_uv[0]))
    if not cs:
        return None
    # normalisation: around the first circle's projected centre, by its image radius
    rad0, c0 = cs[0][2], cs[0][3]
    T = np.array([[1.0 / rad0, 0.0, -c0[0] / rad0], [0.0, 1.0 / rad0, -c0[1] / rad0], [0.0, 0.0, 1.0]])
    Ti = np.linalg.inv(T)
    # the circles' template points (extremes, then feet) and the feet's peaks
    txy_l, isfoot_l = [], []
    for ext, e0, _, _ in cs:
        tang = np.array([*(e.angle_rad for e in ext), *e0.feet_rad])
        txy_l.append(np.column_stack([e0.centre_xy[0] + e0.radius_m * np.cos(tang), e0.centre_xy[1] + e0.radius_m * np.sin(tang)]))
        isfoot_l.append(np.arange(len(tang)) >= len(ext))
    txy = np.concatenate(txy_l)
    isfoot = np.concatenate(isfoot_l)
    group = np.asarray(points.group)
    cp = np.flatnonzero((group == "circle_point") & (points.score >= config.foot_min_score))
    sp = np.flatnonzero(group == "faceoff_spot")
    puv = points.uv.astype(np.float64)
    cxy = np.array([e0.centre_xy for _, e0, _, _ in cs], np.float64)

    def match(Gc: FloatArray) -> tuple[FloatArray, FloatArray]:
        proj, pw = _apply(Gc, txy)
        fx, fu = [], []
        used: set[int] = set()
        for k in np.flatnonzero(isfoot):
            if not (pw[k] > 0 and np.isfinite(proj[k]).all()) or not len(cp):
                continue
            d = np.hypot(*(puv[cp] - proj[k]).T)
            j = int(np.argmin(d))
            if d[j] > config.foot_match_px * px or int(cp[j]) in used:
                continue
            # nearer to this foot than to any other template point of the circles
            dt = np.hypot(*(proj - puv[cp[j]]).T)
            if int(np.argmin(dt)) != k:
                continue
            used.add(int(cp[j]))
            fx.append(txy[k])
            fu.append(puv[cp[j]])
        if config.spots and len(sp):
            cuv, cw = _apply(Gc, cxy)
            for c in range(len(cxy)):
                if not (cw[c] > 0 and np.isfinite(cuv[c]).all()):
                    continue
                d = np.hypot(*(puv[sp] - cuv[c]).T)
                j = int(np.argmin(d))
                if d[j] <= config.spot_match_px * px:
                    fx.append(cxy[c])
                    fu.append(puv[sp[j]])
        return np.asarray(fx, np.float64).reshape(-1, 2), np.asarray(fu, np.float64).reshape(-1, 2)

    def compose(p: FloatArray) -> FloatArray:
        D = np.eye(3) + np.append(p, 0.0).reshape(3, 3)
        return np.asarray(Ti @ D @ T @ G, np.float64)

    def radial(Gc: FloatArray, arcs: list[FloatArray]) -> list[FloatArray]:
        Gi = np.asarray(np.linalg.inv(Gc), np.float64)
        return [_radial_px(Gi, a, e0.centre_xy[0], e0.centre_xy[1], e0.radius_m, rad / e0.radius_m)
                for a, (_, e0, rad, _) in zip(arcs, cs, strict=True)]

    def solve(arcs: list[FloatArray], fxy: FloatArray, fuv: FloatArray, p0: FloatArray) -> FloatArray:
        wf = math.sqrt(config.foot_weight)
        wp = rad0 / (config.prior_px * px)

        def res(p: FloatArray) -> FloatArray:
            Gc = compose(p)
            try:
                ra = np.concatenate(radial(Gc, arcs))
            except np.linalg.LinAlgError:
                return np.full(sum(len(a) for a in arcs) + 2 * len(fxy) + 8, 1e3)
            fu_, _ = _apply(Gc, fxy) if len(fxy) else (np.zeros((0, 2)), None)
            rf = (fu_ - fuv).reshape(-1) * wf
            out = np.concatenate([ra, rf, wp * p])
            return np.where(np.isfinite(out), out, 1e3)

        sol = least_squares(res, p0, loss="soft_l1", f_scale=1.0 * px, method="trf", max_nfev=60)
        return np.asarray(sol.x, np.float64)

    def robust(arcs: list[FloatArray], fxy: FloatArray, fuv: FloatArray, p: FloatArray,
               ) -> tuple[FloatArray, list[npt.NDArray[np.bool_]]]:
        keep = [np.ones(len(a), bool) for a in arcs]
        for _ in range(3):
            p = solve([a[k] for a, k in zip(arcs, keep, strict=True)], fxy, fuv, p)
            ra = [np.abs(x) for x in radial(compose(p), arcs)]
            allk = np.concatenate([x[k] for x, k in zip(ra, keep, strict=True)])
            tol = max(config.outlier_px * px, 3.0 * 1.4826 * float(np.median(allk))) if len(allk) else config.outlier_px * px
            new = [x <= tol for x in ra]
            if all((n == k).all() for n, k in zip(new, keep, strict=True)):
                break
            keep = new
        return p, keep

    arcs = first_arcs if first_arcs is not None and len(first_arcs) == len(cs) else \
        [_arc_points(image_bgr, G, e0, config.search_px * px, config) for _, e0, _, _ in cs]
    if any(len(a) < config.min_points for a in arcs):
        return None
    if config.min_fit_residual_px > 0:
        r0 = np.abs(np.concatenate(radial(G, arcs)))
        if not float(np.median(r0)) > config.min_fit_residual_px * px:
            return None
    fxy, fuv = match(G)
    if len(fxy) < config.min_feet:
        return None
    p, keep = robust(arcs, fxy, fuv, np.zeros(8))
    # further passes: the ridge around the refitted arcs, the feet matched again
    for search in (*(config.search_px,) * config.extra_passes, config.mid_search_px, config.refine_search_px):
        G1 = compose(p)
        arcs = [_arc_points(image_bgr, G1, e0, search * px, config) for _, e0, _, _ in cs]
        if any(len(a) < config.min_points for a in arcs):
            return None
        fxy, fuv = match(G1)
        if len(fxy) < config.min_feet:
            return None
        p, keep = robust(arcs, fxy, fuv, p)
    if any(k.sum() < config.min_points for k in keep):
        return None
    G2 = compose(p)
    try:
        G2i = np.asarray(np.linalg.inv(G2), np.float64)
    except np.linalg.LinAlgError:
        return None
    for a, k, (_, e0, rad, _) in zip(arcs, keep, cs, strict=True):
        cx, cy = e0.centre_xy
        ra = _radial_px(G2i, a[k], cx, cy, e0.radius_m, rad / e0.radius_m)
        if not float(np.sqrt(np.mean(ra**2))) <= config.max_rms_px * px:
            return None
        h = np.column_stack([a[k], np.ones(int(k.sum()))]) @ G2i.T
        ang = np.sort(np.arctan2(h[:, 1] / h[:, 2] - cy, h[:, 0] / h[:, 2] - cx))
        gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * math.pi]))
        if 2 * math.pi - float(gaps.max()) < math.radians(config.min_span_deg):
            return None
    a0, _ = _apply(G, txy)
    a2, w2 = _apply(G2, txy)
    if not ((w2 > 0).all() and np.isfinite(a2).all()):
        return None
    inside = (a2[:, 0] >= 0) & (a2[:, 0] < Ww) & (a2[:, 1] >= 0) & (a2[:, 1] < Hh)
    if inside.any() and float(np.hypot(*(a2 - a0)[inside].T).max()) > config.max_correction_px * px:
        return None
    w = (G2 @ np.array([cxy[0, 0], cxy[0, 1], 1.0]))[2]
    return np.asarray(G2 if w > 0 else -G2, np.float64)


def refine_refit_extremes(
    image_bgr: npt.NDArray[np.uint8],
    points: LandmarkDetections,
    H_image_to_rink: npt.ArrayLike | None,
    rink: RinkTemplate = NHL,
    config: CircleRefitConfig = CircleRefitConfig(),
) -> LandmarkDetections:
    """One frame's landmark ``points`` with the extremes of each large circle measured on a
    per-circle refit of the frame's camera fit (see the module docstring). Frames without a fit
    (``H_image_to_rink`` None) and circles that cannot be refitted are returned unchanged; the
    result is sorted by score."""
    if H_image_to_rink is None:
        return points
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    G = rink_to_image(H_image_to_rink, (Ww, Hh))
    if G is None:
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
    todo: list[tuple[CircleExtreme, ...]] = []
    todo_arcs: list[FloatArray] = []
    for ext in _circles(rink):
        e0 = ext[0]
        if circle_radius_px(G, e0) < config.min_radius_px * px:
            continue
        c_uv, cw = _apply(G, np.array([e0.centre_xy]))
        # a circle whose centre is far outside the frame shows at most a short arc
        if not (cw[0] > 0 and -2 * Ww <= c_uv[0, 0] <= 3 * Ww and -2 * Hh <= c_uv[0, 1] <= 3 * Hh):
            continue
        arc = _arc_points(image_bgr, G, e0, config.search_px * px, config)
        if len(arc) < config.min_points:
            continue
        todo.append(ext)
        todo_arcs.append(arc)
    fits: list[tuple[tuple[CircleExtreme, ...], FloatArray]] = []
    if config.joint and todo:
        Gj = refit_circles(image_bgr, points, G, todo, config, todo_arcs)
        fits = [] if Gj is None else [(ext, Gj) for ext in todo]
    else:
        for ext, arc in zip(todo, todo_arcs, strict=True):
            Gc = refit_circles(image_bgr, points, G, [ext], config, [arc])
            if Gc is not None:
                fits.append((ext, Gc))
    feet_by_centre: dict[tuple[float, float], list[Any]] = {}
    if config.feet:
        from tasks.detection.hash_feet import HashFootConfig, hash_feet

        hcfg = HashFootConfig()
        for f in hash_feet(rink):
            feet_by_centre.setdefault(f.centre_xy, []).append(f)
    def _match(allp: FloatArray, k: int) -> tuple[float, int, bool] | None:
        # point k of a circle's refitted projections: None when outside the frame, else the match
        # radius (≤ half the distance to the circle's next projection) and the nearest unmoved
        # circle_point detection within it
        p = allp[k]
        if not (np.isfinite(p).all() and m <= p[0] < Ww - m and m <= p[1] < Hh - m):
            return None
        d_other = float(np.hypot(*(np.delete(allp, k, axis=0) - p).T).min())
        radius = min(config.match_px * px, 0.5 * d_other)
        d = np.where(is_cp & ~moved, np.hypot(uv[:, 0] - p[0], uv[:, 1] - p[1]), np.inf)
        j = int(np.argmin(d)) if len(d) else -1
        return radius, j, bool(j >= 0 and d[j] <= radius)

    def _add_if_free(q: FloatArray, radius: float) -> None:
        # a measured point no detection or earlier addition lies within radius of becomes a new point
        near = np.where(is_cp, np.hypot(uv[:, 0] - q[0], uv[:, 1] - q[1]), np.inf)
        near_add = min((float(np.hypot(*(q - a))) for a in add_uv), default=np.inf)
        if (not len(near) or float(near.min()) > radius) and near_add > radius:
            add_uv.append(q)

    def _move_if_near(j: int, q: FloatArray) -> None:
        # detection j moves onto its measurement q (and is marked moved) when q is within max_move
        if float(np.hypot(*(q - uv[j]))) <= config.max_move_px * px:
            uv[j] = q
            moved[j] = True

    for ext, G2 in fits:
        e0 = ext[0]
        th = np.array([*(e.angle_rad for e in ext), *e0.feet_rad])
        allp, _ = _apply(G2, np.column_stack([e0.centre_xy[0] + e0.radius_m * np.cos(th),
                                              e0.centre_xy[1] + e0.radius_m * np.sin(th)]))
        for k, e in enumerate(ext):
            found = _match(allp, k)
            if found is None:
                continue
            radius, j, has = found
            if not has and not config.add:
                continue
            q = measure_extreme(image_bgr, G2, e, ecfg)
            if q is None:
                continue
            if has:
                _move_if_near(j, q)
            else:
                _add_if_free(q, radius)
        for f in feet_by_centre.get(e0.centre_xy, []):
            from tasks.detection.hash_feet import measure_foot

            k = len(ext) + list(e0.feet_rad).index(min(e0.feet_rad, key=lambda a: abs(math.remainder(a - f.angle_rad, 2 * math.pi))))
            found = _match(allp, k)
            if found is None:
                continue
            radius, j, has = found
            big = circle_radius_px(G2, e0) >= 160.0 * px
            if has and not big:
                moved[j] = True
                continue
            q = measure_foot(image_bgr, G2, f, hcfg)
            if q is None:
                continue
            if has:
                _move_if_near(j, q)
                moved[j] = True  # a foot with a detection is settled whether or not it moved
            elif config.add:
                _add_if_free(q, radius)
    return with_added_circle_points(uv, score, group, name, add_uv, config.add_score)
