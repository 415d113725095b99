"""Temporal stabilisation of per-frame homographies (runs once per game, no pixels).

State: the rink positions (m) of four fixed image points in the lower part of the frame — a
well-behaved 8-number parameterisation of an image→rink homography (unlike its entries).
Motion: the inter-frame registrations (image i−1 → image i) move the state exactly, so a
panning or zooming camera is followed without lag; the landmark measurements correct the
drift. Steps:

1. consensus outlier rejection: a measurement that disagrees (after registration) with most
   of its measured neighbours is dropped;
2. a forward and a backward Kalman filter (isotropic variance, m²) with innovation gating and
   re-initialisation after repeated rejections (a cut that registration missed), fused as a
   two-filter smoother;
3. frames reached only through registration are ``propagated`` (until their uncertainty
   exceeds ``max_sigma_m``); short gaps with no registration between two measured frames are
   ``interpolated`` in the state space; the rest are ``missing``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.homography.consistency import CentreCheckConfig, camera_centres, centre_deviation
from tasks.homography.geometry import apply_h, metres_per_pixel
from tasks.homography.types import FrameHomography, FrameStatus, HomographySeries, LocalisationError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StabilizeConfig:
    """Tuning of :func:`stabilize`.

    Attributes:
        interframe_sigma_px: 1-σ error of one inter-frame registration at the control points (px).
        meas_floor_m: smallest 1-σ error assumed for a measurement (m).
        gate_sigma: innovation gate (in σ) for accepting a measurement.
        reinit_after: consecutive rejected measurements after which a filter restarts.
        consensus_window: frames each side compared in the outlier pass.
        consensus_floor_m: agreement tolerance added to the statistical one (m).
        max_sigma_m: propagated frames less certain than this become ``missing``.
        max_interp_gap: longest gap (frames) bridged by interpolation without registration.
        max_interp_step_m: largest mean state change per frame allowed for interpolation.
        centre_max_dev_m: None (off, the default) or the camera-centre check: a measurement whose
            decomposed camera centre is further than this (m) from the median centre of the
            measured frames within ``centre_window_frames`` each side is dropped before
            filtering (:mod:`tasks.homography.consistency`; docs/benchmarks/homography.md,
            Round 11).
        centre_window_frames: half-width (frames) of that check's window.
    """

    interframe_sigma_px: float = 0.3
    meas_floor_m: float = 0.05
    gate_sigma: float = 4.0
    reinit_after: int = 3
    consensus_window: int = 8
    consensus_floor_m: float = 0.3
    max_sigma_m: float = 1.5
    max_interp_gap: int = 12
    max_interp_step_m: float = 0.6
    centre_max_dev_m: float | None = None
    centre_window_frames: int = 300

    def __post_init__(self) -> None:
        pos = ("interframe_sigma_px", "meas_floor_m", "gate_sigma", "consensus_floor_m", "max_sigma_m", "max_interp_step_m")
        for name in pos:
            if not getattr(self, name) > 0:
                raise LocalisationError(f"StabilizeConfig.{name} must be positive, got {getattr(self, name)}")
        if self.centre_max_dev_m is not None and not self.centre_max_dev_m > 0:
            raise LocalisationError(f"StabilizeConfig.centre_max_dev_m must be None or positive, got {self.centre_max_dev_m}")
        if self.centre_window_frames < 1:
            raise LocalisationError(f"StabilizeConfig.centre_window_frames must be >= 1, got {self.centre_window_frames}")
        if self.reinit_after < 1 or self.consensus_window < 1 or self.max_interp_gap < 0:
            raise LocalisationError(f"StabilizeConfig: need reinit_after>=1, consensus_window>=1, max_interp_gap>=0; got {self}")


def centre_outliers(
    measured: Sequence[FrameHomography], usable: npt.NDArray[np.bool_], image_wh: tuple[int, int],
    max_dev_m: float, window_frames: int,
) -> npt.NDArray[np.bool_]:
    """(F,) measurements whose camera centre is more than ``max_dev_m`` from the window's median
    centre of the ``usable`` measurements (unknown deviation: kept)."""
    H = np.full((len(measured), 3, 3), np.nan)
    for i in np.flatnonzero(usable).tolist():
        H[i] = np.asarray(measured[i].H, dtype=np.float64)
    dev = centre_deviation(camera_centres(H, image_wh), usable, CentreCheckConfig(window_frames=window_frames))
    with np.errstate(invalid="ignore"):
        return np.asarray(dev > max_dev_m, dtype=bool)


def control_points(image_wh: tuple[int, int]) -> FloatArray:
    """(4, 2) image points whose rink positions parameterise a homography."""
    w, h = image_wh
    return np.array([[0.25 * w, 0.6 * h], [0.75 * w, 0.6 * h], [0.75 * w, 0.92 * h], [0.25 * w, 0.92 * h]])


def _h_from_state(P: FloatArray, x: FloatArray) -> FloatArray | None:
    """Image→rink homography through control points ``P`` (4, 2) landing on state ``x`` (8,)."""
    if not np.isfinite(x).all():
        return None
    try:
        H = _dlt4(P, x.reshape(4, 2))
    except np.linalg.LinAlgError:
        return None
    return H if np.isfinite(H).all() else None


def _dlt4(src: FloatArray, dst: FloatArray) -> FloatArray:
    A = np.zeros((8, 8))
    b = np.zeros(8)
    for k, ((x, y), (u, v)) in enumerate(zip(src, dst, strict=True)):
        A[2 * k] = [x, y, 1, 0, 0, 0, -u * x, -u * y]
        A[2 * k + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y]
        b[2 * k], b[2 * k + 1] = u, v
    h = np.linalg.solve(A, b)
    return np.append(h, 1.0).reshape(3, 3)


def _state(H: FloatArray, P: FloatArray) -> FloatArray | None:
    x = apply_h(H, P)
    return x.reshape(-1) if np.isfinite(x).all() else None


def _check_inputs(measured: Sequence[FrameHomography], interframe: Sequence[npt.ArrayLike | None]) -> list[FloatArray | None]:
    if len(measured) != len(interframe):
        raise LocalisationError(
            f"stabilize: measured ({len(measured)} frames) and interframe ({len(interframe)}) differ in length"
        )
    out: list[FloatArray | None] = []
    for i, M in enumerate(interframe):
        if M is None:
            out.append(None)
            continue
        Ma = np.asarray(M, dtype=np.float64)
        if Ma.shape != (3, 3):
            raise LocalisationError(f"stabilize: interframe[{i}] must be 3×3 or None, got shape {Ma.shape}")
        if not np.isfinite(Ma).all() or abs(np.linalg.det(Ma)) < 1e-12:
            out.append(None)
        else:
            out.append(Ma / Ma[2, 2])
    return out


def stabilize(
    measured: Sequence[FrameHomography],
    interframe: Sequence[npt.ArrayLike | None],
    *,
    image_wh: tuple[int, int],
    config: StabilizeConfig = StabilizeConfig(),
) -> HomographySeries:
    """Stabilised homographies for a whole clip.

    Args:
        measured: (F,) per-frame measurements from :func:`tasks.homography.measure_frame`.
        interframe: (F,) ``interframe[i]`` maps image i−1 → image i (3×3) or None (cut, failed
            registration, or unknown for the first frame).
        image_wh: full-resolution (width, height).
    Returns:
        A :class:`HomographySeries` (F frames).
    """
    F = len(measured)
    Ms = _check_inputs(measured, interframe)
    if len(image_wh) != 2 or min(image_wh) <= 0:
        raise LocalisationError(f"stabilize: image_wh must be (width, height) > 0, got {image_wh}")
    P = control_points(image_wh)
    centre = P.mean(axis=0, keepdims=True)
    n_lm = np.array([m.n_landmarks for m in measured], dtype=np.int32)
    n_in = np.array([m.n_inliers for m in measured], dtype=np.int32)
    rmse = np.array([m.reproj_rmse_m for m in measured], dtype=np.float64)
    if F == 0:
        return HomographySeries(np.zeros((0, 3, 3)), np.zeros(0, dtype="<U12"), n_lm, n_in, rmse, np.zeros(0))

    # measurements in state space
    z = np.full((F, 8), np.nan)
    R = np.full(F, np.inf)
    mpp = np.full(F, np.nan)
    for i, m in enumerate(measured):
        if m.H is None:
            continue
        s = _state(m.H, P)
        if s is None:
            continue
        z[i] = s
        n_eff = max(m.n_inliers - 3, 1)
        sig = max(m.reproj_rmse_m if math.isfinite(m.reproj_rmse_m) else 0.0, config.meas_floor_m)
        R[i] = sig**2 * max(1.0, 8.0 / n_eff)
        mpp[i] = float(metres_per_pixel(m.H, centre)[0])
    has_z = np.isfinite(R)
    if config.centre_max_dev_m is not None and has_z.any():
        has_z &= ~centre_outliers(measured, has_z, image_wh, config.centre_max_dev_m, config.centre_window_frames)
    has_z &= _consensus(z, R, has_z, Ms, P, mpp, config)

    xf, Vf, acc_f = _filter(z, R, has_z, Ms, P, config, forward=True)
    xb, Vb, acc_b = _filter(z, R, has_z, Ms, P, config, forward=False)
    # two-filter fusion: forward (with z_i) and backward prediction (without z_i) → use the
    # backward filtered value minus its measurement via information subtraction
    H_out = np.full((F, 3, 3), np.nan)
    status = np.full(F, FrameStatus.MISSING.value, dtype="<U12")
    sigma = np.full(F, np.nan)
    x_s = np.full((F, 8), np.nan)
    V_s = np.full(F, np.inf)
    for i in range(F):
        info, acc = 0.0, np.zeros(8)
        if np.isfinite(Vf[i]):
            info += 1 / Vf[i]
            acc += xf[i] / Vf[i]
        if np.isfinite(Vb[i]):
            # remove the measurement counted in both filters
            inf_b = 1 / Vb[i]
            vec_b = xb[i] / Vb[i]
            if acc_b[i] and acc_f[i] and np.isfinite(Vf[i]):
                inf_b -= 1 / R[i]
                vec_b = vec_b - z[i] / R[i]
            if inf_b > 1e-12:
                info += inf_b
                acc += vec_b
        if info > 0:
            x_s[i] = acc / info
            V_s[i] = 1 / info
    accepted = acc_f | acc_b
    for i in range(F):
        if not np.isfinite(V_s[i]):
            continue
        if not accepted[i] and math.sqrt(V_s[i]) > config.max_sigma_m:
            continue
        H = _h_from_state(P, x_s[i])
        if H is None:
            continue
        H_out[i] = H
        sigma[i] = math.sqrt(V_s[i])
        status[i] = FrameStatus.MEASURED.value if accepted[i] else FrameStatus.PROPAGATED.value
    _interpolate(H_out, status, sigma, x_s, P, config)
    return HomographySeries(H_out, status, n_lm, n_in, rmse, sigma)


def _motion_state(x: FloatArray, P: FloatArray, M_inv_P: FloatArray) -> FloatArray | None:
    """State after a registration: rink positions of ``M_inv_P`` (the control points seen in
    the other frame) under the homography of state ``x``."""
    H = _h_from_state(P, x)
    if H is None:
        return None
    return _state(H, M_inv_P)


def _filter(
    z: FloatArray, R: FloatArray, has_z: npt.NDArray[np.bool_], Ms: list[FloatArray | None], P: FloatArray,
    config: StabilizeConfig, *, forward: bool,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """One Kalman pass. Returns filtered states (F, 8), variances (F,), accepted-measurement mask."""
    F = len(z)
    xs = np.full((F, 8), np.nan)
    Vs = np.full(F, np.inf)
    acc = np.zeros(F, dtype=bool)
    order = range(F) if forward else range(F - 1, -1, -1)
    x: FloatArray | None = None
    V = math.inf
    rejected = 0
    centre = P.mean(axis=0, keepdims=True)
    prev = -1
    for i in order:
        if x is not None and prev >= 0:
            # motion from frame prev to frame i
            M = Ms[i] if forward else Ms[prev]
            if M is None:
                x, V = None, math.inf
            else:
                # forward: image i−1 → i is M, control points of frame i seen in i−1: M⁻¹ P
                # backward: image i → i+1 is M, control points of frame i seen in i+1: M P
                pts = apply_h(np.linalg.inv(M), P) if forward else apply_h(M, P)
                H = _h_from_state(P, x)
                nx = _state(H, pts) if H is not None else None
                if nx is None:
                    x, V = None, math.inf
                else:
                    Hn = _h_from_state(P, nx)
                    mpp = float(metres_per_pixel(Hn, centre)[0]) if Hn is not None else math.nan
                    q = (config.interframe_sigma_px * mpp) ** 2 if math.isfinite(mpp) else math.inf
                    x, V = nx, V + q
        if has_z[i]:
            if x is None or not math.isfinite(V):
                x, V, rejected = z[i].copy(), float(R[i]), 0
                acc[i] = True
            else:
                innov = z[i] - x
                d2 = float(np.mean(innov**2)) / (V + R[i])
                if d2 <= config.gate_sigma**2:
                    K = V / (V + R[i])
                    x = x + K * innov
                    V = (1 - K) * V
                    acc[i] = True
                    rejected = 0
                else:
                    rejected += 1
                    if rejected >= config.reinit_after:
                        x, V, rejected = z[i].copy(), float(R[i]), 0
                        acc[i] = True
        if x is not None:
            xs[i] = x
            Vs[i] = V
        prev = i
    return xs, Vs, acc


def _consensus(
    z: FloatArray, R: FloatArray, has_z: npt.NDArray[np.bool_], Ms: list[FloatArray | None], P: FloatArray,
    mpp: FloatArray, config: StabilizeConfig,
) -> npt.NDArray[np.bool_]:
    """(F,) False for measurements that disagree with most comparable measured neighbours."""
    F = len(z)
    keep = np.ones(F, dtype=bool)
    # cumulative registration within unbroken segments: G[i] maps image of segment start → i
    G: list[FloatArray | None] = [None] * F
    seg = np.zeros(F, dtype=np.int64)
    for i in range(F):
        if i == 0 or Ms[i] is None:
            G[i] = np.eye(3)
            seg[i] = i
        else:
            g = Ms[i] @ G[i - 1]  # type: ignore[operator]
            G[i] = g / g[2, 2]
            seg[i] = seg[i - 1]
    idx = np.flatnonzero(has_z).tolist()
    q_px = config.interframe_sigma_px
    for i in idx:
        Gi_inv = np.linalg.inv(G[i])  # type: ignore[arg-type]
        agree = total = 0
        for j in idx:
            if j == i or abs(j - i) > config.consensus_window or seg[j] != seg[i]:
                continue
            Hj = _h_from_state(P, z[j])
            if Hj is None:
                continue
            # control points of frame i in frame j: G_j G_i⁻¹ P
            pts = apply_h(G[j] @ Gi_inv, P)  # type: ignore[operator]
            pred = _state(Hj, pts)
            if pred is None:
                continue
            d = math.sqrt(float(np.mean((pred - z[i]) ** 2)))
            drift = (q_px * mpp[i]) ** 2 * abs(j - i)
            tol = 3.0 * math.sqrt(R[i] + R[j] + drift) + config.consensus_floor_m
            total += 1
            agree += d <= tol
        if total >= 2 and agree < total / 2:
            keep[i] = False
    return keep


def _interpolate(
    H_out: FloatArray, status: npt.NDArray[np.str_], sigma: FloatArray, x_s: FloatArray, P: FloatArray,
    config: StabilizeConfig,
) -> None:
    """Fill short gaps between two frames with homographies, in place (state-space lerp)."""
    F = len(status)
    have = np.flatnonzero(status != FrameStatus.MISSING.value)
    for a, b in itertools.pairwise(have.tolist()):
        gap = int(b - a - 1)
        if gap == 0 or gap > config.max_interp_gap:
            continue
        xa = _state(H_out[a], P)
        xb = _state(H_out[b], P)
        if xa is None or xb is None:
            continue
        step = math.sqrt(float(np.mean((xb - xa) ** 2))) / (b - a)
        if step > config.max_interp_step_m:
            continue  # a jump between the anchors: probably a cut, do not bridge it
        for i in range(a + 1, b):
            t = (i - a) / (b - a)
            x = (1 - t) * xa + t * xb
            H = _h_from_state(P, x)
            if H is None:
                continue
            H_out[i] = H
            status[i] = FrameStatus.INTERPOLATED.value
            sigma[i] = float(max(sigma[a], sigma[b]) + step * min(i - a, b - i))
            x_s[i] = x
    assert len(status) == F
