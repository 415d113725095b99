"""RinkNet: targets ↔ decoding, a training smoke run, model files and checksums."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tasks.detection.rinknet import (
    DecodeConfig,
    RinkNetDetector,
    RinkNetLandmarkDetector,
    decode_landmarks,
    decode_persons,
    load_torch_model,
)
from tasks.detection.rinknet_model import RinkNet, RinkNetConfig, encode_targets
from tasks.detection.training import (
    SampleCache,
    TrainConfig,
    augment,
    load_cache,
    save_cache,
    save_model,
    train,
)
from tasks.errors import InvalidArgumentError, ModelError

torch.set_num_threads(1)

BOXES = np.array([[100.0, 40.0, 130.0, 110.0], [300.0, 150.0, 322.0, 200.0]], np.float32)
CLASSES = np.array([1, 4])
POINTS = np.array([[50.3, 60.7], [401.2, 12.9]], np.float32)
GROUPS = np.array([1, 6])


def perfect_outputs(input_hw: tuple[int, int]) -> tuple[np.ndarray, ...]:
    t = encode_targets(BOXES, CLASSES, np.zeros(2, bool), POINTS, GROUPS, input_hw)
    ph = np.where(t["p_heat"] >= 1.0, 0.95, t["p_heat"] * 0.2).astype(np.float32)
    lh = np.where(t["l_heat"] >= 1.0, 0.9, t["l_heat"] * 0.2).astype(np.float32)
    ph = np.where(ph >= 0.95, ph, 0.0)  # peak mask as the graph applies it
    lh = np.where(lh >= 0.9, lh, 0.0)
    return ph, t["p_reg"], lh, t["l_reg"]


def test_decoding_perfect_head_outputs_returns_the_encoded_boxes_and_points() -> None:
    ph, pr, lh, lr = perfect_outputs((352, 640))
    cfg = DecodeConfig()
    dets = decode_persons(ph, pr, 1.0, 1.0, cfg)
    order = np.argsort(dets.xyxy[:, 0])
    np.testing.assert_allclose(dets.xyxy[order], BOXES, atol=1e-3)
    assert dets.names[order].tolist() == ["player_dark", "referee"]
    lms = decode_landmarks(lh, lr, 1.0, 1.0, cfg)
    order = np.argsort(lms.uv[:, 0])
    np.testing.assert_allclose(lms.uv[order], POINTS, atol=1e-3)
    assert lms.group[order].tolist() == ["blue_board", "faceoff_spot"]


def test_decoding_maps_back_to_the_original_resolution() -> None:
    # the network saw a 1280×704 frame resized by 0.5: boxes and (continuous) points scale by 2
    ph, pr, lh, lr = perfect_outputs((352, 640))
    dets = decode_persons(ph, pr, 0.5, 0.5, DecodeConfig())
    np.testing.assert_allclose(np.sort(dets.xyxy[:, 0]), np.sort(BOXES[:, 0] * 2), atol=1e-3)
    lms = decode_landmarks(lh, lr, 0.5, 0.5, DecodeConfig())
    np.testing.assert_allclose(np.sort(lms.uv[:, 0]), np.sort(POINTS[:, 0] * 2), atol=1e-3)


def test_ignored_boxes_zero_the_negative_weight_only_inside_them() -> None:
    t = encode_targets(BOXES, CLASSES, np.array([False, True]), POINTS, GROUPS, (352, 640))
    assert t["p_weight"][160 // 4 + 5, 300 // 4 + 2] == 0.0
    assert t["p_weight"][5, 5] == 1.0
    assert t["p_mask"].sum() == 1 and t["l_mask"].sum() == 2


def test_rinknet_outputs_have_the_documented_shapes() -> None:
    net = RinkNet(RinkNetConfig(input_w=128, input_h=64, widths=(8, 8, 8, 8), head=8)).eval()
    with torch.no_grad():
        p, lm = net(torch.zeros(2, 3, 64, 128))
    assert p.shape == (2, 5 + 4, 16, 32) and lm.shape == (2, 9 + 2, 16, 32)
    with pytest.raises(InvalidArgumentError, match="multiple of 32"):
        RinkNetConfig(input_w=100)


def tiny_cache(n: int = 3) -> SampleCache:
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 255, (n, 64, 128, 3), dtype=np.uint8)
    box = [np.array([[10, 10, 30, 50]], np.float32)] * n
    return SampleCache(
        imgs, box, [np.array([0])] * n, [np.array([False])] * n,
        [np.array([[60.0, 30.0]], np.float32)] * n, [np.array([2])] * n, [{"i": i} for i in range(n)],
    )


def test_augmentation_keeps_labels_inside_the_crop() -> None:
    cfg = TrainConfig(crop_w=64, crop_h=32)
    rng = np.random.default_rng(1)
    for _ in range(20):
        im, bx, _bc, bi, p, _pg = augment(tiny_cache().sample(0), cfg, rng)
        assert im.shape == (32, 64, 3) and im.dtype == np.uint8
        assert ((bx[:, [0, 2]] >= 0) & (bx[:, [0, 2]] <= 64)).all() and len(bi) == len(bx)
        assert ((p[:, 0] >= 0) & (p[:, 0] < 64)).all()


def test_two_training_steps_run_save_and_reload_with_checksums(tmp_path: Path) -> None:
    cache = tiny_cache()
    save_cache(cache, tmp_path / "c.npz")
    cache = load_cache(tmp_path / "c.npz")
    assert len(cache) == 3 and cache.info[2] == {"i": 2}
    net = RinkNet(RinkNetConfig(input_w=128, input_h=64, widths=(8, 8, 16, 16), head=8))
    cfg = TrainConfig(steps=2, batch_size=2, crop_w=64, crop_h=32, log_every=1, num_threads=1)
    net, log = train(cache, cfg, net=net)
    assert log["steps_done"] == 2 and np.isfinite(log["history"][-1]["hm_p"])
    manifest = save_model(net, tmp_path / "m", {"training": {"note": "smoke"}})
    assert set(manifest["sha256"]) == {"rinknet.safetensors", "rinknet.onnx"}
    frames = [np.zeros((72, 128, 3), np.uint8)]
    ort_det = RinkNetDetector(tmp_path / "m", decode=DecodeConfig(0.01, 0.01))
    torch_det = RinkNetDetector(tmp_path / "m", backend="torch")
    persons, lms = ort_det.detect_all(frames)
    assert len(persons) == 1 and len(lms) == 1
    batch, _ = ort_det.preprocess(frames)
    assert batch.shape == (1, 64, 128, 3)
    # one graph, two runtimes: regressions agree; heat agrees wherever both keep a peak (an
    # untrained net has near-ties that the 3×3 peak mask may break differently)
    o, t = ort_det.runner(batch), torch_det.runner(batch)
    for i in (1, 3):
        np.testing.assert_allclose(o[i], t[i], atol=1e-4)
    for i in (0, 2):
        both = (o[i] > 0) & (t[i] > 0)
        assert both.mean() > 0.05
        np.testing.assert_allclose(o[i][both], t[i][both], atol=1e-4)
    # a person and a landmark detector on the same frames share one forward pass
    calls = []
    inner = ort_det.runner

    def counting(batch: np.ndarray) -> tuple[np.ndarray, ...]:
        calls.append(len(batch))
        return inner(batch)

    ort_det.runner = counting
    lm_det = RinkNetLandmarkDetector(shared=ort_det)
    frames2 = [np.full((72, 128, 3), 90, np.uint8)]
    ort_det.detect(frames2)
    lm_det.detect(frames2)
    assert calls == [1]
    frames2[0][10:20] = 200  # different pixels: a new pass
    lm_det.detect([frames2[0].copy()])
    assert calls == [1, 1]
    # a second, half-size pass runs through the same ONNX graph (dynamic input size)
    multi = RinkNetDetector(tmp_path / "m", scales=(1.0, 0.5), decode=DecodeConfig(0.01, 0.01))
    persons2, lms2 = multi.detect_all([np.full((72, 128, 3), 60, np.uint8)])
    assert len(persons2) == 1 and len(lms2) == 1
    with pytest.raises(InvalidArgumentError, match="scales"):
        RinkNetDetector(tmp_path / "m", scales=(0.5,))
    # a tampered weight file fails the checksum
    w = tmp_path / "m" / "rinknet.safetensors"
    w.write_bytes(w.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(ModelError, match="sha256"):
        load_torch_model(tmp_path / "m")


def test_a_missing_or_broken_manifest_raises_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        RinkNetDetector(tmp_path)
    (tmp_path / "rinknet.json").write_text(json.dumps({"config": {}}))
    with pytest.raises(ModelError, match="sha256"):
        RinkNetDetector(tmp_path)


def test_merging_scales_trusts_each_pass_in_its_own_size_range() -> None:
    from tasks.detection.rinknet import _merge_scales
    from tasks.detection.types import Detections, LandmarkDetections

    # full pass (network input = 0.5 × original): a small box (40 px → 20 in) and a big one (200 → 100)
    full = Detections([[0, 0, 20, 40], [100, 0, 180, 200]], [0.9, 0.6], [0, 1])
    half = Detections([[10, 0, 30, 40], [102, 2, 182, 202]], [0.5, 0.8], [0, 1])
    lm_a = LandmarkDetections([[50.0, 50.0]], [0.9], ["centre_dot"])
    lm_b = LandmarkDetections([[51.0, 50.0], [300.0, 10.0]], [0.5, 0.7], ["centre_dot", "goalpost"])
    boxes, lms = _merge_scales([(full, lm_a, 0.5), (half, lm_b, 0.25)], 64.0, DecodeConfig())
    got = sorted(zip(boxes.xyxy[:, 0].tolist(), boxes.score.tolist(), strict=True))
    assert got == [(0.0, pytest.approx(0.9)), (102.0, pytest.approx(0.8))]
    assert sorted(lms.group.tolist()) == ["centre_dot", "goalpost"]  # the near-duplicate dot merged
