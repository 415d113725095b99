"""Pinhole broadcast camera in rink coordinates (metres, z up) and its exact homographies.

World frame: rink coordinates of :mod:`tasks.rink` plus ``z`` up from the ice. The camera
frame is OpenCV's (x right, y down, z forward). ``pan_rad = 0`` looks straight across the
rink (+y); positive pan turns towards +x (right). ``tilt_rad`` > 0 looks down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Camera:
    """One frame's camera: position, orientation and focal length in pixels."""

    x_m: float
    y_m: float
    z_m: float
    pan_rad: float
    tilt_rad: float
    focal_px: float
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"image size must be positive, got {self.width_px}x{self.height_px}")
        if not self.focal_px > 0:
            raise ValueError(f"focal_px must be positive, got {self.focal_px}")
        if not self.z_m > 0:
            raise ValueError(f"camera height z_m must be above the ice, got {self.z_m}")

    @property
    def K(self) -> FloatArray:
        """3×3 intrinsics (principal point at the image centre, square pixels)."""
        return np.array(
            [
                [self.focal_px, 0.0, self.width_px / 2.0],
                [0.0, self.focal_px, self.height_px / 2.0],
                [0.0, 0.0, 1.0],
            ]
        )

    @property
    def R(self) -> FloatArray:
        """3×3 rotation world → camera (rows: right, down, forward in world coordinates)."""
        cp, sp = math.cos(self.pan_rad), math.sin(self.pan_rad)
        ct, st = math.cos(self.tilt_rad), math.sin(self.tilt_rad)
        forward = np.array([sp * ct, cp * ct, -st])
        right = np.array([cp, -sp, 0.0])
        down = np.cross(forward, right)
        return np.stack([right, down, forward])

    @property
    def centre(self) -> FloatArray:
        return np.array([self.x_m, self.y_m, self.z_m])

    @property
    def P(self) -> FloatArray:
        """3×4 projection matrix world → image."""
        R = self.R
        t = -R @ self.centre
        return self.K @ np.concatenate([R, t[:, None]], axis=1)

    def rink_to_image(self) -> FloatArray:
        """3×3 homography from the ice plane (z = 0, metres) to image pixels, H[2,2] = 1."""
        P = self.P
        H = P[:, [0, 1, 3]]
        return H / H[2, 2]

    def image_to_rink(self) -> FloatArray:
        """3×3 homography from image pixels to the ice plane (metres), H[2,2] = 1."""
        Hi = np.linalg.inv(self.rink_to_image())
        return Hi / Hi[2, 2]

    def project(self, xyz_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Project world points (N, 3) to pixels (N, 2); also returns depth along the view axis."""
        pts = np.atleast_2d(np.asarray(xyz_m, dtype=float))
        cam = (pts - self.centre) @ self.R.T
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack(
                [
                    self.focal_px * cam[:, 0] / depth + self.width_px / 2.0,
                    self.focal_px * cam[:, 1] / depth + self.height_px / 2.0,
                ],
                axis=1,
            )
        return uv, depth


def apply_homography(H: npt.ArrayLike, pts: npt.ArrayLike) -> FloatArray:
    """Map (N, 2) points through a 3×3 homography; points at infinity become NaN."""
    Hm = np.asarray(H, dtype=float).reshape(3, 3)
    p = np.atleast_2d(np.asarray(pts, dtype=float))
    homog = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ Hm.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = homog[:, :2] / homog[:, 2:3]
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out
