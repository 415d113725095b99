"""A PNG contact sheet of frames with their truth drawn on top, for people to look at."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from tasks.rink import markings
from tasks.synth.camera import apply_homography
from tasks.synth.config import ClipConfig
from tasks.synth.truth import FrameTruth

U8Array = npt.NDArray[np.uint8]
TEAM_BGR = {"light": (255, 200, 0), "dark": (0, 140, 255), "none": (255, 0, 255)}


def overlay(frame: U8Array, truth: FrameTruth, cfg: ClipConfig) -> U8Array:
    """A copy of ``frame`` with the projected rink (green), landmarks (visible: filled cyan,
    hidden: red ring), visible boxes with ids, true skate points (yellow cross) and box
    bottom-centres (magenta dot)."""
    img = frame.copy()
    H = np.linalg.inv(truth.H_image_to_rink)
    hgt, wid = img.shape[:2]
    for m in markings(cfg.rink):
        pts = m.points_m
        if m.kind == "line" and len(pts) == 2:
            t = np.linspace(0, 1, 24)[:, None]
            pts = pts[0] * (1 - t) + pts[1] * t
        cam = truth.camera
        _, depth = cam.project(np.c_[pts, np.zeros(len(pts))])
        uv = apply_homography(H, pts)
        good = (depth > 0.3) & np.isfinite(uv).all(axis=1) & (np.abs(uv) < 1e5).all(axis=1)
        run: list[npt.NDArray[np.float64]] = []
        for ok, p in zip(good, uv, strict=True):
            if ok:
                run.append(p)
            elif len(run) > 1:
                cv2.polylines(img, [np.asarray(np.array(run) - 0.5, dtype=np.int32)], False, (0, 255, 0), 1, cv2.LINE_AA)
                run = []
            else:
                run = []
        if len(run) > 1:
            closed = bool(m.closed and good.all())
            cv2.polylines(img, [np.asarray(np.array(run) - 0.5, dtype=np.int32)], closed, (0, 255, 0), 1, cv2.LINE_AA)
    for uv, vis in zip(truth.lm_uv, truth.lm_visible, strict=True):
        if not np.isfinite(uv).all() or not (0 <= uv[0] < wid and 0 <= uv[1] < hgt):
            continue
        p = (int(uv[0]), int(uv[1]))
        if vis:
            cv2.circle(img, p, 4, (255, 255, 0), -1, cv2.LINE_AA)
        else:
            cv2.circle(img, p, 5, (0, 0, 255), 1, cv2.LINE_AA)
    for i in np.flatnonzero(truth.in_frame):
        x1, y1, x2, y2 = (int(v) for v in truth.xyxy[i])
        colour = TEAM_BGR.get(str(truth.team[i]), (255, 255, 255))
        cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), colour, 1)
        label = f"{int(truth.object_id[i])} {truth.role[i][0]} {np.hypot(*truth.v_mps[i]):.1f}"
        cv2.putText(img, label, (x1, max(10, y1 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
        fu, fv = truth.foot_uv[i]
        cv2.drawMarker(img, (int(fu), int(fv)), (0, 255, 255), cv2.MARKER_CROSS, 9, 1)
        cv2.circle(img, (int((x1 + x2) / 2), int(y2)), 2, (255, 0, 255), -1)
    n_vis = int(truth.lm_visible.sum())
    text = f"frame {truth.frame}  t={truth.t_s:.2f}s  landmarks {n_vis}/{len(truth.lm_visible)}  pan={truth.camera.pan_rad:+.2f}"
    cv2.rectangle(img, (0, 0), (wid, 22), (0, 0, 0), -1)
    cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def contact_sheet(frames: list[tuple[U8Array, FrameTruth]], cfg: ClipConfig, tile_width: int = 640,
                  overlays: bool = True) -> U8Array:
    """Frames (raw on top row pairs with their overlay when ``overlays``) tiled two per row."""
    tiles: list[U8Array] = []
    for img, truth in frames:
        shown = overlay(img, truth, cfg) if overlays else img
        scale = tile_width / img.shape[1]
        size = (tile_width, max(1, round(img.shape[0] * scale)))
        tiles.append(np.asarray(cv2.resize(shown, size, interpolation=cv2.INTER_AREA), dtype=np.uint8))
    if not tiles:
        return np.zeros((32, tile_width, 3), np.uint8)
    if len(tiles) % 2:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)]
    title = np.zeros((28, rows[0].shape[1], 3), np.uint8)
    cv2.putText(title, f"{cfg.clip_id}  {cfg.width}x{cfg.height}@{cfg.fps}", (8, 19), cv2.FONT_HERSHEY_SIMPLEX,
                0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([title, *rows])
