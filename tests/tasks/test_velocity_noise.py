"""Foot-point choices, per-axis pixel noise and robust smoothing, on constructed cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tasks.errors import VelocityError
from tasks.synth.camera import Camera, apply_homography
from tasks.velocity import (
    NonFinitePositionError,
    VelocityConfig,
    estimate_track,
    estimate_velocities,
    position_covariance,
)
from tasks.velocity.core import pixel_noise_px
from tasks.velocity.positions import (
    centre_height_foot_points,
    foot_points,
    head_anchored_foot_points,
)

FPS = 30.0


def _boxes(n: int, top: float = 300.0, height: float = 120.0) -> np.ndarray:
    u = 400 + 5.0 * np.arange(n)
    return np.stack([u - 20, np.full(n, top), u + 20, np.full(n, top + height)], axis=1)


def test_head_anchored_foot_point_replaces_a_hidden_bottom_by_top_plus_the_track_height() -> None:
    b = _boxes(30)
    b[20:, 3] = b[20:, 1] + 70.0  # the skates go behind the boards: the box loses 50 px
    uv, hidden = head_anchored_foot_points(b, mode="hidden_only")
    assert hidden.tolist() == [False] * 20 + [True] * 10
    assert np.allclose(uv[:, 1], 420.0)  # the hidden rows get y1 + 120
    assert np.allclose(uv[:, 0], (b[:, 0] + b[:, 2]) / 2)


def test_head_anchored_average_halves_independent_edge_jitter_on_visible_rows() -> None:
    rng = np.random.default_rng(0)
    n = 400
    b = _boxes(n) + rng.normal(0, 1.5, (n, 4))
    uv, hidden = head_anchored_foot_points(b)
    assert not hidden[20:].any()
    err_avg = np.std(uv[20:, 1] - 420.0)
    err_bottom = np.std(b[20:, 3] - 420.0)
    # mean of y2 and y1 + h_ref (h_ref a 15-row median): error variance ≈ half of one edge's
    assert err_avg < 0.85 * err_bottom
    assert np.allclose(foot_points(b, "head_anchored"), uv, equal_nan=True)


def test_head_anchored_foot_point_rejects_a_bad_mode_naming_the_choices() -> None:
    with pytest.raises(VelocityError, match="average, hidden_only"):
        head_anchored_foot_points(_boxes(5), mode="top")


def test_pixel_noise_per_axis_recovers_each_axis_sigma_and_has_a_floor() -> None:
    rng = np.random.default_rng(1)
    n = 900
    uv = np.stack([400 + 5.0 * np.arange(n), 300 + 0.5 * np.arange(n)], axis=1)
    noisy = uv + rng.normal(0, [0.8, 2.5], (n, 2))
    sig = pixel_noise_px(np.arange(n), noisy, floor_px=0.1)
    assert sig == pytest.approx([0.8, 2.5], rel=0.15)
    assert pixel_noise_px(np.arange(n), uv, floor_px=0.5).tolist() == [0.5, 0.5]
    assert pixel_noise_px(np.arange(3), uv[:3], default_px=2.0).tolist() == [2.0, 2.0]


def test_position_covariance_takes_per_axis_pixel_sigmas_through_the_jacobian() -> None:
    J = np.array([[[0.02, 0.0], [0.0, 0.10]]])
    cov = position_covariance(J, [1.0, 3.0])
    assert np.allclose(cov[0], np.diag([0.02**2, (0.10 * 3.0) ** 2]))
    assert np.allclose(position_covariance(J, 2.0), position_covariance(J, [2.0, 2.0]))


def test_huber_smoothing_resists_an_occlusion_outlier_burst() -> None:
    rng = np.random.default_rng(2)
    n = 120
    t = np.arange(n) / FPS
    xy = np.stack([4.0 * t, np.zeros(n)], axis=1) + rng.normal(0, 0.03, (n, 2))
    xy[60:64, 1] += 1.5  # four frames where the box bottom jumps to an occluder's edge
    cov = np.broadcast_to(0.03**2 * np.eye(2), (n, 2, 2))
    plain = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False, huber_k=None), cov)
    huber = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False, huber_k=2.0), cov)
    err_plain = np.abs(plain.speed_mps[50:75] - 4.0).mean()
    err_huber = np.abs(huber.speed_mps[50:75] - 4.0).mean()
    assert err_huber < 0.5 * err_plain


def test_config_rejects_a_non_positive_huber_threshold() -> None:
    with pytest.raises(VelocityError, match="huber_k"):
        VelocityConfig(huber_k=0.0)


def test_centre_height_foot_point_cancels_a_breathing_box_and_handles_a_hidden_bottom() -> None:
    n = 60
    b = _boxes(n)
    breathe = 4.0 * np.sin(np.arange(n))  # top and bottom err in opposite directions
    b[:, 1] -= breathe
    b[:, 3] += breathe
    b[40:45, 3] = b[40:45, 1] + 60.0  # five frames with the skates behind the boards
    uv, hidden = centre_height_foot_points(b)
    assert hidden.tolist() == [False] * 40 + [True] * 5 + [False] * 15
    visible = ~hidden
    err_centre = np.abs(uv[visible, 1] - 420.0).mean()
    err_bottom = np.abs(b[visible, 3] - 420.0).mean()
    assert err_centre < 0.3 * err_bottom
    # top + smoothed height (the top still breathes ±4 px), not the boards’ edge 60 px higher
    assert np.abs(uv[hidden, 1] - 420.0).max() < 6.0 < np.abs(b[hidden, 3] - 420.0).min()


def test_centre_height_foot_point_rejects_non_finite_boxes() -> None:
    b = _boxes(5)
    b[2, 0] = np.nan
    with pytest.raises(NonFinitePositionError, match="NaN"):
        centre_height_foot_points(b)


def test_a_jump_longer_than_skating_allows_splits_the_track_into_segments() -> None:
    n = 80
    t = np.arange(n) / FPS
    xy = np.stack([3.0 * t, np.zeros(n)], axis=1)
    xy[40:, 1] += 6.0  # identity switch: from frame 40 the track follows a player 6 m away
    cov = np.broadcast_to(1e-4 * np.eye(2), (n, 2, 2))
    joined = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False), cov)
    split = estimate_track(np.arange(n), xy, FPS, VelocityConfig(calibrate_noise=False, split_jump_m=1.0), cov)
    assert set(joined.segment.tolist()) == {0}
    assert split.segment.tolist() == [0] * 40 + [1] * 40
    assert np.allclose(split.v_mps[:, 0], 3.0, atol=0.05) and np.abs(split.v_mps[:, 1]).max() < 0.05
    assert np.abs(joined.v_mps[35:45, 1]).max() > 1.0


def _breathing_track(n: int = 90) -> tuple[pd.DataFrame, np.ndarray]:
    """One skater at 5 m/s seen by a fixed camera; the box top and bottom err in opposite
    directions (σ 3 px, slowly varying) as the detector's boxes do."""
    cam = Camera(x_m=0.0, y_m=-22.0, z_m=10.0, pan_rad=0.0, tilt_rad=0.45, focal_px=1000.0,
                 width_px=1280, height_px=720)
    rng = np.random.default_rng(3)
    t = np.arange(n) / FPS
    xy = np.stack([-8 + 5.0 * t, 4.0 + 0 * t], axis=1)
    uv = apply_homography(cam.rink_to_image(), xy)
    e = np.zeros(n)  # slow (AR(1), ρ = 0.9) like the detector's: smoothing alone cannot remove it
    for k in range(1, n):
        e[k] = 0.9 * e[k - 1] + rng.normal(0, 3.0 * np.sqrt(1 - 0.81))
    tracks = pd.DataFrame({"frame": np.arange(n), "track_id": 1, "x1": uv[:, 0] - 12, "y1": uv[:, 1] - 60 - e,
                           "x2": uv[:, 0] + 12, "y2": uv[:, 1] + e, "x_m": xy[:, 0], "y_m": xy[:, 1]})
    return tracks, np.broadcast_to(cam.image_to_rink(), (n, 3, 3)).copy()


def test_with_homographies_the_default_foot_point_is_centre_height_and_beats_the_bottom_edge() -> None:
    tracks, H = _breathing_track()
    default = estimate_velocities(tracks, FPS, H=H)
    bottom = estimate_velocities(tracks, FPS, H=H, foot_point="bottom_centre")
    err_default = np.abs(default.speed_mps - 5.0).mean()
    err_bottom = np.abs(bottom.speed_mps - 5.0).mean()
    assert err_default < 0.8 * err_bottom  # the slow part of the edge error survives the median
    assert np.allclose(default.x_m, tracks.x_m, atol=0.05)


def test_with_homographies_a_track_is_split_at_an_identity_switch_by_default() -> None:
    tracks, H = _breathing_track()
    shift = tracks.frame >= 45
    tracks.loc[shift, ["y1", "y2"]] -= 40.0  # from frame 45 the track follows a farther player
    split = estimate_velocities(tracks, FPS, H=H)
    assert split.segment.tolist() == [0] * 45 + [1] * 45
    joined = estimate_velocities(tracks, FPS, H=H, split_jump_m=None)
    assert set(joined.segment.tolist()) == {0}
    assert joined.speed_mps.max() > split.speed_mps.max() + 1.0
