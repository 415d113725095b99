"""Detector registry, frame validation and post-processing."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.base import (
    get_detector,
    get_landmark_detector,
    landmark_detector_names,
    person_detector_names,
    validate_frames,
)
from tasks.detection.postprocess import (
    PostprocessConfig,
    box_iou,
    class_aware_nms,
    postprocess,
    remove_cross_class_duplicates,
)
from tasks.detection.types import DetectionError, Detections
from tasks.errors import InvalidArgumentError


def test_an_unknown_detector_name_lists_the_valid_ones() -> None:
    with pytest.raises(InvalidArgumentError, match="truth_replay") as exc:
        get_detector("yolo9000")
    assert "default" in str(exc.value) and "yolo9000" in str(exc.value)
    with pytest.raises(InvalidArgumentError, match="onnx_yolo"):
        get_landmark_detector("nope")


def test_registries_name_every_backend() -> None:
    assert {"default", "onnx_yolo", "truth_replay", "ultralytics", "rinknet_torch"} <= set(person_detector_names())
    assert {"default", "onnx_yolo", "truth_replay"} <= set(landmark_detector_names())


@pytest.mark.parametrize(
    ("frame", "message"),
    [
        (np.zeros((0, 10, 3), np.uint8), "empty"),
        (np.zeros((10, 10), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((10, 10, 4), np.uint8), r"got \(10, 10, 4\)"),
        (np.zeros((10, 10, 3), np.float32), "float32"),
        ("not an image", "numpy array"),
    ],
)
def test_malformed_frames_are_refused_with_the_frame_index_and_the_problem(frame: object, message: str) -> None:
    good = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(DetectionError, match=message) as exc:
        validate_frames([good, frame])
    assert "frame 1" in str(exc.value)


def test_a_single_frame_array_is_not_taken_for_a_batch() -> None:
    with pytest.raises(DetectionError, match="list"):
        validate_frames(np.zeros((8, 8, 3), np.uint8))  # type: ignore[arg-type]
    assert len(validate_frames(np.zeros((2, 8, 8, 3), np.uint8))) == 2  # type: ignore[arg-type]


def test_box_iou_matches_hand_computed_values() -> None:
    iou = box_iou([[0, 0, 10, 10]], [[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]])
    np.testing.assert_allclose(iou, [[1.0, 50 / 150, 0.0]])
    assert box_iou(np.zeros((0, 4)), [[0, 0, 1, 1]]).shape == (0, 1)


def test_class_aware_nms_suppresses_only_within_a_class() -> None:
    xyxy = [[0, 0, 10, 20], [1, 0, 11, 20], [0, 0, 10, 20]]
    keep = class_aware_nms(xyxy, [0.9, 0.8, 0.7], [0, 0, 1], iou_threshold=0.5)
    assert keep.tolist() == [0, 2]
    assert class_aware_nms(np.zeros((0, 4)), [], []).tolist() == []


def test_cross_class_duplicates_drop_the_lower_score_but_keep_overlapping_rivals() -> None:
    xyxy = np.array(
        [
            [100, 100, 130, 180],  # player_light, best
            [101, 101, 130, 181],  # same player boxed as player_dark (IoU ~0.95): duplicate
            [115, 100, 145, 180],  # a dark player half overlapping (IoU 0.33): kept
        ],
        np.float32,
    )
    keep = remove_cross_class_duplicates(xyxy, [0.9, 0.6, 0.8], [0, 1, 1], iou_threshold=0.85)
    assert sorted(keep.tolist()) == [0, 2]
    # the same two near-identical boxes in one class are NMS's business, not this step's
    assert sorted(remove_cross_class_duplicates(xyxy[:2], [0.9, 0.6], [0, 0]).tolist()) == [0, 1]


def test_postprocess_applies_threshold_nms_dedup_and_top_k_in_order() -> None:
    d = Detections(
        [[0, 0, 10, 20], [0.5, 0, 10.5, 20], [0, 0.2, 10, 20.2], [50, 50, 60, 70], [80, 80, 90, 99]],
        [0.9, 0.85, 0.7, 0.1, 0.6],
        [0, 0, 1, 2, 4],
    )
    out = postprocess(d, PostprocessConfig(score_threshold=0.3, nms_iou=0.5, cross_class_iou=0.85))
    assert out.score.tolist() == pytest.approx([0.9, 0.6])
    assert out.names.tolist() == ["player_light", "referee"]
    top1 = postprocess(d, PostprocessConfig(score_threshold=0.3, max_detections=1))
    assert len(top1) == 1
    assert len(postprocess(Detections.empty())) == 0


def test_postprocess_config_refuses_out_of_range_thresholds() -> None:
    with pytest.raises(InvalidArgumentError, match="nms_iou"):
        PostprocessConfig(nms_iou=1.5)
