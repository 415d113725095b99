"""``rinkflow train``: train the default detector (RinkNet) on oracle-rendered frames."""

from __future__ import annotations

import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import typer

_EPILOG = (
    "Example (the shipped weights; ~30 min on 2 CPU cores):\n\n"
    "  rinkflow train --out models --clips 96 --frames-per-clip 10 --steps 3000\n\n"
    "Renders the training frames once to --cache (reused when the render settings match), trains, "
    "and writes OUT/rinknet.safetensors, OUT/rinknet.onnx and OUT/rinknet.json (config, sha256 "
    "checksums, training command and losses). Prints the manifest path on stdout.\n\n"
    "The second-stage person refiner (crops of the full-resolution frame around each RinkNet box; "
    "~20 min on 2 CPU cores, after RinkNet, since it learns RinkNet's own errors):\n\n"
    "  rinkflow train --stage refiner --out models --threads 1\n\n"
    "writes OUT/refiner.safetensors, OUT/refiner.onnx and OUT/refiner.json.\n\n"
    "The second-stage landmark point refiner (fine heatmaps over full-resolution crops at RinkNet's "
    "landmark candidates; ~20 min single thread):\n\n"
    "  rinkflow train --stage landmarks --out models --threads 1\n\n"
    "writes OUT/landmarks.safetensors, OUT/landmarks.onnx and OUT/landmarks.json. --stage all trains all three.\n\n"
    "The tracker's re-identification embedding (jittered truth crops of oracle game clips, "
    "seeds 6001–6080; batches of one clip and one team; ~30 min single thread; not part of --stage all):\n\n"
    "  rinkflow train --stage reid --out models --threads 1\n\n"
    "writes OUT/reid.safetensors, OUT/reid.onnx and OUT/reid.json."
)
STAGES = ("rinknet", "refiner", "landmarks", "all", "reid")


def register(app: typer.Typer) -> None:
    @app.command("train", epilog=_EPILOG)
    def train(
        out: Path = typer.Option(Path("models"), "--out", help="Folder for the weights and manifest."),
        cache: Path = typer.Option(
            Path("warehouse/cache/rinknet_train.npz"), "--cache", help="Rendered training frames (.npz)."
        ),
        clips: int = typer.Option(96, "--clips", help="Oracle clips to render (seeds seed0 … seed0+clips−1)."),
        frames_per_clip: int = typer.Option(10, "--frames-per-clip", help="Frames sampled per clip."),
        seed0: int = typer.Option(1, "--seed0", help="First clip seed (held-out evaluation uses ≥ 100000)."),
        steps: int = typer.Option(3000, "--steps", help="Optimiser steps."),
        batch_size: int = typer.Option(16, "--batch-size", help="Crops per step."),
        lr: float = typer.Option(2e-3, "--lr", help="Peak learning rate (AdamW, cosine schedule)."),
        max_minutes: float = typer.Option(40.0, "--max-minutes", help="Stop training after this long."),
        seed: int = typer.Option(0, "--seed", help="Training seed (sampling, augmentation, init)."),
        threads: int = typer.Option(2, "--threads", help="torch threads."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress messages."),
        stage: str = typer.Option("rinknet", "--stage", help="What to train: rinknet, refiner, landmarks or all."),
        refiner_cache: Path = typer.Option(
            Path("warehouse/cache/refiner_train.npz"), "--refiner-cache", help="Refiner training crops (.npz)."
        ),
        refiner_clips: int = typer.Option(80, "--refiner-clips", help="Oracle clips rendered for the refiner."),
        refiner_frames_per_clip: int = typer.Option(10, "--refiner-frames-per-clip", help="Frames per refiner clip."),
        refiner_seed0: int = typer.Option(
            501, "--refiner-seed0", help="First refiner clip seed (clips RinkNet never saw; held-out uses ≥ 100000)."
        ),
        refiner_steps: int = typer.Option(4000, "--refiner-steps", help="Refiner optimiser steps."),
        refiner_batch_size: int = typer.Option(128, "--refiner-batch-size", help="Crops per refiner step."),
        refiner_minutes: float = typer.Option(12.0, "--refiner-minutes", help="Stop refiner training after this long."),
        refiner_class_balance: float = typer.Option(
            0.5, "--refiner-class-balance", help="Sampling weight ∝ class count^−this (0: none, 1: fully balanced)."
        ),
        refiner_det_threshold: float = typer.Option(
            0.05, "--refiner-det-threshold", help="RinkNet score threshold of the detections the refiner learns from."
        ),
        refiner_lr: float = typer.Option(3e-3, "--refiner-lr", help="Peak refiner learning rate (AdamW, cosine)."),
        refiner_contact_head: bool = typer.Option(
            False, "--refiner-contact-head/--no-refiner-contact-head",
            help="Add the ground-contact point head (Detections.contact_uv) to the refiner."),
        refiner_contact_weight: float = typer.Option(
            2.0, "--refiner-contact-weight", help="Weight of the contact head's smooth-L1 loss."),
        refiner_init: Path | None = typer.Option(
            None, "--refiner-init",
            help="Fine-tune: start from the refiner in this folder (e.g. models; a new contact head starts small)."),
        landmarks_cache: Path = typer.Option(
            Path("warehouse/cache/landmarks_train.npz"), "--landmarks-cache", help="Landmark refiner training crops (.npz)."
        ),
        landmarks_clips: int = typer.Option(96, "--landmarks-clips", help="Oracle clips rendered for the landmark refiner."),
        landmarks_frames_per_clip: int = typer.Option(8, "--landmarks-frames-per-clip", help="Frames per landmark clip."),
        landmarks_seed0: int = typer.Option(
            3001, "--landmarks-seed0", help="First landmark clip seed (clips RinkNet and the refiner never saw; "
            "held-out ≥ 100000, tuning ≥ 200000)."
        ),
        landmarks_steps: int = typer.Option(6000, "--landmarks-steps", help="Landmark refiner optimiser steps."),
        landmarks_batch_size: int = typer.Option(48, "--landmarks-batch-size", help="Crops per landmark refiner step."),
        landmarks_minutes: float = typer.Option(15.0, "--landmarks-minutes", help="Stop landmark refiner training after this long."),
        landmarks_context_factor: int = typer.Option(
            8, "--landmarks-context-factor", help="Context crop = this × the fine crop, shrunk to the crop size (2, 4 or 8)."
        ),
        landmarks_mode_balance: float = typer.Option(
            1.0, "--landmarks-mode-balance", help="Sampling weight ∝ (crops of the camera mode)^−this (0: none, 1: equal modes)."
        ),
        landmarks_init: Path | None = typer.Option(
            None, "--landmarks-init", help="Start from the landmark refiner in this folder (landmarks.json + "
            "landmarks.safetensors, e.g. models) and fine-tune it (its architecture wins over --landmarks-context-factor)."
        ),
        landmarks_lr: float = typer.Option(3e-3, "--landmarks-lr", help="Peak learning rate of the landmark refiner."),
        landmarks_extra_cache: Path | None = typer.Option(
            None, "--landmarks-extra-cache", help="A second landmark training cache (.npz; built when missing or stale) "
            "from the --landmarks-extra-* clips, trained on together with --landmarks-cache."
        ),
        landmarks_extra_clips: int = typer.Option(48, "--landmarks-extra-clips", help="Clips of the extra landmark cache."),
        landmarks_extra_frames_per_clip: int = typer.Option(
            8, "--landmarks-extra-frames-per-clip", help="Frames per clip of the extra landmark cache."
        ),
        landmarks_extra_seed0: int = typer.Option(
            3201, "--landmarks-extra-seed0", help="First clip seed of the extra landmark cache (unused elsewhere: 3201–3899)."
        ),
        landmarks_extra_modes: str = typer.Option(
            "zoom,panning", "--landmarks-extra-modes", help="Camera modes cycled over the extra landmark clips (comma-separated)."
        ),
        landmarks_extra_group_crops: str = typer.Option(
            "", "--landmarks-extra-group-crops",
            help="Truth crops per visible landmark by group in the extra cache, e.g. circle_point=3,crease_point=2 (others: 1)."
        ),
        landmarks_focus_cache: Path | None = typer.Option(
            None, "--landmarks-focus-cache", help="A failure-mode landmark cache (.npz; built when missing or stale): "
            "panning / zoom clips with strong motion blur, their fastest frames (tasks.detection.landmark_point_data)."
        ),
        landmarks_focus_clips: int = typer.Option(48, "--landmarks-focus-clips", help="Clips of the focus cache."),
        landmarks_focus_seed0: int = typer.Option(
            3401, "--landmarks-focus-seed0", help="First clip seed of the focus cache (Round 9 used 3401–3448 and 3451–3498)."
        ),
        landmarks_focus_frames_per_clip: int = typer.Option(12, "--landmarks-focus-frames-per-clip", help="Frames per focus clip."),
        landmarks_focus_fast_frames: int = typer.Option(
            8, "--landmarks-focus-fast-frames", help="Of those, per panning / zoom clip, the most blurred frames (≥ 5 apart)."
        ),
        landmarks_focus_blur: str = typer.Option(
            "0.6,2.2", "--landmarks-focus-blur", help="LOW,HIGH range of the focus clips' motion-blur scale (uniform)."
        ),
        landmarks_focus_modes: str = typer.Option(
            "panning,zoom,panning,zoom,panning,fixed,panning,zoom", "--landmarks-focus-modes",
            help="Camera modes cycled over the focus clips (comma-separated)."
        ),
        landmarks_focus_truth_crops: int = typer.Option(
            2, "--landmarks-focus-truth-crops", help="Jittered crops per visible landmark in the focus cache."
        ),
        landmarks_focus_extreme_crops: int = typer.Option(
            0, "--landmarks-focus-extreme-crops", help="Extra jittered crops per visible faceoff-circle extreme in the focus cache."
        ),
        landmarks_focus_group_crops: str = typer.Option(
            "", "--landmarks-focus-group-crops",
            help="Truth crops per visible landmark by group in the focus cache, e.g. circle_point=4 (others: --landmarks-focus-truth-crops)."
        ),
        reid_cache: Path = typer.Option(
            Path("warehouse/cache/reid_train.npz"), "--reid-cache", help="Re-ID training crops (.npz; rebuilt when stale)."
        ),
        reid_clips: int = typer.Option(80, "--reid-clips", help="Oracle game clips rendered for the re-ID embedding."),
        reid_frames_per_clip: int = typer.Option(20, "--reid-frames-per-clip", help="Frames per re-ID clip."),
        reid_seed0: int = typer.Option(
            6001, "--reid-seed0", help="First re-ID clip seed (unused elsewhere: 6001–6999; benchmarks use 9101+)."
        ),
        reid_steps: int = typer.Option(8000, "--reid-steps", help="Re-ID optimiser steps."),
        reid_minutes: float = typer.Option(25.0, "--reid-minutes", help="Stop re-ID training after this long."),
    ) -> None:
        """Train RinkNet (persons + landmarks, one network) and/or its person refiner on frames
        rendered by the oracle."""
        if stage not in STAGES:
            typer.echo(f"error: invalid --stage={stage!r}; allowed: {', '.join(STAGES)}", err=True)
            raise typer.Exit(2)
        t_start = time.perf_counter()

        def say_r(msg: str) -> None:
            if not quiet:
                typer.echo(f"[{time.perf_counter() - t_start:7.0f}s] {msg}", err=True)

        if stage in ("rinknet", "all"):
            _train_rinknet(out, cache, clips, frames_per_clip, seed0, steps, batch_size, lr, max_minutes, seed, threads, quiet)
        if stage in ("refiner", "all"):
            _train_refiner(out, refiner_cache, refiner_clips, refiner_frames_per_clip, refiner_seed0, refiner_steps,
                           refiner_batch_size, refiner_minutes, seed, threads, refiner_det_threshold, say_r,
                           refiner_class_balance, refiner_lr, refiner_contact_head, refiner_contact_weight, refiner_init)
            typer.echo(str(out / "refiner.json"))
        if stage in ("landmarks", "all"):
            _train_landmarks(out, landmarks_cache, landmarks_clips, landmarks_frames_per_clip, landmarks_seed0,
                             landmarks_steps, landmarks_batch_size, landmarks_minutes, seed, threads, say_r,
                             landmarks_context_factor, landmarks_mode_balance, landmarks_init, landmarks_lr,
                             _extra_landmark_data(landmarks_extra_cache, landmarks_extra_clips, landmarks_extra_frames_per_clip,
                                                  landmarks_extra_seed0, landmarks_extra_modes, landmarks_extra_group_crops),
                             _focus_landmark_data(landmarks_focus_cache, landmarks_focus_clips, landmarks_focus_seed0,
                                                  landmarks_focus_frames_per_clip, landmarks_focus_fast_frames,
                                                  landmarks_focus_blur, landmarks_focus_modes, landmarks_focus_truth_crops,
                                                  landmarks_focus_group_crops, landmarks_focus_extreme_crops))
            typer.echo(str(out / "landmarks.json"))
        if stage == "reid":
            import torch

            from tasks.tracking.reid_training import (
                ReidDataConfig,
                ReidTrainConfig,
                run_reid_training,
            )

            torch.set_num_threads(threads)
            run_reid_training(out, reid_cache,
                              ReidDataConfig(clips=reid_clips, seed0=reid_seed0, frames_per_clip=reid_frames_per_clip),
                              ReidTrainConfig(steps=reid_steps, max_minutes=reid_minutes, seed=seed, num_threads=threads),
                              command="rinkflow train " + " ".join(shlex.quote(a) for a in sys.argv[2:]), progress=say_r)
            typer.echo(str(out / "reid.json"))


def _extra_landmark_data(
    cache: Path | None, clips: int, frames_per_clip: int, seed0: int, modes: str, group_crops: str,
) -> dict[str, Any] | None:
    """The ``--landmarks-extra-*`` options as one dict (None without ``--landmarks-extra-cache``);
    malformed modes / group crops exit with status 2."""
    if cache is None:
        return None
    mode_list = tuple(m.strip() for m in modes.split(",") if m.strip())
    pairs: list[tuple[str, int]] = []
    try:
        for item in (x.strip() for x in group_crops.split(",") if x.strip()):
            g, n = item.split("=")
            pairs.append((g.strip(), int(n)))
    except ValueError:
        typer.echo(f"error: invalid --landmarks-extra-group-crops={group_crops!r}; expected GROUP=N,GROUP=N", err=True)
        raise typer.Exit(2) from None
    if not mode_list or any(m not in ("fixed", "panning", "zoom") for m in mode_list):
        typer.echo(f"error: invalid --landmarks-extra-modes={modes!r}; allowed: fixed, panning, zoom", err=True)
        raise typer.Exit(2)
    return {"cache": cache, "clips": clips, "frames_per_clip": frames_per_clip, "seed0": seed0,
            "modes": mode_list, "group_truth_crops": tuple(pairs)}


def _focus_landmark_data(
    cache: Path | None, clips: int, seed0: int, frames_per_clip: int, fast_frames: int, blur: str, modes: str,
    truth_crops: int, group_crops: str = "", extreme_crops: int = 0,
) -> tuple[Path, Any] | None:
    """The ``--landmarks-focus-*`` options as (cache, FocusDataConfig) (None without
    ``--landmarks-focus-cache``); malformed values exit with status 2."""
    if cache is None:
        return None
    from tasks.detection.landmark_point_data import FocusDataConfig
    from tasks.errors import InvalidArgumentError

    try:
        lo, hi = (float(x) for x in blur.split(","))
        pairs = tuple((g.strip(), int(n)) for g, n in (x.split("=") for x in group_crops.split(",") if x.strip()))
        from tasks.rink import LANDMARK_GROUPS

        if any(g not in LANDMARK_GROUPS or n < 0 for g, n in pairs):
            raise ValueError(f"--landmarks-focus-group-crops={group_crops!r}: GROUP=N with a landmark group, N >= 0")
        cfg = FocusDataConfig(clips=clips, seed0=seed0, frames_per_clip=frames_per_clip, fast_frames=fast_frames,
                              blur=(lo, hi), modes=tuple(m.strip() for m in modes.split(",") if m.strip()),
                              truth_crops=truth_crops, group_truth_crops=pairs, extreme_crops=extreme_crops)
    except (ValueError, InvalidArgumentError) as exc:
        typer.echo(f"error: invalid --landmarks-focus-* option: {exc}", err=True)
        raise typer.Exit(2) from None
    return cache, cfg


def _train_landmarks(
    out: Path, cache: Path, clips: int, frames_per_clip: int, seed0: int, steps: int, batch_size: int,
    max_minutes: float, seed: int, threads: int, say: Callable[[str], None], context_factor: int = 8,
    mode_balance: float = 1.0, init: Path | None = None, lr: float = 3e-3, extra: dict[str, Any] | None = None,
    focus: tuple[Path, Any] | None = None,
) -> None:
    """Landmark point refiner stage: crops around the true landmarks and RinkNet's false points
    (the weights in ``out``, else the shipped ones) on freshly rendered full-resolution frames;
    ``init`` fine-tunes the refiner in that folder instead of starting afresh (and keeps its
    manifest's decoding), ``extra`` adds a second cache (:func:`_extra_landmark_data`), ``focus``
    a failure-mode cache (:func:`_focus_landmark_data`)."""
    import torch

    from tasks.detection.landmark_point import LandmarkPointDecodeConfig
    from tasks.detection.landmark_point_model import LandmarkPointConfig, LandmarkPointNet
    from tasks.detection.rinknet import MODELS_DIR, RinkNetDetector, load_manifest
    from tasks.detection.training import (
        LandmarkPointData,
        LandmarkPointDataConfig,
        LandmarkPointTrainConfig,
        build_landmark_point_cache,
        load_landmark_points_torch,
        save_landmark_points,
        train_landmark_points,
    )

    t0 = time.perf_counter()
    torch.set_num_threads(threads)
    rinknet_dir = out if (out / "rinknet.json").is_file() else MODELS_DIR
    detector = RinkNetDetector(rinknet_dir, num_threads=threads, refine=False, landmark_points=False)
    init_info: dict[str, Any] | None = None
    init_manifest: dict[str, Any] = {}
    if init is not None:
        from tasks.detection.landmark_point import LANDMARK_POINT_WEIGHTS, load_point_manifest

        net0 = load_landmark_points_torch(init)
        init_manifest = load_point_manifest(init)
        init_info = {"dir": str(init), "sha256": init_manifest["sha256"].get(LANDMARK_POINT_WEIGHTS),
                     "command": init_manifest.get("training", {}).get("command")}
        pcfg = net0.config
        say(f"fine-tuning the landmark refiner from {init} ({init_info['sha256']})")
    else:
        pcfg = LandmarkPointConfig(context_factor=context_factor)
        net0 = LandmarkPointNet(pcfg)
    data_cfg = LandmarkPointDataConfig()
    data = build_landmark_point_cache(cache, clips, frames_per_clip, seed0, pcfg, detector, data_cfg, say)
    parts = [data]
    extra_info: dict[str, Any] | None = None
    if extra is not None:
        extra_cfg = LandmarkPointDataConfig(group_truth_crops=extra["group_truth_crops"])
        xdata = build_landmark_point_cache(extra["cache"], extra["clips"], extra["frames_per_clip"], extra["seed0"], pcfg,
                                           detector, extra_cfg, say, modes=extra["modes"])
        say(f"extra landmark training set: {len(xdata)} crops from {xdata.info.get('frames')} frames")
        parts.append(xdata)
        extra_info = {"cache": str(extra["cache"]), "clips": extra["clips"], "frames_per_clip": extra["frames_per_clip"],
                      "seed0": extra["seed0"], "modes": list(extra["modes"]), "frames": xdata.info.get("frames"),
                      "crops": len(xdata), "data_config": extra_cfg.cache_meta(),
                      "build_minutes": xdata.info.get("build_minutes")}
    focus_info: dict[str, Any] | None = None
    if focus is not None:
        from tasks.detection.landmark_point_data import blur_summary, build_focus_cache

        fdata = build_focus_cache(focus[0], focus[1], pcfg, detector, say)
        say(f"focus landmark training set: {len(fdata)} crops from {fdata.info.get('frames')} frames")
        parts.append(fdata)
        focus_info = {"cache": str(focus[0]), **focus[1].meta(), "frames": fdata.info.get("frames"), "crops": len(fdata),
                      "build_minutes": fdata.info.get("build_minutes"),
                      "arena_blur_px": {m: blur_summary(fdata.info, (m,)) for m in ("panning", "zoom")}}
    train_data = LandmarkPointData.concat(parts)
    data_s = time.perf_counter() - t0
    say(f"landmark refiner training set: {len(train_data)} crops from {train_data.info.get('frames')} frames")
    cfg = LandmarkPointTrainConfig(steps=steps, batch_size=batch_size, lr=lr, max_minutes=max_minutes, seed=seed,
                                   num_threads=threads, mode_balance=mode_balance)
    t_train = time.process_time()
    net, log = train_landmark_points(train_data, cfg, net=net0, progress=say)
    info = {
        "rinknet_sha256": load_manifest(rinknet_dir)["sha256"],
        "decode": init_manifest.get("decode") or asdict(LandmarkPointDecodeConfig()),  # fine-tuning keeps init's decoding
        "training": {
            "command": "rinkflow train " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
            "data_minutes": data_s / 60,
            # the caches' own build time (data_minutes is this run's, ~0 when the caches were reused)
            "data_build_minutes": train_data.info.get("build_minutes", data_s / 60),
            "train_cpu_minutes": (time.process_time() - t_train) / 60,
            "data": {"clips": clips, "frames_per_clip": frames_per_clip, "seed0": seed0,
                     "frames": data.info.get("frames"), "crops": len(data), "data_config": asdict(data_cfg)},
            **({"extra_data": extra_info} if extra_info is not None else {}),
            **({"focus_data": focus_info} if focus_info is not None else {}),
            **({"init": init_info} if init_info is not None else {}),
            **{k: v for k, v in log.items() if k != "history"},
            "final_losses": log["history"][-1] if log["history"] else {},
        },
    }
    save_landmark_points(net, out, info)
    say(f"wrote the landmark refiner to {out} in {(time.perf_counter() - t0) / 60:.1f} min")


def _train_refiner(
    out: Path, cache: Path, clips: int, frames_per_clip: int, seed0: int, steps: int, batch_size: int,
    max_minutes: float, seed: int, threads: int, det_threshold: float, say: Callable[[str], None],
    class_balance: float = 0.5, lr: float = 3e-3, contact_head: bool = False, contact_weight: float = 2.0,
    init: Path | None = None,
) -> None:
    """Refiner stage: crops from RinkNet's detections (the weights in ``out``, else the shipped
    ones) on freshly rendered full-resolution frames, then training (from scratch, or
    fine-tuning the refiner in ``init``) and export."""
    import torch

    from tasks.detection.refine_model import PersonRefiner, RefinerConfig
    from tasks.detection.rinknet import MODELS_DIR, DecodeConfig, RinkNetDetector, load_manifest
    from tasks.detection.training import (
        RefinerDataConfig,
        RefinerTrainConfig,
        build_refiner_cache,
        init_refiner_from,
        save_refiner,
        train_refiner,
    )

    t0 = time.perf_counter()
    torch.set_num_threads(threads)
    rinknet_dir = out if (out / "rinknet.json").is_file() else MODELS_DIR
    data_cfg = RefinerDataConfig(det_threshold=det_threshold)
    detector = RinkNetDetector(
        rinknet_dir, num_threads=threads, refine=False, decode=DecodeConfig(person_threshold=det_threshold)
    )
    rcfg = RefinerConfig(contact_head=contact_head)
    data = build_refiner_cache(cache, clips, frames_per_clip, seed0, rcfg, detector, data_cfg, say)
    render_s = time.perf_counter() - t0
    say(f"refiner training set: {len(data)} crops from {data.info.get('frames')} frames")
    cfg = RefinerTrainConfig(steps=steps, batch_size=batch_size, max_minutes=max_minutes, seed=seed, num_threads=threads,
                             class_balance=class_balance, lr=lr, contact_weight=contact_weight)
    torch.manual_seed(seed)
    net = PersonRefiner(rcfg)
    init_info = {} if init is None else init_refiner_from(net, init)
    if init_info:
        say(f"fine-tuning from {init} (new: {init_info['init_new_keys']})")
    net, log = train_refiner(data, cfg, net=net, progress=say)
    info = {
        "rinknet_sha256": load_manifest(rinknet_dir)["sha256"],
        "decode": {"det_power": 0.5, "keep_threshold": 0.05, "refine_boxes": True},
        "training": {
            "command": "rinkflow train " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
            "data_minutes": render_s / 60,
            # the cache's own build time (data_minutes is this run's, ~0 when the cache was reused)
            "data_build_minutes": data.info.get("build_minutes", render_s / 60),
            "data": {"clips": clips, "frames_per_clip": frames_per_clip, "seed0": seed0,
                     "frames": data.info.get("frames"), "crops": len(data), "data_config": asdict(data_cfg)},
            **init_info,
            **{k: v for k, v in log.items() if k != "history"},
            "final_losses": log["history"][-1] if log["history"] else {},
        },
    }
    save_refiner(net, out, info)
    say(f"wrote the refiner to {out} in {(time.perf_counter() - t0) / 60:.1f} min")


def _train_rinknet(
    out: Path, cache: Path, clips: int, frames_per_clip: int, seed0: int, steps: int, batch_size: int, lr: float,
    max_minutes: float, seed: int, threads: int, quiet: bool,
) -> None:
    """RinkNet stage (persons + landmarks)."""
    from tasks.detection.rinknet_model import RinkNet, RinkNetConfig
    from tasks.detection.training import TrainConfig, build_cache, save_model
    from tasks.detection.training import train as fit

    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not quiet:
            typer.echo(f"[{time.perf_counter() - t0:7.0f}s] {msg}", err=True)

    net_cfg = RinkNetConfig()
    data = build_cache(cache, clips, frames_per_clip, (net_cfg.input_w, net_cfg.input_h), seed0, say)
    render_s = time.perf_counter() - t0
    say(f"training set: {len(data)} frames")
    cfg = TrainConfig(steps=steps, batch_size=batch_size, lr=lr, max_minutes=max_minutes, seed=seed, num_threads=threads)
    out.mkdir(parents=True, exist_ok=True)
    net, log = fit(data, cfg, net=RinkNet(net_cfg), progress=say, checkpoint=cache.with_suffix(".ckpt.safetensors"), checkpoint_every=100)
    info = {
        "training": {
            "command": "rinkflow train " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
            "render_minutes": render_s / 60,
            "data": {"clips": clips, "frames_per_clip": frames_per_clip, "seed0": seed0, "frames": len(data)},
            **{k: v for k, v in log.items() if k != "history"},
            "final_losses": log["history"][-1] if log["history"] else {},
        }
    }
    save_model(net, out, info)
    say(f"wrote {out} in {(time.perf_counter() - t0) / 60:.1f} min")
    typer.echo(str(out / "rinknet.json"))
