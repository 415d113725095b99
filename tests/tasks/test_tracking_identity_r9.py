"""Round 9 identity options (both off by default): the tracker's stature gate at the
re-association of lost tracks, and ambiguous-gap cuts in the offline splitting."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError
from tasks.synth.camera import Camera
from tasks.tracking import RinkTracker, TrackerConfig
from tasks.tracking.splitting import SplitConfig, gap_cuts, identity_labels, split_tracks

#: the gap cuts without the round-12 guards (the defaults since 0.9.0 include them)
PLAIN = {"gap_cut_min_jump_m": 0.0, "gap_cut_merge_cover": 0.0, "gap_cut_merge_other_class": False}


def _cfg(**kw: object) -> SplitConfig:
    return SplitConfig(**{**PLAIN, **kw})  # type: ignore[arg-type]

CAM = Camera(0.0, -23.0, 9.0, 0.0, 0.36, 900.0, 640, 360)
WH = (640, 360)
H = CAM.image_to_rink()


def _box(x_m: float, y_m: float, height_m: float) -> list[float]:
    foot, _ = CAM.project([[x_m, y_m, 0.0]])
    head, _ = CAM.project([[x_m, y_m, height_m]])
    h = foot[0, 1] - head[0, 1]
    return [foot[0, 0] - 0.21 * h, head[0, 1], foot[0, 0] + 0.21 * h, foot[0, 1]]


def _dets(boxes: list[list[float]]) -> Detections:
    if not boxes:
        return Detections.empty()
    return Detections.from_names(np.array(boxes), [0.9] * len(boxes), ["player_light"] * len(boxes))


def _lost_then_reappear(config: TrackerConfig, height_after: float) -> int:
    """A 1.85 m skater tracked for 20 frames, unseen for 6, then a box at its predicted place
    with ``height_after`` stature: the id that box gets."""
    tr = RinkTracker(30.0, config, image_wh=WH)
    for f in range(20):
        tr.update(_dets([_box(-4 + 0.1 * f, 2.0, 1.85)]), None, H)
    for _ in range(6):
        tr.update(_dets([]), None, H)
    ids = tr.update(_dets([_box(-4 + 0.1 * 26, 2.0, height_after)]), None, H)
    return int(ids[0])


def test_stature_gate_keeps_a_lost_track_from_taking_a_much_shorter_persons_box() -> None:
    off = TrackerConfig(n_init=1)
    on = TrackerConfig(n_init=1, stature_gate_m=0.15)
    assert _lost_then_reappear(off, 1.55) == 1  # without the gate the lost track takes it
    assert _lost_then_reappear(on, 1.55) == 2  # with it the box starts a new track
    assert _lost_then_reappear(on, 1.85) == 1  # the same stature is re-associated as before


def test_stature_terms_need_the_image_size_and_validate() -> None:
    tr = RinkTracker(30.0, TrackerConfig(stature_gate_m=0.15))
    assert not tr.use_stature  # no image_wh: off
    with pytest.raises(InvalidArgumentError, match="stature_min_samples"):
        TrackerConfig(stature_min_samples=0)
    with pytest.raises(InvalidArgumentError, match="gap_cut_frames"):
        _cfg(gap_cut_frames=-1)


def _two_tracks(gap_frames: int, other_y: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Track 1 seen on frames 0–19 and after a gap of ``gap_frames``; track 2 (same team) beside
    it at ``other_y`` metres across on every frame."""
    f1 = np.r_[np.arange(20), np.arange(20 + gap_frames, 40 + gap_frames)]
    f2 = np.arange(40 + gap_frames)
    tid = np.r_[np.ones(len(f1), int), np.full(len(f2), 2)]
    fr = np.r_[f1, f2]
    xy = np.c_[np.r_[0.1 * f1, 0.1 * f2], np.r_[np.zeros(len(f1)), np.full(len(f2), other_y)]]
    labels = identity_labels(np.full(len(tid), "player"), np.full(len(tid), "light"))
    return tid, fr, xy, labels


def test_a_gap_next_to_a_teammate_is_cut_and_only_then() -> None:
    cfg = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0)
    tid, fr, xy, lab = _two_tracks(8, 1.0)
    assert gap_cuts(tid, fr, xy, lab, cfg) == {1: [20]}
    assert gap_cuts(*_two_tracks(8, 6.0), cfg) == {}  # nobody near: no cut
    assert gap_cuts(*_two_tracks(3, 1.0), cfg) == {}  # short gap: no cut
    assert gap_cuts(tid, fr, xy, lab, _cfg(gap_cut_frames=0)) == {}  # 0 disables
    new_ids, cuts = split_tracks(tid, fr, np.full(len(tid), "player"), np.full(len(tid), "light"), None, xy, 30.0,
                                 _cfg(gap_cut_frames=5, merge_link_frames=0))
    assert (1, 28, "gap") in cuts
    assert len(np.unique(new_ids[tid == 1])) == 2 and len(np.unique(new_ids[tid == 2])) == 1


def test_gap_cut_with_a_jump_condition_spares_a_track_that_comes_back_where_it_was_heading() -> None:
    cfg = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0, gap_cut_min_jump_m=0.5)
    tid, fr, xy, lab = _two_tracks(8, 1.0)
    assert gap_cuts(tid, fr, xy, lab, cfg) == {}  # back on its constant-velocity line: no cut
    moved = xy.copy()
    after = (tid == 1) & (fr >= 28)
    moved[after, 1] += 0.9  # comes back 0.9 m off its line, beside the teammate
    assert gap_cuts(tid, fr, moved, lab, cfg) == {1: [20]}


def test_the_default_gap_cut_is_the_round_13_choice() -> None:
    d = SplitConfig()
    assert (d.gap_cut_frames, d.gap_cut_near_m, d.gap_cut_min_jump_m, d.gap_cut_merge_cover,
            d.gap_cut_merge_other_class) == (5, 2.0, 0.75, 0.5, True)
    tid, fr, xy, lab = _two_tracks(8, 1.0)
    assert gap_cuts(tid, fr, xy, lab, d) == {}  # back on its line: no cut
    moved = xy.copy()
    moved[(tid == 1) & (fr >= 28), 1] += 0.9  # back 0.9 m off its line, beside the teammate: cut
    assert gap_cuts(tid, fr, moved, lab, d) == {1: [20]}
