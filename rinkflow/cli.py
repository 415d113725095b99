"""The one `rinkflow` command. Each sub-command lives in ``rinkflow/commands/<name>.py`` and
exposes ``register(app: typer.Typer) -> None``; modules are discovered at start-up so stages
can land independently.

Conventions (DESIGN §7): progress on stderr, results on stdout, exit 0 on success and non-zero
with a one-line reason on failure, ``--quiet`` everywhere.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

from rinkflow import __version__
from rinkflow import commands as _commands
from rinkflow.errors import RinkflowError

app = typer.Typer(
    name="rinkflow",
    help="Single-camera ice-hockey video → player velocity and head-impact exposure datasets.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback(invoke_without_command=True)
def _root(
    version: bool = typer.Option(False, "--version", help="Print the version and exit."),
) -> None:
    if version:
        typer.echo(__version__)
        raise typer.Exit(0)


def _load_commands() -> None:
    for mod in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if mod.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_commands.__name__}.{mod.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(app)


_load_commands()


def main(argv: list[str] | None = None) -> int:
    """Entry point: turns project errors into a one-line message and exit status 2."""
    try:
        app(args=argv, standalone_mode=False)
    except RinkflowError as exc:
        typer.echo(f"rinkflow: error: {exc}", err=True)
        return 2
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        typer.echo("rinkflow: aborted", err=True)
        return 130
    except Exception as exc:  # click usage errors and friends
        import click

        if isinstance(exc, click.exceptions.UsageError):
            exc.show()
            return 2
        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
