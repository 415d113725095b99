"""The pinhole camera's homographies agree with its full projection."""

from __future__ import annotations

import numpy as np

from tasks.synth.camera import Camera, apply_homography


def _cam() -> Camera:
    return Camera(x_m=2.0, y_m=-25.0, z_m=9.0, pan_rad=0.2, tilt_rad=0.3, focal_px=900.0,
                  width_px=1280, height_px=720)


def test_homography_matches_projection_of_ice_points() -> None:
    cam = _cam()
    pts = np.array([[0.0, 0.0], [10.0, 5.0], [-20.0, 10.0]])
    uv, depth = cam.project(np.c_[pts, np.zeros(3)])
    assert (depth > 0).all()
    assert np.allclose(apply_homography(cam.rink_to_image(), pts), uv, atol=1e-6)
    assert np.allclose(apply_homography(cam.image_to_rink(), uv), pts, atol=1e-6)


def test_pan_moves_the_view_right_and_tilt_moves_it_down() -> None:
    base = _cam()
    centre_ground = apply_homography(base.image_to_rink(), [[640, 360]])[0]
    panned = Camera(**{**base.__dict__, "pan_rad": 0.4})
    assert apply_homography(panned.image_to_rink(), [[640, 360]])[0][0] > centre_ground[0]
    tilted = Camera(**{**base.__dict__, "tilt_rad": 0.5})
    assert apply_homography(tilted.image_to_rink(), [[640, 360]])[0][1] < centre_ground[1]
