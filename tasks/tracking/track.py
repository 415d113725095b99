"""One tracked person: its state machine, motion filters, appearance memory and class votes.

Life cycle (as in DeepSORT / ByteTrack)::

    TENTATIVE --n_init hits--> CONFIRMED --miss--> LOST --max_lost misses--> REMOVED
        |                          ^                 |
        +--miss--> REMOVED         +-----match-------+
"""

from __future__ import annotations

import enum
from collections import Counter

import numpy as np
import numpy.typing as npt

from tasks.tracking.kalman import ConstantVelocityKF

FloatArray = npt.NDArray[np.float64]


class TrackState(enum.Enum):
    TENTATIVE = "tentative"
    CONFIRMED = "confirmed"
    LOST = "lost"
    REMOVED = "removed"


class Track:
    """Mutable state of one track (the tracker owns and mutates it).

    Attributes:
        pixel_kf: filter over (foot_u, foot_v, w, h) in pixels, always present.
        rink_kf: filter over the foot point (x_m, y_m), created at the first frame with a
            homography; ``None`` while the track has only been seen without one.
        feature: (D,) L2-normalised exponential moving average of appearance, or ``None``.
    """

    __slots__ = (
        "feature",
        "frames_since_update",
        "hits",
        "last_frame",
        "merge_frame",
        "pixel_kf",
        "rink_kf",
        "role_votes",
        "start_frame",
        "state",
        "statures",
        "team_votes",
        "track_id",
    )

    def __init__(self, track_id: int, frame: int, pixel_kf: ConstantVelocityKF,
                 rink_kf: ConstantVelocityKF | None, feature: FloatArray | None,
                 role: str, team: str) -> None:
        self.track_id = track_id
        self.state = TrackState.TENTATIVE
        self.pixel_kf = pixel_kf
        self.rink_kf = rink_kf
        self.feature = feature
        self.hits = 1
        self.frames_since_update = 0
        self.start_frame = frame
        self.last_frame = frame
        #: last frame this track was hidden in a merge (its box shared with another track), or −1
        self.merge_frame = -1
        self.role_votes: Counter[str] = Counter([role])
        self.team_votes: Counter[str] = Counter([team])
        #: recent apparent statures in metres (filled only when the tracker's stature terms are on)
        self.statures: list[float] = []

    @property
    def is_active(self) -> bool:
        """Matched in the previous frame (tentative or confirmed, not lost)."""
        return self.state in (TrackState.TENTATIVE, TrackState.CONFIRMED)

    def predicted_box(self, foot_uv: FloatArray | None = None) -> FloatArray:
        """(4,) xyxy box from the pixel filter's size around ``foot_uv`` (its own if None)."""
        u, v, w, h = self.pixel_kf.mean[:4]
        if foot_uv is not None:
            u, v = foot_uv
        w = max(w, 1.0)
        h = max(h, 1.0)
        return np.array([u - w / 2, v - h, u + w / 2, v])

    def majority(self, votes: Counter[str], min_votes: int, min_share: float) -> str | None:
        """The leading label if it has ≥ min_votes and ≥ min_share of the votes, else None."""
        if not votes:
            return None
        label, n = votes.most_common(1)[0]
        total = sum(votes.values())
        return label if n >= min_votes and n >= min_share * total else None

    def update_feature(self, feature: FloatArray, ema: float) -> None:
        """StrongSORT's EMA: ``f ← ema·f + (1−ema)·f_new``, then L2-normalised."""
        if self.feature is None:
            self.feature = feature.astype(float)
            return
        f = ema * self.feature + (1.0 - ema) * feature
        n = float(np.linalg.norm(f))
        self.feature = f / n if n > 0 else f
