"""The season flow end to end on tiny clips: idempotent re-ingest, crash and resume, a corrupt
game that does not stop the season, the ingest lock, and config changes that re-run only what
they affect."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from flowkit import assert_same_tables, read_tables

from flows.season import SeasonFailedError, ingest_season
from flows.store import WarehouseLock, WarehouseLockedError

pytestmark = [pytest.mark.flow, pytest.mark.usefixtures("prefect_harness")]


def _chunk_files(wh: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in (wh / "cache" / "chunk").rglob("*.npz")}


def _ingest(src: Path, wh: Path, cfg: Path, **kw: object):  # type: ignore[no-untyped-def]
    return ingest_season(str(src), season="s1", warehouse_dir=str(wh), config_path=str(cfg), workers=2, **kw)


@pytest.fixture(scope="module")
def clean(season_dir: Path, tmp_path_factory: pytest.TempPathFactory, prefect_harness: None) -> tuple[Path, dict]:  # type: ignore[type-arg]
    """An uninterrupted run of the season (shared by the tests that compare against it)."""
    wh = tmp_path_factory.mktemp("clean") / "wh"
    cfg = wh.parent / "config.yaml"
    cfg.write_text("chunk: {chunk_s: 0.5, detector: null, landmark_detector: null}\n")
    first = _ingest(season_dir, wh, cfg)
    assert sorted(first.processed) == ["s1/g1", "s1/g2"] and not first.failed
    return wh, read_tables(wh)


def test_reingesting_a_season_adds_no_rows_and_skips_every_game(
    season_dir: Path, decode_only_config: Path, clean: tuple[Path, dict]  # type: ignore[type-arg]
) -> None:
    wh, tables = clean
    assert len(tables["games"]) == 2
    assert (wh / "rinkflow.duckdb").is_file()
    second = _ingest(season_dir, wh, decode_only_config)
    assert sorted(second.skipped) == ["s1/g1", "s1/g2"] and not second.processed
    assert_same_tables(tables, read_tables(wh))


def test_a_crash_in_one_chunk_resumes_and_gives_the_tables_of_an_uninterrupted_run(
    season_dir: Path, decode_only_config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    clean: tuple[Path, dict],  # type: ignore[type-arg]
) -> None:
    crashed = tmp_path / "crashed"
    monkeypatch.setenv("RINKFLOW_FAIL_AT", "chunk:g1:2")
    with pytest.raises(SeasonFailedError, match=r"1 of 2 game\(s\) failed.*s1/g1.*chunk:g1:2") as err:
        _ingest(season_dir, crashed, decode_only_config)
    assert err.value.report.processed == ["s1/g2"]
    done_before = _chunk_files(crashed)
    assert len(done_before) == len(_chunk_files(clean[0])) - 1  # every chunk but the failed one
    monkeypatch.delenv("RINKFLOW_FAIL_AT")
    resumed = _ingest(season_dir, crashed, decode_only_config)
    assert resumed.processed == ["s1/g1"] and resumed.skipped == ["s1/g2"]
    after = _chunk_files(crashed)
    assert all(after[p] == t for p, t in done_before.items())  # finished chunks were reused
    assert len(after) == len(done_before) + 1
    assert_same_tables(clean[1], read_tables(crashed))


def test_a_crash_while_writing_outputs_resumes_without_duplicates(
    season_dir: Path, decode_only_config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    clean: tuple[Path, dict],  # type: ignore[type-arg]
) -> None:
    crashed = tmp_path / "crashed"
    monkeypatch.setenv("RINKFLOW_FAIL_AT", "write:g2")
    with pytest.raises(SeasonFailedError, match="write:g2"):
        _ingest(season_dir, crashed, decode_only_config)
    monkeypatch.delenv("RINKFLOW_FAIL_AT")
    assert _ingest(season_dir, crashed, decode_only_config).processed == ["s1/g2"]
    assert_same_tables(clean[1], read_tables(crashed))


def test_a_corrupt_video_fails_its_game_and_the_season_goes_on(
    season_dir: Path, decode_only_config: Path, tmp_path: Path
) -> None:
    src = tmp_path / "src"
    shutil.copytree(season_dir, src)
    data = (src / "g1.mp4").read_bytes()
    (src / "g0_bad.mp4").write_bytes(data[: len(data) // 2])
    with pytest.raises(SeasonFailedError, match=r"s1/g0_bad: game s1/g0_bad: .*g0_bad\.mp4") as err:
        _ingest(src, tmp_path / "wh", decode_only_config)
    report = err.value.report
    assert sorted(report.processed) == ["s1/g1", "s1/g2"] and list(report.failed) == ["s1/g0_bad"]
    assert sorted(read_tables(tmp_path / "wh")["games"]["game_id"]) == ["g1", "g2"]


def test_a_second_ingest_on_a_locked_warehouse_fails_and_writes_nothing(
    season_dir: Path, decode_only_config: Path, tmp_path: Path
) -> None:
    wh = tmp_path / "wh"
    with WarehouseLock(wh), pytest.raises(WarehouseLockedError, match="locked by another ingest"):
        _ingest(season_dir, wh, decode_only_config)
    assert not (wh / "parquet").exists()


def test_a_changed_downstream_setting_reprocesses_games_but_reuses_their_chunks(
    season_dir: Path, decode_only_config: Path, tmp_path: Path, clean: tuple[Path, dict]  # type: ignore[type-arg]
) -> None:
    wh = tmp_path / "wh"
    shutil.copytree(clean[0], wh)
    chunks = _chunk_files(wh)
    changed = tmp_path / "changed.yaml"
    changed.write_text(decode_only_config.read_text() + "velocity_window_frames: 12\n")
    again = _ingest(season_dir, wh, changed)
    assert sorted(again.processed) == ["s1/g1", "s1/g2"]
    assert _chunk_files(wh) == chunks
    assert len(read_tables(wh)["games"]) == 2
