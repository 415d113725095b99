"""Physically plausible skating for the oracle: who is where, how fast, in what posture.

Kinematics are exact by construction: each object's acceleration is constant over every frame
interval, so positions are piecewise quadratic with a continuous velocity and

    p[k+1] = p[k] + v[k]·h + a[k]·h²/2,   v[k+1] = v[k] + a[k]·h,   h = 1/fps,

hence ``p[k+1] - p[k] == h·(v[k] + v[k+1])/2`` to rounding: the recorded velocity *is* the
derivative of the rendered track. Skating accelerations are bounded (``A_MAX_MPS2``) and
speeds capped at ``V_MAX_MPS``; only the short contact phase of an impact (``IMPACT_S``)
exceeds the skating bound, as a real hit does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from tasks.rink import RinkTemplate
from tasks.synth.config import ClipConfig

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

A_MAX_MPS2 = 4.0
V_MAX_MPS = 9.0
IMPACT_S = 0.07
#: contacts slower than this (m/s of closing velocity) are touches, not impacts
MIN_IMPACT_CLOSING_MPS = 0.3


@dataclass(frozen=True)
class Impact:
    """One contact event: ``b = -1`` for the boards; closing velocity positive approaching."""

    frame: int
    a: int
    b: int
    kind: str
    closing_velocity_mps: float
    x_m: float
    y_m: float
    scripted: bool


@dataclass(frozen=True)
class Motion:
    """Trajectories of all N objects over F frames.

    Attributes:
        fps: frames per second.
        object_id: (N,) int32, stable ids.
        role, team: N strings each (``player|goalie|referee``; ``light|dark|none``).
        height_m: (N,) standing height.
        radius_m: (N,) contact radius of the body (for collisions).
        xy_m: (F, N, 2) body centre on the ice (the skate contact point's rink position).
        v_mps: (F, N, 2) its exact time derivative.
        heading_rad: (F, N) facing direction of the body.
        stride_phase: (F, N) radians; stride_amp: (F, N) in [0, 1]; crouch: (F, N) in [0, 0.6].
        focus_xy_m: (F, 2) where the play is (what a panning operator follows).
        impacts: contact events in frame order.
        info: scenario extras (study3: region, movement, speed, window).
    """

    fps: int
    object_id: IntArray
    role: tuple[str, ...]
    team: tuple[str, ...]
    height_m: FloatArray
    radius_m: FloatArray
    xy_m: FloatArray
    v_mps: FloatArray
    heading_rad: FloatArray
    stride_phase: FloatArray
    stride_amp: FloatArray
    crouch: FloatArray
    focus_xy_m: FloatArray
    impacts: tuple[Impact, ...]
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.object_id)
        f = self.xy_m.shape[0]
        for name in ("xy_m", "v_mps"):
            if getattr(self, name).shape != (f, n, 2):
                raise ValueError(f"Motion.{name}: expected shape {(f, n, 2)}, got {getattr(self, name).shape}")
        for name in ("heading_rad", "stride_phase", "stride_amp", "crouch"):
            if getattr(self, name).shape != (f, n):
                raise ValueError(f"Motion.{name}: expected shape {(f, n)}, got {getattr(self, name).shape}")
        if not (len(self.role) == len(self.team) == len(self.height_m) == n):
            raise ValueError("Motion: role, team and height_m must have one entry per object")

    @property
    def n_frames(self) -> int:
        return int(self.xy_m.shape[0])


def _unit(v: FloatArray) -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.asarray(v / np.maximum(n, 1e-9), dtype=float)


def _clip_norm(v: FloatArray, limit: FloatArray | float) -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    lim = np.asarray(limit, dtype=float).reshape(-1, 1) if np.ndim(limit) else float(limit)
    scale = np.minimum(1.0, lim / np.maximum(n, 1e-12))
    return np.asarray(v * scale, dtype=float)


def _posture(
    v: FloatArray, height_m: FloatArray, role: tuple[str, ...], fps: int, rng: np.random.Generator,
    extra_crouch: FloatArray | None = None, face_xy: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Heading, stride phase, stride amplitude and crouch from the velocity history (F, N, 2)."""
    f, n, _ = v.shape
    h = 1.0 / fps
    speed = np.linalg.norm(v, axis=2)
    stride_len = 0.9 * height_m[None, :]
    phase = np.asarray(rng.uniform(0, 2 * math.pi, n), dtype=float)[None, :] + math.pi * np.cumsum(
        speed * h / stride_len, axis=0
    )
    amp = np.clip(speed / 5.0, 0.0, 1.0)
    base = np.array([{"player": 0.12, "goalie": 0.42, "referee": 0.04}[r] for r in role])
    target = base[None, :] + 0.12 * np.clip(speed / 8.0, 0, 1) * (base[None, :] < 0.3)
    # occasional low-stance spells for skaters
    spells = np.zeros((f, n))
    for i in range(n):
        if role[i] != "player":
            continue
        k = int(rng.integers(0, max(1, f)))
        while k < f:
            dur = int(rng.uniform(0.6, 1.6) * fps)
            spells[k : k + dur, i] = rng.uniform(0.1, 0.2)
            k += dur + int(rng.uniform(2.0, 6.0) * fps)
    target = target + spells
    if extra_crouch is not None:
        target = target + extra_crouch
    crouch = np.empty((f, n))
    c = target[0].copy()
    alpha = 1 - math.exp(-h / 0.25)
    heading = np.empty((f, n))
    th = np.arctan2(v[0, :, 1], v[0, :, 0])
    if face_xy is not None:
        still = speed[0] < 0.5
        th[still] = np.arctan2(face_xy[0, still, 1], face_xy[0, still, 0])
    max_turn = 7.0 * h
    for k in range(f):
        c = c + alpha * (target[k] - c)
        crouch[k] = c
        desired = np.arctan2(v[k, :, 1], v[k, :, 0])
        if face_xy is not None:
            slow = speed[k] < 0.5
            desired = np.where(slow, np.arctan2(face_xy[k, :, 1], face_xy[k, :, 0]), desired)
        else:
            desired = np.where(speed[k] < 0.5, th, desired)
        d = (desired - th + math.pi) % (2 * math.pi) - math.pi
        th = th + np.clip(d, -max_turn, max_turn)
        heading[k] = th
    return heading, phase, amp, np.clip(crouch, 0.0, 0.6)


# --- game ---------------------------------------------------------------------------------


@dataclass
class _Event:
    kind: str
    members: tuple[int, ...]
    t_end: float
    target: FloatArray
    speeds: tuple[float, ...] = ()
    t_contact: float = 0.0
    done: bool = False


class _GameSim:
    def __init__(self, cfg: ClipConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.rink: RinkTemplate = cfg.rink
        self.h = 1.0 / cfg.fps
        ns, nr = cfg.n_skaters, cfg.n_referees
        half = ns // 2
        self.role = tuple(["player"] * ns + ["goalie", "goalie"] + ["referee"] * nr)
        self.team = tuple(["light"] * half + ["dark"] * half + ["light", "dark"] + ["none"] * nr)
        self.n = len(self.role)
        base_h = rng.uniform(1.3, 1.7)
        hgt = np.clip(rng.normal(base_h, 0.06, self.n), 1.2, 1.8)
        hgt[ns + 2 :] = rng.uniform(1.74, 1.8, nr)
        self.height = hgt
        self.radius = 0.2 + 0.06 * hgt
        self.radius[ns : ns + 2] = 0.45
        self.mass = hgt**3 * np.where(np.arange(self.n) < ns, 1.0, 1.3)
        self.cruise = rng.uniform(3.5, 7.5, self.n)
        self.vmax = np.minimum(V_MAX_MPS, rng.uniform(7.5, 9.0, self.n))
        self.amax = rng.uniform(3.0, A_MAX_MPS2, self.n)
        self.amax[ns:] = 2.5
        hl, hw = self.rink.half_length_m, self.rink.half_width_m
        self.play = np.array([rng.uniform(-0.5, 0.5) * hl, rng.uniform(-0.4, 0.4) * hw])
        self.play_v = np.zeros(2)
        self.waypoint = self._random_inner_point(6.0)
        self.t_waypoint = rng.uniform(2.0, 4.0)
        self.offsets = rng.uniform([-14, -9], [14, 9], size=(self.n, 2))
        self.t_offsets = rng.uniform(1.0, 5.0, self.n)
        p = np.zeros((self.n, 2))
        for i in range(ns):
            p[i] = self._inside(self.play + self.offsets[i], 2.0)
        gx = self.rink.goal_line_x_m - 1.2
        p[ns] = (-gx, 0.0)
        p[ns + 1] = (gx, 0.0)
        lanes = [hw - 2.2, -(hw - 2.2), hw - 3.5]
        ref_off = [-8.0, 8.0, 0.0]
        for j in range(nr):
            p[ns + 2 + j] = (float(np.clip(self.play[0] + ref_off[j], -hl + 8, hl - 8)), lanes[j])
        self.ref_lanes, self.ref_off = lanes, ref_off
        self.p = p
        self.v = _unit(rng.normal(size=(self.n, 2))) * rng.uniform(0.5, 3.0, (self.n, 1))
        self.v[ns:] = 0.0
        self.events: list[_Event] = []
        self.mode = ["free"] * self.n
        self.recover_until = np.zeros(self.n)
        self.next_event_t = rng.uniform(0.2, 0.5)
        self.n_events = 0
        self.impulse: list[tuple[int, int, FloatArray]] = []  # (object, last frame, accel)
        self.pair_contact: set[tuple[int, int]] = set()
        self.board_contact: set[int] = set()
        self.impacts: list[Impact] = []
        self.battle_crouch = np.zeros(self.n)
        self._opening_collision()

    def _opening_collision(self) -> None:
        """Put one light and one dark skater on a collision course from frame 0, so that even a
        one-second clip holds a scripted player-player impact."""
        rng, half = self.rng, self.cfg.n_skaters // 2
        a, b = int(rng.integers(0, half)), int(rng.integers(half, 2 * half))
        m = self._random_inner_point(7.0)
        ang = rng.uniform(0, 2 * math.pi)
        ua = np.array([math.cos(ang), math.sin(ang)])
        bang = ang + math.pi + rng.uniform(-0.7, 0.7)
        ub = np.array([math.cos(bang), math.sin(bang)])
        sa, sb = float(rng.uniform(3.5, 8.0)), float(rng.uniform(2.5, 7.0))
        tc = float(rng.uniform(0.6, 0.9))
        self.p[a] = m - ua * (sa * tc + self.radius[a])
        self.p[b] = m - ub * (sb * tc + self.radius[b])
        self.v[a], self.v[b] = ua * sa, ub * sb
        self.mode[a] = self.mode[b] = "collision"
        self.events.append(_Event("collision", (a, b), tc + 1.2, m, (sa, sb), tc))
        self.n_events += 1
        self.next_event_t = tc + rng.uniform(0.8, 1.6)

    # geometry helpers
    def _random_inner_point(self, margin: float) -> FloatArray:
        hl, hw = self.rink.half_length_m, self.rink.half_width_m
        for _ in range(100):
            q = self.rng.uniform([-hl + margin, -hw + margin], [hl - margin, hw - margin])
            if self.rink.distance_to_boards(q)[0] >= margin:
                return np.asarray(q, dtype=float)
        return np.zeros(2)

    def _inside(self, q: FloatArray, margin: float) -> FloatArray:
        q = np.asarray(q, dtype=float).copy()
        for _ in range(60):
            if self.rink.distance_to_boards(q)[0] >= margin:
                return q
            q *= 0.95
        return q

    def _free_skaters(self) -> list[int]:
        return [i for i in range(self.cfg.n_skaters) if self.mode[i] == "free"]

    # events
    def _start_event(self, t: float) -> None:
        rng = self.rng
        kinds = ("collision", "boards", "battle", "crossing")
        kind = str(rng.choice(kinds, p=[0.45, 0.2, 0.2, 0.15]))
        free = self._free_skaters()
        ns = self.cfg.n_skaters
        half = ns // 2
        light = [i for i in free if i < half]
        dark = [i for i in free if i >= half]
        ev: _Event | None = None
        if kind in ("collision", "battle") and light and dark:
            pairs = [(a, b, float(np.linalg.norm(self.p[a] - self.p[b]))) for a in light for b in dark]
            if kind == "collision":
                pairs.sort(key=lambda x: abs(x[2] - 11.0))
                a, b, _ = pairs[int(rng.integers(0, min(3, len(pairs))))]
                m = self._inside((self.p[a] + self.p[b]) / 2 + rng.normal(0, 1.5, 2), 4.0)
                sa, sb = float(rng.uniform(3.0, 8.0)), float(rng.uniform(2.5, 7.5))
                ta = float(np.linalg.norm(m - self.p[a])) / sa
                tb = float(np.linalg.norm(m - self.p[b])) / sb
                tc = t + max(ta, tb, 0.8) + 0.3
                ev = _Event("collision", (a, b), tc + 1.2, m, (sa, sb), tc)
            else:
                pairs.sort(key=lambda x: x[2])
                a, b, _ = pairs[0]
                q = self.p[a].copy()
                n_out = self.rink.boards_normal(q)[0]
                q = q + n_out * (self.rink.distance_to_boards(q)[0] - 0.75)
                ev = _Event("battle", (a, b), t + rng.uniform(2.5, 3.5), q, (3.5, 3.5))
        elif kind == "boards" and free:
            d = self.rink.distance_to_boards(self.p[free])
            cand = [free[j] for j in np.argsort(np.abs(d - 7.0))[:3]]
            a = cand[int(rng.integers(0, len(cand)))]
            n_out = self.rink.boards_normal(self.p[a])[0]
            q = self.p[a] + n_out * (self.rink.distance_to_boards(self.p[a])[0] + 0.5)
            q = q + np.array([-n_out[1], n_out[0]]) * rng.uniform(-3, 3)
            ev = _Event("boards", (a,), t + 3.0, q, (float(rng.uniform(3.0, 6.5)),))
        elif kind == "crossing":
            for team_members in (light, dark):
                if len(team_members) >= 2:
                    a, b = (int(x) for x in rng.choice(team_members, 2, replace=False))
                    ev = _Event("crossing", (a, b), t + 3.0, np.stack([self.p[b], self.p[a]]),
                                (float(rng.uniform(4, 7)), float(rng.uniform(4, 7))))
                    break
        if ev is None:
            return
        self.n_events += 1
        for i in ev.members:
            self.mode[i] = ev.kind
        self.events.append(ev)

    def _end_event(self, ev: _Event, t: float) -> None:
        ev.done = True
        for i in ev.members:
            self.mode[i] = "free"
            self.recover_until[i] = t + 0.6
            self.battle_crouch[i] = 0.0

    # control
    def _desired_velocity(self, t: float) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        n, ns = self.n, self.cfg.n_skaters
        vd = np.zeros((n, 2))
        avoid_boards = np.ones(n, dtype=bool)
        for i in range(ns):
            if self.mode[i] != "free":
                continue
            goal = self._inside(self.play + self.offsets[i], 3.0)
            d = goal - self.p[i]
            dist = float(np.linalg.norm(d))
            speed = min(self.cruise[i], math.sqrt(2 * 2.0 * dist))
            vd[i] = d / max(dist, 1e-9) * speed
            if t < self.recover_until[i]:
                vd[i] = self.v[i] * 0.4
        for ev in self.events:
            if ev.done:
                continue
            if ev.kind == "collision":
                for j, i in enumerate(ev.members):
                    d = ev.target - self.p[i]
                    rem = ev.t_contact - t
                    if rem > 0.15:
                        vd[i] = d / rem
                    else:
                        vd[i] = _unit(d) * ev.speeds[j]
            elif ev.kind == "boards":
                i = ev.members[0]
                vd[i] = _unit(ev.target - self.p[i]) * ev.speeds[0]
                avoid_boards[i] = False
            elif ev.kind == "battle":
                a, b = ev.members
                close = np.linalg.norm(self.p[a] - self.p[b]) < 1.6
                for i in ev.members:
                    goal = ev.target + (self.rng.normal(0, 0.5, 2) if close else 0.0)
                    d = goal - self.p[i]
                    dist = float(np.linalg.norm(d))
                    vd[i] = d / max(dist, 1e-9) * min(ev.speeds[0], math.sqrt(2 * 2.5 * dist) + 0.6 * close)
                    avoid_boards[i] = False
                    self.battle_crouch[i] = 0.15 if close else 0.0
            elif ev.kind == "crossing":
                a, b = ev.members
                for j, i in enumerate((a, b)):
                    goal = ev.target[j]
                    side = np.array([-(goal - self.p[i])[1], (goal - self.p[i])[0]])
                    goal = self._inside(goal + _unit(side) * 0.9, 2.5)
                    d = goal - self.p[i]
                    dist = float(np.linalg.norm(d))
                    vd[i] = d / max(dist, 1e-9) * min(ev.speeds[j], math.sqrt(2 * 2.0 * dist))
                    if dist < 1.0:
                        ev.t_end = min(ev.t_end, t)
        # goalies: in front of their crease, following the play across
        gx = self.rink.goal_line_x_m - 1.2
        for k, sx in ((ns, -1.0), (ns + 1, 1.0)):
            goal = np.array([sx * gx, float(np.clip(0.25 * self.play[1], -1.2, 1.2))])
            vd[k] = _clip_norm((goal - self.p[k])[None] * 2.0, 2.0)[0]
        hl = self.rink.half_length_m
        for j in range(self.cfg.n_referees):
            k = ns + 2 + j
            goal = np.array([float(np.clip(self.play[0] + self.ref_off[j], -hl + 7, hl - 7)), self.ref_lanes[j]])
            d = goal - self.p[k]
            dist = float(np.linalg.norm(d))
            vd[k] = d / max(dist, 1e-9) * min(6.0, 1.2 * dist)
        return vd, avoid_boards

    def _accel(self, t: float, frame: int) -> FloatArray:
        vd, avoid = self._desired_velocity(t)
        a = (vd - self.v) / 0.45
        # separation between bodies not scripted to meet
        scripted_pairs = {
            tuple(sorted(ev.members)) for ev in self.events if not ev.done and ev.kind in ("collision", "battle")
        }
        diff = self.p[:, None, :] - self.p[None, :, :]
        dist = np.linalg.norm(diff, axis=2) + np.eye(self.n) * 1e6
        u = diff / dist[:, :, None]
        closing = np.einsum("ijk,ijk->ij", self.v[None, :, :] - self.v[:, None, :], u)  # >0: j nears i
        gap = np.maximum(dist - self.radius[:, None] - self.radius[None, :] - 0.3, 0.05)
        rep = np.clip((2.5 - dist) / 2.5, 0, None) * 5.0
        rep += np.where((closing > 0) & (dist < 6.0), np.minimum(closing**2 / (2 * gap), 6.0), 0.0) * 0.5
        for i, j in scripted_pairs:
            rep[i, j] = rep[j, i] = 0.0
        a += np.sum(rep[:, :, None] * u, axis=1)
        # boards: brake the outward component early enough
        dist_b = self.rink.distance_to_boards(self.p)
        n_out = self.rink.boards_normal(self.p)
        vn = np.sum(self.v * n_out, axis=1)
        room = np.maximum(dist_b - self.radius - 0.6, 0.05)
        need = np.where(vn > 0, vn**2 / (2 * room), 0.0)
        push = np.where(dist_b < 2.0, (2.0 - dist_b) * 1.5, 0.0)
        brake = np.where(avoid, np.minimum(need, 2 * A_MAX_MPS2) + push, 0.0)
        a -= n_out * brake[:, None]
        a = _clip_norm(a, self.amax)
        # speed cap
        v_next = self.v + a * self.h
        over = np.linalg.norm(v_next, axis=1) > self.vmax
        if over.any():
            capped = _clip_norm(v_next[over], self.vmax[over])
            a[over] = (capped - self.v[over]) / self.h
        for i, last, acc in self.impulse:
            if frame <= last:
                a[i] += acc
        self._boards(a, frame, t)
        return a

    def _boards(self, a: FloatArray, frame: int, t: float) -> None:
        """The boards as a stiff wall: a body that would come closer than its radius during this
        frame interval, moving outward, bounces (restitution 0.15) within the interval. A new
        contact faster than MIN_IMPACT_CLOSING_MPS is recorded at this frame with this frame's
        (pre-impact) velocity."""
        h = self.h
        dist_b = self.rink.distance_to_boards(self.p)
        n_out = self.rink.boards_normal(self.p)
        vn = np.sum(self.v * n_out, axis=1)
        vn_next = np.sum((self.v + a * h) * n_out, axis=1)
        reach = dist_b - np.maximum(vn, 0.0) * h - np.maximum(vn_next, 0.0) * h
        for i in range(self.n):
            if dist_b[i] > self.radius[i] + 0.25:
                self.board_contact.discard(i)
            if reach[i] > self.radius[i] or vn_next[i] <= 0:
                continue
            a[i] -= n_out[i] * (vn_next[i] + 0.15 * max(vn[i], 0.0)) / h
            if i in self.board_contact or vn[i] <= MIN_IMPACT_CLOSING_MPS:
                continue
            self.board_contact.add(i)
            scripted = any(not ev.done and ev.kind == "boards" and ev.members == (i,) for ev in self.events)
            q = self.p[i] + n_out[i] * dist_b[i]
            self.impacts.append(Impact(frame, i, -1, "player-boards", float(vn[i]), float(q[0]), float(q[1]), scripted))
            for ev in self.events:
                if not ev.done and ev.kind == "boards" and ev.members == (i,):
                    self._end_event(ev, t)

    def _contacts(self, frame: int, t: float) -> None:
        n_imp = max(1, round(IMPACT_S * self.cfg.fps))
        for i in range(self.n):
            for j in range(i + 1, self.n):
                d_vec = self.p[j] - self.p[i]
                d = float(np.linalg.norm(d_vec))
                lim = self.radius[i] + self.radius[j]
                key = (i, j)
                if d > lim + 0.25:
                    self.pair_contact.discard(key)
                    continue
                if d > lim or key in self.pair_contact:
                    continue
                u = d_vec / max(d, 1e-9)
                closing = float(np.dot(self.v[i] - self.v[j], u))
                if closing <= MIN_IMPACT_CLOSING_MPS:
                    continue
                self.pair_contact.add(key)
                scripted = any(
                    not ev.done and ev.kind in ("collision", "battle") and set(ev.members) == {i, j}
                    for ev in self.events
                )
                mid = (self.p[i] * self.radius[j] + self.p[j] * self.radius[i]) / lim
                self.impacts.append(Impact(frame, i, j, "player-player", closing, float(mid[0]), float(mid[1]), scripted))
                e = 0.2
                mi, mj = self.mass[i], self.mass[j]
                dv_i = -(1 + e) * closing * mj / (mi + mj) * u
                dv_j = (1 + e) * closing * mi / (mi + mj) * u
                self.impulse.append((i, frame + n_imp - 1, dv_i / (n_imp * self.h)))
                self.impulse.append((j, frame + n_imp - 1, dv_j / (n_imp * self.h)))
                for ev in self.events:
                    if not ev.done and ev.kind == "collision" and set(ev.members) == {i, j}:
                        self._end_event(ev, t)

    def _update_play(self, t: float) -> None:
        if t >= self.t_waypoint:
            self.waypoint = self._random_inner_point(6.0)
            self.t_waypoint = t + self.rng.uniform(2.0, 4.5)
        w = 0.9
        acc = w * w * (self.waypoint - self.play) - 2 * w * self.play_v
        self.play_v = _clip_norm((self.play_v + acc * self.h)[None], 7.0)[0]
        self.play = self.play + self.play_v * self.h
        for i in range(self.cfg.n_skaters):
            if t >= self.t_offsets[i]:
                self.offsets[i] = self.rng.uniform([-14, -9], [14, 9])
                self.t_offsets[i] = t + self.rng.uniform(2.0, 5.0)
                if self.rng.random() < 0.2:
                    self.cruise[i] = self.rng.uniform(7.0, self.vmax[i])
                else:
                    self.cruise[i] = self.rng.uniform(3.0, 7.0)

    def run(self) -> Motion:
        f, n = self.cfg.n_frames, self.n
        xy = np.empty((f, n, 2))
        vel = np.empty((f, n, 2))
        focus = np.empty((f, 2))
        extra = np.zeros((f, n))
        for k in range(f):
            t = k * self.h
            xy[k], vel[k] = self.p, self.v
            sk = self.p[: self.cfg.n_skaters]
            focus[k] = 0.5 * self.play + 0.5 * sk.mean(axis=0)
            extra[k] = self.battle_crouch
            self._contacts(k, t)
            for ev in self.events:
                if not ev.done and t >= ev.t_end:
                    self._end_event(ev, t)
            if t >= self.next_event_t:
                self._start_event(t)
                self.next_event_t = t + self.rng.uniform(1.8, 3.2)
            a = self._accel(t, k)
            self.impulse = [imp for imp in self.impulse if imp[1] > k]
            self.p = self.p + self.v * self.h + 0.5 * a * self.h**2
            self.v = self.v + a * self.h
            self._update_play(t)
        face = np.zeros((f, n, 2))
        face[:, :, 0] = -np.sign(xy[:, :, 0] + 1e-9)  # slow people face centre ice
        heading, phase, amp, crouch = _posture(vel, self.height, self.role, self.cfg.fps, self.rng, extra, face)
        return Motion(
            fps=self.cfg.fps,
            object_id=np.arange(n, dtype=np.int32),
            role=self.role,
            team=self.team,
            height_m=self.height,
            radius_m=self.radius,
            xy_m=xy,
            v_mps=vel,
            heading_rad=heading,
            stride_phase=phase,
            stride_amp=amp,
            crouch=crouch,
            focus_xy_m=focus,
            impacts=tuple(self.impacts),
        )


# --- study3 -------------------------------------------------------------------------------

STUDY3_DIRECTIONS: dict[str, tuple[float, float]] = {
    "lateral": (1.0, 0.0),
    "towards_camera": (0.0, -1.0),
    "diagonal_1": (math.sqrt(0.5), -math.sqrt(0.5)),
    "diagonal_2": (-math.sqrt(0.5), -math.sqrt(0.5)),
}


def study3_region_centre(rink: RinkTemplate, region: str) -> tuple[float, float]:
    """Rink metres of a study-3 region: A/B the near end-zone faceoff circles (left/right),
    C centre ice halfway to the near boards, D centre ice halfway to the far boards."""
    hw = rink.half_width_m
    centres = {
        "A": (-rink.end_spot_x_m, -rink.spot_offset_y_m),
        "B": (rink.end_spot_x_m, -rink.spot_offset_y_m),
        "C": (0.0, -hw / 2),
        "D": (0.0, hw / 2),
    }
    return centres[region]


def _study3(cfg: ClipConfig, rng: np.random.Generator) -> Motion:
    assert cfg.region is not None and cfg.movement is not None
    h = 1.0 / cfg.fps
    f = cfg.n_frames
    speed = float(rng.uniform(4.0, 6.0))
    acc = 3.0
    direction = np.array(STUDY3_DIRECTIONS[cfg.movement])
    win = cfg.window_frames
    n_cruise = max(win + round(0.4 * cfg.fps), round(0.8 * cfg.fps))
    # accelerations, constant per frame interval: ramp up, cruise, ramp down
    ramp: list[float] = []
    s = 0.0
    while s < speed - 1e-12:
        step = min(acc * h, speed - s)
        ramp.append(step / h)
        s += step
    accs = np.array(ramp + [0.0] * n_cruise + [-x for x in reversed(ramp)])
    n_a = len(ramp)
    j_mid = n_a + n_cruise // 2
    k_mid = f // 2
    # virtual frame j of the profile ↔ clip frame k = j - j_mid + k_mid
    j = np.arange(f) - k_mid + j_mid
    sp = np.concatenate([[0.0], np.cumsum(accs * h)])  # speed at profile frames 0..J
    dist = np.concatenate([[0.0], np.cumsum(sp[:-1] * h + 0.5 * accs * h * h)])
    jj = np.clip(j, 0, len(accs))
    s_k, d_k = sp[jj], dist[jj]
    centre = np.array(study3_region_centre(cfg.rink, cfg.region))
    start = centre - direction * dist[j_mid]
    xy = start[None, :] + d_k[:, None] * direction[None, :]
    # keep the whole path (before and after the window) clear of the boards
    r = 0.3
    ends = np.array([start, start + direction * dist[-1]])
    shift = 0.0
    for _ in range(200):
        if (cfg.rink.distance_to_boards(ends + direction * shift) >= r + 0.7).all():
            break
        d_end = cfg.rink.distance_to_boards(ends + direction * shift)
        shift += -0.1 if d_end[1] < d_end[0] else 0.1
    xy = xy + direction * shift
    vel = s_k[:, None] * direction[None, :]
    height = np.array([float(rng.uniform(1.4, 1.8))])
    role, team = ("player",), ("light",)
    xy3, v3 = xy[:, None, :], vel[:, None, :]
    face = np.broadcast_to(direction, (f, 1, 2)).copy()
    heading, phase, amp, crouch = _posture(v3, height, role, cfg.fps, rng, None, face)
    w0 = k_mid - win // 2
    info = {
        "region": cfg.region,
        "movement": cfg.movement,
        "speed_mps": speed,
        "region_centre_m": [float(centre[0]), float(centre[1])],
        "path_shift_m": float(shift),
        "direction": [float(direction[0]), float(direction[1])],
        "window_start_frame": int(w0),
        "window_frames": int(win),
        "skater_object_id": 0,
    }
    return Motion(
        fps=cfg.fps,
        object_id=np.zeros(1, dtype=np.int32),
        role=role,
        team=team,
        height_m=height,
        radius_m=0.2 + 0.06 * height,
        xy_m=xy3,
        v_mps=v3,
        heading_rad=heading,
        stride_phase=phase,
        stride_amp=amp,
        crouch=crouch,
        focus_xy_m=xy.copy(),
        impacts=(),
        info=info,
    )


def simulate(cfg: ClipConfig, rng: np.random.Generator) -> Motion:
    """Trajectories for ``cfg.scenario`` (deterministic given ``rng``'s state)."""
    if cfg.scenario == "study3":
        return _study3(cfg, rng)
    return _GameSim(cfg, rng).run()
