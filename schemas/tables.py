"""The rinkflow tables: which declared fields each holds, its primary key, and the derived
Arrow schema and DuckDB column list. Bump :data:`SCHEMA_VERSION` minor for additive changes
(new nullable columns), major for anything that breaks readers."""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

from schemas.fields import FIELDS, Field, SchemaDeclarationError

#: "major.minor"; stamped into Parquet key-value metadata and MCAP metadata.
SCHEMA_VERSION = "1.0"
SCHEMA_MAJOR = int(SCHEMA_VERSION.split(".")[0])
#: metadata keys
VERSION_KEY = "rinkflow.schema_version"
TABLE_KEY = "rinkflow.table"

#: columns every table starts with; the Parquet partition keys
PARTITION_KEYS = ("season", "game_id")


@dataclass(frozen=True)
class Table:
    """A table: its name, description, ordered field names and primary key (never null)."""

    name: str
    description: str
    field_names: tuple[str, ...]
    primary_key: tuple[str, ...]

    def __post_init__(self) -> None:
        unknown = [n for n in self.field_names if n not in FIELDS]
        if unknown:
            raise SchemaDeclarationError(f"table {self.name!r}: undeclared field(s) {unknown}")
        if len(set(self.field_names)) != len(self.field_names):
            raise SchemaDeclarationError(f"table {self.name!r}: duplicate field names")
        missing_pk = [n for n in self.primary_key if n not in self.field_names]
        if missing_pk:
            raise SchemaDeclarationError(
                f"table {self.name!r}: primary key {missing_pk} not among its fields"
            )
        for key in ("game_id", "season"):
            if key not in self.field_names:
                raise SchemaDeclarationError(f"table {self.name!r}: every table needs {key!r}")

    @property
    def fields(self) -> tuple[Field, ...]:
        return tuple(FIELDS[n] for n in self.field_names)

    def is_nullable(self, name: str) -> bool:
        return FIELDS[name].nullable and name not in self.primary_key

    @property
    def arrow_schema(self) -> pa.Schema:
        """The Arrow schema, stamped with the table name and schema version."""
        return pa.schema(
            [FIELDS[n].arrow_field(self.is_nullable(n)) for n in self.field_names],
            metadata={VERSION_KEY: SCHEMA_VERSION, TABLE_KEY: self.name},
        )

    def sql_columns(self) -> list[tuple[str, str]]:
        """(column name, DuckDB type) in table order."""
        return [(n, FIELDS[n].sql_type) for n in self.field_names]

    def create_table_sql(self) -> str:
        """DuckDB DDL for a physical table of this shape (NOT NULL on required columns)."""
        cols = ",\n  ".join(
            f"{n} {FIELDS[n].sql_type}{'' if self.is_nullable(n) else ' NOT NULL'}"
            for n in self.field_names
        )
        return f"CREATE TABLE {self.name} (\n  {cols},\n  PRIMARY KEY ({', '.join(self.primary_key)})\n)"


_KEYS = ("game_id", "season")
_FRAME = ("game_id", "season", "frame", "t_s")
_H = tuple(f"h{i}{j}" for i in range(3) for j in range(3))
_BOX = ("x1_px", "y1_px", "x2_px", "y2_px")

TABLES: dict[str, Table] = {
    t.name: t
    for t in (
        Table(
            "games",
            "One row per processed game: provenance, video geometry, rink template, teams.",
            (
                *_KEYS,
                "date",
                "level",
                "home_team",
                "away_team",
                "light_team",
                "dark_team",
                "video_path",
                "fingerprint",
                "fps",
                "n_frames",
                "width_px",
                "height_px",
                "rink_template",
                "rink_template_json",
                "pipeline_version",
                "config_digest",
                "processed_at",
            ),
            ("game_id",),
        ),
        Table(
            "frames",
            "One row per video frame: the image→rink homography and its quality.",
            (*_FRAME, *_H, "n_landmarks", "n_inliers", "reproj_rmse_m", "status",
             "camera_x_m", "camera_y_m", "camera_z_m", "camera_dev_m"),
            ("game_id", "frame"),
        ),
        Table(
            "detections",
            "One row per detected person box per frame.",
            (*_FRAME, "detection_id", *_BOX, "score", "class_name", "role", "team"),
            ("game_id", "frame", "detection_id"),
        ),
        Table(
            "tracks",
            "One row per track per frame: box, foot point, rink position and quality flags.",
            (
                *_FRAME,
                "track_id",
                "player_id",
                "team",
                "role",
                *_BOX,
                "score",
                "foot_u_px",
                "foot_v_px",
                "foot_source",
                "x_m",
                "y_m",
                "is_interpolated",
                "is_on_ice",
                "homography_status",
                "player_name",
                "jersey_number",
            ),
            ("game_id", "frame", "track_id"),
        ),
        Table(
            "velocities",
            "One row per track per frame: smoothed rink position and velocity.",
            (
                *_FRAME,
                "track_id",
                "player_id",
                "team",
                "role",
                "x_m",
                "y_m",
                "vx_mps",
                "vy_mps",
                "speed_mps",
                "speed_ci95_mps",
                "method",
                "window_frames",
                "band",
                "segment",
            ),
            ("game_id", "frame", "track_id"),
        ),
        Table(
            "impacts",
            "One row per impact (upstream event or detected contact) with its closing velocity.",
            (
                *_KEYS,
                "impact_id",
                "frame",
                "t_s",
                "source",
                "kind",
                "player_a",
                "player_b",
                "track_a",
                "track_b",
                "team_a",
                "team_b",
                "closing_velocity_mps",
                "relative_speed_mps",
                "band",
                "confidence",
                "x_m",
                "y_m",
                "contact_type",
                "head_location",
                "direction",
                "upstream_event_id",
                "distance_m",
                "closing_velocity_ci95_mps",
                "pre_window_frames",
                "pre_end_frame",
            ),
            ("game_id", "impact_id"),
        ),
        Table(
            "player_impacts",
            "One row per player per impact: the player's velocity over the window before contact.",
            (
                *_KEYS,
                "impact_id",
                "frame",
                "t_s",
                "player_id",
                "track_id",
                "team",
                "role",
                "vx_mps",
                "vy_mps",
                "speed_mps",
                "band",
                "window_frames",
                "is_struck",
                "side",
                "x_m",
                "y_m",
                "speed_ci95_mps",
                "n_frames_used",
            ),
            ("game_id", "impact_id", "track_id"),
        ),
    )
}

#: Column names used by the stage contracts (docs/CONTRACTS.md) → table column names;
#: :func:`tasks.io.parquet.prepare_table` applies them so stage outputs can be written as is.
CONTRACT_ALIASES: dict[str, str] = {
    "x1": "x1_px",
    "y1": "y1_px",
    "x2": "x2_px",
    "y2": "y2_px",
    "width": "width_px",
    "height": "height_px",
    "class": "class_name",
    "object_a": "track_a",
    "object_b": "track_b",
    "name": "player_name",
    "number": "jersey_number",
}


def get_table(name: str) -> Table:
    """The declared table called ``name``; an unknown name lists the valid ones."""
    try:
        return TABLES[name]
    except KeyError:
        from tasks.errors import SchemaError

        raise SchemaError(
            f"table {name!r} is not declared; valid tables: {sorted(TABLES)}"
        ) from None
