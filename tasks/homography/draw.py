"""Pictures of the localisation: the rink template drawn top-down, projected into frames, and
frames warped onto the template (used by ``rinkflow localize`` and by tests that need pixels).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.homography.geometry import apply_h_w
from tasks.rink import NHL, RinkTemplate, boards_outline, markings

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[np.uint8]

_COLOURS = {"red": (40, 40, 200), "blue": (170, 80, 30), "boards": (60, 60, 60)}


def template_transform(rink: RinkTemplate, px_per_m: float, margin_m: float) -> FloatArray:
    """3×3 rink m → template px (image up = far side, so y is flipped)."""
    return np.array(
        [
            [px_per_m, 0.0, (rink.half_length_m + margin_m) * px_per_m],
            [0.0, -px_per_m, (rink.half_width_m + margin_m) * px_per_m],
            [0.0, 0.0, 1.0],
        ]
    )


def template_image(
    rink: RinkTemplate = NHL, px_per_m: float = 10.0, margin_m: float = 4.0, textured: bool = False, seed: int = 0
) -> tuple[Image, FloatArray]:
    """A top-down BGR picture of the rink and its rink m → px transform.

    ``textured`` adds a fixed random texture (ice grain, crowd blobs outside the boards) so that
    warped views have corners to track, as real footage does.
    """
    T = template_transform(rink, px_per_m, margin_m)
    w = round((rink.length_m + 2 * margin_m) * px_per_m)
    h = round((rink.width_m + 2 * margin_m) * px_per_m)
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 235, dtype=np.uint8)
    outline = (np.c_[boards_outline(rink), np.ones(len(boards_outline(rink)))] @ T.T)[:, :2]
    inside = np.zeros((h, w), dtype=np.uint8)
    cv2.fillPoly(inside, [np.round(outline).astype(np.int32)], 255)
    if textured:
        grain: Any = rng.normal(0, 6, (h // 4 + 1, w // 4 + 1)).astype(np.float32)
        grain = cv2.resize(grain, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w]
        fine: Any = cv2.GaussianBlur(rng.normal(0, 5, (h, w)).astype(np.float32), (0, 0), 0.8)
        img = np.clip(img.astype(np.float32) + grain[..., None] + fine[..., None], 0, 255).astype(np.uint8)
        crowd = np.zeros((h, w, 3), dtype=np.uint8)
        for _ in range(int(w * h / 60)):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            r = int(rng.integers(1, max(2, int(px_per_m * 0.4))))
            col = tuple(int(c) for c in rng.integers(20, 230, 3))
            cv2.circle(crowd, (x, y), r, col, -1)
        img[inside == 0] = crowd[inside == 0]
    else:
        img[inside == 0] = (90, 90, 90)
    for m in markings(rink):
        pts = (np.c_[m.points_m, np.ones(len(m.points_m))] @ T.T)[:, :2]
        poly = np.round(pts).astype(np.int32)
        col = _COLOURS.get(m.colour, (0, 0, 0))
        if m.kind == "disc":
            cv2.fillPoly(img, [poly], col)
        else:
            thick = max(1, round(max(m.width_m, 0.08) * px_per_m))
            cv2.polylines(img, [poly], m.closed, col, thick, cv2.LINE_AA)
    return img, T


def ground_mask(H_i2r: npt.ArrayLike, size_wh: tuple[int, int]) -> npt.NDArray[np.bool_]:
    """(H, W) whether each pixel looks at the ice plane (below the horizon)."""
    w, h = size_wh
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    _, ws = apply_h_w(H_i2r, np.c_[u.ravel(), v.ravel()])
    # the image centre bottom is on the ice for a broadcast camera: take its sign as "front"
    _, wb = apply_h_w(H_i2r, [[w / 2.0, h - 1.0]])
    return np.asarray((ws * np.sign(wb[0]) > 0).reshape(h, w))


def render_view(
    H_i2r: npt.ArrayLike, size_wh: tuple[int, int], rink: RinkTemplate = NHL, px_per_m: float = 20.0, seed: int = 0
) -> Image:
    """A BGR frame of the textured planar rink seen through image→rink homography ``H_i2r``."""
    tpl, T = _cached_template(rink, px_per_m, seed)
    M = T @ np.asarray(H_i2r, dtype=np.float64)
    out = cv2.warpPerspective(tpl, M, size_wh, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderValue=(30, 30, 30))
    out[~ground_mask(H_i2r, size_wh)] = (30, 30, 30)
    return np.asarray(out, dtype=np.uint8)


_TEMPLATES: dict[tuple[RinkTemplate, float, int], tuple[Image, FloatArray]] = {}


def _cached_template(rink: RinkTemplate, px_per_m: float, seed: int) -> tuple[Image, FloatArray]:
    key = (rink, px_per_m, seed)
    if key not in _TEMPLATES:
        _TEMPLATES[key] = template_image(rink, px_per_m, margin_m=15.0, textured=True, seed=seed)
    return _TEMPLATES[key]


def overlay_template(frame_bgr: Image, H_i2r: npt.ArrayLike, rink: RinkTemplate = NHL, colour: tuple[int, int, int] = (0, 255, 255)) -> Image:
    """``frame_bgr`` with the template's markings projected through ``H_i2r`` drawn on top."""
    out = frame_bgr.copy()
    H = np.asarray(H_i2r, dtype=np.float64)
    Hr2i = np.linalg.inv(H)
    h, w = out.shape[:2]
    _, w_ref = apply_h_w(H, [[w / 2.0, h - 1.0]])
    for m in markings(rink):
        pts = m.points_m
        if len(pts) == 2:  # densify straight lines so clipping at the horizon works
            t = np.linspace(0, 1, 40)[:, None]
            pts = pts[0] * (1 - t) + pts[1] * t
        uv, ws = apply_h_w(Hr2i, pts)
        front = ws * np.sign(w_ref[0]) > 0
        # draw consecutive segments whose both ends are in front of the camera
        seg = front[:-1] & front[1:]
        for i in np.flatnonzero(seg):
            a, b = uv[i], uv[i + 1]
            if np.isfinite(a).all() and np.isfinite(b).all() and max(abs(a).max(), abs(b).max()) < 1e5:
                cv2.line(out, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), colour, 2, cv2.LINE_AA)
    return out


def warp_top_down(frame_bgr: Image, H_i2r: npt.ArrayLike, rink: RinkTemplate = NHL, px_per_m: float = 8.0, margin_m: float = 4.0) -> Image:
    """``frame_bgr`` warped onto the top-down template canvas (template lines drawn over it)."""
    tpl, T = template_image(rink, px_per_m, margin_m)
    H = np.asarray(H_i2r, dtype=np.float64)
    h, w = tpl.shape[:2]
    warped = cv2.warpPerspective(frame_bgr, T @ H, (w, h), flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
    # keep only canvas pixels that come from in-front image points
    ys, xs = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    Hinv = np.linalg.inv(T @ H)
    _, ws = apply_h_w(Hinv, np.c_[xs.ravel(), ys.ravel()])
    _, w_ref = apply_h_w(H, [[frame_bgr.shape[1] / 2.0, frame_bgr.shape[0] - 1.0]])
    valid = (ws * np.sign(1.0 / w_ref[0]) > 0).reshape(h, w)
    out = (0.5 * tpl).astype(np.uint8)
    out[valid] = warped[valid]
    lines = tpl.copy()
    mask_lines = (np.abs(tpl.astype(int) - 235).sum(axis=2) > 60) & (tpl.sum(axis=2) != 270)
    out[mask_lines] = lines[mask_lines]
    return out
