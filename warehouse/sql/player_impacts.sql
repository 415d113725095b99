-- player_impacts: One row per player per impact: the player's velocity over the window before contact.
-- Columns and types: schemas/tables.py ("player_impacts"); unique key: (game_id, impact_id, track_id).
-- Source: parquet/player_impacts/season=*/game_id=*/part-0.parquet (empty typed relation until written).
with source as (
    select * from {{ source('player_impacts') }}
)

select * from source
