"""The person refiner's ground-contact (skate-on-ice) point head: target geometry, the head's
outputs, decoding into ``Detections.contact_uv``, training data and fine-tuning, and old
manifests without the head."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from tasks.detection.refine import (
    RefineConfig,
    Refiner,
    apply_contact,
    apply_refinement,
    contact_offsets,
)
from tasks.detection.types import PERSON_CLASSES, DetectionError, Detections

BG = len(PERSON_CLASSES)
TINY: dict[str, Any] = {"crop_w": 16, "crop_h": 32, "widths": (4, 4, 8, 8), "hidden": 8}


def test_contact_offsets_round_trip_and_zero_is_the_bottom_centre() -> None:
    boxes = np.array([[10, 20, 30, 80], [100.5, 0, 101.0, 0.5], [0, 0, 50, 100]], np.float64)
    uv = np.array([[22.0, 74.0], [100.0, 3.0], [-5.0, 130.0]])
    off = contact_offsets(boxes, uv)
    # box 0: w 20, h 60, cx 20, y2 80 → ((22 − 20) / 20, (74 − 80) / 60)
    np.testing.assert_allclose(off[0], [0.1, -0.1], rtol=1e-6)
    # box 1 is thinner than 1 px: units of at least 1 px, still invertible
    np.testing.assert_allclose(apply_contact(boxes, off), uv, atol=1e-4)
    np.testing.assert_allclose(apply_contact(boxes, np.zeros((3, 2))), np.array([[20, 80], [100.75, 0.5], [25, 100]]),
                               atol=1e-6)
    nan = contact_offsets(boxes[:1], [[np.nan, 3.0]])
    assert np.isnan(nan[0, 0]) and np.isfinite(nan[0, 1])
    assert contact_offsets(np.zeros((0, 4)), np.zeros((0, 2))).shape == (0, 2)


def test_the_contact_head_adds_a_third_output_of_two_offsets_per_crop() -> None:
    import torch

    from tasks.detection.refine_model import PersonRefiner, RefinerConfig, RefinerExport

    torch.manual_seed(0)
    with_head = PersonRefiner(RefinerConfig(contact_head=True, **TINY)).eval()
    without = PersonRefiner(RefinerConfig(**TINY)).eval()
    x = torch.rand(5, 3, 32, 16)
    logits, delta, contact = with_head(x)
    assert logits.shape == (5, BG + 1) and delta.shape == (5, 4) and contact.shape == (5, 2)
    assert len(without(x)) == 2 and "contact.weight" not in without.state_dict()
    # initialised small: starts near the bottom-centre
    assert float(contact.detach().abs().max()) < 0.05
    prob, _delta_e, contact_e = RefinerExport(with_head)(torch.randint(0, 255, (3, 32, 16, 3), dtype=torch.uint8))
    assert prob.shape == (3, BG + 1) and contact_e.shape == (3, 2)
    np.testing.assert_allclose(prob.sum(1).detach().numpy(), 1.0, atol=1e-5)


def _prob(n: int, cls: int = 0) -> np.ndarray:
    p = np.zeros((n, BG + 1), np.float32)
    p[:, cls] = 1.0
    return p


def test_decoding_puts_contact_points_in_frame_pixels_and_nms_keeps_them_aligned() -> None:
    xyxy = np.array([[10, 10, 30, 60], [11, 10, 31, 61], [200, 10, 220, 60]], np.float32)  # 0 and 1 overlap
    det = Detections(xyxy, np.array([0.6, 0.9, 0.8], np.float32), np.zeros(3, np.int32))
    off = np.array([[0.0, 0.0], [0.25, -0.1], [-0.5, 0.2]], np.float32)
    cfg = RefineConfig(det_power=1.0, keep_threshold=0.05, refine_boxes=False)
    out = apply_refinement(det, _prob(3), np.zeros((3, 4), np.float32), (320, 180), cfg, off)
    assert out.contact_uv is not None and len(out) == 2  # box 0 suppressed by box 1
    by_x = dict(zip(out.xyxy[:, 0].tolist(), out.contact_uv.tolist(), strict=True))
    np.testing.assert_allclose(by_x[11.0], [21 + 0.25 * 20, 61 - 0.1 * 51], atol=1e-4)
    np.testing.assert_allclose(by_x[200.0], [210 - 10, 60 + 0.2 * 50], atol=1e-4)
    np.testing.assert_allclose(out.foot_uv, out.contact_uv)
    # decoded from the detector's box even when the edges move; clipped offsets; may leave the image
    moved = apply_refinement(det[[2]], _prob(1), np.array([[0.1, 0.1, 0.1, 0.1]], np.float32), (320, 62),
                             RefineConfig(max_contact=1.0), np.array([[0.0, 3.0]], np.float32))
    assert moved.contact_uv is not None
    np.testing.assert_allclose(moved.contact_uv[0], [210, 60 + 1.0 * 50], atol=1e-4)
    off_cfg = RefineConfig(contact=False)
    assert apply_refinement(det, _prob(3), np.zeros((3, 4), np.float32), (320, 180), off_cfg, off).contact_uv is None
    assert apply_refinement(det, _prob(3), np.zeros((3, 4), np.float32), (320, 180), cfg).contact_uv is None
    with pytest.raises(DetectionError, match="contact: expected shape"):
        apply_refinement(det, _prob(3), np.zeros((3, 4), np.float32), (320, 180), cfg, off[:2])
    with pytest.raises(DetectionError, match="non-finite"):
        apply_refinement(det, _prob(3), np.zeros((3, 4), np.float32), (320, 180), cfg, off * np.nan)
    empty = apply_refinement(Detections.empty(), _prob(0), np.zeros((0, 4), np.float32), (320, 180), cfg,
                             np.zeros((0, 2), np.float32))
    assert len(empty) == 0 and empty.contact_uv is not None and empty.contact_uv.shape == (0, 2)


def test_an_in_memory_refiner_with_the_head_gives_every_kept_box_a_contact_point() -> None:
    import torch

    from tasks.detection.refine_model import PersonRefiner, RefinerConfig

    torch.manual_seed(1)
    net = PersonRefiner(RefinerConfig(contact_head=True, **TINY))
    ref = Refiner(net=net, config=RefineConfig(det_power=1.0, keep_threshold=0.0), max_batch=2)
    assert ref.contact_head
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (120, 200, 3), dtype=np.uint8) for _ in range(2)]
    dets = [Detections(np.array([[10, 10, 30, 60], [100, 20, 130, 90], [150, 5, 170, 50]], np.float32),
                       np.array([0.9, 0.8, 0.7], np.float32), np.zeros(3, np.int32)),
            Detections.empty()]
    out = ref.refine(frames, dets)
    assert out[0].contact_uv is not None and out[0].contact_uv.shape == (len(out[0]), 2) and len(out[0]) >= 1
    _, _, contact = ref.predict_all(ref.crops(frames[0], dets[0]))
    assert contact is not None and contact.shape == (3, 2)
    # every kept box's point is its source box's decoded offset (boxes barely move: tiny deltas)
    expect = apply_contact(dets[0].xyxy, contact)
    for uv in out[0].contact_uv:
        assert np.min(np.abs(expect - uv).max(axis=1)) < 1e-3
    assert len(out[1]) == 0
    # without the head: no contact point
    plain = Refiner(net=PersonRefiner(RefinerConfig(**TINY)), config=RefineConfig(keep_threshold=0.0))
    assert not plain.contact_head and plain.refine(frames[:1], dets[:1])[0].contact_uv is None


def test_the_loss_learns_contacts_of_foreground_crops_with_finite_targets_only() -> None:
    import torch

    from tasks.detection.refine_model import refiner_loss

    logits = torch.zeros(4, BG + 1)
    delta = torch.zeros(4, 4)
    label = torch.tensor([0, 1, BG, 2])
    contact = torch.zeros(4, 2, requires_grad=True)
    target = torch.tensor([[0.5, 0.0], [np.nan, np.nan], [9.0, 9.0], [0.0, 0.0]], dtype=torch.float32)
    loss, parts = refiner_loss(logits, delta, label, torch.zeros(4, 4), 2.0, contact, target, 3.0)
    assert torch.isfinite(loss) and "contact" in parts
    # rows 0 and 3 count: smooth-L1(beta 0.02) of 0.5 → 0.49, mean over 2 values × 2 rows
    assert parts["contact"] == pytest.approx((0.5 - 0.01) / 4, rel=1e-4)
    loss.backward()
    assert contact.grad is not None and float(contact.grad[1:3].abs().sum()) == 0.0
    _, no_contact = refiner_loss(logits, delta, label, torch.zeros(4, 4))
    assert "contact" not in no_contact


def _fake_truth() -> SimpleNamespace:
    """Two visible players + one off-image object: the fields refiner_frame_samples reads."""
    return SimpleNamespace(
        in_frame=np.array([True, True, False]),
        xyxy=np.array([[100, 100, 140, 220], [300, 150, 330, 240], [np.nan] * 4], np.float32),
        class_name=np.array(["player_light", "player_dark", "referee"]),
        visibility=np.array([1.0, 0.9, 0.0], np.float32),
        camera=SimpleNamespace(height_px=360),
        lm_visible=np.zeros(0, bool), lm_uv=np.zeros((0, 2)), lm_group=np.zeros(0, str),
        foot_uv=np.array([[118.0, 210.0], [316.0, 262.0], [5000.0, 5000.0]]),  # player 2's skates hidden
    )


def test_training_crops_carry_the_true_contact_point_of_their_object() -> None:
    from tasks.detection.refine_model import RefinerConfig
    from tasks.detection.training import RefinerDataConfig, refiner_frame_samples

    ft = _fake_truth()
    frame = np.zeros((360, 640, 3), np.uint8)
    det = Detections(np.array([[102, 98, 141, 215], [500, 20, 520, 60]], np.float32), np.array([0.9, 0.8], np.float32),
                     np.zeros(2, np.int32))
    cfg = RefinerDataConfig(jitters=3, goalie_jitters=1, random_background=2)
    crops, label, target, src, contact = refiner_frame_samples(frame, ft, det, RefinerConfig(**TINY), cfg,
                                                               np.random.default_rng(0))
    assert len(crops) == len(label) == len(contact) and contact.shape[1] == 2
    fg = label < BG
    assert np.isfinite(contact[fg]).all() and np.isnan(contact[~fg]).all()
    true = np.array([[100, 100, 140, 220], [300, 150, 330, 240]], np.float64)
    foot = ft.foot_uv[:2]
    # jittered truth crops (source 0): rebuild the jittered box from its edge deltas, decode the contact
    for t, c, lab in zip(target[src == 0], contact[src == 0], label[src == 0], strict=True):
        k = int(lab)  # player_light → object 0, player_dark → object 1
        w = (true[k, 2] - true[k, 0]) / (1 + t[2] - t[0])
        h = (true[k, 3] - true[k, 1]) / (1 + t[3] - t[1])
        jb = np.array([[true[k, 0] - t[0] * w, true[k, 1] - t[1] * h, true[k, 0] - t[0] * w + w, true[k, 1] - t[1] * h + h]])
        np.testing.assert_allclose(apply_contact(jb, c[None])[0], foot[k], atol=0.05)
    # the matched detection (source 1, foreground) learns object 0's point relative to its own box
    det_fg = (src == 1) & fg
    assert det_fg.sum() == 1
    np.testing.assert_allclose(apply_contact(det.xyxy[:1], contact[det_fg])[0], foot[0], atol=1e-3)


def test_flip_augmentation_mirrors_the_contact_offset(tmp_path: Path) -> None:
    from tasks.detection.training import augment_crops

    rng = np.random.default_rng(3)
    crops = rng.integers(0, 255, (64, 8, 4, 3), dtype=np.uint8)
    target = np.tile(np.array([[0.1, 0.2, -0.3, 0.4]], np.float32), (64, 1))
    contact = np.tile(np.array([[0.25, -0.1]], np.float32), (64, 1))
    _, tg, con = augment_crops(crops, target, np.random.default_rng(5), contact)
    assert con is not None
    flipped = tg[:, 0] == np.float32(0.3)
    assert 0 < flipped.sum() < 64
    np.testing.assert_allclose(con[flipped], [[-0.25, -0.1]] * int(flipped.sum()))
    np.testing.assert_allclose(con[~flipped], [[0.25, -0.1]] * int((~flipped).sum()))
    assert augment_crops(crops, target, np.random.default_rng(5))[2] is None


def test_fine_tuning_a_headless_refiner_adds_the_head_and_exports_it(tmp_path: Path) -> None:
    import torch

    from tasks.detection.refine_model import PersonRefiner, RefinerConfig
    from tasks.detection.training import (
        RefinerData,
        RefinerTrainConfig,
        init_refiner_from,
        load_refiner_torch,
        save_refiner,
        train_refiner,
    )
    from tasks.errors import ModelError

    torch.manual_seed(0)
    old = PersonRefiner(RefinerConfig(**TINY))
    save_refiner(old, tmp_path / "old", {"decode": {"det_power": 0.5}})
    net = PersonRefiner(RefinerConfig(contact_head=True, **TINY))
    info = init_refiner_from(net, tmp_path / "old")
    assert sorted(info["init_new_keys"]) == ["contact.bias", "contact.weight"]
    for k, v in old.state_dict().items():
        assert torch.equal(net.state_dict()[k], v)
    with pytest.raises(ModelError, match="architecture"):
        init_refiner_from(PersonRefiner(RefinerConfig(contact_head=True, **{**TINY, "hidden": 16})), tmp_path / "old")
    rng = np.random.default_rng(0)
    n = 12
    contact = rng.normal(0, 0.1, (n, 2)).astype(np.float32)
    contact[::4] = np.nan
    data = RefinerData(rng.integers(0, 255, (n, 32, 16, 3), dtype=np.uint8), np.arange(n) % (BG + 1),
                       rng.normal(0, 0.05, (n, 4)).astype(np.float32), np.zeros(n, np.int64), np.zeros(n, np.int64),
                       contact=contact)
    data.save(tmp_path / "d.npz")
    data = RefinerData.load(tmp_path / "d.npz")
    assert data.contact is not None and np.isnan(data.contact[::4]).all()
    with pytest.raises(ModelError, match="no contact targets"):
        train_refiner(RefinerData(data.crops, data.label, data.target, data.source, data.frame), RefinerTrainConfig(steps=1),
                      net=net)
    net, log = train_refiner(data, RefinerTrainConfig(steps=2, batch_size=6, log_every=1), net=net)
    assert np.isfinite(log["history"][-1]["contact"])
    manifest = save_refiner(net, tmp_path / "new", {"decode": {"det_power": 0.5}, "training": info})
    assert manifest["config"]["contact_head"] is True
    ort = Refiner(tmp_path / "new")
    torch_ref = Refiner(net=load_refiner_torch(tmp_path / "new"))
    assert ort.contact_head and torch_ref.contact_head
    p1, _d1, c1 = ort.predict_all(data.crops[:5])
    p2, _d2, c2 = torch_ref.predict_all(data.crops[:5])
    assert c1 is not None and c2 is not None and c1.shape == (5, 2)
    np.testing.assert_allclose(c1, c2, atol=1e-4)
    np.testing.assert_allclose(p1, p2, atol=1e-4)


def test_a_manifest_written_before_the_head_still_loads_without_contact_points(tmp_path: Path) -> None:
    import torch

    from tasks.detection.refine_model import PersonRefiner, RefinerConfig
    from tasks.detection.training import load_refiner_torch, save_refiner

    torch.manual_seed(0)
    save_refiner(PersonRefiner(RefinerConfig(**TINY)), tmp_path, {"decode": {"det_power": 0.5}})
    manifest = json.loads((tmp_path / "refiner.json").read_text())
    del manifest["config"]["contact_head"]  # as written before the head existed
    (tmp_path / "refiner.json").write_text(json.dumps(manifest))
    assert RefinerConfig.from_dict(manifest["config"]).contact_head is False
    ref = Refiner(tmp_path)
    assert not ref.contact_head
    frame = np.zeros((100, 100, 3), np.uint8)
    det = Detections(np.array([[10, 10, 30, 60]], np.float32), np.array([0.9], np.float32), np.zeros(1, np.int32))
    out = ref.refine([frame], [det])[0]
    assert out.contact_uv is None
    np.testing.assert_allclose(out.foot_uv, np.stack([(out.xyxy[:, 0] + out.xyxy[:, 2]) / 2, out.xyxy[:, 3]], 1))
    assert load_refiner_torch(tmp_path).contact is None
