"""Issue 6 round 14: the closing fusion's own impulse noise (``closing_impulse_noise_mps``) and the
start of its post-contact window (``closing_impulse_gap_frames``), both opt-in, kept to upstream
events by ``candidate_closing=False``.

The scene: player 1 skates along +x at 6 m/s into player 2, who stands still; at the contact frame
the centres are 0.5 m apart along a line 30° off player 1's path, so the true closing velocity
is 6 · cos 30° = 5.196 m/s. The hit is frictionless with restitution 0.2 and equal masses: each
velocity changes by 0.6 · closing along the line of centres, instantaneously at the contact frame.
Player 2's measured positions carry a constant lateral error (a foot point 0.3 m to the side),
which biases the impact parameter towards a graze but leaves every velocity, and so the impulse
direction, exact."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
import pytest

from tasks.impacts import ImpactConfig, find_impacts
from tasks.rink import NHL
from tasks.velocity import estimate_velocities
from tasks.velocity.errors import VelocityArgumentError

FPS = 30.0
CONTACT = 40
PHI = math.radians(30.0)
TRUE_CLOSING = 6.0 * math.cos(PHI)


def _scene(lateral_error_m: float = 0.3, b_last: int = CONTACT + 30, n_after: int = 30) -> tuple[pd.DataFrame, pd.DataFrame]:
    f = np.arange(CONTACT + n_after + 1)
    t = (f - CONTACT) / FPS
    n = np.array([math.cos(PHI), math.sin(PHI)])
    va, vb = np.array([6.0, 0.0]), np.zeros(2)
    dva = -0.6 * TRUE_CLOSING * n
    pa_c = np.array([-3.0, 0.0])
    pb_c = pa_c + 0.5 * n
    after = (t > 0)[:, None]
    pa = pa_c + np.where(after, (va + dva) * t[:, None], va * t[:, None])
    pb = pb_c + np.where(after, (vb - dva) * t[:, None], vb * t[:, None])
    pb = pb + np.array([0.0, lateral_error_m])
    a = pd.DataFrame({"frame": f, "track_id": 1, "team": "light", "role": "player", "x_m": pa[:, 0], "y_m": pa[:, 1]})
    keep = f <= b_last
    b = pd.DataFrame({"frame": f[keep], "track_id": 2, "team": "dark", "role": "player", "x_m": pb[keep, 0],
                      "y_m": pb[keep, 1]})
    tr = pd.concat([a, b], ignore_index=True).assign(score=0.9)
    ev = pd.DataFrame({"event_id": ["e"], "game_id": ["g"], "frame": [CONTACT], "player_a_track_id": [1],
                       "player_b_track_id": [2], "contact_type": ["shoulder"]})
    return tr, ev


def _closing(tr: pd.DataFrame, ev: pd.DataFrame, **kw: Any) -> tuple[float, pd.DataFrame]:
    vel = estimate_velocities(tr, FPS, "kalman")
    imp, _ = find_impacts(tr, vel, FPS, NHL, ev, game_id="g", candidates=False, foot_point="tracker", **kw)
    assert len(imp) == 1
    return float(imp["closing_velocity_mps"].iloc[0]), imp


def test_the_defaults_are_off_and_naming_them_changes_nothing() -> None:
    cfg = ImpactConfig()
    assert cfg.closing_impulse_noise_mps is None and cfg.closing_impulse_gap_frames is None
    tr, ev = _scene()
    c0, imp0 = _closing(tr, ev)
    c1, imp1 = _closing(tr, ev, closing_impulse_noise_mps=cfg.impulse_noise_mps, closing_impulse_gap_frames=2)
    assert c1 == c0
    pd.testing.assert_frame_equal(imp0, imp1)


def test_a_smaller_impulse_noise_follows_the_exact_impulse_direction() -> None:
    tr, ev = _scene()
    c_default, _ = _closing(tr, ev)
    c_exact_ip, _ = _closing(tr, ev, closing_method="impact_parameter")
    # the lateral foot-point error makes the impact parameter read a graze
    assert c_exact_ip < TRUE_CLOSING - 1.0
    errs = {s: abs(_closing(tr, ev, closing_impulse_noise_mps=s)[0] - TRUE_CLOSING) for s in (8.0, 4.0, 2.0, 1.0)}
    assert abs(c_default - TRUE_CLOSING) == pytest.approx(errs[4.0], abs=1e-12)
    assert errs[8.0] > errs[4.0] > errs[2.0] > errs[1.0]
    # near-zero noise: the closing is |dv| · cos(impulse angle) — the truth, the lines being exact
    c_tiny, _ = _closing(tr, ev, closing_impulse_noise_mps=1e-3)
    assert c_tiny == pytest.approx(TRUE_CLOSING, abs=0.02)


def test_the_post_window_starting_at_the_contact_uses_a_track_that_ends_soon_after() -> None:
    # player 2's rows stop 3 frames after the contact: the default post window (from contact + 2)
    # has 2 rows (< 4), so no impulse is measured and the closing is the impact parameter's alone
    tr, ev = _scene(b_last=CONTACT + 3)
    c_default, _ = _closing(tr, ev)
    c_ip, _ = _closing(tr, ev, closing_method="impact_parameter")
    assert c_default == pytest.approx(c_ip, abs=1e-12)
    # from the contact frame on, it has 4 rows: the impulse direction is measured and fused
    c_gap0, _ = _closing(tr, ev, closing_impulse_gap_frames=0)
    assert abs(c_gap0 - TRUE_CLOSING) < abs(c_default - TRUE_CLOSING) - 0.5
    c_gap0_tiny, _ = _closing(tr, ev, closing_impulse_gap_frames=0, closing_impulse_noise_mps=1e-3)
    assert c_gap0_tiny == pytest.approx(TRUE_CLOSING, abs=0.02)
    # gap 1: 3 rows, still none
    c_gap1, _ = _closing(tr, ev, closing_impulse_gap_frames=1)
    assert c_gap1 == pytest.approx(c_ip, abs=1e-12)


def test_the_impulse_ratio_keeps_its_own_window() -> None:
    tr, ev = _scene()
    _, imp0 = _closing(tr, ev)
    _, imp1 = _closing(tr, ev, closing_impulse_gap_frames=0, closing_impulse_noise_mps=2.0)
    (_k0, r0), = imp0.attrs["impulse_ratio"].items()
    (_k1, r1), = imp1.attrs["impulse_ratio"].items()
    # the ratio is normalised by the closing, which changed: compare |Δ| = ratio · closing
    c0, c1 = float(imp0["closing_velocity_mps"].iloc[0]), float(imp1["closing_velocity_mps"].iloc[0])
    assert c1 != c0
    assert r1 * max(c1, 0.3) == pytest.approx(r0 * max(c0, 0.3), rel=1e-9)
    # and |Δ| is the true impulse, 1.2 · closing
    assert r0 * c0 == pytest.approx(1.2 * TRUE_CLOSING, rel=0.02)


def test_candidate_closing_false_keeps_the_candidates_exactly() -> None:
    tr, ev = _scene()
    vel = estimate_velocities(tr, FPS, "kalman")
    kw: dict[str, Any] = {"foot_point": "tracker", "game_id": "g"}
    base, _ = find_impacts(tr, vel, FPS, NHL, ev, **kw)
    new, _ = find_impacts(tr, vel, FPS, NHL, ev, closing_impulse_noise_mps=2.0, closing_impulse_gap_frames=0,
                             candidate_closing=False, **kw)
    up0, up1 = base[base["source"] == "upstream"], new[new["source"] == "upstream"]
    assert len(up0) == len(up1) == 1
    assert abs(float(up1["closing_velocity_mps"].iloc[0]) - TRUE_CLOSING) \
        < abs(float(up0["closing_velocity_mps"].iloc[0]) - TRUE_CLOSING) - 0.1
    pd.testing.assert_frame_equal(base[base["source"] == "candidate"].reset_index(drop=True),
                                  new[new["source"] == "candidate"].reset_index(drop=True))
    assert base.attrs["candidate_features"] == new.attrs["candidate_features"]
    assert base.attrs["deduplicated"] == new.attrs["deduplicated"]


def test_candidate_closing_true_applies_the_options_to_candidates() -> None:
    tr, _ = _scene()
    vel = estimate_velocities(tr, FPS, "kalman")
    kw: dict[str, Any] = {"foot_point": "tracker", "game_id": "g", "min_impulse_ratio": 0.0, "max_miss_distance_m": None,
          "max_brake_ratio": None}
    base, _ = find_impacts(tr, vel, FPS, NHL, None, **kw)
    pp = base[base["kind"] == "player-player"]
    assert len(pp) >= 1  # the search finds the hit
    same, _ = find_impacts(tr, vel, FPS, NHL, None, closing_impulse_noise_mps=1.0, candidate_closing=False, **kw)
    moved, _ = find_impacts(tr, vel, FPS, NHL, None, closing_impulse_noise_mps=1.0, **kw)
    pd.testing.assert_frame_equal(base, same)
    assert not np.allclose(moved[moved["kind"] == "player-player"]["closing_velocity_mps"].to_numpy(),
                           pp["closing_velocity_mps"].to_numpy())


@pytest.mark.parametrize("field,value", [
    ("closing_impulse_noise_mps", 0.0), ("closing_impulse_noise_mps", -1.0), ("closing_impulse_noise_mps", math.nan),
    ("closing_impulse_gap_frames", -1), ("closing_impulse_gap_frames", 1.5), ("closing_impulse_gap_frames", True),
])
def test_validation(field: str, value: object) -> None:
    with pytest.raises(VelocityArgumentError):
        ImpactConfig(**{field: value})  # type: ignore[arg-type]
