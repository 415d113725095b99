"""Round 13 (issue 6): the opt-in end smoother blended into the rows near a segment's ends
(``VelocityConfig.end_model`` / ``end_q`` / ``end_frames``), on constructed tracks with known
speeds."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tasks.errors import VelocityError
from tasks.velocity import VelocityConfig, estimate_track, estimate_velocities
from tasks.velocity.core import end_weights

FPS = 30.0
SIGMA = 0.05


def _ramp_track(rng: np.random.Generator, n: int = 150, v0: float = 5.0, v1: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """x with the speed falling linearly from v0 to v1 over the whole segment (a skater
    slowing down through the clip's start and end): (n, 2) noisy positions, (n,) true speed."""
    v = np.linspace(v0, v1, n)
    x = np.concatenate([[0.0], np.cumsum((v[:-1] + v[1:]) / 2 / FPS)])
    xy = np.stack([x, np.zeros(n)], axis=1) + rng.normal(0, SIGMA, (n, 2))
    return xy, v


def _cfg(**kw: object) -> VelocityConfig:
    """The 0.8.0 smoother (no end smoother) unless the test asks for one; its ends at every
    segment end unless ``end_at`` is given (the helper's round; 0.9.0's default is ``clip``)."""
    kw = {"end_model": None, "end_at": "all", **kw}
    return VelocityConfig(calibrate_noise=False, q=0.6, **kw)  # type: ignore[arg-type]


def _cov(n: int) -> np.ndarray:
    return np.broadcast_to(SIGMA**2 * np.eye(2), (n, 2, 2))


def test_end_weights_ramp_down_from_both_ends_and_vanish_on_padding() -> None:
    w = end_weights([5, 3], 7, 2)
    assert np.allclose(w[0], [1.0, 0.5, 0.0, 0.5, 1.0, 0.0, 0.0])
    assert np.allclose(w[1], [1.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0])
    assert np.allclose(end_weights([10], 10, 4)[0], [1, 0.75, 0.5, 0.25, 0, 0, 0.25, 0.5, 0.75, 1])


def test_the_default_end_smoother_is_the_round_13_choice_for_the_kalman_method_only() -> None:
    cfg = VelocityConfig()
    assert (cfg.end_model, cfg.end_q, cfg.end_frames, cfg.end_at) == ("ca", 100.0, 20, "clip")
    assert VelocityConfig(method="savgol").end_model is None  # other methods: no end smoother
    assert VelocityConfig(end_q=30.0).end_q == 30.0
    off = VelocityConfig(end_model=None)
    assert off.end_model is None and off.end_q is None
    # on a ramp through the input's first and last frames the default follows the trend there
    xy, v = _ramp_track(np.random.default_rng(3), n=90, v0=6.0, v1=2.0)
    f = np.arange(len(xy))
    base = VelocityConfig(calibrate_noise=False, q=0.6)
    a = estimate_track(f, xy, FPS, base, _cov(len(xy)))
    b = estimate_track(f, xy, FPS, VelocityConfig(calibrate_noise=False, q=0.6, end_model=None), _cov(len(xy)))
    ends = np.r_[0:5, len(xy) - 5:len(xy)]
    assert np.abs(a.speed_mps[ends] - v[ends]).mean() < np.abs(b.speed_mps[ends] - v[ends]).mean()
    assert np.array_equal(a.v_mps[30:60], b.v_mps[30:60])  # the interior is the 0.8.0 smoother's


def test_no_end_smoother_when_it_is_off() -> None:
    rng = np.random.default_rng(0)
    xy, _ = _ramp_track(rng)
    a = estimate_track(np.arange(len(xy)), xy, FPS, _cfg(), _cov(len(xy)))
    b = estimate_track(np.arange(len(xy)), xy, FPS, _cfg(end_model=None, end_q=30.0, end_frames=5), _cov(len(xy)))
    assert np.array_equal(a.v_mps, b.v_mps) and np.array_equal(a.v_cov, b.v_cov)


def test_ca_end_smoother_removes_the_lag_bias_at_both_ends_of_a_speed_ramp() -> None:
    """Speed 6 → 2 m/s linearly over 2 s: the CV smoother's velocity is flat at the ends (it
    reports the interior's speed: too low at the start, too high at the end); a CA smoother
    follows the ramp to the end."""
    e_cv, e_ca, b_cv, b_ca = [], [], [], []
    for seed in range(8):
        xy, v = _ramp_track(np.random.default_rng(seed), n=60, v0=6.0, v1=2.0)
        n = len(xy)
        cv = estimate_track(np.arange(n), xy, FPS, _cfg(), _cov(n))
        ca = estimate_track(np.arange(n), xy, FPS, _cfg(end_model="ca", end_q=30.0, end_frames=20), _cov(n))
        ends = np.r_[0:5, n - 5 : n]
        e_cv.append(np.abs(cv.speed_mps[ends] - v[ends]).mean())
        e_ca.append(np.abs(ca.speed_mps[ends] - v[ends]).mean())
        b_cv.append((cv.speed_mps[:3] - v[:3]).mean() - (cv.speed_mps[-3:] - v[-3:]).mean())
        b_ca.append((ca.speed_mps[:3] - v[:3]).mean() - (ca.speed_mps[-3:] - v[-3:]).mean())
        # rows ≥ end_frames from both ends are the default's exactly
        assert np.array_equal(cv.v_mps[20 : n - 20], ca.v_mps[20 : n - 20])
        assert np.array_equal(cv.v_cov[20 : n - 20], ca.v_cov[20 : n - 20])
    assert np.mean(b_cv) < -0.3  # low at the start, high at the end of a deceleration
    assert abs(np.mean(b_ca)) < 0.6 * abs(np.mean(b_cv))
    assert np.mean(e_ca) < 0.8 * np.mean(e_cv)


def test_end_smoother_keeps_a_steady_skater_and_does_not_narrow_its_interval() -> None:
    errs_cv, errs_ca, cover = [], [], []
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        n = 90
        xy = np.stack([4.0 * np.arange(n) / FPS, 1.0 * np.arange(n) / FPS], axis=1) + rng.normal(0, SIGMA, (n, 2))
        true = np.hypot(4.0, 1.0)
        cv = estimate_track(np.arange(n), xy, FPS, _cfg(), _cov(n))
        ca = estimate_track(np.arange(n), xy, FPS, _cfg(end_model="ca", end_q=30.0, end_frames=20), _cov(n))
        ends = np.r_[0:10, n - 10 : n]
        errs_cv.append(np.abs(cv.speed_mps[ends] - true).mean())
        errs_ca.append(np.abs(ca.speed_mps[ends] - true).mean())
        # a noisier end estimate gets a wider interval, never a narrower one
        assert (ca.speed_ci95_mps[ends] >= cv.speed_ci95_mps[ends] - 1e-9).all()
        cover.append(np.abs(ca.speed_mps[ends] - true) <= ca.speed_ci95_mps[ends])
    assert np.mean(errs_ca) < 0.3  # still a usable estimate at the ends …
    assert np.mean(np.concatenate(cover)) >= 0.9  # … with an honest interval


def test_end_smoother_through_the_dataframe_entry_point_and_segments_split_at_gaps() -> None:
    """Both segments of a track split at a 40-frame gap get the end smoother at their own four
    ends (changed rows there, the default's rows in the middle) and no narrower intervals."""
    xy, _ = _ramp_track(np.random.default_rng(5), n=200)
    frames = np.arange(200)
    keep = (frames < 90) | (frames >= 130)  # a 40-frame gap: two segments, four ends
    df = pd.DataFrame({"frame": frames[keep], "track_id": 1, "x_m": xy[keep, 0], "y_m": xy[keep, 1]})
    a = estimate_velocities(df, FPS, end_model=None)
    b = estimate_velocities(df, FPS, end_model="ca", end_q=30.0, end_frames=15, end_at="all")
    assert sorted(b["segment"].unique().tolist()) == [0, 1]
    sa, sb = a["speed_mps"].to_numpy(), b["speed_mps"].to_numpy()
    for row in (0, 89, 90, 159):  # the four ends (row index: 90 + 70 rows)
        assert sa[row] != sb[row]
    mid = np.r_[15:75, 105:145]
    assert np.array_equal(sa[mid], sb[mid])
    assert (b["speed_ci95_mps"].to_numpy() >= a["speed_ci95_mps"].to_numpy() - 1e-9).all()


@pytest.mark.parametrize("kw", [{"end_model": "spline"}, {"end_model": "ca", "method": "savgol"},
                                {"end_model": "ca", "end_q": 0.0}, {"end_model": "ca", "end_frames": 0}])
def test_end_smoother_arguments_are_checked(kw: dict[str, object]) -> None:
    with pytest.raises(VelocityError):
        VelocityConfig(**kw)  # type: ignore[arg-type]


def test_end_q_defaults_to_the_end_models_density() -> None:
    assert VelocityConfig(end_model="ca").end_q_value == 10.0
    assert VelocityConfig(end_model="cv").end_q_value == 0.3
    assert VelocityConfig(end_model="ca", end_q=30.0).end_q_value == 30.0


def test_end_weights_per_side() -> None:
    w = end_weights([6, 6], 6, 3, sides=[[True, False], [False, True]])
    assert np.allclose(w[0], [1, 2 / 3, 1 / 3, 0, 0, 0])
    assert np.allclose(w[1], [0, 0, 0, 1 / 3, 2 / 3, 1])


def test_end_at_clip_blends_only_segment_ends_on_the_inputs_first_and_last_frame() -> None:
    """Track 1 spans the whole input (frames 0–119): both its ends are the recording's and get
    the end smoother. Track 2 starts at frame 30 and breaks off at frame 79 (its own ends): it
    keeps the default's velocities; with ``end_at='all'`` it changes too."""
    rng = np.random.default_rng(11)
    xy1, _ = _ramp_track(rng, n=120)
    xy2, _ = _ramp_track(rng, n=50, v0=3.0, v1=6.0)
    df = pd.concat([
        pd.DataFrame({"frame": np.arange(120), "track_id": 1, "x_m": xy1[:, 0], "y_m": xy1[:, 1]}),
        pd.DataFrame({"frame": np.arange(30, 80), "track_id": 2, "x_m": xy2[:, 0], "y_m": xy2[:, 1] + 5.0}),
    ], ignore_index=True)
    a = estimate_velocities(df, FPS)
    c = estimate_velocities(df, FPS, end_model="ca", end_q=30.0, end_frames=20, end_at="clip")
    e = estimate_velocities(df, FPS, end_model="ca", end_q=30.0, end_frames=20, end_at="all")
    t1, t2 = (a["track_id"] == 1).to_numpy(), (a["track_id"] == 2).to_numpy()
    assert np.array_equal(a["speed_mps"].to_numpy()[t2], c["speed_mps"].to_numpy()[t2])
    assert not np.array_equal(a["speed_mps"].to_numpy()[t2], e["speed_mps"].to_numpy()[t2])
    s1a, s1c = a["speed_mps"].to_numpy()[t1], c["speed_mps"].to_numpy()[t1]
    assert s1a[0] != s1c[0] and s1a[-1] != s1c[-1]
    assert np.array_equal(s1a[20:100], s1c[20:100])
    with pytest.raises(VelocityError):
        VelocityConfig(end_model="ca", end_at="border")
