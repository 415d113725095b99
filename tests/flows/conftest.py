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


@pytest.fixture(scope="session")
def oracle_season(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two tiny oracle clips (320×180, 40 frames, fixed camera) with their truth folders."""
    clip = pytest.importorskip("tasks.synth.clip", reason="needs the oracle renderer tasks.synth.clip")
    from tasks.synth.config import ClipConfig

    d = tmp_path_factory.mktemp("oracle") / "s1"
    for seed in (1, 2):
        cfg = ClipConfig(n_frames=40, width=320, height=180, fps=25, seed=seed, camera="fixed",
                         n_skaters=4, n_referees=1, clutter=0.2)
        clip.write_clip(cfg, d)
    return d


@pytest.fixture()
def truth_replay_config(tmp_path: Path) -> Path:
    """The whole chain on oracle clips, with the truth-replay detectors (noisy boxes)."""
    pytest.importorskip("tasks.detection.truth_replay", reason="needs tasks.detection.truth_replay")
    p = tmp_path / "truth.yaml"
    p.write_text(
        "chunk:\n"
        "  chunk_s: 0.5\n"
        "  detector: truth_replay\n"
        "  detector_options: {truth: '{truth_dir}', noise: null, seed: 3}\n"
        "  landmark_detector: truth_replay\n"
        "  landmark_options: {truth: '{truth_dir}', seed: 3}\n"
    )
    return p
