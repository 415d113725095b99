"""Offline identity stitching: link track fragments of one game into ``player_id`` across
occlusions and exits, by one global assignment (Hungarian) over fragment ends × starts.

A link *a → b* (b starts after a ends) is allowed when both share team and role, their mean
appearances are close, and the gap is physically plausible on the ice: the straight-line
distance from a's last to b's first rink position, less a position-noise allowance, must be
coverable at ≤ ``max_speed_mps`` in the gap's time. Without rink positions at either end only
short gaps are linked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.errors import InvalidArgumentError
from tasks.tracking.errors import RosterError
from tasks.tracking.matching import INFEASIBLE, linear_assignment

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StitchConfig:
    """Stitching parameters.

    Attributes:
        max_speed_mps: fastest plausible skating speed across a gap.
        position_slack_m: allowance for foot-point error at both ends.
        max_gap_s: longest gap bridged.
        max_gap_no_rink_s: longest gap bridged when an end has no rink position.
        max_appearance: largest cosine distance of mean features for a link.
        speed_weight / gap_weight: cost weights of required speed (share of max) and gap (share
            of max_gap_s) added to the appearance distance.
        end_frames: rows averaged for a fragment's end / start position.
    """

    max_speed_mps: float = 9.0
    position_slack_m: float = 1.5
    max_gap_s: float = 8.0
    max_gap_no_rink_s: float = 1.0
    max_appearance: float = 0.25
    speed_weight: float = 0.5
    gap_weight: float = 0.3
    end_frames: int = 5

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_gap_s", "max_appearance"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidArgumentError(name, v, "a finite number > 0")
        for name in ("position_slack_m", "max_gap_no_rink_s", "speed_weight", "gap_weight"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0")
        if not (isinstance(self.end_frames, int) and self.end_frames >= 1):
            raise InvalidArgumentError("end_frames", self.end_frames, "an integer ≥ 1")


def fragment_summary(tracks: pd.DataFrame, features: dict[int, FloatArray], end_frames: int) -> pd.DataFrame:
    """One row per track_id: start/end frame, start/end rink position, team, role, feature."""
    rows = []
    for tid, g in tracks.sort_values("frame").groupby("track_id", sort=True):
        head, tail = g.head(end_frames), g.tail(end_frames)
        rows.append({
            "track_id": int(tid),
            "start": int(g["frame"].iloc[0]), "end": int(g["frame"].iloc[-1]),
            "sx": float(np.nanmedian(head["x_m"])) if head["x_m"].notna().any() else np.nan,
            "sy": float(np.nanmedian(head["y_m"])) if head["y_m"].notna().any() else np.nan,
            "ex": float(np.nanmedian(tail["x_m"])) if tail["x_m"].notna().any() else np.nan,
            "ey": float(np.nanmedian(tail["y_m"])) if tail["y_m"].notna().any() else np.nan,
            "team": str(g["team"].iloc[0]), "role": str(g["role"].iloc[0]),
        })
    frag = pd.DataFrame(rows, columns=["track_id", "start", "end", "sx", "sy", "ex", "ey", "team", "role"])
    frag["feature"] = [features.get(int(t)) for t in frag["track_id"]]
    return frag


def link_cost(frag: pd.DataFrame, fps: float, config: StitchConfig) -> FloatArray:
    """(K, K) cost of linking fragment i's end to fragment j's start (INFEASIBLE if not allowed)."""
    K = len(frag)
    if K == 0:
        return np.zeros((0, 0))
    start = frag["start"].to_numpy(float)
    end = frag["end"].to_numpy(float)
    team = frag["team"].to_numpy(str)
    role = frag["role"].to_numpy(str)
    E = frag[["ex", "ey"]].to_numpy(float)
    S = frag[["sx", "sy"]].to_numpy(float)
    has_f = np.array([f is not None for f in frag["feature"]])
    D = len(next(f for f in frag["feature"] if f is not None)) if has_f.any() else 1
    Fm = np.stack([f if f is not None else np.zeros(D) for f in frag["feature"]])
    gap_s = (start[None, :] - end[:, None]) / fps
    app = np.clip(1.0 - Fm @ Fm.T, 0.0, 2.0)
    allowed = ((gap_s > 0) & (gap_s <= config.max_gap_s) & (team[:, None] == team[None, :])
               & (role[:, None] == role[None, :]) & has_f[:, None] & has_f[None, :]
               & (app <= config.max_appearance))
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.maximum(0.0, np.linalg.norm(S[None, :, :] - E[:, None, :], axis=2) - config.position_slack_m)
        speed = dist / gap_s
    on_ice = np.isfinite(E).all(axis=1)[:, None] & np.isfinite(S).all(axis=1)[None, :]
    speed = np.where(on_ice, speed, 0.5 * config.max_speed_mps)
    allowed &= np.where(on_ice, speed <= config.max_speed_mps, gap_s <= config.max_gap_no_rink_s)
    cost = (app + config.speed_weight * speed / config.max_speed_mps
            + config.gap_weight * gap_s / config.max_gap_s)
    return np.where(allowed, cost, INFEASIBLE)


def stitch_fragments(tracks: pd.DataFrame, features: dict[int, FloatArray], fps: float,
                     config: StitchConfig | None = None) -> dict[int, int]:
    """Map every track_id to a game-level player_id (1, 2, … in order of first appearance).

    Args:
        tracks: rows frame, track_id, x_m, y_m, team, role (one team/role per track).
        features: track_id → (D,) L2-normalised mean appearance.
    """
    config = config or StitchConfig()
    if tracks.empty:
        return {}
    frag = fragment_summary(tracks, features, config.end_frames)
    cost = link_cost(frag, fps, config)
    matches, _, _ = linear_assignment(cost, INFEASIBLE / 2)
    nxt = {int(frag["track_id"].iloc[i]): int(frag["track_id"].iloc[j]) for i, j in matches}
    has_prev = set(nxt.values())
    order = frag.sort_values("start")["track_id"].tolist()
    player: dict[int, int] = {}
    pid = 0
    for tid in order:
        if tid in has_prev:
            continue
        pid += 1
        cur: int | None = tid
        while cur is not None:
            player[cur] = pid
            cur = nxt.get(cur)
    return player


ROSTER_COLUMNS = ("player_id", "name", "team", "number")


def load_roster(path: str | Path) -> pd.DataFrame:
    """Read a roster CSV with columns player_id,name,team,number (one row per player)."""
    p = Path(path)
    if not p.is_file():
        raise RosterError(f"roster {p}: file not found")
    df = pd.read_csv(p, dtype={"name": str, "team": str})
    missing = [c for c in ROSTER_COLUMNS if c not in df.columns]
    if missing:
        raise RosterError(f"roster {p}: expected columns {list(ROSTER_COLUMNS)}, missing {missing}")
    if df["player_id"].duplicated().any():
        dup = sorted(df.loc[df["player_id"].duplicated(), "player_id"].tolist())
        raise RosterError(f"roster {p}: player_id must be unique, repeated {dup}")
    bad = sorted(set(df["team"]) - {"light", "dark", "none"})
    if bad:
        raise RosterError(f"roster {p}: team must be light/dark/none, got {bad}")
    return df[list(ROSTER_COLUMNS)]


def apply_roster(tracks: pd.DataFrame, roster: pd.DataFrame) -> pd.DataFrame:
    """Add ``name`` and ``number`` by player_id; a roster team contradicting a track's team raises."""
    merged = tracks.merge(roster.rename(columns={"team": "roster_team"}), on="player_id", how="left")
    clash = merged["roster_team"].notna() & (merged["roster_team"] != merged["team"])
    if clash.any():
        row = merged[clash].iloc[0]
        raise RosterError(f"roster: player_id {row['player_id']} is team {row['roster_team']!r} in the "
                          f"roster but {row['team']!r} in the tracks")
    return merged.drop(columns=["roster_team"])
