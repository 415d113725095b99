"""Heavy-tailed (Student-t) process noise for the Kalman smoother, and the benchmark's bootstrap."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.errors import VelocityError
from tasks.velocity import VelocityConfig, bootstrap_ci, estimate_track
from tasks.velocity.kalman import rts_smooth, student_t_smooth

FPS = 30.0


def _hit_track(rng: np.random.Generator, n: int = 120, at: int = 60, sigma: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """x at 5 m/s, then an abrupt stop to 1 m/s at frame ``at`` (a hit); (n, 2) noisy positions
    and the (n,) true speed."""
    v = np.where(np.arange(n) < at, 5.0, 1.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] / FPS)])
    xy = np.stack([x, np.zeros(n)], axis=1) + rng.normal(0, sigma, (n, 2))
    return xy, v


def test_unit_process_noise_factors_leave_the_smoother_unchanged() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(0, 1, (2, 50, 2)).cumsum(axis=1)
    R = np.broadcast_to(0.1 * np.eye(2), (2, 50, 2, 2))
    obs = np.ones((2, 50), bool)
    obs[1, 20:25] = False
    xs, Ps = rts_smooth(z, R, obs, 1 / FPS, q=0.3)
    xs1, Ps1 = rts_smooth(z, R, obs, 1 / FPS, q=0.3, q_scale=np.ones((2, 50)))
    assert np.allclose(xs, xs1) and np.allclose(Ps, Ps1)


def test_student_t_process_noise_follows_an_abrupt_stop_better_than_gaussian() -> None:
    errs_g, errs_t = [], []
    for seed in range(5):
        xy, v = _hit_track(np.random.default_rng(seed))
        cov = np.broadcast_to(0.05**2 * np.eye(2), (len(xy), 2, 2))
        g = estimate_track(np.arange(len(xy)), xy, FPS, VelocityConfig(calibrate_noise=False, q=0.3), cov)
        t = estimate_track(np.arange(len(xy)), xy, FPS,
                           VelocityConfig(calibrate_noise=False, q=0.3, process_dof=1.0, process_iter=5), cov)
        near = slice(45, 75)
        errs_g.append(np.abs(g.speed_mps[near] - v[near]).mean())
        errs_t.append(np.abs(t.speed_mps[near] - v[near]).mean())
    assert np.mean(errs_t) < 0.7 * np.mean(errs_g)


def test_student_t_process_noise_keeps_a_steady_skater_smooth() -> None:
    rng = np.random.default_rng(3)
    n = 120
    xy = np.stack([4.0 * np.arange(n) / FPS, np.zeros(n)], axis=1) + rng.normal(0, 0.05, (n, 2))
    cov = np.broadcast_to(0.05**2 * np.eye(2), (n, 2, 2))
    g = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False, q=0.3), cov)
    t = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False, q=0.3, process_dof=3.0), cov)
    err_g = np.abs(g.speed_mps - 4.0).mean()
    err_t = np.abs(t.speed_mps - 4.0).mean()
    assert err_t < 1.3 * err_g + 0.01
    assert err_t < 0.15


def test_student_t_smoother_returns_larger_process_noise_factors_at_the_hit() -> None:
    xy, _ = _hit_track(np.random.default_rng(1))
    R = np.broadcast_to(0.05**2 * np.eye(2), (1, len(xy), 2, 2))
    _, _, s = student_t_smooth(xy[None], R, np.ones((1, len(xy)), bool), 1 / FPS, q=0.3, dof=1.0, n_iter=5)
    assert s.shape == (1, len(xy))
    assert s[0, 55:66].max() > 5 * np.median(s[0])


def test_config_and_smoother_reject_non_positive_degrees_of_freedom() -> None:
    with pytest.raises(VelocityError, match="process_dof"):
        VelocityConfig(process_dof=0.0)
    with pytest.raises(VelocityError, match="dof"):
        student_t_smooth(np.zeros((1, 5, 2)), np.broadcast_to(np.eye(2), (1, 5, 2, 2)), np.ones((1, 5), bool),
                         1 / FPS, dof=-1.0)


def test_bootstrap_interval_over_groups_is_wider_than_over_rows_for_correlated_rows() -> None:
    # 20 tracks of 100 rows: each track all right or all wrong (perfectly correlated rows)
    hits = np.repeat(np.arange(20) % 4 != 0, 100)
    groups = np.repeat(np.arange(20), 100)
    lo_r, hi_r = bootstrap_ci(hits)
    lo_g, hi_g = bootstrap_ci(hits, groups)
    assert lo_r <= 0.75 <= hi_r and lo_g <= 0.75 <= hi_g
    assert (hi_g - lo_g) > 3 * (hi_r - lo_r)


def _circle(n: int, radius: float, speed: float, rng: np.random.Generator, sigma: float) -> np.ndarray:
    ang = speed / radius * np.arange(n) / FPS
    return np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1) + rng.normal(0, sigma, (n, 2))


def test_innovation_likelihood_prefers_a_stiff_model_for_a_steady_skater_and_a_loose_one_for_a_tight_turn() -> None:
    from tasks.velocity.kalman import log_likelihood

    rng = np.random.default_rng(4)
    n = 150
    steady = np.stack([4.0 * np.arange(n) / FPS, np.zeros(n)], axis=1) + rng.normal(0, 0.05, (n, 2))
    turning = _circle(n, 2.0, 5.0, rng, 0.05)  # 12.5 m/s² centripetal
    R = np.broadcast_to(0.05**2 * np.eye(2), (2, n, 2, 2))
    z = np.stack([steady, turning])
    obs = np.ones((2, n), bool)
    stiff = log_likelihood(z, R, obs, 1 / FPS, q=0.05)
    loose = log_likelihood(z, R, obs, 1 / FPS, q=5.0)
    assert stiff[0] > loose[0] and loose[1] > stiff[1]


def test_per_track_q_from_the_likelihood_tracks_a_tight_turn_better_than_a_stiff_fixed_q() -> None:
    rng = np.random.default_rng(5)
    n = 150
    xy = _circle(n, 2.0, 5.0, rng, 0.05)
    cov = np.broadcast_to(0.05**2 * np.eye(2), (n, 2, 2))
    fixed = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False, q=0.05), cov)
    chosen = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False, q_grid=(0.05, 0.5, 5.0)), cov)
    inner = slice(10, n - 10)
    assert np.abs(chosen.speed_mps[inner] - 5.0).mean() < 0.5 * np.abs(fixed.speed_mps[inner] - 5.0).mean()
    with pytest.raises(VelocityError, match="q_grid"):
        VelocityConfig(q_grid=(0.3, -1.0))
