"""Constant-velocity Kalman filter, and the two motion spaces the tracker uses.

State ``x = [p_1..p_n, v_1..v_n]`` (``n`` positions, their rates). The filter itself knows
nothing about pixels or metres: the caller passes the process noise ``Q`` to :meth:`predict`
and the measurement noise ``R`` to :meth:`update`, so the same class serves

* the **rink** model: foot point ``(x_m, y_m)`` in metres, noise from skating acceleration, and
  a measurement noise obtained by pushing the foot-pixel noise through the homography's
  Jacobian (far players are noisier in metres than near ones);
* the **pixel** model: foot point ``(u, v)`` and box size ``(w, h)`` in pixels, noise scaled by
  the box height (as in SORT / ByteTrack), used for the box size always and for the position
  when a frame has no homography.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from tasks.tracking.errors import TrackingInputError

FloatArray = npt.NDArray[np.float64]


class ConstantVelocityKF:
    """Kalman filter with ``ndim`` positions and ``ndim`` velocities.

    Args:
        z0: (ndim,) first measured position.
        pos_std: (ndim,) standard deviation of that first position.
        vel_std: (ndim,) prior standard deviation of the (unknown) velocity.
    """

    __slots__ = ("cov", "mean", "ndim")

    def __init__(self, z0: npt.ArrayLike, pos_std: npt.ArrayLike, vel_std: npt.ArrayLike) -> None:
        z = np.asarray(z0, dtype=float).reshape(-1)
        if not np.isfinite(z).all():
            raise TrackingInputError("Kalman z0", "finite position", z.tolist())
        self.ndim = len(z)
        self.mean: FloatArray = np.concatenate([z, np.zeros(self.ndim)])
        std = np.concatenate([np.broadcast_to(pos_std, self.ndim), np.broadcast_to(vel_std, self.ndim)])
        self.cov: FloatArray = np.diag(np.square(std).astype(float))

    @property
    def position(self) -> FloatArray:
        """(ndim,) current position estimate."""
        return self.mean[: self.ndim]

    @property
    def velocity(self) -> FloatArray:
        """(ndim,) current velocity estimate (units per second)."""
        return self.mean[self.ndim :]

    @property
    def position_cov(self) -> FloatArray:
        """(ndim, ndim) covariance of the position."""
        return self.cov[: self.ndim, : self.ndim]

    def predict(self, F: FloatArray, Q: FloatArray) -> None:
        """Advance one step with transition ``F`` and process noise ``Q`` (2n, 2n), see
        :func:`constant_velocity_model`."""
        self.mean = F @ self.mean
        self.cov = F @ self.cov @ F.T + Q

    def innovation(self, z: npt.ArrayLike, R: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Residual ``z − p`` (ndim,) and its covariance ``S = P_pp + R`` (ndim, ndim)."""
        return np.asarray(z, dtype=float) - self.position, self.position_cov + R

    def mahalanobis_sq(self, z: FloatArray, R: FloatArray) -> FloatArray:
        """Squared Mahalanobis distances (M,) of measurements ``z`` (M, ndim), each with noise R."""
        S = self.position_cov + R
        d = np.atleast_2d(z) - self.position
        sol = np.linalg.solve(S, d.T)
        return np.einsum("ij,ji->i", d, sol)

    def update(self, z: npt.ArrayLike, R: FloatArray) -> None:
        """Fuse a measured position ``z`` (ndim,) with noise covariance ``R`` (ndim, ndim)."""
        y, S = self.innovation(z, R)
        PHt = self.cov[:, : self.ndim]  # P Hᵀ with H = [I 0]
        K = PHt @ _inv_spd(S)  # (2n, n); S is symmetric
        self.mean = self.mean + K @ y
        self.cov = self.cov - K @ PHt.T
        self.cov = 0.5 * (self.cov + self.cov.T)


def _inv_spd(S: FloatArray) -> FloatArray:
    """Inverse of a small symmetric positive-definite matrix (closed form for 2×2)."""
    if S.shape == (2, 2):
        a, b, d = S[0, 0], S[0, 1], S[1, 1]
        det = a * d - b * b
        return np.array([[d, -b], [-b, a]]) / det
    return np.asarray(np.linalg.inv(S), dtype=np.float64)


def constant_velocity_model(ndim: int, dt: float, accel_std: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Transition ``F`` and process noise ``Q`` (2n, 2n) for ``dt`` seconds of white-noise
    acceleration with std ``accel_std`` (ndim,) per position axis."""
    if not dt > 0:
        raise TrackingInputError("dt", "a positive time step in seconds", dt)
    eye = np.eye(ndim)
    F = np.block([[eye, dt * eye], [np.zeros((ndim, ndim)), eye]])
    q = np.diag(np.square(np.broadcast_to(np.asarray(accel_std, dtype=float), ndim)))
    Q = np.block([[q * dt**4 / 4, q * dt**3 / 2], [q * dt**3 / 2, q * dt**2]])
    return F, Q


def homography_jacobian(H: FloatArray, uv: FloatArray) -> FloatArray:
    """Jacobians of the image→rink map at pixels ``uv`` (N, 2): returns (N, 2, 2), m per px."""
    p = np.c_[uv, np.ones(len(uv))] @ H.T  # (N, 3)
    w = p[:, 2]
    x = p[:, 0] / w
    y = p[:, 1] / w
    J = np.empty((len(uv), 2, 2))
    J[:, 0, 0] = (H[0, 0] - x * H[2, 0]) / w
    J[:, 0, 1] = (H[0, 1] - x * H[2, 1]) / w
    J[:, 1, 0] = (H[1, 0] - y * H[2, 0]) / w
    J[:, 1, 1] = (H[1, 1] - y * H[2, 1]) / w
    return J


def rink_measurement_cov(H: FloatArray, foot_uv: FloatArray, box_h: FloatArray,
                         rel_std: float, min_std_px: float,
                         v_scale: FloatArray | None = None) -> FloatArray:
    """Measurement covariances (N, 2, 2) in m² of foot points seen at ``foot_uv`` (N, 2) px.

    The foot pixel's noise has std ``σ = max(rel_std · box_h, min_std_px)`` across and
    ``σ · v_scale`` (N,) along the image's vertical (a box whose lower part is hidden behind
    someone has an unreliable bottom edge); it is mapped to the ice through the local Jacobian
    ``J`` of ``H``: ``R = J diag(σ², σ² v_scale²) Jᵀ``.
    """
    J = homography_jacobian(H, foot_uv)
    s2 = np.maximum(rel_std * box_h, min_std_px) ** 2
    vs2 = np.ones(len(foot_uv)) if v_scale is None else np.square(v_scale)
    Js = J * np.stack([s2, s2 * vs2], axis=1)[:, None, :]  # J · diag
    return np.einsum("nij,nkj->nik", Js, J)
