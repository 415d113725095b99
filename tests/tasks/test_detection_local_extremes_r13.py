"""Round 13 (issue 3): camera-free faceoff-circle extremes (tasks/detection/local_extremes.py) —
the circle's own painted arc, its spot centre and the refiner's peaks on the arc as a local
homography — on constructed perspective renders with known answers, and the opt-in wiring into
the landmark point refiner's decoding."""

from __future__ import annotations

import math
from typing import Any

import cv2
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
from tasks.detection import local_extremes as le
from tasks.detection.landmark_point import LandmarkPointDecodeConfig
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL


def _scene(spot: bool = True, circle: bool = True, hashes: bool = True,
           target: tuple[float, float] = (CENTRE[0] - 1.0, CENTRE[1] - 1.5)) -> tuple[np.ndarray, np.ndarray]:
    """A zoomed-in view of the right far circle (≈ 250–300 px radius): stroke circle, end spot and
    hash marks, rendered supersampled; returns the frame and the true rink → image homography."""
    G = look_at_rink_to_image(target, back_m=14.0, height_m=7.0, f_px=1500.0, wh=(W, H))
    return render_far_circle(G, circle=circle, spot=spot, hashes=hashes), G


def _inside(p: np.ndarray, m: float = 20.0) -> bool:
    return bool(m < p[0] < W - m and m < p[1] < H - m)


def _points(G: np.ndarray, extra: list[tuple[np.ndarray, str, float]] | None = None,
            n_feet: int = 2) -> LandmarkDetections:
    """The spot 3 px off, ``n_feet`` hash feet where the detector puts them (within 0.3 px), plus ``extra``."""
    rows: list[tuple[np.ndarray, str, float]] = [(_project(G, CENTRE) + np.array([3.0, -1.0]), "faceoff_spot", 0.9)]
    feet = [f for f in _feet() if _inside(_project(G, f.foot_xy))]
    for k, f in enumerate(feet[:n_feet]):
        rows.append((_project(G, f.foot_xy) + np.array([0.2, -0.2 * k]), "circle_point", 0.6))
    rows += extra or []
    return LandmarkDetections(np.array([r[0] for r in rows], np.float32), np.array([r[2] for r in rows], np.float32),
                              np.array([r[1] for r in rows]))


# --- geometry ----------------------------------------------------------------------------------


def test_rectify_maps_the_circles_image_to_the_unit_circle_and_its_centre_to_the_origin() -> None:
    _, G = _scene()
    th = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    uv, _ = ce._apply(G, np.column_stack([CENTRE[0] + R * np.cos(th), CENTRE[1] + R * np.sin(th)]))
    ell = cv2.fitEllipseDirect(uv.astype(np.float32))
    c = _project(G, CENTRE)
    assert float(np.hypot(*(np.array(ell[0]) - c))) > 2.0  # perspective: the ellipse's centre is not the circle's
    K = le.rectify(le.ellipse_conic(ell), c)
    assert K is not None
    q = np.column_stack([uv, np.ones(len(uv))]) @ K.T
    r = np.hypot(q[:, 0] / q[:, 2], q[:, 1] / q[:, 2])
    assert np.abs(r - 1.0).max() < 2e-3
    o = K @ np.array([c[0], c[1], 1.0])
    assert float(np.hypot(o[0] / o[2], o[1] / o[2])) < 1e-9
    # K ∘ G is a similarity about the centre (the rink circle's plane up to a rotation): angles are kept
    M = K @ G
    p = np.column_stack([CENTRE[0] + R * np.cos(th), CENTRE[1] + R * np.sin(th), np.ones(len(th))]) @ M.T
    ang = np.unwrap(np.arctan2(p[:, 1] / p[:, 2], p[:, 0] / p[:, 2]))
    d = np.abs(np.diff(ang))
    assert np.ptp(d) < 1e-3 * d.mean() + 1e-6
    assert le.rectify(le.ellipse_conic(ell), np.array([0.0, 0.0])) is None  # a point outside the ellipse


def test_local_homography_with_the_true_rotation_projects_the_circle_like_the_camera() -> None:
    _, G = _scene()
    th = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    uv, _ = ce._apply(G, np.column_stack([CENTRE[0] + R * np.cos(th), CENTRE[1] + R * np.sin(th)]))
    K = le.rectify(le.ellipse_conic(cv2.fitEllipseDirect(uv.astype(np.float32))), _project(G, CENTRE))
    assert K is not None
    # the rotation from one known point (the first extreme) read in the rectified frame
    e = _extremes()[0]
    q = K @ np.array([*_project(G, (CENTRE[0] + R * math.cos(e.angle_rad), CENTRE[1] + R * math.sin(e.angle_rad))), 1.0])
    phi = math.atan2(q[1] / q[2], q[0] / q[2])
    Gl = le.local_homography(K, e.angle_rad - phi, CENTRE, R)
    assert Gl is not None
    for f in _feet():
        a, b = _project(G, f.foot_xy), _project(Gl, f.foot_xy)
        # a reflection of the rectified frame maps the foot to a twin; the feet's set is the same
        others = [_project(Gl, g.foot_xy) for g in _feet()]
        assert min(float(np.hypot(*(a - o))) for o in others) < 0.2, (a, b)


@pytest.mark.parametrize("theta0", [0.3, -1.2, 2.5])
def test_rotation_from_points_recovers_the_rotation_from_two_feet_and_ignores_an_outlier(theta0: float) -> None:
    e = _extremes()[0]
    tmpl = np.array([*(x.angle_rad for x in _extremes()), *e.feet_rad])
    tol = np.full(3, math.radians(0.4))
    obs = np.array([tmpl[4] - theta0 + 0.001, tmpl[5] - theta0 - 0.001, 0.77])  # two feet + a stray peak
    th = le.rotation_from_points(obs, tmpl, tol)
    assert th is not None
    d = abs(float(le._wrap(np.array([th - theta0]))[0]))
    assert min(d, abs(math.pi - d)) < 2e-3


def test_rotation_from_points_refuses_ambiguous_votes() -> None:
    e = _extremes()[0]
    tmpl = np.array([*(x.angle_rad for x in _extremes()), *e.feet_rad])
    gap = abs(float(le._wrap(np.array([e.feet_rad[0] - math.pi / 2]))[0]))  # foot to its extreme: ~10.7°
    # two peaks one foot-to-extreme gap apart fit (foot, extreme) and (extreme, other foot) equally
    obs = np.array([0.5, 0.5 + gap])
    assert le.rotation_from_points(obs, tmpl, np.full(2, math.radians(0.4))) is None
    assert le.rotation_from_points(obs[:1], tmpl, np.full(1, math.radians(0.4))) is None  # one vote


# --- the step ----------------------------------------------------------------------------------


def test_without_a_fit_the_extremes_are_measured_on_the_arc_moved_and_added() -> None:
    img, G = _scene()
    ex = [e for e in _extremes() if _inside(ce._apply(G, np.array([[e.centre_xy[0] + R * math.cos(e.angle_rad),
                                                                     e.centre_xy[1] + R * math.sin(e.angle_rad)]]))[0][0])]
    assert len(ex) >= 2
    truth = [_project(G, (CENTRE[0] + R * math.cos(e.angle_rad), CENTRE[1] + R * math.sin(e.angle_rad))) for e in ex]
    # one extreme's detection 4-10 px along the arc
    th = ex[0].angle_rad + 4.0 / ce.circle_radius_px(G, ex[0])
    slid = _project(G, (CENTRE[0] + R * math.cos(th), CENTRE[1] + R * math.sin(th)))
    assert 4.0 < float(np.hypot(*(slid - truth[0]))) < 10.0
    pts = _points(G, [(slid, "circle_point", 0.5), (np.array([100.0, 600.0]), "goalpost", 0.7)])
    circles = le.local_circles(img, pts, NHL)
    assert len(circles) == 1 and circles[0].radius_px > 200
    out = le.refine_local_extremes(img, pts, None, NHL)
    for t in truth:
        assert float(np.hypot(*(out.uv - t).T).min()) < 1.0, t
    assert len(out) == len(pts) + len(ex) - 1  # the slid one moved, the others added
    assert float(np.hypot(*(out.uv - slid).T).min()) > 3.0
    assert "goalpost" in set(out.group)
    added = out.score == np.float32(le.LocalExtremeConfig().add_score)
    assert added.sum() == len(ex) - 1
    # add off: only the move
    out2 = le.refine_local_extremes(img, pts, None, NHL, le.LocalExtremeConfig(add=False))
    assert len(out2) == len(pts) and float(np.hypot(*(out2.uv - truth[0]).T).min()) < 1.0


def test_frames_with_a_fit_or_without_the_evidence_are_left_alone() -> None:
    img, G = _scene()
    pts = _points(G)
    same = le.refine_local_extremes(img, pts, np.linalg.inv(G), NHL)  # the check has a fit: not this step's
    assert same is pts
    acted = le.refine_local_extremes(img, pts, np.linalg.inv(G), NHL, le.LocalExtremeConfig(only_no_fit=False))
    assert len(acted) > len(pts)
    # no hash feet among the peaks: the rotation is unknown, nothing is added
    alone = _points(G, n_feet=0)
    assert len(le.refine_local_extremes(img, alone, None, NHL)) == len(alone)
    # no painted circle around the spot (a neutral-zone spot): nothing
    img2, _ = _scene(circle=False, hashes=False)
    assert len(le.refine_local_extremes(img2, pts, None, NHL)) == len(pts)
    # no spot disc: no centre, nothing
    img3, _ = _scene(spot=False)
    assert len(le.refine_local_extremes(img3, pts, None, NHL)) == len(pts)
    # a blank frame
    blank = np.full((H, W, 3), ICE, np.uint8)
    assert len(le.refine_local_extremes(blank, pts, None, NHL)) == len(pts)


def test_small_circles_are_left_alone() -> None:
    img, G = _scene()
    pts = _points(G)
    assert len(le.refine_local_extremes(img, pts, None, NHL, le.LocalExtremeConfig(min_radius_px=1000.0))) == len(pts)


# --- config and wiring -------------------------------------------------------------------------


@pytest.mark.parametrize("kw", [{"rays": 8}, {"search_share": 0.0}, {"min_points": 3}, {"max_size_ratio": 0.9},
                                {"min_side": 1.5}, {"add_score": 1.0}, {"min_rot_points": 0}, {"rot_tol_px": -1.0}])
def test_config_rejects_bad_values(kw: dict[str, Any]) -> None:
    with pytest.raises(InvalidArgumentError):
        le.LocalExtremeConfig(**kw)


def test_decode_option_is_opt_in_and_validated() -> None:
    cfg = LandmarkPointDecodeConfig()
    assert not cfg.local_extremes and cfg.local_extremes_options == ()
    cfg2 = LandmarkPointDecodeConfig(local_extremes=True, local_extremes_options={"min_rot_points": 3})  # type: ignore[arg-type]
    assert dict(cfg2.local_extremes_options) == {"min_rot_points": 3}
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(local_extremes_options={"no_such_field": 1})  # type: ignore[arg-type]
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(local_extremes_options={"rays": 2})  # type: ignore[arg-type]


def test_with_a_fit_the_step_acts_only_where_the_fit_disagrees_when_asked() -> None:
    img, G = _scene()
    pts = _points(G)
    cfg = le.LocalExtremeConfig(only_no_fit=False, fit_disagree_px=3.0)
    # a fit that agrees with the local homography: the fit's own extremes step has the circle
    assert len(le.refine_local_extremes(img, pts, np.linalg.inv(G), NHL, cfg)) == len(pts)
    # a fit 8 px off here: the circle is measured camera-free, the extremes land on the paint
    off = np.array([[1.0, 0.0, 8.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ G
    out = le.refine_local_extremes(img, pts, np.linalg.inv(off), NHL, cfg)
    assert len(out) > len(pts)
    for e in _extremes():
        t = _project(G, (CENTRE[0] + R * math.cos(e.angle_rad), CENTRE[1] + R * math.sin(e.angle_rad)))
        if _inside(t):
            assert float(np.hypot(*(out.uv - t).T).min()) < 1.0
