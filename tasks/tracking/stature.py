"""Standing height of a detected person in metres, from its box and the frame's ground homography.

A box's height in pixels depends on the distance to the camera; its height *in metres* is a
per-player cue (stature) that survives a 720p wide view, where crops resized to a fixed size
lose it (docs/benchmarks/tracking.md, round 8).

Method (closed form, per frame): the image→rink homography ``H`` of the ice plane z = 0 is
inverted to ``G`` (rink→image). With square pixels and the principal point at the image centre
(the camera model of :mod:`tasks.homography.camera_fit` and of the synthetic renderer),
``K⁻¹ G ∝ [r1 r2 t]`` for a rotation with columns r1, r2, r3; the one unknown, the focal length
f, follows from the two constraints ``r1 · r2 = 0`` and ``|r1| = |r2|`` (Zhang's calibration
with one unknown; the two linear equations in 1/f² are solved together by least squares, so a
view with pan 0, where the first is degenerate, still has the second). Then ``r3 = r1 × r2``
(sign: the camera above the ice) and the image of the 3-D point (x, y, h) above the foot point
(x, y, 0) is ``a + h · b`` in homogeneous pixels, with ``a = G (x, y, 1) / s`` (s the scale of
``K⁻¹ G``) and ``b = K r3`` the vertical vanishing direction. The height is the h at which that
point's image row equals the box top: ``h = (a_y − v_top a_z) / (v_top b_z − b_y)``.

The foot point is the detector's contact point where it has one (``det_contact_uv``), else the
box's bottom centre. What this measures is the *apparent* height of the box (head top or raised
stick above the foot row), so posture (crouch, lean) and box errors enter it: use a robust mean
over many frames per track.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GroundCamera:
    """What :func:`ground_camera` recovers from one frame's homography.

    Attributes:
        G: (3, 3) rink→image homography, scaled so that ``K⁻¹ G = [r1 r2 t]`` exactly.
        focal_px: the recovered focal length.
        up: (3,) ``K r3``, the image direction (homogeneous) of one metre straight up.
    """

    G: FloatArray
    focal_px: float
    up: FloatArray


def ground_camera(H_image_to_rink: npt.ArrayLike, image_wh: tuple[int, int]) -> GroundCamera | None:
    """The camera behind a ground homography (square pixels, centred principal point).

    Args:
        H_image_to_rink: (3, 3) image pixels → rink metres.
        image_wh: image width and height in pixels (the principal point is their centre).

    Returns:
        a :class:`GroundCamera`, or None when ``H`` is not finite, singular, or admits no
        positive focal length (not a view of a plane from a pinhole camera of this model).
    """
    Hm = np.asarray(H_image_to_rink, dtype=float)
    if Hm.shape != (3, 3) or not np.isfinite(Hm).all():
        return None
    try:
        G = np.linalg.inv(Hm)
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(G).all():
        return None
    cx, cy = image_wh[0] / 2.0, image_wh[1] / 2.0
    G = G / np.linalg.norm(G[:, :2])  # conditioning only; the scale is fixed below
    a = G[0, :2] - cx * G[2, :2]
    b = G[1, :2] - cy * G[2, :2]
    c = G[2, :2]
    # m_i = (a_i / f, b_i / f, c_i); w = 1 / f²: p · w + q = 0 for both constraints
    p = np.array([a[0] * a[1] + b[0] * b[1], a[0] ** 2 + b[0] ** 2 - a[1] ** 2 - b[1] ** 2])
    q = np.array([c[0] * c[1], c[0] ** 2 - c[1] ** 2])
    den = float(p @ p)
    if den <= 0:
        return None
    w = -float(p @ q) / den
    if not w > 0:
        return None
    f = 1.0 / np.sqrt(w)
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    M = np.linalg.solve(K, G)
    s = float(np.sqrt(np.linalg.norm(M[:, 0]) * np.linalg.norm(M[:, 1])))
    if not s > 0:
        return None
    M = M / s
    if M[2, 2] < 0:  # the rink origin in front of the camera
        M = -M
    r1 = M[:, 0] / np.linalg.norm(M[:, 0])
    r2 = M[:, 1] - (M[:, 1] @ r1) * r1  # nearest orthonormal pair
    r2 = r2 / np.linalg.norm(r2)
    r3 = np.cross(r1, r2)
    R = np.column_stack([r1, r2, r3])
    centre = -R.T @ M[:, 2]
    if centre[2] < 0:  # left-handed rink axes: up is the other way
        r3 = -r3
    return GroundCamera(G=K @ M, focal_px=float(f), up=K @ r3)


def stature_m(xyxy: npt.ArrayLike, foot_uv: npt.ArrayLike | None, H_image_to_rink: npt.ArrayLike | None,
              image_wh: tuple[int, int], camera: GroundCamera | None = None) -> FloatArray:
    """Apparent standing height (metres) of each box: from its foot point up to its top row.

    Args:
        xyxy: (N, 4) boxes in pixels.
        foot_uv: (N, 2) foot points in pixels (NaN rows, or None: the box's bottom centre).
        H_image_to_rink: (3, 3) the frame's image→rink homography (None / NaN: no answer).
        image_wh: image size (the principal point is its centre).
        camera: a precomputed :func:`ground_camera` of this frame (then ``H`` is not read).

    Returns:
        (N,) heights in metres; NaN where the frame has no usable camera, the box is not
        finite, or the geometry has no answer (box top at or beyond the vertical vanishing
        point).
    """
    box = np.asarray(xyxy, dtype=float).reshape(-1, 4)
    n = len(box)
    out = np.full(n, np.nan)
    if n == 0:
        return out
    cam = camera if camera is not None else (ground_camera(H_image_to_rink, image_wh)
                                             if H_image_to_rink is not None else None)
    if cam is None:
        return out
    foot = np.column_stack([(box[:, 0] + box[:, 2]) / 2.0, box[:, 3]])
    if foot_uv is not None:
        fu = np.asarray(foot_uv, dtype=float).reshape(-1, 2)
        ok = np.isfinite(fu).all(axis=1)
        foot[ok] = fu[ok]
    # a = G (x, y, 1) / s = depth · (u, v, 1), depth from the foot's rink point
    Gi = np.linalg.inv(cam.G)
    ph = np.column_stack([foot, np.ones(n)]) @ Gi.T  # rink homogeneous (∝ (x, y, 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        xy1 = ph / ph[:, 2:3]
        A = xy1 @ cam.G.T  # (N, 3), third component = depth of the foot point
        v_top = box[:, 1]
        bx = cam.up
        h = (A[:, 1] - v_top * A[:, 2]) / (v_top * bx[2] - bx[1])
    good = np.isfinite(h) & np.isfinite(box).all(axis=1) & (A[:, 2] > 0)
    out[good] = h[good]
    return out


def robust_mean(values: npt.ArrayLike, trim: float = 0.2) -> float:
    """Trimmed mean (``trim`` of the finite values cut at each end); NaN without finite values."""
    v = np.sort(np.asarray(values, dtype=float).ravel())
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan")
    k = int(np.floor(trim * len(v)))
    return float(v[k:len(v) - k].mean()) if len(v) - 2 * k > 0 else float(np.median(v))
