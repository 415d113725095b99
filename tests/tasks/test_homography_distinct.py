"""Round 10: zoomed-in fits built from duplicate detections, and the rink's symmetric relabellings.

The frame-33 detections below are the default detector's output on oracle zoom clip s1202
(``benchmarks/localisation_symmetry.py``): 3 physical landmarks (two faceoff spots, one
faceoff-circle point), of which the circle point was detected four times within 30 px and a
spot twice. Before Round 10 a cold start fitted those 7 detections exactly as 4 landmarks
20 m from where the camera looked.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tasks.detection.types import LandmarkDetections
from tasks.homography import LocalisationError, MeasureConfig, localize_chunk, measure_frame
from tasks.homography.chunk import AIM_MARGIN_M, CHUNK_MEASURE_CONFIG, CHUNK_PRIOR, DISTINCT_PX
from tasks.homography.geometry import aim_point_batch, distinct_count
from tasks.homography.identity import catalogue
from tasks.homography.measure import ground_error_m, pose_implausible
from tasks.homography.simulate import visible_landmarks
from tasks.homography.types import CameraPose, CameraPrior
from tasks.rink import NHL
from tasks.synth.camera import Camera

W, H = 1280, 720
GRID = np.array([[u, v] for u in (200.0, 640.0, 1080.0) for v in (200.0, 400.0, 650.0)])

S1202_F33 = LandmarkDetections(
    uv=np.array([[993.8, 132.7], [557.4, 699.2], [73.3, 40.5], [60.0, 48.3], [87.5, 30.2], [562.4, 699.1], [70.6, 42.0]]),
    score=np.array([0.63, 0.56, 0.46, 0.39, 0.38, 0.37, 0.32]),
    group=np.array(["faceoff_spot", "faceoff_spot", "circle_point", "circle_point", "circle_point", "faceoff_spot",
                    "circle_point"]),
)
#: the true image→rink homography of that frame (the oracle's)
S1202_F33_H = np.array([[0.01129048, 0.001775636, -18.160455307], [0.003682453, -0.032556436, 8.429591896],
                        [0.0, 0.001192316, 1.0]])


#: frame 96 of the same clip: 6 distinct points (two false positives), fitted before Round 10
#: as a 0.4-width-focal camera looking 15 m into the near stands
S1202_F96 = LandmarkDetections(
    uv=np.array([[432.7, 37.6], [89.8, 232.6], [284.6, 124.3], [643.7, 176.7], [632.5, 181.2], [475.6, 41.6],
                 [88.8, 49.2], [625.3, 71.3], [622.2, 185.6], [12.4, 222.2], [609.2, 190.1]]),
    score=np.array([0.84, 0.7, 0.63, 0.5, 0.39, 0.39, 0.39, 0.38, 0.34, 0.32, 0.32]),
    group=np.array(["circle_point", "circle_point", "faceoff_spot"] + ["circle_point"] * 8),
)
S1202_F96_H = np.array([[0.011185306, 0.00240985, -27.880637546], [0.006168007, -0.034693212, 10.400567529],
                        [0.0, 0.001305338, 1.0]])


def _median_error_m(H_est: np.ndarray, H_true: np.ndarray) -> float:
    return float(np.median(ground_error_m(H_est, H_true, GRID)))


@pytest.mark.parametrize(
    ("uv", "radius", "expected"),
    [
        (np.zeros((0, 2)), 30.0, 0),
        ([[5.0, 5.0]], 30.0, 1),
        ([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]], 30.0, 3),
        ([[0.0, 0.0], [20.0, 0.0], [40.0, 0.0], [500.0, 500.0]], 30.0, 2),  # a chain merges
        ([[0.0, 0.0], [20.0, 0.0], [40.0, 0.0], [500.0, 500.0]], 15.0, 4),
        ([[0.0, 0.0], [0.0, 0.0]], 0.0, 2),  # radius 0: every point counts
    ],
)
def test_distinct_count_merges_points_closer_than_the_radius(uv: object, radius: float, expected: int) -> None:
    assert distinct_count(np.asarray(uv, float), radius) == expected


def test_min_distinct_px_must_be_non_negative() -> None:
    with pytest.raises(LocalisationError, match="min_distinct_px"):
        MeasureConfig(min_distinct_px=-1.0)
    assert MeasureConfig().min_distinct_px == 0.0  # off for direct measure_frame callers (the detector's pass)
    assert CHUNK_MEASURE_CONFIG.min_distinct_px == DISTINCT_PX > 0


def test_s1202_duplicates_fitted_far_away_without_the_check_and_rejected_with_it() -> None:
    before = measure_frame(S1202_F33, NHL, None, image_wh=(W, H), config=MeasureConfig())
    assert before.H is not None and _median_error_m(before.H, S1202_F33_H) > 10.0  # the Round 9 bug, reproduced
    after = measure_frame(S1202_F33, NHL, None, image_wh=(W, H), config=CHUNK_MEASURE_CONFIG)
    assert after.H is None or _median_error_m(after.H, S1202_F33_H) < 2.0
    if after.H is None:
        assert after.reason


def test_localize_chunk_uses_the_check_by_default_and_can_turn_it_off() -> None:
    frames = [np.zeros((H, W), np.uint8)] * 2
    lms = [S1202_F33] * 2
    on = localize_chunk(frames, lms, NHL, image_wh=(W, H))
    off = localize_chunk(frames, lms, NHL, image_wh=(W, H), measure_config=MeasureConfig(), prior=CameraPrior())
    assert all(m.H is None or _median_error_m(m.H, S1202_F33_H) < 2.0 for m in on.measured)
    assert any(m.H is not None and _median_error_m(m.H, S1202_F33_H) > 10.0 for m in off.measured)


def _close_pair_view() -> tuple[Camera, LandmarkDetections]:
    """A wide view and 4 of its true landmarks (named), two of them < 25 px apart in the image."""
    cam = Camera(x_m=0.5, y_m=-40.0, z_m=10.0, pan_rad=0.45, tilt_rad=0.25, focal_px=900.0, width_px=W, height_px=H)
    uv, names, groups, _ = visible_landmarks(cam, NHL, 4.0)
    d = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    assert d[i, j] < 25.0
    # two more points far from the pair and from each other
    far = np.argsort(-np.linalg.norm(uv - uv[i], axis=1))
    k = int(far[0])
    rest = [m for m in far if min(np.linalg.norm(uv[m] - uv[[i, k]], axis=1)) > 200][:1]
    sel = [int(i), int(j), k, *[int(m) for m in rest]]
    assert len(sel) == 4
    return cam, LandmarkDetections(uv[sel], np.ones(4), np.array(groups)[sel], np.array(names)[sel])


def test_a_fit_needs_enough_distinct_points_when_the_check_is_on() -> None:
    cam, dets = _close_pair_view()
    off = measure_frame(dets, NHL, None, image_wh=(W, H), config=MeasureConfig())
    assert off.H is not None and _median_error_m(off.H, cam.image_to_rink()) < 0.05
    on = measure_frame(dets, NHL, None, image_wh=(W, H), config=MeasureConfig(min_distinct_px=30.0))
    assert on.H is None and "distinct" in on.reason


def _relabel(dets: LandmarkDetections, sx: float, sy: float) -> LandmarkDetections:
    """The detections named as the instances at (sx·x, sy·y): a rink-symmetric relabelling."""
    cat = catalogue(NHL)
    names = []
    for n in dets.name.tolist():
        x, y = cat.xy[cat.index[n]]
        d = np.linalg.norm(cat.xy - [sx * x, sy * y], axis=1)
        same = [m for m in np.flatnonzero(d < 1e-6) if cat.group_of[m] == cat.group_of[cat.index[n]]]
        assert same, n
        names.append(cat.names[same[0]])
    return dataclasses.replace(dets, name=np.array(names))


@pytest.mark.parametrize(("sx", "sy", "what"), [(-1.0, 1.0, "x-mirror"), (1.0, -1.0, "y-mirror"), (-1.0, -1.0, "rotation")])
def test_a_zoomed_view_at_one_end_is_not_fitted_under_a_symmetric_relabelling(sx: float, sy: float, what: str) -> None:
    # zoomed in on the right end zone's far circle from the near-side stands at centre ice
    cam = Camera(x_m=0.5, y_m=-26.0, z_m=10.0, pan_rad=0.72, tilt_rad=0.27, focal_px=2900.0, width_px=W, height_px=H)
    uv, names, groups, _ = visible_landmarks(cam, NHL, 4.0)
    assert len(uv) >= 4 and all("right" in n for n in names if "left" in n or "right" in n)
    dets = LandmarkDetections(uv, np.ones(len(uv)), np.array(groups), np.array(names))
    right = measure_frame(dets, NHL, None, image_wh=(W, H), config=CHUNK_MEASURE_CONFIG)
    assert right.H is not None and _median_error_m(right.H, cam.image_to_rink()) < 0.05
    wrong = measure_frame(_relabel(dets, sx, sy), NHL, None, image_wh=(W, H), config=CHUNK_MEASURE_CONFIG)
    assert wrong.H is None, what  # mirrored: no camera above the ice; rotated: camera on the far side


def test_aim_point_is_where_the_optical_axis_meets_the_ice() -> None:
    p = {"x_m": np.array([0.0, 3.0]), "y_m": np.array([-20.0, -30.0]), "z_m": np.array([10.0, 10.0]),
         "pan_rad": np.array([0.0, np.pi / 2]), "tilt_rad": np.array([np.pi / 4, np.pi / 4])}
    ax, ay = aim_point_batch(p)
    np.testing.assert_allclose(ax, [0.0, 13.0], atol=1e-9)
    np.testing.assert_allclose(ay, [-10.0, -30.0], atol=1e-9)
    with pytest.raises(LocalisationError, match="aim_margin_m"):
        CameraPrior(aim_margin_m=-1.0)


def test_a_camera_looking_into_the_near_stands_is_implausible_for_the_chunk_prior() -> None:
    # the pose fitted to s1202 frame 96 before Round 10 (optical axis meets the ice at y = -28 m)
    stands = CameraPose(x_m=11.9, y_m=-44.8, z_m=21.9, pan_rad=0.279, tilt_rad=0.900, roll_rad=0.01, focal_px=509.0)
    assert pose_implausible(stands, NHL, CameraPrior(), W) == ""
    assert pose_implausible(stands, NHL, CHUNK_PRIOR, W) != ""
    # a zoomed camera looking at the near boards from the stands is fine
    ok = CameraPose(x_m=0.4, y_m=-24.0, z_m=9.3, pan_rad=-0.3, tilt_rad=0.6, roll_rad=0.0, focal_px=3100.0)
    assert pose_implausible(ok, NHL, CHUNK_PRIOR, W) == ""
    assert CHUNK_PRIOR.aim_margin_m == AIM_MARGIN_M and CameraPrior().aim_margin_m is None


def test_s1202_frame_96_fitted_into_the_stands_without_the_checks_and_not_with_them() -> None:
    before = measure_frame(S1202_F96, NHL, None, image_wh=(W, H), config=MeasureConfig(), prior=CameraPrior())
    assert before.H is not None and _median_error_m(before.H, S1202_F96_H) > 10.0
    after = measure_frame(S1202_F96, NHL, None, image_wh=(W, H), config=CHUNK_MEASURE_CONFIG, prior=CHUNK_PRIOR)
    assert after.H is None or _median_error_m(after.H, S1202_F96_H) < 2.0


def test_fixed_centre_above_focal_w_keeps_the_prior_position_in_zoomed_views() -> None:
    with pytest.raises(LocalisationError, match="fixed_centre_above_focal_w"):
        MeasureConfig(fixed_centre_above_focal_w=0.0)
    truth = Camera(x_m=0.5, y_m=-26.0, z_m=10.0, pan_rad=0.2, tilt_rad=0.33, focal_px=2600.0, width_px=W, height_px=H)
    uv, names, groups, _ = visible_landmarks(truth, NHL, 4.0)
    assert len(uv) >= 6  # enough for a free-position refit (MeasureConfig.free_centre_min_inliers)
    uv = uv + np.random.default_rng(3).normal(0, 1.0, uv.shape)
    dets = LandmarkDetections(uv, np.ones(len(uv)), np.array(groups), np.array(names))
    # the carried prior: the same view from a position 2 m off along the optical axis
    prior_cam = Camera(x_m=0.5 - 0.4, y_m=-28.0, z_m=10.7, pan_rad=0.2, tilt_rad=0.33, focal_px=2800.0,
                       width_px=W, height_px=H)
    H_prior = prior_cam.image_to_rink()
    keep = measure_frame(dets, NHL, H_prior, image_wh=(W, H), config=dataclasses.replace(CHUNK_MEASURE_CONFIG,
                         fixed_centre_above_focal_w=1.6))
    free = measure_frame(dets, NHL, H_prior, image_wh=(W, H), config=CHUNK_MEASURE_CONFIG)
    assert keep.camera is not None and free.camera is not None
    prior_pos = np.array([prior_cam.x_m, prior_cam.y_m, prior_cam.z_m])
    np.testing.assert_allclose([keep.camera.x_m, keep.camera.y_m, keep.camera.z_m], prior_pos, atol=0.05)
    assert np.linalg.norm(np.array([free.camera.x_m, free.camera.y_m, free.camera.z_m]) - prior_pos) > 0.3


def test_the_cold_start_screening_does_not_apply_the_aim_check() -> None:
    # screening with it removed the runner-up of an ambiguous cold start on tuning clip s1433,
    # whose winner (a camera at z = 3 m, f = 0.3 W) then carried a wrong fit over 148 frames
    from tasks.homography.identity import loosened

    assert loosened(CHUNK_PRIOR).aim_margin_m is None
