"""Inter-frame registration speed and accuracy, variants side by side in one run (issue 4).

On short ``tasks.synth`` clips (H.264, decoded with cv2) it times, per frame: decoding, the
original per-pair :func:`tasks.homography.interframe` (corners detected every frame, pyramids
built twice per call), and :class:`tasks.homography.interframe.InterframeTracker` variants
(pyramid once per frame; corners tracked on), plus the whole ``localize_chunk`` (with the
camera fit's finite-difference solver and the default Levenberg–Marquardt one). Accuracy of
each registration variant: the true inter-frame motion (from the truth homographies) vs the
estimate, as the pixel error over a 9×5 grid of the frame, median and p95 over all frames.

    .venv/bin/python benchmarks/homography_speed.py --seeds 1001 1002 --frames 90
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.homography import cv2_frames  # noqa: E402
from tasks.detection.base import get_landmark_detector  # noqa: E402
from tasks.detection.truth_replay import ReplayNoise  # noqa: E402
from tasks.homography import localize_chunk, static_mask  # noqa: E402
from tasks.homography.interframe import InterframeConfig, InterframeTracker, interframe  # noqa: E402
from tasks.homography.measure import MeasureConfig  # noqa: E402
from tasks.synth import ClipConfig, load_truth, write_clip  # noqa: E402


def _errors(Ms: list[Any], H_true: np.ndarray, w: int, h: int) -> np.ndarray:
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 5))
    grid = np.stack([gu.ravel(), gv.ravel()], 1).reshape(-1, 1, 2)
    out = []
    for i in range(1, len(Ms)):
        if Ms[i] is None:
            continue
        T = np.linalg.inv(H_true[i]) @ H_true[i - 1]  # image i-1 -> image i
        a = cv2.perspectiveTransform(grid, T / T[2, 2])
        b = cv2.perspectiveTransform(grid, Ms[i])
        out.append(np.median(np.linalg.norm((a - b).reshape(-1, 2), axis=1)))
    return np.array(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--modes", nargs="+", default=["fixed", "panning", "zoom"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1001, 1002])
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--clips-dir", type=Path, default=None, help="reuse/keep rendered clips here")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    base = InterframeConfig()
    before = replace(base, lk_win_px=21)  # the registration before the speed-up (21 px LK window)
    variants: dict[str, Any] = {
        "interframe() per pair, 21 px window (before)": ("pair", before),
        "interframe() per pair, 11 px window": ("pair", base),
        "tracker, 21 px window": ("track", before),
        "tracker, default (11 px, keep 0.6, K=10) (after)": ("track", base),
        "tracker, 11 px, 150 corners": ("track", replace(base, max_corners=150)),
    }
    # localize_chunk before: a tracker that detects every frame with the 21 px window is the
    # per-pair interframe() exactly (tests/tasks/test_homography_tracker.py checks it)
    chunk_variants = {"localize_chunk before (truth_replay 2 px)": (replace(before, redetect_every=1), "trf-2point"),
                      "localize_chunk, finite-difference camera fit (trf-2point)": (base, "trf-2point"),
                      "localize_chunk after (truth_replay 2 px, lm camera fit)": (base, "lm")}
    rows: dict[str, dict[str, list[float]]] = {}
    tmp = tempfile.TemporaryDirectory()
    root = args.clips_dir or Path(tmp.name)
    for mode in args.modes:
        for seed in args.seeds:
            cfg = ClipConfig(camera=mode, seed=seed, n_frames=args.frames, width=args.width, height=args.height)
            d = root / f"{mode}_{seed}"
            d.mkdir(parents=True, exist_ok=True)
            video = d / f"{cfg.clip_id}.mp4"
            truth_dir = d / f"{cfg.clip_id}.truth"
            if not video.exists():
                paths = write_clip(cfg, d)
                video, truth_dir = paths.video, paths.truth_dir
            truth = load_truth(truth_dir)
            t0 = time.process_time()
            imgs = cv2_frames(video)
            n = len(imgs)
            rows.setdefault("decode", {}).setdefault(mode, []).append((time.process_time() - t0) / n * 1e3)
            grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in imgs]
            boxes = {int(k): g[["x1", "y1", "x2", "y2"]].to_numpy(float) for k, g in truth.objects.groupby("frame")}
            masks = [static_mask(g.shape, boxes.get(i)) for i, g in enumerate(grays)]
            H_true = truth.homographies()[:n]
            for name, (kind, vc) in variants.items():
                t0 = time.process_time()
                Ms: list[Any] = [None]
                if kind == "pair":
                    for i in range(1, n):
                        Ms.append(interframe(grays[i - 1], grays[i], masks[i - 1], guess=Ms[-1], config=vc))
                else:
                    tr = InterframeTracker(vc)
                    tr.step(grays[0])
                    for i in range(1, n):
                        Ms.append(tr.step(grays[i], masks[i - 1], guess=Ms[-1]))
                dt = (time.process_time() - t0) / n * 1e3
                err = _errors(Ms, H_true, args.width, args.height)
                r = rows.setdefault(name, {})
                r.setdefault(mode, []).append(dt)
                r.setdefault(mode + ":err", []).extend(err.tolist())
                r.setdefault(mode + ":fail", []).append(sum(M is None for M in Ms[1:]))
            lm_det = get_landmark_detector("truth_replay", truth=truth, seed=seed,
                                           noise=ReplayNoise(landmark_noise_px=2.0, miss_rate=0.1, false_positives=0.3))
            lms = lm_det.detect(imgs)
            for name, (ic, solver) in chunk_variants.items():
                t0 = time.process_time()
                localize_chunk(grays, lms, cfg.rink, image_wh=(args.width, args.height), masks=masks, interframe_config=ic,
                               measure_config=MeasureConfig(solver=solver))
                rows.setdefault(name, {}).setdefault(mode, []).append((time.process_time() - t0) / n * 1e3)
            print(f"done {mode} {seed}", file=sys.stderr, flush=True)
    print(f"seeds={args.seeds} frames={args.frames} size={args.width}x{args.height} cv2 threads=1 (CPU time of this process)")
    dec = {m: float(np.mean(rows["decode"][m])) for m in args.modes}
    print("| step | " + " | ".join(f"{m} ms/frame (× decode)" for m in args.modes) + " | " +
          " | ".join(f"{m} reg err med/p95 px (fails)" for m in args.modes) + " |")
    print("|---|" + "---|" * (2 * len(args.modes)))
    for name, r in rows.items():
        t = " | ".join(f"{np.mean(r[m]):.1f} ({np.mean(r[m]) / dec[m]:.1f}×)" for m in args.modes)
        if mode + ":err" in r:
            e = " | ".join(f"{np.median(r[m + ':err']):.2f} / {np.percentile(r[m + ':err'], 95):.2f} ({sum(r[m + ':fail'])})"
                           for m in args.modes)
        else:
            e = " | ".join("" for _ in args.modes)
        print(f"| {name} | {t} | {e} |")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
