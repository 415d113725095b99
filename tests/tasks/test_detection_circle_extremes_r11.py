"""Round 11 options of the circle-extremes step (tasks/detection/circle_extremes.py): on circles
large in the image (``add_min_radius_px``) a detection farther along the arc may be moved
(``large_max_move_px``) and an arc cut on one side may still be measured (``large_min_side``);
small circles keep the Round-10 rules."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from look_at import look_at_rink_to_image

from tasks.detection import circle_extremes as ce
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL

W, H = 640, 360
SS = 4
ICE = (235, 235, 235)
RED = (40, 40, 200)
CENTRE = (NHL.end_spot_x_m, NHL.spot_offset_y_m)  # the right far circle


def _rink_to_image(target_xy: tuple[float, float], back_m: float = 22.0, height_m: float = 9.0, f_px: float = 700.0) -> np.ndarray:
    """Rink→image homography of a pinhole camera behind and above ``target_xy`` looking at it
    (as tests/tasks/test_detection_circle_extremes.py)."""
    return look_at_rink_to_image(target_xy, back_m=back_m, height_m=height_m, f_px=f_px, wh=(W, H))


def _render_circle(G: np.ndarray, centre: tuple[float, float], radius: float, width_m: float = 2 * 0.0254) -> np.ndarray:
    """A white frame with the rink circle's 2-in stroke drawn in red through ``G`` (supersampled)."""
    canvas = np.full((H * SS, W * SS, 3), ICE, np.uint8)
    th = np.linspace(0, 2 * math.pi, 2000)

    def ring(r: float) -> np.ndarray:
        uv, _ = ce._apply(G, np.column_stack([centre[0] + r * np.cos(th), centre[1] + r * np.sin(th)]))
        return np.asarray(np.round((uv * SS - 0.5) * 16), np.int32)

    cv2.fillPoly(canvas, [ring(radius + width_m / 2)], RED, cv2.LINE_AA, 4)
    cv2.fillPoly(canvas, [ring(radius - width_m / 2)], ICE, cv2.LINE_AA, 4)
    return np.asarray(cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA), np.uint8)


def _extreme(name: str) -> ce.CircleExtreme:
    return next(e for e in ce.circle_extremes(NHL) if e.name == name)


def _project(G: np.ndarray, e: ce.CircleExtreme) -> np.ndarray:
    p = np.array([[e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad), e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad)]])
    return np.asarray(ce._apply(G, p)[0][0], np.float64)


@pytest.mark.parametrize("kw", [{"large_min_side": -0.1}, {"large_min_side": 1.5}, {"large_max_move_px": 0.0}])
def test_the_large_circle_options_are_validated(kw: dict[str, float]) -> None:
    with pytest.raises(InvalidArgumentError):
        ce.CircleExtremeConfig(**kw)  # type: ignore[arg-type]
    assert ce.CircleExtremeConfig().large_min_side is None and ce.CircleExtremeConfig().large_max_move_px is None


def _setup() -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    G = _rink_to_image(CENTRE)
    img = _render_circle(G, CENTRE, NHL.faceoff_circle_radius_m)
    e = _extreme("circle_right_far_inner")
    r = ce.circle_radius_px(G, e) * 1280 / W  # the circle's size at the 1280-px scale
    return G, img, _project(G, e), r


def test_a_detection_farther_along_a_large_circles_arc_is_moved_only_with_large_max_move() -> None:
    G, img, inner, r = _setup()
    Hm = np.linalg.inv(G)
    # 4.6 px at 640 wide = 9.2 px at the 1280-px scale: beyond max_move_px 8, within 12 (and match_px 10)
    pts = LandmarkDetections(np.array([inner + np.array([4.6, 0.0])], np.float32), np.array([0.9], np.float32),
                             np.array(["circle_point"]))
    base = dict(add=False, add_min_radius_px=r - 1)
    kept = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(**base))  # type: ignore[arg-type]
    np.testing.assert_allclose(kept.uv, pts.uv)
    moved = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(**base, large_max_move_px=12.0))  # type: ignore[arg-type]
    assert np.hypot(*(moved.uv[0] - inner)) < 0.6
    # the same circle counted as small (add_min_radius_px above its size): the Round-10 rule holds
    small = ce.refine_circle_extremes(img, pts, Hm, NHL, ce.CircleExtremeConfig(
        add=False, add_min_radius_px=r + 1, large_max_move_px=12.0))
    np.testing.assert_allclose(small.uv, pts.uv)


def test_an_arc_cut_on_one_side_of_the_extreme_is_measured_on_a_large_circle_only_with_large_min_side() -> None:
    G, img, inner, r = _setup()
    Hm = np.linalg.inv(G)
    e = _extreme("circle_right_far_inner")
    # most of the arc left of the extreme erased (a player, or the frame's edge): the first cut,
    # moving right, that leaves too little on that side for min_side 0.3 but a tangent point inside
    cut = None
    for x in range(0, int(inner[0]), 2):
        c = img.copy()
        c[:, :x] = ICE
        if ce.measure_extreme(c, G, e) is None and ce.measure_extreme(c, G, e, ce.CircleExtremeConfig(min_side=0.0)) is not None:
            cut = c
            break
    assert cut is not None
    assert ce.measure_extreme(cut, G, e) is None  # min_side 0.3: not enough on the cut side
    assert ce.measure_extreme(cut, G, e, ce.CircleExtremeConfig(min_side=0.0)) is not None
    pts = LandmarkDetections.empty()
    none = ce.refine_circle_extremes(cut, pts, Hm, NHL, ce.CircleExtremeConfig(add_min_radius_px=r - 1, extremes=("inner",)))
    assert len(none) == 0
    got = ce.refine_circle_extremes(cut, pts, Hm, NHL, ce.CircleExtremeConfig(
        add_min_radius_px=r - 1, extremes=("inner",), large_min_side=0.0))
    assert len(got) == 1 and np.hypot(*(got.uv[0] - inner)) < 1.0
    small = ce.refine_circle_extremes(cut, pts, Hm, NHL, ce.CircleExtremeConfig(
        add_min_radius_px=r + 1, extremes=("inner",), large_min_side=0.0))
    assert len(small) == 0  # a small circle: no add at all
