"""Impacts where the tracks have gaps at the contact (issue 6 round 4): a track that stops on
its way into the boards, one that stops beside an approaching opponent, gaps bridged by
interpolated rows, and bounded intervals for a grazing approach."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from tasks.errors import RinkflowError
from tasks.impacts import ImpactConfig, find_impacts
from tasks.impacts.core import _closing_by_impact_parameter, disappearance_candidates
from tasks.rink import NHL
from tasks.velocity import estimate_velocities

FPS = 30.0


def _boards_stop(n: int = 60, vy: float = -5.0, stop_short_m: float = 1.6, seed: int = 2) -> tuple[pd.DataFrame, int]:
    """A player at (0.5, vy) m/s into the near boards; the track's rows stop ``stop_short_m``
    before the boards (lost there) and resume 20 frames later, after the contact."""
    rng = np.random.default_rng(seed)
    wall = -NHL.half_width_m
    t = np.arange(n) / FPS
    y = wall + 0.3 - vy * (t - t[-1] / 2)
    y = np.maximum(wall + 0.3, wall + 0.3 + (-vy) * (t[n // 2] - t))  # reaches the boards at n // 2
    xy = np.stack([0.5 * t, y], axis=1) + rng.normal(0, 0.02, (n, 2))
    keep = (y > wall + 0.3 + stop_short_m) | (np.arange(n) > n // 2 + 12)
    tr = pd.DataFrame({"frame": np.arange(n)[keep], "track_id": 4, "player_id": 4, "team": "light",
                       "role": "player", "x_m": xy[keep, 0], "y_m": xy[keep, 1], "score": 0.9})
    contact = n // 2 - 1  # the oracle's boards frame: the one before contact
    return tr, contact


def test_a_track_lost_on_its_way_into_the_boards_is_a_boards_candidate_near_the_contact() -> None:
    tr, contact = _boards_stop()
    vel = estimate_velocities(tr, FPS, "kalman")
    on, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities")
    off, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities",
                          boards_stop_candidates=False)
    boards = on[on["kind"] == "player-boards"]
    assert len(boards) == 1 and abs(int(boards["frame"].iloc[0]) - contact) <= 3
    assert boards["closing_velocity_mps"].iloc[0] == pytest.approx(5.0, abs=0.5)
    assert (off["kind"] == "player-boards").sum() == 0


def test_a_track_lost_far_from_the_boards_or_moving_away_is_no_boards_candidate() -> None:
    for kw in ({"stop_short_m": 4.0}, {"vy": 0.0}):
        tr, _ = _boards_stop(**kw)  # type: ignore[arg-type]
        vel = estimate_velocities(tr, FPS, "kalman")
        out, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", candidate_source="velocities")
        assert (out["kind"] == "player-boards").sum() == 0, kw


def _pair_stop(stop_frame: int = 30, n: int = 60, closing: float = 6.0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Light player 1 skates at ``closing`` m/s into dark player 2 (standing); player 1's
    track stops at ``stop_frame``, 0.8 m from player 2 (hidden behind him)."""
    t = np.arange(n)
    xa = -0.8 - closing * (stop_frame - t) / FPS
    rows = [pd.DataFrame({"frame": t[: stop_frame + 1], "track_id": 1, "team": "light", "role": "player",
                          "x_m": xa[: stop_frame + 1], "y_m": 0.0}),
            pd.DataFrame({"frame": t, "track_id": 2, "team": "dark", "role": "player", "x_m": 0.0, "y_m": 0.0})]
    tr = pd.concat(rows, ignore_index=True)
    tr["vx_mps"] = np.where(tr["track_id"] == 1, closing, 0.0)
    tr["vy_mps"] = 0.0
    meta = tr.groupby("track_id", as_index=False)[["team", "role"]].first()
    return tr.drop(columns=["team", "role"]), meta


def test_a_track_that_stops_beside_a_closing_opponent_is_a_contact_candidate_at_the_stop() -> None:
    tr, meta = _pair_stop()
    assert disappearance_candidates(tr, meta, ImpactConfig()) == [(30, 30, 1, 2)]
    # standing still beside the opponent, or stopping at the end of the clip: no candidate
    tr0, meta0 = _pair_stop(closing=0.0)
    assert disappearance_candidates(tr0, meta0, ImpactConfig()) == []
    tr1, meta1 = _pair_stop(stop_frame=57)
    assert disappearance_candidates(tr1, meta1, ImpactConfig()) == []
    # teammates are skipped with opposing_only
    tr2, meta2 = _pair_stop()
    meta2["team"] = "light"
    assert disappearance_candidates(tr2, meta2, ImpactConfig()) == []


def _interp_pair(bogus: float) -> pd.DataFrame:
    """Two opponents meeting at frame 30 (a at 4 m/s along x, b standing); a's rows 27–33 are
    flagged interpolated and displaced by ``bogus`` m in y."""
    n = 60
    t = np.arange(n)
    xa = -0.5 + 4.0 * (t - 30) / FPS
    xa[30:] = -0.5 - 1.0 * (t[30:] - 30) / FPS
    ya = np.zeros(n)
    interp = (t >= 27) & (t <= 33)
    ya[interp] += bogus
    a = pd.DataFrame({"frame": t, "track_id": 1, "team": "light", "role": "player", "x_m": xa, "y_m": ya,
                      "interpolated": interp, "score": np.where(interp, 0.0, 0.9)})
    b = pd.DataFrame({"frame": t, "track_id": 2, "team": "dark", "role": "player", "x_m": 0.0, "y_m": 0.0,
                      "interpolated": False, "score": 0.9})
    return pd.concat([a, b], ignore_index=True)


def _event() -> pd.DataFrame:
    return pd.DataFrame({"event_id": ["e1"], "game_id": "g", "frame": [30], "player_a_track_id": [1],
                         "player_b_track_id": [2], "contact_type": ["shoulder"]})


def test_interpolated_rows_do_not_enter_the_pre_impact_fit_by_default() -> None:
    clean = _interp_pair(0.0)
    vel = estimate_velocities(clean, FPS, "kalman")
    ref, _ = find_impacts(clean, vel, FPS, NHL, _event(), game_id="g", candidates=False, pre_loss="linear")
    bad = _interp_pair(1.5)
    search, pim = find_impacts(bad, vel, FPS, NHL, _event(), game_id="g", candidates=False, pre_loss="linear")
    used, _ = find_impacts(bad, vel, FPS, NHL, _event(), game_id="g", candidates=False, pre_loss="linear",
                           interpolated_rows="all")
    assert search["closing_velocity_mps"].iloc[0] == pytest.approx(ref["closing_velocity_mps"].iloc[0], abs=0.3)
    a = pim[pim["side"] == "a"].iloc[0]
    assert a["vy_mps"] == pytest.approx(0.0, abs=0.05)  # the displaced rows were skipped
    _, pim_used = find_impacts(bad, vel, FPS, NHL, _event(), game_id="g", candidates=False, pre_loss="linear",
                               interpolated_rows="all")
    assert abs(pim_used[pim_used["side"] == "a"].iloc[0]["vy_mps"]) > 0.5
    assert used["closing_velocity_mps"].notna().all()
    with pytest.raises(RinkflowError, match="interpolated_rows"):
        ImpactConfig(interpolated_rows="some")


def test_a_grazing_approach_gets_a_bounded_interval_not_an_exploding_one() -> None:
    # relative velocity 10 m/s along x, b 0.9 m sideways: the linearised geometry term explodes
    fa = np.arange(21)
    xa = np.stack([-3.0 + 10.0 * fa / FPS, np.zeros(21)], axis=1)
    xb = np.tile([[0.0, 0.9]], (21, 1))  # offset beyond the contact radius: cos → 0
    closing, var = _closing_by_impact_parameter(fa, xa, fa, xb, 20, 20, np.array([10.0, 0.0]), 0.01 * np.eye(2),
                                                0.6, 0.4, 0.05, 0.05)
    assert 0.0 <= closing <= 10.0
    assert math.isfinite(var) and math.sqrt(var) <= 5.0 + 0.2  # (|dv| / 2) plus the velocity part
