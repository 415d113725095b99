"""``track_game``: a whole game's detections → the tracks table (docs/CONTRACTS.md §4).

Online tracking with :class:`RinkTracker`, then offline steps that need the whole game:
tentative stretches of confirmed tracks are kept (a track's first ``n_init`` frames), roles and
teams are voted per track (colour clustering when the detector gives no team), fragments are
stitched into ``player_id``, and foot points are projected to rink metres.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.detection.types import Detections
from tasks.synth.camera import apply_homography
from tasks.tracking.crossing import CrossingConfig, resolve_crossings
from tasks.tracking.errors import TrackingInputError
from tasks.tracking.reid import ReidUse, blend_features
from tasks.tracking.splitting import SplitConfig, split_tracks
from tasks.tracking.stitching import StitchConfig, apply_roster, load_roster, stitch_fragments
from tasks.tracking.teams import cluster_teams, vote_roles_and_teams
from tasks.tracking.tracker import RinkTracker, TrackerConfig

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
COLUMNS = ["frame", "track_id", "player_id", "team", "role", "x1", "y1", "x2", "y2", "score",
           "foot_u_px", "foot_v_px", "foot_source", "x_m", "y_m", "interpolated"]


def _as_config(name: str, value: Any, cls: type[Any]) -> Any:
    """A mapping of field values (a pipeline config's ``tracking_options``, e.g.
    ``{split: {gap_cut_frames: 0}}``) → ``cls(**value)``; other values unchanged. Unknown fields
    are a :class:`TrackingInputError` naming the valid ones."""
    if not isinstance(value, Mapping):
        return value
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(value) - fields)
    if unknown:
        raise TrackingInputError(name, f"fields of {cls.__name__} ({', '.join(sorted(fields))})", unknown)
    return cls(**dict(value))


def track_game(detections: Sequence[Detections], features: Sequence[npt.NDArray[np.float32] | None] | None,
               H: npt.ArrayLike | None, fps: float, config: TrackerConfig | Mapping[str, Any] | None = None,
               stitch: StitchConfig | Mapping[str, Any] | bool | None = True,
               roster: str | Path | pd.DataFrame | None = None,
               max_interp_s: float = 0.5, split: SplitConfig | Mapping[str, Any] | bool = True,
               crossing: CrossingConfig | Mapping[str, Any] | bool = False,
               reid_features: Sequence[npt.NDArray[np.float32] | None] | None = None,
               reid: ReidUse | None = None, image_wh: tuple[int, int] | None = None) -> pd.DataFrame:
    """Track one game.

    Args:
        detections: per frame (F,) the frame's person boxes.
        features: per frame (N_f, D) appearance rows, or None (no appearance).
        H: (F, 3, 3) image→rink homographies, NaN where a frame has none; None: none at all.
        fps: frame rate.
        config: tracker parameters (default :class:`TrackerConfig`). ``config``, ``stitch``,
            ``split`` and ``crossing`` also accept a mapping of the dataclass's fields (as a
            pipeline config's ``tracking_options`` gives them).
        stitch: True / a :class:`StitchConfig` to link fragments into ``player_id``; False to
            give every track its own ``player_id``.
        roster: optional CSV path or frame (player_id,name,team,number) adding name, number.
        split: True / a :class:`SplitConfig` to cut tracks where their class votes, appearance
            or rink position say the identity changed (:mod:`tasks.tracking.splitting`), before
            teams are voted and fragments stitched; False to keep the online tracks whole.
        crossing: True / a :class:`CrossingConfig` to undo swaps of two same-team tracks at a
            close encounter by their rink trajectories (:mod:`tasks.tracking.crossing`, default
            rule ``cv``, close 1.5 m), after splitting; False (default) to skip. Opt-in: on the
            benchmark clips it fired 3 times in 42 clips (all correct; per-frame velocity bands
            +0.05 pp) and the ``cv`` rule reads a teammates' bounce as a swap
            (docs/benchmarks/tracking.md, round 7).
        reid_features: per frame (N_f, D) re-ID embeddings
            (:func:`tasks.tracking.reid.reid_features`), or None; used only with ``reid``.
        reid: where the re-ID rows enter (:class:`tasks.tracking.reid.ReidUse`); None (default):
            nowhere (the colour features alone, as before round 8).
        image_wh: the frames' size (width, height); used only by the tracker's stature terms
            (``TrackerConfig.stature_gate_m`` / ``stature_weight``, round 9, off by default).
        max_interp_s: gaps of a track up to this long (missed or occluded detections) are
            filled by linear interpolation of the box; such rows have ``interpolated`` True and
            ``score`` 0. 0 disables.

    Returns:
        the tracks table (columns :data:`COLUMNS` — the contract's plus ``interpolated`` —
        and ``name``/``number`` with a roster);
        ``df.attrs["counters"]`` says what the tracker did with bad input.
    """
    tracker_config: TrackerConfig | None = _as_config("config", config, TrackerConfig)
    stitch = _as_config("stitch", stitch, StitchConfig)
    split = _as_config("split", split, SplitConfig)
    crossing = _as_config("crossing", crossing, CrossingConfig)
    F = len(detections)
    if features is not None and len(features) != F:
        raise TrackingInputError("features", f"{F} per-frame arrays (one per detections frame)", len(features))
    if H is None:
        Hs = np.full((F, 3, 3), np.nan)
    else:
        Hs = np.asarray(H, dtype=float)
        if Hs.shape != (F, 3, 3):
            raise TrackingInputError("H", f"shape ({F}, 3, 3)", Hs.shape)
    if reid_features is not None and len(reid_features) != F:
        raise TrackingInputError("reid_features", f"{F} per-frame arrays (one per detections frame)", len(reid_features))
    use_reid = reid is not None and reid_features is not None
    tracker = RinkTracker(fps, tracker_config, image_wh=image_wh)
    reid_rows: list[npt.NDArray[np.float64]] = []
    cols: dict[str, list[npt.NDArray]] = {k: [] for k in ("frame", "track_id", "det", "xyxy", "score", "role", "team",
                                                           "contact")}
    feat_rows: list[npt.NDArray[np.float64]] = []
    confirmed: set[int] = set()
    for f in range(F):
        det = detections[f]
        fe = features[f] if features is not None else None
        Hf = Hs[f] if np.isfinite(Hs[f]).all() else None
        re = reid_features[f] if use_reid and reid_features is not None else None
        if re is not None and len(re) != len(det):
            raise TrackingInputError("reid_features", f"({len(det)}, D) rows in frame {f}", np.shape(re))
        fe_track = blend_features(fe, re, reid.tracker_weight) if reid is not None and re is not None else fe
        ids = tracker.update(det, fe_track, Hf)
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
        cols["contact"].append(np.full((len(sel), 2), np.nan) if det.contact_uv is None
                               else det.contact_uv[sel].astype(float))
        if fe is not None:
            feat_rows.append(np.asarray(fe, dtype=float)[sel])
        if re is not None:
            reid_rows.append(np.asarray(re, dtype=float)[sel])
    counters = dict(tracker.counters)
    if not cols["frame"]:
        out = pd.DataFrame({c: pd.Series(dtype=float) for c in COLUMNS})
        out.attrs["counters"] = counters
        return out

    xyxy = np.concatenate(cols["xyxy"])
    contact = np.concatenate(cols["contact"])
    df = pd.DataFrame({
        "frame": np.concatenate(cols["frame"]).astype(np.int64),
        "track_id": np.concatenate(cols["track_id"]).astype(np.int64),
        "x1": xyxy[:, 0], "y1": xyxy[:, 1], "x2": xyxy[:, 2], "y2": xyxy[:, 3],
        "score": np.concatenate(cols["score"]),
        # the detector's ground-contact point as an offset from the box's bottom-centre (NaN: none)
        "_cdu": contact[:, 0] - (xyxy[:, 0] + xyxy[:, 2]) / 2, "_cdv": contact[:, 1] - xyxy[:, 3],
        "_role": np.concatenate(cols["role"]), "_team": np.concatenate(cols["team"]),
    })
    feats = np.concatenate(feat_rows) if feat_rows and len(feat_rows) == len(cols["frame"]) else None
    keep = df["track_id"].isin(confirmed).to_numpy()
    df = df[keep].reset_index(drop=True)
    feats = feats[keep] if feats is not None else None
    rfeats = np.concatenate(reid_rows)[keep] if use_reid and len(reid_rows) == len(cols["frame"]) else None

    if split is not False:
        sp = split if isinstance(split, SplitConfig) else SplitConfig()
        cut_feats = feats
        if reid is not None and rfeats is not None:
            sp = dataclasses.replace(sp, merge_app_max=reid.merge_app_max, merge_app_weight=reid.merge_app_weight)
            if reid.cut_jump > 0:
                sp = dataclasses.replace(sp, appearance_jump=reid.cut_jump)
                cut_feats = rfeats
        split_args = (df["track_id"].to_numpy(), df["frame"].to_numpy(), df["_role"].to_numpy(),
                      df["_team"].to_numpy(), cut_feats, _rink_points(df, Hs), fps)
        boxes = df[["x1", "y1", "x2", "y2"]].to_numpy(float)
        new_ids, cuts = split_tracks(*split_args, sp, boxes, link_features=rfeats)
        if sp.encounter_cut_m > 0 and sp.encounter_keep_player:
            if crossing is not False:
                raise TrackingInputError("split", "encounter_keep_player with crossing off", "crossing on")
            # the tracks before the encounter cuts: their stitching gives player_id (below)
            base_ids, _ = split_tracks(*split_args, dataclasses.replace(sp, encounter_cut_m=0.0), boxes,
                                       link_features=rfeats)
            df["_base"] = base_ids
        df["track_id"] = new_ids
        counters["track_splits"] = sum(why not in ("shared", "crossed") for _, _, why in cuts)
        for _, _, why in cuts:
            counters[f"track_splits_{why}"] = counters.get(f"track_splits_{why}", 0) + 1

    if crossing is not False:
        cc = crossing if isinstance(crossing, CrossingConfig) else CrossingConfig()
        from tasks.tracking.splitting import identity_labels

        new_ids, swaps = resolve_crossings(df["track_id"].to_numpy(), df["frame"].to_numpy(), _rink_points(df, Hs),
                                           identity_labels(df["_role"].to_numpy(), df["_team"].to_numpy()), fps, cc,
                                           rfeats if reid is not None and reid.crossing and rfeats is not None
                                           else feats)
        df["track_id"] = new_ids
        counters["crossing_swaps"] = len(swaps)

    # roles and teams per track
    votes, track_feat, n_colour = _votes(df["track_id"], df["_role"], df["_team"], feats)
    if n_colour is not None:
        counters["tracks_team_from_colour"] = n_colour
    base: tuple[dict[int, int], pd.DataFrame, dict[int, FloatArray]] | None = None
    if "_base" in df.columns:  # encounter_keep_player: the pre-cut tracks' votes and features, for stitching
        bvotes, bfeat, _ = _votes(df["_base"], df["_role"], df["_team"], feats)
        base = (dict(zip(df["track_id"].astype(int), df["_base"].astype(int), strict=True)), bvotes, bfeat)
        df = df.drop(columns=["_base"])
    df["role"] = df["track_id"].map(votes["role"])
    df["team"] = df["track_id"].map(votes["team"])
    df = df.drop(columns=["_role", "_team"])

    df["interpolated"] = False
    if max_interp_s > 0:
        df = interpolate_gaps(df, max(1, round(max_interp_s * fps)), Hs)
        counters["rows_interpolated"] = int(df["interpolated"].sum())

    # foot point (the detector's contact point where it gives one, else the bottom-centre) and
    # rink position
    du = df["_cdu"].to_numpy(float)
    dv = df["_cdv"].to_numpy(float)
    has = np.isfinite(du) & np.isfinite(dv)
    df["foot_u_px"] = (df["x1"] + df["x2"]) / 2 + np.where(has, du, 0.0)
    df["foot_v_px"] = df["y2"] + np.where(has, dv, 0.0)
    df["foot_source"] = np.where(has, "detector", "box")
    counters["rows_detector_contact"] = int(has.sum())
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
        if base is None:
            mapping = stitch_fragments(df, track_feat, fps, sc)
            df["player_id"] = df["track_id"].map(mapping).astype(np.int64)
        else:  # the pieces of one pre-cut track share its player: stitch the pre-cut tracks
            to_base, bvotes, bfeat = base
            bid = df["track_id"].map(to_base)
            sdf = df.assign(track_id=bid, team=bid.map(bvotes["team"]), role=bid.map(bvotes["role"]))
            mapping = stitch_fragments(sdf, bfeat, fps, sc)
            df["player_id"] = bid.map(mapping).astype(np.int64)
        counters["fragments"] = int(df["track_id"].nunique())
        counters["players"] = int(df["player_id"].nunique())
    df = df[COLUMNS].sort_values(["frame", "track_id"]).reset_index(drop=True)
    if roster is not None:
        df = apply_roster(df, roster if isinstance(roster, pd.DataFrame) else load_roster(roster))
    df.attrs["counters"] = counters
    log.info("track_game: %d frames, %d tracks, counters %s", F, df["track_id"].nunique(), counters)
    return df


def _votes(track_ids: pd.Series, roles: pd.Series, teams: pd.Series, feats: FloatArray | None
           ) -> tuple[pd.DataFrame, dict[int, FloatArray], int | None]:
    """Per track: the voted role and team (team from appearance colour where the votes say
    unknown), the mean appearance, and how many teams came from colour (None: none needed it,
    or no appearance)."""
    votes = vote_roles_and_teams(track_ids, roles, teams)
    track_feat = _mean_features(track_ids.to_numpy(), feats)
    need = votes.index[(votes["team"] == "unknown") & (votes["role"] != "referee")]
    n: int | None = None
    if len(need) and track_feat:
        have = [t for t in need if t in track_feat]
        labels: npt.NDArray[np.str_] | list[str] = cluster_teams(np.stack([track_feat[t] for t in have])) if have else []
        votes.loc[have, "team"] = labels
        n = len(have)
    return votes, track_feat, n


def interpolate_gaps(df: pd.DataFrame, max_gap_frames: int, H: FloatArray | None = None) -> pd.DataFrame:
    """Fill gaps of ≤ ``max_gap_frames`` missing frames inside each track (rows get
    ``interpolated`` True, ``score`` 0).

    Where ``H`` (F, 3, 3) holds homographies for the gap and both ends, the foot point is
    interpolated on the ice and projected into each missing frame (so a camera pan during the
    gap is followed); otherwise the box corners are interpolated in pixels. The box size is
    always interpolated in pixels.
    """
    new = []
    for tid, g in df.groupby("track_id", sort=False):
        fr = g["frame"].to_numpy()
        gaps = np.flatnonzero((np.diff(fr) > 1) & (np.diff(fr) <= max_gap_frames + 1))
        if len(gaps) == 0:
            continue
        box = g[["x1", "y1", "x2", "y2"]].to_numpy(float)
        off = g[["_cdu", "_cdv"]].to_numpy(float) if "_cdu" in g else None
        for k in gaps:
            a, b = fr[k], fr[k + 1]
            missing = np.arange(a + 1, b)
            w = ((missing - a) / (b - a))[:, None]
            boxes = (1 - w) * box[k] + w * box[k + 1]
            if H is not None and np.isfinite(H[a : b + 1]).all():
                feet = np.array([[(box[k, 0] + box[k, 2]) / 2, box[k, 3]],
                                 [(box[k + 1, 0] + box[k + 1, 2]) / 2, box[k + 1, 3]]])
                ends = np.stack([apply_homography(H[a], feet[:1])[0], apply_homography(H[b], feet[1:])[0]])
                if np.isfinite(ends).all():
                    xy = (1 - w) * ends[0] + w * ends[1]
                    for r, f in enumerate(missing):
                        uv = apply_homography(np.linalg.inv(H[f]), xy[r : r + 1])[0]
                        if np.isfinite(uv).all():
                            bw = boxes[r, 2] - boxes[r, 0]
                            bh = boxes[r, 3] - boxes[r, 1]
                            boxes[r] = [uv[0] - bw / 2, uv[1] - bh, uv[0] + bw / 2, uv[1]]
            rows = pd.DataFrame({"frame": missing, "track_id": tid, "x1": boxes[:, 0], "y1": boxes[:, 1],
                                 "x2": boxes[:, 2], "y2": boxes[:, 3], "score": 0.0,
                                 "role": g["role"].iloc[0], "team": g["team"].iloc[0],
                                 "interpolated": True})
            if off is not None:  # the contact offset from the bottom-centre, linearly (NaN if an end has none)
                o = (1 - w) * off[k] + w * off[k + 1]
                rows["_cdu"], rows["_cdv"] = o[:, 0], o[:, 1]
            new.append(rows)
    if not new:
        return df
    return pd.concat([df, *new], ignore_index=True).sort_values(["frame", "track_id"], ignore_index=True)


def _rink_points(df: pd.DataFrame, Hs: FloatArray) -> FloatArray:
    """(N, 2) foot point (bottom centre of the box) of each row in rink metres through its
    frame's homography; NaN where the frame has none (as :func:`apply_homography`)."""
    fr = df["frame"].to_numpy()
    uv1 = np.stack([(df["x1"].to_numpy() + df["x2"].to_numpy()) / 2, df["y2"].to_numpy(), np.ones(len(df))], axis=1)
    p = np.einsum("nij,nj->ni", Hs[fr], uv1)
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = p[:, :2] / p[:, 2:3]
    xy[~np.isfinite(xy).all(axis=1)] = np.nan
    return np.asarray(xy, dtype=float)


def _mean_features(track_ids: npt.NDArray[np.int64], feats: FloatArray | None) -> dict[int, FloatArray]:
    """track_id → L2-normalised mean of its finite feature rows."""
    if feats is None:
        return {}
    ok = np.isfinite(feats).all(axis=1)
    if not ok.any():
        return {}
    means = pd.DataFrame(feats[ok]).groupby(track_ids[ok]).mean()
    M = means.to_numpy(float)
    M = M / np.maximum(np.linalg.norm(M, axis=1, keepdims=True), 1e-12)
    return {int(t): M[i] for i, t in enumerate(means.index)}
