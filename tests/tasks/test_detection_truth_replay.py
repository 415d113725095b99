"""truth_replay: exact truth by default, seeded noise, frame counting across calls."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import pytest

from tasks.detection.base import get_detector, get_landmark_detector
from tasks.detection.truth_replay import ReplayNoise, class_name_of
from tasks.detection.types import DetectionError
from tasks.errors import InvalidArgumentError


@dataclass(frozen=True)
class FakeTruth:
    """The columns of CONTRACTS §1 that the replay reads."""

    objects: pd.DataFrame
    landmarks: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=lambda: {"n_frames": 3})


def fake_truth() -> FakeTruth:
    objects = pd.DataFrame(
        {
            "frame": [0, 0, 0, 1],
            "role": ["player", "goalie", "referee", "player"],
            "team": ["light", "dark", "none", "dark"],
            "x1": [10.0, 100.0, 200.0, 12.0],
            "y1": [20.0, 30.0, 40.0, 22.0],
            "x2": [30.0, 130.0, 220.0, 32.0],
            "y2": [80.0, 100.0, 90.0, 82.0],
            "visibility": [1.0, 0.2, 0.9, 1.0],
        }
    )
    landmarks = pd.DataFrame(
        {
            "frame": [0, 0, 1],
            "name": ["centre_dot", "red_board_far", "centre_dot"],
            "group": ["centre_dot", "red_board", "centre_dot"],
            "u_px": [160.0, 150.0, 161.0],
            "v_px": [90.0, 10.0, 91.0],
            "is_visible": [True, False, True],
        }
    )
    return FakeTruth(objects, landmarks)


FRAME = np.zeros((180, 320, 3), np.uint8)


def test_without_noise_the_replay_returns_the_truth_frame_by_frame() -> None:
    det = get_detector("truth_replay", truth=fake_truth())
    f0, f1 = det.detect([FRAME, FRAME])
    assert f0.names.tolist() == ["player_light", "goalie_dark", "referee"]
    np.testing.assert_allclose(f0.xyxy[0], [10, 20, 30, 80])
    assert f1.names.tolist() == ["player_dark"]
    assert (f0.score >= 0.7).all()
    (f2,) = det.detect([FRAME])  # the counter carries across calls
    assert len(f2) == 0
    with pytest.raises(DetectionError, match="frame 3"):
        det.detect([FRAME])


def test_landmark_replay_keeps_only_visible_points_and_hides_names_by_default() -> None:
    det = get_landmark_detector("truth_replay", truth=fake_truth())
    (lm0,) = det.detect([FRAME])
    assert lm0.group.tolist() == ["centre_dot"] and lm0.name.tolist() == [""]
    named = get_landmark_detector("truth_replay", truth=fake_truth(), with_names=True)
    assert named.detect([FRAME])[0].name.tolist() == ["centre_dot"]


def test_noise_is_seeded_per_frame_so_batching_does_not_change_it() -> None:
    noise = ReplayNoise(box_jitter_px=2.0, false_positives=3.0, landmark_noise_px=1.5)
    a = get_detector("truth_replay", truth=fake_truth(), noise=noise, seed=7)
    both = a.detect([FRAME, FRAME])
    b = get_detector("truth_replay", truth=fake_truth(), noise=noise, seed=7)
    one_by_one = b.detect([FRAME]) + b.detect([FRAME])
    for x, y in zip(both, one_by_one, strict=True):
        np.testing.assert_array_equal(x.xyxy, y.xyxy)
    assert not np.allclose(both[0].xyxy[:3], fake_truth().objects[["x1", "y1", "x2", "y2"]].to_numpy()[:3])
    assert ((both[0].xyxy[:, [0, 2]] >= 0) & (both[0].xyxy[:, [0, 2]] <= 320)).all()


def test_miss_rate_and_visibility_filter_drop_boxes() -> None:
    det = get_detector("truth_replay", truth=fake_truth(), noise=ReplayNoise(min_visibility=0.5))
    assert det.detect([FRAME])[0].names.tolist() == ["player_light", "referee"]
    gone = get_detector("truth_replay", truth=fake_truth(), noise=ReplayNoise(miss_rate=1.0))
    assert len(gone.detect([FRAME])[0]) == 0
    seek = get_detector("truth_replay", truth=fake_truth())
    seek.reset(1)
    assert seek.detect([FRAME])[0].names.tolist() == ["player_dark"]


def test_bad_noise_settings_and_role_team_pairs_are_named() -> None:
    with pytest.raises(InvalidArgumentError, match="miss_rate"):
        ReplayNoise(miss_rate=2.0)
    with pytest.raises(InvalidArgumentError, match="coach"):
        class_name_of("coach", "light")
