"""Building blocks of the tracker: IoU, assignment, Kalman filter, Jacobian, appearance."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.types import Detections
from tasks.synth.camera import Camera, apply_homography
from tasks.tracking.appearance import FEATURE_DIM, appearance_features, torso_brightness
from tasks.tracking.kalman import ConstantVelocityKF, constant_velocity_model, homography_jacobian
from tasks.tracking.matching import INFEASIBLE, cosine_distance, iou_matrix, linear_assignment
from tasks.tracking.teams import cluster_teams, vote_roles_and_teams


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        ([[0, 0, 10, 10]], [[0, 0, 10, 10]], [[1.0]]),
        ([[0, 0, 10, 10]], [[5, 0, 15, 10]], [[50 / 150]]),
        ([[0, 0, 10, 10]], [[20, 20, 30, 30]], [[0.0]]),
        (np.zeros((0, 4)), [[0, 0, 1, 1]], np.zeros((0, 1))),
        ([[0, 0, 1, 1]], np.zeros((0, 4)), np.zeros((1, 0))),
    ],
)
def test_iou_matrix_matches_hand_computed_values_including_empty_inputs(a, b, expected) -> None:
    assert np.allclose(iou_matrix(a, b), expected)


def test_linear_assignment_returns_matches_and_leftovers_and_respects_the_cost_limit() -> None:
    cost = np.array([[0.1, 0.9, INFEASIBLE], [0.8, 0.2, 0.3], [INFEASIBLE, INFEASIBLE, 0.95]])
    matches, un_rows, un_cols = linear_assignment(cost, max_cost=0.5)
    assert matches.tolist() == [[0, 0], [1, 1]]
    assert un_rows.tolist() == [2]
    assert un_cols.tolist() == [2]
    m, r, c = linear_assignment(np.zeros((0, 3)), 1.0)
    assert m.shape == (0, 2) and r.size == 0 and c.tolist() == [0, 1, 2]


def test_cosine_distance_is_zero_for_equal_and_one_for_orthogonal_features() -> None:
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert np.allclose(cosine_distance(a, a), [[0, 1], [1, 0]])


def test_kalman_filter_learns_a_constant_velocity_from_positions() -> None:
    F, Q = constant_velocity_model(2, 1 / 30, 1.0)
    kf = ConstantVelocityKF([0.0, 0.0], pos_std=0.1, vel_std=5.0)
    R = np.eye(2) * 0.01
    for k in range(1, 60):
        kf.predict(F, Q)
        kf.update([k * 0.2, -k * 0.1], R)  # 6 m/s, −3 m/s at 30 fps
    assert np.allclose(kf.velocity, [6.0, -3.0], atol=0.3)
    d2 = kf.mahalanobis_sq(np.array([[kf.position[0], kf.position[1]], [kf.position[0] + 5, 0]]), R)
    assert d2[0] < 1e-6 < 100 < d2[1]


def test_homography_jacobian_agrees_with_finite_differences() -> None:
    cam = Camera(0.0, -23.0, 9.0, 0.3, 0.35, 1400.0, 1280, 720)
    H = cam.image_to_rink()
    uv = np.array([[640.0, 500.0], [200.0, 300.0]])
    J = homography_jacobian(H, uv)
    eps = 0.5
    du = (apply_homography(H, uv + np.array([eps, 0.0])) - apply_homography(H, uv - np.array([eps, 0.0]))) / (2 * eps)
    dv = (apply_homography(H, uv + np.array([0.0, eps])) - apply_homography(H, uv - np.array([0.0, eps]))) / (2 * eps)
    assert np.allclose(J[:, :, 0], du, rtol=1e-3)
    assert np.allclose(J[:, :, 1], dv, rtol=1e-3)
    # a far (higher in the image) point covers more metres per pixel than a near one
    assert abs(np.linalg.det(J[1])) > abs(np.linalg.det(J[0]))


def _jersey_image() -> tuple[np.ndarray, Detections]:
    img = np.full((180, 320, 3), 235, np.uint8)  # white ice
    img[40:120, 40:70] = (30, 30, 200)  # red jersey (BGR)
    img[40:120, 140:170] = (200, 60, 20)  # blue jersey
    img[40:120, 240:270] = (40, 40, 210)  # another red one
    xyxy = np.array([[40, 30, 70, 120], [140, 30, 170, 120], [240, 30, 270, 120], [400, 0, 420, 20]])
    return img, Detections.from_names(xyxy, [0.9] * 4, ["player_light"] * 4)


def test_appearance_features_are_unit_vectors_that_tell_jersey_colours_apart() -> None:
    img, det = _jersey_image()
    f = appearance_features(img, det)
    assert f.shape == (4, FEATURE_DIM) and f.dtype == np.float32
    assert np.allclose(np.linalg.norm(f[:3], axis=1), 1.0, atol=1e-5)
    assert np.isnan(f[3]).all()  # box outside the frame → "no appearance"
    d = cosine_distance(f[:3], f[:3])
    assert d[0, 2] < 0.1 < 0.3 < d[0, 1]


def test_appearance_features_reject_a_non_bgr_image_naming_the_shape() -> None:
    with pytest.raises(ValueError, match="frame_bgr"):
        appearance_features(np.zeros((10, 10), np.uint8), Detections.empty())


def test_team_clustering_names_the_brighter_jerseys_light() -> None:
    img = np.zeros((100, 400, 3), np.uint8)
    boxes = []
    for k in range(4):
        colour = 240 if k % 2 == 0 else 25
        img[10:90, 20 + 100 * k : 60 + 100 * k] = colour
        boxes.append([20 + 100 * k, 0, 60 + 100 * k, 100])
    f = appearance_features(img, Detections.from_names(np.array(boxes), [1.0] * 4, ["player_light"] * 4))
    assert torso_brightness(f)[0] > torso_brightness(f)[1]
    assert cluster_teams(f).tolist() == ["light", "dark", "light", "dark"]


def test_role_and_team_votes_follow_the_majority_and_referees_have_no_team() -> None:
    votes = vote_roles_and_teams([1, 1, 1, 2, 2, 3], ["player", "player", "goalie", "referee", "referee", "player"],
                                 ["dark", "dark", "light", "none", "none", "none"])
    assert votes.loc[1, "role"] == "player" and votes.loc[1, "team"] == "dark"
    assert votes.loc[2, "role"] == "referee" and votes.loc[2, "team"] == "none"
    assert votes.loc[3, "team"] == "unknown"
