"""Foot point → rink metres, and the pixel → metre Jacobian used for uncertainty.

The foot point is the image point taken as the skate contact with the ice. Two choices:

* ``bottom_centre`` — ((x1 + x2) / 2, y2), the published estimate.
* ``robust`` — per track, compensates stride-widened boxes: when a box is wider than the
  track's running median width, one leg is extended sideways and the bottom-centre is pulled
  towards it. Three candidates are considered — the bottom-centre and the points half a
  median width in from either side (``x1 + w/2``, ``x2 − w/2``) — and the one closest to the
  track's local trend (median of the neighbouring chosen points) is kept. ``v`` stays ``y2``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.ndimage import median_filter

from tasks.velocity.errors import NonFinitePositionError
from tasks.velocity.errors import VelocityArgumentError as InvalidArgumentError

FloatArray = npt.NDArray[np.float64]
FootPoint = Literal["bottom_centre", "robust"]
FOOT_POINTS: tuple[str, ...] = ("bottom_centre", "robust", "tracker")


def bottom_centre(xyxy: npt.ArrayLike) -> FloatArray:
    """(N, 4) boxes x1, y1, x2, y2 → (N, 2) bottom-centre points (u, v) in pixels."""
    b = np.asarray(xyxy, dtype=float).reshape(-1, 4)
    return np.stack([(b[:, 0] + b[:, 2]) / 2.0, b[:, 3]], axis=1)


def robust_foot_points(xyxy: npt.ArrayLike, window: int = 15) -> FloatArray:
    """Stride-compensated foot points for ONE track's boxes in frame order.

    Args:
        xyxy: (N, 4) boxes of one track, sorted by frame.
        window: frames of the running median used for the reference width and the trend.

    Returns:
        (N, 2) foot points (u, v) in pixels.
    """
    b = np.asarray(xyxy, dtype=float).reshape(-1, 4)
    if not np.isfinite(b).all():
        raise NonFinitePositionError("robust_foot_points: boxes contain NaN/inf")
    n = len(b)
    base = bottom_centre(b)
    if n < 3:
        return base
    w = b[:, 2] - b[:, 0]
    size = min(window, n) | 1
    w_ref = np.minimum(median_filter(w, size=size, mode="nearest"), w)
    cands = np.stack([base[:, 0], b[:, 0] + w_ref / 2.0, b[:, 2] - w_ref / 2.0], axis=1)
    # trend from the box centre's running median (robust to the stride outliers), then pick
    # the candidate nearest to it; a second pass refines the trend on the chosen points.
    trend = median_filter(base[:, 0], size=size, mode="nearest")
    u = cands[np.arange(n), np.argmin(np.abs(cands - trend[:, None]), axis=1)]
    trend = median_filter(u, size=size, mode="nearest")
    u = cands[np.arange(n), np.argmin(np.abs(cands - trend[:, None]), axis=1)]
    return np.stack([u, b[:, 3]], axis=1)


def foot_points(xyxy: npt.ArrayLike, method: str = "bottom_centre", window: int = 15) -> FloatArray:
    """(N, 4) boxes of one track (frame order) → (N, 2) foot points by the named method."""
    if method == "bottom_centre":
        return bottom_centre(xyxy)
    if method == "robust":
        return robust_foot_points(xyxy, window=window)
    raise InvalidArgumentError("foot point", method, ", ".join(FOOT_POINTS))


def project_points(H: npt.ArrayLike, uv: npt.ArrayLike) -> FloatArray:
    """Per-point homographies (N, 3, 3) applied to points (N, 2) → (N, 2); NaN where H is NaN."""
    Hs = np.asarray(H, dtype=float).reshape(-1, 3, 3)
    p = np.asarray(uv, dtype=float).reshape(-1, 2)
    homog = np.einsum("nij,nj->ni", Hs, np.concatenate([p, np.ones((len(p), 1))], axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = homog[:, :2] / homog[:, 2:3]
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out


def homography_jacobian(H: npt.ArrayLike, uv: npt.ArrayLike) -> FloatArray:
    """Jacobian d(x, y)/d(u, v) of image → rink homographies at pixel points.

    Args:
        H: (N, 3, 3) image→rink homographies (or one (3, 3) broadcast to all points).
        uv: (N, 2) pixel points.

    Returns:
        (N, 2, 2) metres per pixel; rows x, y and columns u, v. It grows with distance from
        the camera (perspective compression), which is what the uncertainty needs.
    """
    p = np.asarray(uv, dtype=float).reshape(-1, 2)
    Hs = np.asarray(H, dtype=float)
    Hs = np.broadcast_to(Hs, (len(p), 3, 3)) if Hs.shape == (3, 3) else Hs.reshape(-1, 3, 3)
    homog = np.einsum("nij,nj->ni", Hs, np.concatenate([p, np.ones((len(p), 1))], axis=1))
    w = homog[:, 2]
    J = np.empty((len(p), 2, 2))
    for r in range(2):
        for c in range(2):
            J[:, r, c] = (Hs[:, r, c] * w - homog[:, r] * Hs[:, 2, c]) / w**2
    return J


def position_covariance(
    J: npt.ArrayLike, sigma_px: float, reproj_rmse_m: npt.ArrayLike | None = None
) -> FloatArray:
    """(N, 2, 2) position covariance in m² from pixel noise and homography quality.

    ``σ_px² · J Jᵀ`` (isotropic pixel noise of the foot point pushed through the local
    Jacobian) plus ``rmse² · I / 2`` per frame for the homography's own error (the RMSE of a
    2-D residual split over both axes), treated as independent between frames (conservative
    for stabilised homographies, whose error is largely a slow bias that cancels in velocity).
    """
    Jm = np.asarray(J, dtype=float).reshape(-1, 2, 2)
    cov = sigma_px**2 * np.einsum("nij,nkj->nik", Jm, Jm)
    if reproj_rmse_m is not None:
        r = np.nan_to_num(np.asarray(reproj_rmse_m, dtype=float).reshape(-1), nan=0.0)
        cov = cov + (r**2 / 2.0)[:, None, None] * np.eye(2)[None]
    return cov
