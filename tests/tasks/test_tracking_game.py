"""``track_game`` end to end on constructed clips, stitching, rosters and bad inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tasks.detection.types import Detections
from tasks.tracking import COLUMNS, RosterError, StitchConfig, TrackingInputError, track_game
from tasks.tracking.game import interpolate_gaps
from tasks.tracking.metrics import evaluate_tracks
from tasks.tracking.simulate import DetectionNoise, detections_from_truth, simulate_game
from tasks.tracking.stitching import apply_roster, load_roster, stitch_fragments


@pytest.fixture(scope="module")
def clip() -> tuple:
    g = simulate_game(5, n_frames=120, camera="panning", width=640, height=360, n_per_team=4)
    dets, src, feats = detections_from_truth(g, DetectionNoise(), seed=5)
    return g, dets, src, feats


def test_track_game_returns_the_contract_columns_with_rink_positions(clip) -> None:
    g, dets, _, feats = clip
    df = track_game(dets, feats, g.H, g.fps)
    assert list(df.columns) == COLUMNS
    assert set(df["role"]) <= {"player", "goalie", "referee"} and "referee" in set(df["role"])
    assert set(df.loc[df["role"] == "referee", "team"]) == {"none"}
    assert set(df.loc[df["role"] != "referee", "team"]) <= {"light", "dark"}
    # foot point through the exact homography lands near the true skate position
    real = df[~df["interpolated"]]
    m = evaluate_tracks(g.objects, df)
    assert m["idf1"] > 0.8
    truth = g.objects.set_index(["frame", "object_id"])
    errs = []
    for row in real.head(200).itertuples():
        near = truth.loc[row.frame]
        d = np.hypot(near["x_m"] - row.x_m, near["y_m"] - row.y_m).min()
        errs.append(d)
    assert np.median(errs) < 0.5
    assert df.attrs["counters"]["frames"] == g.n_frames


def test_frames_without_homography_get_nan_rink_positions_and_tracking_continues(clip) -> None:
    g, dets, _, feats = clip
    H = g.H.copy()
    H[40:60] = np.nan
    df = track_game(dets, feats, H, g.fps)
    gap = df[(df["frame"] >= 40) & (df["frame"] < 60)]
    assert len(gap) > 0 and gap["x_m"].isna().all()
    assert df.loc[df["frame"] >= 60, "x_m"].notna().all()
    assert df.attrs["counters"]["frames_without_homography"] == 20
    assert evaluate_tracks(g.objects, df)["idf1"] > 0.8


def test_empty_and_nan_frames_are_reported_not_fatal(clip) -> None:
    g, dets, _, feats = clip
    dets = list(dets)
    feats = list(feats)
    dets[10] = Detections.empty()
    feats[10] = np.zeros((0, feats[0].shape[1]), np.float32)
    bad = dets[11].xyxy.copy()
    bad[0] = np.nan
    dets[11] = Detections(bad, dets[11].score, dets[11].class_id)
    df = track_game(dets, feats, g.H, g.fps)
    c = df.attrs["counters"]
    assert c["frames_without_detections"] == 1 and c["invalid_boxes"] == 1
    assert df[["x1", "y1", "x2", "y2"]].notna().all().all()


def test_no_detections_at_all_gives_an_empty_table_with_the_columns() -> None:
    df = track_game([Detections.empty()] * 5, None, None, 30.0)
    assert df.empty and list(df.columns) == COLUMNS


def test_misaligned_inputs_raise_naming_what_was_expected(clip) -> None:
    g, dets, _, feats = clip
    with pytest.raises(TrackingInputError, match=r"H.*\(120, 3, 3\)"):
        track_game(dets, feats, g.H[:10], g.fps)
    with pytest.raises(TrackingInputError, match="features"):
        track_game(dets, feats[:3], g.H, g.fps)


def test_without_detector_teams_the_colour_clustering_splits_the_teams(clip) -> None:
    g, dets, src, feats = clip
    no_team = [Detections.from_names(d.xyxy, d.score, ["referee" if r == "referee" else "player_light" for r in d.role],
                                     class_names=("player_light", "referee")) for d in dets]
    # a class vocabulary without teams: rename the class so it carries no team
    no_team = [Detections(d.xyxy, d.score, d.class_id, ("player", "referee")) for d in no_team]
    df = track_game(no_team, feats, g.H, g.fps, stitch=False)
    assert df.attrs["counters"]["tracks_team_from_colour"] > 0
    teams = df.loc[df["role"] != "referee", "team"]
    assert set(teams) == {"light", "dark"}
    # every track's colour team is the same split as the true teams (up to naming)
    truth_team = g.objects.groupby("object_id")["team"].first()
    pairs = set()
    for _, row in df[df["role"] != "referee"].iterrows():
        f = int(row["frame"])
        k = np.flatnonzero((np.abs(dets[f].xyxy[:, 0] - row["x1"]) < 1e-3) & (np.abs(dets[f].xyxy[:, 3] - row["y2"]) < 1e-3))
        if len(k) and src[f][k[0]] >= 0:
            pairs.add((row["team"], truth_team[src[f][k[0]]]))
    mapping = {}
    agree = 0
    for ours, true in pairs:
        mapping.setdefault(ours, set()).add(true)
    agree = all(len(v) == 1 for v in mapping.values())
    assert agree and len(mapping) == 2


def _fragments(gap_s: float, jump_m: float, team_b: str = "dark") -> pd.DataFrame:
    fps = 30
    a = pd.DataFrame({"frame": np.arange(0, 30), "track_id": 1, "x_m": np.linspace(0, 3, 30), "y_m": 0.0,
                      "team": "dark", "role": "player"})
    start = 30 + round(gap_s * fps)
    b = pd.DataFrame({"frame": np.arange(start, start + 30), "track_id": 2,
                      "x_m": 3 + jump_m + np.linspace(0, 3, 30), "y_m": 0.0, "team": team_b, "role": "player"})
    return pd.concat([a, b])


def test_stitching_links_a_plausible_gap_into_one_player() -> None:
    f = np.ones(4) / 2
    mapping = stitch_fragments(_fragments(1.0, 5.0), {1: f, 2: f}, 30.0)
    assert mapping == {1: 1, 2: 1}


@pytest.mark.parametrize(("gap_s", "jump_m", "team_b"), [(0.5, 12.0, "dark"), (1.0, 2.0, "light"), (20.0, 2.0, "dark")])
def test_stitching_refuses_too_fast_other_team_or_too_long_gaps(gap_s, jump_m, team_b) -> None:
    f = np.ones(4) / 2
    mapping = stitch_fragments(_fragments(gap_s, jump_m, team_b), {1: f, 2: f}, 30.0, StitchConfig())
    assert mapping == {1: 1, 2: 2}


def test_stitching_refuses_different_looking_fragments() -> None:
    mapping = stitch_fragments(_fragments(1.0, 2.0), {1: np.array([1.0, 0, 0]), 2: np.array([0, 1.0, 0])}, 30.0)
    assert mapping == {1: 1, 2: 2}


def test_stitching_reduces_the_ids_per_true_player(clip) -> None:
    g, dets, _, feats = clip
    df = track_game(dets, feats, g.H, g.fps)
    by_track = evaluate_tracks(g.objects, df, id_col="track_id")
    by_player = evaluate_tracks(g.objects, df, id_col="player_id")
    assert df["player_id"].nunique() <= df["track_id"].nunique()
    assert by_player["ids_per_object"] <= by_track["ids_per_object"]


def test_gaps_are_interpolated_on_the_ice_following_the_camera() -> None:
    from tasks.synth.camera import Camera
    cams = [Camera(0.0, -23.0, 9.0, 0.02 * f, 0.36, 900.0, 640, 360) for f in range(5)]
    H = np.stack([c.image_to_rink() for c in cams])
    boxes = []
    for f in (0, 4):
        foot, _ = cams[f].project([[float(f), 0.0, 0.0]])
        boxes.append((f, foot[0, 0] - 10, foot[0, 1] - 50, foot[0, 0] + 10, foot[0, 1]))
    df = pd.DataFrame(boxes, columns=["frame", "x1", "y1", "x2", "y2"]).assign(track_id=1, score=0.9, role="player",
                                                                                 team="dark", interpolated=False)
    out = interpolate_gaps(df, 5, H)
    assert out["frame"].tolist() == [0, 1, 2, 3, 4]
    mid = out[out["frame"] == 2].iloc[0]
    foot_true, _ = cams[2].project([[2.0, 0.0, 0.0]])
    assert mid["interpolated"] and mid["score"] == 0
    assert abs((mid["x1"] + mid["x2"]) / 2 - foot_true[0, 0]) < 0.5 and abs(mid["y2"] - foot_true[0, 1]) < 0.5


def test_roster_names_players_and_rejects_a_team_clash(tmp_path) -> None:
    p = tmp_path / "roster.csv"
    p.write_text("player_id,name,team,number\n1,Ada,dark,7\n2,Bo,light,9\n")
    roster = load_roster(p)
    tracks = pd.DataFrame({"player_id": [1, 2, 3], "team": ["dark", "light", "dark"]})
    named = apply_roster(tracks, roster)
    assert named["name"].tolist()[:2] == ["Ada", "Bo"] and pd.isna(named["name"].iloc[2])
    with pytest.raises(RosterError, match=r"player_id 1 is team 'dark'.*'light'"):
        apply_roster(tracks.assign(team=["light", "light", "dark"]), roster)
    (tmp_path / "bad.csv").write_text("player_id,name\n1,Ada\n")
    with pytest.raises(RosterError, match="missing \\['team', 'number'\\]"):
        load_roster(tmp_path / "bad.csv")
    with pytest.raises(RosterError, match="not found"):
        load_roster(tmp_path / "nope.csv")


def test_tracking_runs_without_appearance_and_without_any_homography(clip) -> None:
    g, dets, _, _ = clip
    df = track_game(dets, None, None, g.fps)
    assert df["x_m"].isna().all()
    assert df.attrs["counters"]["frames_without_homography"] == g.n_frames
    assert evaluate_tracks(g.objects, df, id_col="player_id")["idf1"] > 0.8


def test_option_objects_can_be_given_as_mappings_as_a_pipeline_config_does(clip) -> None:
    from tasks.tracking.splitting import SplitConfig

    g, dets, _, feats = clip
    as_obj = track_game(dets, feats, g.H, g.fps, split=SplitConfig(gap_cut_frames=0, min_class_llr=2.0),
                        stitch=StitchConfig(max_gap_s=1.0))
    as_map = track_game(dets, feats, g.H, g.fps, split={"gap_cut_frames": 0, "min_class_llr": 2.0},
                        stitch={"max_gap_s": 1.0})
    pd.testing.assert_frame_equal(as_obj, as_map)
    with pytest.raises(TrackingInputError, match=r"tracking input split: expected fields of SplitConfig \(.*gap_cut_frames.*\), got \['gap_cut_frame'\]"):
        track_game(dets, feats, g.H, g.fps, split={"gap_cut_frame": 0})
