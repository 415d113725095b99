"""Parquet writer: validation, atomic idempotent partitions, version checks, reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from schemas import SCHEMA_VERSION, TABLES, VERSION_KEY
from tasks.errors import SchemaError
from tasks.io import parquet as pio
from tasks.io.parquet import (
    check_schema_version,
    partition_files,
    prepare_table,
    read_table,
    validate_table,
    write_game_tables,
    write_partition,
)


def velocities_df(n: int = 6, game_id: str = "g1", speed: float = 3.0) -> pd.DataFrame:
    frame = np.arange(n)
    return pd.DataFrame(
        {
            "game_id": game_id,
            "season": "2025-26",
            "frame": frame,
            "t_s": frame / 30.0,
            "track_id": 1,
            "player_id": pd.array([7] * n, dtype="Int64"),
            "team": "light",
            "role": "player",
            "x_m": np.linspace(0, 1, n),
            "y_m": 0.0,
            "vx_mps": speed,
            "vy_mps": 0.0,
            "speed_mps": speed,
            "speed_ci95_mps": 0.1,
            "method": "window",
            "window_frames": 10,
            "band": "low",
            "segment": 0,
        }
    )


def test_a_valid_dataframe_comes_back_in_the_declared_schema() -> None:
    at = validate_table("velocities", velocities_df())
    assert at.schema.equals(TABLES["velocities"].arrow_schema, check_metadata=False)
    assert at.schema.field("frame").type == pa.int32()  # int64 → int32 safe cast


def test_a_missing_column_is_named() -> None:
    with pytest.raises(SchemaError, match=r"'velocities': missing column\(s\) \['band'\]"):
        validate_table("velocities", velocities_df().drop(columns=["band"]))


def test_an_unknown_column_is_named() -> None:
    with pytest.raises(SchemaError, match=r"unknown column\(s\) \['speed_kph'\]"):
        validate_table("velocities", velocities_df().assign(speed_kph=1.0))


def test_a_wrong_type_names_table_column_expected_and_actual() -> None:
    df = velocities_df().assign(speed_mps="fast")
    with pytest.raises(SchemaError) as exc:
        validate_table("velocities", df)
    msg = str(exc.value)
    assert "'velocities'" in msg and "'speed_mps'" in msg and "double" in msg and "string" in msg


def test_a_float_column_where_an_integer_is_declared_is_refused_when_values_are_fractional() -> (
    None
):
    df = velocities_df().assign(frame=np.arange(6) + 0.5)
    with pytest.raises(SchemaError, match=r"'frame'.*do not fit"):
        validate_table("velocities", df)


def test_an_integer_too_large_for_int32_is_refused() -> None:
    df = velocities_df().assign(frame=np.full(6, 2**40))
    with pytest.raises(SchemaError, match=r"'frame'"):
        validate_table("velocities", df)


def test_nulls_in_a_required_column_are_refused() -> None:
    df = velocities_df()
    df["track_id"] = pd.array([1, None, 1, 1, 1, 1], dtype="Int64")
    with pytest.raises(SchemaError, match=r"'track_id': expected no nulls, got 1"):
        validate_table("velocities", df)


def test_a_categorical_value_outside_the_allowed_set_is_refused() -> None:
    df = velocities_df().assign(band="ludicrous")
    with pytest.raises(SchemaError, match=r"'band': expected one of .*got \['ludicrous'\]"):
        validate_table("velocities", df)


def test_prepare_table_maps_contract_names_fills_keys_t_s_and_nullable_columns() -> None:
    tracks = pd.DataFrame(
        {
            "frame": [0, 1, 2],
            "track_id": [3, 3, 3],
            "player_id": [None, None, None],
            "team": ["dark"] * 3,
            "role": ["player"] * 3,
            "x1": [10.0, 11, 12],
            "y1": [20.0, 20, 20],
            "x2": [30.0, 31, 32],
            "y2": [80.0, 80, 80],
            "score": [0.9, 0.8, 0.7],
            "foot_u_px": [20.0, 21, 22],
            "foot_v_px": [80.0, 80, 80],
            "x_m": [1.0, np.nan, 3.0],
            "y_m": [0.0, np.nan, 0.0],
        }
    )
    at = prepare_table("tracks", tracks, game_id="g9", season="2024-25", fps=25.0)
    assert at.column("game_id").to_pylist() == ["g9"] * 3
    assert at.column("t_s").to_pylist() == [0.0, 0.04, 0.08]
    assert at.column("x1_px").to_pylist() == [10.0, 11.0, 12.0]
    assert at.column("x_m").to_pylist() == [1.0, None, 3.0]  # NaN → null
    assert at.column("is_on_ice").null_count == 3


def test_prepare_table_refuses_rows_of_another_game() -> None:
    with pytest.raises(SchemaError, match=r"expected only 'g2'"):
        prepare_table("velocities", velocities_df(game_id="g1"), game_id="g2", season="2025-26")


def test_writing_a_partition_twice_gives_the_same_rows_not_twice_as_many(tmp_path: Path) -> None:
    write_partition(tmp_path, "velocities", velocities_df(6))
    first = read_table(tmp_path, "velocities")
    path = write_partition(tmp_path, "velocities", velocities_df(6))
    second = read_table(tmp_path, "velocities")
    assert path == tmp_path / "velocities" / "season=2025-26" / "game_id=g1" / "part-0.parquet"
    assert second.num_rows == first.num_rows == 6
    assert second.equals(first)


def test_rewriting_a_partition_replaces_its_rows_and_leaves_other_games_alone(
    tmp_path: Path,
) -> None:
    write_partition(tmp_path, "velocities", velocities_df(6, "g1"))
    write_partition(tmp_path, "velocities", velocities_df(4, "g2"))
    write_partition(tmp_path, "velocities", velocities_df(3, "g1", speed=5.0))
    g1 = read_table(tmp_path, "velocities", game_id="g1")
    assert g1.num_rows == 3
    assert set(g1.column("speed_mps").to_pylist()) == {5.0}
    assert read_table(tmp_path, "velocities", game_id="g2").num_rows == 4
    assert read_table(tmp_path, "velocities").num_rows == 7


def test_a_failed_write_leaves_neither_a_partial_file_nor_a_damaged_partition(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_partition(tmp_path, "velocities", velocities_df(6))

    def boom(table: pa.Table, where: Path, **kw: object) -> None:
        Path(where).write_bytes(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(pio.pq, "write_table", boom)
    with pytest.raises(OSError, match=r"disk full"):
        write_partition(tmp_path, "velocities", velocities_df(2))
    monkeypatch.undo()
    part_dir = tmp_path / "velocities" / "season=2025-26" / "game_id=g1"
    assert sorted(p.name for p in part_dir.iterdir()) == ["part-0.parquet"]
    assert read_table(tmp_path, "velocities").num_rows == 6


def test_an_invalid_table_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(SchemaError):
        write_partition(tmp_path, "velocities", velocities_df().drop(columns=["band"]))
    assert not (tmp_path / "velocities").exists()


def test_rows_of_two_games_cannot_share_one_partition(tmp_path: Path) -> None:
    df = pd.concat([velocities_df(2, "g1"), velocities_df(2, "g2")])
    with pytest.raises(SchemaError, match=r"exactly one value per partition"):
        write_partition(tmp_path, "velocities", df)


def test_an_empty_table_needs_its_game_given_and_then_empties_the_partition(tmp_path: Path) -> None:
    write_partition(tmp_path, "velocities", velocities_df(6))
    empty = velocities_df(0)
    with pytest.raises(SchemaError, match=r"pass it explicitly"):
        write_partition(tmp_path, "velocities", empty)
    write_partition(tmp_path, "velocities", empty, game_id="g1", season="2025-26")
    assert read_table(tmp_path, "velocities").num_rows == 0


def test_files_are_zstd_compressed_and_stamped_with_the_schema_version(tmp_path: Path) -> None:
    path = write_partition(tmp_path, "velocities", velocities_df())
    meta = pq.ParquetFile(path).metadata
    assert meta.row_group(0).column(0).compression == "ZSTD"
    assert meta.metadata[VERSION_KEY.encode()] == SCHEMA_VERSION.encode()


def test_a_file_with_an_unknown_major_version_is_refused(tmp_path: Path) -> None:
    path = write_partition(tmp_path, "velocities", velocities_df())
    at = pq.read_table(path)
    pq.write_table(
        at.replace_schema_metadata({VERSION_KEY: "2.0", "rinkflow.table": "velocities"}), path
    )
    with pytest.raises(SchemaError, match=r"unknown major 2; this reader supports 1.x"):
        read_table(tmp_path, "velocities")


def test_a_newer_minor_version_is_accepted_and_a_missing_version_refused() -> None:
    assert check_schema_version({VERSION_KEY: "1.7"}, "x") == "1.7"
    with pytest.raises(SchemaError, match=r"no rinkflow.schema_version"):
        check_schema_version({}, "some.parquet")


def test_reading_a_table_with_no_files_gives_an_empty_declared_table(tmp_path: Path) -> None:
    at = read_table(tmp_path, "impacts")
    assert at.num_rows == 0
    assert at.column_names == list(TABLES["impacts"].field_names)


def test_write_game_tables_writes_nothing_if_any_table_is_invalid(tmp_path: Path) -> None:
    bad = velocities_df().drop(columns=["band"])
    with pytest.raises(SchemaError):
        write_game_tables(
            tmp_path, {"velocities": velocities_df(), "tracks": bad}, game_id="g1", season="2025-26"
        )
    assert partition_files(tmp_path, "velocities") == []


def test_partition_values_that_would_escape_the_folder_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SchemaError, match=r"partition key game_id='../x'"):
        write_partition(tmp_path, "velocities", velocities_df(game_id="../x"))


def test_a_float_player_id_with_nan_from_pandas_becomes_a_nullable_integer() -> None:
    df = velocities_df(3).assign(player_id=[7.0, np.nan, 8.0])
    at = prepare_table("velocities", df, game_id="g1", season="2025-26")
    assert at.column("player_id").type == pa.int64()
    assert at.column("player_id").to_pylist() == [7, None, 8]


def test_prepare_table_takes_player_team_and_role_of_velocities_from_tracks() -> None:
    vel = velocities_df(3).drop(columns=["game_id", "season", "player_id", "team", "role"])
    tracks = pd.DataFrame(
        {
            "frame": [0, 1, 2, 0],
            "track_id": [1, 1, 1, 2],
            "player_id": [7.0, 7.0, np.nan, 9.0],
            "team": ["light", "light", "light", "dark"],
            "role": ["player", "player", "player", "referee"],
        }
    )
    at = prepare_table("velocities", vel, game_id="g1", season="2025-26", tracks=tracks)
    assert at.column("player_id").to_pylist() == [7, 7, None]
    assert at.column("role").to_pylist() == ["player"] * 3


def test_stage_outputs_of_the_impact_finder_fit_the_declared_tables() -> None:
    from tasks.impacts.core import IMPACT_COLUMNS, PLAYER_IMPACT_COLUMNS

    assert set(IMPACT_COLUMNS) <= set(TABLES["impacts"].field_names)
    assert set(PLAYER_IMPACT_COLUMNS) - set(TABLES["player_impacts"].field_names) <= {
        "kind",
        "source",
    }
