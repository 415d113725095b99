"""The oracle renders what the truth says: bodies, occlusion, landmarks, scenarios."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tasks.detection.types import PERSON_CLASSES
from tasks.rink import LANDMARK_GROUPS, NHL
from tasks.synth.camera import Camera
from tasks.synth.clip import PreparedClip, render_frames
from tasks.synth.config import MOVEMENTS, REGIONS, ClipConfig
from tasks.synth.motion import STUDY3_DIRECTIONS, simulate, study3_region_centre
from tasks.synth.people import BodyPose, BodyStyle, draw_bodies, measure_visible

TINY = {"width": 320, "height": 180}
STYLE = BodyStyle("player", (200, 200, 200), (200, 200, 200), (30, 30, 30), (200, 200, 200), (40, 40, 40), 1.0)


def _camera() -> Camera:
    return Camera(0.0, -25.0, 10.0, 0.0, math.atan2(10.0, 25.0), 900.0, 640, 360)


def _box(pose: BodyPose, cam: Camera | None = None) -> tuple[np.ndarray, float]:
    cam = cam or _camera()
    img = np.zeros((cam.height_px, cam.width_px, 3), np.uint8)
    idbuf = np.zeros((cam.height_px, cam.width_px), np.uint8)
    drawn = draw_bodies(img, idbuf, cam, [pose], [STYLE])
    boxes, vis, _ = measure_visible(idbuf, drawn)
    return boxes[0], float(vis[0])


def test_render_frames_yields_bgr_frames_with_truth_that_converts_to_detections() -> None:
    cfg = ClipConfig(camera="panning", seed=1, n_frames=3, jpeg_quality=60, **TINY)
    frames = list(render_frames(cfg))
    assert len(frames) == 3
    img, truth = frames[0]
    assert img.shape == (180, 320, 3) and img.dtype == np.uint8
    det = truth.detections()
    assert len(det) == int(truth.in_frame.sum()) > 0
    assert set(det.names) <= set(PERSON_CLASSES)
    lms = truth.landmark_detections()
    assert set(lms.group) <= set(LANDMARK_GROUPS) and (lms.name != "").all()
    boxes = truth.xyxy[truth.in_frame]
    assert (boxes[:, 0] >= 0).all() and (boxes[:, 2] <= 320).all() and (boxes[:, 1] >= 0).all()
    assert (boxes[:, 3] <= 180).all() and (boxes[:, 2] > boxes[:, 0]).all()
    assert ((truth.visibility > 0) & (truth.visibility <= 1))[truth.in_frame].all()


def test_game_has_ten_skaters_two_goalies_referees_and_a_scripted_collision_in_the_first_second() -> None:
    cfg = ClipConfig(seed=8, n_frames=30, **TINY)
    m = simulate(cfg, np.random.default_rng(0))
    assert m.role.count("player") >= 10 and m.role.count("goalie") == 2
    assert 1 <= m.role.count("referee") <= 3
    assert {"light", "dark"} <= set(m.team)
    hits = [im for im in m.impacts if im.scripted and im.kind == "player-player"]
    assert hits, m.impacts
    im = hits[0]
    pa, pb = m.xy_m[im.frame, im.a], m.xy_m[im.frame, im.b]
    u = (pb - pa) / np.linalg.norm(pb - pa)
    closing = float((m.v_mps[im.frame, im.a] - m.v_mps[im.frame, im.b]) @ u)
    assert closing == pytest.approx(im.closing_velocity_mps) and closing > 2.0
    assert np.linalg.norm(pb - pa) <= m.radius_m[im.a] + m.radius_m[im.b] + 1e-9


def test_long_game_holds_board_impacts_and_keeps_everyone_inside_the_boards() -> None:
    cfg = ClipConfig(seed=2, n_frames=600, **TINY)
    m = simulate(cfg, np.random.default_rng(2))
    kinds = {im.kind for im in m.impacts}
    assert {"player-player", "player-boards"} <= kinds
    gap = NHL.distance_to_boards(m.xy_m.reshape(-1, 2)).reshape(m.xy_m.shape[:2]) - m.radius_m[None, :]
    assert gap.min() > -1e-9  # bodies touch the boards but never pass into them
    assert all(im.closing_velocity_mps > 0 for im in m.impacts)


@pytest.mark.parametrize("region", REGIONS)
@pytest.mark.parametrize("movement", MOVEMENTS)
def test_study3_skater_crosses_its_region_at_4_to_6_mps_during_the_window(region: str, movement: str) -> None:
    cfg = ClipConfig(scenario="study3", region=region, movement=movement, n_frames=120, seed=1, **TINY)
    m = simulate(cfg, np.random.default_rng(1))
    info = m.info
    w0, wn = info["window_start_frame"], info["window_frames"]
    assert wn == 10
    v = m.v_mps[w0 : w0 + wn, 0]
    speed = np.linalg.norm(v, axis=1)
    assert (speed >= 4.0).all() and (speed <= 6.0).all()
    assert np.allclose(v / speed[:, None], STUDY3_DIRECTIONS[movement])
    mid = m.xy_m[w0 + wn // 2, 0]
    assert np.linalg.norm(mid - np.array(study3_region_centre(NHL, region))) < 3.0
    assert NHL.distance_to_boards(m.xy_m[:, 0]).min() > 0.5


def test_crouch_shortens_the_box_and_a_stride_widens_it() -> None:
    base = BodyPose(0.0, 0.0, 0.0, 1.6, 0.0, 0.0, 0.0)
    upright, _ = _box(base)
    crouched, _ = _box(BodyPose(0.0, 0.0, 0.0, 1.6, 0.0, 0.0, 0.45))
    assert (crouched[3] - crouched[1]) < 0.9 * (upright[3] - upright[1])
    facing_camera = BodyPose(0.0, 0.0, -math.pi / 2, 1.6, math.pi / 2, 0.0, 0.1)
    narrow, _ = _box(facing_camera)
    striding, _ = _box(BodyPose(0.0, 0.0, -math.pi / 2, 1.6, math.pi / 2, 1.0, 0.1))
    assert (striding[2] - striding[0]) > 1.1 * (narrow[2] - narrow[0])


def test_a_body_behind_another_is_partly_hidden_and_the_near_one_is_whole() -> None:
    cam = _camera()
    img = np.zeros((360, 640, 3), np.uint8)
    idbuf = np.zeros((360, 640), np.uint8)
    far = BodyPose(0.3, 3.0, 0.0, 1.7, 0.0, 0.0, 0.1)
    near = BodyPose(0.0, 0.0, 0.0, 1.7, 0.0, 0.0, 0.1)
    drawn = draw_bodies(img, idbuf, cam, [far, near], [STYLE, STYLE])
    _, vis, _ = measure_visible(idbuf, drawn)
    assert vis[1] == pytest.approx(1.0)
    assert 0.0 < vis[0] < 0.8


def test_near_board_landmarks_are_hidden_and_the_zoom_view_sees_fewer_landmarks_than_the_fixed_one() -> None:
    fixed = PreparedClip(ClipConfig(camera="fixed", seed=6, n_frames=2, **TINY))
    _, t_fixed = fixed.render(0)
    names = list(t_fixed.lm_name)
    assert not t_fixed.lm_visible[names.index("red_board_near")]
    assert t_fixed.lm_visible[names.index("red_board_far")]
    assert t_fixed.lm_visible[names.index("centre_dot")] or t_fixed.in_frame.any()
    assert t_fixed.lm_visible.sum() >= 35
    zoom = PreparedClip(ClipConfig(camera="zoom", seed=6, n_frames=2, **TINY))
    _, t_zoom = zoom.render(0)
    assert t_zoom.lm_visible.sum() < 0.5 * t_fixed.lm_visible.sum()


def test_bodies_hidden_by_the_near_boards_lose_visibility() -> None:
    cam = Camera(0.0, -25.0, 9.0, 0.0, math.atan2(9.0, 14.0), 1400.0, 640, 360)
    on_boards = BodyPose(0.0, -NHL.half_width_m + 0.35, 0.0, 1.5, 0.0, 0.0, 0.1)
    clip = PreparedClip(ClipConfig(camera="fixed", seed=0, n_frames=2, width=640, height=360))
    img = np.zeros((360, 640, 3), np.uint8)
    idbuf = np.zeros((360, 640), np.uint8)
    drawn = draw_bodies(img, idbuf, cam, [on_boards], [STYLE])
    clip.arena.draw_foreground(img, cam, idbuf)
    _, vis, _ = measure_visible(idbuf, drawn)
    assert 0.0 < vis[0] < 0.85


@pytest.mark.parametrize(
    ("camera", "region", "movement"),
    [("fixed", "A", "towards_camera"), ("panning", "D", "diagonal_1"), ("zoom", "C", "lateral")],
)
def test_study3_skater_is_fully_in_view_during_the_measured_window(camera: str, region: str, movement: str) -> None:
    cfg = ClipConfig(scenario="study3", region=region, movement=movement, camera=camera, n_frames=90, seed=2, **TINY)
    clip = PreparedClip(cfg)
    w0, wn = clip.motion.info["window_start_frame"], clip.motion.info["window_frames"]
    for k in (w0, w0 + wn // 2, w0 + wn - 1):
        _, truth = clip.render(k)
        assert truth.in_frame[0] and truth.visibility[0] > 0.8, (k, truth.visibility[0])
        x1, y1, x2, y2 = truth.xyxy[0]
        u, v = truth.foot_uv[0]
        assert x1 <= u <= x2 and y2 - max(0.25 * (y2 - y1), 2.5) <= v <= y2 + 2.0


@pytest.mark.parametrize("fps", [25, 60])
def test_other_frame_rates_keep_physical_speeds_and_scale_the_window(fps: int) -> None:
    cfg = ClipConfig(scenario="study3", region="B", movement="lateral", fps=fps, n_frames=3 * fps, **TINY)
    m = simulate(cfg, np.random.default_rng(0))
    assert m.info["window_frames"] == round(10 * fps / 30)
    speed = np.linalg.norm(m.v_mps[:, 0], axis=1)
    assert 4.0 <= speed.max() <= 6.0
    assert np.abs(np.diff(speed)).max() * fps <= 3.0 + 1e-9


def test_blur_noise_and_lighting_change_pixels_but_never_the_truth() -> None:
    base = {"camera": "panning", "seed": 4, "n_frames": 8, **TINY}
    img0, t0 = PreparedClip(ClipConfig(blur=0.0, noise_sigma=0.0, **base)).render(6)
    img1, t1 = PreparedClip(ClipConfig(blur=2.5, noise_sigma=6.0, lighting=0.5, **base)).render(6)
    assert np.array_equal(t0.xyxy, t1.xyxy, equal_nan=True)
    assert np.array_equal(t0.lm_visible, t1.lm_visible)
    assert np.allclose(t0.H_image_to_rink, t1.H_image_to_rink)
    assert img1.mean() < 0.8 * img0.mean()  # dimmer
    assert np.abs(img1.astype(int) - img0.astype(int)).mean() > 5
