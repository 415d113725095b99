"""Shared test helper: the rink→image homography of a pinhole camera looking at a rink point."""

from __future__ import annotations

import numpy as np


def look_at_rink_to_image(
    target_xy: tuple[float, float], *, back_m: float, height_m: float, f_px: float, wh: tuple[int, int]
) -> np.ndarray:
    """Rink→image homography (3×3, G[2, 2] = 1) of a camera ``back_m`` behind (−y) and
    ``height_m`` above ``target_xy``, looking at it, focal ``f_px``, principal point at the centre
    of a ``wh`` image (pixel centres at col + 0.5, as the oracle's frames)."""
    C = np.array([target_xy[0], target_xy[1] - back_m, height_m])
    T = np.array([target_xy[0], target_xy[1], 0.0])
    z = (T - C) / np.linalg.norm(T - C)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[f_px, 0, wh[0] / 2], [0, f_px, wh[1] / 2], [0, 0, 1.0]])
    G = K @ np.column_stack([R[:, 0], R[:, 1], -R @ C])
    return np.asarray(G / G[2, 2], np.float64)
