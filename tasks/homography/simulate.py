"""Simulated landmark detections through a known camera (tests and development benchmarks).

Projects the template's named landmarks through :class:`tasks.synth.camera.Camera` and
corrupts them like a detector would: pixel noise, misses, false positives, group-only labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.detection.types import LandmarkDetections
from tasks.homography.types import LocalisationError
from tasks.rink import LANDMARK_GROUPS, NHL, RinkTemplate, landmarks
from tasks.synth.camera import Camera


@dataclass(frozen=True)
class DetectorNoise:
    """How simulated landmark detections are corrupted.

    Attributes:
        sigma_px: Gaussian pixel noise (1-σ per axis).
        miss_rate: probability a visible landmark is not detected.
        n_false: mean number of false positives per frame (Poisson), random group and position.
        group_only: drop instance names (as a grouped-class detector would).
        margin_px: landmarks closer than this to the image border are not detected.
    """

    sigma_px: float = 1.5
    miss_rate: float = 0.1
    n_false: float = 0.2
    group_only: bool = True
    margin_px: float = 4.0

    def __post_init__(self) -> None:
        if self.sigma_px < 0 or not 0 <= self.miss_rate <= 1 or self.n_false < 0 or self.margin_px < 0:
            raise LocalisationError(
                f"DetectorNoise: need sigma_px>=0, 0<=miss_rate<=1, n_false>=0, margin_px>=0; got {self}"
            )


def visible_landmarks(camera: Camera, rink: RinkTemplate = NHL, margin_px: float = 0.0) -> tuple[np.ndarray, list[str], list[str], np.ndarray]:
    """Landmarks in front of ``camera`` and inside the image.

    Returns:
        uv (K, 2) px, names (K,), groups (K,), xy (K, 2) m.
    """
    lms = landmarks(rink)
    xy = np.array([[lm.x_m, lm.y_m] for lm in lms])
    uv, depth = camera.project(np.c_[xy, np.zeros(len(xy))])
    inside = (
        (depth > 0)
        & (uv[:, 0] >= margin_px)
        & (uv[:, 0] < camera.width_px - margin_px)
        & (uv[:, 1] >= margin_px)
        & (uv[:, 1] < camera.height_px - margin_px)
    )
    idx = np.flatnonzero(inside)
    return uv[idx], [lms[i].name for i in idx], [lms[i].group for i in idx], xy[idx]


def simulate_landmarks(
    camera: Camera, rng: np.random.Generator, noise: DetectorNoise = DetectorNoise(), rink: RinkTemplate = NHL
) -> LandmarkDetections:
    """Noisy landmark detections of one frame seen by ``camera``."""
    uv, names, groups, _ = visible_landmarks(camera, rink, noise.margin_px)
    keep = rng.random(len(uv)) >= noise.miss_rate
    uv = uv[keep] + rng.normal(0.0, noise.sigma_px, size=(int(keep.sum()), 2))
    names_k = [n for n, k in zip(names, keep, strict=True) if k]
    groups_k = [g for g, k in zip(groups, keep, strict=True) if k]
    n_fp = int(rng.poisson(noise.n_false)) if noise.n_false > 0 else 0
    if n_fp:
        fp_uv = rng.uniform([0, 0], [camera.width_px, camera.height_px], size=(n_fp, 2))
        uv = np.concatenate([uv, fp_uv])
        groups_k += [LANDMARK_GROUPS[int(i)] for i in rng.integers(0, len(LANDMARK_GROUPS), n_fp)]
        names_k += [""] * n_fp
    score = rng.uniform(0.5, 1.0, len(uv))
    name_arr = np.array([""] * len(uv) if noise.group_only else names_k, dtype="<U40")
    return LandmarkDetections(uv.astype(np.float32), score.astype(np.float32), np.array(groups_k, dtype="<U40"), name_arr)


def camera_path(mode: str, n_frames: int, fps: float = 30.0, width_px: int = 1280, height_px: int = 720, seed: int = 0) -> list[Camera]:
    """A broadcast-like camera trajectory: ``fixed``, ``panning`` (follows play) or ``zoom``.

    The camera sits in the stands on the near side; ``zoom`` pans with a long focal length so
    that few landmarks are in view. Deterministic from ``seed``.
    """
    if mode not in ("fixed", "panning", "zoom"):
        raise LocalisationError(f"camera_path: mode must be fixed|panning|zoom, got {mode!r}")
    rng = np.random.default_rng(seed)
    x0, y0, z0 = rng.uniform(-3, 3), rng.uniform(-30, -20), rng.uniform(7, 12)
    t = np.arange(n_frames) / fps
    base_f = width_px * {"fixed": 0.55, "panning": 0.9, "zoom": 2.4}[mode] * rng.uniform(0.9, 1.1)
    if mode == "fixed":
        pan = np.full(n_frames, rng.uniform(-0.1, 0.1))
        f = np.full(n_frames, base_f)
    else:
        amp = 0.7 if mode == "panning" else 0.6
        w1, w2 = rng.uniform(0.15, 0.35), rng.uniform(0.4, 0.8)
        ph1, ph2 = rng.uniform(0, 2 * np.pi, 2)
        pan = amp * np.sin(2 * np.pi * w1 * t + ph1) * 0.8 + 0.2 * amp * np.sin(2 * np.pi * w2 * t + ph2)
        f = base_f * (1 + 0.25 * np.sin(2 * np.pi * 0.1 * t + ph2))
    # aim at the ice: tilt so the image centre looks at y ≈ target
    target_y = rng.uniform(-2, 4) if mode != "zoom" else rng.uniform(-6, 6)
    dist = np.hypot(target_y - y0, 0.0)
    tilt = np.full(n_frames, np.arctan2(z0, dist))
    return [
        Camera(x_m=x0, y_m=y0, z_m=z0, pan_rad=float(p), tilt_rad=float(tl), focal_px=float(ff),
               width_px=width_px, height_px=height_px)
        for p, tl, ff in zip(pan, tilt, f, strict=True)
    ]
