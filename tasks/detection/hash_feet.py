"""Hash-mark feet measured on the painted lines (Round 12, issue 3).

A hash-mark foot (``hash_<x>_<y>_<inner|outer>_<centreward|endward>`` in
:func:`tasks.rink.landmarks`) is where the centre line of a short red hash mark (2 in wide, 2 ft
long, parallel to the rink's y axis) meets the centre line of its faceoff circle's red stroke. In
zoomed-in views the detector often has no point there (docs/benchmarks/detection.md, Round 12
§1), although both strokes are plain in the image. :func:`measure_foot` measures it as the
intersection of two measured centre lines:

1. *hash line*: ``hash_from_m`` … ``hash_to_m`` along the hash mark (clear of the circle's
   stroke), projected with the frame's camera fit, the red ridge across it (``R − G``, the
   ridge search of :mod:`tasks.detection.circle_extremes`); a straight line fitted to the ridge
   points (total least squares, outliers dropped);
2. *arc*: the circle ± ``arc_deg`` around the foot (samples within ``gap_deg`` of the foot
   skipped, where the hash mark joins the arc), the ridge across it, and a polynomial of its
   offset from the guide along the arc (as for the extremes);
3. *foot*: where the measured arc crosses the measured hash line.

What is measured and what is borrowed: both lines are ridges of the red paint measured in this
frame; the foot is their crossing. The camera fit supplies only which foot it is and where to
look (the search guides, ± ``search_px``). The fit's projection of the foot is never reported
(unit test: with the guide 2–3 px off the result is within a fraction of a pixel of truth).

:func:`refine_hash_feet` applies this to one frame's points: the ``circle_point`` detection
nearest a foot's projection (closer than half the distance to the next ``circle_point``
projection and ≤ ``match_px``) is moved onto the measured foot when that lies ≤ ``max_move_px``
from it; with ``add``, a foot with no detection gets the measured point (only on circles at least
``add_min_radius_px`` in the image). Pixel settings are at the 1280-px-wide scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.detection.circle_extremes import (
    _apply,
    _circle_uv,
    circle_extremes,
    circle_radius_px,
    project_group,
    ridge_offsets,
    with_added_circle_points,
)
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class HashFootConfig:
    """Settings of :func:`measure_foot` / :func:`refine_hash_feet` (px at 1280 px wide).

    Attributes:
        hash_from_m / hash_to_m: the stretch of the hash mark measured (metres from the foot,
            outwards; the mark is ``hash_length_m`` long).
        arc_deg: the arc measured, this many degrees either side of the foot.
        gap_deg: arc samples closer than this to the foot are skipped.
        gap_px: ... and arc samples closer than this (image px) to the hash mark's guide line
            (its blurred stroke widens the arc's ridge there and pulls it outwards).
        arc_clear_px: when > 0, hash samples whose across-profile comes within this (plus half
            the stroke) of the circle's guide are skipped.
        vanishing_direction: the hash line's direction is the image of the rink's y axis (through
            its vanishing point, from the fit); only its offset is measured. False: a free line.
        search_px: ridges are searched this far either side of the guides.
        step_px: spacing of the guides' samples.
        min_contrast: least height of a ridge above its profile's lowest value (R − G levels).
        min_hash_points / min_arc_points: fewest ridge points kept on each.
        min_side: share of the arc samples that must give ridge points on each side of the foot.
        outlier_px: ridge points farther than this from a fit are dropped (3 robust sigmas when larger).
        max_shift_px: the measured foot may lie at most this far from the fit's projection.
        match_px: a detection farther than this from the foot's projection is not that foot.
        max_move_px: a detection is moved only when the measured foot is this close to it.
        move: a detection at a foot is moved onto the measured foot (False: left where it is).
        move_min_radius_px: ... only on circles at least this large in the image (below, the
            detector's point is the more precise one: Round 12 §3).
        add: a foot's projection with no detection gets the measured point (score ``add_score``).
        add_score: see ``add``.
        add_min_radius_px: points are added only on circles at least this large in the image.
        min_radius_px: circles smaller than this in the image are left alone.
        margin_px: the foot's projection must lie this far inside the image.
        line_width_m: the strokes' width (2 in).
        max_width_factor / max_width_extra_px: a ridge run wider than factor × the projected
            stroke + extra is not the stroke.
    """

    hash_from_m: float = 0.12
    hash_to_m: float = 0.55
    arc_deg: float = 10.0
    gap_deg: float = 1.5
    gap_px: float = 0.0
    arc_clear_px: float = 0.0
    vanishing_direction: bool = True
    search_px: float = 6.0
    step_px: float = 1.0
    min_contrast: float = 20.0
    min_hash_points: int = 6
    min_arc_points: int = 10
    min_side: float = 0.3
    outlier_px: float = 1.0
    max_shift_px: float = 6.0
    match_px: float = 10.0
    max_move_px: float = 8.0
    move: bool = True
    move_min_radius_px: float = 160.0
    add: bool = True
    add_score: float = 0.3
    add_min_radius_px: float = 110.0
    min_radius_px: float = 110.0
    margin_px: float = 4.0
    line_width_m: float = 2 * 0.0254
    max_width_factor: float = 2.0
    max_width_extra_px: float = 3.0

    def __post_init__(self) -> None:
        for name in ("arc_deg", "search_px", "step_px", "outlier_px", "max_shift_px", "match_px", "max_move_px", "line_width_m"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        for name in ("gap_deg", "min_contrast", "add_min_radius_px", "min_radius_px", "margin_px", "max_width_factor",
                     "max_width_extra_px", "hash_from_m", "gap_px", "arc_clear_px", "move_min_radius_px"):
            if not getattr(self, name) >= 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number >= 0")
        if not self.hash_to_m > self.hash_from_m:
            raise InvalidArgumentError("hash_to_m", self.hash_to_m, f"a number > hash_from_m = {self.hash_from_m}")
        if self.gap_deg >= self.arc_deg:
            raise InvalidArgumentError("gap_deg", self.gap_deg, f"a number < arc_deg = {self.arc_deg}")
        if self.min_hash_points < 3:
            raise InvalidArgumentError("min_hash_points", self.min_hash_points, "an integer >= 3")
        if self.min_arc_points < 5:
            raise InvalidArgumentError("min_arc_points", self.min_arc_points, "an integer >= 5")
        if not 0.0 <= self.min_side <= 1.0:
            raise InvalidArgumentError("min_side", self.min_side, "a share in [0, 1]")
        if not 0.0 < self.add_score < 1.0:
            raise InvalidArgumentError("add_score", self.add_score, "a number in (0, 1)")


@dataclass(frozen=True)
class HashFoot:
    """One hash-mark foot of a template faceoff circle (rink metres).

    Attributes:
        name: the landmark's name; centre_xy / radius_m: its circle.
        foot_xy: the foot (on the circle); out_y: +1 / −1, the direction (rink y) the mark runs.
        angle_rad: the foot's angle on the circle (from the rink's +x axis).
    """

    name: str
    centre_xy: tuple[float, float]
    radius_m: float
    foot_xy: tuple[float, float]
    out_y: float
    angle_rad: float


def hash_feet(rink: RinkTemplate = NHL) -> list[HashFoot]:
    """The 16 hash-mark feet of the template's end-zone circles (names of :func:`tasks.rink.landmarks`)."""
    r = rink.faceoff_circle_radius_m
    g = rink.hash_half_gap_m
    foot = math.sqrt(r**2 - g**2)
    out = []
    for nx, sx in (("left", -1.0), ("right", 1.0)):
        for ny, sy in (("near", -1.0), ("far", 1.0)):
            cx, cy = sx * rink.end_spot_x_m, sy * rink.spot_offset_y_m
            for hn, hy in (("inner", -sy), ("outer", sy)):
                for side, hx in (("centreward", -sx), ("endward", sx)):
                    fx, fy = cx + hx * g, cy + hy * foot
                    out.append(HashFoot(f"hash_{nx}_{ny}_{hn}_{side}", (cx, cy), r, (fx, fy), hy,
                                        math.atan2(fy - cy, fx - cx)))
    return out


def _fit_line(pts: FloatArray, outlier_px: float, min_points: int) -> tuple[FloatArray, FloatArray] | None:
    """Total-least-squares line (point, unit direction) through points (N, 2), outliers dropped."""
    keep = np.ones(len(pts), bool)
    for _ in range(5):
        if keep.sum() < min_points:
            return None
        c = pts[keep].mean(axis=0)
        _, _, vt = np.linalg.svd(pts[keep] - c)
        d = vt[0]
        res = np.abs((pts - c) @ np.array([-d[1], d[0]]))
        tol = max(outlier_px, 3.0 * 1.4826 * float(np.median(res[keep])))
        new = res <= tol
        if (new == keep).all():
            break
        keep = new
    if keep.sum() < min_points:
        return None
    c = pts[keep].mean(axis=0)
    _, _, vt = np.linalg.svd(pts[keep] - c)
    return c, vt[0]


def measure_foot(
    image_bgr: npt.NDArray[np.uint8], G: FloatArray, foot: HashFoot, config: HashFootConfig = HashFootConfig(),
) -> FloatArray | None:
    """The image point (2,) of ``foot`` as the crossing of the measured hash line and the measured
    arc (see the module docstring), or None. ``G``: (3, 3) rink→image homography of the frame's
    camera fit with w > 0 in front of the camera (:func:`tasks.detection.circle_extremes.rink_to_image`)."""
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    fx, fy = foot.foot_xy
    p0, w0 = _apply(G, np.array([[fx, fy]]))
    if not (w0[0] > 0 and np.isfinite(p0).all()):
        return None
    p0 = p0[0]

    def inside(uv: FloatArray) -> npt.NDArray[np.bool_]:
        return np.asarray((uv[:, 0] >= 0) & (uv[:, 0] < Ww) & (uv[:, 1] >= 0) & (uv[:, 1] < Hh), bool)

    def stroke_px(at_xy: FloatArray, across: FloatArray) -> float:
        e, _ = _apply(G, np.vstack([at_xy - 0.5 * config.line_width_m * across, at_xy + 0.5 * config.line_width_m * across]))
        return float(np.hypot(*(e[1] - e[0])))

    # 1. the hash mark's centre line
    a, b = _apply(G, np.array([[fx, fy + foot.out_y * config.hash_from_m], [fx, fy + foot.out_y * config.hash_to_m]]))[0]
    seg_len = float(np.hypot(*(b - a)))
    if not np.isfinite(seg_len) or seg_len < 2.0:
        return None
    nh = max(config.min_hash_points, int(seg_len / (config.step_px * px)))
    s = np.linspace(config.hash_from_m, config.hash_to_m, nh)
    huv, hw = _apply(G, np.column_stack([np.full(nh, fx), fy + foot.out_y * s]))
    if not (hw > 0).all():
        return None
    d = (b - a) / seg_len
    nrm = np.tile(np.array([-d[1], d[0]]), (nh, 1))
    ok = inside(huv)
    if config.arc_clear_px > 0:
        # drop hash samples whose profile comes near the circle's stroke (in oblique views the
        # arc meets the hash mark at a shallow angle in the image and pulls the ridge sideways)
        arc_uv, _, aw = _circle_uv(G, foot.centre_xy[0], foot.centre_xy[1], foot.radius_m,
                                   foot.angle_rad + np.radians(np.linspace(-40.0, 40.0, 321)))
        arc_uv = arc_uv[aw > 0]
        prof = huv[:, None, :] + np.linspace(-1.0, 1.0, 9)[None, :, None] * config.search_px * px * nrm[:, None, :]
        dmin = np.hypot(prof[:, :, None, 0] - arc_uv[None, None, :, 0], prof[:, :, None, 1] - arc_uv[None, None, :, 1]).min(axis=(1, 2))
        ok &= dmin > config.arc_clear_px * px + 0.5 * stroke_px(np.array([fx, fy]), np.array([0.0, 1.0]))
    wmax = config.max_width_factor * stroke_px(np.array([fx, fy]), np.array([1.0, 0.0])) + config.max_width_extra_px * px
    off = np.full(nh, np.nan)
    if ok.any():
        off[ok] = ridge_offsets(image_bgr, huv[ok], nrm[ok], config.search_px * px, config.min_contrast, wmax)
    good = np.isfinite(off)
    if good.sum() < config.min_hash_points:
        return None
    idx = np.flatnonzero(good)
    if s[idx].max() - s[idx].min() < 0.5 * (config.hash_to_m - config.hash_from_m):
        return None
    rp = huv[good] + nrm[good] * off[good, None]
    if config.vanishing_direction:
        # the hash mark is parallel to the rink's y axis: its image passes through that axis's
        # vanishing point; only its offset is measured (robust median of the ridge points')
        vh = G @ np.array([0.0, 1.0, 0.0])
        scale = float(np.hypot(vh[0], vh[1]))
        if abs(vh[2]) * 1e8 < scale:
            ld = vh[:2] / scale
        else:
            v = vh[:2] / vh[2]
            mid = 0.5 * (a + b)
            ld = (mid - v) / np.linalg.norm(mid - v)
        nl = np.array([-ld[1], ld[0]])
        if abs(vh[2]) * 1e8 >= scale:
            # lines through v: the angle of each ridge point about v, median, back to a line
            v = vh[:2] / vh[2]
            ang = np.arctan2((rp - v) @ nl, (rp - v) @ ld)
            keep = np.ones(len(ang), bool)
            for _ in range(3):
                med = float(np.median(ang[keep]))
                res = np.abs(ang - med) * np.hypot(*(rp - v).T)
                keep = res <= max(config.outlier_px * px, 3.0 * 1.4826 * float(np.median(res)))
                if keep.sum() < config.min_hash_points:
                    return None
            c_, s_ = math.cos(med), math.sin(med)
            ld = c_ * ld + s_ * nl
            lc = v
        else:
            o = rp @ nl
            med = float(np.median(o))
            lc = med * nl
    else:
        line = _fit_line(rp, config.outlier_px * px, config.min_hash_points)
        if line is None:
            return None
        lc, ld = line
    ln = np.array([-ld[1], ld[0]])
    # 2. the arc around the foot
    cx, cy = foot.centre_xy
    r = foot.radius_m
    win = math.radians(config.arc_deg)
    cuv, _, cw = _circle_uv(G, cx, cy, r, foot.angle_rad + np.linspace(-win, win, 9))
    if not (cw > 0).all() or not np.isfinite(cuv).all():
        return None
    length = float(np.hypot(*np.diff(cuv, axis=0).T).sum())
    n = int(np.clip(length / (config.step_px * px), 16, 300))
    t = np.linspace(-win, win, n)
    guv, tang, _ = _circle_uv(G, cx, cy, r, foot.angle_rad + t)
    normal = np.column_stack([-tang[:, 1], tang[:, 0]])
    keep = (np.abs(t) > math.radians(config.gap_deg)) & inside(guv)
    if config.gap_px > 0:
        keep &= np.abs((guv - a) @ np.array([-d[1], d[0]])) > config.gap_px * px
    u = np.array([math.cos(foot.angle_rad), math.sin(foot.angle_rad)])
    wmax_a = config.max_width_factor * stroke_px(np.array([fx, fy]), u) + config.max_width_extra_px * px
    aoff = np.full(n, np.nan)
    if keep.any():
        aoff[keep] = ridge_offsets(image_bgr, guv[keep], normal[keep], config.search_px * px, config.min_contrast, wmax_a)
    aok = np.isfinite(aoff)
    ts = t / win
    left, right = ts < 0, ts > 0

    def enough(mask: npt.NDArray[np.bool_]) -> bool:
        return bool(mask.sum() >= config.min_arc_points and (mask & left).sum() >= config.min_side * left.sum()
                    and (mask & right).sum() >= config.min_side * right.sum())

    coef = None
    for _ in range(5):
        if not enough(aok):
            return None
        coef = np.polynomial.polynomial.polyfit(ts[aok], aoff[aok], 2)
        res = np.abs(aoff - np.polynomial.polynomial.polyval(ts, coef))
        tol = max(config.outlier_px * px, 3.0 * 1.4826 * float(np.median(res[aok])))
        new = aok & (res <= tol)
        if (new == aok).all():
            break
        aok = new
    if coef is None or not enough(aok):
        return None
    # 3. the crossing: the measured arc's signed distance from the measured hash line changes sign
    fine = np.linspace(-0.5, 0.5, 401)
    fuv, ft, _ = _circle_uv(G, cx, cy, r, foot.angle_rad + fine * win)
    arc = fuv + np.column_stack([-ft[:, 1], ft[:, 0]]) * np.polynomial.polynomial.polyval(fine, coef)[:, None]
    sd = (arc - lc) @ ln
    sgn = np.flatnonzero(np.sign(sd[:-1]) * np.sign(sd[1:]) <= 0)
    if len(sgn) == 0:
        return None
    i = int(sgn[np.argmin(np.abs(fine[sgn]))])
    den = sd[i] - sd[i + 1]
    f = float(sd[i] / den) if den != 0 else 0.0
    q = arc[i] + f * (arc[i + 1] - arc[i])
    if float(np.hypot(*(q - p0))) > config.max_shift_px * px:
        return None
    return np.asarray(q, np.float64)


def refine_hash_feet(
    image_bgr: npt.NDArray[np.uint8],
    points: LandmarkDetections,
    H_image_to_rink: npt.ArrayLike,
    rink: RinkTemplate = NHL,
    config: HashFootConfig = HashFootConfig(),
) -> LandmarkDetections:
    """One frame's landmark ``points`` with the hash-mark feet measured on the paint (see the
    module docstring); ``H_image_to_rink``: the frame's camera fit. Other points and feet that
    cannot be measured are unchanged; the result is sorted by score."""
    Hh, Ww = image_bgr.shape[:2]
    proj = project_group(H_image_to_rink, (Ww, Hh), rink, "circle_point")
    if proj is None:
        return points
    G, names, puv, valid, px = proj.G, proj.names, proj.uv, proj.valid, proj.px
    m = config.margin_px * px
    uv = points.uv.astype(np.float64).copy()
    score = points.score.astype(np.float32).copy()
    group = np.asarray(points.group)
    name = np.asarray(points.name)
    is_cp = group == "circle_point"
    used = np.zeros(len(points), bool)
    add_uv: list[FloatArray] = []
    ext = {e.centre_xy: e for e in circle_extremes(rink)}
    for f in hash_feet(rink):
        if f.name not in names:
            continue
        i = names.index(f.name)
        p = puv[i]
        if not valid[i] or not (m <= p[0] < Ww - m and m <= p[1] < Hh - m):
            continue
        radius_px = circle_radius_px(G, ext[f.centre_xy])
        if radius_px < config.min_radius_px * px:
            continue
        others = np.delete(np.arange(len(puv)), i)
        others = others[valid[others]]
        d_other = float(np.hypot(*(puv[others] - p).T).min()) if len(others) else np.inf
        radius = min(config.match_px * px, 0.5 * d_other)
        d = np.where(is_cp & ~used, np.hypot(uv[:, 0] - p[0], uv[:, 1] - p[1]), np.inf)
        j = int(np.argmin(d)) if len(d) else -1
        has = j >= 0 and d[j] <= radius
        if has and not (config.move and radius_px >= config.move_min_radius_px * px):
            used[j] = True
            continue
        if not has and not (config.add and radius_px >= config.add_min_radius_px * px):
            continue
        q = measure_foot(image_bgr, G, f, config)
        if q is None:
            continue
        if has:
            if float(np.hypot(*(q - uv[j]))) <= config.max_move_px * px:
                uv[j] = q
            used[j] = True
        else:
            near = np.where(is_cp, np.hypot(uv[:, 0] - q[0], uv[:, 1] - q[1]), np.inf)
            if not len(near) or float(near.min()) > radius:
                add_uv.append(q)
    return with_added_circle_points(uv, score, group, name, add_uv, config.add_score)
