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


def _env_config(var: str, cls: Any) -> Any:
    """``cls()`` with the overrides in environment variable ``var``: ``name=value`` pairs joined
    by commas (bool fields: 1 / true; int fields: integers; others: floats); empty: the default."""
    types = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    kw: dict[str, Any] = {}
    for part in filter(None, (p.strip() for p in os.environ.get(var, "").split(","))):
        k, _, v = part.partition("=")
        k, t = k.strip(), types.get(k.strip(), "")
        kw[k] = v.strip().lower() in ("1", "true") if t == "bool" else int(v) if t == "int" else float(v)
    return cls(**kw)


def crossing_config() -> CrossingConfig:
    """:class:`CrossingConfig` with the ``RINKFLOW_CROSSING`` overrides."""
    return _env_config("RINKFLOW_CROSSING", CrossingConfig)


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


# --- round 8: the re-ID embedding (tasks/tracking/reid.py) -------------------------------------

def reid_use() -> Any:
    """:class:`~tasks.tracking.reid.ReidUse` from ``RINKFLOW_REID`` (``name=value`` pairs joined
    by commas, e.g. ``tracker_weight=0.3,merge_app_max=0.6``; default ``ReidUse()``)."""
    from tasks.tracking.reid import ReidUse

    return _env_config("RINKFLOW_REID", ReidUse)


def reid_track_kw(entry: Path, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """track_game keywords adding the re-ID sidecar of chain entry ``entry``
    (benchmarks/reid_sidecar.py) per frame and :func:`reid_use`."""
    from benchmarks.reid_sidecar import load_sidecar
    from flows import stages

    side = load_sidecar(entry, len(arrays["det_frame"]))
    _, per_frame = stages.detections_from_chunks({**arrays, "feat": side})
    return {"reid_features": per_frame, "reid": reid_use()}


def retrack_reid(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                 detector: str = "default") -> ClipInput:
    """:func:`retrack_source` (crossing off, the default) plus the re-ID sidecar rows used as
    ``RINKFLOW_REID`` says."""
    import json

    from benchmarks import velocity_pipeline as vp

    if video is None:
        raise vp.PipelineSourceError("video: expected the clip's mp4 path (run with --video), got None")
    d = vp._latest_chunks(Path(video), detector)
    if d is None:
        raise vp.PipelineSourceError(f"no chain entry with chunks.npz for {Path(video).stem}")
    meta = json.loads((d / "meta.json").read_text())
    with np.load(d / "chunks.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    wh = (int(meta["image_wh"][0]), int(meta["image_wh"][1]))
    kw = reid_track_kw(d, arrays)
    if os.environ.get("RINKFLOW_REID_CROSSING", "").strip():
        kw["crossing"] = crossing_config()
    tracks, H, rmse = vp._track_from_chunks(arrays, wh, float(meta.get("fps", 30.0)), **kw)
    return vp._identify(truth_dir, tracks, H, rmse, wh)


def _reid_tag() -> str:
    """retrack_tag plus the RINKFLOW_REID / RINKFLOW_REID_CROSSING settings (prepared-clip caches
    keyed by it must not mix settings)."""
    import hashlib

    spec = os.environ.get("RINKFLOW_REID", "") + "|" + os.environ.get("RINKFLOW_REID_CROSSING", "")
    return retrack_tag() + "r" + hashlib.sha256(spec.encode()).hexdigest()[:8]


retrack_reid.cache_tag = _reid_tag  # type: ignore[attr-defined]


# --- round 9: stature (tasks/tracking/stature.py) in the online re-association -----------------

def stature_config() -> Any:
    """:class:`~tasks.tracking.tracker.TrackerConfig` with the ``RINKFLOW_STATURE`` overrides
    (``name=value`` pairs joined by commas, e.g. ``stature_gate_m=0.15,stature_min_gap=5``;
    empty: the default config, stature off)."""
    from tasks.tracking.tracker import TrackerConfig

    return _env_config("RINKFLOW_STATURE", TrackerConfig)


def stature_kw() -> dict[str, Any]:
    """track_game keywords of the stature arm (``benchmarks/identity_diagnose.py --kw``, which
    passes each clip's ``image_wh``)."""
    return {"config": stature_config()}


def retrack_stature(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                    detector: str = "default") -> ClipInput:
    """:func:`retrack_source` with ``track_game(..., config=stature_config(), image_wh=…)``."""
    import json

    from benchmarks import velocity_pipeline as vp

    if video is None:
        raise vp.PipelineSourceError("video: expected the clip's mp4 path (run with --video), got None")
    d = vp._latest_chunks(Path(video), detector)
    if d is None:
        raise vp.PipelineSourceError(f"no chain entry with chunks.npz for {Path(video).stem}")
    meta = json.loads((d / "meta.json").read_text())
    with np.load(d / "chunks.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    wh = (int(meta["image_wh"][0]), int(meta["image_wh"][1]))
    tracks, H, rmse = vp._track_from_chunks(arrays, wh, float(meta.get("fps", 30.0)), config=stature_config(),
                                            image_wh=wh)
    return vp._identify(truth_dir, tracks, H, rmse, wh)


def _stature_tag() -> str:
    """retrack_tag plus the RINKFLOW_STATURE settings."""
    import hashlib

    return retrack_tag() + "s" + hashlib.sha256(os.environ.get("RINKFLOW_STATURE", "").encode()).hexdigest()[:8]


retrack_stature.cache_tag = _stature_tag  # type: ignore[attr-defined]


def split_config() -> Any:
    """:class:`~tasks.tracking.splitting.SplitConfig` with the ``RINKFLOW_SPLIT`` overrides
    (``name=value`` pairs joined by commas, e.g. ``gap_cut_frames=5,gap_cut_near_m=2``; empty:
    the default)."""
    from tasks.tracking.splitting import SplitConfig

    return _env_config("RINKFLOW_SPLIT", SplitConfig)


def split_kw() -> dict[str, Any]:
    """track_game keywords of the ``RINKFLOW_SPLIT`` arm (``benchmarks/identity_diagnose.py --kw``)."""
    return {"split": split_config()}


def retrack_split(truth_dir: Path, video: Path | None, rng: np.random.Generator,
                  detector: str = "default") -> ClipInput:
    """:func:`retrack_source` with ``track_game(..., split=split_config())``."""
    return retrack_source(truth_dir, video, rng, detector, split=split_config())


def _split_tag() -> str:
    """retrack_tag plus the RINKFLOW_SPLIT settings."""
    import hashlib

    return retrack_tag() + "p" + hashlib.sha256(os.environ.get("RINKFLOW_SPLIT", "").encode()).hexdigest()[:8]


retrack_split.cache_tag = _split_tag  # type: ignore[attr-defined]
