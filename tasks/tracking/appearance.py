"""Appearance embeddings that need no downloaded weights: HSV colour histograms of the torso
and of the legs (jersey, pants/socks), Hellinger-mapped and L2-normalised.

Layout of the (D = 64) vector, before the square root: torso hue×saturation 8×4 (32), torso
value 8, legs hue×saturation 4×4 (16), legs value 8. Each part sums to its weight (torso 0.6,
legs 0.4), so the cosine distance of two features is 1 − Bhattacharyya coefficient.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.types import Detections
from tasks.tracking.errors import TrackingInputError

FEATURE_DIM = 64
#: (top, bottom) of the torso and legs as shares of the box height; columns keep the middle 60 %
TORSO = (0.18, 0.55)
LEGS = (0.55, 0.85)
#: slice of the torso value histogram inside the feature (before the square root)
TORSO_V = slice(32, 40)


def _hist(hsv: npt.NDArray[np.uint8], h_bins: int, s_bins: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    hs = cv2.calcHist([hsv], [0, 1], None, [h_bins, s_bins], [0, 180, 0, 256]).ravel().astype(float)
    v = cv2.calcHist([hsv], [2], None, [8], [0, 256]).ravel().astype(float)
    return hs, v


def appearance_features(frame_bgr: npt.NDArray[np.uint8], detections: Detections) -> npt.NDArray[np.float32]:
    """(N, 64) float32 L2-normalised colour features, one row per detection.

    A box that falls outside the frame or is under 2×2 px after clipping yields a NaN row (the
    tracker treats it as "no appearance"). ``frame_bgr`` is (H, W, 3) uint8.
    """
    raw = np.asarray(frame_bgr)
    if raw.ndim != 3 or raw.shape[2] != 3 or raw.dtype != np.uint8:
        raise TrackingInputError("frame_bgr", "an (H, W, 3) uint8 BGR image", (raw.shape, str(raw.dtype)))
    img: npt.NDArray[np.uint8] = raw
    n = len(detections)
    out = np.full((n, FEATURE_DIM), np.nan, dtype=np.float32)
    if n == 0:
        return out
    Himg, Wimg = img.shape[:2]
    for i, (x1, y1, x2, y2) in enumerate(detections.xyxy.astype(float)):
        if not np.isfinite([x1, y1, x2, y2]).all():
            continue
        w, h = x2 - x1, y2 - y1
        parts: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]] = []
        for (top, bottom), bins in ((TORSO, (8, 4)), (LEGS, (4, 4))):
            r0 = int(np.clip(round(y1 + top * h), 0, Himg))
            r1 = int(np.clip(round(y1 + bottom * h), 0, Himg))
            c0 = int(np.clip(round(x1 + 0.2 * w), 0, Wimg))
            c1 = int(np.clip(round(x2 - 0.2 * w), 0, Wimg))
            if r1 - r0 < 2 or c1 - c0 < 2:
                parts = []
                break
            crop = np.asarray(cv2.cvtColor(np.ascontiguousarray(img[r0:r1, c0:c1]), cv2.COLOR_BGR2HSV), dtype=np.uint8)
            parts.append(_hist(crop, *bins))
        if not parts:
            continue
        (ths, tv), (lhs, lv) = parts
        vec = np.concatenate([0.6 * ths / ths.sum(), 0.6 * tv / tv.sum(),
                              0.4 * lhs / lhs.sum(), 0.4 * lv / lv.sum()])
        f = np.sqrt(vec)
        out[i] = f / np.linalg.norm(f)
    return out


def torso_brightness(features: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(N,) mean torso value (0 dark … 1 light) of features from :func:`appearance_features`."""
    f = np.atleast_2d(np.asarray(features, dtype=float))
    v = np.square(f[:, TORSO_V])
    centres = (np.arange(8) + 0.5) / 8
    with np.errstate(invalid="ignore", divide="ignore"):
        return (v @ centres) / v.sum(axis=1)
