"""Pipeline position source for ``benchmarks/velocity.py``: the real chain from pixels.

``pipeline_source(truth_dir, video, rng)`` runs, as plain Prefect-free functions (the calling
pattern of ``benchmarks/pipeline.py``), the shipped default detector (RinkNet persons +
landmarks) → ``localize_chunk`` (inside ``flows.stages.analyze_chunk``) → ``stabilize`` →
``track_game`` on ``video``, and returns the tracks table, the stabilised H series and its
reprojection RMSE as a :class:`benchmarks.velocity.ClipInput`.

Identity (for scoring only; the truth never feeds the chain): the scorer looks velocities up by
``track_id == truth object_id``.
* study3 (one skater): the pipeline track whose rink positions are nearest the truth skater
  over the study window (mean distance, ≥ half the window covered) gets the skater's id.
* game clips: per frame, tracks and visible truth boxes are matched one-to-one (Hungarian on
  IoU, pairs with IoU ≥ 0.5); a track takes the object id it matched in the majority of its
  frames (and in ≥ half of its matched frames). Two tracks given one id keep their rows where
  they do not overlap; on overlapping frames the row that matched the object on that frame wins,
  then the track with more votes.
Unmatched tracks keep their own ids offset by 1 000 000 so they never collide with truth ids.

The chain's outputs (tracks, H, RMSE) are cached per clip under ``data/bench/velocity/chain/``
keyed by the video fingerprint, the detector and a hash of the chain's code and weights
(:func:`chain_key`), so estimator changes re-run in seconds; ``RINKFLOW_CHAIN_CACHE=off`` disables it.

Run:  .venv/bin/python benchmarks/velocity.py --video --source benchmarks.velocity_pipeline:pipeline_source
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.velocity import ClipInput  # noqa: E402
from tasks.errors import RinkflowError  # noqa: E402
from tasks.synth.truth import Truth, load_truth  # noqa: E402

UNMATCHED_OFFSET = 1_000_000


class PipelineSourceError(RinkflowError):
    """The pipeline source got an input it cannot run on."""


#: where the chain's outputs are kept between benchmark runs (``RINKFLOW_CHAIN_CACHE`` overrides;
#: set it to ``off`` to always recompute)
CHAIN_CACHE = ROOT / "data" / "bench" / "velocity" / "chain"
#: the chain's code and weights; any change to these gives a new cache key (only the detector
#: weights the chain loads: the model card or a later stage's model, e.g. the impact scorer, do
#: not re-run it — round 9; earlier keys hashed every file under models/)
_CHAIN_SOURCES = ("models/rinknet.*", "models/refiner.*", "models/landmarks.*", "tasks/detection",
                  "tasks/homography", "tasks/tracking", "tasks/landmarks", "flows/stages.py", "tasks/config.py")


def chain_key(video: Path, detector: str) -> str:
    """Cache key of one clip's chain run: the video's fingerprint, the detector name and a hash
    of every file of the chain's code and weights (:data:`_CHAIN_SOURCES`)."""
    from tasks.video import fingerprint_video, probe_video

    h = hashlib.sha1(f"{fingerprint_video(video, probe_video(video).n_frames)}:{detector}".encode())
    for rel in _CHAIN_SOURCES:
        p = ROOT / rel
        if "*" in rel:
            files = sorted(p.parent.glob(p.name))
        else:
            files = sorted(q for q in p.rglob("*") if q.is_file() and "__pycache__" not in q.parts) if p.is_dir() else [p]
        for q in files:
            if q.exists():
                h.update(str(q.relative_to(ROOT)).encode())
                h.update(q.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir() -> Path | None:
    env = os.environ.get("RINKFLOW_CHAIN_CACHE")
    if env == "off":
        return None
    return Path(env) if env else CHAIN_CACHE


def _run_chain(video: Path, detector: str = "default") -> tuple[pd.DataFrame, np.ndarray, np.ndarray, tuple[int, int]]:
    """:func:`_compute_chain`, kept on disk under :func:`_cache_dir` by :func:`chain_key`.

    An entry holds ``tracks.parquet``, ``H.npy``, ``rmse.npy``, ``meta.json`` and (entries
    written since issue 6 round 4) ``chunks.npz``: the chunk stage's arrays (per-frame
    detections, features, measured homographies, inter-frame motion), what stabilize +
    track_game consume, so :func:`retrack_source` re-runs only those."""
    root = _cache_dir()
    if root is None:
        tracks, H, rmse, wh, _ = _compute_chain(video, detector)
        return tracks, H, rmse, wh
    d = root / f"{video.stem}.{detector}.{chain_key(video, detector)}"
    if (d / "done").exists():
        wh = json.loads((d / "meta.json").read_text())["image_wh"]
        return pd.read_parquet(d / "tracks.parquet"), np.load(d / "H.npy"), np.load(d / "rmse.npy"), (wh[0], wh[1])
    tracks, H, rmse, wh, arrays = _compute_chain(video, detector)
    tmp = d.with_name(d.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    t = tracks.copy()
    t.attrs = {}
    t.to_parquet(tmp / "tracks.parquet", index=False)
    np.save(tmp / "H.npy", H)
    np.save(tmp / "rmse.npy", rmse)
    np.savez_compressed(tmp / "chunks.npz", **arrays)  # type: ignore[arg-type]
    from tasks.video import probe_video

    (tmp / "meta.json").write_text(json.dumps({"video": str(video), "detector": detector, "image_wh": list(wh),
                                               "fps": probe_video(video).fps}))
    (tmp / "done").write_text("")
    shutil.rmtree(d, ignore_errors=True)
    tmp.rename(d)
    return tracks, H, rmse, wh


def _compute_chain(video: Path, detector: str = "default") -> tuple[pd.DataFrame, np.ndarray, np.ndarray,
                                                                     tuple[int, int], dict[str, np.ndarray]]:
    """Tracks table, H (F, 3, 3), reproj_rmse_m (F,), (W, H) from pixels, one chunk per clip,
    and the chunk arrays they came from."""
    from flows import stages
    from flows.store import ChunkCache
    from tasks.config import ChunkConfig, PipelineConfig
    from tasks.video import fingerprint_video, plan_chunks, probe_video

    info = probe_video(video)
    F = info.n_frames
    chunk_s = F / info.fps + 1.0
    cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=chunk_s, detector=detector, detector_options={},
                                           landmark_detector=detector, landmark_options={}))
    fp = fingerprint_video(video, F)
    tmp = Path(tempfile.mkdtemp(prefix="bench-velpipe-"))
    try:
        cache = ChunkCache(tmp / "cache")
        truth = str(video.with_suffix(".truth"))
        paths = []
        for i, c in enumerate(plan_chunks(F, info.fps, chunk_s)):
            job = stages.ChunkJob("g", str(video), fp, c.start, c.stop, i, info.width, info.height, "nhl", truth)
            paths.append(stages.analyze_chunk(job, cfg, cache))
        arrays = stages.load_chunks(paths)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    tracks, H, rmse = _track_from_chunks(arrays, (info.width, info.height), info.fps)
    return tracks, H, rmse, (info.width, info.height), arrays


def _track_from_chunks(arrays: dict[str, np.ndarray], wh: tuple[int, int], fps: float,
                       **track_kw: Any) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """stabilize + track_game (the current tree's code, ``track_kw`` passed on) on one clip's
    chunk arrays."""
    from flows import stages

    stabilize, track_game = stages.resolve_stage("stabilize"), stages.resolve_stage("track_game")
    if stabilize is None or track_game is None:
        raise PipelineSourceError(f"stages stabilize/track_game: expected available, got {stages.stage_availability()}")
    series = stabilize(stages.measured_from_chunks(arrays), stages.interframe_from_chunks(arrays), image_wh=wh)
    dets, feats = stages.detections_from_chunks(arrays)
    tracks = track_game(dets, feats if any(f.shape[1] for f in feats) else None, series.H, fps, **track_kw)
    H = np.asarray(series.H, float)
    rmse = np.asarray(series.reproj_rmse_m, float) if series.reproj_rmse_m is not None else np.full(len(H), np.nan)
    return tracks, H, rmse


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (N, M) of xyxy boxes a (N, 4) and b (M, 4)."""
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return np.asarray(inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9), float)


def _relabel(tracks: pd.DataFrame, mapping: dict[int, int], votes: dict[int, int],
             matched: dict[tuple[int, int], int] | None = None) -> pd.DataFrame:
    """track_id → mapped object id (others offset); duplicates per (frame, id): the row that
    matched that object on that frame (``matched``: (track_id, frame) → object id, from
    :func:`frame_matches`) wins, then the track with most votes."""
    out = tracks.copy()
    tid = out["track_id"].to_numpy(np.int64)
    fr = out["frame"].to_numpy(np.int64)
    out["_votes"] = [votes.get(int(t), -1) for t in tid]
    out["track_id"] = [mapping.get(int(t), int(t) + UNMATCHED_OFFSET) for t in tid]
    m = matched or {}
    out["_own"] = [m.get((int(t), int(f))) == mapping.get(int(t), -1) for t, f in zip(tid, fr, strict=True)]
    out["player_id"] = out["track_id"]
    out = out.sort_values(["frame", "track_id", "_own", "_votes"], ascending=[True, True, False, False])
    out = out.drop_duplicates(["frame", "track_id"], keep="first").drop(columns=["_votes", "_own"])
    return out.sort_values(["track_id", "frame"]).reset_index(drop=True)


def identity_study3(tracks: pd.DataFrame, truth: Truth) -> tuple[dict[int, int], dict[int, int]]:
    """The track nearest (mean rink distance over the window) the truth skater → its object id."""
    info = truth.meta["study3"]
    sid, w0, n = int(info["skater_object_id"]), int(info["window_start_frame"]), int(info["window_frames"])
    sk = truth.objects[truth.objects["object_id"] == sid].set_index("frame")[["x_m", "y_m"]]
    win = tracks[(tracks["frame"] >= w0) & (tracks["frame"] <= w0 + n)]
    best, best_d = None, np.inf
    for t, g in win.groupby("track_id"):
        ref = sk.reindex(g["frame"].to_numpy())
        d = np.hypot(g["x_m"].to_numpy(float) - ref["x_m"].to_numpy(float),
                     g["y_m"].to_numpy(float) - ref["y_m"].to_numpy(float))
        d = d[np.isfinite(d)]
        if len(d) >= (n + 1) / 2 and d.mean() < best_d:
            best, best_d = int(t), float(d.mean())
    return ({best: sid}, {best: 1}) if best is not None else ({}, {})


def frame_matches(tracks: pd.DataFrame, truth: Truth, min_iou: float = 0.5) -> dict[tuple[int, int], int]:
    """Per-frame one-to-one (Hungarian) IoU ≥ ``min_iou`` matches: (track_id, frame) → object id."""
    obj = truth.objects[np.isfinite(truth.objects["x1"])]
    by_frame = dict(iter(obj.groupby("frame")))
    out: dict[tuple[int, int], int] = {}
    for f, g in tracks.groupby("frame"):
        o = by_frame.get(f)
        if o is None or not len(g):
            continue
        iou = _iou(g[["x1", "y1", "x2", "y2"]].to_numpy(float), o[["x1", "y1", "x2", "y2"]].to_numpy(float))
        r, c = linear_sum_assignment(-iou)
        tids, oids = g["track_id"].to_numpy(np.int64), o["object_id"].to_numpy(np.int64)
        for i, j in zip(r, c, strict=True):
            if iou[i, j] >= min_iou:
                out[(int(tids[i]), int(f))] = int(oids[j])
    return out


def identity_game(tracks: pd.DataFrame, truth: Truth, min_iou: float = 0.5) -> tuple[dict[int, int], dict[int, int]]:
    """Per-frame Hungarian IoU ≥ min_iou matching, then a majority vote per track."""
    counts: dict[int, dict[int, int]] = {}
    for (t, _f), oid in frame_matches(tracks, truth, min_iou).items():
        d = counts.setdefault(t, {})
        d[oid] = d.get(oid, 0) + 1
    n_rows = tracks.groupby("track_id").size()
    mapping, votes = {}, {}
    for t, d in counts.items():
        oid, k = max(d.items(), key=lambda kv: kv[1])
        if k >= 0.5 * sum(d.values()) and k >= 0.5 * int(n_rows[t]):
            mapping[t], votes[t] = oid, k
    return mapping, votes


def _latest_cached(video: Path, detector: str) -> tuple[pd.DataFrame, np.ndarray, np.ndarray, tuple[int, int]]:
    """The newest finished chain-cache entry for this clip (whatever code produced it)."""
    root = _cache_dir() or CHAIN_CACHE
    found = sorted((d for d in root.glob(f"{video.stem}.{detector}.*") if (d / "done").exists()),
                   key=lambda d: d.stat().st_mtime)
    if not found:
        raise PipelineSourceError(f"chain cache {root}: expected an entry for {video.stem}.{detector}, found none")
    d = found[-1]
    wh = json.loads((d / "meta.json").read_text())["image_wh"]
    return pd.read_parquet(d / "tracks.parquet"), np.load(d / "H.npy"), np.load(d / "rmse.npy"), (wh[0], wh[1])


def cached_source(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                  detector: str = "default") -> ClipInput:
    """As :func:`pipeline_source` but never runs the chain: it reads the newest cached chain
    output for the clip (``RINKFLOW_CHAIN_CACHE``), e.g. one computed from a frozen commit while
    the chain's code is being edited (docs/benchmarks/velocity.md says which)."""
    if video is None:
        raise PipelineSourceError("video: expected the clip's mp4 path (run velocity.py with --video), got None")
    return _identify(truth_dir, *_latest_cached(Path(video), detector))


def _latest_chunks(video: Path, detector: str) -> Path | None:
    """The newest finished chain-cache entry for this clip that kept its chunk arrays."""
    root = _cache_dir() or CHAIN_CACHE
    found = sorted((d for d in root.glob(f"{video.stem}.{detector}.*") if (d / "done").exists()
                    and (d / "chunks.npz").exists()), key=lambda d: d.stat().st_mtime)
    return found[-1] if found else None


#: code :func:`retrack_source` re-runs on cached detections (its outputs change with these)
RETRACK_SOURCES = ("tasks/tracking", "tasks/homography", "flows/stages.py")


@functools.lru_cache(maxsize=1)
def retrack_tag() -> str:
    """Hash of :data:`RETRACK_SOURCES` (benchmarks/impacts.py keys its prepared clips by it),
    taken once per process (at its first call, right after import), so files edited while a
    long run goes on do not relabel what the already imported code computes."""
    h = hashlib.sha1()
    for rel in RETRACK_SOURCES:
        p = ROOT / rel
        files = sorted(q for q in p.rglob("*.py") if "__pycache__" not in q.parts) if p.is_dir() else [p]
        for q in files:
            h.update(str(q.relative_to(ROOT)).encode())
            h.update(q.read_bytes())
    return h.hexdigest()[:8]


def retrack_source(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                   detector: str = "default", **track_kw: Any) -> ClipInput:
    """From pixels, but detection / landmarks / features come from the newest cached chain entry
    with ``chunks.npz`` (whatever code produced it); stabilize + ``track_game`` run on the current
    tree, so tracker changes cost seconds. Without such an entry the whole chain runs once
    (:func:`pipeline_source`, which writes it)."""
    if video is None:
        raise PipelineSourceError("video: expected the clip's mp4 path (run with --video), got None")
    d = _latest_chunks(Path(video), detector)
    if d is None:
        _run_chain(Path(video), detector)
        d = _latest_chunks(Path(video), detector)
        if d is None:
            raise PipelineSourceError(f"chain cache {_cache_dir()}: expected chunks.npz for {Path(video).stem} "
                                      "after running the chain (RINKFLOW_CHAIN_CACHE=off keeps nothing)")
    meta = json.loads((d / "meta.json").read_text())
    with np.load(d / "chunks.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    wh = (int(meta["image_wh"][0]), int(meta["image_wh"][1]))
    tracks, H, rmse = _track_from_chunks(arrays, wh, float(meta.get("fps", 30.0)), **track_kw)
    return _identify(truth_dir, tracks, H, rmse, wh)


def retrack_nolink_source(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                          detector: str = "default") -> ClipInput:
    """:func:`retrack_source` with the merge-gap linking of ``track_game``'s offline splitting
    off (``SplitConfig(merge_link_frames=0)``): the tracker before issue 6 round 4."""
    from tasks.tracking.splitting import SplitConfig

    return retrack_source(truth_dir, video, rng, detector, split=SplitConfig(merge_link_frames=0))


retrack_source.cache_tag = retrack_tag  # type: ignore[attr-defined]
retrack_nolink_source.cache_tag = retrack_tag  # type: ignore[attr-defined]


def pipeline_source(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                    detector: str = "default") -> ClipInput:
    """The chain from pixels on ``video`` (needs ``--video``); track ids mapped to truth ids.

    ``rng`` is unused: the chain is deterministic (kept for the source signature).
    """
    if video is None or not Path(video).is_file():
        raise PipelineSourceError(f"video: expected an mp4 file (run velocity.py with --video), got {video!r}")
    return _identify(truth_dir, *_run_chain(Path(video), detector))


def _identify(truth_dir: Path, tracks: pd.DataFrame, H: np.ndarray, rmse: np.ndarray, wh: tuple[int, int]) -> ClipInput:
    """Track ids mapped to truth object ids (scoring only); referees dropped."""
    truth = load_truth(Path(truth_dir))
    if not len(tracks):
        return ClipInput(tracks, H, rmse, wh)
    tracks = tracks[tracks["role"] != "referee"] if "role" in tracks else tracks
    mapping, votes = (identity_study3 if "study3" in truth.meta else identity_game)(tracks, truth)
    rel = _relabel(tracks, mapping, votes, None if "study3" in truth.meta else frame_matches(tracks, truth))
    _report(truth_dir, tracks, mapping)
    return ClipInput(rel, H, rmse, wh)


def _report(truth_dir: Path, tracks: pd.DataFrame, mapping: dict[Any, Any]) -> None:
    print(f"[pipeline_source] {Path(truth_dir).name}: {tracks['track_id'].nunique()} tracks, "
          f"{len(mapping)} mapped to truth ids", file=sys.stderr, flush=True)
