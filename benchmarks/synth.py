"""Render speed of the synthetic oracle: frames/s, render only and render + H.264 encode.

    .venv/bin/python benchmarks/synth.py [--frames 150] [--sizes 1280x720,1920x1080]
        [--camera panning] [--threads 2] [--quick]      (or: rinkflow bench synth …)

Prints one table (markdown) to stdout: per size, set-up seconds (motion, camera path, arena
textures), render-only fps, render+encode fps (PyAV libx264 veryfast, crf 23) and their ratio,
all measured in the same run on the same clip; wall-clock fps and fps per CPU-second of this
process (robust to other jobs sharing the cores; with ``--threads 1`` it is the one-core speed).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2

from tasks.synth.clip import H264Writer, PreparedClip
from tasks.synth.config import ClipConfig, parse_size


def bench(cfg: ClipConfig) -> dict[str, float]:
    t0 = time.perf_counter()
    clip = PreparedClip(cfg)
    setup = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(cfg.n_frames):
        clip.render(k)
    render, render_cpu = time.perf_counter() - t0, time.process_time() - c0
    clip = PreparedClip(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        writer = H264Writer(Path(tmp) / "bench.mp4", cfg.width, cfg.height, cfg.fps, cfg.crf)
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(cfg.n_frames):
            img, _ = clip.render(k)
            writer.write(img)
        writer.close()
        both, both_cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "setup_s": setup,
        "render_fps": cfg.n_frames / render,
        "render_encode_fps": cfg.n_frames / both,
        "render_cpu_fps": cfg.n_frames / render_cpu,
        "render_encode_cpu_fps": cfg.n_frames / both_cpu,
        "static_redraws": float(clip.static.n_renders),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--sizes", default="1280x720,1920x1080")
    ap.add_argument("--camera", default="panning")
    ap.add_argument("--scenario", default="game")
    ap.add_argument("--threads", type=int, default=2, help="cv2 threads")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="30 frames at 1280x720 only (smoke run)")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.sizes = 30, "1280x720"
    cv2.setNumThreads(args.threads)
    print(f"load average before: {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()}), cv2 threads {args.threads}")
    print("| size | camera | frames | set-up s | render fps (wall) | render+encode fps (wall) | wall ratio | "
          "render fps per CPU-s | render+encode fps per CPU-s | arena redraws |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for size in args.sizes.split(","):
        w, h = parse_size(size)
        extra = {"region": "C", "movement": "lateral"} if args.scenario == "study3" else {}
        cfg = ClipConfig(scenario=args.scenario, camera=args.camera, seed=args.seed, n_frames=args.frames,
                         width=w, height=h, **extra)
        r = bench(cfg)
        print(f"| {w}x{h} | {args.camera} | {args.frames} | {r['setup_s']:.2f} | {r['render_fps']:.1f} | "
              f"{r['render_encode_fps']:.1f} | {r['render_fps'] / r['render_encode_fps']:.2f} | "
              f"{r['render_cpu_fps']:.1f} | {r['render_encode_cpu_fps']:.1f} | {int(r['static_redraws'])} |")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
