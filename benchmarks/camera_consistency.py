"""Does the camera-centre check flag wrong homographies? (Round 11, docs/benchmarks/homography.md)

On the clips prepared by ``benchmarks/localisation_symmetry.py`` (rendered once, landmark
detections cached under ``--cache``), runs the chunk stage's default localisation
(``localize_chunk`` + ``stabilize``) and, per usable frame:

* ``wrong``: the frame's median foot error (true skate pixels through the estimate against
  their true rink positions) exceeds ``--wrong-m`` (2 m);
* ``camera_dev_m``: :func:`tasks.homography.consistency.centre_deviation` of the frame's
  decomposed camera centre (reference: the measured frames of the clip, window ±300 frames);
* the distance of the decomposed centre from the oracle's true camera centre.

Reports, per camera mode, the deviation's quantiles on right and wrong frames, and for each
threshold how many wrong frames it flags and how many right frames it flags falsely. Then the
``reject`` arm: measured frames above the threshold are dropped before ``stabilize`` (they are
re-filled from their neighbours as if unmeasured), scored like the default.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/camera_consistency.py --modes zoom --seeds 1001 1002 1003 7001 7002 7003 1201 1202 1203 $(seq 1401 1440)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from benchmarks.localisation_symmetry import clip_inputs, frame_foot_medians, prepare  # noqa: E402
from tasks.homography import localize_chunk, stabilize  # noqa: E402
from tasks.homography.consistency import CentreCheckConfig, camera_centres, centre_deviation  # noqa: E402
from tasks.homography.stabilize import StabilizeConfig  # noqa: E402
from tasks.homography.types import FrameHomography  # noqa: E402

THRESHOLDS_M = (1.0, 2.0, 3.0, 5.0, 8.0)


def _localise(entry: dict[str, Any]) -> tuple[dict[str, Any], Any, Any]:
    ci = clip_inputs(entry)
    cfg = ci["cfg"]
    wh = (cfg.width, cfg.height)
    loc = localize_chunk(ci["grays"], entry["lms"], cfg.rink, image_wh=wh, masks=ci["masks"])
    return ci, loc, stabilize(loc.measured, loc.interframe, image_wh=wh)


def evaluate(entry: dict[str, Any], wrong_m: float, reject_m: list[float], cfg_check: CentreCheckConfig,
             before: dict[str, Any] | None = None) -> dict[str, Any]:
    """One clip; ``before``: a clip of the same camera (same seed, another mode) played just before
    it, whose measured frames join the reference (a broadcast that was wide before it zoomed in)."""
    ci, loc, series = _localise(entry)
    cfg = ci["cfg"]
    wh = (cfg.width, cfg.height)
    err = frame_foot_medians(series.H, series.usable, ci)
    C = camera_centres(series.H, wh)
    measured = series.status == "measured"
    if before is not None:
        _, _, s0 = _localise(before)
        C0 = camera_centres(s0.H, wh)
        n0 = len(C0)
        dev = centre_deviation(np.concatenate([C0, C]), np.concatenate([s0.status == "measured", measured]),
                               cfg_check)[n0:]
    else:
        dev = centre_deviation(C, measured, cfg_check)
    cam = ci["truth"].camera.sort_values("frame")
    C_true = cam[["cam_x_m", "cam_y_m", "cam_z_m"]].to_numpy(float)[: ci["n"]]
    out: dict[str, Any] = {
        "clip": cfg.clip_id, "mode": cfg.camera, "seed": cfg.seed,
        "err_m": err.tolist(), "dev_m": dev.tolist(), "status": series.status.tolist(),
        "centre_err_m": np.linalg.norm(C - C_true, axis=1).tolist(), "reject": {},
    }
    for t in reject_m:
        if before is None:  # the pipeline's own option, on this clip alone
            s2 = stabilize(loc.measured, loc.interframe, image_wh=wh,
                           config=StabilizeConfig(centre_max_dev_m=t, centre_window_frames=cfg_check.window_frames))
            nd = int(((series.status == "measured") & (s2.status != "measured")).sum())
        else:  # the reference includes the clip played before: drop here what the joint check flags
            drop = measured & (dev > t)
            meas = [FrameHomography.none(m.n_landmarks, f"camera centre {dev[i]:.1f} m from the window median")
                    if drop[i] else m for i, m in enumerate(loc.measured)]
            s2 = stabilize(meas, loc.interframe, image_wh=wh)
            nd = int(drop.sum())
        out["reject"][str(t)] = {"dropped": nd, "same": bool(np.array_equal(s2.H, series.H, equal_nan=True)),
                                 "err_m": frame_foot_medians(s2.H, s2.usable, ci).tolist()}
    return out


def _q(a: np.ndarray, qs: tuple[float, ...] = (0.5, 0.9, 0.99)) -> str:
    a = a[np.isfinite(a)]
    if not len(a):
        return "—"
    return " / ".join(f"{np.quantile(a, q):.2f}" for q in qs)


def report(rows: list[dict[str, Any]], wrong_m: float, reject_m: list[float]) -> None:
    for mode in sorted({r["mode"] for r in rows}):
        sel = [r for r in rows if r["mode"] == mode]
        err = np.concatenate([np.asarray(r["err_m"], float) for r in sel])
        dev = np.concatenate([np.asarray(r["dev_m"], float) for r in sel])
        cerr = np.concatenate([np.asarray(r["centre_err_m"], float) for r in sel])
        ok, bad = err <= wrong_m, err > wrong_m
        print(f"\n### {mode}: {len(sel)} clips, {int(np.isfinite(err).sum())} usable frames, {int(bad.sum())} wrong "
              f"(> {wrong_m} m) in {sum((np.asarray(r['err_m'], float) > wrong_m).any() for r in sel)} clips; "
              f"deviation unknown on {int((np.isfinite(err) & ~np.isfinite(dev)).sum())}")
        print("| frames | camera_dev_m q50 / q90 / q99 | centre error vs truth m q50 / q90 / q99 |")
        print("|---|---|---|")
        print(f"| right | {_q(dev[ok])} | {_q(cerr[ok])} |")
        print(f"| wrong | {_q(dev[bad])} | {_q(cerr[bad])} |")
        print("\n| threshold m | wrong frames flagged | right frames flagged | clips with a false flag |")
        print("|---|---|---|---|")
        for t in THRESHOLDS_M:
            fc = sum(bool(((np.asarray(r["dev_m"], float) > t) & (np.asarray(r["err_m"], float) <= wrong_m)).any()) for r in sel)
            print(f"| {t:g} | {int((dev[bad] > t).sum())} of {int(bad.sum())} | {int((dev[ok] > t).sum())} of {int(ok.sum())} "
                  f"| {fc} |")
        if reject_m:
            print("\n| arm | measured frames dropped | wrong frames | wrong clips | usable frames | foot median / p95 of all usable m "
                  "| clips changed |")
            print("|---|---|---|---|---|---|---|")
            print(f"| default | 0 | {int(bad.sum())} | {sum((np.asarray(r['err_m'], float) > wrong_m).any() for r in sel)} | "
                  f"{int(np.isfinite(err).sum())} | {np.nanmedian(err):.3f} / {np.nanquantile(err, 0.95):.3f} | — |")
            for t in reject_m:
                e2 = np.concatenate([np.asarray(r["reject"][str(t)]["err_m"], float) for r in sel])
                nd = sum(r["reject"][str(t)]["dropped"] for r in sel)
                wc = sum((np.asarray(r["reject"][str(t)]["err_m"], float) > wrong_m).any() for r in sel)
                ch = sum(not r["reject"][str(t)]["same"] for r in sel)
                print(f"| reject > {t:g} m | {nd} | {int((e2 > wrong_m).sum())} | {wc} | {int(np.isfinite(e2).sum())} | "
                      f"{np.nanmedian(e2):.3f} / {np.nanquantile(e2, 0.95):.3f} | {ch} of {len(sel)} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--modes", nargs="+", default=["zoom"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--wrong-m", type=float, default=2.0)
    ap.add_argument("--reject-m", type=float, nargs="*", default=[3.0])
    ap.add_argument("--window", type=int, default=CentreCheckConfig().window_frames)
    ap.add_argument("--cache", type=Path, default=ROOT / "data/bench/loc_r10/cache")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--from-json", type=Path, default=None, help="report a previous run's JSON")
    ap.add_argument("--before", default=None, choices=["fixed", "panning", "zoom"],
                    help="play the same seed's clip of this mode before each clip (its measured frames join the reference)")
    args = ap.parse_args(argv)
    if args.from_json:
        rows = json.loads(args.from_json.read_text())
        report(rows, args.wrong_m, [t for t in args.reject_m if str(t) in rows[0]["reject"]])
        return 0
    cv2.setNumThreads(1)
    check = CentreCheckConfig(window_frames=args.window)
    rows = []
    for mode in args.modes:
        for seed in args.seeds:
            e = prepare(mode, seed, args.frames, args.width, args.height, args.cache)
            b = prepare(args.before, seed, args.frames, args.width, args.height, args.cache) if args.before else None
            r = evaluate(e, args.wrong_m, args.reject_m, check, b)
            rows.append(r)
            err, dev = np.asarray(r["err_m"], float), np.asarray(r["dev_m"], float)
            print(json.dumps({"clip": r["clip"], "wrong": int((err > args.wrong_m).sum()),
                              "dev_q90": round(float(np.nanquantile(dev, 0.9)), 2) if np.isfinite(dev).any() else None,
                              "reject": {t: (v["dropped"], int((np.asarray(v["err_m"], float) > args.wrong_m).sum()))
                                         for t, v in r["reject"].items()}}), file=sys.stderr, flush=True)
            if args.json:
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps(rows, default=float))
    report(rows, args.wrong_m, args.reject_m)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
