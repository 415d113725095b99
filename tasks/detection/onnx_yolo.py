"""Real YOLO weights through onnxruntime: letterbox, YOLOv8 / YOLOv5 output decoding, class
mapping to rinkflow's vocabulary, NMS and cross-class de-duplication.

Layouts (one image, ``nc`` classes, ``N`` candidate boxes, boxes as centre x, y, width,
height in letterboxed input pixels):

* YOLOv8/11 (Ultralytics ``export format=onnx``): ``(1, 4 + nc, N)``; score = best class score.
* YOLOv5: ``(1, N, 5 + nc)`` with an objectness column; score = objectness × class score.

A :class:`ClassMapping` (YAML, see ``tasks/detection/mappings/``) names the model's classes in
output order and maps each to a rinkflow person class (``kind: persons``) or a landmark group
(``kind: landmarks``; the landmark point is the box centre), or to ``null`` to drop it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.base import Frame, validate_frames
from tasks.detection.postprocess import PostprocessConfig, class_aware_nms, postprocess
from tasks.detection.types import PERSON_CLASSES, Detections, LandmarkDetections
from tasks.errors import InvalidArgumentError, ModelError
from tasks.rink import LANDMARK_GROUPS

MAPPINGS_DIR = Path(__file__).resolve().parent / "mappings"
LAYOUTS = ("auto", "yolov8", "yolov5")


@dataclass(frozen=True)
class ClassMapping:
    """Model class names (output order) → rinkflow classes.

    Attributes:
        kind: ``persons`` (targets in PERSON_CLASSES) or ``landmarks`` (targets in LANDMARK_GROUPS).
        names: the model's class names, index = model class id.
        targets: per model class, the rinkflow class or None (dropped).
        layout: ``auto``, ``yolov8`` or ``yolov5``.
        input_wh: letterbox size used when the model's input shape is dynamic.
    """

    kind: str
    names: tuple[str, ...]
    targets: tuple[str | None, ...]
    layout: str = "auto"
    input_wh: tuple[int, int] = (640, 640)

    def __post_init__(self) -> None:
        if self.kind not in ("persons", "landmarks"):
            raise InvalidArgumentError("mapping kind", self.kind, "persons, landmarks")
        if self.layout not in LAYOUTS:
            raise InvalidArgumentError("mapping layout", self.layout, ", ".join(LAYOUTS))
        if len(self.names) != len(self.targets) or not self.names:
            raise ModelError(f"class mapping: {len(self.names)} names but {len(self.targets)} targets")
        vocab = PERSON_CLASSES if self.kind == "persons" else LANDMARK_GROUPS
        for n, t in zip(self.names, self.targets, strict=True):
            if t is not None and t not in vocab:
                raise InvalidArgumentError(f"mapping target of {n!r}", t, ", ".join(vocab) + " or null")

    @property
    def vocabulary(self) -> tuple[str, ...]:
        return PERSON_CLASSES if self.kind == "persons" else LANDMARK_GROUPS

    def target_ids(self) -> npt.NDArray[np.int64]:
        """(nc,) index into :attr:`vocabulary` per model class, −1 where dropped."""
        vocab = {n: i for i, n in enumerate(self.vocabulary)}
        return np.array([-1 if t is None else vocab[t] for t in self.targets], dtype=np.int64)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> ClassMapping:
        try:
            names = tuple(str(n) for n in data["names"])
            mapping = data["map"]
            unknown = sorted(set(mapping) - set(names))
            if unknown:
                raise ModelError(f"class mapping {source}: map keys {unknown} are not in names {list(names)}")
            targets = tuple(mapping.get(n) for n in names)
            wh = data.get("input_size", [640, 640])
            return cls(str(data["kind"]), names, targets, str(data.get("layout", "auto")), (int(wh[0]), int(wh[1])))
        except KeyError as exc:
            raise ModelError(f"class mapping {source}: missing key {exc}; needs kind, names, map") from exc


def load_mapping(spec: str | Path) -> ClassMapping:
    """A mapping by shipped name (``published_players``, ``published_landmarks8``) or YAML path."""
    import yaml

    path = Path(spec)
    if not path.suffix:
        path = MAPPINGS_DIR / f"{spec}.yaml"
    if not path.is_file():
        shipped = sorted(p.stem for p in MAPPINGS_DIR.glob("*.yaml"))
        raise InvalidArgumentError("class mapping", str(spec), f"a YAML file or one of {shipped}")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ModelError(f"class mapping {path}: expected a mapping, got {type(data).__name__}")
    return ClassMapping.from_dict(data, str(path))


def letterbox(frame: Frame, input_wh: tuple[int, int]) -> tuple[npt.NDArray[np.float32], float, tuple[float, float]]:
    """(H, W, 3) BGR uint8 → (1, 3, h_in, w_in) RGB float32 in [0, 1], scale r and pad (px, py).

    Aspect ratio kept; the rest filled with grey 114 (Ultralytics' convention). A point maps
    as ``u_in = u * r + px``.
    """
    W, H = input_wh
    h, w = frame.shape[:2]
    r = min(W / w, H / h)
    nw, nh = round(w * r), round(h * r)
    px, py = (W - nw) / 2, (H - nh) / 2
    canvas = np.full((H, W, 3), 114, np.uint8)
    top, left = round(py - 0.1), round(px - 0.1)
    canvas[top : top + nh, left : left + nw] = cv2.resize(frame, (nw, nh), interpolation=cv2.INTER_LINEAR)
    x = canvas[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    return np.ascontiguousarray(x), r, (float(left), float(top))


def decode_yolo(
    output: npt.NDArray[np.float32], nc: int, layout: str = "auto"
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """Raw YOLO output of one image → (N, 4) xyxy (input px), (N,) score, (N,) model class id.

    output: ``(1, 4 + nc, N)`` (yolov8) or ``(1, N, 5 + nc)`` (yolov5); ``auto`` decides from the shape.
    """
    out = np.asarray(output, dtype=np.float32)
    if out.ndim == 3 and out.shape[0] == 1:
        out = out[0]
    if out.ndim != 2:
        raise ModelError(f"YOLO output: expected (1, 4+nc, N) or (1, N, 5+nc), got shape {np.shape(output)}")
    if layout == "auto":
        v8 = out.shape[0] == 4 + nc
        v5 = out.shape[1] == 5 + nc
        if v8 == v5:
            raise ModelError(
                f"YOLO output shape {np.shape(output)} with nc={nc}: cannot tell yolov8 (4+nc rows) from "
                "yolov5 (5+nc columns); set layout in the class mapping"
            )
        layout = "yolov8" if v8 else "yolov5"
    if layout == "yolov8":
        if out.shape[0] != 4 + nc:
            raise ModelError(f"yolov8 output: expected {4 + nc} rows for nc={nc}, got shape {np.shape(output)}")
        pred = out.T
        cls_scores = pred[:, 4:]
    else:
        if out.shape[1] != 5 + nc:
            raise ModelError(f"yolov5 output: expected {5 + nc} columns for nc={nc}, got shape {np.shape(output)}")
        pred = out
        cls_scores = pred[:, 5:] * pred[:, 4:5]
    cid = cls_scores.argmax(axis=1)
    score = cls_scores[np.arange(len(cid)), cid]
    cx, cy, w, h = pred[:, 0], pred[:, 1], pred[:, 2], pred[:, 3]
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return xyxy.astype(np.float32), score.astype(np.float32), cid.astype(np.int64)


class _YoloSession:
    def __init__(self, weights: str | Path, mapping: str | Path | ClassMapping, num_threads: int | None) -> None:
        import onnxruntime as ort

        self.mapping = mapping if isinstance(mapping, ClassMapping) else load_mapping(mapping)
        path = Path(weights)
        if not path.is_file():
            raise ModelError(f"YOLO ONNX weights {path} not found")
        so = ort.SessionOptions()
        if num_threads:
            so.intra_op_num_threads = num_threads
        try:
            self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as exc:
            raise ModelError(f"YOLO ONNX weights {path}: onnxruntime cannot load them ({exc})") from exc
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        shape = inp.shape
        if len(shape) == 4 and isinstance(shape[2], int) and isinstance(shape[3], int):
            self.input_wh = (int(shape[3]), int(shape[2]))
        else:
            self.input_wh = self.mapping.input_wh
        self.target = self.mapping.target_ids()

    def raw(self, frame: Frame) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
        """One frame → boxes in original pixels (clipped), scores, rinkflow class ids (mapped, kept ones)."""
        x, r, (px, py) = letterbox(frame, self.input_wh)
        out = self.session.run(None, {self.input_name: x})[0]
        xyxy, score, mcls = decode_yolo(out, len(self.mapping.names), self.mapping.layout)
        tid = self.target[mcls]
        keep = tid >= 0
        xyxy, score, tid = xyxy[keep], score[keep], tid[keep]
        xyxy = (xyxy - np.array([px, py, px, py], np.float32)) / r
        h, w = frame.shape[:2]
        xyxy[:, [0, 2]] = xyxy[:, [0, 2]].clip(0, w)
        xyxy[:, [1, 3]] = xyxy[:, [1, 3]].clip(0, h)
        return xyxy, score, tid


class OnnxYoloDetector:
    """Person detector from a YOLO ONNX export plus a ``kind: persons`` class mapping.

    Args:
        weights: path to the ``.onnx`` file.
        mapping: shipped mapping name or YAML path (default ``published_players``).
        post: thresholds (score, NMS IoU, cross-class IoU 0.85).
        num_threads: onnxruntime intra-op threads.
    """

    def __init__(
        self,
        weights: str | Path,
        mapping: str | Path | ClassMapping = "published_players",
        post: PostprocessConfig | None = None,
        num_threads: int | None = None,
    ) -> None:
        self.yolo = _YoloSession(weights, mapping, num_threads)
        if self.yolo.mapping.kind != "persons":
            raise InvalidArgumentError("mapping kind for a person detector", self.yolo.mapping.kind, "persons")
        self.post = post or PostprocessConfig(score_threshold=0.25)

    def detect(self, frames: Sequence[Frame]) -> list[Detections]:
        out = []
        for f in validate_frames(frames):
            xyxy, score, cid = self.yolo.raw(f)
            out.append(postprocess(Detections(xyxy, score, cid.astype(np.int32), PERSON_CLASSES), self.post))
        return out


class OnnxYoloLandmarkDetector:
    """Landmark detector from a YOLO ONNX export whose boxes mark landmarks (point = box centre)."""

    def __init__(
        self,
        weights: str | Path,
        mapping: str | Path | ClassMapping = "published_landmarks8",
        score_threshold: float = 0.25,
        nms_iou: float = 0.5,
        num_threads: int | None = None,
    ) -> None:
        self.yolo = _YoloSession(weights, mapping, num_threads)
        if self.yolo.mapping.kind != "landmarks":
            raise InvalidArgumentError("mapping kind for a landmark detector", self.yolo.mapping.kind, "landmarks")
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou

    def detect(self, frames: Sequence[Frame]) -> list[LandmarkDetections]:
        out = []
        for f in validate_frames(frames):
            xyxy, score, gid = self.yolo.raw(f)
            keep = score >= self.score_threshold
            xyxy, score, gid = xyxy[keep], score[keep], gid[keep]
            idx = class_aware_nms(xyxy, score, gid, self.nms_iou)
            xyxy, score, gid = xyxy[idx], score[idx], gid[idx]
            # box corners are pixel edges: the centre in continuous pixel coordinates (as the oracle)
            uv = np.stack([(xyxy[:, 0] + xyxy[:, 2]) / 2, (xyxy[:, 1] + xyxy[:, 3]) / 2], axis=1)
            groups = np.asarray(LANDMARK_GROUPS)[gid] if len(gid) else np.zeros(0, dtype=str)
            out.append(LandmarkDetections(uv.astype(np.float32), score, groups))
        return out
