"""Impacts: contact candidates repeating an upstream event (or each other) are counted once."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import pytest

from tasks.impacts import find_impacts
from tasks.impacts.core import ImpactConfig, dedupe_impacts
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0


def _track(tid: int, team: str, xy: np.ndarray, frames: np.ndarray) -> pd.DataFrame:
    u, v = 640 + 20 * xy[:, 0], 500 - 20 * xy[:, 1]
    return pd.DataFrame({
        "frame": frames, "track_id": tid, "player_id": f"p{tid}", "team": team, "role": "player",
        "x1": u - 15, "y1": v - 80, "x2": u + 15, "y2": v, "score": 0.9,
        "x_m": xy[:, 0], "y_m": xy[:, 1],
    })


def _pair(ta: int, tb: int, y: float, n: int, rng: np.random.Generator) -> tuple[list[pd.DataFrame], int]:
    """Tracks ta (light) and tb (dark) skating head-on at row y until 0.6 m apart, then stopped."""
    t = np.arange(n) / FPS
    a = np.array([-5.0, y]) + np.outer(t, [4.0, 0.0])
    b = np.array([5.0, y]) + np.outer(t, [-3.0, 0.0])
    c = int(np.flatnonzero(np.linalg.norm(b - a, axis=1) <= 0.6)[0])
    a[c:], b[c:] = a[c], b[c]
    fr = np.arange(n)
    return [_track(ta, "light", a + rng.normal(0, 0.01, a.shape), fr),
            _track(tb, "dark", b + rng.normal(0, 0.01, b.shape), fr)], c


def _game(pairs: int = 1, n: int = 90) -> tuple[pd.DataFrame, int]:
    rng = np.random.default_rng(0)
    parts: list[pd.DataFrame] = []
    c = 0
    for k in range(pairs):
        tr, c = _pair(2 * k + 1, 2 * k + 2, 1.0 + 10.0 * k, n, rng)
        parts += tr
    return pd.concat(parts, ignore_index=True), c


def _events(*rows: dict[str, Any]) -> pd.DataFrame:
    return pd.DataFrame([{"game_id": "g1", **r} for r in rows])


def _run(tracks: pd.DataFrame, **kw: Any) -> tuple[pd.DataFrame, pd.DataFrame]:
    vel = estimate_velocities(tracks, FPS, "kalman")
    return find_impacts(tracks, vel, FPS, NHL, game_id="g1", **kw)


def _consistent(imp: pd.DataFrame, pim: pd.DataFrame) -> None:
    assert set(pim.impact_id) == set(imp.impact_id)
    assert imp.impact_id.is_unique


@pytest.mark.parametrize("order", [(1, 2), (2, 1)])
def test_an_upstream_event_and_a_candidate_for_the_same_pair_are_one_upstream_impact(order: tuple[int, int]) -> None:
    tracks, c = _game()
    alone, _ = _run(tracks)
    assert (alone.source == "candidate").sum() == 1  # the candidate exists without the event
    ev = _events({"event_id": "e1", "frame": c, "player_a_track_id": order[0], "player_b_track_id": order[1],
                  "contact_type": "shoulder"})
    imp, pim = _run(tracks, upstream_events=ev)
    assert len(imp) == 1
    row = imp.iloc[0]
    assert row.source == "upstream" and row.upstream_event_id == "e1" and row.contact_type == "shoulder"
    assert len(pim) == 2 and (pim.source == "upstream").all()
    _consistent(imp, pim)
    (d,) = imp.attrs["deduplicated"]
    assert d["impact_id"] == alone.impact_id.iloc[0] and d["duplicate_of"] == row.impact_id
    assert d["source_of_kept"] == "upstream" and abs(d["frame_gap"]) <= 2


def test_without_deduplication_the_same_collision_is_counted_twice() -> None:
    tracks, c = _game()
    ev = _events({"event_id": "e1", "frame": c, "player_a_track_id": 1, "player_b_track_id": 2})
    imp, pim = _run(tracks, upstream_events=ev, dedupe_window_s=None)
    assert sorted(imp.source) == ["candidate", "upstream"] and len(pim) == 4
    assert imp.attrs["deduplicated"] == []


def test_an_upstream_event_for_one_pair_keeps_a_simultaneous_candidate_of_another_pair() -> None:
    tracks, c = _game(pairs=2)
    ev = _events({"event_id": "e1", "frame": c, "player_a_track_id": 1, "player_b_track_id": 2})
    imp, pim = _run(tracks, upstream_events=ev)
    assert len(imp) == 2
    up = imp[imp.source == "upstream"].iloc[0]
    cand = imp[imp.source == "candidate"].iloc[0]
    assert {up.track_a, up.track_b} == {1, 2} and {cand.track_a, cand.track_b} == {3, 4}
    assert abs(cand.frame - up.frame) <= 2  # same time, different players
    assert len(imp.attrs["deduplicated"]) == 1  # only the (1, 2) candidate
    _consistent(imp, pim)


def test_a_candidate_two_seconds_from_the_upstream_event_is_a_separate_impact() -> None:
    tracks, c = _game(n=150)
    ev = _events({"event_id": "e1", "frame": c + 60, "player_a_track_id": 1, "player_b_track_id": 2})
    imp, pim = _run(tracks, upstream_events=ev)
    assert sorted(imp.source) == ["candidate", "upstream"]
    assert imp.attrs["deduplicated"] == []
    _consistent(imp, pim)
    # a window widened past the 2 s gap merges them; one in frames narrower than it does not
    wide, _ = _run(tracks, upstream_events=ev, dedupe_window_s=2.5)
    assert wide.source.tolist() == ["upstream"]
    narrow, _ = _run(tracks, upstream_events=ev, dedupe_window_s=2.5, dedupe_window_frames=30)
    assert len(narrow) == 2


def test_a_boards_candidate_repeating_an_upstream_boards_event_is_dropped() -> None:
    n = 60
    t = np.arange(n) / FPS
    wall = -NHL.half_width_m
    xy = np.stack([2.0 * t, wall + 6 - 5.0 * t], axis=1)
    c = int(np.flatnonzero(xy[:, 1] <= wall + 0.4)[0])
    xy[c:] = xy[c]
    tracks = _track(3, "dark", xy + np.random.default_rng(1).normal(0, 0.01, xy.shape), np.arange(n))
    ev = _events({"event_id": "b1", "frame": c, "player_a_track_id": 3, "contact_type": "glass"})
    imp, pim = _run(tracks, upstream_events=ev)
    assert imp.source.tolist() == ["upstream"] and imp.kind.tolist() == ["player-boards"]
    assert len(pim) == 1
    ice = _events({"event_id": "i1", "frame": c, "player_a_track_id": 3, "contact_type": "ice"})
    both, _ = _run(tracks, upstream_events=ice)  # a fall on the ice is not the boards contact
    assert sorted(both.kind) == ["player-boards", "player-ice"]


def _row(iid: str, frame: int, source: str, a: int, b: int | None, pa: Any = None, pb: Any = None,
         kind: str = "player-player") -> dict[str, Any]:
    return {"impact_id": iid, "frame": frame, "source": source, "kind": kind, "track_a": a, "track_b": b,
            "player_a": pa, "player_b": pb}


def test_a_pair_firing_repeatedly_within_the_window_keeps_its_earliest_candidate() -> None:
    rows = [_row("c30", 30, "candidate", 5, 6), _row("c10", 10, "candidate", 6, 5),
            _row("c20", 20, "candidate", 5, 6), _row("c40", 40, "candidate", 5, 6)]
    kept, dropped = dedupe_impacts(rows, 15)
    # c20 repeats c10 (10 frames, dropped); c30 is 20 frames after the kept c10 (kept); c40 repeats c30
    assert [r["impact_id"] for r in kept] == ["c30", "c10"]
    assert [(d["impact_id"], d["duplicate_of"], d["frame_gap"]) for d in dropped] == [("c20", "c10", 10), ("c40", "c30", 10)]


def test_split_tracks_of_one_known_player_still_match_and_unknown_players_fall_back_to_tracks() -> None:
    rows = [_row("u", 100, "upstream", 1, 2, "p1", "p2"),
            _row("c_split", 105, "candidate", 2, 9, "p2", "p1"),      # track 1 re-born as 9
            _row("c_unknown", 103, "candidate", 2, 8, "p2", None),    # an unidentified track
            _row("c_board", 100, "candidate", 1, None, "p1", kind="player-boards")]
    kept, dropped = dedupe_impacts(rows, 15)
    assert [r["impact_id"] for r in kept] == ["u", "c_unknown", "c_board"]
    assert dropped == [{"impact_id": "c_split", "duplicate_of": "u", "source_of_kept": "upstream", "frame_gap": 5}]
    assert dedupe_impacts(rows, 4)[1] == []  # 5 frames apart: outside a 4-frame window


def test_an_upstream_row_wins_over_a_nearer_candidate_and_upstream_rows_are_never_dropped() -> None:
    rows = [_row("u1", 100, "upstream", 1, 2), _row("u2", 101, "upstream", 2, 1),
            _row("c0", 95, "candidate", 1, 2), _row("c1", 112, "candidate", 1, 2)]
    kept, dropped = dedupe_impacts(rows, 15)
    assert [r["impact_id"] for r in kept] == ["u1", "u2"]
    assert {d["impact_id"]: d["duplicate_of"] for d in dropped} == {"c0": "u1", "c1": "u2"}


def test_bad_dedupe_windows_are_rejected_with_name_and_value() -> None:
    with pytest.raises(VelocityArgumentError, match="dedupe_window_s"):
        ImpactConfig(dedupe_window_s=-0.1)
    with pytest.raises(VelocityArgumentError, match="dedupe_window_frames"):
        ImpactConfig(dedupe_window_frames=2.5)  # type: ignore[arg-type]
    with pytest.raises(VelocityArgumentError, match="window_frames"):
        dedupe_impacts([], -1)
    assert ImpactConfig().dedupe_frames(30.0) == 15 and ImpactConfig(dedupe_window_s=None).dedupe_frames(30.0) is None
