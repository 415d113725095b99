"""Skaters, goalies and referees as a few projected 3-D primitives, with an id buffer.

Each body is built in its own frame (``f`` forward along the heading, ``s`` to its left, ``z``
up) from boxes around limb segments (convex hull of the 8 projected corners), a sphere for the
helmet and a line for the stick. Posture changes the silhouette: the stride phase spreads the
feet sideways and backwards (wider box), the crouch bends the knees and leans the torso
(shorter box). Bodies are drawn far to near, into the frame and into a uint8 id buffer
(value = index + 1) from which the visible box and visibility are measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tasks.synth.camera import Camera
from tasks.synth.scene import NEAR_M, SHIFT, project, to_cv

FloatArray = npt.NDArray[np.float64]
U8Array = npt.NDArray[np.uint8]
BGR = tuple[int, int, int]


@dataclass(frozen=True)
class BodyStyle:
    """Colours of one person (BGR) and its kind (``player``, ``goalie`` or ``referee``)."""

    role: str
    jersey: BGR
    socks: BGR
    pants: BGR
    helmet: BGR
    gloves: BGR
    stick_side: float  # +1 left-handed (stick on the left), -1 right


@dataclass(frozen=True)
class BodyPose:
    """Where one body is and how it stands, in rink metres / radians."""

    x_m: float
    y_m: float
    heading_rad: float
    height_m: float
    stride_phase: float
    stride_amp: float
    crouch: float


_Prim = tuple[str, FloatArray, BGR, bool]  # kind ("box" (8,3) | "ball" (2,3) | "line" (2,3)), pts, colour, in id buffer


def _box(p0: FloatArray, p1: FloatArray, w1: float, w2: float, side: FloatArray) -> FloatArray:
    """8 corners of a box around segment p0→p1, half-widths w1 (towards ``side``) and w2."""
    d = p1 - p0
    e1 = side - d * (np.dot(side, d) / max(np.dot(d, d), 1e-12))
    e1 /= max(float(np.linalg.norm(e1)), 1e-9)
    e2 = np.cross(d, e1)
    e2 /= max(float(np.linalg.norm(e2)), 1e-9)
    e1, e2 = e1 * w1, e2 * w2
    return np.array([p0 + e1 + e2, p0 + e1 - e2, p0 - e1 + e2, p0 - e1 - e2,
                     p1 + e1 + e2, p1 + e1 - e2, p1 - e1 + e2, p1 - e1 - e2])


def body_primitives(pose: BodyPose, style: BodyStyle) -> list[_Prim]:
    """The 3-D primitives of one body (world metres)."""
    H = pose.height_m
    c = np.array([pose.x_m, pose.y_m, 0.0])
    f = np.array([math.cos(pose.heading_rad), math.sin(pose.heading_rad), 0.0])
    s = np.array([-f[1], f[0], 0.0])
    z = np.array([0.0, 0.0, 1.0])
    cr = pose.crouch
    goalie = style.role == "goalie"
    ref = style.role == "referee"
    leg = 0.47 * H
    hip_h = leg * (1 - 0.42 * cr)
    lean = (0.15 if ref else 0.3) + 0.9 * cr
    torso = 0.3 * H
    hip = c + z * hip_h - f * 0.04 * H * cr
    shoulder = hip + torso * (math.cos(lean) * z + math.sin(lean) * f)
    head = shoulder + 0.11 * H * (math.cos(lean * 0.5) * z + math.sin(lean * 0.5) * f)
    phi, amp = pose.stride_phase, pose.stride_amp * 0.2 * H
    stance = (0.16 if goalie else 0.085) * H
    feet = []
    for sign, ph in ((1.0, phi), (-1.0, phi + math.pi)):
        push = max(0.0, math.sin(ph))
        lift = 0.06 * H * max(0.0, -math.sin(ph)) * pose.stride_amp
        foot = c + s * sign * (stance + amp * push) - f * (0.6 * amp * math.cos(ph)) + z * lift
        feet.append(foot)
    prims: list[_Prim] = []
    pad = 0.075 * H if goalie else 0.045 * H
    for sign, foot in zip((1.0, -1.0), feet, strict=True):
        hip_j = hip + s * sign * 0.075 * H
        ankle = foot + z * 0.07 * H
        knee = (hip_j + ankle) / 2 + f * 0.11 * H * (cr + 0.35)
        prims.append(("box", _box(foot - f * 0.11 * H + z * 0.02, foot + f * 0.11 * H + z * 0.02, 0.035, 0.04, s),
                      (25, 25, 25), True))
        prims.append(("box", _box(ankle, knee, pad, pad, s), style.socks, True))
        prims.append(("box", _box(knee, hip_j, 0.06 * H, 0.06 * H, s), style.pants, True))
    prims.append(("box", _box(hip - z * 0.04 * H, hip + z * 0.1 * H, 0.13 * H, 0.085 * H, s), style.pants, True))
    tw = (0.23 if goalie else 0.185) * H
    prims.append(("box", _box(hip + z * 0.06 * H, shoulder, tw, 0.1 * H, s), style.jersey, True))
    if ref:
        for off in (-0.12, -0.04, 0.04, 0.12):
            lo = hip + z * 0.06 * H + s * off * H
            hi = shoulder + s * off * H
            prims.append(("box", _box(lo, hi, 0.022 * H, 0.103 * H, s), (20, 20, 20), True))
    hand_f = (0.3 if not ref else 0.05) * H
    hands = []
    for sign in (1.0, -1.0):
        sh = shoulder + s * sign * 0.17 * H
        hand = shoulder + f * hand_f - z * 0.22 * H + s * sign * (0.1 * H if not ref else 0.2 * H)
        if ref:
            hand = hand - f * 0.05 * H
        hands.append(hand)
        prims.append(("box", _box(sh, hand, 0.045 * H, 0.045 * H, s), style.jersey, True))
        if ref:
            mid = (sh + hand) / 2
            prims.append(("box", _box(mid - (hand - sh) * 0.12, mid + (hand - sh) * 0.12, 0.047 * H, 0.047 * H, s),
                          (20, 20, 20), True))
        gw = (0.075 if goalie else 0.05) * H
        prims.append(("box", _box(hand - f * 0.02, hand + f * 0.06 * H, gw, gw, s), style.gloves, True))
    prims.append(("ball", np.array([head, head + z * 0.085 * H]), style.helmet, True))
    if not ref:
        top = hands[0] if style.stick_side > 0 else hands[1]
        blade = c + f * (0.5 * H) + s * style.stick_side * 0.25 * H + z * 0.03
        prims.append(("line", np.array([top + z * 0.05, blade]), (40, 55, 70), False))
        prims.append(("line", np.array([blade, blade + s * style.stick_side * 0.2 + f * 0.05]), (30, 30, 30), False))
    return prims


@dataclass
class DrawnBody:
    """Pixels drawn for one body: its full hull extent (unclipped) and its total pixel count."""

    index: int
    total_px: int
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive) of the unclipped full extent


def _prim_polys(prims: list[_Prim], cam: Camera) -> list[tuple[str, npt.NDArray[np.int32], BGR, bool, float, int]] | None:
    """Project primitives; (kind, cv points, colour, in_id, depth, thickness/radius)."""
    P = cam.P
    allpts = np.concatenate([p[1] for p in prims])
    uv, depth = project(P, allpts)
    if (depth < NEAR_M).any():
        return None
    out = []
    i = 0
    for kind, pts, colour, in_id in prims:
        k = len(pts)
        puv, pd = uv[i : i + k], depth[i : i + k]
        i += k
        dmean = float(pd.mean())
        if kind == "box":
            hull = cv2.convexHull(to_cv(puv).reshape(-1, 1, 2))
            out.append((kind, hull, colour, in_id, dmean, 0))
        elif kind == "ball":
            rad = float(np.linalg.norm(puv[1] - puv[0]))
            out.append((kind, to_cv(puv[:1]), colour, in_id, dmean, max(1, round(rad * (1 << SHIFT)))))
        else:
            thick = max(1, round(0.03 * cam.focal_px / dmean))
            out.append((kind, to_cv(puv), colour, in_id, dmean, thick))
    out.sort(key=lambda t: -t[4])
    return out


def _draw(img: U8Array, polys: list[tuple[str, npt.NDArray[np.int32], BGR, bool, float, int]],
          colour_override: int | None, aa: bool, offset: tuple[int, int] = (0, 0)) -> None:
    line = cv2.LINE_AA if aa else cv2.LINE_8
    ox, oy = offset[0] * (1 << SHIFT), offset[1] * (1 << SHIFT)
    for kind, pts, colour, in_id, _, extra in polys:
        if colour_override is not None and not in_id:
            continue
        col: int | BGR = colour_override if colour_override is not None else colour
        shifted = pts - np.array([ox, oy], dtype=np.int32) if (ox or oy) else pts
        if kind == "box":
            cv2.fillConvexPoly(img, shifted, col, line, SHIFT)
        elif kind == "ball":
            cx, cy = (int(v) for v in shifted.reshape(-1)[:2])
            cv2.circle(img, (cx, cy), extra, col, -1, line, SHIFT)
        else:
            p = shifted.reshape(-1, 2)
            cv2.line(img, (int(p[0, 0]), int(p[0, 1])), (int(p[1, 0]), int(p[1, 1])), col, extra, line, SHIFT)


def draw_shadow(img: U8Array, cam: Camera, pose: BodyPose, darkness: float) -> None:
    """A soft contact shadow on the ice under the body (drawn before any body)."""
    t = np.linspace(0, 2 * math.pi, 14, endpoint=False)
    r = pose.height_m * np.array([0.3, 0.2])
    c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
    ex = np.stack([r[0] * np.cos(t), r[1] * np.sin(t)], axis=1)
    xy = np.stack([pose.x_m + c * ex[:, 0] - s * ex[:, 1], pose.y_m + s * ex[:, 0] + c * ex[:, 1], np.zeros(len(t))], axis=1)
    uv, depth = project(cam.P, xy)
    if (depth < NEAR_M).any():
        return
    pts = to_cv(uv)
    x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 2
    hgt, wid = img.shape[:2]
    x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, wid), min(y1, hgt)
    if x1c <= x0c or y1c <= y0c:
        return
    mask = np.zeros((y1c - y0c, x1c - x0c), np.uint8)
    cv2.fillConvexPoly(mask, pts - np.array([x0c * 16, y0c * 16], dtype=np.int32), 255, cv2.LINE_AA, SHIFT)
    roi = img[y0c:y1c, x0c:x1c]
    k = (1.0 - darkness * mask.astype(np.float32) / 255.0)[:, :, None]
    roi[:] = (roi * k).astype(np.uint8)


def draw_bodies(
    img: U8Array,
    idbuf: U8Array,
    cam: Camera,
    poses: list[BodyPose],
    styles: list[BodyStyle],
) -> list[DrawnBody | None]:
    """Draw every body far to near into ``img`` and ``idbuf``; per body its full pixel count.

    Returns one entry per pose: None where the body is behind the camera or entirely outside
    the image, else its unclipped extent and the number of pixels it covers when drawn alone
    (the denominator of the visibility).
    """
    hgt, wid = img.shape[:2]
    R, ctr = cam.R, cam.centre
    depth = [float((np.array([p.x_m, p.y_m, p.height_m * 0.5]) - ctr) @ R[2]) for p in poses]
    order = sorted(range(len(poses)), key=lambda i: -depth[i])
    out: list[DrawnBody | None] = [None] * len(poses)
    for i in order:
        polys = _prim_polys(body_primitives(poses[i], styles[i]), cam)
        if polys is None:
            continue
        body_pts = np.concatenate([p[1].reshape(-1, 2) for p in polys if p[3]])
        rad = max([p[5] for p in polys if p[0] == "ball"] + [0])
        lo = np.floor((body_pts.min(axis=0) - rad) / (1 << SHIFT)).astype(int) - 1
        hi = np.ceil((body_pts.max(axis=0) + rad) / (1 << SHIFT)).astype(int) + 2
        if hi[0] <= 0 or hi[1] <= 0 or lo[0] >= wid or lo[1] >= hgt:
            continue
        _draw(img, polys, None, True)
        _draw(idbuf, polys, i + 1, False)
        scratch = np.zeros((int(hi[1] - lo[1]), int(hi[0] - lo[0])), np.uint8)
        _draw(scratch, polys, 1, False, (int(lo[0]), int(lo[1])))
        out[i] = DrawnBody(i, int(np.count_nonzero(scratch)), (int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])))
    return out


def measure_visible(
    idbuf: U8Array, drawn: list[DrawnBody | None]
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """Visible boxes (N, 4) x1, y1, x2, y2 (pixel edges; NaN where unseen), visibility (N,)
    and visible pixel counts (N,) from the final id buffer."""
    n = len(drawn)
    boxes = np.full((n, 4), np.nan, np.float32)
    vis = np.zeros(n, np.float32)
    count = np.zeros(n, np.int64)
    hgt, wid = idbuf.shape
    for d in drawn:
        if d is None:
            continue
        x0, y0, x1, y1 = d.bbox
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, wid), min(y1, hgt)
        if x1 <= x0 or y1 <= y0:
            continue
        roi = idbuf[y0:y1, x0:x1] == d.index + 1
        k = int(np.count_nonzero(roi))
        if k == 0:
            continue
        rows = np.flatnonzero(roi.any(axis=1))
        cols = np.flatnonzero(roi.any(axis=0))
        boxes[d.index] = (x0 + cols[0], y0 + rows[0], x0 + cols[-1] + 1, y0 + rows[-1] + 1)
        count[d.index] = k
        vis[d.index] = min(1.0, k / max(d.total_px, 1))
    return boxes, vis, count
