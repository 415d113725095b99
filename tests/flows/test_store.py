"""Warehouse state on disk: the ingest lock, the processed-game ledger and atomic writes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from flows.store import (
    ChunkCache,
    GameLedger,
    GameRecord,
    WarehouseLock,
    WarehouseLockedError,
    atomic_path,
)


def test_a_second_lock_on_the_same_warehouse_names_the_owner_pid(tmp_path: Path) -> None:
    with WarehouseLock(tmp_path):
        data = json.loads((tmp_path / ".ingest.lock").read_text())
        assert data["pid"] == os.getpid()
        with pytest.raises(WarehouseLockedError, match=rf"pid {os.getpid()}"):
            WarehouseLock(tmp_path).acquire()
    assert not (tmp_path / ".ingest.lock").exists()
    with WarehouseLock(tmp_path):  # released: can be taken again
        pass


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    (tmp_path / ".ingest.lock").write_text(json.dumps({"pid": pid, "host": os.uname().nodename}))
    with WarehouseLock(tmp_path):
        assert json.loads((tmp_path / ".ingest.lock").read_text())["pid"] == os.getpid()


def test_a_failed_atomic_write_leaves_neither_the_file_nor_a_partial(tmp_path: Path) -> None:
    final = tmp_path / "a" / "x.txt"
    with pytest.raises(RuntimeError), atomic_path(final) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash")
    assert not final.exists() and list(final.parent.iterdir()) == []
    with atomic_path(final) as tmp:
        tmp.write_text("whole")
    assert final.read_text() == "whole"


def test_the_ledger_matches_only_the_same_fingerprint_version_and_config(tmp_path: Path) -> None:
    ledger = GameLedger(tmp_path)
    assert ledger.get("s", "g") is None
    ledger.put(GameRecord("s", "g", "fp1", "0.1.0", "cfg1", "/v.mp4", "now"))
    rec = ledger.get("s", "g")
    assert rec is not None and rec.matches("fp1", "0.1.0", "cfg1")
    assert not rec.matches("fp2", "0.1.0", "cfg1")
    assert not rec.matches("fp1", "0.2.0", "cfg1")
    assert not rec.matches("fp1", "0.1.0", "cfg2")
    (tmp_path / "s" / "g.json").write_text("{broken")
    assert ledger.get("s", "g") is None


def test_cache_keys_depend_on_every_part(tmp_path: Path) -> None:
    cache = ChunkCache(tmp_path)
    k = cache.key(fingerprint="a", start=0, stop=10)
    assert k == cache.key(stop=10, start=0, fingerprint="a")
    assert k != cache.key(fingerprint="a", start=0, stop=11)
    assert cache.path("chunk", k).parent.name == k[:2]
