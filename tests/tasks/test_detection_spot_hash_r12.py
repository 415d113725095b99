"""Round 12 (issue 3): faceoff-spot centres measured on the red disc (tasks/detection/spot_centre.py)
and hash-mark feet measured as the crossing of the measured hash line and arc
(tasks/detection/hash_feet.py), on constructed perspective renders with known answers, and their
opt-in wiring into the landmark point refiner's decoding."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest
from look_at import look_at_rink_to_image

from tasks.detection import circle_extremes as ce
from tasks.detection import hash_feet as hf
from tasks.detection import spot_centre as sc
from tasks.detection.landmark_point import LandmarkPointDecodeConfig
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, landmark_table

W, H = 1280, 720
SS = 3  # supersampling of the renders
ICE = (232, 234, 236)
RED = (45, 40, 190)
CENTRE = (NHL.end_spot_x_m, NHL.spot_offset_y_m)  # the right far circle and its end spot
SPOT_R = NHL.faceoff_spot_diameter_m / 2


def _camera(target: tuple[float, float], back_m: float, height_m: float, f_px: float) -> np.ndarray:
    return look_at_rink_to_image(target, back_m=back_m, height_m=height_m, f_px=f_px, wh=(W, H))


def _poly(G: np.ndarray, xy: np.ndarray) -> np.ndarray:
    uv, _ = ce._apply(G, xy)
    return np.round((uv * SS - 0.5) * 16).astype(np.int32)  # pixel centres at col + 0.5; 4 fractional bits


def _blank() -> np.ndarray:
    return np.full((H * SS, W * SS, 3), ICE, np.uint8)


def _finish(canvas: np.ndarray) -> np.ndarray:
    return np.asarray(cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA), np.uint8)


def _draw_disc(canvas: np.ndarray, G: np.ndarray, centre: tuple[float, float], r: float) -> None:
    th = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    cv2.fillPoly(canvas, [_poly(G, np.column_stack([centre[0] + r * np.cos(th), centre[1] + r * np.sin(th)]))], RED, cv2.LINE_AA, 4)


def _draw_stroke_circle(canvas: np.ndarray, G: np.ndarray, centre: tuple[float, float], r: float, w: float = 2 * 0.0254) -> None:
    th = np.linspace(0, 2 * math.pi, 2000, endpoint=False)

    def ring(rr: float) -> np.ndarray:
        return _poly(G, np.column_stack([centre[0] + rr * np.cos(th), centre[1] + rr * np.sin(th)]))

    cv2.fillPoly(canvas, [ring(r + w / 2)], RED, cv2.LINE_AA, 4)
    cv2.fillPoly(canvas, [ring(r - w / 2)], ICE, cv2.LINE_AA, 4)


def _draw_hash(canvas: np.ndarray, G: np.ndarray, foot: hf.HashFoot, w: float = 2 * 0.0254) -> None:
    """The hash mark as a rink rectangle (w wide, from the circle's centre line outwards)."""
    fx, fy = foot.foot_xy
    y0, y1 = fy, fy + foot.out_y * NHL.hash_length_m
    rect = np.array([[fx - w / 2, y0], [fx + w / 2, y0], [fx + w / 2, y1], [fx - w / 2, y1]])
    cv2.fillPoly(canvas, [_poly(G, rect)], RED, cv2.LINE_AA, 4)


def _project(G: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
    return ce._apply(G, np.array([xy]))[0][0]


# --- spot centres -----------------------------------------------------------------------------


@pytest.mark.parametrize("kw", [{"window_px": 0.0}, {"rays": 4}, {"min_points": 3}, {"min_coverage": 1.5},
                                {"max_area_share": 0.0}, {"max_move_px": -1.0}, {"min_diameter_px": -1.0}])
def test_spot_config_rejects_bad_values(kw: dict[str, Any]) -> None:
    with pytest.raises(InvalidArgumentError):
        sc.SpotCentreConfig(**kw)


def _spot_scene(occluder: bool = False, f_px: float = 1200.0) -> tuple[np.ndarray, np.ndarray]:
    G = _camera(CENTRE, back_m=11.0, height_m=5.0, f_px=f_px)
    canvas = _blank()
    _draw_disc(canvas, G, CENTRE, SPOT_R)
    if occluder:
        # a dark player's leg over the disc's left third
        c = _project(G, CENTRE)
        x = int((c[0] - 14) * SS)
        cv2.rectangle(canvas, (x - 40 * SS, int((c[1] - 60) * SS)), (x, int((c[1] + 30) * SS)), (40, 30, 25), -1)
    return _finish(canvas), G


def test_a_zoomed_spot_is_measured_at_its_centre_from_a_detection_4_px_off() -> None:
    img, G = _spot_scene()
    truth = _project(G, CENTRE)
    off = sc.spot_perspective_offset(G, CENTRE, SPOT_R)
    assert off is not None
    q = sc.measure_spot(img, truth + np.array([4.0, -1.0]), sc.SpotCentreConfig(), off)
    assert q is not None
    assert float(np.hypot(*(q - truth))) < 0.25
    # the ellipse's own centre sits off the projected centre by the perspective offset
    q0 = sc.measure_spot(img, truth + np.array([4.0, -1.0]), sc.SpotCentreConfig())
    assert q0 is not None
    assert float(np.hypot(*(q0 + off - q))) < 1e-9


def test_a_spot_partly_hidden_by_a_dark_player_is_still_measured_from_its_visible_outline() -> None:
    img, G = _spot_scene(occluder=True)
    truth = _project(G, CENTRE)
    off = sc.spot_perspective_offset(G, CENTRE, SPOT_R)
    q = sc.measure_spot(img, truth + np.array([3.0, 0.0]), sc.SpotCentreConfig(), off)
    assert q is not None
    assert float(np.hypot(*(q - truth))) < 0.6
    # without the occluder test (every crossing counted, the player's outline too) it is pulled off
    loose = sc.SpotCentreConfig(ice_max_sat=255.0, ice_min_bright=0.0)
    q2 = sc.measure_spot(img, truth + np.array([3.0, 0.0]), loose, off)
    assert q2 is None or float(np.hypot(*(q2 - truth))) > float(np.hypot(*(q - truth)))


def test_small_spots_and_blank_frames_are_left_to_the_detector() -> None:
    img, G = _spot_scene(f_px=300.0)  # a wide view: the disc is ~15 px across
    truth = _project(G, CENTRE)
    assert sc.measure_spot(img, truth + 1.0) is None
    assert sc.measure_spot(img, truth + 1.0, sc.SpotCentreConfig(min_diameter_px=0.0)) is not None
    blank = _finish(_blank())
    assert sc.measure_spot(blank, np.array([640.0, 360.0])) is None


def test_refine_spots_moves_only_spot_points_within_reach() -> None:
    img, G = _spot_scene()
    truth = _project(G, CENTRE)
    H_img = np.linalg.inv(G)
    pts = LandmarkDetections(np.array([truth + np.array([3.5, 1.0]), truth + np.array([30.0, 0.0]), [100.0, 100.0]], np.float32),
                             np.array([0.9, 0.8, 0.7], np.float32), np.array(["faceoff_spot", "faceoff_spot", "circle_point"]))
    out = sc.refine_spots(img, pts, H_img, NHL)
    assert float(np.hypot(*(out.uv[0] - truth))) < 0.3
    np.testing.assert_array_equal(out.uv[1:], pts.uv[1:])  # no disc there / another group
    np.testing.assert_array_equal(out.score, pts.score)
    # without a camera fit (no perspective correction) it still lands within a few tenths
    out2 = sc.refine_spots(img, pts, None, NHL)
    assert float(np.hypot(*(out2.uv[0] - truth))) < 0.6


# --- hash-mark feet ----------------------------------------------------------------------------


def test_the_sixteen_hash_feet_are_the_templates_hash_landmarks() -> None:
    table = landmark_table(NHL)
    feet = hf.hash_feet(NHL)
    assert len(feet) == 16 and len({f.name for f in feet}) == 16
    for f in feet:
        lm = table[f.name]
        assert (lm.x_m, lm.y_m) == pytest.approx(f.foot_xy, abs=1e-9)
        assert math.hypot(f.foot_xy[0] - f.centre_xy[0], f.foot_xy[1] - f.centre_xy[1]) == pytest.approx(f.radius_m)
        assert f.out_y * (f.foot_xy[1] - f.centre_xy[1]) > 0  # the mark runs away from the circle's centre


@pytest.mark.parametrize("kw", [{"arc_deg": 0.0}, {"gap_deg": 20.0}, {"hash_to_m": 0.1}, {"min_hash_points": 2},
                                {"min_side": 2.0}, {"add_score": 0.0}, {"arc_clear_px": -1.0}])
def test_hash_config_rejects_bad_values(kw: dict[str, Any]) -> None:
    with pytest.raises(InvalidArgumentError):
        hf.HashFootConfig(**kw)


def _hash_scene(draw_hash: bool = True) -> tuple[np.ndarray, np.ndarray, list[hf.HashFoot]]:
    G = _camera((CENTRE[0], CENTRE[1] - 2.0), back_m=14.0, height_m=7.0, f_px=1500.0)
    canvas = _blank()
    _draw_stroke_circle(canvas, G, CENTRE, NHL.faceoff_circle_radius_m)
    feet = [f for f in hf.hash_feet(NHL) if f.centre_xy == CENTRE]
    if draw_hash:
        for f in feet:
            _draw_hash(canvas, G, f)
    return _finish(canvas), G, feet


def _shifted(G: np.ndarray, du: float, dv: float) -> np.ndarray:
    return np.array([[1.0, 0, du], [0, 1.0, dv], [0, 0, 1.0]]) @ G


def test_hash_feet_are_measured_on_the_paint_with_the_guide_off_by_2_to_3_px() -> None:
    img, G, feet = _hash_scene()
    radius = ce.circle_radius_px(G, next(e for e in ce.circle_extremes(NHL) if e.centre_xy == CENTRE))
    assert radius > 160  # a zoomed-in view
    guide = _shifted(G, 2.0, -1.5)
    n = 0
    for f in feet:
        truth = _project(G, f.foot_xy)
        if not (20 < truth[0] < W - 20 and 20 < truth[1] < H - 20):
            continue
        q = hf.measure_foot(img, guide, f)
        assert q is not None, f.name
        assert float(np.hypot(*(q - truth))) < 0.5, f.name
        assert float(np.hypot(*(_project(guide, f.foot_xy) - truth))) > 2.4  # the guide's own point is not it
        n += 1
    assert n >= 3


def test_without_the_hash_mark_there_is_no_foot() -> None:
    img, G, feet = _hash_scene(draw_hash=False)
    assert all(hf.measure_foot(img, G, f) is None for f in feet)


def test_refine_hash_feet_moves_a_near_detection_and_adds_a_missing_foot() -> None:
    img, G, feet = _hash_scene()
    inside = [f for f in feet if 20 < _project(G, f.foot_xy)[0] < W - 20 and 20 < _project(G, f.foot_xy)[1] < H - 20]
    a, b = inside[0], inside[1]
    ta, tb = _project(G, a.foot_xy), _project(G, b.foot_xy)
    pts = LandmarkDetections(np.array([ta + np.array([3.0, 1.5]), [50.0, 60.0]], np.float32), np.array([0.8, 0.6], np.float32),
                             np.array(["circle_point", "goalpost"]))
    H_img = np.linalg.inv(_shifted(G, 1.5, 1.0))
    out = hf.refine_hash_feet(img, pts, H_img, NHL)
    d_a = np.hypot(*(out.uv - ta).T)
    d_b = np.hypot(*(out.uv - tb).T)
    assert d_a.min() < 0.5  # moved onto the measured foot
    assert d_b.min() < 0.5  # added
    added = out[np.flatnonzero(d_b < 0.5)]
    assert float(added.score[0]) == pytest.approx(hf.HashFootConfig().add_score)
    assert "goalpost" in set(out.group)
    # moves only on circles >= move_min_radius_px; adds only with add
    out2 = hf.refine_hash_feet(img, pts, H_img, NHL, hf.HashFootConfig(move_min_radius_px=1e4, add=False))
    np.testing.assert_allclose(np.sort(out2.uv, axis=0), np.sort(pts.uv, axis=0))


# --- crease apexes -----------------------------------------------------------------------------


def _crease_scene(f_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The right crease (a red 2-in semicircle, light-blue fill) seen from centre ice; returns the
    frame, the rink→image homography and the apex's true image point."""
    gx, cr, w = NHL.goal_line_x_m, NHL.crease_radius_m, 2 * 0.0254
    G = _camera((gx - cr, 0.0), back_m=12.0, height_m=6.0, f_px=f_px)
    canvas = _blank()
    th = np.linspace(math.pi / 2, 1.5 * math.pi, 800)

    def half(r: float) -> np.ndarray:
        return _poly(G, np.vstack([np.column_stack([gx + r * np.cos(th), r * np.sin(th)]), [[gx, -r], [gx, r]]]))

    cv2.fillPoly(canvas, [half(cr + w / 2)], RED, cv2.LINE_AA, 4)
    cv2.fillPoly(canvas, [half(cr - w / 2)], (235, 200, 150), cv2.LINE_AA, 4)
    return _finish(canvas), G, _project(G, (gx - cr, 0.0))


def test_a_crease_apex_detection_is_moved_onto_the_measured_tangent_point() -> None:
    from tasks.detection import crease_apex as ca

    img, G, truth = _crease_scene(f_px=1400.0)
    e = next(x for x in ca.crease_apexes(NHL) if x.name == "crease_right_apex")
    assert ca.crease_radius_px(G, e) > 40
    guide = _shifted(G, 2.0, 1.0)
    tang = _project(G, (NHL.goal_line_x_m - NHL.crease_radius_m, 0.3)) - truth
    det = truth + 5.0 * tang / np.linalg.norm(tang)  # 5 px along the arc
    pts = LandmarkDetections(np.array([det], np.float32), np.array([0.7], np.float32), np.array(["crease_point"]))
    out = ca.refine_crease_apexes(img, pts, np.linalg.inv(guide), NHL)
    assert float(np.hypot(*(out.uv[0] - truth))) < 0.7
    # a small crease (a wide view) is left to the detector
    img2, G2, truth2 = _crease_scene(f_px=300.0)
    pts2 = LandmarkDetections(np.array([truth2 + 2.0], np.float32), np.array([0.7], np.float32), np.array(["crease_point"]))
    out2 = ca.refine_crease_apexes(img2, pts2, np.linalg.inv(G2), NHL)
    np.testing.assert_array_equal(out2.uv, pts2.uv)


# --- wiring ------------------------------------------------------------------------------------


def test_decode_options_are_opt_in_and_validated() -> None:
    cfg = LandmarkPointDecodeConfig()
    assert not cfg.hash_feet and not cfg.spot_centres and not cfg.crease_apexes
    cfg2 = LandmarkPointDecodeConfig(geometry_threshold=0.1, hash_feet=True, spot_centres=True, crease_apexes=True,
                                     hash_feet_options={"move_min_radius_px": 200.0},  # type: ignore[arg-type]
                                     spot_centre_options={"min_diameter_px": 20.0},  # type: ignore[arg-type]
                                     crease_apex_options={"min_radius_px": 80.0})  # type: ignore[arg-type]
    assert dict(cfg2.hash_feet_options) == {"move_min_radius_px": 200.0}
    assert dict(cfg2.spot_centre_options) == {"min_diameter_px": 20.0}
    assert dict(cfg2.crease_apex_options) == {"min_radius_px": 80.0}
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(spot_centre_options={"no_such_field": 1})  # type: ignore[arg-type]
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(hash_feet_options={"arc_deg": -1.0})  # type: ignore[arg-type]
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(crease_apex_options={"min_side": 2.0})  # type: ignore[arg-type]
