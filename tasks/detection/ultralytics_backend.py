"""Optional backend: Ultralytics ``.pt`` weights (``pip install rinkflow[yolo]``).

Not exercised in CI on these machines: torchvision from the registry fails to load beside the
CPU build of torch 2.13 ("operator torchvision::nms does not exist"), so Ultralytics' predict
crashes, and installing ultralytics upgrades torch to a CUDA build. It works with
``torch==2.14.1 torchvision==0.29.1`` in a separate environment. Prefer exporting the weights
to ONNX (``yolo export model=best.pt format=onnx``) and using the ``onnx_yolo`` backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tasks.detection.base import Frame, validate_frames
from tasks.detection.onnx_yolo import ClassMapping, load_mapping
from tasks.detection.postprocess import PostprocessConfig, postprocess
from tasks.detection.types import PERSON_CLASSES, Detections
from tasks.errors import ModelError


def _import_yolo() -> Any:
    try:
        from ultralytics import YOLO
    except Exception as exc:  # ImportError, or torchvision's operator error at import time
        raise ModelError(
            f"the 'ultralytics' backend needs the optional extra: pip install 'rinkflow[yolo]' "
            f"(in an environment where torchvision loads); import failed: {exc}"
        ) from exc
    return YOLO


class UltralyticsDetector:
    """Person detector from an Ultralytics ``.pt`` file and a ``kind: persons`` class mapping."""

    def __init__(
        self,
        weights: str | Path,
        mapping: str | Path | ClassMapping = "published_players",
        post: PostprocessConfig | None = None,
        imgsz: int = 640,
    ) -> None:
        path = Path(weights)
        if not path.is_file():  # YOLO('x.pt') would try to download a missing file
            raise ModelError(f"Ultralytics weights {path} not found")
        YOLO = _import_yolo()
        try:
            self.model = YOLO(str(path))
        except Exception as exc:
            raise ModelError(f"Ultralytics weights {path}: cannot load ({exc})") from exc
        self.mapping = mapping if isinstance(mapping, ClassMapping) else load_mapping(mapping)
        self.post = post or PostprocessConfig(score_threshold=0.25)
        self.imgsz = imgsz
        names = self.model.names
        model_names = [names[i] for i in sorted(names)] if isinstance(names, dict) else list(names)
        lookup = dict(zip(self.mapping.names, self.mapping.target_ids().tolist(), strict=True))
        missing = [n for n in model_names if n not in lookup]
        if missing:
            raise ModelError(f"Ultralytics weights {path}: classes {missing} are not in the mapping {list(self.mapping.names)}")
        self.target = np.array([lookup[n] for n in model_names], dtype=np.int64)

    def detect(self, frames: Sequence[Frame]) -> list[Detections]:
        frames = validate_frames(frames)
        results = self.model.predict(list(frames), imgsz=self.imgsz, conf=self.post.score_threshold, verbose=False)
        out = []
        for r in results:
            xyxy = r.boxes.xyxy.cpu().numpy().astype(np.float32)
            score = r.boxes.conf.cpu().numpy().astype(np.float32)
            tid = self.target[r.boxes.cls.cpu().numpy().astype(np.int64)]
            keep = tid >= 0
            out.append(postprocess(Detections(xyxy[keep], score[keep], tid[keep].astype(np.int32), PERSON_CLASSES), self.post))
        return out
