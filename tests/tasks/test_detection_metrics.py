"""Detection metrics against hand-checkable cases."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.metrics import (
    GroundTruthBoxes,
    evaluate_boxes,
    landmark_scores,
    match_landmarks,
)
from tasks.detection.types import DetectionError, Detections, LandmarkDetections


def gt(boxes: list[list[float]], classes: list[int], ignore: list[bool] | None = None) -> GroundTruthBoxes:
    return GroundTruthBoxes(Detections(boxes, np.ones(len(boxes)), classes), np.asarray(ignore or [False] * len(boxes)))


def test_perfect_predictions_score_one_and_ignored_truth_is_not_a_miss() -> None:
    t = gt([[0, 0, 10, 20], [50, 50, 60, 80], [100, 100, 110, 120]], [0, 1, 4], [False, False, True])
    p = Detections([[0, 0, 10, 20], [50, 50, 60, 80]], [0.9, 0.8], [0, 1])
    r = evaluate_boxes([p], [t])
    assert r["all"]["map50"] == pytest.approx(1.0) and r["all"]["recall"] == pytest.approx(1.0)
    assert r["all"]["n_true"] == 2 and "referee" not in r


def test_a_wrong_class_is_a_miss_unless_classes_are_merged() -> None:
    t = gt([[0, 0, 10, 20], [50, 50, 60, 80]], [0, 0])
    p = Detections([[0, 0, 10, 20], [50, 50, 60, 80]], [0.9, 0.8], [0, 1])
    by_class = evaluate_boxes([p], [t])
    assert by_class["player_light"]["recall"] == pytest.approx(0.5)
    merged = evaluate_boxes([p], [t], class_agnostic=True)
    assert merged["all"]["map50"] == pytest.approx(1.0)


def test_a_loose_box_counts_at_iou_half_but_lowers_the_strict_map() -> None:
    t = gt([[0, 0, 10, 20]], [2])
    p = Detections([[0, 0, 10, 14]], [0.9], [2])  # IoU 0.7
    r = evaluate_boxes([p], [t])["goalie_light"]
    assert r["map50"] == pytest.approx(1.0) and r["map50_95"] == pytest.approx(0.5, abs=0.01)


def test_no_predictions_give_zero_and_mismatched_lengths_are_refused() -> None:
    t = gt([[0, 0, 10, 20]], [0])
    assert evaluate_boxes([Detections.empty()], [t])["all"]["recall"] == 0.0
    with pytest.raises(DetectionError, match="1 prediction frames vs 2"):
        evaluate_boxes([Detections.empty()], [t, t])


def test_landmarks_match_one_to_one_within_the_tolerance_and_by_group() -> None:
    pred = LandmarkDetections([[10, 10], [10.5, 10], [50, 50], [100, 100]], [0.9, 0.8, 0.9, 0.5],
                              ["centre_dot", "centre_dot", "goalpost", "goalpost"])
    err, n_fp = match_landmarks(pred, [[11, 10], [52, 50], [200, 200]], ["centre_dot", "faceoff_spot", "goalpost"], 3.0)
    assert err[0] == pytest.approx(0.5) and np.isinf(err[1]) and np.isinf(err[2])
    assert n_fp == 3  # the second centre dot, the goalpost at 50 (wrong group nearby) and the one at 100
    s = landmark_scores([pred], [([[11, 10], [52, 50]], ["centre_dot", "faceoff_spot"])], tol_px=3.0)
    assert s["recall"] == pytest.approx(0.5) and s["precision"] == pytest.approx(0.25)
    assert s["median_err_px"] == pytest.approx(0.5)
