"""Round 15: ambiguous-encounter cuts (``SplitConfig.encounter_cut_m``, opt-in) on constructed tracks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tasks.errors import InvalidArgumentError
from tasks.tracking.splitting import SplitConfig, encounter_cuts, identity_labels, split_tracks

FPS = 30.0


Rows = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _rows(paths: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, str]]) -> Rows:
    """track id → (frames, x_m, y_m, team) → aligned arrays; boxes drawn from x (20 px per m)
    and y (a 40 px step per m, so rink-far tracks do not overlap in the image)."""
    tid, fr, xy, teams, boxes = [], [], [], [], []
    for t, (f, x, y, team) in paths.items():
        tid.append(np.full(len(f), t))
        fr.append(f)
        xy.append(np.c_[x, y])
        teams.append(np.full(len(f), team))
        u = 100 + 20 * x
        v = 400 + 40 * y
        boxes.append(np.c_[u - 10, v - 50, u + 10, v])
    return (np.concatenate(tid).astype(np.int64), np.concatenate(fr).astype(np.int64), np.concatenate(xy),
            np.concatenate(teams), np.concatenate(boxes))


def _crossing(team_b: str = "light", y_b: float = 0.3, n: int = 51) -> Rows:
    f = np.arange(n)
    return _rows({1: (f, 0.2 * f, np.zeros(n), "light"), 2: (f, 10 - 0.2 * f, np.full(n, y_b), team_b)})


def _split(tid: np.ndarray, fr: np.ndarray, xy: np.ndarray, teams: np.ndarray, boxes: np.ndarray,
           **kw: Any) -> tuple[np.ndarray, list[tuple[int, int, str]]]:
    return split_tracks(tid, fr, np.full(len(tid), "player"), teams, None, xy, FPS, SplitConfig(**kw), boxes)


def test_crossing_teammates_are_both_cut_after_the_closest_approach() -> None:
    tid, fr, xy, teams, boxes = _crossing()
    new, cuts = _split(tid, fr, xy, teams, boxes, encounter_cut_m=1.0)
    # closest approach at frame 25 (x = 5 for both): each track's rows from frame 26 get a new id
    enc = sorted((t, f) for t, f, why in cuts if why == "encounter")
    assert enc == [(1, 26), (2, 26)]
    for t in (1, 2):
        ids = new[tid == t]
        frs = fr[tid == t]
        assert set(ids[frs <= 25]) == {t}
        after = set(ids[frs >= 26])
        assert len(after) == 1 and after.isdisjoint({1, 2})
    assert len(np.unique(new)) == 4


def test_a_mutual_swap_becomes_four_pure_fragments() -> None:
    # the online tracker swapped players P and Q at the crossing: track 1 = P then Q, track 2 = Q then P
    tid, fr, xy, teams, boxes = _crossing()
    player = np.where(fr <= 25, tid, 3 - tid)  # truth player per row
    new, _ = _split(tid, fr, xy, teams, boxes, encounter_cut_m=1.0)
    for frag in np.unique(new):
        assert len(set(player[new == frag])) == 1
    # without the option the two tracks stay whole, each holding two players
    off, _ = _split(tid, fr, xy, teams, boxes)
    assert sorted(len(set(player[off == t])) for t in np.unique(off)) == [2, 2]


def test_default_is_off_and_changes_nothing() -> None:
    tid, fr, xy, teams, boxes = _crossing()
    assert SplitConfig().encounter_cut_m == 0.0
    a, ca = _split(tid, fr, xy, teams, boxes)
    b, cb = _split(tid, fr, xy, teams, boxes, encounter_cut_m=0.0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, tid)
    assert ca == cb and not any(why == "encounter" for _, _, why in ca)


def test_opponents_are_not_cut() -> None:
    tid, fr, xy, teams, boxes = _crossing(team_b="dark")
    new, cuts = _split(tid, fr, xy, teams, boxes, encounter_cut_m=1.0)
    assert not any(why == "encounter" for _, _, why in cuts)
    np.testing.assert_array_equal(new, tid)


def test_no_cut_beyond_the_distance_or_without_box_overlap() -> None:
    # 1.2 m apart at the closest approach: a 1.0 m encounter radius does not fire, 1.5 m does
    tid, fr, xy, teams, boxes = _crossing(y_b=1.2)
    labels = identity_labels(np.full(len(tid), "player"), teams)
    assert encounter_cuts(tid, fr, xy, labels, SplitConfig(encounter_cut_m=1.0), boxes) == {}
    # at 1.2 m the boxes are 48 px apart vertically (no overlap): the IoU test keeps them apart
    assert encounter_cuts(tid, fr, xy, labels, SplitConfig(encounter_cut_m=1.5), boxes) == {}
    # without boxes (no IoU test) the 1.5 m radius cuts both at their 26th row
    assert encounter_cuts(tid, fr, xy, labels, SplitConfig(encounter_cut_m=1.5), None) == {1: [26], 2: [26]}


def test_skating_together_is_not_an_encounter() -> None:
    # side by side for 120 frames (0.2–0.73 m apart, closest at frame 60): longer than 45 frames
    n = 120
    f = np.arange(n)
    off = 0.2 + 0.5 * np.abs(f - 60) / 60
    tid, fr, xy, teams, boxes = _rows({1: (f, 0.1 * f, np.zeros(n), "light"),
                                       2: (f, 0.1 * f + off, np.full(n, 0.2), "light")})
    labels = identity_labels(np.full(len(tid), "player"), teams)
    assert encounter_cuts(tid, fr, xy, labels, SplitConfig(encounter_cut_m=1.0), boxes) == {}
    # allowing a 200-frame encounter cuts both after the closest approach
    got = encounter_cuts(tid, fr, xy, labels, SplitConfig(encounter_cut_m=1.0, encounter_cut_max_frames=200), boxes)
    assert got == {1: [61], 2: [61]}


def test_a_track_with_too_few_rows_after_the_encounter_is_not_cut() -> None:
    f = np.arange(51)
    g = np.arange(28)  # track 2 ends at frame 27: 2 rows after the closest approach
    tid, fr, xy, teams, boxes = _rows({1: (f, 0.2 * f, np.zeros(51), "light"),
                                       2: (g, 10 - 0.2 * g, np.full(28, 0.3), "light")})
    labels = identity_labels(np.full(len(tid), "player"), teams)
    assert encounter_cuts(tid, fr, xy, labels, SplitConfig(encounter_cut_m=1.0), boxes) == {1: [26]}
    got = encounter_cuts(tid, fr, xy, labels, SplitConfig(encounter_cut_m=1.0, encounter_cut_min_rows=2), boxes)
    assert got == {1: [26], 2: [26]}


@pytest.mark.parametrize("field,value", [("encounter_cut_m", -1.0), ("encounter_cut_m", float("nan")),
                                         ("encounter_cut_m", True), ("encounter_cut_iou", 1.5),
                                         ("encounter_cut_max_frames", 0), ("encounter_cut_max_frames", 2.5),
                                         ("encounter_cut_min_rows", True), ("encounter_cut_min_rows", 0)])
def test_bad_values_are_refused(field: str, value: object) -> None:
    with pytest.raises(InvalidArgumentError):
        SplitConfig(**{field: value})  # type: ignore[arg-type]


def test_keep_player_gives_the_cut_tracks_and_the_uncut_players() -> None:
    """``encounter_keep_player`` (lead, round 15): ``track_id`` is the encounter-cut run's, and
    ``player_id`` is exactly the run without encounter cuts (its pieces are stitched as the
    pre-cut tracks); with crossing on it is refused."""
    from tasks.tracking import track_game
    from tasks.tracking.errors import TrackingInputError
    from tasks.tracking.simulate import DetectionNoise, detections_from_truth, simulate_game

    g = simulate_game(0, n_frames=240, camera="panning", width=640, height=360, n_per_team=4)
    dets, _, feats = detections_from_truth(g, DetectionNoise(), seed=0)
    base = track_game(dets, feats, g.H, g.fps)
    cut = track_game(dets, feats, g.H, g.fps, split=SplitConfig(encounter_cut_m=1.5))
    keep = track_game(dets, feats, g.H, g.fps, split=SplitConfig(encounter_cut_m=1.5, encounter_keep_player=True))
    assert cut.attrs["counters"]["track_splits_encounter"] >= 4
    assert keep["track_id"].nunique() > base["track_id"].nunique()
    np.testing.assert_array_equal(keep["track_id"].to_numpy(), cut["track_id"].to_numpy())
    rows = ["frame", "x1", "y1"]
    joined = base.set_index(rows)[["player_id"]].join(keep.set_index(rows)[["player_id"]], rsuffix="_keep", how="inner")
    assert len(joined) >= 0.99 * len(base)
    np.testing.assert_array_equal(joined["player_id"].to_numpy(), joined["player_id_keep"].to_numpy())
    assert (cut.groupby("track_id")["player_id"].nunique() == 1).all()  # one player per track either way
    with pytest.raises(TrackingInputError, match="crossing"):
        track_game(dets, feats, g.H, g.fps, split=SplitConfig(encounter_cut_m=1.5, encounter_keep_player=True),
                   crossing=True)
    with pytest.raises(InvalidArgumentError, match="encounter_keep_player"):
        SplitConfig(encounter_keep_player=1)  # type: ignore[arg-type]
