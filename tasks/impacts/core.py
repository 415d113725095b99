"""Contacts → pre-impact velocities → closing velocity (docs/CONTRACTS.md §5, DESIGN §3).

* Pre-impact velocity of a player: least-squares line through its rink positions over the
  ``pre_window_frames`` frames ending at contact (``fit``, default; uses no frame after
  contact, unlike the smoothed velocity table) or the published two-point window difference
  (``difference``).
* Closing velocity: ``(v_a − v_b) · n`` with ``n`` the unit vector from a to b at contact
  (positive when approaching); for the boards, ``v · n_boards`` with the outward normal of
  the nearest boards (positive when moving into them). Relative speed ``|v_a − v_b|``
  (``|v|`` for the boards).
* Candidates: two players (opposing teams by default) whose smoothed positions come within
  ``contact_distance_m`` while closing at ≥ ``min_closing_mps``; a player within
  ``boards_distance_m`` of the boards moving into them at ≥ ``min_closing_mps``. A run of
  such frames (gaps ≤ ``merge_gap_frames``) is one contact, at the run's frame of smallest
  distance (the last approaching moment, close to the physical contact); the pre-impact
  window ends at the run's first frame (``pre_end_frame``), before any contact deceleration.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.special import ndtr

from tasks.errors import VelocityError
from tasks.impacts.events import BOUNDARY_CONTACTS, load_impact_events, match_events
from tasks.rink import NHL, RinkTemplate
from tasks.velocity.bands import bands_of
from tasks.velocity.core import estimate_noise_m
from tasks.velocity.errors import VelocityArgumentError

FloatArray = npt.NDArray[np.float64]
_Z95 = 1.959963984540054

IMPACT_COLUMNS: tuple[str, ...] = (
    "game_id", "impact_id", "frame", "t_s", "source", "kind", "track_a", "track_b",
    "player_a", "player_b", "team_a", "team_b", "x_m", "y_m", "distance_m",
    "pre_end_frame", "closing_velocity_mps", "closing_velocity_ci95_mps", "relative_speed_mps", "band",
    "confidence", "pre_window_frames", "upstream_event_id", "contact_type", "head_location",
    "direction",
)
PLAYER_IMPACT_COLUMNS: tuple[str, ...] = (
    "game_id", "impact_id", "frame", "t_s", "side", "track_id", "player_id", "team", "role",
    "x_m", "y_m", "vx_mps", "vy_mps", "speed_mps", "speed_ci95_mps", "band", "window_frames",
    "n_frames_used", "kind", "source",
)


@dataclass(frozen=True)
class ImpactConfig:
    """Parameters of impact measurement and candidate search (see the module docstring)."""

    pre_window_frames: int = 10
    pre_method: str = "fit"
    contact_distance_m: float = 0.9
    boards_distance_m: float = 0.6
    min_closing_mps: float = 1.0
    opposing_only: bool = True
    roles: tuple[str, ...] = ("player", "goalie")
    merge_gap_frames: int = 5
    max_match_px: float = 40.0
    player_candidates: bool = True
    boards_candidates: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.pre_window_frames, int) or self.pre_window_frames < 2:
            raise VelocityArgumentError("pre_window_frames", self.pre_window_frames, "an integer ≥ 2")
        if self.pre_method not in ("fit", "difference"):
            raise VelocityArgumentError("pre_method", self.pre_method, "fit, difference")
        for name in ("contact_distance_m", "boards_distance_m", "max_match_px"):
            if not getattr(self, name) > 0:
                raise VelocityArgumentError(name, getattr(self, name), "> 0")
        if not self.min_closing_mps >= 0:
            raise VelocityArgumentError("min_closing_mps", self.min_closing_mps, "≥ 0")
        if self.merge_gap_frames < 0:
            raise VelocityArgumentError("merge_gap_frames", self.merge_gap_frames, "≥ 0")


@dataclass(frozen=True)
class PreImpact:
    """One player's motion over the window ending at contact.

    Attributes:
        xy_m: (2,) position at contact (from the fit).
        v_mps: (2,) velocity.
        v_cov: (2, 2) velocity covariance.
        n_frames: positions used.
    """

    xy_m: FloatArray
    v_mps: FloatArray
    v_cov: FloatArray
    n_frames: int


def pre_impact_velocity(
    frames: npt.ArrayLike,
    xy_m: npt.ArrayLike,
    contact_frame: int,
    fps: float,
    window_frames: int = 10,
    method: str = "fit",
    sigma_m: float | None = None,
    track_id: Any = None,
) -> PreImpact:
    """Velocity over ``[contact − window, contact]`` from one track's positions (T,), (T, 2).

    ``fit``: least-squares line (needs ≥ max(3, window/2 + 1) finite positions);
    ``difference``: ``(p[c] − p[c − window]) / (window / fps)`` (both ends needed).
    ``sigma_m`` is the position noise (default: estimated from the track).
    """
    f = np.asarray(frames, dtype=np.int64)
    p = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    sel = (f >= contact_frame - window_frames) & (f <= contact_frame) & np.isfinite(p).all(axis=1)
    fs, ps = f[sel], p[sel]
    if sigma_m is None:
        ok = np.isfinite(p).all(axis=1)
        sigma_m = estimate_noise_m(f[ok], p[ok])
    var = sigma_m**2
    label = f"track {track_id}: " if track_id is not None else ""
    if method == "difference":
        have = set(fs.tolist())
        if contact_frame not in have or contact_frame - window_frames not in have:
            raise VelocityError(
                f"{label}pre-impact window difference needs positions at frames "
                f"{contact_frame - window_frames} and {contact_frame}; have {len(fs)} in the window"
            )
        dt = window_frames / fps
        v = (ps[fs == contact_frame][0] - ps[fs == contact_frame - window_frames][0]) / dt
        return PreImpact(ps[fs == contact_frame][0], v, 2 * var / dt**2 * np.eye(2), 2)
    need = max(3, window_frames // 2 + 1)
    if len(fs) < need:
        raise VelocityError(
            f"{label}pre-impact fit over frames {contact_frame - window_frames}–{contact_frame} "
            f"needs ≥ {need} finite positions, found {len(fs)}"
        )
    t = (fs - contact_frame) / fps
    A = np.stack([np.ones_like(t), t], axis=1)
    coef, *_ = np.linalg.lstsq(A, ps, rcond=None)
    tc = t - t.mean()
    var_b = var / float((tc**2).sum())
    return PreImpact(coef[0], coef[1], var_b * np.eye(2), len(fs))


def _runs(frames: npt.NDArray[np.int64], dist: FloatArray, max_gap: int) -> list[tuple[int, int]]:
    """For each run of sorted frames (gaps ≤ max_gap): (first frame, frame of smallest distance)."""
    if len(frames) == 0:
        return []
    edges = [0, *(np.flatnonzero(np.diff(frames) > max_gap + 1) + 1).tolist(), len(frames)]
    return [(int(frames[a]), int(frames[a + int(np.argmin(dist[a:b]))])) for a, b in itertools.pairwise(edges)]


def player_contact_candidates(
    velocities: pd.DataFrame, meta: pd.DataFrame, cfg: ImpactConfig, chunk_frames: int = 2000
) -> list[tuple[int, int, Any, Any]]:
    """(contact frame, first frame, track_a, track_b) of player–player contacts from the
    smoothed velocity table: a run of frames within ``contact_distance_m`` while closing; the
    contact is the run's closest frame, the first frame ends the pre-impact window.

    ``meta`` maps track_id → team, role (one row per track).
    """
    v = velocities.merge(meta[["track_id", "team", "role"]], on="track_id", how="left")
    v = v[v["role"].isin(cfg.roles) & np.isfinite(v["vx_mps"]) & np.isfinite(v["x_m"])]
    cols = ["frame", "track_id", "team", "x_m", "y_m", "vx_mps", "vy_mps"]
    v = v[cols]
    hits: list[pd.DataFrame] = []
    if len(v) == 0:
        return []
    f0, f1 = int(v["frame"].min()), int(v["frame"].max())
    for start in range(f0, f1 + 1, chunk_frames):
        part = v[(v["frame"] >= start) & (v["frame"] < start + chunk_frames)]
        pairs = part.merge(part, on="frame", suffixes=("_a", "_b"))
        pairs = pairs[pairs["track_id_a"] < pairs["track_id_b"]]
        if cfg.opposing_only:
            pairs = pairs[(pairs["team_a"] != pairs["team_b"]) & pairs["team_a"].isin(["light", "dark"])
                          & pairs["team_b"].isin(["light", "dark"])]
        dx = pairs["x_m_b"].to_numpy() - pairs["x_m_a"].to_numpy()
        dy = pairs["y_m_b"].to_numpy() - pairs["y_m_a"].to_numpy()
        d = np.hypot(dx, dy)
        with np.errstate(invalid="ignore", divide="ignore"):
            closing = ((pairs["vx_mps_a"].to_numpy() - pairs["vx_mps_b"].to_numpy()) * dx
                       + (pairs["vy_mps_a"].to_numpy() - pairs["vy_mps_b"].to_numpy()) * dy) / d
        keep = (d <= cfg.contact_distance_m) & (closing >= cfg.min_closing_mps)
        hit = pairs.loc[keep, ["frame", "track_id_a", "track_id_b"]].copy()
        hit["dist"] = d[keep]
        hits.append(hit)
    allhits = pd.concat(hits, ignore_index=True).sort_values(["track_id_a", "track_id_b", "frame"])
    out: list[tuple[int, int, Any, Any]] = []
    for (a, b), g in allhits.groupby(["track_id_a", "track_id_b"], sort=True):
        for first, f in _runs(g["frame"].to_numpy(dtype=np.int64), g["dist"].to_numpy(dtype=float), cfg.merge_gap_frames):
            out.append((f, first, a, b))
    return sorted(out, key=lambda r: (r[0], str(r[2]), str(r[3])))


def boards_contact_candidates(
    velocities: pd.DataFrame, meta: pd.DataFrame, rink: RinkTemplate, cfg: ImpactConfig
) -> list[tuple[int, int, Any]]:
    """(contact frame, first frame, track) of players reaching the boards moving into them."""
    v = velocities.merge(meta[["track_id", "role"]], on="track_id", how="left")
    v = v[v["role"].isin(cfg.roles) & np.isfinite(v["vx_mps"]) & np.isfinite(v["x_m"])]
    if len(v) == 0:
        return []
    xy = v[["x_m", "y_m"]].to_numpy(dtype=float)
    d = rink.distance_to_boards(xy)
    n = rink.boards_normal(xy)
    into = v["vx_mps"].to_numpy() * n[:, 0] + v["vy_mps"].to_numpy() * n[:, 1]
    keep = (d <= cfg.boards_distance_m) & (into >= cfg.min_closing_mps)
    hits = v.loc[keep, ["frame", "track_id"]].copy()
    hits["dist"] = d[keep]
    out: list[tuple[int, int, Any]] = []
    for tid, g in hits.sort_values(["track_id", "frame"]).groupby("track_id", sort=True):
        for first, f in _runs(g["frame"].to_numpy(dtype=np.int64), g["dist"].to_numpy(dtype=float), cfg.merge_gap_frames):
            out.append((f, first, tid))
    return sorted(out, key=lambda r: (r[0], str(r[2])))


def _track_meta(tracks: pd.DataFrame) -> pd.DataFrame:
    cols = [c for c in ("player_id", "team", "role") if c in tracks.columns]
    meta = tracks.groupby("track_id", sort=False)[cols].agg(
        lambda s: s.mode().iloc[0] if s.notna().any() else pd.NA
    ).reset_index() if cols else pd.DataFrame({"track_id": tracks["track_id"].unique()})
    for c, default in (("player_id", pd.NA), ("team", "none"), ("role", "player")):
        if c not in meta.columns:
            meta[c] = default
    return meta


def find_impacts(
    tracks: pd.DataFrame,
    velocities: pd.DataFrame,
    fps: float,
    rink: RinkTemplate = NHL,
    upstream_events: pd.DataFrame | str | None = None,
    *,
    game_id: str | None = None,
    candidates: bool = True,
    config: ImpactConfig | None = None,
    **params: Any,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Impacts of one game: upstream events and/or built-in contact candidates.

    Args:
        tracks: tracks table (frame, track_id, team, role, player_id, x_m, y_m, boxes, score).
        velocities: output of :func:`tasks.velocity.estimate_velocities` for those tracks.
        fps: frames per second (``t_s = frame / fps``).
        rink: template for the boards' distance and normal.
        upstream_events: a path or table per docs/IMPACT_EVENTS.md, or None.
        game_id: stamped on the outputs and used to pick this game's upstream events.
        candidates: also search the tracks for contacts.
        config / params: :class:`ImpactConfig` (``params`` override its fields).

    Returns:
        ``(impacts_df, player_impacts_df)`` with :data:`IMPACT_COLUMNS` and
        :data:`PLAYER_IMPACT_COLUMNS`.
    """
    cfg = config or ImpactConfig(**params)
    if config is not None and params:
        cfg = ImpactConfig(**{**config.__dict__, **params})
    if not fps > 0:
        raise VelocityArgumentError("fps", fps, "> 0")
    for name, df, need in (
        ("tracks", tracks, ("frame", "track_id", "x_m", "y_m")),
        ("velocities", velocities, ("frame", "track_id", "x_m", "y_m", "vx_mps", "vy_mps")),
    ):
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise VelocityError(f"find_impacts {name}: missing column(s) {missing}; got {list(df.columns)}")
    gid = "" if game_id is None else str(game_id)
    meta = _track_meta(tracks)
    meta_by = meta.set_index("track_id")
    per_track = {
        tid: (g["frame"].to_numpy(dtype=np.int64), g[["x_m", "y_m"]].to_numpy(dtype=float),
              g["score"].to_numpy(dtype=float) if "score" in g.columns else np.ones(len(g)))
        for tid, g in tracks.sort_values("frame").groupby("track_id", sort=False)
    }
    sigma = {
        tid: estimate_noise_m(f[np.isfinite(p).all(axis=1)], p[np.isfinite(p).all(axis=1)])
        for tid, (f, p, _) in per_track.items()
    }

    specs: list[dict[str, Any]] = []
    if upstream_events is not None:
        ev = upstream_events if isinstance(upstream_events, pd.DataFrame) and "track_a" in upstream_events.columns \
            else match_events(load_impact_events(upstream_events), tracks, fps, game_id, cfg.max_match_px)
        for _, r in ev.iterrows():
            ct = r["contact_type"]
            kind = r["kind"]
            if pd.isna(kind):
                if pd.notna(r["track_b"]):
                    kind = "player-player"
                elif pd.notna(ct) and ct in BOUNDARY_CONTACTS:
                    kind = "player-boards"
                elif pd.notna(ct) and ct == "ice":
                    kind = "player-ice"
                else:
                    kind = "player-other"
            match = 1.0
            for side in ("a", "b"):
                d = r[f"match_px_{side}"]
                if np.isfinite(d):
                    match *= 1.0 - 0.5 * d / cfg.max_match_px
            specs.append({
                "frame": int(r["frame"]), "a": r["track_a"], "b": None if pd.isna(r["track_b"]) else r["track_b"],
                "kind": kind, "source": "upstream", "event_id": r["event_id"], "match": match,
                "contact_type": ct, "head_location": r["head_location"], "direction": r["direction"],
            })
    if candidates:
        if cfg.player_candidates:
            for f, first, a, b in player_contact_candidates(velocities, meta, cfg):
                specs.append({"frame": f, "pre_end": first, "a": a, "b": b, "kind": "player-player",
                              "source": "candidate"})
        if cfg.boards_candidates:
            for f, first, a in boards_contact_candidates(velocities, meta, rink, cfg):
                specs.append({"frame": f, "pre_end": first, "a": a, "b": None, "kind": "player-boards",
                              "source": "candidate"})

    impacts: list[dict[str, Any]] = []
    players: list[dict[str, Any]] = []
    W = cfg.pre_window_frames
    for s in specs:
        f = s["frame"]
        f_end = s.get("pre_end", f)
        sides = [("a", s["a"])] + ([("b", s["b"])] if s["b"] is not None else [])
        pre: dict[str, PreImpact] = {}
        for side, tid in sides:
            fr, xy, _ = per_track[tid]
            p = pre_impact_velocity(fr, xy, f_end, fps, W, cfg.pre_method, sigma[tid], track_id=tid)
            # positions at contact: the pre-contact motion carried forward to the contact frame
            pre[side] = PreImpact(p.xy_m + p.v_mps * (f - f_end) / fps, p.v_mps, p.v_cov, p.n_frames)
        coverage = float(np.mean([pre[k].n_frames for k in pre])) / (W + 1 if cfg.pre_method == "fit" else 2)
        score = float(np.mean([
            np.nanmean(per_track[t][2][(per_track[t][0] >= f - W) & (per_track[t][0] <= f)]) for _, t in sides
        ]))
        pa = pre["a"]
        closing = rel = dist = var_c = math.nan
        if s["b"] is not None:
            pb = pre["b"]
            d = pb.xy_m - pa.xy_m
            dist = float(np.hypot(*d))
            n = d / max(dist, 1e-9)
            dv = pa.v_mps - pb.v_mps
            closing = float(dv @ n)
            rel = float(np.hypot(*dv))
            var_c = float(n @ (pa.v_cov + pb.v_cov) @ n)
            where = (pa.xy_m + pb.xy_m) / 2
        else:
            where = pa.xy_m
            dist = float(rink.distance_to_boards(where[None])[0])
            if s["kind"] == "player-boards":
                nb = rink.boards_normal(where[None])[0]
                closing = float(pa.v_mps @ nb)
                var_c = float(nb @ pa.v_cov @ nb)
            rel = float(np.hypot(*pa.v_mps))
        sd_c = math.sqrt(var_c) if math.isfinite(var_c) else math.nan
        conf = min(1.0, coverage) * (score if math.isfinite(score) else 1.0)
        if s["source"] == "candidate":
            conf *= float(ndtr(closing / max(sd_c, 1e-9))) if math.isfinite(closing) else 0.0
        else:
            conf *= s["match"]
        tb = s["b"]
        iid = f"{gid}:{s['source']}:{f}:{s['a']}:{'' if tb is None else tb}"
        ma, mb = meta_by.loc[s["a"]], (meta_by.loc[tb] if tb is not None else None)
        impacts.append({
            "game_id": gid, "impact_id": iid, "frame": f, "t_s": f / fps, "source": s["source"],
            "kind": s["kind"], "track_a": s["a"], "track_b": tb,
            "player_a": ma["player_id"], "player_b": None if mb is None else mb["player_id"],
            "team_a": ma["team"], "team_b": None if mb is None else mb["team"],
            "x_m": float(where[0]), "y_m": float(where[1]), "distance_m": dist,
            "pre_end_frame": f_end,
            "closing_velocity_mps": closing, "closing_velocity_ci95_mps": _Z95 * sd_c,
            "relative_speed_mps": rel, "confidence": conf, "pre_window_frames": W,
            "upstream_event_id": s.get("event_id"), "contact_type": s.get("contact_type"),
            "head_location": s.get("head_location"), "direction": s.get("direction"),
        })
        for side, tid in sides:
            p = pre[side]
            m = meta_by.loc[tid]
            sp = float(np.hypot(*p.v_mps))
            u = p.v_mps / max(sp, 1e-9)
            sd = math.sqrt(float(u @ p.v_cov @ u)) if sp > 1e-9 else math.sqrt(float(np.trace(p.v_cov)) / 2)
            players.append({
                "game_id": gid, "impact_id": iid, "frame": f, "t_s": f / fps, "side": side,
                "track_id": tid, "player_id": m["player_id"], "team": m["team"], "role": m["role"],
                "x_m": float(p.xy_m[0]), "y_m": float(p.xy_m[1]),
                "vx_mps": float(p.v_mps[0]), "vy_mps": float(p.v_mps[1]), "speed_mps": sp,
                "speed_ci95_mps": _Z95 * sd, "window_frames": W, "n_frames_used": p.n_frames,
                "kind": s["kind"], "source": s["source"],
            })
    imp = pd.DataFrame(impacts, columns=[c for c in IMPACT_COLUMNS if c != "band"])
    imp["band"] = bands_of(np.clip(imp["closing_velocity_mps"].to_numpy(dtype=float), 0, None)).astype(str)
    pim = pd.DataFrame(players, columns=[c for c in PLAYER_IMPACT_COLUMNS if c != "band"])
    pim["band"] = bands_of(pim["speed_mps"].to_numpy(dtype=float)).astype(str)
    for df in (imp, pim):
        df["frame"] = df["frame"].astype(np.int64)
    for c in ("track_a", "track_b"):
        imp[c] = pd.array(imp[c].tolist(), dtype="Int64") if len(imp) else pd.array([], dtype="Int64")
    imp = imp.sort_values(["frame", "impact_id"]).reset_index(drop=True)
    pim = pim.sort_values(["frame", "impact_id", "side"]).reset_index(drop=True)
    return imp[list(IMPACT_COLUMNS)], pim[list(PLAYER_IMPACT_COLUMNS)]
