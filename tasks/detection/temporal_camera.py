"""A camera carried from frame to frame inside the landmark point refiner (Round 11, issue 3).

The refiner's geometric check (:func:`tasks.detection.landmark_point.geometry_check`) fits a
camera to one frame's points, with the identities taken from a *prior*: the geometry pass's fit
of the frame or the check's fit of the previous frame. In zoomed-in views a frame often has no fit
(too few landmarks, or the previous frame had none, so the prior is lost and a cold start is
ambiguous); the check and the circle-extremes step (:mod:`tasks.detection.circle_extremes`) then
cannot run (docs/benchmarks/detection.md, Round 10 §3 and Round 11).

:class:`TemporalCamera` keeps the last good fit and carries it through a frame-to-frame image
registration of its own (:class:`tasks.homography.interframe.InterframeTracker` on downscaled
frames: corners, Lucas–Kanade, RANSAC homography — the chunk stage's registration, which runs
only after detection), so a frame without a prior of its own gets the carried camera as the
check's identity prior, for at most ``max_age`` registrations. What the carried camera is used
for, and what it is not:

- it is an **identity prior and a guide only**: the check still fits a camera to the frame's own
  points (with at least ``min_inliers`` inliers), and the reported points remain the refiner's
  peaks and the arc measurements of :mod:`tasks.detection.circle_extremes`; the carried camera's
  projections are never reported;
- *drift guard*: a fit made with the carried prior is kept only when it agrees with the carried
  camera within ``consistency_px`` (median over the frame's points, image pixels at 1280 px wide);
  a carried camera older than ``max_age`` registrations, or broken by a failed registration, is
  dropped;
- *state*: causal (frames in order, forward only), per video view — reset by
  :meth:`tasks.detection.landmark_point.LandmarkPointRefiner.reset` / ``for_video()``, so chunks
  processed independently give the same points, and independent of how frames are batched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.errors import InvalidArgumentError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TemporalCameraConfig:
    """Settings of :class:`TemporalCamera` and of its use in the refiner (px at 1280 px wide).

    Attributes:
        max_age: a carried camera serves as prior for at most this many registrations after its fit.
        min_inliers: fewest inliers of the check's fit when its prior is the carried camera (the
            check's own ``geometry_min_inliers`` otherwise): zoomed-in views seldom show six.
        consistency_px: a fit made with the carried prior is dropped when the median image
            distance, at the frame's points, between it and the carried camera exceeds this.
        max_width_px: frames are downscaled to at most this width for the registration.
        guide: when the check still has no fit, the circle extremes are measured with the carried
            camera as their guide (search window and rink-axis direction only).
        guide_max_age: ... only while the carried camera is at most this many registrations old.
    """

    max_age: int = 30
    min_inliers: int = 4
    consistency_px: float = 25.0
    max_width_px: int = 640
    guide: bool = False
    guide_max_age: int = 10

    def __post_init__(self) -> None:
        for name in ("max_age", "guide_max_age"):
            if getattr(self, name) < 1:
                raise InvalidArgumentError(name, getattr(self, name), "an integer >= 1")
        if self.min_inliers < 4:
            raise InvalidArgumentError("min_inliers", self.min_inliers, "an integer >= 4")
        if not self.consistency_px > 0:
            raise InvalidArgumentError("consistency_px", self.consistency_px, "a number > 0")
        if self.max_width_px < 32:
            raise InvalidArgumentError("max_width_px", self.max_width_px, "an integer >= 32")


def image_disagreement_px(H_a: npt.ArrayLike, H_b: npt.ArrayLike, uv: npt.ArrayLike) -> float:
    """Median image distance (px) at the points ``uv`` (N, 2) between two image→rink homographies:
    each point is mapped to the rink with ``H_a`` and back to the image with ``H_b``'s inverse.
    Infinite when no point maps to a finite place (or ``H_b`` is singular)."""
    a = np.asarray(H_a, np.float64)
    b = np.asarray(H_b, np.float64)
    p = np.asarray(uv, np.float64).reshape(-1, 2)
    if not len(p):
        return float("inf")
    try:
        bi = np.linalg.inv(b)
    except np.linalg.LinAlgError:
        return float("inf")
    h = np.column_stack([p, np.ones(len(p))]) @ a.T
    q = h @ bi.T
    with np.errstate(divide="ignore", invalid="ignore"):
        back = q[:, :2] / q[:, 2:3]
        d = np.hypot(*(back - p).T)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if len(d) else float("inf")


class TemporalCamera:
    """The last good camera fit of a video, carried frame to frame through image registration.

    Call :meth:`step` once per frame, in order (it registers the previous frame to this one and
    returns the carried camera and its age), then :meth:`update` with the frame's own fit (or
    None). Homographies are image→rink (as the check's ``fit_H``).
    """

    def __init__(self, config: TemporalCameraConfig | None = None) -> None:
        from tasks.homography.interframe import InterframeConfig, InterframeTracker

        self.config = config or TemporalCameraConfig()
        self._tracker = InterframeTracker(InterframeConfig(max_width_px=self.config.max_width_px))
        self._H: FloatArray | None = None  # the carried camera at the current frame
        self._age = 0
        self._mask: npt.NDArray[np.uint8] | None = None  # the previous frame's static-scene mask

    def reset(self) -> None:
        """Forget the carried camera and the previous frame (a new video or chunk)."""
        self._tracker.reset()
        self._H = None
        self._age = 0
        self._mask = None

    def step(
        self, frame: npt.NDArray[np.generic], person_xyxy: npt.ArrayLike | None = None,
    ) -> tuple[FloatArray | None, int]:
        """Register the previous frame to ``frame`` ((H, W, 3) BGR or (H, W) gray uint8) and carry
        the camera to it; ``person_xyxy`` (N, 4): this frame's person boxes, masked out when it is
        registered to the next frame (as the chunk stage masks them). Returns (image→rink
        homography or None, registrations since its fit); None once it is older than ``max_age``
        or a registration failed."""
        import cv2

        from tasks.homography.interframe import static_mask

        g = frame if frame.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_BGR2GRAY)
        M = self._tracker.step(g, self._mask)  # image i-1 → image i (None on the first frame or failure)
        self._mask = None if person_xyxy is None else static_mask(g.shape[:2], person_xyxy)
        if self._H is not None and M is not None:
            try:
                H = self._H @ np.linalg.inv(M)
            except np.linalg.LinAlgError:
                H = None
            if H is not None and np.isfinite(H).all() and abs(H[2, 2]) > 1e-12:
                self._H, self._age = H / H[2, 2], self._age + 1
            else:
                self._H, self._age = None, 0
        else:
            self._H, self._age = None, 0
        if self._H is not None and self._age > self.config.max_age:
            self._H, self._age = None, 0
        return self._H, self._age

    def update(self, fit_H: npt.ArrayLike | None) -> None:
        """The frame's own camera fit (image→rink), when it has one: it is carried from here."""
        if fit_H is not None:
            H = np.asarray(fit_H, np.float64)
            self._H, self._age = H / H[2, 2], 0
