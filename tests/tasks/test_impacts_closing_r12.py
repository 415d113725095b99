"""Issue 6 round 12: closing velocity from pixels — rows behind a body in front left out of the
measurement windows (``fit_occlusion_iou``), the closing model's mean over the impact
parameter's uncertainty (``closing_geometry='posterior'``) and its own contact distance
(``closing_radius_m``)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest

from tasks.impacts import ImpactConfig, find_impacts
from tasks.impacts.core import _closing_by_impact_parameter
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0


def _occluded_approach(slide_m: float = 0.08, hidden_from: int = 24, contact: int = 30,
                       speed: float = 4.0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Light player 1 skates along +x at ``speed`` into dark player 2 (standing 0.5 m ahead of
    player 1's position at ``contact``). From ``hidden_from`` on, player 2's box is in front of
    player 1's (lower bottom edge, IoU ≈ 0.56) and player 1's measured position slides
    ``slide_m`` per frame towards player 2 — a merged box pulling the contact point. Positions
    carry 1 cm of noise."""
    rng = np.random.default_rng(12)
    f = np.arange(contact + 1)
    xa = -5.0 + speed * f / FPS
    slid = np.where(f >= hidden_from, slide_m * (f - hidden_from + 1), 0.0)
    xb = xa[-1] + 0.5
    a = pd.DataFrame({"frame": f, "track_id": 1, "team": "light", "role": "player",
                      "x_m": xa + slid + rng.normal(0, 0.01, len(f)), "y_m": rng.normal(0, 0.01, len(f)),
                      "x1": 100.0, "y1": 50.0, "x2": 120.0, "y2": 100.0})
    near = f >= hidden_from
    b = pd.DataFrame({"frame": f, "track_id": 2, "team": "dark", "role": "player",
                      "x_m": xb + rng.normal(0, 0.01, len(f)), "y_m": rng.normal(0, 0.01, len(f)),
                      "x1": np.where(near, 105.0, 300.0), "y1": 52.0, "x2": np.where(near, 125.0, 320.0),
                      "y2": 102.0})
    tr = pd.concat([a, b], ignore_index=True).assign(score=0.9)
    ev = pd.DataFrame({"event_id": ["e"], "game_id": ["g"], "frame": [contact], "player_a_track_id": [1],
                       "player_b_track_id": [2], "contact_type": ["shoulder"]})
    return tr, ev


def _measure(tr: pd.DataFrame, ev: pd.DataFrame, **kw: object) -> tuple[pd.Series, pd.DataFrame]:
    vel = estimate_velocities(tr, FPS, "kalman")
    imp, pim = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, foot_point="tracker", **kw)
    assert len(imp) == 1
    return imp.iloc[0], pim.set_index("side")


def test_rows_behind_a_body_in_front_are_left_out_and_the_clean_velocity_is_measured() -> None:
    tr, ev = _occluded_approach()
    row0, p0 = _measure(tr, ev)
    row1, p1 = _measure(tr, ev, fit_occlusion_iou=0.2)
    # the sliding rows bend the default fit: player 1 appears faster than 4 m/s
    assert p0.loc["a", "speed_mps"] > 4.3
    assert p1.loc["a", "speed_mps"] == pytest.approx(4.0, abs=0.1)
    assert row1["closing_velocity_mps"] == pytest.approx(4.0, abs=0.15)
    assert abs(row1["closing_velocity_mps"] - 4.0) < abs(row0["closing_velocity_mps"] - 4.0) - 0.3
    # fewer rows entered the fit (the 7 hidden ones are gone; the window reaches back instead)
    assert p1.loc["a", "n_frames_used"] <= p0.loc["a", "n_frames_used"]
    # player 2 (in front) keeps every row
    assert p1.loc["b", "n_frames_used"] == p0.loc["b", "n_frames_used"]


def test_the_occlusion_mask_changes_nothing_without_an_overlap_or_without_boxes() -> None:
    tr, ev = _occluded_approach(slide_m=0.0)
    tr_far = tr.assign(x1=np.where(tr["track_id"] == 2, 300.0, tr["x1"]),
                       x2=np.where(tr["track_id"] == 2, 320.0, tr["x2"]))
    r0, _ = _measure(tr_far, ev)
    r1, _ = _measure(tr_far, ev, fit_occlusion_iou=0.2)
    assert r1["closing_velocity_mps"] == pytest.approx(r0["closing_velocity_mps"], abs=1e-12)
    no_boxes = tr.drop(columns=["x1", "y1", "x2", "y2"])
    r2, _ = _measure(no_boxes, ev)
    r3, _ = _measure(no_boxes, ev, fit_occlusion_iou=0.2)
    assert r3["closing_velocity_mps"] == pytest.approx(r2["closing_velocity_mps"], abs=1e-12)


def _ip(offset_m: float, geometry: str, r: float = 0.6, bias_m: float = 0.1, n: int = 21,
        prior_sd: float | None = None) -> float:
    """Closing of a relative approach at 6 m/s along +x with a constant perpendicular offset."""
    fa = np.arange(n, dtype=np.int64)
    xa = np.stack([6.0 * fa / FPS, np.zeros(n)], axis=1)
    xb = np.stack([6.0 * (n - 1) / FPS + 0.5 * np.ones(n), offset_m * np.ones(n)], axis=1)
    closing, var = _closing_by_impact_parameter(fa, xa, fa, xb, n - 1, 20, np.array([6.0, 0.0]),
                                                np.eye(2) * 0.01, r, bias_m, 0.02, 0.02, None, "mean", geometry,
                                                prior_sd)
    assert math.isfinite(var) and var >= 0
    return closing


def test_posterior_geometry_matches_the_point_estimate_when_the_offset_is_certain() -> None:
    for off in (0.0, 0.2, 0.4):
        point = _ip(off, "point", bias_m=0.0)
        post = _ip(off, "posterior", bias_m=0.0)
        assert post == pytest.approx(point, rel=0.02, abs=0.05)
    assert _ip(0.0, "point", bias_m=0.0) == pytest.approx(6.0, abs=1e-6)


def test_posterior_geometry_never_calls_a_known_touch_a_miss_and_falls_with_the_offset() -> None:
    # an offset at or beyond the contact distance: the point estimate says "miss" (0)
    assert _ip(0.7, "point") == 0.0
    post = [_ip(off, "posterior") for off in (0.0, 0.2, 0.4, 0.55, 0.7)]
    assert 0.0 < post[-1] < 6.0
    assert all(x > y for x, y in itertools.pairwise(post))
    # the offset's uncertainty (2 · bias²) lowers a head-on closing only a little
    assert 5.5 < post[0] <= 6.0
    # a prior towards head-on raises a grazing estimate, and a tight one pulls it towards |dv|
    assert _ip(0.5, "posterior", prior_sd=0.3) > _ip(0.5, "posterior") + 0.3
    assert _ip(0.5, "posterior", prior_sd=0.05) > 5.8


def test_the_closing_radius_sets_the_models_contact_distance_only() -> None:
    c6 = _ip(0.3, "point", r=0.6, bias_m=0.0)
    c45 = _ip(0.3, "point", r=0.45, bias_m=0.0)
    assert c6 == pytest.approx(6.0 * math.sqrt(1 - 0.25), rel=0.01)
    assert c45 == pytest.approx(6.0 * math.sqrt(1 - (0.3 / 0.45) ** 2), rel=0.01)
    tr, ev = _occluded_approach(slide_m=0.0)
    tr.loc[tr["track_id"] == 2, "y_m"] += 0.3
    base, _ = _measure(tr, ev, closing_method="impact_parameter")
    via_closing, _ = _measure(tr, ev, closing_method="impact_parameter", closing_radius_m=0.45)
    via_contact, _ = _measure(tr, ev, closing_method="impact_parameter", contact_radius_m=0.45)
    assert via_closing["closing_velocity_mps"] == pytest.approx(via_contact["closing_velocity_mps"], abs=1e-12)
    assert via_closing["closing_velocity_mps"] < base["closing_velocity_mps"] - 0.2


@pytest.mark.parametrize("kw", [{"fit_occlusion_iou": 0.0}, {"fit_occlusion_iou": -0.1},
                                {"fit_occlusion_iou": math.nan}, {"closing_radius_m": 0.0},
                                {"closing_geometry": "mean"}])
def test_invalid_round12_options_are_refused(kw: dict[str, object]) -> None:
    with pytest.raises(VelocityArgumentError):
        ImpactConfig(**kw)  # type: ignore[arg-type]


def test_round12_defaults_are_off() -> None:
    cfg = ImpactConfig()
    assert cfg.fit_occlusion_iou is None and cfg.closing_radius_m is None and cfg.closing_geometry == "point"
    assert cfg.closing_prior_sd is None and cfg.candidate_closing


def _head_on(n: int = 60, contact: int = 20) -> pd.DataFrame:
    """Two opponents meet head-on (4 m/s each along x, 0.15 m apart in y) and bounce back at
    1 m/s; positions with 1 cm noise, boxes far apart."""
    rng = np.random.default_rng(3)
    f = np.arange(n)
    t = (f - contact) / FPS
    xa = np.where(t <= 0, -0.3 + 4.0 * t, -0.3 - 1.0 * t)
    xb = np.where(t <= 0, 0.3 - 4.0 * t, 0.3 + 1.0 * t)
    rows = []
    for tid, team, x, y, u in ((1, "light", xa, 0.0, 100.0), (2, "dark", xb, 0.15, 400.0)):
        rows.append(pd.DataFrame({"frame": f, "track_id": tid, "team": team, "role": "player",
                                  "x_m": x + rng.normal(0, 0.01, n), "y_m": y + rng.normal(0, 0.01, n),
                                  "x1": u, "y1": 50.0, "x2": u + 20, "y2": 100.0}))
    return pd.concat(rows, ignore_index=True).assign(score=0.9)


def test_candidate_closing_false_keeps_the_candidates_and_changes_the_upstream_event_only() -> None:
    tr = _head_on()
    vel = estimate_velocities(tr, FPS, "kalman")
    ev = pd.DataFrame({"event_id": ["e"], "game_id": ["g"], "frame": [20], "player_a_track_id": [1],
                       "player_b_track_id": [2], "contact_type": ["shoulder"]})
    kw = {"foot_point": "tracker", "dedupe_window_s": None}
    opts = {"pre_inlier_m": 0.5, "closing_geometry": "posterior"}
    base, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", **kw)
    every, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", **kw, **opts)
    upstream_only, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", **kw, **opts, candidate_closing=False)
    cand = base[base["source"] == "candidate"]
    assert len(cand) >= 1
    pd.testing.assert_frame_equal(upstream_only[upstream_only["source"] == "candidate"].reset_index(drop=True),
                                  cand.reset_index(drop=True))
    # with the options on everywhere the candidates' closings move too
    moved = every[every["source"] == "candidate"]["closing_velocity_mps"].to_numpy()
    assert not np.allclose(moved, cand["closing_velocity_mps"].to_numpy())
    up = [df[df["source"] == "upstream"]["closing_velocity_mps"].iloc[0] for df in (base, every, upstream_only)]
    assert up[1] == pytest.approx(up[2], abs=1e-12)
    assert up[1] != pytest.approx(up[0], abs=1e-3)
