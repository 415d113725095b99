"""Impacts from the tracks' own foot points (``ImpactConfig.foot_point``, issue 6 round 6): a
detector that predicts the skates' ground contact gives ``foot_u_px`` / ``foot_v_px`` that the
box-based positions do not follow."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from test_impacts_impulse import FPS, H1, PX_PER_M, _candidates, _paths

from tasks.impacts import ImpactConfig, find_impacts
from tasks.impacts.core import _tracker_positions
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError


def _with_bad_boxes(tracks: pd.DataFrame, seed: int = 5, sd_px: float = 8.0) -> pd.DataFrame:
    """The same tracks with box bottoms (and tops: the box height is kept) jittered by
    N(0, sd_px) vertically per row — strides, sticks, an opponent hiding the skates — while
    foot_u_px / foot_v_px keep the true contact points."""
    rng = np.random.default_rng(seed)
    out = tracks.copy()
    dv = rng.normal(0, sd_px, len(out))
    out["y1"] += dv
    out["y2"] += dv
    return out


def _upstream(c: int) -> pd.DataFrame:
    return pd.DataFrame({"event_id": ["e1"], "game_id": "g", "frame": [c], "player_a_track_id": [1],
                         "player_b_track_id": [2], "contact_type": ["shoulder"]})


def test_tracker_foot_points_measure_the_closing_velocity_the_jittered_boxes_blur() -> None:
    tracks, c, closing, _, _ = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.0), (-3.0, 0.0), noise=0.0)
    assert c is not None
    bad = _with_bad_boxes(tracks)
    H = np.broadcast_to(H1, (int(bad["frame"].max()) + 1, 3, 3))
    vel = estimate_velocities(bad, FPS, "kalman")
    err = {}
    for fp in ("boxes", "tracker"):
        imp, _ = find_impacts(bad, vel, FPS, NHL, _upstream(c), game_id="g", candidates=False, H=H, foot_point=fp)
        assert len(imp) == 1, fp
        err[fp] = abs(float(imp["closing_velocity_mps"].iloc[0]) - closing)
    assert err["tracker"] < 0.3
    assert err["tracker"] < err["boxes"]


def test_tracker_foot_points_find_the_hit_as_a_candidate() -> None:
    tracks, c, closing, _, _ = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.0), (-3.0, 0.0), noise=0.0)
    H = np.broadcast_to(H1, (int(tracks["frame"].max()) + 1, 3, 3))
    imp, _ = _candidates(_with_bad_boxes(tracks), H=H, foot_point="tracker")
    pp = imp[imp["kind"] == "player-player"]
    assert len(pp) == 1
    assert abs(int(pp["frame"].iloc[0]) - c) <= 2
    assert float(pp["closing_velocity_mps"].iloc[0]) == pytest.approx(closing, abs=0.3)


def test_tracker_positions_project_the_foot_point_and_fall_back_to_the_table() -> None:
    tracks, _, _, a, _ = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.0), (-3.0, 0.0), n=20)
    moved = tracks.assign(foot_v_px=tracks["foot_v_px"] - PX_PER_M)  # one metre further from the camera
    xy = _tracker_positions(moved, H1)
    np.testing.assert_allclose(xy[:20], a + np.array([0.0, 1.0]), atol=1e-9)
    np.testing.assert_allclose(_tracker_positions(moved, None), moved[["x_m", "y_m"]].to_numpy())
    nan_h = np.full((20, 3, 3), np.nan)
    assert np.isnan(_tracker_positions(moved, nan_h)).all()


def test_contact_foot_points_apply_only_to_rows_the_detector_gave() -> None:
    tracks, c, closing, _, _ = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.2), (-3.0, 0.0), noise=0.0)
    bad = _with_bad_boxes(tracks)
    H = np.broadcast_to(H1, (int(bad["frame"].max()) + 1, 3, 3))
    vel = estimate_velocities(bad, FPS, "kalman")
    res = {}
    for src in ("detector", "box"):
        t = bad.assign(foot_source=src)
        imp, _ = find_impacts(t, vel, FPS, NHL, _upstream(c), game_id="g", candidates=False, H=H, foot_point="contact")
        res[src] = float(imp["closing_velocity_mps"].iloc[0])
    boxes, _ = find_impacts(bad, vel, FPS, NHL, _upstream(c), game_id="g", candidates=False, H=H, foot_point="boxes")
    default, _ = find_impacts(bad.assign(foot_source="box"), vel, FPS, NHL, _upstream(c), game_id="g",
                              candidates=False, H=H)  # the default is 'contact': boxes (and their bias) here
    assert float(default["closing_velocity_mps"].iloc[0]) == pytest.approx(float(boxes["closing_velocity_mps"].iloc[0]))
    tracker, _ = find_impacts(bad, vel, FPS, NHL, _upstream(c), game_id="g", candidates=False, H=H,
                              foot_point="tracker")
    assert res["box"] == pytest.approx(float(boxes["closing_velocity_mps"].iloc[0]))
    assert res["detector"] == pytest.approx(float(tracker["closing_velocity_mps"].iloc[0]))
    assert abs(res["detector"] - closing) < abs(res["box"] - closing)


def test_foot_point_is_validated() -> None:
    with pytest.raises(VelocityArgumentError, match="foot_point"):
        ImpactConfig(foot_point="centre")


def test_tracker_foot_points_trust_the_positions_more_by_default() -> None:
    # an angled hit (b 0.2 m off a's line): with exact foot points the impact parameter is
    # real, so shrinking it by the boxes' 0.4 m foot-point bias overstates the closing
    tracks, c, closing, _, _ = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.2), (-3.0, 0.0), noise=0.0)
    H = np.broadcast_to(H1, (int(tracks["frame"].max()) + 1, 3, 3))
    vel = estimate_velocities(tracks, FPS, "kalman")
    assert ImpactConfig(foot_point="boxes").bias_m == 0.4 and ImpactConfig(foot_point="tracker").bias_m == 0.1
    assert ImpactConfig(foot_point="tracker", position_bias_m=0.4).bias_m == 0.4
    err = {}
    for bias in (None, 0.4):
        imp, _ = find_impacts(tracks, vel, FPS, NHL, _upstream(c), game_id="g", candidates=False, H=H,
                              foot_point="tracker", position_bias_m=bias)
        err[bias] = abs(float(imp["closing_velocity_mps"].iloc[0]) - closing)
    assert err[None] < err[0.4] - 0.15
