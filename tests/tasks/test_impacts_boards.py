"""Impacts near the boards: head-anchored foot points where the boards hide the skates."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tasks.errors import RinkflowError
from tasks.impacts import ImpactConfig, find_impacts
from tasks.impacts.core import head_anchored_positions
from tasks.rink import NHL
from tasks.velocity import estimate_velocities

FPS = 30.0
PX_PER_M = 20.0
#: image → rink of the fake image below: u = 640 + 20 x, v = 500 − 20 y
H1 = np.array([[1 / PX_PER_M, 0.0, -640 / PX_PER_M], [0.0, -1 / PX_PER_M, 500 / PX_PER_M], [0.0, 0.0, 1.0]])


def _boards_run(n: int = 60, vy: float = -5.0, edge_m: float = 1.5, seed: int = 1):
    """A player skating at (1, vy) m/s into the near boards (y = −half width), stopped at
    contact; the boards hide everything below the row of y = wall + edge_m, so the box bottom
    (and the tracks' x_m, y_m) stops there while the head keeps moving."""
    t = np.arange(n) / FPS
    wall = -NHL.half_width_m
    xy = np.stack([1.0 * t, wall + 0.4 - vy * (t[-1] / 2) + vy * t], axis=1)
    c = int(np.flatnonzero(xy[:, 1] <= wall + 0.4)[0])
    xy[c:] = xy[c]
    rng = np.random.default_rng(seed)
    u, v = 640 + PX_PER_M * xy[:, 0], 500 - PX_PER_M * xy[:, 1]
    y1 = v - 80 + rng.normal(0, 0.3, n)
    y2 = np.minimum(v, 500 - PX_PER_M * (wall + edge_m)) + rng.normal(0, 0.3, n)
    x1, x2 = u - 15 + rng.normal(0, 0.3, n), u + 15 + rng.normal(0, 0.3, n)
    tracks = pd.DataFrame({
        "frame": np.arange(n), "track_id": 3, "player_id": "p3", "team": "dark", "role": "player",
        "x1": x1, "y1": y1, "x2": x2, "y2": y2, "score": 0.9,
        "x_m": ((x1 + x2) / 2 - 640) / PX_PER_M, "y_m": (500 - y2) / PX_PER_M,
    })
    return tracks, c, xy


def _event(c: int) -> pd.DataFrame:
    return pd.DataFrame({"event_id": ["e1"], "game_id": "g1", "frame": [c], "player_a_track_id": [3],
                         "player_b_track_id": [None], "contact_type": ["boards"]})


def test_a_box_whose_bottom_stops_at_the_boards_is_flagged_and_its_foot_follows_the_head() -> None:
    tracks, c, xy = _boards_run()
    pos, hidden = head_anchored_positions(tracks, H1)
    wall = -NHL.half_width_m
    covered = xy[:, 1] < wall + 1.5 - 80 * 0.2 / PX_PER_M  # box shorter than 80 % of its height
    assert hidden[covered].all() and not hidden[xy[:, 1] > wall + 1.6].any()
    err = np.abs(pos[:c, 1] - xy[:c, 1])  # metres, through the hidden frames too
    assert err[covered[:c]].max() < 0.1 and np.median(err) < 0.05
    # frames shrunk by less than the 20 % threshold are missed: at most half of 16 px (averaged)
    assert err.max() < 0.45
    assert np.abs(tracks["y_m"].to_numpy()[c - 1] - xy[c - 1, 1]) > 1.0  # the box bottom does not


def test_a_player_into_the_boards_behind_them_keeps_the_normal_closing_velocity_with_homographies() -> None:
    tracks, c, _ = _boards_run()
    vel = estimate_velocities(tracks, FPS, "kalman")
    plain, _ = find_impacts(tracks, vel, FPS, NHL, _event(c), game_id="g1", candidates=False, pre_window_frames=10)
    for w in (10, 20):
        head, _ = find_impacts(tracks, vel, FPS, NHL, _event(c), game_id="g1", candidates=False, H=H1,
                               pre_window_frames=w)
        assert head.closing_velocity_mps.iloc[0] == pytest.approx(5.0, abs=0.3)
    assert plain.closing_velocity_mps.iloc[0] < 2.5  # the stuck box bottom says "stopped"
    off, _ = find_impacts(tracks, vel, FPS, NHL, _event(c), game_id="g1", candidates=False, H=H1,
                          head_anchor="off", pre_window_frames=10)
    assert off.closing_velocity_mps.iloc[0] == pytest.approx(plain.closing_velocity_mps.iloc[0])


def test_head_anchoring_leaves_a_fully_visible_player_where_the_boxes_put_him() -> None:
    tracks, c, xy = _boards_run(edge_m=-5.0)  # nothing hidden
    pos, hidden = head_anchored_positions(tracks, H1, mode="hidden_only")
    assert not hidden.any()
    assert np.allclose(pos, tracks[["x_m", "y_m"]].to_numpy())
    avg, _ = head_anchored_positions(tracks, H1)
    assert np.abs(avg[:c] - xy[:c]).max() < 0.05


@pytest.mark.parametrize(("field", "value"), [("head_anchor", "feet"), ("head_mode", "max"),
                                              ("head_shrink_tol", 1.5), ("match_frame_tolerance", -1)])
def test_invalid_head_anchor_settings_name_the_field(field: str, value: object) -> None:
    with pytest.raises(RinkflowError, match=field):
        ImpactConfig(**{field: value})


def _head_on_with_hidden_legs(hide_frames: int = 8, hide_px: float = 30.0):
    """Player 1 at +4.6 m/s meets player 2 at −3.0 m/s head-on along x (closing 7.6 m/s);
    over the last ``hide_frames`` frames before contact player 2's legs are hidden (box bottom
    raised by ``hide_px``), as behind a nearer body. Returns (tracks, contact frame)."""
    n = 60
    t = np.arange(n) / FPS
    a = np.stack([-5 + 4.6 * t, np.full(n, 1.0)], axis=1)
    b = np.stack([5 - 3.0 * t, np.full(n, 1.0)], axis=1)
    c = int(np.flatnonzero(b[:, 0] - a[:, 0] <= 0.6)[0])
    a[c:], b[c:] = a[c], b[c]
    rng = np.random.default_rng(3)
    parts = []
    for tid, team, xy in ((1, "light", a), (2, "dark", b)):
        u, v = 640 + PX_PER_M * xy[:, 0], 500 - PX_PER_M * xy[:, 1]
        y2 = v.copy()
        if tid == 2:
            y2[c - hide_frames:c + 1] -= hide_px
        box = np.stack([u - 15, v - 80, u + 15, y2], axis=1) + rng.normal(0, 0.3, (n, 4))
        parts.append(pd.DataFrame({
            "frame": np.arange(n), "track_id": tid, "player_id": f"p{tid}", "team": team, "role": "player",
            "x1": box[:, 0], "y1": box[:, 1], "x2": box[:, 2], "y2": box[:, 3], "score": 0.9,
            "x_m": ((box[:, 0] + box[:, 2]) / 2 - 640) / PX_PER_M, "y_m": (500 - box[:, 3]) / PX_PER_M,
        }))
    return pd.concat(parts, ignore_index=True), c


def test_a_head_on_hit_with_the_rear_players_legs_hidden_keeps_its_closing_velocity_with_homographies() -> None:
    tracks, c = _head_on_with_hidden_legs()
    vel = estimate_velocities(tracks, FPS, "kalman")
    ev = pd.DataFrame({"event_id": ["e1"], "game_id": "g1", "frame": [c], "player_a_track_id": [1],
                       "player_b_track_id": [2], "contact_type": ["shoulder"]})
    head, pim = find_impacts(tracks, vel, FPS, NHL, ev, game_id="g1", candidates=False, H=H1)
    assert head.closing_velocity_mps.iloc[0] == pytest.approx(7.6, abs=0.3)
    assert pim.set_index("side").loc["b", "vy_mps"] == pytest.approx(0.0, abs=0.3)
    _, pim_raw = find_impacts(tracks, vel, FPS, NHL, ev, game_id="g1", candidates=False, occlusion_iou=1.0)
    assert abs(pim_raw.set_index("side").loc["b", "vy_mps"]) > 1.0  # the raised box bottom reads as motion
