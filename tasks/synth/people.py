"""Skaters, goalies and referees as a few projected 3-D primitives, with an id buffer.

Each body is built in its own frame (``f`` forward along the heading, ``s`` to its left, ``z``
up) from boxes around limb segments (convex hull of the 8 projected corners), a sphere for the
helmet and a line for the stick. Posture changes the silhouette: the stride phase spreads the
feet sideways and backwards (wider box), the crouch bends the knees and leans the torso
(shorter box). Bodies are drawn far to near, into the frame and into a uint8 id buffer
(value = index + 1) from which the visible box and visibility are measured.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tasks.synth.camera import Camera
from tasks.synth.scene import NEAR_M, SHIFT, camera_matrices, project, to_cv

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
    number: int = 0  # jersey number on back and chest (0: none)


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


def _boxes(p0: FloatArray, p1: FloatArray, w1: FloatArray, w2: FloatArray, side: FloatArray) -> FloatArray:
    """(N, 8, 3) corners of boxes around segments p0→p1 (N, 3), half-widths w1 (towards
    ``side``) and w2 (N,)."""
    d = p1 - p0
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    e1 = side - d * (np.einsum("ij,ij->i", side, d) / dd)[:, None]
    e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-9)
    e2 = np.stack([d[:, 1] * e1[:, 2] - d[:, 2] * e1[:, 1], d[:, 2] * e1[:, 0] - d[:, 0] * e1[:, 2],
                   d[:, 0] * e1[:, 1] - d[:, 1] * e1[:, 0]], axis=1)
    e2 /= np.maximum(np.linalg.norm(e2, axis=1, keepdims=True), 1e-9)
    a, b = e1 * w1[:, None], e2 * w2[:, None]
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], float)
    off = signs[:, 0, None, None] * a[None] + signs[:, 1, None, None] * b[None]  # (4, N, 3)
    corners = np.concatenate([p0[None] + off, p1[None] + off], axis=0)  # (8, N, 3)
    return np.asarray(corners.transpose(1, 0, 2), dtype=float)


@dataclass(frozen=True)
class _Part:
    """One primitive for all N bodies: ``kind`` box (pts (N, 8, 3)), ball (pts (N, 2, 3): centre
    and a point on the surface) or line (pts (N, 2, 3)); colour per body; drawn where ``mask``."""

    kind: str
    pts: FloatArray
    colours: list[BGR]
    in_id: bool
    mask: npt.NDArray[np.bool_]


def body_parts(poses: list[BodyPose], styles: list[BodyStyle]) -> list[_Part]:
    """The 3-D primitives of N bodies (world metres), vectorised over the bodies."""
    n = len(poses)
    x = np.array([p.x_m for p in poses])
    y = np.array([p.y_m for p in poses])
    th = np.array([p.heading_rad for p in poses])
    H = np.array([p.height_m for p in poses])
    cr = np.array([p.crouch for p in poses])
    phi = np.array([p.stride_phase for p in poses])
    amp = np.array([p.stride_amp for p in poses]) * 0.2 * H
    raw_amp = np.array([p.stride_amp for p in poses])
    goalie = np.array([st.role == "goalie" for st in styles])
    ref = np.array([st.role == "referee" for st in styles])
    stick_side = np.array([st.stick_side for st in styles])
    z = np.array([0.0, 0.0, 1.0])[None, :]
    c = np.c_[x, y, np.zeros(n)]
    f = np.c_[np.cos(th), np.sin(th), np.zeros(n)]
    s = np.c_[-np.sin(th), np.cos(th), np.zeros(n)]
    Hc = H[:, None]
    leg = 0.47 * H
    hip_h = leg * (1 - 0.42 * cr)
    lean = np.where(ref, 0.15, 0.3) + 0.9 * cr
    hip = c + z * hip_h[:, None] - f * (0.04 * H * cr)[:, None]
    shoulder = hip + (0.3 * H)[:, None] * (np.cos(lean)[:, None] * z + np.sin(lean)[:, None] * f)
    head = shoulder + (0.11 * H)[:, None] * (np.cos(lean * 0.5)[:, None] * z + np.sin(lean * 0.5)[:, None] * f)
    stance = np.where(goalie, 0.16, 0.085) * H
    pad = np.where(goalie, 0.075, 0.045) * H
    parts: list[_Part] = []
    every = np.ones(n, dtype=bool)

    def cols(attr: str) -> list[BGR]:
        return [getattr(st, attr) for st in styles]

    black = [(25, 25, 25)] * n
    for sign, ph in ((1.0, phi), (-1.0, phi + math.pi)):
        push = np.maximum(0.0, np.sin(ph))
        lift = 0.06 * H * np.maximum(0.0, -np.sin(ph)) * raw_amp
        foot = c + s * (sign * (stance + amp * push))[:, None] - f * (0.6 * amp * np.cos(ph))[:, None] + z * lift[:, None]
        hip_j = hip + s * (sign * 0.075 * H)[:, None]
        ankle = foot + z * (0.07 * H)[:, None]
        knee = (hip_j + ankle) / 2 + f * (0.11 * H * (cr + 0.35))[:, None]
        skate_half = f * (0.11 * H)[:, None]
        parts.append(_Part("box", _boxes(foot - skate_half + z * 0.04, foot + skate_half + z * 0.04,
                                         np.full(n, 0.035), np.full(n, 0.04), s), black, True, every))
        parts.append(_Part("box", _boxes(ankle, knee, pad, pad, s), cols("socks"), True, every))
        parts.append(_Part("box", _boxes(knee, hip_j, 0.06 * H, 0.06 * H, s), cols("pants"), True, every))
    parts.append(_Part("box", _boxes(hip - z * (0.04 * Hc), hip + z * (0.1 * Hc), 0.13 * H, 0.085 * H, s),
                       cols("pants"), True, every))
    tw = np.where(goalie, 0.23, 0.185) * H
    torso_lo = hip + z * (0.06 * Hc)
    parts.append(_Part("box", _boxes(torso_lo, shoulder, tw, 0.1 * H, s), cols("jersey"), True, every))
    if ref.any():
        stripe = [(20, 20, 20)] * n
        for off in (-0.12, -0.04, 0.04, 0.12):
            lo = torso_lo + s * (off * Hc)
            hi = shoulder + s * (off * Hc)
            parts.append(_Part("box", _boxes(lo, hi, 0.022 * H, 0.103 * H, s), stripe, True, ref))
    hand_f = np.where(ref, 0.05, 0.3) * H
    hands = []
    for sign in (1.0, -1.0):
        sh = shoulder + s * (sign * 0.17 * Hc)
        hand = (shoulder + f * hand_f[:, None] - z * (0.22 * Hc)
                + s * (sign * np.where(ref, 0.2, 0.1) * H)[:, None] - f * np.where(ref, 0.05 * H, 0.0)[:, None])
        hands.append(hand)
        parts.append(_Part("box", _boxes(sh, hand, 0.045 * H, 0.045 * H, s), cols("jersey"), True, every))
        if ref.any():
            mid = (sh + hand) / 2
            parts.append(_Part("box", _boxes(mid - (hand - sh) * 0.12, mid + (hand - sh) * 0.12, 0.047 * H, 0.047 * H, s),
                               [(20, 20, 20)] * n, True, ref))
        gw = np.where(goalie, 0.075, 0.05) * H
        parts.append(_Part("box", _boxes(hand - f * 0.02, hand + f * (0.06 * Hc), gw, gw, s), cols("gloves"), True, every))
    parts.append(_Part("ball", np.stack([head, head + z * (0.085 * Hc)], axis=1), cols("helmet"), True, every))
    # number panels: back (seen from behind: the body's left on the viewer's left) and chest
    up = shoulder - torso_lo
    up /= np.maximum(np.linalg.norm(up, axis=1, keepdims=True), 1e-9)
    mid = (torso_lo + shoulder) / 2 + up * (0.02 * Hc)
    numbered = np.array([st.number > 0 for st in styles])
    depth_off = f * (0.1 * Hc + 0.01)
    bw, bh_ = s * (0.12 * Hc), up * (0.1 * Hc)
    cw, ch_ = s * (0.08 * Hc), up * (0.07 * Hc)
    back = mid - depth_off
    front = mid + depth_off + up * (0.03 * Hc)
    # corners TL, TR, BR, BL as the viewer sees them: from behind the body's left (+s) is on the
    # viewer's left; from the front it is on the viewer's right
    panel = np.stack([back + bw + bh_, back - bw + bh_, back - bw - bh_, back + bw - bh_,
                      front - cw + ch_, front + cw + ch_, front + cw - ch_, front - cw - ch_], axis=1)
    parts.append(_Part("panel", panel, cols("jersey"), False, numbered))
    top = np.where((stick_side > 0)[:, None], hands[0], hands[1])
    blade = c + f * (0.5 * Hc) + s * (stick_side * 0.25 * H)[:, None] + z * 0.03
    sticks = ~ref
    parts.append(_Part("line", np.stack([top + z * 0.05, blade], axis=1), [(40, 55, 70)] * n, False, sticks))
    parts.append(_Part("line", np.stack([blade, blade + s * (stick_side * 0.2)[:, None] + f * 0.05], axis=1),
                       [(30, 30, 30)] * n, False, sticks))
    return parts


@dataclass
class DrawnBody:
    """Pixels drawn for one body: its full hull extent (unclipped) and its total pixel count."""

    index: int
    total_px: int
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive) of the unclipped full extent


_Poly = tuple[str, npt.NDArray[np.int32], BGR, bool, float, int]
#: index of the torso among :func:`body_parts` (legs 0–5, pants 6, torso 7)
TORSO_PART = 7


@functools.lru_cache(maxsize=256)
def number_texture(number: int, jersey: BGR) -> U8Array:
    """A jersey-coloured square with the number in a contrasting ink (48 × 48 px)."""
    tex = np.empty((48, 48, 3), np.uint8)
    tex[:] = jersey
    ink = (30, 30, 30) if sum(jersey) > 3 * 128 else (240, 240, 240)
    text = str(number)
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, 1.0, 3)
    scale = min(44.0 / tw, 38.0 / th)
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, 3)
    cv2.putText(tex, text, ((48 - tw) // 2, (48 + th) // 2), cv2.FONT_HERSHEY_DUPLEX, scale, ink, 3, cv2.LINE_AA)
    return tex


_NUMBER_SRC = np.array([[-0.5, -0.5], [47.5, -0.5], [47.5, 47.5], [-0.5, 47.5]], np.float32)


def _draw_panel(img: U8Array, pts: npt.NDArray[np.int32], jersey: BGR, number: int) -> None:
    uv = pts.reshape(4, 2).astype(np.float64) / (1 << SHIFT)  # cv2 pixel-centre coordinates
    hgt, wid = img.shape[:2]
    x0, y0 = max(int(np.floor(uv[:, 0].min())), 0), max(int(np.floor(uv[:, 1].min())), 0)
    x1, y1 = min(int(np.ceil(uv[:, 0].max())) + 1, wid), min(int(np.ceil(uv[:, 1].max())) + 1, hgt)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return
    M = cv2.getPerspectiveTransform(_NUMBER_SRC, (uv - np.array([x0, y0])).astype(np.float32))
    cv2.warpPerspective(number_texture(number, jersey), M, (x1 - x0, y1 - y0), dst=img[y0:y1, x0:x1],
                        flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)


def _draw(img: U8Array, polys: list[_Poly], colour_override: int | None, aa: bool, offset: tuple[int, int] = (0, 0)) -> None:
    line = cv2.LINE_AA if aa else cv2.LINE_8
    ox, oy = offset[0] * (1 << SHIFT), offset[1] * (1 << SHIFT)
    for kind, pts, colour, in_id, _, extra in polys:
        if colour_override is not None and not in_id:
            continue
        col: int | BGR = colour_override if colour_override is not None else colour
        shifted = pts - np.array([ox, oy], dtype=np.int32) if (ox or oy) else pts
        if kind == "box":
            cv2.fillConvexPoly(img, shifted, col, line, SHIFT)
        elif kind == "panel":
            _draw_panel(img, shifted, colour, extra)
        elif kind == "ball":
            cx, cy = (int(v) for v in shifted.reshape(-1)[:2])
            cv2.circle(img, (cx, cy), extra, col, -1, line, SHIFT)
        else:
            p = shifted.reshape(-1, 2)
            cv2.line(img, (int(p[0, 0]), int(p[0, 1])), (int(p[1, 0]), int(p[1, 1])), col, extra, line, SHIFT)


def draw_shadows(img: U8Array, cam: Camera, poses: list[BodyPose], darkness: float) -> None:
    """Contact shadows on the ice under the bodies (drawn before any body)."""
    if not poses or darkness <= 0:
        return
    t = np.linspace(0, 2 * math.pi, 14, endpoint=False)
    H = np.array([p.height_m for p in poses])
    th = np.array([p.heading_rad for p in poses])
    ex = np.stack([np.cos(t), np.sin(t)], axis=1)[None] * (H[:, None, None] * np.array([0.3, 0.2]))
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    x = np.array([p.x_m for p in poses])[:, None] + c * ex[:, :, 0] - s * ex[:, :, 1]
    y = np.array([p.y_m for p in poses])[:, None] + s * ex[:, :, 0] + c * ex[:, :, 1]
    uv, depth = project(camera_matrices(cam)[0], np.stack([x, y, np.zeros_like(x)], axis=2))
    hgt, wid = img.shape[:2]
    for i in range(len(poses)):
        if (depth[i] < NEAR_M).any():
            continue
        x0, y0 = (int(v) for v in np.floor(uv[i].min(axis=0)) - 1)
        x1, y1 = (int(v) for v in np.ceil(uv[i].max(axis=0)) + 2)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, wid), min(y1, hgt)
        if x1 <= x0 or y1 <= y0:
            continue
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(mask, to_cv(uv[i]) - np.array([x0 << SHIFT, y0 << SHIFT], dtype=np.int32), 255,
                           cv2.LINE_8, SHIFT)
        roi = img[y0:y1, x0:x1]
        cv2.copyTo(cv2.convertScaleAbs(roi, alpha=1.0 - darkness), mask, roi)


def draw_bodies(
    img: U8Array,
    idbuf: U8Array,
    cam: Camera,
    poses: list[BodyPose],
    styles: list[BodyStyle],
) -> list[DrawnBody | None]:
    """Draw every body far to near into ``img`` and ``idbuf`` (value = index + 1); per body its
    full pixel count.

    Returns one entry per pose: None where the body is behind the camera or entirely outside
    the image, else its unclipped extent and the number of pixels it covers when drawn alone
    (the denominator of the visibility).
    """
    n = len(poses)
    out: list[DrawnBody | None] = [None] * n
    if n == 0:
        return out
    hgt, wid = img.shape[:2]
    parts = body_parts(poses, styles)
    P, R, _ = camera_matrices(cam)
    projected = []
    n_behind = np.zeros(n, dtype=bool)
    torso_depth = np.zeros(n)
    lo = np.full((n, 2), np.inf)
    hi = np.full((n, 2), -np.inf)
    for part in parts:
        uv, depth = project(P, part.pts)  # (N, K, 2), (N, K)
        n_behind |= part.mask & (depth < NEAR_M).any(axis=1)
        if part.kind == "box":
            plo, phi = uv.min(axis=1), uv.max(axis=1)
            rad = np.zeros(n)
        elif part.kind == "ball":
            rad = np.linalg.norm(uv[:, 1] - uv[:, 0], axis=1)
        elif part.kind == "panel":
            rad = np.zeros(n)
            plo, phi = uv[:, 0] - rad[:, None], uv[:, 0] + rad[:, None]
        else:
            rad = np.zeros(n)
            plo, phi = lo, hi  # lines (sticks) do not count in the body's extent
        if part.kind not in ("line", "panel"):
            lo = np.where(part.mask[:, None], np.minimum(lo, plo), lo)
            hi = np.where(part.mask[:, None], np.maximum(hi, phi), hi)
        mean_depth = np.where(np.isfinite(depth).all(axis=1), depth.mean(axis=1), 0.0)
        if part is parts[TORSO_PART]:
            torso_depth = mean_depth
        projected.append((to_cv(uv), mean_depth.tolist(), rad.tolist()))
    centre = np.c_[[p.x_m for p in poses], [p.y_m for p in poses], [0.5 * p.height_m for p in poses]]
    body_depth = (centre - cam.centre) @ R[2]
    focal = cam.focal_px
    for i in np.argsort(-body_depth, kind="stable"):
        if n_behind[i]:
            continue
        if hi[i, 0] + 2 <= 0 or hi[i, 1] + 2 <= 0 or lo[i, 0] - 1 >= wid or lo[i, 1] - 1 >= hgt:
            continue
        polys: list[_Poly] = []
        for part, (pcv, mdepth, rads) in zip(parts, projected, strict=True):
            if not part.mask[i]:
                continue
            d = mdepth[i]
            if part.kind == "box":
                hull = cv2.convexHull(pcv[i].reshape(-1, 1, 2))
                polys.append(("box", hull, part.colours[i], part.in_id, d, 0))
            elif part.kind == "ball":
                polys.append(("ball", pcv[i, :1], part.colours[i], part.in_id, d, max(1, round(rads[i] * (1 << SHIFT)))))
            elif part.kind == "panel":
                seen_back = float(np.dot(cam.centre - centre[i], -np.array([math.cos(poses[i].heading_rad),
                                                                          math.sin(poses[i].heading_rad), 0.0]))) > 0
                quad = pcv[i, :4] if seen_back else pcv[i, 4:]
                polys.append(("panel", quad, part.colours[i], False, torso_depth[i] - 1e-3, styles[i].number))
            else:
                polys.append(("line", pcv[i], part.colours[i], part.in_id, d, max(1, round(0.03 * focal / d))))
        lo_i, hi_i = lo[i], hi[i]
        x0, y0 = math.floor(lo_i[0]) - 1, math.floor(lo_i[1]) - 1
        x1, y1 = math.ceil(hi_i[0]) + 2, math.ceil(hi_i[1]) + 2
        polys.sort(key=lambda t: -t[4])
        _draw(img, polys, None, True)
        _draw(idbuf, polys, int(i) + 1, False)
        scratch = np.zeros((y1 - y0, x1 - x0), np.uint8)
        _draw(scratch, polys, 1, False, (x0, y0))
        out[i] = DrawnBody(int(i), int(np.count_nonzero(scratch)), (x0, y0, x1, y1))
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
