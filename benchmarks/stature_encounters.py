"""Does stature separate helpful from harmful swaps at the crossing resolver's encounters?
(issue 6, round 9; the protocol of ``benchmarks/reid_encounters.py``)

Inputs: the crossing resolver's captured inputs per tuning clip
(``data/bench/identity_r8/captured_tuning.npz``: rows after splitting with box, frame, rink point,
class label and true object) and the chain entries' stabilised homographies (``H.npy``). Each
row's stature (:func:`tasks.tracking.stature.stature_m`: box top vs the foot point — the row's
rink point projected into the frame — through the frame's camera) is computed. As
reid_encounters.py: every encounter (same settled class, within ``close_m``) is tried as a swap
after its closest approach and called *helpful* when that lowers the truth wrong-row count
(helpful swaps are kept, so later encounters see corrected ids); at the decidable encounters
(``--side`` rows per side and track within ``--reach`` frames; the ``--window`` rows nearest the
encounter) the stature gain is

    gain = (s(A before) − s(A after))² + (s(B before) − s(B after))²
         − (s(A before) − s(B after))² − (s(B before) − s(A after))²     (m²; > 0 favours the swap)
         = 2 (s(A before) − s(B before)) (s(B after) − s(A after))

with s(·) the trimmed mean of a side's statures. Printed: medians, the ROC AUC of "gain
separates helpful from harmful", and the rows fixed / broken by "swap iff gain ≥ t".

Run: .venv/bin/python benchmarks/stature_encounters.py data/bench/identity_r8/captured_tuning.npz [--window 30]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.reid_encounters import wrong_rows  # noqa: E402
from benchmarks.reid_verify import roc_auc  # noqa: E402
from benchmarks.stature import _chain_entry  # noqa: E402
from tasks.tracking.crossing import CrossingConfig, _encounters  # noqa: E402
from tasks.tracking.splitting import settled_class  # noqa: E402
from tasks.tracking.stature import ground_camera, robust_mean, stature_m  # noqa: E402


def row_statures(fr: npt.NDArray[np.int64], box: npt.NDArray[np.float64], xy: npt.NDArray[np.float64],
                 H: npt.NDArray[np.float64], wh: tuple[int, int]) -> npt.NDArray[np.float64]:
    out = np.full(len(fr), np.nan)
    for f in np.unique(fr):
        if f >= len(H) or not np.isfinite(H[f]).all():
            continue
        cam = ground_camera(H[f], wh)
        if cam is None:
            continue
        idx = np.flatnonzero(fr == f)
        G = np.linalg.inv(H[f])
        p = np.c_[xy[idx], np.ones(len(idx))] @ G.T
        with np.errstate(invalid="ignore", divide="ignore"):
            uv = p[:, :2] / p[:, 2:3]
        out[idx] = stature_m(box[idx], uv, None, wh, camera=cam)
    return out


def side_rows(tid: npt.NDArray[np.int64], fr: npt.NDArray[np.int64], ok: npt.NDArray[np.bool_], tr: int, c0: int,
              c1: int, cfg: CrossingConfig) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    m = (tid == tr) & ok
    before = np.flatnonzero(m & (fr < c0 - cfg.margin) & (fr >= c0 - cfg.margin - cfg.reach))
    after = np.flatnonzero(m & (fr > c1 + cfg.margin) & (fr <= c1 + cfg.margin + cfg.reach))
    return before[np.argsort(fr[before])][-cfg.window:], after[np.argsort(fr[after])][: cfg.window]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("captured", type=Path)
    ap.add_argument("--chain-cache", type=Path, default=ROOT / "data" / "bench" / "velocity" / "chain_r6")
    ap.add_argument("--close-m", type=float, default=1.5)
    ap.add_argument("--reach", type=int, default=30)
    ap.add_argument("--side", type=int, default=3)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    z = np.load(args.captured)
    cfg = CrossingConfig(close_m=args.close_m, rule="cv", reach=args.reach, min_side_rows=args.side, window=args.window)
    recs: list[tuple[bool, int, float]] = []
    n_undecidable = 0
    clips = sorted({k.split("/")[0] for k in z.files})
    for c in clips:
        cam, seed = c.split("_")
        entry = _chain_entry(args.chain_cache, f"game_{cam}_s{seed}")
        assert entry is not None, c
        meta = json.loads((entry / "meta.json").read_text())
        wh = (int(meta["image_wh"][0]), int(meta["image_wh"][1]))
        tid, fr, xy, lab, obj = (z[f"{c}/{n}"] for n in ("tid", "fr", "xy", "lab", "obj"))
        st = row_statures(fr, z[f"{c}/box"].astype(float), xy, np.load(entry / "H.npy"), wh)
        ok = np.isfinite(st)
        keep = z[f"{c}/role"] != "referee"
        settled = {int(t): settled_class(lab[tid == t], cfg.min_class_share) for t in np.unique(tid)}
        cur = tid.copy()
        for c0, c1, s, a, b in _encounters(tid, fr, xy, settled, cfg):
            trial = cur.copy()
            later = fr > s
            trial[later & (cur == a)], trial[later & (cur == b)] = b, a
            w0, w1 = wrong_rows(cur[keep], obj[keep]), wrong_rows(trial[keep], obj[keep])
            (ab, aa), (bb, ba) = (side_rows(cur, fr, ok, t, c0, c1, cfg) for t in (a, b))
            if min(len(ab), len(aa), len(bb), len(ba)) >= args.side and w1 != w0:
                sab, saa, sbb, sba = (robust_mean(st[r]) for r in (ab, aa, bb, ba))
                gain = 2.0 * (sab - sbb) * (sba - saa)
                recs.append((w1 < w0, w0 - w1, gain))
            elif w1 != w0:
                n_undecidable += 1
            if w1 < w0:
                cur = trial
        print(f"{c}: {len(recs)} decidable encounters with an effect so far", file=sys.stderr, flush=True)
    arr = np.array(recs, dtype=float)
    helpful = arr[:, 0] > 0
    g = arr[:, 2]
    rule: list[dict[str, float]] = []
    res: dict[str, object] = {"decidable": len(arr), "helpful": int(helpful.sum()), "harmful": int((~helpful).sum()),
           "undecidable_with_effect": n_undecidable,
           "gain_median_helpful": float(np.median(g[helpful])), "gain_median_harmful": float(np.median(g[~helpful])),
           "harmful_p75_p95_max": [float(np.percentile(g[~helpful], q)) for q in (75, 95, 100)],
           "auc": roc_auc(g[helpful], g[~helpful]), "rule": rule}
    for t in (0.0, 0.0005, 0.001, 0.002, 0.004, 0.008, 0.016):
        sw = g >= t
        rule.append({"t": t, "swaps": int(sw.sum()), "helpful": int((sw & helpful).sum()),
                            "fixed": int(arr[sw & helpful, 1].sum()), "broken": int(-arr[sw & ~helpful, 1].sum())})
    print(json.dumps(res, indent=2))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
