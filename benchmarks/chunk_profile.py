"""Where the chunk stage's CPU goes: cProfile of ``flows.stages.analyze_chunk`` over a clip.

Runs the default chunk stage (decode, detection, appearance features, localisation) as the
pipeline benchmark does (sequential chunks, model loaded and warmed up before timing), under
cProfile, and prints the CPU per frame (``getrusage``: all threads of the process) and a
breakdown by part: the cumulative seconds of named functions (nested parts are shown indented
under their parent; a parent's "rest" is what its listed children do not cover). cProfile adds
its own overhead (most to code with many small Python calls), so the breakdown's shares are
what to read; the unprofiled CPU per frame comes from ``benchmarks/chunk_identity.py --time``
or ``benchmarks/pipeline.py``.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/chunk_profile.py VIDEO [--chunk-s 10]
      [--options JSON] [--top 40] [--json OUT] [--pstats OUT]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import resource
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: (label, depth, (file suffix, function name)) — what the breakdown reports
PARTS: tuple[tuple[str, int, tuple[str, str]], ...] = (
    ("analyze_chunk (all)", 0, ("flows/stages.py", "analyze_chunk")),
    ("video decode (read_frames)", 1, ("tasks/video.py", "read_frames")),
    ("RinkNet detect_all", 1, ("tasks/detection/rinknet.py", "detect_all")),
    ("resize to network input (preprocess)", 2, ("tasks/detection/rinknet.py", "preprocess")),
    ("RinkNet forward (onnxruntime)", 2, ("tasks/detection/rinknet.py", "__call__")),
    ("decode_persons", 2, ("tasks/detection/rinknet.py", "decode_persons")),
    ("decode_landmarks", 2, ("tasks/detection/rinknet.py", "decode_landmarks")),
    ("geometry pass (refine_landmarks)", 2, ("tasks/detection/landmark_refine.py", "refine_landmarks")),
    ("landmark point refiner (refine)", 2, ("tasks/detection/landmark_point.py", "refine")),
    ("crop centres", 3, ("tasks/detection/landmark_point.py", "centres")),
    ("crop extraction", 3, ("tasks/detection/landmark_point.py", "extract_point_crops")),
    ("refiner forward (onnxruntime)", 3, ("tasks/detection/landmark_point.py", "predict")),
    ("decode_crops", 3, ("tasks/detection/landmark_point.py", "decode_crops")),
    ("merge_points", 3, ("tasks/detection/landmark_point.py", "merge_points")),
    ("weak peaks (_weak)", 3, ("tasks/detection/landmark_point.py", "_weak")),
    ("geometric check (geometry_check)", 3, ("tasks/detection/landmark_point.py", "geometry_check")),
    ("person refiner (Refiner.refine)", 2, ("tasks/detection/refine.py", "refine")),
    ("appearance features", 1, ("tasks/tracking/appearance.py", "appearance_features")),
    ("grey conversion (_gray)", 1, ("flows/stages.py", "_gray")),
    ("static masks", 1, ("tasks/homography/interframe.py", "static_mask")),
    ("localize_chunk", 1, ("tasks/homography/chunk.py", "localize_chunk")),
    ("inter-frame registration (InterframeTracker.step)", 2, ("tasks/homography/interframe.py", "step")),
    ("after_chunk (landmarks after localisation)", 1, ("tasks/homography/landmarks_after.py", "after_chunk")),
    ("save .npz", 1, ("numpy/lib/_npyio_impl.py", "savez")),
    ("measure_frame (all callers)", 0, ("tasks/homography/measure.py", "measure_frame")),
)


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def cumulative(stats: pstats.Stats, file_suffix: str, name: str) -> tuple[float, int]:
    """(cumulative seconds, primitive calls) summed over functions ``name`` in files ending in
    ``file_suffix`` (recursion counted once: cProfile's cumulative time already is)."""
    tot, calls = 0.0, 0
    for (fn, _line, func), (cc, _nc, _tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        if func == name and fn.replace("\\", "/").endswith(file_suffix):
            tot += ct
            calls += cc
    return tot, calls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("video", type=Path)
    ap.add_argument("--chunk-s", type=float, default=10.0)
    ap.add_argument("--options", type=json.loads, default=None, help="JSON merged into the detector options")
    ap.add_argument("--top", type=int, default=40, help="also print this many functions by own time")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--pstats", type=Path, default=None, help="also save the raw profile (pstats format)")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from pipeline import _config

    from flows import stages
    from flows.store import ChunkCache
    from tasks.video import fingerprint_video, plan_chunks, probe_video

    info = probe_video(args.video)
    fp = fingerprint_video(args.video, info.n_frames)
    cfg = _config("default", args.chunk_s, args.options)
    with tempfile.TemporaryDirectory(prefix="chunk-profile-") as tmp:
        warm = stages.ChunkJob("warm", str(args.video), fp + "w", 0, 2, 0, info.width, info.height, "nhl")
        stages.analyze_chunk(warm, cfg, ChunkCache(Path(tmp) / "warm"))
        cache = ChunkCache(Path(tmp) / "cache")
        prof = cProfile.Profile()
        c0 = _cpu_s()
        prof.enable()
        for i, c in enumerate(plan_chunks(info.n_frames, info.fps, args.chunk_s)):
            job = stages.ChunkJob("g", str(args.video), fp, c.start, c.stop, i, info.width, info.height, "nhl")
            stages.analyze_chunk(job, cfg, cache)
        prof.disable()
        cpu = _cpu_s() - c0
    F = info.n_frames
    if args.pstats:
        prof.dump_stats(str(args.pstats))
    stats = pstats.Stats(prof)
    total, _ = cumulative(stats, *PARTS[0][2])
    rows: list[dict[str, Any]] = []
    print(f"{F} frames; CPU (profiled) {cpu:.1f} s = {1000 * cpu / F:.1f} ms/frame; analyze_chunk {total:.1f} s")
    print(f"{'part':<58} {'ms/frame':>9} {'share':>6} {'calls':>7}")
    for label, depth, (suffix, name) in PARTS:
        s, calls = cumulative(stats, suffix, name)
        rows.append({"part": label, "depth": depth, "s": s, "ms_per_frame": 1000 * s / F, "share": s / total if total else 0.0,
                     "calls": calls})
        print(f"{'  ' * depth + label:<58} {1000 * s / F:9.2f} {100 * s / total if total else 0:5.1f}% {calls:7d}")
    if args.top:
        stats.sort_stats("tottime").print_stats(args.top)
    if args.json:
        args.json.write_text(json.dumps({"video": str(args.video), "frames": F, "cpu_s": cpu, "parts": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
