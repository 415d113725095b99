"""``truth_replay``: detections replayed from oracle truth with configurable noise.

For testing downstream stages (homography, tracking, velocity) against known detector error,
never a default. It reads ``<clip>.truth/`` (``tasks.synth.truth.load_truth``) and, on each
``detect`` call, returns the truth of the next frames (it counts frames across calls; use
``reset(frame)`` to seek). Noise is drawn from a generator seeded with ``(seed, frame)``, so
the output of a frame does not depend on how frames are batched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tasks.detection.base import Frame, validate_frames
from tasks.detection.types import PERSON_CLASSES, DetectionError, Detections, LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import LANDMARK_GROUPS


def class_name_of(role: str, team: str) -> str:
    """Oracle (role, team) → rinkflow person class (``player_light`` …, ``referee``)."""
    name = "referee" if role == "referee" else f"{role}_{team}"
    if name not in PERSON_CLASSES:
        raise InvalidArgumentError("role/team", (role, team), ", ".join(PERSON_CLASSES))
    return name


@dataclass(frozen=True)
class ReplayNoise:
    """Noise of the replay.

    Attributes:
        box_jitter_px: std of Gaussian noise on each box coordinate (px).
        miss_rate: probability of dropping each true box / landmark.
        false_positives: mean number (Poisson) of spurious boxes and landmarks per frame.
        landmark_noise_px: std of Gaussian noise on each landmark coordinate (px).
        min_visibility: true boxes less visible than this are not reported.
    """

    box_jitter_px: float = 0.0
    miss_rate: float = 0.0
    false_positives: float = 0.0
    landmark_noise_px: float = 0.0
    min_visibility: float = 0.0

    def __post_init__(self) -> None:
        for name in ("box_jitter_px", "false_positives", "landmark_noise_px"):
            v = getattr(self, name)
            if not v >= 0:
                raise InvalidArgumentError(name, v, "a number >= 0")
        for name in ("miss_rate", "min_visibility"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise InvalidArgumentError(name, v, "a number in [0, 1]")


def _truth(truth: Any) -> Any:
    if isinstance(truth, str | Path):
        from tasks.synth.truth import load_truth

        return load_truth(truth)
    for attr in ("objects", "landmarks"):
        if not hasattr(truth, attr):
            raise InvalidArgumentError("truth", type(truth).__name__, "a truth folder or a Truth (objects, landmarks)")
    return truth


class _Replay:
    def __init__(self, truth: Any, noise: ReplayNoise | None, seed: int, start_frame: int) -> None:
        self.truth = _truth(truth)
        self.noise = noise or ReplayNoise()
        self.seed = int(seed)
        self.frame = int(start_frame)
        self.n_frames = int(self.truth.meta.get("n_frames", 0)) if hasattr(self.truth, "meta") else 0

    def reset(self, frame: int = 0) -> None:
        """Seek: the next ``detect`` call starts at ``frame``."""
        self.frame = int(frame)

    def _next_frames(self, frames: Sequence[Frame]) -> list[tuple[int, Frame]]:
        checked = validate_frames(frames)
        out = [(self.frame + i, f) for i, f in enumerate(checked)]
        if self.n_frames and out and out[-1][0] >= self.n_frames:
            raise DetectionError(
                f"truth_replay: frame {out[-1][0]} requested but the clip has {self.n_frames} frames"
            )
        self.frame += len(checked)
        return out

    def rng(self, frame: int, stream: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, frame, stream])


class TruthReplayDetector(_Replay):
    """Person boxes from truth (visible extent), with noise. Scores: true boxes 0.7–1.0,
    spurious ones 0.3–0.6.

    Args:
        truth: ``<clip>.truth`` folder or a loaded ``Truth``.
        noise: :class:`ReplayNoise` (default: exact truth).
        seed: noise seed.
        start_frame: frame index of the first frame passed to ``detect``.
    """

    def __init__(self, truth: Any, noise: ReplayNoise | None = None, seed: int = 0, start_frame: int = 0) -> None:
        super().__init__(truth, noise, seed, start_frame)
        obj = self.truth.objects
        self._by_frame = {int(k): g for k, g in obj.groupby("frame")} if len(obj) else {}

    def truth_at(self, frame: int) -> tuple[Detections, npt.NDArray[np.float64]]:
        """Exact boxes of ``frame`` and their visibility (N,)."""
        g = self._by_frame.get(int(frame))
        if g is None or len(g) == 0:
            return Detections.empty(), np.zeros(0)
        names = [class_name_of(r, t) for r, t in zip(g["role"], g["team"], strict=True)]
        xyxy = g[["x1", "y1", "x2", "y2"]].to_numpy(np.float32)
        det = Detections.from_names(xyxy, np.ones(len(g), np.float32), names)
        return det, g["visibility"].to_numpy(np.float64)

    def detect(self, frames: Sequence[Frame]) -> list[Detections]:
        out = []
        nz = self.noise
        for idx, f in self._next_frames(frames):
            h, w = f.shape[:2]
            rng = self.rng(idx, 0)
            det, vis = self.truth_at(idx)
            keep = (vis >= nz.min_visibility) & (rng.random(len(det)) >= nz.miss_rate)
            det = det[np.flatnonzero(keep)]
            xyxy = det.xyxy + rng.normal(0, nz.box_jitter_px, det.xyxy.shape).astype(np.float32) if nz.box_jitter_px else det.xyxy
            score = rng.uniform(0.7, 1.0, len(det)).astype(np.float32)
            cid = det.class_id
            n_fp = int(rng.poisson(nz.false_positives)) if nz.false_positives else 0
            if n_fp:
                bw = rng.uniform(15, 60, n_fp)
                bh = bw * rng.uniform(1.5, 3.0, n_fp)
                x1 = rng.uniform(0, np.maximum(1.0, w - bw))
                y1 = rng.uniform(0, np.maximum(1.0, h - bh))
                fp = np.stack([x1, y1, x1 + bw, y1 + bh], axis=1).astype(np.float32)
                xyxy = np.concatenate([xyxy, fp])
                score = np.concatenate([score, rng.uniform(0.3, 0.6, n_fp).astype(np.float32)])
                cid = np.concatenate([cid, rng.integers(0, len(PERSON_CLASSES), n_fp).astype(np.int32)])
            xyxy = xyxy.copy()
            xyxy[:, [0, 2]] = xyxy[:, [0, 2]].clip(0, w)
            xyxy[:, [1, 3]] = xyxy[:, [1, 3]].clip(0, h)
            ok = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
            out.append(Detections(xyxy[ok], score[ok], cid[ok]))
        return out


class TruthReplayLandmarkDetector(_Replay):
    """Visible landmarks from truth, with pixel noise, misses and spurious points.

    ``with_names=True`` also reports each landmark's instance name (a real detector gives
    only the group; keep it False to exercise the identity step).
    """

    def __init__(
        self,
        truth: Any,
        noise: ReplayNoise | None = None,
        seed: int = 0,
        start_frame: int = 0,
        with_names: bool = False,
    ) -> None:
        super().__init__(truth, noise, seed, start_frame)
        lm = self.truth.landmarks
        vis = lm[lm["is_visible"].astype(bool)] if len(lm) else lm
        self._by_frame = {int(k): g for k, g in vis.groupby("frame")} if len(vis) else {}
        self.with_names = with_names

    def detect(self, frames: Sequence[Frame]) -> list[LandmarkDetections]:
        out = []
        nz = self.noise
        for idx, f in self._next_frames(frames):
            h, w = f.shape[:2]
            rng = self.rng(idx, 1)
            g = self._by_frame.get(idx)
            if g is None:
                uv, group, name = np.zeros((0, 2)), np.zeros(0, dtype="<U40"), np.zeros(0, dtype="<U40")
            else:
                uv = g[["u_px", "v_px"]].to_numpy(np.float64)
                group = g["group"].to_numpy(str)
                name = g["name"].to_numpy(str) if self.with_names else np.full(len(g), "", dtype="<U40")
            keep = rng.random(len(uv)) >= nz.miss_rate
            uv, group, name = uv[keep], group[keep], name[keep]
            if nz.landmark_noise_px:
                uv = uv + rng.normal(0, nz.landmark_noise_px, uv.shape)
            score = rng.uniform(0.7, 1.0, len(uv))
            n_fp = int(rng.poisson(nz.false_positives)) if nz.false_positives else 0
            if n_fp:
                uv = np.concatenate([uv, np.stack([rng.uniform(0, w, n_fp), rng.uniform(0, h, n_fp)], axis=1)])
                group = np.concatenate([group, np.asarray(LANDMARK_GROUPS)[rng.integers(0, len(LANDMARK_GROUPS), n_fp)]])
                name = np.concatenate([name, np.full(n_fp, "", dtype="<U40")])
                score = np.concatenate([score, rng.uniform(0.3, 0.6, n_fp)])
            out.append(LandmarkDetections(uv.astype(np.float32), score.astype(np.float32), group, name))
        return out
