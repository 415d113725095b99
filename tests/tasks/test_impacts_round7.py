"""End-trimmed pre-impact fits (``trim_end_sigma`` of :func:`pre_impact_velocity`,
``ImpactConfig.boards_trim_sigma`` / ``pairs_trim_sigma``, issue 6 round 7): near the boards the
last foot points before a hit drift off the path (skates hidden behind the boards) and a line's
slope is most sensitive to its end rows."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.impacts import ImpactConfig
from tasks.impacts.core import pre_impact_velocity
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0


def _line(n: int = 21, v: tuple[float, float] = (1.0, -4.5), seed: int = 3, sd: float = 0.03,
          ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    f = np.arange(100, 100 + n)
    t = (f - f[-1]) / FPS
    xy = np.stack([2.0 + v[0] * t, -9.0 + v[1] * t], axis=1) + rng.normal(0, sd, (n, 2))
    return f, xy


def test_trim_drops_drifting_end_rows_and_recovers_the_slope() -> None:
    f, xy = _line()
    bad = xy.copy()
    bad[-4:] += np.array([[0.4, 0.2], [0.8, 0.35], [0.9, 0.4], [0.8, 0.3]])  # drift at the boards
    plain = pre_impact_velocity(f, bad, int(f[-1]), FPS, 20, "fit", 0.03, loss="huber")
    trimmed = pre_impact_velocity(f, bad, int(f[-1]), FPS, 20, "fit", 0.03, loss="huber", trim_end_sigma=4.0)
    true_v = np.array([1.0, -4.5])
    assert np.hypot(*(plain.v_mps - true_v)) > 0.3  # the drift pulls the slope (Huber or not)
    assert np.hypot(*(trimmed.v_mps - true_v)) < 0.15
    assert trimmed.n_frames < plain.n_frames


def test_trim_keeps_a_clean_track_and_the_minimum_rows() -> None:
    f, xy = _line(seed=11)
    plain = pre_impact_velocity(f, xy, int(f[-1]), FPS, 20, "fit", 0.03, loss="huber")
    trimmed = pre_impact_velocity(f, xy, int(f[-1]), FPS, 20, "fit", 0.03, loss="huber", trim_end_sigma=4.0)
    assert trimmed.n_frames == plain.n_frames == 21
    np.testing.assert_allclose(trimmed.v_mps, plain.v_mps)
    # a track bending everywhere (every end row far off) is never cut below the 6 positions a fit needs
    t = (f - f[-1]) / FPS
    curved = np.stack([30.0 * t**2, 0 * t], axis=1)
    cut = pre_impact_velocity(f, curved, int(f[-1]), FPS, 20, "fit", 0.001, trim_end_sigma=1.0)
    assert cut.n_frames == 6


@pytest.mark.parametrize("name", ["boards_trim_sigma", "pairs_trim_sigma"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_trim_config_is_validated(name: str, bad: float) -> None:
    with pytest.raises(VelocityArgumentError):
        ImpactConfig(**{name: bad})  # type: ignore[arg-type]
    assert getattr(ImpactConfig(**{name: 4.0}), name) == 4.0  # type: ignore[arg-type]


def test_boards_stop_reach_lets_a_track_lost_farther_out_be_a_boards_candidate() -> None:
    from test_impacts_gaps import _boards_stop

    from tasks.impacts import find_impacts
    from tasks.rink import NHL
    from tasks.velocity import estimate_velocities

    tr, _ = _boards_stop(stop_short_m=3.5)  # 5 m/s into the boards, lost 3.5 m out
    vel = estimate_velocities(tr, FPS, "kalman")
    # reach 1 m + 5 m/s · 10 frames = 2.7 m < 3.5; with 20 frames 1 + 3.3 m ≥ 3.5
    near, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities")
    far, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities", boards_stop_reach_frames=20)
    assert (near["kind"] == "player-boards").sum() == 0
    assert (far["kind"] == "player-boards").sum() == 1


def test_a_longer_impact_parameter_average_narrows_its_variance_and_none_is_the_window() -> None:
    from tasks.impacts.core import _closing_by_impact_parameter

    rng = np.random.default_rng(7)
    f = np.arange(0, 61)
    t = (f - 60) / FPS
    xa = np.stack([-0.3 + 4.0 * t, 0.3 + 0 * t], axis=1) + rng.normal(0, 0.05, (61, 2))
    xb = np.stack([0.3 - 3.0 * t, 0 * t], axis=1) + rng.normal(0, 0.05, (61, 2))
    dv, cov = np.array([7.0, 0.0]), 0.01 * np.eye(2)
    args = (f, xa, f, xb, 60, 20, dv, cov, 0.6, 0.0, 0.05, 0.05)
    c_none, v_none = _closing_by_impact_parameter(*args)
    c_21, v_21 = _closing_by_impact_parameter(*args, 21)
    c_50, v_50 = _closing_by_impact_parameter(*args, 50)
    assert (c_none, v_none) == (c_21, v_21)
    assert v_50 < v_21
    true = 7.0 * np.sqrt(1 - (0.3 / 0.6) ** 2)  # offset 0.3 m, centres 0.6 m apart at contact
    assert abs(c_50 - true) < 0.5 and abs(c_21 - true) < 0.8


@pytest.mark.parametrize("field,bad", [("boards_stop_reach_frames", -1), ("boards_stop_reach_frames", 2.5),
                                       ("impact_parameter_frames", 0), ("impact_parameter_frames", True)])
def test_round7_integer_options_are_validated(field: str, bad: object) -> None:
    with pytest.raises(VelocityArgumentError):
        ImpactConfig(**{field: bad})  # type: ignore[arg-type]


def _head_on(n: int = 22, seed: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two players closing head-on at 12 m/s along y, centres 0.05 m apart across (contact at the last frame)."""
    rng = np.random.default_rng(seed)
    f = np.arange(n)
    t = (f - f[-1]) / FPS
    xa = np.stack([0.0 + 0 * t, -0.26 + 7.0 * t], axis=1) + rng.normal(0, 0.03, (n, 2))
    xb = np.stack([0.05 + 0 * t, 0.26 - 5.0 * t], axis=1) + rng.normal(0, 0.03, (n, 2))
    return f, xa, xb


def test_a_one_frame_glitch_turns_the_mean_impact_parameter_into_a_miss_but_not_the_median() -> None:
    from tasks.impacts.core import _closing_by_impact_parameter

    f, xa, xb = _head_on()
    xb[3] += np.array([20.0, -9.0])  # one row 22 m off (a glitch of the foot point or H on one frame)
    dv, cov = np.array([0.0, 12.0]), 0.01 * np.eye(2)
    args = (f, xa, f, xb, int(f[-1]), 20, dv, cov, 0.6, 0.1, 0.03, 0.03)
    mean, _ = _closing_by_impact_parameter(*args)
    median, _ = _closing_by_impact_parameter(*args, None, "median")
    assert mean < 1.0  # the mean offset says "they pass > 0.6 m apart"
    assert median == pytest.approx(12.0, abs=0.3)
    with pytest.raises(VelocityArgumentError):
        ImpactConfig(impact_parameter_stat="mode")


def test_spikes_are_one_frame_glitches_not_steps() -> None:
    from tasks.impacts.core import _spikes

    n = 30
    f = np.arange(n)
    xy = np.stack([0.1 * f, 0 * f], axis=1).astype(float)
    tid = np.zeros(n, dtype=int)
    xy[10] += [5.0, 0.0]  # one frame off
    xy[20:] += [0.0, 3.0]  # a step: the track changed players
    spikes = _spikes(f, tid, xy, 1.0)
    assert np.flatnonzero(spikes).tolist() == [10]
    # the same rows split over two tracks are no spike across the border
    tid2 = np.where(f < 11, 0, 1)
    assert not _spikes(f, tid2, xy, 1.0)[10]


def test_jump_m_fits_only_the_rows_after_a_step_in_the_window() -> None:
    f, xy = _line(v=(3.0, 0.0), sd=0.02)
    other = xy.copy()
    other[:8] = np.stack([5.0 - 2.0 * (f[:8] - f[0]) / FPS, 4.0 + 0 * f[:8]], axis=1)  # another player first
    plain = pre_impact_velocity(f, other, int(f[-1]), FPS, 20, "fit", 0.02, loss="huber")
    cut = pre_impact_velocity(f, other, int(f[-1]), FPS, 20, "fit", 0.02, loss="huber", jump_m=1.0)
    assert np.hypot(*(plain.v_mps - [3.0, 0.0])) > 1.0
    assert cut.n_frames == 13
    assert cut.v_mps == pytest.approx(np.array([3.0, 0.0]), abs=0.3)
