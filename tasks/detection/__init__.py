"""Person and rink-landmark detection: types, backends, post-processing.

Backends by name (``get_detector`` / ``get_landmark_detector``): ``default`` (RinkNet via
onnxruntime, shipped in ``models/``), ``rinknet_torch``, ``onnx_yolo`` (real YOLO weights as
ONNX + a class mapping), ``ultralytics`` (optional extra) and ``truth_replay`` (oracle truth
with noise, for testing downstream stages; never a default).
"""

from tasks.detection.base import (
    Detector,
    LandmarkDetector,
    get_detector,
    get_landmark_detector,
    landmark_detector_names,
    person_detector_names,
    validate_frames,
)
from tasks.detection.types import (
    CLASS_ROLE_TEAM,
    PERSON_CLASSES,
    DetectionError,
    Detections,
    LandmarkDetections,
)

__all__ = [
    "CLASS_ROLE_TEAM",
    "PERSON_CLASSES",
    "DetectionError",
    "Detections",
    "Detector",
    "LandmarkDetections",
    "LandmarkDetector",
    "get_detector",
    "get_landmark_detector",
    "landmark_detector_names",
    "person_detector_names",
    "validate_frames",
]
