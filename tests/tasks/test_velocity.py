"""Velocity estimators, bands, foot points and uncertainty on constructed trajectories."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tasks.errors import VelocityError
from tasks.synth.camera import Camera, apply_homography
from tasks.velocity import (
    VELOCITY_COLUMNS,
    NonFinitePositionError,
    TrackTooShortError,
    VelocityConfig,
    band_of,
    bands_of,
    bottom_centre,
    estimate_noise_m,
    estimate_track,
    estimate_velocities,
    homography_jacobian,
    project_points,
    robust_foot_points,
)

FPS = 30.0
METHODS = ["window", "savgol", "butter", "kalman"]


def _cam() -> Camera:
    return Camera(x_m=0.0, y_m=-22.0, z_m=10.0, pan_rad=0.0, tilt_rad=0.45, focal_px=1000.0,
                  width_px=1280, height_px=720)


@pytest.mark.parametrize(
    ("speed", "band"),
    [(0.0, "very_low"), (1.99, "very_low"), (2.0, "low"), (3.9, "low"), (4.0, "medium"),
     (6.0, "high"), (8.0, "high"), (8.01, "very_high"), (12.0, "very_high")],
)
def test_band_of_follows_the_published_edges(speed: float, band: str) -> None:
    assert band_of(speed) == band


def test_band_of_rejects_nan_and_negative_speeds_and_bands_of_marks_nan_unknown() -> None:
    with pytest.raises(VelocityError, match="finite"):
        band_of(float("nan"))
    with pytest.raises(VelocityError, match="-1"):
        band_of(-1.0)
    assert bands_of([1.0, np.nan, 9.0]).tolist() == ["very_low", "unknown", "very_high"]
    assert bands_of([]).tolist() == []


@pytest.mark.parametrize("method", METHODS)
def test_every_method_recovers_a_noise_free_constant_velocity(method: str) -> None:
    t = np.arange(120) / FPS
    xy = np.stack([-10 + 4.0 * t, 2 - 3.0 * t], axis=1)
    tv = estimate_track(np.arange(120), xy, FPS, VelocityConfig(method=method),
                        np.broadcast_to(1e-4 * np.eye(2), (120, 2, 2)))
    ok = np.isfinite(tv.v_mps).all(axis=1)
    assert ok.sum() >= 120 - 10
    assert np.allclose(tv.v_mps[ok], [4.0, -3.0], atol=0.02)
    assert np.allclose(tv.speed_mps[ok], 5.0, atol=0.02)


def test_window_method_is_the_published_forward_difference() -> None:
    rng = np.random.default_rng(1)
    xy = np.cumsum(rng.normal(0, 0.2, (50, 2)), axis=0)
    tv = estimate_track(np.arange(50), xy, FPS, VelocityConfig(method="window", window_frames=7))
    expected = (xy[7:] - xy[:-7]) / (7 / FPS)
    assert np.allclose(tv.v_mps[:-7], expected)
    assert np.isnan(tv.v_mps[-7:]).all()


@pytest.mark.parametrize("method", ["savgol", "kalman"])
def test_smoothers_follow_a_turn_at_constant_speed(method: str) -> None:
    rng = np.random.default_rng(2)
    n, r, speed = 150, 8.0, 5.0
    theta = speed / r * np.arange(n) / FPS
    xy = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1) + rng.normal(0, 0.03, (n, 2))
    tangent = np.stack([-np.sin(theta), np.cos(theta)], axis=1) * speed
    tv = estimate_track(np.arange(n), xy, FPS, VelocityConfig(method=method),
                        np.broadcast_to(0.03**2 * np.eye(2), (n, 2, 2)))
    inner = slice(15, n - 15)
    assert np.abs(tv.speed_mps[inner] - speed).mean() < 0.15
    assert np.linalg.norm(tv.v_mps[inner] - tangent[inner], axis=1).mean() < 0.3


def test_savgol_beats_the_window_method_on_noisy_positions() -> None:
    rng = np.random.default_rng(3)
    n = 200
    t = np.arange(n) / FPS
    xy = np.stack([5.0 * t, 0 * t], axis=1) + rng.normal(0, 0.05, (n, 2))
    err = {}
    for m in ("window", "savgol"):
        tv = estimate_track(np.arange(n), xy, FPS, VelocityConfig(method=m))
        err[m] = np.nanmean(np.abs(tv.speed_mps - 5.0))
    assert err["savgol"] * 2 < err["window"]


def test_a_short_gap_is_bridged_and_a_long_one_splits_the_track() -> None:
    frames = np.r_[0:40, 50:90, 130:170]  # a 10-frame gap (bridged) and a 40-frame gap (split)
    xy = np.stack([3.0 * frames / FPS, np.zeros(len(frames))], axis=1)
    tv = estimate_track(frames, xy, FPS, VelocityConfig(method="kalman", max_gap_frames=15),
                        np.broadcast_to(1e-4 * np.eye(2), (len(frames), 2, 2)))
    assert tv.segment[:80].tolist() == [0] * 80
    assert set(tv.segment[80:].tolist()) == {1}
    assert np.allclose(tv.v_mps[:, 0], 3.0, atol=0.05)


def test_nan_positions_inside_a_bridged_gap_are_filled_and_elsewhere_raise() -> None:
    frames = np.arange(60)
    xy = np.stack([2.0 * frames / FPS, np.zeros(60)], axis=1)
    xy[20:25] = np.nan
    tv = estimate_track(frames, xy, FPS, VelocityConfig(method="savgol"))
    assert np.isfinite(tv.v_mps).all()
    assert np.allclose(tv.xy_m[22], [2.0 * 22 / FPS, 0.0], atol=1e-6)
    xy[0] = np.nan
    with pytest.raises(NonFinitePositionError, match=r"track 0: NaN/inf positions at frames \[0\]"):
        estimate_track(frames, xy, FPS, VelocityConfig(method="savgol"))
    with pytest.raises(NonFinitePositionError, match="all 60 positions"):
        estimate_track(frames, np.full((60, 2), np.nan), FPS)


def test_a_track_shorter_than_the_window_names_the_track_and_the_need() -> None:
    frames = np.arange(8)
    xy = np.zeros((8, 2))
    with pytest.raises(TrackTooShortError, match=r"track 7: segment frames 0–7 spans 8 frames; method 'window' needs at least 11"):
        estimate_track(frames, xy, FPS, VelocityConfig(method="window"), track_id=7)


def test_config_rejects_unknown_methods_listing_valid_ones() -> None:
    with pytest.raises(VelocityError, match="window, savgol, butter, kalman"):
        VelocityConfig(method="magic")
    with pytest.raises(VelocityError, match="odd"):
        VelocityConfig(method="savgol", window_frames=10)


def test_homography_jacobian_matches_finite_differences_and_grows_far_from_the_camera() -> None:
    H = _cam().image_to_rink()
    uv = apply_homography(_cam().rink_to_image(), [[0.0, -8.0], [0.0, 10.0]])
    J = homography_jacobian(H, uv)
    eps = 1e-3
    for k in range(2):
        for c in range(2):
            d = np.zeros(2)
            d[c] = eps
            fd = (apply_homography(H, uv[k] + d) - apply_homography(H, uv[k] - d))[0] / (2 * eps)
            assert np.allclose(J[k, :, c], fd, rtol=1e-5, atol=1e-9)
    near, far = np.abs(np.linalg.det(J))
    assert far > 3 * near  # perspective compression: a pixel covers more ice far away


def test_the_95_percent_interval_covers_the_truth_about_95_percent_of_the_time() -> None:
    rng = np.random.default_rng(4)
    n, sigma = 90, 0.05
    t = np.arange(n) / FPS
    truth = np.stack([4.0 * t, 1.0 * t], axis=1)
    cov = np.broadcast_to(sigma**2 * np.eye(2), (n, 2, 2))
    hits = []
    for _ in range(200):
        tv = estimate_track(np.arange(n), truth + rng.normal(0, sigma, (n, 2)), FPS,
                            VelocityConfig(method="savgol"), cov)
        hits.append(abs(tv.speed_mps[45] - np.hypot(4, 1)) <= tv.speed_ci95_mps[45])
    assert 0.90 <= np.mean(hits) <= 0.99


def test_noise_estimate_from_second_differences_recovers_sigma() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(600) / FPS
    xy = np.stack([5 * t, 0 * t], axis=1) + rng.normal(0, 0.04, (600, 2))
    assert estimate_noise_m(np.arange(600), xy) == pytest.approx(0.04, rel=0.15)


def test_robust_foot_point_undoes_stride_widened_boxes() -> None:
    rng = np.random.default_rng(6)
    n = 90
    u = 400 + 6.0 * np.arange(n)
    half = 18.0
    extra = np.where(rng.random(n) < 0.4, 25.0, 0.0)  # a leg thrown sideways
    side = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    x1 = u - half + np.minimum(side, 0) * extra
    x2 = u + half + np.maximum(side, 0) * extra
    boxes = np.stack([x1, np.full(n, 300.0), x2, np.full(n, 420.0)], axis=1)
    err_bc = np.abs(bottom_centre(boxes)[:, 0] - u).mean()
    err_rb = np.abs(robust_foot_points(boxes)[:, 0] - u).mean()
    assert err_rb < 0.3 * err_bc
    assert np.allclose(robust_foot_points(boxes)[:, 1], 420.0)


def _tracks_from_camera(n: int = 60) -> tuple[pd.DataFrame, np.ndarray]:
    cam = _cam()
    H_img = cam.image_to_rink()
    t = np.arange(n) / FPS
    rows = []
    for tid, (x0, y0, vx, vy) in enumerate([(-8, -3, 5.0, 0.0), (6, 5, -3.0, 2.0)]):
        xy = np.stack([x0 + vx * t, y0 + vy * t], axis=1)
        uv = apply_homography(cam.rink_to_image(), xy)
        for f in range(n):
            rows.append({"frame": f, "track_id": tid, "player_id": tid, "team": "light",
                         "role": "player", "x1": uv[f, 0] - 15, "y1": uv[f, 1] - 90,
                         "x2": uv[f, 0] + 15, "y2": uv[f, 1], "score": 0.9,
                         "foot_u_px": uv[f, 0], "foot_v_px": uv[f, 1],
                         "x_m": xy[f, 0], "y_m": xy[f, 1]})
    return pd.DataFrame(rows), np.broadcast_to(H_img, (n, 3, 3)).copy()


def test_estimate_velocities_reprojects_foot_points_and_returns_the_contract_columns() -> None:
    tracks, H = _tracks_from_camera()
    out = estimate_velocities(tracks, FPS, "savgol", H=H, reproj_rmse_m=np.full(len(H), 0.05))
    assert list(out.columns) == list(VELOCITY_COLUMNS)
    assert len(out) == len(tracks)
    a = out[out.track_id == 0]
    b = out[out.track_id == 1]
    assert np.allclose(a.speed_mps, 5.0, atol=0.01)
    assert np.allclose(b[["vx_mps", "vy_mps"]].to_numpy(), [-3.0, 2.0], atol=0.01)
    assert (a.band == "medium").all() and (b.band == "low").all()
    # the far track's interval is wider (perspective compression)
    assert b.speed_ci95_mps.median() > a.speed_ci95_mps.median()
    assert (out.method == "savgol").all() and (out.window_frames == 21).all()


def test_estimate_velocities_keeps_short_tracks_as_nan_or_raises_on_request() -> None:
    tracks, _ = _tracks_from_camera(60)
    short = tracks[(tracks.track_id == 1) & (tracks.frame < 5)]
    df = pd.concat([tracks[tracks.track_id == 0], short])
    out = estimate_velocities(df, FPS, "window")
    assert out[out.track_id == 1].speed_mps.isna().all()
    assert (out[out.track_id == 1].band == "unknown").all()
    with pytest.raises(TrackTooShortError, match="track 1"):
        estimate_velocities(df, FPS, "window", short_tracks="raise")


def test_estimate_velocities_names_missing_columns_duplicates_and_nan_positions() -> None:
    tracks, _ = _tracks_from_camera(30)
    with pytest.raises(VelocityError, match=r"missing column\(s\) \['x_m'\]"):
        estimate_velocities(tracks.drop(columns="x_m"), FPS)
    with pytest.raises(VelocityError, match="duplicate row for track 0 at frame 3"):
        estimate_velocities(pd.concat([tracks, tracks.iloc[[3]]]), FPS)
    bad = tracks.copy()
    bad.loc[5, "x_m"] = np.nan
    with pytest.raises(NonFinitePositionError, match=r"track 0: NaN/inf positions at frames \[5\]"):
        estimate_velocities(bad, FPS, nan_positions="raise")
    out = estimate_velocities(bad, FPS, "kalman")
    assert np.isfinite(out.loc[(out.track_id == 0) & (out.frame == 5), "x_m"]).all()


def test_project_points_gives_nan_where_the_frame_has_no_homography() -> None:
    H = np.stack([np.eye(3), np.full((3, 3), np.nan)])
    out = project_points(H, [[1.0, 2.0], [3.0, 4.0]])
    assert np.allclose(out[0], [1.0, 2.0]) and np.isnan(out[1]).all()
