"""Shared fixtures of the flow tests: one Prefect test harness for the whole run (it takes
~18 s to start) and tiny clips encoded with PyAV."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from flowkit import encode_clip

import flows  # noqa: F401  (sets Prefect's environment defaults before prefect is imported)


@pytest.fixture(scope="session")
def prefect_harness() -> Iterator[None]:
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=90):
        yield


@pytest.fixture(scope="session")
def season_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("season") / "s1"
    encode_clip(d / "g1.mp4", 50, 40)
    encode_clip(d / "g2.mp4", 40, 70)
    return d


@pytest.fixture()
def decode_only_config(tmp_path: Path) -> Path:
    """Chunks of 0.5 s; detectors off (so the flow tests do not depend on trained weights)."""
    p = tmp_path / "config.yaml"
    p.write_text("chunk: {chunk_s: 0.5, detector: null, landmark_detector: null}\n")
    return p
