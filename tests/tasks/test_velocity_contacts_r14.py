"""Round 14 (issue 6): contact frames found from the tracks (``tasks.velocity.contacts``) and
the opt-in velocity-jump variance at them (``VelocityConfig.contact_v_sd_mps``), on
constructed tracks with known contacts and speeds."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import pytest

from tasks.errors import VelocityError
from tasks.rink import NHL
from tasks.velocity import VelocityConfig, estimate_tracks, estimate_velocities
from tasks.velocity.contacts import contact_events, contact_jump_variance
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0


def _table(tracks: dict[int, tuple[np.ndarray, np.ndarray]], teams: dict[int, str] | None = None) -> pd.DataFrame:
    """Smoothed-table rows from exact positions: velocities by central differences."""
    parts = []
    for tid, (f, xy) in tracks.items():
        v = np.gradient(xy, 1.0 / FPS, axis=0)
        parts.append(pd.DataFrame({"frame": f, "track_id": tid, "x_m": xy[:, 0], "y_m": xy[:, 1],
                                   "vx_mps": v[:, 0], "vy_mps": v[:, 1],
                                   "team": (teams or {}).get(tid, "none")}))
    return pd.concat(parts, ignore_index=True)


def _line(x0: float, y0: float, vx: float, vy: float, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    f = np.arange(n)
    t = f / FPS
    return f, np.stack([x0 + vx * t, y0 + vy * t], axis=1)


def test_two_skaters_closing_give_one_event_each_at_the_first_close_frame() -> None:
    # A at x = −3 + 3t, B at x = +3 − 3t: 6 m apart closing at 6 m/s → 1 m apart at t = 5/6 s
    tab = _table({1: _line(-3.0, 0.0, 3.0, 0.0), 2: _line(3.0, 0.0, -3.0, 0.0)})
    ev = contact_events(tab, dist_m=1.0)
    assert len(ev) == 2
    assert set(ev["track_id"]) == {1, 2} and set(ev["other"]) == {1, 2}
    first_close = int(np.ceil(5 / 6 * FPS))  # 25: the first frame with distance ≤ 1 m
    assert (ev["frame"] == first_close).all()
    assert np.allclose(ev["closing_mps"], 6.0)
    assert (ev["kind"] == "player").all() and (ev["distance_m"] <= 1.0).all()


def test_receding_or_far_apart_tracks_give_no_event() -> None:
    # start together, move apart at 4 m/s: close at the start but not approaching
    apart = _table({1: _line(0.0, 0.0, -2.0, 0.0), 2: _line(0.3, 0.0, 2.0, 0.0)})
    assert len(contact_events(apart, dist_m=1.0, closing_mps=0.0)) == 0
    # a slow approach (0.3 m/s) counts only below that threshold
    slow = _table({1: _line(-1.5, 0.0, 0.15, 0.0), 2: _line(1.5, 0.0, -0.15, 0.0), 3: _line(0.0, 9.0, 0.0, 0.0)})
    assert len(contact_events(slow, dist_m=1.0, closing_mps=0.5)) == 0
    ev = contact_events(slow, dist_m=2.5, closing_mps=0.2)
    assert len(ev) == 2 and np.allclose(ev["closing_mps"], 0.3)
    far = _table({1: _line(0.0, 0.0, 1.0, 0.0), 2: _line(0.0, 5.0, 1.0, 0.0)})
    assert len(contact_events(far)) == 0


def test_teams_opposite_drops_teammates_but_not_unlabelled_tracks() -> None:
    tr = {1: _line(-3.0, 0.0, 3.0, 0.0), 2: _line(3.0, 0.0, -3.0, 0.0)}
    same = _table(tr, {1: "light", 2: "light"})
    assert len(contact_events(same, teams="any")) == 2
    assert len(contact_events(same, teams="opposite")) == 0
    assert len(contact_events(_table(tr, {1: "light", 2: "dark"}), teams="opposite")) == 2
    assert len(contact_events(_table(tr, {1: "light", 2: "none"}), teams="opposite")) == 2


def test_a_second_approach_after_a_short_separation_is_the_same_contact() -> None:
    # B at rest at the origin; A crosses it at 3 m/s, turns back at once and crosses again:
    # two runs of close frames 2 apart merge (merge_gap 3) but not at merge_gap 0
    f = np.arange(80)
    x = np.where(f < 40, -4.0 + 3.0 * f / FPS, -4.0 + 3.0 * 40 / FPS - 3.0 * (f - 40) / FPS)
    a = np.stack([x, np.full(len(f), 0.9)], axis=1)
    b = np.stack([np.full(len(f), -0.3), np.zeros(len(f))], axis=1)
    tab = _table({1: (f, a), 2: (f, b)})
    one = contact_events(tab, dist_m=1.0, closing_mps=0.5, merge_gap=40)
    assert len(one) == 2  # one contact, two rows
    many = contact_events(tab, dist_m=1.0, closing_mps=0.0, merge_gap=0)
    assert len(many) >= 2 and many["frame"].min() == one["frame"].min()


def test_boards_events_only_when_moving_towards_the_boards() -> None:
    hw = NHL.half_width_m
    towards = _table({7: _line(0.0, hw - 3.0, 0.0, 4.0, n=30)})  # reaches hw − 0.5 m at t = 0.625 s
    ev = contact_events(towards, boards_m=0.5)
    assert len(ev) == 1 and ev["kind"].iloc[0] == "boards" and ev["other"].iloc[0] is None
    assert ev["frame"].iloc[0] == int(np.ceil(2.5 / 4.0 * FPS))
    assert np.isclose(ev["closing_mps"].iloc[0], 4.0)
    along = _table({7: _line(-5.0, hw - 0.3, 4.0, 0.0, n=30)})
    assert len(contact_events(along, boards_m=0.5)) == 0
    assert len(contact_events(towards)) == 0  # boards off by default


def test_jump_variance_spreads_each_event_over_its_window() -> None:
    ev = pd.DataFrame({"track_id": ["a", "a"], "frame": [10, 30]})
    fr = [np.arange(0, 40), np.arange(0, 40)]
    jv = contact_jump_variance(fr, ["a", "b"], ev, v_sd_mps=3.0, spread=2)
    assert jv[1] is None
    a = jv[0]
    assert a is not None
    assert np.isclose(a.sum(), 2 * 9.0)
    assert np.allclose(a[8:13], 9.0 / 5) and a[:8].sum() == 0 and a[13:28].sum() == 0
    # rows missing from the track simply get nothing
    sparse = contact_jump_variance([np.array([0, 9, 10, 20])], ["a"], ev, v_sd_mps=3.0, spread=2)[0]
    assert sparse is not None and np.allclose(sparse, [0, 9.0 / 5, 9.0 / 5, 0])


def _collision(rng: np.random.Generator, n: int = 120, hit: int = 60, sigma: float = 0.04) -> tuple[pd.DataFrame, dict[int, np.ndarray]]:
    """Two skaters meet head-on at frame ``hit``: 6 m/s each, then both drop to 1 m/s, bouncing
    back (a collision). Noisy positions, exact speeds."""
    f = np.arange(n)
    speed = np.where(f < hit, 6.0, 1.0)
    vx = np.where(f < hit, 6.0, -1.0)
    x = np.concatenate([[0.0], np.cumsum(vx[:-1] / FPS)])
    x = x - x[hit] - 0.35  # A's centre 0.35 m short of the meeting point at the hit
    rows = []
    for tid, sgn in ((1, 1.0), (2, -1.0)):
        xy = np.stack([sgn * x, np.zeros(n)], axis=1) + rng.normal(0, sigma, (n, 2))
        rows.append(pd.DataFrame({"frame": f, "track_id": tid, "x_m": xy[:, 0], "y_m": xy[:, 1]}))
    return pd.concat(rows, ignore_index=True), {1: speed, 2: speed}


def test_contact_jump_keeps_the_collision_a_step() -> None:
    errs: dict[str, list[float]] = {"off": [], "on": []}
    far: dict[str, list[float]] = {"off": [], "on": []}
    for seed in range(6):
        tab, speed = _collision(np.random.default_rng(seed))
        for name, sd in (("off", None), ("on", 5.0)):
            # closing 0.5: this constructed pair's smoothed centres come within 1 m only two
            # frames after the hit, when their smoothed closing is 1.8 m/s, below the 2.0 default
            v = estimate_velocities(tab, FPS, q=0.6, contact_v_sd_mps=sd, contact_closing_mps=0.5)
            for tid, s in speed.items():
                g = v[v.track_id == tid].sort_values("frame")
                e = np.abs(g["speed_mps"].to_numpy() - s)
                errs[name].append(float(e[45:75].mean()))
                far[name].append(float(e[5:30].mean()))
    assert np.mean(errs["on"]) < 0.6 * np.mean(errs["off"])
    assert np.mean(far["on"]) <= np.mean(far["off"]) + 0.02


def test_on_by_default_for_kalman_and_none_restores_090() -> None:
    tab, _ = _collision(np.random.default_rng(1))
    # 0.10.0: "auto" is 2.0 with the Kalman smoother, off for other methods and for Student-t
    assert VelocityConfig().contact_v_sd_mps == 2.0
    assert VelocityConfig(method="savgol").contact_v_sd_mps is None
    assert VelocityConfig(process_dof=3.0).contact_v_sd_mps is None
    assert VelocityConfig().contact_closing_mps == 2.0 and VelocityConfig().contact_teams == "opposite"
    base = estimate_velocities(tab, FPS, contact_v_sd_mps=None)
    off = estimate_velocities(tab, FPS, contact_v_sd_mps=None, contact_dist_m=3.0)
    pd.testing.assert_frame_equal(base, off)
    # far-apart skaters: the default finds nothing and changes nothing
    sep = tab.assign(y_m=np.where(tab.track_id == 2, tab.y_m + 10.0, tab.y_m))
    pd.testing.assert_frame_equal(estimate_velocities(sep, FPS), estimate_velocities(sep, FPS, contact_v_sd_mps=None))
    # with a contact, rows far from it barely move and the others do
    on = estimate_velocities(tab, FPS, contact_v_sd_mps=5.0, contact_closing_mps=0.5)
    d = np.abs(on["speed_mps"].to_numpy() - base["speed_mps"].to_numpy())
    near = np.abs(on["frame"].to_numpy() - 60) <= 10
    assert d[near].max() > 0.5 and d[on["frame"].to_numpy() < 10].max() < 0.05
    # the default's velocity allowance (2 m/s) acts wherever its contact rule fires
    found = estimate_velocities(tab, FPS, contact_closing_mps=0.5)
    assert np.abs(found["speed_mps"].to_numpy() - base["speed_mps"].to_numpy())[near].max() > 0.2


def test_estimate_tracks_v_jump_var_checks() -> None:
    f = np.arange(30)
    xy = np.stack([f / FPS, np.zeros(30)], axis=1)
    with pytest.raises(VelocityError):
        estimate_tracks([(f, xy, None)], FPS, VelocityConfig(), v_jump_var=[np.zeros(29)])
    with pytest.raises(VelocityError):
        estimate_tracks([(f, xy, None)], FPS, VelocityConfig(), v_jump_var=[None, None])
    with pytest.raises(VelocityError):
        estimate_tracks([(f, xy, None)], FPS, VelocityConfig(), v_jump_var=[np.full(30, -1.0)])
    a = estimate_tracks([(f, xy, None)], FPS, VelocityConfig())[0]
    b = estimate_tracks([(f, xy, None)], FPS, VelocityConfig(), v_jump_var=[np.zeros(30)])[0]
    assert np.array_equal(a.v_mps, b.v_mps)


@pytest.mark.parametrize("kw", [
    {"contact_v_sd_mps": 0.0}, {"contact_v_sd_mps": 2.0, "method": "savgol"}, {"contact_dist_m": 0.0},
    {"contact_v_sd_mps": "yes"},
    {"contact_closing_mps": -1.0}, {"contact_spread": -1}, {"contact_teams": "same"}, {"contact_boards_m": 0.0},
    {"contact_v_sd_mps": 2.0, "process_dof": 3.0},
])
def test_config_argument_checks(kw: dict[str, object]) -> None:
    with pytest.raises(VelocityArgumentError):
        VelocityConfig(**kw)  # type: ignore[arg-type]


def test_contact_events_argument_checks() -> None:
    tab = _table({1: _line(0.0, 0.0, 1.0, 0.0)})
    bad: list[dict[str, Any]] = [{"dist_m": 0.0}, {"closing_mps": -0.1}, {"teams": "x"}, {"boards_m": -1.0},
                                 {"merge_gap": -1}]
    for kw in bad:
        with pytest.raises(VelocityArgumentError):
            contact_events(tab, **kw)
    with pytest.raises(VelocityArgumentError):
        contact_events(tab.drop(columns=["vx_mps"]))
    assert len(contact_events(tab.iloc[:0])) == 0


def test_front_cover_counts_only_boxes_in_front_on_the_same_frame() -> None:
    from tasks.velocity.contacts import front_cover

    frames = np.array([0, 0, 1, 0])
    tids = np.array(["a", "b", "b", "a"])
    boxes = np.array([
        [0.0, 0.0, 10.0, 20.0],  # a: lower half y 10..20, area 100
        [5.0, 12.0, 15.0, 25.0],  # b in front (bottom 25 ≥ 20): covers x 5..10, y 12..20 → 40
        [0.0, 0.0, 10.0, 20.0],  # b on another frame: nothing
        [np.nan, 0.0, 1.0, 1.0],  # a non-finite box
    ])
    c = front_cover(frames, tids, boxes)
    assert np.allclose(c, [0.4, 0.0, 0.0, 0.0])
    # the same track twice on one frame never covers itself
    assert np.allclose(front_cover([0, 0], ["a", "a"], boxes[:2]), [0.0, 0.0])
    with pytest.raises(VelocityArgumentError):
        front_cover([0], ["a", "b"], boxes[:2])


def _box_table(rng: np.random.Generator, n: int = 90) -> tuple[pd.DataFrame, np.ndarray]:
    """Two players (boxes, px) on an H that maps 1 px to 0.05 m: A skates right at 3 m/s, B
    stands still and is passed in front of by A during frames 30–59 (A's box bottom below B's)."""
    f = np.arange(n)
    xa = 100.0 + 60.0 * f / FPS + rng.normal(0, 1.0, n)  # 60 px/s = 3 m/s
    xb = np.full(n, 190.0) + rng.normal(0, 1.0, n)
    a = pd.DataFrame({"frame": f, "track_id": 1, "x1": xa - 10, "y1": 170.0, "x2": xa + 10, "y2": 220.0})
    b = pd.DataFrame({"frame": f, "track_id": 2, "x1": xb - 10, "y1": 150.0, "x2": xb + 10, "y2": 200.0})
    tab = pd.concat([a, b], ignore_index=True)
    tab["x_m"], tab["y_m"] = 0.0, 0.0
    H = np.broadcast_to(np.diag([0.05, 0.05, 1.0]), (n, 3, 3)).copy()
    return tab, H


def test_occlusion_sigma_gain_widens_only_the_covered_rows() -> None:
    tab, H = _box_table(np.random.default_rng(0))
    base = estimate_velocities(tab, FPS, H=H, occlusion_sigma_gain=None)
    pd.testing.assert_frame_equal(base, estimate_velocities(tab, FPS, H=H, occlusion_sigma_gain=0.0))
    # 0.10.0: "auto" is a gain of 2 with the Kalman smoother
    pd.testing.assert_frame_equal(estimate_velocities(tab, FPS, H=H),
                                  estimate_velocities(tab, FPS, H=H, occlusion_sigma_gain=2.0))
    on = estimate_velocities(tab, FPS, H=H, occlusion_sigma_gain=4.0)
    from tasks.velocity.contacts import front_cover

    srt = tab.sort_values(["track_id", "frame"]).reset_index(drop=True)
    cover = front_cover(srt["frame"], srt["track_id"], srt[["x1", "y1", "x2", "y2"]].to_numpy())
    assert (cover[srt.track_id == 2] > 0).sum() > 5 and (cover[srt.track_id == 1] == 0).all()
    wider = on["speed_ci95_mps"].to_numpy() > base["speed_ci95_mps"].to_numpy() + 1e-9
    b_rows = (on.track_id == 2).to_numpy()
    assert wider[b_rows & (cover > 0.2)].all()
    assert np.allclose(on.loc[on.track_id == 1, "speed_mps"], base.loc[base.track_id == 1, "speed_mps"])
    with pytest.raises(VelocityArgumentError):
        estimate_velocities(tab, FPS, H=H, occlusion_sigma_gain=-1.0)
