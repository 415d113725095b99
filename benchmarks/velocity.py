"""Velocity / impact benchmark on the oracle: the published window method and ours side by side.

Protocols:
* ``study3`` — regions A–D × movements × cameras fixed/panning/zoom, one skater at 4–6 m/s;
  one reference/estimate pair per trial over the study's 10-frame window (published layout).
* ``game`` — held-out game clips: per-frame speed error of every skater, band agreement,
  closing velocity on scripted collisions (given their contact frame and players, as upstream
  events), and contact-candidate recall/precision.

Positions come from a swappable *source*: ``truth-boxes`` (the oracle's visible boxes with
detector-like jitter, and per-frame homographies fitted to jittered visible landmarks — i.e.
"truth boxes + realistic noise"), ``truth-foot`` (true contact points with pixel noise, exact
H) or ``module:function`` for the real pipeline, called as ``fn(truth_dir, video_path, rng)``
and returning a :class:`ClipInput`.

Impacts: tune on seeds 9101–9116, report on the held-out seeds 9201–9212
(``--skip-study --game-seeds 9201,...,9212``); the default ``--game-seeds`` are the original
six tuning seeds.

Run:  .venv/bin/python benchmarks/velocity.py [--quick] [--source truth-boxes]
Clips are rendered once (truth only, no video for truth sources) into ``data/bench/velocity``.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import sys
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.impacts import find_impacts  # noqa: E402
from tasks.rink import RinkTemplate  # noqa: E402
from tasks.synth.clip import write_clip  # noqa: E402
from tasks.synth.config import CAMERA_MODES, MOVEMENTS, REGIONS, ClipConfig  # noqa: E402
from tasks.synth.truth import Truth, load_truth  # noqa: E402
from tasks.validation import band_agreement, mae_table, summarize  # noqa: E402
from tasks.velocity import bands_of, bootstrap_ci, estimate_velocities  # noqa: E402
from tasks.velocity.positions import bottom_centre, project_points  # noqa: E402

cv2.setNumThreads(1)


@dataclass(frozen=True)
class ClipInput:
    """What a position source hands the estimators for one clip.

    tracks: tracks table (docs/CONTRACTS.md §4; track_id = the truth object_id where known).
    H: (F, 3, 3) image→rink per frame (NaN where missing); reproj_rmse_m: (F,) or None.
    """

    tracks: pd.DataFrame
    H: np.ndarray
    reproj_rmse_m: np.ndarray | None
    image_wh: tuple[int, int] | None = None


def _noisy_homographies(truth: Truth, rng: np.random.Generator, lm_sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame H fitted (least squares) to visible landmarks jittered by lm_sigma_px."""
    F = len(truth.camera)
    H = np.full((F, 3, 3), np.nan)
    rmse = np.full(F, np.nan)
    lm = truth.landmarks[truth.landmarks["is_visible"]]
    by_frame = dict(iter(lm.groupby("frame")))
    H_true = truth.homographies()
    w, h = float(truth.meta["width"]), float(truth.meta["height"])
    # stand-in for a propagated homography where < 4 landmarks are visible: six image points
    # in the lower two thirds, jittered like landmarks, fitted the same way
    virt = np.array([[0.1 * w, 0.4 * h], [0.5 * w, 0.4 * h], [0.9 * w, 0.4 * h],
                     [0.1 * w, 0.9 * h], [0.5 * w, 0.9 * h], [0.9 * w, 0.9 * h]])
    for f in range(F):
        g = by_frame.get(f)
        if g is not None and len(g) >= 4:
            uv0 = g[["u_px", "v_px"]].to_numpy(float)
            xy = g[["x_m", "y_m"]].to_numpy(float)
        else:
            uv0 = virt
            xy = project_points(np.broadcast_to(H_true[f], (len(virt), 3, 3)), virt)
            if not np.isfinite(xy).all():
                continue
        uv = uv0 + rng.normal(0, lm_sigma_px, (len(uv0), 2))
        Hf, _ = cv2.findHomography(uv, xy, 0)
        if Hf is None:
            continue
        H[f] = Hf / Hf[2, 2]
        rmse[f] = float(np.sqrt(np.mean(np.sum((project_points(np.broadcast_to(H[f], (len(uv), 3, 3)), uv) - xy) ** 2, axis=1))))
    return H, rmse


def _tracks_from_objects(obj: pd.DataFrame, uv: np.ndarray, boxes: np.ndarray, H: np.ndarray) -> pd.DataFrame:
    fr = obj["frame"].to_numpy(np.int64)
    xy = project_points(H[fr], uv)
    return pd.DataFrame({
        "frame": fr, "track_id": obj["object_id"].to_numpy(np.int64), "player_id": obj["object_id"].to_numpy(np.int64),
        "team": obj["team"].to_numpy(), "role": obj["role"].to_numpy(),
        "x1": boxes[:, 0], "y1": boxes[:, 1], "x2": boxes[:, 2], "y2": boxes[:, 3], "score": 1.0,
        "foot_u_px": uv[:, 0], "foot_v_px": uv[:, 1], "x_m": xy[:, 0], "y_m": xy[:, 1],
    })


def truth_boxes_source(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                       box_sigma_px: float = 1.5, lm_sigma_px: float = 1.0, min_visibility: float = 0.3) -> ClipInput:
    """Oracle visible boxes + N(0, box_sigma_px) per edge; H fitted to jittered landmarks."""
    truth = load_truth(truth_dir)
    H, rmse = _noisy_homographies(truth, rng, lm_sigma_px)
    obj = truth.objects[(truth.objects["visibility"] >= min_visibility) & np.isfinite(truth.objects["x1"])]
    obj = obj[obj["role"] != "referee"].sort_values(["object_id", "frame"]).reset_index(drop=True)
    boxes = obj[["x1", "y1", "x2", "y2"]].to_numpy(float) + rng.normal(0, box_sigma_px, (len(obj), 4))
    return ClipInput(_tracks_from_objects(obj, bottom_centre(boxes), boxes, H), H, rmse,
                     (int(truth.meta["width"]), int(truth.meta["height"])))


def truth_foot_source(truth_dir: Path, video: Path | None, rng: np.random.Generator, sigma_px: float = 1.5) -> ClipInput:
    """True contact points + N(0, sigma_px), exact H (isolates the estimators)."""
    truth = load_truth(truth_dir)
    H = truth.homographies()
    obj = truth.objects[truth.objects["role"] != "referee"].sort_values(["object_id", "frame"]).reset_index(drop=True)
    uv = obj[["foot_u_px", "foot_v_px"]].to_numpy(float) + rng.normal(0, sigma_px, (len(obj), 2))
    boxes = np.c_[uv[:, 0] - 15, uv[:, 1] - 80, uv[:, 0] + 15, uv[:, 1]]
    return ClipInput(_tracks_from_objects(obj, uv, boxes, H), H, None, None)


SOURCES: dict[str, Callable[..., ClipInput]] = {"truth-boxes": truth_boxes_source, "truth-foot": truth_foot_source}

#: (label, estimate_velocities kwargs); the first is the published reference
#: ("previous": bottom-centre foot point, no jump split — the defaults before issue 6's pixel work)
_PREV: dict[str, Any] = {"foot_point": "bottom_centre", "split_jump_m": None}
METHODS: dict[str, dict[str, Any]] = {
    "window10 (published)": {"method": "window", "window_frames": 10, **_PREV},
    "savgol25 (previous)": {"method": "savgol", "window_frames": 25, **_PREV},
    "kalman-ca (previous default)": {"method": "kalman", "model": "ca", "q": 10.0, **_PREV},
    "savgol25": {"method": "savgol", "window_frames": 25},
    "butter1.0Hz": {"method": "butter", "cutoff_hz": 1.0},
    "ours, bottom-centre foot": {"method": "kalman", "foot_point": "bottom_centre"},
    "ours, head-anchored foot": {"method": "kalman", "foot_point": "head_anchored"},
    "ours, centre-height foot (round-5 default)": {"method": "kalman", "foot_point": "centre_height"},
    "ours, no jump split": {"method": "kalman", "split_jump_m": None},
    "savgol31": {"method": "savgol", "window_frames": 31},
    "ours + Student-t process noise": {"method": "kalman", "process_dof": 3.0},
    "ours + ML q per track": {"method": "kalman", "q_grid": (0.05, 0.1, 0.2, 0.3, 0.5, 1.0)},
    # round 7 (issue 6): the round-6 default spelled out, and its successor's pieces
    "round-6 default (σ 2 px, q 0.3)": {"method": "kalman", "pixel_noise": "fixed", "q": 0.3, "huber_k": None},
    "round 7: q 0.6 + Huber 1.5": {"method": "kalman", "pixel_noise": "fixed", "q": 0.6, "huber_k": 1.5},
    "round 7: box σ + q 0.6 + Huber 1.5": {"method": "kalman", "pixel_noise": "box", "sigma_rel_h": 0.03,
                                           "sigma_floor_px": 2.0, "q": 0.6, "huber_k": 1.5},
    "round 7 + gap jumps 4 m/s": {
        "method": "kalman", "pixel_noise": "box", "sigma_rel_h": 0.03, "sigma_floor_px": 2.0, "q": 0.6,
        "huber_k": 1.5, "gap_v_sd_mps": 4.0},
    "round 7 + gap jumps 4 m/s, filled rows skipped": {
        "method": "kalman", "pixel_noise": "box", "sigma_rel_h": 0.03, "sigma_floor_px": 2.0, "q": 0.6,
        "huber_k": 1.5, "gap_v_sd_mps": 4.0, "skip_interpolated": True},
    "ours (default)": {"method": "kalman"},
}


#: environment variable adding estimator variants to :data:`METHODS` (round 13): ``label:kw=v,kw=v``
#: entries joined by ``;``, e.g. ``ends ca30:end_model=ca,end_q=30,end_frames=20``; values are
#: ints, floats, ``none`` or strings. Unset: the benchmark and its output are unchanged.
VARIANTS_ENV = "RINKFLOW_VELOCITY_VARIANTS"


def _parse_value(v: str) -> Any:
    v = v.strip()
    if v.lower() == "none":
        return None
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return v


def env_variants(spec: str | None = None) -> dict[str, dict[str, Any]]:
    """Estimator variants from :data:`VARIANTS_ENV` (or ``spec``): label → estimate_velocities
    keywords (``method`` kalman unless given)."""
    import os

    spec = os.environ.get(VARIANTS_ENV, "") if spec is None else spec
    out: dict[str, dict[str, Any]] = {}
    for entry in filter(None, (e.strip() for e in spec.split(";"))):
        label, _, kws = entry.partition(":")
        kw: dict[str, Any] = {"method": "kalman"}
        for part in filter(None, (p.strip() for p in kws.split(","))):
            k, _, v = part.partition("=")
            kw[k.strip()] = _parse_value(v)
        out[label.strip()] = kw
    return out


def segment_end_figures(m: pd.DataFrame, frames: int = 15) -> dict[str, float]:
    """Per-frame figures on the rows ≤ ``frames`` from their segment's start or end (correct
    identity and all): rows, band agreement, MAE, CI95 coverage."""
    g = m.groupby(["clip", "track_id", "segment"])["frame"]
    end = (np.minimum(m["frame"] - g.transform("min"), g.transform("max") - m["frame"]) <= frames).to_numpy()
    err = np.abs(m["speed_mps"] - m["true_speed"]).to_numpy()
    hits = _band_hits(m["true_speed"], m["speed_mps"])
    same = (m["iou"] >= 0.5).to_numpy() & end
    return {"n": int(end.sum()), "band_agreement": float(hits[end].mean()) if end.any() else float("nan"),
            "mae_mps": float(err[end].mean()) if end.any() else float("nan"),
            "ci_coverage": float((err[end] <= m["speed_ci95_mps"].to_numpy()[end]).mean()) if end.any() else float("nan"),
            "n_same_identity": int(same.sum()),
            "band_agreement_same_identity": float(hits[same].mean()) if same.any() else float("nan")}


def _share_cis(hits: np.ndarray) -> dict[str, Any]:
    """Share of hits with its percentile-bootstrap and exact (Clopper–Pearson) 95 % intervals;
    the bootstrap collapses to a point at 0 % or 100 %, the exact one does not."""
    from scipy.stats import binomtest

    k, n = int(hits.sum()), len(hits)
    exact = binomtest(k, n).proportion_ci(0.95, method="exact") if n else None
    return {"n": n, "agreement": float(hits.mean()) if n else float("nan"), "ci95": bootstrap_ci(hits),
            "exact95": (float(exact.low), float(exact.high)) if exact is not None else (float("nan"), float("nan"))}


def _band_hits(reference: Any, estimate: Any) -> np.ndarray:
    return np.asarray(bands_of(np.asarray(reference, float)) == bands_of(np.asarray(estimate, float)))


def _frames_to_event(ids: np.ndarray, frames: np.ndarray, event: np.ndarray) -> np.ndarray:
    """(N,) frames from each row to the nearest ``event`` row of the same id (a large number
    where the id has none)."""
    out = np.full(len(ids), 10**6, dtype=np.int64)
    for i in np.unique(ids):
        sel = ids == i
        ev = frames[sel & event]
        if len(ev):
            f = frames[sel]
            out[sel] = np.min(np.abs(f[:, None] - ev[None, :]), axis=1)
    return out


def pre_impact_speeds(truth: Truth, v: pd.DataFrame, pre: int = 10) -> pd.DataFrame:
    """Each player's pre-impact speed at the clip's scripted impacts, true and estimated: the
    mean speed over the ``pre`` frames before the contact frame (what head-impact
    reconstruction takes from the velocity stage). The estimate needs ≥ ``pre // 2`` of
    those frames with a finite speed (NaN otherwise). Columns frame, object_id, true, est."""
    imp = truth.impacts[truth.impacts["scripted"]]
    o = truth.objects
    tr = pd.Series(np.hypot(o["vx_mps"], o["vy_mps"]).to_numpy(), index=pd.MultiIndex.from_arrays(
        [o["object_id"].to_numpy(), o["frame"].to_numpy()]))
    est = v.set_index(["track_id", "frame"])["speed_mps"]
    rows = []
    for r in imp.itertuples():
        for obj in (r.object_a, r.object_b):
            if pd.isna(obj) or int(obj) < 0:
                continue
            idx = pd.MultiIndex.from_tuples([(int(obj), f) for f in range(int(r.frame) - pre, int(r.frame))])
            t = tr.reindex(idx).to_numpy(float)
            e = est.reindex(idx).to_numpy(float)
            rows.append({"frame": int(r.frame), "object_id": int(obj),
                         "true": float(np.nanmean(t)) if np.isfinite(t).any() else np.nan,
                         "est": float(np.nanmean(e)) if np.isfinite(e).sum() >= pre // 2 else np.nan})
    # typed columns: a clip without scripted impacts gives an empty frame, which must not turn
    # the concatenated columns into object dtype
    return pd.DataFrame(rows, columns=["frame", "object_id", "true", "est"]).astype(
        {"frame": np.int64, "object_id": np.int64, "true": float, "est": float})


def miss_breakdown(m: pd.DataFrame) -> pd.DataFrame:
    """Where the per-frame band misses of one method's game rows come from: the share of misses
    (and the miss rate, MAE) per cause, the causes checked in this order (a row counts once):
    wrong identity (the track's box overlaps the scored truth object's box by IoU < 0.5),
    ≤ 15 frames from a segment's start or end, ≤ 20 frames from an abrupt change of the true
    velocity (> 15 m/s², hits and stops), true speed ≤ 0.3 m/s from a band edge, other."""
    err = np.abs(m["speed_mps"] - m["true_speed"]).to_numpy()
    miss = ~_band_hits(m["true_speed"], m["speed_mps"])
    g = m.groupby(["clip", "track_id", "segment"])["frame"]
    to_end = np.minimum(m["frame"] - g.transform("min"), g.transform("max") - m["frame"]).to_numpy()
    edge = np.min(np.abs(m["true_speed"].to_numpy()[:, None] - np.array([2.0, 4.0, 6.0, 8.0])[None]), axis=1)
    cause = np.full(len(m), "other", dtype=object)
    for name, sel in reversed((
        ("wrong identity (IoU < 0.5)", (m["iou"] < 0.5).to_numpy()),
        ("segment start/end (≤ 15 frames)", to_end <= 15),
        ("≤ 20 frames from a hit/stop", (m["frames_to_hit"] <= 20).to_numpy()),
        ("true speed ≤ 0.3 m/s from a band edge", edge <= 0.3),
    )):
        cause[sel] = name
    df = pd.DataFrame({"cause": cause, "miss": miss, "err": err})
    t = df.groupby("cause").agg(rows=("miss", "size"), misses=("miss", "sum"), mae=("err", "mean"))
    t["share_of_misses"] = t["misses"] / max(int(miss.sum()), 1)
    t["miss_rate"] = t["misses"] / t["rows"]
    return t.sort_values("misses", ascending=False)


def _box_iou_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise IoU of xyxy boxes a (N, 4) and b (N, 4); NaN where either is missing."""
    x1, y1 = np.maximum(a[:, 0], b[:, 0]), np.maximum(a[:, 1], b[:, 1])
    x2, y2 = np.minimum(a[:, 2], b[:, 2]), np.minimum(a[:, 3], b[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    union = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(inter / union, float)


def ensure_clip(cfg: ClipConfig, cache: Path, video: bool) -> tuple[Path, Path | None]:
    """Render ``cfg`` into the cache once; a cached clip of the same id but another config
    (frames, size, …) is kept and this one goes to a config-hash subfolder."""
    want = json.loads(json.dumps(cfg.to_dict()))
    tdir = cache / f"{cfg.clip_id}.truth"
    if tdir.exists() and json.loads((tdir / "meta.json").read_text()).get("config") != want:
        cache = cache / hashlib.sha1(json.dumps(want, sort_keys=True).encode()).hexdigest()[:10]
        tdir = cache / f"{cfg.clip_id}.truth"
    vid = cache / f"{cfg.clip_id}.mp4"
    if not tdir.exists() or (video and not vid.exists()):
        write_clip(cfg, cache, video=video)
    return tdir, (vid if video else None)


def run_estimators(inp: ClipInput, fps: float, methods: dict[str, dict[str, Any]]) -> dict[str, pd.DataFrame]:
    out = {}
    for name, kw in methods.items():
        kw = {"sigma_px": 2.0, **kw}
        out[name] = estimate_velocities(inp.tracks, fps, H=inp.H, reproj_rmse_m=inp.reproj_rmse_m,
                                        image_wh=inp.image_wh if kw.get("drop_cut", True) else None,
                                        **{k: v for k, v in kw.items() if k != "drop_cut"})
    return out


def study3(args: argparse.Namespace, source: Callable[..., ClipInput]) -> dict[str, Any]:
    rows = []
    regions = ("A", "D") if args.quick else REGIONS
    movements = ("lateral", "towards_camera") if args.quick else MOVEMENTS
    for seed in args.study_seeds:
        for cam in CAMERA_MODES:
            for region in regions:
                for mov in movements:
                    cfg = ClipConfig(scenario="study3", camera=cam, region=region, movement=mov, seed=seed,
                                     n_frames=args.study_frames, width=1280, height=720, fps=30)
                    tdir, vid = ensure_clip(cfg, args.cache, args.video)
                    truth = load_truth(tdir)
                    info = truth.meta["study3"]
                    w0, n = int(info["window_start_frame"]), int(info["window_frames"])
                    sk = truth.objects[truth.objects["object_id"] == int(info["skater_object_id"])].set_index("frame")
                    ref = float(np.hypot(sk["vx_mps"], sk["vy_mps"]).reindex(range(w0, w0 + n + 1)).mean())
                    # a trial is valid when the skater is in full view through the window (the
                    # study's trials were); zoomed views of region C lose the skater at the edge
                    win = sk.reindex(range(w0, w0 + n + 1))
                    W, Hh = float(truth.meta["width"]), float(truth.meta["height"])
                    valid = bool((win["visibility"] >= 0.9).all() and (win["x1"] > 2).all()
                                 and (win["x2"] < W - 2).all() and (win["y2"] < Hh - 2).all())
                    rng = np.random.default_rng([seed, zlib.crc32(f"{cam}{region}{mov}".encode())])
                    inp = source(tdir, vid, rng)
                    vels = run_estimators(inp, 30.0, METHODS)
                    for name, v in vels.items():
                        v = v[v["track_id"] == int(info["skater_object_id"])].set_index("frame")
                        if name.startswith("window"):
                            est = float(v["speed_mps"].get(w0, np.nan))
                        else:
                            est = float(v["speed_mps"].reindex(range(w0, w0 + n + 1)).mean())
                        rows.append({"method": name, "camera": cam, "region": region, "movement": mov,
                                     "seed": seed, "valid": valid, "reference_mps": ref, "estimate_mps": est,
                                     "ci95_mps": float(v["speed_ci95_mps"].reindex(range(w0, w0 + n + 1)).mean())})
    df_all = pd.DataFrame(rows)
    res: dict[str, Any] = {"pairs": df_all, "invalid_trials": sorted(
        {f"{r.camera}/{r.region}/{r.movement}/s{r.seed}" for r in df_all[~df_all["valid"]].itertuples()})}
    res["all_trials"] = {m: {r["camera"]: r["mae_mps"] for r in summarize(g[np.isfinite(g["estimate_mps"])])["by_camera"]}
                         for m, g in df_all.groupby("method")}
    df = df_all[df_all["valid"]]
    missing = df[~np.isfinite(df["estimate_mps"])]
    res["n_missing"] = missing.groupby("method").size().to_dict()
    ok = df[np.isfinite(df["estimate_mps"])]
    res["summary"] = {m: summarize(g) for m, g in ok.groupby("method")}
    res["table"] = {m: mae_table(g) for m, g in ok.groupby("method")}
    cover = ok.assign(hit=np.abs(ok["estimate_mps"] - ok["reference_mps"]) <= ok["ci95_mps"])
    res["ci_coverage"] = cover.groupby("method")["hit"].mean().to_dict()
    # band agreement per camera and pooled over cameras, with bootstrap 95 % CIs over trials
    bands: dict[str, dict[str, Any]] = {}
    for m, g in ok.groupby("method"):
        hits = _band_hits(g["reference_mps"], g["estimate_mps"])
        cams = g["camera"].to_numpy()
        d: dict[str, Any] = {"pooled": _share_cis(hits)}
        for cam in sorted(set(cams)):
            d[str(cam)] = _share_cis(hits[cams == cam])
        bands[str(m)] = d
    res["bands_ci"] = bands
    return res


def _match_impacts(cand: pd.DataFrame, truth_imp: pd.DataFrame, tol: int = 6) -> tuple[int, int, int]:
    """(true positives among candidates, candidates, scripted truth found)."""
    def key(a: Any, b: Any) -> tuple[int, int]:
        a, b = int(a), (-1 if pd.isna(b) else int(b))
        return (min(a, b), max(a, b)) if b >= 0 else (a, -1)

    tk = [(key(r.object_a, r.object_b), int(r.frame), bool(r.scripted)) for r in truth_imp.itertuples()]
    ck = [(key(r.track_a, r.track_b), int(r.frame)) for r in cand.itertuples()]
    tp = sum(any(k == t and abs(f - tf) <= tol for t, tf, _ in tk) for k, f in ck)
    found = sum(any(k == t and abs(f - tf) <= tol for k, f in ck) for t, tf, s in tk if s)
    return tp, len(ck), found


def game(args: argparse.Namespace, source: Callable[..., ClipInput]) -> dict[str, Any]:
    per_method: dict[str, list[pd.DataFrame]] = {m: [] for m in METHODS}
    pre_impact: dict[str, list[pd.DataFrame]] = {m: [] for m in METHODS}
    closing_rows = []
    n_unmatched: dict[str, int] = {}
    det: dict[str, Any] = {"n_scripted": 0, "n_truth": 0}
    for seed in args.game_seeds:
        for cam in args.game_cameras:
            cfg = ClipConfig(scenario="game", camera=cam, seed=seed, n_frames=args.game_frames, fps=30)
            tdir, vid = ensure_clip(cfg, args.cache, args.video)
            truth = load_truth(tdir)
            rng = np.random.default_rng([seed, 7])
            inp = source(tdir, vid, rng)
            vels = run_estimators(inp, 30.0, METHODS)
            tr = truth.objects[["frame", "object_id", "vx_mps", "vy_mps", "x1", "y1", "x2", "y2"]].rename(
                columns={"object_id": "track_id", "x1": "tx1", "y1": "ty1", "x2": "tx2", "y2": "ty2"})
            tr["true_speed"] = np.hypot(tr["vx_mps"], tr["vy_mps"])
            tr = tr.sort_values(["track_id", "frame"])
            acc = np.hypot(tr.groupby("track_id")["vx_mps"].diff(), tr.groupby("track_id")["vy_mps"].diff()) * 30.0
            tr["frames_to_hit"] = _frames_to_event(tr["track_id"].to_numpy(), tr["frame"].to_numpy(),
                                                   (acc > 15.0).to_numpy())
            # identity check (scoring only): does the track's box on this frame overlap the box of
            # the truth object it is scored against? (IoU < 0.5: the track follows someone else)
            boxes = inp.tracks[["frame", "track_id", "x1", "y1", "x2", "y2"]] if "x1" in inp.tracks else None
            for name, v in vels.items():
                m = v.merge(tr[["frame", "track_id", "true_speed", "tx1", "ty1", "tx2", "ty2", "frames_to_hit"]],
                            on=["frame", "track_id"])
                m = m[np.isfinite(m["speed_mps"])]
                if boxes is not None:
                    m = m.merge(boxes, on=["frame", "track_id"], how="left")
                    m["iou"] = _box_iou_rows(m[["x1", "y1", "x2", "y2"]].to_numpy(float),
                                             m[["tx1", "ty1", "tx2", "ty2"]].to_numpy(float))
                else:
                    m["iou"] = np.nan
                per_method[name].append(m.assign(clip=cfg.clip_id, camera=cam))
                pre_impact[name].append(pre_impact_speeds(truth, v).assign(clip=cfg.clip_id))
            timp = truth.impacts
            scripted = timp[timp["scripted"]]
            det["n_scripted"] += len(scripted)
            det["n_truth"] += len(timp)
            ours = vels[args.impact_method]
            rink = RinkTemplate.from_dict(truth.meta["rink"])
            if len(scripted):
                ev = pd.DataFrame({
                    "event_id": [f"t{i}" for i in range(len(scripted))], "game_id": cfg.clip_id,
                    "frame": scripted["frame"].to_numpy(), "player_a_track_id": scripted["object_a"].to_numpy(),
                    "player_b_track_id": [None if b < 0 else int(b) for b in scripted["object_b"]],
                    "contact_type": ["shoulder" if b >= 0 else "boards" for b in scripted["object_b"]],
                })
                closing_arms: list[tuple[str, pd.DataFrame, dict[str, Any]]] = [
                    ("ours (default: fit 20, head-anchored)", ours, {"H": inp.H}),
                    ("ours (fit 20, box bottoms, no H)", ours, {}),
                    ("ours (fit 10, head-anchored)", ours, {"H": inp.H, "pre_window_frames": 10}),
                    ("previous (fit 10, box bottoms, no H)", ours, {"pre_window_frames": 10}),
                    ("published (difference 10, positions)", vels["window10 (published)"],
                     {"pre_method": "difference", "closing_method": "positions", "pre_window_frames": 10}),
                ]
                closing_arms += [(f"{name} (fit 20, head-anchored)", vels[name], {"H": inp.H})
                                 for name in (getattr(args, "variants", None) or {})]
                for label, vtab, kw in closing_arms:
                    imp, _ = find_impacts(inp.tracks, vtab, 30.0, rink, ev, game_id=cfg.clip_id, candidates=False,
                                          on_unmatched="drop", **kw)
                    n_unmatched[label] = n_unmatched.get(label, 0) + len(ev) - len(imp)
                    j = imp.merge(scripted.assign(upstream_event_id=ev["event_id"].to_numpy()),
                                  on="upstream_event_id", suffixes=("", "_true"))
                    for r in j.itertuples():
                        closing_rows.append({"method": label, "clip": cfg.clip_id, "kind": r.kind,
                                             "true": r.closing_velocity_mps_true, "est": r.closing_velocity_mps})
            for label, kw in (("", {"H": inp.H}), ("no_h_", {}), ("previous_", {"pre_window_frames": 10})):
                cand, _ = find_impacts(inp.tracks, ours, 30.0, rink, None, game_id=cfg.clip_id, **kw)
                tp, nc, found = _match_impacts(cand, timp)
                det[f"{label}tp"] = det.get(f"{label}tp", 0) + tp
                det[f"{label}n_cand"] = det.get(f"{label}n_cand", 0) + nc
                det[f"{label}found"] = det.get(f"{label}found", 0) + found
    res: dict[str, Any] = {"speed": {}, "closing": {}, "candidates": det, "closing_unmatched": n_unmatched,
                           "pre_impact": {}}
    for name, pparts in pre_impact.items():
        pi = pd.concat(pparts, ignore_index=True)
        ok = pi[np.isfinite(pi["true"]) & np.isfinite(pi["est"])]
        ph = _band_hits(ok["true"], ok["est"])
        res["pre_impact"][name] = {"n_players": len(pi), "n_estimated": len(ok),
                                   "band_agreement": float(ph.mean()) if len(ok) else float("nan"),
                                   "mae_mps": float(np.abs(ok["est"] - ok["true"]).mean()) if len(ok) else float("nan")}
    for name, parts in per_method.items():
        m = pd.concat(parts, ignore_index=True)
        if name == args.impact_method:
            res["miss_breakdown"] = miss_breakdown(m)
        if getattr(args, "variants", None) and (name in args.variants or name == args.impact_method):
            res.setdefault("variants", {})[name] = {"miss_breakdown": miss_breakdown(m),
                                                    "segment_ends": segment_end_figures(m)}
        err = np.abs(m["speed_mps"] - m["true_speed"])
        hits = _band_hits(m["true_speed"], m["speed_mps"])
        track_key = (m["clip"].astype(str) + "/" + m["track_id"].astype(str)).to_numpy()
        same_id = (m["iou"] >= 0.5).to_numpy()
        res["speed"][name] = {"n": len(m), "mae_mps": float(err.mean()),
                              "p95_abs_err_mps": float(np.quantile(err, 0.95)),
                              "band_agreement": band_agreement(m["true_speed"], m["speed_mps"])["agreement"],
                              "band_ci95_by_track": bootstrap_ci(hits, track_key),
                              "band_by_camera": {str(c): float(hits[(m["camera"] == c).to_numpy()].mean())
                                                 for c in sorted(m["camera"].unique())},
                              "ci_coverage": float((err <= m["speed_ci95_mps"]).mean()),
                              "n_same_identity": int(same_id.sum()),
                              "band_agreement_same_identity": float(hits[same_id].mean()) if same_id.any() else float("nan"),
                              "mae_same_identity": float(err[same_id].mean()) if same_id.any() else float("nan")}
    cr = pd.DataFrame(closing_rows)
    if len(cr):
        for (label, kind), g in cr.groupby(["method", "kind"]):
            res["closing"][f"{label} {kind}"] = {"n": len(g), "mae_mps": float(np.abs(g["est"] - g["true"]).mean())}
        for label, g in cr.groupby("method"):
            res["closing"][f"{label} all"] = {"n": len(g), "mae_mps": float(np.abs(g["est"] - g["true"]).mean())}
    for label in ("", "no_h_", "previous_"):
        det[f"{label}recall_scripted"] = det.get(f"{label}found", 0) / max(det["n_scripted"], 1)
        det[f"{label}precision"] = det.get(f"{label}tp", 0) / max(det.get(f"{label}n_cand", 0), 1)
    return res


def speed(n_tracks: int = 20, n_frames: int = 9000) -> None:
    """Throughput of each estimator on synthetic tracks (rows per second, one process)."""
    rng = np.random.default_rng(0)
    parts = []
    for tid in range(n_tracks):
        t = np.arange(n_frames) / 30.0
        xy = np.stack([10 * np.sin(t / 5 + tid), 5 * np.cos(t / 7 + tid)], axis=1) + rng.normal(0, 0.05, (n_frames, 2))
        parts.append(pd.DataFrame({"frame": np.arange(n_frames), "track_id": tid, "x_m": xy[:, 0], "y_m": xy[:, 1]}))
    df = pd.concat(parts, ignore_index=True)
    for m in ("window", "savgol", "butter", "kalman"):
        t0 = time.perf_counter()
        estimate_velocities(df, 30.0, m)
        dt = time.perf_counter() - t0
        print(f"speed {m:8s} {len(df)} rows in {dt:.2f} s = {len(df) / dt:,.0f} rows/s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default="truth-boxes", help="truth-boxes | truth-foot | module:function")
    ap.add_argument("--cache", type=Path, default=ROOT / "data" / "bench" / "velocity")
    ap.add_argument("--study-seeds", type=lambda s: [int(x) for x in s.split(",")], default=[1])
    ap.add_argument("--study-frames", type=int, default=90)
    ap.add_argument("--game-seeds", type=lambda s: [int(x) for x in s.split(",")],
                    default=[9101, 9102, 9103, 9104, 9105, 9106])
    ap.add_argument("--game-cameras", type=lambda s: s.split(","), default=["fixed", "panning"])
    ap.add_argument("--game-frames", type=int, default=450)
    ap.add_argument("--impact-method", default="ours (default)")
    ap.add_argument("--video", action="store_true", help="also write mp4 (needed by pipeline sources)")
    ap.add_argument("--skip-study", action="store_true")
    ap.add_argument("--skip-game", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON here")
    ap.add_argument("--speed", action="store_true", help="only time the estimators on synthetic tracks")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: study3 regions A, D × lateral, towards_camera; one game clip")
    args = ap.parse_args(argv)
    args.variants = env_variants()
    METHODS.update(args.variants)
    if args.quick:
        args.game_seeds, args.game_cameras = [9101], ["fixed"]
    if args.speed:
        speed()
        return 0
    if args.source in SOURCES:
        source = SOURCES[args.source]
    else:
        mod, _, fn = args.source.partition(":")
        source = getattr(importlib.import_module(mod), fn)
    args.cache.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    out: dict[str, Any] = {"source": args.source, "args": {k: str(v) for k, v in vars(args).items()}}
    pd.set_option("display.width", 200)
    if not args.skip_study:
        s = study3(args, source)
        print(f"== study3 ({args.source}), MAE m/s per trial; rows region × movement, columns camera ==")
        for m, tab in s["table"].items():
            print(f"-- {m}\n{tab.round(3).to_string()}")
        print("\nmethod                   camera   n   MAE    SD     %err  bias    LoA                bands   ")
        for m, summ in s["summary"].items():
            for rec, ba, bands in zip(summ["by_camera"], summ["bland_altman"], summ["band_agreement"], strict=True):
                print(f"{m:24s} {rec['camera']:8s} {rec['n']:3d} {rec['mae_mps']:.3f}  {rec['sd_mps']:.3f}  "
                      f"{rec['mean_pct_error']:5.2f} {ba['bias_mps']:+.3f} [{ba['loa_low_mps']:+.3f},{ba['loa_high_mps']:+.3f}] "
                      f"{bands['agreement']:.1%}")
        print(f"invalid trials (skater not in full view through the window; excluded above): {s['invalid_trials']}")
        print("MAE by camera on ALL trials (invalid included): " + "; ".join(
            f"{m}: " + ", ".join(f"{c} {v:.3f}" for c, v in d.items()) for m, d in s["all_trials"].items()))
        print(f"missing estimates: {s['n_missing']}; 95% CI coverage: "
              + ", ".join(f"{k} {v:.0%}" for k, v in s["ci_coverage"].items()))
        print("band agreement with bootstrap 95% CI over trials (pooled over cameras; per camera):")
        for m, d in s["bands_ci"].items():
            print(f"  {m:30s} " + "; ".join(
                f"{k} {v['agreement']:.1%} boot [{v['ci95'][0]:.1%}, {v['ci95'][1]:.1%}] exact "
                f"[{v['exact95'][0]:.1%}, {v['exact95'][1]:.1%}] (n={v['n']})" for k, v in d.items()))
        out["study3"] = {
            "by_method": {m: {"by_camera": v["by_camera"], "bland_altman": v["bland_altman"],
                              "band_agreement": [{k: b[k] for k in ("camera", "n", "agreement")} for b in v["band_agreement"]]}
                          for m, v in s["summary"].items()},
            "ci_coverage": s["ci_coverage"], "n_missing": s["n_missing"], "bands_ci": s["bands_ci"],
            "invalid_trials": s["invalid_trials"], "all_trials_mae_by_camera": s["all_trials"],
        }
    if not args.skip_game:
        g = game(args, source)
        print(f"\n== game clips seeds {args.game_seeds} cameras {args.game_cameras} ({args.source}) ==")
        for m, r in g["speed"].items():
            lo, hi = r["band_ci95_by_track"]
            print(f"{m:24s} n={r['n']:6d} MAE={r['mae_mps']:.3f} p95={r['p95_abs_err_mps']:.3f} "
                  f"bands={r['band_agreement']:.1%} [{lo:.1%}, {hi:.1%}] by camera "
                  + "/".join(f"{c} {v:.1%}" for c, v in r["band_by_camera"].items())
                  + f" CI95 coverage={r['ci_coverage']:.0%} | same-identity rows n={r['n_same_identity']} "
                  f"MAE={r['mae_same_identity']:.3f} bands={r['band_agreement_same_identity']:.1%}")
        print("pre-impact speed (mean of the 10 frames before each scripted contact, per player; an extra figure):")
        for m, r in g["pre_impact"].items():
            print(f"  {m:48s} players {r['n_estimated']}/{r['n_players']} bands={r['band_agreement']:.1%} "
                  f"MAE={r['mae_mps']:.3f}")
        print(f"where the band misses of {args.impact_method} come from (each row counted once, causes in order):")
        print(g["miss_breakdown"].round(3).to_string())
        g["miss_breakdown"] = g["miss_breakdown"].reset_index().to_dict(orient="records")
        for name, vr in g.get("variants", {}).items():
            e = vr["segment_ends"]
            print(f"[{VARIANTS_ENV}] {name}: rows ≤ 15 frames from a segment end n={e['n']} "
                  f"bands={e['band_agreement']:.1%} MAE={e['mae_mps']:.3f} CI95 coverage={e['ci_coverage']:.0%} | "
                  f"correct identity n={e['n_same_identity']} bands={e['band_agreement_same_identity']:.1%}")
            print(vr["miss_breakdown"].round(3).to_string())
            vr["miss_breakdown"] = vr["miss_breakdown"].reset_index().to_dict(orient="records")
        print(f"scripted impacts without a usable pre-contact window (player untracked): {g['closing_unmatched']}")
        for k, r in g["closing"].items():
            print(f"closing velocity {k:40s} n={r['n']:3d} MAE={r['mae_mps']:.3f} m/s")
        d = g["candidates"]
        for label, name in (("", "default, H"), ("no_h_", "default, no H"), ("previous_", "previous (window 10, no H)")):
            print(f"contact candidates [{name}]: recall(scripted)={d[label + 'recall_scripted']:.2f} "
                  f"({d.get(label + 'found', 0)}/{d['n_scripted']}), precision={d[label + 'precision']:.2f} "
                  f"({d.get(label + 'tp', 0)}/{d.get(label + 'n_cand', 0)}; truth impacts incl. unscripted {d['n_truth']})")
        out["game"] = g
    print(f"\n(total {time.time() - t0:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
