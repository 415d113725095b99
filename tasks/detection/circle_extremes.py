"""Faceoff-circle extremes measured on the painted arc (Round 10, issue 3).

A faceoff circle's *extremes* (``circle_*_inner/outer/centreward/endward`` in
:func:`tasks.rink.landmarks`) are the points of the circle where its tangent is parallel to a
rink axis. No line crosses the circle there, so a heatmap has nothing sharp to lock onto and in
oblique or zoomed-in views the refiner's point slides along the arc by a few pixels
(docs/benchmarks/detection.md, Round 9 §1). Projective geometry gives the extreme a definition
that uses the image instead: the image of a tangent is tangent to the image of the circle, and
the image of a line parallel to a rink axis passes through that axis's vanishing point, so the
extreme is **the point of the painted arc in the image where the arc's tangent passes through
the vanishing point of the rink axis it is parallel to**.

:func:`measure_extreme` for one extreme:

1. *search guide*: the circle's arc projected with the frame's camera fit, ``window_deg``
   either side of the extreme (samples near the hash marks' feet skipped: the hash marks run
   along the normal there);
2. *ridge*: along the guide's normal at each sample, the red paint's profile (``R − G`` of the
   BGR image, bilinear, ``search_px`` either side); the local maximum nearest the guide with
   contrast ≥ ``min_contrast`` (not the strongest: the boards' red stripe is stronger) whose
   half-height run is no wider than the projected stroke allows; its sub-pixel centre (the run's
   centroid) is a ridge point;
3. a polynomial (``degree``) of the ridge's offset from the guide along the guide's parameter,
   fitted with outliers (players, other paint) dropped by residual, gives the measured arc;
4. the extreme is where the angle of that arc's points seen from the vanishing point is
   extremal (the tangent from the vanishing point), the vertex of a parabola through the
   extremal sample of a fine grid.

What is measured and what is borrowed: the point lies on the measured ridge of the red arc
(its position across the arc is the ridge's; along the arc, the tangency of the measured ridge).
The camera fit supplies only the identity of the extreme, the search guide, and the direction of
the rink axis (its vanishing point). The fit's projection of the extreme itself is never
reported: with the guide a few pixels off, the result moves by a fraction of that (unit test:
2.9 px off → within 1 px of truth; ``passes=2``: 0.5 px).

:func:`refine_circle_extremes` applies this to one frame's points: a ``circle_point`` detection
nearest to an extreme's projection (closer than half the distance to the next
``circle_point`` projection and ≤ ``match_px``) is moved onto the measured extreme when that lies
≤ ``max_move_px`` from it; with ``add``, an extreme with no detection gets the measured point
(only on circles ≥ ``add_min_radius_px`` in the image: in wide views the extremes the detector
misses are mostly hidden behind the near boards, and the search finds the boards' stripe there —
docs/benchmarks/detection.md, Round 10 §5).
All pixel settings are at the 1280-px-wide scale and scale with the frame width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]

#: the four extremes of a circle (name suffixes of :func:`tasks.rink.landmarks`)
_EXTREMES = ("inner", "outer", "centreward", "endward")


@dataclass(frozen=True)
class CircleExtremeConfig:
    """Settings of :func:`measure_extreme` / :func:`refine_circle_extremes` (px at 1280 px wide).

    Attributes:
        window_deg: the arc used, this many degrees of the rink circle either side of the extreme.
        feet_gap_deg: samples closer than this (degrees of the circle) to a hash mark's foot are skipped.
        search_px: the ridge is searched this far either side of the guide, along its normal.
        step_px: spacing of the guide's samples along the arc (and of the profile samples / 2).
        min_contrast: least height of the red profile's peak above its lowest value (R − G levels).
        degree: degree of the ridge-offset polynomial along the arc.
        outlier_px: ridge points farther than this from the fitted polynomial are dropped (refit).
        min_points: fewest ridge points kept.
        min_side: on each side of the guide's extreme, at least this share of the samples must
            give kept ridge points (a tangent point is not extrapolated).
        max_shift_px: the measured extreme may lie at most this far from the guide's projection.
        match_px: a detection farther than this from the extreme's projection is not that extreme.
        max_move_px: a detection is moved only when the measured extreme is this close to it.
        min_move_px: ... and at least this far from it (a detection already this close to the
            measured arc point stays where the detector put it). 0: every one within reach moves.
        add: an extreme's projection with no detection gets the measured point (score ``add_score``).
        add_score: see ``add``.
        add_min_radius_px: points are added only on circles at least this large in the image
            (:func:`circle_radius_px`): in wide views the detector misses mostly extremes hidden
            behind the near boards, where the ridge search finds the boards' red stripe instead.
        passes: 2: measure again around the first pass's result (see :func:`measure_extreme`).
        min_radius_px: circles whose image is smaller (mean distance of the guide's samples from
            the projected centre) are left alone (too few pixels to measure a tangent).
        margin_px: the extreme's projection must lie this far inside the image.
        line_width_m: the painted circle's stroke width (2 in).
        max_width_factor: a ridge run wider than this × the stroke's projected width
            + ``max_width_extra_px`` is not the stroke.
        max_width_extra_px: see ``max_width_factor``.
        extremes: which extremes are measured (``inner``, ``outer``, ``centreward``, ``endward``).
        max_along_px: when set, a measured extreme is dropped when its along-arc uncertainty
            exceeds this: the ridge residuals' RMS × the arc's radius of curvature there / half
            the measured span's length (a flat arc does not fix a tangent point). None: off.
        large_min_side: when set (Round 11), on circles at least ``add_min_radius_px`` in the
            image (zoomed-in and close views, where the arc often leaves the frame or passes
            behind a player on one side of the extreme) this replaces ``min_side``. None: off.
        large_max_move_px: when set (Round 11), on those circles this replaces ``max_move_px``
            (a large arc's tangent point is measured well; the refiner's point may sit farther
            along it). None: off.
    """

    window_deg: float = 30.0
    feet_gap_deg: float = 3.0
    search_px: float = 8.0
    step_px: float = 1.0
    min_contrast: float = 20.0
    degree: int = 2
    outlier_px: float = 1.0
    min_points: int = 12
    min_side: float = 0.3
    max_shift_px: float = 10.0
    match_px: float = 10.0
    max_move_px: float = 8.0
    min_move_px: float = 0.0
    add: bool = True
    add_score: float = 0.3
    add_min_radius_px: float = 110.0
    passes: int = 1
    min_radius_px: float = 0.0
    margin_px: float = 4.0
    line_width_m: float = 2 * 0.0254
    extremes: tuple[str, ...] = _EXTREMES
    max_along_px: float | None = None
    max_width_factor: float = 2.0
    max_width_extra_px: float = 3.0
    large_min_side: float | None = None
    large_max_move_px: float | None = None

    def __post_init__(self) -> None:
        for name in ("window_deg", "search_px", "step_px", "outlier_px", "max_shift_px", "match_px", "max_move_px"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        for name in ("feet_gap_deg", "min_contrast", "min_radius_px", "margin_px", "min_move_px", "add_min_radius_px", "line_width_m", "max_width_factor", "max_width_extra_px"):
            if not getattr(self, name) >= 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number >= 0")
        if not 1 <= self.degree <= 4:
            raise InvalidArgumentError("degree", self.degree, "an integer in 1..4")
        if self.min_points < self.degree + 2:
            raise InvalidArgumentError("min_points", self.min_points, f"an integer >= degree + 2 = {self.degree + 2}")
        if not 0.0 <= self.min_side <= 1.0:
            raise InvalidArgumentError("min_side", self.min_side, "a share in [0, 1]")
        bad = [x for x in self.extremes if x not in _EXTREMES]
        if bad or not self.extremes:
            raise InvalidArgumentError("extremes", self.extremes, f"a non-empty subset of {_EXTREMES}")
        if self.max_along_px is not None and not self.max_along_px > 0:
            raise InvalidArgumentError("max_along_px", self.max_along_px, "None or a number > 0")
        if self.large_min_side is not None and not 0.0 <= self.large_min_side <= 1.0:
            raise InvalidArgumentError("large_min_side", self.large_min_side, "None or a share in [0, 1]")
        if self.large_max_move_px is not None and not self.large_max_move_px > 0:
            raise InvalidArgumentError("large_max_move_px", self.large_max_move_px, "None or a number > 0")
        if self.passes not in (1, 2, 3):
            raise InvalidArgumentError("passes", self.passes, "1, 2 or 3")
        if not 0.0 < self.add_score < 1.0:
            raise InvalidArgumentError("add_score", self.add_score, "a number in (0, 1)")


@dataclass(frozen=True)
class CircleExtreme:
    """One extreme of a template faceoff circle (rink metres).

    Attributes:
        name: the landmark's name (``circle_<x>_<y>_<which>``).
        centre_xy: the circle's centre; radius_m: its radius.
        angle_rad: the extreme's angle on the circle (from the rink's +x axis).
        axis_xy: the rink direction its tangent is parallel to ((1, 0) or (0, 1)).
        feet_rad: angles of the circle's hash-mark feet (skipped in the ridge search).
    """

    name: str
    centre_xy: tuple[float, float]
    radius_m: float
    angle_rad: float
    axis_xy: tuple[float, float]
    feet_rad: tuple[float, ...]


def circle_extremes(rink: RinkTemplate = NHL) -> list[CircleExtreme]:
    """The 16 extremes of the template's four end-zone faceoff circles (the names of
    :func:`tasks.rink.landmarks`)."""
    r = rink.faceoff_circle_radius_m
    g = rink.hash_half_gap_m
    foot = math.sqrt(r**2 - g**2)
    out = []
    for nx, sx in (("left", -1.0), ("right", 1.0)):
        for ny, sy in (("near", -1.0), ("far", 1.0)):
            cx, cy = sx * rink.end_spot_x_m, sy * rink.spot_offset_y_m
            feet = tuple(math.atan2(hy * foot, hx * g) for hy in (-1.0, 1.0) for hx in (-1.0, 1.0))
            for which in _EXTREMES:
                if which in ("inner", "outer"):
                    uy = -sy if which == "inner" else sy
                    ang, axis = math.atan2(uy, 0.0), (1.0, 0.0)
                else:
                    ux = -sx if which == "centreward" else sx
                    ang, axis = math.atan2(0.0, ux), (0.0, 1.0)
                out.append(CircleExtreme(f"circle_{nx}_{ny}_{which}", (cx, cy), r, ang, axis, feet))
    return out


def _check_names(rink: RinkTemplate) -> None:
    """The extremes' names and places must be the template's (a renamed landmark fails loudly)."""
    from tasks.rink import landmark_table

    table = landmark_table(rink)
    for e in circle_extremes(rink):
        lm = table.get(e.name)
        p = (e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad), e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad))
        if lm is None or abs(lm.x_m - p[0]) > 1e-6 or abs(lm.y_m - p[1]) > 1e-6:
            raise InvalidArgumentError("circle extreme", e.name, f"a landmark of rink '{rink.name}' at {p}")


def red_response(image_bgr: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """(H, W) float32 ``R − G`` of a BGR image, clipped at 0: red paint is high, white ice and
    blue paint are not."""
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise InvalidArgumentError("image_bgr", image_bgr.shape, "(H, W, 3)")
    r = image_bgr[:, :, 2].astype(np.float32) - image_bgr[:, :, 1].astype(np.float32)
    return np.maximum(r, 0.0)


def _apply(G: FloatArray, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rink points (N, 2) through the rink→image homography ``G``: pixels (N, 2) and w (N,)."""
    h = np.column_stack([xy, np.ones(len(xy))]) @ G.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:3], h[:, 2]


def _circle_uv(G: FloatArray, cx: float, cy: float, r: float, th: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Image points (N, 2) of the rink circle at angles ``th`` (N,), their unit tangents (N, 2)
    along increasing angle (exact derivative of the projective map) and w (N,)."""
    c, s = np.cos(th), np.sin(th)
    h = np.column_stack([cx + r * c, cy + r * s, np.ones(len(th))]) @ G.T
    dh = np.column_stack([-r * s, r * c, np.zeros(len(th))]) @ G.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[:, :2] / h[:, 2:3]
        d = (dh[:, :2] * h[:, 2:3] - h[:, :2] * dh[:, 2:3]) / (h[:, 2:3] ** 2)
        tang = d / np.linalg.norm(d, axis=1, keepdims=True)
    return uv, tang, h[:, 2]


def rink_to_image(H_image_to_rink: npt.ArrayLike, image_wh: tuple[int, int]) -> FloatArray | None:
    """The (3, 3) rink→image homography of an image→rink one, scaled so that ice points in front
    of the camera have w > 0 (the image centre's ice point does); None when singular."""
    Hm = np.asarray(H_image_to_rink, np.float64)
    try:
        G = np.linalg.inv(Hm)
    except np.linalg.LinAlgError:
        return None
    c = Hm @ np.array([image_wh[0] / 2.0, image_wh[1] / 2.0, 1.0])
    if not np.isfinite(G).all() or abs(c[2]) < 1e-12:
        return None
    w = (G @ (c / c[2]))[2]
    return np.asarray(G if w > 0 else -G, np.float64)


@dataclass(frozen=True)
class ProjectedGroup:
    """A landmark group of the rink catalogue projected into one frame (:func:`project_group`)."""

    G: FloatArray  # (3, 3) rink → image, w > 0 in front of the camera
    names: list[str]  # the group's landmark names, catalogue order
    uv: FloatArray  # (K, 2) their projections
    valid: npt.NDArray[np.bool_]  # (K,) in front of the camera and finite
    px: float  # pixels per pixel at 1280 wide (the measurement steps' scale)


def project_group(H_image_to_rink: npt.ArrayLike, image_wh: tuple[int, int], rink: RinkTemplate,
                  group: str) -> ProjectedGroup | None:
    """The catalogue landmarks of ``group`` projected through a frame's camera fit; None when
    the fit is singular. Shared by the paint-measurement steps (extremes, hash feet, crease apexes)."""
    G = rink_to_image(H_image_to_rink, image_wh)
    if G is None:
        return None
    from tasks.homography.identity import catalogue

    cat = catalogue(rink)
    sel = np.asarray(cat.group_of) == group
    puv, pw = _apply(G, np.asarray(cat.xy, np.float64)[sel])
    return ProjectedGroup(G, [str(n) for n in np.asarray(cat.names)[sel]], puv,
                          (pw > 0) & np.isfinite(puv).all(axis=1), image_wh[0] / 1280.0)


def ridge_offsets(
    image_bgr: npt.NDArray[np.uint8], guide_uv: FloatArray, normal_uv: FloatArray, search_px: float, min_contrast: float,
    max_width_px: float = np.inf,
) -> FloatArray:
    """(N,) sub-pixel offset of the red ridge from each guide point (N, 2) along its unit normal
    (N, 2), searched ``search_px`` either side (pixel centres at ``col + 0.5``) in the
    :func:`red_response` of ``image_bgr`` (computed over the samples' bounding box only).

    Per profile, the local maximum nearest the guide whose height above the profile's minimum is
    ≥ ``min_contrast`` is the stroke (not the strongest: the boards' red stripe or a hash mark may
    be stronger); its centre is the centroid of the run above half that height around it. NaN
    where there is no such peak, the run touches the window's ends or is wider than
    ``max_width_px``."""
    n = len(guide_uv)
    if n == 0:
        return np.zeros(0)
    step = 0.5
    k = math.ceil(search_px / step)
    offs = np.arange(-k, k + 1, dtype=np.float64) * step
    K = len(offs)
    # frame pixels have their centres at (col + 0.5, row + 0.5) (tasks.synth.scene); cv2 at (col, row)
    mx = (guide_uv[:, None, 0] - 0.5 + offs[None, :] * normal_uv[:, None, 0]).astype(np.float32)
    my = (guide_uv[:, None, 1] - 0.5 + offs[None, :] * normal_uv[:, None, 1]).astype(np.float32)
    Hh, Ww = image_bgr.shape[:2]
    x0 = int(np.clip(math.floor(float(mx.min())) - 1, 0, Ww))
    x1 = int(np.clip(math.ceil(float(mx.max())) + 2, 0, Ww))
    y0 = int(np.clip(math.floor(float(my.min())) - 1, 0, Hh))
    y1 = int(np.clip(math.ceil(float(my.max())) + 2, 0, Hh))
    if x1 <= x0 or y1 <= y0:
        return np.full(n, np.nan)
    response = red_response(image_bgr[y0:y1, x0:x1])
    prof = cv2.remap(response, mx - x0, my - y0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0).astype(np.float64)
    inside = (prof >= 0).all(axis=1)
    lo = prof.min(axis=1)
    peak = np.zeros_like(prof, bool)
    peak[:, 1:-1] = (prof[:, 1:-1] >= prof[:, :-2]) & (prof[:, 1:-1] > prof[:, 2:]) & (prof[:, 1:-1] - lo[:, None] >= min_contrast)
    dist = np.where(peak, np.abs(offs)[None, :], np.inf)
    j = np.argmin(dist, axis=1)
    rows = np.arange(n)
    ok = inside & np.isfinite(dist[rows, j])
    half = lo + 0.5 * (prof[rows, j] - lo)
    below = prof < half[:, None]
    idx = np.arange(K)[None, :]
    left = np.where(below & (idx < j[:, None]), idx, -1).max(axis=1)
    right = np.where(below & (idx > j[:, None]), idx, K).min(axis=1)
    ok &= (left >= 0) & (right <= K - 1) & ((right - left - 1) * step <= max_width_px)
    run = (idx > left[:, None]) & (idx < right[:, None])
    w = np.where(run, prof - half[:, None], 0.0)
    tot = w.sum(axis=1)
    ok &= tot > 0
    out = np.full(n, np.nan)
    out[ok] = (w[ok] * offs[None, :]).sum(axis=1) / tot[ok]
    return out


def _angle_about(v: FloatArray | None, direction: FloatArray, ref: FloatArray, pts: FloatArray) -> FloatArray:
    """Signed angle (rad) of each point (N, 2) seen from the finite vanishing point ``v``
    relative to ``ref``; for a vanishing point at infinity (``v`` None) the signed distance
    across ``direction`` (both are extremal at the tangent from the vanishing point)."""
    if v is None:
        d = direction / np.linalg.norm(direction)
        return np.asarray(d[0] * (pts[:, 1] - ref[1]) - d[1] * (pts[:, 0] - ref[0]), np.float64)
    a = ref - v
    b = pts - v
    return np.asarray(np.arctan2(a[0] * b[:, 1] - a[1] * b[:, 0], a[0] * b[:, 0] + a[1] * b[:, 1]), np.float64)


def measure_extreme(
    image_bgr: npt.NDArray[np.uint8],
    G: FloatArray,
    extreme: CircleExtreme,
    config: CircleExtremeConfig = CircleExtremeConfig(),
) -> npt.NDArray[np.float64] | None:
    """The image point (2,) of ``extreme`` on the painted arc (see the module docstring), or None
    when the arc is not measured well enough. ``image_bgr``: the frame (H, W, 3) uint8;
    ``G``: (3, 3) rink→image homography of the frame's camera fit, w > 0 in front of the camera
    (:func:`rink_to_image`; the search guide and the rink axis's vanishing point only).

    With ``config.passes`` 2 the guide is moved by the first pass's correction (a translation
    in the image) and the arc measured again around it (the ridge-offset polynomial then models
    a smaller offset); the vanishing point stays the fit's."""
    vh = G @ np.array([extreme.axis_xy[0], extreme.axis_xy[1], 0.0])
    p0, w0 = _apply(G, np.array([[extreme.centre_xy[0] + extreme.radius_m * math.cos(extreme.angle_rad),
                                  extreme.centre_xy[1] + extreme.radius_m * math.sin(extreme.angle_rad)]]))
    if not (w0[0] > 0 and np.isfinite(p0).all()):
        return None
    q = _measure_once(image_bgr, G, extreme, config, vh, p0[0])
    for _ in range(config.passes - 1):
        if q is None:
            break
        d = q - p0[0]
        q2 = _measure_once(image_bgr, np.array([[1.0, 0.0, d[0]], [0.0, 1.0, d[1]], [0.0, 0.0, 1.0]]) @ G, extreme, config,
                           vh, p0[0])
        q = q2 if q2 is not None else q
    return q


def _measure_once(
    image_bgr: npt.NDArray[np.uint8], G: FloatArray, extreme: CircleExtreme, config: CircleExtremeConfig,
    vh: FloatArray, ref: FloatArray,
) -> npt.NDArray[np.float64] | None:
    """One pass of :func:`measure_extreme` with the guide ``G`` and the vanishing point ``vh``
    (homogeneous); ``ref``: the fit's projection of the extreme (``max_shift_px``)."""
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    cx, cy = extreme.centre_xy
    r = extreme.radius_m
    p0, w0 = _apply(G, np.array([[cx + r * math.cos(extreme.angle_rad), cy + r * math.sin(extreme.angle_rad)]]))
    if not (w0[0] > 0 and np.isfinite(p0).all()):
        return None
    # guide samples: ~step_px apart in the image
    win = math.radians(config.window_deg)
    coarse = extreme.angle_rad + np.linspace(-win, win, 33)
    cuv, _, cw = _circle_uv(G, cx, cy, r, coarse)
    if not (cw > 0).all() or not np.isfinite(cuv).all():
        return None
    length = float(np.hypot(*np.diff(cuv, axis=0).T).sum())
    centre_uv, _ = _apply(G, np.array([[cx, cy]]))
    if float(np.hypot(*(cuv - centre_uv[0]).T).mean()) < config.min_radius_px * px:
        return None
    n = int(np.clip(length / (config.step_px * px), 16, 400))
    t = np.linspace(-win, win, n)
    th = extreme.angle_rad + t
    guv, tang, _ = _circle_uv(G, cx, cy, r, th)
    normal = np.column_stack([-tang[:, 1], tang[:, 0]])
    gap = math.radians(config.feet_gap_deg)
    keep = np.ones(n, bool)
    for f in extreme.feet_rad:
        keep &= np.abs(np.angle(np.exp(1j * (th - f)))) > gap
    keep &= (guv[:, 0] >= 0) & (guv[:, 0] < Ww) & (guv[:, 1] >= 0) & (guv[:, 1] < Hh)
    off = np.full(n, np.nan)
    idx = np.flatnonzero(keep)
    # the stroke's width in the image at the extreme (the painted line is 2 in wide)
    hw = 0.5 * config.line_width_m
    u = np.array([math.cos(extreme.angle_rad), math.sin(extreme.angle_rad)])
    edges, _ = _apply(G, np.array([[cx, cy]]) + np.array([[r - hw], [r + hw]]) * u)
    width = float(np.hypot(*(edges[1] - edges[0])))
    max_width = config.max_width_factor * width + config.max_width_extra_px * px
    off[idx] = ridge_offsets(image_bgr, guv[idx], normal[idx], config.search_px * px, config.min_contrast, max_width)
    ok = np.isfinite(off)
    # robust polynomial of the offset along the arc (t scaled to [-1, 1])
    ts = t / win
    left, right = ts < 0, ts > 0

    def enough(mask: npt.NDArray[np.bool_]) -> bool:
        return bool(mask.sum() >= config.min_points and (mask & left).sum() >= config.min_side * left.sum()
                    and (mask & right).sum() >= config.min_side * right.sum())

    coef = None
    tol = np.inf
    for _ in range(5):
        if not enough(ok):
            return None
        coef = np.polynomial.polynomial.polyfit(ts[ok], off[ok], config.degree)
        res = np.abs(off - np.polynomial.polynomial.polyval(ts, coef))
        # residual cut: 3 robust sigmas, never below outlier_px (the first passes drop gross outliers)
        tol = max(config.outlier_px * px, 3.0 * 1.4826 * float(np.median(res[ok])))
        new_ok = ok & (res <= tol)
        if (new_ok == ok).all():
            break
        ok = new_ok
    if coef is None or not enough(ok):
        return None
    rms = float(np.sqrt(np.mean((off[ok] - np.polynomial.polynomial.polyval(ts[ok], coef)) ** 2)))
    # the measured arc on a fine grid over the measured span, and its tangent from the vanishing point
    lo, hi = float(ts[ok].min()), float(ts[ok].max())
    fine_t = np.linspace(lo, hi, 801)
    fth = extreme.angle_rad + fine_t * win
    fuv, ft, _ = _circle_uv(G, cx, cy, r, fth)
    arc = fuv + np.column_stack([-ft[:, 1], ft[:, 0]]) * np.polynomial.polynomial.polyval(fine_t, coef)[:, None]
    scale = float(np.hypot(vh[0], vh[1]))
    v = None if abs(vh[2]) * 1e8 < scale else vh[:2] / vh[2]
    ang = _angle_about(v, vh[:2], p0[0], arc)
    # the extremum nearest the guide's extreme: the angle is a smooth bump; take the sign of its curvature there
    curv = np.polynomial.polynomial.polyfit(fine_t, ang, 2)[2]
    j = int(np.argmax(ang)) if curv < 0 else int(np.argmin(ang))
    if j == 0 or j == len(ang) - 1:
        return None  # no tangent point inside the measured span
    y0, y1, y2 = ang[j - 1], ang[j], ang[j + 1]
    den = y0 - 2 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    frac = float(np.clip(frac, -1.0, 1.0))
    k = j + frac
    k0 = math.floor(k)
    k1 = min(k0 + 1, len(arc) - 1)
    pt = arc[k0] + (k - k0) * (arc[k1] - arc[k0])
    if float(np.hypot(*(pt - ref))) > config.max_shift_px * px:
        return None
    if config.max_along_px is not None:
        h = min(10, j, len(arc) - 1 - j)
        d1 = arc[j + h] - arc[j - h]
        d2 = arc[j + h] - 2 * arc[j] + arc[j - h]
        cross = abs(d1[0] * d2[1] - d1[1] * d2[0])
        rc = float(np.hypot(*d1)) ** 3 / (4.0 * cross) if cross > 0 else np.inf  # |x'|^3 / |x' × x''|
        half_span = 0.5 * float(np.hypot(*np.diff(arc, axis=0).T).sum())
        if rms * rc / max(half_span, 1e-9) > config.max_along_px * px:
            return None
    return np.asarray(pt, np.float64)


def circle_radius_px(G: FloatArray, extreme: CircleExtreme) -> float:
    """Mean distance (px) of the circle's image from its projected centre (its size in the image)."""
    th = np.linspace(0.0, 2 * math.pi, 33)[:-1]
    cx, cy = extreme.centre_xy
    uv, _, w = _circle_uv(G, cx, cy, extreme.radius_m, th)
    c, wc = _apply(G, np.array([[cx, cy]]))
    if not (w > 0).all() or not wc[0] > 0:
        return 0.0
    return float(np.hypot(*(uv - c[0]).T).mean())


def refine_circle_extremes(
    image_bgr: npt.NDArray[np.uint8],
    points: LandmarkDetections,
    H_image_to_rink: npt.ArrayLike,
    rink: RinkTemplate = NHL,
    config: CircleExtremeConfig = CircleExtremeConfig(),
) -> LandmarkDetections:
    """One frame's landmark ``points`` with the faceoff-circle extremes measured on the arc (see
    the module docstring); ``H_image_to_rink``: the frame's camera fit. Points of other groups
    and extremes that cannot be measured are returned unchanged; the result is sorted by score."""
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
    moved = np.zeros(len(points), bool)
    add_uv: list[npt.NDArray[np.float64]] = []
    large_cfg = config
    if config.large_min_side is not None or config.large_max_move_px is not None:
        from dataclasses import replace

        large_cfg = replace(config, min_side=config.min_side if config.large_min_side is None else config.large_min_side,
                            max_move_px=config.max_move_px if config.large_max_move_px is None else config.large_max_move_px)
    for e in circle_extremes(rink):
        if e.name not in names or not e.name.endswith(tuple("_" + x for x in config.extremes)):
            continue
        i = names.index(e.name)
        p = puv[i]
        if not valid[i] or not (m <= p[0] < Ww - m and m <= p[1] < Hh - m):
            continue
        others = np.delete(np.arange(len(puv)), i)
        others = others[valid[others]]
        d_other = float(np.hypot(*(puv[others] - p).T).min()) if len(others) else np.inf
        radius = min(config.match_px * px, 0.5 * d_other)
        d = np.where(is_cp & ~moved, np.hypot(uv[:, 0] - p[0], uv[:, 1] - p[1]), np.inf)
        j = int(np.argmin(d)) if len(d) else -1
        has = j >= 0 and d[j] <= radius
        large = circle_radius_px(G, e) >= config.add_min_radius_px * px
        if not has and not (config.add and large):
            continue
        cfg_e = large_cfg if large else config
        q = measure_extreme(image_bgr, G, e, cfg_e)
        if q is None:
            continue
        if has:
            dq = float(np.hypot(*(q - uv[j])))
            if dq <= cfg_e.max_move_px * px:
                if dq >= config.min_move_px * px:
                    uv[j] = q
                moved[j] = True  # this extreme's detection (moved or kept)
        else:
            near = np.where(is_cp, np.hypot(uv[:, 0] - q[0], uv[:, 1] - q[1]), np.inf)
            if not len(near) or float(near.min()) > radius:
                add_uv.append(q)
    return with_added_circle_points(uv, score, group, name, add_uv, config.add_score)


def with_added_circle_points(uv: npt.ArrayLike, score: npt.ArrayLike, group: npt.ArrayLike, name: npt.ArrayLike,
                             add_uv: list[npt.NDArray[np.float64]], add_score: float) -> LandmarkDetections:
    """The frame's points (moved in place) plus ``add_uv`` as new unnamed ``circle_point``
    detections at ``add_score``, sorted by score (stable): the common end of the paint steps
    (circle extremes, hash-mark feet, camera-free extremes, the circle refit)."""
    uv, score, group, name = np.asarray(uv), np.asarray(score), np.asarray(group), np.asarray(name)
    if add_uv:
        uv = np.concatenate([uv, np.asarray(add_uv)])
        score = np.concatenate([score, np.full(len(add_uv), add_score, np.float32)])
        group = np.concatenate([group, np.full(len(add_uv), "circle_point")])
        name = np.concatenate([name, np.full(len(add_uv), "")])
    order = np.argsort(-score, kind="stable")
    return LandmarkDetections(uv[order].astype(np.float32), score[order], group[order], name[order])
