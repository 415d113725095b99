"""Same-team verification: does an embedding tell a player from a teammate?

For every rendered game clip given (mp4 + ``.truth``; default the tuning clips 9101–9116, fixed
and panning), every ``--every``-th frame is decoded and every skater (role ``player``) with
visibility ≥ ``--min-vis`` and a box ≥ ``--min-h`` px high is cropped — at its truth box
(``--boxes truth``) or at the cached detection matched to it (``--boxes det``: chain-cache
``det_xyxy``, per-frame Hungarian IoU ≥ 0.5). Pairs within one clip and one team, ≥ ``--gap``
frames apart: *positive* = the same player, *negative* = a teammate. The cosine distance of the
pair is scored for the re-ID embedding (:func:`tasks.tracking.reid.reid_features`) and for the
colour features (:func:`tasks.tracking.appearance.appearance_features`): ROC AUC and equal error
rate (EER), overall and per camera.

Run: OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/reid_verify.py [--model-dir models] [--boxes det]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.stats import rankdata

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tasks.detection.types import Detections  # noqa: E402
from tasks.synth.truth import load_truth  # noqa: E402
from tasks.tracking.appearance import appearance_features  # noqa: E402
from tasks.tracking.reid import ReidEmbedder  # noqa: E402


def roc_auc(pos: npt.ArrayLike, neg: npt.ArrayLike) -> float:
    """P(score of a positive > score of a negative), ties half (Mann–Whitney)."""
    p, n = np.asarray(pos, float), np.asarray(neg, float)
    r = rankdata(np.concatenate([p, n]))
    return float((r[: len(p)].sum() - len(p) * (len(p) + 1) / 2) / (len(p) * len(n)))


def eer(pos: npt.ArrayLike, neg: npt.ArrayLike) -> float:
    """Equal error rate of "similar when score ≥ t" (positives should score high)."""
    p, n = np.sort(np.asarray(pos, float)), np.sort(np.asarray(neg, float))
    ts = np.unique(np.concatenate([p, n]))
    frr = np.searchsorted(p, ts, side="left") / len(p)  # positives below t rejected
    far = 1 - np.searchsorted(n, ts, side="left") / len(n)  # negatives at or above t accepted
    i = int(np.argmin(np.abs(frr - far)))
    return float((frr[i] + far[i]) / 2)


def _iou(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = lambda z: (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])  # noqa: E731
    return inter / (area(a)[:, None] + area(b)[None, :] - inter)


def clip_samples(video: Path, embedder: ReidEmbedder, every: int, min_vis: float, min_h: float, boxes: str,
                 chain: Path | None) -> pd.DataFrame:
    """One row per (frame, skater): object, team, frame, reid and colour features."""
    truth = load_truth(video.with_suffix(".truth"))
    obj = truth.objects
    obj = obj[(obj["role"] == "player") & np.isfinite(obj["x1"]) & (obj["visibility"] >= min_vis)
              & ((obj["y2"] - obj["y1"]) >= min_h) & (obj["frame"] % every == 0)]
    by_frame = dict(iter(obj.groupby("frame")))
    dets: dict[int, npt.NDArray[np.float64]] = {}
    if boxes == "det":
        assert chain is not None
        with np.load(chain / "chunks.npz", allow_pickle=False) as z:
            df, dx = z["det_frame"], z["det_xyxy"].astype(float)
        dets = {int(f): dx[df == f] for f in np.unique(df)}
    cap = cv2.VideoCapture(str(video))
    rows: list[dict[str, Any]] = []
    reid_all: list[npt.NDArray[np.float32]] = []
    col_all: list[npt.NDArray[np.float32]] = []
    k = 0
    while True:
        ok, raw = cap.read()
        if not ok:
            break
        frame = np.asarray(raw, dtype=np.uint8)
        g = by_frame.get(k)
        if g is not None and len(g):
            xyxy = g[["x1", "y1", "x2", "y2"]].to_numpy(float)
            oid = g["object_id"].to_numpy(int)
            team = g["team"].to_numpy(str)
            if boxes == "det":
                d = dets.get(k, np.zeros((0, 4)))
                if len(d):
                    iou = _iou(xyxy, d)
                    r, c = linear_sum_assignment(-iou)
                    good = iou[r, c] >= 0.5
                    xyxy, oid, team = d[c[good]], oid[r[good]], team[r[good]]
                else:
                    xyxy = xyxy[:0]
            if len(xyxy):
                det = Detections(xyxy=xyxy.astype(np.float32), score=np.ones(len(xyxy), np.float32),
                                 class_id=np.zeros(len(xyxy), np.int32))
                reid_all.append(embedder(frame, det))
                col_all.append(appearance_features(frame, det))
                rows += [{"frame": k, "object_id": int(o), "team": str(t), "h": float(b[3] - b[1])}
                         for o, t, b in zip(oid, team, xyxy, strict=True)]
        k += 1
    cap.release()
    out = pd.DataFrame(rows)
    out["reid"] = list(np.concatenate(reid_all)) if reid_all else []
    out["colour"] = list(np.concatenate(col_all)) if col_all else []
    return out


def pair_distances(s: pd.DataFrame, gap: int, max_pairs: int, rng: np.random.Generator) -> dict[str, Any]:
    """Cosine distances of same-player and teammate pairs ≥ gap frames apart (subsampled)."""
    out: dict[str, list[npt.NDArray[np.float64]]] = {"pos_reid": [], "neg_reid": [], "pos_colour": [], "neg_colour": [],
                                                     "pos_h": [], "neg_h": []}
    for _team, g in s.groupby("team"):
        fr, oid, hh = g["frame"].to_numpy(), g["object_id"].to_numpy(), g["h"].to_numpy(float)
        R, C = np.stack(g["reid"].to_numpy()), np.stack(g["colour"].to_numpy())
        ok = np.isfinite(R).all(axis=1) & np.isfinite(C).all(axis=1)
        i, j = np.triu_indices(len(g), 1)
        keep = (np.abs(fr[i] - fr[j]) >= gap) & ok[i] & ok[j]
        i, j = i[keep], j[keep]
        same = oid[i] == oid[j]
        for name, sel in (("pos", same), ("neg", ~same)):
            ii, jj = i[sel], j[sel]
            if len(ii) > max_pairs:
                pick = rng.choice(len(ii), max_pairs, replace=False)
                ii, jj = ii[pick], jj[pick]
            out[f"{name}_reid"].append(1 - np.sum(R[ii] * R[jj], axis=1))
            out[f"{name}_colour"].append(1 - np.sum(C[ii] * C[jj], axis=1))
            out[f"{name}_h"].append(np.minimum(hh[ii], hh[jj]))
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--video-dir", type=Path, default=ROOT / "data" / "bench" / "impacts" / "video")
    ap.add_argument("--seeds", default="9101-9116")
    ap.add_argument("--cameras", default="fixed,panning")
    ap.add_argument("--model-dir", type=Path, default=None)
    ap.add_argument("--boxes", choices=("truth", "det"), default="truth")
    ap.add_argument("--chain-cache", type=Path, default=ROOT / "data" / "bench" / "velocity" / "chain_r6")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--gap", type=int, default=30)
    ap.add_argument("--min-vis", type=float, default=0.5)
    ap.add_argument("--min-h", type=float, default=12.0)
    ap.add_argument("--max-pairs", type=int, default=20000, help="per clip, team and kind")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    a, _, b = args.seeds.partition("-")
    embedder = ReidEmbedder(args.model_dir, num_threads=1)
    rng = np.random.default_rng(0)
    per_cam: dict[str, dict[str, list[npt.NDArray[np.float64]]]] = {}
    t_embed = 0.0
    n_crops = 0
    for cam in args.cameras.split(","):
        for s in range(int(a), int(b or a) + 1):
            video = args.video_dir / f"game_{cam}_s{s}.mp4"
            chain = None
            if args.boxes == "det":
                found = sorted((d for d in args.chain_cache.glob(f"{video.stem}.default.*")
                                if (d / "chunks.npz").exists()), key=lambda d: d.stat().st_mtime)
                if not found:
                    print(f"skip {video.stem}: no chain entry", file=sys.stderr)
                    continue
                chain = found[-1]
            t0 = time.process_time()
            samples = clip_samples(video, embedder, args.every, args.min_vis, args.min_h, args.boxes, chain)
            t_embed += time.process_time() - t0
            n_crops += len(samples)
            d = pair_distances(samples, args.gap, args.max_pairs, rng)
            acc = per_cam.setdefault(cam, {})
            for k, v in d.items():
                acc.setdefault(k, []).append(v)
            print(f"{video.stem}: {len(samples)} crops, {len(d['pos_reid'])} pos / {len(d['neg_reid'])} neg pairs, "
                  f"AUC reid {roc_auc(-d['pos_reid'], -d['neg_reid']):.3f} colour "
                  f"{roc_auc(-d['pos_colour'], -d['neg_colour']):.3f}", file=sys.stderr, flush=True)
    result: dict[str, Any] = {"boxes": args.boxes, "seeds": args.seeds, "n_crops": n_crops,
                              "cpu_s_per_crop_incl_decode_and_colour": t_embed / max(n_crops, 1)}
    for cam in [*per_cam, "all"]:
        src = per_cam if cam == "all" else {cam: per_cam[cam]}
        d = {k: np.concatenate([np.concatenate(v[k]) for v in src.values()]) for k in ("pos_reid", "neg_reid",
                                                                                      "pos_colour", "neg_colour",
                                                                                      "pos_h", "neg_h")}
        result[cam] = {f"{f}_{m}": fn(-d[f"pos_{f}"], -d[f"neg_{f}"]) for f in ("reid", "colour")
                       for m, fn in (("auc", roc_auc), ("eer", eer))}
        result[cam]["pairs_pos_neg"] = [len(d["pos_reid"]), len(d["neg_reid"])]
        for lo, hi in ((0, 25), (25, 35), (35, 1e9)):  # the smaller box of the pair, px
            p_ok = (d["pos_h"] >= lo) & (d["pos_h"] < hi)
            n_ok = (d["neg_h"] >= lo) & (d["neg_h"] < hi)
            if p_ok.any() and n_ok.any():
                result[cam][f"reid_auc_h{lo}-{hi:g}px"] = roc_auc(-d["pos_reid"][p_ok], -d["neg_reid"][n_ok])
                result[cam][f"colour_auc_h{lo}-{hi:g}px"] = roc_auc(-d["pos_colour"][p_ok], -d["neg_colour"][n_ok])
                result[cam][f"pairs_h{lo}-{hi:g}px"] = [int(p_ok.sum()), int(n_ok.sum())]
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
