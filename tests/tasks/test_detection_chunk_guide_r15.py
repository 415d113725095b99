"""Round 15 (issue 3): the chunk guide (tasks/detection/chunk_guide.py): a chunk's no-fit frames
get the nearest fit carried through the registrations, and the camera-guided steps (the add rule
for weak peaks, the paint steps, the arc refit) run with it. Constructed cases with known answers:
exact homography chains, and perspective renders of a faceoff circle."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from far_circle import (
    CENTRE,
    H,
    W,
    _extremes,
    _feet,
    _project,
    render_far_circle,
)
from look_at import look_at_rink_to_image

from tasks.detection import chunk_guide as cg
from tasks.detection.landmark_point import LandmarkPointDecodeConfig
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL

#: the 0.9.0 paint steps (manifest decode), without the camera-free local extremes so that only
#: the camera-guided steps can place an extreme
DECODE = LandmarkPointDecodeConfig(
    circle_extremes=True, circle_extremes_options=(("large_max_move_px", 12.0), ("large_min_side", 0.15)),
    hash_feet=True, crease_apexes=True, spot_centres=True, local_extremes=False)
NO_REFIT = cg.ChunkGuideConfig(circle_refit=False)


# --- exact homography chains --------------------------------------------------------------------

def _pan(n: int) -> list[np.ndarray]:
    """Rink → image homographies of a camera following a target along the boards (n frames)."""
    return [look_at_rink_to_image((20.0 + 0.6 * i, 10.0 - 0.2 * i), back_m=30.0, height_m=12.0, f_px=2600.0, wh=(W, H))
            for i in range(n)]


def _chain(n: int, fits: set[int]) -> tuple[list[np.ndarray | None], list[np.ndarray | None], list[np.ndarray]]:
    G = _pan(n)
    true_H = [np.linalg.inv(g) / np.linalg.inv(g)[2, 2] for g in G]
    regs: list[np.ndarray | None] = [None] + [G[i] @ np.linalg.inv(G[i - 1]) for i in range(1, n)]
    fit: list[np.ndarray | None] = [true_H[i] if i in fits else None for i in range(n)]
    return fit, regs, true_H


def _same(a: np.ndarray | None, b: np.ndarray) -> bool:
    assert a is not None
    uv = np.array([[100.0, 400.0], [640.0, 360.0], [1200.0, 650.0]])
    pa = cv2.perspectiveTransform(uv[None], a)[0]
    pb = cv2.perspectiveTransform(uv[None], b)[0]
    return bool(np.abs(pa - pb).max() < 1e-6)


def test_fits_are_carried_both_ways_to_the_nearest_and_exactly() -> None:
    fit, regs, true_H = _chain(12, {0, 10})
    g = cg.carried_guides(fit, regs)
    assert g[0] == (None, 0) and g[10] == (None, 0)  # frames with their own fit: nothing carried
    for i, (age, _) in {3: (3, "fwd"), 8: (2, "bwd"), 11: (1, "fwd"), 5: (5, "tie: forward")}.items():
        assert g[i][1] == age
        assert _same(g[i][0], true_H[i])


def test_forward_only_and_max_age() -> None:
    fit, regs, true_H = _chain(12, {0, 10})
    f = cg.carried_guides(fit, regs, cg.ChunkGuideConfig(both_ways=False))
    assert f[8][1] == 8 and _same(f[8][0], true_H[8])
    assert f[11][1] == 1
    m = cg.carried_guides(fit, regs, cg.ChunkGuideConfig(max_age=2))
    assert m[3] == (None, 0)  # 3 from frame 0, 7 from frame 10
    assert m[2][1] == 2 and m[8][1] == 2 and _same(m[8][0], true_H[8])


def test_a_failed_registration_breaks_the_chain_in_both_directions() -> None:
    fit, regs, true_H = _chain(12, {0, 10})
    regs[4] = None  # image 3 → image 4 unknown
    g = cg.carried_guides(fit, regs)
    assert g[3][1] == 3 and _same(g[3][0], true_H[3])  # forward from 0 still reaches 3
    assert g[4][1] == 6 and _same(g[4][0], true_H[4])  # 4 only from 10, backward
    no_fit_at_all = cg.carried_guides([None] * 5, [None, *regs[1:5]])
    assert all(h is None for h, _ in no_fit_at_all)
    with pytest.raises(InvalidArgumentError):
        cg.carried_guides(fit, regs[:5])


# --- renders ------------------------------------------------------------------------------------


def _scene(spot: bool = False, paint: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A zoomed-in view of the right far circle (≈ 250–300 px radius), supersampled; the frame and
    the true rink → image homography."""
    G = look_at_rink_to_image((CENTRE[0] - 1.0, CENTRE[1] - 1.5), back_m=14.0, height_m=7.0, f_px=1500.0, wh=(W, H))
    return render_far_circle(G, circle=paint, spot=spot, hashes=paint), G


def _inside(p: np.ndarray, m: float = 20.0) -> bool:
    return bool(m < p[0] < W - m and m < p[1] < H - m)


def _pts(rows: list[tuple[np.ndarray, str, float]]) -> LandmarkDetections:
    if not rows:
        return LandmarkDetections.empty()
    return LandmarkDetections(np.array([r[0] for r in rows], np.float32), np.array([r[2] for r in rows], np.float32),
                              np.array([r[1] for r in rows]))


def _two_feet(G: np.ndarray) -> LandmarkDetections:
    feet = [f for f in _feet() if _inside(_project(G, f.foot_xy))][:2]
    return _pts([(_project(G, f.foot_xy) + np.array([0.2, -0.2]), "circle_point", 0.6) for f in feet])


def _visible_extremes(G: np.ndarray) -> list[np.ndarray]:
    out = []
    for e in _extremes():
        p = _project(G, (e.centre_xy[0] + e.radius_m * math.cos(e.angle_rad), e.centre_xy[1] + e.radius_m * math.sin(e.angle_rad)))
        if _inside(p, 40.0):
            out.append(p)
    return out


def _nearest(pts: LandmarkDetections, p: np.ndarray, group: str = "circle_point") -> float:
    m = np.asarray(pts.group) == group
    return float(np.hypot(*(pts.uv[m] - p).T).min()) if m.any() else float("inf")


def test_a_carried_guide_lets_the_paint_steps_measure_the_extremes_of_a_circle_without_its_spot() -> None:
    img, Gt = _scene(spot=False)
    Ht = np.linalg.inv(Gt)
    pts = _two_feet(Gt)
    vis = _visible_extremes(Gt)
    assert len(vis) >= 2
    assert all(_nearest(pts, p) > 8 for p in vis)  # the refiner has none of them
    out = cg.refine_with_guide(img, pts, None, Ht, NHL, DECODE, NO_REFIT)
    assert all(_nearest(out, p) < 1.0 for p in vis)
    assert cg.refine_with_guide(img, pts, None, None, NHL, DECODE, NO_REFIT) is pts  # no guide: unchanged


def test_weak_peaks_near_a_projection_become_points_and_others_do_not() -> None:
    img, Gt = _scene(spot=False, paint=False)  # blank ice: only the add rule can act
    Ht = np.linalg.inv(Gt)
    feet = [f for f in _feet() if _inside(_project(Gt, f.foot_xy))]
    assert len(feet) >= 3
    near = _project(Gt, feet[2].foot_xy) + np.array([1.0, -0.8])
    far = _project(Gt, feet[2].foot_xy) + np.array([9.0, 6.0])
    weak = _pts([(near, "circle_point", 0.2), (far, "circle_point", 0.25), (near + 0.5, "faceoff_spot", 0.3),
                 (near - 1.0, "circle_point", 0.05)])
    pts = _two_feet(Gt)
    out = cg.refine_with_guide(img, pts, weak, Ht, NHL, DECODE, NO_REFIT)
    assert len(out) == len(pts) + 1
    assert _nearest(out, near) < 1e-4 and _nearest(out, far) > 5
    assert "faceoff_spot" not in set(np.asarray(out.group))  # a peak of the wrong group is not added
    off = cg.refine_with_guide(img, pts, weak, Ht, NHL, DECODE, cg.ChunkGuideConfig(add_weak=False, circle_refit=False))
    assert len(off) == len(pts)


def test_no_paint_and_no_peaks_adds_nothing_a_projection_is_never_reported() -> None:
    img, Gt = _scene(spot=False, paint=False)
    pts = _two_feet(Gt)
    out = cg.refine_with_guide(img, pts, LandmarkDetections.empty(), np.linalg.inv(Gt), NHL, DECODE, cg.ChunkGuideConfig())
    assert len(out) == len(pts)
    assert np.allclose(np.sort(out.uv, axis=0), np.sort(pts.uv, axis=0))


def test_the_arc_refit_corrects_a_drifted_guide_with_the_spot_in_view() -> None:
    img, Gt = _scene(spot=True)
    vis = _visible_extremes(Gt)
    # a guide that drifted: the true camera shifted 5 px and turned slightly in the image
    c = np.array([[1.0, 0.0, -W / 2], [0.0, 1.0, -H / 2], [0.0, 0.0, 1.0]])
    D = np.array([[1.004, 0.002, 5.0], [-0.002, 1.004, -4.0], [0.0, 0.0, 1.0]])
    Gd = np.linalg.inv(c) @ D @ c @ Gt
    pts = _pts([(_project(Gt, CENTRE), "faceoff_spot", 0.9)])
    pts = LandmarkDetections(np.concatenate([pts.uv, _two_feet(Gt).uv]), np.concatenate([pts.score, _two_feet(Gt).score]),
                             np.concatenate([np.asarray(pts.group), np.asarray(_two_feet(Gt).group)]))
    refit = cg.refine_with_guide(img, pts, None, np.linalg.inv(Gd), NHL, DECODE,
                                 cg.ChunkGuideConfig(circle_refit_options={"min_fit_residual_px": 0.0}))
    assert all(_nearest(refit, p) < 1.0 for p in vis)


def test_guide_chunk_acts_only_on_no_fit_frames_with_an_image() -> None:
    img, Gt = _scene(spot=False)
    Ht = np.linalg.inv(Gt)
    pts = _two_feet(Gt)
    eye = np.eye(3)
    # frame 0 has the fit; frames 1 and 2 do not (the camera stands still: identity registrations);
    # frame 2 has no image (e.g. not decoded), so it is left alone
    out = cg.guide_chunk([img, img, None], [pts, pts, pts], [None, None, None], [Ht, None, None], [None, eye, eye],
                         NHL, DECODE, NO_REFIT)
    assert out[0] is pts and out[2] is pts
    assert all(_nearest(out[1], p) < 1.0 for p in _visible_extremes(Gt))
    with pytest.raises(InvalidArgumentError):
        cg.guide_chunk([img], [pts, pts], [None, None], [Ht, None], [None, eye], NHL, DECODE, NO_REFIT)


@pytest.mark.parametrize("bad", [{"max_age": 0}, {"min_score": 1.5}, {"add_px": 0.0}, {"merge_px": float("nan")},
                                 {"mosaic_min_inliers": 3}, {"mosaic_cluster_px": 0.0}, {"mosaic_min_frames": 0},
                                 {"circle_refit_options": {"no_such_field": 1}}])
def test_config_is_validated(bad: dict[str, object]) -> None:
    with pytest.raises((InvalidArgumentError, TypeError)):
        cg.ChunkGuideConfig(**bad)  # type: ignore[arg-type]


# --- the mosaic option: one camera for a chunk without any fit ------------------------------------

def _mosaic_chunk(n: int = 30, score: float = 0.9) -> tuple[list[LandmarkDetections], list[np.ndarray | None], list[np.ndarray]]:
    """A zoomed-in pan along the right far end zone (focal 4500 px): each frame shows 1–11 of the
    template landmarks, the chunk 12. Points are the exact projections; registrations exact."""
    from tasks.homography.identity import catalogue

    cat = catalogue(NHL)
    G = [look_at_rink_to_image((15.0 + 0.3 * i, 6.5), back_m=30.0, height_m=12.0, f_px=4500.0, wh=(W, H)) for i in range(n)]
    regs: list[np.ndarray | None] = [None] + [G[i] @ np.linalg.inv(G[i - 1]) for i in range(1, n)]
    pts = []
    for g in G:
        uv = cv2.perspectiveTransform(cat.xy[None].astype(np.float64), g)[0]
        idx = np.flatnonzero((uv[:, 0] > 10) & (uv[:, 0] < W - 10) & (uv[:, 1] > 10) & (uv[:, 1] < H - 10))
        pts.append(LandmarkDetections(uv[idx].astype(np.float32), np.full(len(idx), score, np.float32), np.asarray(cat.group_of)[idx]))
    return pts, regs, G


def test_to_reference_composes_the_registrations_exactly() -> None:
    _fit, regs, true_H = _chain(12, set())
    M = cg.to_reference(regs, 6)
    for k in (0, 5, 6, 11):
        assert _same(None if M[k] is None else true_H[6] @ M[k], true_H[k])  # image k → image 6 → rink
    regs[3] = None
    M = cg.to_reference(regs, 6)
    assert M[2] is None and M[3] is not None and M[11] is not None


def test_the_mosaic_of_a_chunk_without_any_fit_gives_its_camera() -> None:
    pts, regs, G = _mosaic_chunk()
    m = cg.mosaic_fit(pts, regs, (W, H), NHL, cg.ChunkGuideConfig(mosaic=True))
    assert m is not None
    ref, Hm = m
    assert ref == 15 and len(pts[ref]) < 12  # the reference frame alone shows fewer landmarks than the chunk
    assert _same(Hm, np.linalg.inv(G[ref]) / np.linalg.inv(G[ref])[2, 2])
    guides = cg.chunk_guides(pts, [None] * len(pts), regs, (W, H), NHL, cg.ChunkGuideConfig(mosaic=True))
    for k in (0, 15, 29):
        assert _same(guides[k][0], np.linalg.inv(G[k]))
    assert all(h is None for h, _ in cg.chunk_guides(pts, [None] * len(pts), regs, (W, H), NHL, cg.ChunkGuideConfig()))


def test_the_mosaic_needs_enough_strong_points_seen_in_enough_frames() -> None:
    pts, regs, _ = _mosaic_chunk(score=0.4)  # below mosaic_min_score
    assert cg.mosaic_fit(pts, regs, (W, H), NHL, cg.ChunkGuideConfig(mosaic=True)) is None
    pts, regs, _ = _mosaic_chunk()
    few = [p[np.flatnonzero(np.asarray(p.group) == "faceoff_spot")] for p in pts]  # one landmark in the whole chunk
    assert cg.mosaic_fit(few, regs, (W, H), NHL, cg.ChunkGuideConfig(mosaic=True)) is None
    broken: list[np.ndarray | None] = [None] * len(regs)  # no registration: each frame alone, too few clusters
    assert cg.mosaic_fit(pts, broken, (W, H), NHL, cg.ChunkGuideConfig(mosaic=True, mosaic_min_frames=2)) is None
