"""Ground-contact point benchmark: the person refiner's contact head vs box-based foot points.

Usage (the figures in docs/benchmarks/detection.md, "Round 6 (contact point)"):

    # tuning clips (seeds 7000…; choices are made here)
    .venv/bin/python benchmarks/contact_point.py --seed0 7000 --frames-cache data/bench/contact_point/tune_frames.pkl \
        --refiner-dir models --refiner-dir /tmp/contact/v1 --json data/bench/contact_point/tune.json
    # held-out clips (seeds 130000…; once, at the end)
    .venv/bin/python benchmarks/contact_point.py --seed0 130000 --frames-cache data/bench/contact_point/heldout_frames.pkl \
        --refiner-dir models --refiner-dir /tmp/contact/v1 --json data/bench/contact_point/heldout.json

Clips: ``--clips-per-mode`` oracle clips per camera mode (fixed / panning / zoom; seeds
``seed0 + 100·mode + i``, every 4th the study3 scenario, 1280×720), ``--frames`` consecutive
frames each (``--stride`` apart). No training run uses these seeds (RinkNet 1…96, the refiner
501…580, the landmark refiner 3001…3096, detection held-out ≥ 100000 with 1000 between modes).

Per refiner (``--refiner-dir``, repeatable): the default detector (RinkNet at its 0.3
threshold + that refiner; landmark passes off, they do not touch the boxes) on every frame;
detections matched one-to-one to the non-"don't care" true boxes (greedy by score, IoU ≥ 0.5,
any class). For each match, the error of the foot point vs the truth's ``foot_uv`` (the
projection of the body centre on the ice):

* ``head``: the refiner's contact point (``Detections.contact_uv``; refiners with the head only),
* ``bottom_centre``: ((x1 + x2) / 2, y2) of the refined box,
* ``centre_height``: the box centre + half the track's running-median height (the velocity
  stage's default, :func:`tasks.velocity.positions.centre_height_foot_points`), per true object
  over its matched frames (an ideal track: identity from the truth),

in pixels and in rink metres through the TRUE homography (median, p90, p95), by camera mode, by
box height (720p-equivalent px) and for partly hidden bodies (visibility < 0.9).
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

from tasks.detection.postprocess import box_iou
from tasks.detection.rinknet import RinkNetDetector
from tasks.detection.training import truth_labels
from tasks.velocity.positions import centre_height_foot_points

MODES = ("fixed", "panning", "zoom")
METHODS = ("head", "bottom_centre", "centre_height")
#: box-height bins, 720p-equivalent pixels
HEIGHT_BINS = ((0.0, 50.0), (50.0, 80.0), (80.0, 120.0), (120.0, 1e9))


def clip_configs(mode: str, n: int, seed0: int, n_frames: int) -> list[Any]:
    from tasks.synth.config import randomize

    return [randomize(seed0 + 100 * MODES.index(mode) + i, scenario="study3" if i % 4 == 3 else "game", camera=mode,
                      n_frames=n_frames) for i in range(n)]


def render_clips(mode: str, clips: int, frames: int, stride: int, seed0: int) -> list[list[tuple[bytes, Any]]]:
    """Per clip, ``frames`` consecutive frames (every ``stride``-th) as lossless PNG + truth."""
    from tasks.synth.clip import PreparedClip

    out = []
    for cfg in clip_configs(mode, clips, seed0, frames * stride):
        clip = PreparedClip(cfg)
        rows = []
        for k in range(0, frames * stride, stride):
            img, ft = clip.render(k, cfg.jpeg_quality)
            ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            if not ok:
                raise RuntimeError("PNG encoding failed")
            rows.append((buf.tobytes(), ft))
        out.append(rows)
    return out


def match(det_xyxy: np.ndarray, det_score: np.ndarray, true_xyxy: np.ndarray, min_iou: float = 0.5) -> list[tuple[int, int]]:
    """Greedy one-to-one (detection, truth) pairs by descending score with IoU ≥ ``min_iou``."""
    if not len(det_xyxy) or not len(true_xyxy):
        return []
    iou = box_iou(det_xyxy.astype(np.float64), true_xyxy.astype(np.float64))
    used: set[int] = set()
    pairs = []
    for i in np.argsort(-det_score, kind="stable"):
        cand = [(float(iou[i, j]), j) for j in range(iou.shape[1]) if j not in used and iou[i, j] >= min_iou]
        if cand:
            j = max(cand)[1]
            used.add(j)
            pairs.append((int(i), int(j)))
    return pairs


def to_rink(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.c_[uv, np.ones(len(uv))] @ np.asarray(H, np.float64).T
    return p[:, :2] / p[:, 2:3]


def measure(det: RinkNetDetector, clips: dict[str, list[list[tuple[bytes, Any]]]]) -> list[dict[str, Any]]:
    """One record per matched detection: mode, clip, frame, object, height, visibility, and the
    pixel / metre error of every method."""
    records: list[dict[str, Any]] = []
    for mode, mode_clips in clips.items():
        for ci, rows in enumerate(mode_clips):
            imgs = [np.asarray(cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR), np.uint8) for b, _ in rows]
            dets = det.detect(imgs)
            clip_recs: list[dict[str, Any]] = []
            for fi, ((_, ft), d) in enumerate(zip(rows, dets, strict=True)):
                boxes, _cls, ign, _, _ = truth_labels(ft, 1.0, 1.0)
                kept = np.asarray(ft.in_frame, bool) & np.isfinite(np.asarray(ft.xyxy, np.float64)).all(axis=1)
                ids = np.asarray(ft.object_id)[kept]
                foot = np.asarray(ft.foot_uv, np.float64)[kept]
                vis = np.asarray(ft.visibility, np.float64)[kept]
                good = np.flatnonzero(~ign)
                for i, jj in match(d.xyxy, d.score, boxes[good]):
                    j = good[jj]
                    b = d.xyxy[i].astype(np.float64)
                    clip_recs.append({
                        "mode": mode, "clip": ci, "frame": fi, "object": int(ids[j]), "t_s": float(ft.t_s),
                        "h720": float((b[3] - b[1]) * 720.0 / imgs[fi].shape[0]), "visibility": float(vis[j]),
                        "xyxy": b, "truth": foot[j], "H": np.asarray(ft.H_image_to_rink, np.float64),
                        "head": None if d.contact_uv is None else d.contact_uv[i].astype(np.float64),
                        "bottom_centre": np.array([(b[0] + b[2]) / 2, b[3]]),
                    })
            # centre + smoothed half height per (ideal) track
            for obj in sorted({r["object"] for r in clip_recs}):
                track = sorted((r for r in clip_recs if r["object"] == obj), key=lambda r: r["frame"])
                pts, _hidden = centre_height_foot_points(np.stack([r["xyxy"] for r in track]))
                for r, p in zip(track, pts, strict=True):
                    r["centre_height"] = p
            for r in clip_recs:
                truth_m = to_rink(r["H"], r["truth"][None])[0]
                out = {k: r[k] for k in ("mode", "clip", "frame", "object", "t_s", "h720", "visibility")}
                for m in METHODS:
                    if r.get(m) is None:
                        continue
                    out[f"{m}_px"] = float(np.hypot(*(r[m] - r["truth"])))
                    out[f"{m}_du"] = float(r[m][0] - r["truth"][0])
                    out[f"{m}_dv"] = float(r[m][1] - r["truth"][1])
                    err_m = to_rink(r["H"], r[m][None])[0] - truth_m
                    out[f"{m}_m"] = float(np.hypot(*err_m))
                    out[f"{m}_ex_m"], out[f"{m}_ey_m"] = float(err_m[0]), float(err_m[1])
                records.append(out)
    return records


def stats(values: list[float]) -> dict[str, float]:
    v = np.asarray([x for x in values if np.isfinite(x)], np.float64)
    if not len(v):
        return {"n": 0, "median": float("nan"), "p90": float("nan"), "p95": float("nan"), "mean": float("nan")}
    return {"n": len(v), "median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "p95": float(np.percentile(v, 95)), "mean": float(v.mean())}


def velocity_noise(records: list[dict[str, Any]], method: str, lag: int) -> list[float]:
    """|Δ error| (m/s) of ``method``'s rink position between frames ``lag`` apart of the same
    (ideal) track: the velocity error a ``lag``-frame difference would inherit from the foot
    point (a constant offset cancels; a wobbling one does not)."""
    by_track: dict[tuple[str, int, int], dict[int, dict[str, Any]]] = {}
    for r in records:
        by_track.setdefault((r["mode"], r["clip"], r["object"]), {})[r["frame"]] = r
    out = []
    for rows in by_track.values():
        for f, a in rows.items():
            b = rows.get(f + lag)
            if b is None or f"{method}_ex_m" not in a:
                continue
            dt = b["t_s"] - a["t_s"]
            out.append(float(np.hypot(b[f"{method}_ex_m"] - a[f"{method}_ex_m"], b[f"{method}_ey_m"] - a[f"{method}_ey_m"]) / dt))
    return out


def summarise(records: list[dict[str, Any]], lag: int = 10) -> dict[str, Any]:
    groups: dict[str, list[dict[str, Any]]] = {"all": records}
    for mode in MODES:
        groups[f"mode={mode}"] = [r for r in records if r["mode"] == mode]
    for lo, hi in HEIGHT_BINS:
        groups[f"h720 {lo:g}–{hi:g}" if hi < 1e8 else f"h720 ≥ {lo:g}"] = [r for r in records if lo <= r["h720"] < hi]
    groups["visibility < 0.9"] = [r for r in records if r["visibility"] < 0.9]
    out: dict[str, Any] = {}
    for name, recs in groups.items():
        out[name] = {}
        for m in METHODS:
            if not recs or f"{m}_px" not in recs[0]:
                continue
            out[name][m] = {"px": stats([r[f"{m}_px"] for r in recs]), "m": stats([r[f"{m}_m"] for r in recs]),
                            "velocity_noise_mps": stats(velocity_noise(recs, m, lag)),
                            "bias_du_px": float(np.median([r[f"{m}_du"] for r in recs])),
                            "bias_dv_px": float(np.median([r[f"{m}_dv"] for r in recs]))}
    return out


def print_summary(label: str, s: dict[str, Any]) -> None:
    print(f"\n### {label}\n")
    print("| subset | method | n | px median | p90 | p95 | m median | p90 | p95 | bias u / v px | Δerr/10 frames m/s median | p90 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, res in s.items():
        for m, r in res.items():
            px, mm, vn = r["px"], r["m"], r["velocity_noise_mps"]
            print(f"| {name} | {m} | {px['n']} | {px['median']:.2f} | {px['p90']:.2f} | {px['p95']:.2f} | "
                  f"{mm['median']:.3f} | {mm['p90']:.3f} | {mm['p95']:.3f} | {r['bias_du_px']:+.2f} / {r['bias_dv_px']:+.2f} | "
                  f"{vn['median']:.3f} | {vn['p90']:.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed0", type=int, default=7000, help="first clip seed (tuning: 7000; held-out: 130000)")
    ap.add_argument("--clips-per-mode", type=int, default=3)
    ap.add_argument("--frames", type=int, default=30, help="consecutive frames per clip")
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--refiner-dir", type=Path, action="append", default=None,
                    help="refiner files (repeatable; default: models/)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frames-cache", type=Path, default=None, help="pickle of the rendered frames (reused)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--render-only", action="store_true", help="only render (and cache) the frames")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    key = (args.seed0, args.clips_per_mode, args.frames, args.stride)
    clips: dict[str, list[list[tuple[bytes, Any]]]] = {}
    if args.frames_cache and args.frames_cache.is_file():
        with open(args.frames_cache, "rb") as fh:
            stored = pickle.load(fh)
        clips = stored["clips"] if tuple(stored.get("key", ())) == key else {}
    t0 = time.process_time()
    for mode in MODES:
        if mode not in clips:
            clips[mode] = render_clips(mode, args.clips_per_mode, args.frames, args.stride, args.seed0)
            print(f"rendered {mode}: {sum(map(len, clips[mode]))} frames ({time.process_time() - t0:.0f} s CPU)", file=sys.stderr)
    if args.frames_cache:
        args.frames_cache.parent.mkdir(parents=True, exist_ok=True)
        with open(args.frames_cache, "wb") as fh:
            pickle.dump({"key": key, "clips": clips}, fh)
    if args.render_only:
        return
    report: dict[str, Any] = {"args": {k: str(v) for k, v in vars(args).items()}, "refiners": {}}
    for rdir in args.refiner_dir or [None]:
        det = RinkNetDetector(num_threads=args.threads, refiner_dir=rdir, landmark_refine=False, landmark_points=False)
        t = time.process_time()
        records = measure(det, clips)
        label = str(rdir or "models")
        report["refiners"][label] = {"summary": summarise(records), "records": records,
                                     "cpu_s": time.process_time() - t}
        print_summary(f"refiner {label} ({len(records)} matched detections)", report["refiners"][label]["summary"])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
