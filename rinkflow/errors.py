"""Re-export of the project's error hierarchy (defined in :mod:`tasks.errors`)."""

from tasks.errors import *  # noqa: F403
from tasks.errors import RinkflowError

__all__ = ["RinkflowError"]
