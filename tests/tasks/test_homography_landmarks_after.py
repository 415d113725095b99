"""The step after localisation (tasks/homography/landmarks_after.py, Round 8)."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.homography import localize_chunk
from tasks.homography.chunk import measure_chunk
from tasks.homography.draw import render_view
from tasks.homography.landmarks_after import (
    AfterLocalisationConfig,
    add_landmarks_after,
    after_chunk,
)
from tasks.homography.simulate import (
    DetectorNoise,
    camera_path,
    simulate_landmarks,
    visible_landmarks,
)
from tasks.rink import NHL
from tasks.synth.camera import Camera

W, H = 1280, 720


def _cam() -> Camera:
    return Camera(width_px=W, height_px=H, x_m=0.5, y_m=-28.0, z_m=10.0, pan_rad=0.15, tilt_rad=0.33, focal_px=1150.0)


def _L(uv: object, score: object, group: object) -> LandmarkDetections:
    return LandmarkDetections(np.asarray(uv, np.float32), np.asarray(score, np.float32), np.asarray(group, dtype=str))


def _truth(cam: Camera) -> LandmarkDetections:
    uv, _nm, gr, _ = visible_landmarks(cam, NHL, 4.0)
    return _L(uv, np.ones(len(uv)), gr)


def test_weak_peaks_confirmed_by_the_homography_become_points_and_others_do_not() -> None:
    cam = _cam()
    true = _truth(cam)
    assert len(true) > 10
    missing = np.arange(3)
    kept = true[np.arange(3, len(true))]
    other = next(g for g in np.unique(true.group) if g != true.group[0])
    weak = _L(
        np.concatenate([true.uv[missing] + np.array([0.8, -0.5]),          # three real, slightly off
                        true.uv[:1] + np.array([20.0, 0.0]),               # no landmark there
                        true.uv[:1],                             # right place, wrong group
                        true.uv[3:4] + np.array([1.0, 0.0])]),             # a landmark that already has a point
        np.array([0.2, 0.15, 0.12, 0.25, 0.25, 0.25]),
        np.concatenate([true.group[missing], true.group[:1], [other], true.group[3:4]]),
    )
    out = add_landmarks_after(kept, weak, cam.image_to_rink(), (W, H), NHL, AfterLocalisationConfig())
    assert len(out) == len(kept) + 3
    added = out[np.flatnonzero(out.score < 1.0)]
    assert sorted(added.score.tolist()) == pytest.approx([0.12, 0.15, 0.2])
    # a stricter score floor keeps the weaker peaks out; no homography: nothing changes
    assert len(add_landmarks_after(kept, weak, cam.image_to_rink(), (W, H), NHL, AfterLocalisationConfig(min_score=0.14))) == len(kept) + 2
    assert add_landmarks_after(kept, weak, None, (W, H)) is kept


def test_drop_removes_points_far_from_every_projection_only_when_allowed() -> None:
    cam = _cam()
    true = _truth(cam)
    bad = _L(np.concatenate([true.uv, true.uv[:1] + np.array([0.0, 15.0])]), np.ones(len(true) + 1),
                             np.concatenate([true.group, true.group[:1]]))
    cfg = AfterLocalisationConfig(drop_px=8.0)
    assert len(add_landmarks_after(bad, None, cam.image_to_rink(), (W, H), NHL, cfg)) == len(bad)
    assert len(add_landmarks_after(bad, None, cam.image_to_rink(), (W, H), NHL, cfg, allow_drop=True)) == len(true)
    with pytest.raises(InvalidArgumentError):
        AfterLocalisationConfig(min_score=0.0)


def test_the_carried_homography_confirms_weak_peaks_where_the_frame_alone_has_no_fit() -> None:
    w, h = 320, 180
    cams = [Camera(c.x_m, c.y_m, c.z_m, c.pan_rad, c.tilt_rad, c.focal_px * w / W, w, h)
            for c in camera_path("panning", 24, width_px=W, height_px=H, seed=2)]
    frames = [render_view(c.image_to_rink(), (w, h)) for c in cams]
    rng = np.random.default_rng(3)
    full = [simulate_landmarks(c, rng, DetectorNoise(sigma_px=0.1, n_false=0.0, miss_rate=0.0)) for c in cams]
    lms = list(full)
    weak: list[LandmarkDetections | None] = [LandmarkDetections.empty() for _ in cams]
    for i in range(6, 18):  # the middle frames see 2 landmarks confidently, the rest only weakly
        lms[i] = full[i][np.arange(min(2, len(full[i])))]
        rest = full[i][np.arange(2, len(full[i]))]
        weak[i] = LandmarkDetections(rest.uv, np.full(len(rest), 0.2), rest.group)
    loc = localize_chunk(frames, lms, NHL, image_wh=(w, h))
    assert all(m.H is None for m in loc.measured[6:18]) and all(p is not None for p in loc.prior[6:18])
    assert loc.prior[0] is None and loc.prior_age[7] == 2
    # measure_chunk on the same registrations reproduces the measurement
    again = measure_chunk(lms, loc.interframe, NHL, image_wh=(w, h))
    assert [m.H is None for m in again.measured] == [m.H is None for m in loc.measured]
    cfg = AfterLocalisationConfig(px=12.0)  # 3 px at 320 px wide
    out, same = after_chunk(lms, weak, loc, (w, h), NHL, cfg)
    assert same is loc
    gained = [len(o) - len(lm) for o, lm in zip(out, lms, strict=True)]
    assert sum(gained[6:18]) >= 0.8 * sum(len(wk) for wk in weak[6:18] if wk is not None) > 0
    assert sum(gained[:6]) == sum(gained[18:]) == 0
    # without carried homographies the middle frames have nothing to check weak peaks against
    out2, _ = after_chunk(lms, weak, loc, (w, h), NHL, AfterLocalisationConfig(px=12.0, use_carried=False))
    assert all(len(o) == len(lm) for o, lm in zip(out2, lms, strict=True))
    # with a refit the middle frames are measured again with the added points
    out3, loc3 = after_chunk(lms, weak, loc, (w, h), NHL, AfterLocalisationConfig(px=12.0, refit=True))
    assert sum(m.H is not None for m in loc3.measured[6:18]) >= 8
    assert len(out3) == len(lms)


def test_snap_moves_points_near_a_projection_onto_it_and_adds_snapped_weak_peaks() -> None:
    cam = _cam()
    true = _truth(cam)
    n = len(true)
    shift = np.zeros((n - 1, 2))
    shift[:5] = [5.0, -3.0]          # a few points 5.8 px off (motion blur)
    shift[5] = [20.0, 0.0]           # one far off: stays where it is
    pts = _L(true.uv[1:] + shift, np.ones(n - 1), true.group[1:])
    weak = _L(true.uv[:1] + np.array([4.0, 4.0]), [0.2], true.group[:1])  # the unpointed landmark, weakly
    cfg = AfterLocalisationConfig(snap_px=8.0)
    out = add_landmarks_after(pts, weak, cam.image_to_rink(), (W, H), NHL, cfg, allow_snap=True)
    assert len(out) == n
    d = np.hypot(*(out.uv[:, None, :] - true.uv[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    assert (d < 1e-3).sum() == n - 1 and np.isclose(d.max(), 20.0, atol=1e-3)
    # not allowed (a frame without a well-supported measurement): the plain step
    plain = add_landmarks_after(pts, weak, cam.image_to_rink(), (W, H), NHL, cfg, allow_snap=False)
    assert len(plain) == n - 1  # the weak peak is 5.7 px from its projection: beyond px


def test_backward_carry_gives_the_frames_before_the_first_measurement_a_homography() -> None:
    w, h = 320, 180
    cams = [Camera(c.x_m, c.y_m, c.z_m, c.pan_rad, c.tilt_rad, c.focal_px * w / W, w, h)
            for c in camera_path("panning", 16, width_px=W, height_px=H, seed=2)]
    frames = [render_view(c.image_to_rink(), (w, h)) for c in cams]
    rng = np.random.default_rng(3)
    lms = [simulate_landmarks(c, rng, DetectorNoise(sigma_px=0.1, n_false=0.0, miss_rate=0.0)) for c in cams]
    for i in range(6):
        lms[i] = lms[i][np.arange(min(2, len(lms[i])))]
    loc = localize_chunk(frames, lms, NHL, image_wh=(w, h))
    assert all(m.H is None for m in loc.measured[:6]) and loc.measured[6].H is not None
    from tasks.homography.landmarks_after import frame_homographies

    fwd = frame_homographies(loc, AfterLocalisationConfig(backward=False))
    both = frame_homographies(loc, AfterLocalisationConfig(backward=True))
    assert all(hh is None for hh, _, _ in fwd[:6]) and all(hh is not None for hh, _, _ in both[:6])
    probe = np.array([[160.0, 120.0], [60.0, 160.0]])
    from tasks.homography.measure import ground_error_m

    errs = [ground_error_m(np.asarray(both[i][0]), cams[i].image_to_rink(), probe).max() for i in range(6)]
    assert max(errs) < 0.3
