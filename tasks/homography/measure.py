"""Per-frame homography from landmark detections (runs inside the parallel chunk stage).

``measure_frame`` resolves identities (from the previous homography when given, else by a
cold-start search under the camera prior), fits a robust homography (OpenCV RANSAC on
rink→image so that the threshold is in pixels), refits on the inliers, and rejects degenerate
or implausible results: too few inliers, collinear or clustered points, a camera that is not
above the ice on the near side with a level horizon and a sensible focal length.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.types import LandmarkDetections
from tasks.homography.camera_fit import SOLVERS, fit_pose, generic_pose
from tasks.homography.geometry import (
    apply_h,
    apply_h_w,
    compose,
    decompose,
    decompose_batch,
    distinct_count,
    plausible_batch,
    spread_ratio,
)
from tasks.homography.identity import IdentityConfig, assign_with_prior, catalogue, cold_start
from tasks.homography.types import CameraPose, CameraPrior, FrameHomography, LocalisationError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MeasureConfig:
    """Tuning of the per-frame fit (pixel values for a 1280-px-wide image, scaled with width).

    Attributes:
        ransac_px: MAGSAC inlier threshold (px).
        min_inliers: fewest inliers accepted.
        min_spread: smallest accepted ratio of the minor to the major spread of the inlier rink
            points (0 = collinear).
        min_extent_w: smallest accepted image extent of the inliers, as a share of the width.
        max_rmse_m: largest accepted inlier reprojection RMS on the ice (m).
        min_inliers_fixed: fewest inliers when the camera position is known from the prior.
        free_centre_min_inliers: with a prior, a fit that also moves the camera is preferred
            only with this many inliers ...
        max_centre_move_m: ... and when it moves the camera by less than this.
        direct_min_inliers: with this many inliers and a homography that decomposes into a
            clean plausible camera, the camera-model refit is skipped (speed).
        identity: identity-resolution settings.
        solver: the camera fit's solver (:data:`tasks.homography.camera_fit.SOLVERS`; ``"lm"``
            is 2.4–4.2× faster than ``"trf-2point"`` at the same accuracy, benchmarks/camera_fit.py).
        min_distinct_px: inliers closer than this in the image (px, single linkage) count as
            one point when checking ``min_inliers`` / ``min_inliers_fixed`` (0 = off, the
            default here). A detector that fires several times along one faceoff-circle arc
            otherwise lets 3 physical points pass as a 4-point fit that any wrong identity
            combination satisfies exactly (Round 10: zoom clip s1202 fitted 20–45 m away).
            :func:`tasks.homography.localize_chunk` turns it on (:data:`CHUNK_MEASURE_CONFIG`).
        fixed_centre_above_focal_w: with a prior camera whose focal length exceeds this many
            image widths (a zoomed-in view), keep the prior's camera position (fit pan, tilt,
            roll and focal only) whenever that fit succeeds (None = off, the default): a zoomed
            view barely constrains the distance along the optical axis, and free refits let the
            position drift along it frame by frame (Round 10, experimental).
    """

    ransac_px: float = 6.0
    min_inliers: int = 4
    min_spread: float = 0.08
    min_extent_w: float = 0.06
    max_rmse_m: float = 1.0
    min_inliers_fixed: int = 3
    free_centre_min_inliers: int = 6
    max_centre_move_m: float = 5.0
    direct_min_inliers: int = 15
    identity: IdentityConfig = field(default_factory=IdentityConfig)
    solver: str = "lm"
    min_distinct_px: float = 0.0
    fixed_centre_above_focal_w: float | None = None

    def __post_init__(self) -> None:
        if self.fixed_centre_above_focal_w is not None and not self.fixed_centre_above_focal_w > 0:
            raise LocalisationError(
                f"MeasureConfig: fixed_centre_above_focal_w must be None or > 0, got {self.fixed_centre_above_focal_w}"
            )
        if not (math.isfinite(self.min_distinct_px) and self.min_distinct_px >= 0):
            raise LocalisationError(f"MeasureConfig: min_distinct_px must be finite and >= 0, got {self.min_distinct_px}")
        if self.solver not in SOLVERS:
            raise LocalisationError(f"MeasureConfig: solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.min_inliers_fixed < 2 or self.free_centre_min_inliers < 4 or self.direct_min_inliers < 4:
            raise LocalisationError(
                f"MeasureConfig: need min_inliers_fixed >= 2, free_centre_min_inliers >= 4, direct_min_inliers >= 4; got {self}"
            )
        if self.ransac_px <= 0 or self.min_inliers < 4 or not 0 <= self.min_spread < 1 or self.max_rmse_m <= 0:
            raise LocalisationError(
                f"MeasureConfig: need ransac_px > 0, min_inliers >= 4, 0 <= min_spread < 1, max_rmse_m > 0; got {self}"
            )


def _too_few_distinct(
    uv_in: FloatArray, need: int, image_w: int | None, config: MeasureConfig, context_uv: FloatArray | None
) -> str:
    """Why the inliers ``uv_in`` (K, 2) are too few distinct image points ("" when enough);
    ``context_uv`` (M, 2): the frame's other detections, which link chains of near points."""
    if config.min_distinct_px <= 0:
        return ""
    r = config.min_distinct_px * (image_w or 1280) / 1280.0
    k = distinct_count(uv_in, r, context_uv)
    if k >= need:
        return ""
    return f"{len(uv_in)} inliers but {k} distinct image points (closer than {r:.0f} px count once), need >= {need}"


def _fit(
    uv: FloatArray,
    xy: FloatArray,
    names: list[str],
    n_landmarks: int,
    rink: RinkTemplate,
    image_wh: tuple[int, int] | None,
    prior: CameraPrior,
    config: MeasureConfig,
    context_uv: FloatArray | None = None,
) -> FrameHomography:
    """Robust fit on resolved correspondences, with degeneracy and plausibility checks
    (``context_uv``: all of the frame's detections, for ``config.min_distinct_px``)."""
    k = len(uv)
    if k < config.min_inliers:
        return FrameHomography.none(n_landmarks, f"{k} resolved landmarks, need >= {config.min_inliers}")
    scale = (image_wh[0] if image_wh else 1280) / 1280.0
    thr = config.ransac_px * scale
    src = xy.astype(np.float64).reshape(-1, 1, 2)
    dst = uv.astype(np.float64).reshape(-1, 1, 2)
    if k == 4:
        Hr2i, _ = cv2.findHomography(src, dst, 0)
        mask = np.ones(k, dtype=bool)
    else:
        # cv2.RANSAC, not USAC_*: in OpenCV 5.1 (this venv) USAC homography returns None
        Hr2i, m = cv2.findHomography(src, dst, cv2.RANSAC, thr, maxIters=2000, confidence=0.999)
        mask = m.reshape(-1).astype(bool) if m is not None else np.zeros(k, dtype=bool)
        if Hr2i is not None and mask.sum() >= 4:
            Hr2i, _ = cv2.findHomography(src[mask], dst[mask], 0)
    if Hr2i is None or not np.isfinite(Hr2i).all():
        return FrameHomography.none(n_landmarks, "homography fit failed (degenerate points)")
    # residual check in pixels on the least-squares refit
    proj = apply_h(Hr2i, xy)
    err_px = np.linalg.norm(proj - uv, axis=1)
    mask &= err_px <= 2 * thr
    n_in = int(mask.sum())
    if n_in < config.min_inliers:
        return FrameHomography.none(n_landmarks, f"{n_in} inliers, need >= {config.min_inliers}")
    uv_in, xy_in = uv[mask], xy[mask]
    if spread_ratio(xy_in) < config.min_spread:
        return FrameHomography.none(n_landmarks, f"inlier landmarks nearly collinear (spread {spread_ratio(xy_in):.3f})")
    extent = float(np.ptp(uv_in, axis=0).max())
    if image_wh is not None and extent < config.min_extent_w * image_wh[0]:
        return FrameHomography.none(n_landmarks, f"inlier landmarks clustered within {extent:.0f} px")
    few = _too_few_distinct(uv_in, config.min_inliers, image_wh[0] if image_wh else None, config, context_uv)
    if few:
        return FrameHomography.none(n_landmarks, few)
    try:
        H = np.linalg.inv(Hr2i)
    except np.linalg.LinAlgError:
        return FrameHomography.none(n_landmarks, "singular homography")
    H = H / H[2, 2]
    # every inlier must lie in front of the camera (same side of the horizon)
    _, w = apply_h_w(H, uv_in)
    if not ((w > 0).all() or (w < 0).all()):
        return FrameHomography.none(n_landmarks, "inliers straddle the horizon")
    camera = None
    if image_wh is not None:
        # refit as a pinhole camera (7 parameters, no skew, centred principal point): better
        # posed than the 8-parameter homography in zoomed views, and checkable against the prior
        params = decompose_batch(Hr2i[None], image_wh, xy_in.mean(axis=0)[None])
        if n_in >= config.direct_min_inliers and params["ortho_err"][0] < 0.03 and plausible_batch(
            params, rink, prior, image_wh[0]
        )[0]:
            # many well-spread points: the homography already is a clean camera (fast path)
            return _result(H, uv_in, xy_in, names, mask, n_landmarks, n_in, decompose(H, image_wh, xy_in.mean(axis=0)), config)
        fit = None
        if np.isfinite(params["focal_px"][0]) and params["ortho_err"][0] < 1.0:
            fit = fit_pose(uv_in, xy_in, image_wh, decompose(H, image_wh, xy_in.mean(axis=0)), free_centre=True, scale_px=thr, solver=config.solver)
        if fit is None or np.median(fit[1]) > thr:  # no or poor start: try a generic camera
            alt = fit_pose(uv_in, xy_in, image_wh, generic_pose(uv_in, xy_in, rink, image_wh), free_centre=True, scale_px=thr, solver=config.solver)
            fit = alt if fit is None or alt[2] < fit[2] else fit
        camera, resid, _ = fit
        keep = resid <= 2 * thr
        if int(keep.sum()) < config.min_inliers:
            return FrameHomography.none(n_landmarks, f"camera model explains only {int(keep.sum())} landmarks")
        if not keep.all():
            camera, resid, _ = fit_pose(uv_in[keep], xy_in[keep], image_wh, camera, free_centre=True, scale_px=thr, solver=config.solver)
            idx = np.flatnonzero(mask)
            mask[idx[~keep]] = False
            uv_in, xy_in = uv_in[keep], xy_in[keep]
            n_in = int(mask.sum())
        few = _too_few_distinct(uv_in, config.min_inliers, image_wh[0], config, context_uv)
        if few:
            return FrameHomography.none(n_landmarks, f"camera model: {few}")
        reason = pose_implausible(camera, rink, prior, image_wh[0])
        if reason:
            return FrameHomography.none(n_landmarks, f"implausible camera ({reason})")
        H = compose(camera, image_wh)
    return _result(H, uv_in, xy_in, names, mask, n_landmarks, n_in, camera, config)


def _result(
    H: FloatArray, uv_in: FloatArray, xy_in: FloatArray, names: list[str], mask: npt.NDArray[np.bool_],
    n_landmarks: int, n_in: int, camera: CameraPose | None, config: MeasureConfig,
) -> FrameHomography:
    back = apply_h(H, uv_in)
    rmse = float(np.sqrt(np.mean(np.sum((back - xy_in) ** 2, axis=1))))
    if not rmse <= config.max_rmse_m:
        return FrameHomography.none(n_landmarks, f"reprojection RMS {rmse:.2f} m above {config.max_rmse_m} m")
    names_in = [n for n, m_ in zip(names, mask, strict=True) if m_]
    return FrameHomography(
        H=H, n_landmarks=n_landmarks, n_inliers=n_in, reproj_rmse_m=rmse, uv_px=uv_in, xy_m=xy_in,
        names=tuple(names_in), camera=camera,
    )


def pose_implausible(pose: CameraPose, rink: RinkTemplate, prior: CameraPrior, image_w: int) -> str:
    """Why ``pose`` violates the broadcast-camera prior ("" when it does not)."""
    p = {
        "focal_px": np.array([pose.focal_px]), "x_m": np.array([pose.x_m]), "y_m": np.array([pose.y_m]),
        "z_m": np.array([pose.z_m]), "pan_rad": np.array([pose.pan_rad]), "tilt_rad": np.array([pose.tilt_rad]),
        "roll_rad": np.array([pose.roll_rad]), "ortho_err": np.array([0.0]),
    }
    if plausible_batch(p, rink, prior, image_w)[0]:
        return ""
    return ", ".join(f"{k}={float(v[0]):.2f}" for k, v in p.items() if k != "ortho_err")


def _fit_fixed_centre(
    uv: FloatArray, xy: FloatArray, names: list[str], n_landmarks: int, pose0: CameraPose, rink: RinkTemplate,
    image_wh: tuple[int, int], prior: CameraPrior, config: MeasureConfig, context_uv: FloatArray | None = None,
) -> FrameHomography:
    """Fit pan, tilt, roll and focal length with the camera position of ``pose0`` (>= 3 points)."""
    k = len(uv)
    if k < config.min_inliers_fixed:
        return FrameHomography.none(n_landmarks, f"{k} resolved landmarks, need >= {config.min_inliers_fixed} with a known camera position")
    thr = config.ransac_px * image_wh[0] / 1280.0
    pose, resid, _ = fit_pose(uv, xy, image_wh, pose0, free_centre=False, scale_px=thr, solver=config.solver)
    keep = resid <= 2 * thr
    if int(keep.sum()) < config.min_inliers_fixed:
        return FrameHomography.none(n_landmarks, f"camera with a known position explains only {int(keep.sum())} landmarks")
    if not keep.all():
        pose, resid, _ = fit_pose(uv[keep], xy[keep], image_wh, pose, free_centre=False, scale_px=thr, solver=config.solver)
    uv_in, xy_in = uv[keep], xy[keep]
    extent = float(np.ptp(uv_in, axis=0).max())
    if extent < config.min_extent_w * image_wh[0] / 2:
        return FrameHomography.none(n_landmarks, f"inlier landmarks clustered within {extent:.0f} px")
    few = _too_few_distinct(uv_in, config.min_inliers_fixed, image_wh[0], config, context_uv)
    if few:
        return FrameHomography.none(n_landmarks, f"known camera position: {few}")
    reason = pose_implausible(pose, rink, prior, image_wh[0])
    if reason:
        return FrameHomography.none(n_landmarks, f"implausible camera ({reason})")
    H = compose(pose, image_wh)
    back = apply_h(H, uv_in)
    rmse = float(np.sqrt(np.mean(np.sum((back - xy_in) ** 2, axis=1))))
    if not rmse <= config.max_rmse_m:
        return FrameHomography.none(n_landmarks, f"reprojection RMS {rmse:.2f} m above {config.max_rmse_m} m")
    names_in = [n for n, m_ in zip(names, keep, strict=True) if m_]
    return FrameHomography(
        H=H, n_landmarks=n_landmarks, n_inliers=int(keep.sum()), reproj_rmse_m=rmse, uv_px=uv_in, xy_m=xy_in,
        names=tuple(names_in), camera=pose,
    )


def _fit_assignment(
    dets: LandmarkDetections, assignment: npt.NDArray[np.intp], rink: RinkTemplate,
    image_wh: tuple[int, int] | None, prior: CameraPrior, config: MeasureConfig,
    pose0: CameraPose | None = None,
    prefer_fixed: bool = False,
) -> FrameHomography:
    """Fit the resolved correspondences: a free camera, and with ``pose0`` also one at its
    position; the fixed-position fit wins unless the free one is well supported and agrees
    (or always, with ``prefer_fixed``, when the position is known from many frames)."""
    cat = catalogue(rink)
    sel = np.flatnonzero(assignment >= 0)
    uv = dets.uv[sel].astype(np.float64)
    xy = cat.xy[assignment[sel]]
    names = [cat.names[i] for i in assignment[sel]]
    all_uv = dets.uv.astype(np.float64) if config.min_distinct_px > 0 else None
    if (pose0 is not None and image_wh is not None and config.fixed_centre_above_focal_w is not None
            and pose0.focal_px > config.fixed_centre_above_focal_w * image_wh[0]):
        prefer_fixed = True
    if prefer_fixed and pose0 is not None and image_wh is not None:
        fixed = _fit_fixed_centre(uv, xy, names, len(dets), pose0, rink, image_wh, prior, config, all_uv)
        if fixed.H is not None:
            return fixed
    free = _fit(uv, xy, names, len(dets), rink, image_wh, prior, config, all_uv)
    if pose0 is None or image_wh is None:
        return free
    if free.H is not None and free.camera is not None:
        moved = math.dist((free.camera.x_m, free.camera.y_m, free.camera.z_m), (pose0.x_m, pose0.y_m, pose0.z_m))
        if free.n_inliers >= config.free_centre_min_inliers and moved < config.max_centre_move_m:
            return free
    fixed = _fit_fixed_centre(uv, xy, names, len(dets), pose0, rink, image_wh, prior, config, all_uv)
    return free if fixed.H is None else fixed


def measure_frame(
    landmarks: LandmarkDetections,
    rink: RinkTemplate = NHL,
    prev_H: npt.ArrayLike | None = None,
    *,
    image_wh: tuple[int, int] | None = None,
    prior: CameraPrior = CameraPrior(),
    config: MeasureConfig = MeasureConfig(),
    allow_cold_start: bool = True,
    camera_centre_m: npt.ArrayLike | None = None,
) -> FrameHomography:
    """One frame's image→rink homography from its landmark detections.

    Args:
        landmarks: the frame's detections (grouped classes, names optional).
        rink: the template.
        prev_H: (3, 3) image→rink homography of a nearby frame (the previous measurement, or
            one propagated by :func:`tasks.homography.interframe`), used to resolve identities;
            None forces a cold start.
        image_wh: full-resolution (width, height). Needed for the camera-plausibility checks
            and for cold starts on group-only detections; without it only geometric checks run.
        allow_cold_start: whether to search identities without a prior when the prior-based
            fit fails (the search costs up to about a second on 2 cores).
        camera_centre_m: (3,) the camera position when known (e.g. from
            :func:`tasks.homography.camera_fit.fit_shared_centre` over many frames): the fit then
            solves only pan, tilt, roll and focal length (3 landmarks suffice) and the cold
            start only considers cameras near it.
    Returns:
        A :class:`FrameHomography`; ``H`` is None (with ``reason``) when no trustworthy
        estimate exists — fewer than 4 usable landmarks, ambiguous identities, degenerate
        geometry or an implausible camera.
    """
    n = len(landmarks)
    if image_wh is not None and (len(image_wh) != 2 or min(image_wh) <= 0):
        raise LocalisationError(f"measure_frame: image_wh must be (width, height) > 0, got {image_wh}")
    fewest = config.min_inliers_fixed if (prev_H is not None and image_wh is not None) else config.min_inliers
    if n < fewest:
        return FrameHomography.none(n, f"{n} landmarks detected, need >= {fewest}")
    if not np.isfinite(landmarks.uv).all():
        raise LocalisationError("measure_frame: landmark uv contains NaN/inf")
    width = image_wh[0] if image_wh else 1280
    centre = None
    if camera_centre_m is not None and image_wh is not None:
        centre = np.asarray(camera_centre_m, dtype=np.float64).reshape(3)
        prior = prior_around(centre, rink, prior)
    reasons: list[str] = []
    if prev_H is not None:
        Hp = np.asarray(prev_H, dtype=np.float64)
        if Hp.shape != (3, 3):
            raise LocalisationError(f"measure_frame: prev_H must be 3×3, got shape {Hp.shape}")
        if np.isfinite(Hp).all():
            pose0 = _with_centre(_prior_pose(Hp, rink, image_wh, prior), centre)
            assignment = assign_with_prior(landmarks, rink, Hp, config.identity, width)
            fixed_centre = centre is not None and pose0 is not None
            res = _fit_assignment(landmarks, assignment, rink, image_wh, prior, config, pose0, prefer_fixed=fixed_centre)
            if res.H is not None:
                return _refine(landmarks, res, rink, image_wh, prior, config, pose0, prefer_fixed=fixed_centre)
            reasons.append(f"with prior: {res.reason}")
    named = np.char.str_len(landmarks.name.astype(str)) > 0
    if named.all():
        cat = catalogue(rink)
        assignment = np.array([cat.index.get(nm, -1) for nm in landmarks.name.tolist()], dtype=np.intp)
        if (assignment < 0).any():
            bad = [nm for nm in landmarks.name.tolist() if nm not in cat.index]
            raise LocalisationError(f"measure_frame: unknown landmark name(s) {bad}")
        res = _fit_assignment(landmarks, assignment, rink, image_wh, prior, config)
        if res.H is not None:
            return _refine(landmarks, res, rink, image_wh, prior, config)
        reasons.append(f"named: {res.reason}")
    if image_wh is None:
        return FrameHomography.none(n, "; ".join([*reasons, "cold start needs image_wh"]))
    if not allow_cold_start:
        return FrameHomography.none(n, "; ".join([*reasons, "cold start not allowed"]))
    cs = cold_start(landmarks, rink, image_wh, prior, config.identity)
    if cs.H_i2r is None:
        return FrameHomography.none(n, "; ".join([*reasons, cs.reason]))
    res = _fit_assignment(landmarks, cs.assignment, rink, image_wh, prior, config)
    if res.H is None:
        return FrameHomography.none(n, "; ".join([*reasons, f"cold start: {res.reason}"]))
    pose0 = _with_centre(res.camera, centre)
    if pose0 is not None:
        fixed = _fit_assignment(landmarks, cs.assignment, rink, image_wh, prior, config, pose0, prefer_fixed=True)
        res = fixed if fixed.H is not None else res
    return _refine(landmarks, res, rink, image_wh, prior, config, pose0, prefer_fixed=pose0 is not None)


def prior_around(centre: FloatArray, rink: RinkTemplate, prior: CameraPrior, box_m: float = 1.5) -> CameraPrior:
    """``prior`` narrowed to cameras within ``box_m`` of ``centre`` (3,) on each axis."""
    hw = rink.half_width_m
    behind = (max(0.0, -(centre[1] + box_m) - hw), max(0.1, -(centre[1] - box_m) - hw))
    return dataclasses.replace(
        prior,
        x_range_m=(float(centre[0] - box_m), float(centre[0] + box_m)),
        y_behind_boards_m=behind,
        z_range_m=(float(max(0.5, centre[2] - box_m)), float(centre[2] + box_m)),
    )


def _with_centre(pose: CameraPose | None, centre: FloatArray | None) -> CameraPose | None:
    if pose is None or centre is None:
        return pose
    return dataclasses.replace(pose, x_m=float(centre[0]), y_m=float(centre[1]), z_m=float(centre[2]))


def _prior_pose(
    Hp: FloatArray, rink: RinkTemplate, image_wh: tuple[int, int] | None, prior: CameraPrior
) -> CameraPose | None:
    """The camera of a prior homography, when it is a plausible broadcast camera."""
    if image_wh is None:
        return None
    try:
        pose = decompose(Hp, image_wh)
    except (LocalisationError, np.linalg.LinAlgError):
        return None
    return None if pose_implausible(pose, rink, prior, image_wh[0]) else pose


def _refine(
    dets: LandmarkDetections, res: FrameHomography, rink: RinkTemplate, image_wh: tuple[int, int] | None,
    prior: CameraPrior, config: MeasureConfig, pose0: CameraPose | None = None, prefer_fixed: bool = False,
) -> FrameHomography:
    """Re-resolve identities with the fitted homography (tight gate) and refit if it explains more."""
    assert res.H is not None
    width = image_wh[0] if image_wh else 1280
    tight = IdentityConfig(gate_px=config.identity.score_px * 1.5, ambiguity_ratio=config.identity.ambiguity_ratio)
    assignment = assign_with_prior(dets, rink, res.H, tight, width)
    if int((assignment >= 0).sum()) <= res.n_inliers:
        return res
    res2 = _fit_assignment(dets, assignment, rink, image_wh, prior, config, pose0, prefer_fixed)
    if res2.H is not None and res2.n_inliers >= res.n_inliers and (
        res2.n_inliers > res.n_inliers or res2.reproj_rmse_m <= res.reproj_rmse_m
    ):
        return res2
    return res


def ground_error_m(H_est: npt.ArrayLike, H_true: npt.ArrayLike, uv: npt.ArrayLike) -> FloatArray:
    """(N,) distance (m) on the ice between image points mapped through two homographies."""
    a = apply_h(H_est, uv)
    b = apply_h(H_true, uv)
    d = np.linalg.norm(a - b, axis=1)
    d[~np.isfinite(d)] = math.inf
    return d
