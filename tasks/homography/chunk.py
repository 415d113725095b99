"""The localisation part of the per-chunk stage: inter-frame registration and per-frame
measurement, with identities resolved from the previous frame's homography carried through
the registration (so zoomed-in frames with few landmarks keep their identities).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.detection.types import LandmarkDetections
from tasks.homography.interframe import InterframeConfig, interframe
from tasks.homography.measure import MeasureConfig, measure_frame
from tasks.homography.types import CameraPrior, FrameHomography, LocalisationError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ChunkLocalisation:
    """Per-frame results of one chunk, ready for :func:`tasks.homography.stabilize`.

    Attributes:
        measured: (F,) per-frame measurements.
        interframe: (F,) image i−1 → image i; entry 0 relates to ``prev_gray`` (None without it).
        last_gray: the chunk's last frame (pass it as ``prev_gray`` to the next chunk).
        last_H: the latest image→rink homography known at the end (measured or carried), or None.
    """

    measured: list[FrameHomography]
    interframe: list[FloatArray | None]
    last_gray: npt.NDArray[np.uint8] | None
    last_H: FloatArray | None


def localize_chunk(
    frames_gray: Iterable[npt.NDArray[np.generic]],
    landmarks: Sequence[LandmarkDetections],
    rink: RinkTemplate = NHL,
    *,
    image_wh: tuple[int, int],
    masks: Sequence[npt.NDArray[np.generic] | None] | None = None,
    prev_gray: npt.NDArray[np.generic] | None = None,
    prev_H: npt.ArrayLike | None = None,
    prior: CameraPrior = CameraPrior(),
    measure_config: MeasureConfig = MeasureConfig(),
    interframe_config: InterframeConfig = InterframeConfig(),
    max_carry_frames: int = 300,
    cold_start_every: int = 15,
) -> ChunkLocalisation:
    """Measure every frame of a chunk and register consecutive frames.

    Args:
        frames_gray: the chunk's frames, (H, W) uint8 (or BGR), in order.
        landmarks: (F,) the landmark detections of those frames.
        masks: optional (F,) static-scene masks (nonzero = static), e.g. from
            :func:`tasks.homography.interframe.static_mask` on the person boxes.
        prev_gray / prev_H: the previous chunk's last frame and homography, when known.
        max_carry_frames: a homography carried through registration without a new measurement
            stops serving as identity prior after this many frames.
        cold_start_every: while a carried prior exists, a frame whose prior-based fit fails
            tries a cold start only every this many frames.
    """
    if cold_start_every < 1 or max_carry_frames < 1:
        raise LocalisationError(
            f"localize_chunk: cold_start_every and max_carry_frames must be >= 1, got {cold_start_every}, {max_carry_frames}"
        )
    if masks is not None and len(masks) != len(landmarks):
        raise LocalisationError(f"localize_chunk: masks ({len(masks)}) and landmarks ({len(landmarks)}) differ in length")
    measured: list[FrameHomography] = []
    inter: list[FloatArray | None] = []
    last_gray = None if prev_gray is None else np.asarray(prev_gray)
    carried: FloatArray | None = None if prev_H is None else np.asarray(prev_H, dtype=np.float64)
    age = 0
    n = 0
    prev_mask: npt.NDArray[np.generic] | None = None
    for i, gray in enumerate(frames_gray):
        if i >= len(landmarks):
            raise LocalisationError(f"localize_chunk: more frames than landmark lists ({len(landmarks)})")
        g = np.asarray(gray)
        M = (
            interframe(last_gray, g, prev_mask, guess=inter[-1] if inter else None, config=interframe_config)
            if last_gray is not None
            else None
        )
        inter.append(M)
        if carried is not None and last_gray is not None:
            if M is not None:
                c = carried @ np.linalg.inv(M)
                carried = c / c[2, 2]
                age += 1
            else:
                carried, age = None, 0  # a cut or failed registration: the prior is stale
        if carried is not None and age > max_carry_frames:
            carried, age = None, 0
        # with a carried prior, retry the (costly) cold start only now and then
        cold = carried is None or age % cold_start_every == 0
        res = measure_frame(
            landmarks[i], rink, carried, image_wh=image_wh, prior=prior, config=measure_config, allow_cold_start=cold
        )
        measured.append(res)
        if res.H is not None:
            carried, age = res.H, 0
        last_gray = g if g.ndim == 2 else None
        if last_gray is None:
            import cv2

            last_gray = np.asarray(cv2.cvtColor(g.astype(np.uint8), cv2.COLOR_BGR2GRAY))
        prev_mask = masks[i] if masks is not None else None
        n += 1
    if n != len(landmarks):
        raise LocalisationError(f"localize_chunk: {n} frames but {len(landmarks)} landmark lists")
    return ChunkLocalisation(measured, inter, None if last_gray is None else last_gray.astype(np.uint8), carried)
