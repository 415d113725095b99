"""Contact frames (player–player collisions, player–boards hits) found from the tracks
themselves, as velocity-jump variances for the Kalman/RTS smoother (round 14, issue 6;
docs/benchmarks/velocity.md "Round 14").

The constant-velocity smoother spreads a collision's abrupt velocity change over about half a
second on both sides. A generic velocity-step detector (``VelocityConfig.step_window``) also
fires at turns and occlusion wiggles; a collision is more specific: two tracks whose rink
positions come within about a metre of each other while approaching, or a track reaching the
boards while moving towards them. :func:`contact_events` finds those frames from a first
smoothing pass (positions and velocities), :func:`contact_jump_variance` turns them into the
per-row extra velocity variance that :func:`tasks.velocity.core.estimate_tracks` takes as
``v_jump_var``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.spatial import cKDTree

from tasks.rink import NHL, RinkTemplate
from tasks.velocity.errors import VelocityArgumentError as InvalidArgumentError

FloatArray = npt.NDArray[np.float64]
EVENT_COLUMNS: tuple[str, ...] = ("track_id", "frame", "other", "kind", "distance_m", "closing_mps")
#: team labels that are not a team (referees, unknown): ``teams='opposite'`` lets them pair with anyone
_NO_TEAM = ("", "none", "unknown", "nan")


def _runs(frames: npt.NDArray[np.int64], max_gap: int) -> npt.NDArray[np.bool_]:
    """(N,) whether each of the sorted ``frames`` starts a new run (a gap of more than
    ``max_gap`` missing frames since the previous one)."""
    start = np.ones(len(frames), dtype=bool)
    if len(frames) > 1:
        start[1:] = np.diff(frames) - 1 > max_gap
    return start


def contact_events(
    table: pd.DataFrame,
    *,
    dist_m: float = 1.0,
    closing_mps: float = 0.5,
    teams: str = "any",
    boards_m: float | None = None,
    rink: RinkTemplate | None = None,
    merge_gap: int = 3,
) -> pd.DataFrame:
    """Contact events of a smoothed tracks table.

    Args:
        table: columns frame, track_id, x_m, y_m, vx_mps, vy_mps (+ team for
            ``teams='opposite'``); NaN rows are ignored.
        dist_m: two tracks are in contact while their positions are at most this far apart.
        closing_mps: … and an event needs them approaching at least this fast at the run's
            first frame: ``(v_a − v_b) · (p_b − p_a) / |p_b − p_a|``. Boards: the velocity
            along the boards' outward normal.
        teams: ``any`` (every pair) or ``opposite`` (not two tracks of the same team; tracks
            without a team label pair with anyone).
        boards_m: None (no boards events) or the distance to the boards (m) within which a track
            moving towards them is in contact (``rink``: the boards' geometry, default NHL).
        merge_gap: close frames of one pair (or one track at the boards) separated by at most
            this many other frames belong to one contact.

    Returns:
        DataFrame with :data:`EVENT_COLUMNS`, one row per track and contact (a pair contact
        gives one row for each of its two tracks; ``other`` the other track's id, or None at
        the boards, ``kind`` ``player`` / ``boards``); ``frame`` is the first frame of the
        contact's run. Sorted by track_id, frame.
    """
    if not dist_m > 0:
        raise InvalidArgumentError("dist_m", dist_m, "> 0")
    if not closing_mps >= 0:
        raise InvalidArgumentError("closing_mps", closing_mps, "≥ 0")
    if teams not in ("any", "opposite"):
        raise InvalidArgumentError("teams", teams, "any, opposite")
    if boards_m is not None and not boards_m > 0:
        raise InvalidArgumentError("boards_m", boards_m, "None or > 0")
    if merge_gap < 0:
        raise InvalidArgumentError("merge_gap", merge_gap, "≥ 0")
    cols = ["frame", "track_id", "x_m", "y_m", "vx_mps", "vy_mps"]
    missing = [c for c in cols if c not in table.columns]
    if missing:
        raise InvalidArgumentError("contact table columns", missing, ", ".join(cols))
    ok = np.isfinite(table[["x_m", "y_m", "vx_mps", "vy_mps"]].to_numpy(dtype=float)).all(axis=1)
    t = table.loc[ok].reset_index(drop=True)
    events: list[dict[str, Any]] = []
    if len(t) == 0:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in EVENT_COLUMNS})
    f = t["frame"].to_numpy(dtype=np.int64)
    p = t[["x_m", "y_m"]].to_numpy(dtype=float)
    v = t[["vx_mps", "vy_mps"]].to_numpy(dtype=float)
    tid = t["track_id"].to_numpy()
    # pairs within dist_m on the same frame: frames spaced far apart in a third coordinate
    gap = 10.0 * dist_m + 1.0
    pts = np.column_stack([(f - f.min()) * gap, p])
    pairs = cKDTree(pts).query_pairs(dist_m, output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        keep = tid[i] != tid[j]
        if teams == "opposite" and "team" in t.columns:
            team = t["team"].astype(str).str.lower().to_numpy()
            no_i, no_j = np.isin(team[i], _NO_TEAM), np.isin(team[j], _NO_TEAM)
            keep &= (team[i] != team[j]) | no_i | no_j
        i, j = i[keep], j[keep]
        # order each pair by track id so one pair's frames group together
        swap = np.array([str(a) > str(b) for a, b in zip(tid[i], tid[j], strict=True)], dtype=bool)
        i, j = np.where(swap, j, i), np.where(swap, i, j)
        d = p[j] - p[i]
        dist = np.hypot(d[:, 0], d[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            closing = np.einsum("ni,ni->n", v[i] - v[j], d) / dist
        closing = np.nan_to_num(closing)
        pf = pd.DataFrame({"a": tid[i], "b": tid[j], "frame": f[i], "dist": dist, "closing": closing})
        pf["a_s"], pf["b_s"] = pf["a"].astype(str), pf["b"].astype(str)
        pf = pf.sort_values(["a_s", "b_s", "frame"], kind="stable").reset_index(drop=True)
        new_pair = (pf["a_s"] != pf["a_s"].shift()) | (pf["b_s"] != pf["b_s"].shift())
        starts = new_pair.to_numpy() | _runs(pf["frame"].to_numpy(dtype=np.int64), merge_gap)
        for r in pf.loc[starts & (pf["closing"].to_numpy() >= closing_mps)].itertuples(index=False):
            for me, other in ((r.a, r.b), (r.b, r.a)):
                events.append({"track_id": me, "frame": int(r.frame), "other": other, "kind": "player",
                               "distance_m": float(r.dist), "closing_mps": float(r.closing)})
    if boards_m is not None:
        rk = rink or NHL
        db = rk.distance_to_boards(p)
        near = np.flatnonzero(db <= boards_m)
        if len(near):
            vn = np.einsum("ni,ni->n", v[near], rk.boards_normal(p[near]))
            bf = pd.DataFrame({"track": tid[near], "frame": f[near], "dist": db[near], "closing": vn})
            bf["t_s"] = bf["track"].astype(str)
            bf = bf.sort_values(["t_s", "frame"], kind="stable").reset_index(drop=True)
            new_t = (bf["t_s"] != bf["t_s"].shift()).to_numpy()
            starts = new_t | _runs(bf["frame"].to_numpy(dtype=np.int64), merge_gap)
            for r in bf.loc[starts & (bf["closing"].to_numpy() >= closing_mps)].itertuples(index=False):
                events.append({"track_id": r.track, "frame": int(r.frame), "other": None, "kind": "boards",
                               "distance_m": float(r.dist), "closing_mps": float(r.closing)})
    out = pd.DataFrame(events, columns=list(EVENT_COLUMNS))
    if len(out):
        out = out.sort_values(["track_id", "frame"], kind="stable").reset_index(drop=True)
    return out


def contact_jump_variance(
    frames: Sequence[npt.ArrayLike],
    track_ids: Sequence[Any],
    events: pd.DataFrame,
    v_sd_mps: float,
    spread: int = 2,
) -> list[FloatArray | None]:
    """Per track, the (T,) extra velocity variance (m²/s² per axis) for ``estimate_tracks``'
    ``v_jump_var``: each event of ``events`` (columns track_id, frame) lets the velocity change
    by ``v_sd_mps`` (1 σ per axis), the variance spread evenly over the steps into the frames
    ``frame − spread … frame + spread`` (those of the track's rows that fall there). None for a
    track without events."""
    if not v_sd_mps > 0:
        raise InvalidArgumentError("v_sd_mps", v_sd_mps, "> 0")
    if spread < 0:
        raise InvalidArgumentError("spread", spread, "≥ 0")
    by_track: dict[Any, list[int]] = {}
    for tr, fr in zip(events["track_id"].tolist(), events["frame"].tolist(), strict=True):
        by_track.setdefault(tr, []).append(int(fr))
    share = v_sd_mps**2 / (2 * spread + 1)
    out: list[FloatArray | None] = []
    for fr_in, tr in zip(frames, track_ids, strict=True):
        ev = by_track.get(tr)
        if not ev:
            out.append(None)
            continue
        fr = np.asarray(fr_in, dtype=np.int64)
        jv = np.zeros(len(fr))
        for e in ev:
            jv[(fr >= e - spread) & (fr <= e + spread)] += share
        out.append(jv)
    return out


def front_cover(
    frames: npt.ArrayLike, track_ids: npt.ArrayLike, boxes: npt.ArrayLike, chunk_frames: int = 2000,
) -> FloatArray:
    """(N,) the largest fraction of each box's lower half covered by the box of another track on
    the same frame whose bottom edge is not above this one's (a player in front, nearer the
    camera): an occlusion proxy for the contact point (round 14). 0 where no such box overlaps
    or the box is not finite.

    Args:
        frames: (N,) frame of each row; track_ids: (N,) track of each row; boxes: (N, 4)
            x1, y1, x2, y2 in pixels. ``chunk_frames`` bounds the memory of the per-frame pairing.
    """
    f = np.asarray(frames, dtype=np.int64).reshape(-1)
    tid = pd.factorize(pd.Series(np.asarray(track_ids)))[0]
    b = np.asarray(boxes, dtype=float).reshape(-1, 4)
    if not (len(f) == len(tid) == len(b)):
        raise InvalidArgumentError("front_cover lengths", (len(f), len(tid), len(b)), "equal")
    out = np.zeros(len(f))
    ok = np.flatnonzero(np.isfinite(b).all(axis=1) & (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1]))
    if len(ok) == 0:
        return out
    order = ok[np.argsort(f[ok], kind="stable")]
    fs = f[order]
    lo = fs.min()
    for c0 in range(int(lo), int(fs.max()) + 1, chunk_frames):
        sel = order[(fs >= c0) & (fs < c0 + chunk_frames)]
        if len(sel) < 2:
            continue
        t = pd.DataFrame({"frame": f[sel], "row": sel})
        j = t.merge(t, on="frame", suffixes=("", "_o"))
        i, o = j["row"].to_numpy(), j["row_o"].to_numpy()
        keep = tid[i] != tid[o]
        i, o = i[keep], o[keep]
        if len(i) == 0:
            continue
        bi, bo = b[i], b[o]
        ymid = (bi[:, 1] + bi[:, 3]) / 2.0
        iw = np.clip(np.minimum(bi[:, 2], bo[:, 2]) - np.maximum(bi[:, 0], bo[:, 0]), 0.0, None)
        ih = np.clip(np.minimum(bi[:, 3], bo[:, 3]) - np.maximum(ymid, bo[:, 1]), 0.0, None)
        half = (bi[:, 2] - bi[:, 0]) * (bi[:, 3] - bi[:, 1]) / 2.0
        cover = np.where(bo[:, 3] >= bi[:, 3], iw * ih / half, 0.0)
        np.maximum.at(out, i, np.clip(cover, 0.0, 1.0))
    return out
