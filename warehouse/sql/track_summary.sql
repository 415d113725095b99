-- track_summary: one row per track (and player id) per game — frames with a speed, summed and
-- top speed, first/last frame — the velocity aggregate under player_exposure.
-- player_id / team / role come from the velocity rows, or, where those leave them null (the
-- velocity estimator does not carry them), from the game's tracks table.
-- materialized: table
-- (stored at refresh time: re-aggregating every velocity row on each exposure query would take
-- seconds per season; run refresh_warehouse after writing Parquet, as the flows do.)
with velocities_with_speed as (
    select season, game_id, track_id, player_id, team, role, frame, speed_mps
    from velocities
    where speed_mps is not null
),

per_track as (
    select
        season,
        game_id,
        track_id,
        player_id,
        max(team) as team,
        max(role) as role,
        count(*) as n_velocity_frames,
        sum(speed_mps) as speed_sum_mps,
        max(speed_mps) as top_speed_mps,
        min(frame) as first_frame,
        max(frame) as last_frame
    from velocities_with_speed
    group by season, game_id, track_id, player_id
),

track_identity as (
    select
        season,
        game_id,
        track_id,
        max(player_id) as player_id,
        max(team) as team,
        max(role) as role
    from tracks
    group by season, game_id, track_id
)

select
    v.season,
    v.game_id,
    v.track_id,
    coalesce(v.player_id, t.player_id) as player_id,
    coalesce(v.team, t.team) as team,
    coalesce(v.role, t.role) as role,
    v.n_velocity_frames,
    v.speed_sum_mps,
    v.top_speed_mps,
    v.first_frame,
    v.last_frame
from per_track as v
left join track_identity as t
  on t.season = v.season and t.game_id = v.game_id and t.track_id = v.track_id
