"""What the ``rinkflow`` flow commands share (ingest, run-game, demo, serve): environment set-up
before Prefect is imported, SIGTERM handling and the one-screen season summary on stdout."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any


def prepare(warehouse: Path, quiet: bool) -> None:
    """Call first in a command: keeps Prefect's home in the warehouse, quiets logs with
    ``--quiet``, and turns SIGTERM into a clean exit (lock released, temporary server stopped)."""
    os.environ.setdefault("RINKFLOW_WAREHOUSE", str(warehouse))
    from flows import _env

    _env.configure(warehouse, quiet=quiet)
    _env.install_sigterm_handler()


def report_lines(report: Any) -> list[str]:
    lines = [
        f"games: {report.n_games}  processed: {len(report.processed)}  skipped: {len(report.skipped)}  "
        f"failed: {len(report.failed)}  wall: {report.wall_s:.1f} s"
    ]
    for r in sorted(report.results, key=lambda r: (r.season, r.game_id)):
        if r.status == "processed":
            fps = r.n_frames / r.wall_s if r.wall_s else 0.0
            lines.append(f"  {r.season}/{r.game_id}: processed {r.n_frames} frames in {r.wall_s:.1f} s "
                         f"({fps:.1f} frames/s); tables: {', '.join(sorted(k for k in r.tables if k != 'mcap'))}")
        else:
            lines.append(f"  {r.season}/{r.game_id}: {r.status}")
        for absent in r.absent_stages:
            lines.append(f"    stage absent: {absent}")
    for game, msg in report.failed.items():
        lines.append(f"  {game}: FAILED: {msg}")
    return lines


def print_report(report: Any, as_json: bool = False) -> None:
    if as_json:
        from dataclasses import asdict

        sys.stdout.write(json.dumps(asdict(report), default=str, indent=1) + "\n")
    else:
        sys.stdout.write("\n".join(report_lines(report)) + "\n")
