"""Rink localisation: landmark identities, robust per-frame homography, temporal stabilisation.

CONTRACTS §3: :func:`measure_frame` and :func:`interframe` run in the parallel chunk stage
(:func:`localize_chunk` runs both over a chunk); :func:`stabilize` runs once per game and
returns a :class:`HomographySeries`.
"""

from tasks.homography.chunk import ChunkLocalisation, localize_chunk
from tasks.homography.geometry import apply_h, compose, decompose
from tasks.homography.identity import IdentityConfig
from tasks.homography.interframe import InterframeConfig, interframe, static_mask
from tasks.homography.measure import MeasureConfig, measure_frame
from tasks.homography.stabilize import StabilizeConfig, stabilize
from tasks.homography.types import (
    STATUSES,
    CameraPose,
    CameraPrior,
    FrameHomography,
    FrameStatus,
    HomographySeries,
    LocalisationError,
)

__all__ = [
    "STATUSES",
    "CameraPose",
    "CameraPrior",
    "ChunkLocalisation",
    "FrameHomography",
    "FrameStatus",
    "HomographySeries",
    "IdentityConfig",
    "InterframeConfig",
    "LocalisationError",
    "MeasureConfig",
    "StabilizeConfig",
    "apply_h",
    "compose",
    "decompose",
    "interframe",
    "localize_chunk",
    "measure_frame",
    "stabilize",
    "static_mask",
]
