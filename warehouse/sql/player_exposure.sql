-- player_exposure: one row per player per game — impacts (total, per closing-velocity band, per
-- kind and per contact type), highest closing velocity, intervals between the player's
-- impacts, time on ice, distance skated and top speed.
--
-- Player key: player_id when known, else '<game_id>:track:<track_id>' (an unidentified track
-- counts as its own player, within its game only). Referees are left out.
-- Time on ice = velocity rows / fps (frames in which the player was tracked with a velocity);
-- distance skated = sum(speed_mps) / fps (the speed integrated over those frames); both null
-- when the game has no row in `games`. Impact bands are those of the impact's closing velocity.
-- Skating figures come from track_summary (a table stored at refresh time).
with game_rates as (
    select game_id, season, fps
    from games
),

skating_tracks as (
    select * from track_summary
    where role is distinct from 'referee'
),

skating as (
    select
        season,
        game_id,
        case when player_id is null then game_id || ':track:' || track_id
             else cast(player_id as varchar) end as player_key,
        max(player_id) as player_id,
        max(team) as team,
        sum(n_velocity_frames) as n_velocity_frames,
        sum(speed_sum_mps) as speed_sum_mps,
        max(top_speed_mps) as top_speed_mps
    from skating_tracks
    group by all
),

player_impact_rows as (
    select
        pi.season,
        pi.game_id,
        case when pi.player_id is null then pi.game_id || ':track:' || pi.track_id
             else cast(pi.player_id as varchar) end as player_key,
        pi.player_id,
        pi.team,
        pi.is_struck,
        i.impact_id,
        i.t_s,
        i.kind,
        i.band,
        i.contact_type,
        i.closing_velocity_mps
    from player_impacts as pi
    join impacts as i
      on i.game_id = pi.game_id and i.season = pi.season and i.impact_id = pi.impact_id
    where pi.role is distinct from 'referee'
),

impact_intervals as (
    select
        *,
        t_s - lag(t_s) over (partition by season, game_id, player_key order by t_s, impact_id)
            as interval_s
    from player_impact_rows
),

impact_counts as (
    select
        season,
        game_id,
        player_key,
        max(player_id) as player_id,
        max(team) as team,
        count(*) as n_impacts,
        count(*) filter (where is_struck) as n_struck,
        count(*) filter (where band = 'very_low') as impacts_very_low,
        count(*) filter (where band = 'low') as impacts_low,
        count(*) filter (where band = 'medium') as impacts_medium,
        count(*) filter (where band = 'high') as impacts_high,
        count(*) filter (where band = 'very_high') as impacts_very_high,
        count(*) filter (where kind = 'player-player') as impacts_player_player,
        count(*) filter (where kind = 'player-boards') as impacts_player_boards,
        histogram(contact_type) filter (where contact_type is not null) as impacts_by_contact_type,
        max(closing_velocity_mps) as max_closing_velocity_mps,
        avg(closing_velocity_mps) as mean_closing_velocity_mps,
        count(interval_s) as n_intervals,
        avg(interval_s) as mean_interval_s,
        min(interval_s) as min_interval_s
    from impact_intervals
    group by season, game_id, player_key
),

joined as (
    select
        coalesce(s.season, c.season) as season,
        coalesce(s.game_id, c.game_id) as game_id,
        coalesce(s.player_key, c.player_key) as player_key,
        coalesce(s.player_id, c.player_id) as player_id,
        coalesce(s.team, c.team) as team,
        coalesce(c.n_impacts, 0) as n_impacts,
        coalesce(c.n_struck, 0) as n_struck,
        coalesce(c.impacts_very_low, 0) as impacts_very_low,
        coalesce(c.impacts_low, 0) as impacts_low,
        coalesce(c.impacts_medium, 0) as impacts_medium,
        coalesce(c.impacts_high, 0) as impacts_high,
        coalesce(c.impacts_very_high, 0) as impacts_very_high,
        coalesce(c.impacts_player_player, 0) as impacts_player_player,
        coalesce(c.impacts_player_boards, 0) as impacts_player_boards,
        c.impacts_by_contact_type,
        c.max_closing_velocity_mps,
        c.mean_closing_velocity_mps,
        coalesce(c.n_intervals, 0) as n_intervals,
        c.mean_interval_s,
        c.min_interval_s,
        coalesce(s.n_velocity_frames, 0) as n_velocity_frames,
        s.speed_sum_mps,
        s.top_speed_mps
    from skating as s
    full outer join impact_counts as c
      on s.season = c.season and s.game_id = c.game_id and s.player_key = c.player_key
)

select
    j.season,
    j.game_id,
    j.player_key,
    j.player_id,
    j.team,
    j.n_impacts,
    j.n_struck,
    j.impacts_very_low,
    j.impacts_low,
    j.impacts_medium,
    j.impacts_high,
    j.impacts_very_high,
    j.impacts_player_player,
    j.impacts_player_boards,
    j.impacts_by_contact_type,
    j.max_closing_velocity_mps,
    j.mean_closing_velocity_mps,
    j.n_intervals,
    j.mean_interval_s,
    j.min_interval_s,
    j.n_velocity_frames,
    j.n_velocity_frames / g.fps as time_on_ice_s,
    j.speed_sum_mps / g.fps as distance_skated_m,
    j.top_speed_mps
from joined as j
left join game_rates as g
  on g.game_id = j.game_id and g.season = j.season
