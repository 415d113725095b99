"""Team and role of each track: majority vote of the detector's classes over the track's life,
with colour clustering within the game when the detector gives no team."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.cluster.vq import kmeans2

from tasks.tracking.appearance import torso_brightness


def vote_roles_and_teams(track_ids: npt.ArrayLike, roles: npt.ArrayLike, teams: npt.ArrayLike) -> pd.DataFrame:
    """Majority role and team per track from per-row labels (N,) each.

    Referees always get team ``none``; a player/goalie track whose rows carry no team
    (``none``/``unknown`` only) gets team ``unknown`` (see :func:`cluster_teams`).

    Returns:
        DataFrame indexed by track_id with columns role, team, team_share (the winning team's
        share of the track's rows).
    """
    df = pd.DataFrame({"track_id": np.asarray(track_ids), "role": np.asarray(roles, dtype=str),
                       "team": np.asarray(teams, dtype=str)})
    role = df.groupby("track_id")["role"].agg(lambda s: s.value_counts().idxmax())
    team_rows = df[df["team"].isin(["light", "dark"])]
    counts = team_rows.groupby(["track_id", "team"]).size().unstack(fill_value=0)
    out = pd.DataFrame({"role": role})
    out["team"] = "unknown"
    out["team_share"] = np.nan
    if len(counts):
        best = counts.idxmax(axis=1)
        share = counts.max(axis=1) / df.groupby("track_id").size().reindex(counts.index)
        out.loc[best.index, "team"] = best
        out.loc[share.index, "team_share"] = share
    out.loc[out["role"] == "referee", "team"] = "none"
    return out


def cluster_teams(track_features: npt.ArrayLike, seed: int = 0) -> npt.NDArray[np.str_]:
    """Split tracks (K, D) mean appearance features into ``light``/``dark`` by 2-means.

    The cluster with the brighter mean torso (see :func:`torso_brightness`) is ``light``.
    Fewer than two tracks: ``unknown``.
    """
    F = np.asarray(track_features, dtype=float)
    if len(F) < 2 or not np.isfinite(F).all():
        return np.full(len(F), "unknown")
    _, labels = kmeans2(F, 2, seed=seed, minit="++")
    bright = torso_brightness(F)
    means = [np.nanmean(bright[labels == k]) if (labels == k).any() else -np.inf for k in (0, 1)]
    light = int(np.argmax(means))
    return np.where(labels == light, "light", "dark")
