"""Faceoff-circle extremes measured on the painted arc (tasks/detection/circle_extremes.py):
the template's extremes, the ridge profile, the tangent from the vanishing point on a rendered
perspective view, the per-frame step and its opt-in wiring into the landmark point refiner."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from look_at import look_at_rink_to_image

from tasks.detection import circle_extremes as ce
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, landmark_table

W, H = 640, 360
SS = 4  # supersampling of the test renders
ICE = (235, 235, 235)
RED = (40, 40, 200)


def _rink_to_image(target_xy: tuple[float, float], back_m: float = 22.0, height_m: float = 9.0, f_px: float = 700.0) -> np.ndarray:
    """Rink→image homography of a pinhole camera behind and above ``target_xy`` looking at it
    (pixel centres at col + 0.5, as the oracle's frames)."""
    return look_at_rink_to_image(target_xy, back_m=back_m, height_m=height_m, f_px=f_px, wh=(W, H))


def _render_circle(G: np.ndarray, centre: tuple[float, float], radius: float, width_m: float = 2 * 0.0254) -> np.ndarray:
    """A white frame with the rink circle's stroke (an annulus ``width_m`` wide on the ice) drawn
    in red through ``G`` (supersampled, area-averaged)."""
    canvas = np.full((H * SS, W * SS, 3), ICE, np.uint8)
    th = np.linspace(0, 2 * math.pi, 2000)

    def ring(r: float) -> np.ndarray:
        uv, _ = ce._apply(G, np.column_stack([centre[0] + r * np.cos(th), centre[1] + r * np.sin(th)]))
        return np.round((uv * SS - 0.5) * 16).astype(np.int32)

    cv2.fillPoly(canvas, [ring(radius + width_m / 2)], RED, cv2.LINE_AA, 4)
    cv2.fillPoly(canvas, [ring(radius - width_m / 2)], ICE, cv2.LINE_AA, 4)
    return cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA)


def _extreme(name: str) -> ce.CircleExtreme:
    return next(e for e in ce.circle_extremes(NHL) if e.name == name)


def _project(G: np.ndarray, e: ce.CircleExtreme) -> np.ndarray:
    p = np.array([[e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad), e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad)]])
    return ce._apply(G, p)[0][0]


def _shifted(G: np.ndarray, du: float, dv: float) -> np.ndarray:
    return np.array([[1.0, 0, du], [0, 1.0, dv], [0, 0, 1.0]]) @ G


CENTRE = (NHL.end_spot_x_m, NHL.spot_offset_y_m)  # the right far circle


def test_the_sixteen_extremes_are_the_templates_circle_landmarks_with_their_tangent_axes() -> None:
    table = landmark_table(NHL)
    ex = ce.circle_extremes(NHL)
    assert len(ex) == 16 and len({e.name for e in ex}) == 16
    for e in ex:
        lm = table[e.name]
        assert lm.group == "circle_point"
        assert lm.x_m == pytest.approx(e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad), abs=1e-9)
        assert lm.y_m == pytest.approx(e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad), abs=1e-9)
        # the tangent there is perpendicular to the radius
        assert abs(math.cos(e.angle_rad) * e.axis_xy[0] + math.sin(e.angle_rad) * e.axis_xy[1]) < 1e-12
        assert len(e.feet_rad) == 4
    ce._check_names(NHL)


@pytest.mark.parametrize(
    "kw",
    [{"window_deg": 0.0}, {"degree": 5}, {"min_points": 2}, {"min_side": 1.5}, {"extremes": ("north",)}, {"extremes": ()},
     {"add_score": 1.0}, {"max_along_px": 0.0}, {"min_contrast": -1.0}, {"passes": 0}],
)
def test_the_config_rejects_out_of_range_settings(kw: dict[str, object]) -> None:
    with pytest.raises(InvalidArgumentError):
        ce.CircleExtremeConfig(**kw)  # type: ignore[arg-type]


def test_the_ridge_is_the_nearest_red_stroke_at_sub_pixel_precision_not_the_strongest() -> None:
    canvas = np.full((100 * SS, 200 * SS, 3), ICE, np.uint8)
    y_line = 40.3  # image coordinates (pixel centres at row + 0.5)
    cv2.line(canvas, (0, round((y_line * SS - 0.5) * 16)), (200 * SS * 16, round((y_line * SS - 0.5) * 16)), RED, 2 * SS, cv2.LINE_AA, 4)
    img = cv2.resize(canvas, (200, 100), interpolation=cv2.INTER_AREA)
    img_band = img.copy()
    img_band[45:49, :] = (10, 10, 250)  # a stronger, wider red band 5-9 px below (the boards' stripe)
    guide = np.column_stack([np.arange(50.0, 150.0, 10.0), np.full(10, 40.0)])
    normal = np.tile([0.0, 1.0], (10, 1))
    for im in (img, img_band):
        off = ce.ridge_offsets(im, guide, normal, 8.0, 20.0, max_width_px=8.0)
        assert np.isfinite(off).all()
        assert np.abs(off - 0.3).max() < 0.15
    # no stroke: NaN; a stroke wider than allowed: NaN
    blank = np.full((100, 200, 3), ICE, np.uint8)
    assert np.isnan(ce.ridge_offsets(blank, guide, normal, 8.0, 20.0)).all()
    assert np.isnan(ce.ridge_offsets(img, guide, normal, 8.0, 20.0, max_width_px=1.0)).all()
    assert len(ce.ridge_offsets(img, guide[:0], normal[:0], 8.0, 20.0)) == 0


def test_the_rink_to_image_homography_puts_points_in_front_of_the_camera_at_positive_w() -> None:
    G = _rink_to_image(CENTRE)
    Hm = np.linalg.inv(G)
    for scale in (1.0, -3.0):  # an image→rink homography's sign is arbitrary
        G2 = ce.rink_to_image(Hm * scale, (W, H))
        assert G2 is not None
        _, w = ce._apply(G2, np.array([CENTRE]))
        assert w[0] > 0
    assert ce.rink_to_image(np.zeros((3, 3)), (W, H)) is None


@pytest.mark.parametrize("which", ["inner", "outer", "centreward", "endward"])
def test_an_extreme_is_measured_on_the_drawn_arc_even_when_the_guide_is_off_by_several_pixels(which: str) -> None:
    G = _rink_to_image(CENTRE)
    img = _render_circle(G, CENTRE, NHL.faceoff_circle_radius_m)
    e = _extreme(f"circle_right_far_{which}")
    truth = _project(G, e)
    assert 20 < truth[0] < W - 20 and 20 < truth[1] < H - 20
    exact = ce.measure_extreme(img, G, e)
    assert exact is not None and np.hypot(*(exact - truth)) < 0.35
    guide = _shifted(G, 2.5, -1.5)  # 2.9 px at 640 px wide = 5.8 px at the 1280-px scale
    assert np.hypot(*(_project(guide, e) - truth)) > 2.5
    got = ce.measure_extreme(img, guide, e)
    assert got is not None and np.hypot(*(got - truth)) < 1.0
    # a second pass around the first result (the offset polynomial then models a smaller offset)
    again = ce.measure_extreme(img, guide, e, ce.CircleExtremeConfig(passes=2))
    assert again is not None and np.hypot(*(again - truth)) < 0.5


def test_nothing_is_measured_without_paint_or_when_the_arc_is_cut_on_one_side() -> None:
    G = _rink_to_image(CENTRE)
    e = _extreme("circle_right_far_inner")
    assert ce.measure_extreme(np.full((H, W, 3), ICE, np.uint8), G, e) is None
    img = _render_circle(G, CENTRE, NHL.faceoff_circle_radius_m)
    truth = _project(G, e)
    cut = img.copy()
    cut[:, : int(truth[0]) + 2] = ICE  # the arc left of the extreme erased: no tangent point to find
    assert ce.measure_extreme(cut, G, e) is None


def test_the_step_moves_a_circle_point_onto_the_measured_extreme_adds_missing_ones_and_keeps_the_rest() -> None:
    G = _rink_to_image(CENTRE)
    img = _render_circle(G, CENTRE, NHL.faceoff_circle_radius_m)
    Hm = np.linalg.inv(G)
    inner = _project(G, _extreme("circle_right_far_inner"))
    outer = _project(G, _extreme("circle_right_far_outer"))
    tang = _project(G, _extreme("circle_right_far_inner")) - ce._apply(
        G, np.array([[CENTRE[0] + 0.3, CENTRE[1] - NHL.faceoff_circle_radius_m]]))[0][0]
    slid = inner + 2.0 * tang / np.linalg.norm(tang)  # 2 px (4 px at 1280) along the arc
    spot = np.array([300.0, 200.0])
    pts = LandmarkDetections(np.array([slid, spot], np.float32), np.array([0.9, 0.8], np.float32),
                             np.array(["circle_point", "faceoff_spot"]))
    out = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(add=False))
    assert len(out) == 2
    cp = out.uv[out.group == "circle_point"]
    assert np.hypot(*(cp[0] - inner)) < 0.6
    np.testing.assert_allclose(out.uv[out.group == "faceoff_spot"][0], spot)
    added = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(add=True))
    new = added.uv[(added.group == "circle_point")]
    assert len(added) > 2 and np.hypot(*(new - outer).T).min() < 0.6
    assert (added.score[np.hypot(*(added.uv - outer).T) < 0.6] == np.float32(0.3)).all()
    # only the chosen extremes are measured
    only = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(add=False, extremes=("outer",)))
    np.testing.assert_allclose(only.uv[only.group == "circle_point"][0], slid, atol=1e-4)
    # a blank frame: nothing measured, the points come back as they were
    same = ce.refine_circle_extremes(np.full((H, W, 3), ICE, np.uint8), pts, Hm)
    np.testing.assert_allclose(same.uv, pts.uv)
    assert len(ce.refine_circle_extremes(img, LandmarkDetections.empty(), Hm, NHL, ce.CircleExtremeConfig(add=False))) == 0


def test_the_refiner_runs_the_step_after_its_check_only_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    from tasks.detection.landmark_point import (
        FrameLandmarkInput,
        LandmarkPointDecodeConfig,
        LandmarkPointRefiner,
    )
    from tasks.detection.landmark_point_model import LandmarkPointConfig, LandmarkPointNet

    assert LandmarkPointDecodeConfig().circle_extremes is False
    import torch

    torch.manual_seed(0)
    net = LandmarkPointNet(LandmarkPointConfig(crop=32, widths=(8, 8, 8, 8))).eval()
    fit = np.eye(3) * 2.0
    calls: list[tuple[object, ...]] = []
    marker = LandmarkDetections(np.array([[1.0, 2.0]], np.float32), np.array([0.5], np.float32), np.array(["circle_point"]))

    def fake_geometry(self: LandmarkPointRefiner, merged: LandmarkDetections, weak: LandmarkDetections,
                      inp: FrameLandmarkInput, image_wh: tuple[int, int]) -> LandmarkDetections:
        self._prev_fit_H = fit
        return merged

    def fake_step(image: np.ndarray, points: LandmarkDetections, H: np.ndarray, rink: object = None,
                  config: ce.CircleExtremeConfig = ce.CircleExtremeConfig()) -> LandmarkDetections:
        calls.append((image.shape, len(points), H, config.add))
        return marker

    monkeypatch.setattr(LandmarkPointRefiner, "_geometry", fake_geometry)
    monkeypatch.setattr(ce, "refine_circle_extremes", fake_step)
    frame = np.zeros((180, 320, 3), np.uint8)
    first = LandmarkDetections(np.array([[100.0, 90.0]], np.float32), np.array([0.9], np.float32), np.array(["faceoff_spot"]))
    base = {"geometry_threshold": 0.1, "max_crops": 2}
    off = LandmarkPointRefiner(net=net, config=LandmarkPointDecodeConfig(**base))
    out = off.refine([frame], [FrameLandmarkInput(first)])
    assert not calls and off.last_records[0].fit_H is fit
    on = LandmarkPointRefiner(net=net, config=LandmarkPointDecodeConfig(**base, circle_extremes=True,
                                                                        circle_extremes_options={"add": False}))  # type: ignore[arg-type]
    out = on.refine([frame], [FrameLandmarkInput(first)])
    assert len(calls) == 1 and calls[0][0] == frame.shape and calls[0][2] is fit and calls[0][3] is False
    assert out[0] is marker
    # options come as a JSON object (the manifest) and must be fields of CircleExtremeConfig
    cfg = LandmarkPointDecodeConfig(circle_extremes_options={"extremes": ["inner"], "min_move_px": 1.0})  # type: ignore[arg-type]
    assert cfg.circle_extremes_options == (("extremes", ("inner",)), ("min_move_px", 1.0))
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(circle_extremes_options={"no_such_option": 1})  # type: ignore[arg-type]
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(circle_extremes_options={"window_deg": -1.0})  # type: ignore[arg-type]


def test_the_along_arc_uncertainty_gate_drops_measurements_it_cannot_trust() -> None:
    G = _rink_to_image(CENTRE)
    img = _render_circle(G, CENTRE, NHL.faceoff_circle_radius_m)
    e = _extreme("circle_right_far_inner")
    assert ce.measure_extreme(img, G, e, ce.CircleExtremeConfig(max_along_px=50.0)) is not None
    assert ce.measure_extreme(img, G, e, ce.CircleExtremeConfig(max_along_px=1e-6)) is None


def test_detections_already_close_to_the_arc_point_and_extremes_of_small_circles_are_left_alone() -> None:
    G = _rink_to_image(CENTRE)
    img = _render_circle(G, CENTRE, NHL.faceoff_circle_radius_m)
    Hm = np.linalg.inv(G)
    e = _extreme("circle_right_far_inner")
    inner = _project(G, e)
    pts = LandmarkDetections(np.array([inner + np.array([1.5, 0.0])], np.float32), np.array([0.9], np.float32), np.array(["circle_point"]))
    moved = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(add=False))
    assert np.hypot(*(moved.uv[0] - inner)) < 0.6
    kept = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(add=False, min_move_px=4.0))  # 2 px at 640
    np.testing.assert_allclose(kept.uv, pts.uv)
    # points are added only on circles at least add_min_radius_px large in the image
    r = ce.circle_radius_px(G, e) * 1280 / W
    assert 50 < r < 1000
    few = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(add=True, add_min_radius_px=r + 1))
    many = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(add=True, add_min_radius_px=r - 1))
    assert len(few) == 1 and len(many) > 1
