"""Faceoff-spot centres measured on the painted disc (Round 12, issue 3).

In zoomed-in views the refiner's faceoff-spot point often sits 3–8 px from the spot's centre
(docs/benchmarks/detection.md, Round 12 §1): the red disc is 20–80 px wide there, much larger
than the heatmap's crop resolution, and partly cut by the frame edge or hidden by a player.
The disc itself is a precise target: its outline in the image is an ellipse (the image of a
circle), and the spot's centre is the image of the circle's centre.

:func:`measure_spot` for one spot detection ``uv0``:

1. *levels*: in a window around ``uv0``, the red response (``R − G``) of the disc (the highest
   smoothed response within ``seed_px`` of ``uv0``) and of the ice (the window's median); the
   edge level is halfway between (a blurred step's half-height point is its edge);
2. *rough disc*: the connected component of the response above that level that covers ``uv0``'s
   neighbourhood, its centroid the start of the rays (rejected when it is too large: a red line
   or a player's jersey, not a spot);
3. *edge points*: along ``rays`` rays from there, the first sub-pixel crossing of the edge level
   (bilinear profile, pixel centres at ``col + 0.5``); a ray counts only when the pixels just
   beyond the crossing look like ice (bright, unsaturated, or the ice's shadow): a crossing onto
   a player, a stick or the frame edge is the occluder's outline, not the disc's;
4. *ellipse*: a direct least-squares ellipse (``cv2.fitEllipseDirect``) through the edge points,
   refitted without points farther than ``outlier_px`` (or 3 robust sigmas) from it; at least
   ``min_points`` points spread over ``min_coverage`` of the rays' directions;
5. *centre*: the ellipse's centre, corrected, when a camera fit is given, by the offset between
   the projected spot centre and the centre of the projected spot's ellipse (perspective moves
   the image of a circle's centre off the ellipse's centre; a fraction of a pixel at these sizes).

What is measured and what is borrowed: the point is the centre of the disc's outline measured in
this frame. The camera fit (optional) supplies only the sub-pixel perspective correction of step 5
and, in :func:`refine_spots`, which detections are spots and where a missing one is expected.

:func:`refine_spots` applies this to one frame's points: each ``faceoff_spot`` detection is moved
onto its measured centre when that lies ≤ ``max_move_px`` from it. All pixel settings are at the
1280-px-wide scale and scale with the frame width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SpotCentreConfig:
    """Settings of :func:`measure_spot` / :func:`refine_spots` (px at 1280 px wide).

    Attributes:
        window_px: half-size of the window around the detection (the disc must fit in it).
        seed_px: the disc's level is the highest smoothed response this close to the detection.
        min_contrast: least disc − ice response (``R − G`` levels).
        max_area_share: a component covering more than this share of the window is not a spot.
        min_area_px: fewest pixels of the component (smaller spots are left to the detector).
        rays: number of rays from the rough centre.
        min_points: fewest edge points kept for the ellipse.
        min_coverage: the kept points' rays must span at least this share of the 360°
            (a half-hidden disc still gives a centre; a sliver does not).
        outlier_px: edge points farther than this from the first ellipse are dropped (refit);
            3 robust sigmas when larger.
        max_rms_px: the kept points' RMS distance from the ellipse must not exceed this.
        max_move_px: a detection is moved only when the measured centre is this close to it.
        ice_max_sat: the pixels beyond an edge count as ice when their max − min channel is at
            most this ...
        ice_min_bright: ... and their mean channel is at least this share of the window's ice
            level (the ice's shadows pass, skates and dark jerseys do not).
        min_score: detections with a lower score are left alone.
        min_diameter_px: discs whose measured major axis is smaller are left to the detector
            (in wide views, ~12 px spots, the heatmap peak is more precise than the outline).
        skip_cut: discs cut by the frame edge are left to the detector.
        shape_rays: the rays' directions are spread evenly over the component's moment ellipse
            (its parametric angle), so that an elongated disc's ends get as many edge points as
            its sides; coverage is then measured on that angle. False: even in image angle.
        ice_max_chroma: when set, the pixels beyond an edge must also have the ice's
            chromaticity (``B, G, R`` / their sum) within this (a light-coloured occluder is not
            ice). None: off.
    """

    window_px: float = 48.0
    seed_px: float = 4.0
    min_contrast: float = 40.0
    max_area_share: float = 0.5
    min_area_px: float = 12.0
    rays: int = 72
    min_points: int = 12
    min_coverage: float = 0.65
    outlier_px: float = 0.75
    max_rms_px: float = 0.6
    max_move_px: float = 8.0
    ice_max_sat: float = 40.0
    ice_min_bright: float = 0.45
    min_score: float = 0.0
    min_diameter_px: float = 24.0
    shape_rays: bool = True
    ice_max_chroma: float | None = None
    skip_cut: bool = False

    def __post_init__(self) -> None:
        for name in ("window_px", "seed_px", "outlier_px", "max_rms_px", "max_move_px"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        for name in ("min_contrast", "min_area_px", "ice_max_sat", "ice_min_bright", "min_score", "min_diameter_px"):
            if not getattr(self, name) >= 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number >= 0")
        if not 0.0 < self.max_area_share <= 1.0:
            raise InvalidArgumentError("max_area_share", self.max_area_share, "a share in (0, 1]")
        if not 0.0 <= self.min_coverage <= 1.0:
            raise InvalidArgumentError("min_coverage", self.min_coverage, "a share in [0, 1]")
        if self.rays < 8:
            raise InvalidArgumentError("rays", self.rays, "an integer >= 8")
        if self.min_points < 6:
            raise InvalidArgumentError("min_points", self.min_points, "an integer >= 6")


def _ellipse_distance(pts: FloatArray, ell: Any) -> FloatArray:
    """Approximate distance (px) of points (N, 2) from an ellipse in OpenCV's (centre, axes, angle°)
    form: |F| / |∇F| of F = x²/a² + y²/b² − 1 in the ellipse's own frame (first order, exact on it)."""
    (cx, cy), (w, h), ang = ell
    a2, b2 = (0.5 * w) ** 2, (0.5 * h) ** 2
    t = math.radians(ang)
    c, s = math.cos(t), math.sin(t)
    d = pts - np.array([cx, cy])
    x = d[:, 0] * c + d[:, 1] * s
    y = -d[:, 0] * s + d[:, 1] * c
    F = x * x / a2 + y * y / b2 - 1.0
    g = 2.0 * np.hypot(x / a2, y / b2)
    return np.asarray(np.abs(F) / np.maximum(g, 1e-12), np.float64)


def spot_perspective_offset(G: FloatArray, centre_xy: tuple[float, float], radius_m: float) -> FloatArray | None:
    """(2,) image offset of the projected circle centre from the centre of the projected circle's
    ellipse (rink→image ``G``, w > 0 in front), or None where the circle is not in front."""
    th = np.linspace(0.0, 2 * math.pi, 73)[:-1]
    xy = np.column_stack([centre_xy[0] + radius_m * np.cos(th), centre_xy[1] + radius_m * np.sin(th), np.ones(len(th))])
    h = xy @ G.T
    c = G @ np.array([centre_xy[0], centre_xy[1], 1.0])
    if not (h[:, 2] > 0).all() or not c[2] > 0:
        return None
    uv = h[:, :2] / h[:, 2:3]
    if not np.isfinite(uv).all():
        return None
    (ex, ey), _, _ = cv2.fitEllipseDirect(uv.astype(np.float32))
    return np.array([c[0] / c[2] - ex, c[1] / c[2] - ey], np.float64)


def measure_spot(
    image_bgr: npt.NDArray[np.uint8],
    uv0: npt.ArrayLike,
    config: SpotCentreConfig = SpotCentreConfig(),
    offset: FloatArray | None = None,
) -> FloatArray | None:
    """The image point (2,) of the centre of the red disc at the detection ``uv0`` (px, pixel
    centres at ``col + 0.5``), or None when the disc's outline is not measured well enough.
    ``offset``: the perspective correction added to the ellipse's centre
    (:func:`spot_perspective_offset`; None: none)."""
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise InvalidArgumentError("image_bgr", image_bgr.shape, "(H, W, 3)")
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    u0, v0 = (float(x) for x in np.asarray(uv0, np.float64).reshape(2))
    if not (0 <= u0 < Ww and 0 <= v0 < Hh):
        return None
    half = config.window_px * px
    x0, x1 = max(0, math.floor(u0 - half)), min(Ww, math.ceil(u0 + half) + 1)
    y0, y1 = max(0, math.floor(v0 - half)), min(Hh, math.ceil(v0 + half) + 1)
    crop = image_bgr[y0:y1, x0:x1]
    if crop.shape[0] < 5 or crop.shape[1] < 5:
        return None
    cf = crop.astype(np.float32)
    resp = cf[:, :, 2] - cf[:, :, 1]
    # crop pixel (col, row) has its centre at (x0 + col + 0.5, y0 + row + 0.5)
    cu, cv = u0 - x0 - 0.5, v0 - y0 - 0.5
    sm = cv2.GaussianBlur(resp, (0, 0), 1.0)
    rr, cc = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
    near = (cc - cu) ** 2 + (rr - cv) ** 2 <= (config.seed_px * px) ** 2
    if not near.any():
        return None
    hi = float(sm[near].max())
    lo = float(np.median(resp))
    if hi - lo < config.min_contrast:
        return None
    level = 0.5 * (hi + lo)
    mask = (resp > level).astype(np.uint8)
    _, lab, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    labs = lab[near & (mask > 0)]
    if len(labs) == 0:
        return None
    k = int(np.bincount(labs).argmax())
    area = float(stats[k, cv2.CC_STAT_AREA])
    if area < config.min_area_px * px * px or area > config.max_area_share * mask.size:
        return None
    comp = lab == k
    if (comp[0, :].any() and y0 > 0) or (comp[-1, :].any() and y1 < Hh) or (comp[:, 0].any() and x0 > 0) \
            or (comp[:, -1].any() and x1 < Ww):
        return None  # the component leaves the window inside the frame: bigger than a spot here
    if config.skip_cut and ((comp[0, :].any() and y0 == 0) or (comp[-1, :].any() and y1 == Hh)
                            or (comp[:, 0].any() and x0 == 0) or (comp[:, -1].any() and x1 == Ww)):
        return None  # cut by the frame edge: the outline left is a poor ellipse
    if max(stats[k, cv2.CC_STAT_WIDTH], stats[k, cv2.CC_STAT_HEIGHT]) + 2 < config.min_diameter_px * px:
        return None  # smaller than min_diameter_px (checked again on the ellipse)
    c0 = cents[k].astype(np.float64)  # crop (col, row) of the component's centroid
    ys, xs = np.nonzero(comp)
    reach = float(np.hypot(xs - c0[0], ys - c0[1]).max()) + 3.0
    # ice: unsaturated and bright (window median brightness of the non-red pixels)
    sat = cf.max(axis=2) - cf.min(axis=2)
    bright = cf.mean(axis=2)
    ice_ref = float(np.median(bright[mask == 0])) if (mask == 0).any() else 0.0
    ice = (sat <= config.ice_max_sat) & (bright >= config.ice_min_bright * ice_ref)
    if config.ice_max_chroma is not None and (mask == 0).any():
        # ... and of the ice's hue (its shadows too): chromaticity within ice_max_chroma of the window's ice
        chroma = cf / np.maximum(cf.sum(axis=2, keepdims=True), 1.0)
        ref = np.median(chroma[mask == 0], axis=0)
        ice &= np.abs(chroma - ref).max(axis=2) <= config.ice_max_chroma
    step = 0.25
    ts = np.arange(0.0, reach + step, step)
    ang = np.linspace(0.0, 2 * math.pi, config.rays, endpoint=False)
    if config.shape_rays and len(xs) >= 3:
        # rays evenly spread along the outline: directions through the component's moment ellipse
        cov = np.cov(np.vstack([xs - c0[0], ys - c0[1]]))
        evals, evecs = np.linalg.eigh(cov)
        ax = np.sqrt(np.maximum(evals, 1e-6))
        vec = (evecs * ax[None, :]) @ np.vstack([np.cos(ang), np.sin(ang)])
        nrm = np.hypot(vec[0], vec[1])
        dx, dy = vec[0] / nrm, vec[1] / nrm
    else:
        dx, dy = np.cos(ang), np.sin(ang)
    mx = (c0[0] + ts[None, :] * dx[:, None]).astype(np.float32)
    my = (c0[1] + ts[None, :] * dy[:, None]).astype(np.float32)
    prof = cv2.remap(resp, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    hfw, wfw = crop.shape[:2]
    above = prof > level  # NaN (outside the crop) is not above
    j = np.argmax(~above, axis=1)  # first sample not above the level
    rows = np.arange(config.rays)
    ok = above[:, 0] & ~above[rows, j] & (j > 0)
    pj = prof[rows, j]
    ok &= np.isfinite(pj)  # a ray that leaves the crop (the frame edge) while still on the disc: no edge
    jm = np.maximum(j - 1, 0)
    a, b = prof[rows, jm], pj
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(a != b, (a - level) / (a - b), 1.0)
    t = ts[jm] + step * np.clip(np.nan_to_num(frac, nan=1.0), 0.0, 1.0)
    qx, qy = c0[0] + t * dx, c0[1] + t * dy
    # beyond the crossing: ice (not an occluder), 1.5 and 3 px out, inside the crop
    for e in (1.5 * px, 3.0 * px):
        bx = np.rint(qx + e * dx).astype(np.int64)
        by = np.rint(qy + e * dy).astype(np.int64)
        inb = (bx >= 0) & (bx < wfw) & (by >= 0) & (by < hfw)
        ok &= inb
        ok[inb] &= ice[by[inb], bx[inb]]
    if ok.sum() < config.min_points:
        return None
    P = np.column_stack([qx[ok], qy[ok]]).astype(np.float64)
    A = ang[ok]
    keep = np.ones(len(P), bool)
    ell = None
    for _ in range(4):
        if keep.sum() < config.min_points:
            return None
        ell = cv2.fitEllipseDirect(P[keep].astype(np.float32))
        if not all(np.isfinite(x) for x in (*ell[0], *ell[1])) or min(ell[1]) <= 0:
            return None
        d = _ellipse_distance(P, ell)
        tol = max(config.outlier_px * px, 3.0 * 1.4826 * float(np.median(d[keep])))
        new = d <= tol
        if (new == keep).all():
            break
        keep = new
    if ell is None or keep.sum() < config.min_points:
        return None
    # coverage: the largest gap between the kept rays' directions
    a_sorted = np.sort(A[keep])
    gaps = np.diff(np.concatenate([a_sorted, a_sorted[:1] + 2 * math.pi]))
    if 1.0 - float(gaps.max()) / (2 * math.pi) < config.min_coverage:
        return None
    d = _ellipse_distance(P[keep], ell)
    if float(np.sqrt(np.mean(d**2))) > config.max_rms_px * px:
        return None
    # the ellipse must be the component's size (not a fit through a few stray crossings)
    w_e, h_e = ell[1]
    if max(w_e, h_e) < config.min_diameter_px * px:
        return None
    if math.pi * 0.25 * w_e * h_e > 3.0 * area + 20 * px * px:
        return None
    out = np.array([ell[0][0] + x0 + 0.5, ell[0][1] + y0 + 0.5], np.float64)
    if offset is not None:
        out = out + np.asarray(offset, np.float64)
    return out


def refine_spots(
    image_bgr: npt.NDArray[np.uint8],
    points: LandmarkDetections,
    H_image_to_rink: npt.ArrayLike | None = None,
    rink: RinkTemplate = NHL,
    config: SpotCentreConfig = SpotCentreConfig(),
) -> LandmarkDetections:
    """One frame's landmark ``points`` with each ``faceoff_spot`` detection moved onto the
    measured centre of its disc (see the module docstring). ``H_image_to_rink``: the frame's
    camera fit, or None (no perspective correction). Other points, and spots not measured or
    measured farther than ``max_move_px``, are returned unchanged (same order)."""
    Hh, Ww = image_bgr.shape[:2]
    px = Ww / 1280.0
    group = np.asarray(points.group)
    idx = np.flatnonzero((group == "faceoff_spot") & (points.score >= config.min_score))
    if len(idx) == 0:
        return points
    G = None
    spots_uv: FloatArray | None = None
    spots_xy: FloatArray | None = None
    if H_image_to_rink is not None:
        from tasks.detection.circle_extremes import _apply, rink_to_image
        from tasks.homography.identity import catalogue

        G = rink_to_image(H_image_to_rink, (Ww, Hh))
        if G is not None:
            cat = catalogue(rink)
            sel = np.asarray(cat.group_of) == "faceoff_spot"
            spots_xy = np.asarray(cat.xy, np.float64)[sel]
            puv, pw = _apply(G, spots_xy)
            spots_uv = np.where((pw > 0)[:, None], puv, np.nan)
    uv = points.uv.astype(np.float64).copy()
    for i in idx:
        off = None
        if G is not None and spots_uv is not None and spots_xy is not None:
            d = np.hypot(*(spots_uv - uv[i]).T)
            if np.isfinite(d).any():
                j = int(np.nanargmin(d))
                off = spot_perspective_offset(G, (float(spots_xy[j, 0]), float(spots_xy[j, 1])), rink.faceoff_spot_diameter_m / 2)
        q = measure_spot(image_bgr, uv[i], config, off)
        if q is not None and float(np.hypot(*(q - uv[i]))) <= config.max_move_px * px:
            uv[i] = q
    return LandmarkDetections(uv.astype(np.float32), points.score, points.group, points.name)
