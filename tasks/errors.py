"""One error hierarchy for the whole project. Messages name the input, what was expected and
what was found, plus the game and frame where that applies."""

from __future__ import annotations


class RinkflowError(Exception):
    """Base of every error rinkflow raises on purpose (the CLI prints it as one line)."""


class InvalidArgumentError(RinkflowError, ValueError):
    """A parameter is out of its allowed set or range."""

    def __init__(self, name: str, value: object, allowed: str) -> None:
        super().__init__(f"invalid {name}={value!r}; allowed: {allowed}")
        self.name = name
        self.value = value
        self.allowed = allowed


class VideoError(RinkflowError):
    """A video cannot be opened or decoded (missing, corrupt, truncated)."""


class ManifestError(RinkflowError):
    """A season manifest or an upstream events file is malformed."""


class SchemaError(RinkflowError):
    """A table or message does not match its declared schema."""


class ModelError(RinkflowError):
    """Model weights are missing, corrupt, or incompatible."""


class HomographyError(RinkflowError):
    """No usable image→rink homography can be computed."""


class TrackingError(RinkflowError):
    """Tracker input is malformed."""


class VelocityError(RinkflowError):
    """Velocity or impact input is malformed (too short, NaN, unmatched)."""
