"""Round 7 (issue 6): per-row pixel noise from the box, robust updates, velocity jumps at gaps and
steps, and segment ends — on constructed cases where the old settings do worse."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import pytest

from tasks.errors import VelocityError
from tasks.velocity import VelocityConfig, bands_of, estimate_track, estimate_velocities
from tasks.velocity.core import CONTACT_DEFAULTS, _box_sigma_px, gap_jump_variance
from tasks.velocity.kalman import rts_smooth, velocity_steps

FPS = 30.0
#: image → rink: 0.05 m per pixel, no perspective (so pixel noise maps 1:1 to metres × 0.05)
_H = np.array([[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 1.0]])


def _track_table(uv: np.ndarray, h_px: float, tid: int, source: str = "detector") -> pd.DataFrame:
    n = len(uv)
    return pd.DataFrame({
        "frame": np.arange(n), "track_id": tid, "x_m": uv[:, 0] * 0.05, "y_m": uv[:, 1] * 0.05,
        "x1": uv[:, 0] - 0.2 * h_px, "y1": uv[:, 1] - h_px, "x2": uv[:, 0] + 0.2 * h_px, "y2": uv[:, 1],
        "foot_u_px": uv[:, 0], "foot_v_px": uv[:, 1], "foot_source": source, "interpolated": False,
    })


def test_box_pixel_noise_follows_the_box_height_on_detector_rows_only() -> None:
    g = _track_table(np.zeros((4, 2)), 100.0, 0)
    g.loc[3, "interpolated"] = True
    det = np.array([True, True, False, True])
    sig = _box_sigma_px(g, det, sigma_px=2.0, floor_px=0.5, rel_h=0.03, interp_factor=2.0)
    assert sig.shape == (4, 2)
    assert np.allclose(sig[:, 0], [3.0, 3.0, 2.0, 6.0])  # 0.03 × 100; box row keeps 2 px; filled ×2
    small = _box_sigma_px(_track_table(np.zeros((2, 2)), 10.0, 0), np.ones(2, bool), 2.0, 0.5, 0.03, 2.0)
    assert np.allclose(small, 0.5)  # the floor


def test_box_pixel_noise_widens_the_interval_of_a_tall_box_and_leaves_box_rows_alone() -> None:
    rng = np.random.default_rng(0)
    n = 90
    uv = np.stack([200 + 3.0 * np.arange(n), np.full(n, 300.0)], axis=1) + rng.normal(0, 0.3, (n, 2))
    tab = pd.concat([_track_table(uv, 30.0, 0), _track_table(uv, 150.0, 1),
                     _track_table(uv, 150.0, 2, source="box")], ignore_index=True)
    H = np.broadcast_to(_H, (n, 3, 3))
    kw: dict[str, Any] = {"H": H, "foot_point": "contact", "calibrate_noise": False, "q": 0.3, "huber_k": None}
    box = estimate_velocities(tab, FPS, pixel_noise="box", sigma_rel_h=0.03, sigma_floor_px=0.5, **kw)
    fixed = estimate_velocities(tab, FPS, pixel_noise="fixed", **kw)
    ci = box.groupby("track_id")["speed_ci95_mps"].median()
    ci_fixed = fixed.groupby("track_id")["speed_ci95_mps"].median()
    assert ci[1] > 1.5 * ci[0]  # σ 4.5 px vs 0.9 px
    assert ci[2] == pytest.approx(ci_fixed[2])  # a row without the detector's contact point: σ 2 px
    with pytest.raises(VelocityError, match="fixed, track, box"):
        estimate_velocities(tab, FPS, pixel_noise="height", **kw)


def test_defaults_on_contact_rows_are_the_round_7_settings_and_other_tables_keep_round_6() -> None:
    rng = np.random.default_rng(1)
    n = 120
    uv = np.stack([200 + 3.0 * np.arange(n), 300 + 0.5 * np.arange(n)], axis=1) + rng.normal(0, 1.0, (n, 2))
    H = np.broadcast_to(_H, (n, 3, 3))
    det = pd.concat([_track_table(uv, 90.0, 0), _track_table(uv[::-1].copy(), 40.0, 1)], ignore_index=True)
    got = estimate_velocities(det, FPS, H=H)
    want = estimate_velocities(det, FPS, H=H, pixel_noise="box", sigma_rel_h=0.03, sigma_floor_px=2.0,
                               q=CONTACT_DEFAULTS["q"], huber_k=CONTACT_DEFAULTS["huber_k"])
    assert np.allclose(got["speed_mps"], want["speed_mps"], equal_nan=True)
    assert np.allclose(got["speed_ci95_mps"], want["speed_ci95_mps"], equal_nan=True)
    old = estimate_velocities(det, FPS, H=H, pixel_noise="fixed", q=0.3, huber_k=None)
    assert not np.allclose(got["speed_mps"], old["speed_mps"], equal_nan=True)
    # a detector without the contact head (no detector rows): the round-6 behaviour
    box_only = det.assign(foot_source="box")
    assert np.allclose(estimate_velocities(box_only, FPS, H=H)["speed_mps"],
                       estimate_velocities(box_only, FPS, H=H, pixel_noise="fixed", q=0.3, huber_k=None)["speed_mps"],
                       equal_nan=True)


def _skater(v: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    x = np.concatenate([[0.0], np.cumsum(v[:-1] / FPS)])
    return np.stack([x, np.zeros(len(v))], axis=1) + rng.normal(0, sigma, (len(v), 2))


def test_huber_weights_keep_a_burst_of_bad_contact_points_from_bending_the_track() -> None:
    """Five frames whose contact point is 0.4 m off (an occlusion) beside a 4.6 m/s skater: the
    plain smoother's speed crosses the 4 m/s band edge around them; the Huber pass keeps it."""
    hits_plain, hits_huber = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        n = 150
        v = np.full(n, 4.6)
        xy = _skater(v, 0.02, rng)
        xy[70:75, 0] -= 0.4
        cov = np.broadcast_to(0.02**2 * np.eye(2), (n, 2, 2))
        f = np.arange(n)
        plain = estimate_track(f, xy, FPS, VelocityConfig(q=0.6, calibrate_noise=False), cov)
        hub = estimate_track(f, xy, FPS, VelocityConfig(q=0.6, calibrate_noise=False, huber_k=1.5), cov)
        win = slice(55, 90)
        hits_plain.append(np.mean(bands_of(plain.speed_mps[win]) == "medium"))
        hits_huber.append(np.mean(bands_of(hub.speed_mps[win]) == "medium"))
    assert np.mean(hits_plain) < 0.8
    assert np.mean(hits_huber) > np.mean(hits_plain) + 0.1


def test_gap_jump_variance_spreads_one_velocity_variance_over_each_long_gap() -> None:
    obs = np.ones((2, 20), bool)
    obs[0, 5:9] = False  # a 4-frame gap: steps into frames 5..9 share σ²
    obs[0, 14:15] = False  # a 1-frame gap: none
    obs[1, 15:] = False  # trailing padding: none
    out = gap_jump_variance(obs, 3.0, min_frames=3)
    assert np.allclose(out[0, 5:10], 9.0 / 5)
    assert out[0].sum() == pytest.approx(9.0)
    assert not out[1].any()


def test_gap_jumps_keep_the_speed_before_a_hit_hidden_in_a_gap() -> None:
    """7 m/s, then a hit to 1.5 m/s inside a 10-frame detection gap (players overlap at a
    contact): the plain smoother drags the pre-contact speed down; with the gap's velocity
    freedom it stays near 7 m/s."""
    err_plain, err_gap = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        n = 120
        v = np.where(np.arange(n) < 65, 7.0, 1.5)
        xy = _skater(v, 0.06, rng)
        xy[60:70] = np.nan
        cov = np.broadcast_to(0.06**2 * np.eye(2), (n, 2, 2))
        f = np.arange(n)
        plain = estimate_track(f, xy, FPS, VelocityConfig(q=0.6, calibrate_noise=False), cov)
        gap = estimate_track(f, xy, FPS, VelocityConfig(q=0.6, calibrate_noise=False, gap_v_sd_mps=4.0), cov)
        err_plain.append(abs(np.mean(plain.speed_mps[50:60]) - 7.0))
        err_gap.append(abs(np.mean(gap.speed_mps[50:60]) - 7.0))
    assert np.mean(err_plain) > 0.25
    assert np.mean(err_gap) < 0.5 * np.mean(err_plain)


def test_velocity_steps_find_a_stop_at_its_frame_and_nothing_on_a_steady_skater() -> None:
    rng = np.random.default_rng(3)
    n = 120
    v = np.where(np.arange(n) < 60, 6.0, 1.0)
    z = np.stack([_skater(v, 0.03, rng), _skater(np.full(n, 6.0), 0.03, rng)])
    obs = np.ones((2, n), bool)
    R = np.broadcast_to(0.03**2 * np.eye(2), (2, n, 2, 2))
    vj = velocity_steps(z, obs, FPS, window=8, min_step_mps=2.0, min_z=5.0, R=R)
    found = np.flatnonzero(vj[0] > 0)
    assert len(found) == 1 and abs(int(found[0]) - 60) <= 2
    assert vj[0, found[0]] == pytest.approx(25.0, rel=0.3)  # gain · |Δv|², Δv ≈ 5 m/s
    assert not vj[1].any()
    xs0, _ = rts_smooth(z[:1], R[:1], obs[:1], 1 / FPS, q=0.3)
    xs1, _ = rts_smooth(z[:1], R[:1], obs[:1], 1 / FPS, q=0.3, v_jump_var=vj[:1])
    near = slice(45, 75)
    e0 = np.abs(np.hypot(*xs0[0, near, 2:4].T) - v[near]).mean()
    e1 = np.abs(np.hypot(*xs1[0, near, 2:4].T) - v[near]).mean()
    assert e1 < 0.5 * e0
    with pytest.raises(VelocityError, match="window"):
        velocity_steps(z, obs, FPS, window=2)


def test_a_looser_smoother_follows_an_accelerating_skater_to_the_segment_end() -> None:
    """A start, 1 → 6 m/s over the last second of a track (the skater then leaves the
    picture): the round-6 stiffness (q 0.3) lags at the end; q 0.6 with Huber 1.5 lags less."""
    e_old, e_new = [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        n = 75
        v = 1.0 + 5.0 * np.clip((np.arange(n) - 45) / 30, 0, 1)
        xy = _skater(v, 0.05, rng)
        cov = np.broadcast_to(0.05**2 * np.eye(2), (n, 2, 2))
        f = np.arange(n)
        # without the 0.9.0 end smoother (which removes most of this lag by itself)
        old = estimate_track(f, xy, FPS, VelocityConfig(q=0.3, calibrate_noise=False, end_model=None), cov)
        new = estimate_track(f, xy, FPS, VelocityConfig(q=0.6, huber_k=1.5, calibrate_noise=False, end_model=None), cov)
        e_old.append(np.abs(old.speed_mps[-15:] - v[-15:]).mean())
        e_new.append(np.abs(new.speed_mps[-15:] - v[-15:]).mean())
    assert np.mean(e_new) < 0.9 * np.mean(e_old)


def test_new_options_are_validated() -> None:
    with pytest.raises(VelocityError, match="step_window"):
        VelocityConfig(step_window=2)
    with pytest.raises(VelocityError, match="gap_v_sd_mps"):
        VelocityConfig(gap_v_sd_mps=0.0)
    with pytest.raises(VelocityError, match="process_dof with step_window"):
        estimate_track(np.arange(40), np.c_[np.arange(40) / 10, np.zeros(40)], FPS,
                       VelocityConfig(step_window=5, process_dof=3.0))
