"""Localisation benchmark (``benchmarks/homography.py``) with RinkNet's geometry-guided second
landmark pass switched on or off, so that both run on the same code, clips and seeds.

    .venv/bin/python benchmarks/landmark_homography.py --landmark-refine before --detector default --seeds 1001 1002 1003 --frames 150
    .venv/bin/python benchmarks/landmark_homography.py --landmark-refine off --detector default --seeds 1001 1002 1003 --frames 150
    .venv/bin/python benchmarks/landmark_homography.py --landmark-refine on --detector default --seeds 1001 1002 1003 --frames 150

``before``: the original peak decoder (no 3×3 sub-pixel mean, no second pass); ``off``: the
sub-pixel decoder without the second pass; ``on``: the default (both).
``--landmark-points on|off`` switches the landmark point refiner (tasks/detection/landmark_point.py)
on or off (default: the detector's default), e.g.

    .venv/bin/python benchmarks/landmark_homography.py --landmark-refine on --landmark-points off --detector default --seeds 1001 1002 1003 --frames 150

``--landmark-points-decode KEY=VALUE ...`` overrides fields of the refiner's decoding
(:class:`tasks.detection.landmark_point.LandmarkPointDecodeConfig`, on top of the manifest's
``decode``; values are JSON, else strings), e.g. ``--landmark-points-decode
corroborated_threshold=0.1 corroborate=both``.
``--loo-max-inliers N`` sets :func:`tasks.homography.localize_chunk`'s leave-one-out check
(frames with 4..N inliers; 0 = off). ``--shared-centre`` sets its experimental ``shared_centre``
(Round 9).

``--distinct-px R`` (Round 10) sets the chunk's ``MeasureConfig.min_distinct_px`` (inliers closer
than R px count once; default: ``CHUNK_MEASURE_CONFIG``'s 30; 0 = the behaviour before Round 10);
``--fixed-centre-above-focal-w F`` its opt-in ``fixed_centre_above_focal_w`` (Round 10);
``--aim-margin-m M|none`` the chunk prior's ``aim_margin_m`` (default 6; ``none`` = off). The
behaviour before Round 10: ``--distinct-px 0 --aim-margin-m none``.
Every run also prints **wrong frames**: frames with a homography whose median foot error exceeds
``--wrong-m`` (2 m), per mode and method, and the clips that have any.

``--landmark-after KEY=VALUE ...`` (Round 8) runs the step after localisation
(:mod:`tasks.homography.landmarks_after`, fields of ``AfterLocalisationConfig``; ``on`` for its
defaults) on each clip's ``localize_chunk`` result as the flows' chunk stage does; with
``refit=true`` the clip's homographies are those measured again with the added points.

Every other argument goes to ``benchmarks/homography.py`` unchanged.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import homography as bench  # noqa: E402

from tasks.detection.base import get_landmark_detector  # noqa: E402
from tasks.detection.rinknet import DecodeConfig  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--landmark-refine", choices=("before", "off", "on"), required=True)
    ap.add_argument("--landmark-points", choices=("on", "off"), default=None,
                    help="landmark point refiner on/off (default: the detector's default)")
    ap.add_argument("--landmark-points-dir", type=Path, default=None,
                    help="landmark point refiner files (default: models/)")
    ap.add_argument("--landmark-points-decode", nargs="+", default=None, metavar="KEY=VALUE",
                    help="overrides of the refiner's decode config (JSON values), on top of the manifest's decode")
    ap.add_argument("--skip-per-frame", action="store_true",
                    help="do not run the published per-frame method (its cold-start fit costs ≈ 3 s per fixed-view "
                         "frame here); its columns then read coverage 0 / NaN")
    ap.add_argument("--loo-max-inliers", type=int, default=None,
                    help="localize_chunk's leave-one-out check of fits with 4..N inliers (0 = off; default: its default)")
    ap.add_argument("--loo-groups", default=None,
                    help="comma-separated groups the leave-one-out check may drop ('any': every group; default: its default)")
    ap.add_argument("--shared-centre", action="store_true",
                    help="localize_chunk(shared_centre=True) (Round 9 guard of the experimental shared camera centre)")
    ap.add_argument("--distinct-px", type=float, default=None,
                    help="MeasureConfig.min_distinct_px of localize_chunk (Round 10; 0 = off; default: the chunk default)")
    ap.add_argument("--aim-margin-m", default=None,
                    help="CameraPrior.aim_margin_m of localize_chunk (Round 10; 'none' = off; default: CHUNK_PRIOR's 6)")
    ap.add_argument("--fixed-centre-above-focal-w", type=float, default=None,
                    help="MeasureConfig.fixed_centre_above_focal_w of localize_chunk (Round 10, opt-in; e.g. 1.6)")
    ap.add_argument("--wrong-m", type=float, default=2.0,
                    help="a frame is a wrong fit when its median foot error exceeds this (m)")
    ap.add_argument("--landmark-after", nargs="+", default=None, metavar="KEY=VALUE",
                    help="the step after localisation (Round 8): 'on' or AfterLocalisationConfig fields (JSON values)")
    args, rest = ap.parse_known_args(argv)
    loo_kw: dict[str, Any] = {}
    if args.loo_max_inliers is not None:
        loo_kw["loo_max_inliers"] = args.loo_max_inliers
    if args.loo_groups is not None:
        loo_kw["loo_groups"] = () if args.loo_groups == "any" else tuple(args.loo_groups.split(","))
    if args.shared_centre:
        loo_kw["shared_centre"] = True
    if args.distinct_px is not None or args.fixed_centre_above_focal_w is not None:
        from tasks.homography.chunk import CHUNK_MEASURE_CONFIG

        mc = CHUNK_MEASURE_CONFIG
        if args.distinct_px is not None:
            mc = dataclasses.replace(mc, min_distinct_px=args.distinct_px)
        if args.fixed_centre_above_focal_w is not None:
            mc = dataclasses.replace(mc, fixed_centre_above_focal_w=args.fixed_centre_above_focal_w)
        loo_kw["measure_config"] = mc
    if args.aim_margin_m is not None:
        from tasks.homography.chunk import CHUNK_PRIOR

        aim = None if args.aim_margin_m.lower() == "none" else float(args.aim_margin_m)
        loo_kw["prior"] = dataclasses.replace(CHUNK_PRIOR, aim_margin_m=aim)
    if loo_kw:
        bench.localize_chunk = functools.partial(bench.localize_chunk, **loo_kw)
    if args.skip_per_frame:
        from tasks.homography.types import FrameHomography

        def no_fit(lm: object, *_a: object, **_k: object) -> FrameHomography:
            return FrameHomography.none(len(lm), "per-frame method skipped")  # type: ignore[arg-type]

        bench.measure_frame = no_fit  # type: ignore[assignment]
    flag = args.landmark_refine == "on"
    lp_config = None
    if args.landmark_points_decode:
        from tasks.detection.landmark_point import LandmarkPointDecodeConfig, load_point_manifest

        over: dict[str, object] = {}
        for item in args.landmark_points_decode:
            key, sep, val = item.partition("=")
            if not sep:
                ap.error(f"--landmark-points-decode: expected KEY=VALUE, got {item!r}")
            try:
                over[key] = json.loads(val)
            except json.JSONDecodeError:
                over[key] = val
        lp_config = LandmarkPointDecodeConfig(**{**load_point_manifest(args.landmark_points_dir).get("decode", {}), **over})

    after_kw: dict[str, object] | None = None
    if args.landmark_after:
        after_kw = {}
        for item in args.landmark_after:
            if item == "on":
                continue
            key, sep, val = item.partition("=")
            if not sep:
                ap.error(f"--landmark-after: expected KEY=VALUE or on, got {item!r}")
            try:
                after_kw[key] = json.loads(val)
            except json.JSONDecodeError:
                after_kw[key] = val
    made: list[Any] = []

    def detector(name: str = "default", **kw: object) -> object:
        if name in ("default", "rinknet_torch"):
            kw.setdefault("landmark_refine", flag)
            if args.landmark_points is not None:
                kw.setdefault("landmark_points", args.landmark_points == "on")
            if args.landmark_points_dir is not None:
                kw.setdefault("landmark_points_dir", args.landmark_points_dir)
            if lp_config is not None:
                kw.setdefault("landmark_points_config", lp_config)
            if args.landmark_refine == "before":
                kw.setdefault("decode", DecodeConfig(landmark_subpixel=False))
            if after_kw is not None:
                kw.setdefault("landmark_after", after_kw)
        made.append(get_landmark_detector(name, **kw))
        return made[-1]

    if after_kw is not None:
        from tasks.homography.landmarks_after import after_chunk

        plain = bench.localize_chunk

        def localize_after(grays: Any, lms: Any, rink: Any, **kw: Any) -> Any:
            loc = plain(grays, lms, rink, **kw)
            det = made[-1]
            weak = det.weak_landmarks
            if det.landmark_after is None or weak is None or len(weak) != len(lms):
                raise SystemExit("--landmark-after: the detector kept no weak peaks for these frames")
            return after_chunk(lms, weak, loc, kw["image_wh"], rink, det.landmark_after)[1]

        bench.localize_chunk = localize_after  # type: ignore[assignment]

    bench.get_landmark_detector = functools.update_wrapper(detector, get_landmark_detector)  # type: ignore[assignment]
    rows = _count_wrong_frames(args.wrong_m)
    print(f"landmark_refine={args.landmark_refine} landmark_points={args.landmark_points or 'default'}"
          + "".join(f" {k}={v}" for k, v in loo_kw.items())
          + (f" landmark_points_config={lp_config}" if lp_config is not None else "")
          + (f" landmark_after={after_kw}" if after_kw is not None else ""))
    rc = int(bench.main(rest))
    _print_wrong(rows, args.wrong_m)
    return rc


def _count_wrong_frames(wrong_m: float) -> list[dict[str, Any]]:
    """Make ``bench.score_clip`` also count wrong frames (median foot error > ``wrong_m``) and
    collect ``bench.run_clip``'s rows; returns the list the rows go to."""
    import numpy as np

    from tasks.homography.metrics import ClipScores, foot_errors_m

    @dataclasses.dataclass(frozen=True)
    class WithWrong(ClipScores):
        n_wrong_frames: int = 0

    plain_score, plain_run = bench.score_clip, bench.run_clip
    rows: list[dict[str, Any]] = []

    def score(H_est: Any, H_true: Any, image_wh: Any, fr: Any, uv: Any, xy: Any, *a: Any, **k: Any) -> WithWrong:
        sc = plain_score(H_est, H_true, image_wh, fr, uv, xy, *a, **k)
        He, f, u, x = np.asarray(H_est, float), np.asarray(fr), np.asarray(uv, float), np.asarray(xy, float)
        wrong = 0
        for i in np.unique(f):
            if 0 <= i < len(He) and not np.isnan(He[i]).any():
                m = f == i
                wrong += int(np.median(foot_errors_m(He[i], u[m], x[m])) > wrong_m)
        return WithWrong(**sc.__dict__, n_wrong_frames=wrong)

    def run(*a: Any, **k: Any) -> dict[str, Any]:
        r: dict[str, Any] = plain_run(*a, **k)
        rows.append(r)
        return r

    bench.score_clip = score  # type: ignore[assignment]
    bench.run_clip = run  # type: ignore[assignment]
    return rows


def _print_wrong(rows: list[dict[str, Any]], wrong_m: float) -> None:
    print(f"\nwrong frames (median foot error > {wrong_m} m) / clips with any:")
    print("| mode | method | wrong frames | clips with wrong frames |")
    print("|---|---|---|---|")
    for mode in dict.fromkeys(r["mode"] for r in rows):
        sel = [r for r in rows if r["mode"] == mode]
        for key, label in (("ours", "rinkflow"), ("per_frame", "per-frame (published)")):
            n = [int(r[key].get("n_wrong_frames", 0)) for r in sel]
            print(f"| {mode} | {label} | {sum(n)} | {sum(x > 0 for x in n)} of {len(sel)} |")


if __name__ == "__main__":
    sys.exit(main())
