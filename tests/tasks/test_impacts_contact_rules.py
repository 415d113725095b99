"""Candidate rules of issue 6 round 5: the contact frame of a pair that slows into the hit,
boards candidates whose approach never reaches the boards, the optional slow-closing gate and
the closing-speed reach of the pair search."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
import pytest
from test_impacts_boards import _boards_run
from test_impacts_gaps import _boards_stop
from test_impacts_impulse import FPS, H1, E, _candidates, _paths, _track

from tasks.impacts import ImpactConfig, find_impacts
from tasks.impacts.core import player_contact_candidates
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError


def _braking_hit(v_fast: float = 7.0, v_slow: float = 1.5, brake_m: float = 1.0, n: int = 90,
                 contact_m: float = 0.56, noise: float = 0.01, seed: int = 3) -> tuple[pd.DataFrame, int | None]:
    """Light player a skates at ``v_fast`` m/s at dark player b (standing), brakes to
    ``v_slow`` once the centres are ``brake_m`` apart, and hits b (restitution E) at
    ``contact_m`` (frame c). Carried forward from the first near frame at full speed, the
    approach touches well before c."""
    rng = np.random.default_rng(seed)
    a, b = np.zeros((n, 2)), np.zeros((n, 2))
    a[0], b[0] = (-5.0, 0.0), (0.0, 0.0)
    va, vb = np.array([v_fast, 0.0]), np.zeros(2)
    c = None
    closing = math.nan
    for k in range(1, n):
        a[k], b[k] = a[k - 1] + va / FPS, b[k - 1] + vb / FPS
        d = float(np.hypot(*(b[k] - a[k])))
        if c is None and d <= brake_m and va[0] > v_slow:
            va = np.array([v_slow, 0.0])
        if c is None and d <= contact_m:
            c = k
            closing = float(va[0] - vb[0])
            va, vb = va - (1 + E) * closing / 2 * np.array([1.0, 0.0]), vb + (1 + E) * closing / 2 * np.array([1.0, 0.0])
    fr = np.arange(n)
    tracks = pd.concat([_track(1, "light", a + rng.normal(0, noise, a.shape), fr),
                        _track(2, "dark", b + rng.normal(0, noise, b.shape), fr)], ignore_index=True)
    return tracks, c


def test_a_pair_that_slows_into_the_hit_gets_its_contact_frame_from_the_closest_frame() -> None:
    tracks, c = _braking_hit()
    assert c is not None
    err = {}
    for mode in ("carry", "later_pairs"):
        imp, _ = _candidates(tracks, H=None, contact_frame=mode)
        pp = imp[imp["kind"] == "player-player"]
        assert len(pp) == 1, mode
        err[mode] = abs(int(pp["frame"].iloc[0]) - c)
    assert err["later_pairs"] <= 2
    assert err["carry"] > err["later_pairs"]


def test_head_on_and_angled_hits_stay_candidates_at_their_contact_frame_with_the_new_defaults() -> None:
    for p0b, vb in (((4.0, 0.0), (-3.0, 0.0)), ((4.0, 0.3), (-2.0, 0.0))):
        tracks, c, closing, _, _ = _paths((-4.0, 0.0), (5.0, 0.0), p0b, vb, noise=0.01)
        imp, _ = _candidates(tracks, H=None)
        assert len(imp) == 1 and imp["kind"].iloc[0] == "player-player", p0b
        assert abs(int(imp["frame"].iloc[0]) - c) <= 2
        if p0b[1] == 0.0:  # (the angled one's closing is the impact-parameter estimate's, not this rule's)
            assert imp["closing_velocity_mps"].iloc[0] == pytest.approx(closing, abs=0.3)


def test_a_close_pass_is_still_no_candidate_with_the_new_defaults() -> None:
    tracks, c, _, _, _ = _paths((-4.0, 0.0), (5.0, 0.0), (4.0, 0.7), (-3.0, 0.0), contact_m=0.0, hit=False,
                                noise=0.01)
    assert c is None
    imp, _ = _candidates(tracks, H=None)
    assert len(imp) == 0


def test_a_boards_candidate_whose_approach_never_reaches_the_boards_is_dropped() -> None:
    # slow (2 m/s) into the boards, the track lost 1.5 m from them: the stop rule proposes it
    # (reach 1.0 m + 10 frames at 2 m/s), carried forward it ends ≈ 0.9 m short of them
    for short_m, reaches in ((1.2, False), (0.5, True)):
        tr, c = _boards_stop(vy=-2.0, stop_short_m=short_m)
        vel = estimate_velocities(tr, FPS, "kalman")
        kept, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities", max_boards_miss_m=None)
        gated, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities", max_boards_miss_m=0.4)
        assert (kept["kind"] == "player-boards").sum() == 1, short_m
        assert (gated["kind"] == "player-boards").sum() == int(reaches), short_m
        if reaches:
            assert abs(int(gated["frame"].iloc[0]) - c) <= 3
    # a player reaching the boards is kept, at the carried-forward contact frame (boards: ``carry``)
    tracks, c, _ = _boards_run(n=70, vy=-5.0, edge_m=1.5)
    H = np.broadcast_to(H1, (len(tracks), 3, 3))
    head, _ = find_impacts(tracks, estimate_velocities(tracks, FPS, "kalman"), FPS, NHL, game_id="g", H=H,
                           max_boards_miss_m=0.4)
    boards = head[head["kind"] == "player-boards"]
    assert len(boards) == 1 and abs(int(boards["frame"].iloc[0]) - c) <= 3


def test_the_slow_closing_gate_drops_a_slow_hit_only_when_asked() -> None:
    tracks, c, closing, _, _ = _paths((-2.0, 0.0), (0.8, 0.0), (2.0, 0.0), (0.0, 0.0), n=150, noise=0.003)
    assert c is not None and closing == pytest.approx(0.8, abs=0.05)
    kept, _ = _candidates(tracks, H=None)
    assert (kept["kind"] == "player-player").sum() == 1
    dropped, _ = _candidates(tracks, H=None, min_candidate_closing_mps=1.2)
    assert (dropped["kind"] == "player-player").sum() == 0


def test_the_reach_rule_counts_a_fast_pair_just_outside_the_contact_band_as_near() -> None:
    # one frame: centres 1.2 m apart closing at 12 m/s (0.4 m a frame), outside 0.9 m
    vel = pd.DataFrame({"frame": [10, 10], "track_id": [1, 2], "x_m": [0.0, 1.2], "y_m": [0.0, 0.0],
                        "vx_mps": [6.0, -6.0], "vy_mps": [0.0, 0.0]})
    meta = pd.DataFrame({"track_id": [1, 2], "team": ["light", "dark"], "role": ["player", "player"]})
    assert player_contact_candidates(vel, meta, ImpactConfig()) == []
    assert player_contact_candidates(vel, meta, ImpactConfig(contact_reach_frames=1.0), fps=FPS) == [(10, 10, 1, 2)]
    slow = vel.assign(vx_mps=[1.0, -1.0])
    assert player_contact_candidates(slow, meta, ImpactConfig(contact_reach_frames=1.0), fps=FPS) == []


@pytest.mark.parametrize(("field", "value"), [
    ("contact_frame", "first"), ("min_candidate_closing_mps", -1.0), ("min_candidate_closing_mps", math.nan),
    ("max_boards_miss_m", 0.0), ("contact_reach_frames", -1.0), ("contact_reach_frames", math.inf),
])
def test_impact_config_rejects_bad_round5_settings_naming_the_field(field: str, value: Any) -> None:
    with pytest.raises(VelocityArgumentError, match=field):
        ImpactConfig(**{field: value})
