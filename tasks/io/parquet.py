"""Validated, atomic, idempotent Parquet tables (DESIGN §3, CONTRACTS §6).

Layout: ``ROOT/<table>/season=<S>/game_id=<G>/part-0.parquet`` (zstd). ``game_id`` and
``season`` are kept inside each file as well as in the path, so a single file is
self-describing and DuckDB's ``hive_partitioning`` can still prune by path.

Typical use from a flow::

    tbl = prepare_table("velocities", velocities_df, game_id="g1", season="2025-26", fps=30.0)
    write_partition(warehouse / "parquet", "velocities", tbl)   # replaces g1's old rows

Rewriting a game's partition replaces it (write ``.partial``, then ``os.replace``), so a rerun
never duplicates rows and a crash never leaves a half-written file visible.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from schemas import CONTRACT_ALIASES, SCHEMA_MAJOR, TABLE_KEY, VERSION_KEY, Table, get_table
from tasks.errors import SchemaError

TableLike: TypeAlias = pa.Table | pd.DataFrame

_PART_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
PART_FILE = "part-0.parquet"


# --- versions ----------------------------------------------------------------------------


def check_schema_version(
    metadata: Mapping[bytes, bytes] | Mapping[str, str] | None, source: str
) -> str:
    """Return the ``major.minor`` stamped in ``metadata``; refuse a missing or unknown major.

    Raises:
        SchemaError: naming ``source``, the supported major and the version found.
    """
    meta = {
        (k.decode() if isinstance(k, bytes) else k): (v.decode() if isinstance(v, bytes) else v)
        for k, v in (metadata or {}).items()
    }
    version = meta.get(VERSION_KEY)
    if version is None:
        raise SchemaError(
            f"{source}: no {VERSION_KEY} in metadata; expected major {SCHEMA_MAJOR}.x"
        )
    try:
        major = int(str(version).split(".")[0])
    except ValueError:
        raise SchemaError(
            f"{source}: malformed {VERSION_KEY} {version!r}; expected 'major.minor'"
        ) from None
    if major != SCHEMA_MAJOR:
        raise SchemaError(
            f"{source}: schema version {version} has unknown major {major}; this reader supports {SCHEMA_MAJOR}.x"
        )
    return str(version)


# --- validation --------------------------------------------------------------------------


def _family(t: pa.DataType) -> str:
    if pa.types.is_null(t):
        return "null"
    if pa.types.is_integer(t):
        return "int"
    if pa.types.is_floating(t):
        return "float"
    if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_string_view(t):
        return "string"
    if pa.types.is_dictionary(t):
        return "string" if _family(t.value_type) == "string" else "dictionary"
    if pa.types.is_boolean(t):
        return "bool"
    if pa.types.is_timestamp(t):
        return "timestamp"
    if pa.types.is_date(t):
        return "date"
    return str(t)


#: target family → source families that may be cast to it (values still checked: safe cast)
_SAFE_FROM: dict[str, set[str]] = {
    "int": {"int", "float"},  # float only when every value is integral (safe cast)
    "float": {"int", "float"},
    "string": {"string"},
    "bool": {"bool"},
    "timestamp": {"timestamp"},
    "date": {"date", "timestamp"},
}


def _to_arrow(table_name: str, data: TableLike) -> pa.Table:
    if isinstance(data, pa.Table):
        return data
    if isinstance(data, pd.DataFrame):
        try:
            return pa.Table.from_pandas(data, preserve_index=False)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise SchemaError(
                f"table {table_name!r}: cannot convert DataFrame to Arrow ({exc})"
            ) from exc
    raise SchemaError(
        f"table {table_name!r}: expected a pyarrow.Table or pandas.DataFrame, got {type(data).__name__}"
    )


def validate_table(table_name: str, data: TableLike) -> pa.Table:
    """Check ``data`` against the declared table and return it in the declared schema.

    Columns are reordered to the declaration; types are cast only where no information can be
    lost (int ↔ int and float → int when the values fit exactly, int → float, float64 → float32, string
    flavours → string, categorical strings → string, all-null → anything).

    Raises:
        SchemaError: unknown table; unknown, missing or wrongly typed column; nulls in a
            required column; a value outside a categorical column's allowed set — each message
            names the table, the column, the expected and the actual value.
    """
    table = get_table(table_name)
    at = _to_arrow(table_name, data)
    names = at.column_names
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SchemaError(f"table {table_name!r}: duplicate column(s) {dup}")
    unknown = [n for n in names if n not in table.field_names]
    if unknown:
        raise SchemaError(
            f"table {table_name!r}: unknown column(s) {unknown}; expected only {list(table.field_names)}"
        )
    missing = [n for n in table.field_names if n not in names]
    if missing:
        raise SchemaError(f"table {table_name!r}: missing column(s) {missing}")
    schema = table.arrow_schema
    columns: list[pa.ChunkedArray] = []
    for fld in table.fields:
        col = at.column(fld.name)
        target = fld.arrow_type
        if not col.type.equals(target):
            src, dst = _family(col.type), _family(target)
            if src != "null" and src not in _SAFE_FROM.get(dst, set()):
                raise SchemaError(
                    f"table {table_name!r}, column {fld.name!r}: expected {target} ({fld.type}), got {col.type}"
                )
            try:
                col = pc.cast(col, target, safe=True)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise SchemaError(
                    f"table {table_name!r}, column {fld.name!r}: expected {target}, got {col.type} "
                    f"with values that do not fit ({exc})"
                ) from exc
        if not table.is_nullable(fld.name) and col.null_count:
            raise SchemaError(
                f"table {table_name!r}, column {fld.name!r}: expected no nulls, got {col.null_count} null(s)"
            )
        if fld.values is not None and len(col):
            present = col.drop_null()
            bad = pc.filter(present, pc.invert(pc.is_in(present, value_set=pa.array(fld.values))))
            if len(bad):
                shown = sorted({str(v) for v in bad.to_pylist()})[:5]
                raise SchemaError(
                    f"table {table_name!r}, column {fld.name!r}: expected one of {list(fld.values)}, got {shown}"
                )
        columns.append(col)
    return pa.Table.from_arrays(columns, schema=schema)


def prepare_table(
    table_name: str,
    data: TableLike,
    *,
    game_id: str,
    season: str,
    fps: float | None = None,
    fill_missing: bool = True,
    drop_extra: bool = False,
    tracks: TableLike | None = None,
) -> pa.Table:
    """Turn a stage's output (CONTRACTS.md column names) into a valid table for one game.

    - renames contract names (``x1`` → ``x1_px`` …, :data:`schemas.CONTRACT_ALIASES`);
    - sets ``game_id`` / ``season`` (a column already there must hold only these values);
    - adds ``t_s = frame / fps`` when absent and ``fps`` is given;
    - turns NaN into null in float columns (SQL aggregates skip nulls, not NaN);
    - with ``fill_missing``, adds absent *nullable* columns as nulls (required ones still fail);
    - with ``drop_extra``, drops columns the table does not declare (else they fail);
    - with ``tracks`` (the game's tracks table), fills absent ``player_id`` / ``team`` /
      ``role`` from it on (frame, track_id) — velocity estimators do not carry them, and the
      exposure models leave referees out by ``role``.
    """
    table = get_table(table_name)
    at = _to_arrow(table_name, data)
    rename = {n: CONTRACT_ALIASES.get(n, n) for n in at.column_names}
    rename = {
        k: v for k, v in rename.items() if v in table.field_names or k not in table.field_names
    }
    at = at.rename_columns([rename.get(n, n) for n in at.column_names])
    if tracks is not None:
        at = _attach_identity(table_name, table, at, tracks)
    n = at.num_rows
    for key, value in (("game_id", game_id), ("season", season)):
        _check_part_value(key, value)
        if key in at.column_names:
            found = {v for v in at.column(key).to_pylist() if v != value}
            if found:
                raise SchemaError(
                    f"table {table_name!r}, column {key!r}: expected only {value!r}, got {sorted(map(str, found))[:3]}"
                )
            at = at.drop_columns([key])
        at = at.append_column(key, pa.array([value] * n, type=pa.string()))
    if (
        "t_s" in table.field_names
        and "t_s" not in at.column_names
        and fps is not None
        and "frame" in at.column_names
    ):
        if not fps > 0:
            raise SchemaError(
                f"table {table_name!r}: fps must be positive to derive t_s, got {fps!r}"
            )
        frame = at.column("frame").to_numpy(zero_copy_only=False).astype(np.float64)
        at = at.append_column("t_s", pa.array(frame / float(fps)))
    if drop_extra:
        at = at.select([c for c in at.column_names if c in table.field_names])
    cols: dict[str, Any] = {}
    for name in at.column_names:
        col = at.column(name)
        if pa.types.is_floating(col.type) and len(col):
            col = pc.if_else(pc.is_nan(col), pa.scalar(None, col.type), col)
        cols[name] = col
    if fill_missing:
        for fld in table.fields:
            if fld.name not in cols and table.is_nullable(fld.name):
                cols[fld.name] = pa.nulls(n, type=fld.arrow_type)
    return validate_table(table_name, pa.table(cols))


_IDENTITY = ("player_id", "team", "role")


def _attach_identity(table_name: str, table: Table, at: pa.Table, tracks: TableLike) -> pa.Table:
    wanted = [c for c in _IDENTITY if c in table.field_names and c not in at.column_names]
    if not wanted:
        return at
    keys = ["frame", "track_id"]
    tr = _to_arrow("tracks", tracks)
    missing = [c for c in keys + wanted if c not in tr.column_names] + [
        c for c in keys if c not in at.column_names
    ]
    if missing:
        raise SchemaError(
            f"table {table_name!r}: cannot take {wanted} from tracks, missing column(s) {missing}"
        )
    left = at.to_pandas()
    right = tr.select(keys + wanted).to_pandas().drop_duplicates(keys)
    for k in keys:
        left[k] = left[k].astype("int64")
        right[k] = right[k].astype("int64")
    merged = left.merge(right, on=keys, how="left", validate="many_to_one")
    return pa.Table.from_pandas(merged, preserve_index=False)


# --- writing -----------------------------------------------------------------------------


def _check_part_value(key: str, value: object) -> str:
    if not isinstance(value, str) or not _PART_RE.match(value):
        raise SchemaError(
            f"partition key {key}={value!r}: expected a non-empty string of letters, digits, '_.+-'"
        )
    return value


def partition_dir(root: str | Path, table_name: str, *, season: str, game_id: str) -> Path:
    """``root/<table>/season=<season>/game_id=<game_id>``."""
    get_table(table_name)
    return (
        Path(root)
        / table_name
        / f"season={_check_part_value('season', season)}"
        / f"game_id={_check_part_value('game_id', game_id)}"
    )


def _single_value(table_name: str, at: pa.Table, key: str, given: str | None) -> str:
    values = set(pc.unique(at.column(key)).to_pylist())
    if given is not None:
        extra = values - {given}
        if extra:
            raise SchemaError(
                f"table {table_name!r}, column {key!r}: expected only {given!r} in this partition, got {sorted(extra)[:3]}"
            )
        return given
    if len(values) != 1:
        raise SchemaError(
            f"table {table_name!r}, column {key!r}: expected exactly one value per partition, got {sorted(values)[:3]}"
            + (" (pass it explicitly for an empty table)" if not values else "")
        )
    return str(next(iter(values)))


def write_partition(
    root: str | Path,
    table_name: str,
    data: TableLike,
    *,
    game_id: str | None = None,
    season: str | None = None,
) -> Path:
    """Validate ``data`` and (re)write its game's partition atomically; return the file path.

    All rows must share one ``game_id`` and ``season`` (taken from the data, or given, which an
    empty table needs). The previous content of the partition is replaced, never appended to.
    """
    at = validate_table(table_name, data)
    gid = _single_value(table_name, at, "game_id", game_id)
    sea = _single_value(table_name, at, "season", season)
    out_dir = partition_dir(root, table_name, season=sea, game_id=gid)
    out_dir.mkdir(parents=True, exist_ok=True)
    final = out_dir / PART_FILE
    partial = out_dir / (PART_FILE + ".partial")
    try:
        pq.write_table(at, partial, compression="zstd", write_statistics=True)
        os.replace(partial, final)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    for other in out_dir.iterdir():  # stale files from an older layout would duplicate rows
        if other.name != PART_FILE and other.suffix == ".parquet":
            other.unlink()
    return final


def write_game_tables(
    root: str | Path, tables: Mapping[str, TableLike], *, game_id: str, season: str
) -> dict[str, Path]:
    """Write several tables of one game (every table validated before any is written)."""
    checked = {name: validate_table(name, data) for name, data in tables.items()}
    return {
        name: write_partition(root, name, at, game_id=game_id, season=season)
        for name, at in checked.items()
    }


def delete_partition(root: str | Path, table_name: str, *, season: str, game_id: str) -> bool:
    """Remove one game's partition of a table; return whether there was one."""
    d = partition_dir(root, table_name, season=season, game_id=game_id)
    if not d.exists():
        return False
    for f in d.iterdir():
        f.unlink()
    d.rmdir()
    return True


# --- reading -----------------------------------------------------------------------------


def partition_files(
    root: str | Path, table_name: str, *, season: str | None = None, game_id: str | None = None
) -> list[Path]:
    """The Parquet files of a table (optionally one season / one game), sorted."""
    get_table(table_name)
    s = f"season={_check_part_value('season', season)}" if season is not None else "season=*"
    g = f"game_id={_check_part_value('game_id', game_id)}" if game_id is not None else "game_id=*"
    return sorted((Path(root) / table_name).glob(f"{s}/{g}/*.parquet"))


def read_table(
    root: str | Path,
    table_name: str,
    *,
    season: str | None = None,
    game_id: str | None = None,
    columns: list[str] | None = None,
) -> pa.Table:
    """Read a table (all games, a season, or one game) in its declared schema.

    Each file's schema version is checked first; an unknown major version is refused.
    A table with no files reads as an empty table of the declared schema.
    """
    table: Table = get_table(table_name)
    if columns is not None:
        bad = [c for c in columns if c not in table.field_names]
        if bad:
            raise SchemaError(
                f"table {table_name!r}: unknown column(s) {bad}; valid: {list(table.field_names)}"
            )
    parts: list[pa.Table] = []
    for path in partition_files(root, table_name, season=season, game_id=game_id):
        meta = pq.read_schema(path).metadata
        check_schema_version(meta, str(path))
        found_table = (meta or {}).get(TABLE_KEY.encode(), b"").decode()
        if found_table != table_name:
            raise SchemaError(f"{path}: expected table {table_name!r}, file says {found_table!r}")
        # read the file itself (not the dataset) so path keys don't clash with file columns
        at = pq.ParquetFile(path).read()
        parts.append(validate_table(table_name, at.replace_schema_metadata(None)))
    out = pa.concat_tables(parts) if parts else table.arrow_schema.empty_table()
    return out.select(columns) if columns is not None else out
