"""Detector protocols, frame validation and the backend registry.

A person detector maps a batch of BGR frames to one :class:`Detections` per frame; a landmark
detector maps them to one :class:`LandmarkDetections` per frame. Backends are looked up by
name (``get_detector("default")``); an unknown name raises an error listing the valid ones.
Factories import their backend lazily so that, e.g., the truth-replay detector never loads
onnxruntime or torch.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from tasks.detection.types import DetectionError, Detections, LandmarkDetections
from tasks.errors import InvalidArgumentError

Frame = npt.NDArray[np.uint8]


@runtime_checkable
class Detector(Protocol):
    """Person detector: ``detect(frames)`` → one :class:`Detections` per frame."""

    def detect(self, frames: Sequence[Frame]) -> list[Detections]:
        """frames: list of (H, W, 3) uint8 BGR images (sizes may differ)."""
        ...


@runtime_checkable
class LandmarkDetector(Protocol):
    """Rink-landmark detector: ``detect(frames)`` → one :class:`LandmarkDetections` per frame."""

    def detect(self, frames: Sequence[Frame]) -> list[LandmarkDetections]:
        """frames: list of (H, W, 3) uint8 BGR images (sizes may differ)."""
        ...


def validate_frames(frames: Sequence[Any]) -> list[Frame]:
    """Check a batch of frames: each (H, W, 3) uint8 with H, W > 0.

    Raises :class:`DetectionError` naming the frame index, the expected and the actual value.
    A bare array of shape (H, W, 3) is refused (pass a list) so that a single frame is never
    mistaken for a batch of rows.
    """
    if isinstance(frames, np.ndarray) and frames.ndim != 4:
        raise DetectionError(
            f"frames: expected a list of (H, W, 3) uint8 images or a (B, H, W, 3) array, "
            f"got an array of shape {frames.shape}"
        )
    out: list[Frame] = []
    for i, f in enumerate(frames):
        if not isinstance(f, np.ndarray):
            raise DetectionError(f"frame {i}: expected a numpy array, got {type(f).__name__}")
        if f.ndim != 3 or f.shape[2] != 3:
            raise DetectionError(f"frame {i}: expected shape (H, W, 3) BGR, got {f.shape}")
        if f.shape[0] == 0 or f.shape[1] == 0:
            raise DetectionError(f"frame {i}: empty image of shape {f.shape}")
        if f.dtype != np.uint8:
            raise DetectionError(f"frame {i}: expected dtype uint8, got {f.dtype}")
        out.append(f)
    return out


# name → "module:attribute" of a factory ``(**kw) -> Detector``
_PERSON_BACKENDS: dict[str, str] = {
    "default": "tasks.detection.rinknet:RinkNetDetector",
    "rinknet_torch": "tasks.detection.rinknet:rinknet_torch_detector",
    "onnx_yolo": "tasks.detection.onnx_yolo:OnnxYoloDetector",
    "ultralytics": "tasks.detection.ultralytics_backend:UltralyticsDetector",
    "truth_replay": "tasks.detection.truth_replay:TruthReplayDetector",
}
_LANDMARK_BACKENDS: dict[str, str] = {
    "default": "tasks.detection.rinknet:RinkNetLandmarkDetector",
    "rinknet_torch": "tasks.detection.rinknet:rinknet_torch_landmark_detector",
    "onnx_yolo": "tasks.detection.onnx_yolo:OnnxYoloLandmarkDetector",
    "truth_replay": "tasks.detection.truth_replay:TruthReplayLandmarkDetector",
}


def _resolve(table: dict[str, str], kind: str, name: str) -> Callable[..., Any]:
    if name not in table:
        raise InvalidArgumentError(f"{kind} detector", name, ", ".join(sorted(table)))
    module_name, attr = table[name].split(":")
    factory: Callable[..., Any] = getattr(importlib.import_module(module_name), attr)
    return factory


def person_detector_names() -> list[str]:
    """Registered person-detector backends."""
    return sorted(_PERSON_BACKENDS)


def landmark_detector_names() -> list[str]:
    """Registered landmark-detector backends."""
    return sorted(_LANDMARK_BACKENDS)


def get_detector(name: str = "default", **kwargs: Any) -> Detector:
    """A person detector by backend name; ``kwargs`` go to the backend's constructor."""
    det: Detector = _resolve(_PERSON_BACKENDS, "person", name)(**kwargs)
    return det


def get_landmark_detector(name: str = "default", **kwargs: Any) -> LandmarkDetector:
    """A landmark detector by backend name; ``kwargs`` go to the backend's constructor."""
    det: LandmarkDetector = _resolve(_LANDMARK_BACKENDS, "landmark", name)(**kwargs)
    return det
