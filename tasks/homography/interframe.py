"""Inter-frame registration on the static scene (runs inside the parallel chunk stage).

The ice markings, boards, glass and crowd are static; between consecutive frames of a camera
that pans, tilts and zooms about a fixed centre the image motion is a homography. Corners
(``cv2.goodFeaturesToTrack``) are tracked with pyramidal Lucas–Kanade, checked forward and
backward, and a RANSAC homography is fitted. Players are masked out by their boxes.
:class:`InterframeTracker` does the same over a sequence, tracking the verified corners on
from frame to frame instead of detecting them afresh every frame (what ``localize_chunk`` uses).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.homography.geometry import spread_ratio
from tasks.homography.types import LocalisationError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class InterframeConfig:
    """Tuning of :func:`interframe`.

    Attributes:
        max_width_px: frames wider than this are downscaled first (speed).
        max_corners: corners tracked.
        min_inliers: fewest RANSAC inliers for a registration (fewer: returns None).
        min_inlier_share: fewest inliers as a share of tracked corners (a cut scores low).
        fb_max_px: largest forward–backward tracking disagreement kept (downscaled px).
        ransac_px: RANSAC threshold (downscaled px).
        min_spread: smallest minor/major spread ratio of the inliers (0 = all on one line).
        keep_share: :class:`InterframeTracker` only: the previous registration's inlier corners
            are tracked on while at least this share of ``max_corners`` survive; fewer, and
            corners are detected afresh (``goodFeaturesToTrack`` with the mask).
        redetect_every: :class:`InterframeTracker` only: corners are detected afresh at least
            every this many frames (1 = every frame, as :func:`interframe`).
        lk_win_px: Lucas–Kanade window side (downscaled px, odd).
    """

    max_width_px: int = 640
    max_corners: int = 300
    min_inliers: int = 25
    min_inlier_share: float = 0.5
    fb_max_px: float = 0.7
    ransac_px: float = 1.0
    min_spread: float = 0.08
    keep_share: float = 0.6
    redetect_every: int = 10
    lk_win_px: int = 11

    def __post_init__(self) -> None:
        if not 0 <= self.keep_share <= 1 or self.redetect_every < 1 or self.lk_win_px < 5 or self.lk_win_px % 2 == 0:
            raise LocalisationError(f"InterframeConfig: need 0<=keep_share<=1, redetect_every>=1, odd lk_win_px>=5; got {self}")
        if self.max_width_px < 32 or self.max_corners < 8 or self.min_inliers < 4:
            raise LocalisationError(f"InterframeConfig: need max_width_px>=32, max_corners>=8, min_inliers>=4; got {self}")
        if not 0 < self.min_inlier_share <= 1 or self.fb_max_px <= 0 or self.ransac_px <= 0:
            raise LocalisationError(f"InterframeConfig: need 0<min_inlier_share<=1, fb_max_px>0, ransac_px>0; got {self}")


def static_mask(shape_hw: tuple[int, int], boxes_xyxy: npt.ArrayLike | None = None, pad_px: float = 6.0) -> npt.NDArray[np.uint8]:
    """(H, W) uint8 mask, 255 on the static scene and 0 inside (padded) person boxes (N, 4)."""
    h, w = shape_hw
    mask = np.full((h, w), 255, dtype=np.uint8)
    if boxes_xyxy is None:
        return mask
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    for x1, y1, x2, y2 in boxes:
        a = int(max(0, np.floor(x1 - pad_px)))
        b = int(max(0, np.floor(y1 - pad_px)))
        c = int(min(w, np.ceil(x2 + pad_px)))
        d = int(min(h, np.ceil(y2 + pad_px)))
        if c > a and d > b:
            mask[b:d, a:c] = 0
    return mask


def _prepare(gray: npt.NDArray[np.generic], name: str) -> npt.NDArray[np.uint8]:
    g = np.asarray(gray)
    if g.ndim == 3 and g.shape[2] == 3:
        g = cv2.cvtColor(g.astype(np.uint8), cv2.COLOR_BGR2GRAY)
    if g.ndim != 2:
        raise LocalisationError(f"interframe: {name} must be a (H, W) grayscale or (H, W, 3) BGR image, got shape {g.shape}")
    return np.ascontiguousarray(g.astype(np.uint8))


def _scaled_mask(
    mask: npt.ArrayLike | None, frame_hw: tuple[int, int], scaled_hw: tuple[int, int], where: str
) -> Any:
    """A registration mask as uint8 0/255 at the working (scaled) size, or None."""
    if mask is None:
        return None
    mk = np.asarray(mask)
    if mk.shape != frame_hw:
        raise LocalisationError(f"{where}: mask shape {mk.shape} differs from the frame {frame_hw}")
    m: Any = (mk > 0).astype(np.uint8) * 255
    if scaled_hw != frame_hw:
        m = cv2.resize(m, (scaled_hw[1], scaled_hw[0]), interpolation=cv2.INTER_NEAREST)
    return m


def _scaled_guesses(guess: npt.ArrayLike | None, S: FloatArray, where: str) -> list[Any]:
    """Motion guesses to try, in the working (scaled) pixel frame: the guess first, then none."""
    guesses: list[Any] = [None]
    if guess is not None:
        G = np.asarray(guess, dtype=np.float64)
        if G.shape != (3, 3):
            raise LocalisationError(f"{where}: guess must be 3×3, got shape {G.shape}")
        if np.isfinite(G).all():
            guesses.insert(0, S @ G @ np.linalg.inv(S))
    return guesses


def interframe(
    prev_gray: npt.NDArray[np.generic],
    gray: npt.NDArray[np.generic],
    mask: npt.NDArray[np.generic] | None = None,
    *,
    guess: npt.ArrayLike | None = None,
    config: InterframeConfig = InterframeConfig(),
) -> FloatArray | None:
    """Homography mapping image points of the previous frame to the current frame.

    Args:
        prev_gray, gray: (H, W) uint8 frames i−1 and i (BGR is converted).
        mask: (H, W) of frame i−1, nonzero on the static scene (see :func:`static_mask`).
        guess: optional (3, 3) expected motion (e.g. the previous registration, for a camera
            that keeps panning); tracking starts from it, and falls back to no guess.
    Returns:
        (3, 3) float64 full-resolution homography, or None when the frames cannot be registered
        (a camera cut, a featureless view such as an all-ice close-up, heavy blur).
    """
    a: Any = _prepare(prev_gray, "prev_gray")
    b: Any = _prepare(gray, "gray")
    if a.shape != b.shape:
        raise LocalisationError(f"interframe: frames differ in size: {a.shape} vs {b.shape}")
    h, w = a.shape
    s = min(1.0, config.max_width_px / w)
    if s < 1.0:
        size = (round(w * s), round(h * s))
        a = cv2.resize(a, size, interpolation=cv2.INTER_AREA)
        b = cv2.resize(b, size, interpolation=cv2.INTER_AREA)
    m = _scaled_mask(mask, (h, w), (a.shape[0], a.shape[1]), "interframe")
    pts = cv2.goodFeaturesToTrack(a, config.max_corners, 0.01, 7, mask=m, blockSize=7)
    if pts is None or len(pts) < config.min_inliers:
        return None
    S = np.diag([s, s, 1.0])
    guesses = _scaled_guesses(guess, S, "interframe")
    for Gs in guesses:
        H = _register(a, b, pts, Gs, S, config)
        if H is not None:
            return H
    return None


_LK_LEVELS = 4


def _register(a: Any, b: Any, pts: Any, Gs: Any, S: FloatArray, config: InterframeConfig) -> FloatArray | None:
    """LK tracking (optionally from a guessed motion) + RANSAC homography, full resolution."""
    out = _register_pts(a, b, pts, Gs, S, config)
    return None if out is None else out[0]


def _register_pts(
    a: Any, b: Any, pts: Any, Gs: Any, S: FloatArray, config: InterframeConfig
) -> tuple[FloatArray, npt.NDArray[np.float32]] | None:
    """:func:`_register`, also returning the (K, 1, 2) float32 inlier corners in image b
    (downscaled px, forward–backward verified)."""
    lk: dict[str, Any] = {"winSize": (config.lk_win_px, config.lk_win_px), "maxLevel": _LK_LEVELS, "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    if Gs is None:
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, **lk)
    else:
        init = cv2.perspectiveTransform(pts.astype(np.float64), Gs).astype(np.float32)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, init, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, nxt, None, **lk)
    fb = np.linalg.norm((back - pts).reshape(-1, 2), axis=1)
    good = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb < config.fb_max_px)
    if good.sum() < config.min_inliers:
        return None
    p0, p1 = pts.reshape(-1, 2)[good], nxt.reshape(-1, 2)[good]
    Hs, inl = cv2.findHomography(p0, p1, cv2.RANSAC, config.ransac_px, maxIters=2000, confidence=0.999)
    if Hs is None or inl is None:
        return None
    inl_b = inl.reshape(-1).astype(bool)
    n_in = int(inl_b.sum())
    if n_in < config.min_inliers or n_in < config.min_inlier_share * len(pts):
        return None
    # the inliers must spread over the frame, or the fit extrapolates (features on one line)
    if spread_ratio(p0[inl_b]) < config.min_spread:
        return None
    H = np.linalg.inv(S) @ Hs @ S
    if not np.isfinite(H).all() or abs(H[2, 2]) < 1e-12:
        return None
    return np.asarray(H / H[2, 2], dtype=np.float64), np.ascontiguousarray(p1[inl_b].reshape(-1, 1, 2), dtype=np.float32)


class InterframeTracker:
    """:func:`interframe` over a sequence, cheaper per frame (same checks and fit).

    Each frame is downscaled once (not once per pair); the inlier corners of a registration
    (forward–backward verified) are tracked on into the next frame instead of detecting corners
    afresh (``config.redetect_every=1`` gives :func:`interframe`'s results), which happens only when fewer than
    ``config.keep_share × config.max_corners`` survive (or the mask now covers them),
    every ``config.redetect_every`` frames, and after a failed registration.
    """

    def __init__(self, config: InterframeConfig = InterframeConfig()) -> None:
        self.config = config
        self._img: Any = None  # previous frame, downscaled (h, w) uint8
        self._pts: npt.NDArray[np.float32] | None = None  # (K, 1, 2) corners in the previous frame
        self._age = 0
        self._shape: tuple[int, int] | None = None
        self._s = 1.0

    def reset(self) -> None:
        """Forget the previous frame (e.g. across a known cut)."""
        self._img = self._pts = None
        self._age = 0

    def step(
        self,
        gray: npt.NDArray[np.generic],
        prev_mask: npt.NDArray[np.generic] | None = None,
        *,
        guess: npt.ArrayLike | None = None,
    ) -> FloatArray | None:
        """Register the previous frame to ``gray`` (then ``gray`` becomes the previous frame).

        Args:
            gray: (H, W) uint8 frame i (BGR is converted); all frames must share one size.
            prev_mask: (H, W) static-scene mask of frame i−1, as in :func:`interframe`.
            guess: optional (3, 3) expected motion, as in :func:`interframe`.
        Returns:
            (3, 3) float64 full-resolution homography frame i−1 → frame i, or None (also on
            the first frame).
        """
        cfg = self.config
        g: Any = _prepare(gray, "gray")
        if self._shape is None:
            self._shape = g.shape
            self._s = min(1.0, cfg.max_width_px / g.shape[1])
        elif g.shape != self._shape:
            raise LocalisationError(f"InterframeTracker.step: frame size {g.shape} differs from the first frame's {self._shape}")
        h, w = g.shape
        s = self._s
        if s < 1.0:
            g = cv2.resize(g, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
        # (cv2.buildOpticalFlowPyramid's output cannot be passed back to calcOpticalFlowPyrLK
        # through OpenCV 5.1's Python binding, so each LK call builds its pyramids itself)
        prev_img, pts = self._img, self._pts
        self._img, self._pts = g, None
        if prev_img is None:
            return None
        m = _scaled_mask(prev_mask, (h, w), (g.shape[0], g.shape[1]), "InterframeTracker.step")
        if pts is not None and m is not None and len(pts):
            xy = np.clip(np.rint(pts.reshape(-1, 2)).astype(np.intp), 0, [g.shape[1] - 1, g.shape[0] - 1])
            pts = pts[m[xy[:, 1], xy[:, 0]] > 0]
        S = np.diag([s, s, 1.0])
        guesses = _scaled_guesses(guess, S, "InterframeTracker.step")
        tracked = pts is not None and len(pts) >= cfg.keep_share * cfg.max_corners and self._age < cfg.redetect_every
        # tracked corners first (when enough survive); on failure, fresh corners as interframe()
        for fresh in ((False, True) if tracked else (True,)):
            if fresh:
                pts = cv2.goodFeaturesToTrack(prev_img, cfg.max_corners, 0.01, 7, mask=m, blockSize=7)
                self._age = 0
            if pts is None or len(pts) < cfg.min_inliers:
                continue
            for Gs in guesses:
                out = _register_pts(prev_img, g, pts, Gs, S, cfg)
                if out is not None:
                    self._pts = out[1]
                    self._age += 1
                    return out[0]
        return None
