"""Field and table declarations: every format is derived from one declaration."""

from __future__ import annotations

import pyarrow as pa
import pytest

from schemas import FIELDS, SCHEMA_VERSION, TABLE_KEY, TABLES, VERSION_KEY, Field, get_table
from schemas.fields import SchemaDeclarationError
from schemas.tables import Table
from tasks.errors import SchemaError


def test_every_table_carries_game_id_and_season_first() -> None:
    for table in TABLES.values():
        assert table.field_names[:2] == ("game_id", "season"), table.name


@pytest.mark.parametrize("name", ["frames", "detections", "tracks", "velocities"])
def test_frame_level_tables_carry_frame_and_t_s(name: str) -> None:
    assert {"frame", "t_s"} <= set(TABLES[name].field_names)


def test_arrow_schema_is_stamped_with_version_and_table_name() -> None:
    schema = TABLES["velocities"].arrow_schema
    assert schema.metadata[VERSION_KEY.encode()] == SCHEMA_VERSION.encode()
    assert schema.metadata[TABLE_KEY.encode()] == b"velocities"
    assert schema.field("speed_mps").metadata[b"unit"] == b"m/s"


def test_a_column_shared_by_tables_has_the_same_type_everywhere() -> None:
    for table in TABLES.values():
        for f in table.arrow_schema:
            assert f.type == FIELDS[f.name].arrow_type


def test_primary_key_columns_are_not_nullable_even_when_the_field_is() -> None:
    velocities = TABLES["velocities"]
    assert FIELDS["track_id"].nullable
    assert not velocities.arrow_schema.field("track_id").nullable
    assert TABLES["tracks"].arrow_schema.field("player_id").nullable


def test_sql_ddl_marks_required_columns_not_null() -> None:
    ddl = TABLES["frames"].create_table_sql()
    assert "status VARCHAR NOT NULL" in ddl
    assert "reproj_rmse_m DOUBLE,\n" in ddl
    assert "PRIMARY KEY (game_id, frame)" in ddl


def test_sql_types_match_arrow_types() -> None:
    assert FIELDS["processed_at"].sql_type == "TIMESTAMP WITH TIME ZONE"
    assert FIELDS["processed_at"].arrow_type == pa.timestamp("us", tz="UTC")
    assert FIELDS["frame"].sql_type == "INTEGER"


def test_column_names_follow_the_unit_naming_rule() -> None:
    for f in FIELDS.values():
        if f.unit == "m":
            assert f.name.endswith("_m"), f.name
        if f.unit == "m/s":
            assert f.name.endswith("_mps"), f.name
        if f.unit == "s":
            assert f.name.endswith("_s"), f.name
        if f.unit == "px":
            assert f.name.endswith("_px"), f.name


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"name": "Bad Name", "type": "string"}, "snake_case"),
        ({"name": "x", "type": "complex"}, "type 'complex' unknown"),
        ({"name": "x", "type": "int32", "values": ("a",)}, "need type 'string'"),
    ],
)
def test_malformed_field_declarations_are_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(SchemaDeclarationError, match=match):
        Field(unit="", description="d", **kwargs)  # type: ignore[arg-type]


def test_a_table_with_an_undeclared_field_is_refused() -> None:
    with pytest.raises(SchemaDeclarationError, match=r"undeclared"):
        Table("t", "d", ("game_id", "season", "nope"), ("game_id",))


def test_unknown_table_name_lists_the_valid_ones() -> None:
    with pytest.raises(SchemaError, match=r"valid tables:.*velocities"):
        get_table("velocity")
