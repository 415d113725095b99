"""Issue 6 round 14d: ``ImpactConfig.boards_refine_frames`` caps a boards candidate's
carry-forward to the boards (pair candidates keep ``refine_max_frames``)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tasks.impacts import find_impacts
from tasks.impacts.core import ImpactConfig
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0
LONG = {"refine_max_frames": 20, "boards_stop_reach_frames": 20}  # the scorer's loose generation


def _rows(tid: int, team: str, frames: np.ndarray, xy: np.ndarray) -> pd.DataFrame:
    u, v = 640 + 100 * xy[:, 0], 500 - 100 * xy[:, 1]
    return pd.DataFrame({"frame": frames, "track_id": tid, "player_id": f"p{tid}", "team": team, "role": "player",
                         "x1": u - 15, "y1": v - 80, "x2": u + 15, "y2": v, "score": 0.9,
                         "x_m": xy[:, 0], "y_m": xy[:, 1]})


def _lost_at_the_boards(speed: float = 4.0, out_m: float = 2.0, stop: int = 40) -> pd.DataFrame:
    """Player 1 skates straight at the side boards (y = +half width) at ``speed`` m/s; its track
    ends at frame ``stop``, ``out_m`` from the boards (the box lost at the boards). A team-mate
    (no pair candidates: same team) stands 20 m away for the whole clip, so the stop is not the
    clip's end."""
    hw = NHL.half_width_m
    f = np.arange(stop + 1)
    y = hw - out_m - speed * (stop - f) / FPS
    a = _rows(1, "light", f, np.c_[np.zeros(len(f)), y])
    g = np.arange(stop + 40)
    b = _rows(2, "light", g, np.c_[np.full(len(g), -20.0), np.zeros(len(g))])
    return pd.concat([a, b], ignore_index=True)


def _boards_frames(tracks: pd.DataFrame, **kw: object) -> list[int]:
    vel = estimate_velocities(tracks, FPS, "kalman")
    imp, _ = find_impacts(tracks, vel, FPS, NHL, game_id="g", **kw)  # type: ignore[arg-type]
    return sorted(int(x) for x in imp.loc[imp["kind"] == "player-boards", "frame"])


def test_the_default_carry_forward_reaches_the_boards_at_the_measured_speed() -> None:
    # 2 m out at 4 m/s: the carry to boards_contact_m (0.3 m) takes 1.7 / 4 s = 12.75 frames
    frames = _boards_frames(_lost_at_the_boards(), **LONG)
    assert frames == [pytest.approx(40 + 1.7 / 4.0 * FPS, abs=1)]


def test_a_cap_ends_the_boards_carry_forward_at_that_many_frames() -> None:
    for cap in (4, 8):
        assert _boards_frames(_lost_at_the_boards(), **LONG, boards_refine_frames=cap) == [40 + cap]


def test_a_cap_beyond_the_touch_changes_nothing() -> None:
    tr = _lost_at_the_boards()
    assert _boards_frames(tr, **LONG, boards_refine_frames=18) == _boards_frames(tr, **LONG)


def test_none_is_the_previous_behaviour_for_the_rules() -> None:
    tr = _lost_at_the_boards(out_m=1.2)  # reachable within the rules' 10 frames (0.9 m at 4 m/s: 6.75)
    base = _boards_frames(tr)
    assert base == [pytest.approx(40 + 0.9 / 4.0 * FPS, abs=1)]
    assert _boards_frames(tr, boards_refine_frames=None) == base
    assert _boards_frames(tr, boards_refine_frames=3) == [43]


def _pair_hit() -> pd.DataFrame:
    """Player 1 (light) skates along +x at 4 m/s into player 2 (dark) standing at the origin;
    they touch (centres 0.6 m apart) at frame 45 and both stop there."""
    f = np.arange(90)
    xa = np.minimum(-0.6 + 4.0 * (f - 45) / FPS, -0.6)
    a = _rows(1, "light", f, np.c_[xa, np.zeros(len(f))])
    b = _rows(2, "dark", f, np.zeros((len(f), 2)))
    return pd.concat([a, b], ignore_index=True)


def test_pair_candidates_keep_refine_max_frames() -> None:
    tr = _pair_hit()
    vel = estimate_velocities(tr, FPS, "kalman")
    kw = {"min_impulse_ratio": 0.0, "max_miss_distance_m": None, "max_brake_ratio": None, **LONG}
    base, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", **kw)  # type: ignore[arg-type]
    capped, _ = find_impacts(tr, vel, FPS, NHL, game_id="g", boards_refine_frames=0, **kw)  # type: ignore[arg-type]
    pp = base[base["kind"] == "player-player"]
    assert len(pp) >= 1
    pd.testing.assert_frame_equal(pp.reset_index(drop=True),
                                  capped[capped["kind"] == "player-player"].reset_index(drop=True))


@pytest.mark.parametrize("bad", [-1, 2.5, True, "8"])
def test_boards_refine_frames_must_be_none_or_an_integer_at_least_zero(bad: object) -> None:
    with pytest.raises(VelocityArgumentError, match="boards_refine_frames"):
        ImpactConfig(boards_refine_frames=bad)  # type: ignore[arg-type]
