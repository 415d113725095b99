"""Issue 6 round 8: merge candidates (a track that vanishes into a closing opponent's box),
pre-impact fits on the rows consistent with one path (``inlier_m`` / ``pre_inlier_m``), and
the spike-only glitch filter (``spike_m``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import pytest

from tasks.impacts import ImpactConfig, find_impacts
from tasks.impacts.core import (
    _path_inliers,
    disappearance_candidates,
    merge_contact_candidates,
    pre_impact_velocity,
)
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0


def _vanish(stop_frame: int = 30, gap_m: float = 2.1, closing: float = 6.0, n: int = 60,
            b_goes_on: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Light player 1 skates at ``closing`` m/s along x into dark player 2 (standing at the
    origin); player 1's rows stop at ``stop_frame``, ``gap_m`` from player 2 (its box merged into
    player 2's). With ``b_goes_on=False`` player 2's rows stop there too."""
    t = np.arange(n)
    xa = -gap_m - closing * (stop_frame - t) / FPS
    tb = t if b_goes_on else t[: stop_frame + 1]
    rows = [pd.DataFrame({"frame": t[: stop_frame + 1], "track_id": 1, "team": "light", "role": "player",
                          "x_m": xa[: stop_frame + 1], "y_m": 0.0}),
            pd.DataFrame({"frame": tb, "track_id": 2, "team": "dark", "role": "player", "x_m": 0.0, "y_m": 0.0})]
    tr = pd.concat(rows, ignore_index=True)
    tr["vx_mps"] = np.where(tr["track_id"] == 1, closing, 0.0)
    tr["vy_mps"] = 0.0
    meta = tr.groupby("track_id", as_index=False)[["team", "role"]].first()
    return tr.drop(columns=["team", "role"]), meta


def test_a_track_vanishing_into_a_closing_opponent_is_a_merge_candidate_the_stop_rule_misses() -> None:
    tr, meta = _vanish()  # lost 2.1 m out at 6 m/s: within 0.9 m after 1.2 m / 0.2 m per frame = 6 frames
    cfg = ImpactConfig()
    assert merge_contact_candidates(tr, meta, cfg, FPS) == [(38, 30, 1, 2)]  # 0.6 m apart after 7.5 frames
    assert disappearance_candidates(tr, meta, cfg) == []  # 2.1 m > overlap_distance_m 1.5
    # the reach bounds how early the stop may come: 5 frames cover 1 m, not 1.2
    assert merge_contact_candidates(tr, meta, ImpactConfig(merge_reach_frames=5), FPS) == []


@pytest.mark.parametrize("kw", [{"closing": 0.0}, {"closing": -3.0}, {"gap_m": 3.5}, {"stop_frame": 57},
                                {"b_goes_on": False}])
def test_no_merge_candidate_when_not_closing_too_far_at_the_clip_end_or_both_lost(kw: dict[str, Any]) -> None:
    tr, meta = _vanish(**kw)
    assert merge_contact_candidates(tr, meta, ImpactConfig(), FPS) == []


def test_teammates_and_interpolated_rows_are_no_merge_candidates() -> None:
    tr, meta = _vanish()
    meta2 = meta.assign(team="light")
    assert merge_contact_candidates(tr, meta2, ImpactConfig(), FPS) == []
    # bridged rows after the stop do not count as measurements: still a stop at frame 30
    extra = pd.DataFrame({"frame": np.arange(31, 40), "track_id": 1, "x_m": -2.1 + 6.0 * np.arange(1, 10) / FPS,
                          "y_m": 0.0, "vx_mps": 6.0, "vy_mps": 0.0})
    tr2 = pd.concat([tr.assign(interpolated=False), extra.assign(interpolated=True)], ignore_index=True)
    assert merge_contact_candidates(tr2, meta, ImpactConfig(), FPS) == [(38, 30, 1, 2)]


def test_find_impacts_reports_the_merge_candidate_by_default_and_not_when_off() -> None:
    tr, meta = _vanish()
    tr = tr.merge(meta, on="track_id").drop(columns=["vx_mps", "vy_mps"]).assign(score=0.9)
    vel = estimate_velocities(tr, FPS, "kalman")
    assert ImpactConfig().merge_candidates  # the default since issue 6 round 8
    on, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities")
    off, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities", merge_candidates=False)
    pp = on[on["kind"] == "player-player"]
    assert (off["kind"] == "player-player").sum() == 0
    assert len(pp) == 1
    assert int(pp["pre_end_frame"].iloc[0]) == 30  # the last frame both were seen
    assert 36 <= int(pp["frame"].iloc[0]) <= 39  # 2.1 m − 0.6 m at 6 m/s = 7.5 frames
    assert pp["closing_velocity_mps"].iloc[0] == pytest.approx(6.0, abs=0.3)


def _line(n: int = 21, v: tuple[float, float] = (4.0, -2.0), sd: float = 0.05, seed: int = 5,
          ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    f = np.arange(200, 200 + n)
    t = (f - f[-1]) / FPS
    return f, np.stack([1.0 + v[0] * t, 3.0 + v[1] * t], axis=1) + rng.normal(0, sd, (n, 2))


def test_a_run_of_rows_on_another_skater_is_left_out_of_the_fit() -> None:
    f, xy = _line()
    bad = xy.copy()
    bad[:7] += np.array([1.3, 0.6])  # the track sat on another skater before an identity step
    true_v = np.array([4.0, -2.0])
    plain = pre_impact_velocity(f, bad, int(f[-1]), FPS, 20, "fit", 0.05, loss="huber")
    robust = pre_impact_velocity(f, bad, int(f[-1]), FPS, 20, "fit", 0.05, loss="huber", inlier_m=0.4)
    assert np.hypot(*(plain.v_mps - true_v)) > 1.0
    assert np.hypot(*(robust.v_mps - true_v)) < 0.4
    assert robust.n_rejected == 7 and robust.n_frames == 14
    assert robust.frames_used is not None and robust.frames_used.tolist() == f[7:].tolist()


def test_a_clean_window_is_untouched_and_a_20_m_glitch_is_dropped() -> None:
    f, xy = _line(seed=9)
    plain = pre_impact_velocity(f, xy, int(f[-1]), FPS, 20, "fit", 0.05, loss="huber")
    robust = pre_impact_velocity(f, xy, int(f[-1]), FPS, 20, "fit", 0.05, loss="huber", inlier_m=0.4)
    assert robust.n_rejected == 0
    np.testing.assert_allclose(robust.v_mps, plain.v_mps)
    glitch = xy.copy()
    glitch[-3] += np.array([0.0, 20.0])
    keep = _path_inliers(f, glitch, 0.4)
    assert keep.sum() == 20 and not keep[-3]
    # never cut below the fit's minimum: a window that is all noise keeps its rows
    rng = np.random.default_rng(1)
    chaos = rng.normal(0, 3.0, (21, 2))
    assert pre_impact_velocity(f, chaos, int(f[-1]), FPS, 20, "fit", 0.05, inlier_m=0.4).n_frames == 21


def _head_on(glitch_frame: int | None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Light 1 at 6 m/s along x into dark 2 (standing at the origin), contact (0.3 m apart) at frame
    40, both measured throughout; optionally a's row at ``glitch_frame`` 20 m off in y."""
    n = 70
    t = np.arange(n)
    rng = np.random.default_rng(4)
    xa = np.where(t <= 40, -0.3 + 6.0 * (t - 40) / FPS, -0.3 - 2.0 * (t - 40) / FPS)
    ya = rng.normal(0, 0.03, n)
    if glitch_frame is not None:
        ya[glitch_frame] += 20.0
    xb = np.where(t <= 40, 0.0, 3.0 * (t - 40) / FPS)
    a = pd.DataFrame({"frame": t, "track_id": 1, "team": "light", "role": "player", "x_m": xa + rng.normal(0, 0.03, n),
                      "y_m": ya, "score": 0.9})
    b = pd.DataFrame({"frame": t, "track_id": 2, "team": "dark", "role": "player", "x_m": xb + rng.normal(0, 0.03, n),
                      "y_m": rng.normal(0, 0.03, n), "score": 0.9})
    tr = pd.concat([a, b], ignore_index=True)
    ev = pd.DataFrame({"event_id": ["e1"], "game_id": ["g"], "frame": [40], "player_a_track_id": [1],
                       "player_b_track_id": [2], "contact_type": ["shoulder"]})
    return tr, ev


def test_the_impact_parameter_skips_the_rows_the_fits_left_out() -> None:
    tr, ev = _head_on(glitch_frame=33)
    vel = estimate_velocities(tr, FPS, "kalman")
    ip: dict[str, Any] = {"closing_method": "impact_parameter"}
    plain, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, **ip)
    robust, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, pre_inlier_m=0.4, **ip)
    assert plain["closing_velocity_mps"].iloc[0] < 1.0  # the glitch makes the mean offset a miss
    assert robust["closing_velocity_mps"].iloc[0] == pytest.approx(6.0, abs=0.4)
    tr0, _ = _head_on(None)
    vel0 = estimate_velocities(tr0, FPS, "kalman")
    c_plain, _ = find_impacts(tr0, vel0, FPS, NHL, ev, game_id="g", candidates=False)
    c_robust, _ = find_impacts(tr0, vel0, FPS, NHL, ev, game_id="g", candidates=False, pre_inlier_m=0.4)
    assert c_robust["closing_velocity_mps"].iloc[0] == pytest.approx(c_plain["closing_velocity_mps"].iloc[0], abs=1e-9)


def test_spike_filter_drops_one_frame_glitches_without_cutting_windows_at_steps() -> None:
    tr, ev = _head_on(glitch_frame=33)
    vel = estimate_velocities(tr, FPS, "kalman")
    spikes, pim = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, spike_m=1.0)
    assert spikes["closing_velocity_mps"].iloc[0] == pytest.approx(6.0, abs=0.4)
    assert int(pim.loc[pim["side"] == "a", "n_frames_used"].iloc[0]) == 20  # 21 rows less the glitch
    # a step (not a spike) stays in the window with spike_m; jump_m cuts the window there
    step = tr.copy()
    sel = (step["track_id"] == 1) & (step["frame"] <= 30)
    step.loc[sel, "y_m"] += 1.5
    vel2 = estimate_velocities(step, FPS, "kalman")
    _, p_spike = find_impacts(step, vel2, FPS, NHL, ev, game_id="g", candidates=False, spike_m=1.0)
    _, p_jump = find_impacts(step, vel2, FPS, NHL, ev, game_id="g", candidates=False, jump_m=1.0)
    na = {k: int(p.loc[p["side"] == "a", "n_frames_used"].iloc[0]) for k, p in (("spike", p_spike), ("jump", p_jump))}
    assert na["spike"] == 20 and na["jump"] == 9  # 21 less the glitch; rows 31–40 after the step, less it


@pytest.mark.parametrize("field,value", [("spike_m", 0.0), ("spike_m", float("nan")), ("pre_inlier_m", -0.1),
                                         ("impulse_max_ratio", 0.0), ("max_brake_ratio", float("nan")),
                                         ("pre_inlier_m", float("inf")), ("merge_reach_frames", -1),
                                         ("merge_reach_frames", 2.5), ("merge_reach_frames", True)])
def test_round8_settings_are_validated(field: str, value: Any) -> None:
    with pytest.raises(VelocityArgumentError):
        ImpactConfig(**{field: value})
    assert ImpactConfig(spike_m=1.0, pre_inlier_m=0.4, merge_candidates=True, merge_reach_frames=15).merge_candidates


def test_brake_ratio_is_small_for_a_steady_approach_and_large_for_a_pair_braking_before_contact() -> None:
    from tasks.impacts.core import brake_ratio

    f = np.arange(0, 41)
    t = (f - 40) / FPS
    b = (f, np.zeros((41, 2)))
    steady = (f, np.stack([-0.6 + 5.0 * t, 0 * t], axis=1))
    assert brake_ratio(steady, b, 40, FPS, closing_mps=5.0) == pytest.approx(0.0, abs=1e-9)
    # 5 m/s until frame 25, then braking at 15 m/s² (relative velocity 5 → 0.5 m/s by frame 40)
    v = np.where(f <= 25, 5.0, 5.0 - 15.0 * (f - 25) / FPS)
    x = np.cumsum(v) / FPS
    braking = (f, np.stack([x - x[-1] - 0.6, 0 * x], axis=1))
    assert brake_ratio(braking, b, 40, FPS, closing_mps=2.0) > 1.0
    assert np.isnan(brake_ratio((f[-3:], steady[1][-3:]), b, 40, FPS, closing_mps=5.0))


def test_the_brake_gate_drops_only_candidates_that_braked_before_contact() -> None:
    tr, _ = _head_on(None)  # a steady approach into a hit at frame 40
    vel = estimate_velocities(tr, FPS, "kalman")
    cand, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities")
    gated, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities", max_brake_ratio=0.5)
    assert (cand["kind"] == "player-player").sum() == 1
    assert (gated["kind"] == "player-player").sum() == 1
    (iid,) = cand.loc[cand["kind"] == "player-player", "impact_id"]
    assert cand.attrs["brake_ratio"][iid] < 0.2
    assert find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities",
                        max_brake_ratio=1e-6)[0]["kind"].eq("player-player").sum() == 0


def test_an_impossible_impulse_is_not_fused_into_the_closing_with_the_gate() -> None:
    tr, ev = _head_on(None)
    # after contact b's track runs off sideways at 40 m/s (rows of another skater / a bad H):
    # |Δ(v_a − v_b)| ≈ 41 m/s > 2 × the 6 m/s approach, more than any collision can change it
    late = (tr["track_id"] == 2) & (tr["frame"] >= 42)
    tr.loc[late, "y_m"] += 40.0 * (tr.loc[late, "frame"] - 41) / FPS
    vel = estimate_velocities(tr, FPS, "kalman")
    fused, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False)
    gated, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, impulse_max_ratio=2.0)
    ip, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, closing_method="impact_parameter")
    assert fused["closing_velocity_mps"].iloc[0] < 3.0
    assert gated["closing_velocity_mps"].iloc[0] == pytest.approx(ip["closing_velocity_mps"].iloc[0], abs=1e-9)
    assert gated["closing_velocity_mps"].iloc[0] == pytest.approx(6.0, abs=0.4)
    # a plausible impulse (the clean hit) is still fused: the gate changes nothing there
    tr0, _ = _head_on(None)
    vel0 = estimate_velocities(tr0, FPS, "kalman")
    a, _ = find_impacts(tr0, vel0, FPS, NHL, ev, game_id="g", candidates=False)
    b, _ = find_impacts(tr0, vel0, FPS, NHL, ev, game_id="g", candidates=False, impulse_max_ratio=2.0)
    assert a["closing_velocity_mps"].iloc[0] == b["closing_velocity_mps"].iloc[0]


def test_the_spread_ci_widens_the_interval_by_the_disagreement_of_the_two_directions() -> None:
    tr, ev = _head_on(None)
    late = (tr["track_id"] == 2) & (tr["frame"] >= 42)
    tr.loc[late, "y_m"] += 40.0 * (tr.loc[late, "frame"] - 41) / FPS  # a wrong impulse direction
    vel = estimate_velocities(tr, FPS, "kalman")
    base, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False)
    wide, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, spread_ci=True)
    ip, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, closing_method="impact_parameter")
    gap = abs(base["closing_velocity_mps"].iloc[0] - ip["closing_velocity_mps"].iloc[0])
    assert gap > 3.0
    assert wide["closing_velocity_mps"].iloc[0] == base["closing_velocity_mps"].iloc[0]
    sd0 = base["closing_velocity_ci95_mps"].iloc[0] / 1.959963984540054
    sd1 = wide["closing_velocity_ci95_mps"].iloc[0] / 1.959963984540054
    assert sd1**2 == pytest.approx(sd0**2 + gap**2, rel=1e-9)
