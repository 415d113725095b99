"""Rink localisation: identities, per-frame fit, registration, stabilisation, metrics."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.types import LandmarkDetections
from tasks.homography import (
    FrameHomography,
    FrameStatus,
    HomographySeries,
    LocalisationError,
    compose,
    decompose,
    interframe,
    localize_chunk,
    measure_frame,
    stabilize,
    static_mask,
)
from tasks.homography.draw import render_view
from tasks.homography.geometry import apply_h
from tasks.homography.measure import ground_error_m
from tasks.homography.metrics import foot_errors_m, iou_part, iou_whole
from tasks.homography.simulate import (
    DetectorNoise,
    camera_path,
    simulate_landmarks,
    visible_landmarks,
)
from tasks.rink import NHL
from tasks.synth.camera import Camera

W, H = 1280, 720
PROBE = np.array([[640.0, 500.0], [200.0, 650.0], [1100.0, 420.0]])


def _cam(**kw: float) -> Camera:
    base = {"x_m": 0.5, "y_m": -28.0, "z_m": 10.0, "pan_rad": 0.15, "tilt_rad": 0.33, "focal_px": 1150.0}
    base.update(kw)
    return Camera(width_px=W, height_px=H, **base)  # type: ignore[arg-type]


def _dets(cam: Camera, names: bool, sigma: float = 0.0) -> LandmarkDetections:
    uv, nm, gr, _ = visible_landmarks(cam, NHL, 4.0)
    uv = uv + np.random.default_rng(0).normal(0, sigma, uv.shape)
    return LandmarkDetections(uv, np.ones(len(uv)), np.array(gr), np.array(nm if names else [""] * len(nm)))


def _err(H_est: np.ndarray | None, cam: Camera) -> float:
    assert H_est is not None
    return float(ground_error_m(H_est, cam.image_to_rink(), PROBE).max())


# --- geometry -------------------------------------------------------------------------------


def test_decompose_recovers_the_camera_and_compose_inverts_it() -> None:
    cam = _cam(pan_rad=-0.4, focal_px=2500.0)
    pose = decompose(cam.image_to_rink(), (W, H))
    assert pose.x_m == pytest.approx(cam.x_m, abs=1e-6)
    assert pose.y_m == pytest.approx(cam.y_m, abs=1e-6)
    assert pose.z_m == pytest.approx(cam.z_m, abs=1e-6)
    assert pose.pan_rad == pytest.approx(cam.pan_rad, abs=1e-9)
    assert pose.focal_px == pytest.approx(cam.focal_px, rel=1e-9)
    assert abs(pose.roll_rad) < 1e-9
    assert np.allclose(compose(pose, (W, H)), cam.image_to_rink(), atol=1e-9)


# --- per-frame measurement --------------------------------------------------------------------


def test_named_landmarks_give_the_exact_homography() -> None:
    cam = _cam()
    res = measure_frame(_dets(cam, names=True), NHL, image_wh=(W, H))
    assert res.H is not None and res.reason == ""
    assert _err(res.H, cam) < 1e-3
    assert res.n_inliers == res.n_landmarks
    assert res.reproj_rmse_m < 1e-4
    assert res.camera is not None and res.camera.z_m == pytest.approx(cam.z_m, abs=1e-3)


def test_group_only_landmarks_are_resolved_by_the_cold_start() -> None:
    cam = _cam(pan_rad=-0.3)
    dets = _dets(cam, names=False, sigma=1.0)
    res = measure_frame(dets, NHL, image_wh=(W, H))
    assert res.H is not None, res.reason
    assert _err(res.H, cam) < 0.15
    _, true_names, _, _ = visible_landmarks(cam, NHL, 4.0)
    assert set(res.names) <= set(true_names)
    assert res.n_inliers >= 0.8 * len(dets)


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_fewer_than_four_landmarks_give_no_homography_and_say_why(n: int) -> None:
    dets = _dets(_cam(), names=True)[np.arange(n)]
    res = measure_frame(dets, NHL, image_wh=(W, H))
    assert res.H is None and res.n_inliers == 0
    assert f"{n} landmarks" in res.reason


def test_a_single_bad_detection_is_rejected_by_the_robust_fit() -> None:
    cam = _cam()
    dets = _dets(cam, names=True, sigma=0.5)
    uv = dets.uv.copy()
    uv[3] += [90.0, -60.0]  # one detection far off
    bad = LandmarkDetections(uv, dets.score, dets.group, dets.name)
    res = measure_frame(bad, NHL, image_wh=(W, H))
    assert res.H is not None
    assert _err(res.H, cam) < 0.1
    assert res.n_inliers == len(dets) - 1
    assert dets.name[3] not in res.names


def test_collinear_landmarks_are_rejected_as_degenerate() -> None:
    cam = _cam(pan_rad=0.0)
    dets = _dets(cam, names=True)
    on_centre_line = np.array([n in ("red_board_near", "red_board_far", "centre_circle_near", "centre_circle_far", "centre_dot") for n in dets.name])
    res = measure_frame(dets[np.flatnonzero(on_centre_line)], NHL, image_wh=(W, H))
    assert res.H is None
    assert "collinear" in res.reason or "degenerate" in res.reason


def test_a_mirrored_assignment_is_rejected_as_an_implausible_camera() -> None:
    cam = _cam()
    dets = _dets(cam, names=True)
    # swap left and right: the homography then includes a reflection (camera below the ice)
    mirrored = np.array([n.replace("left", "@").replace("right", "left").replace("@", "right") for n in dets.name])
    res = measure_frame(LandmarkDetections(dets.uv, dets.score, dets.group, mirrored), NHL, image_wh=(W, H))
    assert res.H is None
    assert "implausible camera" in res.reason


def test_the_previous_homography_resolves_identities_in_a_zoomed_view() -> None:
    cam = _cam(pan_rad=-0.55, focal_px=3600.0)
    dets = _dets(cam, names=False, sigma=0.5)
    assert 4 <= len(dets) <= 12
    prev = _cam(pan_rad=-0.545, focal_px=3580.0).image_to_rink()  # the camera a frame earlier
    res = measure_frame(dets, NHL, prev, image_wh=(W, H))
    assert res.H is not None, res.reason
    assert _err(res.H, cam) < 0.1


def test_bad_inputs_raise_errors_that_name_them() -> None:
    with pytest.raises(LocalisationError, match="prev_H"):
        measure_frame(_dets(_cam(), names=True), NHL, np.eye(2), image_wh=(W, H))
    with pytest.raises(LocalisationError, match="image_wh"):
        measure_frame(_dets(_cam(), names=True), NHL, image_wh=(0, 10))
    with pytest.raises(LocalisationError, match="group"):
        measure_frame(LandmarkDetections(np.zeros((4, 2)), np.ones(4), np.array(["nope"] * 4)), NHL, image_wh=(W, H))


# --- inter-frame registration -------------------------------------------------------------


def _small(cam: Camera, w: int = 320, h: int = 180) -> Camera:
    s = w / cam.width_px
    return Camera(cam.x_m, cam.y_m, cam.z_m, cam.pan_rad, cam.tilt_rad, cam.focal_px * s, w, h)


def test_interframe_recovers_the_camera_motion_from_pixels() -> None:
    a, b = _small(_cam(pan_rad=0.10)), _small(_cam(pan_rad=0.12, focal_px=1180.0))
    fa = render_view(a.image_to_rink(), (320, 180))
    fb = render_view(b.image_to_rink(), (320, 180))
    M = interframe(fa, fb)
    assert M is not None
    M_true = b.rink_to_image() @ a.image_to_rink()
    pts = np.array([[40.0, 120.0], [160.0, 90.0], [300.0, 170.0]])
    assert np.abs(apply_h(M, pts) - apply_h(M_true, pts)).max() < 0.5


def test_interframe_gives_none_for_an_all_ice_frame_and_for_a_cut() -> None:
    ice = np.full((180, 320), 230, np.uint8)
    assert interframe(ice, ice) is None
    a = render_view(_small(_cam(pan_rad=-0.5)).image_to_rink(), (320, 180))
    b = render_view(_small(_cam(pan_rad=0.6, focal_px=3000.0)).image_to_rink(), (320, 180))
    assert interframe(a, b) is None


def test_static_mask_blanks_padded_person_boxes() -> None:
    m = static_mask((100, 200), np.array([[10, 20, 30, 60]]), pad_px=2)
    assert m[40, 20] == 0 and m[40, 50] == 255 and m[18, 20] == 0 and m[17, 20] == 255


# --- stabilisation ---------------------------------------------------------------------------


def _true_series(n: int, mode: str = "panning") -> list[Camera]:
    return camera_path(mode, n, width_px=W, height_px=H, seed=4)


def _measured(cams: list[Camera], sigma: float, seed: int = 0) -> list[FrameHomography]:
    rng = np.random.default_rng(seed)
    out = []
    for c in cams:
        d = simulate_landmarks(c, rng, DetectorNoise(sigma_px=sigma, group_only=False, n_false=0.0, miss_rate=0.0))
        out.append(measure_frame(d, NHL, image_wh=(W, H)))
    return out


def _true_motion(cams: list[Camera]) -> list[np.ndarray | None]:
    return [None] + [cams[i].rink_to_image() @ cams[i - 1].image_to_rink() for i in range(1, len(cams))]


def test_stabilize_propagates_through_frames_with_fewer_than_four_landmarks() -> None:
    cams = _true_series(40)
    meas = _measured(cams, 1.0)
    for i in range(10, 30):  # 20 frames with 0-3 landmarks
        meas[i] = FrameHomography.none(i % 4, "few landmarks")
    ser = stabilize(meas, _true_motion(cams), image_wh=(W, H))
    assert (ser.status[10:30] == FrameStatus.PROPAGATED.value).all()
    assert (ser.status[:10] == FrameStatus.MEASURED.value).all()
    errs = [_err(ser.H[i], cams[i]) for i in range(40)]
    assert max(errs) < 0.25
    assert ser.coverage == 1.0


def test_stabilize_smooths_measurement_noise_without_lagging_a_pan() -> None:
    cams = _true_series(40)
    meas = _measured(cams, 2.0)
    ser = stabilize(meas, _true_motion(cams), image_wh=(W, H))
    raw = np.median([_err(m.H, c) for m, c in zip(meas, cams, strict=True)])
    smooth = np.median([_err(ser.H[i], cams[i]) for i in range(40)])
    assert smooth < 0.7 * raw


def test_stabilize_rejects_an_outlier_frame() -> None:
    cams = _true_series(30)
    meas = _measured(cams, 1.0)
    wrong = _cam(pan_rad=0.9).image_to_rink()  # a confidently wrong measurement
    meas[15] = FrameHomography(H=wrong, n_landmarks=12, n_inliers=12, reproj_rmse_m=0.05)
    ser = stabilize(meas, _true_motion(cams), image_wh=(W, H))
    assert ser.status[15] == FrameStatus.PROPAGATED.value
    assert _err(ser.H[15], cams[15]) < 0.2


def test_stabilize_does_not_bridge_a_camera_cut_but_interpolates_a_short_gap() -> None:
    a = _true_series(20)
    b = camera_path("zoom", 20, width_px=W, height_px=H, seed=9)
    cams = a + b
    meas = _measured(cams, 0.5)
    for i in range(17, 23):
        meas[i] = FrameHomography.none(0, "blurred")
    motion = _true_motion(cams)
    for i in range(17, 23):
        motion[i] = None  # registration fails around the cut
    ser = stabilize(meas, motion, image_wh=(W, H))
    assert (ser.status[17:23] == FrameStatus.MISSING.value).all()
    assert np.isnan(ser.H[17:23]).all()
    # a short gap inside one shot, no registration: interpolated and close to the truth
    meas2 = _measured(a, 0.5)
    motion2 = _true_motion(a)
    for i in range(8, 11):
        meas2[i] = FrameHomography.none(2, "occluded")
        motion2[i] = None
    motion2[11] = None
    ser2 = stabilize(meas2, motion2, image_wh=(W, H))
    assert (ser2.status[8:11] == FrameStatus.INTERPOLATED.value).all()
    assert max(_err(ser2.H[i], a[i]) for i in range(8, 11)) < 0.5


def test_stabilize_with_nothing_measured_reports_every_frame_missing() -> None:
    meas = [FrameHomography.none(0, "no landmarks")] * 5
    ser = stabilize(meas, [None] * 5, image_wh=(W, H))
    assert (ser.status == "missing").all() and ser.coverage == 0.0 and np.isnan(ser.H).all()
    empty = stabilize([], [], image_wh=(W, H))
    assert len(empty) == 0


def test_stabilize_refuses_lists_of_different_length() -> None:
    with pytest.raises(LocalisationError, match="differ in length"):
        stabilize([FrameHomography.none(0, "x")], [], image_wh=(W, H))


def test_homography_series_validates_status_and_nan() -> None:
    ok = {"n_landmarks": [0], "n_inliers": [0], "reproj_rmse_m": [np.nan], "sigma_m": [np.nan]}
    with pytest.raises(LocalisationError, match="unknown value"):
        HomographySeries(np.full((1, 3, 3), np.nan), np.array(["guessed"]), **ok)  # type: ignore[arg-type]
    with pytest.raises(LocalisationError, match="NaN"):
        HomographySeries(np.full((1, 3, 3), np.nan), np.array(["measured"]), **ok)  # type: ignore[arg-type]


# --- the chunk stage on pixels ----------------------------------------------------------------


def test_localize_chunk_carries_identities_and_registration_across_a_chunk_boundary() -> None:
    w, h = 320, 180
    cams = [_small(c, w, h) for c in camera_path("panning", 24, width_px=W, height_px=H, seed=2)]
    frames = [render_view(c.image_to_rink(), (w, h)) for c in cams]
    rng = np.random.default_rng(3)
    lms = [simulate_landmarks(c, rng, DetectorNoise(sigma_px=0.3, n_false=0.0, miss_rate=0.0)) for c in cams]
    for i in range(6, 18):  # the middle frames see at most 2 landmarks (occlusion, zoom)
        lms[i] = lms[i][np.arange(min(2, len(lms[i])))]
    one = localize_chunk(frames, lms, NHL, image_wh=(w, h))
    first = localize_chunk(frames[:12], lms[:12], NHL, image_wh=(w, h))
    second = localize_chunk(frames[12:], lms[12:], NHL, image_wh=(w, h), prev_gray=first.last_gray, prev_H=first.last_H)
    assert first.interframe[0] is None and second.interframe[0] is not None
    meas = first.measured + second.measured
    inter = first.interframe + second.interframe
    assert [m.H is None for m in meas] == [m.H is None for m in one.measured]
    assert all(m.H is None for m in meas[6:18]) and all(m.H is not None for m in meas[:6])
    ser = stabilize(meas, inter, image_wh=(w, h))
    assert ser.coverage == 1.0
    assert (ser.status[6:18] == FrameStatus.PROPAGATED.value).all()
    probe = np.array([[160.0, 120.0], [60.0, 160.0]])
    errs = [ground_error_m(ser.H[i], cams[i].image_to_rink(), probe).max() for i in range(len(cams))]
    assert max(errs) < 0.3


# --- metrics ---------------------------------------------------------------------------------


def test_metrics_are_one_for_the_truth_and_drop_for_a_shifted_estimate() -> None:
    cam = _cam()
    Ht = cam.image_to_rink()
    assert iou_part(Ht, Ht, (W, H)) == 1.0
    assert iou_whole(Ht, Ht, (W, H)) == 1.0
    shift = np.array([[1.0, 0, 1.5], [0, 1.0, 0], [0, 0, 1.0]]) @ Ht  # 1.5 m along the rink
    assert 0.8 < iou_part(shift, Ht, (W, H)) < 0.999
    assert iou_whole(shift, Ht, (W, H)) < 0.999
    uv = apply_h(cam.rink_to_image(), [[0.0, 0.0], [10.0, 5.0]])
    assert np.allclose(foot_errors_m(shift, uv, [[0.0, 0.0], [10.0, 5.0]]), 1.5)
    assert np.isnan(foot_errors_m(np.full((3, 3), np.nan), uv, [[0, 0], [1, 1]])).all()


# --- the camera model -----------------------------------------------------------------------


def test_three_landmarks_suffice_when_the_previous_frame_fixes_the_camera_position() -> None:
    cam = _cam(pan_rad=-0.5, focal_px=3400.0)
    dets = _dets(cam, names=False, sigma=0.5)
    three = dets[np.arange(3)]
    prev = _cam(pan_rad=-0.49, focal_px=3380.0).image_to_rink()
    res = measure_frame(three, NHL, prev, image_wh=(W, H))
    assert res.H is not None, res.reason
    assert res.n_inliers == 3
    assert res.camera is not None and res.camera.x_m == pytest.approx(cam.x_m, abs=1e-6)
    assert _err(res.H, cam) < 0.2
    assert measure_frame(three, NHL, None, image_wh=(W, H)).H is None  # no prior: not enough


def test_a_shared_camera_position_is_triangulated_from_frames_looking_different_ways() -> None:
    from tasks.homography.camera_fit import fit_shared_centre

    rng = np.random.default_rng(1)
    uvs, xys, poses = [], [], []
    for pan in (-0.6, -0.2, 0.3, 0.7):
        cam = _cam(pan_rad=pan, focal_px=3000.0)
        uv, _, _, xy = visible_landmarks(cam, NHL, 4.0)
        uvs.append(uv + rng.normal(0, 0.5, uv.shape))
        xys.append(xy)
        pose = decompose(cam.image_to_rink(), (W, H))
        poses.append(type(pose)(pose.x_m + 2.0, pose.y_m - 3.0, pose.z_m + 1.5, pose.pan_rad, pose.tilt_rad, 0.0, pose.focal_px * 1.1))
    centre, fitted = fit_shared_centre(uvs, xys, poses, (W, H), scale_px=3.0)
    # started 3.9 m off; zoomed views leave the distance (vs focal length) the least certain
    assert np.linalg.norm(centre - [0.5, -28.0, 10.0]) < 0.7
    assert [p.pan_rad for p in fitted] == pytest.approx([-0.6, -0.2, 0.3, 0.7], abs=0.01)


def test_leave_one_out_drops_the_one_wrong_point_of_a_frame_with_few_landmarks() -> None:
    from tasks.homography.chunk import leave_one_out
    from tasks.homography.measure import MeasureConfig
    from tasks.homography.types import CameraPrior

    cam = _cam(pan_rad=-0.5, focal_px=3400.0)  # zoomed in: 8 landmarks visible
    dets = _dets(cam, names=False, sigma=0.3)[np.array([0, 2, 4, 6])]
    prev = _cam(pan_rad=-0.49, focal_px=3380.0).image_to_rink()
    uv = dets.uv.copy()
    uv[1] += (9.0, -7.0)  # one circle point 11 px off: the fit still takes it as an inlier
    wrong = LandmarkDetections(uv, dets.score, dets.group, dets.name)
    res = measure_frame(wrong, NHL, prev, image_wh=(W, H))
    assert res.H is not None and res.n_inliers == 4
    out = leave_one_out(res, NHL, (W, H), CameraPrior(), MeasureConfig(), loo_px=6.0)
    assert out.n_inliers == 3 and _err(out.H, cam) < 0.03 < _err(res.H, cam)
    clean = measure_frame(dets, NHL, prev, image_wh=(W, H))
    assert leave_one_out(clean, NHL, (W, H), CameraPrior(), MeasureConfig(), loo_px=6.0) is clean
    # through localize_chunk (one frame, the prior as the previous chunk's homography)
    gray = [np.zeros((H, W), np.uint8)]
    on = localize_chunk(gray, [wrong], NHL, image_wh=(W, H), prev_H=prev, loo_max_inliers=5).measured[0]
    off = localize_chunk(gray, [wrong], NHL, image_wh=(W, H), prev_H=prev).measured[0]
    assert on.n_inliers == 3 and off.n_inliers == 4
    with pytest.raises(LocalisationError):
        localize_chunk(gray, [wrong], NHL, image_wh=(W, H), loo_max_inliers=-1)
