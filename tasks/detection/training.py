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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.rinknet import MANIFEST_NAME, ONNX_NAME, WEIGHTS_NAME, sha256_file
from tasks.detection.types import PERSON_CLASSES
from tasks.errors import InvalidArgumentError, ModelError
from tasks.rink import LANDMARK_GROUPS, group_values

#: a training sample: image (H, W, 3) uint8 at network-input size, boxes (N, 4) in its pixels,
#: box class (N,), box ignore (N,) bool, landmarks (M, 2) continuous pixels, landmark group (M,)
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
    """Scale jitter + random crop (cfg.crop_w × crop_h) + flip as one affine warp, then
    colour (per-channel LUT), blur and noise jitter. Labels follow exactly (continuous pixels)."""
    img, boxes, cls, ign, pts, grp = sample
    s = float(np.exp(rng.uniform(np.log(cfg.scale_min), np.log(cfg.scale_max))))
    H, W = img.shape[:2]
    cw, ch = cfg.crop_w, cfg.crop_h
    nw, nh = max(cw, round(W * s)), max(ch, round(H * s))
    sx, sy = nw / W, nh / H
    x0 = float(rng.integers(0, nw - cw + 1))
    y0 = float(rng.integers(0, nh - ch + 1))
    flip = bool(rng.random() < 0.5)
    # continuous coordinates: u' = u·sx − x0 (flipped: cw − u'); warpAffine works on pixel
    # centres (u − 0.5), hence the half-pixel terms
    if flip:
        M = np.array([[-sx, 0.0, cw - 0.5 - (0.5 * sx - x0)], [0.0, sy, 0.5 * sy - 0.5 - y0]])
    else:
        M = np.array([[sx, 0.0, 0.5 * sx - 0.5 - x0], [0.0, sy, 0.5 * sy - 0.5 - y0]])
    im = cv2.warpAffine(img, M, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    bx = boxes.astype(np.float64).copy()
    bx[:, [0, 2]] = bx[:, [0, 2]] * sx - x0
    bx[:, [1, 3]] = bx[:, [1, 3]] * sy - y0
    if flip:
        bx[:, [0, 2]] = cw - bx[:, [2, 0]]
    full_area = np.maximum((bx[:, 2] - bx[:, 0]) * (bx[:, 3] - bx[:, 1]), 1e-6)
    bx[:, [0, 2]] = bx[:, [0, 2]].clip(0, cw)
    bx[:, [1, 3]] = bx[:, [1, 3]].clip(0, ch)
    area_keep = (bx[:, 2] - bx[:, 0]) * (bx[:, 3] - bx[:, 1]) / full_area
    inside = area_keep > 0.0
    ign2 = (ign | (area_keep < 0.4))[inside]
    bx2, cls2 = bx[inside].astype(np.float32), cls[inside]
    p = pts.astype(np.float64).copy()
    p[:, 0] = p[:, 0] * sx - x0
    p[:, 1] = p[:, 1] * sy - y0
    if flip:
        p[:, 0] = cw - p[:, 0]
    ok = (p[:, 0] >= 0) & (p[:, 0] < cw) & (p[:, 1] >= 0) & (p[:, 1] < ch)
    p2, grp2 = p[ok].astype(np.float32), grp[ok]
    contrast = rng.uniform(0.7, 1.3)
    bright = rng.uniform(-25, 25)
    cast = rng.uniform(0.88, 1.12, size=3)
    lut = np.clip(np.arange(256, dtype=np.float64)[:, None] * contrast * cast[None, :] + bright, 0, 255)
    im = cv2.LUT(im, lut.astype(np.uint8).reshape(256, 1, 3))
    if rng.random() < 0.3:
        k = int(rng.choice([3, 5]))
        im = cv2.GaussianBlur(im, (k, k), 0)
    if rng.random() < 0.5:
        noise = np.empty(im.shape, np.int16)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        cv2.randn(noise, np.zeros(3), np.full(3, rng.uniform(1, 8)))
        im = np.clip(im.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(im), bx2, cls2, ign2, p2, grp2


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
        dynamic_axes={"bgr": {0: "batch", 1: "height", 2: "width"}},  # any multiple of 32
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


def _optimise(
    net: Any,
    cfg: Any,
    step_fn: Callable[[int], tuple[Any, dict[str, float]]],
    progress: Callable[[str], None] | None = None,
    log_extra: Callable[[], dict[str, float]] | None = None,
    after_step: Callable[[int], None] | None = None,
) -> tuple[int, float, list[dict[str, float]]]:
    """The loop the three trainers share: AdamW (``cfg.lr``, ``cfg.weight_decay``), linear
    warm-up, then a cosine schedule over whichever budget runs out first, ``cfg.steps`` or
    ``cfg.max_minutes`` (a run cut short by the time limit still anneals; the step count then
    depends on the machine); gradients clipped at norm 10. ``step_fn(step)`` draws a batch and
    returns (loss tensor, loss parts); every ``cfg.log_every`` steps the parts' means (plus
    ``log_extra()``) go to the history and ``progress``. Returns (steps done, minutes, history)."""
    import torch

    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    warm = min(100, cfg.steps // 10 + 1)
    t0 = time.perf_counter()
    history: list[dict[str, float]] = []
    running: dict[str, float] = {}
    step = 0
    for step in range(1, cfg.steps + 1):
        frac = max((step - 1) / cfg.steps, (time.perf_counter() - t0) / 60 / cfg.max_minutes)
        if frac >= 1.0:
            if progress:
                progress(f"stopping before step {step}: max_minutes={cfg.max_minutes} reached")
            step -= 1
            break
        lr = cfg.lr * min(1.0, step / warm) * 0.5 * (1 + np.cos(np.pi * frac))
        for group in opt.param_groups:
            group["lr"] = lr
        loss, parts = step_fn(step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        for k, v in parts.items():
            running[k] = running.get(k, 0.0) + v
        if step % cfg.log_every == 0 or step == cfg.steps:
            n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
            rec = {"step": float(step), "minutes": (time.perf_counter() - t0) / 60, "lr": lr,
                   **{k: v / n for k, v in running.items()}, **(log_extra() if log_extra else {})}
            history.append(rec)
            running = {}
            if progress:
                progress(" ".join(f"{k}={v:.3g}" for k, v in rec.items()))
        if after_step is not None:
            after_step(step)
    return step, (time.perf_counter() - t0) / 60, history


def train(
    cache: SampleCache,
    cfg: TrainConfig,
    net: Any = None,
    progress: Callable[[str], None] | None = None,
    checkpoint: Path | None = None,
    checkpoint_every: int = 500,
) -> tuple[Any, dict[str, Any]]:
    """Fit RinkNet on ``cache`` for ``cfg.steps`` (or until ``cfg.max_minutes``); every
    ``checkpoint_every`` steps the weights go to ``checkpoint`` (safetensors) when given.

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
    def one_step(_step: int) -> tuple[Any, dict[str, float]]:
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
        return loss, parts

    def save_checkpoint(step: int) -> None:
        if checkpoint is not None and step % checkpoint_every == 0:
            from safetensors.torch import save_file

            save_file({k: v.detach().contiguous() for k, v in net.state_dict().items()}, str(checkpoint))

    step, minutes, history = _optimise(net, cfg, one_step, progress, after_step=save_checkpoint)
    net.eval()
    log = {"steps_done": step, "train_minutes": minutes, "history": history, "train_config": asdict(cfg)}
    return net, log


# --- oracle data -----------------------------------------------------------------------------

#: true boxes less visible than this (share of body pixels) are "don't care" in training and evaluation
MIN_VISIBILITY = 0.3
#: true boxes shorter than this many pixels at 720p are "don't care"
MIN_HEIGHT_PX_720 = 10.0


def truth_labels(ft: Any, sx: float, sy: float) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64], npt.NDArray[np.bool_], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """Labels of one oracle ``FrameTruth`` scaled by (sx, sy): boxes (N, 4), class (N,),
    ignore (N,), visible landmarks (M, 2) and their group ids (M,)."""
    keep = np.asarray(ft.in_frame, bool) & np.isfinite(np.asarray(ft.xyxy, np.float64)).all(axis=1)
    xyxy = np.asarray(ft.xyxy, np.float64)[keep]
    lookup = {n: i for i, n in enumerate(PERSON_CLASSES)}
    cls = np.array([lookup[str(n)] for n in np.asarray(ft.class_name)[keep]], np.int64)
    h720 = (xyxy[:, 3] - xyxy[:, 1]) * 720.0 / ft.camera.height_px
    ignore = (np.asarray(ft.visibility, np.float64)[keep] < MIN_VISIBILITY) | (h720 < MIN_HEIGHT_PX_720)
    boxes = (xyxy * np.array([sx, sy, sx, sy])).astype(np.float32)
    vis = np.asarray(ft.lm_visible, bool)
    pts = (np.asarray(ft.lm_uv, np.float64)[vis] * np.array([sx, sy])).astype(np.float32)
    gl = {g: i for i, g in enumerate(LANDMARK_GROUPS)}
    grp = np.array([gl[str(g)] for g in np.asarray(ft.lm_group)[vis]], np.int64)
    return boxes, cls, ignore, pts, grp


def training_configs(n_clips: int, seed0: int = 1, n_frames: int = 120) -> list[Any]:
    """Varied oracle clips for training: camera modes cycled fixed/panning/zoom/zoom-or-panning,
    every 7th clip the study3 scenario, every 10th at 1920×1080; the rest drawn by
    :func:`tasks.synth.config.randomize` from the seed."""
    from tasks.synth.config import randomize

    modes = ("fixed", "panning", "zoom", "zoom", "panning", "fixed", "zoom")
    out = []
    for i in range(n_clips):
        seed = seed0 + i
        kw: dict[str, Any] = {"camera": modes[i % len(modes)]}
        if i % 10 == 9:
            kw.update(width=1920, height=1080)
        scenario = "study3" if i % 7 == 6 else "game"
        out.append(randomize(seed, scenario=scenario, n_frames=n_frames, **kw))
    return out


def render_samples(
    configs: Iterable[Any],
    frames_per_clip: int,
    input_wh: tuple[int, int],
    progress: Callable[[str], None] | None = None,
) -> Iterable[tuple[Sample, dict[str, Any]]]:
    """Render ``frames_per_clip`` evenly spread frames of each clip, resized to ``input_wh``."""
    from tasks.synth.clip import PreparedClip

    W, H = input_wh
    for ci, cfg in enumerate(configs):
        clip = PreparedClip(cfg)
        ks = np.linspace(0, cfg.n_frames - 1, frames_per_clip).round().astype(int)
        for k in sorted(set(ks.tolist())):
            img, ft = clip.render(int(k), cfg.jpeg_quality)
            sx, sy = W / img.shape[1], H / img.shape[0]
            small = np.asarray(cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA), np.uint8)
            boxes, cls, ign, pts, grp = truth_labels(ft, sx, sy)
            yield (small, boxes, cls, ign, pts, grp), {"clip_id": cfg.clip_id, "camera": cfg.camera, "frame": int(k)}
        if progress:
            progress(f"rendered clip {ci + 1}: {cfg.clip_id}")


def build_cache(
    path: Path,
    n_clips: int,
    frames_per_clip: int,
    input_wh: tuple[int, int] = (640, 352),
    seed0: int = 1,
    progress: Callable[[str], None] | None = None,
) -> SampleCache:
    """Render the training set once and store it at ``path`` (reused when present and matching)."""
    meta = {"n_clips": n_clips, "frames_per_clip": frames_per_clip, "input_wh": list(input_wh), "seed0": seed0}
    if path.is_file():
        cache = load_cache(path)
        if cache.info and cache.info[0].get("cache_meta") == meta:
            if progress:
                progress(f"reusing training cache {path} ({len(cache)} frames)")
            return cache
    cache = cache_from_samples(render_samples(training_configs(n_clips, seed0), frames_per_clip, input_wh, progress))
    cache.info[0]["cache_meta"] = meta
    save_cache(cache, path)
    return cache


def model_card(manifest: dict[str, Any], figures_md: str = "") -> str:
    """``models/MODEL_CARD.md`` text from a manifest (checksums, command, config) plus figures."""
    tr = manifest.get("training", {})
    cfg = manifest["config"]
    lines = [
        "# RinkNet — rinkflow's default person + landmark detector",
        "",
        "One small CNN (strides 4–32, top-down fusion to stride 4) with a CenterNet-style person head",
        f"({len(manifest.get('person_classes', []))} classes: {', '.join(manifest.get('person_classes', []))})",
        f"and a keypoint head for the {len(manifest.get('landmark_groups', []))} landmark groups of `tasks.rink.LANDMARK_GROUPS`.",
        f"Input: the frame resized to {cfg['input_w']}×{cfg['input_h']} (any source size); output stride 4.",
        "Trained only on frames rendered by the rinkflow oracle (`tasks.synth`), never on real footage:",
        "expect a domain gap on real broadcasts (use the `onnx_yolo` backend with real weights there).",
        "",
        "## Files and checksums (verified on every load)",
        "",
        "| file | sha256 |",
        "|---|---|",
        *[f"| `{n}` | `{h}` |" for n, h in manifest["sha256"].items()],
        "| `rinknet.json` | manifest: config, checksums, training log |",
        "",
        "## Reproduce",
        "",
        "```",
        str(tr.get("command", "rinkflow train")),
        "```",
        "",
        f"Data: {tr.get('data', {})}. Rendering took {tr.get('render_minutes', float('nan')):.1f} min "
        f"(0 when the cache was reused); training {tr.get('train_minutes', float('nan')):.1f} min for "
        f"{tr.get('steps_done', '?')} steps on this 2-core CPU shared with other jobs. The cosine schedule runs "
        "over whichever budget ends first (steps or `--max-minutes`), so on a faster machine the same "
        "command runs more steps.",
        "",
        f"Architecture: `{json.dumps(cfg)}`",
        "",
        f"Training config: `{json.dumps(tr.get('train_config', {}))}`",
        "",
        f"Final losses: `{json.dumps({k: round(v, 4) for k, v in tr.get('final_losses', {}).items()})}`",
    ]
    if figures_md:
        lines += ["", "## Measured (held-out oracle clips)", "", figures_md]
    return "\n".join(lines) + "\n"


# --- person refiner (second stage, tasks.detection.refine) -----------------------------------

#: refiner crop sources: jittered truth box, the shipped RinkNet's own detection, random background
REFINER_SOURCES = ("truth_jitter", "detection", "random_background")
#: contact targets farther than this (share of the box size, per axis) from the bottom-centre are
#: dropped (NaN): a box that caught only a sliver of the body says nothing about the skates
MAX_CONTACT_TARGET = 2.0


@dataclass(frozen=True)
class RefinerDataConfig:
    """How refiner training crops are drawn from each rendered frame.

    Attributes:
        jitters: jittered copies of each true (not "don't care") box; ``goalie_jitters`` for goalies.
        shift_sigma, scale_sigma: centre shift (share of the box size) and log-size jitter,
            mimicking RinkNet's localisation errors.
        pos_iou / neg_iou: a detection with IoU ≥ pos_iou to a true box takes its class and edges;
            below neg_iou to every box (don't-care ones included) it is background; in between skipped.
        max_background_dets: background detections kept per frame (highest scores first).
        random_background: random person-sized background boxes per frame.
        det_threshold: RinkNet score threshold for the detections used.
    """

    jitters: int = 2
    goalie_jitters: int = 8
    shift_sigma: float = 0.07
    scale_sigma: float = 0.12
    pos_iou: float = 0.45
    neg_iou: float = 0.25
    max_background_dets: int = 12
    random_background: int = 3
    det_threshold: float = 0.05


@dataclass
class RefinerData:
    """Refiner training crops: crops (N, h, w, 3) uint8, label (N,) int64 (``C`` = background),
    target (N, 4) float32 edge deltas (:func:`tasks.detection.refine.box_deltas`), source (N,) int64
    index into :data:`REFINER_SOURCES`, frame (N,) int64 index of the source frame, contact (N, 2)
    float32 ground-contact targets (:func:`tasks.detection.refine.contact_offsets` of the true
    ``foot_uv``; NaN for background crops and unusable targets) or None (caches built before)."""

    crops: npt.NDArray[np.uint8]
    label: npt.NDArray[np.int64]
    target: npt.NDArray[np.float32]
    source: npt.NDArray[np.int64]
    frame: npt.NDArray[np.int64]
    info: dict[str, Any] = field(default_factory=dict)
    contact: npt.NDArray[np.float32] | None = None

    def __len__(self) -> int:
        return len(self.label)

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".partial.npz")
        arrays: dict[str, Any] = {"crops": self.crops, "label": self.label, "target": self.target, "source": self.source,
                                  "frame": self.frame, "info": np.array(json.dumps(self.info))}
        if self.contact is not None:
            arrays["contact"] = self.contact
        np.savez(tmp, **arrays)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> RefinerData:
        try:
            z = np.load(path)
            contact = np.asarray(z["contact"], np.float32) if "contact" in z.files else None
            return cls(z["crops"], z["label"], z["target"], z["source"], z["frame"], json.loads(str(z["info"])), contact)
        except (OSError, KeyError, ValueError) as exc:
            raise ModelError(f"refiner training cache {path}: unreadable ({exc})") from exc


def _jitter_boxes(xyxy: npt.NDArray[np.float64], n: int, cfg: RefinerDataConfig, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """n jittered copies (len(xyxy)·n, 4) of boxes (N, 4), in the order box0×n, box1×n, …"""
    b = np.repeat(xyxy, n, axis=0)
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    cx = (b[:, 0] + b[:, 2]) / 2 + rng.normal(0, cfg.shift_sigma, len(b)) * w
    cy = (b[:, 1] + b[:, 3]) / 2 + rng.normal(0, cfg.shift_sigma, len(b)) * h
    w = w * np.exp(rng.normal(0, cfg.scale_sigma, len(b)))
    h = h * np.exp(rng.normal(0, cfg.scale_sigma, len(b)))
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)


def refiner_frame_samples(
    frame: npt.NDArray[np.uint8],
    ft: Any,
    det: Any,
    refiner_cfg: Any,
    cfg: RefinerDataConfig,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64], npt.NDArray[np.float32], npt.NDArray[np.int64],
           npt.NDArray[np.float32]]:
    """Training crops of one full-resolution frame (H, W, 3) with its oracle truth ``ft`` and
    RinkNet's detections ``det`` (:class:`Detections`): crops, label, target deltas, source and
    contact targets (the matched true object's ``foot_uv`` relative to the crop's box, also when
    its skates are hidden: the truth exists; NaN for background and for offsets beyond
    ± :data:`MAX_CONTACT_TARGET`)."""
    from tasks.detection.postprocess import box_iou
    from tasks.detection.refine import box_deltas, contact_offsets, crop_regions, extract_crops

    H, W = frame.shape[:2]
    bg = len(PERSON_CLASSES)
    boxes, cls, ign, _pts, _grp = truth_labels(ft, 1.0, 1.0)
    boxes64 = boxes.astype(np.float64)
    # the true contact points of the same objects (truth_labels' selection)
    kept = np.asarray(ft.in_frame, bool) & np.isfinite(np.asarray(ft.xyxy, np.float64)).all(axis=1)
    foot = np.asarray(ft.foot_uv, np.float64)[kept]
    good = ~ign
    parts_box: list[npt.NDArray[np.float64]] = []
    parts_label: list[npt.NDArray[np.int64]] = []
    parts_target: list[npt.NDArray[np.float32]] = []
    parts_src: list[npt.NDArray[np.int64]] = []
    parts_contact: list[npt.NDArray[np.float32]] = []

    def contact_target(xyxy: npt.NDArray[np.float64], uv: npt.NDArray[np.float64]) -> npt.NDArray[np.float32]:
        t = contact_offsets(xyxy, uv)
        t[~(np.abs(t) <= MAX_CONTACT_TARGET).all(axis=1)] = np.nan  # non-finite or far outside
        return t

    # 1. jittered truth boxes (goalies more often: they are rare)
    for is_goalie in (False, True):
        sel = np.flatnonzero(good & (np.isin(cls, [2, 3]) == is_goalie))
        if not len(sel):
            continue
        n = cfg.goalie_jitters if is_goalie else cfg.jitters
        jb = _jitter_boxes(boxes64[sel], n, cfg, rng)
        jb[:, [0, 2]] = jb[:, [0, 2]].clip(0, W)
        jb[:, [1, 3]] = jb[:, [1, 3]].clip(0, H)
        ok = ((jb[:, 2] - jb[:, 0]) >= 2) & ((jb[:, 3] - jb[:, 1]) >= 4)
        true_rep = np.repeat(boxes64[sel], n, axis=0)
        parts_box.append(jb[ok])
        parts_label.append(np.repeat(cls[sel], n)[ok])
        parts_target.append(box_deltas(jb[ok], true_rep[ok]))
        parts_src.append(np.zeros(int(ok.sum()), np.int64))
        parts_contact.append(contact_target(jb[ok], np.repeat(foot[sel], n, axis=0)[ok]))
    # 2. the detector's own boxes, matched to the truth
    if len(det):
        dx = det.xyxy.astype(np.float64)
        iou = box_iou(dx, boxes64) if len(boxes64) else np.zeros((len(dx), 0))
        best = iou.argmax(axis=1) if iou.shape[1] else np.zeros(len(dx), np.int64)
        best_iou = iou.max(axis=1) if iou.shape[1] else np.zeros(len(dx))
        pos = np.flatnonzero((best_iou >= cfg.pos_iou) & good[best] if iou.shape[1] else np.zeros(0, np.int64))
        neg = np.flatnonzero(best_iou < cfg.neg_iou)
        neg = neg[np.argsort(-det.score[neg], kind="stable")][: cfg.max_background_dets]
        parts_box += [dx[pos], dx[neg]]
        parts_label += [cls[best[pos]], np.full(len(neg), bg, np.int64)]
        parts_target += [box_deltas(dx[pos], boxes64[best[pos]]), np.zeros((len(neg), 4), np.float32)]
        parts_src += [np.ones(len(pos), np.int64), np.ones(len(neg), np.int64)]
        parts_contact += [contact_target(dx[pos], foot[best[pos]]), np.full((len(neg), 2), np.nan, np.float32)]
    # 3. random person-shaped background boxes away from every true box
    if cfg.random_background:
        hs = (boxes64[:, 3] - boxes64[:, 1]) if len(boxes64) else np.array([H / 8.0])
        k = cfg.random_background * 4
        h = rng.choice(hs, k) * np.exp(rng.normal(0, 0.3, k))
        w = h * rng.uniform(0.3, 0.8, k)
        x0 = rng.uniform(0, W, k) - w / 2
        y0 = rng.uniform(0, H, k) - h / 2
        rb = np.stack([x0, y0, x0 + w, y0 + h], axis=1)
        rb[:, [0, 2]] = rb[:, [0, 2]].clip(0, W)
        rb[:, [1, 3]] = rb[:, [1, 3]].clip(0, H)
        ok = ((rb[:, 2] - rb[:, 0]) >= 4) & ((rb[:, 3] - rb[:, 1]) >= 8)
        if len(boxes64):
            ok &= box_iou(rb, boxes64).max(axis=1) < 0.15
        rb = rb[ok][: cfg.random_background]
        parts_box.append(rb)
        parts_label.append(np.full(len(rb), bg, np.int64))
        parts_target.append(np.zeros((len(rb), 4), np.float32))
        parts_src.append(np.full(len(rb), 2, np.int64))
        parts_contact.append(np.full((len(rb), 2), np.nan, np.float32))
    all_box = np.concatenate(parts_box) if parts_box else np.zeros((0, 4))
    crops = extract_crops(frame, crop_regions(all_box, refiner_cfg.margin), (refiner_cfg.crop_w, refiner_cfg.crop_h))
    return (
        crops,
        np.concatenate(parts_label).astype(np.int64) if parts_label else np.zeros(0, np.int64),
        np.concatenate(parts_target).astype(np.float32) if parts_target else np.zeros((0, 4), np.float32),
        np.concatenate(parts_src).astype(np.int64) if parts_src else np.zeros(0, np.int64),
        np.concatenate(parts_contact).astype(np.float32) if parts_contact else np.zeros((0, 2), np.float32),
    )


def _shipped_rinknet_onnx_sha() -> str:
    """sha256 of the shipped ``models/rinknet.onnx`` per its manifest ("" without one): second-stage
    training caches are keyed by it, since they hold RinkNet's own outputs."""
    from tasks.detection.rinknet import MODELS_DIR

    if not (MODELS_DIR / MANIFEST_NAME).is_file():
        return ""
    sha: str = json.loads((MODELS_DIR / MANIFEST_NAME).read_text()).get("sha256", {}).get(ONNX_NAME, "")
    return sha


def _reusable_cache(path: Path, load: Callable[[Path], Any], meta: dict[str, Any],
                    progress: Callable[[str], None] | None, what: str) -> Any:
    """The training cache at ``path`` when it exists and was built with settings ``meta``, else None."""
    if not path.is_file():
        return None
    cached = load(path)
    if cached.info.get("cache_meta") != meta:
        return None
    if progress:
        progress(f"reusing {what} {path} ({len(cached)} crops)")
    return cached


def build_refiner_cache(
    path: Path,
    n_clips: int,
    frames_per_clip: int,
    seed0: int,
    refiner_cfg: Any,
    detector: Any,
    data_cfg: RefinerDataConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> RefinerData:
    """Render ``n_clips`` oracle clips (:func:`training_configs` from ``seed0``; full resolution),
    run ``detector`` (RinkNet) on each sampled frame and store the refiner's training crops at
    ``path`` (reused when present and its settings match)."""
    from tasks.synth.clip import PreparedClip

    data_cfg = data_cfg or RefinerDataConfig()
    meta = {"n_clips": n_clips, "frames_per_clip": frames_per_clip, "seed0": seed0, "refiner": refiner_cfg.to_dict(),
            "data": asdict(data_cfg), "rinknet_onnx_sha256": _shipped_rinknet_onnx_sha(),
            "detector_person_threshold": getattr(getattr(detector, "decode", None), "person_threshold", None),
            "contact_targets": True}
    cached = _reusable_cache(path, RefinerData.load, meta, progress, "refiner training cache")
    if cached is not None:
        return cached
    rng = np.random.default_rng([seed0, 0x2EF1])
    crops, label, target, source, frame_idx, contact = [], [], [], [], [], []
    n_frames = 0
    t0 = time.perf_counter()
    for ci, cfg in enumerate(training_configs(n_clips, seed0)):
        clip = PreparedClip(cfg)
        ks = sorted(set(np.linspace(0, cfg.n_frames - 1, frames_per_clip).round().astype(int).tolist()))
        rendered = [clip.render(int(k), cfg.jpeg_quality) for k in ks]
        dets = detector.detect([img for img, _ in rendered])
        for (img, ft), d in zip(rendered, dets, strict=True):
            d = d[np.flatnonzero(d.score >= data_cfg.det_threshold)]
            c, lab, tg, src, con = refiner_frame_samples(img, ft, d, refiner_cfg, data_cfg, rng)
            contact.append(con)
            crops.append(c)
            label.append(lab)
            target.append(tg)
            source.append(src)
            frame_idx.append(np.full(len(lab), n_frames, np.int64))
            n_frames += 1
        if progress and (ci + 1) % 8 == 0:
            progress(f"refiner data: clip {ci + 1}/{n_clips}, {sum(len(x) for x in label)} crops")
    data = RefinerData(
        np.concatenate(crops), np.concatenate(label), np.concatenate(target), np.concatenate(source),
        np.concatenate(frame_idx), {"cache_meta": meta, "frames": n_frames, "build_minutes": (time.perf_counter() - t0) / 60},
        np.concatenate(contact),
    )
    data.save(path)
    return data


@dataclass(frozen=True)
class RefinerTrainConfig:
    """Everything that determines a refiner training run (printed into its manifest)."""

    steps: int = 4000
    batch_size: int = 128
    lr: float = 3e-3
    weight_decay: float = 1e-4
    box_weight: float = 2.0
    class_balance: float = 0.5
    seed: int = 0
    num_threads: int = 1
    log_every: int = 100
    max_minutes: float = 12.0
    #: weight of the contact head's smooth-L1 (used when the net has the head and the data targets)
    contact_weight: float = 2.0

    def __post_init__(self) -> None:
        if self.contact_weight < 0:
            raise InvalidArgumentError("contact_weight", self.contact_weight, "a number >= 0")
        if self.steps < 1 or self.batch_size < 1:
            raise InvalidArgumentError("steps/batch_size", (self.steps, self.batch_size), "integers >= 1")
        if not 0.0 <= self.class_balance <= 1.0:
            raise InvalidArgumentError("class_balance", self.class_balance, "a number in [0, 1]")
        if self.max_minutes <= 0:
            raise InvalidArgumentError("max_minutes", self.max_minutes, "a positive number")


def augment_crops(
    crops: npt.NDArray[np.uint8], target: npt.NDArray[np.float32], rng: np.random.Generator,
    contact: npt.NDArray[np.float32] | None = None,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], npt.NDArray[np.float32] | None]:
    """Batch augmentation: horizontal flip (edge deltas and contact offsets follow), mild
    brightness/contrast (team colours must survive), blur and noise. crops (B, h, w, 3) uint8,
    target (B, 4), contact (B, 2) or None. Returns (crops, target, contact)."""
    out = crops.copy()
    tg = target.copy()
    flip = rng.random(len(out)) < 0.5
    out[flip] = out[flip][:, :, ::-1]
    tg[flip] = np.stack([-target[flip, 2], target[flip, 1], -target[flip, 0], target[flip, 3]], axis=1)
    con = None
    if contact is not None:
        con = contact.copy()
        con[flip, 0] = -contact[flip, 0]  # u offset from the centre column mirrors; v stays
    f = out.astype(np.float32)
    contrast = rng.uniform(0.8, 1.2, (len(out), 1, 1, 1)).astype(np.float32)
    bright = rng.uniform(-20, 20, (len(out), 1, 1, 1)).astype(np.float32)
    f = (f - np.float32(128.0)) * contrast + np.float32(128.0) + bright
    noisy = rng.random(len(out)) < 0.4
    if noisy.any():
        f[noisy] += rng.normal(0, 1, f[noisy].shape).astype(np.float32) * rng.uniform(1, 6, (int(noisy.sum()), 1, 1, 1)).astype(np.float32)
    out = np.clip(f, 0, 255).astype(np.uint8)
    for i in np.flatnonzero(rng.random(len(out)) < 0.2):
        out[i] = cv2.GaussianBlur(out[i], (3, 3), 0)
    return out, tg, con


def train_refiner(
    data: RefinerData,
    cfg: RefinerTrainConfig,
    net: Any = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Fit the refiner (:class:`~tasks.detection.refine_model.PersonRefiner`) on ``data`` with
    class-balanced sampling (weight ∝ class frequency^−class_balance), AdamW + cosine schedule
    over whichever of ``steps`` / ``max_minutes`` ends first. A net with the contact head also
    learns ``data.contact`` (``cfg.contact_weight``; the data must then carry contact targets).
    ``net`` may come initialised (fine-tuning, :func:`init_refiner_from`). Returns (net in eval
    mode, log)."""
    import torch

    from tasks.detection.refine_model import PersonRefiner, refiner_loss

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.num_threads)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(cfg.seed)
    net = net if net is not None else PersonRefiner()
    with_contact = getattr(net, "contact", None) is not None
    if with_contact and data.contact is None:
        raise ModelError("train_refiner: the net has a contact head but the training data has no contact targets "
                         "(rebuild the refiner cache)")
    net.train()
    counts = np.bincount(data.label, minlength=len(PERSON_CLASSES) + 1).astype(np.float64)
    w = np.power(np.maximum(counts, 1.0), -cfg.class_balance)[data.label]
    p = w / w.sum()
    acc = [0, 0]  # correct, seen since the last log record

    def one_step(_step: int) -> tuple[Any, dict[str, float]]:
        idx = np.sort(rng.choice(len(data), size=cfg.batch_size, p=p))
        crops, tg, con = augment_crops(data.crops[idx], data.target[idx], rng,
                                       data.contact[idx] if with_contact and data.contact is not None else None)
        x = torch.from_numpy(crops).permute(0, 3, 1, 2).float() / 255.0
        label = torch.from_numpy(data.label[idx])
        out = net(x)
        logits, delta = out[0], out[1]
        loss, parts = refiner_loss(logits, delta, label, torch.from_numpy(tg), cfg.box_weight,
                                   out[2] if with_contact else None,
                                   torch.from_numpy(con) if con is not None else None, cfg.contact_weight)
        acc[0] += int((logits.argmax(1) == label).sum())
        acc[1] += len(label)
        return loss, parts

    def train_acc() -> dict[str, float]:
        out = {"train_acc": acc[0] / max(acc[1], 1)}
        acc[0] = acc[1] = 0
        return out

    step, minutes, history = _optimise(net, cfg, one_step, progress, log_extra=train_acc)
    net.eval()
    log = {"steps_done": step, "train_minutes": minutes, "history": history,
           "train_config": asdict(cfg), "class_counts": counts.astype(int).tolist()}
    return net, log


def init_refiner_from(net: Any, model_dir: Path) -> dict[str, Any]:
    """Fine-tuning start: copy the weights of the refiner in ``model_dir`` (verified
    safetensors) into ``net`` (same architecture except the contact head, which a refiner
    without it leaves at its small initialisation). Returns a record for the manifest."""
    from safetensors.torch import load_file

    from tasks.detection.refine import REFINER_WEIGHTS, load_refiner_manifest, verified_refiner_path

    manifest = load_refiner_manifest(model_dir)
    src_cfg = {k: v for k, v in manifest["config"].items() if k != "contact_head"}
    own_cfg = {k: v for k, v in net.config.to_dict().items() if k != "contact_head"}
    if src_cfg != own_cfg:
        raise ModelError(f"refiner init {model_dir}: architecture {src_cfg} differs from the one trained {own_cfg}")
    path = verified_refiner_path(model_dir, REFINER_WEIGHTS)
    try:
        missing, unexpected = net.load_state_dict(load_file(str(path)), strict=False)
    except Exception as exc:  # safetensors / torch raise their own error types
        raise ModelError(f"refiner init {path}: cannot load weights ({exc})") from exc
    if unexpected or any(not k.startswith("contact.") for k in missing):
        raise ModelError(f"refiner init {path}: weights do not fit (missing {missing}, unexpected {unexpected})")
    return {"init_from": str(model_dir), "init_sha256": manifest["sha256"].get(REFINER_WEIGHTS),
            "init_new_keys": list(missing)}


def save_refiner(net: Any, out_dir: Path, info: dict[str, Any]) -> dict[str, Any]:
    """Write ``refiner.safetensors``, ``refiner.onnx`` and ``refiner.json`` (config, sha256s,
    ``info``) to out_dir."""
    import torch
    from safetensors.torch import save_file

    from tasks.detection.refine import REFINER_MANIFEST, REFINER_ONNX, REFINER_WEIGHTS
    from tasks.detection.refine_model import RefinerExport

    out_dir.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    save_file({k: v.detach().contiguous() for k, v in net.state_dict().items()}, str(out_dir / REFINER_WEIGHTS))
    cfg = net.config
    dummy = torch.zeros(2, cfg.crop_h, cfg.crop_w, 3, dtype=torch.uint8)
    outputs = ["prob", "delta", *(["contact"] if cfg.contact_head else [])]
    torch.onnx.export(
        RefinerExport(net).eval(),
        (dummy,),
        str(out_dir / REFINER_ONNX),
        dynamo=False,
        input_names=["crops_bgr"],
        output_names=outputs,
        dynamic_axes={"crops_bgr": {0: "n"}, **{o: {0: "n"} for o in outputs}},
        opset_version=17,
    )
    manifest = {
        "name": "refiner",
        "config": cfg.to_dict(),
        "classes": [*PERSON_CLASSES, "background"],
        "sha256": {n: sha256_file(out_dir / n) for n in (REFINER_WEIGHTS, REFINER_ONNX)},
        **info,
    }
    (out_dir / REFINER_MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def load_refiner_torch(model_dir: Path) -> Any:
    """The refiner torch module (eval mode) from verified safetensors weights in ``model_dir``."""
    from safetensors.torch import load_file

    from tasks.detection.refine import REFINER_WEIGHTS, load_refiner_manifest, verified_refiner_path
    from tasks.detection.refine_model import PersonRefiner, RefinerConfig

    manifest = load_refiner_manifest(model_dir)
    path = verified_refiner_path(model_dir, REFINER_WEIGHTS)
    net = PersonRefiner(RefinerConfig.from_dict(manifest["config"]))
    try:
        net.load_state_dict(load_file(str(path)))
    except Exception as exc:  # safetensors raises its own error types
        raise ModelError(f"refiner model file {path}: cannot load weights ({exc})") from exc
    return net.eval()


def refiner_model_card(manifest: dict[str, Any], figures_md: str = "") -> str:
    """The refiner's section of ``models/MODEL_CARD.md`` from its manifest plus figures."""
    tr = manifest.get("training", {})
    data = tr.get("data", {})
    cfg = manifest["config"]
    lines = [
        "## Person refiner (second stage) — `refiner.*`",
        "",
        f"A tiny CNN over a {cfg['crop_w']}×{cfg['crop_h']} crop of the **full-resolution** frame around each "
        f"RinkNet person box (box expanded by {cfg['margin']:g}× its size per side, black beyond the image): "
        f"softmax over {', '.join(manifest.get('classes', []))} and four box-edge corrections"
        + (" plus the skater's ground-contact point (`Detections.contact_uv`, offsets from the box's bottom-centre "
           "in box widths/heights; the oracle's `foot_uv`, the body centre's projection on the ice)"
           if cfg.get("contact_head") else "")
        + ". Final score = RinkNet score^det_power × p(class); `RinkNetDetector(refine=False)` turns it off.",
        "",
        "| file | sha256 |",
        "|---|---|",
        *[f"| `{n}` | `{h}` |" for n, h in manifest["sha256"].items()],
        "| `refiner.json` | manifest: config, checksums, decoding, the RinkNet weights it learnt from, training log |",
        "",
        "```",
        str(tr.get("command", "rinkflow train --stage refiner")),
        "```",
        "",
        f"Data: {data.get('clips')} oracle clips (seeds {data.get('seed0')}–{(data.get('seed0') or 0) + (data.get('clips') or 1) - 1}, "
        f"never seen by RinkNet, far from the held-out ≥ 100000) × {data.get('frames_per_clip')} frames = {data.get('frames')} "
        f"frames → {data.get('crops')} crops (jittered true boxes, goalies 4× as often; RinkNet's own detections "
        "matched to the truth; unmatched detections and random boxes as background). "
        f"Building them took {tr.get('data_minutes', float('nan')):.1f} min, training {tr.get('train_minutes', float('nan')):.1f} min "
        f"for {tr.get('steps_done', '?')} steps (1 thread) on this shared 2-core CPU.",
        "",
        f"Architecture: `{json.dumps(cfg)}`; decoding: `{json.dumps(manifest.get('decode', {}))}`",
        "",
        f"Training config: `{json.dumps(tr.get('train_config', {}))}`",
        "",
        f"Final losses: `{json.dumps({k: round(v, 4) for k, v in tr.get('final_losses', {}).items()})}`",
    ]
    if figures_md:
        lines += ["", figures_md]
    return "\n".join(lines) + "\n"


# --- landmark point refiner (second stage, tasks.detection.landmark_point) -------------------

#: camera modes of the landmark refiner's training clips: 3/8 zoomed-in, 3/8 panning (few landmarks
#: each; circle points there need the most training), 2/8 fixed
LANDMARK_POINT_MODES = ("zoom", "panning", "fixed", "zoom", "panning", "zoom", "panning", "fixed")


@dataclass(frozen=True)
class LandmarkPointDataConfig:
    """How landmark refiner training crops are drawn from each rendered frame (px at 1280 wide).

    Attributes:
        truth_crops: crops per visible landmark, centred at the landmark + a uniform shift of at
            most ``jitter_px`` per axis (inference crops are centred on candidates up to the cover
            distance from a landmark).
        jitter_px: see ``truth_crops``.
        false_crops: crops per frame centred on RinkNet points (after the geometry pass) farther
            than ``false_px`` from every visible landmark of their group (its false peaks), ±2 px.
        false_px: see ``false_crops``.
        random_crops: crops per frame at random image positions.
        max_truth_crops: truth-centred crops per frame at most (a random subset beyond).
        group_truth_crops: per-group overrides of ``truth_crops``, ``((group, n), ...)`` (e.g.
            ``(("circle_point", 3),)``: three jittered crops around every visible circle point; a
            dict or list of pairs is accepted, stored sorted). Crops of the override groups are
            kept first when ``max_truth_crops`` cuts, the cut itself is ``max_truth_crops`` plus
            the override crops beyond one per point.
    """

    truth_crops: int = 1
    jitter_px: float = 22.0
    false_crops: int = 8
    false_px: float = 6.0
    random_crops: int = 3
    max_truth_crops: int = 40
    group_truth_crops: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        norm = group_values("group_truth_crops", self.group_truth_crops, int)
        object.__setattr__(self, "group_truth_crops", norm)
        for g, n in norm:
            if n < 0:
                raise InvalidArgumentError("group_truth_crops", (g, n), "crops >= 0")
        for name in ("truth_crops", "false_crops", "random_crops", "max_truth_crops"):
            if getattr(self, name) < 0:
                raise InvalidArgumentError(name, getattr(self, name), "an integer >= 0")
        if not self.jitter_px >= 0 or not self.false_px > 0:
            raise InvalidArgumentError("jitter_px/false_px", (self.jitter_px, self.false_px), "jitter >= 0, false_px > 0")

    def crops_per_point(self, groups: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """Truth-centred crops per visible landmark of group indices ``groups`` (into LANDMARK_GROUPS)."""
        per = np.full(len(LANDMARK_GROUPS), self.truth_crops, np.int64)
        for g, n in self.group_truth_crops:
            per[LANDMARK_GROUPS.index(g)] = n
        return per[np.asarray(groups, np.int64)]

    def cache_meta(self) -> dict[str, Any]:
        """The settings a cache is keyed by: every field, less ``group_truth_crops`` when empty (so
        caches built before that field existed stay reusable), as JSON values."""
        d: dict[str, Any] = asdict(self)
        if not self.group_truth_crops:
            d.pop("group_truth_crops")
        else:
            d["group_truth_crops"] = [list(x) for x in self.group_truth_crops]
        return d


@dataclass
class LandmarkPointData:
    """Landmark refiner training crops: fine / context (N, c, c, 3) uint8, the visible landmarks
    in each fine crop's pixels (flat (P, 2) float32 + group (P,) + per-crop counts (N,)), the
    in-image landmarks hidden by a body or the boards (flat (Q, 2), group (Q,), counts (N,)),
    camera mode (N,) int64 (index into ``("fixed", "panning", "zoom")``) and source (N,) int64
    (0 truth-centred, 1 false RinkNet point, 2 random)."""

    fine: npt.NDArray[np.uint8]
    context: npt.NDArray[np.uint8]
    points: npt.NDArray[np.float32]
    point_group: npt.NDArray[np.int64]
    n_points: npt.NDArray[np.int64]
    ignore: npt.NDArray[np.float32]
    ignore_group: npt.NDArray[np.int64]
    n_ignore: npt.NDArray[np.int64]
    mode: npt.NDArray[np.int64]
    source: npt.NDArray[np.int64]
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_samples(cls, fines: Sequence[npt.NDArray[np.uint8]], ctxs: Sequence[npt.NDArray[np.uint8]],
                     labels: Sequence[tuple[Any, ...]], mode: Sequence[npt.NDArray[np.int64]],
                     sources: Sequence[npt.NDArray[np.int64]], info: dict[str, Any]) -> LandmarkPointData:
        """A cache from per-frame sample batches (:func:`landmark_point_frame_samples`' crops,
        its per-crop labels ``(points, groups, ignore points, ignore groups)``, modes, sources)."""
        return cls(
            np.concatenate(fines), np.concatenate(ctxs),
            np.concatenate([lab[0] for lab in labels]).reshape(-1, 2).astype(np.float32),
            np.concatenate([lab[1] for lab in labels]).astype(np.int64),
            np.array([len(lab[0]) for lab in labels], np.int64),
            np.concatenate([lab[2] for lab in labels]).reshape(-1, 2).astype(np.float32),
            np.concatenate([lab[3] for lab in labels]).astype(np.int64),
            np.array([len(lab[2]) for lab in labels], np.int64),
            np.concatenate(mode), np.concatenate(sources), info,
        )

    def __post_init__(self) -> None:
        self._p0 = np.concatenate([[0], np.cumsum(self.n_points)]).astype(np.int64)
        self._q0 = np.concatenate([[0], np.cumsum(self.n_ignore)]).astype(np.int64)

    def __len__(self) -> int:
        return len(self.fine)

    def crop_points(self, i: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
        """Visible points (M, 2), groups (M,), hidden points (K, 2), groups (K,) of crop ``i``."""
        a, b = self._p0[i], self._p0[i + 1]
        c, d = self._q0[i], self._q0[i + 1]
        return self.points[a:b], self.point_group[a:b], self.ignore[c:d], self.ignore_group[c:d]

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".partial.npz")
        np.savez(tmp, fine=self.fine, context=self.context, points=self.points, point_group=self.point_group,
                 n_points=self.n_points, ignore=self.ignore, ignore_group=self.ignore_group, n_ignore=self.n_ignore,
                 mode=self.mode, source=self.source, info=np.array(json.dumps(self.info)))
        tmp.replace(path)

    @classmethod
    def concat(cls, parts: Sequence[LandmarkPointData]) -> LandmarkPointData:
        """One training set from several caches (crops in order; ``info["parts"]`` holds each
        part's info, ``info["frames"]`` and ``info["build_minutes"]`` their sums)."""
        if not parts:
            raise InvalidArgumentError("parts", parts, "at least one LandmarkPointData")
        if len(parts) == 1:
            return parts[0]
        cat = {name: np.concatenate([getattr(d, name) for d in parts]) for name in (
            "fine", "context", "points", "point_group", "n_points", "ignore", "ignore_group", "n_ignore", "mode", "source")}
        info = {"parts": [d.info for d in parts], "frames": sum(int(d.info.get("frames", 0)) for d in parts),
                "build_minutes": sum(float(d.info.get("build_minutes", 0.0)) for d in parts)}
        return cls(**cat, info=info)

    @classmethod
    def load(cls, path: Path) -> LandmarkPointData:
        try:
            z = np.load(path)
            return cls(z["fine"], z["context"], z["points"], z["point_group"], z["n_points"], z["ignore"],
                       z["ignore_group"], z["n_ignore"], z["mode"], z["source"], json.loads(str(z["info"])))
        except (OSError, KeyError, ValueError) as exc:
            raise ModelError(f"landmark refiner training cache {path}: unreadable ({exc})") from exc


def landmark_point_configs(n_clips: int, seed0: int, n_frames: int = 120,
                           modes: Sequence[str] = LANDMARK_POINT_MODES) -> list[Any]:
    """Oracle clips for the landmark refiner: camera modes cycled per ``modes`` (default
    :data:`LANDMARK_POINT_MODES`), every 7th clip the study3 scenario, every 10th at 1920×1080,
    the rest drawn from the seed."""
    from tasks.synth.config import randomize

    if not modes or any(m not in ("fixed", "panning", "zoom") for m in modes):
        raise InvalidArgumentError("modes", modes, "camera modes among fixed, panning, zoom")
    out = []
    for i in range(n_clips):
        kw: dict[str, Any] = {"camera": modes[i % len(modes)]}
        if i % 10 == 9:
            kw.update(width=1920, height=1080)
        out.append(randomize(seed0 + i, scenario="study3" if i % 7 == 6 else "game", n_frames=n_frames, **kw))
    return out


def frame_truth_points(ft: Any, W: int, H: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_],
                                                        npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """One frame's oracle landmarks as arrays: pixel points, visible, group index (in
    ``LANDMARK_GROUPS``) and inside the ``W``×``H`` image (finite and in bounds)."""
    uv_all = np.asarray(ft.lm_uv, np.float64)
    vis = np.asarray(ft.lm_visible, bool)
    gl = {g: i for i, g in enumerate(LANDMARK_GROUPS)}
    grp_all = np.array([gl[str(g)] for g in np.asarray(ft.lm_group)], np.int64)
    with np.errstate(invalid="ignore"):
        inimg = np.isfinite(uv_all).all(axis=1) & (uv_all[:, 0] >= 0) & (uv_all[:, 0] < W) & (uv_all[:, 1] >= 0) & (uv_all[:, 1] < H)
    return uv_all, vis, grp_all, inimg


def landmark_point_frame_samples(
    frame: npt.NDArray[np.uint8],
    ft: Any,
    first: Any,
    point_cfg: Any,
    cfg: LandmarkPointDataConfig,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8], list[tuple[npt.NDArray[np.float32], npt.NDArray[np.int64], npt.NDArray[np.float32], npt.NDArray[np.int64]]], npt.NDArray[np.int64]]:
    """Training crops of one full-resolution frame (H, W, 3) with its oracle truth ``ft`` and
    RinkNet's landmark points ``first``: fine crops, context crops, per crop (visible points,
    groups, hidden points, groups) in fine-crop pixels, and the source of each crop."""
    from tasks.detection.landmark_point import crop_side_px, extract_point_crops

    H, W = frame.shape[:2]
    px = W / 1280.0
    uv_all, vis, grp_all, inimg = frame_truth_points(ft, W, H)
    gl = {g: i for i, g in enumerate(LANDMARK_GROUPS)}
    hidden = inimg & ~vis
    tv, tg = uv_all[vis], grp_all[vis]
    centres: list[npt.NDArray[np.float64]] = []
    sources: list[int] = []
    # 1. around visible landmarks
    reps = cfg.crops_per_point(tg) if len(tv) else np.zeros(0, np.int64)
    if reps.sum():
        c = np.repeat(tv, reps, axis=0) + rng.uniform(-cfg.jitter_px, cfg.jitter_px, (int(reps.sum()), 2)) * px
        if cfg.group_truth_crops:
            # override groups first, then the rest, each in random order; the cap grows by the
            # override groups' crops beyond one per point
            over = np.isin(np.repeat(tg, reps), [LANDMARK_GROUPS.index(g) for g, _ in cfg.group_truth_crops])
            order = np.concatenate([rng.permutation(np.flatnonzero(over)), rng.permutation(np.flatnonzero(~over))])
            cap = cfg.max_truth_crops + int(np.maximum(reps - 1, 0)[np.isin(tg, [LANDMARK_GROUPS.index(g) for g, _ in cfg.group_truth_crops])].sum())
            c = c[order[:cap]]
        elif len(c) > cfg.max_truth_crops:
            c = c[rng.choice(len(c), cfg.max_truth_crops, replace=False)]
        centres.append(c)
        sources += [0] * len(c)
    # 2. RinkNet's false points
    if len(first) and cfg.false_crops:
        fu = np.asarray(first.uv, np.float64)
        fg = np.array([gl[str(g)] for g in first.group], np.int64)
        far = np.ones(len(fu), bool)
        for i in range(len(fu)):
            same = tg == fg[i]
            if same.any() and np.hypot(*(tv[same] - fu[i]).T).min() <= cfg.false_px * px:
                far[i] = False
        f = fu[far]
        if len(f) > cfg.false_crops:
            f = f[rng.choice(len(f), cfg.false_crops, replace=False)]
        if len(f):
            centres.append(f + rng.uniform(-2, 2, f.shape) * px)
            sources += [1] * len(f)
    # 3. random positions
    if cfg.random_crops:
        centres.append(np.stack([rng.uniform(0, W, cfg.random_crops), rng.uniform(0, H, cfg.random_crops)], axis=1))
        sources += [2] * cfg.random_crops
    cen = np.round(np.concatenate(centres)).astype(np.int64) if centres else np.zeros((0, 2), np.int64)
    fine, ctx, regions = extract_point_crops(frame, cen, point_cfg.crop, point_cfg.context_factor)
    side = crop_side_px(point_cfg.crop, W)
    scale = point_cfg.crop / side
    def local(uv: npt.NDArray[np.float64], x0: int, y0: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
        q = (uv - np.array([x0, y0], np.float64)) * scale
        ok = (q[:, 0] >= 0) & (q[:, 0] < point_cfg.crop) & (q[:, 1] >= 0) & (q[:, 1] < point_cfg.crop)
        return q.astype(np.float32), ok

    hu, hg = uv_all[hidden], grp_all[hidden]
    labels = []
    for x0, y0, _x1, _y1 in regions.tolist():
        q, ok = local(tv, x0, y0)
        hq, hok = local(hu, x0, y0)
        labels.append((q[ok], tg[ok], hq[hok], hg[hok]))
    return fine, ctx, labels, np.asarray(sources, np.int64)


def build_landmark_point_cache(
    path: Path,
    n_clips: int,
    frames_per_clip: int,
    seed0: int,
    point_cfg: Any,
    detector: Any,
    data_cfg: LandmarkPointDataConfig | None = None,
    progress: Callable[[str], None] | None = None,
    modes: Sequence[str] = LANDMARK_POINT_MODES,
) -> LandmarkPointData:
    """Render ``n_clips`` oracle clips (:func:`landmark_point_configs` from ``seed0``, camera
    modes cycled per ``modes``; full resolution), run ``detector`` (RinkNet with its default
    landmark decoding) on each sampled frame and store the training crops at ``path`` (reused
    when present and its settings match)."""
    from tasks.synth.clip import PreparedClip

    data_cfg = data_cfg or LandmarkPointDataConfig()
    meta = {"n_clips": n_clips, "frames_per_clip": frames_per_clip, "seed0": seed0, "point": point_cfg.to_dict(),
            "data": data_cfg.cache_meta(), "rinknet_onnx_sha256": _shipped_rinknet_onnx_sha(),
            "modes": list(modes)}
    cached = _reusable_cache(path, LandmarkPointData.load, meta, progress, "landmark refiner training cache")
    if cached is not None:
        return cached
    t_build = time.perf_counter()
    rng = np.random.default_rng([seed0, 0x1A4D])
    mode_names = ("fixed", "panning", "zoom")  # LandmarkPointData.mode indexes these
    fines, ctxs, labels, sources, mode = [], [], [], [], []
    n_frames = 0
    for ci, cfg in enumerate(landmark_point_configs(n_clips, seed0, modes=modes)):
        clip = PreparedClip(cfg)
        ks = sorted(set(np.linspace(0, cfg.n_frames - 1, frames_per_clip).round().astype(int).tolist()))
        rendered = [clip.render(int(k), cfg.jpeg_quality) for k in ks]
        if hasattr(detector, "reset_landmark_prior"):
            detector.reset_landmark_prior()
        lms = detector.detect_all([img for img, _ in rendered])[1]
        for (img, ft), lm in zip(rendered, lms, strict=True):
            f, c, lab, src = landmark_point_frame_samples(img, ft, lm, point_cfg, data_cfg, rng)
            fines.append(f)
            ctxs.append(c)
            labels += lab
            sources.append(src)
            mode.append(np.full(len(src), mode_names.index(cfg.camera), np.int64))
            n_frames += 1
        if progress and (ci + 1) % 8 == 0:
            progress(f"landmark refiner data: clip {ci + 1}/{n_clips}, {sum(len(s) for s in sources)} crops")
    data = LandmarkPointData.from_samples(
        fines, ctxs, labels, mode, sources,
        {"cache_meta": meta, "frames": n_frames, "build_minutes": (time.perf_counter() - t_build) / 60},
    )
    data.save(path)
    return data


@dataclass(frozen=True)
class LandmarkPointTrainConfig:
    """Everything that determines a landmark refiner training run (printed into its manifest).

    ``mode_balance``: sampling weight ∝ (crops of the camera mode)^−mode_balance (zoomed-in
    frames have few landmarks, hence few crops)."""

    steps: int = 6000
    batch_size: int = 48
    lr: float = 3e-3
    weight_decay: float = 1e-4
    offset_weight: float = 1.0
    sigma_cells: float = 0.7
    mode_balance: float = 1.0
    seed: int = 0
    num_threads: int = 1
    log_every: int = 100
    max_minutes: float = 15.0

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise InvalidArgumentError("steps/batch_size", (self.steps, self.batch_size), "integers >= 1")
        if not 0.0 <= self.mode_balance <= 1.0:
            raise InvalidArgumentError("mode_balance", self.mode_balance, "a number in [0, 1]")
        if self.max_minutes <= 0 or self.sigma_cells <= 0:
            raise InvalidArgumentError("max_minutes/sigma_cells", (self.max_minutes, self.sigma_cells), "positive numbers")


def _photometric(fine: npt.NDArray[np.uint8], ctx: npt.NDArray[np.uint8], rng: np.random.Generator) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """The same brightness / contrast / colour cast on both crops of a pair (B, c, c, 3), noise and
    blur on the fine one."""
    n = len(fine)
    contrast = rng.uniform(0.75, 1.25, (n, 1, 1, 1)).astype(np.float32)
    bright = rng.uniform(-25, 25, (n, 1, 1, 1)).astype(np.float32)
    cast = rng.uniform(0.9, 1.1, (n, 1, 1, 3)).astype(np.float32)
    out = []
    for a in (fine, ctx):
        f = (a.astype(np.float32) - np.float32(128.0)) * contrast * cast + np.float32(128.0) + bright
        out.append(f)
    noisy = rng.random(n) < 0.4
    if noisy.any():
        out[0][noisy] += rng.normal(0, 1, out[0][noisy].shape).astype(np.float32) * rng.uniform(1, 6, (int(noisy.sum()), 1, 1, 1)).astype(np.float32)
    f8, c8 = (np.clip(a, 0, 255).astype(np.uint8) for a in out)
    for i in np.flatnonzero(rng.random(n) < 0.2):
        f8[i] = cv2.GaussianBlur(f8[i], (3, 3), 0)
    return f8, c8


def train_landmark_points(
    data: LandmarkPointData,
    cfg: LandmarkPointTrainConfig,
    net: Any = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Fit the landmark refiner (:class:`~tasks.detection.landmark_point_model.LandmarkPointNet`)
    on ``data``: mode-balanced sampling, flips, photometric jitter, focal heatmap + offset loss,
    AdamW + cosine schedule over whichever of ``steps`` / ``max_minutes`` ends first."""
    import torch

    from tasks.detection.landmark_point_model import (
        LandmarkPointNet,
        encode_point_targets,
        point_loss,
    )

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.num_threads)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(cfg.seed)
    net = net if net is not None else LandmarkPointNet()
    pc = net.config
    net.train()
    counts = np.bincount(data.mode, minlength=3).astype(np.float64)
    w = np.power(np.maximum(counts, 1.0), -cfg.mode_balance)[data.mode]
    p = w / w.sum()
    def one_step(_step: int) -> tuple[Any, dict[str, float]]:
        idx = np.sort(rng.choice(len(data), size=cfg.batch_size, p=p))
        fine, ctx = data.fine[idx].copy(), data.context[idx].copy()
        flip = rng.random(len(idx)) < 0.5
        fine[flip] = fine[flip][:, :, ::-1]
        ctx[flip] = ctx[flip][:, :, ::-1]
        fine, ctx = _photometric(fine, ctx, rng)
        targets = []
        for j, i in enumerate(idx):
            pts, grp, ign, igg = data.crop_points(int(i))
            if flip[j]:
                pts = np.stack([pc.crop - pts[:, 0], pts[:, 1]], axis=1) if len(pts) else pts
                ign = np.stack([pc.crop - ign[:, 0], ign[:, 1]], axis=1) if len(ign) else ign
            targets.append(encode_point_targets(pts, grp, ign, igg, pc, cfg.sigma_cells))
        xf = torch.from_numpy(fine).permute(0, 3, 1, 2).float() / 255.0
        xc = torch.from_numpy(ctx).permute(0, 3, 1, 2).float() / 255.0
        t = {k: torch.from_numpy(np.stack([d[k] for d in targets])) for k in targets[0]}
        loss, parts = point_loss(net(xf, xc), t, cfg.offset_weight)
        return loss, parts

    step, minutes, history = _optimise(net, cfg, one_step, progress)
    net.eval()
    log = {"steps_done": step, "train_minutes": minutes, "history": history,
           "train_config": asdict(cfg), "mode_counts": counts.astype(int).tolist()}
    return net, log


def save_landmark_points(net: Any, out_dir: Path, info: dict[str, Any]) -> dict[str, Any]:
    """Write ``landmarks.safetensors``, ``landmarks.onnx`` and ``landmarks.json`` (config, sha256s,
    ``info``) to out_dir."""
    import torch
    from safetensors.torch import save_file

    from tasks.detection.landmark_point import (
        LANDMARK_POINT_MANIFEST,
        LANDMARK_POINT_ONNX,
        LANDMARK_POINT_WEIGHTS,
    )
    from tasks.detection.landmark_point_model import LandmarkPointExport

    out_dir.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    save_file({k: v.detach().contiguous() for k, v in net.state_dict().items()}, str(out_dir / LANDMARK_POINT_WEIGHTS))
    cfg = net.config
    dummy = torch.zeros(2, cfg.crop, cfg.crop, 3, dtype=torch.uint8)
    torch.onnx.export(
        LandmarkPointExport(net).eval(),
        (dummy, dummy.clone()),
        str(out_dir / LANDMARK_POINT_ONNX),
        dynamo=False,
        input_names=["fine_bgr", "context_bgr"],
        output_names=["heat", "offset"],
        dynamic_axes={"fine_bgr": {0: "n"}, "context_bgr": {0: "n"}, "heat": {0: "n"}, "offset": {0: "n"}},
        opset_version=17,
    )
    manifest = {
        "name": "landmarks",
        "config": cfg.to_dict(),
        "landmark_groups": list(LANDMARK_GROUPS),
        "sha256": {n: sha256_file(out_dir / n) for n in (LANDMARK_POINT_WEIGHTS, LANDMARK_POINT_ONNX)},
        **info,
    }
    (out_dir / LANDMARK_POINT_MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def load_landmark_points_torch(model_dir: Path) -> Any:
    """The landmark refiner torch module (eval mode) from verified safetensors weights."""
    from safetensors.torch import load_file

    from tasks.detection.landmark_point import (
        LANDMARK_POINT_WEIGHTS,
        load_point_manifest,
        verified_point_path,
    )
    from tasks.detection.landmark_point_model import LandmarkPointConfig, LandmarkPointNet

    manifest = load_point_manifest(model_dir)
    path = verified_point_path(model_dir, LANDMARK_POINT_WEIGHTS)
    net = LandmarkPointNet(LandmarkPointConfig.from_dict(manifest["config"]))
    try:
        net.load_state_dict(load_file(str(path)))
    except Exception as exc:  # safetensors raises its own error types
        raise ModelError(f"landmark refiner model file {path}: cannot load weights ({exc})") from exc
    return net.eval()


def _landmark_card_extra(tr: dict[str, Any]) -> list[str]:
    """Model-card lines on a second training cache and a fine-tuning start (none without them)."""
    out: list[str] = []
    x = tr.get("extra_data")
    if x:
        crops = {g: n for g, n in x.get("data_config", {}).get("group_truth_crops", [])}
        out += ["", f"Extra data: {x.get('clips')} more clips (seeds {x.get('seed0')}–{(x.get('seed0') or 0) + (x.get('clips') or 1) - 1}, "
                f"camera modes cycled {', '.join(x.get('modes', []))}) × {x.get('frames_per_clip')} frames = {x.get('frames')} frames → "
                f"{x.get('crops')} crop pairs, truth crops per visible landmark {json.dumps(crops)} (others 1)."]
    init = tr.get("init")
    if init:
        out += ["", f"Fine-tuned from the weights in `{init.get('dir')}` (safetensors sha256 `{init.get('sha256')}`, trained with "
                f"`{init.get('command')}`)."]
    return out


def landmark_point_model_card(manifest: dict[str, Any], figures_md: str = "") -> str:
    """The landmark point refiner's section of ``models/MODEL_CARD.md`` from its manifest plus figures."""
    tr = manifest.get("training", {})
    data = tr.get("data", {})
    cfg = manifest["config"]
    c, k = cfg["crop"], cfg["context_factor"]
    lines = [
        "## Landmark point refiner (second stage) — `landmarks.*`",
        "",
        f"A tiny two-stream CNN over a {c}×{c} crop of the **full-resolution** frame (at 1280 px wide; scaled "
        f"with the width) plus a {c * k}×{c * k} context crop around the same point shrunk to {c}×{c}, cut wherever "
        "RinkNet's landmark heat (before peak masking), its landmark points or the geometry pass's camera say a "
        f"landmark may be. Output: a stride-{cfg['stride']} heatmap per landmark group ({cfg['n_groups']}) plus "
        "sub-cell offsets, so points 4 px apart get separate peaks. Decoded with 3×3 peaks, per-group NMS across "
        "crops; inside the crops its points replace RinkNet's. Off by default (it costs ≈ 2.4× RinkNet's CPU time and "
        "its better landmarks change no velocity figure); `RinkNetDetector(landmark_points=True)`, or "
        "`detector_options` / `landmark_options` `{landmark_points: true}` in the pipeline config, turns it on.",
        "",
        "| file | sha256 |",
        "|---|---|",
        *[f"| `{n}` | `{h}` |" for n, h in manifest["sha256"].items()],
        "| `landmarks.json` | manifest: config, checksums, decoding, the RinkNet weights it learnt from, training log |",
        "",
        "```",
        str(tr.get("command", "rinkflow train --stage landmarks")),
        "```",
        "",
        f"Data: {data.get('clips')} oracle clips (seeds {data.get('seed0')}–{(data.get('seed0') or 0) + (data.get('clips') or 1) - 1}; "
        "3/8 zoomed-in, 3/8 panning, 2/8 fixed, every 10th at 1920×1080; never seen by RinkNet or the person refiner; "
        "held-out ≥ 100000 and tuning ≥ 200000 "
        f"untouched) × {data.get('frames_per_clip')} frames = {data.get('frames')} frames → {data.get('crops')} crop pairs "
        "(around each visible landmark with a uniform shift, at RinkNet's false landmark points, at random places; "
        "landmarks hidden by a body are don't-care). "
        f"Building them took {tr.get('data_build_minutes', tr.get('data_minutes', float('nan'))):.1f} min, "
        f"training {tr.get('train_minutes', float('nan')):.1f} min for {tr.get('steps_done', '?')} steps (1 thread) on this "
        f"shared 2-core CPU; camera modes sampled ∝ (crops of the mode)^−{tr.get('train_config', {}).get('mode_balance', '?')}.",
        *_landmark_card_extra(tr),
        "",
        f"Architecture: `{json.dumps(cfg)}`; decoding: `{json.dumps(manifest.get('decode', {}))}`",
        "",
        f"Training config: `{json.dumps(tr.get('train_config', {}))}`",
        "",
        f"Final losses: `{json.dumps({k2: round(v, 4) for k2, v in tr.get('final_losses', {}).items()})}`",
    ]
    if figures_md:
        lines += ["", figures_md]
    return "\n".join(lines) + "\n"
