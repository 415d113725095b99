"""``rinkflow synth``: render a synthetic broadcast clip with exact ground truth."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from tasks.errors import InvalidArgumentError

_EPILOG = (
    "Examples:\n\n"
    "  rinkflow synth out/ --scenario game --camera panning --seed 7 --seconds 20 --size 1280x720\n\n"
    "  rinkflow synth out/ --scenario study3 --region C --movement towards_camera --camera zoom "
    "--seconds 4 --preview\n\n"
    "Writes OUT_DIR/<clip_id>.mp4 (H.264) and OUT_DIR/<clip_id>.truth/ (meta.json, camera, objects, "
    "landmarks, impacts parquet; docs/CONTRACTS.md §1); --preview adds <clip_id>.preview.png. "
    "Prints the written paths on stdout."
)


def register(app: typer.Typer) -> None:
    @app.command("synth", epilog=_EPILOG)
    def synth(
        out_dir: Path = typer.Argument(..., help="Output directory (created if missing)."),
        scenario: str = typer.Option("game", "--scenario", help="game | study3."),
        camera: str = typer.Option("panning", "--camera", help="fixed | panning | zoom."),
        seed: int = typer.Option(0, "--seed", help="Random seed: same seed, same clip and truth."),
        seconds: float = typer.Option(10.0, "--seconds", help="Clip length in seconds."),
        size: str = typer.Option("1280x720", "--size", help="WIDTHxHEIGHT (even numbers)."),
        fps: int = typer.Option(30, "--fps", help="Frames per second: 24, 25, 30, 50 or 60."),
        region: str = typer.Option(None, "--region", help="study3 region: A | B | C | D."),
        movement: str = typer.Option(
            None, "--movement", help="study3 movement: lateral | towards_camera | diagonal_1 | diagonal_2."
        ),
        preview: bool = typer.Option(False, "--preview", help="Also write a PNG contact sheet with truth overlaid."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress messages."),
    ) -> None:
        """Render a synthetic hockey clip (H.264 mp4) and its ground-truth directory."""
        from tasks.synth.clip import write_clip
        from tasks.synth.config import ClipConfig, parse_size

        width, height = parse_size(size)
        if scenario == "study3":
            region = region if region is not None else "C"
            movement = movement if movement is not None else "lateral"
        elif region is not None or movement is not None:
            raise InvalidArgumentError(
                "--region/--movement", region or movement, "only with --scenario study3"
            )
        cfg = ClipConfig.from_seconds(
            seconds, fps=fps, scenario=scenario, camera=camera, seed=seed, width=width, height=height,
            region=region, movement=movement,
        )
        start = time.perf_counter()
        last = [0.0]

        def progress(done: int, total: int) -> None:
            now = time.perf_counter()
            if quiet or (now - last[0] < 1.0 and done < total):
                return
            last[0] = now
            rate = done / max(now - start, 1e-9)
            print(f"synth {cfg.clip_id}: {done}/{total} frames ({rate:.1f} fps)", file=sys.stderr)

        paths = write_clip(cfg, out_dir, preview=preview, progress=progress)
        typer.echo(str(paths.video))
        typer.echo(str(paths.truth_dir))
        if paths.preview is not None:
            typer.echo(str(paths.preview))
