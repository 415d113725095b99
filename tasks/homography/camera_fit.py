"""Fitting a pinhole broadcast camera to landmark correspondences.

The model has square pixels and the principal point at the image centre, so a frame has at
most 7 parameters (position, pan, tilt, roll, focal length) instead of a homography's 8, and
with a known position (the main camera does not move) only 4: pan, tilt, roll, focal length.
Fewer parameters make zoomed-in, nearly affine views well-posed, and 3 landmarks enough when
the position is known.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from tasks.homography.types import CameraPose
from tasks.rink import RinkTemplate

FloatArray = npt.NDArray[np.float64]


def _rotation(pan: float, tilt: float, roll: float) -> FloatArray:
    """World → camera rotation (rows right, down, forward) of :class:`tasks.synth.camera.Camera`
    with a roll about the view axis; written out (this runs inside the least-squares loop)."""
    cp, sp = math.cos(pan), math.sin(pan)
    ct, st = math.cos(tilt), math.sin(tilt)
    cr, sr = math.cos(roll), math.sin(roll)
    # right0 = (cp, -sp, 0); forward = (sp ct, cp ct, -st); down0 = forward × right0
    d0x, d0y, d0z = -st * sp, -st * cp, -ct
    return np.array(
        [
            [cr * cp + sr * d0x, -cr * sp + sr * d0y, sr * d0z],
            [-sr * cp + cr * d0x, sr * sp + cr * d0y, cr * d0z],
            [sp * ct, cp * ct, -st],
        ]
    )


def project(pose: CameraPose, xy_m: npt.ArrayLike, image_wh: tuple[int, int]) -> tuple[FloatArray, FloatArray]:
    """Pixels (N, 2) of ice points (N, 2) and their depth (N,) along the view axis."""
    return _project(np.array([pose.x_m, pose.y_m, pose.z_m, pose.pan_rad, pose.tilt_rad, pose.roll_rad, math.log(pose.focal_px)]),
                    np.asarray(xy_m, float).reshape(-1, 2), image_wh)


def _project(p: FloatArray, xy: FloatArray, image_wh: tuple[int, int]) -> tuple[FloatArray, FloatArray]:
    R = _rotation(p[3], p[4], p[5])
    f = math.exp(p[6])
    pts = np.c_[xy, np.zeros(len(xy))] - p[:3]
    cam = pts @ R.T
    depth = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([f * cam[:, 0] / depth + image_wh[0] / 2.0, f * cam[:, 1] / depth + image_wh[1] / 2.0], axis=1)
    return uv, depth


def _rotation_derivatives(pan: float, tilt: float, roll: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """d R / d pan, d R / d tilt, d R / d roll of :func:`_rotation` (for the analytic Jacobian)."""
    cp, sp = math.cos(pan), math.sin(pan)
    ct, st = math.cos(tilt), math.sin(tilt)
    cr, sr = math.cos(roll), math.sin(roll)
    d0x, d0y, d0z = -st * sp, -st * cp, -ct
    d_pan = np.array(
        [
            [-cr * sp - sr * st * cp, -cr * cp + sr * st * sp, 0.0],
            [sr * sp - cr * st * cp, sr * cp + cr * st * sp, 0.0],
            [cp * ct, -sp * ct, 0.0],
        ]
    )
    d_tilt = np.array(
        [
            [-sr * ct * sp, -sr * ct * cp, sr * st],
            [-cr * ct * sp, -cr * ct * cp, cr * st],
            [-sp * st, -cp * st, -ct],
        ]
    )
    d_roll = np.array(
        [
            [-sr * cp + cr * d0x, sr * sp + cr * d0y, cr * d0z],
            [-cr * cp - sr * d0x, cr * sp - sr * d0y, -sr * d0z],
            [0.0, 0.0, 0.0],
        ]
    )
    return d_pan, d_tilt, d_roll


def _project_jacobian(p: FloatArray, xy: FloatArray, image_wh: tuple[int, int]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`_project`'s pixels (N, 2) and depths (N,), and the (2N, 7) derivatives of the
    pixels (u0, v0, u1, v1, …) with respect to (x, y, z, pan, tilt, roll, log f)."""
    R = _rotation(p[3], p[4], p[5])
    f = math.exp(p[6])
    pts = np.c_[xy, np.zeros(len(xy))] - p[:3]
    cam = pts @ R.T  # (N, 3)
    d_cam = np.empty((len(xy), 3, 7))  # d cam_i / d p_k
    d_cam[:, :, :3] = -R[None, :, :]
    for k, dR in enumerate(_rotation_derivatives(p[3], p[4], p[5])):
        d_cam[:, :, 3 + k] = pts @ dR.T
    d_cam[:, :, 6] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / cam[:, 2]
        ju = f * (d_cam[:, 0, :] * inv[:, None] - (cam[:, 0] * inv * inv)[:, None] * d_cam[:, 2, :])
        jv = f * (d_cam[:, 1, :] * inv[:, None] - (cam[:, 1] * inv * inv)[:, None] * d_cam[:, 2, :])
        ju[:, 6] = f * cam[:, 0] * inv
        jv[:, 6] = f * cam[:, 1] * inv
        uv = np.stack([ju[:, 6] + image_wh[0] / 2.0, jv[:, 6] + image_wh[1] / 2.0], axis=1)
    out = np.empty((2 * len(xy), 7))
    out[0::2] = ju
    out[1::2] = jv
    return uv, cam[:, 2], out


def generic_pose(uv: FloatArray, xy: FloatArray, rink: RinkTemplate, image_wh: tuple[int, int]) -> CameraPose:
    """A rough start: a camera behind the near boards aimed at the landmarks, with the focal
    length that matches their angular and pixel spreads."""
    C = np.array([0.0, -(rink.half_width_m + 14.0), 11.0])
    target = xy.mean(axis=0)
    d = np.array([target[0] - C[0], target[1] - C[1], -C[2]])
    pan = math.atan2(d[0], d[1])
    tilt = math.atan2(-d[2], math.hypot(d[0], d[1]))
    rays = np.c_[xy, np.zeros(len(xy))] - C
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    i, j = np.triu_indices(len(xy), 1)
    ang = np.arccos(np.clip((rays[i] * rays[j]).sum(axis=1), -1, 1))
    pix = np.linalg.norm(uv[i] - uv[j], axis=1)
    good = ang > 1e-4
    f = float(np.median(pix[good] / ang[good])) if good.any() else float(image_wh[0])
    # shift the aim so the landmarks' image centroid matches
    pose = CameraPose(float(C[0]), float(C[1]), float(C[2]), pan, tilt, 0.0, max(f, 1.0))
    uv0, _ = project(pose, xy, image_wh)
    du, dv = (uv.mean(axis=0) - uv0.mean(axis=0)) / pose.focal_px
    return CameraPose(pose.x_m, pose.y_m, pose.z_m, pan - float(du), tilt - float(dv), 0.0, pose.focal_px)


SOLVERS = ("lm", "trf", "trf-2point")


def fit_pose(
    uv: npt.ArrayLike,
    xy: npt.ArrayLike,
    image_wh: tuple[int, int],
    init: CameraPose,
    *,
    free_centre: bool,
    scale_px: float,
    solver: str = "lm",
) -> tuple[CameraPose, FloatArray, float]:
    """Robust least-squares camera fit (Huber loss of scale ``scale_px`` on pixel residuals).

    Args:
        uv: (N, 2) image points; xy: (N, 2) their rink positions.
        init: starting pose (its position is kept when ``free_centre`` is False).
        scale_px: residual scale of the robust (Huber) loss.
        solver: ``"lm"`` (default): MINPACK Levenberg–Marquardt on Huber-transformed residuals
            ``sign(r)·sqrt(ρ(r))`` (the same objective as scipy's ``loss="huber"``) with the
            analytic Jacobian; ``"trf"``: scipy's trust-region solver with ``loss="huber"`` and
            the analytic Jacobian; ``"trf-2point"``: the same with finite differences (the
            previous default, kept for ``benchmarks/camera_fit.py``). Too few residuals for
            Levenberg–Marquardt (2N < free parameters) fall back to ``"trf"``.
    Returns:
        the pose, (N,) pixel residuals, and the robust cost (½ Σ ρ, as scipy reports it).
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    u = np.asarray(uv, float).reshape(-1, 2)
    x = np.asarray(xy, float).reshape(-1, 2)
    p0 = np.array([init.x_m, init.y_m, init.z_m, init.pan_rad, init.tilt_rad, init.roll_rad, math.log(init.focal_px)])
    free = np.array([free_centre] * 3 + [True] * 4)
    if len(u) < 3:
        free[5] = False  # too few points to see roll: keep the level horizon
    c = float(scale_px)

    def full(q: FloatArray) -> FloatArray:
        p = p0.copy()
        p[free] = q
        return p

    def clamp(proj: FloatArray, depth: FloatArray) -> FloatArray:
        r = (proj - u).ravel()
        r[~np.isfinite(r)] = 1e4
        r[np.repeat(depth <= 0, 2)] = 1e4
        return r

    def residual(q: FloatArray) -> FloatArray:
        return clamp(*_project(full(q), x, image_wh))

    def residual_and_jacobian(q: FloatArray) -> tuple[FloatArray, FloatArray]:
        proj, depth, J = _project_jacobian(full(q), x, image_wh)
        J = J[:, free]
        J[np.repeat(depth <= 0, 2)] = 0.0  # those residuals are clamped constants
        J[~np.isfinite(J).all(axis=1)] = 0.0
        return clamp(proj, depth), J

    def jacobian(q: FloatArray) -> FloatArray:
        return residual_and_jacobian(q)[1]

    def huber_residual(q: FloatArray) -> FloatArray:
        r = residual(q)
        a = np.abs(r)
        big = a > c
        r[big] = np.sign(r[big]) * np.sqrt(2.0 * c * a[big] - c * c)
        return r

    def huber_jacobian(q: FloatArray) -> FloatArray:
        r, J = residual_and_jacobian(q)
        a = np.abs(r)
        big = a > c
        J[big] *= (c / np.sqrt(2.0 * c * a[big] - c * c))[:, None]
        return J

    xs = np.array([1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 0.05])[free]
    if solver == "lm" and 2 * len(u) >= int(free.sum()):
        sol = least_squares(huber_residual, p0[free], jac=huber_jacobian, method="lm", x_scale=xs,
                            max_nfev=60, ftol=1e-6, xtol=1e-7)
    else:
        sol = least_squares(residual, p0[free], jac="2-point" if solver == "trf-2point" else jacobian,
                            loss="huber", f_scale=c, x_scale=xs, max_nfev=60, ftol=1e-6, xtol=1e-7)
    p = full(sol.x)
    pose = CameraPose(float(p[0]), float(p[1]), float(p[2]), float(p[3]), float(p[4]), float(p[5]), float(math.exp(p[6])))
    res = residual(sol.x).reshape(-1, 2)
    return pose, np.linalg.norm(res, axis=1), float(sol.cost)


def fit_shared_centre(
    uv: list[FloatArray], xy: list[FloatArray], poses: list[CameraPose], image_wh: tuple[int, int], scale_px: float
) -> tuple[FloatArray, list[CameraPose]]:
    """Joint fit of one camera position and per-frame pan, tilt, roll, focal length.

    A broadcast camera pans and zooms about a fixed point; one zoomed-in frame hardly tells its
    distance from its focal length, but frames looking in different directions triangulate it.

    Args:
        uv, xy: per frame, (K_j, 2) inlier pixels and their rink positions.
        poses: per frame, a starting pose (its position seeds the shared one).
        scale_px: residual scale of the robust (Huber) loss.
    Returns:
        the position (3,) and the per-frame poses.
    """
    from scipy.sparse import lil_matrix

    J = len(poses)
    C0 = np.median(np.array([[p.x_m, p.y_m, p.z_m] for p in poses]), axis=0)
    q0 = np.concatenate([C0] + [np.array([p.pan_rad, p.tilt_rad, p.roll_rad, math.log(p.focal_px)]) for p in poses])
    counts = [len(u) for u in uv]
    n_res = 2 * sum(counts)
    sparsity = lil_matrix((n_res, len(q0)), dtype=int)
    row = 0
    for j, k in enumerate(counts):
        sparsity[row : row + 2 * k, :3] = 1
        sparsity[row : row + 2 * k, 3 + 4 * j : 7 + 4 * j] = 1
        row += 2 * k

    def residual(q: FloatArray) -> FloatArray:
        out = []
        for j in range(J):
            p = np.concatenate([q[:3], q[3 + 4 * j : 7 + 4 * j]])
            proj, depth = _project(p, xy[j], image_wh)
            r = (proj - uv[j]).ravel()
            r[~np.isfinite(r)] = 1e4
            r[np.repeat(depth <= 0, 2)] = 1e4
            out.append(r)
        return np.concatenate(out)

    xs = np.concatenate([[1.0, 1.0, 1.0]] + [[0.01, 0.01, 0.01, 0.05]] * J)
    sol = least_squares(residual, q0, loss="huber", f_scale=scale_px, x_scale=xs, jac_sparsity=sparsity,
                        max_nfev=300, ftol=1e-8, xtol=1e-8)
    q = sol.x
    out_poses = [
        CameraPose(float(q[0]), float(q[1]), float(q[2]), float(q[3 + 4 * j]), float(q[4 + 4 * j]),
                   float(q[5 + 4 * j]), float(math.exp(q[6 + 4 * j])))
        for j in range(J)
    ]
    return np.asarray(q[:3], dtype=np.float64), out_poses
