"""``track_game``: a whole game's detections → the tracks table (docs/CONTRACTS.md §4).

Online tracking with :class:`RinkTracker`, then offline steps that need the whole game:
tentative stretches of confirmed tracks are kept (a track's first ``n_init`` frames), roles and
teams are voted per track (colour clustering when the detector gives no team), fragments are
stitched into ``player_id``, and foot points are projected to rink metres.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.detection.types import Detections
from tasks.synth.camera import apply_homography
from tasks.tracking.errors import TrackingInputError
from tasks.tracking.stitching import StitchConfig, apply_roster, load_roster, stitch_fragments
from tasks.tracking.teams import cluster_teams, vote_roles_and_teams
from tasks.tracking.tracker import RinkTracker, TrackerConfig

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
COLUMNS = ["frame", "track_id", "player_id", "team", "role", "x1", "y1", "x2", "y2", "score",
           "foot_u_px", "foot_v_px", "x_m", "y_m"]


def track_game(detections: Sequence[Detections], features: Sequence[npt.NDArray[np.float32] | None] | None,
               H: npt.ArrayLike | None, fps: float, config: TrackerConfig | None = None,
               stitch: StitchConfig | None | bool = True, roster: str | Path | pd.DataFrame | None = None,
               ) -> pd.DataFrame:
    """Track one game.

    Args:
        detections: per frame (F,) the frame's person boxes.
        features: per frame (N_f, D) appearance rows, or None (no appearance).
        H: (F, 3, 3) image→rink homographies, NaN where a frame has none; None: none at all.
        fps: frame rate.
        config: tracker parameters (default :class:`TrackerConfig`).
        stitch: True / a :class:`StitchConfig` to link fragments into ``player_id``; False to
            give every track its own ``player_id``.
        roster: optional CSV path or frame (player_id,name,team,number) adding name, number.

    Returns:
        the tracks table (columns :data:`COLUMNS`, plus ``name``/``number`` with a roster);
        ``df.attrs["counters"]`` says what the tracker did with bad input.
    """
    F = len(detections)
    if features is not None and len(features) != F:
        raise TrackingInputError("features", f"{F} per-frame arrays (one per detections frame)", len(features))
    if H is None:
        Hs = np.full((F, 3, 3), np.nan)
    else:
        Hs = np.asarray(H, dtype=float)
        if Hs.shape != (F, 3, 3):
            raise TrackingInputError("H", f"shape ({F}, 3, 3)", Hs.shape)
    tracker = RinkTracker(fps, config)
    cols: dict[str, list[npt.NDArray]] = {k: [] for k in ("frame", "track_id", "det", "xyxy", "score", "role", "team")}
    feat_rows: list[npt.NDArray[np.float64]] = []
    confirmed: set[int] = set()
    for f in range(F):
        det = detections[f]
        fe = features[f] if features is not None else None
        Hf = Hs[f] if np.isfinite(Hs[f]).all() else None
        ids = tracker.update(det, fe, Hf)
        confirmed.update(ids[ids >= 0].tolist())
        all_ids = tracker.last_assignment
        sel = np.flatnonzero(all_ids >= 0)
        if len(sel) == 0:
            continue
        cols["frame"].append(np.full(len(sel), f))
        cols["track_id"].append(all_ids[sel])
        cols["xyxy"].append(det.xyxy[sel].astype(float))
        cols["score"].append(det.score[sel].astype(float))
        cols["role"].append(det.role[sel])
        cols["team"].append(det.team[sel])
        if fe is not None:
            feat_rows.append(np.asarray(fe, dtype=float)[sel])
    counters = dict(tracker.counters)
    if not cols["frame"]:
        out = pd.DataFrame({c: pd.Series(dtype=float) for c in COLUMNS})
        out.attrs["counters"] = counters
        return out

    xyxy = np.concatenate(cols["xyxy"])
    df = pd.DataFrame({
        "frame": np.concatenate(cols["frame"]).astype(np.int64),
        "track_id": np.concatenate(cols["track_id"]).astype(np.int64),
        "x1": xyxy[:, 0], "y1": xyxy[:, 1], "x2": xyxy[:, 2], "y2": xyxy[:, 3],
        "score": np.concatenate(cols["score"]),
        "_role": np.concatenate(cols["role"]), "_team": np.concatenate(cols["team"]),
    })
    feats = np.concatenate(feat_rows) if feat_rows and len(feat_rows) == len(cols["frame"]) else None
    keep = df["track_id"].isin(confirmed).to_numpy()
    df = df[keep].reset_index(drop=True)
    feats = feats[keep] if feats is not None else None

    # roles and teams per track
    votes = vote_roles_and_teams(df["track_id"], df["_role"], df["_team"])
    track_feat = _mean_features(df["track_id"].to_numpy(), feats)
    need = votes.index[(votes["team"] == "unknown") & (votes["role"] != "referee")]
    if len(need) and track_feat:
        have = [t for t in need if t in track_feat]
        labels = cluster_teams(np.stack([track_feat[t] for t in have])) if have else []
        votes.loc[have, "team"] = labels
        counters["tracks_team_from_colour"] = len(have)
    df["role"] = df["track_id"].map(votes["role"])
    df["team"] = df["track_id"].map(votes["team"])
    df = df.drop(columns=["_role", "_team"])

    # foot point and rink position
    df["foot_u_px"] = (df["x1"] + df["x2"]) / 2
    df["foot_v_px"] = df["y2"]
    df["x_m"] = np.nan
    df["y_m"] = np.nan
    for f, idx in df.groupby("frame").indices.items():
        Hf = Hs[int(f)]
        if np.isfinite(Hf).all():
            xy = apply_homography(Hf, df.loc[idx, ["foot_u_px", "foot_v_px"]].to_numpy())
            df.loc[idx, "x_m"] = xy[:, 0]
            df.loc[idx, "y_m"] = xy[:, 1]

    # identity across the game
    if stitch is False:
        df["player_id"] = df["track_id"]
    else:
        sc = stitch if isinstance(stitch, StitchConfig) else StitchConfig()
        mapping = stitch_fragments(df, track_feat, fps, sc)
        df["player_id"] = df["track_id"].map(mapping).astype(np.int64)
        counters["fragments"] = int(df["track_id"].nunique())
        counters["players"] = int(df["player_id"].nunique())
    df = df[COLUMNS].sort_values(["frame", "track_id"]).reset_index(drop=True)
    if roster is not None:
        df = apply_roster(df, roster if isinstance(roster, pd.DataFrame) else load_roster(roster))
    df.attrs["counters"] = counters
    log.info("track_game: %d frames, %d tracks, counters %s", F, df["track_id"].nunique(), counters)
    return df


def _mean_features(track_ids: npt.NDArray[np.int64], feats: FloatArray | None) -> dict[int, FloatArray]:
    """track_id → L2-normalised mean of its finite feature rows."""
    if feats is None:
        return {}
    out: dict[int, FloatArray] = {}
    ok = np.isfinite(feats).all(axis=1)
    for tid in np.unique(track_ids):
        rows = feats[(track_ids == tid) & ok]
        if len(rows):
            m = rows.mean(axis=0)
            out[int(tid)] = m / max(float(np.linalg.norm(m)), 1e-12)
    return out
