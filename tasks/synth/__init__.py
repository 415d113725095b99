"""The synthetic ground-truth oracle: broadcast-like hockey video with exact truth.

Public API (imported lazily, so ``import tasks.synth.camera`` stays light)::

    from tasks.synth import ClipConfig, randomize, render_frames, write_clip, load_truth

- :class:`~tasks.synth.config.ClipConfig` — what to render (scenario, camera, seed, size, fps,
  domain-randomisation knobs); :func:`~tasks.synth.config.randomize` draws varied configs.
- :func:`~tasks.synth.clip.render_frames` — ``(frame_bgr, FrameTruth)`` per frame, in memory.
- :func:`~tasks.synth.clip.write_clip` — ``<clip_id>.mp4`` + ``<clip_id>.truth/`` (CONTRACTS §1).
- :func:`~tasks.synth.truth.load_truth` — read a truth directory back as a :class:`Truth`.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ClipConfig": "tasks.synth.config",
    "randomize": "tasks.synth.config",
    "SCENARIOS": "tasks.synth.config",
    "CAMERA_MODES": "tasks.synth.config",
    "REGIONS": "tasks.synth.config",
    "MOVEMENTS": "tasks.synth.config",
    "render_frames": "tasks.synth.clip",
    "write_clip": "tasks.synth.clip",
    "PreparedClip": "tasks.synth.clip",
    "ClipPaths": "tasks.synth.clip",
    "FrameTruth": "tasks.synth.truth",
    "Truth": "tasks.synth.truth",
    "load_truth": "tasks.synth.truth",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'tasks.synth' has no attribute {name!r}")
