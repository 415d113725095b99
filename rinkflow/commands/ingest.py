"""``rinkflow ingest``: a season (folder of videos or YAML/CSV manifest) into the warehouse."""

from __future__ import annotations

from pathlib import Path

import typer

_EPILOG = (
    "Examples:\n\n"
    "  rinkflow ingest videos/2025-26/ --season 2025-26\n\n"
    "  rinkflow ingest season.yaml --warehouse /data/wh --workers 2\n\n"
    "  rinkflow ingest season.csv --dask-address tcp://scheduler:8786\n\n"
    "Games already in the warehouse with the same video, pipeline version and configuration are "
    "skipped; a crashed run resumes from its cached chunks. Exit status 2 when any game failed."
)


def register(app: typer.Typer) -> None:
    @app.command("ingest", epilog=_EPILOG)
    def ingest(
        source: Path = typer.Argument(..., help="Folder of videos, a manifest (.yaml/.csv) or one video."),
        season: str = typer.Option(None, "--season", "-s", help="Season label for games that name none (a folder defaults to its name)."),
        warehouse: Path = typer.Option(Path("warehouse"), "--warehouse", "-w", envvar="RINKFLOW_WAREHOUSE", help="Warehouse directory."),
        config: Path = typer.Option(None, "--config", "-c", envvar="RINKFLOW_CONFIG", help="Pipeline configuration (YAML/JSON)."),
        workers: int = typer.Option(2, "--workers", "-j", min=1, help="Parallel chunk tasks per game, and games at once."),
        dask_address: str = typer.Option(None, "--dask-address", envvar="RINKFLOW_DASK_ADDRESS", help="Run chunk tasks on this Dask scheduler."),
        dask_workers: int = typer.Option(0, "--dask-workers", min=0, help="Start a local Dask cluster of N worker processes."),
        force: bool = typer.Option(False, "--force", help="Re-process games that are up to date (cached chunks are reused)."),
        as_json: bool = typer.Option(False, "--json", help="Print the season report as JSON."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress logs on stderr (a failure still prints its one-line reason)."),
    ) -> None:
        """Ingest a season of games: detect, localise, track, estimate velocities and impacts."""
        from flows.cli_support import prepare, print_report

        prepare(warehouse, quiet)
        from flows.season import SeasonFailedError, ingest_season

        try:
            report = ingest_season(
                str(source), season=season, warehouse_dir=str(warehouse),
                config_path=str(config) if config else None, workers=workers,
                dask_address=dask_address, dask_local_workers=dask_workers, force=force,
            )
        except SeasonFailedError as exc:
            print_report(exc.report, as_json)
            raise
        print_report(report, as_json)
