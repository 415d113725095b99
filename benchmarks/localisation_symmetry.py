"""Wrong-end (rink-symmetry) fits of the localisation, Round 10 (docs/benchmarks/homography.md).

Renders oracle clips once, runs the default landmark detector once, caches both under
``--cache`` (``<mode>_<seed>/``: the mp4, the truth and the landmark detections), then runs
:func:`tasks.homography.localize_chunk` + :func:`tasks.homography.stabilize` with one or more
variants on the *same* frames and detections and scores them as ``benchmarks/homography.py``
does, plus:

* ``wrong``: frames with a homography whose median foot error (true skate pixels through the
  estimate vs their true rink positions) exceeds ``--wrong-m`` (2 m) — a wrong fit;
* ``wrong_clips``: clips with at least one wrong frame;
* per clip: frames measured / propagated, the true and the fitted camera of the first wrong
  measured frame (``--verbose``).

    .venv/bin/python benchmarks/localisation_symmetry.py --modes zoom --seeds 1201 1202 1203 --variants off on

``--variants``: ``off`` = ``localize_chunk(measure_config=MeasureConfig(), prior=CameraPrior())``
(before Round 10), ``on`` = its defaults ``CHUNK_MEASURE_CONFIG`` (inliers closer than 30 px
count once) and ``CHUNK_PRIOR`` (the optical axis meets the ice within 6 m of the rink);
``distinct`` / ``aim``: one of the two; ``d15`` … ``d40``: other radii with ``CHUNK_PRIOR``;
``nodrift``: ``on`` + ``MeasureConfig.fixed_centre_above_focal_w=1.6``; ``tight``: ``on`` + a
camera prior of |x| <= 10 m, z >= 4 m; ``nodrift_tight``: both (opt-in experiments).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from benchmarks.homography import cv2_frames  # noqa: E402
from tasks.detection.base import get_landmark_detector  # noqa: E402
from tasks.homography import MeasureConfig, localize_chunk, stabilize, static_mask  # noqa: E402
from tasks.homography.chunk import CHUNK_MEASURE_CONFIG, CHUNK_PRIOR  # noqa: E402
from tasks.homography.metrics import foot_errors_m, score_clip  # noqa: E402
from tasks.homography.types import CameraPrior  # noqa: E402
from tasks.synth import ClipConfig, load_truth, write_clip  # noqa: E402

VARIANTS: dict[str, dict[str, Any]] = {
    "off": {"measure_config": MeasureConfig(), "prior": CameraPrior()},  # before Round 10
    "on": {"measure_config": CHUNK_MEASURE_CONFIG, "prior": CHUNK_PRIOR},  # the default since Round 10
    "distinct": {"measure_config": CHUNK_MEASURE_CONFIG, "prior": CameraPrior()},
    "nodrift": {"measure_config": dataclasses.replace(CHUNK_MEASURE_CONFIG, fixed_centre_above_focal_w=1.6),
                "prior": CHUNK_PRIOR},
    "tight": {"measure_config": CHUNK_MEASURE_CONFIG,
              "prior": dataclasses.replace(CHUNK_PRIOR, x_range_m=(-10.0, 10.0), z_range_m=(4.0, 45.0))},
    "nodrift_tight": {"measure_config": dataclasses.replace(CHUNK_MEASURE_CONFIG, fixed_centre_above_focal_w=1.6),
                      "prior": dataclasses.replace(CHUNK_PRIOR, x_range_m=(-10.0, 10.0), z_range_m=(4.0, 45.0))},
    "aim": {"measure_config": MeasureConfig(), "prior": CHUNK_PRIOR},
    **{f"d{r}": {"measure_config": MeasureConfig(min_distinct_px=float(r)), "prior": CHUNK_PRIOR} for r in (15, 20, 40)},
}


def prepare(mode: str, seed: int, frames: int, width: int, height: int, cache: Path) -> dict[str, Any]:
    """Render + detect once (cached)."""
    cfg = ClipConfig(camera=mode, seed=seed, n_frames=frames, width=width, height=height)
    d = cache / f"{mode}_{seed}_{frames}_{width}x{height}"
    lm_path = d / "landmarks.pkl"
    if not lm_path.exists():
        d.mkdir(parents=True, exist_ok=True)
        paths = write_clip(cfg, d)
        imgs = cv2_frames(paths.video)
        det = get_landmark_detector("default", landmark_refine=True)
        t0 = time.process_time()
        lms = det.detect(imgs)
        t_det = time.process_time() - t0
        tmp = lm_path.with_suffix(".partial")
        tmp.write_bytes(pickle.dumps({"lms": lms, "video": paths.video.name, "truth": paths.truth_dir.name,
                                      "detect_cpu_s": t_det}))
        tmp.rename(lm_path)
    meta = pickle.loads(lm_path.read_bytes())
    return {"cfg": cfg, "dir": d, **meta}


def clip_inputs(entry: dict[str, Any]) -> dict[str, Any]:
    """A prepared clip's frames, masks, true homographies and visible true foot points."""
    cfg: ClipConfig = entry["cfg"]
    truth = load_truth(entry["dir"] / entry["truth"])
    imgs = cv2_frames(entry["dir"] / entry["video"])
    w, h = cfg.width, cfg.height
    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in imgs]
    boxes = {int(k): g[["x1", "y1", "x2", "y2"]].to_numpy(float) for k, g in truth.objects.groupby("frame")}
    masks = [static_mask(g.shape, boxes.get(i)) for i, g in enumerate(grays)]
    o = truth.objects
    sel = (o["visibility"] > 0.2) & o["foot_u_px"].between(0, w - 1) & o["foot_v_px"].between(0, h - 1)
    o = o[sel]
    return {"cfg": cfg, "truth": truth, "n": len(imgs), "grays": grays, "masks": masks,
            "H_true": truth.homographies()[: len(imgs)], "fr": o["frame"].to_numpy(),
            "uv": o[["foot_u_px", "foot_v_px"]].to_numpy(float), "xy": o[["x_m", "y_m"]].to_numpy(float)}


def frame_foot_medians(H: np.ndarray, usable: np.ndarray, ci: dict[str, Any]) -> np.ndarray:
    """(F,) median foot error (m) of each usable frame's homography; NaN elsewhere."""
    fr, uv, xy = ci["fr"], ci["uv"], ci["xy"]
    per_frame = np.full(ci["n"], np.nan)
    for i in np.flatnonzero(usable):
        m = fr == i
        if m.any():
            per_frame[i] = float(np.median(foot_errors_m(H[i], uv[m], xy[m])))
    return per_frame


def evaluate(entry: dict[str, Any], variants: list[str], wrong_m: float) -> dict[str, Any]:
    ci = clip_inputs(entry)
    cfg, truth, grays, masks = ci["cfg"], ci["truth"], ci["grays"], ci["masks"]
    lms = entry["lms"]
    w, h = cfg.width, cfg.height
    H_true, fr, uv, xy = ci["H_true"], ci["fr"], ci["uv"], ci["xy"]
    imgs = grays
    out: dict[str, Any] = {"clip": cfg.clip_id, "mode": cfg.camera, "seed": cfg.seed, "frames": len(imgs),
                           "frames_lt4_landmarks": int(sum(len(lm) < 4 for lm in lms)), "variants": {}}
    first_H: np.ndarray | None = None
    for v in variants:
        t0 = time.process_time()
        loc = localize_chunk(grays, lms, cfg.rink, image_wh=(w, h), masks=masks, **VARIANTS[v])
        t_loc = time.process_time() - t0
        series = stabilize(loc.measured, loc.interframe, image_wh=(w, h))
        if first_H is None:
            first_H = series.H
        same = bool(np.array_equal(series.H, first_H, equal_nan=True))
        sc = score_clip(series.H, H_true, (w, h), fr, uv, xy, cfg.rink, iou_every=3)
        per_frame = frame_foot_medians(series.H, series.usable, ci)
        wrong = np.flatnonzero(per_frame > wrong_m)
        status = {s: int((series.status == s).sum()) for s in ("measured", "propagated", "interpolated", "missing")}
        reasons: dict[str, int] = {}
        for m in loc.measured:
            if m.H is None and ("distinct" in m.reason or "implausible" in m.reason):
                key = m.reason.split(":")[-1].strip()[:60]
                reasons[key] = reasons.get(key, 0) + 1
        first = None
        meas_wrong = [i for i in wrong if loc.measured[i].H is not None]
        if meas_wrong:
            i = int(meas_wrong[0])
            cam = truth.camera.iloc[i].to_dict() if hasattr(truth, "camera") else {}
            first = {"frame": i, "names": list(loc.measured[i].names),
                     "fitted": loc.measured[i].camera.__dict__ if loc.measured[i].camera else None,
                     "true": {k: float(cam[k]) for k in cam if isinstance(cam[k], (int, float, np.floating))}}
        out["variants"][v] = {
            "scores": sc.__dict__, "status": status, "n_wrong": len(wrong),
            "n_wrong_measured": len(meas_wrong), "foot_median_ok_frames_m": float(np.nanmedian(per_frame[per_frame <= wrong_m])) if (per_frame <= wrong_m).any() else float("nan"),
            "localize_cpu_ms_per_frame": 1000 * t_loc / len(imgs), "rejections": reasons, "first_wrong": first,
            "H_identical_to_first_variant": same,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--modes", nargs="+", default=["zoom"])
    ap.add_argument("--seeds", nargs="+", type=int, required=True)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--variants", nargs="+", default=["off", "on"], choices=sorted(VARIANTS))
    ap.add_argument("--wrong-m", type=float, default=2.0)
    ap.add_argument("--cache", type=Path, default=ROOT / "data/bench/loc_r10/cache")
    ap.add_argument("--prepare-only", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    rows = []
    for mode in args.modes:
        for seed in args.seeds:
            e = prepare(mode, seed, args.frames, args.width, args.height, args.cache)
            if args.prepare_only:
                print(f"prepared {e['cfg'].clip_id}", file=sys.stderr, flush=True)
                continue
            r = evaluate(e, args.variants, args.wrong_m)
            rows.append(r)
            line = {v: (r["variants"][v]["status"], r["variants"][v]["n_wrong"],
                        round(r["variants"][v]["scores"]["foot_median_m"], 3)) for v in args.variants}
            print(json.dumps({"clip": r["clip"], "lt4": r["frames_lt4_landmarks"], **line}), file=sys.stderr, flush=True)
            if args.verbose:
                for v in args.variants:
                    print(v, json.dumps(r["variants"][v]["first_wrong"], default=float), r["variants"][v]["rejections"],
                          file=sys.stderr, flush=True)
    if args.prepare_only:
        return 0
    print(f"seeds={args.seeds} frames={args.frames} size={args.width}x{args.height} wrong = frame foot median > {args.wrong_m} m")
    print("| mode | variant | clips | coverage | IoU_part | IoU_whole | foot median m | foot p95 m | wrong frames | wrong clips | "
          "foot median, right frames m | localize ms/frame (CPU) | clips with H identical to the first variant |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for mode in args.modes:
        sel = [r for r in rows if r["mode"] == mode]
        for v in args.variants:
            a = _agg([r["variants"][v]["scores"] for r in sel])
            nw = sum(r["variants"][v]["n_wrong"] for r in sel)
            wc = sum(r["variants"][v]["n_wrong"] > 0 for r in sel)
            okm = [r["variants"][v]["foot_median_ok_frames_m"] for r in sel]
            okm = [x for x in okm if np.isfinite(x)]
            ms = float(np.mean([r["variants"][v]["localize_cpu_ms_per_frame"] for r in sel]))
            same = sum(bool(r["variants"][v].get("H_identical_to_first_variant")) for r in sel)
            print(f"| {mode} | {v} | {len(sel)} | {a['coverage']:.3f} | {a['iou_part_mean']:.4f} | {a['iou_whole_mean']:.4f} | "
                  f"{a['foot_median_m']:.3f} | {a['foot_p95_m']:.3f} | {nw} | {wc} | "
                  f"{(float(np.median(okm)) if okm else float('nan')):.3f} | {ms:.1f} | {same} of {len(sel)} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


def _agg(scores: list[dict[str, Any]]) -> dict[str, float]:
    def w(field: str) -> float:
        vals = [(s[field], s["n_frames"]) for s in scores if np.isfinite(s[field])]
        return float(sum(v * n for v, n in vals) / sum(n for _, n in vals)) if vals else float("nan")

    return {f: w(f) for f in ("coverage", "iou_part_mean", "iou_whole_mean", "foot_median_m", "foot_p95_m")}


if __name__ == "__main__":
    sys.exit(main())
