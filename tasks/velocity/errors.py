"""Velocity-stage errors (all :class:`tasks.errors.VelocityError`)."""

from __future__ import annotations

from tasks.errors import InvalidArgumentError, VelocityError


class TrackTooShortError(VelocityError):
    """A track (or a gap-free segment of it) has fewer frames than the estimator needs."""


class NonFinitePositionError(VelocityError):
    """Positions or frame indices contain NaN/inf where finite values are required."""


class UnmatchedEventError(VelocityError):
    """An upstream impact event cannot be matched to any track."""


class VelocityArgumentError(InvalidArgumentError, VelocityError):
    """A velocity/impact/validation parameter is out of its allowed set or range."""
