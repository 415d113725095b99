"""Issue 6 round 11: the contact-break evidence (``impulse_break``) and the scorer's v2
feature list (``FEATURES_V2``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tasks.impacts import candidate_features, find_impacts
from tasks.impacts.core import impulse_break
from tasks.impacts.scorer import (
    FEATURE_SETS,
    FEATURES,
    FEATURES_V2,
    ImpactScorer,
    ScorerError,
    feature_matrix,
    feature_vector,
    load_scorer,
)
from tasks.rink import NHL
from tasks.velocity import estimate_velocities

FPS = 30.0
LOOSE = {"min_impulse_ratio": 0.0, "max_miss_distance_m": None, "max_brake_ratio": None}


def _pair(hit: bool, closing: float = 3.0, offset_m: float = 0.0, contact: int = 30, n: int = 60,
          noise_m: float = 0.05, seed: int = 0, e: float = 0.2,
          ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Player a skates along +x at ``closing`` m/s at lateral offset ``offset_m`` past player b
    (standing at the origin); with ``hit`` an equal-mass collision (restitution e) at frame
    ``contact`` exchanges momentum along x: v_a → (1 − (1+e)/2)·closing, v_b → (1+e)/2·closing."""
    rng = np.random.default_rng(seed)
    f = np.arange(n)
    t = (f - contact) / FPS
    if hit:
        va, vb = (1 - (1 + e) / 2) * closing, (1 + e) / 2 * closing
        xa = np.where(f <= contact, -0.6 + closing * t, -0.6 + va * t)
        xb = np.where(f <= contact, 0.0, vb * t)
    else:
        xa, xb = -0.6 + closing * t, np.zeros(n)
    a = np.c_[xa, np.full(n, offset_m)] + rng.normal(0, noise_m, (n, 2))
    b = np.c_[xb, np.zeros(n)] + rng.normal(0, noise_m, (n, 2))
    return (f, a), (f, b)


def test_a_hit_breaks_the_relative_path_by_the_exchanged_momentum() -> None:
    a, b = _pair(hit=True, closing=3.0)
    gain, dvn, off = impulse_break(a, b, 30, FPS)
    assert gain > 1.0
    assert dvn == pytest.approx(1.2 * 3.0, abs=0.5)  # (1 + e) · closing, pushing the pair apart
    assert abs(off) <= 1


def test_a_near_pass_keeps_a_straight_relative_path() -> None:
    a, b = _pair(hit=False, closing=3.0, offset_m=0.8)
    gain, dvn, _ = impulse_break(a, b, 30, FPS)
    assert gain < 0.3 and abs(dvn) < 0.6


def test_a_slow_hit_still_breaks_the_path_where_the_ratio_of_fits_over_long_windows_is_noisy() -> None:
    # 1 m/s closing (a slow scripted contact): Δ = 1.2 m/s, ten times the fit noise over 10 frames
    hit = impulse_break(*_pair(hit=True, closing=1.0, noise_m=0.03), 30, FPS)
    passing = impulse_break(*_pair(hit=False, closing=1.0, offset_m=0.7, noise_m=0.03), 30, FPS)
    assert hit[0] > passing[0] + 0.5 and hit[1] > 0.8 > abs(passing[1])


def test_the_break_frame_is_searched_around_the_given_contact() -> None:
    a, b = _pair(hit=True, closing=4.0, contact=33, noise_m=0.02)
    _, _, off = impulse_break(a, b, 30, FPS)
    assert off in (2, 3)  # the kink at frame 33 lies on both lines: pre ≤ 32 or ≤ 33
    assert impulse_break(a, b, 30, FPS, search_frames=1)[2] in (0, 1)  # the search is bounded


def test_no_break_without_rows_on_both_sides_of_the_contact() -> None:
    (fa, xa), b = _pair(hit=True)
    lost = (fa[:28], xa[:28])  # the hidden player's track ends 3 frames before contact
    assert all(math.isnan(v) for v in impulse_break(lost, b, 30, FPS)[:2])
    assert math.isnan(impulse_break((fa[:0], xa[:0]), b, 30, FPS)[0])


def _tracks(hit: bool, offset_m: float, closing: float = 3.0, seed: int = 1) -> pd.DataFrame:
    (f, a), (_, b) = _pair(hit, closing=closing, offset_m=offset_m, n=90, contact=45, noise_m=0.01, seed=seed)
    rows = []
    for tid, team, xy in ((1, "light", a), (2, "dark", b)):
        u, v = 640 + 100 * xy[:, 0], 500 - 100 * xy[:, 1]  # 0.3 m wide boxes: no overlap at 0.6 m
        rows.append(pd.DataFrame({"frame": f, "track_id": tid, "player_id": f"p{tid}", "team": team,
                                  "role": "player", "x1": u - 15, "y1": v - 80, "x2": u + 15, "y2": v,
                                  "score": 0.9, "x_m": xy[:, 0], "y_m": xy[:, 1]}))
    return pd.concat(rows, ignore_index=True)


def _candidates(tracks: pd.DataFrame, **kw: object) -> tuple[pd.DataFrame, pd.DataFrame]:
    vel = estimate_velocities(tracks, FPS, "kalman")
    imp, _ = find_impacts(tracks, vel, FPS, NHL, game_id="g", **kw)  # type: ignore[arg-type]
    fe = candidate_features(imp)
    return imp, fe[fe["kind"] == "player-player"]


def test_find_impacts_records_the_break_evidence_of_every_pair_candidate() -> None:
    _, hit = _candidates(_tracks(True, 0.0), **LOOSE)
    _, miss = _candidates(_tracks(False, 0.75), **LOOSE)
    assert len(hit) and len(miss)
    assert hit["break_log_gain"].max() > 1.0 and hit["break_dvn_mps"].max() > 2.5
    assert miss["break_log_gain"].max() < 0.5
    assert {"break_log_gain", "break_dvn_mps", "break_offset"} <= set(hit.columns)


def test_v2_features_extend_v1_and_flag_a_missing_break() -> None:
    assert FEATURES_V2[: len(FEATURES)] == FEATURES and FEATURES_V2 in FEATURE_SETS
    raw = {"rule": "pair", "closing_mps": 2.0, "relative_speed_mps": 2.5, "break_log_gain": 1.5, "break_dvn_mps": 2.4}
    x1, x2 = feature_vector(raw), feature_vector(raw, FEATURES_V2)
    assert len(x1) == len(FEATURES) and np.array_equal(x2[: len(FEATURES)], x1)
    assert x2[FEATURES_V2.index("break_dvn_ratio")] == pytest.approx(1.2)
    assert x2[FEATURES_V2.index("break_missing")] == 0.0
    gone = feature_vector({"rule": "merge", "break_log_gain": float("nan")}, FEATURES_V2)
    assert gone[FEATURES_V2.index("break_missing")] == 1.0 and gone[FEATURES_V2.index("break_log_gain")] == 0.0
    with pytest.raises(ScorerError, match="unknown feature list"):
        feature_vector(raw, ("closing_mps",))
    assert feature_matrix([], FEATURES_V2).shape == (0, len(FEATURES_V2))


def _break_scorer() -> ImpactScorer:
    """A v2 scorer that says "contact" on the break evidence alone (coefficients by hand)."""
    coef = [0.0] * len(FEATURES_V2)
    coef[FEATURES_V2.index("break_log_gain")] = 4.0
    return ImpactScorer(tuple([0.0] * len(FEATURES_V2)), tuple([1.0] * len(FEATURES_V2)), tuple(coef), -2.0,
                        0.5, dict(LOOSE), {}, FEATURES_V2)


def test_a_v2_scorer_file_round_trips_keeps_a_slow_hit_and_rejects_a_generated_near_pass(tmp_path: Path) -> None:
    path = _break_scorer().save(tmp_path / "v2.json")
    sc = load_scorer(path)
    assert sc.features == FEATURES_V2
    slow_hit = _tracks(True, 0.0, closing=1.0, seed=2)
    near_pass = _tracks(False, 0.7, closing=1.0, seed=3)
    kept, _ = _candidates(slow_hit, scorer=str(path))
    assert len(kept[kept["kind"] == "player-player"]) >= 1
    assert (kept.loc[kept["kind"] == "player-player", "confidence"] > 0.5).all()
    passed, fe = _candidates(near_pass, scorer=str(path))
    assert len(fe) >= 1  # the pass is generated as a candidate ...
    assert len(passed[passed["kind"] == "player-player"]) == 0  # ... and rejected on its straight path


def test_a_scorer_file_with_an_unknown_feature_list_is_refused(tmp_path: Path) -> None:
    path = _break_scorer().save(tmp_path / "v2.json")
    blob = json.loads(path.read_text())
    blob["payload"]["features"] = [*FEATURES_V2[:-1], "telepathy"]
    from tasks.impacts.scorer import _digest

    blob["sha256"] = _digest(blob["payload"])
    path.write_text(json.dumps(blob))
    with pytest.raises(ScorerError, match="trained on features"):
        load_scorer(path)


def _boards_run(speed: float = 4.0, n: int = 60, stop_m: float = 0.25) -> pd.DataFrame:
    """One light player skating straight at the side boards (y = +half width) at ``speed`` m/s
    from 5 m out, stopping ``stop_m`` from them (the oracle's wall), then standing there."""
    hw = NHL.half_width_m
    y = np.minimum(hw - 5.0 + speed * np.arange(n) / FPS, hw - stop_m)
    xy = np.c_[np.zeros(n), y]
    u, v = 640 + 100 * xy[:, 0], 500 - 100 * (xy[:, 1] - hw + 6)
    return pd.DataFrame({"frame": np.arange(n), "track_id": 1, "player_id": "p1", "team": "light", "role": "player",
                         "x1": u - 15, "y1": v - 80, "x2": u + 15, "y2": v, "score": 0.9,
                         "x_m": xy[:, 0], "y_m": xy[:, 1]})


def test_a_wider_boards_contact_distance_ends_the_carry_forward_earlier() -> None:
    tr = _boards_run()
    frames = {}
    for bc in (0.3, 0.6):
        imp, _ = _candidates(tr, boards_contact_m=bc, boards_stop_candidates=False)
        b = imp[imp["kind"] == "player-boards"]
        assert len(b) == 1
        frames[bc] = int(b["frame"].iloc[0])
    # the run starts 1 m out (boards_distance_m); at 4 m/s the carry to 0.3 m takes ~5 frames, to 0.6 m ~3
    assert frames[0.6] < frames[0.3]
    assert frames[0.3] - frames[0.6] == pytest.approx(0.3 / 4.0 * FPS, abs=1)
