-- team_exposure: one row per team (light/dark jersey) per game: players seen, impacts by
-- closing-velocity band, highest and mean closing velocity, and the game's team names.
with per_player as (
    select * from player_exposure
    where team in ('light', 'dark')
),

per_team as (
    select
        season,
        game_id,
        team,
        count(*) as n_players,
        sum(n_impacts) as n_player_impacts,
        sum(n_struck) as n_struck,
        sum(impacts_very_low) as impacts_very_low,
        sum(impacts_low) as impacts_low,
        sum(impacts_medium) as impacts_medium,
        sum(impacts_high) as impacts_high,
        sum(impacts_very_high) as impacts_very_high,
        max(max_closing_velocity_mps) as max_closing_velocity_mps,
        sum(time_on_ice_s) as time_on_ice_s,
        sum(distance_skated_m) as distance_skated_m,
        max(top_speed_mps) as top_speed_mps
    from per_player
    group by season, game_id, team
)

select
    t.*,
    case t.team when 'light' then g.light_team else g.dark_team end as team_name,
    g.level,
    g.date
from per_team as t
left join games as g
  on g.game_id = t.game_id and g.season = t.season
