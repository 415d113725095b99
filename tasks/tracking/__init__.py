"""Player tracking: Kalman motion in rink metres, IoU-assisted appearance association,
ByteTrack-style two-stage matching, teams, identity stitching and MOT metrics."""

from tasks.tracking.appearance import FEATURE_DIM, appearance_features
from tasks.tracking.errors import RosterError, TrackingInputError
from tasks.tracking.game import COLUMNS, track_game
from tasks.tracking.stitching import StitchConfig, apply_roster, load_roster, stitch_fragments
from tasks.tracking.track import Track, TrackState
from tasks.tracking.tracker import PRESETS, BaseTracker, RinkTracker, TrackerConfig, get_config

__all__ = [
    "COLUMNS",
    "FEATURE_DIM",
    "PRESETS",
    "BaseTracker",
    "RinkTracker",
    "RosterError",
    "StitchConfig",
    "Track",
    "TrackState",
    "TrackerConfig",
    "TrackingInputError",
    "appearance_features",
    "apply_roster",
    "get_config",
    "load_roster",
    "stitch_fragments",
    "track_game",
]
