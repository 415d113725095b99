-- detections: One row per detected person box per frame.
-- Columns and types: schemas/tables.py ("detections"); unique key: (game_id, frame, detection_id).
-- Source: parquet/detections/season=*/game_id=*/part-0.parquet (empty typed relation until written).
with source as (
    select * from {{ source('detections') }}
)

select * from source
