"""Issue 6 round 13b: the hand rules' candidates gated by a scorer's probability
(:func:`tasks.impacts.scorer.gate_by_probability`)."""

from __future__ import annotations

import pandas as pd
import pytest

from tasks.impacts.scorer import ScorerError, gate_by_probability


def _cand() -> pd.DataFrame:
    df = pd.DataFrame({
        "impact_id": ["c1", "c2", "c3", "e1", "c4"],
        "frame": [100, 200, 300, 150, 400],
        "source": ["candidate", "candidate", "candidate", "upstream", "candidate"],
        "track_a": pd.array([1, 2, 5, 1, 7], dtype="Int64"),
        "track_b": pd.array([3, None, 6, 3, 8], dtype="Int64"),
    })
    df.attrs["deduplicated"] = []
    return df


def _loose() -> pd.DataFrame:
    return pd.DataFrame({
        "frame": [102, 97, 201, 300, 150, 420],
        "track_a": [3, 1, 2, 5, 1, 7],
        "track_b": [1, 3, None, 6, 3, 8],
        "probability": [0.05, 0.30, 0.02, 0.50, 0.01, 0.01],
    })


def test_gate_keeps_and_drops_by_nearest_same_pair_probability() -> None:
    out = gate_by_probability(_cand(), _loose(), 0.10)
    # c1: pair (1, 3) in either order, best of 0.05 / 0.30 -> kept; c2: boards (2, -) 0.02 -> dropped;
    # c3: 0.50 kept; e1: upstream event, kept; c4: the only same-pair row is 20 frames off -> kept
    assert list(out["impact_id"]) == ["c1", "c3", "e1", "c4"]
    assert out.attrs["probability_gated"] == [{"impact_id": "c2", "probability": 0.02}]
    assert out.attrs["deduplicated"] == []


def test_gate_zero_keeps_everything_and_window_matters() -> None:
    assert len(gate_by_probability(_cand(), _loose(), 0.0)) == 5
    out = gate_by_probability(_cand(), _loose(), 0.10, window_frames=20)
    assert "c4" not in set(out["impact_id"])
    # c1's 0.30 row is 3 frames off: with a 2-frame window only the 0.05 one is near
    assert "c1" not in set(gate_by_probability(_cand(), _loose(), 0.10, window_frames=2)["impact_id"])


def test_gate_empty_inputs() -> None:
    empty = _cand().iloc[:0]
    assert len(gate_by_probability(empty, _loose(), 0.5)) == 0
    assert len(gate_by_probability(_cand(), _loose().iloc[:0], 0.9)) == 5


@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan")])
def test_gate_rejects_bad_probability(p: float) -> None:
    with pytest.raises(ScorerError):
        gate_by_probability(_cand(), _loose(), p)


def test_gate_rejects_negative_window() -> None:
    with pytest.raises(ScorerError):
        gate_by_probability(_cand(), _loose(), 0.1, window_frames=-1)
