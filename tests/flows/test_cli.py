"""The flow commands of the CLI: help with examples, one-line failures, results on stdout."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rinkflow.cli import main


@pytest.mark.parametrize("command", ["ingest", "run-game", "serve", "demo", "bench"])
def test_every_flow_command_has_help_with_an_example(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert "Example" in out and f"rinkflow {command}" in out


def test_serve_dry_run_prints_the_deployment_and_a_bad_cron_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["serve", str(tmp_path), "--cron", "0 3 * * *", "--dry-run", "-w", str(tmp_path / "wh")]) == 0
    dep = json.loads(capsys.readouterr().out)
    assert dep["cron"] == "0 3 * * *" and dep["parameters"]["source"] == str(tmp_path.resolve())
    assert main(["serve", str(tmp_path), "--cron", "every day", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rinkflow: error: invalid --cron='every day'; allowed: a cron expression such as '0 3 * * *'"]


@pytest.mark.flow
@pytest.mark.usefixtures("prefect_harness")
def test_ingest_prints_the_report_and_a_missing_video_fails_with_status_2(
    season_dir: Path, decode_only_config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    wh = tmp_path / "wh"
    assert main(["ingest", str(season_dir), "-s", "s1", "-w", str(wh), "-c", str(decode_only_config), "-q", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert sorted(report["processed"]) == ["s1/g1", "s1/g2"]
    assert main(["run-game", str(tmp_path / "nope.mp4"), "-w", str(wh), "-c", str(decode_only_config), "-q"]) == 2
    captured = capsys.readouterr()
    assert "FAILED" in captured.out and "video file not found" in captured.out
    assert captured.err.strip().splitlines()[-1].startswith("rinkflow: error: 1 of 1 game(s) failed")


@pytest.mark.flow
@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_demo_renders_ingests_and_prints_exposure_and_impacts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("tasks.synth.clip", reason="needs the oracle renderer tasks.synth.clip")
    wh = tmp_path / "wh"
    args = ["demo", "-w", str(wh), "--games", "1", "--seconds", "2", "--size", "320x180", "--detector", "truth_replay", "-q"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "player_exposure (top 10):" in out and "impacts (highest closing velocity):" in out
    assert "processed: 1" in out and "oracle truth" in out
    assert (wh / "rinkflow.duckdb").is_file() and list((wh / "mcap").rglob("*.mcap"))
    assert list((wh / "parquet" / "velocities").rglob("*.parquet"))
