"""Render a clip: frames with exact truth in memory (:func:`render_frames`) or on disk
(:func:`write_clip`: H.264 mp4 via PyAV + the truth directory of docs/CONTRACTS.md §1)."""

from __future__ import annotations

import contextlib
import math
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.errors import InvalidArgumentError
from tasks.rink import landmarks
from tasks.synth.camera import Camera
from tasks.synth.config import ClipConfig
from tasks.synth.motion import Motion, simulate
from tasks.synth.people import (
    BodyPose,
    BodyStyle,
    DrawnBody,
    draw_bodies,
    draw_shadows,
    measure_visible,
)
from tasks.synth.rig import camera_path
from tasks.synth.scene import NEAR_M, Arena, StaticCache, camera_matrices, project
from tasks.synth.truth import TRUTH_VERSION, FrameTruth, TruthTables, write_truth

FloatArray = npt.NDArray[np.float64]
U8Array = npt.NDArray[np.uint8]
GENERATOR = "rinkflow.synth/1"
EXPOSURE = 0.5  # shutter open for half the frame time (blur = 1)


def _shade(bgr: tuple[int, int, int], k: float) -> tuple[int, int, int]:
    return (int(min(255, bgr[0] * k)), int(min(255, bgr[1] * k)), int(min(255, bgr[2] * k)))


def _styles(cfg: ClipConfig, motion: Motion, rng: np.random.Generator) -> list[BodyStyle]:
    lit = min(1.15, cfg.lighting * 0.95 + 0.05)
    out = []
    numbers = {"light": list(rng.permutation(np.arange(2, 99))), "dark": list(rng.permutation(np.arange(2, 99)))}
    for role, team in zip(motion.role, motion.team, strict=True):
        side = 1.0 if rng.random() < 0.4 else -1.0
        if role == "referee":
            out.append(BodyStyle(role, _shade((232, 232, 232), lit), _shade((25, 25, 25), lit), _shade((20, 20, 20), lit),
                                 _shade((20, 20, 20), lit), _shade((25, 25, 25), lit), side))
            continue
        jersey = cfg.light_bgr if team == "light" else cfg.dark_bgr
        other = cfg.dark_bgr if team == "light" else cfg.light_bgr
        pants = _shade(cfg.dark_bgr, 0.45) if team == "light" else _shade(cfg.dark_bgr, 0.6)
        helmet = _shade(jersey, 0.95) if team == "light" else _shade(jersey, 0.7)
        gloves = _shade(other, 0.5)
        socks = jersey
        if role == "goalie":
            socks = _shade((225, 225, 225), 1.0)
            helmet = _shade((220, 220, 220), 1.0) if team == "light" else _shade(jersey, 0.9)
            gloves = _shade((215, 215, 215), 1.0)
        number = 1 if role == "goalie" else int(numbers[team].pop())
        out.append(BodyStyle(role, _shade(jersey, lit), _shade(socks, lit), _shade(pants, lit), _shade(helmet, lit),
                             _shade(gloves, lit), side, number))
    return out


def _class_name(role: str, team: str) -> str:
    return "referee" if role == "referee" else f"{role}_{team}"


def near_boards_hidden(cam: Camera, cfg: ClipConfig, xy_m: FloatArray) -> npt.NDArray[np.bool_]:
    """Whether the line of sight from the camera to each ice point (L, 2) passes through the
    boards (below their top) on its way in: True means hidden by the near boards."""
    rink = cfg.rink
    c = np.array([cam.x_m, cam.y_m])
    n = 96
    t = np.linspace(0.0, 1.0, n)
    q = c[None, None, :] + t[None, :, None] * (xy_m[:, None, :] - c[None, None, :])
    d = rink.distance_to_boards(q.reshape(-1, 2)).reshape(len(xy_m), n)
    inside = d >= -1e-6
    first = np.where(inside.any(axis=1), inside.argmax(axis=1), n - 1)
    hidden = np.ones(len(xy_m), dtype=bool)
    for i in range(len(xy_m)):
        if not inside[i].any():
            continue
        j = int(first[i])
        if j == 0:  # the camera itself is over the ice
            hidden[i] = False
            continue
        lo, hi = t[j - 1], t[j]
        for _ in range(30):
            mid = (lo + hi) / 2
            qm = c + mid * (xy_m[i] - c)
            if rink.distance_to_boards(qm)[0] >= -1e-6:
                hi = mid
            else:
                lo = mid
        z_cross = cam.z_m * (1.0 - hi)
        hidden[i] = z_cross <= rink.board_height_m
    return hidden


class PreparedClip:
    """Everything needed to render any frame of one clip (motion, cameras, arena, styles)."""

    def __init__(self, cfg: ClipConfig) -> None:
        self.cfg = cfg
        ss = np.random.SeedSequence([int(cfg.seed), 0x7269_6E6B])
        r_motion, r_rig, r_arena, r_style, r_noise = (np.random.default_rng(s) for s in ss.spawn(5))
        self.motion = simulate(cfg, r_motion)
        self.cameras = camera_path(cfg, self.motion.focus_xy_m, r_rig)
        cam0 = self.cameras[0]
        self.arena = Arena(cfg, r_arena, (cam0.x_m, cam0.y_m, cam0.z_m))
        self.static = StaticCache(self.arena, margin=0.0 if cfg.camera == "fixed" else 0.3)
        self.styles = _styles(cfg, self.motion, r_style)
        lms = landmarks(cfg.rink)
        self.lm_name = np.array([lm.name for lm in lms])
        self.lm_group = np.array([lm.group for lm in lms])
        self.lm_xy = np.array([[lm.x_m, lm.y_m] for lm in lms], dtype=float)
        # the camera never moves its position, so near-board occlusion of ice points is per clip
        self.lm_hidden_by_boards = near_boards_hidden(cam0, cfg, self.lm_xy)
        self.class_name = np.array([_class_name(r, t) for r, t in zip(self.motion.role, self.motion.team, strict=True)])
        self.noise: tuple[U8Array, U8Array] | None = None
        if cfg.noise_sigma > 0:
            pad = 32
            shape = (cfg.height + pad, cfg.width + pad, 3)
            nz = r_noise.normal(0.0, cfg.noise_sigma, shape).astype(np.float32)
            self.noise = (np.clip(nz, 0, 255).astype(np.uint8), np.clip(-nz, 0, 255).astype(np.uint8))
        self.noise_offsets = r_noise.integers(0, 32, (cfg.n_frames, 2))
        self.shadow = 0.35 * min(1.0, cfg.lighting)

    # -- per frame ---------------------------------------------------------------------------
    def poses(self, k: int) -> list[BodyPose]:
        m = self.motion
        return [
            BodyPose(float(m.xy_m[k, i, 0]), float(m.xy_m[k, i, 1]), float(m.heading_rad[k, i]), float(m.height_m[i]),
                     float(m.stride_phase[k, i]), float(m.stride_amp[k, i]), float(m.crouch[k, i]))
            for i in range(len(m.object_id))
        ]

    def _blur(self, img: U8Array, k: int) -> U8Array:
        if self.cfg.blur <= 0 or k == 0:
            return img
        cam, prev = self.cameras[k], self.cameras[k - 1]
        centre = np.array([[cam.width_px / 2, cam.height_px / 2, 1.0]])
        g = centre @ cam.image_to_rink().T
        if g[0, 2] == 0:
            return img
        ground = np.array([[g[0, 0] / g[0, 2], g[0, 1] / g[0, 2], 0.0]])
        uv_prev, d = project(camera_matrices(prev)[0], ground)
        if d[0] <= NEAR_M:
            return img
        delta = (centre[0, :2] - uv_prev[0]) * EXPOSURE * self.cfg.blur
        kx, ky = round(abs(float(delta[0]))), round(abs(float(delta[1])))
        if kx >= 2 or ky >= 2:
            img = np.asarray(cv2.blur(img, (max(1, kx), max(1, ky))), dtype=np.uint8)
        return img

    def _blur_bodies(self, img: U8Array, idbuf: U8Array, drawn: list[DrawnBody | None], k: int) -> None:
        """Smear each body along its own apparent image motion during the exposure (in place):
        a skater the camera follows stays sharp while the arena behind it streaks."""
        if self.cfg.blur <= 0 or k == 0:
            return
        m = self.motion
        centre = np.c_[m.xy_m[k], 0.5 * m.height_m]
        before = np.c_[m.xy_m[k - 1], 0.5 * m.height_m]
        uv_now, d_now = project(camera_matrices(self.cameras[k])[0], centre)
        uv_then, d_then = project(camera_matrices(self.cameras[k - 1])[0], before)
        hgt, wid = idbuf.shape
        for body in drawn:
            if body is None or d_now[body.index] <= NEAR_M or d_then[body.index] <= NEAR_M:
                continue
            delta = (uv_now[body.index] - uv_then[body.index]) * EXPOSURE * self.cfg.blur
            length = float(np.hypot(*delta))
            if length < 1.5:
                continue
            size = 2 * math.ceil(length / 2) + 1
            kernel = np.zeros((size, size), np.float32)
            c = size // 2
            ex, ey = delta / 2
            cv2.line(kernel, (round(c - ex), round(c - ey)), (round(c + ex), round(c + ey)), 1.0, 1, cv2.LINE_AA)
            kernel /= max(float(kernel.sum()), 1e-6)
            x0, y0, x1, y1 = body.bbox
            x0, y0 = max(x0 - size, 0), max(y0 - size, 0)
            x1, y1 = min(x1 + size, wid), min(y1 + size, hgt)
            if x1 - x0 < 2 or y1 - y0 < 2:
                continue
            roi = img[y0:y1, x0:x1]
            mask = (idbuf[y0:y1, x0:x1] == body.index + 1).astype(np.uint8)
            mask = cv2.dilate(mask, (kernel > 0).astype(np.uint8))
            cv2.copyTo(cv2.filter2D(roi, -1, kernel, borderType=cv2.BORDER_REPLICATE), mask, roi)

    def _finish(self, img: U8Array, k: int) -> U8Array:
        if self.noise is not None:
            oy, ox = (int(v) for v in self.noise_offsets[k])
            h, w = img.shape[:2]
            cv2.add(img, self.noise[0][oy : oy + h, ox : ox + w], dst=img)
            cv2.subtract(img, self.noise[1][oy : oy + h, ox : ox + w], dst=img)
        return img

    def render(self, k: int, jpeg_quality: int | None = None) -> tuple[U8Array, FrameTruth]:
        """Frame ``k`` (H, W, 3) BGR uint8 and its truth."""
        cfg, m = self.cfg, self.motion
        cam = self.cameras[k]
        img = self._blur(self.static.frame(cam), k)  # the arena streaks with the camera's motion
        poses = self.poses(k)
        draw_shadows(img, cam, poses, self.shadow)
        idbuf = np.zeros((cfg.height, cfg.width), np.uint8)
        drawn = draw_bodies(img, idbuf, cam, poses, self.styles)
        self._blur_bodies(img, idbuf, drawn, k)
        self.arena.draw_foreground(img, cam, idbuf)
        boxes, vis, count = measure_visible(idbuf, drawn)
        img = self._finish(img, k)
        if jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            if ok:
                img = np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), dtype=np.uint8)
        n = len(m.object_id)
        P = camera_matrices(cam)[0]
        foot_uv, _ = project(P, np.c_[m.xy_m[k], np.zeros(n)])
        lm_uv, lm_depth = project(P, np.c_[self.lm_xy, np.zeros(len(self.lm_xy))])
        in_front = lm_depth > NEAR_M
        lm_uv = np.where(in_front[:, None], lm_uv, np.nan)
        inside = in_front & (lm_uv[:, 0] >= 0) & (lm_uv[:, 0] < cfg.width) & (lm_uv[:, 1] >= 0) & (lm_uv[:, 1] < cfg.height)
        lm_vis = inside & ~self.lm_hidden_by_boards
        if lm_vis.any():
            cols = np.clip(np.floor(lm_uv[lm_vis, 0]).astype(int), 0, cfg.width - 1)
            rows = np.clip(np.floor(lm_uv[lm_vis, 1]).astype(int), 0, cfg.height - 1)
            covered = idbuf[rows, cols] > 0
            idx = np.flatnonzero(lm_vis)
            lm_vis[idx[covered]] = False
        truth = FrameTruth(
            frame=k,
            t_s=k / cfg.fps,
            camera=cam,
            H_image_to_rink=cam.image_to_rink(),
            object_id=m.object_id,
            role=np.array(m.role),
            team=np.array(m.team),
            class_name=self.class_name,
            xy_m=m.xy_m[k],
            v_mps=m.v_mps[k],
            foot_uv=foot_uv,
            xyxy=boxes,
            visibility=vis,
            height_m=m.height_m,
            in_frame=count > 0,
            lm_name=self.lm_name,
            lm_group=self.lm_group,
            lm_uv=lm_uv,
            lm_xy_m=self.lm_xy,
            lm_visible=lm_vis,
        )
        return img, truth

    def meta(self) -> dict[str, Any]:
        cfg = self.cfg
        out: dict[str, Any] = {
            "truth_version": TRUTH_VERSION,
            "generator": GENERATOR,
            "clip_id": cfg.clip_id,
            "scenario": cfg.scenario,
            "camera": cfg.camera,
            "fps": cfg.fps,
            "n_frames": cfg.n_frames,
            "width": cfg.width,
            "height": cfg.height,
            "seed": int(cfg.seed),
            "rink": cfg.rink.to_dict(),
            "teams": {"light": list(cfg.light_bgr), "dark": list(cfg.dark_bgr), "colour_space": "bgr"},
            "pixel_convention": "continuous; image spans [0,W]x[0,H]; pixel (c,r) covers [c,c+1)x[r,r+1); boxes are pixel edges",
            "definitions": {
                "foot": "x_m, y_m: body centre on the ice (skate contact point); foot_u/v_px: its exact projection",
                "velocity": "vx/vy_mps: exact time derivative of x/y_m (acceleration constant per frame interval)",
                "impact_frame": "the frame whose interval holds the contact response; closing velocity uses that frame's pre-impact velocities",
                "closing_velocity": "(v_a - v_b) . (p_b - p_a)/|p_b - p_a| (boards: v_a . outward normal), positive approaching",
                "visibility": "visible body pixels / body pixels when drawn alone (sticks excluded)",
            },
            "config": cfg.to_dict(),
            "objects": [
                {"object_id": int(i), "role": r, "team": t, "class_name": str(c), "height_m": float(h)}
                for i, r, t, c, h in zip(self.motion.object_id, self.motion.role, self.motion.team, self.class_name,
                                         self.motion.height_m, strict=True)
            ],
        }
        if cfg.scenario == "study3":
            out.update({"region": cfg.region, "movement": cfg.movement, "study3": self.motion.info})
        return out


def render_frames(cfg: ClipConfig) -> Iterator[tuple[U8Array, FrameTruth]]:
    """Yield ``(frame_bgr (H, W, 3) uint8, FrameTruth)`` for every frame of ``cfg``, in memory.

    Applies ``cfg.jpeg_quality`` compression artefacts when set (no mp4 is written).
    """
    clip = PreparedClip(cfg)
    for k in range(cfg.n_frames):
        yield clip.render(k, cfg.jpeg_quality)


@dataclass(frozen=True)
class ClipPaths:
    """What :func:`write_clip` wrote."""

    video: Path | None
    truth_dir: Path
    preview: Path | None


class H264Writer:
    """H.264 (libx264, yuv420p) mp4 writer through PyAV, the fps as time base.

    ``threads=0`` lets libx264 choose. The file carries no creation time (bitexact), but its
    bytes can still differ slightly between runs (libx264 with PyAV-owned frame buffers); the
    decoded frames match the rendered ones to codec precision and the truth is byte-identical."""

    def __init__(self, path: Path, width: int, height: int, fps: int, crf: int = 23, preset: str = "veryfast",
                 threads: int = 0) -> None:
        import av

        # bitexact: no creation time or encoder version in the file, so a seed gives the same bytes
        self.container = av.open(str(path), mode="w", format="mp4", container_options={"fflags": "+bitexact"})
        stream = self.container.add_stream("libx264", rate=Fraction(int(fps), 1))
        stream.width, stream.height = width, height
        stream.pix_fmt = "yuv420p"
        stream.time_base = Fraction(1, int(fps))
        stream.options = {"crf": str(crf), "preset": preset, "flags": "+bitexact", "threads": str(int(threads))}
        self.stream = stream
        self.n = 0

    def write(self, frame_bgr: U8Array) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(frame_bgr, format="bgr24")
        frame.pts = self.n
        self.n += 1
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


def preview_frames(n_frames: int, k: int = 6) -> list[int]:
    """Frame indices shown on a contact sheet (evenly spread)."""
    if n_frames <= k:
        return list(range(n_frames))
    return [round(i * (n_frames - 1) / (k - 1)) for i in range(k)]


def write_clip(
    cfg: ClipConfig,
    out_dir: str | Path,
    *,
    preview: bool = False,
    video: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> ClipPaths:
    """Render ``cfg`` to ``out_dir/<clip_id>.mp4`` and ``out_dir/<clip_id>.truth/`` (atomically:
    written under ``.partial`` names, renamed when complete); optionally a PNG contact sheet
    ``out_dir/<clip_id>.preview.png``."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InvalidArgumentError("out_dir", str(out), "a directory (or a path that does not exist yet)")
    out.mkdir(parents=True, exist_ok=True)
    clip = PreparedClip(cfg)
    cid = cfg.clip_id
    video_path = out / f"{cid}.mp4"
    truth_dir = out / f"{cid}.truth"
    tmp_video = out / f".{cid}.mp4.partial"
    tmp_truth = out / f".{cid}.truth.partial"
    shutil.rmtree(tmp_truth, ignore_errors=True)
    writer = H264Writer(tmp_video, cfg.width, cfg.height, cfg.fps, cfg.crf) if video else None
    tables = TruthTables()
    keep = set(preview_frames(cfg.n_frames)) if preview else set()
    kept: list[tuple[U8Array, FrameTruth]] = []
    try:
        for k in range(cfg.n_frames):
            img, truth = clip.render(k)
            if writer is not None:
                writer.write(img)
            tables.add(truth)
            if k in keep:
                kept.append((img.copy(), truth))
            if progress is not None:
                progress(k + 1, cfg.n_frames)
        if writer is not None:
            writer.close()
            writer = None
        write_truth(tmp_truth, clip.meta(), tables.tables(clip.motion.impacts, cfg.fps, clip.motion.v_mps))
        if truth_dir.exists():
            shutil.rmtree(truth_dir)
        tmp_truth.rename(truth_dir)
        if video:
            tmp_video.replace(video_path)
    except BaseException:
        if writer is not None:
            with contextlib.suppress(Exception):
                writer.close()
        tmp_video.unlink(missing_ok=True)
        shutil.rmtree(tmp_truth, ignore_errors=True)
        raise
    preview_path = None
    if preview:
        from tasks.synth.preview import contact_sheet

        sheet = contact_sheet(kept, cfg)
        preview_path = out / f"{cid}.preview.png"
        cv2.imwrite(str(preview_path), sheet)
    return ClipPaths(video_path if video else None, truth_dir, preview_path)

