"""Post-processing of raw person boxes: class-aware NMS, then cross-class de-duplication.

Class-aware NMS (OpenCV's ``NMSBoxesBatched``) suppresses overlapping boxes of the *same*
class. A detector may still emit one player twice under two classes (``player_light`` and
``player_dark`` at nearly the same box); :func:`remove_cross_class_duplicates` drops the
lower-scored box of any pair of *different* classes whose IoU exceeds a high threshold (0.85
by default), which keeps two genuinely overlapping players of different teams (their boxes
rarely overlap that much) and removes double boxes of one player.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError


@dataclass(frozen=True)
class PostprocessConfig:
    """Thresholds of :func:`postprocess`.

    Attributes:
        score_threshold: boxes scoring below are dropped first.
        nms_iou: IoU above which a same-class box is suppressed by a better one.
        cross_class_iou: IoU above which a different-class box is treated as a duplicate.
        max_detections: keep at most this many boxes per frame (highest scores).
    """

    score_threshold: float = 0.3
    nms_iou: float = 0.5
    cross_class_iou: float = 0.85
    max_detections: int = 300

    def __post_init__(self) -> None:
        for name in ("score_threshold", "nms_iou", "cross_class_iou"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise InvalidArgumentError(name, v, "a number in [0, 1]")
        if self.max_detections < 1:
            raise InvalidArgumentError("max_detections", self.max_detections, "an integer >= 1")


def box_iou(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Pairwise IoU of (N, 4) and (M, 4) xyxy boxes → (N, M)."""
    A = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    B = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(A[:, None, :2], B[None, :, :2])
    rb = np.minimum(A[:, None, 2:], B[None, :, 2:])
    wh = np.clip(rb - lt, 0.0, None)
    inter = wh[..., 0] * wh[..., 1]
    area_a = np.clip(A[:, 2] - A[:, 0], 0, None) * np.clip(A[:, 3] - A[:, 1], 0, None)
    area_b = np.clip(B[:, 2] - B[:, 0], 0, None) * np.clip(B[:, 3] - B[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou


def class_aware_nms(
    xyxy: npt.ArrayLike,
    score: npt.ArrayLike,
    class_id: npt.ArrayLike,
    iou_threshold: float = 0.5,
    score_threshold: float = 0.0,
) -> npt.NDArray[np.int64]:
    """Indices kept by per-class NMS, best score first.

    xyxy: (N, 4) pixel boxes; score: (N,); class_id: (N,) int. Returns (K,) int64 indices.
    """
    boxes = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(score, dtype=np.float32).reshape(-1)
    c = np.asarray(class_id, dtype=np.int32).reshape(-1)
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
    keep = cv2.dnn.NMSBoxesBatched(xywh, s, c, float(score_threshold), float(iou_threshold))  # type: ignore[arg-type]
    idx = np.asarray(keep, dtype=np.int64).reshape(-1)
    return idx[np.argsort(-s[idx], kind="stable")]


def remove_cross_class_duplicates(
    xyxy: npt.ArrayLike,
    score: npt.ArrayLike,
    class_id: npt.ArrayLike,
    iou_threshold: float = 0.85,
) -> npt.NDArray[np.int64]:
    """Indices kept after dropping lower-scored boxes that overlap a better box of another class
    above ``iou_threshold``. Same-class pairs are left alone (that is NMS's job).

    Greedy in score order: a box suppressed here cannot suppress others. Returns (K,) int64
    indices in descending score order.
    """
    boxes = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(score, dtype=np.float64).reshape(-1)
    c = np.asarray(class_id).reshape(-1)
    order = np.argsort(-s, kind="stable")
    if len(order) == 0:
        return np.zeros(0, dtype=np.int64)
    iou = box_iou(boxes[order], boxes[order])
    other_class = c[order][:, None] != c[order][None, :]
    dup = (iou > iou_threshold) & other_class
    alive = np.ones(len(order), dtype=bool)
    for i in range(len(order)):
        if alive[i]:
            later = dup[i].copy()
            later[: i + 1] = False
            alive[later] = False
    return order[alive].astype(np.int64)


def postprocess(raw: Detections, config: PostprocessConfig | None = None) -> Detections:
    """Score threshold → class-aware NMS → cross-class de-duplication → top-k."""
    cfg = config or PostprocessConfig()
    d = raw[np.flatnonzero(raw.score >= cfg.score_threshold)]
    if len(d) == 0:
        return d
    d = d[class_aware_nms(d.xyxy, d.score, d.class_id, cfg.nms_iou)]
    d = d[remove_cross_class_duplicates(d.xyxy, d.score, d.class_id, cfg.cross_class_iou)]
    return d[: cfg.max_detections]
