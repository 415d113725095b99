"""The online tracker on constructed sequences: identities, bad input, rink-space gating."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError
from tasks.synth.camera import Camera, apply_homography
from tasks.tracking import RinkTracker, TrackerConfig, TrackingInputError, TrackState, get_config

CAM = Camera(0.0, -23.0, 9.0, 0.0, 0.36, 900.0, 640, 360)
H_IMG_TO_RINK = CAM.image_to_rink()
H_RINK_TO_IMG = CAM.rink_to_image()


def _box_at(x_m: float, y_m: float, cam: Camera = CAM, height_m: float = 1.6) -> list[float]:
    foot, _ = cam.project([[x_m, y_m, 0.0]])
    head, _ = cam.project([[x_m, y_m, height_m]])
    h = foot[0, 1] - head[0, 1]
    return [foot[0, 0] - 0.21 * h, head[0, 1], foot[0, 0] + 0.21 * h, foot[0, 1]]


def _dets(boxes: list[list[float]], names: list[str] | None = None, score: float = 0.9) -> Detections:
    if not boxes:
        return Detections.empty()
    return Detections.from_names(np.array(boxes), [score] * len(boxes), names or ["player_light"] * len(boxes))


def test_two_skaters_keep_their_ids_and_are_confirmed_after_n_init_frames() -> None:
    tr = RinkTracker(30.0, TrackerConfig(n_init=3))
    for f in range(30):
        ids = tr.update(_dets([_box_at(-5 + 0.2 * f, 0.0), _box_at(5 - 0.1 * f, 5.0)]), None, H_IMG_TO_RINK)
        if f < 2:
            assert (ids == -1).all()
    assert ids.tolist() == [1, 2]
    assert [t.state for t in tr.tracks] == [TrackState.CONFIRMED] * 2
    # the rink filter learnt the skating velocity (6 m/s, −3 m/s along x)
    assert np.allclose(tr.track(1).rink_kf.velocity, [6.0, 0.0], atol=0.5)  # type: ignore[union-attr]
    assert np.allclose(tr.track(2).rink_kf.velocity, [-3.0, 0.0], atol=0.5)  # type: ignore[union-attr]


def test_bad_frames_are_survived_and_counted() -> None:
    tr = RinkTracker(30.0, TrackerConfig(n_init=1))
    box = _box_at(0, 0)
    tr.update(_dets([box]), None, H_IMG_TO_RINK)
    tr.update(Detections.empty(), None, H_IMG_TO_RINK)  # nobody detected
    nan_box = [np.nan, 1.0, 2.0, 3.0]
    ids = tr.update(_dets([nan_box, box, [5, 5, 5, 9]]), None, None)  # NaN, good, zero-width; no H
    assert ids.tolist() == [-1, 1, -1]
    ids = tr.update(_dets([box]), None, np.full((3, 3), np.nan))  # NaN homography = none
    assert ids.tolist() == [1]
    c = tr.counters
    assert c["frames"] == 4
    assert c["frames_without_detections"] == 1
    assert c["invalid_boxes"] == 2
    assert c["frames_without_homography"] == 2
    assert c["tracks_recovered"] == 1


def test_reset_forgets_tracks_and_restarts_ids() -> None:
    tr = RinkTracker(30.0, TrackerConfig(n_init=1))
    tr.update(_dets([_box_at(0, 0)]), None, H_IMG_TO_RINK)
    tr.update(_dets([_box_at(0, 0), _box_at(10, 0)]), None, H_IMG_TO_RINK)
    tr.reset()
    assert tr.tracks == [] and tr.counters["frames"] == 0
    assert tr.update(_dets([_box_at(5, 5)]), None, H_IMG_TO_RINK).tolist() == [1]


def test_a_track_lost_behind_an_occluder_is_recovered_with_its_id() -> None:
    tr = RinkTracker(30.0, TrackerConfig(n_init=2))
    for f in range(40):
        x = -6 + 0.15 * f  # 4.5 m/s
        boxes = [] if 15 <= f < 30 else [_box_at(x, 2.0)]  # hidden for half a second
        ids = tr.update(_dets(boxes), None, H_IMG_TO_RINK)
    assert ids.tolist() == [1]
    assert tr.counters["tracks_started"] == 1


def test_lost_tracks_are_removed_after_max_lost() -> None:
    tr = RinkTracker(10.0, TrackerConfig(n_init=1, max_lost_s=0.5))
    tr.update(_dets([_box_at(0, 0)]), None, H_IMG_TO_RINK)
    for _ in range(5):
        tr.update(Detections.empty(), None, H_IMG_TO_RINK)
    assert tr.tracks[0].state == TrackState.LOST
    tr.update(Detections.empty(), None, H_IMG_TO_RINK)
    assert tr.tracks == []


def _crossing(space: str) -> list[list[int]]:
    """Two look-alike skaters pass at different depths (1.6 m apart on the ice) while the camera
    pans fast; returns the ids per frame (near, far)."""
    tr = RinkTracker(30.0, TrackerConfig(space=space, n_init=1, alpha=0.0))
    out = []
    for f in range(60):
        pan = 0.012 * f
        cam = Camera(0.0, -23.0, 9.0, pan, 0.36, 900.0, 640, 360)
        near = (-4 + 0.25 * f, -1.2)
        far = (5 - 0.25 * f, 0.4)
        dets = _dets([_box_at(*near, cam=cam), _box_at(*far, cam=cam)])
        out.append(tr.update(dets, None, cam.image_to_rink()).tolist())
    return out


def test_rink_space_motion_keeps_identities_through_a_panning_crossing() -> None:
    ids = _crossing("rink")
    assert all(row == [1, 2] for row in ids)


def test_the_same_crossing_breaks_identities_when_motion_is_modelled_in_pixels() -> None:
    ids = _crossing("pixel")
    assert ids[0] == [1, 2]
    assert any(row != [1, 2] for row in ids)


def test_team_classes_keep_crossing_players_of_different_teams_apart() -> None:
    tr = RinkTracker(30.0, TrackerConfig(n_init=1, space="pixel", motion_weight=0.0, gate_chi2=1e6))
    for f in range(30):
        a = _box_at(-3 + 0.2 * f, 0.0)
        b = _box_at(3 - 0.2 * f, 0.0)  # exactly the same depth: boxes overlap fully at f=15
        ids = tr.update(_dets([a, b], ["player_light", "player_dark"]), None, None)
        assert ids.tolist() == [1, 2]


def test_low_score_boxes_extend_tracks_but_do_not_start_them() -> None:
    tr = RinkTracker(30.0, TrackerConfig(n_init=1))
    tr.update(_dets([_box_at(0, 0)]), None, H_IMG_TO_RINK)
    ids = tr.update(_dets([_box_at(0.1, 0), _box_at(8, 3)], score=0.3), None, H_IMG_TO_RINK)
    assert ids.tolist() == [1, -1]
    assert len(tr.tracks) == 1


def test_features_misaligned_with_detections_raise_naming_the_shapes() -> None:
    tr = RinkTracker(30.0)
    with pytest.raises(TrackingInputError, match=r"features.*\(2, D\).*\(1, 64\)"):
        tr.update(_dets([_box_at(0, 0), _box_at(3, 0)]), np.zeros((1, 64), np.float32), None)


def test_invalid_configs_and_presets_name_the_value_and_the_choices() -> None:
    with pytest.raises(InvalidArgumentError, match=r"alpha=1\.5"):
        TrackerConfig(alpha=1.5)
    with pytest.raises(InvalidArgumentError, match=r"space=.world.*rink, pixel"):
        TrackerConfig(space="world")
    with pytest.raises(InvalidArgumentError, match=r"nope.*ours"):
        get_config("nope")
    with pytest.raises(TrackingInputError, match="fps"):
        RinkTracker(0.0)


def test_rink_positions_of_the_inputs_are_what_the_camera_saw() -> None:
    # sanity of the helpers above: a box's bottom centre maps back to its rink point
    box = _box_at(3.0, 4.0)
    foot = [[(box[0] + box[2]) / 2, box[3]]]
    assert np.allclose(apply_homography(H_IMG_TO_RINK, foot), [[3.0, 4.0]], atol=1e-6)
    assert np.allclose(apply_homography(H_RINK_TO_IMG, [[3.0, 4.0]]), foot, atol=1e-6)
