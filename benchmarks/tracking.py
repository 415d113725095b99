"""Tracking benchmark: ours against baselines on the same clips, side by side, in one command.

    .venv/bin/python benchmarks/tracking.py                      # held-out constructed clips
    .venv/bin/python benchmarks/tracking.py --seeds 0-3          # the tuning seeds
    .venv/bin/python benchmarks/tracking.py --oracle             # rendered oracle clips (tasks/synth)
    .venv/bin/python benchmarks/tracking.py --oracle --detector default --seeds 20-25 --frames 200
    .venv/bin/python benchmarks/tracking.py --speed-only

Rendered oracle inputs are cached under data/bench/tracking/ (``--cache``, ``--no-cache``).

Trackers compared (all on the same detections):
  sort            roboflow ``trackers`` SORTTracker (IoU + Kalman in pixels)
  bytetrack       roboflow ``trackers`` ByteTrackTracker (two-stage, IoU in pixels)
  strongsort_app  our tracker with the appearance-dominated StrongSORT-style preset
                  (α = 0.98, pixel space, no team gating) — the published baseline
  iou_pixel       our tracker, IoU-assisted cost (α = 0.3) but pixel space — the published idea
  ours_online     our tracker, rink-space motion and gating, online output only
  ours            ``track_game``: ours_online + offline back-fill of tentative frames, track
                  splitting where the identity changed, teams, and identity stitching
                  (player_id scored separately as ``ours_player``)
  ours_nosplit    ``track_game`` without the offline splitting (``ours_player_nosplit``: before/after)

``trackers``, ``supervision`` and ``trackeval`` are optional: install with
``pip install --no-deps trackers supervision pydeprecate trackeval`` (their declared
dependency on the GUI ``opencv-python`` would replace cv2 headless). Missing ones are skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import pickle
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.detection.types import Detections
from tasks.tracking import PRESETS, RinkTracker, TrackerConfig, track_game
from tasks.tracking.metrics import evaluate_tracks
from tasks.tracking.simulate import DetectionNoise, detections_from_truth, simulate_game
from tasks.tracking.splitting import SplitConfig

NOISE = {
    "clean": DetectionNoise(jitter=0.0, miss=0.0, false_positives=0.0, class_flip=0.0),
    "noisy": DetectionNoise(),
    "hard": DetectionNoise(jitter=0.06, miss=0.12, false_positives=1.0, class_flip=0.05),
}


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def _library_tracker(name: str, fps: float) -> Any | None:
    try:
        import supervision  # noqa: F401
        from trackers import ByteTrackTracker, SORTTracker
    except ImportError:
        return None
    if name == "sort":
        return SORTTracker(frame_rate=fps)
    return ByteTrackTracker(frame_rate=fps)


def run_library(tracker: Any, dets: list[Detections]) -> pd.DataFrame:
    import supervision as sv

    rows = []
    for f, d in enumerate(dets):
        sd = sv.Detections(xyxy=d.xyxy.astype(float).reshape(-1, 4), confidence=d.score.astype(float),
                           class_id=d.class_id.astype(int))
        out = tracker.update(sd)
        for box, tid in zip(out.xyxy, out.tracker_id, strict=True):
            if tid is not None and tid >= 0:
                rows.append((f, int(tid), *box))
    return pd.DataFrame(rows, columns=["frame", "track_id", "x1", "y1", "x2", "y2"])


def run_online(tracker: RinkTracker, dets: list[Detections], feats: list[np.ndarray],
               H: np.ndarray) -> pd.DataFrame:
    rows = []
    for f, d in enumerate(dets):
        Hf = H[f] if np.isfinite(H[f]).all() else None
        ids = tracker.update(d, feats[f], Hf)
        for k in np.flatnonzero(ids >= 0):
            rows.append((f, int(ids[k]), *d.xyxy[k]))
    return pd.DataFrame(rows, columns=["frame", "track_id", "x1", "y1", "x2", "y2"])


def clip_inputs_simulated(seed: int, frames: int, camera: str, noise: str, per_team: int
                          ) -> tuple[pd.DataFrame, list[Detections], list[np.ndarray], np.ndarray, float]:
    g = simulate_game(seed, frames, camera=camera, n_per_team=per_team)
    dets, _, feats = detections_from_truth(g, NOISE[noise], seed=seed)
    return g.objects, dets, feats, g.H, g.fps


def clip_inputs_oracle(seed: int, frames: int, camera: str, noise: str, width: int = 960, height: int = 540,
                       detector: Any = None) -> tuple[pd.DataFrame, list[Detections], list[np.ndarray], np.ndarray, float]:
    """Render an oracle ``game`` clip in memory (tasks.synth), perturb its truth boxes (or run
    ``detector`` on the pixels), and compute appearance features from the rendered pixels."""
    source = "detector" if detector is not None else noise
    return render_oracle(seed, frames, camera, [source], width, height, detector)[source]


OracleInputs = tuple[pd.DataFrame, list[Detections], list[np.ndarray], np.ndarray, float]


def render_oracle(seed: int, frames: int, camera: str, sources: list[str], width: int = 960, height: int = 540,
                  detector: Any = None) -> dict[str, OracleInputs]:
    """Render one oracle clip once and build the inputs of every source in ``sources``: a noise
    level of :data:`NOISE` (perturbed truth boxes, the same random stream per level as a clip
    rendered for that level alone) or ``detector`` (``detector`` run on the pixels)."""
    from tasks.synth.clip import render_frames
    from tasks.synth.config import ClipConfig
    from tasks.tracking import appearance_features
    from tasks.tracking.simulate import perturb_truth_boxes

    cfg = ClipConfig(scenario="game", camera=camera, seed=seed, n_frames=frames, width=width, height=height)
    rngs = {s: np.random.default_rng(seed + 15485863) for s in sources}
    rows, Hs = [], []
    dets: dict[str, list[Detections]] = {s: [] for s in sources}
    feats: dict[str, list[np.ndarray]] = {s: [] for s in sources}
    for img, tr in render_frames(cfg):
        keep = np.flatnonzero(tr.in_frame & np.isfinite(tr.xyxy).all(axis=1))
        for k in keep:
            rows.append((tr.frame, int(tr.object_id[k]), *tr.xyxy[k].astype(float), float(tr.visibility[k]),
                         str(tr.role[k]), str(tr.team[k])))
        for s in sources:
            if s == "detector":
                d = detector.detect([img])[0]
            else:
                d, _ = perturb_truth_boxes(tr.xyxy[keep].astype(float), tr.visibility[keep], tr.role[keep],
                                           tr.team[keep], NOISE[s], rngs[s], width, height)
            dets[s].append(d)
            feats[s].append(appearance_features(img, d))
        Hs.append(tr.H_image_to_rink)
    truth = pd.DataFrame(rows, columns=["frame", "object_id", "x1", "y1", "x2", "y2", "visibility", "role", "team"])
    H = np.stack(Hs)
    return {s: (truth, dets[s], feats[s], H, float(cfg.fps)) for s in sources}


def _models_fingerprint() -> str:
    """Short hash of the names, sizes and mtimes of the model files under models/ (detector cache
    key; documentation files are left out)."""
    root = Path(__file__).resolve().parents[1] / "models"
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")) if root.is_dir() else []:
        if f.is_file() and f.suffix != ".md":
            st = f.stat()
            h.update(f"{f.relative_to(root)}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:10]


def cached_oracle(cache: Path | None, seed: int, frames: int, camera: str, sources: list[str],
                  detector_name: str | None = None) -> dict[str, OracleInputs]:
    """:func:`render_oracle` through a pickle cache under ``cache`` (None: no cache); a clip is
    rendered once for all of its missing sources. Detector inputs are keyed by the detector name
    and a fingerprint of models/, so new weights mean a new render."""
    def key(s: str) -> str:
        tag = s if s != "detector" else f"det-{detector_name}-{_models_fingerprint()}"
        return f"oracle_s{seed}_{camera}_{frames}f_960x540_{tag}.pkl"

    out: dict[str, OracleInputs] = {}
    if cache is not None:
        for s in sources:
            f = cache / key(s)
            if f.is_file():
                with f.open("rb") as fh:
                    out[s] = pickle.load(fh)
    missing = [s for s in sources if s not in out]
    if missing:
        detector = None
        if "detector" in missing:
            from tasks.detection import get_detector

            detector = get_detector(detector_name or "default")
        fresh = render_oracle(seed, frames, camera, missing, detector=detector)
        if cache is not None:
            cache.mkdir(parents=True, exist_ok=True)
            for s, v in fresh.items():
                tmp = cache / (key(s) + ".partial")
                with tmp.open("wb") as fh:
                    pickle.dump(v, fh, protocol=pickle.HIGHEST_PROTOCOL)
                tmp.replace(cache / key(s))
        out.update(fresh)
    return out


def evaluate_clip(truth: pd.DataFrame, dets: list[Detections], feats: list[np.ndarray], H: np.ndarray,
                  fps: float, which: list[str], ours: TrackerConfig | None = None,
                  split: SplitConfig | bool = True) -> dict[str, dict[str, float]]:
    ours = ours or PRESETS["ours"]
    res: dict[str, dict[str, float]] = {}
    for name in which:
        if name in ("sort", "bytetrack"):
            lib = _library_tracker(name, fps)
            if lib is None:
                continue
            res[name] = evaluate_tracks(truth, run_library(lib, dets))
        elif name == "strongsort_app":
            res[name] = evaluate_tracks(truth, run_online(RinkTracker(fps, PRESETS["strongsort_appearance"]), dets, feats, H))
        elif name == "iou_pixel":
            res[name] = evaluate_tracks(truth, run_online(RinkTracker(fps, PRESETS["iou_strongsort_pixel"]), dets, feats, H))
        elif name == "ours_online":
            res[name] = evaluate_tracks(truth, run_online(RinkTracker(fps, ours), dets, feats, H))
        elif name == "ours":
            df = track_game(dets, feats, H, fps, config=ours, split=split)
            res["ours"] = evaluate_tracks(truth, df)
            res["ours_player"] = evaluate_tracks(truth, df, id_col="player_id")
        elif name == "ours_nosplit":  # before/after of the offline splitting, same run
            df = track_game(dets, feats, H, fps, config=ours, split=False)
            res["ours_player_nosplit"] = evaluate_tracks(truth, df, id_col="player_id")
    return res


def summarise(per_clip: list[dict[str, dict[str, float]]]) -> pd.DataFrame:
    names = list(dict.fromkeys(k for c in per_clip for k in c))
    rows = []
    for n in names:
        ms = [c[n] for c in per_clip if n in c]
        rows.append({
            "tracker": n, "clips": len(ms),
            "MOTA": np.mean([m["mota"] for m in ms]), "IDF1": np.mean([m["idf1"] for m in ms]),
            "HOTA": np.mean([m["hota"] for m in ms]), "AssA": np.mean([m["assa"] for m in ms]),
            "IDsw": int(sum(m["id_switches"] for m in ms)),
            "ids/person": np.mean([m["ids_per_object"] for m in ms]),
            "one-id share": np.mean([m["objects_in_one_id"] for m in ms]),
        })
    return pd.DataFrame(rows)


def speed(frames: int, per_team: int, repeats: int = 3) -> pd.DataFrame:
    """Tracker-alone frames/s on one core (features and H precomputed), side by side.

    CPU time of this process is the figure for "one core" (the benchmark machine is shared, so
    wall time varies with other users' load); wall time is shown beside it."""
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass
    g = simulate_game(999, frames, n_per_team=per_team)
    dets, _, feats = detections_from_truth(g, NOISE["noisy"], seed=999)
    people = np.mean([len(d) for d in dets])
    entries: dict[str, Callable[[], Any]] = {
        "ours_online": lambda: run_online(RinkTracker(g.fps), dets, feats, g.H),
        "iou_pixel": lambda: run_online(RinkTracker(g.fps, PRESETS["iou_strongsort_pixel"]), dets, feats, g.H),
        "ours (track_game, offline steps incl.)": lambda: track_game(dets, feats, g.H, g.fps),
    }
    for lib in ("sort", "bytetrack"):
        if _library_tracker(lib, g.fps) is not None:
            entries[lib] = (lambda lib=lib: run_library(_library_tracker(lib, g.fps), dets))
    rows = []
    for name, fn in entries.items():
        wall, cpu = zip(*(_timed(fn) for _ in range(repeats)), strict=True)
        rows.append({"tracker": name, "frames/s (CPU time)": frames / min(cpu),
                     "frames/s (wall)": frames / min(wall), "boxes/frame": people})
    out = pd.DataFrame(rows)
    ref = float(out.loc[out["tracker"] == "ours_online", "frames/s (CPU time)"].iloc[0])
    out["CPU ratio to ours_online"] = out["frames/s (CPU time)"] / ref
    return out


def _timed(fn: Callable[[], Any]) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process) of one call."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="10-17", help="held-out seeds (tuning used 0-3)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--cameras", default="panning,fixed")
    ap.add_argument("--noise", default=None, help="clean,noisy,hard (default all three) and, with "
                    "--oracle --detector, 'detector' (the default when --detector is given)")
    ap.add_argument("--per-team", type=int, default=5, help="skaters per team (plus a goalie; 2 referees)")
    ap.add_argument("--trackers", default="sort,bytetrack,strongsort_app,iou_pixel,ours_online,ours_nosplit,ours")
    ap.add_argument("--oracle", action="store_true",
                    help="render tasks.synth game clips (960x540) and use pixel appearance features")
    ap.add_argument("--detector", help="with --oracle: a person detector backend (e.g. default) "
                    "run on the rendered pixels (noise source 'detector')")
    ap.add_argument("--cache", type=Path, default=Path(__file__).resolve().parents[1] / "data/bench/tracking",
                    help="pickle cache of rendered oracle inputs")
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--set", default="", help="override TrackerConfig fields of ours/ours_online, "
                    "e.g. alpha=0.3,gate_chi2=9 (tuning sweeps)")
    ap.add_argument("--split", default="", help="override SplitConfig fields of ours (offline splitting), "
                    "e.g. min_segment_rows=8; 'off' disables splitting")
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument("--json", type=Path, help="write all per-clip metrics here")
    args = ap.parse_args(argv)
    pd.set_option("display.width", 200)
    report: dict[str, Any] = {}
    which = args.trackers.split(",")
    ours_cfg = dataclasses.replace(PRESETS["ours"], **{k: _number(v) for k, v in
                                                       (kv.split("=", 1) for kv in args.set.split(",") if kv)})
    split: SplitConfig | bool = (False if args.split == "off" else dataclasses.replace(
        SplitConfig(), **{k: _number(v) for k, v in (kv.split("=", 1) for kv in args.split.split(",") if kv)}))
    if args.noise is None:
        args.noise = "detector" if args.detector else "clean,noisy,hard"
    noises = args.noise.split(",")
    if "detector" in noises and not (args.detector and args.oracle):
        ap.error("--noise detector needs --oracle --detector NAME")
    cache = None if args.no_cache else args.cache
    if not args.speed_only:
        groups: dict[str, list[dict[str, dict[str, float]]]] = {}
        for camera in args.cameras.split(","):
            for seed in _seeds(args.seeds):
                if args.oracle:
                    per_source = cached_oracle(cache, seed, args.frames, camera, noises, args.detector)
                for noise in noises:
                    key = f"{'oracle' if args.oracle else 'constructed'} {camera}/{noise}"
                    if args.oracle:
                        inputs = per_source[noise]
                    else:
                        inputs = clip_inputs_simulated(seed, args.frames, camera, noise, args.per_team)
                    groups.setdefault(key, []).append(evaluate_clip(*inputs, which, ours_cfg, split))
                    print(f"  done {key} seed {seed}", file=sys.stderr, flush=True)
        for key, per_clip in groups.items():
            table = summarise(per_clip)
            print(f"\n### {key} ({len(per_clip)} clips × {args.frames} frames)\n")
            print(table.to_markdown(index=False, floatfmt=".3f") if _has_tabulate() else table.to_string(index=False))
            report[key] = per_clip
    if not args.no_speed:
        sp = speed(args.frames, per_team=8)
        print("\n### speed, tracker alone, one thread\n")
        print(sp.to_markdown(index=False, floatfmt=".2f") if _has_tabulate() else sp.to_string(index=False))
        report["speed"] = sp.to_dict(orient="records")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1, default=float))
    return 0


def _number(text: str) -> float | int | str:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    raise SystemExit(main())
