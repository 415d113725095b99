"""Tracking guard for the crossing resolver: ``benchmarks/tracking.py --oracle --detector default
--seeds 20-25 --frames 200 --trackers ours`` (same cached oracle inputs, same evaluate_tracks /
summarise), with ``track_game(..., crossing=...)`` off and on side by side (benchmarks/tracking.py
has no option for it).

Run: OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/identity_guard.py
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import tracking as bt  # noqa: E402
from benchmarks.identity_sources import crossing_config  # noqa: E402
from tasks.tracking import PRESETS, track_game  # noqa: E402
from tasks.tracking.crossing import CrossingConfig  # noqa: E402
from tasks.tracking.metrics import evaluate_tracks  # noqa: E402


def main() -> int:
    cache = ROOT / "data" / "bench" / "tracking"
    arms: dict[str, CrossingConfig | bool] = {"off": False, "on": crossing_config()}
    groups: dict[str, dict[str, list]] = {}
    for camera in ("panning", "fixed"):
        for seed in range(20, 26):
            truth, dets, feats, H, fps = bt.cached_oracle(cache, seed, 200, camera, ["detector"], "default")["detector"]
            for arm, cc in arms.items():
                df = track_game(dets, feats, H, fps, config=PRESETS["ours"], crossing=cc)
                groups.setdefault(camera, {}).setdefault(arm, []).append({
                    f"ours[{arm}]": evaluate_tracks(truth, df),
                    f"ours_player[{arm}]": evaluate_tracks(truth, df, id_col="player_id")})
                print(f"  {camera} seed {seed} {arm}: crossing_swaps {df.attrs['counters'].get('crossing_swaps', 0)}",
                      file=sys.stderr, flush=True)
    for camera, by_arm in groups.items():
        per_clip = [{k: v for arm in by_arm for k, v in by_arm[arm][i].items()} for i in range(len(by_arm["off"]))]
        print(f"\n### oracle {camera}/detector ({len(per_clip)} clips × 200 frames)\n")
        print(bt.summarise(per_clip).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
