"""Camera-pose fit: the solvers of ``fit_pose`` side by side in one run (issue 4).

``tasks.homography.camera_fit.fit_pose`` is the inner step of every landmark measurement.
This times its solvers (``lm``: MINPACK Levenberg–Marquardt on Huber-transformed residuals
with the analytic Jacobian, the default; ``trf``: scipy's trust-region Huber fit with the
analytic Jacobian; ``trf-2point``: the same with finite differences, the previous default)
on the same correspondences: the rink template's landmarks
seen by broadcast cameras like the oracle's (wide/fixed, panning, zoomed-in), 1 px Gaussian
pixel noise, a start pose a few degrees and 5 % of focal length off, with the camera
position fixed (the per-frame case) and free (the cold-start case). Reported: microseconds
per fit, the speed ratio, and the reprojection error of both solutions against the
noise-free points (they should agree).
Times are CPU time of this process (the machine is shared).

    .venv/bin/python benchmarks/camera_fit.py --trials 300
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tasks.homography.camera_fit import SOLVERS, fit_pose, project  # noqa: E402
from tasks.homography.types import CameraPose  # noqa: E402
from tasks.rink import NHL, landmark_xy  # noqa: E402

WH = (1280, 720)
VIEWS = {  # pan, tilt, focal px: the oracle's camera modes, roughly
    "wide": (0.0, 0.33, 700.0),
    "panning": (0.45, 0.30, 1100.0),
    "zoom": (0.75, 0.22, 2600.0),
}


def _cases(view: str, trials: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, CameraPose, CameraPose]]:
    pan0, tilt0, f0 = VIEWS[view]
    _, xy_all = landmark_xy(NHL)
    out = []
    while len(out) < trials:
        true = CameraPose(0.0, -(NHL.half_width_m + 14.0), 11.0, pan0 + rng.normal(0, 0.05),
                          tilt0 + rng.normal(0, 0.02), rng.normal(0, 0.005), f0 * math.exp(rng.normal(0, 0.05)))
        uv, depth = project(true, xy_all, WH)
        inside = (depth > 0) & (uv[:, 0] > 0) & (uv[:, 0] < WH[0]) & (uv[:, 1] > 0) & (uv[:, 1] < WH[1])
        if inside.sum() < 4:
            continue
        init = CameraPose(true.x_m, true.y_m, true.z_m, true.pan_rad + 0.03, true.tilt_rad - 0.02, 0.0,
                          true.focal_px * 1.05)
        out.append((uv[inside] + rng.normal(0, 1.0, (int(inside.sum()), 2)), xy_all[inside], init, true))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=300, help="correspondence sets per view")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print("| view | centre | points (median) | " + " | ".join(f"{s} µs/fit" for s in SOLVERS)
          + " | speed-up lm vs trf-2point | " + " | ".join(f"{s} err px" for s in SOLVERS) + " |")
    print("|---" * (4 + 2 * len(SOLVERS)) + "|")
    for view in VIEWS:
        cases = _cases(view, args.trials, rng)
        for free_centre in (False, True):
            times: dict[str, float] = {}
            errs: dict[str, float] = {}
            for solver in SOLVERS:
                t0 = time.process_time()
                poses = [fit_pose(uv, xy, WH, init, free_centre=free_centre, scale_px=3.0, solver=solver)[0]
                         for uv, xy, init, _ in cases]
                times[solver] = (time.process_time() - t0) / len(cases) * 1e6
                e = [float(np.median(np.linalg.norm(project(pose, xy, WH)[0] - project(true, xy, WH)[0], axis=1)))
                     for pose, (_, xy, _, true) in zip(poses, cases, strict=True)]
                errs[solver] = float(np.median(e))
            n_pts = int(np.median([len(c[0]) for c in cases]))
            print(f"| {view} | {'free' if free_centre else 'fixed'} | {n_pts} | "
                  + " | ".join(f"{times[s]:.0f}" for s in SOLVERS)
                  + f" | {times['trf-2point'] / times['lm']:.2f}× | "
                  + " | ".join(f"{errs[s]:.3f}" for s in SOLVERS) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
