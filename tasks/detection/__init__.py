"""Person and rink-landmark detection: types, backends, post-processing."""

from tasks.detection.types import (
    CLASS_ROLE_TEAM,
    PERSON_CLASSES,
    DetectionError,
    Detections,
    LandmarkDetections,
)

__all__ = ["CLASS_ROLE_TEAM", "PERSON_CLASSES", "DetectionError", "Detections", "LandmarkDetections"]
