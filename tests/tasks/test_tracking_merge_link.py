"""Merge-gap linking (``tasks.tracking.splitting.link_merge_gaps``) on constructed tracks with
known answers: a player hidden behind an opponent's box for a few frames keeps one track id."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError
from tasks.tracking.game import track_game
from tasks.tracking.splitting import SplitConfig, identity_labels, link_merge_gaps, split_tracks

FPS = 30.0


def _merge_rows(gap: int = 10, c_team: str = "light", witness: bool = True, stray: bool = False,
                frames: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Player A (light, track 1) skates right into the opponent B (dark, track 2, standing at
    u ≈ 500 px); A's track ends at frame 15 behind B's box and A reappears as track 3
    ``gap`` frames later right beside B. ``witness=False`` moves B far away; ``stray`` gives
    track 1 two more rows much later on someone else. Returns (track_ids, frames, xyxy,
    labels, rink_xy)."""
    tid, fr, box, team, xy = [], [], [], [], []

    def add(t: int, f: int, u: float, tm: str) -> None:
        tid.append(t)
        fr.append(f)
        box.append([u - 20, 300, u + 20, 400])
        team.append(tm)
        xy.append([u / 50.0, 0.0])

    for f in range(16):
        add(1, f, 350 + 10 * f, "light")
    for f in range(frames):
        add(2, f, 500 if witness else 1100, "dark")
    for f in range(16 + gap, frames):
        add(3, f, 510 + 3 * (f - 16 - gap), c_team)
    if stray:
        for f in (frames + 30, frames + 31):
            add(1, f, 50, "light")
    labels = identity_labels(np.array(["player"] * len(tid)), np.array(team))
    return (np.array(tid, dtype=np.int64), np.array(fr, dtype=np.int64), np.array(box, dtype=float), labels,
            np.array(xy, dtype=float))


def test_a_track_that_starts_beside_the_box_that_swallowed_a_teammate_gets_that_players_id() -> None:
    tid, fr, box, lab, xy = _merge_rows(gap=10)
    out, links = link_merge_gaps(tid, fr, box, lab, xy, FPS)
    assert links == [(1, 3, 10)]
    assert set(out[tid == 3].tolist()) == {1}
    assert set(out[tid == 2].tolist()) == {2}


def test_no_link_across_more_missing_frames_than_merge_link_frames() -> None:
    tid, fr, box, lab, xy = _merge_rows(gap=16)
    out, links = link_merge_gaps(tid, fr, box, lab, xy, FPS, SplitConfig(merge_link_frames=15))
    assert links == []
    assert np.array_equal(out, tid)
    _, links = link_merge_gaps(*_merge_rows(gap=15), FPS, SplitConfig(merge_link_frames=15))
    assert links == [(1, 3, 15)]


def test_no_link_to_a_track_of_the_other_team_or_without_a_box_covering_both_ends() -> None:
    for kw in ({"c_team": "dark"}, {"witness": False}):
        tid, fr, box, lab, xy = _merge_rows(**kw)
        out, links = link_merge_gaps(tid, fr, box, lab, xy, FPS)
        assert links == [], kw
        assert np.array_equal(out, tid)


def test_no_link_when_the_rink_jump_is_faster_than_a_skater() -> None:
    tid, fr, box, lab, xy = _merge_rows(gap=3)
    xy[tid == 3, 0] += 8.0  # 8 m in 3 frames
    _, links = link_merge_gaps(tid, fr, box, lab, xy, FPS)
    assert links == []


def test_later_rows_of_the_interrupted_id_move_to_a_new_id_when_the_link_takes_it() -> None:
    tid, fr, box, lab, xy = _merge_rows(stray=True)
    out, links = link_merge_gaps(tid, fr, box, lab, xy, FPS)
    assert links == [(1, 3, 10)]
    late = fr >= 70
    assert set(out[late].tolist()) == {4}
    assert set(out[(tid == 1) & ~late].tolist()) == {1} and set(out[tid == 3].tolist()) == {1}


def test_split_tracks_links_merge_gaps_by_default_and_not_when_disabled() -> None:
    tid, fr, box, lab, xy = _merge_rows()
    roles = np.array(["player"] * len(tid))
    teams = lab
    on, _ = split_tracks(tid, fr, roles, teams, None, xy, FPS, None, box)
    off, _ = split_tracks(tid, fr, roles, teams, None, xy, FPS, SplitConfig(merge_link_frames=0), box)
    assert set(on[tid == 3].tolist()) == {1}
    assert np.array_equal(off, tid)


def test_track_game_fills_the_linked_gap_with_interpolated_rows() -> None:
    _, fr, box, lab, _ = _merge_rows(gap=10)
    F = int(fr.max()) + 1
    names = ("player_light", "player_dark")
    dets = []
    for f in range(F):
        sel = fr == f
        dets.append(Detections(box[sel], np.full(int(sel.sum()), 0.9), np.array([names.index(f"player_{x}") for x in lab[sel]]),
                               names))
    H = np.broadcast_to(np.diag([0.02, 0.02, 1.0]), (F, 3, 3)).copy()
    df = track_game(dets, None, H, FPS)
    light = df[df["team"] == "light"]
    assert light["track_id"].nunique() == 1
    gap_rows = light[(light["frame"] > 15) & (light["frame"] < 26)]
    assert len(gap_rows) == 10 and gap_rows["interpolated"].all()
    off = track_game(dets, None, H, FPS, split=SplitConfig(merge_link_frames=0))
    assert off[off["team"] == "light"]["track_id"].nunique() == 2


def test_merge_link_settings_are_validated_naming_the_field() -> None:
    for kw, name in (({"merge_link_frames": -1}, "merge_link_frames"), ({"merge_iou": 0.0}, "merge_iou"),
                     ({"merge_max_speed_mps": float("nan")}, "merge_max_speed_mps")):
        with pytest.raises(InvalidArgumentError, match=name):
            SplitConfig(**kw)
