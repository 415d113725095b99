"""Re-identification embedding (``tasks.tracking.reid``, round 8): the feature contract of
``reid_features``, verified weights (missing / corrupt files), the in-group contrastive loss,
a tiny model trained on the fly that tells two same-coloured "jerseys" apart by their number,
the colour + re-ID blend, and the re-ID gate of the merge-gap link."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError, ModelError
from tasks.tracking.errors import TrackingInputError
from tasks.tracking.reid import (
    REID_MANIFEST,
    REID_ONNX,
    ReidConfig,
    ReidEmbedder,
    ReidUse,
    blend_features,
    build_net,
    crop_boxes,
    reid_features,
)
from tasks.tracking.reid_training import (
    ReidData,
    ReidTrainConfig,
    group_contrastive_loss,
    save_reid,
    train_reid,
)
from tasks.tracking.splitting import SplitConfig, identity_labels, link_merge_gaps

torch = pytest.importorskip("torch")
TINY = ReidConfig(dim=16, widths=(8, 12, 16, 16))


def _dets(boxes: list[list[float]]) -> Detections:
    b = np.array(boxes, np.float32).reshape(-1, 4)
    return Detections(b, np.ones(len(b), np.float32), np.zeros(len(b), np.int32))


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("reid")
    save_reid(build_net(TINY), d, {"training": {"command": "test"}})
    return d


def test_reid_features_keep_the_appearance_contract(tiny_model: Path) -> None:
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (120, 200, 3), dtype=np.uint8)
    dets = _dets([[10, 10, 40, 70], [50, 20, 80, 90], [300, 300, 340, 380], [100, 50, 101, 51]])
    f = reid_features(frame, dets, tiny_model)
    assert f.shape == (4, 16) and f.dtype == np.float32
    assert np.allclose(np.linalg.norm(f[:2], axis=1), 1.0, atol=1e-5)
    assert np.isnan(f[2]).all() and np.isnan(f[3]).all()  # outside the frame; under MIN_BOX_PX
    assert reid_features(frame, _dets([]), tiny_model).shape == (0, 16)
    with pytest.raises(TrackingInputError):
        reid_features(frame[..., 0], dets, tiny_model)
    # the ONNX graph gives what the torch module gives
    crops, ok = crop_boxes(frame, dets.xyxy)
    net = build_net(TINY)
    from safetensors.torch import load_file

    net.load_state_dict(load_file(str(tiny_model / "reid.safetensors")))
    with torch.inference_mode():
        ref = net.eval()(torch.from_numpy(crops[ok])).numpy()
    assert np.allclose(ref, f[:2], atol=1e-4)


def test_missing_or_corrupt_weights_raise_a_clear_model_error(tiny_model: Path, tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="reid manifest"):
        ReidEmbedder(tmp_path)
    for name in (REID_MANIFEST, REID_ONNX):
        (tmp_path / name).write_bytes((tiny_model / name).read_bytes())
    onnx = bytearray((tmp_path / REID_ONNX).read_bytes())
    onnx[len(onnx) // 2] ^= 0xFF
    (tmp_path / REID_ONNX).write_bytes(bytes(onnx))
    with pytest.raises(ModelError, match="sha256"):
        ReidEmbedder(tmp_path)
    (tmp_path / REID_ONNX).unlink()
    with pytest.raises(ModelError, match="not found"):
        ReidEmbedder(tmp_path)
    (tmp_path / REID_MANIFEST).write_text("{not json")
    with pytest.raises(ModelError, match="invalid JSON"):
        ReidEmbedder(tmp_path)


def test_group_contrastive_loss_only_compares_crops_of_one_group() -> None:
    # identities 0/1 in group 0 are well separated; identity 2 (group 1) sits on top of
    # identity 0 — that must not cost anything, it is in another group
    e = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0]])
    ident = torch.tensor([0, 0, 1, 1, 2, 2])
    low = group_contrastive_loss(e, ident, torch.tensor([0, 0, 0, 0, 1, 1]), 0.1)
    high = group_contrastive_loss(e, ident, torch.tensor([0, 0, 0, 0, 0, 0]), 0.1)
    assert float(low) < 0.01 < float(high)


def _jersey_crops(number: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Same-coloured player sketches that differ only by the number on the torso."""
    out = np.empty((n, 32, 16, 3), np.uint8)  # the network is fully convolutional: small crops train fast
    for i in range(n):
        img = np.full((32, 16, 3), 200, np.uint8)
        cv2.rectangle(img, (2, 6), (14, 22), (40, 40, 150), -1)  # jersey
        cv2.putText(img, str(number), (int(rng.integers(2, 4)), int(rng.integers(17, 19))),
                    cv2.FONT_HERSHEY_PLAIN, 0.7, (240, 240, 240), 1)
        noise = rng.normal(0, 6, img.shape)
        out[i] = np.clip(img * rng.uniform(0.8, 1.2) + noise, 0, 255).astype(np.uint8)
    return out


@pytest.fixture(scope="module")
def torch_optim_ready() -> None:
    """AdamW's first step imports torch's compile machinery (seconds, once per process)."""
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p])
    p.sum().backward()
    opt.step()


def test_a_tiny_model_trained_on_the_fly_tells_teammates_apart_by_number(torch_optim_ready: None) -> None:
    rng = np.random.default_rng(1)
    numbers = (17, 4, 88)
    crops = np.concatenate([_jersey_crops(k, 24, rng) for k in numbers])
    ident = np.repeat(np.arange(len(numbers)), 24)
    data = ReidData(crops, ident, np.zeros(len(ident), np.int64), np.zeros(len(ident), np.int64))
    cfg = ReidTrainConfig(steps=40, groups_per_batch=1, per_id=8, lr=3e-3, log_every=30, max_minutes=1.0)
    net, rec = train_reid(data, cfg, TINY)
    test = np.concatenate([_jersey_crops(k, 10, np.random.default_rng(7)) for k in numbers])
    with torch.inference_mode():
        e = net(torch.from_numpy(test)).numpy()
    lab = np.repeat(np.arange(len(numbers)), 10)
    d = 1 - e @ e.T
    same = (lab[:, None] == lab[None, :]) & ~np.eye(len(lab), dtype=bool)
    other = lab[:, None] != lab[None, :]
    assert d[same].mean() < 0.5 * d[other].mean()
    assert rec["steps_done"] == 40


def test_blend_is_a_weighted_sum_of_the_two_cosine_distances() -> None:
    rng = np.random.default_rng(3)
    c = rng.normal(size=(2, 5))
    r = rng.normal(size=(2, 7))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    b = blend_features(c, r, 0.3)
    assert b is not None
    d_b = 1 - float(b[0] @ b[1])
    assert d_b == pytest.approx(0.7 * (1 - c[0] @ c[1]) + 0.3 * (1 - r[0] @ r[1]), abs=1e-5)
    r[1] = np.nan
    assert np.isnan(blend_features(c, r, 0.3)[1]).all()  # type: ignore[index]
    assert blend_features(c, None, 0.3) is not None and blend_features(None, None, 0.3) is None
    with pytest.raises(InvalidArgumentError):
        ReidUse(tracker_weight=1.5)


def _two_candidates() -> tuple[np.ndarray, ...]:
    """A (track 1) is swallowed by B's box (track 2) at frame 15; two light tracks start beside
    B at frame 20: C (3) one frame earlier and nearer, D (4) a frame later — the rink and timing
    prefer C; only the re-ID rows say D is A."""
    tid, fr, box, xy = [], [], [], []

    def add(t: int, f: int, u: float) -> None:
        tid.append(t)
        fr.append(f)
        box.append([u - 20, 300, u + 20, 400])
        xy.append([u / 50.0, 0.0])

    for f in range(16):
        add(1, f, 350 + 10 * f)
    for f in range(40):
        add(2, f, 500)
    for f in range(20, 40):
        add(3, f, 505)
    for f in range(21, 40):
        add(4, f, 520)
    teams = ["dark" if t == 2 else "light" for t in tid]
    labels = identity_labels(np.array(["player"] * len(tid)), np.array(teams))
    t = np.array(tid)
    feats = np.zeros((len(t), 3))
    feats[t == 1, 0] = 1
    feats[t == 4, 0] = 1
    feats[t == 3, 1] = 1
    feats[t == 2, 2] = 1
    return t.astype(np.int64), np.array(fr, np.int64), np.array(box, float), labels, np.array(xy, float), feats


def test_reid_at_the_merge_link_picks_the_player_that_looks_like_the_lost_one() -> None:
    tid, fr, box, lab, xy, feats = _two_candidates()
    _, links = link_merge_gaps(tid, fr, box, lab, xy, 30.0)
    assert links[0][:2] == (1, 3)  # timing and rink alone: the wrong teammate
    _, links = link_merge_gaps(tid, fr, box, lab, xy, 30.0, SplitConfig(merge_app_weight=2.0), feats)
    assert links[0][:2] == (1, 4)
    _, links = link_merge_gaps(tid, fr, box, lab, xy, 30.0, SplitConfig(merge_app_max=0.5), feats)
    assert links[0][:2] == (1, 4)
    # features given but the options off: the old behaviour exactly
    out0, _ = link_merge_gaps(tid, fr, box, lab, xy, 30.0)
    out1, _ = link_merge_gaps(tid, fr, box, lab, xy, 30.0, SplitConfig(), feats)
    assert np.array_equal(out0, out1)
    with pytest.raises(InvalidArgumentError):
        SplitConfig(merge_app_max=-1.0)


def test_manifest_records_config_and_checksums(tiny_model: Path) -> None:
    m = json.loads((tiny_model / REID_MANIFEST).read_text())
    assert ReidConfig.from_dict(m["config"]) == TINY
    assert set(m["sha256"]) == {"reid.safetensors", "reid.onnx"}
