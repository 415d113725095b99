"""Detection benchmark: accuracy on held-out oracle clips by camera mode, and speed per backend.

Usage (the figures in docs/benchmarks/detection.md):

    .venv/bin/python benchmarks/detection.py --clips-per-mode 4 --frames-per-clip 8 --json out/detection_bench.json

Accuracy: clips rendered by the oracle with seeds ≥ 100000 (training uses 1…N), 1280×720, a
quarter of them the study3 scenario; boxes scored with COCO mAP (faster-coco-eval), truth
boxes with visibility < 0.3 or shorter than 10 px are "don't care"; landmarks scored as the
share of visible true landmarks with a same-group detection within 3 px (one-to-one).
Speed: frames/s of ``detect_all`` (resize + forward + decode + NMS) on 1280×720 frames for
each backend, side by side in one run, with the cost of the resize alone as the reference.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.detection.metrics import GroundTruthBoxes, evaluate_boxes, landmark_scores
from tasks.detection.rinknet import DecodeConfig, RinkNetDetector
from tasks.detection.training import truth_labels
from tasks.detection.types import PERSON_CLASSES, Detections

MODES = ("fixed", "panning", "zoom")


def eval_configs(mode: str, n: int, seed0: int = 100_000, n_frames: int = 90) -> list[Any]:
    from tasks.synth.config import randomize

    out = []
    for i in range(n):
        scenario = "study3" if i % 4 == 3 else "game"
        out.append(randomize(seed0 + 1000 * MODES.index(mode) + i, scenario=scenario, camera=mode, n_frames=n_frames))
    return out


def render_eval(mode: str, clips: int, frames_per_clip: int) -> list[tuple[np.ndarray, Any]]:
    from tasks.synth.clip import PreparedClip

    frames = []
    for cfg in eval_configs(mode, clips):
        clip = PreparedClip(cfg)
        for k in np.linspace(0, cfg.n_frames - 1, frames_per_clip).round().astype(int):
            frames.append(clip.render(int(k), cfg.jpeg_quality))
    return frames


def accuracy(det: RinkNetDetector, frames: list[tuple[np.ndarray, Any]]) -> dict[str, Any]:
    preds, lms = det.detect_all([f for f, _ in frames])
    gts, lm_truth = [], []
    for _, ft in frames:
        boxes, cls, ign, pts, grp = truth_labels(ft, 1.0, 1.0)
        gts.append(GroundTruthBoxes(Detections(boxes, np.ones(len(boxes)), cls.astype(np.int32), PERSON_CLASSES), ign))
        from tasks.rink import LANDMARK_GROUPS

        lm_truth.append((pts, [LANDMARK_GROUPS[g] for g in grp]))
    return {
        "frames": len(frames),
        "boxes": evaluate_boxes(preds, gts),
        "boxes_class_agnostic": evaluate_boxes(preds, gts, class_agnostic=True)["all"],
        "landmarks_3px": landmark_scores(lms, lm_truth, tol_px=3.0),
        "landmarks_5px": landmark_scores(lms, lm_truth, tol_px=5.0),
    }


def speed(model_dir: Path | None, frames: list[np.ndarray], n: int) -> dict[str, float]:
    """frames/s of detect_all on 1280×720 frames per backend × threads × batch, one run."""
    out: dict[str, float] = {}
    batch = [frames[i % len(frames)] for i in range(n)]
    t = time.perf_counter()
    for f in batch:
        cv2.resize(f, (640, 352), interpolation=cv2.INTER_AREA)
    out["resize_only"] = n / (time.perf_counter() - t)
    for threads in (1, 2):
        import torch

        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
        for backend, sizes in (("onnxruntime", (1, 4)), ("torch", (4,)), ("cv2", (4,))):
            for bs in sizes:
                det = RinkNetDetector(model_dir, backend=backend, num_threads=threads, batch_size=bs)
                det.detect_all([f.copy() for f in batch[:bs]])  # warm-up
                reps = n if backend == "onnxruntime" else max(8, n // 3)
                run = [f.copy() for f in batch[:reps]]  # fresh arrays: no memo hits
                t = time.perf_counter()
                det.detect_all(run)
                out[f"{backend}_t{threads}_b{bs}"] = reps / (time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model-dir", type=Path, default=None)
    ap.add_argument("--clips-per-mode", type=int, default=4)
    ap.add_argument("--frames-per-clip", type=int, default=8)
    ap.add_argument("--speed-frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1, help="threads for the accuracy pass")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--frames-cache", type=Path, default=None, help="pickle of the rendered held-out frames (reused)")
    ap.add_argument("--render-only", action="store_true", help="only render (and cache) the held-out frames")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    # mAP is computed over all boxes above 0.05 (COCO practice); landmarks at the default 0.3
    det = None if args.render_only else RinkNetDetector(
        args.model_dir, num_threads=args.threads, decode=DecodeConfig(person_threshold=0.05)
    )
    report: dict[str, Any] = {"by_mode": {}, "args": {k: str(v) for k, v in vars(args).items()}}
    all_frames: list[tuple[np.ndarray, Any]] = []
    rendered: dict[str, list[tuple[np.ndarray, Any]]] = {}
    key = f"{args.clips_per_mode}x{args.frames_per_clip}"
    if args.frames_cache and args.frames_cache.is_file():
        with open(args.frames_cache, "rb") as fh:
            stored = pickle.load(fh)
        rendered = stored["frames"] if stored.get("key") == key else {}
    for mode in MODES:
        t = time.perf_counter()
        if mode not in rendered:
            rendered[mode] = render_eval(mode, args.clips_per_mode, args.frames_per_clip)
        frames = rendered[mode]
        all_frames += frames
        if det is not None:
            report["by_mode"][mode] = accuracy(det, frames)
        print(f"{mode}: {len(frames)} frames in {time.perf_counter() - t:.0f}s", file=sys.stderr)
    if args.frames_cache:
        args.frames_cache.parent.mkdir(parents=True, exist_ok=True)
        with open(args.frames_cache, "wb") as fh:
            pickle.dump({"key": key, "frames": rendered}, fh)
    if det is None:
        return
    report["all"] = accuracy(det, all_frames)
    if not args.skip_speed:
        report["speed_fps_1280x720"] = speed(args.model_dir, [f for f, _ in all_frames[:16]], args.speed_frames)
    print("| mode | frames | mAP@0.5 | mAP@0.5:0.95 | P | R | mAP@0.5 (any class) | landmarks ≤3 px | ≤5 px | lm precision@3 | median px |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in [*report["by_mode"].items(), ("all", report["all"])]:
        b, a, l3, l5 = r["boxes"]["all"], r["boxes_class_agnostic"], r["landmarks_3px"], r["landmarks_5px"]
        print(f"| {name} | {r['frames']} | {b['map50']:.3f} | {b['map50_95']:.3f} | {b['precision']:.3f} | {b['recall']:.3f} | "
              f"{a['map50']:.3f} | {l3['recall']:.3f} | {l5['recall']:.3f} | {l3['precision']:.3f} | {l3['median_err_px']:.2f} |")
    print("\n| class | n | AP@0.5 | AP@0.5:0.95 | P | R |\n|---|---|---|---|---|---|")
    for cls, m in report["all"]["boxes"].items():
        print(f"| {cls} | {m['n_true']} | {m['map50']:.3f} | {m['map50_95']:.3f} | {m['precision']:.3f} | {m['recall']:.3f} |")
    if "speed_fps_1280x720" in report:
        print("\n| backend | frames/s at 1280×720 |\n|---|---|")
        for k, v in report["speed_fps_1280x720"].items():
            print(f"| {k} | {v:.1f} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
