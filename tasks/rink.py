"""Parametric ice-rink template in metres, its named landmarks and its markings.

Coordinates (DESIGN §2): origin at centre ice, ``x`` along the length (to the right as seen
from the main camera), ``y`` across, positive *away* from the main camera (so the near boards
are at ``y = -width/2``). All distances in metres.

Naming of landmark instances: ``<what>_<left|right>_<near|far>`` where ``left`` means ``x < 0``
and ``near`` means ``y < 0`` (the camera side). Each landmark also carries a *group*, the
coarse class a detector emits (the published landmark model used 8 grouped classes); the
identity step maps a group back to an instance.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tasks.errors import RinkflowError

FT = 0.3048  # metres per foot
INCH = 0.0254

FloatArray = npt.NDArray[np.float64]


class RinkConfigError(RinkflowError, ValueError):
    """A rink template configuration is malformed or physically inconsistent."""


@dataclass(frozen=True)
class RinkTemplate:
    """Rink dimensions in metres. Defaults are the NHL / North-American standard.

    Distances of lines are measured to the *centre* of each painted line unless the field
    name says ``edge``.
    """

    name: str = "nhl"
    length_m: float = 200 * FT
    width_m: float = 85 * FT
    corner_radius_m: float = 28 * FT
    goal_line_from_end_m: float = 11 * FT
    #: distance from the goal line (its centre) to the zone-side edge of the blue line
    blue_line_zone_edge_from_goal_line_m: float = 64 * FT
    blue_line_width_m: float = 12 * INCH
    centre_line_width_m: float = 12 * INCH
    goal_line_width_m: float = 2 * INCH
    centre_circle_radius_m: float = 15 * FT
    centre_dot_diameter_m: float = 12 * INCH
    faceoff_circle_radius_m: float = 15 * FT
    faceoff_spot_diameter_m: float = 2 * FT
    end_spot_from_goal_line_m: float = 20 * FT
    spot_offset_y_m: float = 22 * FT
    #: neutral spots sit this far from the blue line's neutral-zone edge (towards centre)
    neutral_spot_from_blue_line_m: float = 5 * FT
    goal_post_spacing_m: float = 6 * FT
    crease_radius_m: float = 6 * FT
    #: hash marks on the end-zone circles: half the gap between the pair's inner edges
    hash_half_gap_m: float = (5 * FT + 7 * INCH) / 2
    hash_length_m: float = 2 * FT
    board_height_m: float = 42 * INCH
    glass_height_m: float = 1.8

    def __post_init__(self) -> None:
        positive = [f.name for f in dataclasses.fields(self) if f.name.endswith("_m")]
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise RinkConfigError(f"rink '{self.name}': {name} must be a positive number, got {value!r}")
        if self.width_m >= self.length_m:
            raise RinkConfigError(
                f"rink '{self.name}': width_m ({self.width_m}) must be smaller than length_m ({self.length_m})"
            )
        if 2 * self.corner_radius_m > self.width_m:
            raise RinkConfigError(
                f"rink '{self.name}': corner_radius_m ({self.corner_radius_m}) exceeds half the width"
            )
        if self.blue_line_x_m <= self.neutral_spot_from_blue_line_m:
            raise RinkConfigError(f"rink '{self.name}': blue lines too close to centre for neutral spots")
        if self.goal_line_x_m <= self.blue_line_x_m:
            raise RinkConfigError(f"rink '{self.name}': goal line must lie beyond the blue line")
        if self.spot_offset_y_m + self.faceoff_circle_radius_m >= self.width_m / 2:
            raise RinkConfigError(f"rink '{self.name}': faceoff circles do not fit inside the width")

    # --- derived positions -------------------------------------------------------------
    @property
    def half_length_m(self) -> float:
        return self.length_m / 2

    @property
    def half_width_m(self) -> float:
        return self.width_m / 2

    @property
    def goal_line_x_m(self) -> float:
        """|x| of the goal lines (line centre)."""
        return self.half_length_m - self.goal_line_from_end_m

    @property
    def blue_line_x_m(self) -> float:
        """|x| of the blue lines' centre."""
        zone_edge = self.goal_line_x_m - self.blue_line_zone_edge_from_goal_line_m
        return zone_edge - self.blue_line_width_m / 2

    @property
    def neutral_spot_x_m(self) -> float:
        neutral_edge = self.blue_line_x_m - self.blue_line_width_m / 2
        return neutral_edge - self.neutral_spot_from_blue_line_m

    @property
    def end_spot_x_m(self) -> float:
        return self.goal_line_x_m - self.end_spot_from_goal_line_m

    def board_y_at(self, x_m: float) -> float:
        """|y| of the boards at abscissa ``x_m`` (follows the rounded corners)."""
        ax = abs(x_m)
        if ax > self.half_length_m:
            raise ValueError(f"x={x_m} m lies beyond the end boards (±{self.half_length_m:.3f} m)")
        xc = self.half_length_m - self.corner_radius_m
        if ax <= xc:
            return self.half_width_m
        dx = ax - xc
        return self.half_width_m - self.corner_radius_m + math.sqrt(self.corner_radius_m**2 - dx**2)

    def contains(self, xy_m: npt.ArrayLike, margin_m: float = 0.0) -> npt.NDArray[np.bool_]:
        """Whether points (shape (N, 2)) lie on the ice surface, ``margin_m`` inside the boards."""
        return self.distance_to_boards(xy_m) >= margin_m

    def distance_to_boards(self, xy_m: npt.ArrayLike) -> FloatArray:
        """Signed distance (m) from each point (shape (N, 2)) to the boards: positive inside."""
        pts = np.atleast_2d(np.asarray(xy_m, dtype=float))
        ax, ay = np.abs(pts[:, 0]), np.abs(pts[:, 1])
        r = self.corner_radius_m
        xc, yc = self.half_length_m - r, self.half_width_m - r
        in_corner = (ax > xc) & (ay > yc)
        straight = np.minimum(self.half_length_m - ax, self.half_width_m - ay)
        corner = r - np.hypot(ax - xc, ay - yc)
        return np.where(in_corner, corner, straight)

    def boards_normal(self, xy_m: npt.ArrayLike) -> FloatArray:
        """Unit outward normal (shape (N, 2)) of the nearest boards for each point."""
        pts = np.atleast_2d(np.asarray(xy_m, dtype=float))
        ax, ay = np.abs(pts[:, 0]), np.abs(pts[:, 1])
        sx, sy = np.sign(pts[:, 0]) + (pts[:, 0] == 0), np.sign(pts[:, 1]) + (pts[:, 1] == 0)
        r = self.corner_radius_m
        xc, yc = self.half_length_m - r, self.half_width_m - r
        in_corner = (ax > xc) & (ay > yc)
        n = np.zeros_like(pts)
        end_closer = (self.half_length_m - ax) < (self.half_width_m - ay)
        n[:, 0] = np.where(end_closer, sx, 0.0)
        n[:, 1] = np.where(end_closer, 0.0, sy)
        d = np.stack([ax - xc, ay - yc], axis=1)
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        corner_n = d / np.maximum(norm, 1e-9) * np.stack([sx, sy], axis=1)
        n[in_corner] = corner_n[in_corner]
        return n

    # --- config I/O ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RinkTemplate:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise RinkConfigError(
                f"unknown rink field(s) {unknown}; valid fields: {sorted(known)}"
            )
        return cls(**data)


NHL = RinkTemplate()
#: IIHF / international: 60 × 30 m, 8.5 m corners; lines per the IIHF rule book (metres).
INTERNATIONAL = RinkTemplate(
    name="international",
    length_m=60.0,
    width_m=30.0,
    corner_radius_m=8.5,
    goal_line_from_end_m=4.0,
    blue_line_zone_edge_from_goal_line_m=18.0 - 0.3,
    blue_line_width_m=0.3,
    centre_line_width_m=0.3,
    goal_line_width_m=0.05,
    centre_circle_radius_m=4.5,
    centre_dot_diameter_m=0.3,
    faceoff_circle_radius_m=4.5,
    faceoff_spot_diameter_m=0.6,
    end_spot_from_goal_line_m=6.0,
    spot_offset_y_m=7.0,
    neutral_spot_from_blue_line_m=1.5,
    goal_post_spacing_m=1.83,
    crease_radius_m=1.83,
)

PRESETS: dict[str, RinkTemplate] = {"nhl": NHL, "international": INTERNATIONAL}


def load_rink(spec: str | Path | None = None) -> RinkTemplate:
    """A rink template from a preset name (``nhl``, ``international``) or a JSON/YAML file.

    A file holds the fields of :class:`RinkTemplate` (any subset; the rest default to NHL),
    optionally with ``base: international`` to start from another preset.
    """
    if spec is None:
        return NHL
    text = str(spec)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.exists():
        raise RinkConfigError(
            f"rink '{text}' is neither a preset ({sorted(PRESETS)}) nor an existing file"
        )
    raw = path.read_text()
    data: Any
    if path.suffix.lower() in {".yaml", ".yml"}:
        import yaml

        data = yaml.safe_load(raw)
    else:
        try:
            data = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise RinkConfigError(f"rink file {path}: invalid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise RinkConfigError(f"rink file {path}: expected a mapping of fields, got {type(data).__name__}")
    base_name = data.pop("base", "nhl")
    if base_name not in PRESETS:
        raise RinkConfigError(f"rink file {path}: base '{base_name}' unknown; valid: {sorted(PRESETS)}")
    merged = PRESETS[base_name].to_dict()
    merged["name"] = path.stem
    known = set(merged)
    unknown = sorted(set(data) - known)
    if unknown:
        raise RinkConfigError(f"rink file {path}: unknown field(s) {unknown}; valid: {sorted(known)}")
    merged.update(data)
    return RinkTemplate(**merged)


# --- landmarks ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Landmark:
    """A named point of the rink template with its coordinates in metres."""

    name: str
    group: str
    x_m: float
    y_m: float


#: Grouped detector classes, in a fixed order (class id = index).
LANDMARK_GROUPS: tuple[str, ...] = (
    "red_board",  # centre red line ∩ boards
    "blue_board",  # blue line ∩ boards
    "goal_board",  # goal line ∩ boards
    "goalpost",  # goal posts on the goal line
    "centre_circle_line",  # centre circle ∩ centre line
    "centre_dot",
    "faceoff_spot",  # end-zone and neutral-zone spots
    "circle_point",  # faceoff-circle extremes, hash-mark feet
    "crease_point",  # crease ∩ goal line and crease apex
)



def group_values(name: str, value: Any, cast: Any) -> tuple[tuple[str, Any], ...]:
    """Per-landmark-group settings (a ``{group: v}`` dict or ``(group, v)`` pairs) as sorted
    ``(group, cast(v))`` pairs; a malformed value or an unknown group is an
    :class:`~tasks.errors.InvalidArgumentError` naming ``name`` and listing the groups."""
    from tasks.errors import InvalidArgumentError

    pairs = list(value.items()) if isinstance(value, dict) else list(value)
    try:
        norm = tuple(sorted((str(g), cast(v)) for g, v in pairs))
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(name, value, f"(group, {getattr(cast, '__name__', 'value')}) pairs") from exc
    for g, _ in norm:
        if g not in LANDMARK_GROUPS:
            raise InvalidArgumentError(name, g, "a landmark group (" + ", ".join(LANDMARK_GROUPS) + ")")
    return norm


_SIDES_X = (("left", -1.0), ("right", 1.0))
_SIDES_Y = (("near", -1.0), ("far", 1.0))


def landmarks(rink: RinkTemplate = NHL) -> list[Landmark]:
    """All named landmark instances of ``rink`` (deterministic order)."""
    out: list[Landmark] = []
    hw = rink.half_width_m
    for ny, sy in _SIDES_Y:
        out.append(Landmark(f"red_board_{ny}", "red_board", 0.0, sy * hw))
    for nx, sx in _SIDES_X:
        for ny, sy in _SIDES_Y:
            bx = sx * rink.blue_line_x_m
            out.append(Landmark(f"blue_board_{nx}_{ny}", "blue_board", bx, sy * rink.board_y_at(bx)))
    for nx, sx in _SIDES_X:
        for ny, sy in _SIDES_Y:
            gx = sx * rink.goal_line_x_m
            out.append(Landmark(f"goal_board_{nx}_{ny}", "goal_board", gx, sy * rink.board_y_at(gx)))
    for nx, sx in _SIDES_X:
        for ny, sy in _SIDES_Y:
            out.append(
                Landmark(
                    f"goalpost_{nx}_{ny}",
                    "goalpost",
                    sx * rink.goal_line_x_m,
                    sy * rink.goal_post_spacing_m / 2,
                )
            )
    for ny, sy in _SIDES_Y:
        out.append(
            Landmark(f"centre_circle_{ny}", "centre_circle_line", 0.0, sy * rink.centre_circle_radius_m)
        )
    out.append(Landmark("centre_dot", "centre_dot", 0.0, 0.0))
    for nx, sx in _SIDES_X:
        for ny, sy in _SIDES_Y:
            out.append(
                Landmark(
                    f"faceoff_end_{nx}_{ny}",
                    "faceoff_spot",
                    sx * rink.end_spot_x_m,
                    sy * rink.spot_offset_y_m,
                )
            )
    for nx, sx in _SIDES_X:
        for ny, sy in _SIDES_Y:
            out.append(
                Landmark(
                    f"faceoff_neutral_{nx}_{ny}",
                    "faceoff_spot",
                    sx * rink.neutral_spot_x_m,
                    sy * rink.spot_offset_y_m,
                )
            )
    # Points that stay visible in zoomed-in views: end-zone circle extremes and hash-mark feet.
    r = rink.faceoff_circle_radius_m
    for nx, sx in _SIDES_X:
        for ny, sy in _SIDES_Y:
            cx, cy = sx * rink.end_spot_x_m, sy * rink.spot_offset_y_m
            base = f"{nx}_{ny}"
            out.append(Landmark(f"circle_{base}_inner", "circle_point", cx, cy - sy * r))
            out.append(Landmark(f"circle_{base}_outer", "circle_point", cx, cy + sy * r))
            out.append(Landmark(f"circle_{base}_centreward", "circle_point", cx - sx * r, cy))
            out.append(Landmark(f"circle_{base}_endward", "circle_point", cx + sx * r, cy))
            for hn, hy in (("inner", -sy), ("outer", sy)):
                foot_y = cy + hy * math.sqrt(r**2 - rink.hash_half_gap_m**2)
                for side, hx in (("centreward", -sx), ("endward", sx)):
                    out.append(
                        Landmark(
                            f"hash_{base}_{hn}_{side}",
                            "circle_point",
                            cx + hx * rink.hash_half_gap_m,
                            foot_y,
                        )
                    )
    cr = rink.crease_radius_m
    for nx, sx in _SIDES_X:
        gx = sx * rink.goal_line_x_m
        out.append(Landmark(f"crease_{nx}_near", "crease_point", gx, -cr))
        out.append(Landmark(f"crease_{nx}_far", "crease_point", gx, cr))
        out.append(Landmark(f"crease_{nx}_apex", "crease_point", gx - sx * cr, 0.0))
    return out


def landmark_table(rink: RinkTemplate = NHL) -> dict[str, Landmark]:
    """Landmarks by name."""
    return {lm.name: lm for lm in landmarks(rink)}


def landmark_xy(rink: RinkTemplate = NHL) -> tuple[list[str], FloatArray]:
    """Names and an (N, 2) array of rink coordinates, in catalogue order."""
    lms = landmarks(rink)
    return [lm.name for lm in lms], np.array([[lm.x_m, lm.y_m] for lm in lms], dtype=float)


# --- markings ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Marking:
    """One painted marking as a polyline in metres.

    ``kind`` is ``line`` (stroke of ``width_m``) or ``disc`` (filled polygon). ``colour``
    names the paint (``red``, ``blue``, ``boards``).
    """

    name: str
    colour: str
    kind: str
    width_m: float
    points_m: FloatArray = field(repr=False)
    closed: bool = False


def _arc(cx: float, cy: float, r: float, a0: float, a1: float, n: int) -> FloatArray:
    t = np.linspace(a0, a1, n)
    return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)


def boards_outline(rink: RinkTemplate = NHL, points_per_corner: int = 24) -> FloatArray:
    """The inner face of the boards as a closed polygon (M, 2), counter-clockwise."""
    r = rink.corner_radius_m
    xc, yc = rink.half_length_m - r, rink.half_width_m - r
    parts = [
        _arc(xc, -yc, r, -math.pi / 2, 0, points_per_corner),
        _arc(xc, yc, r, 0, math.pi / 2, points_per_corner),
        _arc(-xc, yc, r, math.pi / 2, math.pi, points_per_corner),
        _arc(-xc, -yc, r, math.pi, 1.5 * math.pi, points_per_corner),
    ]
    return np.concatenate(parts, axis=0)


def markings(rink: RinkTemplate = NHL) -> list[Marking]:
    """Every painted marking of the template (lines, circles, spots, creases, hash marks)."""
    out: list[Marking] = []
    out.append(Marking("boards", "boards", "line", 0.05, boards_outline(rink), closed=True))
    hw = rink.half_width_m
    out.append(
        Marking("centre_line", "red", "line", rink.centre_line_width_m, np.array([[0.0, -hw], [0.0, hw]]))
    )
    for nx, sx in _SIDES_X:
        bx = sx * rink.blue_line_x_m
        by = rink.board_y_at(bx)
        out.append(
            Marking(f"blue_line_{nx}", "blue", "line", rink.blue_line_width_m, np.array([[bx, -by], [bx, by]]))
        )
        gx = sx * rink.goal_line_x_m
        gy = rink.board_y_at(gx)
        out.append(
            Marking(f"goal_line_{nx}", "red", "line", rink.goal_line_width_m, np.array([[gx, -gy], [gx, gy]]))
        )
        # crease: a semicircle in front of the goal
        cr = rink.crease_radius_m
        a0, a1 = (math.pi / 2, 1.5 * math.pi) if sx > 0 else (-math.pi / 2, math.pi / 2)
        out.append(Marking(f"crease_{nx}", "red", "line", 2 * INCH, _arc(gx, 0.0, cr, a0, a1, 25)))
        for ny, sy in _SIDES_Y:
            cx, cy = sx * rink.end_spot_x_m, sy * rink.spot_offset_y_m
            base = f"{nx}_{ny}"
            out.append(
                Marking(
                    f"faceoff_circle_{base}",
                    "red",
                    "line",
                    2 * INCH,
                    _arc(cx, cy, rink.faceoff_circle_radius_m, 0, 2 * math.pi, 64),
                    closed=True,
                )
            )
            out.append(
                Marking(
                    f"faceoff_spot_end_{base}",
                    "red",
                    "disc",
                    0.0,
                    _arc(cx, cy, rink.faceoff_spot_diameter_m / 2, 0, 2 * math.pi, 16),
                    closed=True,
                )
            )
            nxs = sx * rink.neutral_spot_x_m
            out.append(
                Marking(
                    f"faceoff_spot_neutral_{base}",
                    "red",
                    "disc",
                    0.0,
                    _arc(nxs, cy, rink.faceoff_spot_diameter_m / 2, 0, 2 * math.pi, 16),
                    closed=True,
                )
            )
            r = rink.faceoff_circle_radius_m
            foot = math.sqrt(r**2 - rink.hash_half_gap_m**2)
            for hy in (-1.0, 1.0):
                for hx in (-1.0, 1.0):
                    x = cx + hx * rink.hash_half_gap_m
                    y0 = cy + hy * foot
                    y1 = y0 + hy * rink.hash_length_m
                    out.append(
                        Marking(
                            f"hash_{base}_{'o' if hy * sy > 0 else 'i'}{'e' if hx * sx > 0 else 'c'}",
                            "red",
                            "line",
                            2 * INCH,
                            np.array([[x, y0], [x, y1]]),
                        )
                    )
    out.append(
        Marking(
            "centre_circle",
            "blue",
            "line",
            2 * INCH,
            _arc(0.0, 0.0, rink.centre_circle_radius_m, 0, 2 * math.pi, 64),
            closed=True,
        )
    )
    out.append(
        Marking(
            "centre_dot",
            "blue",
            "disc",
            0.0,
            _arc(0.0, 0.0, rink.centre_dot_diameter_m / 2, 0, 2 * math.pi, 16),
            closed=True,
        )
    )
    return out


def iter_line_markings(rink: RinkTemplate = NHL) -> Iterator[Marking]:
    """Straight-line markings only (for line-based registration)."""
    for m in markings(rink):
        if m.kind == "line" and len(m.points_m) == 2:
            yield m
