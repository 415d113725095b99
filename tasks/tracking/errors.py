"""Errors of the tracking stage (all derive from :class:`tasks.errors.TrackingError`)."""

from __future__ import annotations

from tasks.errors import TrackingError


class TrackingInputError(TrackingError, ValueError):
    """An input to the tracker is malformed; the message names it, the expectation and the value."""

    def __init__(self, name: str, expected: str, actual: object, where: str = "") -> None:
        at = f" ({where})" if where else ""
        super().__init__(f"tracking input {name}{at}: expected {expected}, got {actual!r}")
        self.name = name
        self.expected = expected
        self.actual = actual


class RosterError(TrackingError, ValueError):
    """A roster file is missing, malformed or inconsistent with the tracks."""
