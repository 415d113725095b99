-- frames: One row per video frame: the image→rink homography and its quality.
-- Columns and types: schemas/tables.py ("frames"); unique key: (game_id, frame).
-- Source: parquet/frames/season=*/game_id=*/part-0.parquet (empty typed relation until written).
with source as (
    select * from {{ source('frames') }}
)

select * from source
