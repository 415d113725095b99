"""The camera-pose fit's analytic Jacobian and solvers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tasks.homography.camera_fit import SOLVERS, _project, _project_jacobian, fit_pose, project
from tasks.homography.types import CameraPose
from tasks.rink import NHL, landmark_xy

WH = (1280, 720)
TRUE = CameraPose(2.0, -(NHL.half_width_m + 14.0), 11.0, 0.4, 0.3, 0.01, 1100.0)


def _visible(pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
    _, xy = landmark_xy(NHL)
    uv, depth = project(pose, xy, WH)
    keep = (depth > 0) & (uv[:, 0] > 0) & (uv[:, 0] < WH[0]) & (uv[:, 1] > 0) & (uv[:, 1] < WH[1])
    return uv[keep], xy[keep]


def test_the_analytic_jacobian_matches_central_differences() -> None:
    p = np.array([1.0, -30.0, 11.0, 0.3, 0.25, 0.02, math.log(1500.0)])
    xy = np.random.default_rng(0).uniform(-25, 25, (6, 2))
    uv, depth, J = _project_jacobian(p, xy, WH)
    uv0, depth0 = _project(p, xy, WH)
    np.testing.assert_allclose(uv, uv0, atol=1e-9)
    np.testing.assert_allclose(depth, depth0)
    eps = 1e-6
    for k in range(7):
        d = np.zeros(7)
        d[k] = eps
        numeric = ((_project(p + d, xy, WH)[0] - _project(p - d, xy, WH)[0]) / (2 * eps)).ravel()
        np.testing.assert_allclose(J[:, k], numeric, rtol=1e-5, atol=1e-6 * max(1.0, float(np.abs(numeric).max())))


@pytest.mark.parametrize("free_centre", [False, True])
def test_every_solver_recovers_the_camera_and_ignores_a_gross_outlier(free_centre: bool) -> None:
    uv, xy = _visible(TRUE)
    uv = uv + np.random.default_rng(1).normal(0, 0.5, uv.shape)
    uv[0] += (60.0, -40.0)  # one wrong landmark
    init = CameraPose(TRUE.x_m, TRUE.y_m, TRUE.z_m, TRUE.pan_rad + 0.03, TRUE.tilt_rad - 0.02, 0.0, TRUE.focal_px * 1.05)
    poses = {}
    for solver in SOLVERS:
        pose, resid, cost = fit_pose(uv, xy, WH, init, free_centre=free_centre, scale_px=3.0, solver=solver)
        err = np.linalg.norm(project(pose, xy, WH)[0] - project(TRUE, xy, WH)[0], axis=1)
        assert np.median(err) < 0.5, (solver, np.median(err))
        assert resid[0] > 30.0  # the outlier stays an outlier
        assert cost > 0.0
        poses[solver] = pose
    assert abs(poses["lm"].pan_rad - poses["trf-2point"].pan_rad) < 1e-4
    assert abs(poses["lm"].focal_px - poses["trf-2point"].focal_px) < 0.5


def test_levenberg_marquardt_falls_back_when_there_are_too_few_residuals() -> None:
    uv, xy = _visible(TRUE)
    init = CameraPose(TRUE.x_m, TRUE.y_m, TRUE.z_m, TRUE.pan_rad + 0.01, TRUE.tilt_rad, 0.0, TRUE.focal_px)
    pose, _, _ = fit_pose(uv[:2], xy[:2], WH, init, free_centre=True, scale_px=3.0)  # 4 residuals, 6 unknowns
    assert np.isfinite(pose.focal_px)


def test_an_unknown_solver_is_named_in_the_error() -> None:
    uv, xy = _visible(TRUE)
    with pytest.raises(ValueError, match="solver must be one of"):
        fit_pose(uv, xy, WH, TRUE, free_centre=False, scale_px=3.0, solver="newton")
