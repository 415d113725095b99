"""Does the re-ID embedding separate helpful from harmful swaps at the crossing resolver's
encounters? (issue 6, round 8)

Inputs: the crossing resolver's captured inputs per tuning clip (rows after splitting with
their box, frame, rink point, class label, colour feature and true object; written by
data/bench/identity_r8/capture.py, a copy of data/bench/identity_r7/capture.py that also keeps
the boxes). Each row is embedded with the re-ID model from its box in the decoded video (cached
per clip under ``--rows-cache``). As data/bench/identity_r7/oracle_bound.py: every encounter
(same settled class, within ``close_m``) is tried as a swap after its closest approach and
called *helpful* when that lowers the truth wrong-row count; at the decidable encounters
(``min_side_rows`` rows per side and track within ``reach`` frames) the appearance gain
(summed cosine distance of the side mean features, continue − swap; > 0 favours the swap) is
scored with the colour features and with the re-ID embedding: medians per class and the ROC
AUC of "gain separates helpful from harmful", plus the wrong rows left by a rule "swap iff
re-ID gain ≥ t" for a few t.

Run: .venv/bin/python benchmarks/reid_encounters.py data/bench/identity_r8/captured_tuning.npz [--model-dir DIR]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.reid_verify import roc_auc  # noqa: E402
from tasks.tracking.crossing import CrossingConfig, _encounters, encounter_scores  # noqa: E402
from tasks.tracking.reid import ReidEmbedder, crop_boxes  # noqa: E402
from tasks.tracking.splitting import settled_class  # noqa: E402


def wrong_rows(tid: npt.NDArray[np.int64], obj: npt.NDArray[np.int64]) -> int:
    """Matched rows whose object is not their track's majority object."""
    bad = 0
    for t in np.unique(tid):
        o = obj[(tid == t) & (obj >= 0)]
        if len(o):
            bad += int(len(o) - Counter(o.tolist()).most_common(1)[0][1])
    return bad


def row_embeddings(video: Path, fr: npt.NDArray[np.int64], box: npt.NDArray[np.float64],
                   embedder: ReidEmbedder) -> npt.NDArray[np.float32]:
    out = np.full((len(fr), embedder.dim), np.nan, np.float32)
    cap = cv2.VideoCapture(str(video))
    k = 0
    last = int(fr.max()) if len(fr) else -1
    while k <= last:
        ok, raw = cap.read()
        if not ok:
            break
        frame = np.asarray(raw, dtype=np.uint8)
        idx = np.flatnonzero(fr == k)
        if len(idx):
            crops, valid = crop_boxes(frame, box[idx], embedder.config.crop_h, embedder.config.crop_w, embedder.context)
            if valid.any():
                out[idx[valid]] = embedder.embed_crops(crops[valid])
        k += 1
    cap.release()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("captured", type=Path)
    ap.add_argument("--model-dir", type=Path, default=None)
    ap.add_argument("--video-dir", type=Path, default=ROOT / "data" / "bench" / "impacts" / "video")
    ap.add_argument("--rows-cache", type=Path, default=ROOT / "data" / "bench" / "identity_r8" / "rows_reid")
    ap.add_argument("--close-m", type=float, default=1.5)
    ap.add_argument("--reach", type=int, default=30)
    ap.add_argument("--side", type=int, default=3)
    ap.add_argument("--window", type=int, default=10)
    args = ap.parse_args(argv)
    z = np.load(args.captured)
    embedder = ReidEmbedder(args.model_dir, num_threads=1)
    tag = embedder.manifest["sha256"]["reid.onnx"][:12]
    args.rows_cache.mkdir(parents=True, exist_ok=True)
    cfg = CrossingConfig(close_m=args.close_m, rule="cv", reach=args.reach, min_side_rows=args.side, window=args.window)
    recs: list[tuple[bool, int, float, float]] = []
    clips = sorted({k.split("/")[0] for k in z.files})
    base_total = 0
    for c in clips:
        cam, seed = c.split("_")
        tid, fr, xy, lab, obj = (z[f"{c}/{n}"] for n in ("tid", "fr", "xy", "lab", "obj"))
        colour = z[f"{c}/feat"]
        cache = args.rows_cache / f"{c}.{tag}.npy"
        if cache.is_file():
            reid = np.load(cache)
        else:
            reid = row_embeddings(args.video_dir / f"game_{cam}_s{seed}.mp4", fr, z[f"{c}/box"].astype(float), embedder)
            np.save(cache, reid)
        keep = z[f"{c}/role"] != "referee"
        settled = {int(t): settled_class(lab[tid == t], cfg.min_class_share) for t in np.unique(tid)}
        cur = tid.copy()
        base_total += wrong_rows(tid[keep], obj[keep])
        finite = np.isfinite(xy).all(axis=1)
        for c0, c1, s, a, b in _encounters(tid, fr, xy, settled, cfg):
            trial = cur.copy()
            later = fr > s
            trial[later & (cur == a)], trial[later & (cur == b)] = b, a
            w0, w1 = wrong_rows(cur[keep], obj[keep]), wrong_rows(trial[keep], obj[keep])
            ev_c = encounter_scores(cur, fr, xy, finite, a, b, c0, c1, 30.0, cfg, colour)
            ev_r = encounter_scores(cur, fr, xy, finite, a, b, c0, c1, 30.0, cfg, reid)
            if ev_c is not None and ev_r is not None and w1 != w0:
                recs.append((w1 < w0, w0 - w1, ev_c[5] - ev_c[6], ev_r[5] - ev_r[6]))
            if w1 < w0:
                cur = trial  # oracle: keep helpful swaps so later encounters see the corrected ids
        print(f"{c}: {len(recs)} decidable encounters with an effect so far", file=sys.stderr, flush=True)
    arr = np.array([(h, g, ac, ar) for h, g, ac, ar in recs], dtype=float)
    helpful = arr[:, 0] > 0
    print(f"decidable encounters where a swap changes the wrong rows: {len(arr)} "
          f"(helpful {int(helpful.sum())}, harmful {int((~helpful).sum())}); wrong rows with no swap: {base_total}")
    for j, name in ((2, "colour"), (3, "reid")):
        g = arr[:, j]
        ok = np.isfinite(g)
        print(f"{name:7s} gain median helpful {np.nanmedian(g[helpful]):+.3f} harmful {np.nanmedian(g[~helpful]):+.3f}; "
              f"harmful p75/p95/max {np.nanpercentile(g[~helpful], 75):+.3f}/{np.nanpercentile(g[~helpful], 95):+.3f}/"
              f"{np.nanmax(g[~helpful]):+.3f}; helpful p25 {np.nanpercentile(g[helpful], 25):+.3f}; "
              f"AUC {roc_auc(g[ok & helpful], g[ok & ~helpful]):.3f}")
    for t in (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.07):
        sw = arr[:, 3] >= t
        print(f"  reid gain >= {t:.2f}: swaps {int(sw.sum())} (helpful {int((sw & helpful).sum())}), "
              f"rows fixed {int(arr[sw & helpful, 1].sum())}, rows broken {int(-arr[sw & ~helpful, 1].sum())} "
              f"(independent per-encounter estimate)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
