"""Round 12: an ambiguous-gap cut is skipped where the gap is a merge (the player hidden inside
another track's box), so a contact keeps its rows (docs/benchmarks/tracking.md, round 12)."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.errors import InvalidArgumentError
from tasks.tracking.splitting import SplitConfig, gap_cuts, identity_labels, split_tracks

#: the gap cuts without the round-12 guards (the defaults since 0.9.0 include them)
PLAIN = {"gap_cut_min_jump_m": 0.0, "gap_cut_merge_cover": 0.0, "gap_cut_merge_other_class": False}


def _cfg(**kw: object) -> SplitConfig:
    return SplitConfig(**{**PLAIN, **kw})  # type: ignore[arg-type]


def _contact(cover_team: str) -> tuple[np.ndarray, ...]:
    """Track 1 (light) seen on frames 0–19 and 28–47; track 2 (``cover_team``) whose box covers
    track 1's last box before the gap (the merge); track 3 (light, a teammate) 1 m away, so the
    gap is ambiguous by round 9's rule."""
    f1 = np.r_[np.arange(20), np.arange(28, 48)]
    f23 = np.arange(48)
    tid = np.r_[np.ones(len(f1), int), np.full(len(f23), 2), np.full(len(f23), 3)]
    fr = np.r_[f1, f23, f23]
    xy = np.c_[np.r_[0.1 * f1, 0.1 * f23 + 0.2, 0.1 * f23], np.r_[np.zeros(len(f1)), np.zeros(len(f23)),
                                                                 np.full(len(f23), 1.0)]]
    box1 = np.c_[100 + 2.0 * f1, np.full(len(f1), 200.0), 130 + 2.0 * f1, np.full(len(f1), 280.0)]
    # track 2's box: far from track 1 except on frames 17–21, where it covers track 1's box
    x2 = np.where((f23 >= 17) & (f23 <= 21), 95 + 2.0 * f23, 400.0 + 2.0 * f23)
    box2 = np.c_[x2, np.full(len(f23), 195.0), x2 + 45, np.full(len(f23), 285.0)]
    box3 = np.c_[600 + 2.0 * f23, np.full(len(f23), 100.0), 630 + 2.0 * f23, np.full(len(f23), 180.0)]
    teams = np.r_[np.full(len(f1), "light"), np.full(len(f23), cover_team), np.full(len(f23), "light")]
    roles = np.full(len(tid), "player")
    return tid, fr, xy, np.r_[box1, box2, box3], roles, teams


def test_a_gap_hidden_inside_an_opponents_box_is_not_cut() -> None:
    tid, fr, xy, boxes, roles, teams = _contact("dark")
    lab = identity_labels(roles, teams)
    plain = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0)
    assert gap_cuts(tid, fr, xy, lab, plain, boxes) == {1: [20]}  # round 9: cut (teammate 1 m away)
    guarded = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0, gap_cut_merge_cover=0.5)
    assert gap_cuts(tid, fr, xy, lab, guarded, boxes) == {}
    assert gap_cuts(tid, fr, xy, lab, guarded) == {1: [20]}  # no boxes: the guard cannot look
    opp = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0, gap_cut_merge_cover=0.5, gap_cut_merge_other_class=True)
    assert gap_cuts(tid, fr, xy, lab, opp, boxes) == {}
    new_ids, cuts = split_tracks(tid, fr, roles, teams, None, xy, 30.0, guarded, xyxy=boxes)
    assert not [c for c in cuts if c[2] == "gap"]
    assert len(np.unique(new_ids[tid == 1])) == 1


def test_a_teammates_box_only_keeps_the_guard_off_when_restricted_to_opponents() -> None:
    tid, fr, xy, boxes, roles, teams = _contact("light")
    lab = identity_labels(roles, teams)
    any_cover = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0, gap_cut_merge_cover=0.5)
    assert gap_cuts(tid, fr, xy, lab, any_cover, boxes) == {}
    opp = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0, gap_cut_merge_cover=0.5, gap_cut_merge_other_class=True)
    assert gap_cuts(tid, fr, xy, lab, opp, boxes) == {1: [20]}  # a teammate's merge can hide a swap: cut


def test_a_box_only_touching_does_not_count_as_a_merge() -> None:
    tid, fr, xy, boxes, roles, teams = _contact("dark")
    lab = identity_labels(roles, teams)
    cfg = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0, gap_cut_merge_cover=0.95)
    boxes = boxes.copy()
    sel = (tid == 2) & (fr >= 17) & (fr <= 21)
    boxes[sel, 0] += 20  # shifted right: it covers half of track 1's last box (frame 19), not 95 %
    boxes[sel, 2] += 20
    assert gap_cuts(tid, fr, xy, lab, cfg, boxes) == {1: [20]}


def test_merge_cover_must_be_a_share() -> None:
    with pytest.raises(InvalidArgumentError, match="gap_cut_merge_cover"):
        SplitConfig(gap_cut_merge_cover=1.5)


def test_a_player_hidden_in_an_opponents_box_only_during_the_gap_is_not_cut() -> None:
    """demo-2's contact: the track holds the merged box up to the gap, the opponent's track has
    no row there and takes the merged box during the gap, so only the gap's frames show it."""
    tid, fr, xy, boxes, roles, teams = _contact("dark")
    boxes = boxes.copy()
    keep = ~((tid == 2) & (((fr >= 17) & (fr <= 19)) | (fr >= 28)))  # opponent absent beside the gap's ends
    tid, fr, xy, boxes, roles, teams = tid[keep], fr[keep], xy[keep], boxes[keep], roles[keep], teams[keep]
    inside = (tid == 2) & (fr >= 20) & (fr <= 27)  # the opponent's box over track 1's path in the gap
    boxes[inside] = np.c_[95 + 2.0 * fr[inside], np.full(inside.sum(), 195.0), 140 + 2.0 * fr[inside],
                          np.full(inside.sum(), 285.0)]
    lab = identity_labels(roles, teams)
    guarded = _cfg(gap_cut_frames=5, gap_cut_near_m=2.0, gap_cut_merge_cover=0.5, gap_cut_merge_other_class=True)
    assert gap_cuts(tid, fr, xy, lab, _cfg(gap_cut_frames=5, gap_cut_near_m=2.0), boxes) == {1: [20]}
    assert gap_cuts(tid, fr, xy, lab, guarded, boxes) == {}
    elsewhere = boxes.copy()
    elsewhere[inside, 0] += 300  # the opponent is somewhere else during the gap: an ambiguous gap, cut
    elsewhere[inside, 2] += 300
    assert gap_cuts(tid, fr, xy, lab, guarded, elsewhere) == {1: [20]}
