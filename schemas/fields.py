"""Every column of every rinkflow table, declared once (PUDL-style).

A :class:`Field` carries the column's name, logical type, unit, description, whether it may be
null and, for categorical columns, the allowed values. Tables (:mod:`schemas.tables`) list field
names; Arrow schemas and DuckDB SQL types are derived from these declarations, so a column means
the same thing (and has the same type) in every table it appears in.

Naming rules: units in the name (``_m`` metres, ``_mps`` metres per second, ``_s`` seconds,
``_px`` pixels, ``_hz`` per second); ids end in ``_id``; booleans start with ``is_``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import pyarrow as pa

from tasks.errors import RinkflowError


class SchemaDeclarationError(RinkflowError, ValueError):
    """A field or table declaration itself is malformed (a bug in ``schemas/``)."""


#: logical type → (Arrow type, DuckDB SQL type)
LOGICAL_TYPES: dict[str, tuple[pa.DataType, str]] = {
    "string": (pa.string(), "VARCHAR"),
    "bool": (pa.bool_(), "BOOLEAN"),
    "int16": (pa.int16(), "SMALLINT"),
    "int32": (pa.int32(), "INTEGER"),
    "int64": (pa.int64(), "BIGINT"),
    "float32": (pa.float32(), "FLOAT"),
    "float64": (pa.float64(), "DOUBLE"),
    "date": (pa.date32(), "DATE"),
    "timestamp": (pa.timestamp("us", tz="UTC"), "TIMESTAMP WITH TIME ZONE"),
}

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class Field:
    """One column: name, logical type (a key of :data:`LOGICAL_TYPES`), unit, description.

    ``values`` lists the allowed values of a categorical string column (``None``: free text).
    """

    name: str
    type: str
    unit: str
    description: str
    nullable: bool = True
    values: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise SchemaDeclarationError(
                f"field name {self.name!r}: expected snake_case matching {_NAME_RE.pattern}"
            )
        if self.type not in LOGICAL_TYPES:
            raise SchemaDeclarationError(
                f"field {self.name!r}: type {self.type!r} unknown; valid: {sorted(LOGICAL_TYPES)}"
            )
        if self.values is not None and self.type != "string":
            raise SchemaDeclarationError(
                f"field {self.name!r}: allowed values need type 'string', got {self.type!r}"
            )
        if not self.description:
            raise SchemaDeclarationError(f"field {self.name!r}: description must not be empty")

    @property
    def arrow_type(self) -> pa.DataType:
        return LOGICAL_TYPES[self.type][0]

    @property
    def sql_type(self) -> str:
        return LOGICAL_TYPES[self.type][1]

    def arrow_field(self, nullable: bool | None = None) -> pa.Field:
        """The Arrow field, with unit and description in its metadata."""
        meta = {"unit": self.unit, "description": self.description}
        if self.values is not None:
            meta["values"] = ",".join(self.values)
        return pa.field(
            self.name,
            self.arrow_type,
            nullable=self.nullable if nullable is None else nullable,
            metadata=meta,
        )


STATUS_VALUES = ("measured", "interpolated", "propagated", "missing")
ROLE_VALUES = ("player", "goalie", "referee")
TEAM_VALUES = ("light", "dark", "none")
BAND_VALUES = ("very_low", "low", "medium", "high", "very_high", "unknown")
SOURCE_VALUES = ("upstream", "candidate")
KIND_VALUES = ("player-player", "player-boards", "player-ice", "player-net", "player-other")
SIDE_VALUES = ("a", "b")

_F = [
    # --- keys ---------------------------------------------------------------------------
    Field("game_id", "string", "", "Game identifier (defaults to the video file's stem).", False),
    Field("season", "string", "", "Season label, e.g. '2025-26'.", False),
    Field("frame", "int32", "", "0-based video frame index.", False),
    Field("t_s", "float64", "s", "Video time of the frame: frame / fps.", False),
    Field("track_id", "int32", "", "Track id, stable within one game."),
    Field(
        "player_id",
        "int64",
        "",
        "Player identity across tracks (stitching or roster); null if unknown.",
    ),
    Field("detection_id", "int32", "", "Index of the box within its frame.", False),
    Field("impact_id", "string", "", "Impact id, unique within one game.", False),
    # --- games --------------------------------------------------------------------------
    Field("date", "date", "", "Date the game was played."),
    Field("level", "string", "", "Competition level, e.g. U11, U13, U18, senior."),
    Field("home_team", "string", "", "Home team name."),
    Field("away_team", "string", "", "Away team name."),
    Field("light_team", "string", "", "Name of the team in light jerseys."),
    Field("dark_team", "string", "", "Name of the team in dark jerseys."),
    Field("video_path", "string", "", "Path of the source video as ingested.", False),
    Field(
        "fingerprint",
        "string",
        "",
        "Content fingerprint of the video (skips re-processing).",
        False,
    ),
    Field("fps", "float64", "Hz", "Video frame rate.", False),
    Field("n_frames", "int32", "", "Number of frames in the video.", False),
    Field("width_px", "int32", "px", "Frame width.", False),
    Field("height_px", "int32", "px", "Frame height.", False),
    Field(
        "rink_template", "string", "", "Rink template name (tasks.rink preset or file stem).", False
    ),
    Field("rink_template_json", "string", "", "The full rink template as JSON (metres).", False),
    Field("pipeline_version", "string", "", "rinkflow version that produced the rows.", False),
    Field("config_digest", "string", "", "Digest of the processing configuration.", False),
    Field("processed_at", "timestamp", "", "When the game was processed (UTC).", False),
    # --- frames -------------------------------------------------------------------------
    *[
        Field(
            f"h{i}{j}",
            "float64",
            "",
            f"Homography image px → rink m, row {i} column {j} (h22 = 1); null when missing.",
        )
        for i in range(3)
        for j in range(3)
    ],
    Field("n_landmarks", "int32", "", "Landmarks detected in the frame.", False),
    Field("n_inliers", "int32", "", "RANSAC inliers of the homography fit.", False),
    Field("reproj_rmse_m", "float64", "m", "RMS reprojection error of the landmarks on the ice."),
    Field("status", "string", "", "How the frame's homography was obtained.", False, STATUS_VALUES),
    *[
        Field(
            f"camera_{a}_m",
            "float64",
            "m",
            f"Camera centre {a} (rink frame) decomposed from the frame's homography; null when none.",
        )
        for a in "xyz"
    ],
    Field(
        "camera_dev_m",
        "float64",
        "m",
        "Distance of camera_x/y/z_m from the median centre of the measured frames within ±10 s "
        "(a fixed or panning camera does not move: large values flag a wrong homography); null "
        "when unknown.",
    ),
    # --- detections / tracks ------------------------------------------------------------
    Field("x1_px", "float32", "px", "Box left edge."),
    Field("y1_px", "float32", "px", "Box top edge."),
    Field("x2_px", "float32", "px", "Box right edge."),
    Field("y2_px", "float32", "px", "Box bottom edge."),
    Field("score", "float32", "", "Detector confidence in [0, 1]."),
    Field(
        "class_name",
        "string",
        "",
        "Detector class, e.g. player_light, goalie_dark, referee.",
        False,
    ),
    Field("role", "string", "", "Person role.", True, ROLE_VALUES),
    Field("team", "string", "", "Jersey team ('none' for referees).", True, TEAM_VALUES),
    Field("foot_u_px", "float32", "px", "Foot point (see foot_source), horizontal."),
    Field("foot_v_px", "float32", "px", "Foot point (see foot_source), vertical."),
    Field(
        "foot_source",
        "string",
        "",
        "Where the foot point comes from: 'detector' (the detector's ground-contact estimate) or "
        "'box' (bottom centre of the box).",
        True,
        ("detector", "box"),
    ),
    Field(
        "x_m",
        "float64",
        "m",
        "Rink x (along the length, origin centre ice); null without homography.",
    ),
    Field(
        "y_m",
        "float64",
        "m",
        "Rink y (across, positive away from the camera); null without homography.",
    ),
    Field("is_interpolated", "bool", "", "Row filled in by the tracker (no detection this frame)."),
    Field("is_on_ice", "bool", "", "Foot point lies inside the boards."),
    Field(
        "homography_status", "string", "", "Status of the frame's homography.", True, STATUS_VALUES
    ),
    Field("player_name", "string", "", "Player name from the roster."),
    Field("jersey_number", "int16", "", "Jersey number from the roster."),
    # --- velocities ---------------------------------------------------------------------
    Field("segment", "int32", "", "Velocity segment of the track (split at gaps; -1: none)."),
    Field("vx_mps", "float64", "m/s", "Velocity along rink x."),
    Field("vy_mps", "float64", "m/s", "Velocity along rink y."),
    Field("speed_mps", "float64", "m/s", "Speed (norm of the velocity)."),
    Field("speed_ci95_mps", "float64", "m/s", "Half width of the 95 % interval of the speed."),
    Field("method", "string", "", "Velocity estimator name (e.g. window, savgol, kalman)."),
    Field("window_frames", "int32", "", "Frames in the estimator's window."),
    Field(
        "band",
        "string",
        "",
        "Speed band: <2 very_low, 2–4 low, 4–6 medium, 6–8 high, >8 very_high (unknown: no speed).",
        True,
        BAND_VALUES,
    ),
    # --- impacts ------------------------------------------------------------------------
    Field("source", "string", "", "Where the impact came from.", False, SOURCE_VALUES),
    Field("kind", "string", "", "What collided.", False, KIND_VALUES),
    Field("player_a", "int64", "", "player_id of the first player involved."),
    Field("player_b", "int64", "", "player_id of the second player (null for boards)."),
    Field("track_a", "int32", "", "track_id of the first player involved."),
    Field("track_b", "int32", "", "track_id of the second player (null for boards)."),
    Field("team_a", "string", "", "Team of the first player.", True, TEAM_VALUES),
    Field("team_b", "string", "", "Team of the second player.", True, TEAM_VALUES),
    Field(
        "closing_velocity_mps",
        "float64",
        "m/s",
        "Relative velocity along the line of centres, positive when approaching.",
    ),
    Field("relative_speed_mps", "float64", "m/s", "Norm of the relative velocity."),
    Field("confidence", "float32", "", "Confidence that the impact is real, in [0, 1]."),
    Field(
        "contact_type",
        "string",
        "",
        "Contact type from the upstream event (e.g. shoulder, elbow, stick).",
    ),
    Field(
        "head_location",
        "string",
        "",
        "Where the head was struck (upstream event), e.g. front, side, back.",
    ),
    Field(
        "direction",
        "string",
        "",
        "Direction of the hit relative to the struck player (upstream event).",
    ),
    Field("upstream_event_id", "string", "", "Id of the matched upstream event."),
    Field(
        "distance_m",
        "float64",
        "m",
        "Distance between the two players (or player and boards) at contact.",
    ),
    Field(
        "closing_velocity_ci95_mps",
        "float64",
        "m/s",
        "Half width of the 95 % interval of the closing velocity.",
    ),
    Field(
        "pre_window_frames",
        "int32",
        "",
        "Frames before contact used for the pre-impact velocities.",
    ),
    Field(
        "pre_end_frame",
        "int32",
        "",
        "Last frame of the pre-impact velocity window (before contact deceleration).",
    ),
    # --- player_impacts -----------------------------------------------------------------
    Field(
        "side", "string", "", "Which player of the impact this row is (a or b).", True, SIDE_VALUES
    ),
    Field("n_frames_used", "int32", "", "Frames with a position inside the pre-impact window."),
    Field(
        "is_struck",
        "bool",
        "",
        "True for the player who was hit, false for the hitter; null if unknown.",
    ),
]

FIELDS: dict[str, Field] = {}
for _f in _F:
    if _f.name in FIELDS:
        raise SchemaDeclarationError(f"field {_f.name!r} declared twice")
    FIELDS[_f.name] = _f
del _f
