"""Typed pipeline configuration and its digests (what cache keys and the skip check rely on).

The configuration is split by stage; each stage's digest covers only the settings that can change
that stage's output *and every stage upstream of it*, so a changed velocity window re-runs
velocity and impacts but reuses the cached chunk analysis (decode + detection + landmarks), and
a changed detector re-runs everything. :func:`PipelineConfig.digest` covers the whole config plus
:data:`rinkflow.PIPELINE_VERSION`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tasks.errors import InvalidArgumentError, RinkflowError

#: Stages in pipeline order; a stage's digest covers itself and those before it.
STAGES: tuple[str, ...] = ("chunk", "stabilize", "tracking", "velocity", "impacts")


class ConfigError(RinkflowError, ValueError):
    """A pipeline configuration file or value is malformed."""


def _pipeline_version() -> str:
    from rinkflow import PIPELINE_VERSION

    return PIPELINE_VERSION


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


@dataclass(frozen=True)
class ChunkConfig:
    """Per-chunk analysis: decoding, detectors, landmark model, appearance features."""

    chunk_s: float = 10.0
    #: person detector backend (``tasks.detection.get_detector``); None: no person detection
    detector: str | None = "default"
    detector_options: Mapping[str, Any] = field(default_factory=dict)
    #: landmark detector backend; None: no landmarks (so no homographies)
    landmark_detector: str | None = "default"
    landmark_options: Mapping[str, Any] = field(default_factory=dict)
    #: frames decoded and sent through the detectors together
    batch_frames: int = 16
    #: the chunk guide for frames whose landmark check found no camera (Round 15, opt-in;
    #: :mod:`tasks.detection.chunk_guide`): the chunk's nearest fit, carried through its
    #: registrations (either way), guides the weak-peak add rule and the paint steps there; the
    #: batches from the first changed frame on are then measured again with the new points. The
    #: mapping holds :class:`~tasks.detection.chunk_guide.ChunkGuideConfig` overrides (``{}``:
    #: its defaults); None (the default) is off. Off because its landmarks did not change the
    #: localisation of six zoomed-in tuning clips and it costs up to 1.6× the chunk stage's CPU
    #: there (docs/benchmarks/detection.md, "Lead (round 15)").
    landmark_guide: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.chunk_s) and self.chunk_s > 0):
            raise InvalidArgumentError("chunk.chunk_s", self.chunk_s, "a positive number of seconds")
        if not 1 <= self.batch_frames <= 1024:
            raise InvalidArgumentError("chunk.batch_frames", self.batch_frames, "an integer in [1, 1024]")
        if self.landmark_guide is not None:
            if not isinstance(self.landmark_guide, Mapping):
                raise InvalidArgumentError("chunk.landmark_guide", self.landmark_guide,
                                           "None or a mapping of ChunkGuideConfig fields")
            self.guide_config()  # unknown or bad fields fail here, by name

    def guide_config(self) -> Any:
        """The :class:`~tasks.detection.chunk_guide.ChunkGuideConfig` of ``landmark_guide``, or
        None when it is off; an unknown field raises an error listing the valid ones."""
        if self.landmark_guide is None:
            return None
        from tasks.detection.chunk_guide import ChunkGuideConfig

        names = {f.name for f in dataclasses.fields(ChunkGuideConfig)}
        unknown = sorted(set(self.landmark_guide) - names)
        if unknown:
            raise InvalidArgumentError("chunk.landmark_guide", unknown, f"fields of ChunkGuideConfig: {sorted(names)}")
        return ChunkGuideConfig(**dict(self.landmark_guide))


@dataclass(frozen=True)
class PipelineConfig:
    """Whole-pipeline settings. ``velocity_method`` / ``velocity_window_frames`` are passed to
    ``estimate_velocities``; the ``*_options`` mappings go to their stage verbatim."""

    chunk: ChunkConfig = field(default_factory=ChunkConfig)
    stabilize_options: Mapping[str, Any] = field(default_factory=dict)
    tracking_options: Mapping[str, Any] = field(default_factory=dict)
    velocity_method: str | None = None
    velocity_window_frames: int | None = None
    velocity_options: Mapping[str, Any] = field(default_factory=dict)
    impacts_options: Mapping[str, Any] = field(default_factory=dict)
    write_mcap: bool = True

    def __post_init__(self) -> None:
        if self.velocity_window_frames is not None and self.velocity_window_frames < 2:
            raise InvalidArgumentError("velocity_window_frames", self.velocity_window_frames, "an integer ≥ 2")
        for name in ("stabilize_options", "tracking_options", "velocity_options", "impacts_options"):
            if not isinstance(getattr(self, name), Mapping):
                raise ConfigError(f"config {name} must be a mapping, got {getattr(self, name)!r}")

    # --- digests -----------------------------------------------------------------------
    def stage_settings(self, stage: str) -> dict[str, Any]:
        """The settings of ``stage`` alone (one of :data:`STAGES`)."""
        if stage == "chunk":
            settings = dataclasses.asdict(self.chunk)
            if settings["landmark_guide"] is None:  # off: the digest of the stage before the option existed
                del settings["landmark_guide"]
            return settings
        if stage == "stabilize":
            return {"options": dict(self.stabilize_options)}
        if stage == "tracking":
            return {"options": dict(self.tracking_options)}
        if stage == "velocity":
            return {
                "method": self.velocity_method,
                "window_frames": self.velocity_window_frames,
                "options": dict(self.velocity_options),
            }
        if stage == "impacts":
            return {"options": dict(self.impacts_options)}
        raise InvalidArgumentError("stage", stage, ", ".join(STAGES))

    def stage_digest(self, stage: str) -> str:
        """SHA-256 (16 hex) of ``stage``'s settings, every earlier stage's and the pipeline version."""
        upto = STAGES[: STAGES.index(stage) + 1] if stage in STAGES else (stage,)
        payload = {"pipeline_version": _pipeline_version(), **{s: self.stage_settings(s) for s in upto}}
        return hashlib.sha256(_canonical(payload).encode()).hexdigest()[:16]

    def digest(self) -> str:
        """Digest of the whole configuration (what the "game already processed" check compares)."""
        payload = {"pipeline_version": _pipeline_version(), "config": self.to_dict()}
        return hashlib.sha256(_canonical(payload).encode()).hexdigest()[:16]

    def to_dict(self) -> dict[str, Any]:
        return json.loads(_canonical(dataclasses.asdict(self)))

    # --- loading -----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "config") -> PipelineConfig:
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
        kwargs = dict(data)
        chunk = kwargs.pop("chunk", None) or {}
        if not isinstance(chunk, Mapping):
            raise ConfigError(f"{where}: 'chunk' must be a mapping, got {chunk!r}")
        chunk_allowed = {f.name for f in dataclasses.fields(ChunkConfig)}
        bad = sorted(set(chunk) - chunk_allowed)
        if bad:
            raise ConfigError(f"{where}: unknown chunk key(s) {bad}; allowed: {sorted(chunk_allowed)}")
        try:
            return cls(chunk=ChunkConfig(**chunk), **kwargs)
        except (TypeError, InvalidArgumentError) as exc:
            raise ConfigError(f"{where}: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path) -> PipelineConfig:
        """Read a YAML or JSON configuration file."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: configuration file not found")
        try:
            data = yaml.safe_load(p.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: not valid YAML/JSON ({exc})") from exc
        if not isinstance(data, Mapping):
            raise ConfigError(f"{p}: expected a mapping at the top level, got {type(data).__name__}")
        return cls.from_dict(data, where=str(p))
