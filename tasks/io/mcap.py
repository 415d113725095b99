"""One Foxglove-viewable MCAP trace per game (DESIGN §4; channels in :mod:`schemas.messages`).

Log time = video time, integer nanoseconds (``round(t_s * 1e9)``); message timestamps equal
the log time, so boxes overlay the matching camera frame in Foxglove's Image panel.

Two ways in:

- :func:`write_game_trace` — give it the game's tables (the same DataFrames / Arrow tables
  written to Parquet, table or contract column names) and optional JPEG-able frames; it writes
  every channel frame by frame in time order.
- :class:`GameTraceWriter` — a context manager with ``write_rink()`` and per-frame
  ``write_*`` methods, for streaming.

Output is atomic: ``<path>.partial`` is written and renamed on a clean exit, removed on error.
:func:`read_trace` reads a trace back (protobuf and JSON decoded) after checking its schema
version.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.duration_pb2 import Duration
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_protobuf.schema import register_schema as register_protobuf_schema

from schemas import CONTRACT_ALIASES, SCHEMA_VERSION, VERSION_KEY
from schemas.messages import (
    HOMOGRAPHY_FIELDS,
    IMPACT_FIELDS,
    JSON_SCHEMAS,
    METADATA_NAME,
    TOPIC_CAMERA,
    TOPIC_DETECTIONS,
    TOPIC_HOMOGRAPHY,
    TOPIC_IMPACTS,
    TOPIC_RINK,
    TOPIC_TRACKS,
    TOPIC_VELOCITY,
    VELOCITY_TRACK_FIELDS,
    json_schema_bytes,
)
from tasks.errors import InvalidArgumentError, SchemaError
from tasks.io.parquet import check_schema_version
from tasks.rink import NHL, RinkTemplate, markings

TableLike: TypeAlias = pa.Table | pd.DataFrame

RINK_FRAME = "rink"
CAMERA_FRAME = "camera"
PLAYER_HEIGHT_M = 1.8
ARROW_SECONDS = 0.5  # an arrow's length shows where the player will be in this many seconds

_PAINT = {
    "red": Color(r=0.8, g=0.1, b=0.1, a=1.0),
    "blue": Color(r=0.1, g=0.25, b=0.85, a=1.0),
    "boards": Color(r=0.35, g=0.35, b=0.35, a=1.0),
}
_TEAM = {
    "light": Color(r=0.95, g=0.95, b=0.95, a=1.0),
    "dark": Color(r=0.12, g=0.12, b=0.45, a=1.0),
    "none": Color(r=1.0, g=0.6, b=0.0, a=1.0),
}
_UNKNOWN = Color(r=0.5, g=0.5, b=0.5, a=1.0)


def time_ns(t_s: float) -> int:
    """Video time in seconds → integer nanoseconds (the MCAP log time)."""
    if not math.isfinite(t_s) or t_s < 0:
        raise InvalidArgumentError("t_s", t_s, "a finite time >= 0 s")
    return round(t_s * 1e9)


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def _yaw_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _py(v: Any) -> Any:
    """numpy / pandas scalars → JSON-able Python values (NaN, NA → None)."""
    if v is None or v is pd.NA:
        return None
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, pd.Timestamp | np.datetime64):
        return str(v)
    return v


def _isnum(v: Any) -> bool:
    return (
        v is not None
        and v is not pd.NA
        and isinstance(v, int | float | np.number)
        and math.isfinite(float(v))
    )


@dataclass(frozen=True)
class TraceInfo:
    """What a trace is of: stamped into its ``rinkflow`` metadata record."""

    game_id: str
    season: str
    fps: float
    rink: RinkTemplate = NHL
    extra: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.game_id:
            raise InvalidArgumentError("game_id", self.game_id, "a non-empty string")
        if not (isinstance(self.fps, int | float) and math.isfinite(self.fps) and self.fps > 0):
            raise InvalidArgumentError("fps", self.fps, "a positive frame rate")

    def metadata(self) -> dict[str, str]:
        meta = {
            VERSION_KEY: SCHEMA_VERSION,
            "game_id": self.game_id,
            "season": self.season,
            "fps": repr(float(self.fps)),
            "rink_template": self.rink.name,
            "rink_template_json": json.dumps(self.rink.to_dict()),
        }
        meta.update({str(k): str(v) for k, v in self.extra.items()})
        return meta


class GameTraceWriter:
    """Writes one game's MCAP. Use as a context manager; call ``write_*`` in time order.

    Each ``write_*`` takes plain rows (mappings with table column names) for one frame.
    """

    def __init__(self, path: str | Path, info: TraceInfo, *, chunk_size: int = 1 << 20) -> None:
        self.path = Path(path)
        self.info = info
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.partial, "wb")  # noqa: SIM115 - closed in close()/abort()
        self._writer = McapWriter(
            self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD
        )
        self._writer.start(profile="", library=f"rinkflow schema {SCHEMA_VERSION}")
        self._channels: dict[str, int] = {}
        self._last_ns: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._writer.add_metadata(METADATA_NAME, info.metadata())
        self._done = False

    # --- plumbing --------------------------------------------------------------------------
    def _channel_protobuf(self, topic: str, message_type: Any) -> int:
        if topic not in self._channels:
            sid = register_protobuf_schema(self._writer, message_type)
            self._channels[topic] = self._writer.register_channel(
                topic, MessageEncoding.Protobuf, sid
            )
        return self._channels[topic]

    def _channel_json(self, topic: str) -> int:
        if topic not in self._channels:
            sid = self._writer.register_schema(
                name=str(JSON_SCHEMAS[topic]["title"]),
                encoding=SchemaEncoding.JSONSchema,
                data=json_schema_bytes(topic),
            )
            self._channels[topic] = self._writer.register_channel(topic, MessageEncoding.JSON, sid)
        return self._channels[topic]

    def _add(self, topic: str, channel_id: int, t_ns: int, data: bytes) -> None:
        if t_ns < self._last_ns.get(topic, -1):
            raise InvalidArgumentError(
                f"log time on {topic}", t_ns, f">= the previous message's {self._last_ns[topic]} ns"
            )
        self._last_ns[topic] = t_ns
        seq = self.counts.get(topic, 0)
        self._writer.add_message(
            channel_id, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq
        )
        self.counts[topic] = seq + 1

    def _proto(self, topic: str, t_ns: int, msg: Any) -> None:
        self._add(topic, self._channel_protobuf(topic, type(msg)), t_ns, msg.SerializeToString())

    def _json(self, topic: str, t_ns: int, obj: Mapping[str, Any]) -> None:
        data = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
        self._add(topic, self._channel_json(topic), t_ns, data)

    def frame_time_ns(self, frame: int) -> int:
        return time_ns(frame / self.info.fps)

    # --- channels --------------------------------------------------------------------------
    def write_rink(self, t_ns: int = 0) -> None:
        """``/rink``: every template marking as a line (closed ones as loops), forever."""
        ent = SceneEntity(timestamp=_stamp(t_ns), frame_id=RINK_FRAME, id="rink", frame_locked=True)
        for m in markings(self.info.rink):
            pts = np.asarray(m.points_m, dtype=float)
            ent.lines.append(
                LinePrimitive(
                    type=LinePrimitive.LINE_LOOP if m.closed else LinePrimitive.LINE_STRIP,
                    pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=_yaw_quaternion(0.0)),
                    thickness=max(float(m.width_m), 0.05),
                    scale_invariant=False,
                    points=[Point3(x=float(x), y=float(y), z=0.0) for x, y in pts],
                    color=_PAINT.get(m.colour, _UNKNOWN),
                )
            )
            ent.metadata.append(KeyValuePair(key=m.name, value=m.kind))
        self._proto(TOPIC_RINK, t_ns, SceneUpdate(entities=[ent]))

    def write_homography(self, row: Mapping[str, Any]) -> None:
        """``/homography`` for one ``frames`` row (h00…h22, status, quality)."""
        frame = int(row["frame"])
        t_ns = self.frame_time_ns(frame)
        h = [_py(row.get(f"h{i}{j}")) for i in range(3) for j in range(3)]
        msg: dict[str, Any] = {k: _py(row.get(k)) for k in HOMOGRAPHY_FIELDS}
        msg["frame"], msg["t_s"] = frame, t_ns / 1e9
        msg["h"] = h if all(v is not None for v in h) else None
        self._json(TOPIC_HOMOGRAPHY, t_ns, msg)

    def write_detections(self, frame: int, rows: Iterable[Mapping[str, Any]]) -> None:
        """``/detections``: one LINE_LOOP box per detection, coloured by team."""
        t_ns = self.frame_time_ns(frame)
        stamp = _stamp(t_ns)
        ann = ImageAnnotations()
        for r in rows:
            x1, y1, x2, y2 = (float(r[k]) for k in ("x1_px", "y1_px", "x2_px", "y2_px"))
            colour = _TEAM.get(str(r.get("team")), _UNKNOWN)
            ann.points.append(
                PointsAnnotation(
                    timestamp=stamp,
                    type=PointsAnnotation.LINE_LOOP,
                    points=[
                        Point2(x=x1, y=y1),
                        Point2(x=x2, y=y1),
                        Point2(x=x2, y=y2),
                        Point2(x=x1, y=y2),
                    ],
                    outline_color=colour,
                    thickness=2.0,
                    metadata=[
                        KeyValuePair(key="class_name", value=str(r.get("class_name", ""))),
                        KeyValuePair(key="score", value=f"{float(r.get('score') or 0.0):.3f}"),
                    ],
                )
            )
        self._proto(TOPIC_DETECTIONS, t_ns, ann)

    def write_tracks(self, frame: int, rows: Iterable[Mapping[str, Any]]) -> None:
        """``/tracks``: a cube per positioned track with its id and (if known) a velocity arrow.

        Rows need track_id, x_m, y_m (rows without a position are skipped) and may carry
        player_id, team, vx_mps, vy_mps. Entities live two frames, so lost tracks vanish.
        """
        t_ns = self.frame_time_ns(frame)
        stamp = _stamp(t_ns)
        life_ns = time_ns(2.0 / self.info.fps)
        update = SceneUpdate()
        for r in rows:
            x: Any = r.get("x_m")
            y: Any = r.get("y_m")
            if not (_isnum(x) and _isnum(y)):
                continue
            tid = int(r["track_id"])
            colour = _TEAM.get(str(r.get("team")), _UNKNOWN)
            pid = _py(r.get("player_id"))
            label = f"#{tid}" + (f" p{pid}" if pid is not None else "")
            ent = SceneEntity(
                timestamp=stamp,
                frame_id=RINK_FRAME,
                id=f"track-{tid}",
                lifetime=Duration(seconds=life_ns // 1_000_000_000, nanos=life_ns % 1_000_000_000),
                frame_locked=True,
                metadata=[KeyValuePair(key="track_id", value=str(tid))],
            )
            centre = Vector3(x=float(x), y=float(y), z=PLAYER_HEIGHT_M / 2)
            ent.cubes.append(
                CubePrimitive(
                    pose=Pose(position=centre, orientation=_yaw_quaternion(0.0)),
                    size=Vector3(x=0.6, y=0.6, z=PLAYER_HEIGHT_M),
                    color=colour,
                )
            )
            ent.texts.append(
                TextPrimitive(
                    pose=Pose(
                        position=Vector3(x=float(x), y=float(y), z=PLAYER_HEIGHT_M + 0.4),
                        orientation=_yaw_quaternion(0.0),
                    ),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=colour,
                    text=label,
                )
            )
            vx: Any = r.get("vx_mps")
            vy: Any = r.get("vy_mps")
            if _isnum(vx) and _isnum(vy):
                speed = math.hypot(float(vx), float(vy))
                if speed > 0:
                    ent.arrows.append(
                        ArrowPrimitive(
                            pose=Pose(
                                position=Vector3(x=float(x), y=float(y), z=0.05),
                                orientation=_yaw_quaternion(math.atan2(float(vy), float(vx))),
                            ),
                            shaft_length=speed * ARROW_SECONDS,
                            shaft_diameter=0.12,
                            head_length=0.4,
                            head_diameter=0.3,
                            color=colour,
                        )
                    )
            update.entities.append(ent)
        self._proto(TOPIC_TRACKS, t_ns, update)

    def write_velocity(self, frame: int, rows: Iterable[Mapping[str, Any]]) -> None:
        """``/velocity``: the frame's per-track speeds as plottable JSON."""
        t_ns = self.frame_time_ns(frame)
        tracks = [{k: _py(r.get(k)) for k in VELOCITY_TRACK_FIELDS} for r in rows]
        self._json(TOPIC_VELOCITY, t_ns, {"frame": int(frame), "t_s": t_ns / 1e9, "tracks": tracks})

    def write_impact(self, row: Mapping[str, Any]) -> None:
        """``/impacts``: one impact at its contact time (``t_s``)."""
        t_ns = time_ns(float(row["t_s"]))
        self._json(TOPIC_IMPACTS, t_ns, {k: _py(row.get(k)) for k in IMPACT_FIELDS})

    def write_camera_jpeg(self, frame: int, jpeg: bytes) -> None:
        """``/camera/compressed``: one JPEG-encoded frame."""
        t_ns = self.frame_time_ns(frame)
        self._proto(
            TOPIC_CAMERA,
            t_ns,
            CompressedImage(
                timestamp=_stamp(t_ns), frame_id=CAMERA_FRAME, data=jpeg, format="jpeg"
            ),
        )

    def write_camera_frame(
        self, frame: int, image_bgr: npt.NDArray[np.uint8], quality: int = 80
    ) -> None:
        """Encode an (H, W, 3) uint8 BGR frame as JPEG and write it to ``/camera/compressed``."""
        import cv2

        ok, buf = cv2.imencode(".jpg", image_bgr, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
        if not ok:
            raise InvalidArgumentError(
                "image_bgr", getattr(image_bgr, "shape", None), "an (H, W, 3) uint8 image"
            )
        self.write_camera_jpeg(frame, buf.tobytes())

    # --- lifecycle -------------------------------------------------------------------------
    def close(self) -> Path:
        """Finish the file and move it into place; return the final path."""
        if not self._done:
            self._writer.finish()
            self._file.close()
            os.replace(self.partial, self.path)
            self._done = True
        return self.path

    def abort(self) -> None:
        """Drop the partial file (after an error)."""
        if not self._done:
            self._file.close()
            self.partial.unlink(missing_ok=True)
            self._done = True

    def __enter__(self) -> GameTraceWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --- whole-game convenience ----------------------------------------------------------------


_INT_COLUMNS = (
    "frame",
    "track_id",
    "player_id",
    "track_a",
    "track_b",
    "player_a",
    "player_b",
)


def _frame(data: TableLike | None) -> pd.DataFrame | None:
    if data is None:
        return None
    df = data.to_pandas() if isinstance(data, pa.Table) else data
    df = df.rename(
        columns={
            k: v for k, v in CONTRACT_ALIASES.items() if k in df.columns and v not in df.columns
        }
    )
    ints = [c for c in _INT_COLUMNS if c in df.columns and pd.api.types.is_float_dtype(df[c])]
    if ints:  # ids that pandas turned into floats (NaN for unknown) → nullable integers
        df = df.astype({c: "Int64" for c in ints})
    return df


def _by_frame(df: pd.DataFrame | None, name: str) -> dict[int, list[dict[str, Any]]]:
    if df is None or df.empty:
        return {}
    if "frame" not in df.columns:
        raise SchemaError(f"trace input {name!r}: missing column 'frame'")
    out: dict[int, list[dict[str, Any]]] = {}
    for rec in df.sort_values("frame", kind="stable").to_dict("records"):
        out.setdefault(int(rec["frame"]), []).append(rec)
    return out


def write_game_trace(
    path: str | Path,
    info: TraceInfo,
    *,
    frames: TableLike | None = None,
    detections: TableLike | None = None,
    tracks: TableLike | None = None,
    velocities: TableLike | None = None,
    impacts: TableLike | None = None,
    images: Iterable[tuple[int, npt.NDArray[np.uint8]]] | None = None,
    camera_every: int = 0,
) -> Path:
    """Write the game's MCAP trace at ``path`` (atomically) and return it.

    Args:
        frames, detections, tracks, velocities, impacts: the game's tables (rows of one game).
            ``/tracks`` uses tracks' positions joined with velocities' vx/vy on (frame,
            track_id); with velocities only, their smoothed positions.
        images: optional ``(frame, (H, W, 3) uint8 BGR)`` pairs in frame order (e.g. a video
            reader); every ``camera_every``-th frame is JPEG-encoded to ``/camera/compressed``
            (0: none).
    """
    if camera_every < 0:
        raise InvalidArgumentError("camera_every", camera_every, "0 (no images) or a positive step")
    fr, de, tr, ve, im = (_frame(x) for x in (frames, detections, tracks, velocities, impacts))
    if tr is not None and ve is not None and not ve.empty:
        vel_cols = [c for c in ("vx_mps", "vy_mps") if c in ve.columns]
        tr = tr.drop(columns=[c for c in vel_cols if c in tr.columns]).merge(
            ve[["frame", "track_id", *vel_cols]], on=["frame", "track_id"], how="left"
        )
    elif tr is None:
        tr = ve
    hom, det, trk, vel = (
        _by_frame(x, n)
        for x, n in ((fr, "frames"), (de, "detections"), (tr, "tracks"), (ve, "velocities"))
    )
    imp = _by_frame(im, "impacts")
    all_frames = sorted(set(hom) | set(det) | set(trk) | set(vel) | set(imp))
    image_iter: Iterator[tuple[int, npt.NDArray[np.uint8]]] = iter(
        images if images is not None and camera_every else ()
    )
    pending = next(image_iter, None)
    with GameTraceWriter(path, info) as w:
        w.write_rink()

        def flush_images(upto: int) -> None:
            nonlocal pending
            while pending is not None and pending[0] <= upto:
                if pending[0] % camera_every == 0:
                    w.write_camera_frame(pending[0], pending[1])
                pending = next(image_iter, None)

        for f in all_frames:
            flush_images(f)
            for row in hom.get(f, []):
                w.write_homography(row)
            if f in det:
                w.write_detections(f, det[f])
            if f in trk:
                w.write_tracks(f, trk[f])
            if f in vel:
                w.write_velocity(f, vel[f])
            for row in sorted(imp.get(f, []), key=lambda r: float(r["t_s"])):
                w.write_impact(row)
        flush_images(2**62)
    return Path(path)


# --- reading -------------------------------------------------------------------------------


class _JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        if message_encoding == MessageEncoding.JSON:
            return lambda data: json.loads(data)
        return None


@dataclass(frozen=True)
class TraceMessage:
    topic: str
    log_time_ns: int
    schema_name: str
    message: Any


@dataclass(frozen=True)
class Trace:
    """A trace read back: its ``rinkflow`` metadata and decoded messages in log-time order."""

    metadata: dict[str, str]
    messages: list[TraceMessage]

    def topic(self, name: str) -> list[TraceMessage]:
        return [m for m in self.messages if m.topic == name]

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in self.messages:
            out[m.topic] = out.get(m.topic, 0) + 1
        return out


def read_trace(path: str | Path, topics: list[str] | None = None) -> Trace:
    """Read and decode a trace; refuse one whose schema major version is unknown."""
    p = Path(path)
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), _JsonDecoderFactory()])
        meta: dict[str, str] = {}
        for rec in reader.iter_metadata():
            if rec.name == METADATA_NAME:
                meta = dict(rec.metadata)
        check_schema_version(meta, str(p))
        msgs = [
            TraceMessage(ch.topic, msg.log_time, sch.name if sch is not None else "", dec)
            for sch, ch, msg, dec in reader.iter_decoded_messages(
                topics=topics, log_time_order=True
            )
        ]
    return Trace(meta, msgs)
