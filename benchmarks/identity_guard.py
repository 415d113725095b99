"""Tracking guard for the crossing resolver: ``benchmarks/tracking.py --oracle --detector default
--seeds 20-25 --frames 200 --trackers ours`` (same cached oracle inputs, same evaluate_tracks /
summarise), with ``track_game(..., crossing=...)`` off and on side by side (benchmarks/tracking.py
has no option for it).

Run: OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/identity_guard.py

Round 9: ``--arm split`` compares the default with ``track_game(..., split=SplitConfig(...))``
as ``RINKFLOW_SPLIT`` says (e.g. ``gap_cut_frames=5,gap_cut_near_m=2``), ``--arm stature`` with
``config=TrackerConfig(...)`` as ``RINKFLOW_STATURE`` says (the clips' image size passed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import tracking as bt  # noqa: E402
from benchmarks.identity_sources import crossing_config, split_config, stature_config  # noqa: E402
from tasks.tracking import PRESETS, track_game  # noqa: E402
from tasks.tracking.crossing import CrossingConfig  # noqa: E402
from tasks.tracking.metrics import evaluate_tracks  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--arm", choices=("crossing", "split", "stature"), default="crossing")
    args = ap.parse_args(argv)
    cache = ROOT / "data" / "bench" / "tracking"
    arms: dict[str, dict[str, Any]] = {"off": {"crossing": False}}
    if args.arm == "crossing":
        cc: CrossingConfig = crossing_config()
        arms["on"] = {"crossing": cc}
    elif args.arm == "split":
        arms["on"] = {"split": split_config()}
    else:
        arms["on"] = {"config": stature_config()}
    groups: dict[str, dict[str, list]] = {}
    for camera in ("panning", "fixed"):
        for seed in range(20, 26):
            truth, dets, feats, H, fps = bt.cached_oracle(cache, seed, 200, camera, ["detector"], "default")["detector"]
            wh = (960, 540)  # the oracle renders of benchmarks/tracking.py (cache key "960x540")
            for arm, kw in arms.items():
                kw = {"config": PRESETS["ours"], "image_wh": wh, **kw}
                df = track_game(dets, feats, H, fps, **kw)
                groups.setdefault(camera, {}).setdefault(arm, []).append({
                    f"ours[{arm}]": evaluate_tracks(truth, df),
                    f"ours_player[{arm}]": evaluate_tracks(truth, df, id_col="player_id")})
                print(f"  {camera} seed {seed} {arm}: crossing_swaps {df.attrs['counters'].get('crossing_swaps', 0)} "
                      f"gap cuts {df.attrs['counters'].get('track_splits_gap', 0)}",
                      file=sys.stderr, flush=True)
    for camera, by_arm in groups.items():
        per_clip = [{k: v for arm in by_arm for k, v in by_arm[arm][i].items()} for i in range(len(by_arm["off"]))]
        print(f"\n### oracle {camera}/detector ({len(per_clip)} clips × 200 frames)\n")
        print(bt.summarise(per_clip).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
