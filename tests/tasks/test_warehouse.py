"""DuckDB warehouse: views over Parquet (also when tables are empty or missing) and the
exposure models on a hand-built case with known answers."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from schemas import TABLES
from tasks.io.parquet import prepare_table, write_partition
from tasks.warehouse import (
    WarehouseError,
    list_relations,
    load_models,
    refresh_warehouse,
    run_query,
)

SEASON = "2025-26"
FPS = 10.0


def game_row(game_id: str, level: str = "U13") -> pd.DataFrame:
    return pd.DataFrame(
        {
            "game_id": [game_id],
            "season": [SEASON],
            "date": [dt.date(2025, 11, 2)],
            "level": [level],
            "light_team": ["Lynx"],
            "dark_team": ["Bears"],
            "video_path": [f"videos/{game_id}.mp4"],
            "fingerprint": ["abc123"],
            "fps": [FPS],
            "n_frames": [100],
            "width_px": [1280],
            "height_px": [720],
            "rink_template": ["nhl"],
            "rink_template_json": [json.dumps({"name": "nhl"})],
            "pipeline_version": ["0.1.0"],
            "config_digest": ["d1"],
            "processed_at": [pd.Timestamp("2025-11-03 10:00", tz="UTC")],
        }
    )


def velocity_rows(
    track_id: int,
    player_id: int | None,
    team: str,
    speeds: list[float | None],
    role: str = "player",
) -> pd.DataFrame:
    n = len(speeds)
    return pd.DataFrame(
        {
            "frame": np.arange(n),
            "track_id": track_id,
            "player_id": pd.array([player_id] * n, dtype="Int64"),
            "team": team,
            "role": role,
            "x_m": 0.0,
            "y_m": 0.0,
            "vx_mps": [s if s is not None else np.nan for s in speeds],
            "vy_mps": 0.0,
            "speed_mps": [s if s is not None else np.nan for s in speeds],
            "method": "window",
            "window_frames": 10,
        }
    )


def impact_rows(
    rows: list[tuple[int, float, str, str, float, str | None, int, int | None]],
) -> pd.DataFrame:
    """(impact_id, t_s, kind, band, closing_mps, contact_type, track_a, track_b)"""
    return pd.DataFrame(
        {
            "impact_id": [f"i{r[0]}" for r in rows],
            "t_s": [r[1] for r in rows],
            "frame": [round(r[1] * FPS) for r in rows],
            "source": "candidate",
            "kind": [r[2] for r in rows],
            "band": [r[3] for r in rows],
            "closing_velocity_mps": [r[4] for r in rows],
            "contact_type": [r[5] for r in rows],
            "track_a": [r[6] for r in rows],
            "track_b": pd.array([r[7] for r in rows], dtype="Int32"),
        }
    )


def player_impact_rows(rows: list[tuple[int, float, int, int | None, str, bool]]) -> pd.DataFrame:
    """(impact_id, t_s, track_id, player_id, team, is_struck)"""
    return pd.DataFrame(
        {
            "impact_id": [f"i{r[0]}" for r in rows],
            "t_s": [r[1] for r in rows],
            "frame": [round(r[1] * FPS) for r in rows],
            "track_id": [r[2] for r in rows],
            "player_id": pd.array([r[3] for r in rows], dtype="Int64"),
            "team": [r[4] for r in rows],
            "role": "player",
            "speed_mps": 4.0,
            "is_struck": [r[5] for r in rows],
        }
    )


def write(root: Path, table: str, df: pd.DataFrame, game_id: str) -> None:
    write_partition(root, table, prepare_table(table, df, game_id=game_id, season=SEASON, fps=FPS))


@pytest.fixture(scope="module")
def warehouse(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Game g1: player 7 (track 1, light) skates 10 frames at 0.5…5.0 m/s (one frame without a
    speed), track 2 (dark, no player id) 5 frames at 3 m/s, a referee. Three impacts:
    t=0.2 s player-player medium 5 m/s shoulder (1 vs 2), t=0.5 s player-boards high 7 m/s
    (1), t=0.9 s player-player low 3 m/s shoulder (1 vs 2). Game g2: player 7 skates 4 frames
    at 6 m/s and has one impact (very_high, 9 m/s)."""
    wdir = tmp_path_factory.mktemp("wh")
    root = wdir / "parquet"
    write(root, "games", game_row("g1"), "g1")
    write(root, "games", game_row("g2"), "g2")
    speeds_1: list[float | None] = [0.5 * k for k in range(1, 11)] + [None]
    v1 = pd.concat(
        [
            velocity_rows(1, 7, "light", speeds_1),
            velocity_rows(2, None, "dark", [3.0] * 5),
            velocity_rows(3, None, "none", [9.5] * 8, role="referee"),
        ]
    )
    write(root, "velocities", v1, "g1")
    write(root, "velocities", velocity_rows(1, 7, "light", [6.0] * 4), "g2")
    write(
        root,
        "impacts",
        impact_rows(
            [
                (1, 0.2, "player-player", "medium", 5.0, "shoulder", 1, 2),
                (2, 0.5, "player-boards", "high", 7.0, "boards", 1, None),
                (3, 0.9, "player-player", "low", 3.0, "shoulder", 1, 2),
            ]
        ),
        "g1",
    )
    write(
        root,
        "player_impacts",
        player_impact_rows(
            [
                (1, 0.2, 1, 7, "light", False),
                (1, 0.2, 2, None, "dark", True),
                (2, 0.5, 1, 7, "light", True),
                (3, 0.9, 1, 7, "light", True),
                (3, 0.9, 2, None, "dark", False),
            ]
        ),
        "g1",
    )
    write(
        root,
        "impacts",
        impact_rows([(1, 0.3, "player-boards", "very_high", 9.0, None, 1, None)]),
        "g2",
    )
    write(root, "player_impacts", player_impact_rows([(1, 0.3, 1, 7, "light", True)]), "g2")
    refresh_warehouse(wdir)
    return wdir


def rows(wdir: Path, sql: str) -> list[dict[str, object]]:
    return run_query(wdir, sql).to_pylist()


def test_every_model_file_becomes_a_view_or_a_declared_table(warehouse: Path) -> None:
    models = {m.name: m.materialized for m in load_models()}
    assert set(TABLES) <= set(models)
    assert {"player_exposure", "player_season_exposure", "team_exposure", "impact_details"} <= set(
        models
    )
    assert models["track_summary"] == "table"
    assert list_relations(warehouse) == models


def test_every_model_is_one_cte_query_ending_in_a_plain_select() -> None:
    for m in load_models():
        body = "\n".join(line for line in m.sql.splitlines() if not line.strip().startswith("--"))
        assert body.lstrip().lower().startswith("with "), m.path.name
        assert "\nselect" in body.lower(), m.path.name
        assert ";" not in body, m.path.name


def test_base_views_have_the_declared_columns_and_types(warehouse: Path) -> None:
    for name, table in TABLES.items():
        described = run_query(warehouse, f"DESCRIBE {name}").to_pylist()
        assert [(r["column_name"], r["column_type"]) for r in described] == table.sql_columns()


def test_views_work_when_tables_are_empty_or_missing(tmp_path: Path) -> None:
    refresh_warehouse(tmp_path)
    for name in list_relations(tmp_path):
        assert run_query(tmp_path, f"SELECT count(*) AS n FROM {name}").column("n").to_pylist() == [
            0
        ]
    described = run_query(tmp_path, "DESCRIBE impacts").column("column_type").to_pylist()
    assert described == [t for _, t in TABLES["impacts"].sql_columns()]


def test_a_refresh_picks_up_new_partitions_and_rewrites_do_not_duplicate(tmp_path: Path) -> None:
    root = tmp_path / "parquet"
    refresh_warehouse(tmp_path)
    write(root, "velocities", velocity_rows(1, 7, "light", [1.0] * 5), "g1")
    assert rows(tmp_path, "SELECT count(*) AS n FROM velocities") == [
        {"n": 0}
    ]  # empty view until refresh
    refresh_warehouse(tmp_path)
    write(root, "velocities", velocity_rows(1, 7, "light", [1.0] * 5), "g1")
    assert rows(tmp_path, "SELECT count(*) AS n FROM velocities") == [{"n": 5}]


def test_a_stored_model_is_a_snapshot_until_the_next_refresh(tmp_path: Path) -> None:
    root = tmp_path / "parquet"
    write(root, "velocities", velocity_rows(1, 7, "light", [1.0] * 5), "g1")
    refresh_warehouse(tmp_path)
    write(root, "velocities", velocity_rows(2, 8, "dark", [1.0] * 3), "g2")
    sql = "SELECT count(*) AS n FROM track_summary"
    assert rows(tmp_path, sql) == [{"n": 1}]
    refresh_warehouse(tmp_path)
    assert rows(tmp_path, sql) == [{"n": 2}]


def test_the_warehouse_still_works_after_the_folder_is_moved(
    warehouse: Path, tmp_path: Path
) -> None:
    import shutil

    moved = tmp_path / "elsewhere"
    shutil.copytree(warehouse, moved)
    assert rows(moved, "SELECT count(*) AS n FROM velocities") == rows(
        warehouse, "SELECT count(*) AS n FROM velocities"
    )


def test_player_exposure_per_game_has_the_known_answers(warehouse: Path) -> None:
    got = {
        (r["game_id"], r["player_key"]): r
        for r in rows(warehouse, "SELECT * FROM player_exposure ORDER BY game_id, player_key")
    }
    assert set(got) == {("g1", "7"), ("g1", "g1:track:2"), ("g2", "7")}  # referee left out
    p7 = got[("g1", "7")]
    assert p7["player_id"] == 7 and p7["team"] == "light"
    assert p7["n_impacts"] == 3 and p7["n_struck"] == 2
    assert (
        p7["impacts_low"],
        p7["impacts_medium"],
        p7["impacts_high"],
        p7["impacts_very_high"],
    ) == (1, 1, 1, 0)
    assert (p7["impacts_player_player"], p7["impacts_player_boards"]) == (2, 1)
    assert dict(p7["impacts_by_contact_type"]) == {"shoulder": 2, "boards": 1}
    assert p7["max_closing_velocity_mps"] == pytest.approx(7.0)
    assert p7["mean_closing_velocity_mps"] == pytest.approx(5.0)
    assert p7["n_intervals"] == 2
    assert p7["mean_interval_s"] == pytest.approx(0.35)
    assert p7["min_interval_s"] == pytest.approx(0.3)
    assert p7["n_velocity_frames"] == 10  # the frame without a speed is not counted
    assert p7["time_on_ice_s"] == pytest.approx(1.0)
    assert p7["distance_skated_m"] == pytest.approx(2.75)  # (0.5 + … + 5.0) m/s × 0.1 s
    assert p7["top_speed_mps"] == pytest.approx(5.0)
    t2 = got[("g1", "g1:track:2")]
    assert t2["player_id"] is None and t2["n_impacts"] == 2 and t2["n_struck"] == 1
    assert t2["mean_interval_s"] == pytest.approx(0.7) and t2["min_interval_s"] == pytest.approx(
        0.7
    )
    assert t2["time_on_ice_s"] == pytest.approx(0.5) and t2["distance_skated_m"] == pytest.approx(
        1.5
    )
    g2 = got[("g2", "7")]
    assert g2["n_impacts"] == 1 and g2["n_intervals"] == 0 and g2["mean_interval_s"] is None
    assert g2["impacts_very_high"] == 1 and g2["impacts_by_contact_type"] in (None, {}, [])


def test_player_season_exposure_rolls_games_up_without_spanning_intervals(warehouse: Path) -> None:
    r = rows(warehouse, "SELECT * FROM player_season_exposure WHERE player_key = '7'")[0]
    assert r["n_games"] == 2 and r["n_impacts"] == 4
    assert r["n_intervals"] == 2 and r["mean_interval_s"] == pytest.approx(0.35)
    assert r["max_closing_velocity_mps"] == pytest.approx(9.0)
    assert r["time_on_ice_s"] == pytest.approx(1.4)
    assert r["distance_skated_m"] == pytest.approx(2.75 + 2.4)
    assert r["top_speed_mps"] == pytest.approx(6.0)
    assert r["impacts_per_hour_on_ice"] == pytest.approx(4 / (1.4 / 3600))


def test_team_exposure_sums_players_and_names_the_team(warehouse: Path) -> None:
    got = {(r["game_id"], r["team"]): r for r in rows(warehouse, "SELECT * FROM team_exposure")}
    light = got[("g1", "light")]
    assert (
        light["team_name"] == "Lynx" and light["n_players"] == 1 and light["n_player_impacts"] == 3
    )
    assert got[("g1", "dark")]["team_name"] == "Bears"


def test_impact_details_carries_both_players(warehouse: Path) -> None:
    got = {
        int(r["impact_id"][1:]): r
        for r in rows(warehouse, "SELECT * FROM impact_details WHERE game_id = 'g1'")
    }
    assert got[1]["is_struck_a"] is False and got[1]["is_struck_b"] is True
    assert got[1]["speed_a_mps"] == 4.0 and got[2]["speed_b_mps"] is None
    assert got[1]["level"] == "U13"


def test_season_exposure_counts_games_and_impacts(warehouse: Path) -> None:
    r = rows(warehouse, "SELECT * FROM season_exposure")[0]
    assert (r["n_games"], r["n_impacts"], r["impacts_per_game"]) == (2, 4, 2.0)
    assert r["n_players"] == 2  # player 7 and the unidentified track 2


def test_sql_errors_become_one_line_warehouse_errors(warehouse: Path) -> None:
    with pytest.raises(WarehouseError, match=r"query failed: .*no_such_table") as exc:
        run_query(warehouse, "SELECT * FROM no_such_table")
    assert "\n" not in str(exc.value)


def test_a_missing_warehouse_is_reported_with_its_path(tmp_path: Path) -> None:
    with pytest.raises(WarehouseError, match=r"no warehouse at .*rinkflow.duckdb"):
        run_query(tmp_path / "nowhere", "SELECT 1")


def test_read_only_queries_cannot_write(warehouse: Path) -> None:
    with pytest.raises(WarehouseError, match=r"read-only"):
        run_query(warehouse, "CREATE TABLE x AS SELECT 1")


def test_a_model_that_does_not_build_names_its_file(tmp_path: Path) -> None:
    sql_dir = tmp_path / "sql"
    sql_dir.mkdir()
    (sql_dir / "broken.sql").write_text("with a as (select 1) select * from missing_view")
    with pytest.raises(WarehouseError, match=r"broken.sql does not build"):
        refresh_warehouse(tmp_path / "wh", sql_dir=sql_dir)
    assert not (tmp_path / "wh" / "rinkflow.duckdb").exists()


def test_identity_missing_from_velocities_is_taken_from_tracks(tmp_path: Path) -> None:
    root = tmp_path / "parquet"
    write(root, "games", game_row("g1"), "g1")
    vel = pd.concat(
        [velocity_rows(1, None, "light", [2.0] * 4), velocity_rows(9, None, "none", [5.0] * 4)]
    )
    write(root, "velocities", vel.drop(columns=["team", "role"]), "g1")
    tracks = pd.DataFrame(
        {
            "frame": [0, 1, 0],
            "track_id": [1, 1, 9],
            "player_id": pd.array([7, 7, None], dtype="Int64"),
            "team": ["light", "light", "none"],
            "role": ["player", "player", "referee"],
        }
    )
    write(root, "tracks", tracks, "g1")
    refresh_warehouse(tmp_path)
    got = rows(tmp_path, "SELECT player_key, team, top_speed_mps FROM player_exposure")
    assert got == [{"player_key": "7", "team": "light", "top_speed_mps": 2.0}]  # referee left out
