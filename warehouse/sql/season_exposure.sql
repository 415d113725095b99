-- season_exposure: one row per season and level: games, players, impacts, impacts per game
-- and per hour on ice, counts per closing-velocity band, highest and mean closing velocity.
with g as (
    select season, level, game_id from games
),

i as (
    select season, game_id, band, closing_velocity_mps from impacts
),

p as (
    select season, game_id, player_key, time_on_ice_s from player_exposure
),

per_level_games as (
    select season, level, count(*) as n_games from g group by season, level
),

per_level_impacts as (
    select
        g.season,
        g.level,
        count(i.game_id) as n_impacts,
        count(*) filter (where i.band = 'very_low') as impacts_very_low,
        count(*) filter (where i.band = 'low') as impacts_low,
        count(*) filter (where i.band = 'medium') as impacts_medium,
        count(*) filter (where i.band = 'high') as impacts_high,
        count(*) filter (where i.band = 'very_high') as impacts_very_high,
        max(i.closing_velocity_mps) as max_closing_velocity_mps,
        avg(i.closing_velocity_mps) as mean_closing_velocity_mps
    from g
    left join i on i.game_id = g.game_id and i.season = g.season
    group by g.season, g.level
),

per_level_players as (
    select
        g.season,
        g.level,
        count(distinct p.player_key) as n_players,
        sum(p.time_on_ice_s) as time_on_ice_s
    from g
    left join p on p.game_id = g.game_id and p.season = g.season
    group by g.season, g.level
)

select
    n.season,
    n.level,
    n.n_games,
    pl.n_players,
    im.n_impacts,
    im.n_impacts / n.n_games as impacts_per_game,
    im.n_impacts / nullif(pl.time_on_ice_s / 3600.0, 0) as player_impacts_per_hour_on_ice,
    im.impacts_very_low,
    im.impacts_low,
    im.impacts_medium,
    im.impacts_high,
    im.impacts_very_high,
    im.max_closing_velocity_mps,
    im.mean_closing_velocity_mps
from per_level_games as n
join per_level_impacts as im on im.season = n.season and im.level is not distinct from n.level
join per_level_players as pl on pl.season = n.season and pl.level is not distinct from n.level
