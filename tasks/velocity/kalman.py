"""Constant-velocity / constant-acceleration Kalman filter with RTS smoothing, batched.

Many segments are smoothed in lock-step (a leading batch axis) so a whole game costs one
pass over its longest segment rather than one Python loop per track. Missing frames are
prediction-only steps (gaps bridged); splitting long gaps is the caller's job.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view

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
    q_scale: npt.ArrayLike | None = None,
    v_jump_var: npt.ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Kalman filter + Rauch–Tung–Striebel smoother over batches of position sequences.

    Args:
        z: (B, T, 2) measured positions in metres (ignored where not observed).
        R: (B, T, 2, 2) measurement covariances in m² (ignored where not observed).
        observed: (B, T) bool; the first step of each sequence must be observed.
        dt: seconds per step.
        model: ``cv`` or ``ca``; ``q`` its spectral density (see :func:`motion_model`).
        smooth: False returns the causal (forward-filtered) states instead of the smoothed.
        q_scale: None, or (B, T) factors on the process noise of the step *into* each frame
            (column 0 unused): a large factor lets the state change quickly there (see
            :func:`student_t_smooth`).
        v_jump_var: None, or (B, T) extra velocity variance (m²/s², per axis) added on the step
            *into* each frame (column 0 unused): a velocity jump there — a hit or a stop found
            by :func:`velocity_steps` — costs the smoother nothing, while the rest of the
            segment keeps the process noise ``q``.

    Returns:
        ``(x, P)``: smoothed states (B, T, d) and covariances (B, T, d, d), d = 4 or 6.
    """
    xs, Ps, _, _ = _rts(z, R, observed, dt, model, q, v0_sd_mps, a0_sd_mps2, smooth, q_scale,
                        v_jump_var=v_jump_var)
    return xs, Ps


def log_likelihood(
    z: npt.ArrayLike, R: npt.ArrayLike, observed: npt.ArrayLike, dt: float, model: str = "cv", q: float = 0.3,
    skip: int = 2,
) -> FloatArray:
    """Gaussian innovation log-likelihood (B,) of each sequence under the motion model with
    process-noise density ``q`` (inputs as :func:`rts_smooth`): the marginal likelihood used to
    pick ``q`` per track. The first ``skip`` steps are left out (the velocity prior is diffuse,
    so they say little about ``q``)."""
    return _rts(z, R, observed, dt, model, q, 10.0, 5.0, False, None, skip)[3]


def _rts(
    z: npt.ArrayLike, R: npt.ArrayLike, observed: npt.ArrayLike, dt: float, model: str, q: float,
    v0_sd_mps: float, a0_sd_mps2: float, smooth: bool, q_scale: npt.ArrayLike | None, ll_skip: int = 2,
    v_jump_var: npt.ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray]:
    """:func:`rts_smooth`, plus the lag-one smoothed cross-covariances Cov(x_k+1, x_k) (B, T−1,
    d, d) when ``smooth`` (None otherwise) and the innovation log-likelihood (B,) from step
    ``ll_skip`` on."""
    zz = np.asarray(z, dtype=float)
    RR = np.asarray(R, dtype=float)
    obs = np.asarray(observed, dtype=bool)
    B, T = obs.shape
    F, Q = motion_model(model, dt, q)
    d = F.shape[0]
    qs = np.ones((B, T)) if q_scale is None else np.broadcast_to(np.asarray(q_scale, dtype=float), (B, T))
    vj = None if v_jump_var is None else np.broadcast_to(np.asarray(v_jump_var, dtype=float), (B, T))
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
    ll = np.zeros(B)
    for k in range(T):
        if k > 0:
            x = x @ F.T
            P = F @ P @ F.T + qs[:, k, None, None] * Q
            if vj is not None and (vj[:, k] > 0).any():
                P = P.copy()
                P[:, 2, 2] += vj[:, k]
                P[:, 3, 3] += vj[:, k]
        xp[:, k], Pp[:, k] = x, P
        m = obs[:, k]
        if m.any():
            Pm, xm = P[m], x[m]
            Rk = RR[m, k]
            S = Pm[:, :2, :2] + Rk
            K = np.linalg.solve(S, Pm[:, :2, :]).transpose(0, 2, 1)  # (b, d, 2) = P Hᵀ S⁻¹
            innov = zz[m, k] - xm[:, :2]
            if k >= ll_skip:
                sol = np.linalg.solve(S, innov[..., None])[..., 0]
                ll[m] -= 0.5 * (np.einsum("bi,bi->b", innov, sol) + np.log(np.linalg.det(S)) + 2 * np.log(2 * np.pi))
            x = x.copy()
            P = P.copy()
            x[m] = xm + np.einsum("bij,bj->bi", K, innov)
            IKH = eye[None] - K @ Hm[None]
            P[m] = IKH @ Pm @ IKH.transpose(0, 2, 1) + K @ Rk @ K.transpose(0, 2, 1)
        xf[:, k], Pf[:, k] = x, P
    if not smooth:
        return xf, Pf, None, ll
    xs = xf.copy()
    Ps = Pf.copy()
    cross = np.empty((B, max(T - 1, 0), d, d))
    for k in range(T - 2, -1, -1):
        # C = Pf Fᵀ Pp[k+1]⁻¹, via a solve on the symmetric Pp
        C = np.linalg.solve(Pp[:, k + 1], (Pf[:, k] @ F.T).transpose(0, 2, 1)).transpose(0, 2, 1)
        xs[:, k] = xf[:, k] + np.einsum("bij,bj->bi", C, xs[:, k + 1] - xp[:, k + 1])
        Ps[:, k] = Pf[:, k] + C @ (Ps[:, k + 1] - Pp[:, k + 1]) @ C.transpose(0, 2, 1)
        cross[:, k] = Ps[:, k + 1] @ C.transpose(0, 2, 1)  # Cov(x_k+1, x_k | all)
    return xs, Ps, cross, ll


def student_t_smooth(
    z: npt.ArrayLike,
    R: npt.ArrayLike,
    observed: npt.ArrayLike,
    dt: float,
    model: str = "cv",
    q: float = 0.3,
    dof: float = 3.0,
    n_iter: int = 3,
    max_scale: float = 1e4,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """RTS smoother whose process noise is Student-t (heavy-tailed) rather than Gaussian, by EM.

    A skater's velocity changes smoothly most of the time and abruptly at a hit, a stop or a
    sharp turn; one Gaussian process noise must either blur the abrupt changes over a second or
    let the jitter through everywhere. As a Gaussian scale mixture, Student-t noise with
    ``dof`` degrees of freedom gives every step its own process-noise factor ``s_k``; EM
    alternates the smoother (E-step, with the lag-one covariances) and
    ``s_k = (dof + δ_k) / (dof + d)``, ``δ_k = tr(Q⁻¹ E[w_k w_kᵀ])`` for the smoothed process
    noise ``w_k = x_k − F x_k−1`` (the M-step of the scale-mixture weights), ``n_iter`` times.

    Args:
        z, R, observed, dt, model, q: as :func:`rts_smooth`.
        dof: degrees of freedom ν > 0 (small = heavy tails; ν → ∞ is the Gaussian smoother).
        n_iter: EM iterations after the first (Gaussian) pass.
        max_scale: cap on ``s_k``.

    Returns:
        ``(x, P, s)``: smoothed states (B, T, d), covariances (B, T, d, d) and the process
        noise factors (B, T) of the last pass (column 0 is 1).
    """
    if not dof > 0:
        raise InvalidArgumentError("dof", dof, "> 0")
    if n_iter < 0:
        raise InvalidArgumentError("n_iter", n_iter, "≥ 0")
    obs = np.asarray(observed, dtype=bool)
    B, T = obs.shape
    F, Q = motion_model(model, dt, q)
    d = F.shape[0]
    Qinv = np.linalg.inv(Q)
    scale = np.ones((B, T))
    xs, Ps, cross, _ = _rts(z, R, obs, dt, model, q, 10.0, 5.0, True, scale)
    for _ in range(n_iter):
        if T < 2 or cross is None:
            break
        w = xs[:, 1:] - xs[:, :-1] @ F.T  # (B, T-1, d)
        FP = F[None, None] @ cross.transpose(0, 1, 3, 2)  # F Cov(x_k, x_k+1)
        Ew = (np.einsum("bti,btj->btij", w, w) + Ps[:, 1:] + F[None, None] @ Ps[:, :-1] @ F.T[None, None]
              - FP - FP.transpose(0, 1, 3, 2))
        delta = np.einsum("ij,btji->bt", Qinv, Ew)
        scale[:, 1:] = np.clip((dof + delta) / (dof + d), 1e-3, max_scale)
        xs, Ps, cross, _ = _rts(z, R, obs, dt, model, q, 10.0, 5.0, True, scale)
    return xs, Ps, scale


def velocity_steps(
    z: npt.ArrayLike,
    observed: npt.ArrayLike,
    fps: float,
    window: int = 8,
    min_step_mps: float = 2.0,
    min_z: float = 5.0,
    R: npt.ArrayLike | None = None,
    gain: float = 1.0,
) -> FloatArray:
    """Abrupt velocity changes (hits, stops) in batches of position sequences, as the extra
    velocity variance :func:`rts_smooth` takes as ``v_jump_var``.

    At every frame ``k`` a straight line is fitted (least squares, observed frames only) to the
    positions of ``[k − window, k]`` and another to ``[k, k + window]``; where the two speeds
    differ by at least ``min_step_mps`` and the velocity difference is ``min_z`` standard errors
    (from ``R``'s mean variance; 0.05 m without it) away from zero, and the frame is the
    largest such change within ``± window`` frames, the step into ``k`` gets the variance
    ``gain · |Δv|²`` (per axis). A plain smoother spreads a hit's 5 m/s drop over a second
    before and after it; with the jump variance there, it keeps the speed up to the contact.

    Args:
        z: (B, T, 2) positions (m); observed: (B, T) bool; fps: frames per second.
        window: frames on each side (≥ 3). R: (B, T, 2, 2) measurement covariances or None.

    Returns:
        (B, T) jump variances (m²/s²), 0 where no step was found.
    """
    if window < 3:
        raise InvalidArgumentError("window", window, "≥ 3")
    zz = np.nan_to_num(np.asarray(z, dtype=float))
    obs = np.asarray(observed, dtype=bool)
    B, T = obs.shape
    out = np.zeros((B, T))
    if 2 * window + 1 > T:
        return out
    w = obs.astype(float)
    t = np.arange(T, dtype=float)[None, :]

    def csum(a: FloatArray) -> FloatArray:
        c = np.zeros((B, T + 1, *a.shape[2:]))
        c[:, 1:] = np.cumsum(a, axis=1)
        return c

    cw, ct, ctt = csum(w), csum(w * t), csum(w * t * t)
    cx = csum(w[..., None] * zz)
    ctx = csum((w * t)[..., None] * zz)
    k = np.arange(window, T - window)

    def slope(lo: npt.NDArray[np.int64], hi: npt.NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        n = cw[:, hi] - cw[:, lo]
        st, stt = ct[:, hi] - ct[:, lo], ctt[:, hi] - ctt[:, lo]
        sx, stx = cx[:, hi] - cx[:, lo], ctx[:, hi] - ctx[:, lo]
        den = n * stt - st**2
        with np.errstate(invalid="ignore", divide="ignore"):
            b = (n[..., None] * stx - st[..., None] * sx) / den[..., None]
            var_unit = n / den  # slope variance per unit position variance
        ok = n >= max(3, window // 2 + 1)
        b = np.where(ok[..., None], b, np.nan)
        return b * fps, np.where(ok, var_unit, np.nan) * fps**2

    vl, varl = slope(k - window, k + 1)
    vr, varr = slope(k, k + window + 1)
    if R is None:
        pos_var = np.full((B, len(k)), 0.05**2)
    else:
        RR = np.asarray(R, dtype=float)
        tr = np.where(obs, np.trace(RR, axis1=2, axis2=3) / 2.0, np.nan)
        with np.errstate(invalid="ignore"):
            mean_tr = np.nanmean(np.where(obs, tr, np.nan), axis=1, keepdims=True)
        pos_var = np.broadcast_to(np.nan_to_num(mean_tr, nan=0.05**2), (B, len(k)))
    dv = vr - vl
    dspeed = np.abs(np.hypot(vr[..., 0], vr[..., 1]) - np.hypot(vl[..., 0], vl[..., 1]))
    with np.errstate(invalid="ignore", divide="ignore"):
        zscore = np.hypot(dv[..., 0], dv[..., 1]) / np.sqrt(pos_var * (varl + varr))
    cand = np.nan_to_num(dspeed) >= min_step_mps
    cand &= np.nan_to_num(zscore) >= min_z
    score = np.where(cand, dspeed, 0.0)
    # non-maximum suppression within ± window
    pad = np.pad(score, ((0, 0), (window, window)))
    local_max = sliding_window_view(pad, 2 * window + 1, axis=1).max(axis=2)
    keep = cand & (score >= local_max)
    out[:, k] = np.where(keep, gain * np.nan_to_num(np.hypot(dv[..., 0], dv[..., 1])) ** 2, 0.0)
    return out
