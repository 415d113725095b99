"""The broadcast camera's path: where it stands, and how its operator pans, tilts and zooms.

The camera stands in the stands on the near side at centre ice (``x = 0``), ``distance`` behind
the near boards and ``height`` above the ice. ``fixed`` frames the whole rink (both end-zone
circles); ``panning`` follows the play with a critically damped second-order lag (the operator
reacts, then catches up smoothly); ``zoom`` follows the play tightly with a long focal length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.rink import RinkTemplate
from tasks.synth.camera import Camera
from tasks.synth.config import ClipConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RigPlacement:
    """Where the camera stands (metres) and its base horizontal field of view (radians)."""

    x_m: float
    y_m: float
    z_m: float
    hfov_rad: float

    def __post_init__(self) -> None:
        if not self.z_m > 0:
            raise ValueError(f"RigPlacement.z_m must be above the ice, got {self.z_m}")
        if not 0.05 < self.hfov_rad < 2.6:
            raise ValueError(f"RigPlacement.hfov_rad must be in (0.05, 2.6), got {self.hfov_rad}")


def _fixed_hfov(rink: RinkTemplate, x: float, y: float, width: int, height: int) -> float:
    """Horizontal FOV that frames both near end-zone circles (study regions A and B) at pan 0."""
    reach_x = rink.end_spot_x_m + rink.faceoff_circle_radius_m
    near_y = -rink.spot_offset_y_m
    ang = math.atan2(reach_x - abs(x), near_y - y)
    return min(2 * ang * 1.04, math.radians(118))


def placement(cfg: ClipConfig, rng: np.random.Generator) -> RigPlacement:
    """Draw the camera's stand position and base field of view for ``cfg.camera``."""
    rink = cfg.rink
    if cfg.camera == "fixed":  # a wide fixed camera sits high and far back to see the whole rink
        dist, z = float(rng.uniform(16.0, 20.0)), float(rng.uniform(10.0, 15.0))
    else:
        dist, z = float(rng.uniform(8.0, 20.0)), float(rng.uniform(8.0, 15.0))
    y = -(rink.half_width_m + dist)
    x = float(rng.uniform(-1.5, 1.5))
    if cfg.camera == "fixed":
        hfov = _fixed_hfov(rink, x, y, cfg.width, cfg.height)
    elif cfg.camera == "panning":
        hfov = math.radians(float(rng.uniform(40.0, 58.0)))
    else:
        hfov = math.radians(float(rng.uniform(20.0, 30.0)))
    return RigPlacement(x, y, z, hfov)


def _look_angles(cx: float, cy: float, cz: float, tx: float, ty: float, tz: float) -> tuple[float, float]:
    dx, dy = tx - cx, ty - cy
    pan = math.atan2(dx, dy)
    tilt = math.atan2(cz - tz, math.hypot(dx, dy))
    return pan, tilt


def camera_path(cfg: ClipConfig, focus_xy_m: FloatArray, rng: np.random.Generator) -> list[Camera]:
    """One :class:`Camera` per frame following ``focus_xy_m`` (F, 2) as ``cfg.camera`` says."""
    rig = placement(cfg, rng)
    f = len(focus_xy_m)
    rink = cfg.rink
    focal0 = cfg.width / 2 / math.tan(rig.hfov_rad / 2)
    h = 1.0 / cfg.fps
    cams: list[Camera] = []
    if cfg.camera == "fixed":
        # tilt so the ice band (near boards' top to far boards' top) sits just below the
        # image centre: stands above it, the near seats below, as a wide view shows them
        pan = 0.0
        near_angle = math.atan2(rig.z_m - rink.board_height_m, -rink.half_width_m - rig.y_m)
        far_angle = math.atan2(rig.z_m - rink.board_height_m, rink.half_width_m - rig.y_m)
        tilt = 0.5 * (near_angle + far_angle) - math.atan(0.08 * cfg.height / focal0)
        for _ in range(f):
            cams.append(Camera(rig.x_m, rig.y_m, rig.z_m, pan, tilt, focal0, cfg.width, cfg.height))
        return cams
    lim_x = rink.half_length_m - (9.0 if cfg.camera == "panning" else 4.0)
    omega = float(rng.uniform(1.6, 2.6)) if cfg.camera == "panning" else float(rng.uniform(2.2, 3.2))
    # operators anticipate: lead the target by part of the smoother's steady-state lag (2/ω)
    # (fully in study3, where one skater must stay framed; half in games, which keeps a lag)
    lead = (1.0 if cfg.scenario == "study3" else 0.5) * 2.0 / omega
    vel = np.gradient(focus_xy_m, h, axis=0) if f > 1 else np.zeros_like(focus_xy_m)
    target = focus_xy_m + lead * vel
    target[:, 0] = np.clip(target[:, 0], -lim_x, lim_x)
    target[:, 1] = np.clip(target[:, 1], -rink.half_width_m + 3, rink.half_width_m - 3)
    aim_z = 0.3 if cfg.camera == "panning" else 0.6
    look_y_bias = 2.0 if cfg.camera == "panning" else 0.0
    pan, tilt = _look_angles(rig.x_m, rig.y_m, rig.z_m, target[0, 0], target[0, 1] + look_y_bias, aim_z)
    state = np.array([pan, tilt])
    rate = np.zeros(2)
    breathe_period = float(rng.uniform(6.0, 12.0))
    breathe_phase = float(rng.uniform(0, 2 * math.pi))
    jitter = rng.normal(0, 1, (f, 2))
    jit = np.zeros(2)
    for k in range(f):
        goal = np.array(
            _look_angles(rig.x_m, rig.y_m, rig.z_m, target[k, 0], target[k, 1] + look_y_bias, aim_z)
        )
        acc = omega * omega * (goal - state) - 2 * omega * rate
        rate = np.clip(rate + acc * h, -1.2, 1.2)
        state = state + rate * h
        # a hand-held operator's small jitter (smoothed), in radians
        jit = 0.85 * jit + 0.15 * jitter[k] * 0.0004
        zoom = 1.0 + 0.06 * math.sin(2 * math.pi * k * h / breathe_period + breathe_phase)
        cams.append(
            Camera(
                rig.x_m,
                rig.y_m,
                rig.z_m,
                float(state[0] + jit[0]),
                float(state[1] + jit[1]),
                focal0 * zoom,
                cfg.width,
                cfg.height,
            )
        )
    return cams
