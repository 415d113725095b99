"""MCAP message schemas of the per-game trace (DESIGN §4).

Well-known Foxglove protobuf schemas carry the visual channels; the project's own messages are
JSON with a JSON Schema (Foxglove decodes and plots them). Their fields reuse the column
declarations of :mod:`schemas.fields`, so a value means the same in a trace as in a table.

Channels (topic → schema):
    /rink               foxglove.SceneUpdate       template markings as LinePrimitives, t = 0
    /homography         rinkflow.Homography        9 floats image px → rink m, status, quality
    /detections         foxglove.ImageAnnotations  person boxes (PointsAnnotation LINE_LOOP)
    /tracks             foxglove.SceneUpdate       players in rink metres: cube, id text, velocity arrow
    /velocity           rinkflow.Velocity          per-frame speeds (plot ``/velocity.tracks[:]{track_id==7}.speed_mps``)
    /impacts            rinkflow.Impact            one message per impact, at its contact time
    /camera/compressed  foxglove.CompressedImage   optional subsampled JPEG frames
"""

from __future__ import annotations

import json
from typing import Any

from schemas.fields import FIELDS
from schemas.tables import TABLES

_JSON_TYPES = {
    "string": "string",
    "bool": "boolean",
    "int16": "integer",
    "int32": "integer",
    "int64": "integer",
    "float32": "number",
    "float64": "number",
    "date": "string",
    "timestamp": "string",
}

TOPIC_RINK = "/rink"
TOPIC_HOMOGRAPHY = "/homography"
TOPIC_DETECTIONS = "/detections"
TOPIC_TRACKS = "/tracks"
TOPIC_VELOCITY = "/velocity"
TOPIC_IMPACTS = "/impacts"
TOPIC_CAMERA = "/camera/compressed"

#: metadata record holding the schema version and the game's provenance
METADATA_NAME = "rinkflow"


def _prop(name: str) -> dict[str, Any]:
    f = FIELDS[name]
    jtype: Any = _JSON_TYPES[f.type]
    if f.nullable:
        jtype = [jtype, "null"]
    out: dict[str, Any] = {
        "type": jtype,
        "description": f.description + (f" [{f.unit}]" if f.unit else ""),
    }
    if f.values is not None:
        out["enum"] = [*f.values, None] if f.nullable else list(f.values)
    return out


def _object(title: str, names: list[str], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    props = {n: _prop(n) for n in names}
    props.update(extra or {})
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


HOMOGRAPHY_FIELDS = ["frame", "t_s", "status", "n_landmarks", "n_inliers", "reproj_rmse_m", "camera_dev_m"]
HOMOGRAPHY_SCHEMA: dict[str, Any] = _object(
    "rinkflow.Homography",
    HOMOGRAPHY_FIELDS,
    {
        "h": {
            "type": ["array", "null"],
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
            "description": "Row-major 3×3 homography image px → rink m (h22 = 1); null when missing.",
        }
    },
)

VELOCITY_TRACK_FIELDS = [
    "track_id",
    "player_id",
    "team",
    "x_m",
    "y_m",
    "vx_mps",
    "vy_mps",
    "speed_mps",
    "band",
]
VELOCITY_SCHEMA: dict[str, Any] = _object(
    "rinkflow.Velocity",
    ["frame", "t_s"],
    {
        "tracks": {
            "type": "array",
            "items": _object("rinkflow.TrackVelocity", VELOCITY_TRACK_FIELDS),
        }
    },
)

IMPACT_FIELDS = [n for n in TABLES["impacts"].field_names if n not in ("game_id", "season")]
IMPACT_SCHEMA: dict[str, Any] = _object("rinkflow.Impact", IMPACT_FIELDS)

JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    TOPIC_HOMOGRAPHY: HOMOGRAPHY_SCHEMA,
    TOPIC_VELOCITY: VELOCITY_SCHEMA,
    TOPIC_IMPACTS: IMPACT_SCHEMA,
}


def json_schema_bytes(topic: str) -> bytes:
    """The JSON Schema of a JSON topic, as stored in the MCAP schema record."""
    return json.dumps(JSON_SCHEMAS[topic], separators=(",", ":")).encode()
