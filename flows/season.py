"""``ingest_season``: a folder or manifest of games → ``process_game`` per game → warehouse.

Games run concurrently in a thread pool, each calling the ``process-game`` flow as a subflow
(Prefect's subflows-from-tasks barely overlap, #15415; threads calling the flow do). Inside a
game the chunk tasks run on a ``ThreadPoolTaskRunner`` (numpy, OpenCV, PyAV and onnxruntime
release the GIL) or, for scale-out, a ``DaskTaskRunner`` against ``dask_address`` or a
``LocalCluster`` started here. A failed game is reported and the season goes on; the flow ends
Failed (``SeasonFailedError``) when any game failed, after the warehouse was refreshed with the
games that succeeded.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ThreadPoolTaskRunner

from flows import progress, stages
from flows.game import GameResult, process_game
from flows.store import WarehouseLock
from tasks.config import PipelineConfig
from tasks.errors import RinkflowError
from tasks.manifest import GameSpec, load_season_source


class SeasonFailedError(RinkflowError):
    """At least one game of the season failed; ``report`` lists them all."""

    def __init__(self, report: SeasonReport) -> None:
        failed = ", ".join(f"{g}: {msg}" for g, msg in report.failed.items())
        super().__init__(f"{len(report.failed)} of {report.n_games} game(s) failed — {failed}")
        self.report = report


@dataclass(frozen=True)
class SeasonReport:
    n_games: int
    processed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0
    results: list[GameResult] = field(default_factory=list)


@task(name="refresh warehouse", cache_policy=NO_CACHE, persist_result=False, retries=2, retry_delay_seconds=[1, 4])
def refresh_warehouse_task(warehouse_dir: str) -> str | None:
    fn = stages.resolve_stage("refresh_warehouse")
    if fn is None:
        get_run_logger().warning("refresh warehouse skipped: %s", stages.stage_availability()["refresh_warehouse"])
        return None
    fn(Path(warehouse_dir))
    return str(Path(warehouse_dir) / "rinkflow.duckdb")


@contextlib.contextmanager
def _dask_address(address: str | None, local_workers: int) -> Iterator[str | None]:
    """The scheduler to use: ``address`` as given, or a ``LocalCluster`` of ``local_workers``
    single-threaded worker processes started (and closed) here; None for threads only."""
    if address or local_workers <= 0:
        yield address
        return
    import dask
    from distributed import LocalCluster
    from prefect.settings import get_current_settings

    # each worker otherwise starts its own temporary Prefect server: point them at ours
    api_url = get_current_settings().api.url
    saved = os.environ.get("PREFECT_API_URL")
    if api_url:
        os.environ["PREFECT_API_URL"] = str(api_url)
    try:
        with dask.config.set({"distributed.worker.daemon": False}):
            cluster = LocalCluster(n_workers=local_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40)
    finally:
        if saved is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = saved
    try:
        yield str(cluster.scheduler_address)
    finally:
        cluster.close()


def _game_flow(workers: int, dask_address: str | None) -> Any:
    if dask_address:
        from prefect_dask import DaskTaskRunner

        return process_game.with_options(task_runner=DaskTaskRunner(address=dask_address))
    return process_game.with_options(task_runner=ThreadPoolTaskRunner(max_workers=workers))


def _run_name() -> str:
    from prefect.runtime import flow_run

    params = flow_run.parameters
    return f"ingest {params.get('season') or Path(str(params.get('source', '?'))).name}"


@flow(name="ingest-season", flow_run_name=_run_name, task_runner=ThreadPoolTaskRunner(max_workers=1))
def ingest_season(
    source: str,
    season: str | None = None,
    warehouse_dir: str = "warehouse",
    config_path: str | None = None,
    workers: int = 2,
    game_workers: int | None = None,
    dask_address: str | None = None,
    dask_local_workers: int = 0,
    force: bool = False,
    truth_dirs: dict[str, str] | None = None,
) -> SeasonReport:
    """Ingest every game of ``source`` (folder of videos or YAML/CSV manifest) into
    ``warehouse_dir``.

    Args:
        workers: concurrent work on this machine: games at once (unless ``game_workers`` is
            given) and chunk threads, split between the running games (one game gets them all).
        dask_address: run chunk tasks on this Dask scheduler (``tcp://host:8786``).
        dask_local_workers: start a ``LocalCluster`` of this many worker processes instead.
        force: re-process games that are up to date (cached chunks are still reused).
        truth_dirs: game_id → oracle truth folder (only for the ``truth_replay`` detector).
    """
    logger = get_run_logger()
    t0 = time.perf_counter()
    wh = Path(warehouse_dir)
    config = PipelineConfig.load(config_path) if config_path else PipelineConfig()
    games: list[GameSpec] = load_season_source(source, season)
    truth = truth_dirs or {}
    logger.info("season source %s: %d game(s); config %s", source, len(games), config.digest())
    processed: list[str] = []
    skipped: list[str] = []
    failed: dict[str, str] = {}
    results: list[GameResult] = []
    with WarehouseLock(wh), _dask_address(dask_address, dask_local_workers) as address:
        if address:
            logger.info("chunk tasks run on Dask at %s", address)
        n_parallel = max(1, min(len(games), game_workers or workers))
        # ``workers`` is the budget of concurrent chunk tasks on this machine: split it between
        # the games running at once (2 games × 2 chunk threads on 2 cores oversubscribe them)
        chunk_threads = workers if address else max(1, workers // n_parallel)
        game_flow = _game_flow(chunk_threads, address)

        def run_one(g: GameSpec) -> GameResult:
            return game_flow(g, wh, config, force, truth.get(g.game_id))

        with ThreadPoolExecutor(max_workers=n_parallel, thread_name_prefix="game") as pool:
            futures = [(g, pool.submit(contextvars.copy_context().run, run_one, g)) for g in games]
            with progress.bar(len(futures), f"season {season or source}", "game") as game_bar:
                for g, fut in futures:
                    name = f"{g.season}/{g.game_id}"
                    try:
                        res = fut.result()
                    except Exception as exc:  # one failed game never stops the season
                        failed[name] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                        logger.error("game %s failed: %s", name, failed[name])
                        continue
                    finally:
                        game_bar.update(1)
                    results.append(res)
                    (skipped if res.status == "skipped" else processed).append(name)
        if processed or not (wh / "rinkflow.duckdb").exists():
            refresh_warehouse_task(str(wh))
    report = SeasonReport(len(games), processed, skipped, failed, time.perf_counter() - t0, results)
    logger.info(
        "season done in %.1f s: %d processed, %d skipped, %d failed",
        report.wall_s, len(processed), len(skipped), len(failed),
    )
    if failed:
        raise SeasonFailedError(report)
    return report
