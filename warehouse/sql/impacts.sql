-- impacts: One row per impact (upstream event or detected contact) with its closing velocity.
-- Columns and types: schemas/tables.py ("impacts"); unique key: (game_id, impact_id).
-- Source: parquet/impacts/season=*/game_id=*/part-0.parquet (empty typed relation until written).
with source as (
    select * from {{ source('impacts') }}
)

select * from source
