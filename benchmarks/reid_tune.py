"""Fast comparison of re-ID settings on the wrong-identity rows (issue 6, round 8).

Per clip: the newest chain-cache entry's chunk arrays, stabilize once, the re-ID sidecar
(benchmarks/reid_sidecar.py); then ``track_game`` once per setting and the scored rows of
benchmarks/identity_diagnose.py (``score_rows`` + ``classify``): wrong-identity rows (IoU < 0.5
with the scored object), of them on a teammate, and the runs.

A setting is ``off`` (no re-ID) or comma-joined ``name=value`` pairs of
:class:`tasks.tracking.reid.ReidUse` fields, plus ``xing_gain=G`` for the crossing resolver with
``rule="appearance"`` and ``min_app_gain=G`` on the re-ID rows, or ``xing=cv`` for the shipped
opt-in resolver (``CrossingConfig()``).

Run: RINKFLOW_CHAIN_CACHE=data/bench/velocity/chain_r6 OMP_NUM_THREADS=1 nice -n 5 \\
     .venv/bin/python benchmarks/reid_tune.py --seeds 9102-9116 off "merge_app_weight=1" ...
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import velocity_pipeline as vp  # noqa: E402
from benchmarks.identity_diagnose import classify, score_rows  # noqa: E402
from benchmarks.reid_sidecar import SIDECAR_DIR, load_sidecar  # noqa: E402
from tasks.tracking.crossing import CrossingConfig  # noqa: E402
from tasks.tracking.reid import ReidUse  # noqa: E402


def parse_setting(spec: str) -> dict[str, Any]:
    """track_game keywords (besides reid_features) of one setting."""
    if spec == "off":
        return {}
    kw: dict[str, Any] = {}
    use: dict[str, Any] = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        k, _, v = part.partition("=")
        if k == "xing_gain":
            kw["crossing"] = CrossingConfig(rule="appearance", min_app_gain=float(v))
        elif k == "xing":
            kw["crossing"] = CrossingConfig()
        elif k == "crossing":
            use[k] = v.lower() in ("1", "true")
        else:
            use[k] = float(v)
    kw["reid"] = ReidUse(**use)
    return kw


def seeds_of(text: str) -> list[int]:
    if "," in text:
        return [int(s) for s in text.split(",")]
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def main(argv: list[str] | None = None) -> int:
    from flows import stages

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("settings", nargs="+")
    ap.add_argument("--seeds", default="9102-9116")
    ap.add_argument("--cache", type=Path, default=ROOT / "data" / "bench" / "impacts" / "video")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--sidecar-dir", type=Path, default=SIDECAR_DIR)
    ap.add_argument("--cameras", default="fixed,panning")
    args = ap.parse_args(argv)
    stabilize, track_game = stages.resolve_stage("stabilize"), stages.resolve_stage("track_game")
    assert stabilize is not None and track_game is not None
    parts: dict[str, list[pd.DataFrame]] = {s: [] for s in args.settings}
    cpu = {s: 0.0 for s in args.settings}
    for seed in seeds_of(args.seeds):
        for cam in args.cameras.split(","):
            video = args.cache / f"game_{cam}_s{seed}.mp4"
            d = vp._latest_chunks(video, "default")
            if d is None:
                print(f"skip {video.stem}: no chain entry", file=sys.stderr)
                continue
            meta = json.loads((d / "meta.json").read_text())
            with np.load(d / "chunks.npz", allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            wh = (int(meta["image_wh"][0]), int(meta["image_wh"][1]))
            fps = float(meta.get("fps", 30.0))
            series = stabilize(stages.measured_from_chunks(arrays), stages.interframe_from_chunks(arrays), image_wh=wh)
            dets, feats = stages.detections_from_chunks(arrays)
            _, reid_rows = stages.detections_from_chunks({**arrays, "feat": load_sidecar(d, len(arrays["det_frame"]), args.sidecar_dir)})
            for spec in args.settings:
                t0 = time.process_time()
                tracks = track_game(dets, feats, series.H, fps, reid_features=reid_rows, **parse_setting(spec))
                cpu[spec] += time.process_time() - t0
                rel = classify(score_rows(video, tracks[tracks["role"] != "referee"].copy()))
                parts[spec].append(rel)
            print(f"{video.stem} done", file=sys.stderr, flush=True)
    out = []
    for spec in args.settings:
        rel = pd.concat(parts[spec], ignore_index=True)
        w = rel[rel["wrong"]]
        out.append({"setting": spec, "scored": len(rel), "wrong": len(w),
                    "wrong_share": round(len(w) / max(len(rel), 1), 4),
                    "same_team": int((w["what"] == "same team").sum()),
                    "other_team": int((w["what"] == "other team").sum()),
                    "nothing": int(w["what"].str.startswith("nothing").sum()),
                    "after_gap": int((w["start"] == "after a gap of the track").sum()),
                    "continuous": int((w["start"] == "continuous tracking (swap)").sum()),
                    "runs": int(w.groupby(["clip", "run"]).ngroups), "track_cpu_s": round(cpu[spec], 1)})
    table = pd.DataFrame(out)
    print(table.to_string(index=False))
    if args.json:
        args.json.write_text(table.to_json(orient="records", indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
