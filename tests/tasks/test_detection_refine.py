"""The second-stage person refiner: crop geometry, decoding, model files, training, and the
shipped weights' effect on a rendered clip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tasks.detection.refine import (
    RefineConfig,
    Refiner,
    apply_deltas,
    apply_refinement,
    box_deltas,
    crop_regions,
    extract_crops,
)
from tasks.detection.types import PERSON_CLASSES, DetectionError, Detections
from tasks.errors import InvalidArgumentError, ModelError

BG = len(PERSON_CLASSES)


def test_crop_regions_expand_each_box_by_the_margin_and_round_outwards() -> None:
    r = crop_regions([[10.5, 20.0, 30.5, 60.0]], margin=0.25)
    # w 20 → 5 px each side, h 40 → 10 px each side
    np.testing.assert_array_equal(r, [[5, 10, 36, 70]])
    assert crop_regions(np.zeros((0, 4)), 0.2).shape == (0, 4)
    with pytest.raises(DetectionError, match="finite"):
        crop_regions([[0, 0, np.nan, 5]], 0.2)


def test_a_crop_at_the_frame_corner_is_black_outside_the_image_and_exact_inside() -> None:
    frame = np.full((40, 60, 3), 200, np.uint8)
    frame[:, :, 1] = np.arange(60, dtype=np.uint8)[None, :]  # green = column index
    # region (-10, -20) … (10, 20): the left half and the top half lie outside the image
    crops = extract_crops(frame, np.array([[-10, -20, 10, 20]]), (20, 40))
    assert crops.shape == (1, 40, 20, 3) and crops.dtype == np.uint8
    c = crops[0]
    assert (c[:20] == 0).all() and (c[:, :10] == 0).all()
    np.testing.assert_array_equal(c[20:, 10:, 0], 200)
    np.testing.assert_array_equal(c[25, 10:, 1], np.arange(10))  # 1:1 scale: columns map exactly
    # a region wholly outside the image is all black; a shrinking crop keeps the content
    assert (extract_crops(frame, np.array([[100, 100, 120, 140]]), (20, 40)) == 0).all()
    small = extract_crops(frame, np.array([[0, 0, 60, 40]]), (30, 20))[0]
    assert small.shape == (20, 30, 3) and abs(int(small[10, 15, 1]) - 30) <= 1


def test_crops_reject_frames_that_are_not_bgr_uint8_and_empty_regions() -> None:
    with pytest.raises(DetectionError, match=r"\(H, W, 3\) uint8"):
        extract_crops(np.zeros((10, 10), np.uint8), np.array([[0, 0, 5, 5]]), (16, 32))
    with pytest.raises(DetectionError, match=r"\(H, W, 3\) uint8"):
        extract_crops(np.zeros((10, 10, 3), np.float32), np.array([[0, 0, 5, 5]]), (16, 32))
    with pytest.raises(DetectionError, match="empty region"):
        extract_crops(np.zeros((10, 10, 3), np.uint8), np.array([[5, 5, 5, 9]]), (16, 32))


def test_edge_deltas_are_the_inverse_of_applying_them() -> None:
    det = np.array([[10, 20, 30, 80], [0, 0, 5, 10]], np.float32)
    true = np.array([[12, 18, 29, 85], [-1, 2, 6, 10]], np.float32)
    d = box_deltas(det, true)
    np.testing.assert_allclose(d[0], [2 / 20, -2 / 60, -1 / 20, 5 / 60], rtol=1e-6)
    np.testing.assert_allclose(apply_deltas(det, d), true, atol=1e-5)


def _det(n: int = 3) -> Detections:
    xyxy = np.array([[10, 10, 30, 60], [100, 10, 120, 60], [200, 10, 220, 60]], np.float32)[:n]
    return Detections(xyxy, np.array([0.9, 0.8, 0.6], np.float32)[:n], np.zeros(n, np.int32))


def test_decoding_takes_the_best_person_class_and_background_lowers_the_score() -> None:
    prob = np.zeros((3, BG + 1), np.float32)
    prob[0, 3] = 0.9  # goalie_dark
    prob[0, BG] = 0.1
    prob[1, BG] = 0.97  # background: the best person class has 0.03
    prob[1, 4] = 0.03
    prob[2, 1] = 0.6  # player_dark
    prob[2, 0] = 0.4
    cfg = RefineConfig(det_power=1.0, keep_threshold=0.05, refine_boxes=False)
    out = apply_refinement(_det(), prob, np.zeros((3, 4), np.float32), (320, 180), cfg)
    names = dict(zip(out.xyxy[:, 0].tolist(), out.names.tolist(), strict=True))
    assert names == {10.0: "goalie_dark", 200.0: "player_dark"}  # the background box is dropped
    np.testing.assert_allclose(sorted(out.score.tolist()), [0.6 * 0.6, 0.9 * 0.9], rtol=1e-5)
    # det_power 0: the refiner's probability alone; nothing dropped at threshold 0
    out0 = apply_refinement(_det(), prob, np.zeros((3, 4), np.float32), (320, 180),
                            RefineConfig(det_power=0.0, keep_threshold=0.0, refine_boxes=False))
    assert len(out0) == 3 and np.isclose(out0.score.max(), 0.9)


def test_decoding_moves_box_edges_clips_them_to_the_image_and_bounds_the_deltas() -> None:
    prob = np.zeros((1, BG + 1), np.float32)
    prob[0, 0] = 1.0
    delta = np.array([[-0.1, 0.0, 0.05, 3.0]], np.float32)  # bottom edge: clipped to max_delta
    out = apply_refinement(_det(1), prob, delta, (320, 80), RefineConfig(max_delta=0.5))
    np.testing.assert_allclose(out.xyxy[0], [8, 10, 31, 80], atol=1e-5)  # 60 + 0.5·50 = 85 → image edge 80


def test_decoding_rejects_outputs_of_the_wrong_shape_and_bad_settings() -> None:
    with pytest.raises(DetectionError, match="prob: expected shape"):
        apply_refinement(_det(), np.zeros((3, BG), np.float32), np.zeros((3, 4), np.float32), (320, 180), RefineConfig())
    with pytest.raises(DetectionError, match="delta: expected shape"):
        apply_refinement(_det(), np.zeros((3, BG + 1), np.float32), np.zeros((2, 4), np.float32), (320, 180), RefineConfig())
    with pytest.raises(InvalidArgumentError, match="keep_threshold"):
        RefineConfig(keep_threshold=1.5)
    empty = apply_refinement(Detections.empty(), np.zeros((0, BG + 1), np.float32), np.zeros((0, 4), np.float32),
                             (320, 180), RefineConfig())
    assert len(empty) == 0


def test_missing_or_corrupt_refiner_files_raise_a_clear_model_error(tmp_path: Path) -> None:
    from tasks.detection.rinknet import MODELS_DIR, RinkNetDetector

    with pytest.raises(ModelError, match=r"refiner manifest .* not found"):
        Refiner(tmp_path)
    (tmp_path / "refiner.json").write_text("{not json")
    with pytest.raises(ModelError, match="invalid JSON"):
        Refiner(tmp_path)
    shipped = json.loads((MODELS_DIR / "refiner.json").read_text())
    (tmp_path / "refiner.json").write_text(json.dumps(shipped))
    with pytest.raises(ModelError, match="not found"):
        Refiner(tmp_path)  # manifest without the onnx file
    (tmp_path / "refiner.onnx").write_bytes((MODELS_DIR / "refiner.onnx").read_bytes()[:-16] + b"\0" * 16)
    with pytest.raises(ModelError, match="sha256"):
        Refiner(tmp_path)
    with pytest.raises(ModelError, match="refiner"):
        RinkNetDetector(refiner_dir=tmp_path)  # the default detector refines: the same clear error


def test_predict_checks_the_crop_shape_and_the_default_detector_refines_its_boxes() -> None:
    from tasks.detection.rinknet import RinkNetDetector

    ref = Refiner()
    cw, ch = ref.crop_wh
    with pytest.raises(DetectionError, match="crops must be"):
        ref.predict(np.zeros((2, ch, cw + 1, 3), np.uint8))
    prob, delta = ref.predict(np.zeros((0, ch, cw, 3), np.uint8))
    assert prob.shape == (0, BG + 1) and delta.shape == (0, 4)
    prob, _ = ref.predict(np.zeros((3, ch, cw, 3), np.uint8))
    np.testing.assert_allclose(prob.sum(axis=1), 1.0, atol=1e-5)
    assert RinkNetDetector().refiner is not None and RinkNetDetector(refine=False).refiner is None


def test_two_refiner_training_steps_run_save_and_reload_with_matching_runtimes(tmp_path: Path) -> None:
    import torch

    from tasks.detection.refine_model import PersonRefiner, RefinerConfig
    from tasks.detection.training import (
        RefinerData,
        RefinerTrainConfig,
        load_refiner_torch,
        save_refiner,
        train_refiner,
    )

    rng = np.random.default_rng(0)
    cfg = RefinerConfig(crop_w=16, crop_h=32, widths=(4, 4, 8, 8), hidden=8)
    n = 12
    data = RefinerData(rng.integers(0, 255, (n, 32, 16, 3), dtype=np.uint8), np.arange(n) % (BG + 1),
                       rng.normal(0, 0.05, (n, 4)).astype(np.float32), np.zeros(n, np.int64), np.zeros(n, np.int64))
    data.save(tmp_path / "d.npz")
    data = RefinerData.load(tmp_path / "d.npz")
    net, log = train_refiner(data, RefinerTrainConfig(steps=2, batch_size=4, log_every=1), net=PersonRefiner(cfg))
    assert log["steps_done"] == 2 and np.isfinite(log["history"][-1]["ce"])
    manifest = save_refiner(net, tmp_path / "m", {"decode": {"det_power": 1.0}})
    assert set(manifest["sha256"]) == {"refiner.safetensors", "refiner.onnx"}
    ort = Refiner(tmp_path / "m")
    assert ort.config.det_power == 1.0 and ort.crop_wh == (16, 32)
    torch_ref = Refiner(net=load_refiner_torch(tmp_path / "m"))
    p1, d1 = ort.predict(data.crops[:5])
    p2, d2 = torch_ref.predict(data.crops[:5])
    np.testing.assert_allclose(p1, p2, atol=1e-4)
    np.testing.assert_allclose(d1, d2, atol=1e-4)
    assert torch.is_tensor(next(iter(net.state_dict().values())))


def test_the_shipped_refiner_improves_class_accuracy_on_a_rendered_clip() -> None:
    from tasks.detection.postprocess import box_iou
    from tasks.detection.rinknet import RinkNetDetector
    from tasks.detection.training import truth_labels
    from tasks.synth.clip import PreparedClip
    from tasks.synth.config import randomize

    frames = []
    for seed, camera in ((424_242, "zoom"), (424_243, "fixed")):  # seeds used by no training run
        cfg = randomize(seed, camera=camera, n_frames=40)
        clip = PreparedClip(cfg)
        frames += [clip.render(k, cfg.jpeg_quality) for k in (0, 13, 26, 39)]
    imgs = [f for f, _ in frames]
    base = RinkNetDetector(refine=False).detect(imgs)
    refined = RinkNetDetector().detect(imgs)

    def accuracy(preds: list[Detections]) -> tuple[float, int]:
        right = total = 0
        for p, (_, ft) in zip(preds, frames, strict=True):
            boxes, cls, ign, _, _ = truth_labels(ft, 1.0, 1.0)
            boxes, cls = boxes[~ign], cls[~ign]
            if not len(p) or not len(boxes):
                continue
            iou = box_iou(p.xyxy, boxes)
            hit = iou.max(axis=1) >= 0.5
            right += int((p.class_id[hit] == cls[iou.argmax(axis=1)[hit]]).sum())
            total += int(hit.sum())
        return right / max(total, 1), total

    acc_base, n_base = accuracy(base)
    acc_ref, n_ref = accuracy(refined)
    assert n_ref >= 0.9 * n_base > 20
    assert acc_ref > acc_base and acc_ref >= 0.9, (acc_base, acc_ref)


def test_rinkflow_train_refuses_an_unknown_stage_with_a_one_line_reason() -> None:
    from typer.testing import CliRunner

    from rinkflow.cli import app

    res = CliRunner().invoke(app, ["train", "--stage", "everything", "--quiet"])
    assert res.exit_code == 2
    assert "invalid --stage='everything'; allowed: rinknet, refiner, landmarks, all" in res.output


def test_a_training_cache_is_reused_only_when_built_with_the_same_settings(tmp_path: Path) -> None:
    from tasks.detection.training import RefinerData, _reusable_cache

    n = 3
    meta = {"n_clips": 2, "seed0": 5}
    RefinerData(np.zeros((n, 8, 4, 3), np.uint8), np.zeros(n, np.int64), np.zeros((n, 4), np.float32),
                np.zeros(n, np.int64), np.zeros(n, np.int64), {"cache_meta": meta}).save(tmp_path / "d.npz")
    said: list[str] = []
    got = _reusable_cache(tmp_path / "d.npz", RefinerData.load, meta, said.append, "refiner cache")
    assert got is not None and len(got) == n and said and "reusing refiner cache" in said[0]
    assert _reusable_cache(tmp_path / "d.npz", RefinerData.load, {**meta, "seed0": 6}, None, "x") is None
    assert _reusable_cache(tmp_path / "missing.npz", RefinerData.load, meta, None, "x") is None
