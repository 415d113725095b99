"""Constant-velocity / constant-acceleration Kalman filter with RTS smoothing, batched.

Many segments are smoothed in lock-step (a leading batch axis) so a whole game costs one
pass over its longest segment rather than one Python loop per track. Missing frames are
prediction-only steps (gaps bridged); splitting long gaps is the caller's job.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from tasks.velocity.errors import VelocityArgumentError as InvalidArgumentError

FloatArray = npt.NDArray[np.float64]
MotionModel = Literal["cv", "ca"]


def motion_model(model: str, dt: float, q: float) -> tuple[FloatArray, FloatArray]:
    """Transition ``F`` and process noise ``Q`` for state [x, y, vx, vy(, ax, ay)].

    ``cv``: white-noise acceleration with spectral density ``q`` (m²/s³).
    ``ca``: white-noise jerk with spectral density ``q`` (m²/s⁵).
    """
    if model == "cv":
        F1 = np.array([[1.0, dt], [0.0, 1.0]])
        Q1 = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    elif model == "ca":
        F1 = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        Q1 = q * np.array(
            [
                [dt**5 / 20, dt**4 / 8, dt**3 / 6],
                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                [dt**3 / 6, dt**2 / 2, dt],
            ]
        )
    else:
        raise InvalidArgumentError("kalman model", model, "cv, ca")
    # per-axis blocks → interleave as [x, y, vx, vy, ax, ay]
    F: FloatArray = np.asarray(np.kron(F1, np.eye(2)), dtype=float)
    Q: FloatArray = np.asarray(np.kron(Q1, np.eye(2)), dtype=float)
    return F, Q


def rts_smooth(
    z: npt.ArrayLike,
    R: npt.ArrayLike,
    observed: npt.ArrayLike,
    dt: float,
    model: str = "cv",
    q: float = 4.0,
    v0_sd_mps: float = 10.0,
    a0_sd_mps2: float = 5.0,
    smooth: bool = True,
) -> tuple[FloatArray, FloatArray]:
    """Kalman filter + Rauch–Tung–Striebel smoother over batches of position sequences.

    Args:
        z: (B, T, 2) measured positions in metres (ignored where not observed).
        R: (B, T, 2, 2) measurement covariances in m² (ignored where not observed).
        observed: (B, T) bool; the first step of each sequence must be observed.
        dt: seconds per step.
        model: ``cv`` or ``ca``; ``q`` its spectral density (see :func:`motion_model`).
        smooth: False returns the causal (forward-filtered) states instead of the smoothed.

    Returns:
        ``(x, P)``: smoothed states (B, T, d) and covariances (B, T, d, d), d = 4 or 6.
    """
    zz = np.asarray(z, dtype=float)
    RR = np.asarray(R, dtype=float)
    obs = np.asarray(observed, dtype=bool)
    B, T = obs.shape
    F, Q = motion_model(model, dt, q)
    d = F.shape[0]
    Hm = np.zeros((2, d))
    Hm[0, 0] = Hm[1, 1] = 1.0
    x = np.zeros((B, d))
    x[:, :2] = np.nan_to_num(zz[:, 0])
    P = np.zeros((B, d, d))
    P[:, :2, :2] = np.nan_to_num(RR[:, 0]) + 1e-6 * np.eye(2)
    P[:, 2:4, 2:4] = v0_sd_mps**2 * np.eye(2)
    if d == 6:
        P[:, 4:, 4:] = a0_sd_mps2**2 * np.eye(2)
    xp = np.empty((B, T, d))
    Pp = np.empty((B, T, d, d))
    xf = np.empty((B, T, d))
    Pf = np.empty((B, T, d, d))
    eye = np.eye(d)
    for k in range(T):
        if k > 0:
            x = x @ F.T
            P = F @ P @ F.T + Q
        xp[:, k], Pp[:, k] = x, P
        m = obs[:, k]
        if m.any():
            Pm, xm = P[m], x[m]
            Rk = RR[m, k]
            S = Pm[:, :2, :2] + Rk
            K = np.linalg.solve(S, Pm[:, :2, :]).transpose(0, 2, 1)  # (b, d, 2) = P Hᵀ S⁻¹
            innov = zz[m, k] - xm[:, :2]
            x = x.copy()
            P = P.copy()
            x[m] = xm + np.einsum("bij,bj->bi", K, innov)
            IKH = eye[None] - K @ Hm[None]
            P[m] = IKH @ Pm @ IKH.transpose(0, 2, 1) + K @ Rk @ K.transpose(0, 2, 1)
        xf[:, k], Pf[:, k] = x, P
    if not smooth:
        return xf, Pf
    xs = xf.copy()
    Ps = Pf.copy()
    for k in range(T - 2, -1, -1):
        # C = Pf Fᵀ Pp[k+1]⁻¹, via a solve on the symmetric Pp
        C = np.linalg.solve(Pp[:, k + 1], (Pf[:, k] @ F.T).transpose(0, 2, 1)).transpose(0, 2, 1)
        xs[:, k] = xf[:, k] + np.einsum("bij,bj->bi", C, xs[:, k + 1] - xp[:, k + 1])
        Ps[:, k] = Pf[:, k] + C @ (Ps[:, k + 1] - Pp[:, k + 1]) @ C.transpose(0, 2, 1)
    return xs, Ps
