"""Offline track splitting: cut a track where the evidence says its identity changed, so that
stitching (:mod:`tasks.tracking.stitching`) can re-link the pieces and a swap of two people
becomes two correct links instead of two wrong tracks.

Evidence, each optional (a threshold of 0 disables it; only the class change is on by default —
the others did not help on the tuning seeds, docs/benchmarks/tracking.md):

* **class change** — the per-row detector classes (``light``/``dark`` for players and goalies,
  ``referee`` for referees) change from one settled majority to another. Found by binary
  segmentation: the cut that most increases the categorical log-likelihood of the label
  sequence, kept when both sides have ≥ ``min_segment_rows`` labelled rows, different
  majorities, each side's majority class makes ≤ 1 − ``min_class_share`` of the other side,
  and the gain is ≥ ``min_class_llr`` nats; then both sides are searched again. Isolated class flips of the detector do not cut.
* **appearance jump** — the cosine distance between the mean feature of the
  ``appearance_window`` rows before and after a row is ≥ ``appearance_jump`` (and the largest
  of the track).
* **rink jump** — consecutive rows whose foot points lie further apart on the ice than
  ``rink_slack_m + rink_max_speed_mps · Δt`` (no skater moves that fast).
* **ambiguous gap** (round 9; on by default since 0.9.0 with the round-12 merge guard) — a track re-acquired after a gap of ≥
  ``gap_cut_frames`` frames while another track of the same settled class was within
  ``gap_cut_near_m`` of it (at the last row before the gap or the first row after it): the
  online re-association could have taken the teammate (docs/benchmarks/tracking.md, round 9),
  so the track is cut there and the identity across the gap is left to stitching.
  With ``gap_cut_merge_cover`` > 0 (round 12) a gap is *not* cut where the track's box at the
  last row before the gap, or at the first row after it, or its box interpolated across the gap
  on at least half of the gap's frames, lies inside another track's detected box (that share of
  its area covered): the player was hidden by a merge — at a contact, the very rows an impact
  needs — and :func:`link_merge_gaps` / the online re-association keep it.
  ``gap_cut_merge_other_class`` restricts that to a covering box of a *different* class — by
  its own detector class or its track's settled class (an opponent: a contact; a teammate's box
  can still hide a swap).

* **ambiguous encounter** (round 15; opt-in, ``encounter_cut_m`` 0 = off) — two tracks of the same
  settled class come within ``encounter_cut_m`` of each other with overlapping boxes: both are
  cut after their closest approach (:func:`encounter_cuts`), the continuous-tracking counterpart
  of the ambiguous gap; applied after :func:`link_merge_gaps`.

A track is cut into fragments at the union of the cuts; the first fragment keeps its
``track_id``, later fragments get new ids above every existing id.

Before cutting, :func:`swap_crossed_rows` repairs frames where two bunched tracks of different
settled classes hold each other's boxes (each box labelled the *other* track's class), and
:func:`reassign_shared_rows` repairs short take-overs at merges: a box that
another track *B* should have had (B has a gap of ≤ ``shared_max_gap`` frames there, B's
interpolated box overlaps it by IoU ≥ ``shared_iou``) and whose class is B's settled class but
not its own track's is moved to B; its own track then has a gap that interpolation fills.

After cutting, :func:`link_merge_gaps` re-joins a player's track across a short merge: when a
contact (or a close pass) puts two players behind one box, the occluded player's track ends
next to the box that covers both and a new track starts next to it a few frames later; the
new track is given the old one's id (``merge_link_frames``; the gap is then interpolated by
``track_game``), so the player keeps one track through the contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.errors import InvalidArgumentError
from tasks.tracking.errors import TrackingInputError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class SplitConfig:
    """Splitting parameters (defaults measured on oracle tuning seeds 1–9, docs/benchmarks/tracking.md).

    Attributes:
        min_segment_rows: labelled rows needed on each side of a class cut.
        min_class_share: a class cut needs each side's majority class to be ≤ 1 − this share
            of the other side's labelled rows.
        min_class_llr: minimum log-likelihood gain (nats) of a class cut; 0 disables class cuts.
        appearance_jump: cosine distance of the windowed mean features that cuts; 0 disables.
        appearance_window: rows on each side for the appearance test.
        rink_max_speed_mps / rink_slack_m: a jump between consecutive rows further than
            ``slack + speed · Δt`` cuts; ``rink_max_speed_mps`` 0 disables.
        shared_iou / shared_max_gap: see :func:`reassign_shared_rows`; ``shared_iou`` 0 disables.
        crossed_iou: see :func:`swap_crossed_rows`; 0 disables.
        merge_link_frames / merge_iou / merge_max_speed_mps / merge_slack_m: see
            :func:`link_merge_gaps`; ``merge_link_frames`` 0 disables.
        merge_app_max / merge_app_weight / merge_app_rows: appearance at a merge link (with
            ``features`` given to :func:`link_merge_gaps`, e.g. the re-ID embedding): the cosine
            distance of the mean feature of A's last and C's first ``merge_app_rows`` rows must
            be ≤ ``merge_app_max`` (0: no gate) and adds ``merge_app_weight`` × it to the link
            cost (0: none). Both 0 by default (round 8, docs/benchmarks/tracking.md).
        gap_cut_frames / gap_cut_near_m: ambiguous-gap cuts (module docstring);
            ``gap_cut_frames`` 0 disables. Defaults since 0.9.0 (docs/benchmarks/tracking.md
            "Round 13"): 5 frames, 2 m, jump 0.75 m, merge cover 0.5 by an opponent's box.
        gap_cut_min_jump_m: an ambiguous gap is cut only where the re-acquired foot point lies
            at least this far from the constant-velocity extrapolation of the track's last
            ≤ 10 rows before the gap (≥ 3 rows; fewer: cut); 0: no such condition.
        gap_cut_merge_cover / gap_cut_merge_other_class: no ambiguous-gap cut where the box
            before or after the gap is covered to this share of its area by another track's
            box of that frame, or the box interpolated across the gap on half its frames (module
            docstring; needs ``xyxy``); 0 disables.
        encounter_cut_m / encounter_cut_iou / encounter_cut_max_frames / encounter_cut_min_rows:
            ambiguous-encounter cuts (round 15, :func:`encounter_cuts`; opt-in,
            ``encounter_cut_m`` 0 disables): two tracks of the same settled class whose foot
            points come within ``encounter_cut_m`` metres on a frame where their boxes overlap
            by IoU ≥ ``encounter_cut_iou`` are both cut just after their closest approach
            (encounters longer than ``encounter_cut_max_frames`` frames are skating together
            and are not cut; a track is cut only with ≥ ``encounter_cut_min_rows`` rows on each
            side). Applied after :func:`link_merge_gaps`, so the pieces are left to stitching.
        encounter_keep_player: with encounter cuts (lead, round 15; opt-in), the pieces of one
            online track keep that track's player identity: ``track_game`` stitches the tracks
            as they were before the encounter cuts into ``player_id``, so the cuts give the
            velocity stage purer tracks (``track_id``) without letting the stitcher guess through
            an undecidable same-team encounter. Needs ``crossing`` off.
    """

    min_segment_rows: int = 6
    min_class_share: float = 0.8
    min_class_llr: float = 4.0
    appearance_jump: float = 0.0
    appearance_window: int = 8
    rink_max_speed_mps: float = 0.0
    rink_slack_m: float = 3.0
    shared_iou: float = 0.0
    shared_max_gap: int = 10
    crossed_iou: float = 0.0
    merge_link_frames: int = 15
    merge_iou: float = 0.05
    merge_max_speed_mps: float = 10.0
    merge_slack_m: float = 1.5
    merge_app_max: float = 0.0
    merge_app_weight: float = 0.0
    merge_app_rows: int = 10
    gap_cut_frames: int = 5
    gap_cut_near_m: float = 2.0
    gap_cut_min_jump_m: float = 0.75
    gap_cut_merge_cover: float = 0.5
    gap_cut_merge_other_class: bool = True
    encounter_cut_m: float = 0.0
    encounter_cut_iou: float = 0.1
    encounter_cut_max_frames: int = 45
    encounter_cut_min_rows: int = 5
    encounter_keep_player: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.merge_link_frames, int) and not isinstance(self.merge_link_frames, bool)
                and self.merge_link_frames >= 0):
            raise InvalidArgumentError("merge_link_frames", self.merge_link_frames, "an integer ≥ 0 (0 disables)")
        if not (isinstance(self.merge_iou, int | float) and 0.0 < self.merge_iou <= 1.0):
            raise InvalidArgumentError("merge_iou", self.merge_iou, "a number in (0, 1]")
        for name in ("merge_max_speed_mps", "merge_slack_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidArgumentError(name, v, "a finite number > 0")
        for name in ("shared_iou", "crossed_iou", "gap_cut_merge_cover"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise InvalidArgumentError(name, v, "a number in [0, 1]")
        for name in ("merge_app_max", "merge_app_weight"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0 (0 disables)")
        for name in ("encounter_cut_m",):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0 (0 disables)")
        if not (isinstance(self.encounter_cut_iou, int | float) and not isinstance(self.encounter_cut_iou, bool)
                and 0.0 <= self.encounter_cut_iou <= 1.0):
            raise InvalidArgumentError("encounter_cut_iou", self.encounter_cut_iou, "a number in [0, 1]")
        for name in ("min_segment_rows", "appearance_window", "shared_max_gap", "merge_app_rows"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise InvalidArgumentError(name, v, "an integer ≥ 1")
        if not isinstance(self.encounter_keep_player, bool):
            raise InvalidArgumentError("encounter_keep_player", self.encounter_keep_player, "True or False")
        for name in ("encounter_cut_max_frames", "encounter_cut_min_rows"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidArgumentError(name, v, "an integer ≥ 1")
        if not (isinstance(self.min_class_share, int | float) and 0.5 < self.min_class_share <= 1.0):
            raise InvalidArgumentError("min_class_share", self.min_class_share, "a number in (0.5, 1]")
        if not (isinstance(self.gap_cut_frames, int) and self.gap_cut_frames >= 0):
            raise InvalidArgumentError("gap_cut_frames", self.gap_cut_frames, "an integer ≥ 0 (0 disables)")
        for name in ("min_class_llr", "appearance_jump", "rink_max_speed_mps", "rink_slack_m", "gap_cut_near_m",
                     "gap_cut_min_jump_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0")


def identity_labels(roles: npt.ArrayLike, teams: npt.ArrayLike) -> npt.NDArray[np.str_]:
    """(N,) the per-row class that names a side: ``referee`` for referees, else the team
    (``light``/``dark``), ``""`` where the row carries none (team ``none``/``unknown``)."""
    r = np.asarray(roles, dtype=str)
    t = np.asarray(teams, dtype=str)
    out = np.where(np.isin(t, ["light", "dark"]), t, "")
    return np.where(r == "referee", "referee", out)


def class_cuts(labels: npt.ArrayLike, config: SplitConfig) -> list[int]:
    """Row positions (sorted) where a label sequence (N,) changes its settled class.

    ``""`` entries carry no label and are skipped. A returned position *k* means: rows ``< k``
    before the cut, rows ``≥ k`` after it (it is the first labelled row of the later side).
    """
    lab = np.asarray(labels, dtype=str)
    if config.min_class_llr <= 0:
        return []
    pos = np.flatnonzero(lab != "")
    if len(pos) < 2 * config.min_segment_rows:
        return []
    classes, codes = np.unique(lab[pos], return_inverse=True)
    if len(classes) < 2:
        return []
    onehot = np.eye(len(classes))[codes]
    cuts: list[int] = []
    _segment(onehot, 0, len(pos), config, cuts)
    return sorted(int(pos[k]) for k in cuts)


def _loglik(counts: FloatArray) -> FloatArray:
    """Multinomial log-likelihood at the MLE of count rows (..., C)."""
    n = counts.sum(axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(counts > 0, counts * np.log(counts / n), 0.0)
    return np.asarray(terms.sum(axis=-1))


def _segment(onehot: FloatArray, a: int, b: int, config: SplitConfig, out: list[int]) -> None:
    """Binary segmentation of onehot[a:b]; appends absolute cut indices to ``out``."""
    m = config.min_segment_rows
    if b - a < 2 * m:
        return
    c = np.cumsum(onehot[a:b], axis=0)
    total = c[-1]
    ks = np.arange(m, b - a - m + 1)
    left = c[ks - 1]
    right = total[None, :] - left
    nl, nr = ks.astype(float), (b - a - ks).astype(float)
    gain = _loglik(left) + _loglik(right) - float(_loglik(total[None, :])[0])
    ml, mr = left.argmax(axis=1), right.argmax(axis=1)
    rows = np.arange(len(ks))
    rare = 1.0 - config.min_class_share  # each side's majority is (nearly) absent on the other side
    ok = ((ml != mr) & (right[rows, ml] <= rare * nr) & (left[rows, mr] <= rare * nl)
          & (gain >= config.min_class_llr))
    if not ok.any():
        return
    best = int(ks[np.flatnonzero(ok)[np.argmax(gain[ok])]])
    out.append(a + best)
    _segment(onehot, a, a + best, config, out)
    _segment(onehot, a + best, b, config, out)


def appearance_cuts(features: FloatArray, config: SplitConfig) -> list[int]:
    """Row positions where the windowed mean appearance (N, D) jumps (see :class:`SplitConfig`).

    Rows with non-finite features are skipped; the largest jump above the threshold is cut,
    then both sides are searched again (binary segmentation).
    """
    if config.appearance_jump <= 0:
        return []
    F = np.asarray(features, dtype=float)
    pos = np.flatnonzero(np.isfinite(F).all(axis=1)) if F.ndim == 2 else np.zeros(0, dtype=np.int64)
    cuts: list[int] = []
    _appearance_segment(F[pos], 0, len(pos), config, cuts)
    return sorted(int(pos[k]) for k in cuts)


def _appearance_segment(F: FloatArray, a: int, b: int, config: SplitConfig, out: list[int]) -> None:
    w = config.appearance_window
    if b - a < 2 * w:
        return
    c = np.cumsum(np.vstack([np.zeros((1, F.shape[1])), F[a:b]]), axis=0)
    ks = np.arange(w, b - a - w + 1)
    before = c[ks] - c[ks - w]
    after = c[ks + w] - c[ks]
    nb = np.maximum(np.linalg.norm(before, axis=1), 1e-12)
    na = np.maximum(np.linalg.norm(after, axis=1), 1e-12)
    dist = 1.0 - (before * after).sum(axis=1) / (nb * na)
    k = int(np.argmax(dist))
    if dist[k] < config.appearance_jump:
        return
    best = int(ks[k])
    out.append(a + best)
    _appearance_segment(F, a, a + best, config, out)
    _appearance_segment(F, a + best, b, config, out)


def rink_cuts(frames: IntArray, rink_xy: FloatArray, fps: float, config: SplitConfig) -> list[int]:
    """Row positions k where the foot point jumps from row k−1 to row k faster than a skater can
    move (rows sorted by frame; rows without a rink position are skipped)."""
    if config.rink_max_speed_mps <= 0:
        return []
    xy = np.asarray(rink_xy, dtype=float)
    pos = np.flatnonzero(np.isfinite(xy).all(axis=1))
    if len(pos) < 2:
        return []
    d = np.linalg.norm(np.diff(xy[pos], axis=0), axis=1)
    dt = np.diff(np.asarray(frames)[pos]) / fps
    bad = d > config.rink_slack_m + config.rink_max_speed_mps * dt
    return sorted(int(pos[i + 1]) for i in np.flatnonzero(bad))


def gap_cuts(track_ids: IntArray, frames: IntArray, rink_xy: FloatArray, labels: npt.NDArray[np.str_],
             config: SplitConfig, xyxy: FloatArray | None = None) -> dict[int, list[int]]:
    """Per track id, row positions k (its rows sorted by frame) that start after a gap of ≥
    ``gap_cut_frames`` frames while another track of the same settled class had a row within
    ``gap_cut_near_m`` of this track's row k−1 (on that frame) or row k (on that frame) — unless
    (``gap_cut_merge_cover`` > 0 and ``xyxy`` given) row k−1's or row k's box, or the box
    interpolated between them on at least half of the gap's frames, is covered to that share of
    its area by another track's box of its frame (with ``gap_cut_merge_other_class``, a box of
    a different class by its own detector class or its track's settled class): a merge, not an
    ambiguous re-acquisition."""
    out: dict[int, list[int]] = {}
    if config.gap_cut_frames <= 0 or len(track_ids) == 0:
        return out
    xy = np.asarray(rink_xy, dtype=float)
    settled = _settled_by_track(track_ids, labels, config.min_class_share)
    by_frame: dict[int, npt.NDArray[np.intp]] = {}
    ok = np.isfinite(xy).all(axis=1)
    order = np.argsort(frames, kind="stable")
    _, first = np.unique(frames[order], return_index=True)
    rows_by_frame: dict[int, npt.NDArray[np.intp]] = {}  # every row of the frame (the merge guard)
    for rows in np.split(order, first[1:]):
        rows_by_frame[int(frames[rows[0]])] = rows
        rows = rows[ok[rows]]
        if len(rows):
            by_frame[int(frames[rows[0]])] = rows

    def near(row: int, t: int, cls: str) -> bool:
        others = by_frame.get(int(frames[row]))
        if others is None or not ok[row]:
            return False
        sel = others[(track_ids[others] != t)]
        sel = sel[[settled.get(int(track_ids[o]), "") == cls for o in sel]]
        return bool(len(sel)) and float(np.min(np.linalg.norm(xy[sel] - xy[row], axis=1))) <= config.gap_cut_near_m

    boxes = None if xyxy is None or config.gap_cut_merge_cover <= 0 else np.asarray(xyxy, dtype=float)

    def covered_box(frame: int, a: FloatArray, t: int, cls: str) -> bool:
        others = rows_by_frame.get(frame)
        if boxes is None or others is None:
            return False
        others = others[track_ids[others] != t]
        if config.gap_cut_merge_other_class:
            # an opponent by the covering row's own detector class or its track's settled one
            # (an online track that holds a merged box is often not settled on its player)
            others = others[[str(labels[o]) not in ("", cls) or settled.get(int(track_ids[o]), "") not in ("", cls)
                             for o in others]]
        if not len(others):
            return False
        area = max(float((a[2] - a[0]) * (a[3] - a[1])), 1e-9)
        b = boxes[others]
        iw = np.clip(np.minimum(b[:, 2], a[2]) - np.maximum(b[:, 0], a[0]), 0, None)
        ih = np.clip(np.minimum(b[:, 3], a[3]) - np.maximum(b[:, 1], a[1]), 0, None)
        return bool(np.max(iw * ih) / area >= config.gap_cut_merge_cover)

    def merged(r0: int, r1: int, t: int, cls: str) -> bool:
        """The box before (r0) or after (r1) the gap is covered, or the box interpolated between
        them is covered on at least half of the gap's frames (the player hidden in a merge)."""
        if boxes is None:
            return False
        if covered_box(int(frames[r0]), boxes[r0], t, cls) or covered_box(int(frames[r1]), boxes[r1], t, cls):
            return True
        e, s = int(frames[r0]), int(frames[r1])
        hits = sum(covered_box(f, boxes[r0] + (boxes[r1] - boxes[r0]) * (f - e) / (s - e), t, cls)
                   for f in range(e + 1, s))
        return 2 * hits >= s - e - 1

    def jumped(rows: npt.NDArray[np.intp], k: int) -> bool:
        if config.gap_cut_min_jump_m <= 0:
            return True
        prev = rows[max(0, k - 10):k]
        prev = prev[ok[prev]]
        if len(prev) < 3 or not ok[rows[k]]:
            return True
        tt = frames[prev].astype(float)
        A = np.c_[np.ones(len(tt)), tt - tt[-1]]
        coef, *_ = np.linalg.lstsq(A, xy[prev], rcond=None)
        pred = coef[0] + coef[1] * float(frames[rows[k]] - tt[-1])
        return float(np.linalg.norm(xy[rows[k]] - pred)) >= config.gap_cut_min_jump_m

    order = np.lexsort((frames, track_ids))
    bounds = np.flatnonzero(np.diff(track_ids[order])) + 1
    for rows in np.split(order, bounds):
        if len(rows) < 2:
            continue
        t = int(track_ids[rows[0]])
        cls = settled.get(t, "")
        if not cls:
            continue
        gaps = np.flatnonzero(np.diff(frames[rows]) >= config.gap_cut_frames + 1) + 1
        ks = [int(k) for k in gaps if (near(int(rows[k - 1]), t, cls) or near(int(rows[k]), t, cls))
              and jumped(rows, int(k))
              and not merged(int(rows[k - 1]), int(rows[k]), t, cls)]
        if ks:
            out[t] = ks
    return out


def settled_class(labels: npt.ArrayLike, min_share: float) -> str:
    """The majority of the non-empty labels (N,) if it has ≥ ``min_share`` of them, else ``""``."""
    lab = np.asarray(labels, dtype=str)
    lab = lab[lab != ""]
    if len(lab) == 0:
        return ""
    values, counts = np.unique(lab, return_counts=True)
    k = int(np.argmax(counts))
    return str(values[k]) if counts[k] >= min_share * len(lab) else ""


def _settled_by_track(track_ids: IntArray, labels: npt.NDArray[np.str_], min_share: float) -> dict[int, str]:
    return {int(t): settled_class(labels[track_ids == t], min_share) for t in np.unique(track_ids)}


def swap_crossed_rows(track_ids: IntArray, frames: IntArray, xyxy: FloatArray, labels: npt.NDArray[np.str_],
                      config: SplitConfig) -> tuple[IntArray, int]:
    """Swap the ids of two rows of one frame that hold each other's person.

    Rows *a* (track A) and *b* (track B) of the same frame are swapped when A and B have
    different settled classes (at ``min_class_share``), *a* is labelled B's class, *b* A's, and
    the two boxes overlap by IoU ≥ ``crossed_iou`` (the pair is bunched). Independent class
    flips of both boxes in one frame are rare; a crossed pair is what a swap at a merge leaves.

    Args:
        track_ids, frames: (N,) per row; xyxy: (N, 4) boxes; labels: (N,) from :func:`identity_labels`.

    Returns:
        ((N,) track ids after the swaps, number of pairs swapped).
    """
    from tasks.tracking.matching import iou_matrix

    out = track_ids.copy()
    if config.crossed_iou <= 0 or len(out) == 0:
        return out, 0
    settled = _settled_by_track(track_ids, labels, config.min_class_share)
    own = np.array([settled[int(t)] for t in track_ids], dtype=object)
    # rows labelled with a settled class that is not their own track's
    off = np.flatnonzero((own != "") & (labels != "") & (labels != own))
    swaps = 0
    for f in np.unique(frames[off]).tolist():
        rows = off[frames[off] == f]
        if len(rows) < 2:
            continue
        iou = iou_matrix(xyxy[rows], xyxy[rows])
        used: set[int] = set()
        for i, j in zip(*np.nonzero(np.triu(iou >= config.crossed_iou, k=1)), strict=True):
            a, b = int(rows[i]), int(rows[j])
            if a in used or b in used or track_ids[a] == track_ids[b]:
                continue
            if labels[a] == own[b] and labels[b] == own[a]:
                out[a], out[b] = track_ids[b], track_ids[a]
                used.update((a, b))
                swaps += 1
    return out, swaps


def reassign_shared_rows(track_ids: IntArray, frames: IntArray, xyxy: FloatArray, labels: npt.NDArray[np.str_],
                         config: SplitConfig) -> tuple[IntArray, int]:
    """Move boxes taken by the wrong track at a merge back to the track that lost them.

    For every gap of ≤ ``shared_max_gap`` frames in a track *B*, each missing frame's box of *B*
    is interpolated linearly from the rows around the gap; a row of another track *A* in that
    frame is moved to *B* when its box overlaps the interpolated one by IoU ≥ ``shared_iou``,
    its label is B's settled class and differs from A's settled class (at ``min_class_share``).

    Args:
        track_ids, frames: (N,) per row; xyxy: (N, 4) boxes; labels: (N,) from :func:`identity_labels`.

    Returns:
        ((N,) track ids after the moves, number of rows moved).
    """
    from tasks.tracking.matching import iou_matrix

    out = track_ids.copy()
    if config.shared_iou <= 0 or len(out) == 0:
        return out, 0
    order = np.lexsort((frames, track_ids))
    bounds = np.flatnonzero(np.diff(track_ids[order])) + 1
    groups = np.split(order, bounds)
    settled = _settled_by_track(track_ids, labels, config.min_class_share)
    by_frame: dict[int, npt.NDArray[np.intp]] = {}
    uniq, inv = np.unique(frames, return_inverse=True)
    for k, f in enumerate(uniq.tolist()):
        by_frame[int(f)] = np.flatnonzero(inv == k)
    moved = 0
    for g in groups:
        if len(g) < 2:
            continue
        b = int(track_ids[g[0]])
        cls_b = settled[b]
        if cls_b == "":
            continue
        fr = frames[g]
        for j in np.flatnonzero((np.diff(fr) > 1) & (np.diff(fr) <= config.shared_max_gap + 1)).tolist():
            f0, f1 = int(fr[j]), int(fr[j + 1])
            for f in range(f0 + 1, f1):
                rows = by_frame.get(f)
                if rows is None:
                    continue
                w = (f - f0) / (f1 - f0)
                box = (1 - w) * xyxy[g[j]] + w * xyxy[g[j + 1]]
                cand = rows[(labels[rows] == cls_b) & (out[rows] != b)]
                cand = cand[[settled[int(track_ids[r])] not in ("", cls_b) for r in cand]] if len(cand) else cand
                if len(cand) == 0:
                    continue
                iou = iou_matrix(box[None, :], xyxy[cand])[0]
                k = int(np.argmax(iou))
                if iou[k] >= config.shared_iou and track_ids[cand[k]] == out[cand[k]]:
                    out[cand[k]] = b
                    moved += 1
    return out, moved


def split_tracks(track_ids: npt.ArrayLike, frames: npt.ArrayLike, roles: npt.ArrayLike, teams: npt.ArrayLike,
                 features: FloatArray | None, rink_xy: FloatArray | None, fps: float,
                 config: SplitConfig | None = None, xyxy: FloatArray | None = None,
                 link_features: FloatArray | None = None,
                 ) -> tuple[IntArray, list[tuple[int, int, str]]]:
    """Cut tracks where their identity changed.

    Args:
        track_ids, frames, roles, teams: (N,) per detection row of the tracks table (one row
            per track and frame).
        features: (N, D) appearance per row (NaN rows: none) or None.
        rink_xy: (N, 2) foot point in rink metres per row (NaN: none) or None.
        fps: frame rate.
        xyxy: (N, 4) boxes per row, or None (then no :func:`reassign_shared_rows`).
        link_features: (N, D) features :func:`link_merge_gaps` compares (``merge_app_*``), or
            None (no appearance at merge links).

    Returns:
        ``(new_ids, cuts)``: (N,) int64 track id per row after splitting, and one
        ``(old_track_id, first_frame_of_new_fragment, reason)`` per cut, reason one of
        ``class``, ``appearance``, ``rink``, plus one ``(new_track_id, -1, "shared")`` per
        row moved by :func:`reassign_shared_rows` and ``(new_track_id, frame, "crossed")`` per
        row swapped by :func:`swap_crossed_rows`.
    """
    config = config or SplitConfig()
    tid = np.asarray(track_ids, dtype=np.int64)
    fr = np.asarray(frames, dtype=np.int64)
    n = len(tid)
    if len(fr) != n:
        raise TrackingInputError("frames", f"({n},) aligned with track_ids", fr.shape)
    if not (math.isfinite(fps) and fps > 0):
        raise TrackingInputError("fps", "a positive frame rate", fps)
    for name, arr in (("features", features), ("rink_xy", rink_xy)):
        if arr is not None and len(arr) != n:
            raise TrackingInputError(name, f"{n} rows aligned with track_ids", len(arr))
    labels = identity_labels(roles, teams)
    if len(labels) != n:
        raise TrackingInputError("roles/teams", f"({n},) aligned with track_ids", labels.shape)
    cuts: list[tuple[int, int, str]] = []
    if xyxy is not None:
        boxes = np.asarray(xyxy, dtype=float)
        if boxes.shape != (n, 4):
            raise TrackingInputError("xyxy", f"({n}, 4) boxes aligned with track_ids", boxes.shape)
        swapped, _ = swap_crossed_rows(tid, fr, boxes, labels, config)
        cuts += [(int(t), int(f), "crossed") for t, f in zip(swapped[swapped != tid], fr[swapped != tid], strict=True)]
        tid = swapped
        moved_ids, _ = reassign_shared_rows(tid, fr, boxes, labels, config)
        cuts += [(int(t), -1, "shared") for t in moved_ids[moved_ids != tid]]
        tid = moved_ids
    new_ids = tid.copy()
    next_id = int(tid.max()) + 1 if n else 1
    gcuts = (gap_cuts(tid, fr, np.asarray(rink_xy, dtype=float), labels, config,
                      None if xyxy is None else np.asarray(xyxy, dtype=float))
             if rink_xy is not None else {})
    order = np.lexsort((fr, tid))
    bounds = np.flatnonzero(np.diff(tid[order])) + 1
    for rows in np.split(order, bounds):
        if len(rows) == 0:
            continue
        found: dict[int, str] = {}
        for k in class_cuts(labels[rows], config):
            found.setdefault(k, "class")
        if features is not None:
            for k in appearance_cuts(np.asarray(features, dtype=float)[rows], config):
                found.setdefault(k, "appearance")
        if rink_xy is not None:
            for k in rink_cuts(fr[rows], np.asarray(rink_xy, dtype=float)[rows], fps, config):
                found.setdefault(k, "rink")
        for k in gcuts.get(int(tid[rows[0]]), []):
            found.setdefault(k, "gap")
        if not found:
            continue
        old = int(tid[rows[0]])
        for k in sorted(found):
            new_ids[rows[k:]] = next_id
            cuts.append((old, int(fr[rows[k]]), found[k]))
            next_id += 1
    if xyxy is not None and config.merge_link_frames > 0:
        new_ids, _ = link_merge_gaps(new_ids, fr, np.asarray(xyxy, dtype=float), labels, rink_xy, fps, config,
                                     link_features)
    if config.encounter_cut_m > 0 and rink_xy is not None:
        ecuts = encounter_cuts(new_ids, fr, np.asarray(rink_xy, dtype=float), labels, config,
                               None if xyxy is None else np.asarray(xyxy, dtype=float))
        next_id = int(new_ids.max()) + 1 if n else 1
        for t, ks in sorted(ecuts.items()):
            rows = np.flatnonzero(new_ids == t)
            rows = rows[np.argsort(fr[rows], kind="stable")]
            for k in sorted(ks):
                new_ids[rows[k:]] = next_id
                cuts.append((t, int(fr[rows[k]]), "encounter"))
                next_id += 1
    return new_ids, cuts


def encounter_cuts(track_ids: IntArray, frames: IntArray, rink_xy: FloatArray, labels: npt.NDArray[np.str_],
                   config: SplitConfig, xyxy: FloatArray | None = None) -> dict[int, list[int]]:
    """Per track id, row positions k (its rows sorted by frame) just after an ambiguous
    same-class encounter (round 15; ``encounter_cut_m`` 0 disables).

    An encounter of tracks A and B (the same non-empty settled class at ``min_class_share``) is
    a run of frames on which both have a row with a rink position, their foot points lie within
    ``encounter_cut_m`` metres and (with ``xyxy``) their boxes overlap by IoU ≥
    ``encounter_cut_iou``; runs ≤ 3 frames apart join. The online tracker may have swapped the
    two there, and no offline cue tells a swap from a bounce or a pass (docs/benchmarks/
    tracking.md, rounds 7–9), so both tracks are cut at their first row after the closest
    approach and identity across it is left to stitching. Runs spanning more than
    ``encounter_cut_max_frames`` frames (skating together) are not cut; a track is cut only where
    it keeps ≥ ``encounter_cut_min_rows`` rows on each side.
    """
    from tasks.tracking.matching import iou_matrix

    out: dict[int, list[int]] = {}
    if config.encounter_cut_m <= 0 or len(track_ids) == 0:
        return out
    tid = np.asarray(track_ids, dtype=np.int64)
    fr = np.asarray(frames, dtype=np.int64)
    xy = np.asarray(rink_xy, dtype=float)
    boxes = None if xyxy is None else np.asarray(xyxy, dtype=float)
    settled = _settled_by_track(tid, labels, config.min_class_share)
    ok = np.isfinite(xy).all(axis=1) & np.array([settled.get(int(t), "") != "" for t in tid], dtype=bool)
    rows_ok = np.flatnonzero(ok)
    order = rows_ok[np.argsort(fr[rows_ok], kind="stable")]
    _, first = np.unique(fr[order], return_index=True)
    close: dict[tuple[int, int], list[tuple[int, float]]] = {}
    for rows in np.split(order, first[1:]) if len(order) else []:
        if len(rows) < 2:
            continue
        cls = np.array([settled[int(t)] for t in tid[rows]])
        d = np.linalg.norm(xy[rows][:, None, :] - xy[rows][None, :, :], axis=2)
        hit = (d <= config.encounter_cut_m) & (cls[:, None] == cls[None, :])
        if boxes is not None:
            hit &= iou_matrix(boxes[rows], boxes[rows]) >= config.encounter_cut_iou
        for i, j in zip(*np.nonzero(np.triu(hit, k=1)), strict=True):
            a, b = int(tid[rows[i]]), int(tid[rows[j]])
            if a == b:
                continue
            key = (a, b) if a < b else (b, a)
            close.setdefault(key, []).append((int(fr[rows[i]]), float(d[i, j])))
    track_frames = {int(t): np.sort(fr[tid == t]) for t in np.unique(tid)}
    for (a, b), hits in close.items():
        hits.sort()
        f_arr = np.array([h[0] for h in hits])
        d_arr = np.array([h[1] for h in hits])
        for run in np.split(np.arange(len(hits)), np.flatnonzero(np.diff(f_arr) > 3) + 1):
            if f_arr[run[-1]] - f_arr[run[0]] + 1 > config.encounter_cut_max_frames:
                continue
            f_min = int(f_arr[run[int(np.argmin(d_arr[run]))]])
            for t in (a, b):
                tf = track_frames[t]
                k = int(np.searchsorted(tf, f_min, side="right"))
                if k >= config.encounter_cut_min_rows and len(tf) - k >= config.encounter_cut_min_rows:
                    out.setdefault(t, [])
                    if k not in out[t]:
                        out[t].append(k)
    return {t: sorted(ks) for t, ks in out.items()}


def link_merge_gaps(track_ids: npt.ArrayLike, frames: npt.ArrayLike, xyxy: FloatArray, labels: npt.ArrayLike,
                    rink_xy: FloatArray | None, fps: float, config: SplitConfig | None = None,
                    features: FloatArray | None = None,
                    ) -> tuple[IntArray, list[tuple[int, int, int]]]:
    """Give a track that starts just after a merge the id of the track the merge interrupted.

    A track *A* is interrupted at frame ``e`` when its next row is more than
    ``merge_link_frames`` + 1 frames later, or it has none. A link *A@e → C* is allowed when
    C's first frame ``s`` is 1 … ``merge_link_frames`` + 1 frames after ``e``, the settled
    classes (at ``min_class_share``) of A and C are equal and non-empty, a third track *B*
    (the box covering both players) has a row at ``e`` overlapping A's box (IoU ≥
    ``merge_iou``) and a row at ``s`` — or its own last row, if it ends in the gap —
    overlapping C's first box (IoU ≥ ``merge_iou``), and, where both ends have rink positions,
    the jump is ≤ ``merge_slack_m + merge_max_speed_mps · (s − e) / fps``. Each interruption
    links to at most one C and each C to one interruption (Hungarian on the gap's share of
    the allowed gap plus the jump in units of ``merge_slack_m``). A link gives C's rows A's
    id; A's rows after ``e`` (a later, separate association of A's id) get a new id. Links
    apply in frame order, so chains (A → C → D) keep A's id.

    Args:
        track_ids, frames: (N,) per row; xyxy: (N, 4) boxes; labels: (N,) from
            :func:`identity_labels`; rink_xy: (N, 2) foot points (NaN: none) or None;
            features: (N, D) L2-normalised appearance rows (NaN: none) for the
            ``merge_app_*`` gate and cost, or None.

    Returns:
        ((N,) track ids after linking, one ``(A, C, missing frames between them)`` per link, by
        input ids).
    """
    from tasks.tracking.matching import INFEASIBLE, iou_matrix, linear_assignment

    config = config or SplitConfig()
    tid = np.asarray(track_ids, dtype=np.int64)
    fr = np.asarray(frames, dtype=np.int64)
    lab = np.asarray(labels, dtype=str)
    boxes = np.asarray(xyxy, dtype=float)
    n = len(tid)
    if len(fr) != n or boxes.shape != (n, 4) or len(lab) != n:
        raise TrackingInputError("frames/xyxy/labels", f"({n},), ({n}, 4), ({n},) aligned with track_ids",
                                 (fr.shape, boxes.shape, lab.shape))
    xy = np.full((n, 2), np.nan) if rink_xy is None else np.asarray(rink_xy, dtype=float)
    if xy.shape != (n, 2):
        raise TrackingInputError("rink_xy", f"({n}, 2)", xy.shape)
    out = tid.copy()
    if config.merge_link_frames <= 0 or n == 0:
        return out, []
    max_gap = config.merge_link_frames + 1
    order = np.lexsort((fr, tid))
    groups = np.split(order, np.flatnonzero(np.diff(tid[order])) + 1)
    settled = {int(tid[g[0]]): settled_class(lab[g], config.min_class_share) for g in groups}
    # interruptions (row of A's last box before a long gap or its end) and track starts
    ends = np.array([int(g[k]) for g in groups
                     for k in np.flatnonzero(np.diff(fr[g], append=np.iinfo(np.int64).max) > max_gap).tolist()],
                    dtype=np.int64)
    starts = np.array([int(g[0]) for g in groups], dtype=np.int64)
    # rows per frame (ascending row order within a frame), O(N log N): one stable sort by frame
    by_frame = np.argsort(fr, kind="stable")
    uniq, first = np.unique(fr[by_frame], return_index=True)
    rows_at: dict[int, npt.NDArray[np.intp]] = dict(zip(uniq.tolist(), np.split(by_frame, first[1:]), strict=True))
    end_of = {int(tid[g[0]]): int(fr[g[-1]]) for g in groups}
    row_of = {(int(t), int(f)): r for r, (t, f) in enumerate(zip(tid.tolist(), fr.tolist(), strict=True))}
    start_fr = fr[starts]
    use_app = features is not None and (config.merge_app_max > 0 or config.merge_app_weight > 0)
    feats = np.asarray(features, dtype=float) if use_app and features is not None else None
    if feats is not None and feats.shape[0] != n:
        raise TrackingInputError("features", f"{n} rows aligned with track_ids", feats.shape)
    pos_in_group = {int(tid[g[0]]): g for g in groups}

    def side_mean(r: int, before: bool) -> FloatArray | None:
        """Mean feature of the ≤ merge_app_rows rows of r's track ending (before) / starting at r."""
        assert feats is not None
        g = pos_in_group[int(tid[r])]
        k = int(np.flatnonzero(g == r)[0])
        rows = g[max(0, k - config.merge_app_rows + 1) : k + 1] if before else g[k : k + config.merge_app_rows]
        fe = feats[rows]
        fe = fe[np.isfinite(fe).all(axis=1)]
        if len(fe) == 0:
            return None
        v = fe.mean(axis=0)
        return np.asarray(v / max(float(np.linalg.norm(v)), 1e-12), dtype=float)

    cost = np.full((len(ends), len(starts)), INFEASIBLE)
    for i, ra in enumerate(ends.tolist()):
        a, ea = int(tid[ra]), int(fr[ra])
        if settled[a] == "":
            continue
        others = rows_at[ea][tid[rows_at[ea]] != a]
        if len(others) == 0:
            continue
        ov = iou_matrix(boxes[ra][None, :], boxes[others])[0]
        witnesses = {int(tid[r]) for r in others[ov >= config.merge_iou]}
        for j in np.flatnonzero((start_fr > ea) & (start_fr <= ea + max_gap)).tolist():
            rc = int(starts[j])
            c, sc = int(tid[rc]), int(fr[rc])
            if c == a or settled[c] != settled[a]:
                continue
            ok = False
            for b in witnesses - {c}:
                rb = row_of.get((b, sc))
                if rb is None and ea <= end_of[b] < sc:
                    rb = row_of.get((b, end_of[b]))
                if rb is not None and iou_matrix(boxes[rb][None, :], boxes[rc][None, :])[0, 0] >= config.merge_iou:
                    ok = True
                    break
            if not ok:
                continue
            jump = float(np.linalg.norm(xy[rc] - xy[ra]))
            if not math.isfinite(jump):
                jump = config.merge_slack_m
            elif jump > config.merge_slack_m + config.merge_max_speed_mps * (sc - ea) / fps:
                continue
            app = 0.0
            if feats is not None:
                ma, mc = side_mean(ra, True), side_mean(rc, False)
                if ma is not None and mc is not None:
                    app = 1.0 - float(ma @ mc)
                    if config.merge_app_max > 0 and app > config.merge_app_max:
                        continue
            cost[i, j] = (sc - ea) / max_gap + jump / config.merge_slack_m + config.merge_app_weight * app
    matches, _, _ = linear_assignment(cost, INFEASIBLE / 2)
    next_id = int(tid.max()) + 1
    links: list[tuple[int, int, int]] = []
    for i, j in sorted(matches.tolist(), key=lambda m: int(fr[ends[m[0]]])):
        ra, rc = int(ends[i]), int(starts[j])
        a, c = int(out[ra]), int(out[rc])
        if a == c:
            continue
        later = (out == a) & (fr > fr[ra])
        if later.any():
            out[later] = next_id
            next_id += 1
        out[out == c] = a
        links.append((int(tid[ra]), int(tid[rc]), int(fr[rc] - fr[ra]) - 1))
    return out, links
