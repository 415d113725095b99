"""``rinkflow bench``: run the benchmark scripts in ``benchmarks/`` (one sub-command each).

Each ``benchmarks/<stage>.py`` becomes ``rinkflow bench <stage> [ARGS]…``; the script runs in a
fresh interpreter (so its thread settings and imports do not leak) with the remaining arguments,
and its exit status is the command's. ``rinkflow bench all`` runs every script with its quick
settings where it has a ``--quick`` option.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import typer

BENCH_DIR = Path(__file__).resolve().parents[2] / "benchmarks"

_EPILOG = (
    "Examples:\n\n"
    "  rinkflow bench pipeline --seconds 20\n\n"
    "  rinkflow bench pipeline --help\n\n"
    "  rinkflow bench all\n\n"
    "Figures go to stdout; record them in docs/benchmarks/<stage>.md."
)


def scripts() -> dict[str, Path]:
    return {p.stem: p for p in sorted(BENCH_DIR.glob("*.py")) if not p.stem.startswith("_")}


def run_script(path: Path, args: list[str]) -> int:
    return subprocess.call([sys.executable, str(path), *args])


def register(app: typer.Typer) -> None:
    bench = typer.Typer(name="bench", help="Run benchmarks (benchmarks/*.py).", no_args_is_help=True,
                        epilog=_EPILOG)

    def make(name: str, path: Path) -> None:
        @bench.command(name, context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
                       add_help_option=False, help=f"Run benchmarks/{path.name} (pass --help for its options).")
        def _run(ctx: typer.Context) -> None:
            code = run_script(path, list(ctx.args))
            if code:
                raise typer.Exit(code)

    for name, path in scripts().items():
        make(name, path)

    @bench.command("all", help="Run every benchmark script in turn (quick settings where offered).")
    def _all() -> None:
        failed = []
        for name, path in scripts().items():
            typer.echo(f"== bench {name}", err=True)
            quick = ["--quick"] if "--quick" in path.read_text() else []
            if run_script(path, quick):
                failed.append(name)
        if failed:
            typer.echo(f"rinkflow: error: benchmark(s) failed: {', '.join(failed)}", err=True)
            raise typer.Exit(2)

    app.add_typer(bench)
