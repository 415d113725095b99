"""The static arena: ice texture with every marking, boards, glass, goals, stands and ads.

Pixel convention (used by every file of the oracle): an image spans ``[0, W] × [0, H]`` in
continuous pixel coordinates; pixel ``(col, row)`` covers ``[col, col+1) × [row, row+1)``, so
its centre is ``(col + 0.5, row + 0.5)``. This matches :class:`tasks.synth.camera.Camera`
(principal point at ``(W/2, H/2)``). OpenCV draws with pixel centres at integers, hence the
``-0.5`` shift wherever a continuous coordinate is handed to cv2.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tasks.rink import INCH, RinkTemplate, boards_outline, markings
from tasks.synth.camera import Camera
from tasks.synth.config import ClipConfig

FloatArray = npt.NDArray[np.float64]
U8Array = npt.NDArray[np.uint8]

SHIFT = 4
SCALE = float(1 << SHIFT)
NEAR_M = 0.3
#: texture levels, pixels per metre (finest first)
LEVELS_PPM: tuple[float, ...] = (40.0, 20.0, 10.0, 5.0)
TEX_MARGIN_M = 1.0
ARENA_DARK = (38, 34, 32)
ICE_BGR = np.array([238.0, 234.0, 228.0])
RED_BGR = (45, 40, 190)
BLUE_BGR = (150, 78, 22)
CREASE_BGR = (235, 200, 150)
GLASS_TOP_M = 1.8


@functools.lru_cache(maxsize=64)
def camera_matrices(cam: Camera) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(P, R, K) of a camera, computed once per camera (Camera recomputes them on each access)."""
    return cam.P, cam.R, cam.K


def _lit(bgr: tuple[int, int, int], k: float) -> tuple[int, int, int]:
    return (int(min(255, bgr[0] * k)), int(min(255, bgr[1] * k)), int(min(255, bgr[2] * k)))


def project(P: FloatArray, xyz: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(…, 3) world points → (…, 2) continuous pixels and (…,) depth (NaN-free; depth may be ≤ 0)."""
    flat = xyz.reshape(-1, 3)
    hom = flat @ P[:, :3].T + P[:, 3]
    w = hom[:, 2]
    safe = np.where(np.abs(w) < 1e-9, 1e-9, w)
    uv = hom[:, :2] / safe[:, None]
    return uv.reshape(*xyz.shape[:-1], 2), w.reshape(xyz.shape[:-1])


def to_cv(uv: FloatArray) -> npt.NDArray[np.int32]:
    """Continuous pixels (…, 2) → cv2 fixed-point points (shift=SHIFT), clamped to a safe range."""
    return np.asarray(np.clip(np.rint((uv - 0.5) * SCALE), -(2**26), 2**26), dtype=np.int32)


def _clip_polygon_near(cam_pts: FloatArray, near: float) -> FloatArray:
    """Sutherland–Hodgman clip of a polygon (M, 3) in camera coordinates against z >= near."""
    out: list[FloatArray] = []
    m = len(cam_pts)
    for i in range(m):
        a, b = cam_pts[i], cam_pts[(i + 1) % m]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def draw_quads(
    img: U8Array,
    cam: Camera,
    quads: FloatArray,
    colours: list[tuple[int, int, int]],
    aa: bool = True,
    value: int | None = None,
) -> None:
    """Fill world quads (Q, 4, 3) into ``img`` (colour per quad, or ``value`` for a 1-channel buffer)."""
    if len(quads) == 0:
        return
    P, R, K = camera_matrices(cam)
    uv, depth = project(P, quads)
    hgt, wid = img.shape[:2]
    ok = np.asarray((depth > NEAR_M).all(axis=1), dtype=bool)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    visible = (hi[:, 0] > 0) & (lo[:, 0] < wid) & (hi[:, 1] > 0) & (lo[:, 1] < hgt)
    line = cv2.LINE_AA if aa else cv2.LINE_8
    c = cam.centre
    pts_cv = to_cv(uv)
    for q in np.flatnonzero(visible | ~ok):
        colour = value if value is not None else colours[q]
        if ok[q]:
            cv2.fillConvexPoly(img, pts_cv[q], colour, line, SHIFT)
            continue
        if not (depth[q] > NEAR_M).any():
            continue
        cam_pts = (quads[q] - c) @ R.T
        clipped = _clip_polygon_near(cam_pts, NEAR_M)
        if len(clipped) < 3:
            continue
        pix = clipped @ K.T
        uvq = pix[:, :2] / pix[:, 2:3]
        cv2.fillConvexPoly(img, to_cv(uvq), colour, line, SHIFT)


def draw_lines3d(
    img: U8Array, cam: Camera, segs: FloatArray, colour: tuple[int, int, int], thickness: int = 1
) -> None:
    """Draw world segments (S, 2, 3) whose both ends are in front of the camera."""
    if len(segs) == 0:
        return
    uv, depth = project(camera_matrices(cam)[0], segs)
    ok = (depth > NEAR_M).all(axis=1)
    if not ok.any():
        return
    cv2.polylines(img, list(to_cv(uv[ok])), False, colour, thickness, cv2.LINE_AA, SHIFT)


# --- ice ------------------------------------------------------------------------------------


def _tex_matrix(rink: RinkTemplate, ppm: float) -> FloatArray:
    """Rink metres → texture pixel indices (cv2 convention) at ``ppm`` pixels per metre."""
    hl, hw = rink.half_length_m + TEX_MARGIN_M, rink.half_width_m + TEX_MARGIN_M
    return np.array([[ppm, 0.0, hl * ppm - 0.5], [0.0, -ppm, hw * ppm - 0.5], [0.0, 0.0, 1.0]])


def build_ice(cfg: ClipConfig, rng: np.random.Generator) -> list[U8Array]:
    """Top-down ice textures (one per :data:`LEVELS_PPM`), lighting baked in, every marking drawn."""
    rink = cfg.rink
    ppm = LEVELS_PPM[0]
    wid = math.ceil((rink.length_m + 2 * TEX_MARGIN_M) * ppm)
    hgt = math.ceil((rink.width_m + 2 * TEX_MARGIN_M) * ppm)
    T = _tex_matrix(rink, ppm)

    def pts(xy: FloatArray) -> npt.NDArray[np.int32]:
        hom = np.c_[xy, np.ones(len(xy))] @ T.T
        return np.asarray(np.rint(hom[:, :2] * SCALE), dtype=np.int32)

    tex = np.empty((hgt, wid, 3), np.uint8)
    tex[:] = ARENA_DARK
    cv2.fillPoly(tex, [pts(boards_outline(rink, 48))], tuple(int(c) for c in ICE_BGR), cv2.LINE_AA, SHIFT)
    # scuffs and skate marks: low-amplitude, low-frequency grain
    small = rng.normal(0, 1, (hgt // 16 + 1, wid // 16 + 1, 1)).astype(np.float32)
    grain = cv2.resize(small, (wid, hgt), interpolation=cv2.INTER_CUBIC)[:, :, None]
    fine = cv2.GaussianBlur(rng.normal(0, 1, (hgt // 2, wid // 2)).astype(np.float32), (0, 0), 1.2)
    fine = cv2.resize(fine, (wid, hgt), interpolation=cv2.INTER_LINEAR)[:, :, None]
    # paint first, on 8 bits (OpenCV anti-aliases only 8-bit images): creases, lines, spots
    for m in markings(rink):
        if m.name.startswith("crease"):
            cv2.fillPoly(tex, [pts(m.points_m)], CREASE_BGR, cv2.LINE_AA, SHIFT)
    for m in markings(rink):
        if m.colour == "boards":
            continue
        colour = RED_BGR if m.colour == "red" else BLUE_BGR
        if m.kind == "disc":
            cv2.fillPoly(tex, [pts(m.points_m)], colour, cv2.LINE_AA, SHIFT)
        else:
            thick = max(1, round(m.width_m * ppm))
            cv2.polylines(tex, [pts(m.points_m)], m.closed, colour, thick, cv2.LINE_AA, SHIFT)
    # the centre line's white checks (NHL style): short light dashes inside the red line
    hw = rink.half_width_m
    for y in np.arange(-hw + 0.5, hw, 1.0):
        seg = np.array([[0.0, y], [0.0, y + 0.15]])
        cv2.polylines(tex, [pts(seg)], False, (200, 200, 205), max(1, round(3 * INCH * ppm)), cv2.LINE_AA, SHIFT)
    inside = np.zeros((hgt, wid), np.uint8)
    cv2.fillPoly(inside, [pts(boards_outline(rink, 48))], 1, cv2.LINE_8, SHIFT)
    t = tex.astype(np.float32)
    t -= (grain * 3.0 + fine * 2.0) * inside[:, :, None]
    # lighting: pools under the roof lights, darker ends, global level (computed coarse, smooth)
    cw, ch = wid // 8 + 1, hgt // 8 + 1
    xs = (np.arange(cw) + 0.5) * (wid / cw) / ppm - (rink.half_length_m + TEX_MARGIN_M)
    ys = (rink.half_width_m + TEX_MARGIN_M) - (np.arange(ch) + 0.5) * (hgt / ch) / ppm
    gx, gy = np.meshgrid(xs.astype(np.float32), ys.astype(np.float32))
    gain = np.ones((ch, cw), np.float32)
    u = cfg.unevenness
    if u > 0:
        for lx in np.linspace(-rink.half_length_m * 0.75, rink.half_length_m * 0.75, 6):
            for ly in (-rink.half_width_m * 0.45, rink.half_width_m * 0.45):
                amp = 0.10 * u * rng.uniform(0.6, 1.4)
                sig = rng.uniform(5.0, 9.0)
                gain += amp * np.exp(-((gx - lx) ** 2 + (gy - ly) ** 2) / (2 * sig * sig))
        gain -= 0.22 * u * (np.abs(gx) / rink.half_length_m) ** 3
        tilt_dir = rng.uniform(-1, 1)
        gain += 0.06 * u * tilt_dir * gx / rink.half_length_m
    gain = np.asarray(cv2.resize(gain, (wid, hgt), interpolation=cv2.INTER_LINEAR), dtype=np.float32)
    gain *= cfg.lighting
    t *= gain[:, :, None]
    tex = np.clip(t, 0, 255).astype(np.uint8)
    levels = [tex]
    for p in LEVELS_PPM[1:]:
        w2 = math.ceil((rink.length_m + 2 * TEX_MARGIN_M) * p)
        h2 = math.ceil((rink.width_m + 2 * TEX_MARGIN_M) * p)
        levels.append(np.asarray(cv2.resize(tex, (w2, h2), interpolation=cv2.INTER_AREA), dtype=np.uint8))
    return levels


@dataclass(frozen=True)
class BoardGeometry:
    """The boards split into straight segments: ends ``a``/``b`` (S, 2), outward normal ``n``
    of each segment and the vertex normals ``na``/``nb`` at its ends (so offset outlines close)."""

    a: FloatArray
    b: FloatArray
    n: FloatArray
    na: FloatArray
    nb: FloatArray


def board_segments(rink: RinkTemplate, max_len_m: float = 1.0, per_corner: int = 24) -> BoardGeometry:
    """Segments of the boards' inner face (counter-clockwise), straights cut to ``max_len_m``."""
    outline = boards_outline(rink, per_corner)
    a_list: list[FloatArray] = []
    b_list: list[FloatArray] = []
    m = len(outline)
    for i in range(m):
        p, q = outline[i], outline[(i + 1) % m]
        seg = float(np.linalg.norm(q - p))
        if seg < 1e-9:
            continue
        k = max(1, math.ceil(seg / max_len_m))
        ts = np.linspace(0, 1, k + 1)
        pts = p[None, :] + ts[:, None] * (q - p)[None, :]
        a_list.extend(pts[:-1])
        b_list.extend(pts[1:])
    a, b = np.array(a_list), np.array(b_list)
    d = b - a
    # outline is counter-clockwise, so the outward normal is the tangent turned clockwise
    n = np.stack([d[:, 1], -d[:, 0]], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    na = n + np.roll(n, 1, axis=0)
    na /= np.linalg.norm(na, axis=1, keepdims=True)
    return BoardGeometry(a, b, n, na, np.roll(na, -1, axis=0))


class TexturedPlane:
    """A textured world rectangle ``origin + a·U + b·V`` (a, b in [0, 1]; texture row 0 at
    ``origin``), drawn as vertical strips so parts behind the camera can be dropped."""

    def __init__(self, tex: U8Array, origin: FloatArray, U: FloatArray, V: FloatArray, strips: int = 8) -> None:
        self.origin, self.U, self.V = np.asarray(origin, float), np.asarray(U, float), np.asarray(V, float)
        h, w = tex.shape[:2]
        self.strips: list[tuple[U8Array, float, float, int]] = []
        edges = np.linspace(0, w, strips + 1).round().astype(int)
        for i in range(strips):
            c0, c1 = int(edges[i]), int(edges[i + 1])
            c1o = min(w, c1 + 2)  # a little overlap so interpolation leaves no seam
            part = np.ascontiguousarray(tex[:, c0:c1o])
            self.strips.append((part, c0 / w, c1o / w, c0))
        self.w, self.h = w, h
        self.mean_colour = tuple(int(c) for c in tex.reshape(-1, 3).mean(axis=0))

    def draw(self, img: U8Array, cam: Camera) -> None:
        hgt, wid = img.shape[:2]
        P = camera_matrices(cam)[0]
        for part, a0, a1, _ in self.strips:
            corners = np.array([
                self.origin + a0 * self.U, self.origin + a1 * self.U,
                self.origin + a1 * self.U + self.V, self.origin + a0 * self.U + self.V,
            ])
            uv, depth = project(P, corners)
            if (depth <= NEAR_M).any():
                continue
            lo = np.floor(uv.min(axis=0)).astype(int)
            hi = np.ceil(uv.max(axis=0)).astype(int) + 1
            x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
            x1, y1 = min(int(hi[0]), wid), min(int(hi[1]), hgt)
            if x1 - x0 < 1 or y1 - y0 < 1:
                continue
            ph, pw = part.shape[:2]
            src = np.array([[-0.5, -0.5], [pw - 0.5, -0.5], [pw - 0.5, ph - 0.5], [-0.5, ph - 0.5]], np.float32)
            dst = (uv - 0.5 - np.array([x0, y0])).astype(np.float32)
            M = cv2.getPerspectiveTransform(src, dst)
            cv2.warpPerspective(part, M, (x1 - x0, y1 - y0), dst=img[y0:y1, x0:x1], flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_TRANSPARENT)


class _TrapezoidPlane(TexturedPlane):
    """A textured world quadrilateral given by its 4 corners (texture corners TL, TR, BR, BL)."""

    def __init__(self, tex: U8Array, tl: FloatArray, tr: FloatArray, br: FloatArray, bl: FloatArray) -> None:
        self.corners = np.array([tl, tr, br, bl], dtype=float)
        self.tex = np.ascontiguousarray(tex)
        self.mean_colour = tuple(int(c) for c in tex.reshape(-1, 3).mean(axis=0))

    def draw(self, img: U8Array, cam: Camera) -> None:
        uv, depth = project(camera_matrices(cam)[0], self.corners)
        if (depth <= NEAR_M).any():
            return
        hgt, wid = img.shape[:2]
        lo = np.floor(uv.min(axis=0)).astype(int)
        hi = np.ceil(uv.max(axis=0)).astype(int) + 1
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        x1, y1 = min(int(hi[0]), wid), min(int(hi[1]), hgt)
        if x1 - x0 < 1 or y1 - y0 < 1:
            return
        ph, pw = self.tex.shape[:2]
        src = np.array([[-0.5, -0.5], [pw - 0.5, -0.5], [pw - 0.5, ph - 0.5], [-0.5, ph - 0.5]], np.float32)
        dst = (uv - 0.5 - np.array([x0, y0])).astype(np.float32)
        M = cv2.getPerspectiveTransform(src, dst)
        cv2.warpPerspective(self.tex, M, (x1 - x0, y1 - y0), dst=img[y0:y1, x0:x1], flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_TRANSPARENT)


_SYLLABLES = ("RINK", "ICE", "NORD", "PRO", "MAX", "VOLT", "GLAC", "TEK", "BLUE", "STAR", "CO", "ZEN", "POLAR",
              "FROST", "EDGE", "AXIS", "NOVA", "PEAK", "BOLT", "LYNX")


def _brand(rng: np.random.Generator) -> str:
    k = int(rng.integers(1, 3))
    return "".join(str(rng.choice(_SYLLABLES)) for _ in range(k))


def _ads_texture(length_m: float, height_m: float, ppm: float, rng: np.random.Generator, clutter: float,
                 lighting: float) -> U8Array:
    """Board face: white, yellow kick plate, ad panels with brand names."""
    w, h = max(2, round(length_m * ppm)), max(2, round(height_m * ppm))
    tex = np.full((h, w, 3), 228, np.uint8)
    kick = round(0.22 * ppm)
    tex[h - kick :, :] = (40, 200, 235)
    x = 0.0
    top, bottom = round(0.12 * ppm), h - round(0.3 * ppm)
    while x < length_m:
        pw = float(rng.uniform(2.5, 5.0))
        if rng.random() < 0.85 * clutter:
            c0, c1 = round(x * ppm) + 2, round(min(x + pw, length_m) * ppm) - 2
            bg = tuple(int(v) for v in rng.integers(20, 250, 3))
            fg = tuple(255 - v for v in bg) if rng.random() < 0.5 else (255, 255, 255)
            cv2.rectangle(tex, (c0, top), (c1, bottom), bg, -1)
            text = _brand(rng)
            scale = (bottom - top) * 0.75 / 22.0
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, max(1, round(scale * 1.5)))
            if tw > c1 - c0 - 4:
                scale *= (c1 - c0 - 4) / max(tw, 1)
                (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, max(1, round(scale * 1.5)))
            org = (c0 + (c1 - c0 - tw) // 2, top + (bottom - top + th) // 2)
            cv2.putText(tex, text, org, cv2.FONT_HERSHEY_DUPLEX, scale, fg, max(1, round(scale * 1.5)), cv2.LINE_AA)
        x += pw
    return np.asarray(np.clip(tex * lighting, 0, 255), dtype=np.uint8)


def _crowd_texture(length_m: float, slope_m: float, ppm: float, rng: np.random.Generator, clutter: float,
                   lighting: float, ads_ribbon: bool, aisles: bool = True) -> U8Array:
    """Stands seen from the ice: rows of seats with spectators (torso + head), aisles, an ad ribbon."""
    w, h = max(2, round(length_m * ppm)), max(2, round(slope_m * ppm))
    seat = np.array([70.0, 55.0, 50.0]) * rng.uniform(0.6, 1.3)
    tex = np.empty((h, w, 3), np.uint8)
    tex[:] = np.clip(seat, 0, 255).astype(np.uint8)
    row_m = 0.85
    n_rows = int(slope_m / row_m)
    occ = 0.25 + 0.7 * clutter
    seats = max(1, int(length_m / 0.55))
    occupied = rng.random((n_rows, seats)) < occ
    jitter = rng.uniform(0, 0.3, n_rows)
    shirts = rng.integers(15, 215, (n_rows, seats, 3)) * 0.55 + rng.integers(20, 160, (n_rows, seats, 1)) * 0.45
    widths = 0.42 * ppm * rng.uniform(0.8, 1.1, (n_rows, seats))
    skins = np.array([(150, 170, 215), (110, 140, 190), (70, 95, 140), (40, 60, 90)])[rng.integers(0, 4, (n_rows, seats))]
    line_col = tuple(int(c * 0.6) for c in seat)
    head_r = max(1, round(0.12 * ppm))
    for r in range(n_rows):
        y_top = h - (r + 1) * row_m * ppm
        cv2.line(tex, (0, round(y_top)), (w, round(y_top)), line_col, max(1, round(0.06 * ppm)))
        body_top, body_bot, head_y = round(y_top + 0.35 * ppm), round(y_top + row_m * ppm), round(y_top + 0.2 * ppm)
        for k in np.flatnonzero(occupied[r]):
            cx = round((jitter[r] + 0.55 * k) * ppm)
            half = int(widths[r, k]) // 2
            cv2.rectangle(tex, (cx - half, body_top), (cx + half, body_bot), shirts[r, k].tolist(), -1)
            cv2.circle(tex, (cx, head_y), head_r, skins[r, k].tolist(), -1)
    for ax in np.arange(float(rng.uniform(3, 8)), length_m if aisles else 0.0, float(rng.uniform(9, 14))):
        c = round(ax * ppm)
        cv2.rectangle(tex, (c, 0), (c + round(1.1 * ppm), h), (95, 95, 100), -1)
    if ads_ribbon:
        rib = round(0.7 * ppm)
        tex[h - rib :] = (20, 20, 20)
        x = 0.0
        while x < length_m:
            pw = float(rng.uniform(4.0, 8.0))
            if rng.random() < clutter:
                text = _brand(rng)
                scale = rib * 0.7 / 22.0
                colour = tuple(int(c) for c in rng.integers(60, 256, 3))
                cv2.putText(tex, text, (round(x * ppm) + 4, h - round(rib * 0.2)), cv2.FONT_HERSHEY_SIMPLEX,
                            scale, colour, max(1, round(scale * 1.6)), cv2.LINE_AA)
            x += pw
    return np.asarray(np.clip(tex.astype(np.float32) * (0.8 * lighting), 0, 255), dtype=np.uint8)


class Arena:
    """Everything static in the arena for one clip, ready to draw for any camera."""

    STAND_RISE = (32.0, 20.0)  # the stands climb 32 m outward and 20 m up from the glass
    STANDS_PPM = 14.0
    ADS_PPM = 40.0

    def __init__(self, cfg: ClipConfig, rng: np.random.Generator, cam_xyz: tuple[float, float, float]) -> None:
        self.cfg = cfg
        self.rink = rink = cfg.rink
        self.ice = build_ice(cfg, rng)
        self.tex_T = [_tex_matrix(rink, p) for p in LEVELS_PPM]
        lit, clutter = cfg.lighting, cfg.clutter
        bh = rink.board_height_m
        hl, hw, r = rink.half_length_m, rink.half_width_m, rink.corner_radius_m
        xc, yc = hl - r, hw - r
        cam_x, cam_y, cam_z = cam_xyz
        geo = board_segments(rink, max_len_m=6.0, per_corner=12)
        mid = (geo.a + geo.b) / 2
        self.front = np.sum((np.array([cam_x, cam_y])[None, :] - mid) * geo.n, axis=1) > 0
        corner = (np.abs(mid[:, 0]) > xc + 1e-6) & (np.abs(mid[:, 1]) > yc + 1e-6)
        s = len(geo.a)

        def quads(sel: npt.NDArray[np.bool_], z0: float, z1: float, off0: float = 0.0, off1: float = 0.0) -> FloatArray:
            a, b, na, nb = geo.a[sel], geo.b[sel], geo.na[sel], geo.nb[sel]
            k = len(a)
            return np.stack([
                np.c_[a + na * off0, np.full(k, z0)], np.c_[b + nb * off0, np.full(k, z0)],
                np.c_[b + nb * off1, np.full(k, z1)], np.c_[a + na * off1, np.full(k, z1)],
            ], axis=1)

        def shade(bgr: npt.ArrayLike, k: int) -> list[tuple[int, int, int]]:
            arr = np.clip(np.broadcast_to(np.asarray(bgr, float), (k, 3)) * lit, 0, 255).astype(int)
            return [tuple(int(v) for v in row) for row in arr]  # type: ignore[misc]

        # background boards: textured straights (ads), plain quads in the back corners
        Z = np.array([0.0, 0.0, 1.0])
        self.planes: list[TexturedPlane] = []
        for origin, U, length in (
            (np.array([-xc, hw, bh]), np.array([2 * xc, 0.0, 0.0]), 2 * xc),
            (np.array([hl, yc, bh]), np.array([0.0, -2 * yc, 0.0]), 2 * yc),
            (np.array([-hl, -yc, bh]), np.array([0.0, 2 * yc, 0.0]), 2 * yc),
        ):
            tex = _ads_texture(length, bh, self.ADS_PPM, rng, clutter, lit)
            self.planes.append(TexturedPlane(tex, origin, U, -bh * Z, strips=8))
        back_corner = corner & ~self.front
        self.corner_face = quads(back_corner, 0.0, bh)
        self.corner_face_c = shade([228.0, 228.0, 226.0], len(self.corner_face))
        self.corner_kick = quads(back_corner, 0.0, 0.22)
        self.corner_kick_c = shade([40.0, 200.0, 235.0], len(self.corner_kick))
        # stands: textured far / end / near planes, flat rows in the corners
        run, rise = self.STAND_RISE
        self.stands: list[TexturedPlane] = []
        z0 = 1.3
        for origin, U, V, length, slope, ribbon in (
            (np.array([-xc, hw + 0.4 + run, z0 + rise]), np.array([2 * xc, 0.0, 0.0]), np.array([0.0, -run, -rise]),
             2 * xc, math.hypot(run, rise), True),
            (np.array([hl + 0.4 + run, yc, z0 + rise]), np.array([0.0, -2 * yc, 0.0]), np.array([-run, 0.0, -rise]),
             2 * yc, math.hypot(run, rise), True),
            (np.array([-hl - 0.4 - run, -yc, z0 + rise]), np.array([0.0, 2 * yc, 0.0]), np.array([run, 0.0, -rise]),
             2 * yc, math.hypot(run, rise), True),
        ):
            tex = _crowd_texture(length, slope, self.STANDS_PPM, rng, clutter, lit, ribbon)
            self.stands.append(TexturedPlane(tex, origin, U, V, strips=8))
        near_run = max(2.0, -hw - 0.4 - (cam_y + 2.5))
        near_rise = max(1.0, cam_z - 3.0 - z0)
        tex = _crowd_texture(2 * xc + 8, math.hypot(near_run, near_rise), self.STANDS_PPM, rng, clutter, lit * 0.55, False)
        self.near_stands = TexturedPlane(tex, np.array([-xc - 4, -hw - 0.4, z0]), np.array([2 * xc + 8, 0.0, 0.0]),
                                         np.array([0.0, -near_run, near_rise]), strips=8)
        # corner stands: one textured panel per corner segment, fanning out with the boards
        slope = math.hypot(run, rise)
        corner_tex = _crowd_texture(8 * math.pi * r / 2, slope, self.STANDS_PPM, rng, clutter, lit, True, aisles=False)
        # a flat under-layer in the crowd's mean colour hides the seams between the panels
        self.corner_under = quads(back_corner, z0, z0 + rise, 0.4, 0.4 + run)
        mc = corner_tex.reshape(-1, 3).mean(axis=0)
        self.corner_under_c = [(int(mc[0]), int(mc[1]), int(mc[2]))] * len(self.corner_under)
        col = 0
        for a, b, na, nb in zip(geo.a[back_corner], geo.b[back_corner], geo.na[back_corner], geo.nb[back_corner],
                                strict=True):
            seg_len = float(np.linalg.norm(b - a))
            top_a = np.r_[a + na * (0.4 + run), z0 + rise]
            top_b = np.r_[b + nb * (0.4 + run), z0 + rise]
            bot_a = np.r_[a + na * 0.4, z0]
            w_px = max(2, round(seg_len * self.STANDS_PPM))
            if col + w_px > corner_tex.shape[1]:
                col = 0
            part = corner_tex[:, col : col + w_px]
            col += w_px
            # the far edge is longer than the near one: a trapezoid, mapped by its 4 corners
            self.stands.append(_TrapezoidPlane(part, top_a, top_b, np.r_[b + nb * 0.4, z0], bot_a))
        # the near boards, seen from behind (camera side)
        self.front_back = quads(self.front, 0.0, bh)
        self.front_back_c = shade([205.0, 208.0, 210.0], len(self.front_back))
        self.front_top = quads(self.front, bh, bh, 0.0, 0.12)
        self.front_top_c = shade([60.0, 60.0, 200.0], len(self.front_top))
        # caps, glass stanchions (every ~2 m) and glass top, from a finer outline
        fine = board_segments(rink, max_len_m=2.0, per_corner=12)
        fmid = (fine.a + fine.b) / 2
        self.fine_front = np.sum((np.array([cam_x, cam_y])[None, :] - fmid) * fine.n, axis=1) > 0
        k = len(fine.a)
        self.cap_segs = np.stack([np.c_[fine.a, np.full(k, bh)], np.c_[fine.b, np.full(k, bh)]], axis=1)
        self.stanchions = np.stack([np.c_[fine.a, np.full(k, bh)], np.c_[fine.a, np.full(k, GLASS_TOP_M)]], axis=1)
        self.glass_top = np.stack([np.c_[fine.a, np.full(k, GLASS_TOP_M)], np.c_[fine.b, np.full(k, GLASS_TOP_M)]], axis=1)
        self.goal_segs = self._goal_segments()
        self.n_segments = s

    def _goal_segments(self) -> FloatArray:
        segs: list[list[list[float]]] = []
        r = self.rink
        half = r.goal_post_spacing_m / 2
        for sx in (-1.0, 1.0):
            gx = sx * r.goal_line_x_m
            back = gx + sx * 1.0
            for y in (-half, half):
                segs.append([[gx, y, 0.0], [gx, y, 1.22]])
                segs.append([[gx, y, 1.22], [back, y * 0.9, 0.6]])
                segs.append([[back, y * 0.9, 0.6], [back, y * 0.9, 0.0]])
                segs.append([[gx, y, 0.0], [back, y * 0.9, 0.0]])
            segs.append([[gx, -half, 1.22], [gx, half, 1.22]])
            segs.append([[back, -half * 0.9, 0.0], [back, half * 0.9, 0.0]])
        return np.array(segs, dtype=float)

    # --- drawing ---------------------------------------------------------------------------

    def draw_ice(self, cam: Camera) -> U8Array:
        """The ice (and the dark arena where there is no ice) warped into a new frame, each band
        of rows from the texture level that matches its ground resolution (no aliasing far away,
        no blur near by)."""
        wid, hgt = cam.width_px, cam.height_px
        H = cam.rink_to_image()
        Hinv = cam.image_to_rink()
        S = np.array([[1.0, 0, -0.5], [0, 1.0, -0.5], [0, 0, 1.0]])
        rows = np.arange(hgt) + 0.5
        uc = wid / 2
        p0 = np.c_[np.full(hgt, uc), rows, np.ones(hgt)] @ Hinv.T
        p1 = np.c_[np.full(hgt, uc), rows + 1, np.ones(hgt)] @ Hinv.T
        p2 = np.c_[np.full(hgt, uc + 1), rows, np.ones(hgt)] @ Hinv.T
        with np.errstate(divide="ignore", invalid="ignore"):
            g0 = p0[:, :2] / p0[:, 2:3]
            g1 = p1[:, :2] / p1[:, 2:3]
            g2 = p2[:, :2] / p2[:, 2:3]
            eff = 1.0 / np.sqrt(np.linalg.norm(g1 - g0, axis=1) * np.linalg.norm(g2 - g0, axis=1))
        # rows whose ray points down hit the ice ahead of the camera
        ray = np.c_[np.zeros(hgt), rows - hgt / 2, np.full(hgt, cam.focal_px)]
        down = (ray @ camera_matrices(cam)[1])[:, 2] < 0
        eff = np.where(down & np.isfinite(eff), eff, 0.0)
        # the finest level whose texels are at most 1.6× denser than the image's ground sampling
        level = np.full(hgt, len(LEVELS_PPM) - 1, dtype=np.int64)
        for i in range(len(LEVELS_PPM) - 1, -1, -1):
            level = np.where(LEVELS_PPM[i] <= 1.6 * eff, i, level)
        frame = np.empty((hgt, wid, 3), np.uint8)
        start = 0
        while start < hgt:
            lv = int(level[start])
            end = start + 1
            while end < hgt and level[end] == lv:
                end += 1
            if end - start < 8 and end < hgt:
                level[start:end] = level[end]
                continue
            if not down[start:end].any():
                frame[start:end] = ARENA_DARK
            else:
                M = np.array([[1.0, 0, 0], [0, 1.0, -start], [0, 0, 1.0]]) @ S @ H @ np.linalg.inv(self.tex_T[lv])
                frame[start:end] = cv2.warpPerspective(
                    self.ice[lv], M, (wid, end - start), flags=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=ARENA_DARK,
                )
            start = end
        return frame

    def draw_background(self, img: U8Array, cam: Camera) -> None:
        """Stands, far/end boards with ads, glass and goals: everything behind the players."""
        self.near_stands.draw(img, cam)
        draw_quads(img, cam, self.corner_under, self.corner_under_c, aa=False)
        for plane in self.stands:
            plane.draw(img, cam)
        for plane in self.planes:
            plane.draw(img, cam)
        draw_quads(img, cam, self.corner_face, self.corner_face_c, aa=True)
        draw_quads(img, cam, self.corner_kick, self.corner_kick_c, aa=True)
        lit = self.cfg.lighting
        back = ~self.fine_front
        grey = _lit((150, 150, 150), lit)
        draw_lines3d(img, cam, self.cap_segs[back], _lit((60, 60, 200), lit), 2)
        draw_lines3d(img, cam, self.stanchions[back], grey, 1)
        draw_lines3d(img, cam, self.glass_top[back], grey, 1)
        draw_lines3d(img, cam, self.goal_segs, _lit((40, 40, 210), lit), 2)

    def draw_foreground(self, img: U8Array, cam: Camera, idbuf: U8Array | None) -> None:
        """The near boards and their glass, in front of everything on the ice."""
        draw_quads(img, cam, self.front_back, self.front_back_c, aa=True)
        draw_quads(img, cam, self.front_top, self.front_top_c, aa=True)
        if idbuf is not None:
            draw_quads(idbuf, cam, self.front_back, [], aa=False, value=0)
        lit = self.cfg.lighting
        grey = _lit((120, 120, 120), lit)
        draw_lines3d(img, cam, self.stanchions[self.fine_front], grey, 2)
        draw_lines3d(img, cam, self.glass_top[self.fine_front], grey, 1)

    def draw_static(self, cam: Camera) -> U8Array:
        """Ice plus everything behind the players, for ``cam``."""
        img = self.draw_ice(cam)
        self.draw_background(img, cam)
        return img


class StaticCache:
    """Renders the static arena once per view and re-uses it while the camera only rotates.

    The broadcast camera turns and zooms about a fixed centre, so any two of its images are
    related by the exact homography ``K₂ R₂ R₁ᵀ K₁⁻¹`` whatever the depth of the scene. The
    arena is drawn into a larger virtual view (``margin`` of extra field on each side) and each
    frame is one warp of it; the view is redrawn when the frame leaves it or zooms too far.
    """

    def __init__(self, arena: Arena, margin: float = 0.3, max_zoom_ratio: float = 1.12) -> None:
        self.arena = arena
        self.margin = margin
        self.max_zoom_ratio = max_zoom_ratio
        self.view: Camera | None = None
        self.image: U8Array | None = None
        self.n_renders = 0

    @staticmethod
    def _between(src: Camera, dst: Camera) -> FloatArray:
        """Homography from ``src`` image pixels to ``dst`` image pixels (continuous coordinates)."""
        _, Rs, Ks = camera_matrices(src)
        _, Rd, Kd = camera_matrices(dst)
        G = Kd @ Rd @ Rs.T @ np.linalg.inv(Ks)
        return np.asarray(G / G[2, 2], dtype=float)

    def _covers(self, view: Camera, cam: Camera) -> bool:
        ratio = cam.focal_px / view.focal_px
        if not (1 / self.max_zoom_ratio <= ratio <= self.max_zoom_ratio):
            return False
        G = self._between(cam, view)
        w, h = cam.width_px, cam.height_px
        corners = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], float) @ G.T
        if (corners[:, 2] <= 0).any():
            return False
        uv = corners[:, :2] / corners[:, 2:3]
        return bool((uv[:, 0] >= 1).all() and (uv[:, 0] <= view.width_px - 1).all()
                    and (uv[:, 1] >= 1).all() and (uv[:, 1] <= view.height_px - 1).all())

    def frame(self, cam: Camera) -> U8Array:
        """The static arena as ``cam`` sees it."""
        if self.view is not None and self.image is not None and self.view == cam:
            return self.image.copy()
        if self.view is None or self.image is None or not self._covers(self.view, cam):
            w = 2 * round(cam.width_px * (1 + 2 * self.margin) / 2)
            h = 2 * round(cam.height_px * (1 + 2 * self.margin) / 2)
            self.view = Camera(cam.x_m, cam.y_m, cam.z_m, cam.pan_rad, cam.tilt_rad, cam.focal_px, w, h)
            self.image = self.arena.draw_static(self.view)
            self.n_renders += 1
            if self.margin == 0.0:
                return self.image.copy()
        S = np.array([[1.0, 0, -0.5], [0, 1.0, -0.5], [0, 0, 1.0]])
        M = S @ self._between(self.view, cam) @ np.linalg.inv(S)
        out = cv2.warpPerspective(self.image, M, (cam.width_px, cam.height_px), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE)
        return np.asarray(out, dtype=np.uint8)
