"""``rinkflow demo``: render a small synthetic season with the oracle, ingest it, show results."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

_EPILOG = (
    "Examples:\n\n"
    "  rinkflow demo\n\n"
    "  rinkflow demo --games 2 --seconds 10 --size 1280x720 --warehouse /tmp/wh\n\n"
    "Renders GAMES oracle clips (two teams, scripted collisions) into WAREHOUSE/demo/videos with a "
    "season manifest, ingests them with the default models, and prints the top rows of "
    "player_exposure and the impacts with the highest closing velocities. Leaves "
    "WAREHOUSE/rinkflow.duckdb, Parquet under WAREHOUSE/parquet and MCAP under WAREHOUSE/mcap."
)

TEAMS = [("Hawks", "Owls"), ("Lynx", "Hawks"), ("Owls", "Lynx"), ("Hawks", "Lynx")]


def _render_one(args: tuple[int, int, int, int, str, str]) -> str:
    """Render one game (runs in a worker process)."""
    seed, n_frames, width, height, camera, out = args
    from tasks.synth.clip import write_clip
    from tasks.synth.config import ClipConfig

    cfg = ClipConfig(scenario="game", camera=camera, seed=seed, n_frames=n_frames, width=width,
                     height=height, fps=30, n_skaters=10, n_referees=2)
    paths = write_clip(cfg, out)
    return str(paths.video)


def write_upstream_events(truth_dir: Path, game_id: str, out: Path) -> Path:
    """Upstream impact events (docs/IMPACT_EVENTS.md) as a video analyst would log them: the
    oracle's scripted collisions, each with its frame and the players' skate points in pixels."""
    import numpy as np
    import pandas as pd

    from tasks.synth.truth import load_truth

    truth = load_truth(truth_dir)
    objects = truth.objects.set_index(["frame", "object_id"])
    rows = []
    for i, ev in enumerate(truth.impacts.itertuples(index=False)):
        row: dict[str, object] = {"event_id": f"ev{i + 1}", "game_id": game_id, "frame": int(ev.frame),
                                  "kind": ev.kind, "contact_type": "shoulder" if ev.kind == "player-player" else "boards"}
        for side, obj in (("a", ev.object_a), ("b", ev.object_b)):
            key = (int(ev.frame), int(obj))
            if obj >= 0 and key in objects.index:
                row[f"player_{side}_u_px"] = float(objects.loc[key, "foot_u_px"])
                row[f"player_{side}_v_px"] = float(objects.loc[key, "foot_v_px"])
            else:
                row[f"player_{side}_u_px"] = row[f"player_{side}_v_px"] = np.nan
        if not np.isnan(row["player_a_u_px"]):  # type: ignore[call-overload]
            rows.append(row)
    out.parent.mkdir(parents=True, exist_ok=True)
    cols = ["event_id", "game_id", "frame", "player_a_u_px", "player_a_v_px", "player_b_u_px",
            "player_b_v_px", "kind", "contact_type"]
    pd.DataFrame(rows, columns=cols).to_csv(out, index=False)
    return out


def render_season(out: Path, games: int, seconds: float, size: tuple[int, int], workers: int,
                  quiet: bool) -> Path:
    """Render the demo clips (skipping ones already there) and write ``season.yaml``."""
    import datetime as dt
    from concurrent.futures import ProcessPoolExecutor

    import yaml

    videos = out / "videos"
    videos.mkdir(parents=True, exist_ok=True)
    cameras = ["panning", "fixed", "panning", "zoom"]
    jobs = []
    for g in range(games):
        seed = 100 + g
        camera = cameras[g % len(cameras)]
        clip_id = f"game_{camera}_s{seed}"
        if not (videos / f"{clip_id}.mp4").is_file():
            jobs.append((seed, max(2, round(seconds * 30)), size[0], size[1], camera, str(videos)))
    t0 = time.perf_counter()
    if jobs:
        if not quiet:
            typer.echo(f"rendering {len(jobs)} oracle game(s) of {seconds:g} s at {size[0]}x{size[1]} …", err=True)
        with ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs)))) as pool:
            for path in pool.map(_render_one, jobs):
                if not quiet:
                    typer.echo(f"  rendered {path} ({time.perf_counter() - t0:.0f} s)", err=True)
    rows = []
    for g in range(games):
        seed, camera = 100 + g, cameras[g % len(cameras)]
        home, away = TEAMS[g % len(TEAMS)]
        game_id = f"demo-{g + 1}"
        events = write_upstream_events(videos / f"game_{camera}_s{seed}.truth", game_id, out / "events" / f"{game_id}.csv")
        rows.append({
            "game_id": game_id, "video": f"videos/game_{camera}_s{seed}.mp4",
            "events": str(events.relative_to(out)),
            "date": (dt.date(2025, 10, 4) + dt.timedelta(days=7 * g)).isoformat(), "level": "U15",
            "home_team": home, "away_team": away, "light_team": home, "dark_team": away,
            "light_colour": "#eeeef0", "dark_colour": "#19286e",
        })
    manifest = out / "season.yaml"
    manifest.write_text(yaml.safe_dump({"season": "demo", "games": rows}, sort_keys=False))
    return manifest


def _truth_impacts(manifest: Path) -> str:
    """The oracle's scripted collisions (the truth the estimates above can be checked against)."""
    import pandas as pd
    import yaml

    from tasks.synth.truth import load_truth

    doc = yaml.safe_load(manifest.read_text())
    parts = []
    for g in doc["games"]:
        imp = load_truth((manifest.parent / g["video"]).with_suffix(".truth")).impacts
        if len(imp):
            parts.append(imp.assign(game_id=g["game_id"])[["game_id", "frame", "t_s", "kind", "closing_velocity_mps"]])
    if not parts:
        return "(no scripted collisions)"
    df = pd.concat(parts).sort_values("closing_velocity_mps", ascending=False).head(8)
    return df.to_string(index=False, float_format=lambda v: f"{v:.2f}")


def _show(warehouse: Path) -> None:
    from tasks.warehouse import run_query

    exposure = run_query(
        warehouse,
        "select game_id, player_key, team, n_impacts, max_closing_velocity_mps, "
        "distance_skated_m, top_speed_mps from player_exposure "
        "order by n_impacts desc, max_closing_velocity_mps desc nulls last, game_id, player_key limit 10",
    ).to_pandas()
    impacts = run_query(
        warehouse,
        "select game_id, frame, t_s, source, kind, track_a, track_b, closing_velocity_mps, band "
        "from impacts order by closing_velocity_mps desc nulls last, game_id, frame limit 8",
    ).to_pandas()
    for col in ("track_a", "track_b"):  # a boards impact has no second track: keep the ids integers
        impacts[col] = impacts[col].astype("Int64")
    sys.stdout.write("player_exposure (top 10):\n")
    sys.stdout.write(exposure.to_string(index=False, float_format=lambda v: f"{v:.2f}") + "\n\n")
    sys.stdout.write("impacts (highest closing velocity):\n")
    sys.stdout.write(impacts.to_string(index=False, float_format=lambda v: f"{v:.2f}") + "\n")


def register(app: typer.Typer) -> None:
    @app.command("demo", epilog=_EPILOG)
    def demo(
        warehouse: Path = typer.Option(Path("warehouse"), "--warehouse", "-w", help="Warehouse directory."),
        games: int = typer.Option(3, "--games", min=1, max=8, help="Games to render."),
        seconds: float = typer.Option(20.0, "--seconds", min=1.0, help="Length of each game (s)."),
        size: str = typer.Option("640x360", "--size", help="WIDTHxHEIGHT of the rendered video (1280x720 or smaller is quick)."),
        detector: str = typer.Option("default", "--detector", help="Person/landmark detector backend (default: the shipped RinkNet)."),
        workers: int = typer.Option(2, "--workers", "-j", min=1, help="Parallel renders, games and chunks."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress logs on stderr."),
    ) -> None:
        """Render, ingest and query a small synthetic season end to end."""
        from flows.cli_support import prepare, print_report

        prepare(warehouse, quiet)
        from tasks.synth.config import parse_size

        t0 = time.perf_counter()
        demo_dir = warehouse / "demo"
        manifest = render_season(demo_dir, games, seconds, parse_size(size), workers, quiet)
        config = demo_dir / "config.yaml"
        opts = "{truth: '{truth_dir}'}" if detector == "truth_replay" else "{}"
        config.write_text(
            f"chunk: {{chunk_s: 10.0, detector: {detector}, detector_options: {opts}, "
            f"landmark_detector: {detector}, landmark_options: {opts}}}\n"
        )
        from flows.season import ingest_season

        report = ingest_season(str(manifest), warehouse_dir=str(warehouse), config_path=str(config), workers=workers)
        print_report(report)
        sys.stdout.write("\n")
        _show(warehouse)
        sys.stdout.write("\noracle truth: scripted collisions (highest closing velocity):\n")
        sys.stdout.write(_truth_impacts(manifest) + "\n")
        if not quiet:
            typer.echo(f"demo finished in {time.perf_counter() - t0:.0f} s; warehouse: {warehouse}/rinkflow.duckdb", err=True)
