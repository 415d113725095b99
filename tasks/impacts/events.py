"""Upstream impact events (docs/IMPACT_EVENTS.md): reading, validation, matching to tracks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tasks.errors import ManifestError, VelocityError
from tasks.velocity.errors import UnmatchedEventError

CONTACT_TYPES: tuple[str, ...] = (
    "shoulder", "elbow", "glove", "stick", "head", "knee", "hip", "body",
    "boards", "glass", "ice", "puck", "other",
)
HEAD_LOCATIONS: tuple[str, ...] = ("front", "front_boss", "side", "rear_boss", "rear")
DIRECTIONS: tuple[str, ...] = ("below", "centre", "above")
#: contact types that hit the rink's boundary (closing velocity = normal component)
BOUNDARY_CONTACTS: frozenset[str] = frozenset({"boards", "glass"})
EVENT_KINDS: tuple[str, ...] = ("player-player", "player-boards", "player-ice", "player-other")

_POINT_COLS = ("player_a_u_px", "player_a_v_px", "player_b_u_px", "player_b_v_px")
_TRACK_COLS = ("player_a_track_id", "player_b_track_id")
_TEXT_COLS = ("kind", "contact_type", "head_location", "direction")
EVENT_COLUMNS: tuple[str, ...] = (
    "event_id", "game_id", "frame", "t_s", *_TRACK_COLS, *_POINT_COLS, *_TEXT_COLS,
)


class ImpactEventsError(ManifestError, VelocityError):
    """An upstream impact events file or table is malformed."""


def _read_any(source: str | Path | pd.DataFrame) -> tuple[pd.DataFrame, str]:
    if isinstance(source, pd.DataFrame):
        return source.copy(), "events table"
    path = Path(source)
    if not path.exists():
        raise ImpactEventsError(f"impact events file {path} does not exist")
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            return pd.read_csv(path), str(path)
        if suffix == ".parquet":
            return pd.read_parquet(path), str(path)
        if suffix == ".json":
            data: Any = json.loads(path.read_text())
            if isinstance(data, dict) and "events" in data:
                data = data["events"]
            if not isinstance(data, list):
                raise ImpactEventsError(
                    f"{path}: expected a list of event objects or {{'events': [...]}}, got {type(data).__name__}"
                )
            return pd.DataFrame.from_records(data), str(path)
    except (ValueError, OSError) as exc:
        if isinstance(exc, ImpactEventsError):
            raise
        raise ImpactEventsError(f"{path}: cannot be read as {suffix[1:]} ({exc})") from exc
    raise ImpactEventsError(f"{path}: unsupported events format '{suffix}'; use .csv, .json or .parquet")


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def load_impact_events(source: str | Path | pd.DataFrame) -> pd.DataFrame:
    """Read and validate upstream events (CSV, JSON or Parquet; see docs/IMPACT_EVENTS.md).

    Returns a table with exactly :data:`EVENT_COLUMNS` (missing optional columns filled with
    NA): ``frame`` nullable Int64, track ids nullable Int64, points float, text columns
    nullable strings. Raises :class:`ImpactEventsError` naming the row and column.
    """
    df, where = _read_any(source)
    if "game_id" not in df.columns:
        raise ImpactEventsError(f"{where}: missing required column 'game_id'; got {list(df.columns)}")
    if "frame" not in df.columns and "t_s" not in df.columns:
        raise ImpactEventsError(f"{where}: needs a 'frame' or a 't_s' column; got {list(df.columns)}")
    has_a_track = "player_a_track_id" in df.columns
    has_a_point = "player_a_u_px" in df.columns and "player_a_v_px" in df.columns
    if not (has_a_track or has_a_point):
        raise ImpactEventsError(
            f"{where}: needs player_a_track_id or player_a_u_px + player_a_v_px; got {list(df.columns)}"
        )
    out = pd.DataFrame(index=range(len(df)))
    out["event_id"] = (
        df["event_id"].astype(str).to_numpy() if "event_id" in df.columns
        else [f"row{i}" for i in range(len(df))]
    )
    out["game_id"] = df["game_id"].astype(str).to_numpy()
    for c in ("frame", *_TRACK_COLS):
        vals = pd.to_numeric(df[c], errors="coerce") if c in df.columns else pd.Series(np.nan, index=df.index)
        raw = df[c] if c in df.columns else vals
        bad = raw.notna().to_numpy() & (vals.isna().to_numpy() | (vals.fillna(0) % 1 != 0).to_numpy())
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ImpactEventsError(
                f"{where}: row {i} (event {out['event_id'][i]}): {c} must be an integer, got {_plain(raw.iloc[i])!r}"
            )
        out[c] = pd.array(vals.to_numpy(), dtype="Float64").astype("Int64")
    ts = pd.to_numeric(df["t_s"], errors="coerce") if "t_s" in df.columns else pd.Series(np.nan, index=df.index)
    out["t_s"] = ts.to_numpy(dtype=float)
    for c in _POINT_COLS:
        out[c] = pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float) if c in df.columns else np.nan
    for c in _TEXT_COLS:
        col = df[c] if c in df.columns else pd.Series([None] * len(df))
        out[c] = pd.array([None if pd.isna(v) else str(v).strip() for v in col], dtype="string")
    vocab = {
        "kind": EVENT_KINDS, "contact_type": CONTACT_TYPES,
        "head_location": HEAD_LOCATIONS, "direction": DIRECTIONS,
    }
    for i in range(len(out)):
        eid = out["event_id"][i]
        if pd.isna(out["frame"][i]) and not np.isfinite(out["t_s"][i]):
            raise ImpactEventsError(f"{where}: row {i} (event {eid}): neither frame nor t_s is given")
        if pd.notna(out["frame"][i]) and out["frame"][i] < 0:
            raise ImpactEventsError(f"{where}: row {i} (event {eid}): frame must be ≥ 0, got {out['frame'][i]}")
        for side in ("a", "b"):
            has_t = pd.notna(out[f"player_{side}_track_id"][i])
            pu, pv = out[f"player_{side}_u_px"][i], out[f"player_{side}_v_px"][i]
            if np.isfinite(pu) != np.isfinite(pv):
                raise ImpactEventsError(
                    f"{where}: row {i} (event {eid}): player_{side} needs both u_px and v_px, got ({pu}, {pv})"
                )
            if side == "a" and not has_t and not np.isfinite(pu):
                raise ImpactEventsError(
                    f"{where}: row {i} (event {eid}): player_a needs a track id or an image point (u, v)"
                )
        for c, allowed in vocab.items():
            v = out[c][i]
            if pd.notna(v) and v not in allowed:
                raise ImpactEventsError(
                    f"{where}: row {i} (event {eid}): {c}={v!r} is not one of {', '.join(allowed)}"
                )
    if out["event_id"].duplicated().any():
        dup = out["event_id"][out["event_id"].duplicated()].iloc[0]
        raise ImpactEventsError(f"{where}: event_id {dup!r} appears more than once")
    return out[list(EVENT_COLUMNS)]


def _point_box_distance(u: float, v: float, boxes: np.ndarray) -> np.ndarray:
    """Pixel distance from (u, v) to each box (M, 4); 0 inside."""
    du = np.maximum.reduce([boxes[:, 0] - u, np.zeros(len(boxes)), u - boxes[:, 2]])
    dv = np.maximum.reduce([boxes[:, 1] - v, np.zeros(len(boxes)), v - boxes[:, 3]])
    return np.asarray(np.hypot(du, dv))


def match_events(
    events: pd.DataFrame,
    tracks: pd.DataFrame,
    fps: float,
    game_id: str | None = None,
    max_match_px: float = 40.0,
    on_unmatched: str = "raise",
    frame_tolerance: int = 10,
) -> pd.DataFrame:
    """Resolve each event's frame and players to track ids.

    Events of other games are dropped when ``game_id`` is given; without it, the events must
    all belong to one game. ``frame`` comes from ``t_s · fps`` (rounded) where missing. An
    image point is matched to the track box containing it or nearest to it (≤ ``max_match_px``;
    among containing boxes the one whose centre is nearest wins).

    A player given by track id must have a box within ``frame_tolerance`` frames before the
    event frame (at contact the player is often hidden behind the other one). For the same
    reason, an image point that no box of the event frame is near (≤ ``max_match_px``) is
    matched, as a fallback, to the *carried* boxes of the tracks that have no box at the event
    frame but one within ``frame_tolerance`` frames before it: each such track's last box moved
    to the event frame by its box's mean motion over its last (up to 5) rows. Matches made this
    way are listed in ``result.attrs['carried']``; a point that a box of the event frame is near
    is always matched to that box, as without the fallback.

    Returns the events with ``frame`` filled and ``track_a`` / ``track_b`` (Int64, NA for a
    one-player event) and ``match_px_a`` / ``match_px_b`` (pixel distance, 0 for track ids).
    Raises :class:`UnmatchedEventError` naming the event row, game and frame, or with
    ``on_unmatched='drop'`` leaves such events out (listed in ``result.attrs['unmatched']``).
    """
    ev = events.reset_index(drop=True)
    if game_id is not None:
        ev = ev[ev["game_id"] == str(game_id)].reset_index(drop=True)
    elif ev["game_id"].nunique() > 1:
        raise ImpactEventsError(
            f"events cover several games {sorted(ev['game_id'].unique())[:5]}; pass game_id to pick one"
        )
    frames = ev["frame"].astype("Float64").to_numpy(dtype=float, na_value=np.nan)
    frames = np.where(np.isfinite(frames), frames, np.round(ev["t_s"].to_numpy(dtype=float) * fps))
    ev["frame"] = frames.astype(np.int64)
    by_frame = {int(f): g for f, g in tracks.groupby("frame")}
    known_tracks = set(tracks["track_id"].tolist())
    track_frames = {tid: g["frame"].to_numpy(dtype=np.int64) for tid, g in tracks.groupby("track_id")}
    track_boxes = {tid: g.sort_values("frame") for tid, g in tracks.groupby("track_id")}
    carried: list[str] = []
    track_out: dict[str, list[Any]] = {"a": [], "b": []}
    dist_out: dict[str, list[float]] = {"a": [], "b": []}
    keep: list[int] = []
    unmatched: list[str] = []
    for i, row in ev.iterrows():
        try:
            a_b = _match_row(row, int(i), by_frame, known_tracks, track_frames, max_match_px, frame_tolerance,
                             track_boxes, carried)
        except UnmatchedEventError as exc:
            if on_unmatched == "raise":
                raise
            unmatched.append(str(exc))
            continue
        keep.append(int(i))
        for side, (tid, d) in zip(("a", "b"), a_b, strict=True):
            track_out[side].append(tid)
            dist_out[side].append(d)
    ev = ev.iloc[keep].reset_index(drop=True)
    ev["track_a"] = pd.array(track_out["a"], dtype="Int64")
    ev["track_b"] = pd.array(track_out["b"], dtype="Int64")
    ev["match_px_a"] = dist_out["a"]
    ev["match_px_b"] = dist_out["b"]
    ev.attrs["unmatched"] = unmatched
    ev.attrs["carried"] = carried
    return ev


def carried_boxes(
    track_boxes: dict[Any, pd.DataFrame], frame: int, frame_tolerance: int, exclude: set[Any] | None = None,
    motion_rows: int = 5,
) -> tuple[list[Any], np.ndarray, np.ndarray]:
    """(track ids, (M, 4) boxes, (M,) ages in frames) of the tracks with no box at ``frame`` but
    one within ``frame_tolerance`` frames before it: the last box moved to ``frame`` by the mean
    per-frame motion of the box over the track's last ``motion_rows`` rows (no motion from a
    single row). Tracks in ``exclude`` are skipped."""
    tids: list[Any] = []
    boxes: list[np.ndarray] = []
    ages: list[int] = []
    for tid, g in track_boxes.items():
        if exclude and tid in exclude:
            continue
        fr = g["frame"].to_numpy(dtype=np.int64)
        if (fr == frame).any():
            continue
        before = np.flatnonzero((fr < frame) & (fr >= frame - frame_tolerance))
        if len(before) == 0:
            continue
        last = before[-motion_rows:]
        xy = g[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float)[last]
        if not np.isfinite(xy).all():
            keep = np.isfinite(xy).all(axis=1)
            xy, last = xy[keep], last[keep]
            if len(last) == 0:
                continue
        age = int(frame - fr[last[-1]])
        box = xy[-1].copy()
        if len(last) >= 2 and fr[last[-1]] > fr[last[0]]:
            box += (xy[-1] - xy[0]) / float(fr[last[-1]] - fr[last[0]]) * age
        tids.append(tid)
        boxes.append(box)
        ages.append(age)
    return tids, (np.array(boxes, dtype=float).reshape(-1, 4)), np.array(ages, dtype=np.int64)


def _match_row(
    row: pd.Series,
    i: int,
    by_frame: dict[int, pd.DataFrame],
    known_tracks: set[Any],
    track_frames: dict[Any, np.ndarray],
    max_match_px: float,
    frame_tolerance: int,
    track_boxes: dict[Any, pd.DataFrame] | None = None,
    carried: list[str] | None = None,
) -> list[tuple[Any, float]]:
    """[(track, match px) for a, b] of one event row (``track_boxes``: per-track rows sorted by
    frame, for the carried-box fallback; ``carried`` collects its messages)."""
    out: list[tuple[Any, float]] = []
    f = int(row["frame"])
    where = f"event row {i} (event {row['event_id']}, game {row['game_id']}, frame {f})"
    g = by_frame.get(f)
    for side in ("a", "b"):
        tid = row[f"player_{side}_track_id"]
        u, v = row[f"player_{side}_u_px"], row[f"player_{side}_v_px"]
        if pd.notna(tid):
            if tid not in known_tracks:
                raise UnmatchedEventError(f"{where}: player_{side} track {tid} does not exist in the tracks")
            tf = track_frames[tid]
            if not ((tf >= f - frame_tolerance) & (tf <= f)).any():
                raise UnmatchedEventError(
                    f"{where}: player_{side} track {tid} has no box at this frame or in the "
                    f"{frame_tolerance} frames before (it covers frames {int(tf.min())}–{int(tf.max())})"
                )
            out.append((tid, 0.0))
        elif np.isfinite(u):
            other = out[0][0] if side == "b" and pd.notna(out[0][0]) else None
            gs = g if g is not None else None
            if gs is not None and other is not None:
                gs = gs[gs["track_id"] != other]  # player b is not player a
            best: tuple[Any, float] | None = None
            nearest = np.inf
            if gs is not None and len(gs):
                boxes = gs[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float)
                d = _point_box_distance(u, v, boxes)
                centre = np.hypot((boxes[:, 0] + boxes[:, 2]) / 2 - u, (boxes[:, 1] + boxes[:, 3]) / 2 - v)
                k = int(np.lexsort((centre, d))[0])
                nearest = float(d[k])
                if d[k] <= max_match_px:
                    best = (gs["track_id"].iloc[k], float(d[k]))
            if best is None and track_boxes is not None and frame_tolerance > 0:
                # fallback: the player is hidden at the event frame; tracks seen just before it
                tids, cboxes, ages = carried_boxes(track_boxes, f, frame_tolerance,
                                                   exclude={other} if other is not None else None)
                if len(tids):
                    d = _point_box_distance(u, v, cboxes)
                    centre = np.hypot((cboxes[:, 0] + cboxes[:, 2]) / 2 - u, (cboxes[:, 1] + cboxes[:, 3]) / 2 - v)
                    k = int(np.lexsort((centre, d))[0])
                    if d[k] <= max_match_px:
                        best = (tids[k], float(d[k]))
                        if carried is not None:
                            carried.append(f"{where}: player_{side} point ({u:.0f}, {v:.0f}) px matched to track "
                                           f"{tids[k]}'s box carried {int(ages[k])} frame(s) forward ({d[k]:.0f} px)")
                    else:
                        nearest = min(nearest, float(d[k]))
            if best is None:
                if not np.isfinite(nearest):
                    what = "no other track box" if other is not None and g is not None and len(g) else "no track boxes"
                    raise UnmatchedEventError(
                        f"{where}: player_{side} point ({u:.0f}, {v:.0f}) px: {what} at this frame "
                        f"or in the {frame_tolerance} frames before")
                raise UnmatchedEventError(
                    f"{where}: player_{side} point ({u:.0f}, {v:.0f}) px matches no track box: "
                    f"nearest is {nearest:.0f} px away (max_match_px={max_match_px:g})"
                )
            out.append(best)
        else:
            out.append((pd.NA, np.nan))
    a, b = out[0][0], out[1][0]
    if pd.notna(b) and a == b:
        raise UnmatchedEventError(f"{where}: player_a and player_b both resolve to track {a}")
    return out
