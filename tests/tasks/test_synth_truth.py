"""The oracle's truth is exact: homographies, velocities, determinism, argument errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tasks.errors import InvalidArgumentError
from tasks.synth.camera import apply_homography
from tasks.synth.clip import PreparedClip, render_frames, write_clip
from tasks.synth.config import CAMERA_MODES, ClipConfig, parse_size, randomize
from tasks.synth.motion import A_MAX_MPS2, IMPACT_S, V_MAX_MPS
from tasks.synth.truth import TruthError, load_truth

TINY = {"width": 320, "height": 180}


@pytest.mark.parametrize("camera", CAMERA_MODES)
def test_homography_maps_true_skate_points_and_landmark_pixels_to_their_rink_metres(camera: str) -> None:
    cfg = ClipConfig(camera=camera, seed=3, n_frames=12, **TINY)
    n_checked = 0
    for _, truth in render_frames(cfg):
        H = truth.H_image_to_rink
        xy = apply_homography(H, truth.foot_uv[truth.in_frame])
        assert np.abs(xy - truth.xy_m[truth.in_frame]).max(initial=0.0) < 0.02
        vis = truth.lm_visible
        lm_xy = apply_homography(H, truth.lm_uv[vis])
        assert np.abs(lm_xy - truth.lm_xy_m[vis]).max(initial=0.0) < 0.02
        n_checked += int(truth.in_frame.sum()) + int(vis.sum())
    assert n_checked > 0


def test_rendered_centre_line_lies_where_the_homography_puts_it_to_half_a_pixel() -> None:
    cfg = ClipConfig(camera="panning", seed=5, n_frames=2, width=640, height=360, noise_sigma=0.0, blur=0.0)
    clip = PreparedClip(cfg)
    cam = clip.cameras[0]
    ice = clip.arena.draw_ice(cam).astype(float)
    redness = np.clip(ice[:, :, 2] - ice[:, :, 1], 0, None)
    H = cam.rink_to_image()
    ys = np.linspace(-cfg.rink.half_width_m + 1, cfg.rink.half_width_m - 1, 200)
    uv = apply_homography(H, np.c_[np.zeros_like(ys), ys])
    errors = []
    for row in range(20, cfg.height - 20, 7):
        vc = row + 0.5
        inside = (uv[:-1, 1] - vc) * (uv[1:, 1] - vc) <= 0
        if not inside.any():
            continue
        i = int(np.flatnonzero(inside)[0])
        if abs(ys[i]) > cfg.rink.half_width_m - 3:  # keep clear of the line's ends at the boards
            continue
        if abs(abs(ys[i]) - cfg.rink.centre_circle_radius_m) < 0.5:  # the blue circle crosses here
            continue
        t = (vc - uv[i, 1]) / (uv[i + 1, 1] - uv[i, 1])
        u_true = uv[i, 0] + t * (uv[i + 1, 0] - uv[i, 0])
        if not 15 < u_true < cfg.width - 15:
            continue
        cols = np.arange(int(u_true) - 8, int(u_true) + 9)
        w = redness[row, cols]
        if w.sum() < 50:
            continue
        errors.append(abs(float((w * (cols + 0.5)).sum() / w.sum()) - u_true))
    assert len(errors) >= 5
    assert max(errors) < 0.5


def test_true_velocity_is_the_exact_derivative_of_the_true_track() -> None:
    cfg = ClipConfig(seed=11, n_frames=150, **TINY)
    m = PreparedClip(cfg).motion
    h = 1.0 / cfg.fps
    step = m.xy_m[1:] - m.xy_m[:-1]
    trapezoid = h * (m.v_mps[1:] + m.v_mps[:-1]) / 2
    assert np.abs(step - trapezoid).max() < 1e-9
    # with the acceleration constant over each frame interval, the central difference differs
    # from the velocity by exactly h/4 times the change of acceleration
    central = (m.xy_m[2:] - m.xy_m[:-2]) / (2 * h)
    a = np.diff(m.v_mps, axis=0) / h
    assert np.abs(central - m.v_mps[1:-1] - h / 4 * (a[1:] - a[:-1])).max() < 1e-9
    speed = np.linalg.norm(m.v_mps, axis=2)
    assert speed.max() <= V_MAX_MPS + 0.5
    # accelerations stay within the skating bound except during an impact's contact phase
    acc = np.linalg.norm(np.diff(m.v_mps, axis=0), axis=2) / h
    n_imp = max(1, round(IMPACT_S * cfg.fps))
    allowed = np.zeros_like(acc, dtype=bool)
    for im in m.impacts:
        for obj in (im.a, im.b):
            if obj >= 0:
                allowed[im.frame : im.frame + n_imp, obj] = True
    assert (acc[~allowed] <= 2 * A_MAX_MPS2 + 1e-6).all()
    assert np.percentile(acc[~allowed], 99) <= A_MAX_MPS2 + 1e-6


def test_same_seed_reproduces_byte_identical_truth_and_another_seed_differs(tmp_path: Path) -> None:
    cfg = ClipConfig(seed=4, n_frames=20, **TINY)
    a = write_clip(cfg, tmp_path / "a", video=False)
    b = write_clip(cfg, tmp_path / "b", video=False)
    names = sorted(p.name for p in a.truth_dir.iterdir())
    assert names == ["camera.parquet", "impacts.parquet", "landmarks.parquet", "meta.json", "objects.parquet"]
    for name in names:
        assert (a.truth_dir / name).read_bytes() == (b.truth_dir / name).read_bytes(), name
    c = write_clip(ClipConfig(seed=5, n_frames=20, **TINY), tmp_path / "c", video=False)
    assert (c.truth_dir / "objects.parquet").read_bytes() != (a.truth_dir / "objects.parquet").read_bytes()


def test_truth_reader_returns_the_contract_columns(tmp_path: Path) -> None:
    cfg = ClipConfig(camera="panning", seed=2, n_frames=30, **TINY)
    paths = write_clip(cfg, tmp_path, video=False)
    truth = load_truth(paths.truth_dir)
    for key in ("clip_id", "scenario", "camera", "fps", "n_frames", "width", "height", "seed", "rink", "teams"):
        assert key in truth.meta
    assert truth.meta["n_frames"] == 30 and truth.meta["width"] == 320
    assert {"frame", "t_s", "h00", "h22", "cam_x_m", "pan_rad", "tilt_rad", "focal_px"} <= set(truth.camera.columns)
    assert {"object_id", "role", "team", "x_m", "vx_mps", "foot_u_px", "x1", "y2", "visibility", "height_m",
            "in_frame"} <= set(truth.objects.columns)
    assert truth.objects["object_id"].dtype == np.int32
    assert truth.objects["in_frame"].all()
    assert {"name", "group", "u_px", "v_px", "x_m", "y_m", "is_visible"} <= set(truth.landmarks.columns)
    assert {"object_a", "object_b", "kind", "closing_velocity_mps", "x_m", "y_m"} <= set(truth.impacts.columns)
    H = truth.homographies()
    assert H.shape == (30, 3, 3) and np.allclose(H[:, 2, 2], 1.0)
    assert len(truth.landmarks) == 30 * truth.landmarks["name"].nunique()
    with pytest.raises(TruthError, match="does not exist"):
        load_truth(tmp_path / "missing.truth")


@pytest.mark.parametrize(
    ("kwargs", "name", "allowed"),
    [
        ({"camera": "wide"}, "camera", "fixed, panning, zoom"),
        ({"scenario": "match"}, "scenario", "game, study3"),
        ({"fps": 29}, "fps", "24, 25, 30, 50, 60"),
        ({"width": 321}, "width", "even integer"),
        ({"scenario": "study3", "movement": "lateral"}, "region", "A, B, C, D"),
        ({"scenario": "study3", "region": "A", "movement": "spin"}, "movement", "lateral, towards_camera"),
        ({"region": "A"}, "region", "study3"),
        ({"n_referees": 4}, "n_referees", "1, 2 or 3"),
        ({"lighting": 3.0}, "lighting", "[0.2, 1.5]"),
    ],
)
def test_invalid_arguments_name_the_argument_and_the_allowed_values(kwargs: dict, name: str, allowed: str) -> None:
    with pytest.raises(InvalidArgumentError) as info:
        ClipConfig(**kwargs)
    assert info.value.name == name
    assert allowed in str(info.value)


def test_size_parsing_accepts_wxh_and_rejects_anything_else() -> None:
    assert parse_size("1920x1080") == (1920, 1080)
    with pytest.raises(InvalidArgumentError, match="WIDTHxHEIGHT"):
        parse_size("big")
    with pytest.raises(InvalidArgumentError, match="seconds"):
        ClipConfig.from_seconds(-1.0)
    assert ClipConfig.from_seconds(2.0, fps=25).n_frames == 50


def test_randomize_varies_camera_lighting_and_colours_deterministically() -> None:
    cfgs = [randomize(s, n_frames=10) for s in range(12)]
    assert randomize(3, n_frames=10) == cfgs[3]
    assert len({c.camera for c in cfgs}) >= 2
    assert len({c.dark_bgr for c in cfgs}) >= 6
    assert max(c.lighting for c in cfgs) - min(c.lighting for c in cfgs) > 0.3
    assert all(math.isfinite(c.noise_sigma) for c in cfgs)
    assert randomize(1, scenario="study3").region in ("A", "B", "C", "D")


def test_the_mp4_decodes_to_the_rendered_frames_in_order(tmp_path: Path) -> None:
    import cv2

    cfg = ClipConfig(camera="panning", seed=9, n_frames=12, noise_sigma=0.0, **TINY)
    paths = write_clip(cfg, tmp_path)
    assert paths.video is not None
    clip = PreparedClip(cfg)
    ref = [clip.render(k)[0].astype(float) for k in range(cfg.n_frames)]
    cap = cv2.VideoCapture(str(paths.video))
    decoded = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        decoded.append(frame.astype(float))
    cap.release()
    assert len(decoded) == cfg.n_frames
    for k in range(1, cfg.n_frames - 1):
        own = np.mean((decoded[k] - ref[k]) ** 2)
        assert 10 * np.log10(255**2 / own) > 25.0
        assert own < np.mean((decoded[k] - ref[k + 1]) ** 2)
