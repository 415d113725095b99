"""IOU-assisted, StrongSORT-style online tracker with rink-space motion and gating.

Association cost of track *t* and detection *d* (the published youth-hockey idea):

    C = α · C_app + (1 − α) · (1 − IoU) + β · d²_M / χ²_gate

where ``C_app`` is the cosine distance between the track's EMA appearance and the detection's
feature, ``IoU`` is between the detection and the track's *predicted* box, and ``d²_M`` the
squared Mahalanobis distance of the detection's foot point under the track's motion filter.
When the frame has a homography the motion filter lives in **rink metres** (camera pan and
zoom do not enter the motion model; the predicted box is the rink prediction projected back
into this frame), the measurement noise follows the homography's local scale, and pairs
outside the χ² gate are forbidden. Without a homography the tracker falls back to the pixel
filter for that frame. Matching runs in three stages (ByteTrack-style):

1. high-score detections ↔ confirmed and lost tracks, full cost;
2. low-score detections ↔ still-active confirmed tracks, IoU only (gated);
3. remaining high-score detections ↔ tentative tracks; leftovers start tentative tracks.

Call :meth:`RinkTracker.update` once per frame, also with no detections; :meth:`reset`
between videos. Counters in :attr:`RinkTracker.counters` say what the tracker did with bad
input (NaN boxes, missing homographies, empty frames).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError
from tasks.tracking.errors import TrackingInputError
from tasks.tracking.kalman import ConstantVelocityKF, constant_velocity_model, rink_measurement_cov
from tasks.tracking.matching import INFEASIBLE, cosine_distance, iou_matrix, linear_assignment
from tasks.tracking.stature import robust_mean, stature_m
from tasks.tracking.track import Track, TrackState

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SPACES = ("rink", "pixel")


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (defaults tuned on synthetic seeds 0–3, see docs/benchmarks/tracking.md).

    Attributes:
        alpha: weight of appearance vs. (1 − IoU) in the cost, in [0, 1].
        motion_weight: β, weight of the normalised Mahalanobis term.
        space: ``rink`` (motion and gating in metres when the frame has a homography) or
            ``pixel`` (always in pixels, as the published tracker did).
        high_score / low_score: ByteTrack score split; boxes below ``low_score`` are dropped.
        new_track_score: minimum score to start a track.
        max_cost: stage-1 and stage-3 pairs costing more stay unmatched.
        low_min_iou: stage-2 pairs need at least this IoU.
        n_init: consecutive hits for a tentative track to be confirmed.
        max_lost_s: seconds a confirmed track may go unmatched before it is removed.
        ema: StrongSORT feature momentum.
        gate_chi2: χ² threshold (2 dof) of the Mahalanobis gate (16 ≈ the 99.97 % quantile:
            loose, as box-derived foot points have heavy-tailed errors).
        rink_accel_std: white-noise acceleration of skaters, m/s².
        pixel_accel_std: white-noise acceleration in the pixel filter, box heights per s².
        foot_rel_std / foot_min_std_px: foot-point pixel noise (share of box height, floor).
        overlap_inflation: the vertical foot-point noise grows by ``1 + overlap_inflation · IoU``
            with the most-overlapping detection *in front* (lower bottom edge): a hidden lower
            body moves the box bottom, hence the rink position, by metres.
        team_mismatch_cost: added when a detection's team contradicts the track's settled team.
        feature_overlap_iou: a detection overlapping another one above this IoU does not update
            its track's appearance (its crop shows two people).
        merge_iou: merge-aware update, 0 disables. A matched detection is *shared* when an
            unmatched confirmed/lost track's predicted box overlaps it and the matched track's
            predicted box by IoU ≥ this (two bunched people, one box). The box goes to the track
            whose settled team agrees with the box's team class when exactly one does (else it
            stays with the assignment's choice); the other track is the hidden one: predicted
            through, not updated, its position covariance inflated by ``merge_extra_std_m``.
            The owner's appearance is not updated from a shared box (its crop shows both).
        merge_extra_std_m: position noise (m, per frame) added to a hidden track's rink filter.
        merge_team_cost: team mismatch cost for tracks hidden in a merge within the last
            ``merge_memory_s`` seconds (resolving the pair at separation by team colour).
        merge_memory_s: how long after a merge ``merge_team_cost`` applies.
        stature_gate_m: round 9, 0 disables (default). With the image size given
            (``RinkTracker(..., image_wh=...)``) every detection's apparent stature (box top vs
            foot point through the frame's camera, :mod:`tasks.tracking.stature`) is measured;
            a *lost* track (unmatched ≥ ``stature_min_gap`` frames) with ≥
            ``stature_min_samples`` statures is not re-associated in stage 1 with a detection
            whose stature differs from the track's trimmed mean by more than this (metres).
        stature_weight: cost added per 0.1 m of that stature difference at the same pairs
            (0: none, the default).
        stature_min_gap / stature_min_samples / stature_window: frames lost before the stature
            terms apply; statures a track needs; statures it keeps (the most recent; boxes
            overlapping another detection above ``feature_overlap_iou`` are not kept).
    """

    alpha: float = 0.5
    motion_weight: float = 0.3
    space: str = "rink"
    high_score: float = 0.35
    low_score: float = 0.1
    new_track_score: float = 0.6
    max_cost: float = 0.8
    low_min_iou: float = 0.4
    n_init: int = 3
    max_lost_s: float = 3.0
    ema: float = 0.9
    gate_chi2: float = 16.0
    rink_accel_std: float = 8.0
    pixel_accel_std: float = 6.0
    foot_rel_std: float = 0.05
    foot_min_std_px: float = 1.5
    overlap_inflation: float = 10.0
    team_mismatch_cost: float = 0.2
    feature_overlap_iou: float = 0.3
    merge_iou: float = 0.0
    merge_extra_std_m: float = 0.0
    merge_team_cost: float = 0.2
    merge_memory_s: float = 1.0
    stature_gate_m: float = 0.0
    stature_weight: float = 0.0
    stature_min_gap: int = 1
    stature_min_samples: int = 10
    stature_window: int = 30

    def __post_init__(self) -> None:
        if self.space not in SPACES:
            raise InvalidArgumentError("space", self.space, ", ".join(SPACES))
        for name in ("alpha", "high_score", "low_score", "new_track_score", "low_min_iou", "ema",
                     "feature_overlap_iou", "merge_iou"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise InvalidArgumentError(name, v, "a number in [0, 1]")
        for name in ("motion_weight", "max_cost", "max_lost_s", "gate_chi2", "rink_accel_std",
                     "pixel_accel_std", "foot_rel_std", "foot_min_std_px", "team_mismatch_cost",
                     "overlap_inflation", "merge_extra_std_m", "merge_team_cost", "merge_memory_s",
                     "stature_gate_m", "stature_weight"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0")
        if self.low_score > self.high_score:
            raise InvalidArgumentError("low_score", self.low_score, f"≤ high_score ({self.high_score})")
        if not (isinstance(self.n_init, int) and self.n_init >= 1):
            raise InvalidArgumentError("n_init", self.n_init, "an integer ≥ 1")
        for name in ("stature_min_gap", "stature_min_samples", "stature_window"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise InvalidArgumentError(name, v, "an integer ≥ 1")


#: Named configurations compared in the benchmark.
PRESETS: dict[str, TrackerConfig] = {
    "ours": TrackerConfig(),
    # the published idea without rink space: IoU-assisted StrongSORT in pixels
    "iou_strongsort_pixel": TrackerConfig(space="pixel"),
    # appearance-dominated StrongSORT-style association in pixels (the published baseline)
    "strongsort_appearance": TrackerConfig(alpha=0.98, motion_weight=0.02, space="pixel",
                                           team_mismatch_cost=0.0, feature_overlap_iou=1.0),
}


def get_config(name: str) -> TrackerConfig:
    """A preset by name; an unknown name lists the valid ones."""
    if name not in PRESETS:
        raise InvalidArgumentError("tracker preset", name, ", ".join(sorted(PRESETS)))
    return PRESETS[name]


class BaseTracker(Protocol):
    """What every rinkflow tracker offers, so trackers are swappable in benchmarks and flows."""

    def update(self, detections: Detections, features: npt.NDArray[np.float32] | None = None,
               H: FloatArray | None = None) -> IntArray:
        """Consume one frame; return (N,) track id per input detection, −1 where none."""
        ...

    def reset(self) -> None:
        """Forget every track and restart ids (call between videos)."""
        ...


def _mahalanobis_sq_2d(d: FloatArray, S: FloatArray) -> FloatArray:
    """d (T, M, 2) residuals, S (T, M, 2, 2) covariances → (T, M) squared distances."""
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    det = a * c - b * b
    dx, dy = d[..., 0], d[..., 1]
    num = c * dx * dx - 2 * b * dx * dy + a * dy * dy
    ok = (det > 0) & np.isfinite(num)
    return np.divide(num, det, out=np.full_like(num, np.inf), where=ok)


class RinkTracker:
    """The rinkflow tracker (see module docstring). Ids start at 1 and are per instance."""

    def __init__(self, fps: float, config: TrackerConfig | None = None,
                 image_wh: tuple[int, int] | None = None) -> None:
        """``image_wh``: the frames' size, needed only by the stature terms (``stature_gate_m`` /
        ``stature_weight``; the principal point is the image centre)."""
        if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
            raise TrackingInputError("fps", "a positive frame rate", fps)
        self.fps = float(fps)
        self.config = config or TrackerConfig()
        dt = 1.0 / self.fps
        c = self.config
        self._F_rink, self._Q_rink = constant_velocity_model(2, dt, c.rink_accel_std)
        self._F_px, self._Q_px_unit = constant_velocity_model(4, dt, c.pixel_accel_std)
        self.max_lost = max(1, round(c.max_lost_s * self.fps))
        self.merge_memory = round(c.merge_memory_s * self.fps)
        self.image_wh = image_wh
        self.use_stature = image_wh is not None and (c.stature_gate_m > 0 or c.stature_weight > 0)
        self.reset()

    # ------------------------------------------------------------------ public API
    def reset(self) -> None:
        self.tracks: list[Track] = []
        self.frame = -1
        self._next_id = 1
        #: (N,) ids of the last frame's detections including tentative tracks (−1: none)
        self.last_assignment: IntArray = np.zeros(0, dtype=np.int64)
        #: (N,) mask of the last frame's detections that survived input cleaning
        self.last_valid: npt.NDArray[np.bool_] = np.zeros(0, dtype=bool)
        self.counters: Counter[str] = Counter()

    def update(self, detections: Detections, features: npt.NDArray[np.float32] | None = None,
               H: FloatArray | None = None) -> IntArray:
        """Consume one frame (call every frame, even with no detections).

        Args:
            detections: this frame's boxes; boxes with NaN/inf coordinates or scores, or with
                non-positive size, are dropped (counted in ``counters['invalid_boxes']``).
            features: (N, D) appearance rows aligned with ``detections`` or None; rows with
                non-finite values count as missing.
            H: (3, 3) image→rink homography, or None / NaN when the frame has none.

        Returns:
            (N,) int64 track id per input detection for confirmed tracks, −1 elsewhere.
        """
        self.frame += 1
        self.counters["frames"] += 1
        c = self.config
        n_in = len(detections)
        Hm = self._clean_homography(H)
        xyxy, score, valid = self._clean_boxes(detections)
        feats = self._clean_features(features, n_in, valid)
        roles = detections.role[valid] if n_in else np.zeros(0, dtype=str)
        teams = detections.team[valid] if n_in else np.zeros(0, dtype=str)
        if len(xyxy) == 0:
            self.counters["frames_without_detections"] += 1

        # 1. predict every live track
        for t in self.tracks:
            h = max(float(t.pixel_kf.mean[3]), 1.0)
            t.pixel_kf.predict(self._F_px, self._Q_px_unit * h * h)
            if t.rink_kf is not None:
                t.rink_kf.predict(self._F_rink, self._Q_rink)

        # 2. measurements of this frame
        foot = np.stack([(xyxy[:, 0] + xyxy[:, 2]) / 2, xyxy[:, 3]], axis=1) if len(xyxy) else np.zeros((0, 2))
        box_h = xyxy[:, 3] - xyxy[:, 1]
        overlapped = self._overlapped(xyxy)
        v_scale = 1.0 + c.overlap_inflation * self._behind(xyxy)
        use_rink = c.space == "rink" and Hm is not None
        rink_xy = rink_R = None
        if use_rink and Hm is not None and len(xyxy):
            p = np.c_[foot, np.ones(len(foot))] @ Hm.T
            with np.errstate(divide="ignore", invalid="ignore"):
                rink_xy = p[:, :2] / p[:, 2:3]
            rink_R = rink_measurement_cov(Hm, foot, box_h, c.foot_rel_std, c.foot_min_std_px, v_scale)
            bad = ~np.isfinite(rink_xy).all(axis=1) | ~np.isfinite(rink_R).all(axis=(1, 2))
            if bad.any():  # points on/above the horizon: treat as if no homography for them
                self.counters["feet_off_the_ice"] += int(bad.sum())
                rink_xy[bad] = np.nan
        H_inv: FloatArray | None = np.linalg.inv(Hm).astype(np.float64) if use_rink and Hm is not None else None
        stature: FloatArray | None = None
        if self.use_stature and Hm is not None and self.image_wh is not None and len(xyxy):
            cu = detections.contact_uv[valid] if detections.contact_uv is not None else None
            stature = stature_m(xyxy, cu, Hm, self.image_wh)

        high = np.flatnonzero(score >= c.high_score)
        low = np.flatnonzero((score >= c.low_score) & (score < c.high_score))
        assign = np.full(len(xyxy), -1, dtype=np.int64)
        matched_tracks: set[int] = set()

        pool = [i for i, t in enumerate(self.tracks) if t.state in (TrackState.CONFIRMED, TrackState.LOST)]
        tentative = [i for i, t in enumerate(self.tracks) if t.state == TrackState.TENTATIVE]
        pred_boxes = self._predicted_boxes(H_inv)

        ctx = (xyxy, foot, box_h, v_scale, feats, teams, rink_xy, rink_R, pred_boxes, stature)
        # stage 1: high-score detections ↔ confirmed + lost tracks
        m1, _, rest_high = self._match(pool, high, ctx, appearance=True, max_cost=c.max_cost)
        for ti, di in m1:
            assign[di] = ti
            matched_tracks.add(ti)
        # stage 2: low-score detections ↔ tracks still active in the previous frame
        active = [i for i in pool if i not in matched_tracks and self.tracks[i].state == TrackState.CONFIRMED]
        m2, _, _ = self._match(active, low, ctx, appearance=False, max_cost=2.0)
        for ti, di in m2:
            assign[di] = ti
            matched_tracks.add(ti)
        # merge-aware: one box for two bunched confirmed tracks goes to one, the other is hidden
        if c.merge_iou > 0:
            shared = self._resolve_merges(assign, matched_tracks, xyxy, teams, pred_boxes)
            if shared:
                overlapped = overlapped.copy()
                overlapped[shared] = 1.0  # no appearance update from a crop showing two people
        # stage 3: leftover high-score detections ↔ tentative tracks
        m3, _, rest_high = self._match(tentative, rest_high, ctx, appearance=True, max_cost=c.max_cost)
        for ti, di in m3:
            assign[di] = ti
            matched_tracks.add(ti)

        # 4. update matched tracks, age the others
        for dk in np.flatnonzero(assign >= 0).tolist():
            t = self.tracks[assign[dk]]
            self._update_track(t, dk, xyxy, foot, box_h, v_scale, feats, roles, teams, rink_xy, rink_R, overlapped)
            if stature is not None and np.isfinite(stature[dk]) and overlapped[dk] <= c.feature_overlap_iou:
                t.statures.append(float(stature[dk]))
                if len(t.statures) > c.stature_window:
                    del t.statures[0]
        for i, t in enumerate(self.tracks):
            if i not in matched_tracks:
                self._mark_missed(t)

        # 5. new tentative tracks from unmatched confident detections
        for di in rest_high:
            if score[di] < c.new_track_score:
                continue
            t = self._new_track(di, xyxy, foot, box_h, feats, roles, teams, rink_xy, rink_R)
            self.tracks.append(t)
            assign[di] = len(self.tracks) - 1

        # 6. results, then drop removed tracks
        all_ids = np.full(n_in, -1, dtype=np.int64)
        confirmed_ids = np.full(n_in, -1, dtype=np.int64)
        valid_idx = np.flatnonzero(valid)
        for dk in np.flatnonzero(assign >= 0).tolist():
            t = self.tracks[assign[dk]]
            all_ids[valid_idx[dk]] = t.track_id
            if t.state == TrackState.CONFIRMED:
                confirmed_ids[valid_idx[dk]] = t.track_id
        self.tracks = [t for t in self.tracks if t.state != TrackState.REMOVED]
        self.last_assignment = all_ids
        self.last_valid = valid
        return confirmed_ids

    def track(self, track_id: int) -> Track | None:
        """The live track with this id, if any."""
        for t in self.tracks:
            if t.track_id == track_id:
                return t
        return None

    # ------------------------------------------------------------------ input cleaning
    def _clean_homography(self, H: FloatArray | None) -> FloatArray | None:
        if H is None:
            self.counters["frames_without_homography"] += 1
            return None
        Hm = np.asarray(H, dtype=float)
        if Hm.shape != (3, 3):
            raise TrackingInputError("H", "a (3, 3) image→rink homography or None", Hm.shape,
                                     f"frame {self.frame}")
        if not np.isfinite(Hm).all() or abs(np.linalg.det(Hm)) < 1e-12:
            self.counters["frames_without_homography"] += 1
            return None
        return Hm

    def _clean_boxes(self, det: Detections) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        xyxy = det.xyxy.astype(float)
        score = det.score.astype(float)
        valid = (np.isfinite(xyxy).all(axis=1) & np.isfinite(score)
                 & (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1]))
        n_bad = int((~valid).sum())
        if n_bad:
            self.counters["invalid_boxes"] += n_bad
            log.info("frame %d: dropped %d invalid box(es) (NaN/inf or non-positive size)", self.frame, n_bad)
        return xyxy[valid], score[valid], valid

    def _clean_features(self, features: npt.NDArray[np.float32] | None, n: int,
                        valid: npt.NDArray[np.bool_]) -> FloatArray | None:
        if features is None:
            return None
        f = np.asarray(features, dtype=float)
        if f.ndim != 2 or len(f) != n:
            raise TrackingInputError("features", f"an ({n}, D) array aligned with the detections",
                                     f.shape, f"frame {self.frame}")
        f = f[valid]
        bad = ~np.isfinite(f).all(axis=1)
        if bad.any():
            self.counters["invalid_features"] += int(bad.sum())
            f = f.copy()
            f[bad] = np.nan
        return f

    # ------------------------------------------------------------------ association
    def _predicted_boxes(self, H_inv: FloatArray | None) -> FloatArray:
        """(T, 4) predicted boxes; the foot point comes from the rink filter when possible."""
        out = np.empty((len(self.tracks), 4))
        for i, t in enumerate(self.tracks):
            foot_uv = None
            if H_inv is not None and t.rink_kf is not None:
                x, y = t.rink_kf.mean[:2]
                p = H_inv @ np.array([x, y, 1.0])
                if p[2] != 0 and np.isfinite(p).all():
                    foot_uv = p[:2] / p[2]
            out[i] = t.predicted_box(foot_uv)
        return out

    def _match(self, track_idx: list[int], det_idx: npt.NDArray[np.intp], ctx: tuple, *,
               appearance: bool, max_cost: float) -> tuple[list[tuple[int, int]], list[int], npt.NDArray[np.intp]]:
        """Gated assignment of tracks (indices into self.tracks) to detections (indices)."""
        if len(track_idx) == 0 or len(det_idx) == 0:
            return [], list(track_idx), np.asarray(det_idx, dtype=np.intp)
        xyxy, foot, box_h, v_scale, feats, teams, rink_xy, rink_R, pred_boxes, stature = ctx
        c = self.config
        tracks = [self.tracks[i] for i in track_idx]
        iou = iou_matrix(pred_boxes[track_idx], xyxy[det_idx])
        d2 = self._motion_distance(tracks, det_idx, foot, box_h, v_scale, rink_xy, rink_R)
        gated = ~(d2 <= c.gate_chi2)
        if appearance:
            cost = (1.0 - c.alpha) * (1.0 - iou)
            if c.alpha > 0:
                cost = cost + c.alpha * self._appearance_cost(tracks, det_idx, feats)
            cost = cost + c.motion_weight * np.minimum(d2, c.gate_chi2) / c.gate_chi2
            if c.team_mismatch_cost > 0 or (c.merge_iou > 0 and c.merge_team_cost > 0):
                cost = cost + self._team_mismatch(tracks, teams[det_idx])
            if stature is not None:
                dst = self._stature_difference(tracks, stature[det_idx])
                if c.stature_weight > 0:
                    cost = cost + c.stature_weight * np.nan_to_num(dst, nan=0.0) / 0.1
                if c.stature_gate_m > 0:
                    gated |= dst > c.stature_gate_m
        else:  # low-score stage: no appearance (crops of occluded people), motion still counts
            cost = 1.0 - iou + c.motion_weight * np.minimum(d2, c.gate_chi2) / c.gate_chi2
            gated |= iou < c.low_min_iou
        cost = np.where(gated, INFEASIBLE, cost)
        matches, un_t, un_d = linear_assignment(cost, max_cost)
        pairs = [(track_idx[r], int(det_idx[k])) for r, k in matches]
        return pairs, [track_idx[r] for r in un_t], np.asarray(det_idx, dtype=np.intp)[un_d]

    def _motion_distance(self, tracks: list[Track], det_idx: npt.NDArray[np.intp], foot: FloatArray,
                         box_h: FloatArray, v_scale: FloatArray, rink_xy: FloatArray | None,
                         rink_R: FloatArray | None) -> FloatArray:
        """(T, M) squared Mahalanobis distances, in rink metres where possible, else pixels."""
        T, M = len(tracks), len(det_idx)
        d2 = np.full((T, M), np.inf)
        c = self.config
        rink_rows = [r for r, t in enumerate(tracks) if t.rink_kf is not None] if rink_xy is not None else []
        if rink_rows and rink_xy is not None and rink_R is not None:
            mean = np.stack([tracks[r].rink_kf.mean[:2] for r in rink_rows])  # type: ignore[union-attr]
            P = np.stack([tracks[r].rink_kf.position_cov for r in rink_rows])  # type: ignore[union-attr]
            resid = rink_xy[det_idx][None, :, :] - mean[:, None, :]
            S = P[:, None] + rink_R[det_idx][None]
            d2[rink_rows] = _mahalanobis_sq_2d(resid, S)
        px_rows = [r for r in range(T) if r not in set(rink_rows)]
        if px_rows:
            mean = np.stack([tracks[r].pixel_kf.mean[:2] for r in px_rows])
            P = np.stack([tracks[r].pixel_kf.position_cov[:2, :2] for r in px_rows])
            s2 = np.maximum(c.foot_rel_std * box_h[det_idx], c.foot_min_std_px) ** 2
            R = np.zeros((len(det_idx), 2, 2))
            R[:, 0, 0] = s2
            R[:, 1, 1] = s2 * np.square(v_scale[det_idx])
            resid = foot[det_idx][None, :, :] - mean[:, None, :]
            d2[px_rows] = _mahalanobis_sq_2d(resid, P[:, None] + R[None])
        # a NaN rink point (off the ice) stays at +inf: never gated in
        return np.where(np.isfinite(d2), d2, np.inf)

    def _appearance_cost(self, tracks: list[Track], det_idx: npt.NDArray[np.intp],
                         feats: FloatArray | None) -> FloatArray:
        """(T, M) cosine distances; 0.5 (neutral) where either side has no feature."""
        T, M = len(tracks), len(det_idx)
        out = np.full((T, M), 0.5)
        if feats is None:
            return out
        rows = [r for r, t in enumerate(tracks) if t.feature is not None]
        cols = np.flatnonzero(np.isfinite(feats[det_idx]).all(axis=1))
        if rows and len(cols):
            tf = np.stack([tracks[r].feature for r in rows])  # type: ignore[misc]
            out[np.ix_(np.asarray(rows, dtype=np.intp), cols)] = cosine_distance(tf, feats[det_idx][cols])
        return out

    def _stature_difference(self, tracks: list[Track], det_stature: FloatArray) -> FloatArray:
        """(T, M) |track stature − detection stature| for lost tracks (unmatched ≥
        ``stature_min_gap`` frames) with enough statures; NaN elsewhere (no term)."""
        c = self.config
        out = np.full((len(tracks), len(det_stature)), np.nan)
        for r, t in enumerate(tracks):
            if (t.state == TrackState.LOST and t.frames_since_update >= c.stature_min_gap
                    and len(t.statures) >= c.stature_min_samples):
                out[r] = np.abs(robust_mean(t.statures) - det_stature)
        return out

    def _team_mismatch(self, tracks: list[Track], det_teams: npt.NDArray[np.str_]) -> FloatArray:
        """(T, M) ``team_mismatch_cost`` where a track's settled team differs from a detection's
        team (``merge_team_cost`` for a track hidden in a recent merge), else 0."""
        c = self.config
        out = np.zeros((len(tracks), len(det_teams)))
        for r, t in enumerate(tracks):
            team = t.majority(t.team_votes, min_votes=3, min_share=0.8)
            if team is None:
                continue
            recent = c.merge_iou > 0 and t.merge_frame >= 0 and self.frame - t.merge_frame <= self.merge_memory
            w = c.merge_team_cost if recent else c.team_mismatch_cost
            out[r] = w * ((det_teams != team) & (det_teams != "unknown"))
        return out

    def _resolve_merges(self, assign: IntArray, matched: set[int], xyxy: FloatArray,
                        teams: npt.NDArray[np.str_], pred_boxes: FloatArray) -> list[int]:
        """Find shared boxes (see ``TrackerConfig.merge_iou``), give each to the track whose
        settled team agrees with the box, mark the other track hidden; mutates ``assign`` (N,)
        and ``matched``. Returns the indices of the shared detections."""
        c = self.config
        live = (TrackState.CONFIRMED, TrackState.LOST)
        cand = [i for i, t in enumerate(self.tracks)
                if i not in matched and t.state in live and t.frames_since_update < self.max_lost]
        dets = np.flatnonzero(assign >= 0)
        if not cand or len(dets) == 0:
            return []
        iou_cd = iou_matrix(pred_boxes[cand], xyxy[dets])
        shared: list[int] = []
        for r, tb in enumerate(cand):
            k = int(np.argmax(iou_cd[r]))
            di = int(dets[k])
            ta = int(assign[di])
            if iou_cd[r, k] < c.merge_iou or di in shared or self.tracks[ta].state not in live:
                continue
            if iou_matrix(pred_boxes[ta : ta + 1], pred_boxes[tb : tb + 1])[0, 0] < c.merge_iou:
                continue
            shared.append(di)
            self.counters["merge_shared_boxes"] += 1
            hidden = tb
            team = str(teams[di])
            if team in ("light", "dark"):
                a = self.tracks[ta].majority(self.tracks[ta].team_votes, min_votes=3, min_share=0.8)
                b = self.tracks[tb].majority(self.tracks[tb].team_votes, min_votes=3, min_share=0.8)
                if a is not None and b is not None and a != team and b == team:
                    assign[di] = tb
                    matched.discard(ta)
                    matched.add(tb)
                    hidden = ta
                    self.counters["merge_reassigned"] += 1
            h = self.tracks[hidden]
            h.merge_frame = self.frame
            if h.rink_kf is not None and c.merge_extra_std_m > 0:
                h.rink_kf.cov[:2, :2] += (c.merge_extra_std_m ** 2) * np.eye(2)
        return shared

    @staticmethod
    def _behind(xyxy: FloatArray) -> FloatArray:
        """(N,) the highest IoU of each detection with a detection whose bottom is lower in the
        image (nearer the camera, so possibly hiding this one's skates)."""
        if len(xyxy) < 2:
            return np.zeros(len(xyxy))
        iou = iou_matrix(xyxy, xyxy)
        nearer = xyxy[None, :, 3] > xyxy[:, None, 3]
        return np.where(nearer, iou, 0.0).max(axis=1)

    @staticmethod
    def _overlapped(xyxy: FloatArray) -> FloatArray:
        """(N,) the highest IoU of each detection with any other detection of the frame."""
        if len(xyxy) < 2:
            return np.zeros(len(xyxy))
        iou = iou_matrix(xyxy, xyxy)
        np.fill_diagonal(iou, 0.0)
        return iou.max(axis=1)

    # ------------------------------------------------------------------ track life
    def _pixel_measurement(self, di: int, xyxy: FloatArray, foot: FloatArray, box_h: FloatArray,
                           v_scale: float = 1.0) -> tuple[FloatArray, FloatArray]:
        c = self.config
        z = np.array([foot[di, 0], foot[di, 1], xyxy[di, 2] - xyxy[di, 0], box_h[di]])
        s = max(c.foot_rel_std * box_h[di], c.foot_min_std_px)
        vs = v_scale * v_scale
        return z, np.diag(np.array([1.0, vs, 1.0, vs]) * (s * s))

    def _new_track(self, di: int, xyxy: FloatArray, foot: FloatArray, box_h: FloatArray,
                   feats: FloatArray | None, roles: npt.NDArray[np.str_], teams: npt.NDArray[np.str_],
                   rink_xy: FloatArray | None, rink_R: FloatArray | None) -> Track:
        z, R = self._pixel_measurement(di, xyxy, foot, box_h)
        h = box_h[di]
        pixel_kf = ConstantVelocityKF(z, pos_std=np.sqrt(np.diag(R)), vel_std=2.0 * h)
        rink_kf = None
        if rink_xy is not None and rink_R is not None and np.isfinite(rink_xy[di]).all():
            rink_kf = self._new_rink_kf(rink_xy[di], rink_R[di])
        f = feats[di] if feats is not None and np.isfinite(feats[di]).all() else None
        t = Track(self._next_id, self.frame, pixel_kf, rink_kf, f, str(roles[di]), str(teams[di]))
        self._next_id += 1
        self.counters["tracks_started"] += 1
        if self.config.n_init <= 1:
            t.state = TrackState.CONFIRMED
        return t

    @staticmethod
    def _new_rink_kf(xy: FloatArray, R: FloatArray) -> ConstantVelocityKF:
        kf = ConstantVelocityKF(xy, pos_std=1.0, vel_std=4.0)
        kf.cov[:2, :2] = R + 1e-4 * np.eye(2)
        return kf

    def _update_track(self, t: Track, di: int, xyxy: FloatArray, foot: FloatArray, box_h: FloatArray,
                      v_scale: FloatArray, feats: FloatArray | None, roles: npt.NDArray[np.str_], teams: npt.NDArray[np.str_],
                      rink_xy: FloatArray | None, rink_R: FloatArray | None,
                      overlapped: FloatArray) -> None:
        c = self.config
        z, R = self._pixel_measurement(di, xyxy, foot, box_h, float(v_scale[di]))
        t.pixel_kf.update(z, R)
        if rink_xy is not None and rink_R is not None and np.isfinite(rink_xy[di]).all():
            if t.rink_kf is None:
                t.rink_kf = self._new_rink_kf(rink_xy[di], rink_R[di])
            else:
                t.rink_kf.update(rink_xy[di], rink_R[di])
        if feats is not None and np.isfinite(feats[di]).all() and overlapped[di] <= c.feature_overlap_iou:
            t.update_feature(feats[di], c.ema)
        t.role_votes[str(roles[di])] += 1
        t.team_votes[str(teams[di])] += 1
        t.hits += 1
        t.frames_since_update = 0
        t.last_frame = self.frame
        if t.state == TrackState.TENTATIVE and t.hits >= c.n_init:
            t.state = TrackState.CONFIRMED
        elif t.state == TrackState.LOST:
            t.state = TrackState.CONFIRMED
            self.counters["tracks_recovered"] += 1

    def _mark_missed(self, t: Track) -> None:
        t.frames_since_update += 1
        if t.state == TrackState.TENTATIVE:
            t.state = TrackState.REMOVED
        elif t.state == TrackState.CONFIRMED:
            t.state = TrackState.LOST
        if t.state == TrackState.LOST and t.frames_since_update > self.max_lost:
            t.state = TrackState.REMOVED
            self.counters["tracks_removed"] += 1
