"""Impact stage: upstream events and contact candidates → closing velocity tables."""

from tasks.impacts.core import (
    IMPACT_COLUMNS,
    PLAYER_IMPACT_COLUMNS,
    ImpactConfig,
    PreImpact,
    boards_contact_candidates,
    candidate_features,
    find_impacts,
    impulse_ratio,
    player_contact_candidates,
    pre_impact_velocity,
    relative_velocity_change,
)
from tasks.impacts.events import (
    CONTACT_TYPES,
    DIRECTIONS,
    EVENT_COLUMNS,
    HEAD_LOCATIONS,
    ImpactEventsError,
    load_impact_events,
    match_events,
)
from tasks.impacts.scorer import ImpactScorer, ScorerError, load_scorer
from tasks.velocity.errors import UnmatchedEventError

__all__ = [
    "CONTACT_TYPES",
    "DIRECTIONS",
    "EVENT_COLUMNS",
    "HEAD_LOCATIONS",
    "IMPACT_COLUMNS",
    "PLAYER_IMPACT_COLUMNS",
    "ImpactConfig",
    "ImpactEventsError",
    "ImpactScorer",
    "PreImpact",
    "ScorerError",
    "UnmatchedEventError",
    "boards_contact_candidates",
    "candidate_features",
    "find_impacts",
    "impulse_ratio",
    "load_impact_events",
    "load_scorer",
    "match_events",
    "player_contact_candidates",
    "pre_impact_velocity",
    "relative_velocity_change",
]
