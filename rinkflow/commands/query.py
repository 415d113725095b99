"""``rinkflow query``: run SQL against the warehouse (DuckDB views over the Parquet tables)."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path
from typing import Any

import typer

from tasks.errors import InvalidArgumentError

FORMATS = ("table", "csv", "json", "parquet")

_EPILOG = (
    "Examples:\n\n"
    '  rinkflow query "SELECT * FROM player_exposure ORDER BY n_impacts DESC LIMIT 10"\n\n'
    "  rinkflow query --file my.sql --format csv --out exposure.csv\n\n"
    '  rinkflow query --refresh "SELECT level, impacts_per_game FROM season_exposure"\n\n'
    "Views: games frames detections tracks velocities impacts player_impacts player_exposure "
    "player_season_exposure team_exposure impact_details season_exposure (docs/QUERIES.md)."
)


def _json_default(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.hex()
    return str(v)


def render(table: Any, fmt: str, out: Path | None, max_rows: int) -> None:
    """Write an Arrow table in ``fmt`` to ``out`` (or stdout)."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    if fmt == "parquet":
        if out is None:
            raise InvalidArgumentError(
                "--out", None, "a file path (parquet is binary, not for stdout)"
            )
        pq.write_table(table, out, compression="zstd")
        return
    if fmt == "csv":
        buf = io.BytesIO()
        pacsv.write_csv(table, buf)
        text = buf.getvalue().decode()
    elif fmt == "json":
        text = json.dumps(table.to_pylist(), default=_json_default, indent=1) + "\n"
    else:
        from rich.console import Console
        from rich.table import Table

        shown = table.slice(0, max_rows) if max_rows > 0 else table
        rt = Table(show_header=True, header_style="bold")
        for name in table.column_names:
            rt.add_column(name)
        for row in shown.to_pylist():
            rt.add_row(*("∅" if v is None else str(v) for v in row.values()))
        if out is not None:
            with open(out, "w") as f:
                Console(file=f, width=200).print(rt)
        else:
            Console().print(rt)
        if shown.num_rows < table.num_rows:
            typer.echo(
                f"({table.num_rows} rows, first {shown.num_rows} shown; --max-rows 0 shows all)",
                err=True,
            )
        return
    if out is not None:
        out.write_text(text)
    else:
        sys.stdout.write(text)


def register(app: typer.Typer) -> None:
    @app.command("query", epilog=_EPILOG)
    def query(
        sql: str = typer.Argument(None, help="SQL to run (or use --file)."),
        file: Path = typer.Option(None, "--file", "-f", help="Read the SQL from this file."),
        warehouse: Path = typer.Option(
            Path("warehouse"),
            "--warehouse",
            "-w",
            envvar="RINKFLOW_WAREHOUSE",
            help="Warehouse directory.",
        ),
        fmt: str = typer.Option("table", "--format", help="table | csv | json | parquet."),
        out: Path = typer.Option(
            None, "--out", "-o", help="Write the result here instead of stdout."
        ),
        write: bool = typer.Option(False, "--write", help="Open the warehouse read-write."),
        refresh: bool = typer.Option(
            False, "--refresh", help="Rebuild the views from the Parquet first."
        ),
        max_rows: int = typer.Option(
            100, "--max-rows", help="Rows shown in table format (0: all)."
        ),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress messages."),
    ) -> None:
        """Run SQL against the warehouse and print the result."""
        from tasks.warehouse import WarehouseError, refresh_warehouse, run_query

        if fmt not in FORMATS:
            raise InvalidArgumentError("--format", fmt, " | ".join(FORMATS))
        if (sql is None) == (file is None):
            raise InvalidArgumentError(
                "SQL", sql, "either a SQL argument or --file, not both or neither"
            )
        if file is not None:
            try:
                text = file.read_text()
            except OSError as exc:
                raise WarehouseError(f"cannot read SQL file {file}: {exc.strerror}") from exc
        else:
            text = sql
        if refresh:
            path = refresh_warehouse(warehouse)
            if not quiet:
                typer.echo(f"refreshed {path}", err=True)
        result = run_query(warehouse, text, read_only=not write)
        render(result, fmt, out, max_rows)
        if not quiet and out is not None:
            typer.echo(f"{result.num_rows} rows → {out}", err=True)
