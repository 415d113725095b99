"""Prefect 3 orchestration: thin flows over the pure code in ``tasks/``.

``flows._env`` is imported first so Prefect's environment defaults are in place before
``prefect`` itself is imported.
"""

from flows import _env as _env  # side effect: environment defaults
