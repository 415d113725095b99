"""Golden MOT regression: a deterministic constructed clip → metrics within tolerance of the
committed figures (tests/data/tracking_golden.json).

Regenerate after an intended change with
``RINKFLOW_WRITE_GOLDEN=1 .venv/bin/pytest tests/tasks/test_tracking_golden.py`` and say why in
the commit message.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from tasks.tracking import PRESETS, RinkTracker, track_game
from tasks.tracking.metrics import evaluate_tracks
from tasks.tracking.simulate import DetectionNoise, detections_from_truth, simulate_game

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "tracking_golden.json"
RATE_TOL = 0.01
COUNT_TOL = 2


def _online(cfg_name: str, g, dets, feats) -> dict[str, float]:
    import pandas as pd

    tr = RinkTracker(g.fps, PRESETS[cfg_name])
    rows = []
    for f, d in enumerate(dets):
        ids = tr.update(d, feats[f], g.H[f])
        rows += [(f, int(i), *d.xyxy[k]) for k, i in enumerate(ids) if i >= 0]
    return evaluate_tracks(g.objects, pd.DataFrame(rows, columns=["frame", "track_id", "x1", "y1", "x2", "y2"]))


def _metrics() -> dict[str, dict[str, float]]:
    g = simulate_game(42, n_frames=200, camera="panning", width=960, height=540, n_per_team=6)
    noise = DetectionNoise(jitter=0.06, miss=0.12, false_positives=1.0, class_flip=0.05)  # "hard"
    dets, _, feats = detections_from_truth(g, noise, seed=42)
    df = track_game(dets, feats, g.H, g.fps)
    keys = ("mota", "idf1", "hota", "id_switches", "false_positives", "misses", "ids_per_object")
    out = {
        "ours": evaluate_tracks(g.objects, df),
        "ours_player": evaluate_tracks(g.objects, df, id_col="player_id"),
        "ours_online": _online("ours", g, dets, feats),
        "strongsort_appearance_online": _online("strongsort_appearance", g, dets, feats),
    }
    return {k: {m: v[m] for m in keys} for k, v in out.items()}


def test_tracking_metrics_match_the_committed_golden_figures() -> None:
    pytest.importorskip("motmetrics")
    got = _metrics()
    if os.environ.get("RINKFLOW_WRITE_GOLDEN"):
        GOLDEN.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    want = json.loads(GOLDEN.read_text())
    assert set(got) == set(want)
    for tracker, metrics in want.items():
        for name, value in metrics.items():
            actual = got[tracker][name]
            if name == "hota" and (math.isnan(actual) or math.isnan(value)):
                continue  # TrackEval not installed here
            tol = COUNT_TOL if name in ("id_switches", "false_positives", "misses") else RATE_TOL
            if name == "misses":
                tol = max(COUNT_TOL, 0.01 * value)
            assert abs(actual - value) <= tol, f"{tracker}.{name}: got {actual}, golden {value} ± {tol}"
    # the ordering the project claims must hold on this clip too
    assert got["ours"]["id_switches"] < got["strongsort_appearance_online"]["id_switches"]
    assert got["ours_player"]["idf1"] >= got["ours"]["idf1"] - RATE_TOL
