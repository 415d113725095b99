"""Offline track splitting and merge-aware updates on constructed tracks with known answers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError
from tasks.tracking import RinkTracker, TrackerConfig
from tasks.tracking.game import _mean_features
from tasks.tracking.splitting import (
    SplitConfig,
    class_cuts,
    identity_labels,
    reassign_shared_rows,
    rink_cuts,
    split_tracks,
    swap_crossed_rows,
)
from tasks.tracking.stitching import stitch_fragments
from tasks.tracking.teams import vote_roles_and_teams

FPS = 30.0
RNG_SEED = 7


def _swap_table(swap_frame: int = 40, frames: int = 80, flips: float = 0.0) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """Two opposing skaters P (light, person 0) and Q (dark, person 1) skate side by side,
    meet at ``swap_frame`` and part; the online tracker swapped them there: track 1 follows P
    then Q, track 2 follows Q then P. Returns the rows, the (N, D) features, (N,) true person."""
    rng = np.random.default_rng(RNG_SEED)
    feat = {0: np.eye(8)[0] * 0.9 + 0.1, 1: np.eye(8)[3] * 0.9 + 0.1}
    rows, feats, person = [], [], []
    for f in range(frames):
        for tid in (1, 2):
            p = (0 if tid == 1 else 1) if f < swap_frame else (1 if tid == 1 else 0)
            x = -10.0 + 0.2 * f
            y = 0.5 if p == 0 else -0.5
            team = "light" if p == 0 else "dark"
            if rng.random() < flips:
                team = "dark" if team == "light" else "light"
            u = 300 + 10 * x
            rows.append({"frame": f, "track_id": tid, "x_m": x, "y_m": y, "role": "player", "team": team,
                         "x1": u - 8, "y1": 200 - 40 * y - 40, "x2": u + 8, "y2": 200 - 40 * y})
            v = feat[p] + rng.normal(0, 0.02, 8)
            feats.append(v / np.linalg.norm(v))
            person.append(p)
    return pd.DataFrame(rows), np.array(feats), np.array(person)


def _stitched_players(df: pd.DataFrame, feats: np.ndarray) -> np.ndarray:
    """What track_game does after splitting: vote teams per fragment, stitch by mean feature."""
    votes = vote_roles_and_teams(df["track_id"], df["role"], df["team"])
    table = df.assign(team=df["track_id"].map(votes["team"]), role=df["track_id"].map(votes["role"]))
    mapping = stitch_fragments(table, _mean_features(df["track_id"].to_numpy(), feats), FPS)
    return df["track_id"].map(mapping).to_numpy()


def test_a_swap_of_two_opposing_players_at_a_merge_is_split_and_relinked_to_the_right_people() -> None:
    df, feats, person = _swap_table(swap_frame=40)
    new_ids, cuts = split_tracks(df["track_id"], df["frame"], df["role"], df["team"], feats,
                                 df[["x_m", "y_m"]].to_numpy(), FPS, SplitConfig(min_segment_rows=5))
    assert sorted((old, frame) for old, frame, _ in cuts) == [(1, 40), (2, 40)]
    assert len(np.unique(new_ids)) == 4
    # without splitting each track mixes two people; after splitting + stitching each player id is one person
    before = _stitched_players(df, feats)
    assert any(len(set(person[before == p])) > 1 for p in np.unique(before))
    players = _stitched_players(df.assign(track_id=new_ids), feats)
    assert len(np.unique(players)) == 2
    for p in np.unique(players):
        assert len(set(person[players == p])) == 1


def test_a_clean_track_with_isolated_class_flips_is_not_split() -> None:
    df, feats, _ = _swap_table(swap_frame=10**6, frames=150, flips=0.05)
    assert (df["team"] != np.where(df["track_id"] == 1, "light", "dark")).sum() > 5  # flips happened
    new_ids, cuts = split_tracks(df["track_id"], df["frame"], df["role"], df["team"], feats,
                                 df[["x_m", "y_m"]].to_numpy(), FPS, SplitConfig(min_segment_rows=5))
    assert cuts == []
    assert (new_ids == df["track_id"].to_numpy()).all()


def test_class_cuts_find_every_change_of_the_settled_class_and_skip_unlabelled_rows() -> None:
    cfg = SplitConfig(min_segment_rows=5)
    seq = ["light"] * 12 + [""] * 3 + ["dark"] * 10 + ["referee"] * 9
    assert class_cuts(seq, cfg) == [15, 25]
    # a run shorter than min_segment_rows is not a cut
    assert class_cuts(["light"] * 12 + ["dark"] * 3 + ["light"] * 12, cfg) == []
    assert class_cuts(["light"] * 30, cfg) == []
    assert class_cuts(seq, SplitConfig(min_class_llr=0)) == []


def test_identity_labels_name_the_side_of_each_row() -> None:
    labels = identity_labels(["player", "goalie", "referee", "player"], ["light", "dark", "none", "unknown"])
    assert labels.tolist() == ["light", "dark", "referee", ""]


def test_a_foot_point_jump_no_skater_can_make_cuts_when_enabled() -> None:
    frames = np.arange(10)
    xy = np.c_[0.1 * frames, np.zeros(10)]
    xy[6:, 0] += 15.0  # 15 m in one frame
    cfg = SplitConfig(rink_max_speed_mps=12.0, rink_slack_m=3.0)
    assert rink_cuts(frames, xy, FPS, cfg) == [6]
    assert rink_cuts(frames, xy, FPS, SplitConfig()) == []  # off by default


def test_a_box_taken_from_a_track_with_a_gap_is_moved_back_when_its_class_says_so() -> None:
    # track 1 (light) and track 2 (dark) side by side; at frame 5 track 1 took track 2's dark box
    frames, tids, boxes, labels = [], [], [], []
    for f in range(10):
        for tid, x in ((1, 100.0), (2, 112.0)):
            owner = 1 if (tid == 2 and f == 5) else tid
            if tid == 1 and f == 5:
                continue  # track 1's own person hidden, its track got the other box instead
            frames.append(f)
            tids.append(owner)
            boxes.append([x, 50.0, x + 16, 90.0])
            labels.append("light" if tid == 1 else "dark")
    out, moved = reassign_shared_rows(np.array(tids), np.array(frames), np.array(boxes), np.array(labels),
                                      SplitConfig(shared_iou=0.5))
    assert moved == 1
    k = frames.index(5)
    assert out[k] == 2
    assert reassign_shared_rows(np.array(tids), np.array(frames), np.array(boxes), np.array(labels),
                                SplitConfig(shared_iou=0.0))[1] == 0


def test_two_bunched_tracks_holding_each_others_boxes_for_a_few_frames_are_swapped_back() -> None:
    frames, tids, boxes, labels, person = [], [], [], [], []
    for f in range(30):
        crossed = 10 <= f <= 13
        for p, x in ((0, 100.0), (1, 108.0)):  # P light, Q dark, boxes overlapping (IoU ≈ 0.33)
            frames.append(f)
            tids.append((1 - p if crossed else p) + 1)  # the tracks swapped for frames 10–13
            boxes.append([x, 50.0, x + 16, 90.0])
            # a lone class flip of P's box at frame 20 must not swap anything
            labels.append("dark" if (p == 0 and f == 20) else ("light" if p == 0 else "dark"))
            person.append(p)
    tid = np.array(tids)
    out, n = swap_crossed_rows(tid, np.array(frames), np.array(boxes), np.array(labels), SplitConfig(crossed_iou=0.1))
    assert n == 4
    assert (out == np.array(person) + 1).all()
    # boxes that do not overlap are not a bunched pair: nothing swapped
    far = np.array(boxes) + np.where(np.array(person)[:, None] == 1, 200.0, 0.0) * np.array([1, 0, 1, 0])
    assert swap_crossed_rows(tid, np.array(frames), far, np.array(labels), SplitConfig(crossed_iou=0.1))[1] == 0


def test_split_config_rejects_bad_values_naming_the_field() -> None:
    with pytest.raises(InvalidArgumentError, match="min_class_share"):
        SplitConfig(min_class_share=0.4)
    with pytest.raises(InvalidArgumentError, match="min_segment_rows"):
        SplitConfig(min_segment_rows=0)
    with pytest.raises(InvalidArgumentError, match="rink_slack_m"):
        SplitConfig(rink_slack_m=float("nan"))


def _box(u: float, v: float = 200.0, h: float = 40.0) -> list[float]:
    return [u - 8, v - h, u + 8, v]


def _merge_run(merge_iou: float) -> tuple[RinkTracker, list[int]]:
    """P (light) stands at u=300, Q (dark) at u=306 (boxes overlap); for frames 10–15 only one box is detected,
    labelled dark (Q in front) but centred on P (so motion alone prefers P's track)."""
    tr = RinkTracker(FPS, TrackerConfig(n_init=1, merge_iou=merge_iou, space="pixel"))
    owners = []
    for f in range(25):
        if 10 <= f <= 15:
            d = Detections.from_names(np.array([_box(301.0)]), [0.9], ["player_dark"])
            ids = tr.update(d)
            owners.append(int(ids[0]))
        else:
            d = Detections.from_names(np.array([_box(300.0), _box(306.0)]), [0.9, 0.9],
                                      ["player_light", "player_dark"])
            ids = tr.update(d)
    return tr, owners


def test_merge_aware_update_gives_a_shared_box_to_the_track_of_its_team_and_keeps_the_hidden_tracks_votes_clean() -> None:
    tr, owners = _merge_run(merge_iou=0.3)
    p, q = tr.track(1), tr.track(2)
    assert p is not None and q is not None
    assert owners == [2] * 6  # Q's track got the dark box on every merge frame
    assert p.team_votes["dark"] == 0  # P's votes were not contaminated
    assert p.merge_frame == 15
    assert tr.counters["merge_reassigned"] >= 1
    # both keep their identities after the pair separates
    assert [t.track_id for t in tr.tracks] == [1, 2]


def test_without_merge_awareness_the_same_shared_box_contaminates_the_hidden_track() -> None:
    tr, owners = _merge_run(merge_iou=0.0)
    p = tr.track(1)
    assert p is not None
    assert 1 in owners and p.team_votes["dark"] > 0
