"""A constructed zoomed-in view of the right far faceoff circle for the paint-step tests
(Rounds 13–15: local extremes, arc refit, chunk guide): the stroke circle, its hash marks and
end spot painted through a rink → image homography, supersampled, with the truth around it."""

from __future__ import annotations

import math

import cv2
import numpy as np

from tasks.detection import circle_extremes as ce
from tasks.detection.hash_feet import HashFoot, hash_feet
from tasks.rink import NHL

W, H = 1280, 720
SS = 3  # supersampling of the renders
ICE = (232, 234, 236)
RED = (45, 40, 190)
CENTRE = (NHL.end_spot_x_m, NHL.spot_offset_y_m)  # the right far circle and its end spot
R = NHL.faceoff_circle_radius_m
SPOT_R = NHL.faceoff_spot_diameter_m / 2


def _poly(G: np.ndarray, xy: np.ndarray) -> np.ndarray:
    uv, _ = ce._apply(G, xy)
    return np.round((uv * SS - 0.5) * 16).astype(np.int32)  # pixel centres at col + 0.5; 4 fractional bits


def _project(G: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
    return ce._apply(G, np.array([xy]))[0][0]


def _feet() -> list[HashFoot]:
    return [f for f in hash_feet(NHL) if f.centre_xy == CENTRE]


def _extremes() -> list[ce.CircleExtreme]:
    return [e for e in ce.circle_extremes(NHL) if e.centre_xy == CENTRE]


def render_far_circle(G: np.ndarray, circle: bool = True, spot: bool = True, hashes: bool = True) -> np.ndarray:
    """The right far circle's paint (stroke circle, its hash marks, its end spot; each optional)
    seen through the rink → image homography ``G``, rendered at ``SS``× and area-downsampled."""
    canvas = np.full((H * SS, W * SS, 3), ICE, np.uint8)
    th = np.linspace(0, 2 * math.pi, 2000, endpoint=False)
    w = 2 * 0.0254
    if circle:
        for rr, col in ((R + w / 2, RED), (R - w / 2, ICE)):
            cv2.fillPoly(canvas, [_poly(G, np.column_stack([CENTRE[0] + rr * np.cos(th), CENTRE[1] + rr * np.sin(th)]))],
                         col, cv2.LINE_AA, 4)
    if hashes:
        for f in _feet():
            fx, fy = f.foot_xy
            y1 = fy + f.out_y * NHL.hash_length_m
            rect = np.array([[fx - w / 2, fy], [fx + w / 2, fy], [fx + w / 2, y1], [fx - w / 2, y1]])
            cv2.fillPoly(canvas, [_poly(G, rect)], RED, cv2.LINE_AA, 4)
    if spot:
        cv2.fillPoly(canvas, [_poly(G, np.column_stack([CENTRE[0] + SPOT_R * np.cos(th), CENTRE[1] + SPOT_R * np.sin(th)]))],
                     RED, cv2.LINE_AA, 4)
    return np.asarray(cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA), np.uint8)
