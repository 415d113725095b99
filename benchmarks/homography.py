"""Localisation benchmark on held-out synthetic clips (issue 4).

For each camera mode (fixed, panning, zoom) it renders oracle clips (``tasks.synth``), decodes
the H.264 file, detects landmarks (``truth_replay`` with noise by default, or any registered
landmark detector), then scores, side by side on the same clips:

* ``rinkflow``: ``localize_chunk`` (identities from the carried prior, robust fit, inter-frame
  registration with players masked) + ``stabilize``;
* ``per-frame``: the published approach — a homography only where >= 4 landmarks are
  resolved in that frame alone, no temporal step (our identity search and RANSAC fit).

Scores: coverage, IoU_part, IoU_whole, foot-point error (true skate pixel through the
estimate vs the true rink position: median, p95), and seconds per frame of decoding vs
localisation in the same run.

    .venv/bin/python benchmarks/homography.py --seeds 1001 1002 --frames 150
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tasks.detection.base import get_landmark_detector  # noqa: E402
from tasks.detection.truth_replay import ReplayNoise  # noqa: E402
from tasks.homography import localize_chunk, measure_frame, stabilize, static_mask  # noqa: E402
from tasks.homography.metrics import score_clip  # noqa: E402
from tasks.synth import ClipConfig, load_truth, write_clip  # noqa: E402


def cv2_frames(video: str | Path) -> list[np.ndarray]:
    """Every frame of ``video`` decoded with OpenCV (BGR ``uint8``), in order: the benchmarks'
    decode, which their timings and cached detections were measured with."""
    cap = cv2.VideoCapture(str(video))
    imgs = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        imgs.append(img)
    cap.release()
    return imgs


def _foot_points(truth: Any, w: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    o = truth.objects
    sel = (o["visibility"] > 0.2) & o["foot_u_px"].between(0, w - 1) & o["foot_v_px"].between(0, h - 1)
    o = o[sel]
    return o["frame"].to_numpy(), o[["foot_u_px", "foot_v_px"]].to_numpy(float), o[["x_m", "y_m"]].to_numpy(float)


def run_clip(mode: str, seed: int, frames: int, width: int, height: int, detector: str, noise_px: float,
             workdir: Path) -> dict[str, Any]:
    cfg = ClipConfig(camera=mode, seed=seed, n_frames=frames, width=width, height=height)
    paths = write_clip(cfg, workdir)
    truth = load_truth(paths.truth_dir)
    rink = cfg.rink
    if detector == "truth_replay":
        lm_det = get_landmark_detector(
            "truth_replay", truth=truth, seed=seed,
            noise=ReplayNoise(landmark_noise_px=noise_px, miss_rate=0.1, false_positives=0.3),
        )
    else:
        lm_det = get_landmark_detector(detector)
    t0 = time.perf_counter()
    imgs = cv2_frames(paths.video)
    t_decode = time.perf_counter() - t0
    lms = lm_det.detect(imgs)
    # person boxes from truth mask the players for registration (the detector's job in the flow)
    boxes = {int(k): g[["x1", "y1", "x2", "y2"]].to_numpy(float) for k, g in truth.objects.groupby("frame")}
    t1 = time.perf_counter()
    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in imgs]
    masks = [static_mask(g.shape, boxes.get(i)) for i, g in enumerate(grays)]
    loc = localize_chunk(grays, lms, rink, image_wh=(width, height), masks=masks)
    t2 = time.perf_counter()
    series = stabilize(loc.measured, loc.interframe, image_wh=(width, height))
    t3 = time.perf_counter()
    per_frame = [measure_frame(lm, rink, None, image_wh=(width, height)) for lm in lms]
    t4 = time.perf_counter()
    H_true = truth.homographies()[: len(imgs)]
    fr, uv, xy = _foot_points(truth, width, height)
    ours = score_clip(series.H, H_true, (width, height), fr, uv, xy, rink, iou_every=3)
    base_H = np.stack([m.H if m.H is not None else np.full((3, 3), np.nan) for m in per_frame])
    base = score_clip(base_H, H_true, (width, height), fr, uv, xy, rink, iou_every=3)
    # ours on exactly the frames the per-frame method covers (a like-for-like accuracy check)
    common_H = np.where(np.isnan(base_H).any(axis=(1, 2))[:, None, None], np.nan, series.H)
    common = score_clip(common_H, H_true, (width, height), fr, uv, xy, rink, iou_every=3)
    n = len(imgs)
    status = {s: int((series.status == s).sum()) for s in ("measured", "propagated", "interpolated", "missing")}
    lm_counts = np.array([len(lm) for lm in lms])
    return {
        "clip": cfg.clip_id, "mode": mode, "frames": n, "ours": ours.__dict__, "per_frame": base.__dict__,
        "ours_on_per_frame_frames": common.__dict__,
        "status": status, "frames_lt4_landmarks": int((lm_counts < 4).sum()),
        "s_per_frame": {"decode": t_decode / n, "localize_chunk": (t2 - t1) / n, "stabilize": (t3 - t2) / n,
                        "per_frame_baseline": (t4 - t3) / n},
    }


def _agg(rows: list[dict[str, Any]], key: str) -> dict[str, float]:
    def w(field: str) -> float:
        vals = [(r[key][field], r[key]["n_frames"]) for r in rows if np.isfinite(r[key][field])]
        return float(sum(v * n for v, n in vals) / sum(n for _, n in vals)) if vals else float("nan")

    return {f: w(f) for f in ("coverage", "iou_part_mean", "iou_whole_mean", "foot_median_m", "foot_p95_m")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--modes", nargs="+", default=["fixed", "panning", "zoom"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1001, 1002])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--detector", default="truth_replay", help="landmark detector backend (default truth_replay)")
    ap.add_argument("--noise-px", type=float, default=2.0, help="truth_replay landmark pixel noise (1-σ)")
    ap.add_argument("--json", type=Path, default=None, help="write all per-clip rows here")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for mode in args.modes:
            for seed in args.seeds:
                r = run_clip(mode, seed, args.frames, args.width, args.height, args.detector, args.noise_px, Path(tmp))
                rows.append(r)
                print(json.dumps({k: r[k] for k in ("clip", "status", "frames_lt4_landmarks", "s_per_frame")}), file=sys.stderr)
    print(f"detector={args.detector} noise_px={args.noise_px} seeds={args.seeds} frames={args.frames} "
          f"size={args.width}x{args.height}")
    print("| mode | method | coverage | IoU_part | IoU_whole | foot median m | foot p95 m |")
    print("|---|---|---|---|---|---|---|")
    for mode in args.modes:
        sel = [r for r in rows if r["mode"] == mode]
        for key, label in (("ours", "rinkflow"), ("per_frame", "per-frame (published)"),
                           ("ours_on_per_frame_frames", "rinkflow, same frames as per-frame")):
            a = _agg(sel, key)
            print(f"| {mode} | {label} | {a['coverage']:.3f} | {a['iou_part_mean']:.4f} | {a['iou_whole_mean']:.4f} | "
                  f"{a['foot_median_m']:.3f} | {a['foot_p95_m']:.3f} |")
    sp = {k: float(np.mean([r["s_per_frame"][k] for r in rows])) for k in rows[0]["s_per_frame"]}
    print("\nseconds per frame (mean over clips): " + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in sp.items()))
    print(f"localize_chunk / decode = {sp['localize_chunk'] / sp['decode']:.2f}; "
          f"stabilize / decode = {sp['stabilize'] / sp['decode']:.3f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
