"""Same chunk outputs, less CPU? Dump and compare the chunk stage's arrays of two code trees.

``dump``: runs the default chunk stage (``flows.stages.analyze_chunk``: decode, detection,
appearance features, localisation; sequential chunks, the model loaded and warmed up first)
over each clip with the code of ``--code-root`` (default: this checkout; e.g. a ``git worktree``
of HEAD for the baseline), copies every chunk's ``.npz`` to ``OUT/<clip stem>/chunk_<i>.npz``
and writes ``OUT/timing.json``: CPU seconds (``getrusage``, all threads) and wall seconds of the
chunk loop per clip.

``compare``: compares two dumps array by array. Integer, string and boolean arrays must be
equal; float arrays must have the same shape and NaN pattern and differ by at most
``--atol`` + ``--rtol``·|a| (defaults 0: bitwise). Exit status 1 when any array differs.

Run:
  .venv/bin/python benchmarks/chunk_identity.py dump --out data/bench/perf_r10/new CLIP.mp4 ...
  (cd /tmp/base && /work/main/.venv/bin/python /work/main/benchmarks/chunk_identity.py dump
      --code-root /tmp/base --out data/bench/perf_r10/base CLIP.mp4 ...)
  .venv/bin/python benchmarks/chunk_identity.py compare data/bench/perf_r10/base data/bench/perf_r10/new
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

HERE = Path(__file__).resolve().parents[1]


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def compare_arrays(a: npt.NDArray[Any], b: npt.NDArray[Any], atol: float = 0.0, rtol: float = 0.0) -> tuple[bool, str]:
    """Whether ``b`` matches ``a`` (see the module doc) and a one-line description."""
    if a.shape != b.shape:
        return False, f"shape {a.shape} vs {b.shape}"
    if a.dtype != b.dtype:
        return False, f"dtype {a.dtype} vs {b.dtype}"
    if not np.issubdtype(a.dtype, np.floating):
        same = bool(np.array_equal(a, b))
        return same, "equal" if same else f"{int((a != b).sum())} of {a.size} values differ"
    na, nb = np.isnan(a), np.isnan(b)
    if not np.array_equal(na, nb):
        return False, f"NaN pattern differs at {int((na != nb).sum())} of {a.size} values"
    if np.array_equal(a[~na], b[~nb]):
        return True, "bitwise equal"
    d = np.abs(a[~na].astype(np.float64) - b[~nb].astype(np.float64))
    bound = atol + rtol * np.abs(a[~na].astype(np.float64))
    ok = bool((d <= bound).all())
    return ok, f"max |diff| {d.max():.3g} ({int((d > 0).sum())} of {d.size} values differ)"


def compare_dirs(base: Path, new: Path, atol: float = 0.0, rtol: float = 0.0) -> tuple[bool, list[str]]:
    """Compare every ``*/chunk_*.npz`` of ``base`` with the same file in ``new``."""
    lines: list[str] = []
    ok_all = True
    files = sorted(base.glob("*/chunk_*.npz"))
    if not files:
        return False, [f"no chunk files under {base}"]
    for fa in files:
        fb = new / fa.relative_to(base)
        if not fb.is_file():
            ok_all = False
            lines.append(f"{fa.relative_to(base)}: missing in {new}")
            continue
        da, db = np.load(fa, allow_pickle=False), np.load(fb, allow_pickle=False)
        if sorted(da.files) != sorted(db.files):
            ok_all = False
            lines.append(f"{fa.relative_to(base)}: keys {sorted(da.files)} vs {sorted(db.files)}")
            continue
        bad = []
        for k in sorted(da.files):
            ok, msg = compare_arrays(da[k], db[k], atol, rtol)
            if not ok or msg.startswith("max"):
                bad.append(f"{k}: {msg}")
            ok_all &= ok
        lines.append(f"{fa.relative_to(base)}: {len(da.files)} arrays, " + ("all identical" if not bad else "; ".join(bad)))
    return ok_all, lines


def dump(videos: list[Path], out: Path, chunk_s: float, options: dict[str, Any] | None) -> dict[str, Any]:
    """Run the chunk stage over ``videos``, copy its chunk files under ``out``; timings."""
    import flows
    from flows import stages
    from flows.store import ChunkCache
    from tasks.config import ChunkConfig, PipelineConfig
    from tasks.video import fingerprint_video, plan_chunks, probe_video

    # the default detector with ``options`` merged in (as benchmarks/pipeline.py's _config)
    opts = dict(options or {})
    cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=chunk_s, detector="default", detector_options=dict(opts),
                                           landmark_detector="default", landmark_options=dict(opts)))
    out.mkdir(parents=True, exist_ok=True)
    code = Path(flows.__file__).resolve().parents[1]
    print(f"code: {code}", file=sys.stderr)
    timing: dict[str, Any] = {"code": str(code), "chunk_s": chunk_s,
                              "options": options, "clips": {}}
    with tempfile.TemporaryDirectory(prefix="chunk-identity-") as tmp:
        for n, video in enumerate(videos):
            info = probe_video(video)
            fp = fingerprint_video(video, info.n_frames)
            if n == 0:  # imports, model load, first-call costs outside the timings
                warm = stages.ChunkJob("warm", str(video), fp + "w", 0, 2, 0, info.width, info.height, "nhl")
                stages.analyze_chunk(warm, cfg, ChunkCache(Path(tmp) / "warm"))
            cache = ChunkCache(Path(tmp) / video.stem)
            dest = out / video.stem
            dest.mkdir(parents=True, exist_ok=True)
            t0, c0 = time.perf_counter(), _cpu_s()
            paths = []
            for i, c in enumerate(plan_chunks(info.n_frames, info.fps, chunk_s)):
                job = stages.ChunkJob("g", str(video), fp, c.start, c.stop, i, info.width, info.height, "nhl")
                paths.append(stages.analyze_chunk(job, cfg, cache))
            wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
            for i, p in enumerate(paths):
                shutil.copyfile(p, dest / f"chunk_{i}.npz")
            timing["clips"][video.stem] = {"frames": info.n_frames, "cpu_s": cpu, "wall_s": wall,
                                           "cpu_ms_per_frame": 1000 * cpu / info.n_frames}
            print(f"{video.stem}: {info.n_frames} frames, CPU {cpu:.1f} s ({1000 * cpu / info.n_frames:.1f} ms/frame), "
                  f"wall {wall:.1f} s", file=sys.stderr)
    (out / "timing.json").write_text(json.dumps(timing, indent=1) + "\n")
    return timing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump", help="run the chunk stage, keep its chunk files and timings")
    d.add_argument("videos", type=Path, nargs="+")
    d.add_argument("--out", type=Path, required=True)
    d.add_argument("--code-root", type=Path, default=HERE, help="the code tree to import flows/ and tasks/ from")
    d.add_argument("--chunk-s", type=float, default=2.0)
    d.add_argument("--options", type=json.loads, default=None, help="JSON merged into the detector options")
    c = sub.add_parser("compare", help="compare two dumps")
    c.add_argument("base", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--atol", type=float, default=0.0)
    c.add_argument("--rtol", type=float, default=0.0)
    args = ap.parse_args(argv)
    if args.cmd == "dump":
        sys.path.insert(0, str(args.code_root.resolve()))
        for name in [m for m in sys.modules if m.split(".")[0] in ("flows", "tasks", "rinkflow", "schemas")]:
            del sys.modules[name]  # (none expected: import the code of --code-root only)
        dump([v.resolve() for v in args.videos], args.out.resolve(), args.chunk_s, args.options)
        return 0
    ok, lines = compare_dirs(args.base, args.new, args.atol, args.rtol)
    print("\n".join(lines))
    print("IDENTICAL" if ok else "DIFFERENT")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
