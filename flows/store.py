"""On-disk state of a warehouse that the flows rely on (pure Python, no Prefect):

* :class:`ChunkCache` — a content-addressed result cache under ``<warehouse>/cache``. A key is
  the SHA-256 of everything that determines a result (video fingerprint, frame range, stage
  config digest — which includes ``PIPELINE_VERSION`` — and the model-weights digest); a file is
  written to ``*.partial`` and renamed, so a crash never leaves a half file under a real key.
  Chosen over Prefect's ``cache_policy=INPUTS + TASK_SOURCE`` because it works the same with and
  without a Prefect server, on Dask workers sharing a filesystem, and when called from plain
  Python; its keys name the video content rather than argument values, so moving a video or
  renaming a game still hits the cache.
* :class:`GameLedger` — one JSON record per processed game (fingerprint, pipeline version,
  config digest); a game whose record matches is skipped on re-ingest.
* :class:`WarehouseLock` — ``<warehouse>/.ingest.lock`` created exclusively with the owner's pid;
  a second ingest on the same warehouse fails at once with a message naming that pid; a lock left
  by a dead process is taken over.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import os
import socket
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tasks.errors import RinkflowError


class WarehouseLockedError(RinkflowError):
    """Another live process is ingesting into the same warehouse."""


def digest_of(parts: Mapping[str, Any]) -> str:
    """SHA-256 (32 hex) of a JSON-able mapping, keys sorted."""
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


@contextlib.contextmanager
def atomic_path(final: Path) -> Iterator[Path]:
    """Yield a temporary sibling path (``*.partial``); rename it onto ``final`` on success,
    remove it on failure."""
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=final.name + ".", suffix=".partial", dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


@dataclass(frozen=True)
class ChunkCache:
    """Content-addressed files under ``root/<kind>/<key[:2]>/<key>.<suffix>``."""

    root: Path

    def path(self, kind: str, key: str, suffix: str = "npz") -> Path:
        return self.root / kind / key[:2] / f"{key}.{suffix}"

    def key(self, **parts: Any) -> str:
        return digest_of(parts)


@dataclass(frozen=True)
class GameRecord:
    season: str
    game_id: str
    fingerprint: str
    pipeline_version: str
    config_digest: str
    video: str
    processed_at: str

    def matches(self, fingerprint: str, pipeline_version: str, config_digest: str) -> bool:
        return (self.fingerprint, self.pipeline_version, self.config_digest) == (
            fingerprint,
            pipeline_version,
            config_digest,
        )


@dataclass(frozen=True)
class GameLedger:
    """Processed-game records under ``root/<season>/<game_id>.json``."""

    root: Path

    def _path(self, season: str, game_id: str) -> Path:
        return self.root / season / f"{game_id}.json"

    def get(self, season: str, game_id: str) -> GameRecord | None:
        p = self._path(season, game_id)
        if not p.is_file():
            return None
        try:
            return GameRecord(**json.loads(p.read_text()))
        except (ValueError, TypeError):
            return None  # an unreadable record means "not done"

    def put(self, record: GameRecord) -> None:
        p = self._path(record.season, record.game_id)
        with atomic_path(p) as tmp:
            tmp.write_text(json.dumps(record.__dict__, indent=1))

    def forget(self, season: str, game_id: str) -> None:
        self._path(season, game_id).unlink(missing_ok=True)


def now_iso() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class WarehouseLock:
    """Exclusive ingest lock on a warehouse directory (use as a context manager)."""

    def __init__(self, warehouse: Path) -> None:
        self.path = Path(warehouse) / ".ingest.lock"
        self._held = False

    def _owner(self) -> dict[str, Any]:
        try:
            data = json.loads(self.path.read_text())
            return data if isinstance(data, dict) else {}
        except (OSError, ValueError):
            return {}

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "host": socket.gethostname(), "since": now_iso()}
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner()
                pid = owner.get("pid")
                same_host = owner.get("host", socket.gethostname()) == socket.gethostname()
                if isinstance(pid, int) and (not same_host or _pid_alive(pid)):
                    raise WarehouseLockedError(
                        f"warehouse {self.path.parent} is locked by another ingest (pid {pid} on "
                        f"{owner.get('host', '?')} since {owner.get('since', '?')}); wait for it to "
                        f"finish, or delete {self.path} if that process is gone"
                    ) from None
                self.path.unlink(missing_ok=True)  # stale: its owner is dead
                continue
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
            self._held = True
            return
        raise WarehouseLockedError(f"could not take the lock {self.path} (it keeps reappearing)")

    def release(self) -> None:
        if self._held:
            if self._owner().get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)
            self._held = False

    def __enter__(self) -> WarehouseLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
