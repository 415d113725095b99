"""End-to-end pipeline benchmark: frames/s per stage and in total, as ratios to plain decoding
of the same file in the same run; peak memory; season wall time with 1 and 2 workers (threads)
and with a 2-process Dask LocalCluster.

1. Renders (once, cached under ``data/bench/pipeline``) an oracle game of ``--seconds`` at
   ``--size`` (default 60 s, 1280×720, 30 fps, panning camera), H.264.
2. Decodes it (PyAV, ``tasks.video.read_frames``) — the reference speed.
3. Runs the stages as plain functions in this process, one chunk after another, timing each:
   chunk analysis (decode, detection, appearance features, localisation), stabilise, track,
   velocity, impacts, write tables.
4. Runs ``process-game`` through Prefect (temporary server) with ``--workers`` chunk threads.
5. Season: ``--season-games`` games of ``--season-seconds`` through ``ingest_season`` with 1
   worker, 2 workers (threads) and 2 Dask worker processes, each into a fresh warehouse.

Run:  .venv/bin/python benchmarks/pipeline.py [--quick] [--detector default|truth_replay]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flows import _env  # noqa: E402  (Prefect environment defaults first)

_env.configure(ROOT / "data" / "bench" / "pipeline" / "warehouse")


def _render(out: Path, seconds: float, size: tuple[int, int], seed: int, camera: str = "panning") -> Path:
    """The oracle clip for these settings in ``out`` (rendered when missing)."""
    from tasks.synth.clip import write_clip
    from tasks.synth.config import ClipConfig

    cfg = ClipConfig(scenario="game", camera=camera, seed=seed, n_frames=round(seconds * 30),
                     width=size[0], height=size[1], fps=30)
    video = out / f"{cfg.clip_id}.mp4"
    if not video.is_file():
        t0 = time.perf_counter()
        write_clip(cfg, out)
        print(f"rendered {video.name} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return video


def _config(detector: str, chunk_s: float, options: dict[str, Any] | None = None) -> Any:
    """The pipeline config of a run; ``options`` (e.g. ``{"landmark_points": false}``, the
    round-7 detector) go to both the person and the landmark detector's options."""
    from tasks.config import ChunkConfig, PipelineConfig

    opts: dict[str, Any] = {"truth": "{truth_dir}"} if detector == "truth_replay" else {}
    opts.update(options or {})
    return PipelineConfig(chunk=ChunkConfig(chunk_s=chunk_s, detector=detector, detector_options=dict(opts),
                                            landmark_detector=detector, landmark_options=dict(opts)))


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and its threads so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def stage_timings(video: Path, detector: str, chunk_s: float, options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Decode alone, then every stage as a plain function (sequential chunks); wall and CPU
    seconds (CPU: this process, all threads — steadier than wall time on a shared machine)."""
    import cv2
    import numpy as np
    import pandas as pd

    from flows import stages
    from flows.game import games_row
    from flows.store import ChunkCache
    from tasks.manifest import GameSpec
    from tasks.rink import load_rink
    from tasks.video import FrameRange, fingerprint_video, plan_chunks, probe_video, read_frames

    info = probe_video(video)
    fp = fingerprint_video(video, info.n_frames)
    F = info.n_frames
    t0, c0 = time.perf_counter(), _cpu_s()
    n = sum(1 for _ in read_frames(video, FrameRange(0, F)))
    decode_s, decode_cpu_s = time.perf_counter() - t0, _cpu_s() - c0
    assert n == F
    t0 = time.perf_counter()
    cap = cv2.VideoCapture(str(video))
    while cap.read()[0]:
        pass
    cv2_decode_s = time.perf_counter() - t0

    cfg = _config(detector, chunk_s, options)
    tmp = Path(tempfile.mkdtemp(prefix="bench-pipeline-"))
    try:
        cache = ChunkCache(tmp / "cache")
        truth = str(video.with_suffix(".truth"))
        # warm-up: imports and model load outside the timings
        warm = stages.ChunkJob("warm", str(video), fp + "w", 0, 2, 0, info.width, info.height, "nhl", truth)
        stages.analyze_chunk(warm, cfg, ChunkCache(tmp / "warm"))
        timings: dict[str, float] = {}
        paths = []
        t0, c0 = time.perf_counter(), _cpu_s()
        for i, c in enumerate(plan_chunks(F, info.fps, chunk_s)):
            job = stages.ChunkJob("g", str(video), fp, c.start, c.stop, i, info.width, info.height, "nhl", truth)
            paths.append(stages.analyze_chunk(job, cfg, cache, timings))
        chunk_s_total, chunk_cpu_s = time.perf_counter() - t0, _cpu_s() - c0
        out: dict[str, float] = {f"chunk.{k}": v for k, v in timings.items()}
        arrays = stages.load_chunks(paths)
        fns = {s: stages.resolve_stage(s) for s in ("stabilize", "track_game", "estimate_velocities", "find_impacts")}
        t = time.perf_counter()
        series = fns["stabilize"](stages.measured_from_chunks(arrays), stages.interframe_from_chunks(arrays),  # type: ignore[misc]
                                  image_wh=(info.width, info.height))
        out["stabilize"] = time.perf_counter() - t
        t = time.perf_counter()
        dets, feats = stages.detections_from_chunks(arrays)
        tracks = fns["track_game"](dets, feats if any(f.shape[1] for f in feats) else None, series.H, info.fps)  # type: ignore[misc]
        out["track"] = time.perf_counter() - t
        t = time.perf_counter()
        vel = fns["estimate_velocities"](tracks, info.fps, H=series.H, reproj_rmse_m=series.reproj_rmse_m)  # type: ignore[misc]
        out["velocity"] = time.perf_counter() - t
        t = time.perf_counter()
        imp, pimp = fns["find_impacts"](tracks, vel, info.fps, load_rink("nhl"), game_id="g")  # type: ignore[misc]
        out["impacts"] = time.perf_counter() - t
        t = time.perf_counter()
        from tasks.io.parquet import prepare_table, write_game_tables

        game = GameSpec("g", "bench", video)
        kw: dict[str, Any] = {"game_id": "g", "season": "bench", "fps": info.fps}
        tables = {
            "games": prepare_table("games", games_row(game, info, fp, cfg), **kw),
            "frames": prepare_table("frames", stages.frames_table(series, arrays["frame"], (info.width, info.height)), **kw),
            "detections": prepare_table("detections", stages.detections_table(arrays), **kw),
            "tracks": prepare_table("tracks", tracks, drop_extra=True, **kw),
            "velocities": prepare_table("velocities", vel, drop_extra=True, **kw),
            "impacts": prepare_table("impacts", imp, drop_extra=True, **kw),
            "player_impacts": prepare_table("player_impacts", pimp, drop_extra=True, **kw),
        }
        write_game_tables(tmp / "parquet", tables, game_id="g", season="bench")
        out["write_tables"] = time.perf_counter() - t
        total = chunk_s_total + sum(out[k] for k in ("stabilize", "track", "velocity", "impacts", "write_tables"))
        del pd, np
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    inference = out.get("chunk.detect", 0.0)
    return {
        "frames": F,
        "size": f"{info.width}x{info.height}",
        "decode_fps_pyav": F / decode_s,
        "decode_fps_cv2": F / cv2_decode_s,
        "stage_s": out,
        "stage_fps": {k: F / v for k, v in out.items() if v > 0},
        "chunk_stage_s": chunk_s_total,
        "decode_cpu_s": decode_cpu_s,
        "chunk_stage_cpu_s": chunk_cpu_s,
        "chunk_stage_cpu_over_decode_cpu": chunk_cpu_s / decode_cpu_s,
        "total_s": total,
        "end_to_end_fps_plain": F / total,
        "total_over_decode": total / decode_s,
        "total_over_decode_plus_inference": total / (decode_s + inference),
        "n_detections": len(arrays["det_frame"]),
        "n_tracks": int(tracks["track_id"].nunique()) if len(tracks) else 0,
        "n_impacts": len(imp),
    }


def flow_game(video: Path, detector: str, chunk_s: float, workers: int,
              options: dict[str, Any] | None = None) -> dict[str, Any]:
    """``process-game`` through Prefect on the benchmark video (fresh warehouse)."""
    import yaml

    from flows.season import ingest_season

    wh = Path(tempfile.mkdtemp(prefix="bench-flow-"))
    try:
        cfg_path = wh / "config.yaml"
        cfg_path.write_text(yaml.safe_dump(_config(detector, chunk_s, options).to_dict()))
        t0 = time.perf_counter()
        report = ingest_season(str(video), season="bench", warehouse_dir=str(wh), config_path=str(cfg_path),
                               workers=workers)
        wall = time.perf_counter() - t0
        res = report.results[0]
        return {"workers": workers, "game_wall_s": res.wall_s, "game_fps": res.n_frames / res.wall_s,
                "ingest_wall_s": wall, "chunks": res.n_chunks}
    finally:
        shutil.rmtree(wh, ignore_errors=True)


def season_scaling(folder: Path, detector: str, chunk_s: float, only: set[str] | None = None,
                   options: dict[str, Any] | None = None) -> dict[str, Any]:
    import yaml

    from flows.season import ingest_season

    out: dict[str, Any] = {}
    runs: list[tuple[str, dict[str, Any]]] = [
        ("threads_1", {"workers": 1}), ("threads_2", {"workers": 2}),
        ("dask_processes_2", {"workers": 2, "dask_local_workers": 2}),
    ]
    for label, kw in runs:
        if only and label not in only:
            continue
        wh = Path(tempfile.mkdtemp(prefix=f"bench-season-{label}-"))
        try:
            cfg_path = wh / "config.yaml"
            cfg_path.write_text(yaml.safe_dump(_config(detector, chunk_s, options).to_dict()))
            t0 = time.perf_counter()
            report = ingest_season(str(folder), season="bench", warehouse_dir=str(wh), config_path=str(cfg_path), **kw)
            out[label] = {"wall_s": time.perf_counter() - t0, "games": len(report.processed),
                          "frames": sum(r.n_frames for r in report.results)}
        finally:
            shutil.rmtree(wh, ignore_errors=True)
        print(f"season {label}: {out[label]['wall_s']:.1f} s", file=sys.stderr)
    if "threads_1" in out and "threads_2" in out:
        out["speedup_threads_1_to_2"] = out["threads_1"]["wall_s"] / out["threads_2"]["wall_s"]
    if "threads_1" in out and "dask_processes_2" in out:
        out["speedup_threads_1_to_dask_2"] = out["threads_1"]["wall_s"] / out["dask_processes_2"]["wall_s"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the benchmark game (s)")
    ap.add_argument("--size", default="1280x720", help="WIDTHxHEIGHT")
    ap.add_argument("--detector", default="default", help="detector backend (default | truth_replay)")
    ap.add_argument("--detector-options", type=json.loads, default=None,
                    help='JSON object merged into the person and landmark detector options, e.g. '
                         '\'{"landmark_points": false}\' (the round-7 detector, refiner off)')
    ap.add_argument("--chunk-s", type=float, default=10.0, help="chunk length (s)")
    ap.add_argument("--workers", type=int, default=2, help="chunk threads for the Prefect game run")
    ap.add_argument("--season-games", type=int, default=4)
    ap.add_argument("--season-seconds", type=float, default=10.0)
    ap.add_argument("--runners", default="threads_1,threads_2,dask_processes_2",
                    help="season runs: threads_1, threads_2, dask_processes_2")
    ap.add_argument("--skip", default="", help="comma list of parts to skip: stages,flow,season")
    ap.add_argument("--quick", action="store_true", help="10-s game, 640x360, 2 season games of 5 s")
    ap.add_argument("--out", type=Path, default=ROOT / "data" / "bench" / "pipeline")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.seconds, args.size, args.season_games, args.season_seconds = 10.0, "640x360", 2, 5.0
    from tasks.synth.config import parse_size

    size = parse_size(args.size)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    args.out.mkdir(parents=True, exist_ok=True)
    video = _render(args.out / f"game_{args.seconds:g}s_{size[0]}x{size[1]}", args.seconds, size, seed=60)
    result: dict[str, Any] = {"video": str(video), "detector": args.detector,
                              "detector_options": args.detector_options, "cpu_count": os.cpu_count(),
                              "load_avg_start": os.getloadavg()}
    if "stages" not in skip:
        result["stages"] = stage_timings(video, args.detector, args.chunk_s, args.detector_options)
        print(json.dumps(result["stages"], indent=1), file=sys.stderr)
    if "flow" not in skip:
        result["flow"] = flow_game(video, args.detector, args.chunk_s, args.workers, args.detector_options)
        print(json.dumps(result["flow"], indent=1), file=sys.stderr)
    if "season" not in skip:
        season_dir = args.out / f"season_{args.season_games}x{args.season_seconds:g}s_{size[0]}x{size[1]}"
        for g in range(args.season_games):
            _render(season_dir, args.season_seconds, size, seed=200 + g)
        result["season"] = season_scaling(season_dir, args.detector, min(args.chunk_s, args.season_seconds / 2),
                                          {r.strip() for r in args.runners.split(",") if r.strip()},
                                          args.detector_options)
    result["peak_rss_mb"] = _peak_rss_mb()
    result["load_avg_end"] = os.getloadavg()
    text = json.dumps(result, indent=1)
    sys.stdout.write(text + "\n")
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
