"""The localisation part of the per-chunk stage: inter-frame registration and per-frame
measurement, with identities resolved from the previous frame's homography carried through
the registration (so zoomed-in frames with few landmarks keep their identities).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.types import LandmarkDetections
from tasks.homography.camera_fit import fit_shared_centre, project
from tasks.homography.identity import catalogue
from tasks.homography.interframe import InterframeConfig, InterframeTracker
from tasks.homography.measure import MeasureConfig, _fit_fixed_centre, measure_frame
from tasks.homography.types import CameraPrior, FrameHomography, LocalisationError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]

#: inliers closer than this (px at 1280 px wide) count as one point (Round 10, see
#: :attr:`MeasureConfig.min_distinct_px`); the chunk stage's default measurement settings
DISTINCT_PX = 30.0
CHUNK_MEASURE_CONFIG = MeasureConfig(min_distinct_px=DISTINCT_PX)
#: the optical axis meets the ice at most this far behind the near boards / beyond the ends
#: (Round 10, :attr:`CameraPrior.aim_margin_m`); the chunk stage's default camera prior
AIM_MARGIN_M = 6.0
CHUNK_PRIOR = CameraPrior(aim_margin_m=AIM_MARGIN_M)


@dataclass(frozen=True)
class ChunkLocalisation:
    """Per-frame results of one chunk, ready for :func:`tasks.homography.stabilize`.

    Attributes:
        measured: (F,) per-frame measurements.
        interframe: (F,) image i−1 → image i; entry 0 relates to ``prev_gray`` (None without it).
        last_gray: the chunk's last frame (pass it as ``prev_gray`` to the next chunk).
        last_H: the latest image→rink homography known at the end (measured or carried), or None.
        prior: (F,) the homography each frame was measured with: the latest known one carried
            through the registrations up to that frame (None where none was known).
        prior_age: (F,) registrations since that carried homography was measured (0 without one).
    """

    measured: list[FrameHomography]
    interframe: list[FloatArray | None]
    last_gray: npt.NDArray[np.uint8] | None
    last_H: FloatArray | None
    prior: list[FloatArray | None] = field(default_factory=list)
    prior_age: list[int] = field(default_factory=list)


def localize_chunk(
    frames_gray: Iterable[npt.NDArray[np.generic]],
    landmarks: Sequence[LandmarkDetections],
    rink: RinkTemplate = NHL,
    *,
    image_wh: tuple[int, int],
    masks: Sequence[npt.NDArray[np.generic] | None] | None = None,
    prev_gray: npt.NDArray[np.generic] | None = None,
    prev_H: npt.ArrayLike | None = None,
    prior: CameraPrior = CHUNK_PRIOR,
    measure_config: MeasureConfig = CHUNK_MEASURE_CONFIG,
    interframe_config: InterframeConfig = InterframeConfig(),
    max_carry_frames: int = 300,
    cold_start_every: int = 15,
    retry_below: float = 0.9,
    shared_centre: bool = False,
    loo_max_inliers: int = 0,
    loo_px: float = 6.0,
    loo_groups: tuple[str, ...] = ("circle_point",),
) -> ChunkLocalisation:
    """Measure every frame of a chunk and register consecutive frames.

    Args:
        frames_gray: the chunk's frames, (H, W) uint8 (or BGR), in order.
        landmarks: (F,) the landmark detections of those frames.
        masks: optional (F,) static-scene masks (nonzero = static), e.g. from
            :func:`tasks.homography.interframe.static_mask` on the person boxes.
        prev_gray / prev_H: the previous chunk's last frame and homography, when known.
        measure_config: the per-frame fit's settings; the default :data:`CHUNK_MEASURE_CONFIG`
            counts inliers closer than :data:`DISTINCT_PX` as one point (Round 10: clusters of
            duplicate circle-point detections made 4-point fits of 3 physical points at the
            wrong place on the rink); ``MeasureConfig()`` is the behaviour before Round 10.
        prior: the broadcast-camera prior; the default :data:`CHUNK_PRIOR` also demands that
            the optical axis meet the ice within :data:`AIM_MARGIN_M` of the rink (Round 10);
            ``CameraPrior()`` is the behaviour before Round 10.
        max_carry_frames: a homography carried through registration without a new measurement
            stops serving as identity prior after this many frames.
        cold_start_every: while a carried prior exists, a frame whose prior-based fit fails
            tries a cold start only every this many frames.
        shared_centre: experimental, off by default: when fewer than ``retry_below`` of the
            frames are measured (or the view is zoomed in), triangulate one camera position from
            the measured frames and measure the chunk again with it (pan/tilt/roll/focal only).
            Not yet shown to help on the benchmark clips.
        loo_max_inliers: leave-one-out check of fits with few inliers (Round 7; 0 = off): a
            measured frame with 4 to this many inliers is refitted without each inlier in turn
            (camera position kept); when the best of those fits explains the other inliers within
            the inlier threshold and places the left-out point more than ``loo_px`` (px at
            1280 px wide) from its detection, that point is dropped and its fit used — so one
            wrong point cannot decide a frame that sees only a few landmarks.
        loo_px: see ``loo_max_inliers``.
        loo_groups: the landmark groups a left-out point may belong to (empty: any group);
            circle points are the detectors' least precise group (docs/benchmarks/detection.md).
    """
    if loo_max_inliers < 0 or not loo_px > 0:
        raise LocalisationError(f"localize_chunk: need loo_max_inliers >= 0 and loo_px > 0, got {loo_max_inliers}, {loo_px}")
    if cold_start_every < 1 or max_carry_frames < 1:
        raise LocalisationError(
            f"localize_chunk: cold_start_every and max_carry_frames must be >= 1, got {cold_start_every}, {max_carry_frames}"
        )
    if masks is not None and len(masks) != len(landmarks):
        raise LocalisationError(f"localize_chunk: masks ({len(masks)}) and landmarks ({len(landmarks)}) differ in length")
    inter: list[FloatArray | None] = []
    last_gray = None if prev_gray is None else _gray(np.asarray(prev_gray))
    first_has_prev = last_gray is not None
    prev_mask: npt.NDArray[np.generic] | None = None
    # one tracker over the chunk: a pyramid per frame, corners tracked on (see InterframeTracker)
    tracker = InterframeTracker(interframe_config)
    if last_gray is not None:
        tracker.step(last_gray)
    n = 0
    for i, gray in enumerate(frames_gray):
        if i >= len(landmarks):
            raise LocalisationError(f"localize_chunk: more frames than landmark lists ({len(landmarks)})")
        g = _gray(np.asarray(gray))
        if last_gray is not None and last_gray.shape != g.shape:
            raise LocalisationError(f"localize_chunk: frame {i} is {g.shape}, the previous frame {last_gray.shape}")
        M = tracker.step(g, prev_mask, guess=inter[-1] if inter else None)
        inter.append(M)
        last_gray = g
        prev_mask = masks[i] if masks is not None else None
        n += 1
    if n != len(landmarks):
        raise LocalisationError(f"localize_chunk: {n} frames but {len(landmarks)} landmark lists")
    Hp = None if prev_H is None else np.asarray(prev_H, dtype=np.float64)
    args = (landmarks, inter, rink, image_wh, Hp, first_has_prev, measure_config, max_carry_frames, cold_start_every)
    loo = (loo_max_inliers, loo_px, loo_groups)
    measured, carried, priors = _measure_pass(*args, prior, None, *loo)
    centre = _shared_centre(measured, image_wh, measure_config, retry_below) if shared_centre else None
    if centre is not None:
        # a second pass with the camera position the chunk's measurements triangulate: zoomed-in
        # views then need 3 landmarks and are no longer ambiguous (which end-zone circle?)
        measured2, carried2, priors2 = _measure_pass(*args, prior, centre, *loo)
        if sum(m.H is not None for m in measured2) >= sum(m.H is not None for m in measured):
            measured, carried, priors = measured2, carried2, priors2
    return ChunkLocalisation(measured, inter, last_gray, carried, [p for p, _ in priors], [a for _, a in priors])


def measure_chunk(
    landmarks: Sequence[LandmarkDetections],
    interframe: Sequence[FloatArray | None],
    rink: RinkTemplate = NHL,
    *,
    image_wh: tuple[int, int],
    prev_H: npt.ArrayLike | None = None,
    first_has_prev: bool = False,
    prior: CameraPrior = CHUNK_PRIOR,
    measure_config: MeasureConfig = CHUNK_MEASURE_CONFIG,
    max_carry_frames: int = 300,
    cold_start_every: int = 15,
    shared_centre: bool = False,
    retry_below: float = 0.9,
) -> ChunkLocalisation:
    """The measurement half of :func:`localize_chunk` with registrations already known
    (``interframe`` (F,) as a previous :class:`ChunkLocalisation` holds them): measure every
    frame again, e.g. after landmarks were added (:mod:`tasks.homography.landmarks_after`).
    ``first_has_prev``: ``interframe[0]`` relates to the frame before the chunk (whose
    homography is ``prev_H``); ``shared_centre`` / ``retry_below``: as ``localize_chunk``'s.
    ``last_gray`` of the result is None."""
    if len(interframe) != len(landmarks):
        raise LocalisationError(f"measure_chunk: {len(interframe)} registrations but {len(landmarks)} landmark lists")
    Hp = None if prev_H is None else np.asarray(prev_H, dtype=np.float64)
    inter = list(interframe)
    args = (landmarks, inter, rink, image_wh, Hp, first_has_prev, measure_config, max_carry_frames, cold_start_every)
    measured, carried, priors = _measure_pass(*args, prior, None)
    centre = _shared_centre(measured, image_wh, measure_config, retry_below) if shared_centre else None
    if centre is not None:  # as localize_chunk's shared_centre
        measured2, carried2, priors2 = _measure_pass(*args, prior, centre)
        if sum(m.H is not None for m in measured2) >= sum(m.H is not None for m in measured):
            measured, carried, priors = measured2, carried2, priors2
    return ChunkLocalisation(measured, inter, None, carried, [p for p, _ in priors], [a for _, a in priors])


def _gray(g: npt.NDArray[np.generic]) -> npt.NDArray[np.uint8]:
    if g.ndim == 3:
        return np.asarray(cv2.cvtColor(g.astype(np.uint8), cv2.COLOR_BGR2GRAY))
    return np.asarray(g, dtype=np.uint8)


def _measure_pass(
    landmarks: Sequence[LandmarkDetections], inter: list[FloatArray | None], rink: RinkTemplate,
    image_wh: tuple[int, int], prev_H: FloatArray | None, first_has_prev: bool, measure_config: MeasureConfig,
    max_carry_frames: int, cold_start_every: int, prior: CameraPrior, centre: FloatArray | None,
    loo_max_inliers: int = 0, loo_px: float = 6.0, loo_groups: tuple[str, ...] = (),
) -> tuple[list[FrameHomography], FloatArray | None, list[tuple[FloatArray | None, int]]]:
    """Measure every frame, carrying the latest homography through the registrations.
    Also returns each frame's carried prior and its age."""
    measured: list[FrameHomography] = []
    priors: list[tuple[FloatArray | None, int]] = []
    carried = prev_H
    age = 0
    for i, lm in enumerate(landmarks):
        M = inter[i]
        if carried is not None and (i > 0 or first_has_prev):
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
        priors.append((carried, age if carried is not None else 0))
        res = measure_frame(
            lm, rink, carried, image_wh=image_wh, prior=prior, config=measure_config, allow_cold_start=cold,
            camera_centre_m=centre,
        )
        if res.H is not None and 4 <= res.n_inliers <= loo_max_inliers:
            res = leave_one_out(res, rink, image_wh, prior, measure_config, loo_px, loo_groups)
        measured.append(res)
        if res.H is not None:
            carried, age = res.H, 0
    return measured, carried, priors


def leave_one_out(
    res: FrameHomography, rink: RinkTemplate, image_wh: tuple[int, int], prior: CameraPrior, config: MeasureConfig,
    loo_px: float,
    groups: tuple[str, ...] = (),
) -> FrameHomography:
    """``res`` without the one inlier the others contradict (see ``localize_chunk``'s
    ``loo_max_inliers``), or ``res`` unchanged."""
    if res.camera is None or len(res.uv_px) < 4:
        return res
    thr = config.ransac_px * image_wh[0] / 1280.0
    uv = np.asarray(res.uv_px, np.float64)
    xy = np.asarray(res.xy_m, np.float64)
    names = list(res.names)
    cat = catalogue(rink)
    best: tuple[float, FrameHomography] | None = None
    for i in range(len(uv)):
        if groups and (names[i] not in cat.index or cat.group_of[cat.index[names[i]]] not in groups):
            continue
        m = np.arange(len(uv)) != i
        fit = _fit_fixed_centre(uv[m], xy[m], [n for n, k in zip(names, m, strict=True) if k], res.n_landmarks,
                                res.camera, rink, image_wh, prior, config)
        if fit.H is None or fit.camera is None or fit.n_inliers < len(uv) - 1:
            continue
        p_rest, _ = project(fit.camera, xy[m], image_wh)
        p_out, d_out = project(fit.camera, xy[i : i + 1], image_wh)
        rest = float(np.linalg.norm(p_rest - uv[m], axis=1).max())
        off = float(np.linalg.norm(p_out[0] - uv[i])) if d_out[0] > 0 else np.inf
        if rest <= thr and off > loo_px * image_wh[0] / 1280.0 and (best is None or off / max(rest, 0.5) > best[0]):
            best = (off / max(rest, 0.5), fit)
    return res if best is None else best[1]


def _shared_centre(
    measured: list[FrameHomography], image_wh: tuple[int, int], config: MeasureConfig, retry_below: float
) -> FloatArray | None:
    """The camera position triangulated from the measured frames (joint fit), when a second
    pass is worth it (too few frames measured, or a zoomed-in view) and enough frames agree."""
    idx = [i for i, m in enumerate(measured) if m.camera is not None and len(m.uv_px) >= 4]
    if len(idx) < 3:
        return None
    zoomed = np.median([measured[i].camera.focal_px for i in idx]) > 1.5 * image_wh[0]  # type: ignore[union-attr]
    if len(idx) >= retry_below * len(measured) and not zoomed:
        return None
    C = np.array([[measured[i].camera.x_m, measured[i].camera.y_m, measured[i].camera.z_m] for i in idx])  # type: ignore[union-attr]
    med = np.median(C, axis=0)
    keep = [i for i, c in zip(idx, C, strict=True) if np.linalg.norm(c - med) < _CENTRE_AGREE_M]
    if len(keep) < max(3, len(idx) // 2):
        return None
    keep = keep[:: max(1, len(keep) // _MAX_JOINT_FRAMES)]
    centre, _ = fit_shared_centre(
        [measured[i].uv_px for i in keep], [measured[i].xy_m for i in keep],
        [measured[i].camera for i in keep],  # type: ignore[misc]
        image_wh, config.ransac_px * image_wh[0] / 1280.0,
    )
    return centre if np.isfinite(centre).all() else None


_CENTRE_AGREE_M = 6.0
_MAX_JOINT_FRAMES = 60
