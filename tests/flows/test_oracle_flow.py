"""The whole chain (detection → localisation → tracking → velocity → impacts → tables + MCAP) on
tiny oracle clips with the truth-replay detectors: a crash and resume, and a Dask run, give the
same tables as an uninterrupted local run."""

from __future__ import annotations

from pathlib import Path

import pytest
from flowkit import assert_same_tables, read_tables

from flows.season import SeasonFailedError, ingest_season

pytestmark = [pytest.mark.flow, pytest.mark.slow, pytest.mark.usefixtures("prefect_harness")]

TABLES = ["detections", "frames", "games", "impacts", "player_impacts", "tracks", "velocities"]


def _ingest(src: Path, wh: Path, cfg: Path, **kw: object):  # type: ignore[no-untyped-def]
    return ingest_season(str(src), season="s1", warehouse_dir=str(wh), config_path=str(cfg), workers=2, **kw)


@pytest.fixture(scope="module")
def clean_tables(oracle_season: Path, tmp_path_factory: pytest.TempPathFactory, prefect_harness: None) -> dict:  # type: ignore[type-arg]
    wh = tmp_path_factory.mktemp("clean")
    cfg = wh / "truth.yaml"
    cfg.write_text(
        "chunk:\n  chunk_s: 0.5\n  detector: truth_replay\n"
        "  detector_options: {truth: '{truth_dir}', noise: null, seed: 3}\n"
        "  landmark_detector: truth_replay\n  landmark_options: {truth: '{truth_dir}', seed: 3}\n"
    )
    report = _ingest(oracle_season, wh, cfg)
    assert not report.failed
    tables = read_tables(wh)
    assert (wh / "mcap" / "s1").is_dir() and len(list((wh / "mcap" / "s1").glob("*.mcap"))) == 2
    return tables


def test_every_table_is_written_from_pixels(clean_tables: dict) -> None:  # type: ignore[type-arg]
    assert sorted(clean_tables) == TABLES
    for name in ("detections", "frames", "tracks", "velocities"):
        assert len(clean_tables[name]) > 0, name
    assert len(clean_tables["frames"]) == 80
    assert (clean_tables["frames"]["status"] != "missing").mean() > 0.8


def test_a_crash_mid_game_resumes_to_the_tables_of_an_uninterrupted_run(
    oracle_season: Path, truth_replay_config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    clean_tables: dict,  # type: ignore[type-arg]
) -> None:
    wh = tmp_path / "wh"
    monkeypatch.setenv("RINKFLOW_FAIL_AT", "chunk:game_fixed_s1:1")
    with pytest.raises(SeasonFailedError, match="game_fixed_s1"):
        _ingest(oracle_season, wh, truth_replay_config)
    monkeypatch.delenv("RINKFLOW_FAIL_AT")
    resumed = _ingest(oracle_season, wh, truth_replay_config)
    assert resumed.processed == ["s1/game_fixed_s1"] and resumed.skipped == ["s1/game_fixed_s2"]
    tables = read_tables(wh)
    assert_same_tables(clean_tables, tables)
    again = _ingest(oracle_season, wh, truth_replay_config)
    assert sorted(again.skipped) == ["s1/game_fixed_s1", "s1/game_fixed_s2"]
    assert_same_tables(tables, read_tables(wh))


def test_a_dask_local_cluster_gives_the_same_tables(
    oracle_season: Path, truth_replay_config: Path, tmp_path: Path, clean_tables: dict,  # type: ignore[type-arg]
) -> None:
    pytest.importorskip("prefect_dask")
    report = _ingest(oracle_season, tmp_path / "wh", truth_replay_config, dask_local_workers=2)
    assert sorted(report.processed) == ["s1/game_fixed_s1", "s1/game_fixed_s2"]
    assert_same_tables(clean_tables, read_tables(tmp_path / "wh"))


def test_a_killed_ingest_resumes_to_the_same_tables(
    oracle_season: Path, truth_replay_config: Path, tmp_path: Path,
    clean_tables: dict,  # type: ignore[type-arg]
) -> None:
    """SIGKILL the CLI (and its temporary server) once the first chunk is on disk, then rerun."""
    import os
    import signal
    import subprocess
    import sys
    import time

    wh = tmp_path / "wh"
    env = {**os.environ, "PREFECT_HOME": str(tmp_path / "prefect")}
    env.pop("PREFECT_API_URL", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "rinkflow.cli", "ingest", str(oracle_season), "-s", "s1", "-w", str(wh),
         "-c", str(truth_replay_config), "-q"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if list((wh / "cache" / "chunk").rglob("*.npz")):
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the ingest finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its temporary Prefect server
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert (wh / ".ingest.lock").exists()  # left behind by the killed process, taken over below
    resumed = _ingest(oracle_season, wh, truth_replay_config)
    assert not resumed.failed
    assert_same_tables(clean_tables, read_tables(wh))


def test_an_upstream_event_that_matches_no_player_is_left_out_with_a_warning_and_the_game_is_kept(
    oracle_season: Path, tmp_path: Path, truth_replay_config: Path, caplog: pytest.LogCaptureFixture
) -> None:
    videos = sorted(oracle_season.glob("*.mp4"))
    events = tmp_path / "events.csv"
    # one event at a track id that exists nowhere
    events.write_text("event_id,game_id,frame,player_a_track_id,player_b_track_id\nevX,g1,10,9999,9998\n")
    manifest = tmp_path / "season.yaml"
    manifest.write_text(
        "games:\n"
        f"  - {{game_id: g1, season: s1, video: '{videos[0]}', events: '{events}'}}\n"
    )
    wh = tmp_path / "wh"
    with caplog.at_level("WARNING"):
        report = ingest_season(str(manifest), warehouse_dir=str(wh), config_path=str(truth_replay_config),
                               workers=1, truth_dirs={"g1": str(videos[0].with_suffix(".truth"))})
    assert not report.failed and report.processed == ["s1/g1"]
    tables = read_tables(wh)
    assert len(tables["tracks"]) > 0
    assert "upstream_event_id" in tables["impacts"].columns
    assert "evX" not in set(tables["impacts"]["upstream_event_id"].dropna())
    assert any("upstream event left out" in r.getMessage() and "evX" in r.getMessage() for r in caplog.records)
