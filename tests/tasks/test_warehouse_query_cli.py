"""`rinkflow query`: formats, read-only by default, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner

from rinkflow.commands.query import register
from tasks.io.parquet import prepare_table, write_partition
from tasks.warehouse import WarehouseError, refresh_warehouse


@pytest.fixture()
def app() -> typer.Typer:
    a = typer.Typer()
    register(a)

    @a.command("noop")
    def _noop() -> None:  # a second command keeps "query" a sub-command, as in the real CLI
        pass

    return a


@pytest.fixture(scope="module")
def wh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    wdir = tmp_path_factory.mktemp("wh")
    df = pd.DataFrame({"frame": [0, 1, 2], "track_id": 4, "speed_mps": [1.0, 2.5, 2.0]})
    at = prepare_table("velocities", df, game_id="g1", season="2025-26", fps=10.0)
    write_partition(wdir / "parquet", "velocities", at)
    refresh_warehouse(wdir)
    return wdir


SQL = "SELECT track_id, max(speed_mps) AS top FROM velocities GROUP BY track_id"


def test_csv_output_goes_to_stdout(app: typer.Typer, wh: Path) -> None:
    res = CliRunner().invoke(app, ["query", SQL, "--warehouse", str(wh), "--format", "csv"])
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines() == ['"track_id","top"', "4,2.5"]


def test_json_output_is_a_list_of_records(app: typer.Typer, wh: Path) -> None:
    res = CliRunner().invoke(app, ["query", SQL, "-w", str(wh), "--format", "json"])
    assert json.loads(res.stdout) == [{"track_id": 4, "top": 2.5}]


def test_table_output_shows_columns_and_values(app: typer.Typer, wh: Path) -> None:
    res = CliRunner().invoke(app, ["query", SQL, "-w", str(wh)])
    assert res.exit_code == 0 and "track_id" in res.stdout and "2.5" in res.stdout


def test_parquet_output_needs_a_file_and_holds_the_rows(
    app: typer.Typer, wh: Path, tmp_path: Path
) -> None:
    out = tmp_path / "r.parquet"
    res = CliRunner().invoke(
        app, ["query", SQL, "-w", str(wh), "--format", "parquet", "--out", str(out)]
    )
    assert res.exit_code == 0
    assert pq.read_table(out).to_pylist() == [{"track_id": 4, "top": 2.5}]
    res = CliRunner().invoke(app, ["query", SQL, "-w", str(wh), "--format", "parquet"])
    assert "--out" in str(res.exception)


def test_sql_can_come_from_a_file(app: typer.Typer, wh: Path, tmp_path: Path) -> None:
    f = tmp_path / "q.sql"
    f.write_text("SELECT count(*) AS n FROM velocities")
    res = CliRunner().invoke(app, ["query", "--file", str(f), "-w", str(wh), "--format", "csv"])
    assert res.stdout.splitlines() == ['"n"', "3"]


def test_queries_are_read_only_unless_write_is_given(
    app: typer.Typer, wh: Path, tmp_path: Path
) -> None:
    res = CliRunner().invoke(app, ["query", "CREATE TABLE t AS SELECT 1 AS a", "-w", str(wh)])
    assert isinstance(res.exception, WarehouseError) and "read-only" in str(res.exception)
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(wh, copy)
    res = CliRunner().invoke(
        app, ["query", "CREATE TABLE t AS SELECT 1 AS a", "-w", str(copy), "--write"]
    )
    assert res.exit_code == 0, res.exception


def test_bad_sql_and_a_missing_warehouse_give_one_line_errors(
    wh: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rinkflow.cli import main

    assert main(["query", "SELEC nonsense", "--warehouse", str(wh)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rinkflow: error: query failed:") and err.count("\n") == 1
    assert main(["query", "SELECT 1", "--warehouse", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "no warehouse at" in err and err.count("\n") == 1


def test_refresh_builds_a_missing_warehouse_first(app: typer.Typer, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app,
        [
            "query",
            "SELECT count(*) AS n FROM player_exposure",
            "-w",
            str(tmp_path),
            "--refresh",
            "--format",
            "csv",
        ],
    )
    assert res.exit_code == 0, res.exception
    assert res.stdout.splitlines() == ['"n"', "0"]
