"""What happens when the online tracker re-associates a lost track (issue 6, round 9)?

Drives :class:`tasks.tracking.tracker.RinkTracker` (the configuration ``track_game`` gives it)
frame by frame on a clip's cached chunk arrays (stabilize as ``benchmarks.velocity_pipeline.
_track_from_chunks``) and records every *re-association*: a detection matched to a track that
was lost (unmatched for ≥ 1 frame) before this frame. Every detection is mapped to a truth
object (per-frame Hungarian IoU ≥ 0.5 with the truth boxes, else −1); a track's object is the
majority object of its last 10 matched detections before the gap. Each event is classified
(right object / a teammate / the other team / nothing) and described: gap length, the rink
distance between the track's object and the detection's object at re-acquisition, whether the
track's own object had a detection this frame (and where that went), the prediction error of
the track's rink filter, and the stature (:mod:`tasks.tracking.stature`) of the track before
the gap (trimmed mean of its last 30 matched detections), of the chosen detection and of the
own object's detection.

Run: RINKFLOW_CHAIN_CACHE=data/bench/velocity/chain_r6 OMP_NUM_THREADS=1 nice -n 5 \
     .venv/bin/python benchmarks/identity_reassoc.py --seeds 9102-9116 --out data/bench/identity_r9/reassoc.parquet
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict, deque
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import velocity_pipeline as vp  # noqa: E402
from tasks.synth.truth import load_truth  # noqa: E402
from tasks.tracking.stature import ground_camera, robust_mean, stature_m  # noqa: E402
from tasks.tracking.track import TrackState  # noqa: E402
from tasks.tracking.tracker import RinkTracker, TrackerConfig  # noqa: E402


def _seeds(spec: str) -> list[int]:
    if "," in spec:
        return [int(x) for x in spec.split(",")]
    a, _, b = spec.partition("-")
    return list(range(int(a), int(b or a) + 1))


def clip_events(video: Path, config: TrackerConfig | None = None) -> pd.DataFrame:
    from flows import stages

    d = vp._latest_chunks(video, "default")
    assert d is not None, video
    meta = json.loads((d / "meta.json").read_text())
    wh = (int(meta["image_wh"][0]), int(meta["image_wh"][1]))
    with np.load(d / "chunks.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    stabilize = stages.resolve_stage("stabilize")
    assert stabilize is not None
    series = stabilize(stages.measured_from_chunks(arrays), stages.interframe_from_chunks(arrays), image_wh=wh)
    Hs = np.asarray(series.H, float)
    dets, feats = stages.detections_from_chunks(arrays)
    truth = load_truth(video.with_suffix(".truth"))
    obj = truth.objects[np.isfinite(truth.objects["x1"])]
    by_frame = dict(iter(obj.groupby("frame")))
    team_of = truth.objects.groupby("object_id")["team"].first().to_dict()
    role_of = truth.objects.groupby("object_id")["role"].first().to_dict()
    tracker = RinkTracker(float(meta.get("fps", 30.0)), config)
    hist: dict[int, deque[int]] = defaultdict(lambda: deque(maxlen=10))
    st_hist: dict[int, deque[float]] = defaultdict(lambda: deque(maxlen=30))
    events: list[dict[str, Any]] = []
    for f, det in enumerate(dets):
        fe = feats[f] if feats[f].shape[1] else None
        Hf = Hs[f] if np.isfinite(Hs[f]).all() else None
        before = {t.track_id: (t.state, t.frames_since_update,
                               None if t.rink_kf is None else t.rink_kf.mean.copy()) for t in tracker.tracks}
        ids = tracker.update(det, fe, Hf)
        all_ids = tracker.last_assignment
        box = det.xyxy.astype(float)
        # truth object per detection
        dobj = np.full(len(box), -1)
        g = by_frame.get(f)
        txy: dict[int, np.ndarray] = {}
        if g is not None and len(box):
            tb = g[["x1", "y1", "x2", "y2"]].to_numpy(float)
            iou = vp._iou(box, tb)
            r, c = linear_sum_assignment(-iou)
            ok = iou[r, c] >= 0.5
            dobj[r[ok]] = g["object_id"].to_numpy(int)[c[ok]]
            txy = dict(zip(g["object_id"].to_numpy(int), g[["x_m", "y_m"]].to_numpy(float), strict=True))
        cam = ground_camera(Hf, wh) if Hf is not None else None
        foot = det.contact_uv.astype(float) if det.contact_uv is not None else None
        st = stature_m(box, foot, None, wh, camera=cam) if cam is not None else np.full(len(box), np.nan)
        rink = np.full((len(box), 2), np.nan)
        if Hf is not None and len(box):
            p = np.c_[(box[:, 0] + box[:, 2]) / 2, box[:, 3], np.ones(len(box))] @ Hf.T
            rink = p[:, :2] / p[:, 2:3]
        for k in np.flatnonzero(ids >= 0).tolist():
            tid = int(ids[k])
            pre = before.get(tid)
            if pre is not None and pre[0] == TrackState.LOST and hist[tid]:
                own = Counter(o for o in hist[tid] if o >= 0).most_common(1)
                own_obj = own[0][0] if own else -1
                o = int(dobj[k])
                kind = ("nothing" if o < 0 else "right" if o == own_obj else
                        "referee" if role_of.get(o) == "referee" else
                        "teammate" if team_of.get(o) == team_of.get(own_obj) else "other team")
                own_det = np.flatnonzero(dobj == own_obj) if own_obj >= 0 else np.zeros(0, int)
                own_k = int(own_det[0]) if len(own_det) else -1
                own_to = int(all_ids[own_k]) if own_k >= 0 else -2
                dist = (float(np.hypot(*(txy[own_obj] - txy[o]))) if o >= 0 and own_obj in txy and o in txy
                        else np.nan)
                pred_err = np.nan
                if pre[2] is not None and own_obj in txy:
                    pred_err = float(np.hypot(*(pre[2][:2] + pre[2][2:4] / tracker.fps - txy[own_obj])))
                events.append({
                    "clip": video.stem, "frame": f, "track": tid, "gap": int(pre[1]), "kind": kind,
                    "own_obj": own_obj, "det_obj": o, "team": team_of.get(own_obj, ""),
                    "dist_m": dist, "own_detected": own_k >= 0,
                    "own_det_to": "same track" if own_k == k else "unmatched/tentative" if own_to == -1
                    else "none" if own_to == -2 else "other track",
                    "pred_err_own_m": pred_err,
                    "det_err_m": float(np.hypot(*(rink[k] - txy[own_obj]))) if own_obj in txy else np.nan,
                    "st_track": robust_mean(list(st_hist[tid])), "st_det": float(st[k]),
                    "st_own_det": float(st[own_k]) if own_k >= 0 else np.nan,
                    "n_st": len(st_hist[tid]),
                })
        for k in np.flatnonzero(all_ids >= 0).tolist():
            tid = int(all_ids[k])
            hist[tid].append(int(dobj[k]))
            if np.isfinite(st[k]):
                st_hist[tid].append(float(st[k]))
    return pd.DataFrame(events)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="9102-9116")
    ap.add_argument("--cache", type=Path, default=ROOT / "data" / "bench" / "impacts" / "video")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    parts = []
    for s in _seeds(args.seeds):
        for cam in ("fixed", "panning"):
            parts.append(clip_events(args.cache / f"game_{cam}_s{s}.mp4"))
            print(f"game_{cam}_s{s}: {len(parts[-1])} re-associations", file=sys.stderr, flush=True)
    ev = pd.concat(parts, ignore_index=True)
    if args.out:
        ev.to_parquet(args.out, index=False)
    print(ev["kind"].value_counts().to_string())
    tm = ev[ev["kind"].isin(["right", "teammate"])]
    print(tm.groupby("kind")[["gap", "dist_m", "pred_err_own_m", "det_err_m"]].median().to_string())
    print(pd.crosstab(tm["kind"], tm["own_det_to"]).to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
