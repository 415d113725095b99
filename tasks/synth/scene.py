"""The static arena: ice texture with every marking, boards, glass, goals, stands and ads.

Pixel convention (used by every file of the oracle): an image spans ``[0, W] × [0, H]`` in
continuous pixel coordinates; pixel ``(col, row)`` covers ``[col, col+1) × [row, row+1)``, so
its centre is ``(col + 0.5, row + 0.5)``. This matches :class:`tasks.synth.camera.Camera`
(principal point at ``(W/2, H/2)``). OpenCV draws with pixel centres at integers, hence the
``-0.5`` shift wherever a continuous coordinate is handed to cv2.
"""

from __future__ import annotations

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
    colours: npt.NDArray[np.uint8] | list[tuple[int, int, int]],
    aa: bool = True,
    value: int | None = None,
) -> None:
    """Fill world quads (Q, 4, 3) into ``img`` (colour per quad, or ``value`` for a 1-channel buffer)."""
    if len(quads) == 0:
        return
    P = cam.P
    uv, depth = project(P, quads)
    hgt, wid = img.shape[:2]
    ok = (depth > NEAR_M).all(axis=1)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    visible = (hi[:, 0] > 0) & (lo[:, 0] < wid) & (hi[:, 1] > 0) & (lo[:, 1] < hgt)
    line = cv2.LINE_AA if aa else cv2.LINE_8
    R, c = cam.R, cam.centre
    pts_cv = to_cv(uv)
    for q in np.flatnonzero(visible | ~ok):
        colour = value if value is not None else tuple(int(x) for x in colours[q])
        if ok[q]:
            cv2.fillConvexPoly(img, pts_cv[q], colour, line, SHIFT)
            continue
        if not (depth[q] > NEAR_M).any():
            continue
        cam_pts = (quads[q] - c) @ R.T
        clipped = _clip_polygon_near(cam_pts, NEAR_M)
        if len(clipped) < 3:
            continue
        K = cam.K
        pix = clipped @ K.T
        uvq = pix[:, :2] / pix[:, 2:3]
        cv2.fillConvexPoly(img, to_cv(uvq), colour, line, SHIFT)


def draw_lines3d(
    img: U8Array, cam: Camera, segs: FloatArray, colour: tuple[int, int, int], thickness: int = 1
) -> None:
    """Draw world segments (S, 2, 3) whose both ends are in front of the camera."""
    if len(segs) == 0:
        return
    uv, depth = project(cam.P, segs)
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
    wid = int(math.ceil((rink.length_m + 2 * TEX_MARGIN_M) * ppm))
    hgt = int(math.ceil((rink.width_m + 2 * TEX_MARGIN_M) * ppm))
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
    inside = np.zeros((hgt, wid), np.uint8)
    cv2.fillPoly(inside, [pts(boards_outline(rink, 48))], 1, cv2.LINE_8, SHIFT)
    t = tex.astype(np.float32)
    t -= (grain * 3.0 + fine * 2.0) * inside[:, :, None]
    # creases (light blue) under the red outline
    for m in markings(rink):
        if m.name.startswith("crease"):
            cv2.fillPoly(t, [pts(m.points_m)], CREASE_BGR, cv2.LINE_AA, SHIFT)
    for m in markings(rink):
        if m.colour == "boards":
            continue
        colour = RED_BGR if m.colour == "red" else BLUE_BGR
        if m.kind == "disc":
            cv2.fillPoly(t, [pts(m.points_m)], colour, cv2.LINE_AA, SHIFT)
        else:
            thick = max(1, round(m.width_m * ppm))
            cv2.polylines(t, [pts(m.points_m)], m.closed, colour, thick, cv2.LINE_AA, SHIFT)
    # the centre line's white checks (NHL style): short light dashes inside the red line
    hw = rink.half_width_m
    for y in np.arange(-hw + 0.5, hw, 1.0):
        seg = np.array([[0.0, y], [0.0, y + 0.15]])
        cv2.polylines(t, [pts(seg)], False, (200, 200, 205), max(1, round(3 * INCH * ppm)), cv2.LINE_AA, SHIFT)
    # lighting: pools under the roof lights, darker ends, global level
    xs = (np.arange(wid) + 0.5) / ppm - (rink.half_length_m + TEX_MARGIN_M)
    ys = (rink.half_width_m + TEX_MARGIN_M) - (np.arange(hgt) + 0.5) / ppm
    gx, gy = np.meshgrid(xs.astype(np.float32), ys.astype(np.float32))
    gain = np.ones((hgt, wid), np.float32)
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
    gain *= cfg.lighting
    t *= gain[:, :, None]
    tex = np.clip(t, 0, 255).astype(np.uint8)
    levels = [tex]
    for p in LEVELS_PPM[1:]:
        w2 = int(math.ceil((rink.length_m + 2 * TEX_MARGIN_M) * p))
        h2 = int(math.ceil((rink.width_m + 2 * TEX_MARGIN_M) * p))
        levels.append(cv2.resize(tex, (w2, h2), interpolation=cv2.INTER_AREA))
    return levels


@dataclass(frozen=True)
class BoardGeometry:
    """The boards split into short straight segments: ends ``a``/``b`` (S, 2), outward normal ``n``."""

    a: FloatArray
    b: FloatArray
    n: FloatArray


def board_segments(rink: RinkTemplate, max_len_m: float = 1.0) -> BoardGeometry:
    outline = boards_outline(rink, 24)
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
    return BoardGeometry(a, b, n)


class Arena:
    """Everything static in the arena for one clip, ready to draw for any camera."""

    def __init__(self, cfg: ClipConfig, rng: np.random.Generator, cam_xy: tuple[float, float]) -> None:
        self.cfg = cfg
        self.rink = cfg.rink
        self.ice = build_ice(cfg, rng)
        self.tex_T = [_tex_matrix(self.rink, p) for p in LEVELS_PPM]
        geo = board_segments(self.rink)
        self.geo = geo
        s = len(geo.a)
        mid = (geo.a + geo.b) / 2
        to_cam = np.array(cam_xy)[None, :] - mid
        self.front = np.sum(to_cam * geo.n, axis=1) > 0  # camera sees the outside of these
        lit = cfg.lighting
        bh = self.rink.board_height_m

        def quads(z0: float, z1: float, off0: float = 0.0, off1: float = 0.0) -> FloatArray:
            a0 = geo.a + geo.n * off0
            b0 = geo.b + geo.n * off0
            a1 = geo.a + geo.n * off1
            b1 = geo.b + geo.n * off1
            return np.stack(
                [np.c_[a0, np.full(s, z0)], np.c_[b0, np.full(s, z0)], np.c_[b1, np.full(s, z1)], np.c_[a1, np.full(s, z1)]],
                axis=1,
            )

        def shade(bgr: FloatArray) -> npt.NDArray[np.uint8]:
            return np.asarray(np.clip(bgr * lit, 0, 255), dtype=np.uint8)

        board_white = np.array([228.0, 228.0, 226.0]) + rng.normal(0, 3, (s, 3))
        # boards seen from the ice: white face, yellow kick plate, ad panels
        self.board_face = quads(0.0, bh)
        self.board_face_c = shade(board_white)
        self.kick = quads(0.0, 0.22)
        self.kick_c = shade(np.tile([40.0, 200.0, 235.0], (s, 1)))
        n_ads = max(1, s // 4)
        ad_palette = rng.integers(20, 250, (n_ads, 3)).astype(float)
        ad_idx = (np.arange(s) // rng.integers(3, 6)) % n_ads
        has_ad = rng.random(s) < 0.85 * cfg.clutter
        self.ads = quads(0.3, 0.92)[has_ad & ~self.front]
        self.ads_c = shade(ad_palette[ad_idx][has_ad & ~self.front])
        self.ads_logo = quads(0.5, 0.72)[has_ad & ~self.front]
        logo = 255.0 - ad_palette[ad_idx][has_ad & ~self.front] * 0.6
        self.ads_logo_c = shade(logo)
        self.cap_segs = np.stack([np.c_[geo.a, np.full(s, bh)], np.c_[geo.b, np.full(s, bh)]], axis=1)
        # glass: stanchions and the top edge
        stan = np.arange(0, s, 2)
        self.stanchions = np.stack(
            [np.c_[geo.a[stan], np.full(len(stan), bh)], np.c_[geo.a[stan], np.full(len(stan), GLASS_TOP_M)]], axis=1
        )
        self.glass_top = np.stack(
            [np.c_[geo.a, np.full(s, GLASS_TOP_M)], np.c_[geo.b, np.full(s, GLASS_TOP_M)]], axis=1
        )
        self.front_back = quads(0.0, bh)[self.front]  # the back of the near boards (camera side)
        self.front_back_c = shade(np.tile([205.0, 208.0, 210.0], (int(self.front.sum()), 1)) + rng.normal(0, 4, (int(self.front.sum()), 3)))
        self.front_top = quads(bh, bh, 0.0, 0.12)[self.front]
        self.front_top_c = shade(np.tile([60.0, 60.0, 200.0], (int(self.front.sum()), 1)))
        # stands behind the far and end boards: rows of spectators and seats
        rows_off = [0.5, 3.0, 6.5, 10.0, 14.0, 19.0, 25.0]
        rows_z = [1.15, 2.4, 4.4, 6.4, 8.6, 11.5, 15.0]
        st_q, st_c = [], []
        back = ~self.front
        seat = np.array([90.0, 70.0, 60.0]) * (0.6 + 0.4 * rng.random())
        for r in range(len(rows_off) - 1):
            q = quads(rows_z[r], rows_z[r + 1], rows_off[r], rows_off[r + 1])[back]
            nb = len(q)
            crowd = rng.integers(30, 230, (nb, 3)).astype(float)
            dark = rng.uniform(0.25, 0.75, (nb, 1))
            occupied = rng.random((nb, 1)) < 0.25 + 0.7 * cfg.clutter
            col = np.where(occupied, crowd * dark, seat[None, :])
            if r == 0:  # a band of ads on the rail of the first row
                col = np.where(rng.random((nb, 1)) < 0.5 * cfg.clutter, ad_palette[rng.integers(0, n_ads, nb)], col)
            st_q.append(q)
            st_c.append(col * (0.55 + 0.1 * r))
        self.stands = np.concatenate(st_q)[::-1]
        self.stands_c = shade(np.concatenate(st_c)[::-1])
        # heads: small spectator blobs on the lower rows (more texture where it is seen)
        heads, heads_c = [], []
        for r in range(3):
            q = quads(rows_z[r], rows_z[r + 1], rows_off[r], rows_off[r + 1])[back]
            k = int(len(q) * 2 * cfg.clutter)
            if k == 0:
                continue
            pick = rng.integers(0, len(q), k)
            t0 = rng.uniform(0.1, 0.8, (k, 1))
            lo_pt = q[pick, 0] * (1 - t0) + q[pick, 1] * t0
            up = q[pick, 3] - q[pick, 0]
            w = (q[pick, 1] - q[pick, 0]) * 0.18
            base = lo_pt + up * rng.uniform(0.2, 0.5, (k, 1))
            heads.append(np.stack([base, base + w, base + w + up * 0.35, base + up * 0.35], axis=1))
            heads_c.append(rng.integers(20, 200, (k, 3)).astype(float) * 0.6)
        self.heads = np.concatenate(heads) if heads else np.zeros((0, 4, 3))
        self.heads_c = shade(np.concatenate(heads_c)) if heads_c else np.zeros((0, 3), np.uint8)
        self.goal_segs = self._goal_segments()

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
        """The ice (and the dark arena where there is no ice) warped into a new frame."""
        wid, hgt = cam.width_px, cam.height_px
        H = cam.rink_to_image()
        Hinv = cam.image_to_rink()
        S = np.array([[1.0, 0, -0.5], [0, 1.0, -0.5], [0, 0, 1.0]])
        # effective ground sampling (px per metre) per row, at the image centre column
        rows = np.arange(hgt) + 0.5
        uc = wid / 2
        p0 = np.c_[np.full(hgt, uc), rows, np.ones(hgt)] @ Hinv.T
        p1 = np.c_[np.full(hgt, uc), rows + 1, np.ones(hgt)] @ Hinv.T
        p2 = np.c_[np.full(hgt, uc + 1), rows, np.ones(hgt)] @ Hinv.T
        ok = (p0[:, 2] * p1[:, 2] > 0) & (p0[:, 2] * p2[:, 2] > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            g0 = p0[:, :2] / p0[:, 2:3]
            g1 = p1[:, :2] / p1[:, 2:3]
            g2 = p2[:, :2] / p2[:, 2:3]
            dv = np.linalg.norm(g1 - g0, axis=1)
            du = np.linalg.norm(g2 - g0, axis=1)
            eff = 1.0 / np.sqrt(dv * du)
        # ground rows in front of the camera: the ray through the row hits the ice ahead
        ray_dir = np.c_[np.full(hgt, uc), rows, np.ones(hgt)]
        ray_dir[:, 0] -= wid / 2
        ray_dir[:, 1] -= hgt / 2
        ray_dir[:, 2] = cam.focal_px
        world_dir = ray_dir @ cam.R  # rows: camera → world
        ok &= world_dir[:, 2] < 0
        eff = np.where(ok & np.isfinite(eff), eff, 0.0)
        level = np.zeros(hgt, dtype=np.int64)
        for i, p in enumerate(LEVELS_PPM):
            level = np.where(eff * 1.6 < p, i, level)
        level = np.where(eff > 0, level, len(LEVELS_PPM) - 1)
        # smooth level bands (ignore tiny runs) and warp each band from its texture level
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
            M = np.array([[1.0, 0, 0], [0, 1.0, -start], [0, 0, 1.0]]) @ S @ H @ np.linalg.inv(self.tex_T[lv])
            frame[start:end] = cv2.warpPerspective(
                self.ice[lv], M, (wid, end - start), flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT, borderValue=ARENA_DARK,
            )
            start = end
        return frame

    def draw_background(self, img: U8Array, cam: Camera) -> None:
        """Stands, far/end boards with ads, glass and goals: everything behind the players."""
        back = ~self.front
        draw_quads(img, cam, self.stands, self.stands_c, aa=False)
        draw_quads(img, cam, self.heads, self.heads_c, aa=False)
        draw_quads(img, cam, self.board_face[back], self.board_face_c[back], aa=True)
        draw_quads(img, cam, self.kick[back], self.kick_c[back], aa=True)
        draw_quads(img, cam, self.ads, self.ads_c, aa=True)
        draw_quads(img, cam, self.ads_logo, self.ads_logo_c, aa=True)
        lit = self.cfg.lighting
        grey = tuple(int(min(255, c * lit)) for c in (150, 150, 150))
        draw_lines3d(img, cam, self.cap_segs[back], tuple(int(min(255, c * lit)) for c in (60, 60, 200)), 2)
        draw_lines3d(img, cam, self.stanchions[~self.front[::2]], grey, 1)
        draw_lines3d(img, cam, self.glass_top[back], grey, 1)
        draw_lines3d(img, cam, self.goal_segs, tuple(int(min(255, c * lit)) for c in (40, 40, 210)), 2)

    def draw_foreground(self, img: U8Array, cam: Camera, idbuf: U8Array | None) -> None:
        """The near boards and their glass, in front of everything on the ice."""
        draw_quads(img, cam, self.front_back, self.front_back_c, aa=True)
        draw_quads(img, cam, self.front_top, self.front_top_c, aa=True)
        if idbuf is not None:
            draw_quads(idbuf, cam, self.front_back, [], aa=False, value=0)
        lit = self.cfg.lighting
        grey = tuple(int(min(255, c * lit)) for c in (120, 120, 120))
        draw_lines3d(img, cam, self.stanchions[self.front[::2]], grey, 2)
        draw_lines3d(img, cam, self.glass_top[self.front], grey, 1)
