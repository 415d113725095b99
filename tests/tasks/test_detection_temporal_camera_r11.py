"""The camera carried from frame to frame inside the landmark point refiner (Round 11,
tasks/detection/temporal_camera.py and its opt-in wiring in tasks/detection/landmark_point.py):
registration of rendered frames, the age and registration-failure guards, person masking, the
consistency guard, per-video state, and a zoomed-in frame with no fit of its own whose circle
extreme is measured on the arc with the carried camera as the guide."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from look_at import look_at_rink_to_image

from tasks.detection import circle_extremes as ce
from tasks.detection import landmark_point as lp
from tasks.detection.temporal_camera import (
    TemporalCamera,
    TemporalCameraConfig,
    image_disagreement_px,
)
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL

W, H = 640, 360
PPM = 40.0  # texture pixels per rink metre
X0, Y0 = 5.0, -10.0  # rink position of the texture's corner
CENTRE = (NHL.end_spot_x_m, NHL.spot_offset_y_m)  # the right far faceoff circle
EXTREME = next(e for e in ce.circle_extremes(NHL) if e.name == "circle_right_far_centreward")


def _rink_to_image(target_xy: tuple[float, float], back_m: float = 16.0, height_m: float = 7.0, f_px: float = 900.0) -> np.ndarray:
    """Rink→image homography of a pinhole camera behind and above ``target_xy`` looking at it
    (a zoomed-in view: the faceoff circle fills much of the frame)."""
    return look_at_rink_to_image(target_xy, back_m=back_m, height_m=height_m, f_px=f_px, wh=(W, H))


def _texture(seed: int = 0) -> np.ndarray:
    """Static ice texture on the rink plane (grey blobs the registration can track), 40 px/m."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, (int(30 * PPM), int(34 * PPM))).astype(np.float32)
    t = np.asarray(cv2.GaussianBlur(t, (0, 0), 2.0), np.float32)
    t = (t - t.min()) / (t.max() - t.min())
    return (0.5 + 0.5 * t).astype(np.float32)  # multiplicative shading of white ice


def _render(G: np.ndarray, tex: np.ndarray, circle: bool = True, square_uv: tuple[float, float] | None = None) -> np.ndarray:
    """A frame seen through rink→image ``G``: the textured ice, the faceoff circle's red stroke
    (2 in wide) and optionally a dark 'player' square (not on the ice plane) at ``square_uv``."""
    A = np.array([[1 / PPM, 0, X0], [0, 1 / PPM, Y0], [0, 0, 1.0]])  # texture px → rink m
    # pixel centres at col + 0.5 (as the oracle's frames): image px = G(rink) - 0.5
    S = np.array([[1.0, 0, -0.5], [0, 1.0, -0.5], [0, 0, 1.0]])
    shade = cv2.warpPerspective(tex, S @ G @ A, (W, H), flags=cv2.INTER_LINEAR, borderValue=1.0)
    img = np.zeros((H, W, 3), np.float32)
    img[:] = (235, 235, 235)
    if circle:
        ss = 4
        canvas = np.zeros((H * ss, W * ss), np.uint8)
        th = np.linspace(0, 2 * math.pi, 3000)

        def ring(r: float) -> np.ndarray:
            uv, _ = ce._apply(G, np.column_stack([CENTRE[0] + r * np.cos(th), CENTRE[1] + r * np.sin(th)]))
            return np.round((uv * ss - 0.5) * 16).astype(np.int32)

        cv2.fillPoly(canvas, [ring(NHL.faceoff_circle_radius_m + 0.0254)], 255, cv2.LINE_AA, 4)
        cv2.fillPoly(canvas, [ring(NHL.faceoff_circle_radius_m - 0.0254)], 0, cv2.LINE_AA, 4)
        a = cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA).astype(np.float32)[:, :, None] / 255.0
        img = img * (1 - a) + np.array([40, 40, 200], np.float32) * a
    img = img * shade[:, :, None]
    if square_uv is not None:  # a player with a high-contrast pattern (most of the frame's corners)
        u, v = int(square_uv[0]), int(square_uv[1])
        yy, xx = np.mgrid[0:PLAYER, 0:PLAYER]
        pattern = (((yy // 6) + (xx // 6)) % 2 * 220 + 20).astype(np.float32)
        img[v:v + PLAYER, u:u + PLAYER] = pattern[:, :, None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _motion(du: float, dv: float, zoom: float = 1.0) -> np.ndarray:
    """An image-space motion (zoom about the image centre, then a shift)."""
    c = np.array([[1.0, 0, -W / 2], [0, 1.0, -H / 2], [0, 0, 1.0]])
    return np.linalg.inv(c) @ np.diag([zoom, zoom, 1.0]) @ c + np.array([[0, 0, du], [0, 0, dv], [0, 0, 0.0]])


def _err_px(H_a: np.ndarray, G_true: np.ndarray) -> float:
    """Largest image error (px) of image→rink ``H_a`` at the projections of a grid of rink points."""
    xy = np.array([[x, y] for x in (15.0, 21.0, 27.0) for y in (2.0, 7.0, 12.0)])
    uv, _ = ce._apply(G_true, xy)
    back, _ = ce._apply(np.linalg.inv(H_a), xy)
    return float(np.hypot(*(back - uv).T).max())


G0 = _rink_to_image(CENTRE)
PLAYER = 160  # side of the test's player square (px)


def test_the_config_rejects_out_of_range_settings() -> None:
    for kw in ({"max_age": 0}, {"min_inliers": 3}, {"consistency_px": 0.0}, {"max_width_px": 8}, {"guide_max_age": 0}):
        with pytest.raises(InvalidArgumentError):
            TemporalCameraConfig(**kw)
    with pytest.raises(InvalidArgumentError):
        lp.LandmarkPointDecodeConfig(temporal_camera_options={"no_such_option": 1})  # type: ignore[arg-type]
    with pytest.raises(InvalidArgumentError):
        lp.LandmarkPointDecodeConfig(geometry_cold_min_margin=-1.0)
    cfg = lp.LandmarkPointDecodeConfig(temporal_camera=True, temporal_camera_options={"max_age": 5})  # type: ignore[arg-type]
    assert cfg.temporal_camera_options == (("max_age", 5),)
    assert lp.LandmarkPointDecodeConfig().temporal_camera is False  # opt-in


def test_the_camera_is_carried_through_a_pan_and_zoom_and_the_age_limit_drops_it() -> None:
    tex = _texture()
    cam = TemporalCamera(TemporalCameraConfig(max_age=3))
    G = G0
    H0, age = cam.step(_render(G, tex))
    assert H0 is None and age == 0  # nothing carried yet (first frame)
    cam.update(np.linalg.inv(G))  # the frame's own fit
    for k, (du, dv, z) in enumerate([(6.0, -2.0, 1.02), (4.0, 3.0, 1.03), (-5.0, 1.0, 1.02)], start=1):
        G = _motion(du, dv, z) @ G
        Hc, age = cam.step(_render(G, tex))
        assert Hc is not None and age == k
        assert _err_px(Hc, G) < 1.0  # the registration carries it within a pixel over three frames
        cam.update(None)  # no fit of its own
    G = _motion(2.0, 0.0) @ G
    Hc, age = cam.step(_render(G, tex))
    assert Hc is None and age == 0  # older than max_age: dropped, not used


def test_a_failed_registration_breaks_the_carry_and_reset_forgets_everything() -> None:
    tex = _texture()
    cam = TemporalCamera()
    cam.step(_render(G0, tex))
    cam.update(np.linalg.inv(G0))
    blank = np.full((H, W, 3), 235, np.uint8)  # nothing to register: the chain is broken
    assert cam.step(blank) == (None, 0)
    assert cam.step(_render(G0, tex)) == (None, 0)  # and stays broken until a new fit
    cam.step(_render(G0, tex))
    cam.update(np.linalg.inv(G0))
    cam.reset()
    assert cam.step(_render(_motion(3.0, 0.0) @ G0, tex)) == (None, 0)  # a new video: no previous frame, no camera


def test_person_boxes_are_masked_out_of_the_registration() -> None:
    tex = _texture(1)
    G1 = _motion(3.0, 1.0) @ G0
    f0, f1 = _render(G0, tex, square_uv=(200, 150)), _render(G1, tex, square_uv=(240, 150))  # the player moves 40 px
    box0 = np.array([[200.0, 150.0, 200.0 + PLAYER, 150.0 + PLAYER]], np.float32)
    box1 = box0 + np.array([40.0, 0.0, 40.0, 0.0], np.float32)
    masked, unmasked = TemporalCamera(), TemporalCamera()
    masked.step(f0, box0)
    unmasked.step(f0)
    for cam in (masked, unmasked):
        cam.update(np.linalg.inv(G0))
    Hm, _ = masked.step(f1, box1)
    Hu, _ = unmasked.step(f1)
    assert Hm is not None and _err_px(Hm, G1) < 0.5
    assert Hu is None or _err_px(Hu, G1) > 5.0  # the player's motion, not the camera's


def test_image_disagreement_is_zero_for_equal_homographies_and_the_shift_between_shifted_ones() -> None:
    Hi = np.linalg.inv(G0)
    uv = np.array([[100.0, 100.0], [500.0, 300.0], [320.0, 180.0]])
    assert image_disagreement_px(Hi, Hi, uv) == pytest.approx(0.0, abs=1e-6)
    shifted = np.linalg.inv(_motion(4.0, 3.0) @ G0)
    assert image_disagreement_px(Hi, shifted, uv) == pytest.approx(5.0, abs=1e-6)
    assert image_disagreement_px(Hi, Hi, np.zeros((0, 2))) == float("inf")


def _refiner(monkeypatch: pytest.MonkeyPatch, fits: list[np.ndarray | None], calls: list[tuple[object, int]],
             **decode: object) -> lp.LandmarkPointRefiner:
    """A refiner with a tiny untrained net whose geometric check returns ``fits`` in turn (and
    records the prior and fewest inliers it was called with)."""
    import torch

    from tasks.detection.landmark_point_model import LandmarkPointConfig, LandmarkPointNet

    torch.manual_seed(0)
    net = LandmarkPointNet(LandmarkPointConfig(crop=32, widths=(8, 8, 8, 8))).eval()

    def fake_check(merged: LandmarkDetections, weak: LandmarkDetections, prior_H: object, image_wh: tuple[int, int],
                   config: lp.LandmarkPointDecodeConfig, allow_cold_start: bool = False,
                   cold_min_margin: float | None = None) -> tuple[LandmarkDetections, np.ndarray | None]:
        calls.append((prior_H, config.geometry_min_inliers))
        return merged, fits[len(calls) - 1]

    monkeypatch.setattr(lp, "geometry_check", fake_check)
    return lp.LandmarkPointRefiner(net=net, config=lp.LandmarkPointDecodeConfig(
        geometry_threshold=0.1, max_crops=2, **decode))  # type: ignore[arg-type]


def _points(G: np.ndarray) -> LandmarkDetections:
    """Four detections at projections of rink points (the frame's own points)."""
    xy = np.array([[17.0, 3.0], [25.0, 3.0], [17.0, 10.0], [25.0, 10.0]])
    uv, _ = ce._apply(G, xy)
    return LandmarkDetections(uv.astype(np.float32), np.full(4, 0.9, np.float32), np.array(["faceoff_spot"] * 4))


def test_the_check_gets_the_carried_camera_as_prior_with_fewer_inliers_and_a_contradicting_fit_is_dropped(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    tex = _texture()
    G1 = _motion(5.0, -2.0, 1.02) @ G0
    G2 = _motion(-3.0, 2.0) @ G1
    wrong = np.linalg.inv(_motion(60.0, 0.0) @ G2)  # e.g. the mirror circle: 60 px off
    calls: list[tuple[object, int]] = []
    ref = _refiner(monkeypatch, [np.linalg.inv(G0), None, wrong], calls, temporal_camera=True)
    for G in (G0, G1, G2):
        ref.refine([_render(G, tex)], [lp.FrameLandmarkInput(_points(G))])
        rec = ref.last_records[0]
        if G is G1:
            assert rec.fit_H is None and rec.carried_H is not None and rec.carried_age == 1
    assert calls[0] == (None, 6)  # frame 0: nothing carried, the check's own settings
    prior1, min1 = calls[1]
    assert min1 == 4 and prior1 is not None and _err_px(np.asarray(prior1), G1) < 1.0
    prior2, _ = calls[2]
    assert prior2 is not None and _err_px(np.asarray(prior2), G2) < 1.0  # still carried (age 2)
    assert ref.last_records[0].fit_H is None  # the fit 60 px from the carried camera is not trusted
    # off: the same frames never carry anything
    calls.clear()
    off = _refiner(monkeypatch, [np.linalg.inv(G0), None, None], calls)
    for G in (G0, G1, G2):
        off.refine([_render(G, tex)], [lp.FrameLandmarkInput(_points(G))])
        assert off.last_records[0].carried_H is None
    assert [c[0] is None for c in calls] == [True, False, True] and all(c[1] == 6 for c in calls)


def test_each_video_view_starts_without_a_carried_camera(monkeypatch: pytest.MonkeyPatch) -> None:
    tex = _texture()
    calls: list[tuple[object, int]] = []
    ref = _refiner(monkeypatch, [np.linalg.inv(G0), None, None], calls, temporal_camera=True)
    ref.refine([_render(G0, tex)], [lp.FrameLandmarkInput(_points(G0))])
    view = ref.for_video()
    G1 = _motion(4.0, 0.0) @ G0
    view.refine([_render(G1, tex)], [lp.FrameLandmarkInput(_points(G1))])
    assert calls[1][0] is None and view.last_records[0].carried_H is None  # nothing from the other video
    ref.refine([_render(G1, tex)], [lp.FrameLandmarkInput(_points(G1))])
    assert ref.last_records[0].carried_H is not None  # the original view kept its own state


def test_a_zoomed_frame_without_a_fit_gets_its_extreme_measured_on_the_arc_with_the_carried_camera(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    tex = _texture(2)
    G1 = _motion(7.0, 4.0, 1.03) @ G0
    truth = ce._apply(G1, np.array([[CENTRE[0] + EXTREME.radius_m * math.cos(EXTREME.angle_rad),
                                     CENTRE[1] + EXTREME.radius_m * math.sin(EXTREME.angle_rad)]]))[0][0]
    assert 0 < truth[0] < W and 0 < truth[1] < H and ce.circle_radius_px(G1, EXTREME) > 110 * W / 1280
    frames = [_render(G0, tex), _render(G1, tex)]
    inputs = [lp.FrameLandmarkInput(_points(G0)), lp.FrameLandmarkInput(LandmarkDetections.empty())]
    results = {}
    for guide in (False, True):
        calls: list[tuple[object, int]] = []
        ref = _refiner(monkeypatch, [np.linalg.inv(G0), None], calls, temporal_camera=True, circle_extremes=True,
                       temporal_camera_options={"guide": guide})
        ref.refine(frames[:1], inputs[:1])
        out = ref.refine(frames[1:], inputs[1:])[0]
        results[guide] = out
        assert ref.last_records[0].fit_H is None  # the frame has no fit of its own
    cp = results[True][np.flatnonzero(np.asarray(results[True].group) == "circle_point")]
    d = np.hypot(*(cp.uv - truth).T)
    assert len(d) and d.min() < 1.0  # measured on the drawn arc, within a pixel of the true extreme
    assert not (np.asarray(results[False].group) == "circle_point").any()  # without the guide: nothing
