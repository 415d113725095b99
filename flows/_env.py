"""Environment defaults for Prefect, set in one place *before* ``prefect`` is imported.

Measured on these machines (see /work/shared/TRAPS.md): the temporary server must not try to send
telemetry, needs longer than the default 20 s to start, and keeps its database under
``PREFECT_HOME``, which we keep inside the warehouse (``<warehouse>/prefect``) so that a project
never touches ``~/.prefect``. Values already in the environment win (deployments and tests set
their own). A SIGTERM turns into ``SystemExit`` so that ``finally`` blocks run, the ingest lock is
released and the temporary server is shut down instead of being orphaned.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from pathlib import Path

DEFAULT_WAREHOUSE = Path(os.environ.get("RINKFLOW_WAREHOUSE", "warehouse"))

_DEFAULTS = {
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DO_NOT_TRACK": "1",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "90",
    "PREFECT_LOGGING_TO_API_BATCH_INTERVAL": "0.5",
    "PREFECT_UI_ENABLED": "false",
}


def configure(warehouse: str | Path | None = None, quiet: bool = False) -> None:
    """Set Prefect's environment defaults for a warehouse (call before importing ``prefect``).

    Setting ``PREFECT_HOME`` after ``prefect`` was imported has no effect on that process; the
    function then leaves it as it is.
    """
    for key, value in _DEFAULTS.items():
        os.environ.setdefault(key, value)
    if "prefect" not in sys.modules and "PREFECT_HOME" not in os.environ:
        home = Path(warehouse if warehouse is not None else DEFAULT_WAREHOUSE) / "prefect"
        home.mkdir(parents=True, exist_ok=True)
        os.environ["PREFECT_HOME"] = str(home.resolve())
    if quiet:
        os.environ["PREFECT_LOGGING_LEVEL"] = "CRITICAL"


def _exit_on_sigterm(signum: int, frame: object) -> None:
    sys.exit(128 + signum)


def install_sigterm_handler() -> None:
    """Turn SIGTERM into ``SystemExit(143)`` (main thread only; a no-op elsewhere)."""
    with contextlib.suppress(ValueError):  # not the main thread
        signal.signal(signal.SIGTERM, _exit_on_sigterm)


configure()
