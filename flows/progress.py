"""Progress bars for long runs (tqdm on stderr), next to Prefect's log lines.

A bar is shown when stderr is a terminal, or always with ``RINKFLOW_PROGRESS=1``; never with
``RINKFLOW_PROGRESS=0`` (CI logs and ``make demo`` piped to a file keep the log lines only).
"""

from __future__ import annotations

import os
import sys
from typing import Any

from tqdm.auto import tqdm


def progress_enabled() -> bool:
    """Whether progress bars are drawn (``RINKFLOW_PROGRESS`` 1/0 wins over the terminal test)."""
    flag = os.environ.get("RINKFLOW_PROGRESS", "").strip().lower()
    if flag in ("1", "true", "yes", "on"):
        return True
    if flag in ("0", "false", "no", "off"):
        return False
    return sys.stderr.isatty()


def bar(total: int, desc: str, unit: str) -> Any:
    """A tqdm bar over ``total`` items (disabled when :func:`progress_enabled` is false)."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not progress_enabled(),
                dynamic_ncols=True, leave=True)
