"""Where the wrong-identity rows of the velocity game scoring come from (issue 6 round 7).

Re-runs stabilize + track_game on the cached chunk arrays (as benchmarks.velocity_pipeline.
retrack_source), maps tracks to truth as the scorer does (``identity_game`` + ``_relabel``), and
classifies every scored row whose box has IoU < 0.5 with the scored object's box:

* what the box is on: another object of the same team / the other team / a referee / nothing
  (IoU < 0.5 with every object: merged or drifting box);
* how the wrong run (consecutive wrong rows of one track) starts: at the track's start,
  right after a gap of the track (interpolated rows or a frame gap: jump after a gap / merge
  link), or in continuous tracking (a swap at a crossing);
* whether the object the box is on is at the same time scored by another track that is on the
  scored object (a mutual swap).

Run: RINKFLOW_CHAIN_CACHE=data/bench/velocity/chain_r6 OMP_NUM_THREADS=1 nice -n 5 \
     .venv/bin/python benchmarks/identity_diagnose.py [--seeds 9102-9116] [--kw module:function]
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import velocity_pipeline as vp  # noqa: E402
from tasks.synth.truth import load_truth  # noqa: E402


def clip_rows(video: Path, track_kw: dict, reid: bool = False) -> pd.DataFrame:
    d = vp._latest_chunks(video, "default")
    assert d is not None, video
    meta = json.loads((d / "meta.json").read_text())
    with np.load(d / "chunks.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    if reid:  # round 8: the re-ID sidecar (benchmarks/reid_sidecar.py) as RINKFLOW_REID says
        from benchmarks.identity_sources import reid_track_kw

        track_kw = {**track_kw, **reid_track_kw(d, arrays)}
    wh = (int(meta["image_wh"][0]), int(meta["image_wh"][1]))
    # image_wh is read only by the tracker's stature terms (round 9; off by default)
    tracks, _, _ = vp._track_from_chunks(arrays, wh, float(meta.get("fps", 30.0)), **{"image_wh": wh, **track_kw})
    return score_rows(video, tracks)


def score_rows(video: Path, tracks: pd.DataFrame) -> pd.DataFrame:
    """The scored rows of ``tracks`` (mapped as the velocity scorer maps them) with their IoU
    against the scored object and the object their box is on (input of :func:`classify`)."""
    truth = load_truth(video.with_suffix(".truth"))
    tracks = tracks[tracks["role"] != "referee"].copy()
    tracks["_raw"] = tracks["track_id"]
    mapping, votes = vp.identity_game(tracks, truth)
    rel = vp._relabel(tracks, mapping, votes, vp.frame_matches(tracks, truth))
    obj = truth.objects[np.isfinite(truth.objects["x1"])]
    team_of = truth.objects.groupby("object_id")["team"].first().to_dict()
    role_of = truth.objects.groupby("object_id")["role"].first().to_dict()
    # scored rows: mapped ids only (object ids < offset)
    rel = rel[rel["track_id"] < vp.UNMATCHED_OFFSET].copy()
    tb = obj.set_index(["frame", "object_id"])[["x1", "y1", "x2", "y2"]]
    key = pd.MultiIndex.from_arrays([rel["frame"], rel["track_id"]])
    tbox = tb.reindex(key).to_numpy(float)
    box = rel[["x1", "y1", "x2", "y2"]].to_numpy(float)
    x1, y1 = np.maximum(box[:, 0], tbox[:, 0]), np.maximum(box[:, 1], tbox[:, 1])
    x2, y2 = np.minimum(box[:, 2], tbox[:, 2]), np.minimum(box[:, 3], tbox[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    union = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1]) + (tbox[:, 2] - tbox[:, 0]) * (tbox[:, 3] - tbox[:, 1]) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        rel["iou"] = inter / union
    rel = rel[np.isfinite(rel["iou"])].copy()  # the scorer needs a truth row
    # best-overlapping object of each row's box
    by_frame = dict(iter(obj.groupby("frame")))
    on, on_iou = [], []
    for f, b in zip(rel["frame"].to_numpy(), rel[["x1", "y1", "x2", "y2"]].to_numpy(float), strict=True):
        o = by_frame.get(int(f))
        if o is None:
            on.append(-1)
            on_iou.append(0.0)
            continue
        iou = vp._iou(b[None], o[["x1", "y1", "x2", "y2"]].to_numpy(float))[0]
        j = int(np.argmax(iou))
        on.append(int(o["object_id"].iloc[j]) if iou[j] >= 0.5 else -1)
        on_iou.append(float(iou[j]))
    rel["on"] = on
    rel["scored_team"] = rel["track_id"].map(team_of)
    rel["on_team"] = [team_of.get(o, "") if o >= 0 else "" for o in on]
    rel["on_role"] = [role_of.get(o, "") if o >= 0 else "" for o in on]
    rel["clip"] = video.stem
    return rel.sort_values(["_raw", "frame"]).reset_index(drop=True)


def classify(rel: pd.DataFrame) -> pd.DataFrame:
    wrong = (rel["iou"] < 0.5).to_numpy()
    rel = rel.assign(wrong=wrong)
    what = np.where(rel["on"] < 0, "nothing (merged / drifting box)",
                    np.where(rel["on_role"] == "referee", "a referee",
                             np.where(rel["on_team"] == rel["scored_team"], "same team", "other team")))
    rel["what"] = what
    start = np.full(len(rel), "", dtype=object)
    run_id = np.full(len(rel), -1)
    rid = 0
    for _, g in rel.groupby(["clip", "_raw"], sort=False):
        idx = g.index.to_numpy()
        w = g["wrong"].to_numpy()
        fr = g["frame"].to_numpy()
        interp = g["interpolated"].to_numpy(bool)
        k = 0
        while k < len(idx):
            if not w[k]:
                k += 1
                continue
            e = k
            while e + 1 < len(idx) and w[e + 1] and fr[e + 1] == fr[e] + 1:
                e += 1
            if k == 0:
                s = "track start"
            else:
                # walk back over interpolated rows; a gap (frame jump or filled rows) just before the run
                j = k
                gap = fr[k] - fr[k - 1] > 1 or interp[k]
                while j > 0 and interp[j - 1]:
                    j -= 1
                    gap = True
                s = "after a gap of the track" if gap else "continuous tracking (swap)"
            start[idx[k:e + 1]] = s
            run_id[idx[k:e + 1]] = rid
            rid += 1
            k = e + 1
    rel["start"] = start
    rel["run"] = run_id
    # mutual swap: on that frame, is the object this box is on scored by a track whose box is on our object?
    key = {(c, f, t): o for c, f, t, o in zip(rel["clip"], rel["frame"], rel["track_id"], rel["on"], strict=True)}
    rel["mutual"] = [w and o >= 0 and key.get((c, f, o)) == t
                     for w, c, f, t, o in zip(rel["wrong"], rel["clip"], rel["frame"], rel["track_id"], rel["on"], strict=True)]
    return rel


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="9102-9116")
    ap.add_argument("--cache", type=Path, default=ROOT / "data" / "bench" / "impacts" / "video")
    ap.add_argument("--kw", default="", help="module:function returning track_game keywords")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--reid", action="store_true", help="add the re-ID sidecar rows (RINKFLOW_REID settings)")
    args = ap.parse_args()
    if "," in args.seeds:
        seeds: list[int] | range = [int(x) for x in args.seeds.split(",")]
    else:
        a, _, b = args.seeds.partition("-")
        seeds = range(int(a), int(b or a) + 1)
    kw = {}
    if args.kw:
        m, _, f = args.kw.partition(":")
        kw = getattr(importlib.import_module(m), f)()
    parts = []
    for s in seeds:
        for cam in ("fixed", "panning"):
            parts.append(classify(clip_rows(args.cache / f"game_{cam}_s{s}.mp4", kw, args.reid)))
    rel = pd.concat(parts, ignore_index=True)
    w = rel[rel["wrong"]]
    print(f"scored rows {len(rel)}, wrong identity {len(w)} ({len(w) / len(rel):.1%}), "
          f"runs {w.groupby(['clip', 'run']).ngroups}, interpolated among wrong {w['interpolated'].mean():.1%}")
    print(pd.crosstab(w["start"], w["what"], margins=True).to_string())
    runs = w.groupby(["clip", "run"]).agg(start=("start", "first"), what=("what", lambda s: Counter(s).most_common(1)[0][0]),
                                          n=("frame", "size"), mutual=("mutual", "mean"))
    print("\nruns (by majority target):")
    print(pd.crosstab(runs["start"], runs["what"], margins=True).to_string())
    print(f"\nrows in mutual swaps: {int(w['mutual'].sum())}; same-team rows mutual: "
          f"{int(w[w['what'] == 'same team']['mutual'].sum())}/{int((w['what'] == 'same team').sum())}")
    print("run length quantiles (rows):", runs["n"].quantile([0.5, 0.9, 0.99]).to_dict())
    if args.out:
        rel.to_parquet(args.out, index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
