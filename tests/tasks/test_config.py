"""Pipeline configuration: validation, loading and digests that change only where they should."""

from __future__ import annotations

from pathlib import Path

import pytest

from tasks.config import ChunkConfig, ConfigError, PipelineConfig
from tasks.errors import InvalidArgumentError


def test_a_downstream_change_keeps_upstream_digests_and_changes_its_own() -> None:
    base = PipelineConfig()
    changed = PipelineConfig(velocity_window_frames=20)
    assert base.stage_digest("chunk") == changed.stage_digest("chunk")
    assert base.stage_digest("tracking") == changed.stage_digest("tracking")
    assert base.stage_digest("velocity") != changed.stage_digest("velocity")
    assert base.stage_digest("impacts") != changed.stage_digest("impacts")
    assert base.digest() != changed.digest()
    assert base.digest() == PipelineConfig().digest()


def test_a_detector_change_changes_every_stage_digest() -> None:
    a, b = PipelineConfig(), PipelineConfig(chunk=ChunkConfig(detector="truth_replay"))
    for stage in ("chunk", "stabilize", "tracking", "velocity", "impacts"):
        assert a.stage_digest(stage) != b.stage_digest(stage)


def test_a_config_file_loads_and_bad_keys_are_named(tmp_path: Path) -> None:
    (tmp_path / "c.yaml").write_text("chunk: {chunk_s: 5, detector: truth_replay}\nvelocity_window_frames: 12\n")
    cfg = PipelineConfig.load(tmp_path / "c.yaml")
    assert (cfg.chunk.chunk_s, cfg.chunk.detector, cfg.velocity_window_frames) == (5, "truth_replay", 12)
    (tmp_path / "bad.yaml").write_text("chunk: {chunk_seconds: 5}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*chunk_seconds"):
        PipelineConfig.load(tmp_path / "bad.yaml")
    (tmp_path / "bad2.yaml").write_text("tracker: x\n")
    with pytest.raises(ConfigError, match="tracker"):
        PipelineConfig.load(tmp_path / "bad2.yaml")
    with pytest.raises(ConfigError, match="not found"):
        PipelineConfig.load(tmp_path / "nope.yaml")


def test_out_of_range_values_are_rejected() -> None:
    with pytest.raises(InvalidArgumentError, match="chunk_s"):
        ChunkConfig(chunk_s=0)
    with pytest.raises(InvalidArgumentError, match="velocity_window_frames"):
        PipelineConfig(velocity_window_frames=1)
    with pytest.raises(ConfigError, match="chunk_s"):
        PipelineConfig.from_dict({"chunk": {"chunk_s": -1}})
