"""Warehouse benchmark: exposure-model query time over a generated season-size warehouse.

Generates ``--rows`` velocity rows (default 20 M) hive-partitioned by season/game under a
temporary folder in /tmp (deleted afterwards unless ``--keep``), plus the games, impacts and
player_impacts tables those games would have, builds the DuckDB views, and times each query
fully fetched into Arrow, side by side with two baselines over the same files in the same run
(a plain ``count(*)`` scan and a one-column GROUP BY).

    .venv/bin/python benchmarks/warehouse.py                 # 20 M rows, 16 games, 3 repeats
    .venv/bin/python benchmarks/warehouse.py --rows 2000000  # quick look
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from tasks.io.parquet import prepare_table, write_partition
from tasks.warehouse import refresh_warehouse, run_query

FPS = 30.0
PLAYERS_PER_FRAME = 12  # 6 a side
REFEREES_PER_FRAME = 2
IMPACTS_PER_GAME = 250
BANDS = np.array(["very_low", "low", "medium", "high", "very_high"])


def generate_game(
    root: Path, season: str, g: int, n_frames: int, rng: np.random.Generator, with_tracks: bool
) -> int:
    game_id = f"g{g:03d}"
    per_frame = PLAYERS_PER_FRAME + REFEREES_PER_FRAME
    n = n_frames * per_frame
    frame = np.repeat(np.arange(n_frames, dtype=np.int32), per_frame)
    slot = np.tile(np.arange(per_frame, dtype=np.int32), n_frames)
    # line changes: every 45 s the skater slots get new tracks / players (a roster of 20 a side)
    shift = frame // int(45 * FPS)
    is_ref = slot >= PLAYERS_PER_FRAME
    track_id = np.where(is_ref, 1000 + slot, slot * 100 + shift).astype(np.int32)
    player_id = np.where(is_ref, -1, 10_000 * g + (slot // 6) * 20 + (slot + shift) % 20).astype(
        np.int64
    )
    speed = rng.gamma(2.0, 1.6, n)
    heading = rng.uniform(0, 2 * np.pi, n)
    team = np.where(is_ref, "none", np.where(slot < 6, "light", "dark"))
    vel = pa.table(
        {
            "frame": frame,
            "track_id": track_id,
            "player_id": pa.array(player_id, mask=is_ref),
            "team": team,
            "role": np.where(is_ref, "referee", "player"),
            "x_m": rng.uniform(-30, 30, n),
            "y_m": rng.uniform(-12, 12, n),
            "vx_mps": speed * np.cos(heading),
            "vy_mps": speed * np.sin(heading),
            "speed_mps": speed,
            "speed_ci95_mps": rng.uniform(0.05, 0.4, n),
            "method": pa.array(["savgol"] * n).dictionary_encode(),
            "window_frames": np.full(n, 10, np.int32),
            "band": BANDS[
                np.clip(np.searchsorted([2.0, 4.0, 6.0, 8.0], speed, side="right"), 0, 4)
            ],
            "segment": np.zeros(n, np.int32),
        }
    )
    write_partition(
        root,
        "velocities",
        prepare_table("velocities", vel, game_id=game_id, season=season, fps=FPS),
    )
    if with_tracks:  # the tracks table (identity + positions; boxes left null) of the same rows
        trk = vel.select(["frame", "track_id", "player_id", "team", "role", "x_m", "y_m"])
        write_partition(
            root, "tracks", prepare_table("tracks", trk, game_id=game_id, season=season, fps=FPS)
        )
    k = IMPACTS_PER_GAME
    f_imp = np.sort(rng.integers(0, n_frames, k)).astype(np.int32)
    a_slot = rng.integers(0, 6, k)
    b_slot = rng.integers(6, 12, k)
    boards = rng.random(k) < 0.3
    closing = rng.gamma(2.0, 1.5, k)
    imp_ids = [f"{game_id}:{i}" for i in range(k)]
    shift_i = f_imp // int(45 * FPS)
    pa_id = 10_000 * g + (a_slot // 6) * 20 + (a_slot + shift_i) % 20
    pb_id = 10_000 * g + (b_slot // 6) * 20 + (b_slot + shift_i) % 20
    impacts = {
        "impact_id": imp_ids,
        "frame": f_imp,
        "source": ["candidate"] * k,
        "kind": np.where(boards, "player-boards", "player-player"),
        "track_a": (a_slot * 100 + shift_i).astype(np.int32),
        "track_b": pa.array((b_slot * 100 + shift_i).astype(np.int32), mask=boards),
        "player_a": pa_id,
        "player_b": pa.array(pb_id, mask=boards),
        "closing_velocity_mps": closing,
        "band": BANDS[np.clip(np.searchsorted([2.0, 4.0, 6.0, 8.0], closing, side="right"), 0, 4)],
        "contact_type": rng.choice(np.array(["shoulder", "elbow", "stick", "boards"]), k),
    }
    write_partition(
        root,
        "impacts",
        prepare_table("impacts", pa.table(impacts), game_id=game_id, season=season, fps=FPS),
    )
    rows_a = {
        "impact_id": imp_ids,
        "frame": f_imp,
        "track_id": impacts["track_a"],
        "player_id": pa_id,
        "side": ["a"] * k,
    }
    keep_b = ~boards
    rows_b = {
        "impact_id": [i for i, keep in zip(imp_ids, keep_b, strict=True) if keep],
        "frame": f_imp[keep_b],
        "track_id": (b_slot * 100 + shift_i).astype(np.int32)[keep_b],
        "player_id": pb_id[keep_b],
        "side": ["b"] * int(keep_b.sum()),
    }
    pim = pa.concat_tables([pa.table(rows_a), pa.table(rows_b)])
    pim = pim.append_column("role", pa.array(["player"] * pim.num_rows))
    pim = pim.append_column("is_struck", pa.array(rng.random(pim.num_rows) < 0.5))
    write_partition(
        root,
        "player_impacts",
        prepare_table("player_impacts", pim, game_id=game_id, season=season, fps=FPS),
    )
    games = {
        "date": [dt.date(2025, 10, 1) + dt.timedelta(days=g)],
        "level": ["U13" if g % 2 else "U15"],
        "light_team": ["Lynx"],
        "dark_team": ["Bears"],
        "video_path": [f"videos/{game_id}.mp4"],
        "fingerprint": [f"{g:016x}"],
        "fps": [FPS],
        "n_frames": [n_frames],
        "width_px": [1920],
        "height_px": [1080],
        "rink_template": ["nhl"],
        "rink_template_json": [json.dumps({"name": "nhl"})],
        "pipeline_version": ["bench"],
        "config_digest": ["bench"],
        "processed_at": [dt.datetime.now(dt.UTC)],
    }
    write_partition(
        root, "games", prepare_table("games", pa.table(games), game_id=game_id, season=season)
    )
    return n


def timed(wdir: Path, sql: str, repeat: int) -> tuple[float, int]:
    times = []
    rows = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        rows = run_query(wdir, sql).num_rows
        times.append(time.perf_counter() - t0)
    return statistics.median(times), rows


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--rows", type=int, default=20_000_000, help="velocity rows in all")
    ap.add_argument("--games", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", action="store_true", help="keep the generated warehouse")
    ap.add_argument("--no-tracks", action="store_true", help="skip the tracks table (faster)")
    args = ap.parse_args()
    per_frame = PLAYERS_PER_FRAME + REFEREES_PER_FRAME
    n_frames = -(-args.rows // (args.games * per_frame))
    tmp = Path(tempfile.mkdtemp(prefix="rinkflow-bench-wh-", dir="/tmp"))
    try:
        rng = np.random.default_rng(7)
        t0 = time.perf_counter()
        total = sum(
            generate_game(tmp / "parquet", "2025-26", g, n_frames, rng, not args.no_tracks)
            for g in range(1, args.games + 1)
        )
        t_gen = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in (tmp / "parquet").rglob("*.parquet")) / 1e6
        t0 = time.perf_counter()
        refresh_warehouse(tmp)
        t_refresh = time.perf_counter() - t0
        print(
            f"generated {total:,} velocity rows in {args.games} games ({n_frames:,} frames each), "
            f"{size_mb:.0f} MB Parquet, in {t_gen:.1f} s; refresh_warehouse {t_refresh:.2f} s; "
            f"cpus={os.cpu_count()}"
        )
        queries = {
            "baseline: SELECT count(*) FROM velocities": "SELECT count(*) FROM velocities",
            "baseline: GROUP BY track over velocities": (
                "SELECT game_id, track_id, max(speed_mps) FROM velocities GROUP BY ALL"
            ),
            "track_summary recomputed live over velocities (what refresh stores)": (
                "SELECT season, game_id, track_id, player_id, max(team), max(role), count(*), "
                "sum(speed_mps), max(speed_mps), min(frame), max(frame) FROM velocities "
                "WHERE speed_mps IS NOT NULL GROUP BY season, game_id, track_id, player_id"
            ),
            "player_exposure (per player per game)": "SELECT * FROM player_exposure",
            "player_season_exposure (per player per season)": "SELECT * FROM player_season_exposure",
            "team_exposure": "SELECT * FROM team_exposure",
            "season_exposure": "SELECT * FROM season_exposure",
            "player_exposure, one game (partition pruning)": (
                "SELECT * FROM player_exposure WHERE game_id = 'g001'"
            ),
        }
        base = None
        print(f"\n| query | median s (of {args.repeat}) | rows out | × count(*) scan |")
        print("|---|---|---|---|")
        for label, sql in queries.items():
            t, n = timed(tmp, sql, args.repeat)
            base = base or t
            print(f"| {label} | {t:.3f} | {n:,} | {t / base:.1f} |")
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
