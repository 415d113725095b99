"""Position sources for ``benchmarks/velocity.py`` comparing the offline crossing resolver
(:mod:`tasks.tracking.crossing`) on and off (issue 6 round 7): thin wrappers around
:func:`benchmarks.velocity_pipeline.retrack_source` (cached detections, stabilize + ``track_game``
on the current tree), so both arms run on the same inputs in the same time window.

``RINKFLOW_CROSSING`` (optional) sets :class:`~tasks.tracking.crossing.CrossingConfig` fields for
the "on" arm as ``name=value`` pairs joined by commas, e.g. ``close_m=1.5,max_ratio=0.4``.

Run:  RINKFLOW_CHAIN_CACHE=data/bench/velocity/chain_r6 .venv/bin/python benchmarks/velocity.py --video \
          --source benchmarks.identity_sources:retrack_crossing_on --skip-study \
          --game-seeds 9102,...,9116 --cache data/bench/impacts/video
"""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.velocity import ClipInput  # noqa: E402
from benchmarks.velocity_pipeline import retrack_source, retrack_tag  # noqa: E402
from tasks.tracking.crossing import CrossingConfig  # noqa: E402


def crossing_config() -> CrossingConfig:
    """:class:`CrossingConfig` with the ``RINKFLOW_CROSSING`` overrides."""
    spec = os.environ.get("RINKFLOW_CROSSING", "").strip()
    if not spec:
        return CrossingConfig()
    types = {f.name: f.type for f in dataclasses.fields(CrossingConfig)}
    kw: dict[str, Any] = {}
    for part in spec.split(","):
        k, _, v = part.partition("=")
        k = k.strip()
        t = str(types.get(k, ""))
        kw[k] = v.strip().lower() in ("1", "true") if t == "bool" else int(v) if t == "int" else float(v)
    return CrossingConfig(**kw)


def crossing_kw() -> dict[str, Any]:
    """track_game keywords of the "on" arm (for data/bench/identity_r7/diagnose.py --kw)."""
    return {"crossing": crossing_config()}


def retrack_crossing_on(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                        detector: str = "default") -> ClipInput:
    """:func:`retrack_source` with ``track_game(..., crossing=crossing_config())``."""
    return retrack_source(truth_dir, video, rng, detector, crossing=crossing_config())


def retrack_crossing_off(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                         detector: str = "default") -> ClipInput:
    """:func:`retrack_source` with ``track_game(..., crossing=False)``."""
    return retrack_source(truth_dir, video, rng, detector, crossing=False)


retrack_crossing_on.cache_tag = retrack_tag  # type: ignore[attr-defined]
retrack_crossing_off.cache_tag = retrack_tag  # type: ignore[attr-defined]
