-- velocities: One row per track per frame: smoothed rink position and velocity.
-- Columns and types: schemas/tables.py ("velocities"); unique key: (game_id, frame, track_id).
-- Source: parquet/velocities/season=*/game_id=*/part-0.parquet (empty typed relation until written).
with source as (
    select * from {{ source('velocities') }}
)

select * from source
