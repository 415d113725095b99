"""Does a box's height in metres (stature, :mod:`tasks.tracking.stature`) tell teammates apart?

For every rendered game clip given (``.truth`` dirs; default the tuning clips 9101–9116, fixed
and panning) and every skater (role ``player``) with visibility ≥ ``--min-vis`` and a box ≥
``--min-h`` px high, the apparent stature is measured per frame in three ways:

* ``truth``: the truth box, the truth foot point, the truth homography (the cue's floor: posture
  and box extent only);
* ``truth_chainH``: the truth box, its bottom centre, the chain's stabilised homography
  (``H.npy`` of the chain entry: what the tracker sees);
* ``det``: the cached detection matched to the truth box (per-frame Hungarian IoU ≥ 0.5), its
  ``det_contact_uv`` foot point (else bottom centre), the chain's homography.

Reported: the per-frame error against ``height_m`` (bias, median and p90 of |error|, by box
height and by speed — the renderer's crouch grows with speed), and same-team verification as
``benchmarks/reid_verify.py``: pairs of samples in one clip and team ≥ ``--gap`` frames apart,
same player vs teammate, each side the trimmed mean of the stature over ``k`` consecutive frames
of that object starting at the sample frame (k = 1, 10, 30); score = −|difference|; ROC AUC
and EER.

Run: OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/stature.py [--seeds 9101-9116] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.optimize import linear_sum_assignment

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.reid_verify import _iou, eer, roc_auc  # noqa: E402
from tasks.synth.truth import load_truth  # noqa: E402
from tasks.tracking.stature import ground_camera, robust_mean, stature_m  # noqa: E402

MODES = ("truth", "truth_chainH", "det")


def _chain_entry(cache: Path, stem: str) -> Path | None:
    found = sorted((d for d in cache.glob(f"{stem}.default.*") if (d / "chunks.npz").exists() and (d / "H.npy").exists()),
                   key=lambda d: d.stat().st_mtime)
    return found[-1] if found else None


def clip_statures(truth_dir: Path, chain: Path, min_vis: float, min_h: float) -> pd.DataFrame:
    """One row per (frame, skater): object, team, true height, box height, speed, stature per mode."""
    truth = load_truth(truth_dir)
    wh = (int(truth.meta["width"]), int(truth.meta["height"]))
    obj = truth.objects
    obj = obj[(obj["role"] == "player") & np.isfinite(obj["x1"]) & (obj["visibility"] >= min_vis)
              & ((obj["y2"] - obj["y1"]) >= min_h)].copy()
    cam = pd.read_parquet(truth_dir / "camera.parquet").set_index("frame")
    Ht = cam[[f"h{i}{j}" for i in range(3) for j in range(3)]].to_numpy(float).reshape(-1, 3, 3)
    Hc = np.load(chain / "H.npy")
    with np.load(chain / "chunks.npz", allow_pickle=False) as z:
        dfr, dxy, dcu = z["det_frame"], z["det_xyxy"].astype(float), z["det_contact_uv"].astype(float)
    by_det = {int(f): np.flatnonzero(dfr == f) for f in np.unique(dfr)}
    out = []
    for f, g in obj.groupby("frame"):
        f = int(f)
        box = g[["x1", "y1", "x2", "y2"]].to_numpy(float)
        foot = g[["foot_u_px", "foot_v_px"]].to_numpy(float)
        row = pd.DataFrame({"frame": f, "object_id": g["object_id"].to_numpy(int), "team": g["team"].to_numpy(str),
                            "height_m": g["height_m"].to_numpy(float), "box_h": box[:, 3] - box[:, 1],
                            "speed": np.hypot(g["vx_mps"].to_numpy(float), g["vy_mps"].to_numpy(float))})
        row["truth"] = stature_m(box, foot, Ht[f], wh)
        camc = ground_camera(Hc[f], wh) if np.isfinite(Hc[f]).all() else None
        row["truth_chainH"] = stature_m(box, None, None, wh, camera=camc) if camc else np.nan
        row["det"] = np.nan
        di = by_det.get(f)
        if di is not None and len(di) and camc is not None:
            iou = _iou(box, dxy[di])
            r, c = linear_sum_assignment(-iou)
            ok = iou[r, c] >= 0.5
            r, c = r[ok], c[ok]
            row.loc[r, "det"] = stature_m(dxy[di[c]], dcu[di[c]], None, wh, camera=camc)
        out.append(row)
    res = pd.concat(out, ignore_index=True)
    res["clip"] = truth_dir.stem
    return res


def error_table(s: pd.DataFrame) -> dict[str, Any]:
    res: dict[str, Any] = {}
    for m in MODES:
        e = (s[m] - s["height_m"]).to_numpy(float)
        ok = np.isfinite(e)
        d: dict[str, Any] = {"n": int(ok.sum()), "bias": float(np.median(e[ok])), "med_abs": float(np.median(np.abs(e[ok]))),
                             "p90_abs": float(np.quantile(np.abs(e[ok]), 0.9))}
        # spread around each player's own median (what a per-track mean must beat)
        own = s.assign(e=e)[ok].groupby(["clip", "object_id"])["e"].transform("median")
        d["within_player_med_abs"] = float(np.median(np.abs(e[ok] - own)))
        d["within_player_p90_abs"] = float(np.quantile(np.abs(e[ok] - own), 0.9))
        for lo, hi in ((0, 25), (25, 35), (35, 1e9)):
            sel = ok & (s["box_h"].to_numpy() >= lo) & (s["box_h"].to_numpy() < hi)
            if sel.any():
                d[f"box{lo}-{hi:g}px"] = {"n": int(sel.sum()), "bias": float(np.median(e[sel])),
                                          "med_abs": float(np.median(np.abs(e[sel]))),
                                          "p90_abs": float(np.quantile(np.abs(e[sel]), 0.9))}
        for lo, hi in ((0, 2), (2, 5), (5, 1e9)):
            sel = ok & (s["speed"].to_numpy() >= lo) & (s["speed"].to_numpy() < hi)
            if sel.any():
                d[f"speed{lo}-{hi:g}mps"] = {"n": int(sel.sum()), "bias": float(np.median(e[sel])),
                                             "med_abs": float(np.median(np.abs(e[sel])))}
        res[m] = d
    return res


def window_means(s: pd.DataFrame, mode: str, k: int) -> npt.NDArray[np.float64]:
    """Per row: trimmed mean of ``mode`` over the object's next k frames (this one included)."""
    out = np.full(len(s), np.nan)
    for _, g in s.groupby(["clip", "object_id"]):
        fr = g["frame"].to_numpy()
        v = g[mode].to_numpy(float)
        idx = g.index.to_numpy()
        j = np.searchsorted(fr, fr + k)
        for a in range(len(g)):
            out[idx[a]] = robust_mean(v[a:j[a]]) if k > 1 else v[a]
    return out


def verification(s: pd.DataFrame, every: int, gap: int, max_pairs: int, rng: np.random.Generator) -> dict[str, Any]:
    res: dict[str, Any] = {}
    s = s.sort_values(["clip", "object_id", "frame"]).reset_index(drop=True)
    for m in MODES:
        for k in (1, 10, 30):
            w = window_means(s, m, k)
            pos: list[npt.NDArray[np.float64]] = []
            neg: list[npt.NDArray[np.float64]] = []
            samp = s.assign(w=w)[(s["frame"] % every == 0) & np.isfinite(w)]
            for _, g in samp.groupby(["clip", "team"]):
                fr, oid, v = g["frame"].to_numpy(), g["object_id"].to_numpy(), g["w"].to_numpy()
                i, j = np.triu_indices(len(g), 1)
                keep = np.abs(fr[i] - fr[j]) >= gap
                i, j = i[keep], j[keep]
                same = oid[i] == oid[j]
                for lst, sel in ((pos, same), (neg, ~same)):
                    ii, jj = i[sel], j[sel]
                    if len(ii) > max_pairs:
                        pick = rng.choice(len(ii), max_pairs, replace=False)
                        ii, jj = ii[pick], jj[pick]
                    lst.append(-np.abs(v[ii] - v[jj]))
            p, n = np.concatenate(pos), np.concatenate(neg)
            res[f"{m}_k{k}"] = {"auc": roc_auc(p, n), "eer": eer(p, n), "pairs": [len(p), len(n)],
                                "pos_med_diff": float(-np.median(p)), "neg_med_diff": float(-np.median(n))}
    # the oracle's own spread: |height difference| of teammates
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--video-dir", type=Path, default=ROOT / "data" / "bench" / "impacts" / "video")
    ap.add_argument("--chain-cache", type=Path, default=ROOT / "data" / "bench" / "velocity" / "chain_r6")
    ap.add_argument("--seeds", default="9101-9116")
    ap.add_argument("--cameras", default="fixed,panning")
    ap.add_argument("--every", type=int, default=15)
    ap.add_argument("--gap", type=int, default=30)
    ap.add_argument("--min-vis", type=float, default=0.5)
    ap.add_argument("--min-h", type=float, default=12.0)
    ap.add_argument("--max-pairs", type=int, default=20000)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--rows", type=Path, default=None, help="write the per-frame rows (parquet)")
    args = ap.parse_args(argv)
    if "," in args.seeds:
        seeds = [int(x) for x in args.seeds.split(",")]
    else:
        a, _, b = args.seeds.partition("-")
        seeds = list(range(int(a), int(b or a) + 1))
    parts = []
    for cam in args.cameras.split(","):
        for sd in seeds:
            stem = f"game_{cam}_s{sd}"
            chain = _chain_entry(args.chain_cache, stem)
            if chain is None:
                print(f"skip {stem}: no chain entry", file=sys.stderr)
                continue
            parts.append(clip_statures(args.video_dir / f"{stem}.truth", chain, args.min_vis, args.min_h))
            print(f"{stem}: {len(parts[-1])} rows", file=sys.stderr, flush=True)
    s = pd.concat(parts, ignore_index=True)
    if args.rows:
        s.to_parquet(args.rows, index=False)
    teams = s.groupby(["clip", "team", "object_id"])["height_m"].first()
    sd_team = float(teams.groupby(level=[0, 1]).std().median())
    result: dict[str, Any] = {"seeds": args.seeds, "rows": len(s), "height_sd_within_team_median": sd_team,
                              "errors": error_table(s),
                              "verify": verification(s, args.every, args.gap, args.max_pairs, np.random.default_rng(0))}
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
