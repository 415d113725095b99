"""Issue 6 round 9: candidate features and the second-stage candidate scorer."""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tasks.impacts import ImpactConfig, candidate_features, find_impacts
from tasks.impacts.scorer import (
    FEATURES,
    ImpactScorer,
    ScorerError,
    feature_matrix,
    feature_vector,
    fit_logistic,
    load_scorer,
)
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0
E = 0.5
LOOSE = {"min_impulse_ratio": 0.0, "max_miss_distance_m": None, "max_brake_ratio": None}


def _track(tid: int, team: str, xy: np.ndarray, frames: np.ndarray) -> pd.DataFrame:
    u, v = 640 + 20 * xy[:, 0], 500 - 20 * xy[:, 1]
    return pd.DataFrame({
        "frame": frames, "track_id": tid, "player_id": f"p{tid}", "team": team, "role": "player",
        "x1": u - 15, "y1": v - 80, "x2": u + 15, "y2": v, "score": 0.9, "x_m": xy[:, 0], "y_m": xy[:, 1],
    })


def _paths(p0b: tuple[float, float], va: tuple[float, float] = (5.0, 0.0), vb: tuple[float, float] = (-3.0, 0.0),
           hit: bool = True, n: int = 90, contact_m: float = 0.56, seed: int = 0) -> pd.DataFrame:
    """Player 1 from (−4, 0) and player 2 from ``p0b`` at constant velocity; with ``hit`` an
    equal-mass collision (restitution E) when the centres come within ``contact_m``."""
    rng = np.random.default_rng(seed)
    va_, vb_ = np.asarray(va, float), np.asarray(vb, float)
    a, b = np.zeros((n, 2)), np.zeros((n, 2))
    a[0], b[0] = (-4.0, 0.0), p0b
    done = False
    for k in range(1, n):
        a[k], b[k] = a[k - 1] + va_ / FPS, b[k - 1] + vb_ / FPS
        d = b[k] - a[k]
        if hit and not done and np.hypot(*d) <= contact_m:
            done = True
            u = d / np.hypot(*d)
            c = float((va_ - vb_) @ u)
            va_, vb_ = va_ - (1 + E) * c / 2 * u, vb_ + (1 + E) * c / 2 * u
    fr = np.arange(n)
    return pd.concat([_track(1, "light", a + rng.normal(0, 0.01, a.shape), fr),
                      _track(2, "dark", b + rng.normal(0, 0.01, b.shape), fr)], ignore_index=True)


def _run(tracks: pd.DataFrame, **kw: object) -> pd.DataFrame:
    vel = estimate_velocities(tracks, FPS, "kalman")
    imp, _ = find_impacts(tracks, vel, FPS, NHL, game_id="g", **kw)  # type: ignore[arg-type]
    return imp


def _features(tracks: pd.DataFrame) -> pd.DataFrame:
    fe = candidate_features(_run(tracks, **LOOSE))
    return fe[fe["kind"] == "player-player"]


def test_candidate_features_of_a_collision_and_of_a_near_pass() -> None:
    hit = _features(_paths((4.0, 0.0)))
    miss = _features(_paths((4.0, 0.7), hit=False))  # centres pass 0.7 m apart, no velocity change
    assert len(hit) >= 1 and len(miss) >= 1
    h, m = hit.iloc[0], miss.iloc[0]
    assert h["rule"] == "pair" and not h["is_boards"]
    assert h["closing_mps"] == pytest.approx(8.0, abs=0.5)
    assert h["impulse_ratio"] == pytest.approx(1 + E, abs=0.2) and m["impulse_ratio"] < 0.3
    assert h["delta_rel_mps"] == pytest.approx((1 + E) * 8.0, abs=1.5) and m["delta_rel_mps"] < 2.0
    assert h["post_closing_mps"] < -2.0  # the pair separates along the line of centres after a hit
    assert m["min_seen_distance_m"] == pytest.approx(0.7, abs=0.1)
    # the rear box is masked while the boxes overlap at contact (occlusion_iou): a short gap
    assert 0 <= h["gap_frames"] <= 3 and h["interp_rows"] == 0 and 80 <= h["track_rows"] <= 90
    assert h["speed_max_mps"] == pytest.approx(5.0, abs=0.3) and h["speed_min_mps"] == pytest.approx(3.0, abs=0.3)
    assert math.isnan(h["probability"])  # no scorer
    x = feature_vector(h.to_dict())
    assert x.shape == (len(FEATURES),) and np.isfinite(x).all()
    assert x[FEATURES.index("rule_pair")] == 1.0 and x[FEATURES.index("impulse_missing")] == 0.0


def test_missing_values_become_indicators_and_an_unknown_rule_is_refused() -> None:
    x = feature_vector({"rule": "merge", "closing_mps": 3.0, "relative_speed_mps": 4.0, "impulse_ratio": float("nan")})
    assert np.isfinite(x).all()
    assert x[FEATURES.index("impulse_missing")] == 1.0 and x[FEATURES.index("log_impulse_ratio")] == 0.0
    assert x[FEATURES.index("rule_merge")] == 1.0 and x[FEATURES.index("closing_cos")] == pytest.approx(0.75)
    with pytest.raises(ScorerError, match="unknown candidate rule"):
        feature_vector({"rule": "teleport"})


@lru_cache(maxsize=1)
def _constructed_set() -> tuple[np.ndarray, np.ndarray]:
    """4 constructed hits and 4 near passes (0.65–0.8 m apart), features of every candidate (cached)."""
    rows, y = [], []
    for i, (dy, vb) in enumerate([(0.0, (-3.0, 0.0)), (0.2, (-2.0, 0.0)), (0.3, (-4.0, 0.5)), (0.1, (0.0, 0.0))]):
        for hit, off in ((True, dy), (False, 0.65 + 0.05 * i)):
            fe = _features(_paths((4.0, off), vb=vb, hit=hit, seed=i))
            rows += fe.to_dict("records")
            y += [float(hit)] * len(fe)
    return feature_matrix(rows), np.asarray(y)


def test_a_scorer_fitted_on_constructed_hits_and_passes_separates_them() -> None:
    X, y = _constructed_set()
    assert 0 < y.sum() < len(y)
    sc = ImpactScorer.fit(X, y, l2=0.1)
    p = sc.proba(X)
    assert p[y == 1].min() > 0.5 > p[y == 0].max()


def test_fit_logistic_recovers_the_direction_of_a_noisy_linear_rule() -> None:
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 3))
    y = (rng.uniform(size=400) < 1 / (1 + np.exp(-(2 * X[:, 0] - X[:, 1])))).astype(float)
    beta, _ = fit_logistic(X, y, l2=1.0)
    assert beta[0] > 1.0 and beta[1] < -0.4 and abs(beta[2]) < 0.3
    with pytest.raises(ScorerError, match="labels"):
        fit_logistic(X, y * 2, l2=1.0)


def _toy_scorer(threshold: float = 0.5) -> ImpactScorer:
    X, y = _constructed_set()
    return ImpactScorer.fit(X, y, l2=0.1, threshold=threshold, generation={**LOOSE, "stop_candidates": True})


def test_find_impacts_with_a_scorer_keeps_the_hit_drops_the_pass_and_reports_its_probability(tmp_path: Path) -> None:
    path = _toy_scorer().save(tmp_path / "s.json")
    both = pd.concat([_paths((4.0, 0.0)), _paths((4.0, 0.7), hit=False).assign(
        track_id=lambda d: d["track_id"] + 10, player_id=lambda d: d["player_id"] + "x",
        frame=lambda d: d["frame"] + 100)], ignore_index=True)
    plain = _run(both, **LOOSE)
    assert (plain["kind"] == "player-player").sum() == 2
    scored = _run(both, scorer=str(path))
    pp = scored[scored["kind"] == "player-player"]
    assert list(pp["track_a"]) == [1]
    fe = candidate_features(scored)
    kept = fe[fe["impact_id"].isin(pp["impact_id"])]
    assert pp["confidence"].iloc[0] == pytest.approx(kept["probability"].iloc[0]) and pp["confidence"].iloc[0] > 0.5
    assert fe["probability"].notna().all()
    # the attrs stay JSON-serialisable (DataFrame.to_parquet writes them)
    assert json.loads(json.dumps(scored.attrs["candidate_features"]))[0]["impact_id"] == fe["impact_id"].iloc[0]
    # the threshold override keeps every candidate
    assert (_run(both, scorer=str(path), scorer_threshold=0.0)["kind"] == "player-player").sum() == 2


def test_scorer_files_round_trip_and_bad_files_are_refused(tmp_path: Path) -> None:
    sc = _toy_scorer(0.3)
    path = sc.save(tmp_path / "s.json")
    back = load_scorer(path)
    X, _ = _constructed_set()
    assert back.threshold == 0.3 and np.allclose(back.proba(X), sc.proba(X))
    with pytest.raises(ScorerError, match="not found"):
        load_scorer(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ScorerError, match="not readable"):
        load_scorer(tmp_path / "bad.json")
    blob = json.loads(path.read_text())
    blob["payload"]["coef"][0] += 1.0
    (tmp_path / "edited.json").write_text(json.dumps(blob))
    with pytest.raises(ScorerError, match="checksum"):
        load_scorer(tmp_path / "edited.json")
    blob = json.loads(path.read_text())
    blob["version"] = 99
    (tmp_path / "v99.json").write_text(json.dumps(blob))
    with pytest.raises(ScorerError, match="version 99"):
        load_scorer(tmp_path / "v99.json")
    blob = json.loads(path.read_text())
    blob["format"] = "something-else"
    (tmp_path / "fmt.json").write_text(json.dumps(blob))
    with pytest.raises(ScorerError, match="not a rinkflow-impact-scorer"):
        load_scorer(tmp_path / "fmt.json")
    from tasks.impacts.scorer import _digest

    blob = json.loads(path.read_text())
    blob["payload"]["features"] = blob["payload"]["features"][:-1]
    blob["sha256"] = _digest(blob["payload"])
    (tmp_path / "feat.json").write_text(json.dumps(blob))
    with pytest.raises(ScorerError, match="trained on features"):
        load_scorer(tmp_path / "feat.json")
    blob = json.loads(path.read_text())
    blob["payload"]["generation"] = {"no_such_field": 1}
    blob["sha256"] = _digest(blob["payload"])
    (tmp_path / "gen.json").write_text(json.dumps(blob))
    with pytest.raises(ScorerError, match="unknown ImpactConfig field"):
        _run(_paths((4.0, 0.0)), scorer=str(tmp_path / "gen.json"))


@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_impact_config_rejects_a_bad_scorer_threshold(value: float) -> None:
    with pytest.raises(VelocityArgumentError, match="scorer_threshold"):
        ImpactConfig(scorer_threshold=value)


def test_dedupe_by_confidence_keeps_the_most_probable_repeat() -> None:
    from tasks.impacts.core import dedupe_impacts

    rows = [{"impact_id": f"c{f}", "frame": f, "kind": "player-player", "source": "candidate", "track_a": 1,
             "track_b": 2, "player_a": None, "player_b": None, "confidence": c} for f, c in ((100, 0.2), (108, 0.9))]
    assert [r["impact_id"] for r in dedupe_impacts(rows, 15)[0]] == ["c100"]
    assert [r["impact_id"] for r in dedupe_impacts(rows, 15, by="confidence")[0]] == ["c108"]
    with pytest.raises(VelocityArgumentError, match="by"):
        dedupe_impacts(rows, 15, by="size")
