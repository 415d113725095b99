"""Training of the re-identification embedding (:mod:`tasks.tracking.reid`) on oracle renders.

Data (:func:`build_reid_data`): game-scenario clips (seeds ``seed0`` …, fixed and panning
cameras, 1280×720, 450 frames, two in three with the benchmark clips' default look and one in
three with :func:`tasks.synth.config.randomize` colours/lighting), ``frames_per_clip`` frames
spread over each clip (random offsets), every frame JPEG-compressed at a random quality (the
benchmark clips are H.264); every visible person (visibility ≥ ``min_visibility``, box ≥
``min_box_h`` px high) gives ``jitters`` crops of its truth box with edge jitter (σ = ``jitter``
× box size per edge). Label = (clip, object_id); group = (clip, team), referees their own group.

Training (:func:`train_reid`): each step draws ``groups_per_batch`` groups (one clip, one team)
and ``per_id`` crops of every identity in it; the loss is the supervised-contrastive loss
(temperature ``temperature``) computed *inside each group*, so every negative is a teammate (or
a fellow referee) of the anchor — the case the tracker gets wrong. Brightness/contrast jitter and
an occasional blur are applied on the fly. The loop, schedule and time budget are
:func:`tasks.detection.training._optimise`'s.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.tracking.reid import (
    CONTEXT,
    REID_MANIFEST,
    REID_ONNX,
    REID_WEIGHTS,
    ReidConfig,
    build_net,
    crop_boxes,
)


@dataclass(frozen=True)
class ReidDataConfig:
    """What :func:`build_reid_data` renders (saved in the manifest)."""

    clips: int = 80
    seed0: int = 6001
    frames_per_clip: int = 20
    n_frames: int = 450
    jitters: int = 2
    jitter: float = 0.06
    min_visibility: float = 0.3
    min_box_h: float = 12.0
    randomized_share: float = 1 / 3
    jpeg_min: int = 40
    jpeg_max: int = 90


@dataclass(frozen=True)
class ReidTrainConfig:
    """What :func:`train_reid` does (saved in the manifest)."""

    steps: int = 6000
    groups_per_batch: int = 2
    per_id: int = 6
    lr: float = 2e-3
    weight_decay: float = 1e-4
    temperature: float = 0.1
    seed: int = 0
    num_threads: int = 1
    log_every: int = 100
    max_minutes: float = 25.0


@dataclass
class ReidData:
    """Crops (N, h, w, 3) uint8 BGR with their identity, group and frame."""

    crops: npt.NDArray[np.uint8]
    identity: npt.NDArray[np.int64]
    group: npt.NDArray[np.int64]
    frame: npt.NDArray[np.int64]


def _clip_config(i: int, cfg: ReidDataConfig) -> Any:
    from tasks.synth.config import ClipConfig, randomize

    seed = cfg.seed0 + i
    camera = "fixed" if i % 2 == 0 else "panning"
    rng = np.random.default_rng([seed, 0x4E1D])
    if rng.random() < cfg.randomized_share:
        return randomize(seed, n_frames=cfg.n_frames, camera=camera, jpeg_quality=None)
    return ClipConfig(scenario="game", camera=camera, seed=seed, n_frames=cfg.n_frames)


def build_reid_data(cfg: ReidDataConfig, progress: Callable[[str], None] | None = None) -> ReidData:
    """Render the clips and cut the jittered truth crops (see the module docstring)."""
    from tasks.synth.clip import PreparedClip

    crops: list[npt.NDArray[np.uint8]] = []
    ident: list[int] = []
    group: list[int] = []
    frames: list[int] = []
    n_ids = 0
    n_groups = 0
    t0 = time.perf_counter()
    for i in range(cfg.clips):
        ccfg = _clip_config(i, cfg)
        rng = np.random.default_rng([ccfg.seed, 0xC0])
        clip = PreparedClip(ccfg)
        step = ccfg.n_frames / cfg.frames_per_clip
        ks = sorted({min(ccfg.n_frames - 1, int(j * step + rng.uniform(0, step))) for j in range(cfg.frames_per_clip)})
        id_base, group_of = n_ids, {}
        for k in ks:
            img, tr = clip.render(k)
            q = int(rng.integers(cfg.jpeg_min, cfg.jpeg_max + 1))
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
            if ok:
                img = np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), dtype=np.uint8)
            box = np.asarray(tr.xyxy, float)
            keep = (np.asarray(tr.visibility) >= cfg.min_visibility) & np.isfinite(box).all(axis=1)
            keep &= (box[:, 3] - box[:, 1]) >= cfg.min_box_h
            for j in np.flatnonzero(keep):
                b = box[j]
                wh = np.array([b[2] - b[0], b[3] - b[1], b[2] - b[0], b[3] - b[1]])
                jb = b + rng.normal(0, cfg.jitter, (cfg.jitters, 4)) * wh
                c, valid = crop_boxes(img, jb)
                team = "referee" if tr.role[j] == "referee" else str(tr.team[j])
                if team not in group_of:
                    group_of[team] = n_groups
                    n_groups += 1
                for r in np.flatnonzero(valid):
                    crops.append(c[r])
                    ident.append(id_base + int(tr.object_id[j]))
                    group.append(group_of[team])
                    frames.append(k)
        n_ids = id_base + int(np.max(clip.motion.object_id)) + 1
        if progress and (i + 1) % 10 == 0:
            progress(f"rendered {i + 1}/{cfg.clips} clips, {len(crops)} crops, {(time.perf_counter() - t0) / 60:.1f} min")
    _, ident_dense = np.unique(np.asarray(ident), return_inverse=True)
    return ReidData(np.stack(crops), ident_dense.astype(np.int64), np.asarray(group, np.int64), np.asarray(frames, np.int64))


def save_reid_data(data: ReidData, path: Path, meta: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, crops=data.crops, identity=data.identity, group=data.group, frame=data.frame,
             meta=np.array(json.dumps(meta, sort_keys=True)))


def load_reid_data(path: Path, meta: dict[str, Any]) -> ReidData | None:
    """The cached data when its meta matches ``meta``, else None."""
    if not path.is_file():
        return None
    with np.load(path) as z:
        if str(z["meta"]) != json.dumps(meta, sort_keys=True):
            return None
        return ReidData(z["crops"], z["identity"], z["group"], z["frame"])


def augment(crops: npt.NDArray[np.uint8], rng: np.random.Generator) -> npt.NDArray[np.uint8]:
    """Brightness / contrast / per-channel gain jitter and an occasional 3×3 blur."""
    x = crops.astype(np.float32)
    n = len(x)
    gain = rng.uniform(0.75, 1.25, (n, 1, 1, 1)) * rng.uniform(0.93, 1.07, (n, 1, 1, 3))
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    contrast = rng.uniform(0.8, 1.2, (n, 1, 1, 1))
    x = (x - mean) * contrast + mean
    x = x * gain + rng.normal(0, 8, (n, 1, 1, 1))
    out = np.clip(x, 0, 255).astype(np.uint8)
    for i in np.flatnonzero(rng.random(n) < 0.2):
        out[i] = cv2.GaussianBlur(out[i], (3, 3), 0)
    return out


def group_contrastive_loss(emb: Any, ident: Any, group: Any, temperature: float) -> Any:
    """Supervised-contrastive loss with pairs restricted to one group (clip + team): for every
    anchor, −log of the softmax mass its same-identity crops take among the crops of its group."""
    import torch

    sim = emb @ emb.T / temperature
    same_group = group[:, None] == group[None, :]
    eye = torch.eye(len(emb), dtype=torch.bool)
    pos = (ident[:, None] == ident[None, :]) & ~eye
    valid = same_group & ~eye
    sim = sim.masked_fill(~valid, float("-inf"))
    log_prob = sim - torch.logsumexp(sim, dim=1, keepdim=True)
    n_pos = pos.sum(dim=1)
    has = n_pos > 0
    loss = -(log_prob.masked_fill(~pos, 0.0).sum(dim=1)[has] / n_pos[has])
    return loss.mean()


def train_reid(data: ReidData, cfg: ReidTrainConfig, net_cfg: ReidConfig | None = None,
               progress: Callable[[str], None] | None = None) -> tuple[Any, dict[str, Any]]:
    """Train :class:`tasks.tracking.reid.ReidNet` on ``data``; returns (net, training record)."""
    import torch

    from tasks.detection.training import _optimise

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.num_threads)
    rng = np.random.default_rng(cfg.seed)
    net = build_net(net_cfg or ReidConfig())
    groups = np.unique(data.group)
    by_group = {int(g): np.unique(data.identity[data.group == g]) for g in groups}
    by_id: dict[int, npt.NDArray[np.int64]] = {}
    order = np.argsort(data.identity, kind="stable")
    starts = np.searchsorted(data.identity[order], np.arange(data.identity.max() + 2))
    for i in range(int(data.identity.max()) + 1):
        by_id[i] = order[starts[i] : starts[i + 1]]
    usable = np.array([g for g in groups if len(by_group[int(g)]) >= 2])

    def step_fn(step: int) -> tuple[Any, dict[str, float]]:
        net.train()
        idx: list[int] = []
        ids: list[int] = []
        grp: list[int] = []
        for g in rng.choice(usable, cfg.groups_per_batch, replace=False):
            for ident in by_group[int(g)]:
                pool = by_id[int(ident)]
                if len(pool) < 2:
                    continue
                take = rng.choice(pool, min(cfg.per_id, len(pool)), replace=False)
                idx += take.tolist()
                ids += [int(ident)] * len(take)
                grp += [int(g)] * len(take)
        x = torch.from_numpy(augment(data.crops[np.asarray(idx)], rng))
        emb = net(x)
        loss = group_contrastive_loss(emb, torch.as_tensor(ids), torch.as_tensor(grp), cfg.temperature)
        return loss, {"loss": float(loss.detach())}

    steps, minutes, history = _optimise(net, cfg, step_fn, progress)
    return net.eval(), {"steps_done": steps, "minutes": minutes, "history": history}


def save_reid(net: Any, out_dir: Path, info: dict[str, Any]) -> dict[str, Any]:
    """Write ``reid.safetensors``, ``reid.onnx`` and ``reid.json`` (config, sha256s, ``info``)."""
    import torch
    from safetensors.torch import save_file

    from tasks.detection.rinknet import sha256_file

    out_dir.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    save_file({k: v.detach().contiguous() for k, v in net.state_dict().items()}, str(out_dir / REID_WEIGHTS))
    cfg: ReidConfig = net.config
    dummy = torch.zeros(2, cfg.crop_h, cfg.crop_w, 3, dtype=torch.uint8)
    torch.onnx.export(net, (dummy,), str(out_dir / REID_ONNX), dynamo=False, input_names=["bgr"],
                      output_names=["embedding"], dynamic_axes={"bgr": {0: "batch"}, "embedding": {0: "batch"}},
                      opset_version=17)
    manifest = {"name": "reid", "config": cfg.to_dict(), "context": CONTEXT,
                "n_parameters": int(sum(p.numel() for p in net.parameters())),
                "sha256": {n: sha256_file(out_dir / n) for n in (REID_WEIGHTS, REID_ONNX)}, **info}
    (out_dir / REID_MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def load_reid_torch(model_dir: Path | None = None) -> Any:
    """The torch module from verified safetensors weights (for fine-tuning / tests)."""
    from safetensors.torch import load_file

    from tasks.detection.rinknet import verified_path
    from tasks.errors import ModelError
    from tasks.tracking.reid import _model_dir, load_reid_manifest

    d = _model_dir(model_dir)
    manifest = load_reid_manifest(d)
    path = verified_path(d, REID_WEIGHTS, REID_MANIFEST, "reid")
    net = build_net(ReidConfig.from_dict(manifest["config"]))
    try:
        net.load_state_dict(load_file(str(path)))
    except Exception as exc:  # safetensors raises its own error types
        raise ModelError(f"reid model file {path}: cannot load weights ({exc})") from exc
    return net.eval()


def run_reid_training(out_dir: Path, cache: Path, data_cfg: ReidDataConfig, train_cfg: ReidTrainConfig,
                      command: str = "", progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Build (or reuse) the data, train, save; returns the manifest."""
    import cv2 as _cv2

    _cv2.setNumThreads(train_cfg.num_threads)
    meta = {"data": asdict(data_cfg), "crop": [ReidConfig().crop_h, ReidConfig().crop_w], "context": CONTEXT}
    t0 = time.perf_counter()
    data = load_reid_data(cache, meta)
    if data is None:
        data = build_reid_data(data_cfg, progress)
        save_reid_data(data, cache, meta)
        build_min = (time.perf_counter() - t0) / 60
    else:
        build_min = 0.0
    if progress:
        progress(f"data: {len(data.crops)} crops, {data.identity.max() + 1} identities, {data.group.max() + 1} groups")
    net, record = train_reid(data, train_cfg, progress=progress)
    info = {"data": asdict(data_cfg), "training_config": asdict(train_cfg),
            "training": {"command": command, "n_crops": len(data.crops), "n_identities": int(data.identity.max() + 1),
                         "n_groups": int(data.group.max() + 1), "build_minutes": build_min,
                         "train_minutes": record["minutes"], "steps_done": record["steps_done"],
                         "history": record["history"]}}
    return save_reid(net, out_dir, info)
