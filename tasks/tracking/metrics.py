"""MOT metrics of a tracks table against truth boxes: motmetrics (MOTA, IDF1, ID switches) and
TrackEval's HOTA, with MOTChallenge-style handling of barely visible people.

IoU distances are computed here (motmetrics 1.4's ``iou_matrix`` calls ``np.asfarray``, gone in
numpy 2) and handed to ``MOTAccumulator``. TrackEval is optional (install with
``pip install --no-deps trackeval``; its declared dependency on the GUI ``opencv-python``
would break the headless cv2): without it ``HOTA`` is NaN.

Truth people with visibility below ``min_visibility`` are *ignored*: they count neither as
misses nor, when a tracker box matches them (IoU ≥ 0.5), as false positives.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.tracking.errors import TrackingInputError
from tasks.tracking.matching import iou_matrix, linear_assignment

FloatArray = npt.NDArray[np.float64]
BOX = ["x1", "y1", "x2", "y2"]


def _require(df: pd.DataFrame, cols: Iterable[str], name: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise TrackingInputError(name, f"columns {list(cols)}", f"missing {missing}")


def _frames(truth: pd.DataFrame, tracks: pd.DataFrame, id_col: str, min_visibility: float,
            iou_threshold: float) -> list[tuple[npt.NDArray[Any], npt.NDArray[Any], FloatArray]]:
    """Per frame: kept truth ids, kept tracker ids, IoU (G, T) after removing ignored people."""
    t_by = {f: g for f, g in truth.groupby("frame", sort=True)}
    h_by = {f: g for f, g in tracks.groupby("frame", sort=True)}
    frames = sorted(set(t_by) | set(h_by))
    out = []
    for f in frames:
        g = t_by.get(f)
        h = h_by.get(f)
        g_ids = g["object_id"].to_numpy() if g is not None else np.zeros(0, dtype=int)
        g_box = g[BOX].to_numpy(float) if g is not None else np.zeros((0, 4))
        g_vis = g["visibility"].to_numpy(float) if g is not None else np.zeros(0)
        h_ids = h[id_col].to_numpy() if h is not None else np.zeros(0, dtype=int)
        h_box = h[BOX].to_numpy(float) if h is not None else np.zeros((0, 4))
        iou = iou_matrix(g_box, h_box)
        ignored = g_vis < min_visibility
        if ignored.any() and len(h_ids):
            cost = np.where(iou >= iou_threshold, 1.0 - iou, np.inf)
            matches, _, _ = linear_assignment(cost, 1.0 - iou_threshold)
            drop = {int(c) for r, c in matches if ignored[r]}
            keep_h = np.array([j not in drop for j in range(len(h_ids))], dtype=bool)
        else:
            keep_h = np.ones(len(h_ids), dtype=bool)
        keep_g = ~ignored
        out.append((g_ids[keep_g], h_ids[keep_h], iou[np.ix_(keep_g, keep_h)]))
    return out


def evaluate_tracks(truth: pd.DataFrame, tracks: pd.DataFrame, id_col: str = "track_id",
                    min_visibility: float = 0.2, iou_threshold: float = 0.5) -> dict[str, float]:
    """MOT metrics of ``tracks`` against ``truth``.

    Args:
        truth: rows frame, object_id, x1, y1, x2, y2, visibility (the oracle's objects table).
        tracks: rows frame, ``id_col``, x1, y1, x2, y2 (e.g. :func:`track_game` output); rows
            with a missing id are ignored.
        id_col: which identity to score (``track_id`` online, ``player_id`` after stitching).

    Returns:
        mota, idf1, hota, deta, assa, id_switches, fragmentations, false_positives, misses,
        num_gt, mostly_tracked, ids_per_object (mean distinct ids per true person) and
        objects_in_one_id (share of true people covered by a single id).
    """
    import motmetrics as mm

    _require(truth, ["frame", "object_id", *BOX, "visibility"], "truth")
    _require(tracks, ["frame", id_col, *BOX], "tracks")
    tracks = tracks[tracks[id_col].notna() & (tracks[id_col].astype(float) >= 0)]
    per_frame = _frames(truth, tracks, id_col, min_visibility, iou_threshold)

    acc = mm.MOTAccumulator(auto_id=True)
    for g_ids, h_ids, iou in per_frame:
        dist = np.where(iou >= iou_threshold, 1.0 - iou, np.nan)
        acc.update(g_ids.tolist(), h_ids.tolist(), dist)
    mh = mm.metrics.create()
    summary = mh.compute(acc, metrics=["mota", "idf1", "num_switches", "num_fragmentations",
                                       "num_false_positives", "num_misses", "num_objects",
                                       "mostly_tracked"], name="seq")
    ev = acc.mot_events
    matched = ev[ev["Type"].isin(["MATCH", "SWITCH"])]
    ids_per_obj = matched.groupby("OId")["HId"].nunique()
    n_obj = max(1, int(truth.loc[truth["visibility"] >= min_visibility, "object_id"].nunique()))
    res = {
        "mota": float(summary["mota"].iloc[0]),
        "idf1": float(summary["idf1"].iloc[0]),
        "id_switches": int(summary["num_switches"].iloc[0]),
        "fragmentations": int(summary["num_fragmentations"].iloc[0]),
        "false_positives": int(summary["num_false_positives"].iloc[0]),
        "misses": int(summary["num_misses"].iloc[0]),
        "num_gt": int(summary["num_objects"].iloc[0]),
        "mostly_tracked": int(summary["mostly_tracked"].iloc[0]),
        "ids_per_object": float(ids_per_obj.mean()) if len(ids_per_obj) else math.nan,
        "objects_in_one_id": float((ids_per_obj == 1).sum() / n_obj),
    }
    res.update(hota_metrics(per_frame))
    return res


def hota_metrics(per_frame: list[tuple[npt.NDArray[Any], npt.NDArray[Any], FloatArray]]) -> dict[str, float]:
    """HOTA, DetA, AssA (averaged over TrackEval's α thresholds); NaN without TrackEval."""
    try:
        from trackeval.metrics import HOTA
    except ImportError:
        return {"hota": math.nan, "deta": math.nan, "assa": math.nan}
    g_all = np.unique(np.concatenate([p[0] for p in per_frame])) if per_frame else np.zeros(0)
    h_all = np.unique(np.concatenate([p[1] for p in per_frame])) if per_frame else np.zeros(0)
    g_map = {v: i for i, v in enumerate(g_all.tolist())}
    h_map = {v: i for i, v in enumerate(h_all.tolist())}
    data: dict[str, Any] = {
        "num_gt_ids": len(g_all),
        "num_tracker_ids": len(h_all),
        "num_gt_dets": int(sum(len(p[0]) for p in per_frame)),
        "num_tracker_dets": int(sum(len(p[1]) for p in per_frame)),
        "gt_ids": [np.array([g_map[v] for v in p[0].tolist()], dtype=int) for p in per_frame],
        "tracker_ids": [np.array([h_map[v] for v in p[1].tolist()], dtype=int) for p in per_frame],
        "similarity_scores": [p[2] for p in per_frame],
    }
    metric = HOTA()
    r = metric.eval_sequence(data)
    return {"hota": float(np.mean(r["HOTA"])), "deta": float(np.mean(r["DetA"])),
            "assa": float(np.mean(r["AssA"]))}
