"""Detection benchmark: accuracy on held-out oracle clips by camera mode, and speed per backend.

Usage (the figures in docs/benchmarks/detection.md):

    .venv/bin/python benchmarks/detection.py --clips-per-mode 4 --frames-per-clip 8 --json out/detection_bench.json

Accuracy: clips rendered by the oracle with seeds ≥ 100000 (training uses 1…N), 1280×720, a
quarter of them the study3 scenario; boxes scored with COCO mAP (faster-coco-eval), truth
boxes with visibility < 0.3 or shorter than 10 px are "don't care"; landmarks scored as the
share of visible true landmarks with a same-group detection within 3 px (one-to-one).
Speed: frames/s of ``detect_all`` (resize + forward + decode + NMS) on 1280×720 frames for
each backend, side by side in one run, with the cost of the resize alone as the reference.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.detection.metrics import GroundTruthBoxes, evaluate_boxes, landmark_scores
from tasks.detection.rinknet import DecodeConfig, RinkNetDetector
from tasks.detection.training import truth_labels
from tasks.detection.types import PERSON_CLASSES, Detections

MODES = ("fixed", "panning", "zoom")


def eval_configs(mode: str, n: int, seed0: int = 100_000, n_frames: int = 90) -> list[Any]:
    from tasks.synth.config import randomize

    out = []
    for i in range(n):
        scenario = "study3" if i % 4 == 3 else "game"
        out.append(randomize(seed0 + 1000 * MODES.index(mode) + i, scenario=scenario, camera=mode, n_frames=n_frames))
    return out


def render_eval(mode: str, clips: int, frames_per_clip: int, seed0: int = 100_000) -> list[tuple[np.ndarray, Any]]:
    from tasks.synth.clip import PreparedClip

    frames = []
    for cfg in eval_configs(mode, clips, seed0):
        clip = PreparedClip(cfg)
        for k in np.linspace(0, cfg.n_frames - 1, frames_per_clip).round().astype(int):
            frames.append(clip.render(int(k), cfg.jpeg_quality))
    return frames


def accuracy(det: RinkNetDetector, frames: list[tuple[np.ndarray, Any]]) -> dict[str, Any]:
    preds, lms = det.detect_all([f for f, _ in frames])
    gts, lm_truth = [], []
    for _, ft in frames:
        boxes, cls, ign, pts, grp = truth_labels(ft, 1.0, 1.0)
        gts.append(GroundTruthBoxes(Detections(boxes, np.ones(len(boxes), np.float32), cls.astype(np.int32), PERSON_CLASSES), ign))
        from tasks.rink import LANDMARK_GROUPS

        lm_truth.append((pts, [LANDMARK_GROUPS[g] for g in grp]))
    return {
        "frames": len(frames),
        "boxes": evaluate_boxes(preds, gts),
        "boxes_class_agnostic": evaluate_boxes(preds, gts, class_agnostic=True)["all"],
        "landmarks_3px": landmark_scores(lms, lm_truth, tol_px=3.0),
        "landmarks_5px": landmark_scores(lms, lm_truth, tol_px=5.0),
    }


def speed(model_dir: Path | None, frames: list[np.ndarray], n: int) -> dict[str, float]:
    """frames/s of detect_all on 1280×720 frames per backend × threads × batch, one run."""
    out: dict[str, float] = {}
    batch = [frames[i % len(frames)] for i in range(n)]
    t = time.perf_counter()
    for f in batch:
        cv2.resize(f, (640, 352), interpolation=cv2.INTER_AREA)
    out["resize_only"] = n / (time.perf_counter() - t)
    for threads in (1, 2):
        import torch

        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
        for backend, sizes in (("onnxruntime", (1, 4)), ("torch", (4,)), ("cv2", (4,))):
            for bs in sizes:
                det = RinkNetDetector(model_dir, backend=backend, num_threads=threads, batch_size=bs)
                det.detect_all([f.copy() for f in batch[:bs]])  # warm-up
                reps = n if backend == "onnxruntime" else max(8, n // 3)
                run = [f.copy() for f in batch[:reps]]  # fresh arrays: no memo hits
                t = time.perf_counter()
                det.detect_all(run)
                out[f"{backend}_t{threads}_b{bs}"] = reps / (time.perf_counter() - t)
    return out


def truths_of(frames: list[tuple[np.ndarray, Any]]) -> list[GroundTruthBoxes]:
    gts = []
    for _, ft in frames:
        boxes, cls, ign, _pts, _grp = truth_labels(ft, 1.0, 1.0)
        gts.append(GroundTruthBoxes(Detections(boxes, np.ones(len(boxes), np.float32), cls.astype(np.int32), PERSON_CLASSES), ign))
    return gts


def class_accuracy(preds: list[Detections], gts: list[GroundTruthBoxes], min_score: float = 0.3) -> float:
    """Share of boxes scoring ≥ min_score that overlap a true (not don't-care) box at IoU ≥ 0.5
    and carry its class."""
    from tasks.detection.postprocess import box_iou

    right = total = 0
    for p, g in zip(preds, gts, strict=True):
        p = p[np.flatnonzero(p.score >= min_score)]
        keep = ~g.ignore
        if not len(p) or not keep.any():
            continue
        iou = box_iou(p.xyxy, g.boxes.xyxy[keep])
        hit = iou.max(axis=1) >= 0.5
        best = iou.argmax(axis=1)
        right += int((p.class_id[hit] == g.boxes.class_id[keep][best[hit]]).sum())
        total += int(hit.sum())
    return right / max(total, 1)


def refiner_report(
    model_dir: Path | None, rendered: dict[str, list[tuple[np.ndarray, Any]]], threads: int, refiner_dir: Path | None = None
) -> dict[str, Any]:
    """Before/after the person refiner, one run: RinkNet alone vs RinkNet + refiner (decoding
    variants), mAP per mode and class, class accuracy, and the refiner's added cost per frame."""
    from tasks.detection.refine import RefineConfig, Refiner, apply_refinement

    base = RinkNetDetector(model_dir, num_threads=threads, decode=DecodeConfig(person_threshold=0.05), refine=False)
    ref = Refiner(refiner_dir, num_threads=threads)
    variants: dict[str, RefineConfig | None] = {
        "rinknet": None,
        "refined": ref.config,
        "refined_no_box": RefineConfig(det_power=ref.config.det_power, refine_boxes=False),
        **{f"refined_detpow{p:g}": RefineConfig(det_power=p) for p in (0.0, 0.25, 0.5, 1.0) if p != ref.config.det_power},
    }
    out: dict[str, Any] = {"variants": {k: (None if v is None else str(v)) for k, v in variants.items()}, "by_mode": {}}
    per_variant_all: dict[str, list[Detections]] = {k: [] for k in variants}
    all_gts: list[GroundTruthBoxes] = []
    for mode, frames in rendered.items():
        imgs = [f for f, _ in frames]
        gts = truths_of(frames)
        all_gts += gts
        dets = base.detect(imgs)
        crops = [ref.crops(f, d) for f, d in zip(imgs, dets, strict=True)]
        prob, delta = ref.predict(np.concatenate(crops))
        ends = np.cumsum([len(c) for c in crops])
        starts = ends - np.array([len(c) for c in crops])
        res: dict[str, Any] = {}
        for name, cfg in variants.items():
            preds = dets if cfg is None else [
                apply_refinement(d, prob[s:e], delta[s:e], (f.shape[1], f.shape[0]), cfg)
                for f, d, s, e in zip(imgs, dets, starts, ends, strict=True)
            ]
            per_variant_all[name] += preds
            res[name] = {"boxes": evaluate_boxes(preds, gts), "class_acc": class_accuracy(preds, gts)}
        out["by_mode"][mode] = res
    out["all"] = {
        name: {"boxes": evaluate_boxes(preds, all_gts), "class_acc": class_accuracy(preds, all_gts),
               "any_class": evaluate_boxes(preds, all_gts, class_agnostic=True)["all"]}
        for name, preds in per_variant_all.items()
    }
    # speed, side by side in one run: RinkNet detect_all vs the refiner on its boxes (720p)
    imgs = [f for frames in rendered.values() for f, _ in frames][:: max(1, sum(map(len, rendered.values())) // 24)][:24]
    det_default = RinkNetDetector(model_dir, num_threads=threads, refine=False)
    det_default.detect_all([f.copy() for f in imgs[:4]])
    t = time.perf_counter()
    d_imgs = det_default.detect_all([f.copy() for f in imgs])[0]
    t_det = (time.perf_counter() - t) / len(imgs)
    ref.refine(imgs[:4], d_imgs[:4])
    t = time.perf_counter()
    ref.refine(imgs, d_imgs)
    t_ref = (time.perf_counter() - t) / len(imgs)
    t = time.perf_counter()
    n_crops = 0
    for f, d in zip(imgs, d_imgs, strict=True):
        n_crops += len(ref.crops(f, d))
    t_crop = (time.perf_counter() - t) / len(imgs)
    out["speed"] = {"frames": len(imgs), "boxes_per_frame": n_crops / len(imgs), "rinknet_ms_per_frame": 1000 * t_det,
                    "refiner_ms_per_frame": 1000 * t_ref, "refiner_crop_ms_per_frame": 1000 * t_crop,
                    "refiner_share_of_rinknet": t_ref / t_det}
    return out


def print_refiner_report(r: dict[str, Any]) -> None:
    names = list(r["all"])
    print("| mode | variant | mAP@0.5 | mAP@0.5:0.95 | P | R | class acc (matched, score ≥ 0.3) |")
    print("|---|---|---|---|---|---|---|")
    for mode, res in [*r["by_mode"].items(), ("all", r["all"])]:
        for n in names:
            b = res[n]["boxes"]["all"]
            print(f"| {mode} | {n} | {b['map50']:.3f} | {b['map50_95']:.3f} | {b['precision']:.3f} | {b['recall']:.3f} | {res[n]['class_acc']:.3f} |")
    print("\n| class (all modes) | n | " + " | ".join(f"{n} AP@0.5 / AP@.5:.95" for n in names[:2]) + " |")
    print("|---|---|---|---|")
    for cls in PERSON_CLASSES:
        cells = []
        for n in names[:2]:
            m = r["all"][n]["boxes"].get(cls, {"map50": float("nan"), "map50_95": float("nan"), "n_true": 0})
            cells.append(f"{m['map50']:.3f} / {m['map50_95']:.3f}")
        print(f"| {cls} | {r['all'][names[0]]['boxes'].get(cls, {}).get('n_true', 0)} | " + " | ".join(cells) + " |")
    print("\nany class mAP@0.5: " + ", ".join(f"{n} {r['all'][n]['any_class']['map50']:.3f}" for n in names))
    sp = r["speed"]
    print(f"\nspeed ({sp['frames']} frames 1280×720, {sp['boxes_per_frame']:.1f} boxes/frame at the default 0.3 threshold): "
          f"RinkNet {sp['rinknet_ms_per_frame']:.1f} ms/frame, refiner +{sp['refiner_ms_per_frame']:.1f} ms/frame "
          f"(of which crops {sp['refiner_crop_ms_per_frame']:.1f} ms) = {sp['refiner_share_of_rinknet']:.2f}× RinkNet")


def landmark_variants(points_dir: Path | None = None, which: str = "all") -> dict[str, dict[str, Any]]:
    """Landmark decoders compared side by side (keyword arguments of RinkNetDetector).

    ``which``: ``all`` (every decoder), ``points`` (the geometry pass without / with the landmark
    point refiner and its decoding variants), ``final`` (before, the previous default, the
    point refiner)."""
    from tasks.detection.landmark_point import (
        LANDMARK_POINT_MANIFEST,
        LandmarkPointDecodeConfig,
        load_point_manifest,
    )
    from tasks.detection.landmark_refine import LandmarkRefineConfig
    from tasks.homography.measure import MeasureConfig

    pdir = points_dir
    has_points = (pdir or Path(__file__).resolve().parents[1] / "models").joinpath(LANDMARK_POINT_MANIFEST).is_file()
    points: dict[str, dict[str, Any]] = {}
    if has_points:
        base = LandmarkPointDecodeConfig(**load_point_manifest(pdir).get("decode", {}))
        lp = {"decode": DecodeConfig(), "landmark_points": True, "landmark_points_dir": pdir}
        off = {"decode": DecodeConfig(), "landmark_points": False}

        def refined(configs: dict[str, Any]) -> dict[str, dict[str, Any]]:
            """The point refiner with each decode config, named after it."""
            return {f"geometry pass + point refiner, {k}": {**lp, "landmark_points_config": v} for k, v in configs.items()}

        points = {
            "geometry pass + point refiner": lp,
            "geometry pass + point refiner, union merge": {**lp, "landmark_points_config": replace(base, merge="union")},
            **{f"geometry pass + point refiner, threshold {t}": {**lp, "landmark_points_config": replace(base, threshold=t)}
               for t in (0.1, 0.15, 0.2, 0.25, 0.3, 0.4) if t != base.threshold},
            **{f"geometry pass + point refiner, cover {c:g} px": {**lp, "landmark_points_config": replace(base, cover_px=c)}
               for c in (16.0, 24.0) if c != base.cover_px},
            **{f"geometry pass + point refiner, candidates ≥ {c}": {
                **lp, "landmark_points_config": replace(base, candidate_threshold=c)} for c in (0.1, 0.3) if c != base.candidate_threshold},
            "geometry pass + point refiner, no located candidates": {**lp, "landmark_points_config": replace(base, use_located=False)},
            "point refiner without geometry pass": {**lp, "landmark_refine": False},
        }
        # round 5: decode-time options (per-group thresholds, corroborated weak peaks, fallback merge)
        cp = (("circle_point", 0.2),)
        decode = {
            "point refiner, circle_point threshold 0.2": replace(base, group_threshold=cp),
            "point refiner, circle_point threshold 0.15": replace(base, group_threshold=(("circle_point", 0.15),)),
            "point refiner, corroborated ≥ 0.1 by located within 3 px": replace(base, corroborated_threshold=0.1),
            "point refiner, corroborated ≥ 0.1 by located within 6 px": replace(
                base, corroborated_threshold=0.1, corroborate_px=6.0),
            "point refiner, corroborated ≥ 0.15 by RinkNet within 3 px": replace(
                base, corroborated_threshold=0.15, corroborate="first"),
            "point refiner, corroborated ≥ 0.1 by both within 3 px": replace(
                base, corroborated_threshold=0.1, corroborate="both"),
            "point refiner, fallback merge 16 px": replace(base, merge="fallback"),
            "point refiner, fallback merge 8 px": replace(base, merge="fallback", fallback_px=8.0),
            "point refiner, circle 0.2 + corroborated ≥ 0.1 by both": replace(
                base, group_threshold=cp, corroborated_threshold=0.1, corroborate="both"),
            **{f"point refiner, corroborated ≥ {t} by {w} within {d:g} px": replace(
                base, corroborated_threshold=t, corroborate=w, corroborate_px=d)
               for t, w, d in ((0.05, "both", 3.0), (0.1, "both", 2.0), (0.1, "both", 5.0), (0.15, "both", 3.0),
                               (0.1, "first", 3.0), (0.05, "first", 2.0))},
            **{f"point refiner, threshold {t} + corroborated ≥ 0.1 by both within {d:g} px": replace(
                base, threshold=t, corroborated_threshold=0.1, corroborate="both", corroborate_px=d)
               for t, d in ((0.35, 3.0), (0.4, 3.0), (0.5, 3.0), (0.4, 5.0), (0.35, 4.0), (0.35, 5.0), (0.33, 3.0))},
            "point refiner, threshold 0.35 + corroborated ≥ 0.05 by both within 3 px": replace(
                base, threshold=0.35, corroborated_threshold=0.05, corroborate="both"),
            "point refiner, corroborated ≥ 0.1 by both within 3 px + fallback merge 8 px": replace(
                base, corroborated_threshold=0.1, corroborate="both", merge="fallback", fallback_px=8.0),
            "point refiner, corroborated ≥ 0.1 by both within 3 px + circle_point 0.25": replace(
                base, corroborated_threshold=0.1, corroborate="both", group_threshold=(("circle_point", 0.25),)),
        }
        points.update({f"geometry pass + {k}": {**lp, "landmark_points_config": v} for k, v in decode.items()})
    if which == "r6":
        # round 6: the candidates kept from the decode variants, alone and with more crops (candidates ≥ 0.1)
        corr = replace(base, corroborated_threshold=0.1, corroborate="both")
        r6 = {
            "A: corroborated ≥ 0.1 by both within 3 px": corr,
            "C: threshold 0.35 + corroborated ≥ 0.1 by both within 4 px": replace(corr, threshold=0.35, corroborate_px=4.0),
            "threshold 0.35 + corroborated ≥ 0.1 by both within 5 px": replace(corr, threshold=0.35, corroborate_px=5.0),
        }
        for k, v in list(r6.items()):
            r6[k + ", candidates ≥ 0.1"] = replace(v, candidate_threshold=0.1)
        r6["candidates ≥ 0.1"] = replace(base, candidate_threshold=0.1)
        return {"subpixel + geometry pass (previous default)": off,
                "geometry pass + point refiner": points["geometry pass + point refiner"], **refined(r6)}
    if which == "r7":
        # round 7: weak refiner peaks kept where a camera fitted to the frame's points projects a
        # landmark of their group (LandmarkPointDecodeConfig.geometry_threshold), and variants
        g = replace(base, geometry_threshold=0.1)
        r7 = {
            "geometry ≥ 0.1 within 2 px": g,
            "geometry ≥ 0.1 within 1.5 px": replace(g, geometry_px=1.5),
            "geometry ≥ 0.1 within 3 px": replace(g, geometry_px=3.0),
            "geometry ≥ 0.05 within 2 px": replace(g, geometry_threshold=0.05),
            "geometry ≥ 0.15 within 2 px": replace(g, geometry_threshold=0.15),
            "geometry ≥ 0.1 within 2 px, ≥ 4 inliers": replace(g, geometry_min_inliers=4),
            "geometry ≥ 0.1 within 2 px, ≥ 10 inliers": replace(g, geometry_min_inliers=10),
            "geometry ≥ 0.1 within 2 px, drop > 8 px": replace(g, geometry_drop_px=8.0),
            "geometry ≥ 0.1 within 2 px, drop > 4 px": replace(g, geometry_drop_px=4.0),
            "geometry ≥ 0.1 within 2 px, threshold 0.4": replace(g, threshold=0.4),
            "geometry ≥ 0.1 within 2 px, candidates ≥ 0.1": replace(g, candidate_threshold=0.1),
            "geometry ≥ 0.1 within 2 px, cold start": replace(g, geometry_cold_start=True),
            "geometry ≥ 0.1 within 2 px, cold start, ≥ 5 inliers": replace(g, geometry_cold_start=True, geometry_min_inliers=5),
            "geometry ≥ 0.1 within 2 px, cold start, drop > 4 px": replace(g, geometry_cold_start=True, geometry_drop_px=4.0),
            "geometry ≥ 0.1 within 2 px, cold start, drop > 6 px": replace(g, geometry_cold_start=True, geometry_drop_px=6.0),
            "geometry ≥ 0.1 within 2 px, cold start, drop > 4 px, candidates ≥ 0.1": replace(
                g, geometry_cold_start=True, geometry_drop_px=4.0, candidate_threshold=0.1),
            "geometry ≥ 0.1 within 2 px, cold start, drop > 4 px, threshold 0.2": replace(
                g, geometry_cold_start=True, geometry_drop_px=4.0, threshold=0.2),
        }
        return {"subpixel + geometry pass (previous default)": off,
                "geometry pass + point refiner": points["geometry pass + point refiner"], **refined(r7)}
    if which == "r7b":
        # round 7, second tuning round: the better r7 parts combined
        g = replace(base, geometry_threshold=0.1, geometry_px=3.0, geometry_cold_start=True)
        r7b = {
            "geometry ≥ 0.1 within 3 px, cold start": g,
            "geometry ≥ 0.05 within 3 px, cold start": replace(g, geometry_threshold=0.05),
            "geometry ≥ 0.1 within 4 px, cold start": replace(g, geometry_px=4.0),
            "geometry ≥ 0.1 within 3 px, cold start, candidates ≥ 0.1": replace(g, candidate_threshold=0.1),
            "geometry ≥ 0.1 within 3 px, cold start, drop > 12 px": replace(g, geometry_drop_px=12.0),
            "geometry ≥ 0.1 within 3 px, cold start, fit RMS ≤ 0.5 m": replace(g, geometry_max_rmse_m=0.5),
        }
        return {"geometry pass + point refiner": points["geometry pass + point refiner"], **refined(r7b)}
    if which == "r9":
        # round 9: the shipped refiner (models/) vs the one in --landmark-points-dir, each with its
        # manifest's decoding (the default detector: refiner + geometric check)
        shipped = LandmarkPointDecodeConfig(**load_point_manifest(None).get("decode", {}))
        return {
            "shipped refiner (models/), default decode": {"decode": DecodeConfig(), "landmark_points": True,
                                                          "landmark_points_config": shipped},
            f"refiner {pdir or 'models/'}, its decode": {**lp, "landmark_points_config": base},
        }
    if which == "final7":
        # round 7's held-out comparison: the default (refiner off), v3 as shipped in round 6, the choice
        g = replace(base, geometry_threshold=0.1, geometry_px=3.0, geometry_cold_start=True)
        return {
            "subpixel + geometry pass (previous default)": {"decode": DecodeConfig(), "landmark_points": False},
            "geometry pass + point refiner, round-6 decoding": {**lp, "landmark_points_config": replace(
                base, geometry_threshold=None, geometry_drop_px=None, geometry_cold_start=False)},
            "geometry pass + point refiner, geometry ≥ 0.1 within 3 px, cold start": {**lp, "landmark_points_config": g},
            "geometry pass + point refiner, geometry ≥ 0.1 within 3 px, cold start, drop > 12 px (not chosen)": {
                **lp, "landmark_points_config": replace(g, geometry_drop_px=12.0)},
        }
    if which == "decode":
        return {k: v for k, v in points.items() if k == "geometry pass + point refiner" or (k.startswith("geometry pass + point refiner, ")
                and k.split(", ", 1)[1].startswith(("circle", "corroborated", "fallback", "threshold 0.3",
                                                    "threshold 0.4 +", "threshold 0.5 +")))}
    if which == "points":
        return {"subpixel + geometry pass (previous default)": {"decode": DecodeConfig(), "landmark_points": False}, **points}
    if which == "final":
        return {
            "peak (before)": {"decode": DecodeConfig(landmark_subpixel=False), "landmark_refine": False, "landmark_points": False},
            "subpixel + geometry pass (previous default)": {"decode": DecodeConfig(), "landmark_points": False},
            **{k: v for k, v in points.items() if k in (
                "geometry pass + point refiner", "geometry pass + point refiner, threshold 0.2",
                "point refiner without geometry pass",
                "geometry pass + point refiner, corroborated ≥ 0.1 by both within 3 px",
                "geometry pass + point refiner, threshold 0.35 + corroborated ≥ 0.1 by both within 4 px")},
        }
    legacy: dict[str, dict[str, Any]] = {
        "peak (before)": {"decode": DecodeConfig(landmark_subpixel=False), "landmark_refine": False},
        "peak + 3x3 subpixel": {"decode": DecodeConfig(), "landmark_refine": False},
        "subpixel + geometry pass (default)": {"decode": DecodeConfig()},
        "subpixel + geometry pass, recovered position wins": {
            "decode": DecodeConfig(), "landmark_refine_config": LandmarkRefineConfig(prefer_first=False)},
        "subpixel + geometry pass, full cold-start search every frame": {
            "decode": DecodeConfig(), "landmark_refine_config": LandmarkRefineConfig(cold_start_every=1, measure=MeasureConfig())},
        "subpixel + geometry pass, drop unexplained": {
            "decode": DecodeConfig(), "landmark_refine_config": LandmarkRefineConfig(drop_unexplained_px=6.0)},
    }
    return {**{k: {"landmark_points": False, **v} for k, v in legacy.items()}, **points}


def landmark_report(
    model_dir: Path | None, rendered: dict[str, list[tuple[np.ndarray, Any]]], threads: int,
    points_dir: Path | None = None, which: str = "all",
) -> dict[str, Any]:
    """Landmark recall within 3 / 5 px, precision at 3 px, median error and ms/frame of
    ``detect_all`` per decoder variant and camera mode, one run (same frames, same model)."""
    from tasks.rink import LANDMARK_GROUPS

    out: dict[str, Any] = {}
    for name, kw in landmark_variants(points_dir, which).items():
        det = RinkNetDetector(model_dir, num_threads=threads, refine=False, **kw)
        det.detect_all([f.copy() for f, _ in next(iter(rendered.values()))[:2]])  # warm-up
        det.reset_landmark_prior()
        res: dict[str, Any] = {}
        all_p: list[Any] = []
        all_t: list[Any] = []
        for mode, frames in rendered.items():
            det.reset_landmark_prior()
            imgs = [f.copy() for f, _ in frames]  # fresh arrays: no memo hits
            t = time.perf_counter()
            lms = det.detect_all(imgs)[1]
            ms = 1000 * (time.perf_counter() - t) / len(imgs)
            truths = []
            for _, ft in frames:
                *_, pts, grp = truth_labels(ft, 1.0, 1.0)
                truths.append((pts, [LANDMARK_GROUPS[g] for g in grp]))
            all_p += lms
            all_t += truths
            res[mode] = {"3px": landmark_scores(lms, truths, 3.0), "5px": landmark_scores(lms, truths, 5.0), "ms_per_frame": ms}
        res["all"] = {"3px": landmark_scores(all_p, all_t, 3.0), "5px": landmark_scores(all_p, all_t, 5.0),
                      "ms_per_frame": float(np.mean([res[m]["ms_per_frame"] for m in rendered]))}
        out[name] = res
    return out


def print_landmark_report(r: dict[str, Any]) -> None:
    print("| mode | decoder | landmarks ≤3 px | ≤5 px | precision@3 px | median err px | p95 err px | ms/frame (detect_all) |")
    print("|---|---|---|---|---|---|---|---|")
    modes = list(next(iter(r.values())))
    for mode in modes:
        for name, res in r.items():
            a, b = res[mode]["3px"], res[mode]["5px"]
            print(f"| {mode} | {name} | {a['recall']:.3f} | {b['recall']:.3f} | {a['precision']:.3f} | "
                  f"{a['median_err_px']:.2f} | {a['p95_err_px']:.2f} | {res[mode]['ms_per_frame']:.1f} |")


# --- landmarks in video context (Round 8) ----------------------------------------------------

#: the detector run of the context benchmark: v3 + geometric check, weak peaks kept; its
#: records give the refiner-off points (the refiner's input), v3's (before the check) and the
#: check's (the output) from one run
CONTEXT_CHECK = {"geometry_threshold": 0.1, "geometry_px": 3.0, "geometry_cold_start": True, "weak_threshold": 0.05}
CONTEXT_DETECTORS = ("off", "v3", "check")


def context_collect(
    mode: str, clips: int, frames_per_clip: int, seed0: int, threads: int, model_dir: Path | None = None,
    points_dir: Path | None = None, n_context: int = 90, log: Any = None, keep_images: bool = False,
    decode_overrides: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Each eval clip of ``mode`` run as the pipeline runs a chunk: its first ``n_context``
    frames rendered in order, the detector's view for one video (``for_video()``) over them in
    batches of 4, and the inter-frame registration of ``localize_chunk`` (person boxes masked).
    Per clip: the landmarks of every frame by detector (``off`` / ``v3`` / ``check``, see
    :data:`CONTEXT_CHECK`), the refiner's weak peaks (≥ 0.05), the registrations, the truth at
    the sampled frames (the isolated benchmark's ``frames_per_clip`` frames of the clip) and, for
    the sanity check, the detector's output on each clip's first frame run alone. Also per frame
    the check's camera fit (``fit_H``) and, with ``keep_images`` (Round 10), the sampled frames
    as PNG bytes and their truth landmark names (post-hoc per-frame steps such as
    :func:`tasks.detection.circle_extremes.refine_circle_extremes`). ``decode_overrides`` (Round 11,
    ``--context-decode``): fields of the refiner's decoding set on top of the manifest's and
    :data:`CONTEXT_CHECK` (a candidate detector, e.g. ``temporal_camera``); the records then also
    hold the camera it carried (``carried_H``, ``carried_age``)."""
    from tasks.detection.landmark_point import LandmarkPointDecodeConfig, load_point_manifest
    from tasks.homography.interframe import InterframeTracker, static_mask
    from tasks.rink import LANDMARK_GROUPS
    from tasks.synth.clip import PreparedClip

    base = LandmarkPointDecodeConfig(**{**load_point_manifest(points_dir).get("decode", {}), **CONTEXT_CHECK,
                                        **(decode_overrides or {})})
    det0 = RinkNetDetector(model_dir, num_threads=threads, refine=False, decode=DecodeConfig(), landmark_points=True,
                           landmark_points_dir=points_dir, landmark_points_config=base)
    out = []
    for cfg in eval_configs(mode, clips, seed0):
        n = min(n_context, cfg.n_frames)
        sample = [int(k) for k in np.linspace(0, cfg.n_frames - 1, frames_per_clip).round().astype(int) if k < n]
        clip = PreparedClip(cfg)
        det = det0.for_video()
        tracker = InterframeTracker()
        rec: dict[str, Any] = {"seed": cfg.seed, "mode": mode, "sample": sample, "truth": {}, "inter": [],
                               **{k: [] for k in (*CONTEXT_DETECTORS, "weak", "fit_H", "carried_H", "carried_age")},
                               "cpu_detect_s": 0.0, "cpu_register_s": 0.0,
                               "images": {}, "truth_names": {}}
        prev_mask = None
        for b0 in range(0, n, det.batch_size):
            imgs = []
            for k in range(b0, min(n, b0 + det.batch_size)):
                img, ft = clip.render(k, cfg.jpeg_quality)
                imgs.append(img)
                if k in sample:
                    *_, pts, grp = truth_labels(ft, 1.0, 1.0)
                    rec["truth"][k] = (pts, [LANDMARK_GROUPS[g] for g in grp])
                    rec["truth_names"][k] = [str(x) for x in np.asarray(ft.lm_name)[np.asarray(ft.lm_visible, bool)]]
                    if keep_images:
                        rec["images"][k] = cv2.imencode(".png", img)[1].tobytes()
                if k == 0:  # sanity: the first frame alone, fresh state (nothing carried over)
                    rec["alone0"] = det0.for_video().detect_all([img.copy()])[1][0]
            t = time.process_time()
            persons, lms = det.detect_all(imgs)
            rec["cpu_detect_s"] += time.process_time() - t
            for r, lm in zip(det.last_refiner_records, lms, strict=True):
                rec["off"].append(r.first)
                rec["v3"].append(r.unchecked)
                rec["check"].append(lm)
                rec["weak"].append(r.weak)
                rec["fit_H"].append(getattr(r, "fit_H", None))
                rec["carried_H"].append(getattr(r, "carried_H", None))
                rec["carried_age"].append(getattr(r, "carried_age", 0))
            t = time.process_time()
            for img, d in zip(imgs, persons, strict=True):
                g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                rec["inter"].append(tracker.step(g, prev_mask, guess=rec["inter"][-1] if rec["inter"] else None))
                prev_mask = static_mask(g.shape[:2], d.xyxy)
            rec["cpu_register_s"] += time.process_time() - t
        rec["rink"] = cfg.rink
        rec["image_wh"] = (cfg.width, cfg.height)
        if log is not None:
            print(f"  context {mode} seed {cfg.seed}: {n} frames, detect {rec['cpu_detect_s']:.0f} s cpu", file=log, flush=True)
        out.append(rec)
    return out


def context_score(
    clips: list[dict[str, Any]], detector: str, after: Any = None, loc_cache: dict[Any, Any] | None = None,
) -> dict[str, Any]:
    """Landmark scores at the sampled frames of context clips (see :func:`context_collect`):
    ``detector``'s landmarks as they are (``after`` None), or after the step that follows
    ``localize_chunk`` (:func:`tasks.homography.landmarks_after.after_chunk` with config
    ``after``; the chunk measured with ``measure_chunk`` on the cached registrations, once per
    clip and detector when ``loc_cache`` is given — that measurement is the pipeline's
    ``localize_chunk``, not the step's cost). Returns per mode and ``all``: 3 / 5 px scores, the
    step's CPU ms per frame (without that first measurement)."""
    from tasks.detection.metrics import landmark_scores as scores
    from tasks.homography.chunk import measure_chunk
    from tasks.homography.landmarks_after import after_chunk

    by_mode: dict[str, tuple[list[Any], list[Any]]] = {}
    cpu = 0.0
    nfr = 0
    for c in clips:
        det_name, _, how = detector.partition("+")  # "check+shared_centre": localize_chunk(shared_centre=True)
        lms = c[det_name]
        if after is not None:
            key = (c["mode"], c["seed"], detector)
            loc = None if loc_cache is None else loc_cache.get(key)
            if loc is None:
                loc = measure_chunk(lms, c["inter"], c["rink"], image_wh=c["image_wh"], shared_centre=how == "shared_centre")
                if loc_cache is not None:
                    loc_cache[key] = loc
            t = time.process_time()
            lms, _ = after_chunk(lms, c["weak"], loc, c["image_wh"], c["rink"], after)
            cpu += time.process_time() - t
        nfr += len(lms)
        p, tr = by_mode.setdefault(c["mode"], ([], []))
        for k in c["sample"]:
            p.append(lms[k])
            tr.append(c["truth"][k])
    res: dict[str, Any] = {}
    allp: list[Any] = []
    allt: list[Any] = []
    for m, (p, tr) in by_mode.items():
        res[m] = {"3px": scores(p, tr, 3.0), "5px": scores(p, tr, 5.0)}
        allp += p
        allt += tr
    res["all"] = {"3px": scores(allp, allt, 3.0), "5px": scores(allp, allt, 5.0), "step_cpu_ms_per_frame": 1000 * cpu / max(nfr, 1)}
    return res


#: Round 10 candidates: the check's output with the faceoff-circle extremes measured on the arc
#: (:func:`tasks.detection.circle_extremes.refine_circle_extremes`), by name → config overrides;
#: since the manifest turns the step on (0.6.0), collect with ``--context-decode
#: circle_extremes=false`` so that ``check`` is the output before the step (as in Round 10)
EXTREME_VARIANTS: dict[str, dict[str, Any]] = {
    "extremes v2 (CircleExtremeConfig defaults: adds on circles >= 110 px)": {},
    "extremes v1 (adds on every circle)": {"add_min_radius_px": 0.0},
    "extremes, move only (add=False)": {"add": False},
    "extremes v2b (the step only on circles >= 110 px)": {"min_radius_px": 110.0},
    # Round 11 candidate: on circles >= add_min_radius_px (110 px) the side share 0.15 and moves up to 12 px
    "extremes r11 (large circles: min_side 0.15, max_move 12 px)": {"large_min_side": 0.15, "large_max_move_px": 12.0},
}
EXTREME_SUFFIXES = ("_inner", "_outer", "_centreward", "_endward")


def is_circle_extreme(name: str) -> bool:
    """Whether a landmark name is a faceoff-circle extreme (``circle_<x>_<y>_<which>``)."""
    return name.startswith("circle_") and name.endswith(EXTREME_SUFFIXES)


def extremes_points(clips: list[dict[str, Any]], overrides: dict[str, Any]) -> tuple[dict[tuple[int, int], Any], float]:
    """The ``check`` detector's points at the sampled frames of context clips (collected with
    ``--context-images``) after :func:`refine_circle_extremes` with the frame's own camera fit
    (the check's, ``fit_H``) and ``CircleExtremeConfig(**overrides)``: exactly what
    ``LandmarkPointDecodeConfig(circle_extremes=True)`` outputs, as the step is per frame and
    feeds nothing forward. Returns {(seed, frame): points} and the step's CPU ms per frame."""
    from tasks.detection.circle_extremes import CircleExtremeConfig, refine_circle_extremes

    cfg = CircleExtremeConfig(**overrides)
    out: dict[tuple[int, int], Any] = {}
    cpu, n = 0.0, 0
    for c in clips:
        if not c.get("images"):
            raise SystemExit(f"context clip {c['seed']} has no images: collect with --context-images")
        for k in c["sample"]:
            lm, H = c["check"][k], c["fit_H"][k]
            if H is not None:
                img = np.asarray(cv2.imdecode(np.frombuffer(c["images"][k], np.uint8), cv2.IMREAD_COLOR), np.uint8)
                t = time.process_time()
                lm = refine_circle_extremes(img, lm, H, c["rink"], cfg)
                cpu += time.process_time() - t
            n += 1
            out[(c["seed"], k)] = lm
    return out, 1000 * cpu / max(n, 1)


def extreme_hit_rates(clips: list[dict[str, Any]], points: dict[tuple[int, int], Any], tol_px: float = 3.0) -> dict[str, Any]:
    """≤ ``tol_px`` hit rate (the one-to-one matching of the landmark score) of the visible
    circle extremes at the sampled frames, by mode and extreme (``inner`` …), and of the other
    landmarks; ``points``: {(seed, frame): LandmarkDetections}."""
    from tasks.detection.metrics import match_landmarks

    acc: dict[str, dict[str, list[bool]]] = {}
    for c in clips:
        for k in c["sample"]:
            uv, g = c["truth"][k]
            err, _ = match_landmarks(points[(c["seed"], k)], uv, g, tol_px)
            for nm, e in zip(c["truth_names"][k], err, strict=True):
                key = next((x[1:] for x in EXTREME_SUFFIXES if is_circle_extreme(nm) and nm.endswith(x)), "other")
                acc.setdefault(c["mode"], {}).setdefault(key, []).append(bool(np.isfinite(e)))
    return {m: {k: {"n": len(v), "hit": float(np.mean(v))} for k, v in d.items()} for m, d in acc.items()}


def _mode_scores(clips: list[dict[str, Any]], pts: dict[tuple[int, int], Any]) -> dict[str, Any]:
    """≤3 / ≤5 px scores of points ``pts`` ((seed, frame) → points) at the sampled frames, per mode and ``all``."""
    from tasks.detection.metrics import landmark_scores as scores

    out: dict[str, Any] = {}
    for mode in (*MODES, "all"):
        cs = [c for c in clips if mode in ("all", c["mode"])]
        if cs:
            p = [pts[(c["seed"], k)] for c in cs for k in c["sample"]]
            t = [c["truth"][k] for c in cs for k in c["sample"]]
            out[mode] = {"3px": scores(p, t, 3.0), "5px": scores(p, t, 5.0)}
    return out


def context_extremes_report(clips: list[dict[str, Any]], variants: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Scores of the ``check`` detector and of each circle-extreme variant at the sampled frames:
    per mode and ``all``, ≤3 / ≤5 px and precision, plus hit rates by extreme name."""

    base = {(c["seed"], k): c["check"][k] for c in clips for k in c["sample"]}
    runs = {"check (default)": (base, 0.0)}
    for name, ov in variants.items():
        runs[name] = extremes_points(clips, ov)
    rep: dict[str, Any] = {}
    for name, (pts, ms) in runs.items():
        r: dict[str, Any] = {"step_cpu_ms_per_frame": ms, "by_name": extreme_hit_rates(clips, pts)}
        r.update(_mode_scores(clips, pts))
        rep[name] = r
    return rep


#: Round 12 candidates: after the 0.7.0 extremes step (r11 options), the hash-mark feet
#: (:func:`tasks.detection.hash_feet.refine_hash_feet`, frames with a fit) and the faceoff-spot
#: centres (:func:`tasks.detection.spot_centre.refine_spots`, every frame) measured on the paint;
#: name → {"extremes": CircleExtremeConfig overrides, "hash": HashFootConfig overrides or None,
#: "spot": SpotCentreConfig overrides or None}. Collect with ``--context-decode circle_extremes=false``.
R11_EXTREMES = {"large_min_side": 0.15, "large_max_move_px": 12.0}
R12_VARIANTS: dict[str, dict[str, Any]] = {
    "r11 (0.7.0 default)": {"extremes": R11_EXTREMES, "hash": None, "spot": None},
    "r12 spots (spot_centres)": {"extremes": R11_EXTREMES, "hash": None, "spot": {}},
    "r12 hash feet (hash_feet)": {"extremes": R11_EXTREMES, "hash": {}, "spot": None},
    "r12 both (hash_feet + spot_centres)": {"extremes": R11_EXTREMES, "hash": {}, "spot": {}},
    "r12 crease apexes (crease_apexes)": {"extremes": R11_EXTREMES, "hash": None, "spot": None, "crease": {}},
    "r12 all three (hash_feet + spot_centres + crease_apexes)": {"extremes": R11_EXTREMES, "hash": {}, "spot": {}, "crease": {}},
}


def r12_points(clips: list[dict[str, Any]], variant: dict[str, Any]) -> tuple[dict[tuple[int, int], Any], float]:
    """The ``check`` detector's points at the sampled frames after the extremes step and the
    Round-12 steps of ``variant`` (see :data:`R12_VARIANTS`), in the detector's order: extremes,
    hash feet, crease apexes (frames with a fit), spot centres (every frame). Like :func:`extremes_points`, the
    steps feed nothing forward, so this is what the decode options output. Returns
    {(seed, frame): points} and the Round-12 steps' CPU ms per frame (without the extremes)."""
    from tasks.detection.circle_extremes import CircleExtremeConfig, refine_circle_extremes
    from tasks.detection.crease_apex import CreaseApexConfig, refine_crease_apexes
    from tasks.detection.hash_feet import HashFootConfig, refine_hash_feet
    from tasks.detection.spot_centre import SpotCentreConfig, refine_spots

    ecfg = CircleExtremeConfig(**variant.get("extremes", {}))
    hcfg = None if variant.get("hash") is None else HashFootConfig(**variant["hash"])
    scfg = None if variant.get("spot") is None else SpotCentreConfig(**variant["spot"])
    ccfg = None if variant.get("crease") is None else CreaseApexConfig(**variant["crease"])
    lcfg = None
    if variant.get("local") is not None:  # Round 13 (R13_VARIANTS): camera-free extremes, last
        from tasks.detection.local_extremes import LocalExtremeConfig, refine_local_extremes

        lcfg = LocalExtremeConfig(**variant["local"])
    rcfg = None
    if variant.get("refit") is not None:  # Round 14 (R14_VARIANTS): extremes on a per-circle refit, last
        from tasks.detection.circle_refit import CircleRefitConfig, refine_refit_extremes

        rcfg = CircleRefitConfig(**variant["refit"])
    gcfg = None
    if variant.get("guide") is not None:  # Round 15 (R15_VARIANTS): no-fit frames guided by the chunk's nearest fit, last
        from tasks.detection.chunk_guide import ChunkGuideConfig, chunk_guides, refine_with_guide

        gcfg = ChunkGuideConfig(**variant["guide"])
        gdecode = r15_decode(variant)
    out: dict[tuple[int, int], Any] = {}
    cpu, n = 0.0, 0
    for c in clips:
        if not c.get("images"):
            raise SystemExit(f"context clip {c['seed']} has no images: collect with --context-images")
        guides = None
        if gcfg is not None:
            t = time.process_time()
            # the mosaic option's points: the detector's output of every frame (the cache's check points)
            guides = chunk_guides(c["check"], c["fit_H"], c["inter"], tuple(c["image_wh"]), c["rink"], gcfg)
            cpu += (time.process_time() - t) * len(c["sample"]) / max(len(c["fit_H"]), 1)  # its share at the sampled frames
        for k in c["sample"]:
            lm, H = c["check"][k], c["fit_H"][k]
            img = np.asarray(cv2.imdecode(np.frombuffer(c["images"][k], np.uint8), cv2.IMREAD_COLOR), np.uint8)
            if H is not None:
                lm = refine_circle_extremes(img, lm, H, c["rink"], ecfg)
            t = time.process_time()
            if hcfg is not None and H is not None:
                lm = refine_hash_feet(img, lm, H, c["rink"], hcfg)
            if ccfg is not None and H is not None:
                lm = refine_crease_apexes(img, lm, H, c["rink"], ccfg)
            if scfg is not None:
                lm = refine_spots(img, lm, H, c["rink"], scfg)
            if lcfg is not None:
                lm = refine_local_extremes(img, lm, H, c["rink"], lcfg)
            if rcfg is not None and H is not None:
                lm = refine_refit_extremes(img, lm, H, c["rink"], rcfg)
            if gcfg is not None and guides is not None and H is None and guides[k][0] is not None:
                lm = refine_with_guide(img, lm, c["weak"][k], guides[k][0], c["rink"], gdecode, gcfg)
            cpu += time.process_time() - t
            n += 1
            out[(c["seed"], k)] = lm
    return out, 1000 * cpu / max(n, 1)


#: Round 13 candidates: the 0.8.0 default (r11 extremes + spot centres) and the same plus the
#: camera-free extremes (:func:`tasks.detection.local_extremes.refine_local_extremes`, last), in
#: frames with no fit (the module default) and in every frame (``only_no_fit`` false, the Round-13
#: candidate); "local": LocalExtremeConfig overrides. Collect with ``--context-decode circle_extremes=false``.
R13_VARIANTS: dict[str, dict[str, Any]] = {
    "0.8.0 default (r11 + spot_centres)": {"extremes": R11_EXTREMES, "hash": None, "spot": {}},
    "r13 local extremes, no-fit frames (local_extremes)": {"extremes": R11_EXTREMES, "hash": None, "spot": {}, "local": {}},
    "r13 local extremes, all frames (candidate: + only_no_fit false)": {
        "extremes": R11_EXTREMES, "hash": None, "spot": {}, "local": {"only_no_fit": False}},
    # lead, session 12: the two decode steps chosen separately on the fresh sets, and both together
    "r12 all three (hash_feet + spot_centres + crease_apexes)": {
        "extremes": R11_EXTREMES, "hash": {}, "spot": {}, "crease": {}},
    "0.9.0 default (all three + local extremes, all frames)": {
        "extremes": R11_EXTREMES, "hash": {}, "spot": {}, "crease": {}, "local": {"only_no_fit": False}},
}


#: Round 14 candidates: the 0.9.0 default (first), and the same plus the circle extremes measured
#: on a refit of the frame's camera to the large circles' measured arcs, hash-foot peaks and spot
#: centres (:func:`tasks.detection.circle_refit.refine_refit_extremes`, last, frames with a fit);
#: "refit": CircleRefitConfig overrides (its defaults are the candidate). Collect with every paint step off,
#: ``--context-decode circle_extremes=false hash_feet=false crease_apexes=false spot_centres=false local_extremes=false``,
#: so that both rows apply them post hoc in the detector's order.
R09_DEFAULT: dict[str, Any] = {"extremes": R11_EXTREMES, "hash": {}, "spot": {}, "crease": {}, "local": {"only_no_fit": False}}
R14_VARIANTS: dict[str, dict[str, Any]] = {
    "0.9.0 default": R09_DEFAULT,
    "r14 circle refit (candidate: + circle_refit)": {**R09_DEFAULT, "refit": {}},
}


def r15_decode(variant: dict[str, Any]) -> Any:
    """The refiner decoding whose paint steps a Round-15 variant applies (its "extremes", "hash",
    "crease", "spot", "local" and "refit" keys), for :func:`tasks.detection.chunk_guide.refine_with_guide`."""
    from tasks.detection.landmark_point import LandmarkPointDecodeConfig

    def opts(key: str) -> tuple[tuple[str, Any], ...]:
        return tuple(sorted((variant.get(key) or {}).items()))

    return LandmarkPointDecodeConfig(
        circle_extremes=True, circle_extremes_options=opts("extremes"),
        hash_feet=variant.get("hash") is not None, hash_feet_options=opts("hash"),
        crease_apexes=variant.get("crease") is not None, crease_apex_options=opts("crease"),
        spot_centres=variant.get("spot") is not None, spot_centre_options=opts("spot"),
        local_extremes=variant.get("local") is not None, local_extremes_options=opts("local"),
        circle_refit=variant.get("refit") is not None, circle_refit_options=opts("refit"))


#: Round 15 candidates: the 0.9.0 default (first), and the same plus the chunk guide
#: (:mod:`tasks.detection.chunk_guide`): in frames where the check has no fit, the nearest fit of
#: the chunk carried through the cached registrations (``inter``) guides the add rule for weak
#: peaks and the paint steps, then the arc refit; "guide": ChunkGuideConfig overrides (its
#: defaults are the candidate). Collect like Round 14 (every paint step off).
R15_VARIANTS: dict[str, dict[str, Any]] = {
    "0.9.0 default": R09_DEFAULT,
    "r15 chunk guide, both ways (candidate: chunk_guide defaults)": {**R09_DEFAULT, "guide": {}},
    "r15 chunk guide, forward only (causal)": {**R09_DEFAULT, "guide": {"both_ways": False}},
    "r15 chunk guide, both ways, no arc refit": {**R09_DEFAULT, "guide": {"circle_refit": False}},
    "r15 chunk guide + mosaic cold start (mosaic true)": {**R09_DEFAULT, "guide": {"mosaic": True}},
}


def print_r13_report(rep: dict[str, Any]) -> None:
    print("| mode | variant | ≤3 px | ≤5 px | precision@3 px | circle extremes ≤3 px | spots ≤3 px | step ms/frame |")
    print("|---|---|---|---|---|---|---|---|")
    for mode in (*MODES, "all"):
        for name, r in rep.items():
            if mode not in r:
                continue
            a, b = r[mode]["3px"], r[mode]["5px"]
            byn = {k: v for k, v in r["by_name"].get(mode, {}).items() if k != "other"}
            n_ex = sum(v["n"] for v in byn.values())
            ex = f"{sum(v['n'] * v['hit'] for v in byn.values()) / n_ex:.3f} ({n_ex})" if n_ex and mode != "all" else ""
            bk = r["by_kind"].get(mode, {})
            sp = f"{bk['spot'][1] / bk['spot'][0]:.3f} ({bk['spot'][0]})" if "spot" in bk and mode != "all" else ""
            ms = f"{r['step_cpu_ms_per_frame']:.1f}" if mode == "all" else ""
            print(f"| {mode} | {name} | {a['recall']:.3f} | {b['recall']:.3f} | {a['precision']:.3f} | {ex} | {sp} | {ms} |")


def context_r12_report(clips: list[dict[str, Any]], variants: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """:func:`context_extremes_report` for the Round-12 variants (plus hit rates of hash feet and
    spots by mode)."""
    from tasks.detection.metrics import match_landmarks

    base = {(c["seed"], k): c["check"][k] for c in clips for k in c["sample"]}
    runs = {"check (no step)": (base, 0.0)}
    for name, v in variants.items():
        runs[name] = r12_points(clips, v)
    rep: dict[str, Any] = {}
    for name, (pts, ms) in runs.items():
        r: dict[str, Any] = {"step_cpu_ms_per_frame": ms, "by_name": extreme_hit_rates(clips, pts), "by_kind": {}}
        for c in clips:
            for k in c["sample"]:
                uv, g = c["truth"][k]
                err, _ = match_landmarks(pts[(c["seed"], k)], uv, g, 3.0)
                for nm, e in zip(c["truth_names"][k], err, strict=True):
                    kind = "hash" if nm.startswith("hash_") else "spot" if nm.startswith("faceoff_") else None
                    if kind:
                        d = r["by_kind"].setdefault(c["mode"], {}).setdefault(kind, [0, 0])
                        d[0] += 1
                        d[1] += int(np.isfinite(e))
        r.update(_mode_scores(clips, pts))
        rep[name] = r
    return rep


def print_r12_report(rep: dict[str, Any]) -> None:
    print("| mode | variant | ≤3 px | ≤5 px | precision@3 px | hash feet ≤3 px | spots ≤3 px | step ms/frame |")
    print("|---|---|---|---|---|---|---|---|")
    for mode in (*MODES, "all"):
        for name, r in rep.items():
            if mode not in r:
                continue
            a, b = r[mode]["3px"], r[mode]["5px"]
            bk = r["by_kind"].get(mode, {})
            hk = " | ".join(f"{bk[x][1] / bk[x][0]:.3f} ({bk[x][0]})" if x in bk else "-" for x in ("hash", "spot")) \
                if mode != "all" else " | "
            ms = f"{r['step_cpu_ms_per_frame']:.1f}" if mode == "all" else ""
            print(f"| {mode} | {name} | {a['recall']:.3f} | {b['recall']:.3f} | {a['precision']:.3f} | {hk} | {ms} |")


def print_extremes_report(rep: dict[str, Any]) -> None:
    print("| mode | variant | ≤3 px | ≤5 px | precision@3 px | extremes ≤3 px (inner / outer / centreward / endward) | step ms/frame |")
    print("|---|---|---|---|---|---|---|")
    for mode in (*MODES, "all"):
        for name, r in rep.items():
            if mode not in r:
                continue
            a, b = r[mode]["3px"], r[mode]["5px"]
            if mode == "all":
                ex, ms = "", f"{r['step_cpu_ms_per_frame']:.1f}"
            else:
                bn = r["by_name"].get(mode, {})
                ex = " / ".join(f"{bn[w]['hit']:.3f} ({bn[w]['n']})" if w in bn else "-" for w in ("inner", "outer", "centreward", "endward"))
                ms = ""
            print(f"| {mode} | {name} | {a['recall']:.3f} | {b['recall']:.3f} | {a['precision']:.3f} | {ex} | {ms} |")


def context_sanity(clips: list[dict[str, Any]]) -> dict[str, Any]:
    """Frame 0 of each clip (nothing carried over): the context run's check-detector output vs
    the same frame run alone, scored the same way, and the largest point difference."""
    from tasks.detection.metrics import landmark_scores as scores

    a = [c["check"][0] for c in clips if 0 in c["sample"]]
    b = [c["alone0"] for c in clips if 0 in c["sample"]]
    t = [c["truth"][0] for c in clips if 0 in c["sample"]]
    same = all(len(x) == len(y) and (len(x) == 0 or float(np.abs(np.sort(x.uv, axis=0) - np.sort(y.uv, axis=0)).max()) < 1e-3)
               for x, y in zip(a, b, strict=True))
    return {"frames": len(a), "context_3px": scores(a, t, 3.0), "alone_3px": scores(b, t, 3.0), "identical_points": same}


def context_variants(which: str) -> dict[str, tuple[str, Any]]:
    """Named (detector, after-step config) pairs of the context benchmark."""
    from tasks.homography.landmarks_after import AfterLocalisationConfig as A

    base = {f"{d} (no step)": (d, None) for d in CONTEXT_DETECTORS}
    if which == "tune":
        v = {
            "v3 + step": ("v3", A()),
            "check + step": ("check", A()),
            "check + step ≥ 0.05": ("check", A(min_score=0.05)),
            "check + step ≥ 0.15": ("check", A(min_score=0.15)),
            "check + step 2 px": ("check", A(px=2.0)),
            "check + step 4 px": ("check", A(px=4.0)),
            "check + step, carried only ≤ 30": ("check", A(max_carry_age=30)),
            "check + step, measured ≥ 6 inliers": ("check", A(min_inliers=6)),
            "check + step, no carried": ("check", A(use_carried=False)),
            "check + step, refit": ("check", A(refit=True)),
            "check + step, drop > 8 px": ("check", A(drop_px=8.0)),
            "check + step, drop > 5 px": ("check", A(drop_px=5.0)),
        }
        return {**base, **v}
    if which == "final":
        # Round 8's held-out comparison: the three detectors as they are, and the chosen step
        return {**base, "check + step (chosen: AfterLocalisationConfig defaults)": ("check", A()),
                "v3 + step (chosen step without the check)": ("v3", A())}
    return base


def context_main(args: Any) -> None:
    """``--context``: collect (or load) the context runs, score the variants, print a table."""
    key = f"{args.clips_per_mode}x{args.frames_per_clip}@{args.seed0}/{args.context}"
    decode_overrides = parse_decode(args.context_decode)
    if decode_overrides:
        key += "/" + json.dumps(decode_overrides, sort_keys=True)
    modes = tuple(args.context_modes or MODES)
    stored: dict[str, Any] = {}
    if args.context_cache and args.context_cache.is_file():
        with open(args.context_cache, "rb") as fh:
            stored = pickle.load(fh)
        if stored.get("key") != key:
            raise SystemExit(f"{args.context_cache} holds {stored.get('key')}, not {key}")
    clips: dict[str, list[dict[str, Any]]] = stored.get("clips", {})
    for mode in modes:
        if mode in clips:
            continue
        t = time.perf_counter()
        clips[mode] = context_collect(mode, args.clips_per_mode, args.frames_per_clip, args.seed0, args.threads,
                                      args.model_dir, args.landmark_points_dir, args.context, log=sys.stderr,
                                      keep_images=args.context_images, decode_overrides=decode_overrides)
        print(f"{mode}: {len(clips[mode])} clips in {time.perf_counter() - t:.0f}s", file=sys.stderr)
        if args.context_cache:
            args.context_cache.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.context_cache.with_name(args.context_cache.name + f".{os.getpid()}.partial")
            with open(tmp, "wb") as fh:
                pickle.dump({"key": key, "clips": clips}, fh)
            tmp.replace(args.context_cache)
    every = [c for m in MODES if m in modes and m in clips for c in clips[m]]
    if args.context_collect_only:
        return
    nfr = sum(len(c["off"]) for c in every)
    report: dict[str, Any] = {
        "sanity_frame0": context_sanity(every),
        "cpu_ms_per_frame": {"detect_check": 1000 * sum(c["cpu_detect_s"] for c in every) / nfr,
                             "register": 1000 * sum(c["cpu_register_s"] for c in every) / nfr},
        "variants": {},
    }
    rounds = {"r12": (R12_VARIANTS, print_r12_report), "r13": (R13_VARIANTS, print_r13_report),
              "r14": (R14_VARIANTS, print_r13_report), "r15": (R15_VARIANTS, print_r13_report)}
    if args.context_variants in ("extremes", *rounds):
        if args.context_variants in rounds:
            variants, printer = rounds[args.context_variants]
            rep = context_r12_report(every, variants)
            printer(rep)
        else:
            rep = context_extremes_report(every, EXTREME_VARIANTS)
            print_extremes_report(rep)
        report["variants"] = rep
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(report, indent=2, default=str))
        return
    locs: dict[Any, Any] = {}
    for name, (d, after) in context_variants(args.context_variants).items():
        report["variants"][name] = {"detector": d, "after": None if after is None else str(after),
                                    **context_score(every, d, after, locs)}
    print("| mode | variant | ≤3 px | ≤5 px | precision@3 px | median px | p95 px | step ms/frame |")
    print("|---|---|---|---|---|---|---|---|")
    for mode in (*MODES, "all"):
        for name, r in report["variants"].items():
            if mode not in r:
                continue
            a, b = r[mode]["3px"], r[mode]["5px"]
            ms = r["all"]["step_cpu_ms_per_frame"] if mode == "all" else float("nan")
            print(f"| {mode} | {name} | {a['recall']:.3f} | {b['recall']:.3f} | {a['precision']:.3f} | "
                  f"{a['median_err_px']:.2f} | {a['p95_err_px']:.2f} | {ms:.1f} |")
    sn = report["sanity_frame0"]
    print(f"\nsanity (frame 0 of {sn['frames']} clips): context ≤3 px {sn['context_3px']['recall']:.3f}, "
          f"alone {sn['alone_3px']['recall']:.3f}, identical points: {sn['identical_points']}")
    print(f"cpu ms/frame: detector (v3 + check) {report['cpu_ms_per_frame']['detect_check']:.1f}, "
          f"registration {report['cpu_ms_per_frame']['register']:.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2, default=str))


def parse_decode(items: list[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` items (values JSON, else strings) → a dict (``--context-decode``)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--context-decode: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model-dir", type=Path, default=None)
    ap.add_argument("--clips-per-mode", type=int, default=4)
    ap.add_argument("--frames-per-clip", type=int, default=8)
    ap.add_argument("--speed-frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1, help="threads for the accuracy pass")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--frames-cache", type=Path, default=None, help="pickle of the rendered held-out frames (reused)")
    ap.add_argument("--render-only", action="store_true", help="only render (and cache) the held-out frames")
    ap.add_argument("--seed0", type=int, default=100_000, help="first clip seed (held-out: ≥ 100000; tuning: e.g. 900)")
    ap.add_argument("--refiner", action="store_true", help="before/after the person refiner (one run) instead")
    ap.add_argument("--refiner-dir", type=Path, default=None, help="refiner files (default: models/)")
    ap.add_argument("--landmarks", action="store_true", help="landmark decoders side by side (one run) instead")
    ap.add_argument("--landmark-points-dir", type=Path, default=None, help="landmark point refiner files (default: models/)")
    ap.add_argument("--landmark-variants", choices=("all", "points", "decode", "final", "r6", "r7", "r7b", "final7", "r9"), default="all",
                    help="which landmark decoders (--landmarks): all, the point refiner's variants, its round-5 decode options, "
                         "the final comparison, the round-6 candidates (r6), round 7's geometric check (r7, r7b) and its held-out comparison (final7), "
                         "the shipped refiner vs --landmark-points-dir's, both with their manifest's decoding (r9)")
    ap.add_argument("--context", type=int, default=0,
                    help="landmarks in video context (Round 8): run the first N frames of each eval clip in order "
                         "(90 = whole clip) as a pipeline chunk, score the sampled frames; 0: off")
    ap.add_argument("--context-cache", type=Path, default=None, help="pickle of the context runs (reused; --context)")
    ap.add_argument("--context-collect-only", action="store_true",
                    help="only run (and cache) the context clips; score nothing (held-out sets before their one look)")
    ap.add_argument("--context-images", action="store_true",
                    help="keep the sampled frames (PNG) in the context cache (Round 10: circle extremes scored post hoc)")
    ap.add_argument("--context-variants", choices=("base", "tune", "final", "extremes", "r12", "r13", "r14", "r15"), default="base",
                    help="detector / after-localisation step pairs scored (--context); extremes (Round 10): the default "
                         "detector (check) vs its circle extremes measured on the arc (needs --context-images caches); r12 (Round 12): "
                         "the 0.7.0 extremes plus hash feet / crease apexes / spot centres measured on the paint; r13 (Round 13): the "
                         "0.8.0 default vs the same plus the camera-free circle extremes (local_extremes); r14 (Round 14): "
                         "the 0.9.0 default vs the same plus the extremes on a refit of the camera to the circles' arcs "
                         "(circle_refit); r15 (Round 15): the 0.9.0 default vs the same plus the chunk guide in no-fit frames "
                         "(tasks/detection/chunk_guide.py: the chunk's nearest fit carried through the cached registrations)")
    ap.add_argument("--context-decode", nargs="+", default=None, metavar="KEY=VALUE",
                    help="Round 11: collect the context runs with these fields of the refiner's decoding on top of the "
                         "manifest's (JSON values), e.g. temporal_camera=true; the cache key records them. Score the "
                         "candidate's output as the 'check (no step)' row (--context-variants base)")
    ap.add_argument("--context-modes", nargs="+", choices=MODES, default=None,
                    help="Round 11: collect / score only these camera modes (tuning; default: all)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    if args.context:
        context_main(args)
        return
    # mAP is computed over all boxes above 0.05 (COCO practice); landmarks at the default 0.3
    det = None if args.render_only or args.refiner or args.landmarks else RinkNetDetector(
        args.model_dir, num_threads=args.threads, decode=DecodeConfig(person_threshold=0.05), refine=False
    )
    report: dict[str, Any] = {"by_mode": {}, "args": {k: str(v) for k, v in vars(args).items()}}
    all_frames: list[tuple[np.ndarray, Any]] = []
    rendered: dict[str, list[tuple[np.ndarray, Any]]] = {}
    key = f"{args.clips_per_mode}x{args.frames_per_clip}" + ("" if args.seed0 == 100_000 else f"@{args.seed0}")
    if args.frames_cache and args.frames_cache.is_file():
        with open(args.frames_cache, "rb") as fh:
            stored = pickle.load(fh)
        rendered = stored["frames"] if stored.get("key") == key else {}
    fresh = False  # the cache is written only when this run rendered something (and atomically)
    for mode in MODES:
        t = time.perf_counter()
        if mode not in rendered:
            rendered[mode] = render_eval(mode, args.clips_per_mode, args.frames_per_clip, args.seed0)
            fresh = True
        frames = rendered[mode]
        all_frames += frames
        if det is not None:
            report["by_mode"][mode] = accuracy(det, frames)
        print(f"{mode}: {len(frames)} frames in {time.perf_counter() - t:.0f}s", file=sys.stderr)
    if args.frames_cache and fresh:
        args.frames_cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.frames_cache.with_name(args.frames_cache.name + f".{os.getpid()}.partial")
        with open(tmp, "wb") as fh:
            pickle.dump({"key": key, "frames": rendered}, fh)
        tmp.replace(args.frames_cache)
    if args.landmarks:
        lr = landmark_report(args.model_dir, rendered, args.threads, args.landmark_points_dir, args.landmark_variants)
        print_landmark_report(lr)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(lr, indent=2))
        return
    if args.refiner:
        r = refiner_report(args.model_dir, rendered, args.threads, args.refiner_dir)
        print_refiner_report(r)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(r, indent=2))
        return
    if det is None:
        return
    report["all"] = accuracy(det, all_frames)
    if not args.skip_speed:
        report["speed_fps_1280x720"] = speed(args.model_dir, [f for f, _ in all_frames[:16]], args.speed_frames)
    print("| mode | frames | mAP@0.5 | mAP@0.5:0.95 | P | R | mAP@0.5 (any class) | landmarks ≤3 px | ≤5 px | lm precision@3 | median px |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in [*report["by_mode"].items(), ("all", report["all"])]:
        b, a, l3, l5 = r["boxes"]["all"], r["boxes_class_agnostic"], r["landmarks_3px"], r["landmarks_5px"]
        print(f"| {name} | {r['frames']} | {b['map50']:.3f} | {b['map50_95']:.3f} | {b['precision']:.3f} | {b['recall']:.3f} | "
              f"{a['map50']:.3f} | {l3['recall']:.3f} | {l5['recall']:.3f} | {l3['precision']:.3f} | {l3['median_err_px']:.2f} |")
    print("\n| class | n | AP@0.5 | AP@0.5:0.95 | P | R |\n|---|---|---|---|---|---|")
    for cls, m in report["all"]["boxes"].items():
        print(f"| {cls} | {m['n_true']} | {m['map50']:.3f} | {m['map50_95']:.3f} | {m['precision']:.3f} | {m['recall']:.3f} |")
    if "speed_fps_1280x720" in report:
        print("\n| backend | frames/s at 1280×720 |\n|---|---|")
        for k, v in report["speed_fps_1280x720"].items():
            print(f"| {k} | {v:.1f} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
