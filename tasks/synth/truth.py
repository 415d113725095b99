"""Ground truth of the oracle: per-frame records, the on-disk tables (docs/CONTRACTS.md §1) and
their reader :func:`load_truth`.

Pixel convention: continuous coordinates, the image spans ``[0, W] × [0, H]`` and pixel
``(col, row)`` covers ``[col, col+1) × [row, row+1)`` (see :mod:`tasks.synth.scene`). Boxes
``x1, y1, x2, y2`` are pixel *edges* of the visible extent (so ``x2 - x1`` is a width in pixels).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from tasks.detection.types import Detections, LandmarkDetections
from tasks.errors import RinkflowError
from tasks.synth.camera import Camera
from tasks.synth.motion import Impact

FloatArray = npt.NDArray[np.float64]

TRUTH_VERSION = 1
H_COLUMNS = tuple(f"h{i}{j}" for i in range(3) for j in range(3))


class TruthError(RinkflowError):
    """A truth directory is missing, incomplete or malformed."""


@dataclass(frozen=True)
class FrameTruth:
    """Exact truth of one rendered frame (N objects, L landmarks).

    Attributes:
        frame, t_s: 0-based index and time (``frame / fps``).
        camera: the frame's :class:`Camera`; ``H_image_to_rink``: (3, 3), H[2,2] = 1.
        object_id: (N,) int32; role, team, class_name: (N,) str (class names of
            :data:`tasks.detection.types.PERSON_CLASSES`).
        xy_m, v_mps: (N, 2) rink position of the skate contact point and its velocity.
        foot_uv: (N, 2) projection of that point (pixels, even when hidden or off-image).
        xyxy: (N, 4) float32 visible box (pixel edges, clipped to the image; NaN if unseen).
        visibility: (N,) visible share of the body's pixels; height_m: (N,); in_frame: (N,) bool.
        lm_name, lm_group: (L,) str; lm_uv: (L, 2) projection (NaN behind the camera);
        lm_xy_m: (L, 2); lm_visible: (L,) bool (inside the image, in front of the camera,
        not hidden by the near boards or by a body).
    """

    frame: int
    t_s: float
    camera: Camera
    H_image_to_rink: FloatArray
    object_id: npt.NDArray[np.int32]
    role: npt.NDArray[np.str_]
    team: npt.NDArray[np.str_]
    class_name: npt.NDArray[np.str_]
    xy_m: FloatArray
    v_mps: FloatArray
    foot_uv: FloatArray
    xyxy: npt.NDArray[np.float32]
    visibility: npt.NDArray[np.float32]
    height_m: FloatArray
    in_frame: npt.NDArray[np.bool_]
    lm_name: npt.NDArray[np.str_]
    lm_group: npt.NDArray[np.str_]
    lm_uv: FloatArray
    lm_xy_m: FloatArray
    lm_visible: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        n, m = len(self.object_id), len(self.lm_name)
        shapes: dict[str, tuple[Any, tuple[int, ...]]] = {
            "H_image_to_rink": (self.H_image_to_rink, (3, 3)),
            "xy_m": (self.xy_m, (n, 2)),
            "v_mps": (self.v_mps, (n, 2)),
            "foot_uv": (self.foot_uv, (n, 2)),
            "xyxy": (self.xyxy, (n, 4)),
            "visibility": (self.visibility, (n,)),
            "height_m": (self.height_m, (n,)),
            "in_frame": (self.in_frame, (n,)),
            "role": (self.role, (n,)),
            "team": (self.team, (n,)),
            "class_name": (self.class_name, (n,)),
            "lm_group": (self.lm_group, (m,)),
            "lm_uv": (self.lm_uv, (m, 2)),
            "lm_xy_m": (self.lm_xy_m, (m, 2)),
            "lm_visible": (self.lm_visible, (m,)),
        }
        for name, (arr, shape) in shapes.items():
            if np.shape(arr) != shape:
                raise TruthError(f"FrameTruth {self.frame}: {name} expected shape {shape}, got {np.shape(arr)}")

    def detections(self) -> Detections:
        """The in-frame bodies as perfect :class:`Detections` (score 1, visible boxes)."""
        keep = self.in_frame
        return Detections.from_names(self.xyxy[keep], np.ones(int(keep.sum()), np.float32), list(self.class_name[keep]))

    def landmark_detections(self) -> LandmarkDetections:
        """The visible landmarks as perfect :class:`LandmarkDetections` (with instance names)."""
        keep = self.lm_visible
        return LandmarkDetections(
            self.lm_uv[keep].astype(np.float32), np.ones(int(keep.sum()), np.float32), self.lm_group[keep], self.lm_name[keep]
        )


# --- tables ---------------------------------------------------------------------------------

CAMERA_SCHEMA = pa.schema(
    [("frame", pa.int32()), ("t_s", pa.float64())]
    + [(c, pa.float64()) for c in H_COLUMNS]
    + [(c, pa.float64()) for c in ("cam_x_m", "cam_y_m", "cam_z_m", "pan_rad", "tilt_rad", "focal_px")]
)
OBJECTS_SCHEMA = pa.schema(
    [
        ("frame", pa.int32()), ("t_s", pa.float64()), ("object_id", pa.int32()), ("role", pa.string()),
        ("team", pa.string()), ("class_name", pa.string()), ("x_m", pa.float64()), ("y_m", pa.float64()),
        ("vx_mps", pa.float64()), ("vy_mps", pa.float64()), ("foot_u_px", pa.float64()),
        ("foot_v_px", pa.float64()), ("x1", pa.float64()), ("y1", pa.float64()), ("x2", pa.float64()),
        ("y2", pa.float64()), ("visibility", pa.float64()), ("height_m", pa.float64()), ("in_frame", pa.bool_()),
    ]
)
LANDMARKS_SCHEMA = pa.schema(
    [
        ("frame", pa.int32()), ("t_s", pa.float64()), ("name", pa.string()), ("group", pa.string()),
        ("u_px", pa.float64()), ("v_px", pa.float64()), ("x_m", pa.float64()), ("y_m", pa.float64()),
        ("is_visible", pa.bool_()),
    ]
)
IMPACTS_SCHEMA = pa.schema(
    [
        ("frame", pa.int32()), ("t_s", pa.float64()), ("object_a", pa.int32()), ("object_b", pa.int32()),
        ("kind", pa.string()), ("closing_velocity_mps", pa.float64()), ("relative_speed_mps", pa.float64()),
        ("x_m", pa.float64()), ("y_m", pa.float64()), ("scripted", pa.bool_()),
    ]
)
TABLES = {"camera": CAMERA_SCHEMA, "objects": OBJECTS_SCHEMA, "landmarks": LANDMARKS_SCHEMA, "impacts": IMPACTS_SCHEMA}


class TruthTables:
    """Accumulates :class:`FrameTruth` records into the four truth tables."""

    def __init__(self) -> None:
        self._cam: dict[str, list[Any]] = {f.name: [] for f in CAMERA_SCHEMA}
        self._obj: list[dict[str, Any]] = []
        self._lm: list[dict[str, Any]] = []

    def add(self, ft: FrameTruth) -> None:
        c = self._cam
        c["frame"].append(ft.frame)
        c["t_s"].append(ft.t_s)
        for name, value in zip(H_COLUMNS, ft.H_image_to_rink.reshape(-1), strict=True):
            c[name].append(float(value))
        cam = ft.camera
        for name, v in (("cam_x_m", cam.x_m), ("cam_y_m", cam.y_m), ("cam_z_m", cam.z_m),
                        ("pan_rad", cam.pan_rad), ("tilt_rad", cam.tilt_rad), ("focal_px", cam.focal_px)):
            c[name].append(float(v))
        keep = np.flatnonzero(ft.in_frame)
        n = len(keep)
        self._obj.append({
            "frame": np.full(n, ft.frame, np.int32), "t_s": np.full(n, ft.t_s),
            "object_id": ft.object_id[keep], "role": ft.role[keep], "team": ft.team[keep],
            "class_name": ft.class_name[keep], "x_m": ft.xy_m[keep, 0], "y_m": ft.xy_m[keep, 1],
            "vx_mps": ft.v_mps[keep, 0], "vy_mps": ft.v_mps[keep, 1], "foot_u_px": ft.foot_uv[keep, 0],
            "foot_v_px": ft.foot_uv[keep, 1], "x1": ft.xyxy[keep, 0].astype(float), "y1": ft.xyxy[keep, 1].astype(float),
            "x2": ft.xyxy[keep, 2].astype(float), "y2": ft.xyxy[keep, 3].astype(float),
            "visibility": ft.visibility[keep].astype(float), "height_m": ft.height_m[keep], "in_frame": ft.in_frame[keep],
        })
        m = len(ft.lm_name)
        self._lm.append({
            "frame": np.full(m, ft.frame, np.int32), "t_s": np.full(m, ft.t_s), "name": ft.lm_name,
            "group": ft.lm_group, "u_px": ft.lm_uv[:, 0], "v_px": ft.lm_uv[:, 1], "x_m": ft.lm_xy_m[:, 0],
            "y_m": ft.lm_xy_m[:, 1], "is_visible": ft.lm_visible,
        })

    @staticmethod
    def _concat(parts: list[dict[str, Any]], schema: pa.Schema) -> pa.Table:
        cols = {}
        for f in schema:
            arrays = [np.asarray(p[f.name]) for p in parts]
            cols[f.name] = pa.array(np.concatenate(arrays) if arrays else [], type=f.type)
        return pa.table(cols, schema=schema)

    def tables(self, impacts: Sequence[Impact], fps: int, v_mps: FloatArray) -> dict[str, pa.Table]:
        """The four tables; ``v_mps`` (F, N, 2) gives the impacts' relative speed."""
        cam = pa.table({f.name: pa.array(self._cam[f.name], type=f.type) for f in CAMERA_SCHEMA}, schema=CAMERA_SCHEMA)
        imp: dict[str, list[Any]] = {f.name: [] for f in IMPACTS_SCHEMA}
        for im in impacts:
            va = v_mps[im.frame, im.a]
            vb = v_mps[im.frame, im.b] if im.b >= 0 else np.zeros(2)
            row = {
                "frame": im.frame, "t_s": im.frame / fps, "object_a": im.a, "object_b": im.b, "kind": im.kind,
                "closing_velocity_mps": im.closing_velocity_mps,
                "relative_speed_mps": float(np.linalg.norm(va - vb)),
                "x_m": im.x_m, "y_m": im.y_m, "scripted": im.scripted,
            }
            for k, v in row.items():
                imp[k].append(v)
        return {
            "camera": cam,
            "objects": self._concat(self._obj, OBJECTS_SCHEMA),
            "landmarks": self._concat(self._lm, LANDMARKS_SCHEMA),
            "impacts": pa.table({f.name: pa.array(imp[f.name], type=f.type) for f in IMPACTS_SCHEMA}, schema=IMPACTS_SCHEMA),
        }


def write_truth(truth_dir: Path, meta: dict[str, Any], tables: dict[str, pa.Table]) -> None:
    """Write ``meta.json`` and ``<table>.parquet`` into ``truth_dir`` (deterministic bytes)."""
    truth_dir.mkdir(parents=True, exist_ok=True)
    (truth_dir / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    for name, table in tables.items():
        pq.write_table(table, truth_dir / f"{name}.parquet", compression="zstd")


@dataclass(frozen=True)
class Truth:
    """A clip's truth as read back: ``meta`` and the four tables as pandas DataFrames."""

    meta: dict[str, Any]
    camera: pd.DataFrame
    objects: pd.DataFrame
    landmarks: pd.DataFrame
    impacts: pd.DataFrame

    def homographies(self) -> FloatArray:
        """(F, 3, 3) image px → rink m, in frame order."""
        cam = self.camera.sort_values("frame")
        return np.asarray(cam[list(H_COLUMNS)].to_numpy(dtype=float).reshape(-1, 3, 3))

    def cameras(self) -> list[Camera]:
        """The per-frame :class:`Camera` objects."""
        w, h = int(self.meta["width"]), int(self.meta["height"])
        cam = self.camera.sort_values("frame")
        return [
            Camera(r.cam_x_m, r.cam_y_m, r.cam_z_m, r.pan_rad, r.tilt_rad, r.focal_px, w, h)
            for r in cam.itertuples(index=False)
        ]


def load_truth(truth_dir: str | Path) -> Truth:
    """Read ``<clip>.truth/`` written by :func:`tasks.synth.clip.write_clip`."""
    d = Path(truth_dir)
    if not d.is_dir():
        raise TruthError(f"truth directory {d} does not exist")
    meta_path = d / "meta.json"
    if not meta_path.exists():
        raise TruthError(f"truth directory {d}: meta.json missing")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise TruthError(f"{meta_path}: invalid JSON ({exc})") from exc
    version = int(meta.get("truth_version", -1))
    if version != TRUTH_VERSION:
        raise TruthError(f"{meta_path}: truth_version {version} unsupported; expected {TRUTH_VERSION}")
    frames: dict[str, pd.DataFrame] = {}
    for name, schema in TABLES.items():
        path = d / f"{name}.parquet"
        if not path.exists():
            raise TruthError(f"truth directory {d}: {name}.parquet missing")
        table = pq.read_table(path)
        missing = sorted(set(schema.names) - set(table.column_names))
        if missing:
            raise TruthError(f"{path}: missing columns {missing}")
        frames[name] = table.to_pandas()
    return Truth(meta, frames["camera"], frames["objects"], frames["landmarks"], frames["impacts"])
