"""Impacts: pre-impact velocity, closing velocity, contact candidates and upstream events."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tasks.errors import VelocityError
from tasks.impacts import (
    IMPACT_COLUMNS,
    PLAYER_IMPACT_COLUMNS,
    ImpactEventsError,
    UnmatchedEventError,
    find_impacts,
    load_impact_events,
    pre_impact_velocity,
)
from tasks.rink import NHL
from tasks.velocity import estimate_velocities

FPS = 30.0


def _track(tid: int, team: str, xy: np.ndarray, frames: np.ndarray) -> pd.DataFrame:
    # a fake image: 20 px per metre, boxes 30 × 80 px standing on the foot point
    u, v = 640 + 20 * xy[:, 0], 500 - 20 * xy[:, 1]
    return pd.DataFrame({
        "frame": frames, "track_id": tid, "player_id": f"p{tid}", "team": team, "role": "player",
        "x1": u - 15, "y1": v - 80, "x2": u + 15, "y2": v, "score": 0.9,
        "foot_u_px": u, "foot_v_px": v, "x_m": xy[:, 0], "y_m": xy[:, 1],
    })


def _collide(p0a, va, p0b, vb, n=90, contact_m=0.6, noise=0.01, seed=0):
    """Two players at constant velocity until their centres are contact_m apart, then stopped."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    a = np.asarray(p0a) + np.outer(t, va)
    b = np.asarray(p0b) + np.outer(t, vb)
    c = int(np.flatnonzero(np.linalg.norm(b - a, axis=1) <= contact_m)[0])
    a[c:] = a[c]
    b[c:] = b[c]
    fr = np.arange(n)
    tracks = pd.concat([
        _track(1, "light", a + rng.normal(0, noise, a.shape), fr),
        _track(2, "dark", b + rng.normal(0, noise, b.shape), fr),
    ], ignore_index=True)
    return tracks, c, a, b


def _run(tracks: pd.DataFrame, **kw):
    vel = estimate_velocities(tracks, FPS, "kalman")
    return find_impacts(tracks, vel, FPS, NHL, game_id="g1", **kw)


def test_pre_impact_fit_recovers_a_constant_velocity_and_uses_no_frame_after_contact() -> None:
    fr = np.arange(40)
    xy = np.stack([2.0 * fr / FPS, -1.0 * fr / FPS], axis=1)
    xy[21:] = 99.0  # after contact: nonsense that must not leak in
    pre = pre_impact_velocity(fr, xy, 20, FPS, 10, sigma_m=0.01)
    assert np.allclose(pre.v_mps, [2.0, -1.0]) and np.allclose(pre.xy_m, xy[20])
    assert pre.n_frames == 11
    diff = pre_impact_velocity(fr, xy, 20, FPS, 10, method="difference", sigma_m=0.01)
    assert np.allclose(diff.v_mps, [2.0, -1.0])


def test_a_parabola_fit_follows_an_acceleration_into_the_hit() -> None:
    fr = np.arange(40)
    t = fr / FPS
    xy = np.stack([3.0 * t + 2.0 * t**2, np.zeros(40)], axis=1)  # 3 m/s + 4 m/s² acceleration
    line = pre_impact_velocity(fr, xy, 30, FPS, 10, sigma_m=0.01)
    parab = pre_impact_velocity(fr, xy, 30, FPS, 10, sigma_m=0.01, order=2)
    assert parab.v_mps[0] == pytest.approx(3.0 + 4.0 * 1.0, abs=1e-6)
    assert line.v_mps[0] < parab.v_mps[0] - 0.5  # the line lags by half the window
    assert parab.v_cov[0, 0] > line.v_cov[0, 0]


def test_pre_impact_velocity_names_the_track_when_the_window_is_empty() -> None:
    fr = np.arange(5)
    with pytest.raises(VelocityError, match=r"track 9: pre-impact fit over frames 0–30 needs ≥ 6 finite positions, found 5"):
        pre_impact_velocity(fr, np.zeros((5, 2)), 30, FPS, 10, sigma_m=0.01, track_id=9)


def test_a_head_on_collision_is_found_with_its_closing_velocity() -> None:
    tracks, c, _, _ = _collide((-5, 1), (4.6, 0.0), (5, 1), (-3.0, 0.0))
    imp, pim = _run(tracks)
    assert list(imp.columns) == list(IMPACT_COLUMNS)
    assert list(pim.columns) == list(PLAYER_IMPACT_COLUMNS)
    pp = imp[imp.kind == "player-player"]
    assert len(pp) == 1
    row = pp.iloc[0]
    assert abs(row.frame - c) <= 2
    assert row.closing_velocity_mps == pytest.approx(7.6, abs=0.15)
    assert row.relative_speed_mps == pytest.approx(7.6, abs=0.15)
    assert row.band == "high" and row.source == "candidate" and row.confidence > 0.8
    players = pim[pim.impact_id == row.impact_id].set_index("side")
    assert players.loc["a", "speed_mps"] == pytest.approx(4.6, abs=0.15)
    assert players.loc["b", "vx_mps"] == pytest.approx(-3.0, abs=0.15)
    assert players.loc["a", "band"] == "medium" and players.loc["b", "team"] == "dark"


def test_an_angled_collision_counts_only_the_velocity_along_the_line_of_centres() -> None:
    tracks, _, a, b = _collide((-6, 0), (5.0, 0.0), (0.8, -5), (0.0, 4.0))
    imp, _ = _run(tracks, position_bias_m=0.0)  # precise positions: no shrinkage
    pp = imp[imp.kind == "player-player"]
    assert len(pp) == 1
    dv = np.array([5.0, 0.0]) - np.array([0.0, 4.0])
    u = dv / np.linalg.norm(dv)
    beta = u[0] * (b[0] - a[0])[1] - u[1] * (b[0] - a[0])[0]  # impact parameter of the approach
    expected = float(np.linalg.norm(dv) * np.sqrt(1 - beta**2 / 0.6**2))
    assert pp.closing_velocity_mps.iloc[0] == pytest.approx(expected, abs=0.2)
    assert pp.relative_speed_mps.iloc[0] == pytest.approx(np.hypot(5, 4), abs=0.2)
    assert expected < np.hypot(5, 4) - 1.0  # clearly oblique
    f = int(pp.frame.iloc[0])
    n = (b[f] - a[f]) / np.linalg.norm(b[f] - a[f])  # the literal line of centres at that frame
    lit, _ = _run(tracks, closing_method="positions")
    assert lit[lit.kind == "player-player"].closing_velocity_mps.iloc[0] == pytest.approx(float(dv @ n), abs=0.4)


def test_teammates_passing_close_are_not_candidates_unless_asked() -> None:
    tracks, _, _, _ = _collide((-5, 1), (4.0, 0.0), (5, 1), (-3.0, 0.0))
    tracks["team"] = "light"
    imp, _ = _run(tracks)
    assert (imp.kind == "player-player").sum() == 0
    imp2, _ = _run(tracks, opposing_only=False)
    assert (imp2.kind == "player-player").sum() == 1


def test_a_player_into_the_boards_gives_the_normal_component() -> None:
    n = 60
    t = np.arange(n) / FPS
    wall = -NHL.half_width_m
    xy = np.stack([2.0 * t, wall + 6 - 5.0 * t], axis=1)
    c = int(np.flatnonzero(xy[:, 1] <= wall + 0.4)[0])
    xy[c:] = xy[c]
    tracks = _track(3, "dark", xy + np.random.default_rng(1).normal(0, 0.01, xy.shape), np.arange(n))
    imp, pim = _run(tracks)
    bd = imp[imp.kind == "player-boards"]
    assert len(bd) == 1
    assert abs(bd.frame.iloc[0] - c) <= 3
    assert bd.closing_velocity_mps.iloc[0] == pytest.approx(5.0, abs=0.15)
    assert bd.relative_speed_mps.iloc[0] == pytest.approx(np.hypot(2, 5), abs=0.15)
    assert pd.isna(bd.track_b.iloc[0]) and len(pim) == 1


def test_upstream_events_by_track_id_and_image_point_carry_severity_context(tmp_path: Path) -> None:
    tracks, c, _, _ = _collide((-5, 1), (4.0, 0.0), (5, 1), (-3.0, 0.0))
    box_b = tracks[(tracks.track_id == 2) & (tracks.frame == c)].iloc[0]
    events = [
        {"event_id": "e1", "game_id": "g1", "frame": c, "player_a_track_id": 1, "player_b_track_id": 2,
         "contact_type": "shoulder", "head_location": "side", "direction": "centre"},
        {"event_id": "e2", "game_id": "g1", "t_s": c / FPS, "player_a_track_id": 1,
         "player_b_u_px": float(box_b.x1 + 5), "player_b_v_px": float(box_b.y1 + 10), "contact_type": "elbow"},
        {"event_id": "e3", "game_id": "other", "frame": 3, "player_a_track_id": 1},
    ]
    path = tmp_path / "events.json"
    path.write_text(json.dumps({"events": events}))
    imp, pim = _run(tracks, upstream_events=str(path), candidates=False)
    assert imp.upstream_event_id.tolist() == ["e1", "e2"]
    assert (imp.source == "upstream").all() and (imp.track_b == 2).all()
    assert imp.contact_type.tolist() == ["shoulder", "elbow"]
    assert imp.head_location.iloc[0] == "side" and imp.direction.iloc[0] == "centre"
    assert np.allclose(imp.closing_velocity_mps, 7.0, atol=0.15)
    assert len(pim) == 4


def test_an_event_whose_point_matches_no_box_names_row_game_and_frame(tmp_path: Path) -> None:
    tracks, c, _, _ = _collide((-5, 1), (4.0, 0.0), (5, 1), (-3.0, 0.0))
    path = tmp_path / "events.csv"
    pd.DataFrame([{"game_id": "g1", "frame": c, "player_a_u_px": 5.0, "player_a_v_px": 5.0}]).to_csv(path, index=False)
    with pytest.raises(UnmatchedEventError, match=rf"event row 0 \(event row0, game g1, frame {c}\): player_a point \(5, 5\) px matches no track box"):
        _run(tracks, upstream_events=str(path))
    pd.DataFrame([{"game_id": "g1", "frame": 500, "player_a_track_id": 1}]).to_csv(path, index=False)
    with pytest.raises(UnmatchedEventError, match=r"frame 500\): player_a track 1 has no box at this frame or in the 10 frames before \(it covers frames 0–89\)"):
        _run(tracks, upstream_events=str(path))


def test_malformed_event_files_give_specific_messages(tmp_path: Path) -> None:
    p = tmp_path / "e.csv"
    pd.DataFrame([{"game_id": "g", "frame": 1, "player_a_track_id": 1, "contact_type": "fist"}]).to_csv(p, index=False)
    with pytest.raises(ImpactEventsError, match=r"row 0 \(event row0\): contact_type='fist' is not one of shoulder"):
        load_impact_events(p)
    pd.DataFrame([{"game_id": "g", "player_a_track_id": 1}]).to_csv(p, index=False)
    with pytest.raises(ImpactEventsError, match="needs a 'frame' or a 't_s' column"):
        load_impact_events(p)
    pd.DataFrame([{"game_id": "g", "frame": 1.5, "player_a_track_id": 1}]).to_csv(p, index=False)
    with pytest.raises(ImpactEventsError, match=r"frame must be an integer, got 1\.5"):
        load_impact_events(p)
    with pytest.raises(ImpactEventsError, match="does not exist"):
        load_impact_events(tmp_path / "nope.parquet")
    df = pd.DataFrame([{"game_id": "g", "frame": 2, "player_a_track_id": 1, "player_b_track_id": 2}])
    df.to_parquet(tmp_path / "e.parquet")
    loaded = load_impact_events(tmp_path / "e.parquet")
    assert loaded.frame.iloc[0] == 2 and loaded.player_b_track_id.iloc[0] == 2


def test_no_tracks_give_empty_tables_with_the_contract_columns() -> None:
    tracks = _track(1, "light", np.zeros((0, 2)), np.zeros(0, dtype=int))
    vel = estimate_velocities(tracks, FPS)
    imp, pim = find_impacts(tracks, vel, FPS)
    assert len(imp) == 0 and list(imp.columns) == list(IMPACT_COLUMNS)
    assert len(pim) == 0 and list(pim.columns) == list(PLAYER_IMPACT_COLUMNS)


def test_unmatched_events_can_be_dropped_and_are_listed(tmp_path: Path) -> None:
    tracks, c, _, _ = _collide((-5, 1), (4.0, 0.0), (5, 1), (-3.0, 0.0))
    ev = pd.DataFrame([
        {"event_id": "ok", "game_id": "g1", "frame": c, "player_a_track_id": 1, "player_b_track_id": 2},
        {"event_id": "bad", "game_id": "g1", "frame": c, "player_a_track_id": 77},
    ])
    path = tmp_path / "ev.csv"
    ev.to_csv(path, index=False)
    imp, _ = _run(tracks, upstream_events=str(path), candidates=False, on_unmatched="drop")
    assert imp.upstream_event_id.tolist() == ["ok"]


def test_a_box_hidden_behind_a_nearer_body_is_left_out_of_the_pre_impact_fit() -> None:
    tracks, c, _, _ = _collide((-5, 1), (4.0, 0.0), (5, 1), (-3.0, 0.0))
    # player 1's last 4 frames before contact: its box sits behind player 2's (higher bottom
    # edge) and its reported position is garbage, as a half-hidden box would give
    rows = (tracks.track_id == 1) & tracks.frame.between(c - 3, c)
    other = tracks[(tracks.track_id == 2) & tracks.frame.between(c - 3, c)]
    tracks.loc[rows, ["x1", "y1", "x2", "y2"]] = other[["x1", "y1", "x2", "y2"]].to_numpy() - [0, 5, 0, 5]
    tracks.loc[rows, "x_m"] += 0.8
    ev = pd.DataFrame([{"game_id": "g1", "frame": c, "player_a_track_id": 1, "player_b_track_id": 2}])
    imp, _ = _run(tracks, upstream_events=ev, candidates=False)
    assert imp.closing_velocity_mps.iloc[0] == pytest.approx(7.0, abs=0.2)
    bad, _ = _run(tracks, upstream_events=ev, candidates=False, occlusion_iou=1.0, pre_loss="linear")
    assert abs(bad.closing_velocity_mps.iloc[0] - 7.0) > 0.5
    # the default robust (Huber) line copes with the garbage even without the masking
    robust, _ = _run(tracks, upstream_events=ev, candidates=False, occlusion_iou=1.0)
    assert robust.closing_velocity_mps.iloc[0] == pytest.approx(7.0, abs=0.3)


def test_overlapping_boxes_flag_a_contact_whose_foot_points_stay_apart() -> None:
    # the bodies meet but the (biased) foot points stay 1.2 m apart; the boxes overlap
    tracks, _, _, _ = _collide((-5, 1), (4.0, 0.0), (5, 1), (-3.0, 0.0), contact_m=1.2)
    tracks["x1"] -= 10
    tracks["x2"] += 10
    imp, _ = _run(tracks)
    assert (imp.kind == "player-player").sum() == 1
    off, _ = _run(tracks, overlap_iou=1.0)
    assert (off.kind == "player-player").sum() == 0
