"""Foot point → rink metres, and the pixel → metre Jacobian used for uncertainty.

The foot point is the image point taken as the skate contact with the ice. Two choices:

* ``bottom_centre`` — ((x1 + x2) / 2, y2), the published estimate.
* ``robust`` — per track, compensates stride-widened boxes: when a box is wider than the
  track's running median width, one leg is extended sideways and the bottom-centre is pulled
  towards it. Three candidates are considered — the bottom-centre and the points half a
  median width in from either side (``x1 + w/2``, ``x2 − w/2``) — and the one closest to the
  track's local trend (median of the neighbouring chosen points) is kept. ``v`` stays ``y2``.
* ``head_anchored`` — per track, the box top plus the track's recent box height stands in for a
  hidden bottom, and is averaged with ``y2`` where the bottom is seen
  (:func:`head_anchored_foot_points`; shared with the impacts stage).
* ``centre_height`` — per track, the box centre plus half the track's smoothed (centred running
  median) box height; top + smoothed height where the bottom is hidden
  (:func:`centre_height_foot_points`). From the detector's boxes this is the steadiest choice
  measured (docs/benchmarks/velocity.md).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.ndimage import median_filter

from tasks.velocity.errors import NonFinitePositionError
from tasks.velocity.errors import VelocityArgumentError as InvalidArgumentError

FloatArray = npt.NDArray[np.float64]
FootPoint = Literal["bottom_centre", "robust", "head_anchored", "centre_height"]
FOOT_POINTS: tuple[str, ...] = ("bottom_centre", "robust", "head_anchored", "centre_height", "tracker", "contact")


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


def head_anchored_foot_points(
    xyxy: npt.ArrayLike, ref_frames: int = 15, shrink_tol: float = 0.1, mode: str = "average"
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Foot points from the box top plus the track's recent box height, for ONE track.

    Per row in frame order, ``h_ref`` is the median box height over the last ``ref_frames``
    rows whose bottom was judged visible. A row whose height is below ``(1 − shrink_tol) ·
    h_ref`` has a hidden bottom (boards, another body) and its foot row is ``y1 + h_ref``; with
    ``mode='average'`` visible rows use the mean of ``y2`` and ``y1 + h_ref`` (two independent
    edge measurements: less jitter), with ``mode='hidden_only'`` they keep ``y2``. ``u`` is the
    box centre. Non-finite boxes give NaN points.

    Args:
        xyxy: (N, 4) boxes x1, y1, x2, y2 of one track, sorted by frame.

    Returns:
        ((N, 2) foot points (u, v) in pixels; (N,) whether the row's bottom was judged hidden).
    """
    if mode not in ("average", "hidden_only"):
        raise InvalidArgumentError("mode", mode, "average, hidden_only")
    if not 0 < shrink_tol < 1 or ref_frames < 1:
        raise InvalidArgumentError(
            "shrink_tol/ref_frames", (shrink_tol, ref_frames), "shrink_tol in (0, 1), ref_frames ≥ 1"
        )
    b = np.asarray(xyxy, dtype=float).reshape(-1, 4)
    foot_v = b[:, 3].copy()
    hidden = np.zeros(len(b), dtype=bool)
    h = b[:, 3] - b[:, 1]
    recent: list[float] = []
    for i in range(len(b)):
        if not np.isfinite(h[i]):
            continue
        if not recent:
            recent.append(float(h[i]))
            continue
        h_ref = float(np.median(recent[-ref_frames:]))
        if h[i] < (1.0 - shrink_tol) * h_ref:
            hidden[i] = True
            foot_v[i] = b[i, 1] + h_ref
        else:
            if mode == "average":
                foot_v[i] = 0.5 * (b[i, 3] + b[i, 1] + h_ref)
            recent.append(float(h[i]))
    return np.stack([(b[:, 0] + b[:, 2]) / 2.0, foot_v], axis=1), hidden


def centre_height_foot_points(
    xyxy: npt.ArrayLike, window: int = 31, shrink_tol: float = 0.2
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Foot points from the box centre plus half the track's smoothed box height, ONE track.

    A detector's top and bottom edges err in opposite directions (the box "breathes": on the
    oracle's clips the two edges' errors correlate at −0.46), so the box centre is steadier
    than either edge, and the height changes slowly. Per track, ``h̃`` is the centred running
    median of the box height over ``window`` rows; the foot row is ``(y1 + y2) / 2 + h̃ / 2``,
    except where the box is shorter than ``(1 − shrink_tol) · h̃`` (the bottom is hidden by the
    boards or another body), where it is ``y1 + h̃``. ``u`` is the box centre.

    Args:
        xyxy: (N, 4) finite boxes x1, y1, x2, y2 of one track, sorted by frame.

    Returns:
        ((N, 2) foot points (u, v) in pixels; (N,) whether the row's bottom was judged hidden).
    """
    b = np.asarray(xyxy, dtype=float).reshape(-1, 4)
    if not np.isfinite(b).all():
        raise NonFinitePositionError("centre_height_foot_points: boxes contain NaN/inf")
    if window < 1 or not 0 < shrink_tol < 1:
        raise InvalidArgumentError("window/shrink_tol", (window, shrink_tol), "window ≥ 1, shrink_tol in (0, 1)")
    n = len(b)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    h = b[:, 3] - b[:, 1]
    h_s = median_filter(h, size=min(window, n) | 1, mode="reflect")
    hidden = h < (1.0 - shrink_tol) * h_s
    v = np.where(hidden, b[:, 1] + h_s, (b[:, 1] + b[:, 3]) / 2.0 + h_s / 2.0)
    return np.stack([(b[:, 0] + b[:, 2]) / 2.0, v], axis=1), np.asarray(hidden, dtype=bool)


def foot_points(xyxy: npt.ArrayLike, method: str = "bottom_centre", window: int = 15) -> FloatArray:
    """(N, 4) boxes of one track (frame order) → (N, 2) foot points by the named method
    (:data:`FOOT_POINTS` except ``tracker`` and ``contact``, which read the tracks table's own columns)."""
    if method == "bottom_centre":
        return bottom_centre(xyxy)
    if method == "robust":
        return robust_foot_points(xyxy, window=window)
    if method == "head_anchored":
        return head_anchored_foot_points(xyxy, ref_frames=window)[0]
    if method == "centre_height":
        return centre_height_foot_points(xyxy)[0]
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
    J: npt.ArrayLike, sigma_px: float | npt.ArrayLike, reproj_rmse_m: npt.ArrayLike | None = None
) -> FloatArray:
    """(N, 2, 2) position covariance in m² from pixel noise and homography quality.

    ``J diag(σ_u², σ_v²) Jᵀ`` (the foot point's pixel noise pushed through the local
    Jacobian; ``sigma_px`` one σ for both axes, or (σ_u, σ_v), or (N, 2) per point) plus ``rmse² · I / 2`` per frame for the homography's own error (the RMSE of a
    2-D residual split over both axes), treated as independent between frames (conservative
    for stabilised homographies, whose error is largely a slow bias that cancels in velocity).
    """
    Jm = np.asarray(J, dtype=float).reshape(-1, 2, 2)
    sig = np.broadcast_to(np.asarray(sigma_px, dtype=float), (len(Jm), 2))
    cov = np.einsum("nij,nj,nkj->nik", Jm, sig**2, Jm)
    if reproj_rmse_m is not None:
        r = np.nan_to_num(np.asarray(reproj_rmse_m, dtype=float).reshape(-1), nan=0.0)
        cov = cov + (r**2 / 2.0)[:, None, None] * np.eye(2)[None]
    return cov
