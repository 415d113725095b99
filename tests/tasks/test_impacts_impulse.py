"""Impacts: the velocity change across a contact (impulse) as evidence and as the line of centres."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from test_impacts_boards import _boards_run  # the constructed boards run, shared

from tasks.impacts import ImpactConfig, find_impacts, impulse_ratio, relative_velocity_change
from tasks.impacts.core import _fuse_impulse_direction
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0
E = 0.2  # restitution of the constructed hits


def _track(tid: int, team: str, xy: np.ndarray, frames: np.ndarray) -> pd.DataFrame:
    # a fake image: 20 px per metre, boxes 30 × 80 px standing on the foot point
    u, v = 640 + 20 * xy[:, 0], 500 - 20 * xy[:, 1]
    return pd.DataFrame({
        "frame": frames, "track_id": tid, "player_id": f"p{tid}", "team": team, "role": "player",
        "x1": u - 15, "y1": v - 80, "x2": u + 15, "y2": v, "score": 0.9,
        "foot_u_px": u, "foot_v_px": v, "x_m": xy[:, 0], "y_m": xy[:, 1],
    })


def _paths(p0a, va, p0b, vb, n=90, contact_m=0.56, hit=True, noise=0.0, seed=0):
    """Two players at constant velocity; with ``hit`` an equal-mass collision with
    restitution E when the centres first come within contact_m (frame c), else they pass."""
    rng = np.random.default_rng(seed)
    va, vb = np.asarray(va, float), np.asarray(vb, float)
    a, b = np.zeros((n, 2)), np.zeros((n, 2))
    a[0], b[0] = p0a, p0b
    c = None
    closing = math.nan
    for k in range(1, n):
        a[k], b[k] = a[k - 1] + va / FPS, b[k - 1] + vb / FPS
        d = b[k] - a[k]
        if c is None and np.hypot(*d) <= contact_m:
            c = k
            u = d / np.hypot(*d)
            closing = float((va - vb) @ u)
            if hit:
                va = va - (1 + E) * closing / 2 * u
                vb = vb + (1 + E) * closing / 2 * u
    fr = np.arange(n)
    tracks = pd.concat([
        _track(1, "light", a + rng.normal(0, noise, a.shape), fr),
        _track(2, "dark", b + rng.normal(0, noise, b.shape), fr),
    ], ignore_index=True)
    return tracks, c, closing, a, b


PX_PER_M = 20.0
#: image → rink of the fake image: u = 640 + 20 x, v = 500 − 20 y
H1 = np.array([[1 / PX_PER_M, 0.0, -640 / PX_PER_M], [0.0, -1 / PX_PER_M, 500 / PX_PER_M], [0.0, 0.0, 1.0]])


def _candidates(tracks: pd.DataFrame, **kw):
    vel = estimate_velocities(tracks, FPS, "kalman")
    return find_impacts(tracks, vel, FPS, NHL, game_id="g", **kw)


def test_a_head_on_hit_is_a_candidate_with_an_impulse_ratio_near_one_plus_restitution() -> None:
    tracks, c, closing, _, _ = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.0), (-3.0, 0.0), noise=0.01)
    imp, _ = _candidates(tracks, H=None)
    assert len(imp) == 1 and imp["kind"].iloc[0] == "player-player"
    assert abs(int(imp["frame"].iloc[0]) - c) <= 2
    assert imp["closing_velocity_mps"].iloc[0] == pytest.approx(closing, abs=0.3)
    ratio = imp.attrs["impulse_ratio"][imp["impact_id"].iloc[0]]
    assert ratio == pytest.approx(1 + E, abs=0.15)


def test_a_near_pass_that_keeps_both_velocities_is_not_a_candidate() -> None:
    # impact parameter 0.7 m: the centres pass 0.7 m apart (within contact_distance_m = 0.9)
    tracks, c, _, a, b = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.7), (-3.0, 0.0), contact_m=0.0, hit=False,
                                noise=0.01)
    assert c is None and np.min(np.hypot(*(b - a).T)) == pytest.approx(0.7, abs=0.01)
    unfiltered, _ = _candidates(tracks, H=None, min_impulse_ratio=0.0, max_miss_distance_m=None)
    assert len(unfiltered) == 1  # the distance / closing rules alone take it for a contact
    assert unfiltered.attrs["impulse_ratio"][unfiltered["impact_id"].iloc[0]] < 0.3
    imp, _ = _candidates(tracks, H=None)
    assert len(imp) == 0


def test_the_relative_velocity_change_of_noiseless_piecewise_lines_is_exact() -> None:
    fr = np.arange(60)
    t = fr / FPS
    xa = np.stack([4.0 * t, np.zeros(60)], axis=1)
    xb = np.stack([3.0 - 2.0 * t, 0.5 * t], axis=1)
    c = 30
    xa[c:] = xa[c] + np.outer(t[c:] - t[c], [1.0, 1.0])
    xb[c:] = xb[c] + np.outer(t[c:] - t[c], [-1.0, -0.5])
    delta = relative_velocity_change((fr, xa), (fr, xb), c, c, FPS, 20, 12)
    assert delta is not None
    # before: va − vb = (6, −0.5); after: (2, 1.5)
    assert np.allclose(delta, [-4.0, 2.0], atol=1e-9)
    assert impulse_ratio((fr, xa), (fr, xb), c, c, FPS, 20, 12, closing_mps=4.0) == pytest.approx(math.hypot(4, 2) / 4)
    assert relative_velocity_change((fr[:32], xa[:32]), (fr, xb), c, c, FPS) is None  # no post-contact window


def test_a_large_impulse_sets_the_line_of_centres_of_an_angled_hit() -> None:
    dv = np.array([6.0, 0.0])
    theta = math.radians(50.0)
    n = np.array([math.cos(theta), math.sin(theta)])
    true_closing = float(dv @ n)
    delta = -(1 + E) * true_closing * n * 10  # a very clear impulse along −n
    # the impact-parameter estimate is off (head-on); the impulse direction wins
    fused = _fuse_impulse_direction(dv, float(np.hypot(*dv)), delta, noise_mps=1.0)
    assert fused == pytest.approx(true_closing, rel=0.02)
    # a tiny impulse leaves the impact-parameter estimate nearly unchanged
    small = _fuse_impulse_direction(dv, 5.0, delta / 1000, noise_mps=4.0)
    assert small == pytest.approx(5.0, abs=0.01)


def test_the_impulse_direction_recovers_an_angled_hit_where_positions_are_biased() -> None:
    tracks, c, closing, _, _ = _paths((-4.0, -0.2), (6.0, 0.0), (4.0, 0.2), (-2.0, 0.0), noise=0.005)
    # foot points of player 2 biased 0.35 m sideways (e.g. the stick side of the box)
    biased = tracks.copy()
    sel = biased["track_id"] == 2
    biased.loc[sel, "y_m"] += 0.35
    ev = pd.DataFrame({"event_id": ["e"], "game_id": "g", "frame": [c], "player_a_track_id": [1],
                       "player_b_track_id": [2], "contact_type": ["shoulder"]})
    vel = estimate_velocities(biased, FPS, "kalman")
    err = {}
    for method in ("impact_parameter", "impulse"):
        imp, _ = find_impacts(biased, vel, FPS, NHL, ev, game_id="g", candidates=False, closing_method=method)
        err[method] = abs(float(imp["closing_velocity_mps"].iloc[0]) - closing)
    assert err["impulse"] < err["impact_parameter"]
    assert err["impulse"] < 0.5


@pytest.mark.parametrize(("field", "value"), [
    ("min_impulse_ratio", -0.1), ("min_impulse_ratio", math.nan), ("impulse_noise_mps", 0.0),
    ("max_miss_distance_m", 0.0), ("post_window_frames", 2), ("candidate_source", "pixels"),
    ("candidate_window_frames", 14), ("closing_method", "nearest"),
])
def test_impact_config_rejects_bad_impulse_and_candidate_settings_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(VelocityArgumentError, match=field):
        ImpactConfig(**{field: value})


def test_a_player_whose_box_bottom_freezes_at_the_boards_is_a_candidate_only_from_head_anchored_positions() -> None:
    tracks, c, _ = _boards_run(n=70, vy=-5.0, edge_m=1.5)
    H = np.broadcast_to(H1, (len(tracks), 3, 3))
    vel = estimate_velocities(tracks, FPS, "kalman")
    table, _ = find_impacts(tracks, vel, FPS, NHL, game_id="g", H=H, candidate_source="velocities")
    head, _ = find_impacts(tracks, vel, FPS, NHL, game_id="g", H=H)
    assert (table["kind"] == "player-boards").sum() == 0  # the box bottom stops 1.5 m short
    boards = head[head["kind"] == "player-boards"]
    assert len(boards) == 1 and abs(int(boards["frame"].iloc[0]) - c) <= 3
    assert boards["closing_velocity_mps"].iloc[0] == pytest.approx(5.0, abs=0.5)


def test_a_robust_pre_impact_line_ignores_two_occluded_positions_just_before_contact() -> None:
    from tasks.impacts import pre_impact_velocity

    fr = np.arange(40)
    rng = np.random.default_rng(3)
    xy = np.stack([3.0 * fr / FPS, np.zeros(40)], axis=1) + rng.normal(0, 0.02, (40, 2))
    xy[28:30, 0] -= 0.6  # the box cut by the opponent in front: the centre jumps back
    lsq = pre_impact_velocity(fr, xy, 30, FPS, 20, sigma_m=0.02)
    hub = pre_impact_velocity(fr, xy, 30, FPS, 20, sigma_m=0.02, loss="huber")
    assert abs(hub.v_mps[0] - 3.0) < 0.15 < abs(lsq.v_mps[0] - 3.0)
    with pytest.raises(VelocityArgumentError, match="loss"):
        pre_impact_velocity(fr, xy, 30, FPS, 20, loss="l2")
