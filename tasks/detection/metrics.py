"""Detection metrics: COCO-style mAP / precision / recall per class (faster-coco-eval) and
landmark pixel-error recall.

Ground truth per frame is a :class:`Detections` (score ignored) plus an ``ignore`` mask for
boxes that should neither count as misses nor penalise a detection (heavily occluded or
tiny players); those go to COCO as ``iscrowd`` regions.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from tasks.detection.types import DetectionError, Detections, LandmarkDetections


@dataclass(frozen=True)
class GroundTruthBoxes:
    """One frame's true boxes; ``ignore`` (N,) bool marks don't-care boxes."""

    boxes: Detections
    ignore: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        ign = np.asarray(self.ignore, dtype=bool).reshape(-1)
        if len(ign) != len(self.boxes):
            raise DetectionError(f"GroundTruthBoxes: ignore has {len(ign)} entries for {len(self.boxes)} boxes")
        object.__setattr__(self, "ignore", ign)


def _coco_dicts(
    preds: Sequence[Detections], truths: Sequence[GroundTruthBoxes], class_names: Sequence[str]
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    images, anns, dets = [], [], []
    aid = 1
    for i, (p, t) in enumerate(zip(preds, truths, strict=True)):
        images.append({"id": i + 1, "width": 1, "height": 1})
        for (x1, y1, x2, y2), c, ig in zip(t.boxes.xyxy, t.boxes.class_id, t.ignore, strict=True):
            w, h = float(x2 - x1), float(y2 - y1)
            anns.append({"id": aid, "image_id": i + 1, "category_id": int(c) + 1, "bbox": [float(x1), float(y1), w, h],
                         "area": w * h, "iscrowd": int(ig), "ignore": int(ig)})
            aid += 1
        for (x1, y1, x2, y2), s, c in zip(p.xyxy, p.score, p.class_id, strict=True):
            dets.append({"image_id": i + 1, "category_id": int(c) + 1,
                         "bbox": [float(x1), float(y1), float(x2 - x1), float(y2 - y1)], "score": float(s)})
    gt = {"images": images, "annotations": anns,
          "categories": [{"id": k + 1, "name": n} for k, n in enumerate(class_names)]}
    return gt, dets


def evaluate_boxes(
    preds: Sequence[Detections],
    truths: Sequence[GroundTruthBoxes],
    class_agnostic: bool = False,
) -> dict[str, Any]:
    """mAP@0.5, mAP@0.5:0.95, precision and recall (at the best-F1 score) overall and per class.

    preds/truths: one entry per frame, same length. ``class_agnostic`` merges every class into
    one ``person`` class (localisation only). Returns ``{"all": {...}, "<class>": {...}}`` with
    keys ``map50``, ``map50_95``, ``precision``, ``recall``, ``n_true``.
    """
    from faster_coco_eval import COCO, COCOeval_faster

    if len(preds) != len(truths):
        raise DetectionError(f"evaluate_boxes: {len(preds)} prediction frames vs {len(truths)} truth frames")
    if class_agnostic:
        preds = [Detections(p.xyxy, p.score, np.zeros(len(p), np.int32), ("person",)) for p in preds]
        truths = [
            GroundTruthBoxes(Detections(t.boxes.xyxy, t.boxes.score, np.zeros(len(t.boxes), np.int32), ("person",)), t.ignore)
            for t in truths
        ]
    class_names = truths[0].boxes.class_names if truths else ()
    gt, dets = _coco_dicts(preds, truths, class_names)
    n_true = {n: 0 for n in class_names}
    for t in truths:
        for c in t.boxes.class_id[~t.ignore]:
            n_true[class_names[c]] += 1
    if not dets:
        out: dict[str, Any] = {n: {"map50": 0.0, "map50_95": 0.0, "precision": 0.0, "recall": 0.0, "n_true": k}
                               for n, k in n_true.items() if k}
        out["all"] = {"map50": 0.0, "map50_95": 0.0, "precision": 0.0, "recall": 0.0, "n_true": sum(n_true.values())}
        return out
    with contextlib.redirect_stdout(io.StringIO()):
        cg = COCO(gt)
        cd = cg.loadRes(dets)
        ev = COCOeval_faster(cg, cd, "bbox", extra_calc=True)
        ev.params.maxDets = [1000, 1000, 1000]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
        ext = ev.extended_metrics
    out = {}
    for row in ext["class_map"]:
        name = row["class"]
        out[name] = {
            "map50": float(row["map@50"]),
            "map50_95": float(row["map@50:95"]),
            "precision": float(row["precision"]),
            "recall": float(row["recall"]),
            "n_true": int(sum(n_true.values()) if name == "all" else n_true.get(name, 0)),
        }
    return out


def match_landmarks(
    pred: LandmarkDetections, true_uv: npt.ArrayLike, true_group: Sequence[str], tol_px: float
) -> tuple[npt.NDArray[np.float64], int]:
    """One-to-one match of predictions to visible true landmarks of the same group.

    true_uv: (M, 2); true_group: (M,). Returns the (M,) pixel error of each true landmark
    (inf where unmatched or farther than ``tol_px``) and the number of predictions that
    matched nothing within ``tol_px`` (false positives).
    """
    tuv = np.asarray(true_uv, dtype=np.float64).reshape(-1, 2)
    tg = np.asarray(true_group, dtype=str).reshape(-1)
    err = np.full(len(tuv), np.inf)
    matched_pred = np.zeros(len(pred), dtype=bool)
    for g in np.unique(np.concatenate([tg, pred.group])):
        ti = np.flatnonzero(tg == g)
        pi = np.flatnonzero(pred.group == g)
        if len(ti) == 0 or len(pi) == 0:
            continue
        d = np.linalg.norm(tuv[ti, None, :] - pred.uv[None, pi, :].astype(np.float64), axis=2)
        cost = np.where(d <= tol_px, d, 1e6)
        r, c = linear_sum_assignment(cost)
        ok = cost[r, c] < 1e6
        err[ti[r[ok]]] = d[r[ok], c[ok]]
        matched_pred[pi[c[ok]]] = True
    return err, int((~matched_pred).sum())


def landmark_scores(
    preds: Sequence[LandmarkDetections],
    truths: Sequence[tuple[npt.ArrayLike, Sequence[str]]],
    tol_px: float = 3.0,
) -> dict[str, float]:
    """Recall within ``tol_px`` of visible true landmarks, precision of predictions, and the
    median / 95th-percentile error of matched ones (px, in the frames' own resolution)."""
    errs, n_fp, n_pred = [], 0, 0
    for p, (uv, g) in zip(preds, truths, strict=True):
        e, fp = match_landmarks(p, uv, g, tol_px)
        errs.append(e)
        n_fp += fp
        n_pred += len(p)
    e_all = np.concatenate(errs) if errs else np.zeros(0)
    hit = np.isfinite(e_all)
    return {
        "n_true": len(e_all),
        "n_pred": int(n_pred),
        "recall": float(hit.mean()) if len(e_all) else float("nan"),
        "precision": float((n_pred - n_fp) / n_pred) if n_pred else float("nan"),
        "median_err_px": float(np.median(e_all[hit])) if hit.any() else float("nan"),
        "p95_err_px": float(np.percentile(e_all[hit], 95)) if hit.any() else float("nan"),
    }
