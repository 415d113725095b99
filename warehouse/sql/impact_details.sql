-- impact_details: one row per impact with the game's context and both players' pre-impact
-- velocity (from player_impacts; player b is null for player-boards impacts).
with i as (
    select * from impacts
),

pi as (
    select * from player_impacts
)

select
    i.season,
    i.game_id,
    g.date,
    g.level,
    i.impact_id,
    i.frame,
    i.t_s,
    i.source,
    i.kind,
    i.band,
    i.closing_velocity_mps,
    i.relative_speed_mps,
    i.confidence,
    i.x_m,
    i.y_m,
    i.contact_type,
    i.head_location,
    i.direction,
    i.player_a,
    i.team_a,
    a.speed_mps as speed_a_mps,
    a.vx_mps as vx_a_mps,
    a.vy_mps as vy_a_mps,
    a.band as band_a,
    a.is_struck as is_struck_a,
    i.player_b,
    i.team_b,
    b.speed_mps as speed_b_mps,
    b.vx_mps as vx_b_mps,
    b.vy_mps as vy_b_mps,
    b.band as band_b,
    b.is_struck as is_struck_b
from i
left join pi as a
  on a.game_id = i.game_id and a.season = i.season and a.impact_id = i.impact_id
 and a.track_id = i.track_a
left join pi as b
  on b.game_id = i.game_id and b.season = i.season and b.impact_id = i.impact_id
 and b.track_id = i.track_b
left join games as g
  on g.game_id = i.game_id and g.season = i.season
