"""The pipeline's impacts stage uses the shipped candidate scorer by default (issue 6 round 9)."""

from __future__ import annotations

from dataclasses import fields

import pytest

from flows.game import DEFAULT_IMPACT_SCORER
from tasks.impacts import ImpactConfig
from tasks.impacts.scorer import FEATURES, ScorerError, load_scorer


def test_shipped_scorer_loads_and_matches_the_code() -> None:
    scorer = load_scorer(DEFAULT_IMPACT_SCORER)  # checksum, format, version and feature list checked
    assert scorer.features == FEATURES
    assert 0.0 < scorer.threshold < 1.0
    known = {f.name for f in fields(ImpactConfig)}
    assert set(scorer.generation) <= known, set(scorer.generation) - known


def test_a_corrupted_copy_of_the_shipped_scorer_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "impact_scorer.json"
    text = DEFAULT_IMPACT_SCORER.read_text()
    # flip one coefficient digit inside the payload: the sha256 no longer matches
    i = text.index('"coef"')
    j = next(k for k in range(i, len(text)) if text[k].isdigit())
    bad.write_text(text[:j] + str((int(text[j]) + 1) % 10) + text[j + 1:])
    with pytest.raises(ScorerError):
        load_scorer(bad)
