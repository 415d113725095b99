"""``rinkflow serve``: a scheduled deployment that ingests new games from a season source.

Schedules only fire on a persistent Prefect server (the temporary one ``ingest`` starts never
runs its scheduler). With ``--api-url`` or ``PREFECT_API_URL`` set, serve connects to that
server; otherwise it starts ``prefect server start`` itself on ``--port`` (database under
``<warehouse>/prefect``), waits for it to answer, and stops it when serve exits.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import typer

from tasks.errors import InvalidArgumentError, RinkflowError

_EPILOG = (
    "Examples:\n\n"
    '  rinkflow serve videos/2025-26/ --cron "0 3 * * *" --season 2025-26\n\n'
    '  PREFECT_API_URL=http://prefect:4200/api rinkflow serve season.yaml --cron "*/30 * * * *"\n\n'
    '  rinkflow serve season.yaml --cron "0 * * * *" --dry-run      # print the deployment, serve nothing\n\n'
    "Each scheduled run ingests the source; games already processed are skipped, so each run picks "
    "up only new games. For work pools see prefect.yaml and docs/SCALING.md."
)


class ServerStartError(RinkflowError):
    """The local Prefect server did not come up."""


def _healthy(api_url: str) -> bool:
    try:
        with urllib.request.urlopen(api_url.rstrip("/") + "/health", timeout=2) as resp:
            return bool(resp.status == 200)
    except OSError:
        return False


def start_local_server(port: int, timeout_s: float = 90.0) -> tuple[subprocess.Popen[bytes], str]:
    """Start ``prefect server start`` on 127.0.0.1:``port``; return the process and API URL."""
    api_url = f"http://127.0.0.1:{port}/api"
    if _healthy(api_url):
        raise ServerStartError(f"port {port} already serves a Prefect API at {api_url}; pass --api-url {api_url}")
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1", "--port", str(port),
         "--no-ui", "--analytics-off"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ServerStartError(f"prefect server exited with status {proc.returncode} before answering on {api_url}")
        if _healthy(api_url):
            return proc, api_url
        time.sleep(0.5)
    proc.terminate()
    raise ServerStartError(f"prefect server did not answer on {api_url} within {timeout_s:.0f} s")


def deployment_parameters(source: Path, season: str | None, warehouse: Path, config: Path | None,
                          workers: int) -> dict[str, Any]:
    return {
        "source": str(source.resolve()),
        "season": season,
        "warehouse_dir": str(warehouse.resolve()),
        "config_path": str(config.resolve()) if config else None,
        "workers": workers,
    }


def validate_cron(cron: str) -> str:
    from prefect.client.schemas.schedules import CronSchedule

    try:
        CronSchedule(cron=cron)
    except Exception as exc:
        raise InvalidArgumentError("--cron", cron, "a cron expression such as '0 3 * * *'") from exc
    return cron


def register(app: typer.Typer) -> None:
    @app.command("serve", epilog=_EPILOG)
    def serve(
        source: Path = typer.Argument(..., help="Folder of videos or a manifest, ingested on every run."),
        cron: str = typer.Option(..., "--cron", help="Schedule, e.g. '0 3 * * *' (03:00 every day)."),
        season: str = typer.Option(None, "--season", "-s", help="Season label for games that name none."),
        warehouse: Path = typer.Option(Path("warehouse"), "--warehouse", "-w", envvar="RINKFLOW_WAREHOUSE", help="Warehouse directory."),
        config: Path = typer.Option(None, "--config", "-c", envvar="RINKFLOW_CONFIG", help="Pipeline configuration."),
        workers: int = typer.Option(2, "--workers", "-j", min=1, help="Parallel chunk tasks / games per run."),
        name: str = typer.Option("season-ingest", "--name", help="Deployment name."),
        api_url: str = typer.Option(None, "--api-url", envvar="PREFECT_API_URL", help="Prefect server API to register with (default: start one)."),
        port: int = typer.Option(4200, "--port", help="Port of the server started when no --api-url is given."),
        dry_run: bool = typer.Option(False, "--dry-run", help="Print the deployment as JSON and exit."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress logs on stderr."),
    ) -> None:
        """Serve a scheduled season-ingest deployment (blocks; Ctrl-C or SIGTERM stops it)."""
        from flows.cli_support import prepare

        prepare(warehouse, quiet)
        validate_cron(cron)
        if not source.exists():
            raise InvalidArgumentError("SOURCE", str(source), "an existing folder or manifest")
        params = deployment_parameters(source, season, warehouse, config, workers)
        if dry_run:
            sys.stdout.write(json.dumps({"name": name, "flow": "ingest-season", "cron": cron,
                                         "parameters": params, "api_url": api_url or "(local server)"}, indent=1) + "\n")
            return
        proc = None
        if not api_url:
            if not quiet:
                typer.echo(f"starting a local Prefect server on port {port} (schedules need a persistent server) …", err=True)
            proc, api_url = start_local_server(port)
        os.environ["PREFECT_API_URL"] = api_url  # for the flow-run processes serve starts
        try:
            from prefect import serve as prefect_serve
            from prefect.settings import PREFECT_API_URL, temporary_settings

            from flows.season import ingest_season

            with temporary_settings({PREFECT_API_URL: api_url}):
                deployment = ingest_season.to_deployment(name=name, cron=cron, parameters=params)
                if not quiet:
                    typer.echo(f"serving ingest-season/{name} on {api_url} with cron {cron!r}", err=True)
                prefect_serve(deployment)  # type: ignore[arg-type]
        finally:
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
