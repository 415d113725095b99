"""Upstream events given by image points: the carried-box fallback for a player hidden at the
event frame (the demo's boards contact behind the near boards)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from test_impacts import FPS, _track  # the same fake image: 20 px per metre, 30 × 80 px boxes

from tasks.impacts import UnmatchedEventError, find_impacts
from tasks.impacts.events import carried_boxes, match_events
from tasks.rink import NHL
from tasks.velocity import estimate_velocities


def _skater(tid: int, team: str, p0: tuple[float, float], v: tuple[float, float], frames: np.ndarray) -> pd.DataFrame:
    xy = np.asarray(p0, float) + np.outer(frames / FPS, v)
    return _track(tid, team, xy, frames)


def _event(frame: int, u: float, v: float, **kw: object) -> pd.DataFrame:
    row = {"event_id": "e1", "game_id": "g1", "frame": frame, "t_s": np.nan, "player_a_track_id": pd.NA,
           "player_b_track_id": pd.NA, "player_a_u_px": u, "player_a_v_px": v, "player_b_u_px": np.nan,
           "player_b_v_px": np.nan, "kind": "player-boards", "contact_type": "boards", "head_location": None,
           "direction": None}
    row.update(kw)
    return pd.DataFrame([row])


def test_carried_boxes_move_the_last_box_by_its_motion() -> None:
    fr = np.arange(0, 95)
    t = _skater(3, "dark", (0.0, 0.0), (3.0, 0.0), fr)  # 3 m/s = 2 px / frame to the right
    boxes = {3: t}
    tids, cb, ages = carried_boxes(boxes, 100, 10)
    assert tids == [3] and ages.tolist() == [6]
    last = t[t.frame == 94][["x1", "y1", "x2", "y2"]].to_numpy(float)[0]
    np.testing.assert_allclose(cb[0], last + np.array([12.0, 0.0, 12.0, 0.0]), atol=1e-9)
    # seen at the frame itself, or last seen longer ago than the tolerance: not carried
    assert carried_boxes(boxes, 94, 10)[0] == []
    assert carried_boxes(boxes, 110, 10)[0] == []
    assert carried_boxes(boxes, 100, 10, exclude={3})[0] == []


def test_a_point_on_a_player_hidden_at_the_event_frame_matches_its_carried_box() -> None:
    # player 5 skates towards the boards and its track ends 4 frames before the event
    fr5 = np.arange(0, 60)
    a = _skater(5, "dark", (0.0, 20.0), (0.0, 4.0), fr5)
    other = _skater(9, "light", (-10.0, 0.0), (1.0, 0.0), np.arange(0, 90))
    tracks = pd.concat([a, other], ignore_index=True)
    f = 63
    u, v = 640.0, 500 - 20 * (20.0 + 4.0 * f / FPS)  # its true foot point at the event frame
    ev = match_events(_event(f, u, v), tracks, FPS, "g1", max_match_px=40.0, on_unmatched="raise")
    assert ev.track_a.tolist() == [5]
    assert ev.match_px_a.iloc[0] <= 1.0  # the carried box follows the motion (8/3 px per frame)
    assert len(ev.attrs["carried"]) == 1 and "track 5's box carried 4 frame(s) forward" in ev.attrs["carried"][0]
    # last seen longer ago than the tolerance, or no tolerance: the old error, naming the nearest box
    with pytest.raises(UnmatchedEventError, match=r"matches no track box: nearest is \d+ px away"):
        match_events(_event(75, u, v), tracks, FPS, "g1", on_unmatched="raise")
    with pytest.raises(UnmatchedEventError, match=r"matches no track box"):
        match_events(_event(f, u, v), tracks, FPS, "g1", on_unmatched="raise", frame_tolerance=0)


def test_a_box_at_the_event_frame_always_wins_over_a_carried_one() -> None:
    fr = np.arange(0, 60)
    hidden = _skater(5, "dark", (0.0, 10.0), (0.0, 0.0), fr)  # stands still, track ends at 59
    present = _skater(9, "light", (1.0, 10.0), (0.0, 0.0), np.arange(0, 90))  # 20 px to the right
    tracks = pd.concat([hidden, present], ignore_index=True)
    u, v = 640.0, 300.0  # inside the hidden player's last box, 5 px from the present one's
    ev = match_events(_event(62, u, v), tracks, FPS, "g1")
    assert ev.track_a.tolist() == [9] and ev.attrs["carried"] == []


def test_player_b_is_never_carried_onto_player_a() -> None:
    fr = np.arange(0, 60)
    a = _skater(5, "dark", (0.0, 10.0), (0.0, 0.0), fr)
    b = _skater(6, "light", (0.5, 10.0), (0.0, 0.0), fr)
    tracks = pd.concat([a, b], ignore_index=True)
    ev = _event(62, 640.0, 300.0, player_a_track_id=6, player_a_u_px=np.nan, player_a_v_px=np.nan,
                player_b_u_px=650.0, player_b_v_px=300.0, kind="player-player", contact_type="shoulder")
    out = match_events(ev, tracks, FPS, "g1")
    assert out.track_a.tolist() == [6] and out.track_b.tolist() == [5]


def test_a_boards_event_behind_the_boards_is_measured_from_the_rows_before() -> None:
    # the player reaches the near boards (y = -42.5 m here is the image's bottom) at 4 m/s and is
    # hidden for the last 5 frames: the event is kept and its closing velocity is the normal speed
    fr = np.arange(0, 55)
    y0 = -NHL.width_m / 2 + 0.3 + 4.0 * 60 / FPS
    a = _skater(5, "dark", (0.0, y0), (0.0, -4.0), fr)
    tracks = a
    f = 60
    u, v = 640.0, 500 - 20 * (y0 - 4.0 * f / FPS)
    vel = estimate_velocities(tracks, FPS, "kalman")
    imp, _ = find_impacts(tracks, vel, FPS, NHL, _event(f, u, v), game_id="g1", candidates=False)
    assert len(imp) == 1 and int(imp.track_a.iloc[0]) == 5
    assert len(imp.attrs["carried_events"]) == 1 and imp.attrs["dropped_events"] == []
    assert imp.closing_velocity_mps.iloc[0] == pytest.approx(4.0, abs=0.3)
