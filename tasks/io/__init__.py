"""Writers and readers of the project's outputs: Parquet tables (:mod:`tasks.io.parquet`)
and per-game MCAP traces (:mod:`tasks.io.mcap`)."""
