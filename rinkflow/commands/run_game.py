"""``rinkflow run-game``: one video through the whole pipeline into the warehouse."""

from __future__ import annotations

from pathlib import Path

import typer

_EPILOG = (
    "Examples:\n\n"
    "  rinkflow run-game game7.mp4\n\n"
    "  rinkflow run-game clips/u13_final.mp4 --game-id u13-final --season 2025-26 --warehouse /data/wh\n\n"
    "The game id defaults to the file's stem; --events adds upstream impact events (CSV/JSON/Parquet)."
)


def register(app: typer.Typer) -> None:
    @app.command("run-game", epilog=_EPILOG)
    def run_game(
        video: Path = typer.Argument(..., help="The game's video file."),
        game_id: str = typer.Option(None, "--game-id", "-g", help="Game id (default: the file's stem)."),
        season: str = typer.Option("default", "--season", "-s", help="Season label."),
        warehouse: Path = typer.Option(Path("warehouse"), "--warehouse", "-w", envvar="RINKFLOW_WAREHOUSE", help="Warehouse directory."),
        config: Path = typer.Option(None, "--config", "-c", envvar="RINKFLOW_CONFIG", help="Pipeline configuration (YAML/JSON)."),
        events: Path = typer.Option(None, "--events", help="Upstream impact events for this game."),
        fps: float = typer.Option(None, "--fps", help="Override the video's frame rate."),
        workers: int = typer.Option(2, "--workers", "-j", min=1, help="Parallel chunk tasks."),
        force: bool = typer.Option(False, "--force", help="Re-process even when up to date."),
        as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress logs on stderr (a failure still prints its one-line reason)."),
    ) -> None:
        """Process one game video end to end."""
        from flows.cli_support import prepare, print_report

        prepare(warehouse, quiet)
        import yaml

        from flows.season import SeasonFailedError, ingest_season
        from tasks.manifest import game_from_record

        record = {"video": str(video.resolve()), "game_id": game_id, "fps": fps,
                  "events": str(events.resolve()) if events else None}
        game = game_from_record(record, Path.cwd(), season, str(video))  # validates before any work
        warehouse.mkdir(parents=True, exist_ok=True)
        manifest = warehouse / "state" / "run-game" / f"{game.season}__{game.game_id}.yaml"
        manifest.parent.mkdir(parents=True, exist_ok=True)
        manifest.write_text(yaml.safe_dump({"season": season, "games": [{k: v for k, v in record.items() if v is not None} | {"game_id": game.game_id}]}))
        try:
            report = ingest_season(str(manifest), season=season, warehouse_dir=str(warehouse),
                                   config_path=str(config) if config else None, workers=workers, force=force)
        except SeasonFailedError as exc:
            print_report(exc.report, as_json)
            raise
        print_report(report, as_json)
