"""The DuckDB warehouse: views over the Parquet tables plus the SQL models in
``warehouse/sql/`` (one model per file, dbt-style), and a query runner.

Layout (DESIGN §7): ``<warehouse>/rinkflow.duckdb``, Parquet under ``<warehouse>/parquet``.
View definitions read Parquet through paths *relative to the warehouse directory*; every
connection made here sets DuckDB's ``file_search_path`` to that directory, so the warehouse can
be moved as a whole. (With the DuckDB CLI, start it inside the warehouse directory.)

A model is a view unless its file has a ``-- materialized: table`` line (dbt's config, as a
comment): then the refresh stores its result as a DuckDB table — a snapshot of the Parquet at
refresh time, used for aggregates that would be too slow to recompute on every query (the
per-track velocity summary under ``player_exposure``).

A model file may use ``{{ source('<table>') }}``: it expands to a typed scan of that table's
Parquet files (``read_parquet(..., hive_partitioning = true)``), or to an empty typed relation
when the table has no files yet — so every view exists, with the declared columns, from the
first refresh on.

DuckDB 2.0 rules followed here: results fully fetched (``.arrow()``) before the next statement,
one connection per call (never shared between threads), one writer per file — a refresh builds
a new database file beside the old one and swaps it in with ``os.replace``.
"""

from __future__ import annotations

import os
import re
import uuid
from dataclasses import dataclass
from pathlib import Path

import duckdb
import pyarrow as pa

from schemas import FIELDS, TABLES
from tasks.errors import RinkflowError

DB_FILE = "rinkflow.duckdb"
PARQUET_DIR = "parquet"
SQL_DIR = Path(__file__).resolve().parents[1] / "warehouse" / "sql"

_SOURCE_RE = re.compile(r"\{\{\s*source\(\s*'([a-z_]+)'\s*\)\s*\}\}")
_MATERIALIZED_RE = re.compile(r"^--\s*materialized:\s*(\w+)\s*$", re.MULTILINE)
MATERIALIZATIONS = ("view", "table")


class WarehouseError(RinkflowError):
    """The warehouse is missing, a model does not build, or a query fails."""


@dataclass(frozen=True)
class Model:
    """One SQL model: view (or table) ``name`` defined by the select in ``sql`` (from ``path``)."""

    name: str
    sql: str
    path: Path
    materialized: str = "view"

    def __post_init__(self) -> None:
        if self.materialized not in MATERIALIZATIONS:
            raise WarehouseError(
                f"model file {self.path}: materialized {self.materialized!r}; allowed: {list(MATERIALIZATIONS)}"
            )
        if not re.match(r"^[a-z][a-z0-9_]*$", self.name):
            raise WarehouseError(f"model file {self.path}: name {self.name!r} must be snake_case")
        if not self.sql.strip():
            raise WarehouseError(f"model file {self.path}: empty SQL")


def load_models(sql_dir: str | Path = SQL_DIR) -> list[Model]:
    """Every ``*.sql`` file of ``sql_dir`` as a :class:`Model`, sorted by name."""
    d = Path(sql_dir)
    if not d.is_dir():
        raise WarehouseError(f"SQL model folder {d} does not exist")
    models = []
    for p in sorted(d.glob("*.sql")):
        text = p.read_text().strip().rstrip(";").strip()
        mat = _MATERIALIZED_RE.search(text)
        models.append(Model(p.stem, text, p, mat.group(1) if mat else "view"))
    return models


def _sql_str(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


def _parquet_ref(warehouse_dir: Path, parquet_dir: Path, table: str) -> str:
    try:
        rel = parquet_dir.resolve().relative_to(warehouse_dir.resolve())
        base = rel.as_posix()
    except ValueError:
        base = parquet_dir.resolve().as_posix()
    return f"{base}/{table}/season=*/game_id=*/*.parquet"


def _scan_sql(
    con: duckdb.DuckDBPyConnection, warehouse_dir: Path, parquet_dir: Path, table: str
) -> str:
    """A typed relation over ``table``'s Parquet files (or an empty one when it has none)."""
    decl = TABLES[table]
    files = list((parquet_dir / table).glob("season=*/game_id=*/*.parquet"))
    if not files:
        cols = ", ".join(f"CAST(NULL AS {t}) AS {n}" for n, t in decl.sql_columns())
        return f"(SELECT {cols} WHERE false)"
    glob = _parquet_ref(warehouse_dir, parquet_dir, table)
    scan = (
        f"read_parquet({_sql_str(glob)}, hive_partitioning = true, union_by_name = true, "
        "hive_types = {'season': VARCHAR, 'game_id': VARCHAR})"
    )
    present = {row[0] for row in con.sql(f"DESCRIBE SELECT * FROM {scan}").fetchall()}
    cols = ", ".join(
        (f"CAST({n} AS {t}) AS {n}" if n in present else f"CAST(NULL AS {t}) AS {n}")
        for n, t in decl.sql_columns()
    )
    return f"(SELECT {cols} FROM {scan})"


def _connect(db_path: Path, warehouse_dir: Path, read_only: bool) -> duckdb.DuckDBPyConnection:
    con = duckdb.connect(str(db_path), read_only=read_only)
    con.sql(f"SET file_search_path = {_sql_str(str(warehouse_dir.resolve()))}")
    return con


def refresh_warehouse(
    warehouse_dir: str | Path,
    *,
    parquet_dir: str | Path | None = None,
    sql_dir: str | Path = SQL_DIR,
) -> Path:
    """Create or rebuild ``<warehouse_dir>/rinkflow.duckdb`` with a view per model; return its path.

    Models may reference each other by view name; they are created in dependency order
    (retrying until no model is left or none makes progress). The new file replaces the old
    one atomically, so readers never see a half-built warehouse.

    Raises:
        WarehouseError: a model that does not build (its file and DuckDB's message).
    """
    wdir = Path(warehouse_dir)
    wdir.mkdir(parents=True, exist_ok=True)
    pdir = Path(parquet_dir) if parquet_dir is not None else wdir / PARQUET_DIR
    models = load_models(sql_dir)
    final = wdir / DB_FILE
    # a private name per refresh: two concurrent refreshes never write the same file
    partial = wdir / f"{DB_FILE}.{os.getpid()}.{uuid.uuid4().hex[:8]}.partial"
    try:
        con = _connect(partial, wdir, read_only=False)
        try:
            pending = list(models)
            errors: dict[str, str] = {}
            while pending:
                left: list[Model] = []
                for m in pending:
                    body = _SOURCE_RE.sub(
                        lambda mt, m=m: _source(con, wdir, pdir, mt.group(1), m),  # type: ignore[misc]
                        m.sql,
                    )
                    try:
                        kind = "TABLE" if m.materialized == "table" else "VIEW"
                        con.sql(f"CREATE OR REPLACE {kind} {m.name} AS\n{body}")
                    except duckdb.Error as exc:
                        errors[m.name] = str(exc).splitlines()[0]
                        left.append(m)
                if len(left) == len(pending):
                    first = left[0]
                    raise WarehouseError(
                        f"model {first.path.name} does not build: {errors[first.name]}"
                    )
                pending = left
            con.sql("CHECKPOINT")
        finally:
            con.close()
        os.replace(partial, final)
    except BaseException:
        partial.unlink(missing_ok=True)
        Path(str(partial) + ".wal").unlink(missing_ok=True)
        raise
    return final


def _source(
    con: duckdb.DuckDBPyConnection, wdir: Path, pdir: Path, table: str, model: Model
) -> str:
    if table not in TABLES:
        raise WarehouseError(
            f"model {model.path.name}: source({table!r}) is not a declared table; valid: {sorted(TABLES)}"
        )
    return _scan_sql(con, wdir, pdir, table)


def run_query(warehouse_dir: str | Path, sql: str, *, read_only: bool = True) -> pa.Table:
    """Run ``sql`` against the warehouse and return the (last statement's) result as Arrow.

    Statements without a result (``SET``, DDL) give an empty table.

    Raises:
        WarehouseError: no warehouse file (run a refresh first), or the SQL fails (one line).
    """
    wdir = Path(warehouse_dir)
    db = wdir / DB_FILE
    if not db.exists():
        raise WarehouseError(
            f"no warehouse at {db} (expected {DB_FILE} in {wdir}); build it with refresh_warehouse "
            "or `rinkflow query --refresh`"
        )
    if not sql.strip():
        raise WarehouseError("empty SQL query")
    try:
        con = _connect(db, wdir, read_only=read_only)
    except duckdb.Error as exc:
        raise WarehouseError(f"cannot open {db}: {str(exc).splitlines()[0]}") from exc
    try:
        rel = con.sql(sql)
        if rel is None:
            return pa.table({})
        return rel.to_arrow_table()
    except duckdb.Error as exc:
        msg = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        raise WarehouseError(f"query failed: {msg}") from exc
    finally:
        con.close()


def list_relations(warehouse_dir: str | Path) -> dict[str, str]:
    """Name → ``view`` or ``table`` for every model in the warehouse."""
    tbl = run_query(
        warehouse_dir,
        "SELECT view_name AS name, 'view' AS kind FROM duckdb_views() WHERE NOT internal "
        "UNION ALL SELECT table_name, 'table' FROM duckdb_tables() WHERE NOT internal "
        "ORDER BY name",
    )
    return {str(r["name"]): str(r["kind"]) for r in tbl.to_pylist()}


def declared_sql_type(column: str) -> str:
    """The DuckDB type of a declared column (for hand-written SQL)."""
    if column not in FIELDS:
        raise WarehouseError(f"column {column!r} is not declared in schemas.fields")
    return FIELDS[column].sql_type
