-- tracks: One row per track per frame: box, foot point, rink position and quality flags.
-- Columns and types: schemas/tables.py ("tracks"); unique key: (game_id, frame, track_id).
-- Source: parquet/tracks/season=*/game_id=*/part-0.parquet (empty typed relation until written).
with source as (
    select * from {{ source('tracks') }}
)

select * from source
