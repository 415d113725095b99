"""Homography geometry: batched 4-point fits, camera decomposition, plausibility tests.

The image is a pinhole view with square pixels and the principal point at the image centre,
so an image→rink homography fixes the camera: focal length, position and orientation
(Zhang-style decomposition with the focal length solved from the two constraints on the
rotation columns).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from tasks.homography.types import CameraPose, CameraPrior, LocalisationError
from tasks.rink import RinkTemplate

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def apply_h(H: npt.ArrayLike, pts: npt.ArrayLike) -> FloatArray:
    """Map (N, 2) points through a 3×3 homography; points at or beyond infinity become NaN."""
    Hm = np.asarray(H, dtype=np.float64).reshape(3, 3)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    homog = p @ Hm[:, :2].T + Hm[:, 2]
    w = homog[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = homog[:, :2] / w
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out


def apply_h_w(H: npt.ArrayLike, pts: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Like :func:`apply_h` but also returns the homogeneous scale ``w`` (N,) of each point."""
    Hm = np.asarray(H, dtype=np.float64).reshape(3, 3)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    homog = p @ Hm[:, :2].T + Hm[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = homog[:, :2] / homog[:, 2:3]
    return out, homog[:, 2]


def normalise_h(H: npt.ArrayLike) -> FloatArray:
    """Scale (..., 3, 3) homographies so that ``H[2, 2] = 1``."""
    Hm = np.asarray(H, dtype=np.float64)
    return Hm / Hm[..., 2:3, 2:3]


def fit_h4_batch(src: npt.ArrayLike, dst: npt.ArrayLike) -> tuple[FloatArray, BoolArray]:
    """Exact homographies through 4 correspondences, batched.

    Args:
        src: (B, 4, 2) or (4, 2) source points; dst: (B, 4, 2) or (4, 2) destination points.
    Returns:
        (B, 3, 3) homographies src→dst with ``H[2, 2] = 1`` and a (B,) mask of solvable ones.
    """
    s = np.asarray(src, dtype=np.float64)
    d = np.asarray(dst, dtype=np.float64)
    B = max(s.shape[0] if s.ndim == 3 else 1, d.shape[0] if d.ndim == 3 else 1)
    s = np.broadcast_to(s, (B, 4, 2))
    d = np.broadcast_to(d, (B, 4, 2))
    # normalise both sides (Hartley) for conditioning
    sc, ss = s.mean(axis=1, keepdims=True), s.std(axis=1, keepdims=True).mean(axis=2, keepdims=True) + 1e-12
    dc, ds = d.mean(axis=1, keepdims=True), d.std(axis=1, keepdims=True).mean(axis=2, keepdims=True) + 1e-12
    sn, dn = (s - sc) / ss, (d - dc) / ds
    x, y = sn[..., 0], sn[..., 1]
    u, v = dn[..., 0], dn[..., 1]
    A = np.zeros((B, 8, 8))
    b = np.zeros((B, 8))
    one, zero = np.ones_like(x), np.zeros_like(x)
    A[:, 0::2] = np.stack([x, y, one, zero, zero, zero, -u * x, -u * y], axis=-1)
    A[:, 1::2] = np.stack([zero, zero, zero, x, y, one, -v * x, -v * y], axis=-1)
    b[:, 0::2], b[:, 1::2] = u, v
    ok = np.abs(np.linalg.det(A)) > 1e-9
    h = np.zeros((B, 8))
    if ok.any():
        h[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    Hn = np.concatenate([h, np.ones((B, 1))], axis=1).reshape(B, 3, 3)
    Ts = np.zeros((B, 3, 3))
    Ts[:, 0, 0] = Ts[:, 1, 1] = 1 / ss[:, 0, 0]
    Ts[:, :2, 2] = -sc[:, 0, :] / ss[:, 0, :]
    Ts[:, 2, 2] = 1
    Td_inv = np.zeros((B, 3, 3))
    Td_inv[:, 0, 0] = Td_inv[:, 1, 1] = ds[:, 0, 0]
    Td_inv[:, :2, 2] = dc[:, 0, :]
    Td_inv[:, 2, 2] = 1
    H = Td_inv @ Hn @ Ts
    with np.errstate(divide="ignore", invalid="ignore"):
        H = H / H[:, 2:3, 2:3]
    ok &= np.isfinite(H).all(axis=(1, 2))
    return H, ok


def decompose_batch(
    H_r2i: npt.ArrayLike, image_wh: tuple[int, int], ref_xy_m: npt.ArrayLike | None = None
) -> dict[str, FloatArray]:
    """Camera parameters from rink→image homographies (batched).

    Args:
        H_r2i: (B, 3, 3) rink m → image px.
        image_wh: image (width, height); the principal point is its centre.
        ref_xy_m: (B, 2) or (2,) rink points that must lie in front of the camera (sign choice);
            default the rink origin.
    Returns:
        arrays (B,) ``focal_px`` (NaN where no real focal length exists), ``x_m``, ``y_m``,
        ``z_m``, ``pan_rad``, ``tilt_rad``, ``roll_rad`` and ``ortho_err`` (how far the rotation
        columns were from orthonormal, 0 for an exact camera).
    """
    Hs = np.asarray(H_r2i, dtype=np.float64).reshape(-1, 3, 3)
    B = len(Hs)
    cx, cy = image_wh[0] / 2.0, image_wh[1] / 2.0
    Tinv = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    Hp = Tinv @ Hs
    h1, h2 = Hp[:, :, 0], Hp[:, :, 1]
    a1 = h1[:, 0] * h2[:, 0] + h1[:, 1] * h2[:, 1]
    b1 = h1[:, 2] * h2[:, 2]
    a2 = h1[:, 0] ** 2 + h1[:, 1] ** 2 - h2[:, 0] ** 2 - h2[:, 1] ** 2
    b2 = h1[:, 2] ** 2 - h2[:, 2] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        w = -(a1 * b1 + a2 * b2) / (a1**2 + a2**2)
        f = np.where(w > 0, 1.0 / np.sqrt(np.abs(w)), np.nan)
    fs = np.where(np.isfinite(f), f, 1.0)
    Kinv = np.zeros((B, 3, 3))
    Kinv[:, 0, 0] = Kinv[:, 1, 1] = 1.0 / fs
    Kinv[:, 2, 2] = 1.0
    M = Kinv @ Hp
    m1, m2, m3 = M[:, :, 0], M[:, :, 1], M[:, :, 2]
    n1, n2 = np.linalg.norm(m1, axis=1), np.linalg.norm(m2, axis=1)
    lam = np.sqrt(n1 * n2) + 1e-300
    ref = np.zeros((B, 2)) if ref_xy_m is None else np.broadcast_to(np.asarray(ref_xy_m, float), (B, 2))
    depth = m1[:, 2] * ref[:, 0] + m2[:, 2] * ref[:, 1] + m3[:, 2]
    sgn = np.where(depth >= 0, 1.0, -1.0)
    r1 = m1 * (sgn / lam)[:, None]
    r2 = m2 * (sgn / lam)[:, None]
    t = m3 * (sgn / lam)[:, None]
    r3 = np.cross(r1, r2)
    Rraw = np.stack([r1, r2, r3], axis=2)
    U, _, Vt = np.linalg.svd(Rraw)
    R = U @ Vt
    det = np.linalg.det(R)
    R[det < 0] *= -1  # cannot happen for r3 = r1×r2 unless degenerate
    ortho_err = np.abs(n1 / n2 - 1.0) + np.abs((r1 * r2).sum(axis=1))
    C = -np.einsum("bji,bj->bi", R, t)
    fwd, right, down = R[:, 2, :], R[:, 0, :], R[:, 1, :]
    pan = np.arctan2(fwd[:, 0], fwd[:, 1])
    tilt = np.arcsin(np.clip(-fwd[:, 2], -1, 1))
    roll = np.arctan2(-right[:, 2], -down[:, 2])
    return {
        "focal_px": f,
        "x_m": C[:, 0],
        "y_m": C[:, 1],
        "z_m": C[:, 2],
        "pan_rad": pan,
        "tilt_rad": tilt,
        "roll_rad": roll,
        "ortho_err": ortho_err,
    }


def plausible_batch(
    params: dict[str, FloatArray], rink: RinkTemplate, prior: CameraPrior, image_w: int
) -> BoolArray:
    """(B,) whether decomposed cameras satisfy the broadcast-camera prior."""
    f = params["focal_px"]
    y_lo = -rink.half_width_m - prior.y_behind_boards_m[1]
    y_hi = -rink.half_width_m - prior.y_behind_boards_m[0]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(f)
        ok &= (f >= prior.focal_range_w[0] * image_w) & (f <= prior.focal_range_w[1] * image_w)
        ok &= (params["x_m"] >= prior.x_range_m[0]) & (params["x_m"] <= prior.x_range_m[1])
        ok &= (params["y_m"] >= y_lo) & (params["y_m"] <= y_hi)
        ok &= (params["z_m"] >= prior.z_range_m[0]) & (params["z_m"] <= prior.z_range_m[1])
        ok &= (params["tilt_rad"] >= prior.tilt_range_rad[0]) & (params["tilt_rad"] <= prior.tilt_range_rad[1])
        ok &= np.abs(params["roll_rad"]) <= prior.max_abs_roll_rad
        ok &= params["ortho_err"] < prior.max_ortho_err
        if prior.aim_margin_m is not None:
            ax, ay = aim_point_batch(params)
            m = prior.aim_margin_m
            ok &= (ay >= -rink.half_width_m - m) & (np.abs(ax) <= rink.half_length_m + m)
    return np.asarray(ok)


def aim_point_batch(params: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray]:
    """(B,) x and y (m) where the optical axis of decomposed cameras meets the ice (NaN where
    it points at or above the horizon)."""
    pan, tilt = params["pan_rad"], params["tilt_rad"]
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = np.where(np.sin(tilt) > 1e-6, params["z_m"] / np.tan(tilt), np.nan)  # horizontal distance
    return params["x_m"] + reach * np.sin(pan), params["y_m"] + reach * np.cos(pan)


def decompose(H_i2r: npt.ArrayLike, image_wh: tuple[int, int], ref_xy_m: npt.ArrayLike | None = None) -> CameraPose:
    """The camera of one image→rink homography; raises if no real focal length exists."""
    H = np.asarray(H_i2r, dtype=np.float64).reshape(3, 3)
    p = decompose_batch(np.linalg.inv(H)[None], image_wh, None if ref_xy_m is None else np.asarray(ref_xy_m)[None])
    if not np.isfinite(p["focal_px"][0]):
        raise LocalisationError(f"homography {H.tolist()} has no pinhole camera with the principal point at the image centre")
    return CameraPose(
        x_m=float(p["x_m"][0]),
        y_m=float(p["y_m"][0]),
        z_m=float(p["z_m"][0]),
        pan_rad=float(p["pan_rad"][0]),
        tilt_rad=float(p["tilt_rad"][0]),
        roll_rad=float(p["roll_rad"][0]),
        focal_px=float(p["focal_px"][0]),
    )


def compose(pose: CameraPose, image_wh: tuple[int, int]) -> FloatArray:
    """Image px → rink m homography of a camera pose (inverse of :func:`decompose`)."""
    cp, sp = math.cos(pose.pan_rad), math.sin(pose.pan_rad)
    ct, st = math.cos(pose.tilt_rad), math.sin(pose.tilt_rad)
    forward = np.array([sp * ct, cp * ct, -st])
    right0 = np.array([cp, -sp, 0.0])
    down0 = np.cross(forward, right0)
    cr, sr = math.cos(pose.roll_rad), math.sin(pose.roll_rad)
    right = cr * right0 + sr * down0
    down = -sr * right0 + cr * down0
    R = np.stack([right, down, forward])
    C = np.array([pose.x_m, pose.y_m, pose.z_m])
    K = np.array([[pose.focal_px, 0, image_wh[0] / 2.0], [0, pose.focal_px, image_wh[1] / 2.0], [0, 0, 1.0]])
    P = K @ np.concatenate([R, (-R @ C)[:, None]], axis=1)
    H = np.linalg.inv(P[:, [0, 1, 3]])
    return H / H[2, 2]


def orientation_area(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Twice the signed area of triangles (a, b, c), each (..., 2)."""
    return np.asarray((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))


def orientation_sign(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Sign of the signed area of triangles (a, b, c), each (..., 2)."""
    return np.sign(orientation_area(a, b, c))


def spread_ratio(pts: npt.ArrayLike) -> float:
    """Ratio of the smaller to the larger principal spread of (N, 2) points (0 = collinear)."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if len(p) < 3:
        return 0.0
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def metres_per_pixel(H_i2r: npt.ArrayLike, uv: npt.ArrayLike) -> FloatArray:
    """(N,) local ground scale (m per px, sqrt of the Jacobian determinant) at image points (N, 2)."""
    H = np.asarray(H_i2r, dtype=np.float64).reshape(3, 3)
    p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    e = 0.5
    a = apply_h(H, p)
    bu = apply_h(H, p + np.array([e, 0.0]))
    bv = apply_h(H, p + np.array([0.0, e]))
    ju, jv = (bu - a) / e, (bv - a) / e
    return np.sqrt(np.abs(ju[:, 0] * jv[:, 1] - ju[:, 1] * jv[:, 0]))


def distinct_count(uv: npt.ArrayLike, radius_px: float, context_uv: npt.ArrayLike | None = None) -> int:
    """Number of distinct image points among (N, 2) ``uv``: points within ``radius_px`` of
    each other count once, with single linkage through ``uv`` and the optional (M, 2)
    ``context_uv`` (e.g. all of the frame's detections), so that a chain of detections merges
    even where only its two ends are in ``uv``; ``radius_px <= 0`` counts every point.

    A detector that fires several times along one faceoff-circle arc gives clusters of
    same-group detections a few pixels apart; a fit must not count them as separate evidence
    (docs/benchmarks/homography.md, Round 10).
    """
    p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if radius_px <= 0 or len(p) < 2:
        return len(p)
    allp = p if context_uv is None else np.concatenate([p, np.asarray(context_uv, dtype=np.float64).reshape(-1, 2)])
    pairs = cKDTree(allp).query_pairs(radius_px, output_type="ndarray")
    if len(pairs) == 0:
        return len(p)
    n = len(allp)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return len(set(labels[: len(p)].tolist()))
