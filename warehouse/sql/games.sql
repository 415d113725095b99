-- games: One row per processed game: provenance, video geometry, rink template, teams.
-- Columns and types: schemas/tables.py ("games"); unique key: (game_id).
-- Source: parquet/games/season=*/game_id=*/part-0.parquet (empty typed relation until written).
with source as (
    select * from {{ source('games') }}
)

select * from source
