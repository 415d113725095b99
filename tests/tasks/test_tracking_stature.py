"""Stature (box height in metres) from a frame's ground homography: known answers on constructed cameras."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.synth.camera import Camera
from tasks.tracking.stature import ground_camera, robust_mean, stature_m

WH = (1280, 720)
CAMERAS = [
    Camera(0.7, -31.1, 10.5, 0.0, 0.25, 587.5, *WH),  # the benchmark's fixed wide view (pan 0)
    Camera(0.0, -28.0, 9.0, 0.35, 0.32, 1400.0, *WH),  # panned and zoomed in
    Camera(3.0, -35.0, 14.0, -0.6, 0.4, 900.0, *WH),
]


def _boxes(cam: Camera, xy: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    foot, _ = cam.project(np.c_[xy, np.zeros(len(xy))])
    top, _ = cam.project(np.c_[xy, h])
    return np.c_[foot[:, 0] - 6, top[:, 1], foot[:, 0] + 6, foot[:, 1]], foot


@pytest.mark.parametrize("cam", CAMERAS)
def test_focal_and_heights_recovered(cam: Camera) -> None:
    gc = ground_camera(cam.image_to_rink(), WH)
    assert gc is not None
    assert gc.focal_px == pytest.approx(cam.focal_px, rel=1e-6)
    xy = np.array([[0.0, 0.0], [6.0, 4.0], [-9.0, -5.0], [12.0, 8.0]])
    h = np.array([1.45, 1.6, 1.75, 1.9])
    box, foot = _boxes(cam, xy, h)
    np.testing.assert_allclose(stature_m(box, foot, cam.image_to_rink(), WH), h, atol=1e-6)
    # bottom centre when the foot point is missing (here the same point)
    np.testing.assert_allclose(stature_m(box, None, cam.image_to_rink(), WH), h, atol=1e-6)
    nan_foot = foot.copy()
    nan_foot[1] = np.nan
    np.testing.assert_allclose(stature_m(box, nan_foot, cam.image_to_rink(), WH), h, atol=1e-6)


def test_scale_and_sign_of_h_do_not_matter() -> None:
    cam = CAMERAS[1]
    box, foot = _boxes(cam, np.array([[2.0, 1.0]]), np.array([1.7]))
    for k in (1e-3, -1.0, 250.0):
        assert stature_m(box, foot, k * cam.image_to_rink(), WH)[0] == pytest.approx(1.7, abs=1e-6)


def test_one_pixel_of_box_top_is_centimetres_at_game_distance() -> None:
    """The wide view: a 1.6 m skater 30 m away is ≈ 30 px; 1 px of box top ≈ 5 cm."""
    cam = CAMERAS[0]
    box, foot = _boxes(cam, np.array([[0.0, 0.0]]), np.array([1.6]))
    assert 20 < box[0, 3] - box[0, 1] < 40
    box2 = box.copy()
    box2[0, 1] -= 1.0
    dh = stature_m(box2, foot, cam.image_to_rink(), WH)[0] - 1.6
    assert 0.03 < dh < 0.08


def test_no_camera_gives_nan() -> None:
    box = np.array([[100.0, 100.0, 110.0, 130.0]])
    assert np.isnan(stature_m(box, None, None, WH)).all()
    assert np.isnan(stature_m(box, None, np.full((3, 3), np.nan), WH)).all()
    assert ground_camera(np.zeros((3, 3)), WH) is None
    assert stature_m(np.zeros((0, 4)), None, CAMERAS[0].image_to_rink(), WH).shape == (0,)


def test_robust_mean_ignores_outliers_and_nan() -> None:
    v = np.array([1.6, 1.61, 1.59, 1.6, 1.62, 3.0, np.nan, 0.2, 1.6, 1.58])
    assert robust_mean(v) == pytest.approx(1.6, abs=0.01)
    assert np.isnan(robust_mean([np.nan]))
    assert robust_mean([1.5]) == 1.5
