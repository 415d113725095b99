-- player_season_exposure: one row per player per season, rolled up from player_exposure.
-- Intervals between impacts are within games (a season's first impact of a game does not
-- follow the previous game's last); the mean is re-weighted by each game's interval count.
with per_game as (
    select * from player_exposure
)

select
    season,
    player_key,
    max(player_id) as player_id,
    max(team) as team,
    count(*) as n_games,
    sum(n_impacts) as n_impacts,
    sum(n_struck) as n_struck,
    sum(impacts_very_low) as impacts_very_low,
    sum(impacts_low) as impacts_low,
    sum(impacts_medium) as impacts_medium,
    sum(impacts_high) as impacts_high,
    sum(impacts_very_high) as impacts_very_high,
    sum(impacts_player_player) as impacts_player_player,
    sum(impacts_player_boards) as impacts_player_boards,
    max(max_closing_velocity_mps) as max_closing_velocity_mps,
    sum(n_intervals) as n_intervals,
    sum(mean_interval_s * n_intervals) / nullif(sum(n_intervals), 0) as mean_interval_s,
    min(min_interval_s) as min_interval_s,
    sum(time_on_ice_s) as time_on_ice_s,
    sum(distance_skated_m) as distance_skated_m,
    max(top_speed_mps) as top_speed_mps,
    sum(n_impacts) / nullif(sum(time_on_ice_s) / 3600.0, 0) as impacts_per_hour_on_ice
from per_game
group by season, player_key
