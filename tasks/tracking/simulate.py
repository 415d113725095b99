"""Constructed tracking sequences without pixels: skaters in rink metres, a broadcast camera,
truth boxes, noisy detections and simulated appearance features.

This is the tracker's own test bench (fast: no rendering). It produces the same truth columns
as the oracle's ``objects.parquet`` (docs/CONTRACTS.md §1) so the metrics code serves both.
Motion: a "puck" wanders the ice; skaters follow it in a loose formation with bounded speed
(≤ 8.5 m/s) and acceleration, which makes them cluster, cross and occlude each other; goalies
hold their crease; referees trail the play. Camera: fixed wide, or panning after the play
with a lag (broadcast style), from the stands at centre ice.

Appearance: each team has a colour-histogram palette shared by its players (youth jerseys
look alike), each person adds a small individual share, and an occluded detection's feature is
contaminated by its occluder in proportion to the hidden share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.detection.types import Detections
from tasks.errors import InvalidArgumentError
from tasks.rink import RinkTemplate
from tasks.synth.camera import Camera

FloatArray = npt.NDArray[np.float64]
CAMERAS = ("fixed", "panning")
FEATURE_DIM = 64


@dataclass(frozen=True)
class SimGame:
    """A constructed clip.

    Attributes:
        objects: truth rows (frame, object_id, role, team, x_m, y_m, foot_u_px, foot_v_px,
            x1, y1, x2, y2, visibility, in_frame), only where in frame.
        H: (F, 3, 3) exact image→rink homographies.
        appearance: (n_objects, D) each person's true appearance histogram (sums to 1).
        fps, width, height: clip geometry.
    """

    objects: pd.DataFrame
    H: FloatArray
    appearance: FloatArray
    fps: float
    width: int
    height: int

    @property
    def n_frames(self) -> int:
        return len(self.H)


@dataclass(frozen=True)
class DetectionNoise:
    """How truth boxes are turned into detector-like output."""

    jitter: float = 0.04  #: corner noise std as a share of box height
    miss: float = 0.05  #: miss probability of a fully visible person
    min_visibility: float = 0.15  #: below this visible share a person is never detected
    false_positives: float = 0.3  #: mean false boxes per frame
    class_flip: float = 0.02  #: chance a box gets the other team's class
    feature_noise: float = 300.0  #: Dirichlet concentration of an observed feature (higher: cleaner)

    def __post_init__(self) -> None:
        for name in ("jitter", "miss", "min_visibility", "false_positives", "class_flip"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v >= 0 and math.isfinite(v)):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0")
        if not self.feature_noise > 0:
            raise InvalidArgumentError("feature_noise", self.feature_noise, "> 0")


def _clip_point(p: FloatArray, rink: RinkTemplate, margin: float = 1.0) -> FloatArray:
    lim = np.array([rink.length_m / 2 - margin, rink.width_m / 2 - margin])
    return np.clip(p, -lim, lim)


def _people(rng: np.random.Generator, n_per_team: int, referees: int) -> list[tuple[str, str]]:
    out = []
    for team in ("light", "dark"):
        out += [("player", team)] * n_per_team + [("goalie", team)]
    out += [("referee", "none")] * referees
    return out


def simulate_positions(seed: int, n_frames: int, fps: float, rink: RinkTemplate,
                       people: list[tuple[str, str]]) -> FloatArray:
    """(F, P, 2) rink positions in metres of ``people`` [(role, team)] over ``n_frames``."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    P = len(people)
    half = np.array([rink.length_m / 2, rink.width_m / 2])
    goal_x = rink.length_m / 2 - rink.goal_line_from_end_m - 1.0
    puck = rng.uniform(-0.4, 0.4, 2) * half
    puck_target = rng.uniform(-0.7, 0.7, 2) * half
    offsets = rng.normal(0, 1, (P, 2)) * np.array([6.0, 5.0])
    pos = np.empty((P, 2))
    for i, (role, team) in enumerate(people):
        side = -1.0 if team == "light" else 1.0
        pos[i] = (side * goal_x, 0.0) if role == "goalie" else _clip_point(puck + offsets[i], rink)
    vel = np.zeros((P, 2))
    vmax = np.where([r == "goalie" for r, _ in people], 2.0, rng.uniform(6.5, 8.5, P))
    amax = 4.0
    out = np.empty((n_frames, P, 2))
    for f in range(n_frames):
        # the puck moves between random targets at 4–7 m/s
        d = puck_target - puck
        if np.linalg.norm(d) < 1.0 or rng.random() < 0.01:
            puck_target = rng.uniform(-0.8, 0.8, 2) * half
        puck = puck + dt * rng.uniform(4, 7) * d / max(np.linalg.norm(d), 1e-6)
        offsets += rng.normal(0, 1.5 * math.sqrt(dt), offsets.shape)
        offsets = np.clip(offsets, -12, 12)
        for i, (role, team) in enumerate(people):
            side = -1.0 if team == "light" else 1.0
            if role == "goalie":
                target = np.array([side * goal_x, np.clip(puck[1] * 0.15, -1.0, 1.0)])
            elif role == "referee":
                target = np.array([puck[0] + offsets[i, 0], half[1] * 0.7 * np.sign(offsets[i, 1] + 1e-9)])
            else:
                target = puck + offsets[i]
            target = _clip_point(target, rink)
            want = target - pos[i]
            dist = np.linalg.norm(want)
            v_des = want / max(dist, 1e-6) * min(vmax[i], 1.5 * dist)
            dv = v_des - vel[i]
            ndv = np.linalg.norm(dv)
            if ndv > amax * dt:
                dv *= amax * dt / ndv
            vel[i] += dv
            pos[i] = _clip_point(pos[i] + dt * vel[i], rink, 0.5)
        out[f] = pos
    return out


def _cameras(seed: int, positions: FloatArray, fps: float, mode: str, width: int, height: int,
             rink: RinkTemplate) -> list[Camera]:
    if mode not in CAMERAS:
        raise InvalidArgumentError("camera", mode, ", ".join(CAMERAS))
    rng = np.random.default_rng(seed + 7919)
    cam_y = -rink.width_m / 2 - 10.0
    z = 9.0
    look_y = 0.0
    tilt = math.atan2(z, look_y - cam_y)
    if mode == "fixed":
        focal = width / 2 / math.tan(math.radians(52))
        return [Camera(0.0, cam_y, z, 0.0, tilt, focal, width, height) for _ in range(len(positions))]
    focal = width / 2 / math.tan(math.radians(24)) * rng.uniform(0.9, 1.1)
    cams = []
    skaters_x = positions[:, :, 0].mean(axis=1)
    pan = math.atan2(skaters_x[0], look_y - cam_y)
    alpha = 1.0 - math.exp(-1.0 / (0.5 * fps))  # ~0.5 s lag, like an operator following play
    for f in range(len(positions)):
        want = math.atan2(skaters_x[f], look_y - cam_y)
        pan += alpha * (want - pan)
        cams.append(Camera(0.0, cam_y, z, pan, tilt, focal, width, height))
    return cams


def _visibility(boxes: FloatArray, depth: FloatArray, width: int, height: int) -> FloatArray:
    """(P,) visible share of each box: inside the image and not behind a nearer box."""
    grid_u, grid_v = np.meshgrid(np.linspace(0.05, 0.95, 8), np.linspace(0.05, 0.95, 12))
    gu, gv = grid_u.ravel(), grid_v.ravel()
    P = len(boxes)
    vis = np.zeros(P)
    for i in range(P):
        x1, y1, x2, y2 = boxes[i]
        u = x1 + gu * (x2 - x1)
        v = y1 + gv * (y2 - y1)
        ok = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        for j in range(P):
            if j == i or depth[j] >= depth[i]:
                continue
            b = boxes[j]
            ok &= ~((u >= b[0]) & (u <= b[2]) & (v >= b[1]) & (v <= b[3]))
        vis[i] = ok.mean()
    return vis


def simulate_game(seed: int, n_frames: int = 300, fps: float = 30.0, camera: str = "panning",
                  width: int = 1280, height: int = 720, n_per_team: int = 5, referees: int = 2,
                  rink: RinkTemplate | None = None, individual_share: float = 0.05) -> SimGame:
    """A deterministic constructed clip (see module docstring).

    ``individual_share`` is the part of a person's colour histogram that is their own (the rest
    is the team's palette): small values make same-team players look alike, as youth jerseys do.
    """
    if not 0.0 <= individual_share <= 1.0:
        raise InvalidArgumentError("individual_share", individual_share, "a number in [0, 1]")
    rink = rink or RinkTemplate()
    rng = np.random.default_rng(seed + 104729)
    people = _people(rng, n_per_team, referees)
    positions = simulate_positions(seed, n_frames, fps, rink, people)
    cams = _cameras(seed, positions, fps, camera, width, height, rink)
    heights = np.where([r == "referee" for r, _ in people], 1.8, rng.uniform(1.3, 1.7, len(people)))
    phase = rng.uniform(0, 2 * math.pi, len(people))
    rows = []
    H = np.empty((n_frames, 3, 3))
    for f in range(n_frames):
        cam = cams[f]
        H[f] = cam.image_to_rink()
        xy = positions[f]
        foot_uv, depth = cam.project(np.c_[xy, np.zeros(len(xy))])
        head_uv, _ = cam.project(np.c_[xy, heights])
        h_px = foot_uv[:, 1] - head_uv[:, 1]
        w_px = h_px * (0.42 + 0.08 * np.sin(phase + 2 * math.pi * 1.3 * f / fps))
        full = np.stack([foot_uv[:, 0] - w_px / 2, head_uv[:, 1], foot_uv[:, 0] + w_px / 2, foot_uv[:, 1]], 1)
        vis = _visibility(full, depth, width, height)
        clipped = full.copy()
        clipped[:, [0, 2]] = np.clip(full[:, [0, 2]], 0, width)
        clipped[:, [1, 3]] = np.clip(full[:, [1, 3]], 0, height)
        inside = (clipped[:, 2] - clipped[:, 0] > 1) & (clipped[:, 3] - clipped[:, 1] > 1) & (depth > 0)
        for i in np.flatnonzero(inside):
            role, team = people[i]
            rows.append((f, i, role, team, xy[i, 0], xy[i, 1], foot_uv[i, 0], foot_uv[i, 1],
                         *clipped[i], vis[i], depth[i]))
    objects = pd.DataFrame(rows, columns=["frame", "object_id", "role", "team", "x_m", "y_m",
                                          "foot_u_px", "foot_v_px", "x1", "y1", "x2", "y2",
                                          "visibility", "depth_m"])
    objects["object_id"] = objects["object_id"].astype(np.int32)
    objects["t_s"] = objects["frame"] / fps
    objects["in_frame"] = True
    palettes = {t: rng.dirichlet(np.full(FEATURE_DIM, 0.3)) for t in ("light", "dark", "none")}
    appearance = np.stack([(1 - individual_share) * palettes[team]
                           + individual_share * rng.dirichlet(np.full(FEATURE_DIM, 0.3))
                           for _, team in people])
    return SimGame(objects, H, appearance, fps, width, height)


def perturb_truth_boxes(xyxy: FloatArray, visibility: FloatArray, roles: npt.ArrayLike, teams: npt.ArrayLike,
                        noise: DetectionNoise, rng: np.random.Generator, width: int, height: int
                        ) -> tuple[Detections, npt.NDArray[np.int64]]:
    """One frame of detector-like boxes from truth boxes (P, 4) with visibility (P,).

    Jitter of the corners, misses (more likely the more a person is hidden; never detected
    below ``min_visibility``), scores that drop with occlusion, team-class flips, and
    Poisson false boxes. Returns the detections and, per box, the index of its truth row
    (−1 for false positives).
    """
    boxes, scores, names, src = [], [], [], []
    roles = np.asarray(roles, dtype=str)
    teams = np.asarray(teams, dtype=str)
    for k in range(len(xyxy)):
        vis = float(visibility[k])
        if not np.isfinite(xyxy[k]).all() or vis < noise.min_visibility:
            continue
        p_miss = noise.miss + (1 - noise.miss) * max(0.0, 0.5 - vis) / 0.5 * 0.8
        if rng.random() < p_miss:
            continue
        h = xyxy[k, 3] - xyxy[k, 1]
        b = xyxy[k] + rng.normal(0, noise.jitter * h, 4)
        if b[2] - b[0] < 2 or b[3] - b[1] < 2:
            continue
        role, team = str(roles[k]), str(teams[k])
        if team != "none" and rng.random() < noise.class_flip:
            team = "dark" if team == "light" else "light"
        boxes.append(b)
        scores.append(float(np.clip(rng.uniform(0.65, 0.98) - 0.6 * (1 - vis), 0.05, 1.0)))
        names.append("referee" if role == "referee" else f"{role}_{team}")
        src.append(k)
    for _ in range(rng.poisson(noise.false_positives)):
        h = rng.uniform(0.05, 0.15) * height
        u, v = rng.uniform(0, width), rng.uniform(h, height)
        boxes.append(np.array([u - 0.2 * h, v - h, u + 0.2 * h, v]))
        scores.append(float(rng.uniform(0.1, 0.65)))
        names.append(str(rng.choice(["player_light", "player_dark"])))
        src.append(-1)
    if not boxes:
        return Detections.empty(), np.zeros(0, dtype=np.int64)
    return Detections.from_names(np.array(boxes), np.array(scores), names), np.asarray(src, dtype=np.int64)


def detections_from_truth(game: SimGame, noise: DetectionNoise | None = None, seed: int = 0
                          ) -> tuple[list[Detections], list[npt.NDArray[np.int32]], list[npt.NDArray[np.float32]]]:
    """Detector-like boxes from the truth (:func:`perturb_truth_boxes`) and simulated
    appearance features: a detection's histogram is its person's, contaminated by the nearest
    person in front in proportion to the hidden share.

    Returns:
        per frame: ``Detections``; (N,) source object id (−1 for false positives); (N, D)
        float32 L2-normalised features (the square root of a noisy histogram, as
        :func:`tasks.tracking.appearance.appearance_features` returns).
    """
    noise = noise or DetectionNoise()
    rng = np.random.default_rng(seed + 15485863)
    by_frame = {f: g for f, g in game.objects.groupby("frame", sort=True)}
    dets: list[Detections] = []
    sources: list[npt.NDArray[np.int32]] = []
    feats: list[npt.NDArray[np.float32]] = []
    for f in range(game.n_frames):
        g = by_frame.get(f)
        if g is None:
            g = game.objects.iloc[:0]
        boxes = g[["x1", "y1", "x2", "y2"]].to_numpy(float)
        vis = g["visibility"].to_numpy(float)
        depth = g["depth_m"].to_numpy(float)
        oid = g["object_id"].to_numpy()
        d, rows = perturb_truth_boxes(boxes, vis, g["role"].to_numpy(), g["team"].to_numpy(), noise, rng,
                                      game.width, game.height)
        fv = []
        for k in rows:
            if k < 0:
                fv.append(_observe(rng.dirichlet(np.full(FEATURE_DIM, 0.3)), noise.feature_noise, rng))
                continue
            hist = game.appearance[int(oid[k])]
            front = [(_iou1(boxes[k], boxes[j]), j) for j in range(len(g)) if depth[j] < depth[k]]
            if front:
                ov, j = max(front)
                if ov > 0:
                    share = min(1 - vis[k], 0.9)
                    hist = (1 - share) * hist + share * game.appearance[int(oid[j])]
            fv.append(_observe(hist, noise.feature_noise, rng))
        dets.append(d)
        sources.append(np.where(rows >= 0, oid[np.maximum(rows, 0)] if len(oid) else -1, -1).astype(np.int32))
        feats.append(np.stack(fv).astype(np.float32) if fv else np.zeros((0, FEATURE_DIM), np.float32))
    return dets, sources, feats


def _iou1(a: FloatArray, b: FloatArray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _observe(hist: FloatArray, concentration: float, rng: np.random.Generator) -> FloatArray:
    obs = rng.dirichlet(hist * concentration + 1e-3)
    f = np.sqrt(obs)
    return f / np.linalg.norm(f)
