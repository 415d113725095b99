"""ONNX YOLO backend: a tiny graph built here emits a known YOLO output layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from tasks.detection.base import get_detector, get_landmark_detector
from tasks.detection.onnx_yolo import ClassMapping, decode_yolo, letterbox, load_mapping
from tasks.errors import InvalidArgumentError, ModelError

PLAYER_NAMES = ["Goalie_Dark", "Goalie_Light", "Player_Dark", "Player_Light", "Referee"]


def constant_yolo_model(path: Path, output: npt.NDArray[np.float32], size: int = 640) -> Path:
    """An ONNX model whose output is ``output`` (+ 0 × sum of the input image)."""
    const = numpy_helper.from_array(output.astype(np.float32), "raw")
    nodes = [
        helper.make_node("ReduceSum", ["images"], ["s"], keepdims=0),
        helper.make_node("Mul", ["s", "zero"], ["z"]),
        helper.make_node("Add", ["raw", "z"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "yolo_stub",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))],
        initializer=[const, numpy_helper.from_array(np.array(0.0, np.float32), "zero")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def to_input(box_xyxy: tuple[float, float, float, float], r: float = 0.5, pad_y: float = 140.0) -> list[float]:
    """Original-frame box (1280×720) → letterboxed (640×640) cx, cy, w, h."""
    x1, y1, x2, y2 = box_xyxy
    return [(x1 + x2) / 2 * r, (y1 + y2) / 2 * r + pad_y, (x2 - x1) * r, (y2 - y1) * r]


# rows: (box in original pixels, model class, score)
CANDIDATES = [
    ((100.0, 200.0, 160.0, 320.0), 2, 0.90),  # Player_Dark
    ((102.0, 202.0, 162.0, 322.0), 2, 0.70),  # same-class duplicate → NMS
    ((101.0, 200.0, 161.0, 321.0), 3, 0.60),  # cross-class duplicate (IoU > 0.85) → dropped
    ((130.0, 200.0, 190.0, 320.0), 3, 0.80),  # overlapping light player (IoU 0.33) → kept
    ((600.0, 300.0, 640.0, 400.0), 4, 0.85),  # referee
    ((900.0, 300.0, 940.0, 400.0), 0, 0.10),  # below threshold
]
EXPECTED = {  # (class, score) → original box
    ("player_dark", 0.90): (100.0, 200.0, 160.0, 320.0),
    ("player_light", 0.80): (130.0, 200.0, 190.0, 320.0),
    ("referee", 0.85): (600.0, 300.0, 640.0, 400.0),
}


def yolov8_output(nc: int = 5, n: int = 50) -> npt.NDArray[np.float32]:
    out = np.zeros((1, 4 + nc, n), np.float32)
    for j, (box, c, s) in enumerate(CANDIDATES):
        out[0, :4, j] = to_input(box)
        out[0, 4 + c, j] = s
    out[0, :4, len(CANDIDATES) :] = [[320], [320], [10], [10]]  # zero-score filler
    return out


def yolov5_output(nc: int = 5, n: int = 50) -> npt.NDArray[np.float32]:
    out = np.zeros((1, n, 5 + nc), np.float32)
    for j, (box, c, s) in enumerate(CANDIDATES):
        out[0, j, :4] = to_input(box)
        out[0, j, 4] = 1.0 if s > 0.5 else 0.5  # objectness × class score = s
        out[0, j, 5 + c] = s / out[0, j, 4]
    return out


def check_expected(dets: object) -> None:
    from tasks.detection.types import Detections

    assert isinstance(dets, Detections)
    got = {(n, round(float(s), 2)): tuple(b) for n, s, b in zip(dets.names, dets.score, dets.xyxy.tolist(), strict=True)}
    assert set(got) == set(EXPECTED)
    for k, box in EXPECTED.items():
        np.testing.assert_allclose(got[k], box, atol=0.01)


@pytest.mark.parametrize("layout_output", [yolov8_output, yolov5_output], ids=["yolov8", "yolov5"])
def test_yolo_output_is_decoded_unletterboxed_mapped_and_deduplicated(tmp_path: Path, layout_output: object) -> None:
    assert callable(layout_output)
    path = constant_yolo_model(tmp_path / "m.onnx", layout_output())
    det = get_detector("onnx_yolo", weights=path, mapping="published_players")
    frame = np.zeros((720, 1280, 3), np.uint8)
    out = det.detect([frame, frame])
    assert len(out) == 2
    check_expected(out[0])


def test_decode_refuses_a_shape_that_fits_no_layout() -> None:
    with pytest.raises(ModelError, match="expected"):
        decode_yolo(np.zeros((1, 7, 100), np.float32), nc=5, layout="yolov8")
    with pytest.raises(ModelError, match="cannot tell"):
        decode_yolo(np.zeros((1, 9, 10), np.float32), nc=5, layout="auto")


def test_letterbox_keeps_the_aspect_ratio_and_reports_scale_and_padding() -> None:
    x, r, (px, py) = letterbox(np.full((720, 1280, 3), 200, np.uint8), (640, 640))
    assert x.shape == (1, 3, 640, 640) and x.dtype == np.float32
    assert r == 0.5 and px == 0 and py == 140
    assert x[0, 0, 139, 0] == pytest.approx(114 / 255) and x[0, 0, 140, 0] == pytest.approx(200 / 255)


def test_landmark_model_boxes_become_group_points(tmp_path: Path) -> None:
    nc = 8
    out = np.zeros((1, 4 + nc, 20), np.float32)
    # a blue-line/boards landmark boxed 12×12 around (640.5, 300.5) of the original
    out[0, :4, 0] = [640.5 * 0.5, 300.5 * 0.5 + 140, 6, 6]
    out[0, 4 + 1, 0] = 0.9
    path = constant_yolo_model(tmp_path / "lm.onnx", out)
    det = get_landmark_detector("onnx_yolo", weights=path)
    lm = det.detect([np.zeros((720, 1280, 3), np.uint8)])[0]
    assert lm.group.tolist() == ["blue_board"]
    np.testing.assert_allclose(lm.uv[0], [640.5, 300.5], atol=0.01)


def test_a_corrupt_weights_file_raises_model_error(tmp_path: Path) -> None:
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(b"\x08\x01garbage-not-a-protobuf" * 10)
    with pytest.raises(ModelError, match=r"broken\.onnx"):
        get_detector("onnx_yolo", weights=bad)
    with pytest.raises(ModelError, match="not found"):
        get_detector("onnx_yolo", weights=tmp_path / "missing.onnx")


def test_shipped_mappings_load_and_a_bad_target_is_named() -> None:
    players = load_mapping("published_players")
    assert players.kind == "persons" and list(players.names) == PLAYER_NAMES
    assert players.target_ids().tolist() == [3, 2, 1, 0, 4]
    lms = load_mapping("published_landmarks8")
    assert lms.kind == "landmarks" and len(lms.names) == 8
    with pytest.raises(InvalidArgumentError, match="linesman"):
        ClassMapping.from_dict({"kind": "persons", "names": ["a"], "map": {"a": "linesman"}})
    with pytest.raises(InvalidArgumentError, match="published_players"):
        load_mapping("no_such_mapping")


def test_the_person_detector_refuses_a_landmark_mapping(tmp_path: Path) -> None:
    path = constant_yolo_model(tmp_path / "m.onnx", np.zeros((1, 12, 5), np.float32))
    with pytest.raises(InvalidArgumentError, match="persons"):
        get_detector("onnx_yolo", weights=path, mapping="published_landmarks8")


def test_the_ultralytics_backend_reports_a_missing_file_before_importing() -> None:
    with pytest.raises(ModelError, match="not found"):
        get_detector("ultralytics", weights="/nonexistent/best.pt")
