"""Goal-crease apexes measured on the painted arc (Round 12, issue 3).

The apex of a goal crease (``crease_<left|right>_apex`` in :func:`tasks.rink.landmarks`) is the
point of the crease's semicircle farthest from the goal line, where its tangent is parallel to
the rink's y axis. It is the same kind of point as a faceoff-circle extreme, so it is measured the
same way (:func:`tasks.detection.circle_extremes.measure_extreme`): the point of the painted red
arc whose tangent passes through the vanishing point of the y axis. In zoomed-in views of an end
the detector's apex often sits 3–9 px along the arc (docs/benchmarks/detection.md, Round 12 §1).

:func:`refine_crease_apexes`: the ``crease_point`` detection nearest an apex's projection
(≤ ``match_px`` and closer than half the distance to the next crease-point projection) is moved
onto the measured apex when that lies ≤ ``max_move_px`` from it; nothing is added. Measured vs
borrowed: as for the extremes (the fit gives the identity, the search guide and the y axis's
vanishing point; the point lies on the measured ridge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.detection.circle_extremes import (
    CircleExtreme,
    CircleExtremeConfig,
    _apply,
    measure_extreme,
    project_group,
)
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate


@dataclass(frozen=True)
class CreaseApexConfig:
    """Settings of :func:`refine_crease_apexes` (px at 1280 px wide).

    Attributes:
        window_deg / min_side / max_shift_px: the arc measurement's settings (those of
            :class:`~tasks.detection.circle_extremes.CircleExtremeConfig`; its other fields at
            their defaults).
        match_px: a detection farther than this from the apex's projection is not the apex.
        max_move_px: a detection is moved only when the measured apex is this close to it.
        min_radius_px: creases smaller than this in the image (mean distance of the semicircle
            from its centre) are left alone.
        margin_px: the apex's projection must lie this far inside the image.
    """

    window_deg: float = 30.0
    min_side: float = 0.3
    max_shift_px: float = 10.0
    match_px: float = 10.0
    max_move_px: float = 10.0
    min_radius_px: float = 40.0
    margin_px: float = 4.0

    def __post_init__(self) -> None:
        self.arc()  # validates window_deg, min_side, max_shift_px
        for name in ("match_px", "max_move_px"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        for name in ("min_radius_px", "margin_px"):
            if not getattr(self, name) >= 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number >= 0")

    def arc(self) -> CircleExtremeConfig:
        """The arc measurement's :class:`CircleExtremeConfig` (no hash-mark gaps on a crease)."""
        return CircleExtremeConfig(window_deg=self.window_deg, min_side=self.min_side, max_shift_px=self.max_shift_px,
                                   feet_gap_deg=0.0)


def crease_apexes(rink: RinkTemplate = NHL) -> list[CircleExtreme]:
    """The two crease apexes as circle extremes (centre on the goal line, tangent along y)."""
    out = []
    for nx, sx in (("left", -1.0), ("right", 1.0)):
        gx = sx * rink.goal_line_x_m
        ang = 0.0 if sx < 0 else math.pi  # towards the rink's centre
        out.append(CircleExtreme(f"crease_{nx}_apex", (gx, 0.0), rink.crease_radius_m, ang, (0.0, 1.0), ()))
    return out


def crease_radius_px(G: npt.NDArray[np.float64], e: CircleExtreme) -> float:
    """Mean image distance of the crease semicircle (± 90° about the apex) from its projected centre."""
    th = e.angle_rad + np.linspace(-math.pi / 2, math.pi / 2, 17)
    uv, w = _apply(G, np.column_stack([e.centre_xy[0] + e.radius_m * np.cos(th), e.centre_xy[1] + e.radius_m * np.sin(th)]))
    c, wc = _apply(G, np.array([e.centre_xy]))
    if not (w > 0).all() or not wc[0] > 0:
        return 0.0
    return float(np.hypot(*(uv - c[0]).T).mean())


def refine_crease_apexes(
    image_bgr: npt.NDArray[np.uint8],
    points: LandmarkDetections,
    H_image_to_rink: npt.ArrayLike,
    rink: RinkTemplate = NHL,
    config: CreaseApexConfig = CreaseApexConfig(),
) -> LandmarkDetections:
    """One frame's ``points`` with the crease apexes' detections moved onto the measured apex
    (see the module docstring); other points unchanged, same order."""
    Hh, Ww = image_bgr.shape[:2]
    proj = project_group(H_image_to_rink, (Ww, Hh), rink, "crease_point")
    if proj is None:
        return points
    G, names, puv, valid, px = proj.G, proj.names, proj.uv, proj.valid, proj.px
    m = config.margin_px * px
    uv = points.uv.astype(np.float64).copy()
    is_cr = np.asarray(points.group) == "crease_point"
    arc = config.arc()
    for e in crease_apexes(rink):
        if e.name not in names:
            continue
        i = names.index(e.name)
        p = puv[i]
        if not valid[i] or not (m <= p[0] < Ww - m and m <= p[1] < Hh - m):
            continue
        if crease_radius_px(G, e) < config.min_radius_px * px:
            continue
        others = np.delete(np.arange(len(puv)), i)
        others = others[valid[others]]
        d_other = float(np.hypot(*(puv[others] - p).T).min()) if len(others) else np.inf
        radius = min(config.match_px * px, 0.5 * d_other)
        d = np.where(is_cr, np.hypot(uv[:, 0] - p[0], uv[:, 1] - p[1]), np.inf)
        if not len(d) or float(d.min()) > radius:
            continue
        j = int(np.argmin(d))
        q = measure_extreme(image_bgr, G, e, arc)
        if q is not None and float(np.hypot(*(q - uv[j]))) <= config.max_move_px * px:
            uv[j] = q
    return LandmarkDetections(uv.astype(np.float32), points.score, points.group, points.name)
