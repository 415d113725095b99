"""Round 14 (issue 3): faceoff-circle extremes measured on a refit of the frame's camera to the
circles' measured arcs, hash-foot peaks and spot centres (tasks/detection/circle_refit.py), on
constructed perspective renders with known answers, and the opt-in wiring into the landmark point
refiner's decoding."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from far_circle import (
    CENTRE,
    ICE,
    H,
    R,
    W,
    _extremes,
    _feet,
    _project,
    render_far_circle,
)
from look_at import look_at_rink_to_image

from tasks.detection import circle_extremes as ce
from tasks.detection import circle_refit as cr
from tasks.detection.landmark_point import LandmarkPointDecodeConfig
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL

#: the Round-14 candidate's settings (the module defaults), without the residual gate
CAND = cr.CircleRefitConfig(min_fit_residual_px=0.0)


def _scene(circle: bool = True, spot: bool = True,
           target: tuple[float, float] = (CENTRE[0] - 1.0, CENTRE[1] - 1.5)) -> tuple[np.ndarray, np.ndarray]:
    """A zoomed-in view of the right far circle (≈ 250–300 px radius): stroke circle, hash marks
    and end spot, rendered supersampled; the frame and the true rink → image homography."""
    G = look_at_rink_to_image(target, back_m=14.0, height_m=7.0, f_px=1500.0, wh=(W, H))
    return _render(G, circle, spot), G


def _render(G: np.ndarray, circle: bool = True, spot: bool = True) -> np.ndarray:
    """The right far circle's paint seen through the rink → image homography ``G``."""
    return render_far_circle(G, circle=circle, spot=spot, hashes=circle)


def _inside(p: np.ndarray, m: float = 20.0) -> bool:
    return bool(m < p[0] < W - m and m < p[1] < H - m)


def _points(G: np.ndarray, n_feet: int = 2, spot: bool = True) -> LandmarkDetections:
    """``n_feet`` hash feet where the detector puts them (within 0.3 px) and the spot's centre."""
    rows: list[tuple[np.ndarray, str, float]] = []
    if spot:
        rows.append((_project(G, CENTRE) + np.array([0.1, -0.1]), "faceoff_spot", 0.9))
    feet = [f for f in _feet() if _inside(_project(G, f.foot_xy))]
    for k, f in enumerate(feet[:n_feet]):
        rows.append((_project(G, f.foot_xy) + np.array([0.2, -0.2 * k]), "circle_point", 0.6))
    return LandmarkDetections(np.array([r[0] for r in rows], np.float32), np.array([r[2] for r in rows], np.float32),
                              np.array([r[1] for r in rows]))


def _off(G: np.ndarray) -> np.ndarray:
    """A locally wrong fit: the true camera through a small image-space perspective warp about
    the image centre (moves the circle's points 10–25 px, its projective part the most)."""
    c = np.array([[1.0, 0.0, -W / 2], [0.0, 1.0, -H / 2], [0.0, 0.0, 1.0]])
    D = np.array([[1.01, 0.004, 6.0], [-0.006, 0.99, -5.0], [1.2e-5, -1.6e-5, 1.0]])
    return np.asarray(np.linalg.inv(c) @ D @ c @ G, np.float64)


def _err(G: np.ndarray, Gt: np.ndarray, e: ce.CircleExtreme) -> float:
    p = (e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad), e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad))
    return float(np.hypot(*(_project(G, p) - _project(Gt, p))))


def _truth(Gt: np.ndarray) -> list[np.ndarray]:
    return [_project(Gt, (e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad), e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad)))
            for e in _extremes()]


def test_the_perturbed_fit_is_locally_wrong_and_the_fit_based_step_cannot_place_the_extremes() -> None:
    img, Gt = _scene()
    Goff = _off(Gt)
    vis = [e for e, t in zip(_extremes(), _truth(Gt), strict=True) if _inside(t)]
    assert len(vis) >= 2
    assert max(_err(Goff, Gt, e) for e in vis) > 8.0
    # the fit-based extremes step, measuring with the wrong fit, misses at least one visible extreme by > 3 px
    out = ce.refine_circle_extremes(img, _points(Gt), np.linalg.inv(Goff), NHL,
                                    ce.CircleExtremeConfig(large_min_side=0.15, large_max_move_px=12.0))
    cp = out.uv[np.asarray(out.group) == "circle_point"].astype(np.float64)
    miss = [t for e, t in zip(_extremes(), _truth(Gt), strict=True) if _inside(t)
            and not (len(cp) and float(np.hypot(*(cp - t).T).min()) <= 3.0)]
    assert miss


def _arc_dist(G: np.ndarray, Gt: np.ndarray) -> float:
    """Largest distance (px) of G's image of the circle from the true image, over its part in the frame."""
    th = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    xy = np.column_stack([CENTRE[0] + R * np.cos(th), CENTRE[1] + R * np.sin(th)])
    a, _ = ce._apply(G, xy)
    t, _ = ce._apply(Gt, np.column_stack([CENTRE[0] + R * np.cos(np.linspace(0, 2 * math.pi, 20000)),
                                          CENTRE[1] + R * np.sin(np.linspace(0, 2 * math.pi, 20000))]))
    a = a[[_inside(p) for p in a]]
    return float(max(np.hypot(*(t - p).T).min() for p in a))


def test_refit_without_the_spot_fits_the_arc_and_with_it_the_extremes() -> None:
    img, Gt = _scene()
    Goff = _off(Gt)
    assert _arc_dist(Goff, Gt) > 8.0
    wide = {"joint": False, "spots": False, "min_fit_residual_px": 0.0}
    # arc and two feet: the circle's image is recovered, the points may still slide along it
    # (7 of the homography's 8 degrees of freedom)
    G1 = cr.refit_circles(img, _points(Gt), Goff, [tuple(_extremes())], cr.CircleRefitConfig(**wide))
    assert G1 is not None
    assert _arc_dist(G1, Gt) < 1.0
    # with the measured spot centre as the centre's image, the extremes and feet are recovered too
    G2 = cr.refit_circles(img, _points(Gt), Goff, [tuple(_extremes())], cr.CircleRefitConfig(**{**wide, "spots": True}))
    assert G2 is not None
    assert _arc_dist(G2, Gt) < 1.0
    for e, t in zip(_extremes(), _truth(Gt), strict=True):
        if _inside(t):
            assert _err(G2, Gt, e) < 1.0, e.name
    for f in _feet():
        if _inside(_project(Gt, f.foot_xy)):
            assert float(np.hypot(*(_project(G2, f.foot_xy) - _project(Gt, f.foot_xy)))) < 1.0


def test_extremes_measured_on_the_refit_are_added_within_a_pixel() -> None:
    img, Gt = _scene()
    pts = _points(Gt)
    out = cr.refine_refit_extremes(img, pts, np.linalg.inv(_off(Gt)), NHL, CAND)
    assert len(out) > len(pts)
    added = out.uv[(np.asarray(out.group) == "circle_point") & np.isclose(out.score, CAND.add_score)].astype(np.float64)
    n = 0
    for t in _truth(Gt):
        if _inside(t, 30.0):
            d = float(np.hypot(*(added - t).T).min())
            assert d < 1.0
            n += 1
    assert n >= 2
    # every added point is a true extreme (no stray measurement)
    tt = np.array(_truth(Gt))
    assert all(float(np.hypot(*(tt - a).T).min()) < 1.0 for a in added)
    # the input points are kept where they were
    for p in pts.uv:
        assert float(np.hypot(*(out.uv - p).T).min()) < 1e-4


def test_a_detection_along_the_arc_is_moved_onto_the_measured_extreme() -> None:
    img, Gt = _scene()
    e, t = next((e, t) for e, t in zip(_extremes(), _truth(Gt), strict=True) if _inside(t, 40.0))
    base = _points(Gt)
    # a detection 4–10 px from the extreme, along the arc (where the refiner's peaks slide)
    th = e.angle_rad + 3.0 / ce.circle_radius_px(Gt, e)
    q = _project(Gt, (e.centre_xy[0] + e.radius_m * math.cos(th), e.centre_xy[1] + e.radius_m * math.sin(th)))
    assert 3.5 < float(np.hypot(*(q - t))) < 10.0
    pts = LandmarkDetections(np.vstack([base.uv, q[None].astype(np.float32)]), np.append(base.score, np.float32(0.5)),
                             np.append(np.asarray(base.group), "circle_point"))
    out = cr.refine_refit_extremes(img, pts, np.linalg.inv(_off(Gt)), NHL, CAND)
    j = int(np.argmin(np.abs(out.score - 0.5)))
    assert float(np.hypot(*(out.uv[j].astype(np.float64) - t))) < 1.0


def test_a_correct_fit_stays_correct() -> None:
    img, Gt = _scene()
    G2 = cr.refit_circle(img, _points(Gt), Gt, tuple(_extremes()), CAND)
    assert G2 is not None
    for e, t in zip(_extremes(), _truth(Gt), strict=True):
        if _inside(t):
            assert _err(G2, Gt, e) < 0.6
    # with the residual gate, a fit that agrees with the arc is not refitted
    gated = cr.CircleRefitConfig()  # the default gate, 1.5 px
    assert cr.refit_circle(img, _points(Gt), Gt, tuple(_extremes()), gated) is None
    assert cr.refit_circle(img, _points(Gt), _off(Gt), tuple(_extremes()), gated) is not None


def test_frames_without_a_fit_small_circles_or_paint_are_left_alone() -> None:
    img, Gt = _scene()
    pts = _points(Gt)
    assert cr.refine_refit_extremes(img, pts, None, NHL, CAND) is pts
    blank = np.full_like(img, ICE)
    out = cr.refine_refit_extremes(blank, pts, np.linalg.inv(_off(Gt)), NHL, CAND)
    assert len(out) == len(pts) and np.allclose(np.sort(out.uv, axis=0), np.sort(pts.uv, axis=0))
    no_circle, _ = _scene(circle=False)
    assert cr.refit_circle(no_circle, pts, _off(Gt), tuple(_extremes()), CAND) is None
    # no hash-foot peaks: the refit needs at least min_feet (1)
    assert cr.refit_circle(img, _points(Gt, n_feet=0, spot=False), _off(Gt), tuple(_extremes()), CAND) is None
    # a wide view: the circle is small in the image
    Gw = look_at_rink_to_image((0.0, 0.0), back_m=60.0, height_m=15.0, f_px=1000.0, wh=(W, H))
    wimg = _render(Gw)
    assert ce.circle_radius_px(Gw, _extremes()[0]) < 110
    out = cr.refine_refit_extremes(wimg, _points(Gw), np.linalg.inv(Gw), NHL, CAND)
    assert len(out) == len(_points(Gw))


@pytest.mark.parametrize("kw", [{"search_px": 0.0}, {"min_points": 4}, {"min_side": 1.5}, {"add_score": 1.0},
                                {"extra_passes": -1}, {"min_fit_residual_px": -1.0}, {"spot_match_px": 0.0}])
def test_config_rejects_bad_values(kw: dict[str, Any]) -> None:
    with pytest.raises(InvalidArgumentError):
        cr.CircleRefitConfig(**kw)


def test_decode_option_is_opt_in_and_validated() -> None:
    d = LandmarkPointDecodeConfig()
    assert d.circle_refit is False and d.circle_refit_options == ()
    c = LandmarkPointDecodeConfig(geometry_threshold=0.1, circle_refit=True,
                                  circle_refit_options={"joint": True, "spots": True, "prior_px": 100.0})
    assert dict(c.circle_refit_options) == {"joint": True, "prior_px": 100.0, "spots": True}
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(circle_refit_options={"no_such_field": 1})
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(circle_refit_options={"search_px": -1.0})


def test_feet_option_measures_the_undetected_feet_on_the_refit() -> None:
    img, Gt = _scene()
    pts = _points(Gt, n_feet=1)
    cfg = cr.CircleRefitConfig(min_fit_residual_px=0.0, feet=True)
    out = cr.refine_refit_extremes(img, pts, np.linalg.inv(_off(Gt)), NHL, cfg)
    added = out.uv[np.isclose(out.score, cfg.add_score)].astype(np.float64)
    feet = [_project(Gt, f.foot_xy) for f in _feet() if _inside(_project(Gt, f.foot_xy), 30.0)]
    assert len(feet) >= 2
    # every visible foot but the detected one is added within a pixel
    detected = pts.uv[np.asarray(pts.group) == "circle_point"][0].astype(np.float64)
    for t in feet:
        if float(np.hypot(*(t - detected))) < 2.0:
            continue
        assert float(np.hypot(*(added - t).T).min()) < 1.0
    # without the option, no foot is added
    plain = cr.refine_refit_extremes(img, pts, np.linalg.inv(_off(Gt)), NHL, cr.CircleRefitConfig(min_fit_residual_px=0.0))
    padd = plain.uv[np.isclose(plain.score, cfg.add_score)].astype(np.float64)
    assert all(float(np.hypot(*(padd - t).T).min()) > 3.0 for t in feet if float(np.hypot(*(t - detected))) >= 2.0)
