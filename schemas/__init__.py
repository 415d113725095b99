"""Table and message schemas, each column declared once (:mod:`schemas.fields`), tables in
:mod:`schemas.tables`, MCAP message schemas in :mod:`schemas.messages`."""

from schemas.fields import FIELDS, LOGICAL_TYPES, Field, SchemaDeclarationError
from schemas.tables import (
    CONTRACT_ALIASES,
    PARTITION_KEYS,
    SCHEMA_MAJOR,
    SCHEMA_VERSION,
    TABLE_KEY,
    TABLES,
    VERSION_KEY,
    Table,
    get_table,
)

__all__ = [
    "CONTRACT_ALIASES",
    "FIELDS",
    "LOGICAL_TYPES",
    "PARTITION_KEYS",
    "SCHEMA_MAJOR",
    "SCHEMA_VERSION",
    "TABLES",
    "TABLE_KEY",
    "VERSION_KEY",
    "Field",
    "SchemaDeclarationError",
    "Table",
    "get_table",
]
