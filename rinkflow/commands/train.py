"""``rinkflow train``: train the default detector (RinkNet) on oracle-rendered frames."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

import typer

_EPILOG = (
    "Example (the shipped weights; ~30 min on 2 CPU cores):\n\n"
    "  rinkflow train --out models --clips 96 --frames-per-clip 10 --steps 3000\n\n"
    "Renders the training frames once to --cache (reused when the render settings match), trains, "
    "and writes OUT/rinknet.safetensors, OUT/rinknet.onnx and OUT/rinknet.json (config, sha256 "
    "checksums, training command and losses). Prints the manifest path on stdout."
)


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
    ) -> None:
        """Train RinkNet (persons + landmarks, one network) on frames rendered by the oracle."""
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
