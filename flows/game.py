"""``process_game``: one video → chunk analysis in parallel → game-level stages → tables.

Thin Prefect wrappers over :mod:`flows.stages` (files in, files out). Every task writes its
result into the warehouse's content-addressed cache (``<warehouse>/cache``) before returning
its path, so a run that crashes anywhere resumes at the first result that is not on disk, and
a changed stage setting re-runs that stage and the ones after it only.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

from flows import progress, stages
from flows.store import ChunkCache, GameLedger, GameRecord, atomic_path, now_iso
from rinkflow import PIPELINE_VERSION
from tasks.config import PipelineConfig
from tasks.errors import RinkflowError
from tasks.manifest import GameSpec
from tasks.video import VideoInfo, fingerprint_video, plan_chunks, probe_video

#: the shipped impact candidate scorer (models/MODEL_CARD.md), on by default in the impacts stage
DEFAULT_IMPACT_SCORER = stages.REPO_ROOT / "models" / "impact_scorer.json"


class GameFailedError(RinkflowError):
    """A game could not be processed (the message names the game and the cause)."""


def _transient(task: Any, task_run: Any, state: Any) -> bool:
    """Retry only what may succeed next time (I/O hiccups, memory pressure), never a corrupt
    video or a bad input, which would fail the same way again."""
    try:
        state.result()
    except (OSError, TimeoutError, MemoryError, ConnectionError) as exc:
        return not isinstance(exc, RinkflowError)
    except Exception:
        return False
    return False


_TASK_OPTS: dict[str, Any] = {
    "cache_policy": NO_CACHE,  # results are cached by content in flows.store.ChunkCache
    "persist_result": False,
    "retries": 2,
    "retry_delay_seconds": [1, 4],
    "retry_condition_fn": _transient,
}


@dataclass(frozen=True)
class GameResult:
    """What ``process_game`` did: ``status`` is ``processed`` or ``skipped``."""

    season: str
    game_id: str
    status: str
    n_frames: int = 0
    n_chunks: int = 0
    wall_s: float = 0.0
    stages: tuple[str, ...] = ()
    absent_stages: tuple[str, ...] = ()
    tables: dict[str, str] = field(default_factory=dict)


def paths_for(warehouse: Path) -> dict[str, Path]:
    return {
        "parquet": warehouse / "parquet",
        "mcap": warehouse / "mcap",
        "cache": warehouse / "cache",
        "ledger": warehouse / "state" / "games",
    }


# --- tasks ------------------------------------------------------------------------------


@task(name="probe video", **_TASK_OPTS)
def probe_task(video: str, fps_override: float | None) -> tuple[VideoInfo, str]:
    info = probe_video(video, fps_override)
    return info, fingerprint_video(video, info.n_frames)


@task(name="analyze chunk", task_run_name="analyze chunk {job.index} of {job.game_id}", **_TASK_OPTS)
def analyze_chunk_task(job: stages.ChunkJob, config: PipelineConfig, cache_root: str) -> str:
    logger = get_run_logger()
    t0 = time.perf_counter()
    cache = ChunkCache(Path(cache_root))
    existing = cache.path("chunk", stages.chunk_key(cache, job, config))
    if existing.is_file():
        logger.info("chunk %d [%d, %d) of %s: cached", job.index, job.start, job.stop, job.game_id)
        return str(existing)
    out = stages.analyze_chunk(job, config, cache)
    dt_s = time.perf_counter() - t0
    logger.info(
        "chunk %d [%d, %d) of %s: %.1f frames/s", job.index, job.start, job.stop, job.game_id,
        (job.stop - job.start) / max(dt_s, 1e-9),
    )
    return str(out)


def _cached_stage(
    cache: ChunkCache, kind: str, key: str, suffix: str, compute: Callable[[Path], None]
) -> str:
    out = cache.path(kind, key, suffix)
    if not out.is_file():
        with atomic_path(out) as tmp:
            compute(tmp)
    return str(out)


@task(name="stabilize homographies", **_TASK_OPTS)
def stabilize_task(
    chunk_paths: list[str], image_wh: tuple[int, int], key: str, cache_root: str, options: dict[str, Any]
) -> str:
    from tasks.homography.types import HomographySeries

    fn = stages.resolve_stage("stabilize")
    assert fn is not None

    def compute(tmp: Path) -> None:
        arrays = stages.load_chunks(chunk_paths)
        series: HomographySeries = fn(
            stages.measured_from_chunks(arrays), stages.interframe_from_chunks(arrays),
            image_wh=tuple(image_wh), **options,
        )
        with open(tmp, "wb") as fh:
            np.savez(
                fh, H=series.H, status=series.status.astype(str), n_landmarks=series.n_landmarks,
                n_inliers=series.n_inliers, reproj_rmse_m=series.reproj_rmse_m, sigma_m=series.sigma_m,
            )

    return _cached_stage(ChunkCache(Path(cache_root)), "stabilize", key, "npz", compute)


def _load_series(path: str) -> Any:
    from tasks.homography.types import HomographySeries

    with np.load(path, allow_pickle=False) as z:
        return HomographySeries(**{k: z[k] for k in z.files})


@task(name="track players", **_TASK_OPTS)
def track_task(
    chunk_paths: list[str], series_path: str, fps: float, roster: str | None, key: str,
    cache_root: str, options: dict[str, Any],
) -> str:
    fn = stages.resolve_stage("track_game")
    assert fn is not None

    def compute(tmp: Path) -> None:
        arrays = stages.load_chunks(chunk_paths)
        dets, feats = stages.detections_from_chunks(arrays)
        series = _load_series(series_path)
        use_feats = feats if any(f.shape[1] for f in feats) else None
        tracks: pd.DataFrame = fn(dets, use_feats, series.H, fps, roster=roster, **options)
        tracks.attrs = {}
        tracks.to_parquet(tmp, index=False)

    return _cached_stage(ChunkCache(Path(cache_root)), "tracks", key, "parquet", compute)


@task(name="estimate velocity", **_TASK_OPTS)
def velocity_task(
    tracks_path: str, series_path: str, fps: float, key: str, cache_root: str, kwargs: dict[str, Any],
    image_wh: tuple[int, int] | None = None,
) -> str:
    fn = stages.resolve_stage("estimate_velocities")
    assert fn is not None

    def compute(tmp: Path) -> None:
        series = _load_series(series_path)
        # image_wh: boxes cut by the image edge give no foot point (their bottom is not the skate)
        vel: pd.DataFrame = fn(pd.read_parquet(tracks_path), fps, H=series.H,
                               reproj_rmse_m=series.reproj_rmse_m,
                               image_wh=tuple(image_wh) if image_wh else None, **kwargs)
        vel.attrs = {}
        vel.to_parquet(tmp, index=False)

    return _cached_stage(ChunkCache(Path(cache_root)), "velocities", key, "parquet", compute)


@task(name="find impacts", **_TASK_OPTS)
def impacts_task(
    tracks_path: str, velocities_path: str, fps: float, rink: str, events: str | None,
    game_id: str, key: str, cache_root: str, options: dict[str, Any],
    series_path: str | None = None,
) -> tuple[str, str]:
    from tasks.rink import load_rink

    fn = stages.resolve_stage("find_impacts")
    assert fn is not None
    cache = ChunkCache(Path(cache_root))
    out_a, out_b = cache.path("impacts", key, "parquet"), cache.path("player_impacts", key, "parquet")
    dropped_path = out_a.with_suffix(".dropped.json")
    if not (out_a.is_file() and out_b.is_file() and dropped_path.is_file()):
        # H: head-anchored foot points where the near boards or a nearer body hide the skates
        H = _load_series(series_path).H if series_path else None
        # in a season run one upstream event that matches no track must not lose the game:
        # it is left out, logged and kept in a sidecar (``impacts_options: {on_unmatched: raise}``
        # restores the strict behaviour of ``find_impacts``)
        # the shipped second-stage candidate scorer is on by default (issue 6 round 9;
        # ``impacts_options: {scorer: null}`` gives the hand-gated candidates of ``find_impacts``)
        kwargs = {"on_unmatched": "drop", "scorer": str(DEFAULT_IMPACT_SCORER), **options}
        impacts, player_impacts = fn(
            pd.read_parquet(tracks_path), pd.read_parquet(velocities_path), fps, load_rink(rink),
            upstream_events=events, game_id=game_id, H=H, **kwargs,
        )
        dropped = [str(m) for m in impacts.attrs.get("dropped_events", [])]
        for msg in impacts.attrs.get("carried_events", []):
            get_run_logger().info("game %s: upstream event matched to a box carried forward: %s", game_id, msg)
        impacts.attrs, player_impacts.attrs = {}, {}
        with atomic_path(out_b) as tmp:
            player_impacts.to_parquet(tmp, index=False)
        with atomic_path(out_a) as tmp:
            impacts.to_parquet(tmp, index=False)
        with atomic_path(dropped_path) as tmp:
            tmp.write_text(json.dumps(dropped, indent=1))
    for msg in json.loads(dropped_path.read_text()):
        get_run_logger().warning("game %s: upstream event left out: %s", game_id, msg)
    return str(out_a), str(out_b)


def games_row(game: GameSpec, info: VideoInfo, fingerprint: str, config: PipelineConfig) -> pd.DataFrame:
    from tasks.rink import load_rink

    rink = load_rink(game.rink)
    return pd.DataFrame(
        [
            {
                "date": game.date, "level": game.level, "home_team": game.home_team,
                "away_team": game.away_team, "light_team": game.light_team, "dark_team": game.dark_team,
                "video_path": str(game.video), "fingerprint": fingerprint, "fps": info.fps,
                "n_frames": info.n_frames, "width_px": info.width, "height_px": info.height,
                "rink_template": rink.name, "rink_template_json": json.dumps(rink.to_dict(), sort_keys=True),
                "pipeline_version": PIPELINE_VERSION, "config_digest": config.digest(),
                "processed_at": dt.datetime.now(dt.UTC),
            }
        ]
    )


@task(name="write outputs", **_TASK_OPTS)
def write_outputs_task(
    game: GameSpec, info: VideoInfo, fingerprint: str, config: PipelineConfig, warehouse: str,
    chunk_paths: list[str], stage_files: dict[str, str],
) -> dict[str, str]:
    """Write every table this run produced for the game (validated first, then each partition
    replaced atomically) and the MCAP trace; returns table → file."""
    from tasks.io.parquet import prepare_table, write_game_tables

    stages.fail_point(f"write:{game.game_id}")
    wh = Path(warehouse)
    p = paths_for(wh)
    arrays = stages.load_chunks(chunk_paths)
    kw: dict[str, Any] = {"game_id": game.game_id, "season": game.season, "fps": info.fps}
    tables: dict[str, Any] = {"games": prepare_table("games", games_row(game, info, fingerprint, config), **kw)}
    if "person_detection" in arrays["stages"].tolist():
        tables["detections"] = prepare_table("detections", stages.detections_table(arrays), **kw)
    if "stabilize" in stage_files:
        tables["frames"] = prepare_table("frames", stages.frames_table(_load_series(stage_files["stabilize"]), arrays["frame"], (info.width, info.height)), **kw)
    frames_of = {name: pd.read_parquet(stage_files[name]) for name in ("tracks", "velocities", "impacts", "player_impacts") if name in stage_files}
    for name, df in frames_of.items():
        tables[name] = prepare_table(name, df, drop_extra=True, **kw)
    written = write_game_tables(p["parquet"], tables, game_id=game.game_id, season=game.season)
    out = {k: str(v) for k, v in written.items()}
    mcap_fn = stages.resolve_stage("write_mcap") if config.write_mcap else None
    if mcap_fn is not None:
        from tasks.io.mcap import TraceInfo
        from tasks.rink import load_rink

        mcap_path = p["mcap"] / game.season / f"{game.game_id}.mcap"
        trace = {name: tables[name] for name in ("frames", "detections", "tracks", "velocities", "impacts") if name in tables}
        mcap_fn(mcap_path, TraceInfo(game.game_id, game.season, info.fps, load_rink(game.rink)), **trace)
        out["mcap"] = str(mcap_path)
    return out


# --- the flow ---------------------------------------------------------------------------


def _is_done(ledger: GameLedger, parquet: Path, game: GameSpec, fingerprint: str, config: PipelineConfig) -> bool:
    rec = ledger.get(game.season, game.game_id)
    games_file = parquet / "games" / f"season={game.season}" / f"game_id={game.game_id}" / "part-0.parquet"
    return rec is not None and rec.matches(fingerprint, PIPELINE_VERSION, config.digest()) and games_file.is_file()


@flow(name="process-game", flow_run_name="game {game.season}/{game.game_id}", task_runner=ThreadPoolTaskRunner(max_workers=2))
def process_game(
    game: GameSpec,
    warehouse_dir: Path = Path("warehouse"),
    config: PipelineConfig = PipelineConfig(),
    force: bool = False,
    truth_dir: str | None = None,
) -> GameResult:
    """Process one game end to end; skip it when already done with the same video, pipeline
    version and configuration (``force`` re-runs it, still reusing cached results)."""
    logger = get_run_logger()
    t0 = time.perf_counter()
    wh = Path(warehouse_dir)
    p = paths_for(wh)
    cache, ledger = ChunkCache(p["cache"]), GameLedger(p["ledger"])
    try:
        info, fingerprint = probe_task(str(game.video), game.fps)
    except RinkflowError as exc:
        raise GameFailedError(f"game {game.season}/{game.game_id}: {exc}") from exc
    if not force and _is_done(ledger, p["parquet"], game, fingerprint, config):
        logger.info("game %s/%s: unchanged since last run, skipped", game.season, game.game_id)
        return GameResult(game.season, game.game_id, "skipped", info.n_frames)
    availability = stages.stage_availability()
    absent = tuple(f"{s} ({why})" for s, why in availability.items() if why != "ok")
    if absent:
        logger.warning("game %s: stages absent from this run: %s", game.game_id, "; ".join(absent))
    chunks = plan_chunks(info.n_frames, info.fps, config.chunk.chunk_s)
    logger.info(
        "game %s/%s: %d frames at %.2f fps, %dx%d, %d chunks", game.season, game.game_id,
        info.n_frames, info.fps, info.width, info.height, len(chunks),
    )
    if truth_dir is None and game.video.with_suffix(".truth").is_dir():
        truth_dir = str(game.video.with_suffix(".truth"))  # the oracle's layout (CONTRACTS §1)
    jobs = [
        stages.ChunkJob(game.game_id, str(game.video), fingerprint, c.start, c.stop, i, info.width,
                        info.height, game.rink, truth_dir)
        for i, c in enumerate(chunks)
    ]
    futures = analyze_chunk_task.map(jobs, config=config, cache_root=str(p["cache"]))
    try:
        with progress.bar(len(futures), f"{game.game_id} chunks", "chunk") as chunk_bar:
            for done in as_completed(list(futures)):
                done.wait()
                chunk_bar.update(1)
        chunk_paths = [f.result() for f in futures]  # resolve every future: failures surface
    except Exception as exc:
        raise GameFailedError(f"game {game.season}/{game.game_id}: chunk analysis failed: {exc}") from exc

    key = {s: cache.key(stage=s, fingerprint=fingerprint, config=config.stage_digest(s),
                        models=stages.model_digest(), n_chunks=len(chunks)) for s in ("stabilize", "tracking", "velocity", "impacts")}
    files: dict[str, str] = {}
    ran = ["decode", *[str(s) for s in np.load(chunk_paths[0])["stages"].tolist()]]
    try:
        if availability["stabilize"] == "ok" and "localize_chunk" in ran:
            files["stabilize"] = stabilize_task(chunk_paths, (info.width, info.height), key["stabilize"], str(p["cache"]), dict(config.stabilize_options))
            ran.append("stabilize")
        if availability["track_game"] == "ok" and "stabilize" in files and "person_detection" in ran:
            files["tracks"] = track_task(
                chunk_paths, files["stabilize"], info.fps, str(game.roster) if game.roster else None,
                key["tracking"], str(p["cache"]), dict(config.tracking_options),
            )
            ran.append("track_game")
        if availability["estimate_velocities"] == "ok" and "tracks" in files:
            kwargs = dict(config.velocity_options)
            if config.velocity_method is not None:
                kwargs["method"] = config.velocity_method
            if config.velocity_window_frames is not None:
                kwargs["window_frames"] = config.velocity_window_frames
            files["velocities"] = velocity_task(files["tracks"], files["stabilize"], info.fps, key["velocity"], str(p["cache"]), kwargs,
                                                (info.width, info.height))
            ran.append("estimate_velocities")
        if availability["find_impacts"] == "ok" and "velocities" in files:
            files["impacts"], files["player_impacts"] = impacts_task(
                files["tracks"], files["velocities"], info.fps, game.rink,
                str(game.events) if game.events else None, game.game_id, key["impacts"], str(p["cache"]),
                dict(config.impacts_options), files["stabilize"],
            )
            ran.append("find_impacts")
        tables = write_outputs_task(game, info, fingerprint, config, str(wh), chunk_paths, files)
    except Exception as exc:
        raise GameFailedError(f"game {game.season}/{game.game_id}: {type(exc).__name__}: {exc}") from exc
    ledger.put(GameRecord(game.season, game.game_id, fingerprint, PIPELINE_VERSION, config.digest(), str(game.video), now_iso()))
    wall = time.perf_counter() - t0
    logger.info("game %s/%s: done in %.1f s (%.1f frames/s)", game.season, game.game_id, wall, info.n_frames / wall)
    return GameResult(game.season, game.game_id, "processed", info.n_frames, len(chunks), wall, tuple(ran), absent, tables)


def game_result_dict(r: GameResult) -> dict[str, Any]:
    return dataclasses.asdict(r)
