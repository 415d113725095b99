"""Training RinkNet on oracle-rendered frames (``rinkflow train``).

1. :func:`build_cache` renders clips with :mod:`tasks.synth` once (seeds, scenarios and camera
   modes varied: domain randomisation comes from the renderer's seeded lighting, jerseys,
   clutter, blur and noise) and stores frames resized to the network input plus their labels
   in one ``.npz`` file.
2. :func:`train` samples random crops with scale jitter (zoom), flips and colour jitter from
   the cache, fits the CenterNet-style losses with AdamW + cosine schedule on the CPU, and
   :func:`save_model` writes safetensors + ONNX + a manifest with sha256 checksums.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.rinknet import MANIFEST_NAME, ONNX_NAME, WEIGHTS_NAME, sha256_file
from tasks.detection.types import PERSON_CLASSES
from tasks.errors import InvalidArgumentError, ModelError
from tasks.rink import LANDMARK_GROUPS

#: a training sample: image (H, W, 3) uint8 at network-input size, boxes (N, 4) in its pixels,
#: box class (N,), box ignore (N,) bool, landmarks (M, 2) pixel centres, landmark group (M,)
Sample = tuple[
    npt.NDArray[np.uint8],
    npt.NDArray[np.float32],
    npt.NDArray[np.int64],
    npt.NDArray[np.bool_],
    npt.NDArray[np.float32],
    npt.NDArray[np.int64],
]


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run (printed into the model manifest)."""

    steps: int = 3000
    batch_size: int = 16
    crop_w: int = 320
    crop_h: int = 192
    lr: float = 2e-3
    weight_decay: float = 1e-4
    scale_min: float = 0.75
    scale_max: float = 1.4
    seed: int = 0
    num_threads: int = 2
    log_every: int = 50
    max_minutes: float = 40.0

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise InvalidArgumentError("steps/batch_size", (self.steps, self.batch_size), "integers >= 1")
        for name in ("crop_w", "crop_h"):
            v = getattr(self, name)
            if v <= 0 or v % 32:
                raise InvalidArgumentError(name, v, "a positive multiple of 32")
        if not 0 < self.scale_min <= self.scale_max:
            raise InvalidArgumentError("scale_min/scale_max", (self.scale_min, self.scale_max), "0 < min <= max")


@dataclass
class SampleCache:
    """Frames at network-input size with their labels, as flat arrays (see :func:`save_cache`)."""

    images: npt.NDArray[np.uint8]  # (F, H, W, 3)
    boxes: list[npt.NDArray[np.float32]]
    box_class: list[npt.NDArray[np.int64]]
    box_ignore: list[npt.NDArray[np.bool_]]
    points: list[npt.NDArray[np.float32]]
    point_group: list[npt.NDArray[np.int64]]
    info: list[dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.images)

    def sample(self, i: int) -> Sample:
        return (
            self.images[i],
            self.boxes[i],
            self.box_class[i],
            self.box_ignore[i],
            self.points[i],
            self.point_group[i],
        )


def _flat(arrs: list[npt.NDArray[Any]], width: int, dtype: Any) -> tuple[npt.NDArray[Any], npt.NDArray[np.int64]]:
    counts = np.array([len(a) for a in arrs], np.int64)
    flat = np.concatenate([np.asarray(a, dtype).reshape(-1, width) for a in arrs]) if arrs else np.zeros((0, width), dtype)
    return flat, counts


def _split(flat: npt.NDArray[Any], counts: npt.NDArray[np.int64]) -> list[npt.NDArray[Any]]:
    return list(np.split(flat, np.cumsum(counts)[:-1])) if len(counts) else []


def save_cache(cache: SampleCache, path: Path) -> None:
    """One ``.npz`` (uncompressed): images plus ragged labels flattened with per-frame counts."""
    boxes, nb = _flat(cache.boxes, 4, np.float32)
    bc, _ = _flat(cache.box_class, 1, np.int64)
    bi, _ = _flat(cache.box_ignore, 1, bool)
    pts, npnt = _flat(cache.points, 2, np.float32)
    pg, _ = _flat(cache.point_group, 1, np.int64)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".partial.npz")
    np.savez(
        tmp, images=cache.images, boxes=boxes, n_boxes=nb, box_class=bc[:, 0], box_ignore=bi[:, 0],
        points=pts, n_points=npnt, point_group=pg[:, 0], info=np.array(json.dumps(cache.info)),
    )
    tmp.replace(path)


def load_cache(path: Path) -> SampleCache:
    try:
        z = np.load(path)
        nb, npnt = z["n_boxes"], z["n_points"]
        return SampleCache(
            images=z["images"],
            boxes=_split(z["boxes"], nb),
            box_class=_split(z["box_class"], nb),
            box_ignore=_split(z["box_ignore"], nb),
            points=_split(z["points"], npnt),
            point_group=_split(z["point_group"], npnt),
            info=json.loads(str(z["info"])),
        )
    except (OSError, KeyError, ValueError) as exc:
        raise ModelError(f"training cache {path}: unreadable ({exc})") from exc


def cache_from_samples(samples: Iterable[tuple[Sample, dict[str, Any]]]) -> SampleCache:
    imgs, b, bc, bi, p, pg, info = [], [], [], [], [], [], []
    for (img, boxes, cls, ign, pts, grp), meta in samples:
        imgs.append(img)
        b.append(boxes)
        bc.append(cls)
        bi.append(ign)
        p.append(pts)
        pg.append(grp)
        info.append(meta)
    if not imgs:
        raise InvalidArgumentError("samples", 0, "at least one training frame")
    return SampleCache(np.stack(imgs), b, bc, bi, p, pg, info)


# --- augmentation ---------------------------------------------------------------------------


def augment(sample: Sample, cfg: TrainConfig, rng: np.random.Generator) -> Sample:
    """Scale jitter + random crop (cfg.crop_w × crop_h) + flip + colour/blur/noise jitter."""
    img, boxes, cls, ign, pts, grp = sample
    s = float(np.exp(rng.uniform(np.log(cfg.scale_min), np.log(cfg.scale_max))))
    H, W = img.shape[:2]
    nw, nh = max(cfg.crop_w, round(W * s)), max(cfg.crop_h, round(H * s))
    sx, sy = nw / W, nh / H
    im = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR if s > 1 else cv2.INTER_AREA)
    x0 = int(rng.integers(0, nw - cfg.crop_w + 1))
    y0 = int(rng.integers(0, nh - cfg.crop_h + 1))
    im = im[y0 : y0 + cfg.crop_h, x0 : x0 + cfg.crop_w]
    bx = boxes.astype(np.float32).copy()
    bx[:, [0, 2]] = bx[:, [0, 2]] * sx - x0
    bx[:, [1, 3]] = bx[:, [1, 3]] * sy - y0
    full_h = bx[:, 3] - bx[:, 1]
    full_w = bx[:, 2] - bx[:, 0]
    clipped = bx.copy()
    clipped[:, [0, 2]] = clipped[:, [0, 2]].clip(0, cfg.crop_w)
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(0, cfg.crop_h)
    area_keep = ((clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])) / np.maximum(full_w * full_h, 1e-6)
    inside = area_keep > 0.0
    ign2 = ign.copy() | (area_keep < 0.4)
    bx, cls2, ign2 = clipped[inside], cls[inside], ign2[inside]
    p = pts.astype(np.float32).copy()
    # pixel-centre coordinates: u' = (u + 0.5) * s - 0.5
    p[:, 0] = (p[:, 0] + 0.5) * sx - 0.5 - x0
    p[:, 1] = (p[:, 1] + 0.5) * sy - 0.5 - y0
    ok = (p[:, 0] >= -0.5) & (p[:, 0] < cfg.crop_w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < cfg.crop_h - 0.5)
    p, grp2 = p[ok], grp[ok]
    if rng.random() < 0.5:
        im = im[:, ::-1]
        bx = bx[:, [2, 1, 0, 3]] * np.array([-1, 1, -1, 1], np.float32) + np.array([cfg.crop_w, 0, cfg.crop_w, 0], np.float32)
        p[:, 0] = cfg.crop_w - 1 - p[:, 0]
    f: npt.NDArray[Any] = im.astype(np.float32)
    f = f * rng.uniform(0.7, 1.3) + rng.uniform(-25, 25)  # contrast, brightness
    f = f * rng.uniform(0.88, 1.12, size=3)[None, None, :]  # colour cast
    if rng.random() < 0.3:
        k = int(rng.choice([3, 5]))
        f = cv2.GaussianBlur(f, (k, k), 0)
    if rng.random() < 0.5:
        f = f + rng.normal(0, rng.uniform(1, 8), size=f.shape).astype(np.float32)
    im = np.clip(f, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(im), bx, cls2, ign2, p, grp2


# --- model files -----------------------------------------------------------------------------


def save_model(net: Any, out_dir: Path, info: dict[str, Any]) -> dict[str, Any]:
    """Write ``rinknet.safetensors``, ``rinknet.onnx`` and the manifest (with sha256s) to out_dir."""
    import torch
    from safetensors.torch import save_file

    from tasks.detection.rinknet_model import RinkNetExport

    out_dir.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    state = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    save_file(state, str(out_dir / WEIGHTS_NAME))
    cfg = net.config
    dummy = torch.zeros(1, cfg.input_h, cfg.input_w, 3, dtype=torch.uint8)
    torch.onnx.export(
        RinkNetExport(net).eval(),
        (dummy,),
        str(out_dir / ONNX_NAME),
        dynamo=False,
        input_names=["bgr"],
        output_names=["person_heat", "person_reg", "landmark_heat", "landmark_reg"],
        dynamic_axes={"bgr": {0: "batch"}},
        opset_version=17,
    )
    manifest = {
        "name": "rinknet",
        "config": cfg.to_dict(),
        "person_classes": list(PERSON_CLASSES),
        "landmark_groups": list(LANDMARK_GROUPS),
        "sha256": {n: sha256_file(out_dir / n) for n in (WEIGHTS_NAME, ONNX_NAME)},
        **info,
    }
    (out_dir / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def train(
    cache: SampleCache,
    cfg: TrainConfig,
    net: Any = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Fit RinkNet on ``cache`` for ``cfg.steps`` (or until ``cfg.max_minutes``).

    Returns the trained module (eval mode) and a log dict (loss history, time, steps done).
    """
    import torch

    from tasks.detection.rinknet_model import RinkNet, encode_targets, rinknet_loss

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.num_threads)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(cfg.seed)
    net = net if net is not None else RinkNet()
    net.train()
    n_p, n_l = net.config.n_person, net.config.n_landmark
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    warm = min(100, cfg.steps // 10 + 1)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda i: min(1.0, (i + 1) / warm) * 0.5 * (1 + np.cos(np.pi * min(i, cfg.steps) / cfg.steps)),
    )
    t0 = time.perf_counter()
    history: list[dict[str, float]] = []
    running: dict[str, float] = {}
    step = 0
    for step in range(1, cfg.steps + 1):
        idx = rng.integers(0, len(cache), size=cfg.batch_size)
        imgs, targets = [], []
        for i in idx:
            im, bx, bc, bi, p, pg = augment(cache.sample(int(i)), cfg, rng)
            imgs.append(im)
            targets.append(encode_targets(bx, bc, bi, p, pg, (cfg.crop_h, cfg.crop_w), n_p, n_l))
        x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255.0
        t = {k: torch.from_numpy(np.stack([d[k] for d in targets])) for k in targets[0]}
        person, landmark = net(x)
        loss, parts = rinknet_loss(person, landmark, t, n_p, n_l)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        sched.step()
        for k, v in parts.items():
            running[k] = running.get(k, 0.0) + v
        if step % cfg.log_every == 0 or step == cfg.steps:
            n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
            rec = {"step": float(step), "minutes": (time.perf_counter() - t0) / 60, **{k: v / n for k, v in running.items()}}
            history.append(rec)
            running = {}
            if progress:
                progress(" ".join(f"{k}={v:.3f}" for k, v in rec.items()))
        if (time.perf_counter() - t0) / 60 > cfg.max_minutes:
            if progress:
                progress(f"stopping at step {step}: max_minutes={cfg.max_minutes} reached")
            break
    net.eval()
    log = {"steps_done": step, "train_minutes": (time.perf_counter() - t0) / 60, "history": history, "train_config": asdict(cfg)}
    return net, log
