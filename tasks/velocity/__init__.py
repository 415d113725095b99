"""Velocity stage: foot point → rink metres → smoothed velocity with 95 % intervals and bands.

Entry points: :func:`estimate_velocities` (tracks DataFrame → velocities DataFrame,
docs/CONTRACTS.md §5), :func:`estimate_track` (one track, arrays), :func:`band_of`.
"""

from tasks.velocity.bands import BANDS, UNKNOWN_BAND, band_of, bands_of, bootstrap_ci
from tasks.velocity.core import (
    VELOCITY_COLUMNS,
    TrackVelocity,
    estimate_noise_m,
    estimate_track,
    estimate_tracks,
    estimate_velocities,
    pixel_noise_px,
    speed_and_ci,
)
from tasks.velocity.errors import NonFinitePositionError, TrackTooShortError, UnmatchedEventError
from tasks.velocity.estimators import METHODS, VelocityConfig
from tasks.velocity.positions import (
    FOOT_POINTS,
    bottom_centre,
    centre_height_foot_points,
    foot_points,
    head_anchored_foot_points,
    homography_jacobian,
    position_covariance,
    project_points,
    robust_foot_points,
)

__all__ = [
    "BANDS",
    "FOOT_POINTS",
    "METHODS",
    "UNKNOWN_BAND",
    "VELOCITY_COLUMNS",
    "NonFinitePositionError",
    "TrackTooShortError",
    "TrackVelocity",
    "UnmatchedEventError",
    "VelocityConfig",
    "band_of",
    "bands_of",
    "bootstrap_ci",
    "bottom_centre",
    "centre_height_foot_points",
    "estimate_noise_m",
    "estimate_track",
    "estimate_tracks",
    "estimate_velocities",
    "foot_points",
    "head_anchored_foot_points",
    "homography_jacobian",
    "pixel_noise_px",
    "position_covariance",
    "project_points",
    "robust_foot_points",
    "speed_and_ci",
]
