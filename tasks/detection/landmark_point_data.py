"""Failure-mode training data for the landmark point refiner (Round 9): panning frames with the
oracle's motion blur at fast pans, and zoomed-in frames.

The base and extra caches (:func:`tasks.detection.training.build_landmark_point_cache`) sample
frames evenly over each clip with the clip's randomised blur scale (0–1.8). In video context the
refiner's panning misses are points 3–8 px off in blurred frames (Round 8 §3), and zoomed-in frames
have few landmarks. :func:`build_focus_cache` renders clips of the chosen camera modes with the
blur scale drawn from ``blur`` (default 0.6–2.2: the oracle's own box blur, centred on the true
position, so the truth stays where the renderer puts it) and, per panning or zoom clip, takes the frames
whose arena blur (:func:`arena_blur_px`, the renderer's own formula) is largest plus evenly spaced
ones (zoom clips too: the zoomed-in camera follows the play and blurs as much). Crops are
drawn as for the other caches (:func:`landmark_point_frame_samples`), with ``truth_crops`` crops per visible landmark. The result is a :class:`LandmarkPointData` cache that
``rinkflow train --stage landmarks --landmarks-focus-cache PATH`` trains on together with the base
(and extra) caches.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tasks.errors import InvalidArgumentError

#: camera modes cycled over the focus clips: half panning, 3/8 zoom, 1/8 fixed
#: the fastest frames of a clip are taken at least this many frames apart
FAST_SPACING = 5

FOCUS_MODES = ("panning", "zoom", "panning", "zoom", "panning", "fixed", "panning", "zoom")


@dataclass(frozen=True)
class FocusDataConfig:
    """How the focus clips are drawn and sampled.

    Attributes:
        clips: clips rendered (seeds ``seed0`` …, camera modes cycled per ``modes``).
        seed0: first clip seed.
        modes: camera modes cycled over the clips.
        frames_per_clip: frames sampled per clip.
        fast_frames: of those, per panning / zoom clip, the frames with the largest arena blur
            (:func:`focus_frames`; the rest evenly spaced over the clip).
        blur: (low, high) range the clip's motion-blur scale is drawn from (uniform).
        truth_crops: jittered crops per visible landmark (``LandmarkPointDataConfig.truth_crops``).
        max_truth_crops: truth-centred crops per frame at most.
        n_frames: clip length rendered (frames are drawn from it).
        size: (width, height) of every clip; None: 1280×720, every 10th clip 1920×1080.
        group_truth_crops: per-group overrides of ``truth_crops`` (``LandmarkPointDataConfig``'s),
            e.g. ``(("circle_point", 4),)``.
        extreme_crops: extra crops per visible faceoff-circle extreme (``circle_*_inner`` /
            ``_outer`` / ``_centreward`` / ``_endward``: the circle points with no line feature,
            which the refiner misses in panning and zoomed-in views, Round 9 §1), centred at the
            point + a uniform shift of at most ``LandmarkPointDataConfig.jitter_px`` per axis.
    """

    clips: int = 48
    seed0: int = 3401
    modes: tuple[str, ...] = FOCUS_MODES
    frames_per_clip: int = 12
    fast_frames: int = 8
    blur: tuple[float, float] = (0.6, 2.2)
    truth_crops: int = 2
    max_truth_crops: int = 48
    n_frames: int = 120
    size: tuple[int, int] | None = None
    group_truth_crops: tuple[tuple[str, int], ...] = ()
    extreme_crops: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "group_truth_crops", tuple((str(g), int(n)) for g, n in self.group_truth_crops))
        object.__setattr__(self, "modes", tuple(str(m) for m in self.modes))
        object.__setattr__(self, "blur", (float(self.blur[0]), float(self.blur[1])))
        if not self.modes or any(m not in ("fixed", "panning", "zoom") for m in self.modes):
            raise InvalidArgumentError("modes", self.modes, "camera modes among fixed, panning, zoom")
        if self.clips < 1 or self.frames_per_clip < 1 or not 0 <= self.fast_frames <= self.frames_per_clip:
            raise InvalidArgumentError("clips/frames_per_clip/fast_frames", (self.clips, self.frames_per_clip, self.fast_frames),
                                       "clips >= 1, frames_per_clip >= 1, 0 <= fast_frames <= frames_per_clip")
        if not 0.0 <= self.blur[0] <= self.blur[1] <= 3.0:
            raise InvalidArgumentError("blur", self.blur, "0 <= low <= high <= 3")
        if self.extreme_crops < 0:
            raise InvalidArgumentError("extreme_crops", self.extreme_crops, "an integer >= 0")
        if self.truth_crops < 1 or self.max_truth_crops < 1 or self.n_frames < self.frames_per_clip + 1:
            raise InvalidArgumentError("truth_crops/max_truth_crops/n_frames", (self.truth_crops, self.max_truth_crops, self.n_frames),
                                       "truth_crops >= 1, max_truth_crops >= 1, n_frames > frames_per_clip")

    def meta(self) -> dict[str, Any]:
        d = asdict(self)
        d["modes"] = list(self.modes)
        d["blur"] = list(self.blur)
        if self.size is None:
            d.pop("size")
        else:
            d["size"] = list(self.size)
        if not self.group_truth_crops:
            d.pop("group_truth_crops")
        else:
            d["group_truth_crops"] = [list(x) for x in self.group_truth_crops]
        if not self.extreme_crops:
            d.pop("extreme_crops")
        return d


def focus_configs(cfg: FocusDataConfig) -> list[Any]:
    """The focus clips' :class:`~tasks.synth.config.ClipConfig` s: ``randomize(seed)`` with the
    camera mode cycled, the blur scale drawn from ``cfg.blur`` (its own seeded stream), every 10th
    clip at 1920×1080 (unless ``cfg.size``), every 7th the study3 scenario."""
    from tasks.synth.config import randomize

    out = []
    for i in range(cfg.clips):
        seed = cfg.seed0 + i
        rng = np.random.default_rng([seed, 0xB1A5])
        kw: dict[str, Any] = {"camera": cfg.modes[i % len(cfg.modes)], "blur": float(rng.uniform(*cfg.blur))}
        if cfg.size is not None:
            kw.update(width=int(cfg.size[0]), height=int(cfg.size[1]))
        elif i % 10 == 9:
            kw.update(width=1920, height=1080)
        out.append(randomize(seed, scenario="study3" if i % 7 == 6 else "game", n_frames=cfg.n_frames, **kw))
    return out


def arena_blur_px(clip: Any, k: int) -> float:
    """Length (px) of the box blur the renderer applies to the arena in frame ``k`` of ``clip``
    (:class:`~tasks.synth.clip.PreparedClip`; the same formula as its ``_blur``: the image
    centre's apparent motion since frame k − 1 × exposure × the clip's blur scale); 0 for frame 0
    or without blur."""
    from tasks.synth.clip import EXPOSURE
    from tasks.synth.scene import NEAR_M, camera_matrices, project

    if k <= 0 or clip.cfg.blur <= 0:
        return 0.0
    cam, prev = clip.cameras[k], clip.cameras[k - 1]
    centre = np.array([[cam.width_px / 2, cam.height_px / 2, 1.0]])
    g = centre @ cam.image_to_rink().T
    if g[0, 2] == 0:
        return 0.0
    ground = np.array([[g[0, 0] / g[0, 2], g[0, 1] / g[0, 2], 0.0]])
    uv_prev, d = project(camera_matrices(prev)[0], ground)
    if d[0] <= NEAR_M:
        return 0.0
    delta = (centre[0, :2] - uv_prev[0]) * EXPOSURE * clip.cfg.blur
    return float(np.hypot(*delta))


def focus_frames(clip: Any, cfg: FocusDataConfig) -> tuple[list[int], npt.NDArray[np.float64]]:
    """Frames sampled from ``clip``: for moving cameras (panning, zoom) up to ``fast_frames``
    with the largest arena blur, at least ``FAST_SPACING`` frames apart, then evenly spaced ones
    to ``frames_per_clip`` (distinct); fixed clips evenly spaced. Returns the frames (sorted)
    and each one's arena blur px."""
    n = clip.cfg.n_frames
    blur = np.array([arena_blur_px(clip, k) for k in range(n)])
    chosen: list[int] = []
    if clip.cfg.camera != "fixed" and cfg.fast_frames:
        for k in np.argsort(-blur, kind="stable").tolist():
            if len(chosen) >= cfg.fast_frames or blur[k] <= 0:
                break
            if all(abs(k - c) >= FAST_SPACING for c in chosen):
                chosen.append(int(k))
    rest = cfg.frames_per_clip - len(chosen)
    if rest > 0:
        for k in np.linspace(0, n - 1, rest + 2).round().astype(int)[1:-1]:
            k = int(k)
            while k in chosen and k + 1 < n:
                k += 1
            if k not in chosen:
                chosen.append(k)
    ks = sorted(chosen)
    return ks, blur[ks]


def is_circle_extreme(names: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Which landmark names are faceoff-circle extremes (``circle_*_{inner,outer,centreward,endward}``)."""
    return np.array([str(n).startswith("circle_") for n in np.asarray(names).reshape(-1)], bool)


def extreme_point_samples(
    frame: npt.NDArray[np.uint8], ft: Any, point_cfg: Any, n_per_point: int, jitter_px: float, rng: np.random.Generator,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8], list[tuple[Any, Any, Any, Any]], npt.NDArray[np.int64]]:
    """``n_per_point`` crops around each visible circle extreme of frame ``ft`` (shift ≤ ``jitter_px``
    per axis at the 1280-px scale), labelled as
    :func:`tasks.detection.training.landmark_point_frame_samples` labels its crops (every visible
    landmark in the fine crop; in-image hidden ones as don't-care); source 0 (truth-centred)."""
    from tasks.detection.landmark_point import crop_side_px, extract_point_crops
    from tasks.detection.training import frame_truth_points

    H, W = frame.shape[:2]
    px = W / 1280.0
    uv_all, vis, grp_all, inimg = frame_truth_points(ft, W, H)
    ext = vis & is_circle_extreme(ft.lm_name)
    crop = point_cfg.crop
    empty: tuple[Any, Any, list[Any], Any] = (np.zeros((0, crop, crop, 3), np.uint8), np.zeros((0, crop, crop, 3), np.uint8),
                                              [], np.zeros(0, np.int64))
    if n_per_point <= 0 or not ext.any():
        return empty
    c = np.repeat(uv_all[ext], n_per_point, axis=0)
    c = np.round(c + rng.uniform(-jitter_px, jitter_px, c.shape) * px).astype(np.int64)
    fine, ctx, regions = extract_point_crops(frame, c, crop, point_cfg.context_factor)
    scale = crop / crop_side_px(crop, W)
    tv, tg = uv_all[vis], grp_all[vis]
    hu, hg = uv_all[inimg & ~vis], grp_all[inimg & ~vis]
    labels = []
    for x0, y0, _x1, _y1 in regions.tolist():
        q = ((tv - (x0, y0)) * scale).astype(np.float32)
        ok = (q >= 0).all(axis=1) & (q < crop).all(axis=1)
        hq = ((hu - (x0, y0)) * scale).astype(np.float32)
        hok = (hq >= 0).all(axis=1) & (hq < crop).all(axis=1)
        labels.append((q[ok], tg[ok], hq[hok], hg[hok]))
    return fine, ctx, labels, np.zeros(len(c), np.int64)


def build_focus_cache(
    path: Path,
    cfg: FocusDataConfig,
    point_cfg: Any,
    detector: Any,
    progress: Callable[[str], None] | None = None,
) -> Any:
    """Render the focus clips, run ``detector`` (RinkNet, landmark refiner off: its false points
    become negative crops) on the sampled frames, draw the training crops and store them at
    ``path`` (a :class:`~tasks.detection.training.LandmarkPointData` cache; reused when present
    and built with the same settings). ``info`` records the arena blur of every sampled frame."""
    from tasks.detection.training import (
        LandmarkPointData,
        LandmarkPointDataConfig,
        _reusable_cache,
        _shipped_rinknet_onnx_sha,
        landmark_point_frame_samples,
    )
    from tasks.synth.clip import PreparedClip

    data_cfg = LandmarkPointDataConfig(truth_crops=cfg.truth_crops, max_truth_crops=cfg.max_truth_crops,
                                       group_truth_crops=cfg.group_truth_crops)
    meta = {"focus": cfg.meta(), "point": point_cfg.to_dict(), "data": data_cfg.cache_meta(),
            "rinknet_onnx_sha256": _shipped_rinknet_onnx_sha()}
    cached = _reusable_cache(path, LandmarkPointData.load, meta, progress, "landmark refiner focus cache")
    if cached is not None:
        return cached
    t_build = time.perf_counter()
    rng = np.random.default_rng([cfg.seed0, 0xF0C5])
    mode_names = ("fixed", "panning", "zoom")
    fines, ctxs, labels, sources, mode = [], [], [], [], []
    blurs: dict[str, list[float]] = {m: [] for m in mode_names}
    n_frames = 0
    for ci, ccfg in enumerate(focus_configs(cfg)):
        clip = PreparedClip(ccfg)
        ks, bl = focus_frames(clip, cfg)
        rendered = [clip.render(int(k), ccfg.jpeg_quality) for k in ks]
        if hasattr(detector, "reset_landmark_prior"):
            detector.reset_landmark_prior()
        lms = detector.detect_all([img for img, _ in rendered])[1]
        for (img, ft), lm in zip(rendered, lms, strict=True):
            f, c, lab, src = landmark_point_frame_samples(img, ft, lm, point_cfg, data_cfg, rng)
            if cfg.extreme_crops:
                f2, c2, lab2, src2 = extreme_point_samples(img, ft, point_cfg, cfg.extreme_crops, data_cfg.jitter_px, rng)
                f, c, lab, src = np.concatenate([f, f2]), np.concatenate([c, c2]), lab + lab2, np.concatenate([src, src2])
            fines.append(f)
            ctxs.append(c)
            labels += lab
            sources.append(src)
            mode.append(np.full(len(src), mode_names.index(ccfg.camera), np.int64))
            n_frames += 1
        blurs[ccfg.camera] += [round(float(b), 2) for b in bl]
        if progress and (ci + 1) % 8 == 0:
            progress(f"landmark refiner focus data: clip {ci + 1}/{cfg.clips}, {sum(len(s) for s in sources)} crops")
    data = LandmarkPointData.from_samples(
        fines, ctxs, labels, mode, sources,
        {"cache_meta": meta, "frames": n_frames, "build_minutes": (time.perf_counter() - t_build) / 60,
         "arena_blur_px": blurs},
    )
    data.save(path)
    return data


def blur_summary(info: dict[str, Any], modes: Sequence[str] = ("panning",)) -> dict[str, float]:
    """Median / p90 / max arena blur px of a focus cache's sampled frames of ``modes``."""
    vals = np.array([v for m in modes for v in info.get("arena_blur_px", {}).get(m, [])], np.float64)
    if not len(vals):
        return {"frames": 0}
    return {"frames": len(vals), "median": float(np.median(vals)), "p90": float(np.percentile(vals, 90)), "max": float(vals.max())}
