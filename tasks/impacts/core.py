"""Contacts → pre-impact velocities → closing velocity (docs/CONTRACTS.md §5, DESIGN §3).

* Pre-impact velocity of a player: least-squares line through its rink positions over the
  ``pre_window_frames`` frames (default 20: on held-out oracle clips it beat 10, whose slope
  is too noisy with box-based foot points) ending at contact (``fit``, default; uses no frame
  after contact, unlike the smoothed velocity table) or the published two-point window
  difference (``difference``). Given the homographies (``find_impacts(..., H=)``), the
  positions are head-anchored (:func:`head_anchored_positions`): the box top plus the track's
  recent box height stands in for a box bottom hidden by the boards or by another body.
* Closing velocity: ``(v_a − v_b) · n`` with ``n`` the unit vector from a to b at contact
  (positive when approaching). Foot points are off by tens of centimetres (sticks, strides,
  the opponent hiding the skates at contact) — as much as the centres' separation — so by
  default ``n`` is not taken from the two positions but from the relative velocity and the
  averaged impact parameter of the approach (``closing_method``). For the boards,
  ``v · n_boards`` with the outward normal of the nearest boards (positive into them). Relative speed ``|v_a − v_b|``
  (``|v|`` for the boards).
* Candidates: two players (opposing teams by default) whose smoothed positions come within
  ``contact_distance_m`` while closing at ≥ ``min_closing_mps``; a player within
  ``boards_distance_m`` of the boards moving into them at ≥ ``min_closing_mps``. A run of
  such frames (gaps ≤ ``merge_gap_frames``) is one contact. The pre-impact window ends at the
  run's first frame (``pre_end_frame``), before any contact deceleration; the contact frame
  and the line of centres come from carrying that motion forward until the centres are
  ``contact_radius_m`` apart (``boards_contact_m`` from the boards), at most
  ``refine_max_frames`` later.
* Impulse (issue 6, second round; docs/benchmarks/impacts.md): a hit exchanges momentum along
  the line of centres within a few frames, so the change of the pair's relative velocity
  across the contact (:func:`relative_velocity_change`) is both evidence of contact
  (:func:`impulse_ratio`: |Δ(v_a − v_b)| / closing ≈ 1 + e for a hit, ≈ 0 for a near pass;
  candidates below ``min_impulse_ratio`` are dropped) and a direction for the line of centres
  that foot-point offsets do not bias (``closing_method='impulse'``, fused with the
  impact-parameter angle). With homographies, the candidate search runs on head-anchored
  positions smoothed by Savitzky–Golay (``candidate_source='head_savgol'``): box bottoms
  freeze short of the boards, head-anchored positions keep moving into them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.optimize import least_squares
from scipy.special import ndtr

from tasks.errors import VelocityError
from tasks.impacts.events import BOUNDARY_CONTACTS, load_impact_events, match_events
from tasks.impacts.scorer import RAW, ScorerError, feature_vector, load_scorer
from tasks.rink import NHL, RinkTemplate
from tasks.velocity.bands import bands_of
from tasks.velocity.core import estimate_noise_m, estimate_velocities
from tasks.velocity.errors import VelocityArgumentError
from tasks.velocity.kalman import rts_smooth
from tasks.velocity.positions import head_anchored_foot_points, project_points

FloatArray = npt.NDArray[np.float64]
_Z95 = 1.959963984540054

IMPACT_COLUMNS: tuple[str, ...] = (
    "game_id", "impact_id", "frame", "t_s", "source", "kind", "track_a", "track_b",
    "player_a", "player_b", "team_a", "team_b", "x_m", "y_m", "distance_m",
    "pre_end_frame", "closing_velocity_mps", "closing_velocity_ci95_mps", "relative_speed_mps", "band",
    "confidence", "pre_window_frames", "upstream_event_id", "contact_type", "head_location",
    "direction",
)
PLAYER_IMPACT_COLUMNS: tuple[str, ...] = (
    "game_id", "impact_id", "frame", "t_s", "side", "track_id", "player_id", "team", "role",
    "x_m", "y_m", "vx_mps", "vy_mps", "speed_mps", "speed_ci95_mps", "band", "window_frames",
    "n_frames_used", "kind", "source",
)


@dataclass(frozen=True)
class ImpactConfig:
    """Parameters of impact measurement and candidate search (see the module docstring).

    ``occlusion_iou``: a player's box overlapping (IoU above this) a box whose bottom edge is
    lower in the image (a body in front) gives no position to the pre-impact fit — at contact
    the rear player is partly hidden and its box bottom is not its skates (1 disables).
    ``on_unmatched``: ``raise`` (default) or ``drop`` upstream events that match no track.
    ``closing_method``: ``impulse`` (default, see below), ``impact_parameter`` (robust to
    foot-point errors of the order of the body size, see
    :func:`_closing_by_impact_parameter`) or ``positions`` (the
    literal line of centres through the two measured positions at contact).
    ``match_frame_tolerance``: an upstream event by track id matches a track seen at most this
    many frames before the event.
    ``head_anchor``: with homographies given to :func:`find_impacts`, the pre-impact positions
    of all impacts (``all``, default), of boards impacts only (``boards``) or of none (``off``)
    come from :func:`head_anchored_positions` (``head_mode``, box-height threshold
    ``head_shrink_tol``): near the boards the skates are hidden and the box bottom stops at the
    boards' edge, and behind another body the bottom is that body's outline; the box-height
    test then replaces the ``occlusion_iou`` rule (docs/benchmarks/velocity.md).
    ``position_bias_m``: systematic foot-point error per player near contact (None, default:
    0.4 m — the scale measured on the oracle's boxes — with ``foot_point='boxes'``, 0.1 m with
    the tracks' own foot points, better than 0.4 at 0, 1 and 3 px of contact-point noise on
    the tuning seeds, docs/benchmarks/impacts.md round 6; 0 trusts the positions fully).
    ``dedupe_window_s``: a contact candidate of the same kind and the same players
    (order-insensitive; same track ids, or same known player ids) as an upstream event within
    this many seconds of it is the same collision and is dropped (the upstream row wins: it
    carries the severity context); so is a candidate within this window after a kept
    candidate of the same players (the earliest wins). ``dedupe_window_frames`` (if given)
    sets the window in frames instead; ``dedupe_window_s=None`` disables both. Dropped rows are
    listed in ``impacts_df.attrs['deduplicated']``.
    ``candidate_source``: ``head_savgol`` (default; with homographies and boxes, the search
    runs on head-anchored positions smoothed by Savitzky–Golay over
    ``candidate_window_frames``; otherwise it falls back to) ``velocities`` (the given table).
    ``min_impulse_ratio``: player–player candidates whose relative velocity changes by less
    than this many times their closing velocity across the contact (pre window: the
    ``pre_window_frames``; post window: ``post_window_frames`` from 2 frames after contact)
    are near passes and dropped (NaN — a track ends at contact — is kept; 0 disables).
    ``max_miss_distance_m``: player–player candidates whose carried-forward approach never
    brings the centres this close are dropped (None disables).
    ``closing_method='impulse'`` (default): the impact-parameter estimate with its angle
    averaged with the angle of the impulse (−Δ(v_a − v_b)), weight
    ``|Δ|² / (|Δ|² + impulse_noise_mps²)``; upstream events and candidates alike.
    ``model_sd_mps``: per player, the velocity error the fit's own noise model leaves out (lag
    behind an acceleration into the hit, systematic foot-point error); added in quadrature
    to the closing-velocity and speed intervals (0.6: 95 % coverage on the tuning seeds;
    the white-noise variance alone covered 38 %).
    ``interpolated_rows``: tracks rows flagged ``interpolated`` (gaps ``track_game`` bridged,
    e.g. a player hidden behind the opponent at contact) feed the candidate search only
    (``search``, default: their positions are a straight line, not a measurement, so the
    pre-impact fit and the impulse windows skip them; tuning seeds from pixels: closing MAE
    0.62 / 0.57 m/s player–player / boards vs 0.68 / 0.66 with ``all``) or everything (``all``).
    ``stop_candidates``: also propose a player–player contact where a track stops beside an
    approaching opponent (:func:`disappearance_candidates`; off by default: on the tuning
    seeds from pixels it found no scripted impact the distance rule missed and cost 0.03
    precision). ``boards_stop_candidates``: propose a boards contact where a track stops
    while moving into the boards close enough to reach them within ``refine_max_frames``
    (see :func:`boards_contact_candidates`; on by default: tuning seeds from pixels, recall
    0.51 → 0.55 for precision 0.60 → 0.57; docs/benchmarks/impacts.md, round 4).
    ``pre_loss``: loss of the pre-impact line fit (``huber``, default: occluded or
    mid-stride boxes pull the slope less; ``linear``: least squares; see
    :func:`pre_impact_velocity`).
    ``min_candidate_closing_mps`` (None: ``min_closing_mps``): player–player candidates whose
    closing velocity measured over the approach is below this are dropped (the search itself
    still runs at ``min_closing_mps``; slow closings are mostly players skating side by side).
    ``max_boards_miss_m`` (None, default, disables): boards candidates whose approach
    carried forward (``refine_max_frames``) ends farther than this from the boards are dropped
    (0.4 on the tuning seeds from pixels: precision 0.57 → 0.61 at equal recall, truth boxes
    0.72 → 0.73; but on the held-out seeds from pixels it lost 3 of 40 found: off).
    ``contact_frame``: a candidate's contact frame is where the approach carried forward
    touches (``carry``, round 4), the closest frame of its run of near frames
    (``closest``), the later of the two (``later``), or the later of the two for
    player–player candidates and ``carry`` for boards ones (``later_pairs``, default: carried
    forward from the run's first frame, a pair that slows into the hit touches too early;
    tuning seeds from pixels recall +2, same figures as ``later``; a boards run's closest
    frame lies after the contact, where the player rests on the boards; docs/benchmarks/impacts.md, round 5).
    ``contact_reach_frames`` (0 disables): the player–player search also counts a frame as
    near when the pair, closing at its current speed, would be within
    ``contact_distance_m`` in this many frames (a 12 m/s closing covers 0.4 m a frame, so a
    fast pair can skip the contact band between two sampled, smoothed frames).
    ``foot_point``: where the players' positions come from. ``boxes``: the boxes
    (head-anchored with homographies, see ``head_anchor``; else the table's x_m / y_m with the
    ``occlusion_iou`` mask); ``tracker``: the tracks' ``foot_u_px`` / ``foot_v_px`` projected
    through the homographies given to :func:`find_impacts` (without them, the table's
    x_m / y_m, which ``track_game`` projects from that point) on every row, no occlusion mask
    (e.g. a detector that predicts the skates' ground contact, or the oracle's); ``contact``:
    that point on rows whose ``foot_source`` is ``detector``, ``boxes`` on the others (as
    ``foot_point='contact'`` of :func:`tasks.velocity.estimate_velocities`; the default since
    issue 6 round 6 — a detector without a contact head gets ``boxes`` throughout, with the
    boxes' ``position_bias_m`` of 0.4 m when fewer than half the rows carry a detector point). The same
    positions feed the candidate search, the pre-impact fits and the impulse windows.
    ``boards_trim_sigma`` / ``pairs_trim_sigma`` (None, default, disables): the pre-impact
    fit of a boards (player–player) impact drops its last rows while the last one lies more
    than this many times the track's position noise off the fitted line, refitting each
    time (``trim_end_sigma`` of :func:`pre_impact_velocity`): near the boards the skates
    are hidden behind them and the last foot points before the hit drift off the path
    (issue 6 round 7, docs/benchmarks/impacts.md).
    ``boards_stop_reach_frames`` (None: ``refine_max_frames``): how many frames ahead a track
    that stops while moving into the boards may reach them and still be a boards stop
    candidate (``boards_stop_candidates``); the carried-forward contact frame stays capped at
    ``refine_max_frames`` (a foot point that drifts as the skates disappear behind the boards
    ends the track farther out than the boards' distance rule looks).
    ``impact_parameter_frames`` (None: ``pre_window_frames`` + 1): the impact parameter of
    the closing model is averaged over this many last frames before contact where both
    players are seen (see :func:`_closing_by_impact_parameter`). ``impact_parameter_stat``:
    ``mean`` (default) or ``median`` of the per-frame offsets (one row 20 m off — a position
    glitch on one frame — turns the mean offset into a miss and the closing into 0; the median
    ignores it; its error variance is taken as π/2 times the mean's).
    ``jump_m`` (None, default, disables): a position more than this many metres per frame
    from both its measured neighbours, which lie close together, is a one-frame glitch and
    dropped everywhere (search, fits, impulse windows); a step of more than this many metres
    per frame inside a pre-impact window (no skater moves 30 m/s: an identity switch or a
    mis-projected foot) cuts the window there, keeping the rows after the last step when
    they are enough for the fit (``jump_m`` of :func:`pre_impact_velocity`).
    ``spike_m`` (None, default, disables): only the one-frame glitch removal of ``jump_m``
    (a position more than this many metres per frame from both measured neighbours, which
    agree, is dropped everywhere), without cutting pre-impact windows at steps.
    ``pre_inlier_m`` (None, default, disables): the pre-impact line is fitted to the largest
    set of window rows consistent with one straight path (MSAC over every pair of rows,
    inliers within this many metres of the line, refined once on the inliers; see
    ``inlier_m`` of :func:`pre_impact_velocity`): a run of wrong rows inside the window (an
    identity step onto another skater, a mis-projected foot) is left out instead of bending
    the slope; the closing model's impact parameter then uses only the frames both players'
    fits kept (issue 6 round 8).
    ``merge_candidates`` (True, default since issue 6 round 8: on the 64-clip tuning pool
    from pixels recall 0.59 → 0.65 at equal precision, 10 contacts found that no other rule
    sees; False disables): also propose a player–player contact where a
    track stops (ends, or its next measured row is more than ``merge_gap_frames`` + 1 frames
    later) while an opponent, still measured after the stop, closes on it fast enough to
    touch (centres within ``contact_distance_m``, both carried forward at their smoothed
    velocities) within ``merge_reach_frames`` frames: in a single camera two bodies at
    contact become one box, the hidden player's track ends inside the other's box and the
    pair rule has no rows of it at the contact; the pre-impact window ends at the last frame
    both were seen (:func:`merge_contact_candidates`, issue 6 round 8).
    ``impulse_max_ratio`` (None, default, disables): the impulse direction is fused into the
    closing (``closing_method='impulse'``) only when the change of the relative velocity
    across the contact is at most this many times the relative speed before it, or when the
    impact parameter itself says the approach misses (closing 0: then neither estimate is
    sound and the fused one was the better on the tuning pool) — no collision changes the
    relative velocity by more than (1 + e) ≤ 2 times; a larger change comes from wrong rows
    in the post-contact window (a track that jumped to another skater), and its direction
    would override a sound impact-parameter estimate (issue 6 round 8).
    ``spread_ci`` (False, default): with ``closing_method='impulse'``, the squared
    difference between the fused closing and the impact-parameter closing alone is added to
    the closing variance — where the two directions disagree (wrong rows on one side of the
    contact, a grazing approach) the interval says so instead of staying at its white-noise
    width (issue 6 round 8).
    ``max_brake_ratio`` (1.0, default since issue 6 round 8: with the merge candidates, pool
    precision 0.60 → 0.65 for 2 of 99 found, fresh seeds 9601–9606 0.51 → 0.55 at equal
    recall; None disables): player–player candidates whose relative
    velocity already changed before contact by more than this many times their closing
    velocity (:func:`brake_ratio`: the last 10 frames of the approach against the 10 before)
    are dropped — a hit changes the relative velocity within a few frames at contact, two
    players steering round each other brake over many frames before their closest approach
    (the ratios are in ``impacts_df.attrs['brake_ratio']`` either way).
    ``scorer`` (None, default: off): path of a second-stage candidate scorer
    (:mod:`tasks.impacts.scorer`, issue 6 round 9): the candidates are generated with the
    scorer file's ``generation`` overrides of these fields (looser gates) and kept when its
    probability is ≥ ``scorer_threshold`` (None: the file's threshold); the probability is the
    candidate's ``confidence``, and repeats of a contact are de-duplicated keeping the most
    probable (``scorer_dedupe='confidence'``; ``'frame'``: the earliest, as without a scorer). Every candidate's features are in
    ``impacts_df.attrs['candidate_features']`` either way (before de-duplication; as a table:
    :func:`candidate_features`).
    ``fit_occlusion_iou`` (None, default, disables; issue 6 round 12): rows whose box is
    overlapped (IoU above this) by a box lower in the image — a body in front — give no
    position to the measurement windows (the pre-impact fits, the impact parameter, the
    impulse windows) whatever their foot point: the ``occlusion_iou`` rule, which the
    detector's contact points and the head-anchored rows bypass, applied to every row. Behind
    an opponent the detector's box grows over the front body and its contact point slides
    towards it (from pixels: 15 % of such rows are > 0.5 m off against 0.3 % of the others);
    the fit then reaches back to the rows before the occlusion began (``pre_impact_velocity``
    widens its window while it has too few rows). The candidate search still sees the rows.
    ``closing_radius_m`` (None, default: ``contact_radius_m``): the centres' distance at
    contact assumed by the closing model (:func:`_closing_by_impact_parameter`); the candidate
    search's carry-forward keeps ``contact_radius_m``. ``closing_geometry``: ``point``
    (default) or ``posterior`` (the closing model's mean over the impact parameter's
    uncertainty, truncated to a touch; see :func:`_closing_by_impact_parameter`);
    ``closing_prior_sd`` (None: flat): with ``posterior``, a N(0, (this · r)²) prior on the
    impact parameter (most hits are near head-on). ``candidate_closing`` (True, default):
    ``pre_inlier_m``, ``closing_geometry``, ``closing_prior_sd``, ``closing_impulse_noise_mps``
    and ``closing_impulse_gap_frames`` apply to the built-in candidates too; False keeps them to
    upstream events, so the candidates — their gates, the scorer's features, the rows found — are
    exactly those without these options.
    ``closing_impulse_noise_mps`` (None, default: ``impulse_noise_mps``): the impulse noise of the
    closing fusion only (``closing_method='impulse'``: the weight of the impulse direction is
    ``|Δ|² / (|Δ|² + this²)``); ``impulse_noise_mps`` keeps its other uses.
    ``closing_impulse_gap_frames`` (None, default: 2): the post-contact line of that fusion's
    impulse Δ starts this many frames after the contact frame (0: at it); the impulse-ratio gate
    and the scorer's features keep their 2. Issue 6 round 14 (docs/benchmarks/impacts.md): on
    the six pixel tuning sets the impulse direction is the better-measured line of centres
    (angle error against the oracle's, median 4.6° against the impact parameter's 8.5°), and a
    post window starting at the contact measures it better still (3.7°: less of the players'
    acceleration after the hit enters the post line).
    ``boards_refine_frames`` (None, default: ``refine_max_frames``): a boards candidate's
    carry-forward to the boards (its contact frame after the approach's last frame, and the
    position its miss distance and features are read at) is at most this many frames; pair
    candidates keep ``refine_max_frames``. Issue 6 round 14d (docs/benchmarks/impacts.md): the
    fitted speed into the boards lags the truth (the box is cut by the boards as the player
    reaches them), so a long carry-forward places boards contacts late (the scorer's loose
    generation carries 20 frames).
    Defaults of the candidate thresholds were chosen on oracle game clips (tuning seeds
    9101–9116; docs/benchmarks/velocity.md, docs/benchmarks/impacts.md).
    """

    pre_window_frames: int = 20
    pre_method: str = "fit"
    pre_order: int = 1
    contact_distance_m: float = 0.9
    boards_distance_m: float = 1.0
    min_closing_mps: float = 0.5
    opposing_only: bool = True
    roles: tuple[str, ...] = ("player", "goalie")
    merge_gap_frames: int = 5
    max_match_px: float = 40.0
    occlusion_iou: float = 0.2
    overlap_distance_m: float = 1.5
    overlap_iou: float = 0.2
    contact_radius_m: float = 0.6
    boards_contact_m: float = 0.3
    refine_max_frames: int = 10
    closing_method: str = "impulse"
    position_bias_m: float | None = None
    on_unmatched: str = "raise"
    player_candidates: bool = True
    boards_candidates: bool = True
    match_frame_tolerance: int = 10
    head_anchor: str = "all"
    head_mode: str = "average"
    head_shrink_tol: float = 0.2
    dedupe_window_s: float | None = 0.5
    dedupe_window_frames: int | None = None
    candidate_source: str = "head_savgol"
    candidate_window_frames: int = 15
    min_impulse_ratio: float = 0.8
    impulse_noise_mps: float = 4.0
    max_miss_distance_m: float | None = 0.8
    model_sd_mps: float = 0.6
    pre_loss: str = "huber"
    post_window_frames: int = 12
    interpolated_rows: str = "search"
    stop_candidates: bool = False
    boards_stop_candidates: bool = True
    min_candidate_closing_mps: float | None = None
    max_boards_miss_m: float | None = None
    contact_frame: str = "later_pairs"
    contact_reach_frames: float = 0.0
    foot_point: str = "contact"
    boards_trim_sigma: float | None = None
    pairs_trim_sigma: float | None = None
    boards_stop_reach_frames: int | None = None
    impact_parameter_frames: int | None = None
    impact_parameter_stat: str = "mean"
    jump_m: float | None = None
    spike_m: float | None = None
    pre_inlier_m: float | None = None
    merge_candidates: bool = True
    merge_reach_frames: int = 10
    max_brake_ratio: float | None = 1.0
    impulse_max_ratio: float | None = None
    spread_ci: bool = False
    scorer: str | None = None
    scorer_threshold: float | None = None
    scorer_dedupe: str = "confidence"
    fit_occlusion_iou: float | None = None
    closing_radius_m: float | None = None
    closing_geometry: str = "point"
    closing_prior_sd: float | None = None
    candidate_closing: bool = True
    closing_impulse_noise_mps: float | None = None
    closing_impulse_gap_frames: int | None = None
    boards_refine_frames: int | None = None

    def __post_init__(self) -> None:
        if self.boards_refine_frames is not None and (
                isinstance(self.boards_refine_frames, bool) or not isinstance(self.boards_refine_frames, int)
                or self.boards_refine_frames < 0):
            raise VelocityArgumentError("boards_refine_frames", self.boards_refine_frames, "None or an integer ≥ 0")
        if self.closing_impulse_gap_frames is not None and (
                isinstance(self.closing_impulse_gap_frames, bool) or not isinstance(self.closing_impulse_gap_frames, int)
                or self.closing_impulse_gap_frames < 0):
            raise VelocityArgumentError("closing_impulse_gap_frames", self.closing_impulse_gap_frames,
                                        "None or an integer ≥ 0")
        if self.closing_geometry not in ("point", "posterior"):
            raise VelocityArgumentError("closing_geometry", self.closing_geometry, "point, posterior")
        if self.scorer_dedupe not in ("frame", "confidence"):
            raise VelocityArgumentError("scorer_dedupe", self.scorer_dedupe, "frame, confidence")
        if self.scorer_threshold is not None and not (
                math.isfinite(self.scorer_threshold) and 0 <= self.scorer_threshold <= 1):
            raise VelocityArgumentError("scorer_threshold", self.scorer_threshold, "None or in [0, 1]")
        if not isinstance(self.merge_reach_frames, int) or isinstance(self.merge_reach_frames, bool) \
                or self.merge_reach_frames < 0:
            raise VelocityArgumentError("merge_reach_frames", self.merge_reach_frames, "an integer ≥ 0")
        for name in ("boards_trim_sigma", "pairs_trim_sigma", "jump_m", "spike_m", "pre_inlier_m", "max_brake_ratio",
                     "impulse_max_ratio", "fit_occlusion_iou", "closing_radius_m", "closing_prior_sd",
                     "closing_impulse_noise_mps"):
            val = getattr(self, name)
            if val is not None and not (math.isfinite(val) and val > 0):
                raise VelocityArgumentError(name, val, "None or a finite number > 0")
        if self.boards_stop_reach_frames is not None and (
                isinstance(self.boards_stop_reach_frames, bool) or not isinstance(self.boards_stop_reach_frames, int)
                or self.boards_stop_reach_frames < 0):
            raise VelocityArgumentError("boards_stop_reach_frames", self.boards_stop_reach_frames, "None or an integer ≥ 0")
        if self.impact_parameter_frames is not None and (
                isinstance(self.impact_parameter_frames, bool) or not isinstance(self.impact_parameter_frames, int)
                or self.impact_parameter_frames < 1):
            raise VelocityArgumentError("impact_parameter_frames", self.impact_parameter_frames, "None or an integer ≥ 1")
        if self.impact_parameter_stat not in ("mean", "median"):
            raise VelocityArgumentError("impact_parameter_stat", self.impact_parameter_stat, "mean, median")
        if self.foot_point not in ("boxes", "tracker", "contact"):
            raise VelocityArgumentError("foot_point", self.foot_point, "boxes, tracker, contact")
        if not (math.isfinite(self.contact_reach_frames) and self.contact_reach_frames >= 0):
            raise VelocityArgumentError("contact_reach_frames", self.contact_reach_frames, "a finite number ≥ 0")
        if self.contact_frame not in ("carry", "closest", "later", "later_pairs"):
            raise VelocityArgumentError("contact_frame", self.contact_frame, "carry, closest, later, later_pairs")
        if self.min_candidate_closing_mps is not None and not (
                math.isfinite(self.min_candidate_closing_mps) and self.min_candidate_closing_mps >= 0):
            raise VelocityArgumentError("min_candidate_closing_mps", self.min_candidate_closing_mps, "None or ≥ 0")
        if self.max_boards_miss_m is not None and not self.max_boards_miss_m > 0:
            raise VelocityArgumentError("max_boards_miss_m", self.max_boards_miss_m, "None or > 0")
        if self.interpolated_rows not in ("search", "all"):
            raise VelocityArgumentError("interpolated_rows", self.interpolated_rows, "search, all")
        if not isinstance(self.pre_window_frames, int) or self.pre_window_frames < 2:
            raise VelocityArgumentError("pre_window_frames", self.pre_window_frames, "an integer ≥ 2")
        if self.pre_order not in (1, 2):
            raise VelocityArgumentError("pre_order", self.pre_order, "1, 2")
        if self.pre_method not in ("forward", "fit", "difference"):
            raise VelocityArgumentError("pre_method", self.pre_method, "forward, fit, difference")
        for name in ("contact_distance_m", "boards_distance_m", "max_match_px", "contact_radius_m",
                     "boards_contact_m"):
            if not getattr(self, name) > 0:
                raise VelocityArgumentError(name, getattr(self, name), "> 0")
        if not self.min_closing_mps >= 0:
            raise VelocityArgumentError("min_closing_mps", self.min_closing_mps, "≥ 0")
        if not 0 < self.overlap_iou <= 1 or not self.overlap_distance_m > 0:
            raise VelocityArgumentError(
                "overlap_iou/overlap_distance_m", (self.overlap_iou, self.overlap_distance_m), "IoU in (0, 1], distance > 0"
            )
        if not 0 < self.occlusion_iou <= 1:
            raise VelocityArgumentError("occlusion_iou", self.occlusion_iou, "in (0, 1] (1 disables)")
        if self.closing_method not in ("impact_parameter", "positions", "impulse"):
            raise VelocityArgumentError("closing_method", self.closing_method, "impact_parameter, positions, impulse")
        if self.position_bias_m is not None and not self.position_bias_m >= 0:
            raise VelocityArgumentError("position_bias_m", self.position_bias_m, "None or ≥ 0")
        if self.on_unmatched not in ("raise", "drop"):
            raise VelocityArgumentError("on_unmatched", self.on_unmatched, "raise, drop")
        if not isinstance(self.match_frame_tolerance, int) or self.match_frame_tolerance < 0:
            raise VelocityArgumentError("match_frame_tolerance", self.match_frame_tolerance, "an integer ≥ 0")
        if self.head_anchor not in ("boards", "all", "off"):
            raise VelocityArgumentError("head_anchor", self.head_anchor, "boards, all, off")
        if self.head_mode not in ("average", "hidden_only"):
            raise VelocityArgumentError("head_mode", self.head_mode, "average, hidden_only")
        if not 0 < self.head_shrink_tol < 1:
            raise VelocityArgumentError("head_shrink_tol", self.head_shrink_tol, "in (0, 1)")
        if self.candidate_source not in ("velocities", "head_savgol"):
            raise VelocityArgumentError("candidate_source", self.candidate_source, "velocities, head_savgol")
        if not isinstance(self.candidate_window_frames, int) or self.candidate_window_frames < 5 \
                or self.candidate_window_frames % 2 == 0:
            raise VelocityArgumentError("candidate_window_frames", self.candidate_window_frames, "an odd integer ≥ 5")
        if not (math.isfinite(self.impulse_noise_mps) and self.impulse_noise_mps > 0):
            raise VelocityArgumentError("impulse_noise_mps", self.impulse_noise_mps, "a finite number > 0")
        if self.pre_loss not in ("linear", "soft_l1", "huber", "cauchy"):
            raise VelocityArgumentError("pre_loss", self.pre_loss, "linear, soft_l1, huber, cauchy")
        if not (math.isfinite(self.model_sd_mps) and self.model_sd_mps >= 0):
            raise VelocityArgumentError("model_sd_mps", self.model_sd_mps, "a finite number ≥ 0")
        if self.max_miss_distance_m is not None and not self.max_miss_distance_m > 0:
            raise VelocityArgumentError("max_miss_distance_m", self.max_miss_distance_m, "None or > 0")
        if not (math.isfinite(self.min_impulse_ratio) and self.min_impulse_ratio >= 0):
            raise VelocityArgumentError("min_impulse_ratio", self.min_impulse_ratio, "a finite number ≥ 0")
        if not isinstance(self.post_window_frames, int) or self.post_window_frames < 3:
            raise VelocityArgumentError("post_window_frames", self.post_window_frames, "an integer ≥ 3")
        if self.merge_gap_frames < 0:
            raise VelocityArgumentError("merge_gap_frames", self.merge_gap_frames, "≥ 0")
        if self.dedupe_window_s is not None and not (
            isinstance(self.dedupe_window_s, (int, float)) and math.isfinite(self.dedupe_window_s)
            and self.dedupe_window_s >= 0
        ):
            raise VelocityArgumentError("dedupe_window_s", self.dedupe_window_s, "None or a finite number ≥ 0")
        if self.dedupe_window_frames is not None and (
            isinstance(self.dedupe_window_frames, bool) or not isinstance(self.dedupe_window_frames, int)
            or self.dedupe_window_frames < 0
        ):
            raise VelocityArgumentError("dedupe_window_frames", self.dedupe_window_frames, "None or an integer ≥ 0")

    @property
    def bias_m(self) -> float:
        """The foot-point bias in use: ``position_bias_m``, or its default for ``foot_point``."""
        if self.position_bias_m is not None:
            return float(self.position_bias_m)
        return 0.4 if self.foot_point == "boxes" else 0.1  # find_impacts: 0.4 when 'contact' finds few detector rows

    def dedupe_frames(self, fps: float) -> int | None:
        """The de-duplication window in frames at ``fps`` (None: de-duplication disabled)."""
        if self.dedupe_window_s is None:
            return None
        if self.dedupe_window_frames is not None:
            return self.dedupe_window_frames
        return round(self.dedupe_window_s * fps)


@dataclass(frozen=True)
class PreImpact:
    """One player's motion over the window ending at contact.

    Attributes:
        xy_m: (2,) position at contact (from the fit).
        v_mps: (2,) velocity.
        v_cov: (2, 2) velocity covariance.
        n_frames: positions used.
        frames_used: (n_frames,) the frames of those positions (``fit`` only; else None).
        n_rejected: window positions left out as off the path (``inlier_m``).
    """

    xy_m: FloatArray
    v_mps: FloatArray
    v_cov: FloatArray
    n_frames: int
    frames_used: npt.NDArray[np.int64] | None = None
    n_rejected: int = 0


def pre_impact_velocity(
    frames: npt.ArrayLike,
    xy_m: npt.ArrayLike,
    contact_frame: int,
    fps: float,
    window_frames: int = 10,
    method: str = "fit",
    sigma_m: float | None = None,
    track_id: Any = None,
    max_window_frames: int | None = None,
    order: int = 1,
    loss: str = "linear",
    trim_end_sigma: float | None = None,
    jump_m: float | None = None,
    inlier_m: float | None = None,
) -> PreImpact:
    """Velocity over ``[contact − window, contact]`` from one track's positions (T,), (T, 2).

    ``forward``: causal constant-acceleration Kalman filter over the track's history up to
    contact (no frame after it; the window only bounds how recent the last position must be:
    ≥ max(3, min(window/2 + 1, 6)) positions in the window, else it reaches back like ``fit``);
    ``fit``: least-squares line (``order=2``: parabola, whose slope at contact follows an
    acceleration into the hit at the cost of more noise) (needs ≥ max(3, min(window/2 + 1, 6)) finite positions; where
    positions are missing — e.g. the player is hidden behind the opponent at contact — the
    window reaches further back, up to ``max_window_frames``, default 3 × window);
    ``difference`` (published): ``(p[e] − p[s]) / ((e − s) / fps)`` with ``e`` the last
    position at or before contact (≤ window frames before it) and ``s`` the one nearest
    ``e − window`` (span ≥ window / 2). ``sigma_m`` is the position noise (default: estimated
    from the track). ``loss`` (``fit`` only): ``linear`` (least squares) or a robust loss of
    :func:`scipy.optimize.least_squares` (``soft_l1``, ``huber``, ``cauchy``; scale 1.5 σ).
    ``trim_end_sigma`` (``fit`` only; None disables): while the window's last position lies
    more than this many σ (2-D distance) off the fitted line and more than the minimum number
    of positions are left, that position is dropped and the line refitted — the last frames
    before a contact are the ones most often spoilt (a foot hidden behind the boards or the
    opponent), and a line's slope is most sensitive to its end rows. ``jump_m`` (``fit``
    only; None disables): where consecutive positions of the window lie more than this many
    metres per frame apart, only the positions after the last such step are fitted (when at
    least the minimum number are left): the track changed players, or one of the two rows is
    off. ``inlier_m`` (``fit`` only; None disables): before the fit, the window's rows are cut
    to the largest consistent set (:func:`_path_inliers`: the line through each pair of rows,
    scored by the truncated squared distance of every row, MSAC; the best line is refitted
    on its inliers once and the rows within ``inlier_m`` of the refit kept) when at least the
    minimum number are left — a run of rows from another skater or a glitch no longer bends
    the slope.
    Raises :class:`VelocityError` naming the track and frames.
    """
    if loss not in ("linear", "soft_l1", "huber", "cauchy"):
        raise VelocityArgumentError("loss", loss, "linear, soft_l1, huber, cauchy")
    f = np.asarray(frames, dtype=np.int64)
    p = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    finite = np.isfinite(p).all(axis=1)
    if sigma_m is None:
        sigma_m = estimate_noise_m(f[finite], p[finite])
    var = sigma_m**2
    label = f"track {track_id}: " if track_id is not None else ""
    if method == "difference":
        before = finite & (f <= contact_frame) & (f >= contact_frame - window_frames)
        if not before.any():
            raise VelocityError(
                f"{label}pre-impact window difference needs a position in frames "
                f"{contact_frame - window_frames}–{contact_frame}; none found"
            )
        e = int(np.flatnonzero(before)[-1])
        cand = np.flatnonzero(finite & (f < f[e]))
        if len(cand) == 0:
            raise VelocityError(f"{label}pre-impact window difference: no position before frame {int(f[e])}")
        s_ = int(cand[np.argmin(np.abs(f[cand] - (f[e] - window_frames)))])
        span = int(f[e] - f[s_])
        if span < max(1, window_frames // 2):
            raise VelocityError(
                f"{label}pre-impact window difference: positions span only {span} frames before "
                f"frame {int(f[e])} (need ≥ {max(1, window_frames // 2)})"
            )
        dt = span / fps
        v = (p[e] - p[s_]) / dt
        xy_c = p[e] + v * (contact_frame - f[e]) / fps
        return PreImpact(xy_c, v, 2 * var / dt**2 * np.eye(2), 2)
    need = max(3, min(window_frames // 2 + 1, 6))  # a long window asks no more than 10 did
    if method == "forward":
        return _forward_filter(f, p, finite, contact_frame, fps, window_frames, need, var, label,
                               max_window_frames if max_window_frames is not None else 3 * window_frames)
    longest = max_window_frames if max_window_frames is not None else 3 * window_frames
    reach = window_frames
    while True:
        sel = (f >= contact_frame - reach) & (f <= contact_frame) & finite
        if sel.sum() >= need or reach >= longest:
            break
        reach = min(longest, reach + max(1, window_frames // 2))
    fs, ps = f[sel], p[sel]
    if jump_m is not None and len(fs) > need:
        steps = np.hypot(*np.diff(ps, axis=0).T) > jump_m * np.diff(fs)
        if steps.any():
            cut = int(np.flatnonzero(steps)[-1]) + 1
            if len(fs) - cut >= need:
                fs, ps = fs[cut:], ps[cut:]
    if len(fs) < need:
        raise VelocityError(
            f"{label}pre-impact fit over frames {contact_frame - reach}–{contact_frame} "
            f"needs ≥ {need} finite positions, found {len(fs)}"
        )
    rejected = 0
    if inlier_m is not None and len(fs) > need:
        keep = _path_inliers(fs, ps, inlier_m)
        if need <= int(keep.sum()) < len(fs):
            rejected = len(fs) - int(keep.sum())
            fs, ps = fs[keep], ps[keep]
    A, coef = _line_fit(fs, ps, contact_frame, fps, order, need, var, loss)
    if trim_end_sigma is not None:
        while len(fs) > need and float(np.hypot(*(A[-1] @ coef - ps[-1]))) > trim_end_sigma * math.sqrt(var):
            fs, ps = fs[:-1], ps[:-1]
            A, coef = _line_fit(fs, ps, contact_frame, fps, order, need, var, loss)
    var_b = var * float(np.linalg.inv(A.T @ A)[1, 1])
    return PreImpact(coef[0], coef[1], var_b * np.eye(2), len(fs), fs.copy(), rejected)


def _path_inliers(fs: npt.NDArray[np.int64], ps: FloatArray, thr_m: float) -> npt.NDArray[np.bool_]:
    """(n,) rows of one window consistent with one straight, constant-speed path: every pair of
    rows defines a line in time; the one with the least truncated squared distance of all rows
    (MSAC, threshold ``thr_m``; ties → the later pair) is refitted by least squares on its
    inliers, and the rows within ``thr_m`` of the refit are returned (all rows when fewer
    than 3)."""
    n = len(fs)
    if n < 3:
        return np.ones(n, dtype=bool)
    t = fs.astype(float)
    i, j = np.triu_indices(n, k=1)
    v = (ps[j] - ps[i]) / (t[j] - t[i])[:, None]  # (P, 2) per frame
    pred = ps[i][:, None, :] + v[:, None, :] * (t[None, :, None] - t[i][:, None, None])  # (P, n, 2)
    r2 = ((pred - ps[None]) ** 2).sum(axis=2)
    cost = np.minimum(r2, thr_m**2).sum(axis=1)
    best = int(np.flatnonzero(cost <= cost.min() + 1e-12)[-1])
    inl = r2[best] <= thr_m**2
    if inl.sum() >= 2:
        A = np.stack([np.ones(int(inl.sum())), t[inl]], axis=1)
        coef, *_ = np.linalg.lstsq(A, ps[inl], rcond=None)
        fit = np.stack([np.ones(n), t], axis=1) @ coef
        inl = ((fit - ps) ** 2).sum(axis=1) <= thr_m**2
    return np.asarray(inl, dtype=bool)


def _line_fit(fs: npt.NDArray[np.int64], ps: FloatArray, contact_frame: int, fps: float, order: int, need: int,
              var: float, loss: str) -> tuple[FloatArray, FloatArray]:
    """(design matrix, coefficients (k, 2)) of the pre-impact line (or parabola) in time from contact."""
    t = (fs - contact_frame) / fps
    cols = [np.ones_like(t), t] + ([t**2 / 2] if order == 2 and len(fs) >= need + 1 else [])
    A = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(A, ps, rcond=None)
    if loss != "linear":
        # robust line (scipy): positions off by more than ~1.5 σ (an occluded box, a stride
        # caught at its widest) pull the slope less; starts from the least-squares solution
        for ax in range(2):
            sol = least_squares(lambda c, ax=ax: (A @ c - ps[:, ax]) / math.sqrt(var), coef[:, ax],
                                loss=loss, f_scale=1.5)
            coef[:, ax] = sol.x
    return A, np.asarray(coef, dtype=float)


def _spikes(frames: npt.NDArray[np.int64], track_ids: npt.NDArray[Any], xy: FloatArray,
            jump_m: float) -> npt.NDArray[np.bool_]:
    """(N,) rows (sorted by track, frame) whose finite position lies more than ``jump_m`` per
    frame from both the previous and the next finite row of its track (each ≤ 2 frames away),
    while those two lie within ``jump_m`` per frame of each other: a one-frame glitch."""
    out = np.zeros(len(frames), dtype=bool)
    ok = np.flatnonzero(np.isfinite(xy).all(axis=1))
    if len(ok) < 3:
        return out
    f, t, p = frames[ok], track_ids[ok], xy[ok]
    prev_gap, next_gap, span = f[1:-1] - f[:-2], f[2:] - f[1:-1], f[2:] - f[:-2]
    same = (t[1:-1] == t[:-2]) & (t[2:] == t[1:-1]) & (prev_gap <= 2) & (next_gap <= 2)
    d_prev = np.hypot(*(p[1:-1] - p[:-2]).T)
    d_next = np.hypot(*(p[2:] - p[1:-1]).T)
    d_span = np.hypot(*(p[2:] - p[:-2]).T)
    spike = same & (d_prev > jump_m * prev_gap) & (d_next > jump_m * next_gap) & (d_span <= jump_m * span)
    out[ok[1:-1][spike]] = True
    return out


def _forward_filter(
    f: npt.NDArray[np.int64], p: FloatArray, finite: npt.NDArray[np.bool_], contact_frame: int, fps: float,
    window: int, need: int, var: float, label: str, longest: int, history_s: float = 3.0,
) -> PreImpact:
    recent = finite & (f <= contact_frame) & (f >= contact_frame - longest)
    if recent.sum() < need:
        raise VelocityError(
            f"{label}pre-impact filter needs ≥ {need} finite positions in frames "
            f"{contact_frame - longest}–{contact_frame}, found {int(recent.sum())}"
        )
    use = finite & (f <= contact_frame) & (f >= contact_frame - round(history_s * fps))
    fs, ps = f[use], p[use]
    # start at the history's beginning; a gap longer than 1 s restarts it
    gaps = np.flatnonzero(np.diff(fs) > fps) + 1
    if len(gaps):
        fs, ps = fs[gaps[-1]:], ps[gaps[-1]:]
    grid = np.arange(int(fs[0]), contact_frame + 1)
    T = len(grid)
    z = np.zeros((1, T, 2))
    obs = np.zeros((1, T), dtype=bool)
    z[0, fs - grid[0]] = ps
    obs[0, fs - grid[0]] = True
    R = np.broadcast_to(var * np.eye(2), (1, T, 2, 2))
    xf, Pf = rts_smooth(z, R, obs, 1.0 / fps, model="ca", q=10.0, smooth=False)
    return PreImpact(xf[0, -1, :2], xf[0, -1, 2:4], Pf[0, -1, 2:4, 2:4], int(recent.sum()))


def _runs(frames: npt.NDArray[np.int64], dist: FloatArray, max_gap: int) -> list[tuple[int, int]]:
    """For each run of sorted frames (gaps ≤ max_gap): (first frame, frame of smallest distance)."""
    if len(frames) == 0:
        return []
    edges = [0, *(np.flatnonzero(np.diff(frames) > max_gap + 1) + 1).tolist(), len(frames)]
    return [(int(frames[a]), int(frames[a + int(np.argmin(dist[a:b]))])) for a, b in itertools.pairwise(edges)]


def _pair_geometry(pairs: pd.DataFrame) -> tuple[FloatArray, FloatArray]:
    """(distance, closing speed) of the a → b rows of a frame-joined pair table (columns
    ``x_m_a/b, y_m_a/b, vx_mps_a/b, vy_mps_a/b``); closing > 0 when approaching, NaN at d = 0."""
    dx = pairs["x_m_b"].to_numpy(dtype=float) - pairs["x_m_a"].to_numpy(dtype=float)
    dy = pairs["y_m_b"].to_numpy(dtype=float) - pairs["y_m_a"].to_numpy(dtype=float)
    d = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        closing = ((pairs["vx_mps_a"].to_numpy(dtype=float) - pairs["vx_mps_b"].to_numpy(dtype=float)) * dx
                   + (pairs["vy_mps_a"].to_numpy(dtype=float) - pairs["vy_mps_b"].to_numpy(dtype=float)) * dy) / d
    return d, closing


def player_contact_candidates(
    velocities: pd.DataFrame, meta: pd.DataFrame, cfg: ImpactConfig, chunk_frames: int = 2000,
    boxes: pd.DataFrame | None = None, fps: float = 30.0,
) -> list[tuple[int, int, Any, Any]]:
    """(contact frame, first frame, track_a, track_b) of player–player contacts from the
    smoothed velocity table: a run of frames within ``contact_distance_m`` — or within
    ``overlap_distance_m`` with image boxes overlapping (IoU ≥ ``overlap_iou``; foot points
    are least reliable exactly when bodies touch) — while closing at ≥ ``min_closing_mps``.
    The contact is the run's closest frame, the first frame ends the pre-impact window.

    ``meta`` maps track_id → team, role (one row per track); ``boxes`` (frame, track_id, x1,
    y1, x2, y2) enables the overlap rule.
    """
    v = velocities.merge(meta[["track_id", "team", "role"]], on="track_id", how="left")
    v = v[v["role"].isin(cfg.roles) & np.isfinite(v["vx_mps"]) & np.isfinite(v["x_m"])]
    cols = ["frame", "track_id", "team", "x_m", "y_m", "vx_mps", "vy_mps"]
    v = v[cols]
    use_boxes = boxes is not None and all(c in boxes.columns for c in ("x1", "y1", "x2", "y2"))
    if use_boxes:
        assert boxes is not None
        v = v.merge(boxes[["frame", "track_id", "x1", "y1", "x2", "y2"]], on=["frame", "track_id"], how="left")
    hits: list[pd.DataFrame] = []
    if len(v) == 0:
        return []
    f0, f1 = int(v["frame"].min()), int(v["frame"].max())
    for start in range(f0, f1 + 1, chunk_frames):
        part = v[(v["frame"] >= start) & (v["frame"] < start + chunk_frames)]
        pairs = part.merge(part, on="frame", suffixes=("_a", "_b"))
        pairs = pairs[pairs["track_id_a"] < pairs["track_id_b"]]
        if cfg.opposing_only:
            pairs = pairs[(pairs["team_a"] != pairs["team_b"]) & pairs["team_a"].isin(["light", "dark"])
                          & pairs["team_b"].isin(["light", "dark"])]
        d, closing = _pair_geometry(pairs)
        near = d <= cfg.contact_distance_m
        if cfg.contact_reach_frames > 0:
            near |= d - np.clip(np.nan_to_num(closing), 0, None) * cfg.contact_reach_frames / fps \
                <= cfg.contact_distance_m
        if use_boxes:
            ax1, ay1, ax2, ay2 = (pairs[f"{c}_a"].to_numpy(dtype=float) for c in ("x1", "y1", "x2", "y2"))
            bx1, by1, bx2, by2 = (pairs[f"{c}_b"].to_numpy(dtype=float) for c in ("x1", "y1", "x2", "y2"))
            iw = np.clip(np.minimum(ax2, bx2) - np.maximum(ax1, bx1), 0, None)
            ih = np.clip(np.minimum(ay2, by2) - np.maximum(ay1, by1), 0, None)
            inter = iw * ih
            with np.errstate(invalid="ignore", divide="ignore"):
                iou = inter / ((ax2 - ax1) * (ay2 - ay1) + (bx2 - bx1) * (by2 - by1) - inter)
            near |= (d <= cfg.overlap_distance_m) & (np.nan_to_num(iou) >= cfg.overlap_iou)
        keep = near & (closing >= cfg.min_closing_mps)
        hit = pairs.loc[keep, ["frame", "track_id_a", "track_id_b"]].copy()
        hit["dist"] = d[keep]
        hits.append(hit)
    allhits = pd.concat(hits, ignore_index=True).sort_values(["track_id_a", "track_id_b", "frame"])
    out: list[tuple[int, int, Any, Any]] = []
    for (a, b), g in allhits.groupby(["track_id_a", "track_id_b"], sort=True):
        for first, f in _runs(g["frame"].to_numpy(dtype=np.int64), g["dist"].to_numpy(dtype=float), cfg.merge_gap_frames):
            out.append((f, first, a, b))
    return sorted(out, key=lambda r: (r[0], str(r[2]), str(r[3])))


def _stop_pairs(m: pd.DataFrame, v: pd.DataFrame, gap: int, last_frame: int, opposing_only: bool) -> pd.DataFrame:
    """Rows of ``m`` (sorted by track and frame) where a track stops — its next row is more
    than ``gap`` frames later or there is none, and the stop is not within ``gap`` frames of
    ``last_frame`` — each paired with every other track's row of ``v`` at that frame (columns
    suffixed ``_a`` / ``_b``; only opposing light/dark teams with ``opposing_only``)."""
    fr = m["frame"].to_numpy(dtype=np.int64)
    tid = m["track_id"].to_numpy()
    same_next = np.r_[tid[1:] == tid[:-1], False]
    nxt = np.r_[fr[1:], np.iinfo(np.int64).max]
    stops = m[(~same_next | (nxt - fr > gap)) & (fr < last_frame - gap)]
    pairs = stops.merge(v, on="frame", suffixes=("_a", "_b"))
    pairs = pairs[pairs["track_id_a"] != pairs["track_id_b"]]
    if opposing_only:
        pairs = pairs[(pairs["team_a"] != pairs["team_b"]) & pairs["team_a"].isin(["light", "dark"])
                      & pairs["team_b"].isin(["light", "dark"])]
    return pairs


def disappearance_candidates(
    velocities: pd.DataFrame, meta: pd.DataFrame, cfg: ImpactConfig, boxes: pd.DataFrame | None = None,
) -> list[tuple[int, int, Any, Any]]:
    """(contact frame, first frame, track_a, track_b) where a player's track stops — it ends,
    or its next measured row (``interpolated`` rows do not count) is more than
    ``merge_gap_frames`` + 1 frames later — within
    ``overlap_distance_m`` of an opponent closing on it at ≥ ``min_closing_mps`` (with
    ``boxes``: and their boxes overlap, IoU ≥ ``overlap_iou``). In single-camera video a
    contact merges the two players' boxes, so the occluded player's track often stops right
    at it; the stop is the contact evidence the distance rule of
    :func:`player_contact_candidates` misses. Stops in the table's last
    ``merge_gap_frames`` + 1 frames (the clip ends) are not candidates.
    """
    v = velocities.merge(meta[["track_id", "team", "role"]], on="track_id", how="left")
    v = v[v["role"].isin(cfg.roles) & np.isfinite(v["vx_mps"]) & np.isfinite(v["x_m"])]
    if len(v) == 0:
        return []
    use_boxes = boxes is not None and all(c in boxes.columns for c in ("x1", "y1", "x2", "y2"))
    if use_boxes:
        assert boxes is not None
        v = v.merge(boxes[["frame", "track_id", "x1", "y1", "x2", "y2"]], on=["frame", "track_id"], how="left")
    v = v.sort_values(["track_id", "frame"]).reset_index(drop=True)
    last_frame = int(v["frame"].max())
    m = v[~v["interpolated"].fillna(False).astype(bool)] if "interpolated" in v.columns else v
    pairs = _stop_pairs(m, v, cfg.merge_gap_frames + 1, last_frame, cfg.opposing_only)
    if len(pairs) == 0:
        return []
    d, closing = _pair_geometry(pairs)
    keep = (d <= cfg.overlap_distance_m) & (closing >= cfg.min_closing_mps)
    if use_boxes:
        ax1, ay1, ax2, ay2 = (pairs[f"{c}_a"].to_numpy(dtype=float) for c in ("x1", "y1", "x2", "y2"))
        bx1, by1, bx2, by2 = (pairs[f"{c}_b"].to_numpy(dtype=float) for c in ("x1", "y1", "x2", "y2"))
        inter = (np.clip(np.minimum(ax2, bx2) - np.maximum(ax1, bx1), 0, None)
                 * np.clip(np.minimum(ay2, by2) - np.maximum(ay1, by1), 0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            iou = inter / ((ax2 - ax1) * (ay2 - ay1) + (bx2 - bx1) * (by2 - by1) - inter)
        keep &= np.nan_to_num(iou) >= cfg.overlap_iou
    out: list[tuple[int, int, Any, Any]] = []
    for r in pairs[keep].itertuples(index=False):
        f = int(r.frame)
        a, b = r.track_id_a, r.track_id_b
        out.append((f, f, *((a, b) if a < b else (b, a))))
    return sorted(set(out), key=lambda r: (r[0], str(r[2]), str(r[3])))


def merge_contact_candidates(
    velocities: pd.DataFrame, meta: pd.DataFrame, cfg: ImpactConfig, fps: float = 30.0,
) -> list[tuple[int, int, Any, Any]]:
    """(contact frame, first frame, track_a, track_b) where track a (or b) vanishes into an
    opponent's box: the track stops — it ends, or its next measured row (``interpolated``
    rows do not count) is more than ``merge_gap_frames`` + 1 frames later — at frame ``s``
    while an opponent measured at ``s`` and again within ``merge_gap_frames`` + 1 frames
    after it (it goes on: the merged box is now its) closes on it at ≥ ``min_closing_mps``
    and, both carried forward at their smoothed velocities, comes within
    ``contact_distance_m`` within ``merge_reach_frames`` frames. The first frame (end of the
    pre-impact window) is ``s``, the last frame both were seen; the contact frame is ``s`` plus
    the frames until the centres are ``contact_radius_m`` apart (else to the closest approach). Stops in the table's last ``merge_gap_frames`` + 1
    frames (the clip ends) are not candidates. Unlike :func:`disappearance_candidates` no box
    overlap is asked for and the stop may come before the bodies are within the distance
    rule's reach (the hidden player's box is lost while the two are still closing)."""
    v = velocities.merge(meta[["track_id", "team", "role"]], on="track_id", how="left")
    v = v[v["role"].isin(cfg.roles) & np.isfinite(v["vx_mps"]) & np.isfinite(v["x_m"])]
    if len(v) == 0:
        return []
    if "interpolated" in v.columns:
        v = v[~v["interpolated"].fillna(False).astype(bool)]
    v = v.sort_values(["track_id", "frame"]).reset_index(drop=True)
    if len(v) == 0:
        return []
    last_frame = int(v["frame"].max())
    gap = cfg.merge_gap_frames + 1
    pairs = _stop_pairs(v, v, gap, last_frame, cfg.opposing_only)
    if len(pairs) == 0:
        return []
    # the opponent goes on after the stop (else both were lost, e.g. the camera turned away)
    seen = {t: g.to_numpy(dtype=np.int64) for t, g in v.groupby("track_id")["frame"]}
    goes_on = np.array([bool(((seen[b] > f) & (seen[b] <= f + gap)).any())
                        for b, f in zip(pairs["track_id_b"], pairs["frame"], strict=True)], dtype=bool)
    pairs = pairs[goes_on]
    if len(pairs) == 0:
        return []
    _, closing = _pair_geometry(pairs)
    d0 = np.stack([pairs["x_m_b"].to_numpy(float) - pairs["x_m_a"].to_numpy(float),
                   pairs["y_m_b"].to_numpy(float) - pairs["y_m_a"].to_numpy(float)], axis=1)
    dv = np.stack([pairs["vx_mps_b"].to_numpy(float) - pairs["vx_mps_a"].to_numpy(float),
                   pairs["vy_mps_b"].to_numpy(float) - pairs["vy_mps_a"].to_numpy(float)], axis=1)
    ts = np.arange(cfg.merge_reach_frames + 1) / fps
    dist = np.hypot(d0[:, None, 0] + ts[None] * dv[:, None, 0], d0[:, None, 1] + ts[None] * dv[:, None, 1])
    touch = dist <= cfg.contact_radius_m
    k = np.where(touch.any(axis=1), np.argmax(touch, axis=1), np.argmin(dist, axis=1))
    keep = (np.nan_to_num(closing, nan=-1.0) >= cfg.min_closing_mps) & (dist.min(axis=1) <= cfg.contact_distance_m)
    out: list[tuple[int, int, Any, Any]] = []
    for r, kk in zip(pairs[keep].itertuples(index=False), k[keep], strict=True):
        f = int(r.frame)
        a, b = r.track_id_a, r.track_id_b
        out.append((f + int(kk), f, *((a, b) if a < b else (b, a))))
    return sorted(set(out), key=lambda r: (r[0], str(r[2]), str(r[3])))


def boards_contact_candidates(
    velocities: pd.DataFrame, meta: pd.DataFrame, rink: RinkTemplate, cfg: ImpactConfig, fps: float = 30.0,
) -> list[tuple[int, int, Any]]:
    """(contact frame, first frame, track) of players reaching the boards moving into them
    (and, with ``boards_stop_candidates``, of tracks stopping on the way there)."""
    v = velocities.merge(meta[["track_id", "role"]], on="track_id", how="left")
    v = v[v["role"].isin(cfg.roles) & np.isfinite(v["vx_mps"]) & np.isfinite(v["x_m"])]
    if len(v) == 0:
        return []
    xy = v[["x_m", "y_m"]].to_numpy(dtype=float)
    d = rink.distance_to_boards(xy)
    n = rink.boards_normal(xy)
    into = v["vx_mps"].to_numpy() * n[:, 0] + v["vy_mps"].to_numpy() * n[:, 1]
    keep = (d <= cfg.boards_distance_m) & (into >= cfg.min_closing_mps)
    hits = v.loc[keep, ["frame", "track_id"]].copy()
    hits["dist"] = d[keep]
    out: list[tuple[int, int, Any]] = []
    for tid, g in hits.sort_values(["track_id", "frame"]).groupby("track_id", sort=True):
        for first, f in _runs(g["frame"].to_numpy(dtype=np.int64), g["dist"].to_numpy(dtype=float), cfg.merge_gap_frames):
            out.append((f, first, tid))
    if cfg.boards_stop_candidates:
        out += _boards_stops(v, d, into, cfg, fps)
    return sorted(out, key=lambda r: (r[0], str(r[2])))


def _boards_stops(v: pd.DataFrame, d: FloatArray, into: FloatArray, cfg: ImpactConfig,
                  fps: float) -> list[tuple[int, int, Any]]:
    """(frame, frame, track) where a track stops (ends, or its next measured row — rows flagged
    ``interpolated`` do not count — is more than ``merge_gap_frames`` + 1 frames later) while
    moving into the boards at ≥
    ``min_closing_mps`` close enough to reach them within ``refine_max_frames``: near the
    boards the player's box is cut by them (or lost), so the track often stops just before
    the contact. Stops in the table's last ``merge_gap_frames`` + 1 frames are not candidates."""
    measured = ~v["interpolated"].fillna(False).to_numpy(dtype=bool) if "interpolated" in v.columns \
        else np.ones(len(v), dtype=bool)
    last_frame = int(v["frame"].max())
    fr = v["frame"].to_numpy(dtype=np.int64)[measured]
    tid = v["track_id"].to_numpy()[measured]
    d, into = d[measured], into[measured]
    if len(fr) == 0:
        return []
    order = np.lexsort((fr, tid.astype(str)))
    fr, tid, d, into = fr[order], tid[order], d[order], into[order]
    same_next = np.r_[tid[1:] == tid[:-1], False]
    nxt = np.r_[fr[1:], np.iinfo(np.int64).max]
    ahead = cfg.refine_max_frames if cfg.boards_stop_reach_frames is None else cfg.boards_stop_reach_frames
    reach = cfg.boards_distance_m + np.clip(into, 0, None) * ahead / fps
    stop = ((~same_next | (nxt - fr > cfg.merge_gap_frames + 1)) & (fr < last_frame - cfg.merge_gap_frames - 1)
            & (into >= cfg.min_closing_mps) & (d <= reach))
    return [(int(f), int(f), t) for f, t in zip(fr[stop], tid[stop], strict=True)]


def _line_slope(frames: npt.NDArray[np.int64], xy: FloatArray, lo: int, hi: int, fps: float,
                need: int) -> FloatArray | None:
    """(2,) least-squares velocity of the finite positions in frames [lo, hi] (None if < need)."""
    sel = (frames >= lo) & (frames <= hi) & np.isfinite(xy).all(axis=1)
    if sel.sum() < need:
        return None
    t = (frames[sel] - hi) / fps
    A = np.stack([np.ones_like(t), t], axis=1)
    coef, *_ = np.linalg.lstsq(A, xy[sel], rcond=None)
    return np.asarray(coef[1], dtype=float)


def relative_velocity_change(
    track_a: tuple[npt.NDArray[np.int64], FloatArray], track_b: tuple[npt.NDArray[np.int64], FloatArray],
    pre_end: int, contact: int, fps: float, pre_frames: int = 20, post_frames: int = 12, gap_frames: int = 2,
) -> FloatArray | None:
    """(2,) change of ``v_a − v_b`` across a contact (see :func:`impulse_ratio`), None when
    either player has fewer than 4 positions in a window."""
    fits = [
        _line_slope(fr, xy, lo, hi, fps, 4)
        for fr, xy in (track_a, track_b)
        for lo, hi in ((pre_end - pre_frames, pre_end), (contact + gap_frames, contact + gap_frames + post_frames))
    ]
    if any(f is None for f in fits):
        return None
    a0, a1, b0, b1 = (np.asarray(f) for f in fits)
    return np.asarray((a1 - b1) - (a0 - b0), dtype=float)


def _fuse_impulse_direction(dv: FloatArray, closing_ip: float, delta: FloatArray, noise_mps: float) -> float:
    """Closing velocity with the line of centres from the impulse direction, fused with the
    impact-parameter estimate: a frictionless hit changes ``v_a − v_b`` along −n, so the angle
    between ``dv`` and ``−delta`` is the angle of the line of centres, known to within about
    ``noise_mps / |delta|`` rad; it is averaged with the impact-parameter angle, weighted by
    ``|delta|² / (|delta|² + noise_mps²)``."""
    speed = float(np.hypot(*dv))
    dm = float(np.hypot(*delta))
    if speed < 1e-9 or dm < 1e-9:
        return closing_ip
    cos_post = float(np.clip(-(delta @ dv) / (dm * speed), 0.0, 1.0))
    th_post = math.acos(cos_post)
    th_ip = math.acos(float(np.clip(closing_ip / speed, 0.0, 1.0)))
    w = dm**2 / (dm**2 + noise_mps**2)
    return speed * math.cos(w * th_post + (1 - w) * th_ip)


def impulse_ratio(
    track_a: tuple[npt.NDArray[np.int64], FloatArray], track_b: tuple[npt.NDArray[np.int64], FloatArray],
    pre_end: int, contact: int, fps: float, pre_frames: int = 20, post_frames: int = 12,
    closing_mps: float = math.nan, gap_frames: int = 2,
) -> float:
    """Change of the pair's relative velocity across a contact, per m/s of closing velocity.

    A hit exchanges momentum along the line of centres within a few frames: the relative
    velocity ``v_a − v_b`` changes by ``(1 + e)`` times the closing velocity (e: restitution),
    while two players passing close keep theirs (only skating accelerations act). The
    relative velocity is fitted (least-squares lines) over the ``pre_frames`` before
    ``pre_end`` and over the ``post_frames`` starting ``gap_frames`` after ``contact``.

    Args:
        track_a, track_b: (frames (T,), positions (T, 2) m) of each player.
        closing_mps: the pair's closing velocity (normaliser, floored at 0.3 m/s).

    Returns:
        ``|Δ(v_a − v_b)| / closing`` (NaN when either window has fewer than 4 positions).
    """
    need = 4
    fits = [
        _line_slope(fr, xy, lo, hi, fps, need)
        for fr, xy in (track_a, track_b)
        for lo, hi in ((pre_end - pre_frames, pre_end), (contact + gap_frames, contact + gap_frames + post_frames))
    ]
    if any(f is None for f in fits):
        return math.nan
    a0, a1, b0, b1 = (np.asarray(f) for f in fits)
    delta = (a1 - b1) - (a0 - b0)
    c = closing_mps if math.isfinite(closing_mps) else 0.0
    return float(np.hypot(*delta)) / max(c, 0.3)


def impulse_break(
    track_a: tuple[npt.NDArray[np.int64], FloatArray], track_b: tuple[npt.NDArray[np.int64], FloatArray],
    contact: int, fps: float, half_frames: int = 10, search_frames: int = 4, need: int = 4,
) -> tuple[float, float, int]:
    """Evidence of a momentum exchange *at* a contact in the pair's relative path (issue 6 round 11).

    A hit changes ``v_b − v_a`` by ``(1 + e)`` · closing along the line of centres within a
    few frames; two skaters passing close (the oracle's near passes, with their steering
    round each other spread over the whole approach) keep a smooth relative path. Over the
    frames where both players are measured, ``r(t) = p_b − p_a`` is fitted in windows
    ``[k − half_frames, k + half_frames]`` for each break frame ``k`` within
    ``search_frames`` of ``contact``: by one straight line (constant relative velocity) and
    by two lines broken at ``k`` (pre: ≤ k, post: > k; each ≥ ``need`` rows). The break with
    the largest residual reduction wins.

    Returns:
        ``(log(RSS_one / RSS_two), Δ(v_b − v_a)·û m/s, k − contact)`` at that break, û the
        unit vector a → b at k (> 0: pushed apart, as a hit), or ``(nan, nan, 0)`` when no
        break has enough rows on both sides (e.g. the hidden player's track ends at contact).
    """
    fa, xa = track_a
    fb, xb = track_b
    lo, hi = contact - half_frames - search_frames, contact + half_frames + search_frames
    common, ia, ib = np.intersect1d(fa, fb, return_indices=True)
    sel = (common >= lo) & (common <= hi)
    f = common[sel]
    r = xb[ib[sel]] - xa[ia[sel]]
    ok = np.isfinite(r).all(axis=1)
    f, r = f[ok], r[ok]
    best: tuple[float, float, int] = (math.nan, math.nan, 0)
    if len(f) < 2 * need:
        return best

    def fit(ff: npt.NDArray[np.int64], rr: FloatArray, k: int) -> tuple[float, FloatArray, FloatArray]:
        t = (ff - k) / fps
        A = np.stack([np.ones_like(t), t], axis=1)
        coef, *_ = np.linalg.lstsq(A, rr, rcond=None)
        res = rr - A @ coef
        return float((res**2).sum()), np.asarray(coef[0], float), np.asarray(coef[1], float)

    for k in range(contact - search_frames, contact + search_frames + 1):
        w = (f >= k - half_frames) & (f <= k + half_frames)
        pre, post = w & (f <= k), w & (f > k)
        if pre.sum() < need or post.sum() < need:
            continue
        rss1, _, _ = fit(f[w], r[w], k)
        rss_pre, r_k, v_pre = fit(f[pre], r[pre], k)
        rss_post, _, v_post = fit(f[post], r[post], k)
        gain = math.log((rss1 + 1e-6) / (rss_pre + rss_post + 1e-6))
        if math.isnan(best[0]) or gain > best[0]:
            u = r_k / max(float(np.hypot(*r_k)), 1e-9)
            best = (gain, float((v_post - v_pre) @ u), k - contact)
    return best


def brake_ratio(
    track_a: tuple[npt.NDArray[np.int64], FloatArray], track_b: tuple[npt.NDArray[np.int64], FloatArray],
    pre_end: int, fps: float, half_frames: int = 10, closing_mps: float = math.nan,
) -> float:
    """Change of the pair's relative velocity *before* a contact, per m/s of closing velocity:
    ``|Δ(v_a − v_b)|`` between least-squares lines over frames ``[pre_end − 2h, pre_end − h − 1]``
    and ``[pre_end − h, pre_end]`` (h = ``half_frames``), divided by the closing velocity
    (floored at 0.3 m/s). A hit approaches at constant relative velocity (≈ 0 up to noise);
    two players steering round each other brake and turn over the frames before their
    closest approach. NaN when a window has fewer than 4 positions of either player."""
    fits = [
        _line_slope(fr, xy, lo, hi, fps, 4)
        for fr, xy in (track_a, track_b)
        for lo, hi in ((pre_end - 2 * half_frames, pre_end - half_frames - 1), (pre_end - half_frames, pre_end))
    ]
    if any(f is None for f in fits):
        return math.nan
    a0, a1, b0, b1 = (np.asarray(f) for f in fits)
    c = closing_mps if math.isfinite(closing_mps) else 0.0
    return float(np.hypot(*((a1 - b1) - (a0 - b0)))) / max(c, 0.3)


def _candidate_table(tracks: pd.DataFrame, xy_m: FloatArray, fps: float, window_frames: int) -> pd.DataFrame:
    """Smoothed positions and velocities for the candidate search from per-row positions.

    ``tracks`` (N rows: frame, track_id) with ``xy_m`` (N, 2) (e.g. head-anchored, which keep
    moving up to the boards where box bottoms freeze) → Savitzky–Golay (order 2,
    ``window_frames``) per track segment via :func:`tasks.velocity.estimate_velocities`;
    rows whose position is NaN are gaps. Returns frame, track_id, x_m, y_m, vx_mps, vy_mps.
    """
    df = pd.DataFrame({"frame": tracks["frame"].to_numpy(dtype=np.int64),
                       "track_id": tracks["track_id"].to_numpy(), "x_m": xy_m[:, 0], "y_m": xy_m[:, 1]})
    df = df[np.isfinite(xy_m).all(axis=1)]
    if len(df) == 0:
        return pd.DataFrame(columns=["frame", "track_id", "x_m", "y_m", "vx_mps", "vy_mps"])
    v = estimate_velocities(df, fps, "savgol", window_frames=window_frames)
    return v[["frame", "track_id", "x_m", "y_m", "vx_mps", "vy_mps"]]


def _closing_by_impact_parameter(
    fa: npt.NDArray[np.int64], xa: FloatArray, fb: npt.NDArray[np.int64], xb: FloatArray,
    f_end: int, window: int, dv: FloatArray, dv_cov: FloatArray, r: float, bias_m: float,
    sigma_a: float, sigma_b: float, n_frames: int | None = None, stat: str = "mean", geometry: str = "point",
    prior_sd: float | None = None,
) -> tuple[float, float]:
    """Closing velocity from the relative velocity and the impact parameter.

    Relative to b, a moves in a straight line with ``dv``; the perpendicular offset ``β`` of
    that line from b (the impact parameter) is constant, so it is averaged over the frames of
    the approach where both are seen, then shrunk by its error variance (per-frame noise /
    N plus ``2 · bias_m²`` for the players' systematic foot-point errors). With centres ``r``
    apart at contact, the line of centres makes angle ``asin(β / r)`` with ``dv``:
    closing = |dv| · √(1 − β²/r²). Returns (closing, variance).

    ``geometry='posterior'`` (issue 6 round 12): instead of the point estimate, the mean of
    |dv| · √(1 − β²/r²) over β ~ N(β̂, var β) truncated to |β| < r (the players touched, so the
    offset is below the contact distance): near a grazing offset the point estimate jumps to 0
    ("a miss") when β̂ reaches r, while the posterior mean stays between 0 and |dv| and
    shrinks towards the value the offset's uncertainty allows. ``prior_sd`` (None: flat) puts a
    N(0, (prior_sd · r)²) prior on β: scripted hits are mostly near head-on (truth, 220 scripted
    player–player impacts of 9101–9806: median β / d 0.22, 90th percentile 0.72).
    """
    speed = float(np.hypot(*dv))
    if speed < 1e-9:
        return 0.0, float(np.trace(dv_cov) / 2)
    u = dv / speed
    common, ia, ib = np.intersect1d(fa, fb, assume_unique=True, return_indices=True)
    sel = (common >= f_end - 3 * window) & (common <= f_end)
    keep = window + 1 if n_frames is None else n_frames
    ia, ib = ia[sel][-keep:], ib[sel][-keep:]
    dp = xb[ib] - xa[ia]
    ok = np.isfinite(dp).all(axis=1)
    dp = dp[ok]
    var_beta = 2 * bias_m**2 + (sigma_a**2 + sigma_b**2) / max(len(dp), 1) * (math.pi / 2 if stat == "median" else 1.0)
    beta = 0.0
    if len(dp) == 0:
        beta2 = 0.0
    else:
        offsets = u[0] * dp[:, 1] - u[1] * dp[:, 0]
        beta = float(np.median(offsets) if stat == "median" else np.mean(offsets))
        beta2 = max(beta**2 - var_beta, 0.0)
    if geometry == "posterior" and len(dp):
        grid = np.linspace(-r, r, 401)[1:-1]
        logw = -((grid - beta) ** 2) / (2 * var_beta)
        if prior_sd is not None:
            logw = logw - grid**2 / (2 * (prior_sd * r) ** 2)
        w = np.exp(logw - logw.max())
        w /= w.sum()
        c = np.sqrt(1.0 - (grid / r) ** 2)
        cos_m = float(w @ c)
        cos_var = float(w @ (c - cos_m) ** 2)
        return speed * cos_m, float(cos_m**2 * (u @ dv_cov @ u) + speed**2 * cos_var)
    ratio2 = min(beta2 / r**2, 1.0)
    cos = float(np.sqrt(1.0 - ratio2))
    closing = speed * cos
    sin = float(np.sqrt(ratio2))
    n = cos * u + sin * np.array([-u[1], u[0]])
    # variance: the velocity part along n plus the geometry part (d closing / d β)² var β; the
    # linearisation blows up for a grazing approach (cos → 0), where closing can only lie in
    # [0, |dv|]: the geometry part is bounded by that range's (|dv| / 2)²
    dgeo = speed * sin / max(cos, 1e-3) / r
    return closing, float(n @ dv_cov @ n + min(dgeo**2 * var_beta, (speed / 2) ** 2))


def _time_to_contact(pre: dict[str, PreImpact], pair: bool, rink: RinkTemplate, cfg: ImpactConfig,
                     fps: float) -> float:
    """Seconds (0 … refine_max_frames / fps; boards: ``boards_refine_frames`` when set) until the
    linear pre-contact motion touches."""
    most = cfg.refine_max_frames if pair or cfg.boards_refine_frames is None else cfg.boards_refine_frames
    ts = np.arange(most + 1) / fps
    if pair:
        d0 = pre["b"].xy_m - pre["a"].xy_m
        dv = pre["b"].v_mps - pre["a"].v_mps
        dist = np.hypot(*(d0[None] + ts[:, None] * dv[None]).T)
        thr = cfg.contact_radius_m
    else:
        pts = pre["a"].xy_m[None] + ts[:, None] * pre["a"].v_mps[None]
        inside = np.abs(pts[:, 0]) < rink.half_length_m
        dist = np.where(inside, rink.distance_to_boards(np.where(inside[:, None], pts, 0.0)), -1.0)
        thr = cfg.boards_contact_m
    hit = np.flatnonzero(dist <= thr)
    k = int(hit[0]) if len(hit) else int(np.argmin(dist))
    return float(ts[k])


def _occluded_rows(tracks: pd.DataFrame, iou_thr: float) -> npt.NDArray[np.bool_]:
    """(N,) whether each tracks row's box is overlapped (IoU > thr) by a box lower in the image."""
    n = len(tracks)
    out = np.zeros(n, dtype=bool)
    if iou_thr >= 1 or n == 0 or not all(c in tracks.columns for c in ("x1", "y1", "x2", "y2")):
        return out
    b = tracks[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float)
    fr = tracks["frame"].to_numpy(dtype=np.int64)
    order = np.argsort(fr, kind="stable")
    bounds = np.flatnonzero(np.diff(fr[order])) + 1
    for idx in np.split(order, bounds):
        if len(idx) < 2:
            continue
        bb = b[idx]
        ix = np.clip(np.minimum(bb[:, None, 2], bb[None, :, 2]) - np.maximum(bb[:, None, 0], bb[None, :, 0]), 0, None)
        iy = np.clip(np.minimum(bb[:, None, 3], bb[None, :, 3]) - np.maximum(bb[:, None, 1], bb[None, :, 1]), 0, None)
        inter = ix * iy
        area = (bb[:, 2] - bb[:, 0]) * (bb[:, 3] - bb[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            iou = inter / (area[:, None] + area[None, :] - inter)
        in_front = bb[None, :, 3] > bb[:, None, 3]
        np.fill_diagonal(iou, 0.0)
        out[idx] = (np.nan_to_num(iou) > iou_thr).__and__(in_front).any(axis=1)
    return out


def head_anchored_positions(
    tracks: pd.DataFrame, H: npt.ArrayLike, ref_frames: int = 15, shrink_tol: float = 0.1,
    mode: str = "average",
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Rink positions from the box top plus the track's recent box height, per tracks row.

    Near the boards (skates behind them) or behind another body the box bottom is not the
    skates but the occluder's edge, while the top (the head) is still seen. Per track in frame
    order, ``h_ref`` is the median box height over the last ``ref_frames`` rows whose bottom was
    judged visible; a row whose height is below ``(1 − shrink_tol) · h_ref`` has a hidden
    bottom and its foot row is ``y1 + h_ref``. With ``mode='average'`` visible rows use the mean
    of ``y2`` and ``y1 + h_ref`` (two independent edge measurements: less jitter), with
    ``mode='hidden_only'`` they keep ``y2``.

    Args:
        tracks: rows with frame, track_id, x1, y1, x2, y2 (any order).
        H: (F, 3, 3) image→rink homographies indexed by frame (NaN where missing), or one
            (3, 3) for a fixed camera.

    Returns:
        ((N, 2) positions in rink metres in the rows' order, NaN where H is missing;
        (N,) whether the row's box bottom was judged hidden).
    """
    if mode not in ("average", "hidden_only"):
        raise VelocityArgumentError("mode", mode, "average, hidden_only")
    if not 0 < shrink_tol < 1 or ref_frames < 1:
        raise VelocityArgumentError("shrink_tol/ref_frames", (shrink_tol, ref_frames), "shrink_tol in (0, 1), ref_frames ≥ 1")
    Hs = np.asarray(H, dtype=float)
    n = len(tracks)
    b = tracks[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float)
    fr = tracks["frame"].to_numpy(dtype=np.int64)
    if Hs.shape == (3, 3):
        Hs = np.broadcast_to(Hs, (int(fr.max(initial=0)) + 1, 3, 3))
    if Hs.ndim != 3 or Hs.shape[1:] != (3, 3):
        raise VelocityArgumentError("H", Hs.shape, "(F, 3, 3) or (3, 3)")
    # the per-track rule lives in tasks.velocity.positions (shared with the velocity stage)
    uv = np.full((n, 2), np.nan)
    hidden = np.zeros(n, dtype=bool)
    for idx in tracks.groupby("track_id", sort=False).indices.values():
        idx = idx[np.argsort(fr[idx], kind="stable")]
        uv[idx], hidden[idx] = head_anchored_foot_points(b[idx], ref_frames, shrink_tol, mode)
    out = np.full((n, 2), np.nan)
    ok = (fr >= 0) & (fr < len(Hs)) & np.isfinite(uv).all(axis=1)
    out[ok] = project_points(Hs[fr[ok]], uv[ok])
    return out, hidden


def _tracker_positions(tracks: pd.DataFrame, H: npt.ArrayLike | None) -> FloatArray:
    """(N, 2) rink positions of the tracks' own foot points: ``foot_u_px`` / ``foot_v_px``
    through ``H`` ((F, 3, 3) by frame, or one (3, 3)) when both are there, else the table's
    x_m / y_m (NaN where a frame has no homography or a row no foot point)."""
    if H is None or not all(c in tracks.columns for c in ("foot_u_px", "foot_v_px")):
        return tracks[["x_m", "y_m"]].to_numpy(dtype=float, copy=True)
    Hs = np.asarray(H, dtype=float)
    fr = tracks["frame"].to_numpy(dtype=np.int64)
    if Hs.shape == (3, 3):
        Hs = np.broadcast_to(Hs, (int(fr.max(initial=0)) + 1, 3, 3))
    if Hs.ndim != 3 or Hs.shape[1:] != (3, 3):
        raise VelocityArgumentError("H", Hs.shape, "(F, 3, 3) or (3, 3)")
    uv = tracks[["foot_u_px", "foot_v_px"]].to_numpy(dtype=float)
    out = np.full((len(tracks), 2), np.nan)
    ok = (fr >= 0) & (fr < len(Hs)) & np.isfinite(uv).all(axis=1)
    out[ok] = project_points(Hs[fr[ok]], uv[ok])
    return out


def _track_meta(tracks: pd.DataFrame) -> pd.DataFrame:
    cols = [c for c in ("player_id", "team", "role") if c in tracks.columns]
    meta = tracks.groupby("track_id", sort=False)[cols].agg(
        lambda s: s.mode().iloc[0] if s.notna().any() else pd.NA
    ).reset_index() if cols else pd.DataFrame({"track_id": tracks["track_id"].unique()})
    for c, default in (("player_id", pd.NA), ("team", "none"), ("role", "player")):
        if c not in meta.columns:
            meta[c] = default
    return meta


def _participant_keys(row: dict[str, Any]) -> list[tuple[Any, ...]]:
    """Order-insensitive identities of an impact's players: by track ids, and by player ids
    when every side has one (a player whose track was split still matches)."""
    sides = [("a", row["track_a"], row["player_a"])]
    if row["track_b"] is not None:
        sides.append(("b", row["track_b"], row["player_b"]))
    keys: list[tuple[Any, ...]] = [("track", row["kind"], frozenset(str(t) for _, t, _ in sides), len(sides))]
    if all(p is not None and not pd.isna(p) for _, _, p in sides):
        keys.append(("player", row["kind"], frozenset(str(p) for _, _, p in sides), len(sides)))
    return keys


def dedupe_impacts(
    impacts: list[dict[str, Any]], window_frames: int, by: str = "frame",
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Drop contact candidates that repeat an upstream event or an earlier candidate.

    A candidate is a duplicate when a row of the same ``kind`` and the same players (see
    :func:`_participant_keys`) lies within ``window_frames`` of its ``frame``: an upstream row
    (before or after it; the upstream row wins), else an already kept candidate (in frame
    order, the earliest wins; ``by='confidence'``: in order of decreasing ``confidence``, the
    most confident wins — the candidate scorer's order). Upstream rows are never dropped.

    Returns:
        (kept rows in their input order, one ``{impact_id, duplicate_of, source_of_kept,
        frame_gap}`` per dropped candidate).
    """
    if window_frames < 0:
        raise VelocityArgumentError("window_frames", window_frames, "≥ 0")
    seen: dict[tuple[Any, ...], list[tuple[int, str, str]]] = {}

    def add(row: dict[str, Any]) -> None:
        for k in _participant_keys(row):
            seen.setdefault(k, []).append((int(row["frame"]), str(row["impact_id"]), str(row["source"])))

    for row in impacts:
        if row["source"] != "candidate":
            add(row)
    drop: dict[int, dict[str, Any]] = {}
    if by not in ("frame", "confidence"):
        raise VelocityArgumentError("by", by, "frame, confidence")
    cands = sorted((i for i, r in enumerate(impacts) if r["source"] == "candidate"),
                   key=lambda i: ((-float(impacts[i]["confidence"]),) if by == "confidence" else ())
                   + (int(impacts[i]["frame"]), str(impacts[i]["impact_id"]), i))
    for i in cands:
        row = impacts[i]
        f = int(row["frame"])
        near = [(src != "upstream", abs(f - f2), iid, src, f2) for k in _participant_keys(row)
                for f2, iid, src in seen.get(k, []) if abs(f - f2) <= window_frames]
        if near:
            _, _, iid, src, f2 = min(near)  # an upstream row first, then the nearest in time
            drop[i] = {"impact_id": str(row["impact_id"]), "duplicate_of": iid,
                                           "source_of_kept": src, "frame_gap": f - f2}
        else:
            add(row)
    kept = [r for i, r in enumerate(impacts) if i not in drop]
    return kept, [drop[i] for i in sorted(drop)]


def find_impacts(
    tracks: pd.DataFrame,
    velocities: pd.DataFrame,
    fps: float,
    rink: RinkTemplate = NHL,
    upstream_events: pd.DataFrame | str | None = None,
    *,
    game_id: str | None = None,
    candidates: bool = True,
    config: ImpactConfig | None = None,
    H: npt.ArrayLike | None = None,
    **params: Any,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Impacts of one game: upstream events and/or built-in contact candidates.

    Args:
        tracks: tracks table (frame, track_id, team, role, player_id, x_m, y_m, boxes, score).
        velocities: output of :func:`tasks.velocity.estimate_velocities` for those tracks.
        fps: frames per second (``t_s = frame / fps``).
        rink: template for the boards' distance and normal.
        upstream_events: a path or table per docs/IMPACT_EVENTS.md, or None.
        game_id: stamped on the outputs and used to pick this game's upstream events.
        candidates: also search the tracks for contacts.
        config / params: :class:`ImpactConfig` (``params`` override its fields).
        H: optional (F, 3, 3) image→rink homographies by frame; with it (and boxes in
            ``tracks``) the pre-impact positions are head-anchored (``head_anchor``).

    Returns:
        ``(impacts_df, player_impacts_df)`` with :data:`IMPACT_COLUMNS` and
        :data:`PLAYER_IMPACT_COLUMNS`; with ``on_unmatched='drop'`` the reasons for dropped
        upstream events are in ``impacts_df.attrs['dropped_events']``. Candidates repeating
        an upstream event or an earlier candidate (``dedupe_window_s``, see
        :class:`ImpactConfig`) are dropped from both tables and listed in
        ``impacts_df.attrs['deduplicated']`` (``impact_id``, ``duplicate_of``,
        ``source_of_kept``, ``frame_gap``).
    """
    cfg = config or ImpactConfig(**params)
    if config is not None and params:
        cfg = ImpactConfig(**{**config.__dict__, **params})
    scorer = None
    if cfg.scorer is not None and candidates:
        scorer = load_scorer(cfg.scorer)
        unknown = sorted(set(scorer.generation) - set(ImpactConfig.__dataclass_fields__) - {"scorer"})
        if unknown:
            raise ScorerError(f"impact scorer {cfg.scorer}: generation sets unknown ImpactConfig field(s) {unknown}")
        cfg = replace(cfg, **{k: v for k, v in scorer.generation.items() if k != "scorer"})
    thr = (cfg.scorer_threshold if cfg.scorer_threshold is not None else scorer.threshold) if scorer else math.nan
    if not fps > 0:
        raise VelocityArgumentError("fps", fps, "> 0")
    for name, df, need in (
        ("tracks", tracks, ("frame", "track_id", "x_m", "y_m")),
        ("velocities", velocities, ("frame", "track_id", "x_m", "y_m", "vx_mps", "vy_mps")),
    ):
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise VelocityError(f"find_impacts {name}: missing column(s) {missing}; got {list(df.columns)}")
    gid = "" if game_id is None else str(game_id)
    meta = _track_meta(tracks)
    meta_by = meta.set_index("track_id")
    tr = tracks.sort_values(["track_id", "frame"]).reset_index(drop=True)
    occluded = _occluded_rows(tr, cfg.occlusion_iou)
    xy_fit = tr[["x_m", "y_m"]].to_numpy(dtype=float, copy=True)
    xy_fit[occluded] = np.nan
    xy_head = xy_fit
    have_head = H is not None and cfg.head_anchor != "off" and all(c in tr.columns for c in ("x1", "y1", "x2", "y2"))
    if have_head and H is not None:
        # head-anchored rows handle a hidden box bottom themselves (no occlusion_iou masking)
        xy_head, _ = head_anchored_positions(tr, H, shrink_tol=cfg.head_shrink_tol, mode=cfg.head_mode)
        if cfg.head_anchor == "all":
            xy_fit = xy_head
    own_points = False  # positions from the tracks' own foot points on some rows
    if cfg.foot_point != "boxes":
        xy_tr = _tracker_positions(tr, H)
        use = np.asarray(np.isfinite(xy_tr).all(axis=1), dtype=bool)
        if cfg.foot_point == "contact":
            use = use & (tr["foot_source"].to_numpy(dtype=str) == "detector") if "foot_source" in tr.columns \
                else np.zeros(len(tr), dtype=bool)
            if cfg.position_bias_m is None and not use.mean() >= 0.5:
                # mostly box positions (a detector without the contact head): the boxes' bias
                cfg = replace(cfg, position_bias_m=0.4)
        base = xy_head if have_head else tr[["x_m", "y_m"]].to_numpy(dtype=float, copy=True)
        own_points = cfg.foot_point == "tracker" or bool(use.any())
        if cfg.foot_point == "tracker":
            xy_fit = xy_tr.copy()
            xy_head = xy_tr.copy()
        else:
            xy_fit = np.where(use[:, None], xy_tr, xy_fit)
            xy_head = np.where(use[:, None], xy_tr, base)
    xy_cand = xy_head
    if cfg.fit_occlusion_iou is not None:
        # behind a body in front no row measures the player, whatever its foot point (round 12)
        hidden_rows = _occluded_rows(tr, cfg.fit_occlusion_iou)
        if hidden_rows.any():
            xy_fit = xy_fit.copy()
            xy_fit[hidden_rows] = np.nan
    spike = cfg.jump_m if cfg.spike_m is None else cfg.spike_m
    if spike is not None:
        fr_all = tr["frame"].to_numpy(dtype=np.int64)
        tid_all = tr["track_id"].to_numpy()
        glitch = _spikes(fr_all, tid_all, xy_fit, spike) | _spikes(fr_all, tid_all, xy_head, spike)
        if glitch.any():
            xy_fit, xy_head = xy_fit.copy(), xy_head.copy()
            xy_fit[glitch] = np.nan
            xy_head[glitch] = np.nan
            xy_cand = xy_head.copy()
    if cfg.interpolated_rows == "search" and "interpolated" in tr.columns:
        interp = tr["interpolated"].fillna(False).to_numpy(dtype=bool)
        if interp.any():
            xy_fit, xy_head = xy_fit.copy(), xy_head.copy()
            xy_fit[interp] = np.nan
            xy_head[interp] = np.nan
    groups = tr.groupby("track_id", sort=False).indices.items()
    per_track = {
        tid: (tr["frame"].to_numpy(dtype=np.int64)[idx], xy_fit[idx],
              tr["score"].to_numpy(dtype=float)[idx] if "score" in tr.columns else np.ones(len(idx)))
        for tid, idx in groups
    }
    head_xy = {tid: xy_head[idx] for tid, idx in tr.groupby("track_id", sort=False).indices.items()}
    sigma = {
        tid: estimate_noise_m(f[np.isfinite(p).all(axis=1)], p[np.isfinite(p).all(axis=1)])
        for tid, (f, p, _) in per_track.items()
    }

    specs: list[dict[str, Any]] = []
    if upstream_events is not None:
        ev = upstream_events if isinstance(upstream_events, pd.DataFrame) and "track_a" in upstream_events.columns \
            else match_events(load_impact_events(upstream_events), tracks, fps, game_id, cfg.max_match_px,
                              on_unmatched=cfg.on_unmatched, frame_tolerance=cfg.match_frame_tolerance)
        for _, r in ev.iterrows():
            ct = r["contact_type"]
            kind = r["kind"]
            if pd.isna(kind):
                if pd.notna(r["track_b"]):
                    kind = "player-player"
                elif pd.notna(ct) and ct in BOUNDARY_CONTACTS:
                    kind = "player-boards"
                elif pd.notna(ct) and ct == "ice":
                    kind = "player-ice"
                else:
                    kind = "player-other"
            match = 1.0
            for side in ("a", "b"):
                d = r[f"match_px_{side}"]
                if np.isfinite(d):
                    match *= 1.0 - 0.5 * d / cfg.max_match_px
            specs.append({
                "frame": int(r["frame"]), "a": r["track_a"], "b": None if pd.isna(r["track_b"]) else r["track_b"],
                "kind": kind, "source": "upstream", "event_id": r["event_id"], "match": match,
                "contact_type": ct, "head_location": r["head_location"], "direction": r["direction"],
            })
    if candidates:
        cand_vel = velocities
        if cfg.candidate_source == "head_savgol" and (have_head or own_points):
            cand_vel = _candidate_table(tr, xy_cand, fps, cfg.candidate_window_frames)
        if "interpolated" in tr.columns and "interpolated" not in cand_vel.columns:
            # the stop rules look for where the measurements stop, not the bridged rows
            cand_vel = cand_vel.merge(tr[["frame", "track_id", "interpolated"]], on=["frame", "track_id"], how="left")
        if cfg.player_candidates:
            found = [(*c, "pair") for c in player_contact_candidates(cand_vel, meta, cfg, boxes=tracks, fps=fps)]
            if cfg.stop_candidates:
                found += [(*c, "stop") for c in disappearance_candidates(cand_vel, meta, cfg, boxes=tracks)]
            if cfg.merge_candidates:
                found += [(*c, "merge") for c in merge_contact_candidates(cand_vel, meta, cfg, fps)]
            for closest, first, a, b, rule in found:
                specs.append({"frame": first, "pre_end": first, "a": a, "b": b, "kind": "player-player",
                              "source": "candidate", "refine": True, "closest": closest, "rule": rule})
        if cfg.boards_candidates:
            for closest, first, a in boards_contact_candidates(cand_vel, meta, rink, cfg, fps):
                specs.append({"frame": first, "pre_end": first, "a": a, "b": None, "kind": "player-boards",
                              "source": "candidate", "refine": True, "closest": closest,
                              "rule": "boards" if closest != first else "boards_stop"})

    impacts: list[dict[str, Any]] = []
    players: list[dict[str, Any]] = []
    dropped: list[str] = list(ev.attrs.get("unmatched", [])) if upstream_events is not None else []
    carried: list[str] = list(ev.attrs.get("carried", [])) if upstream_events is not None else []
    W = cfg.pre_window_frames
    ratios: dict[str, float] = {}
    brakes: dict[str, float] = {}
    feats: list[dict[str, Any]] = []
    interp_all = tr["interpolated"].fillna(False).to_numpy(dtype=bool) if "interpolated" in tr.columns \
        else np.zeros(len(tr), dtype=bool)
    interp_by = {tid: interp_all[idx] for tid, idx in groups}
    # round 12: the closing options may be kept to the upstream events (candidates unchanged)
    cand_cfg = cfg if cfg.candidate_closing else replace(cfg, pre_inlier_m=None, closing_geometry="point",
                                                          closing_prior_sd=None, closing_impulse_noise_mps=None,
                                                          closing_impulse_gap_frames=None)
    for s in specs:
        cc = cfg if s["source"] == "upstream" else cand_cfg
        f = s["frame"]
        f_end = s.get("pre_end", f)
        sides = [("a", s["a"])] + ([("b", s["b"])] if s["b"] is not None else [])
        pre: dict[str, PreImpact] = {}
        try:
            for side, tid in sides:
                fr, xy, _ = per_track[tid]
                if s["kind"] == "player-boards":
                    xy = head_xy[tid]
                trim = cfg.boards_trim_sigma if s["kind"] == "player-boards" else cfg.pairs_trim_sigma
                pre[side] = pre_impact_velocity(fr, xy, f_end, fps, W, cfg.pre_method, sigma[tid], track_id=tid,
                                                order=cfg.pre_order, loss=cfg.pre_loss, trim_end_sigma=trim,
                                                jump_m=cfg.jump_m, inlier_m=cc.pre_inlier_m)
        except VelocityError as exc:
            if s["source"] == "candidate":
                continue  # a contact seen without a usable approach is not measured
            msg = f"upstream event {s['event_id']} (game {gid}, frame {f}): {exc}"
            if cfg.on_unmatched == "drop":
                dropped.append(msg)
                continue
            raise VelocityError(msg) from exc
        if s.get("refine"):
            # the candidate run starts before the bodies touch: carry the pre-contact motion
            # forward to the touch (centres contact_radius_m apart / boards_contact_m away)
            dt = _time_to_contact(pre, s["b"] is not None, rink, cfg, fps)
            f = f_end + round(dt * fps)
            pre = {k: replace(p, xy_m=p.xy_m + p.v_mps * dt) for k, p in pre.items()}
            if "closest" in s and (cfg.contact_frame in ("closest", "later")
                                   or (cfg.contact_frame == "later_pairs" and s["b"] is not None)):
                f = int(s["closest"]) if cfg.contact_frame == "closest" else max(f, int(s["closest"]))
        if cfg.pre_method == "fit" and any(pre[k].n_frames < 2 for k in pre):
            continue
        coverage = float(np.mean([pre[k].n_frames for k in pre])) / (W + 1 if cfg.pre_method == "fit" else 2)
        score = float(np.mean([
            np.nanmean(per_track[t][2][(per_track[t][0] >= f - W) & (per_track[t][0] <= f)]) for _, t in sides
        ]))
        pa = pre["a"]
        closing = rel = dist = var_c = math.nan
        if s["b"] is not None:
            pb = pre["b"]
            d = pb.xy_m - pa.xy_m
            dist = float(np.hypot(*d))
            dv = pa.v_mps - pb.v_mps
            rel = float(np.hypot(*dv))
            if cfg.closing_method in ("impact_parameter", "impulse"):
                ta, tb = per_track[s["a"]], per_track[s["b"]]
                ia, ib = ta[:2], tb[:2]
                if cc.pre_inlier_m is not None and pa.frames_used is not None and pb.frames_used is not None:
                    # the impact parameter over the frames both fits kept (wrong rows left out)
                    ka, kb = np.isin(ta[0], pa.frames_used), np.isin(tb[0], pb.frames_used)
                    ia, ib = (ta[0][ka], ta[1][ka]), (tb[0][kb], tb[1][kb])
                closing, var_c = _closing_by_impact_parameter(
                    ia[0], ia[1], ib[0], ib[1], f_end, W, dv, pa.v_cov + pb.v_cov,
                    cfg.contact_radius_m if cfg.closing_radius_m is None else cfg.closing_radius_m, cfg.bias_m,
                    sigma[s["a"]], sigma[s["b"]], cfg.impact_parameter_frames,
                    cfg.impact_parameter_stat, cc.closing_geometry, cc.closing_prior_sd,
                )
                if cfg.closing_method == "impulse":
                    gap = 2 if cc.closing_impulse_gap_frames is None else cc.closing_impulse_gap_frames
                    delta = relative_velocity_change(ta[:2], tb[:2], f_end, f, fps, W, cfg.post_window_frames, gap)
                    implausible = (cfg.impulse_max_ratio is not None and closing > 1e-9
                                   and float(np.hypot(*delta)) > cfg.impulse_max_ratio * rel) if delta is not None else True
                    if delta is not None and not implausible:
                        closing_ip = closing
                        closing = _fuse_impulse_direction(
                            dv, closing, delta, cfg.impulse_noise_mps if cc.closing_impulse_noise_mps is None
                            else cc.closing_impulse_noise_mps)
                        if cfg.spread_ci:
                            var_c += (closing - closing_ip) ** 2
            else:
                n = d / max(dist, 1e-9)
                closing = float(dv @ n)
                var_c = float(n @ (pa.v_cov + pb.v_cov) @ n)
            where = (pa.xy_m + pb.xy_m) / 2
        else:
            where = pa.xy_m
            dist = float(rink.distance_to_boards(where[None])[0])
            if s["kind"] == "player-boards":
                nb = rink.boards_normal(where[None])[0]
                closing = float(pa.v_mps @ nb)
                var_c = float(nb @ pa.v_cov @ nb)
            rel = float(np.hypot(*pa.v_mps))
        if s["source"] == "candidate" and not closing >= cfg.min_closing_mps:
            continue  # measured over the approach, the pair (or the boards) is not closing
        if s["source"] == "candidate" and s["b"] is not None and cfg.min_candidate_closing_mps is not None \
                and not closing >= cfg.min_candidate_closing_mps:
            continue  # a slow closing: mostly players skating side by side, not a hit
        if s["source"] == "candidate" and s["kind"] == "player-boards" and cfg.max_boards_miss_m is not None \
                and not dist <= cfg.max_boards_miss_m:
            continue  # the approach carried forward never reaches the boards
        rho = brake = math.nan
        if s["b"] is not None:
            rho = impulse_ratio(per_track[s["a"]][:2], per_track[s["b"]][:2], f_end, f, fps, W,
                                cfg.post_window_frames, closing)
            if s["source"] == "candidate" and rho < cfg.min_impulse_ratio:
                continue  # no velocity change at the contact: a near pass, not a hit
            if s["source"] == "candidate" and cfg.max_miss_distance_m is not None and dist > cfg.max_miss_distance_m:
                continue  # the approach carried forward never brings the centres this close
            brake = brake_ratio(per_track[s["a"]][:2], per_track[s["b"]][:2], f_end, fps, closing_mps=closing)
            if s["source"] == "candidate" and cfg.max_brake_ratio is not None and brake > cfg.max_brake_ratio:
                continue  # the pair braked / turned over the approach: steering round, not a hit
        var_c += len(sides) * cfg.model_sd_mps**2  # per player: lag and foot-point error of the fit
        sd_c = math.sqrt(var_c) if math.isfinite(var_c) else math.nan
        conf = min(1.0, coverage) * (score if math.isfinite(score) else 1.0)
        if s["source"] == "candidate":
            conf *= float(ndtr(closing / max(sd_c, 1e-9))) if math.isfinite(closing) else 0.0
        else:
            conf *= s["match"]
        tb = s["b"]
        iid = f"{gid}:{s['source']}:{f}:{s['a']}:{'' if tb is None else tb}"
        ma, mb = meta_by.loc[s["a"]], (meta_by.loc[tb] if tb is not None else None)
        if s["source"] == "candidate":
            raw = _candidate_raw(s, f, f_end, pre, per_track, head_xy, interp_by, sigma, rink, fps, W,
                                 cfg.post_window_frames, closing, rel, dist, rho, brake, coverage, score, where)
            prob = math.nan
            if scorer is not None:
                prob = float(scorer.proba(feature_vector(raw, scorer.features))[0])
            feats.append({"impact_id": iid, "frame": f, "kind": s["kind"], "source": s["source"],
                          "track_a": s["a"], "track_b": tb, "player_a": ma["player_id"],
                          "player_b": None if mb is None else mb["player_id"], **raw, "probability": prob})
            if scorer is not None:
                if not prob >= thr:
                    continue  # the second stage says: not a contact
                conf = prob
        impacts.append({
            "game_id": gid, "impact_id": iid, "frame": f, "t_s": f / fps, "source": s["source"],
            "kind": s["kind"], "track_a": s["a"], "track_b": tb,
            "player_a": ma["player_id"], "player_b": None if mb is None else mb["player_id"],
            "team_a": ma["team"], "team_b": None if mb is None else mb["team"],
            "x_m": float(where[0]), "y_m": float(where[1]), "distance_m": dist,
            "pre_end_frame": f_end,
            "closing_velocity_mps": closing, "closing_velocity_ci95_mps": _Z95 * sd_c,
            "relative_speed_mps": rel, "confidence": conf, "pre_window_frames": W,
            "upstream_event_id": s.get("event_id"), "contact_type": s.get("contact_type"),
            "head_location": s.get("head_location"), "direction": s.get("direction"),
        })
        ratios[iid] = rho
        if s["b"] is not None:
            brakes[iid] = brake
        for side, tid in sides:
            p = pre[side]
            m = meta_by.loc[tid]
            sp = float(np.hypot(*p.v_mps))
            u = p.v_mps / max(sp, 1e-9)
            sd = math.sqrt(float(u @ p.v_cov @ u)) if sp > 1e-9 else math.sqrt(float(np.trace(p.v_cov)) / 2)
            sd = math.hypot(sd, cfg.model_sd_mps)
            players.append({
                "game_id": gid, "impact_id": iid, "frame": f, "t_s": f / fps, "side": side,
                "track_id": tid, "player_id": m["player_id"], "team": m["team"], "role": m["role"],
                "x_m": float(p.xy_m[0]), "y_m": float(p.xy_m[1]),
                "vx_mps": float(p.v_mps[0]), "vy_mps": float(p.v_mps[1]), "speed_mps": sp,
                "speed_ci95_mps": _Z95 * sd, "window_frames": W, "n_frames_used": p.n_frames,
                "kind": s["kind"], "source": s["source"],
            })
    deduplicated: list[dict[str, Any]] = []
    window = cfg.dedupe_frames(fps)
    if window is not None:
        impacts, deduplicated = dedupe_impacts(impacts, window, cfg.scorer_dedupe if scorer is not None else "frame")
        kept_ids = {r["impact_id"] for r in impacts}
        gone = {d["impact_id"] for d in deduplicated} - kept_ids
        players = [pr for pr in players if pr["impact_id"] not in gone]
        if any(d["impact_id"] in kept_ids for d in deduplicated):  # a repeat with the kept row's id
            once: dict[tuple[str, str], dict[str, Any]] = {}
            for pr in players:
                once.setdefault((pr["impact_id"], pr["side"]), pr)
            players = list(once.values())
    imp = pd.DataFrame(impacts, columns=[c for c in IMPACT_COLUMNS if c != "band"])
    imp["band"] = bands_of(np.clip(imp["closing_velocity_mps"].to_numpy(dtype=float), 0, None)).astype(str)
    pim = pd.DataFrame(players, columns=[c for c in PLAYER_IMPACT_COLUMNS if c != "band"])
    pim["band"] = bands_of(pim["speed_mps"].to_numpy(dtype=float)).astype(str)
    for df in (imp, pim):
        df["frame"] = df["frame"].astype(np.int64)
    for c in ("track_a", "track_b"):
        imp[c] = pd.array(imp[c].tolist(), dtype="Int64") if len(imp) else pd.array([], dtype="Int64")
    imp = imp.sort_values(["frame", "impact_id"]).reset_index(drop=True)
    pim = pim.sort_values(["frame", "impact_id", "side"]).reset_index(drop=True)
    imp = imp[list(IMPACT_COLUMNS)]
    imp.attrs["dropped_events"] = dropped
    imp.attrs["carried_events"] = carried
    imp.attrs["deduplicated"] = deduplicated
    imp.attrs["impulse_ratio"] = {k: v for k, v in ratios.items() if k in set(imp["impact_id"])}
    imp.attrs["brake_ratio"] = {k: v for k, v in brakes.items() if k in set(imp["impact_id"])}
    # plain Python values: attrs must stay JSON-serialisable (DataFrame.to_parquet writes them)
    imp.attrs["candidate_features"] = [{k: _plain(v) for k, v in r.items()} for r in feats]
    return imp, pim[list(PLAYER_IMPACT_COLUMNS)]


CANDIDATE_FEATURE_COLUMNS: tuple[str, ...] = (
    "impact_id", "frame", "kind", "source", "track_a", "track_b", "player_a", "player_b", *RAW, "probability")


def candidate_features(impacts: pd.DataFrame) -> pd.DataFrame:
    """The candidates' raw scorer quantities that :func:`find_impacts` left in
    ``impacts.attrs['candidate_features']`` (one row per candidate before the scorer's
    threshold and de-duplication; ``probability`` NaN without a scorer) as a table."""
    rows = impacts.attrs.get("candidate_features", [])
    return pd.DataFrame(rows, columns=list(CANDIDATE_FEATURE_COLUMNS))


def _plain(v: Any) -> Any:
    """numpy scalars → Python scalars; pandas NA → None."""
    if isinstance(v, np.generic):
        return v.item()
    if v is not None and not isinstance(v, (str, bool, int, float)) and pd.isna(v):
        return None
    return v


def _candidate_raw(
    s: dict[str, Any], f: int, f_end: int, pre: dict[str, PreImpact],
    per_track: dict[Any, tuple[npt.NDArray[np.int64], FloatArray, FloatArray]], head_xy: dict[Any, FloatArray],
    interp_by: dict[Any, npt.NDArray[np.bool_]], sigma: dict[Any, float], rink: RinkTemplate, fps: float, W: int,
    post_frames: int, closing: float, rel: float, dist: float, rho: float, brake: float, coverage: float,
    score: float, where: FloatArray,
) -> dict[str, Any]:
    """The raw quantities (:data:`tasks.impacts.scorer.RAW`) of one contact candidate, from
    what :func:`find_impacts` computed for it plus the tracks around it: the closest measured
    (head-anchored) separation of the pair (boards: the player's distance to the boards) over
    frames ``[pre_end − 2, contact + 3]``, the relative velocity change across the contact
    and the closing velocity after it (least-squares lines, as :func:`impulse_ratio`), the
    frames since the last / until the next measured row at contact (``gap_frames`` /
    ``resume_frames``, 30 when none), interpolated rows in the window, the shorter track's
    measured rows, the distance of the contact to the boards, the players' pre-impact speeds
    and the tracks' noise."""
    sides = [s["a"]] + ([s["b"]] if s["b"] is not None else [])
    lo, hi = f_end - 2, f + 3
    seen_d = math.nan
    if s["b"] is not None:
        fa, fb = per_track[s["a"]][0], per_track[s["b"]][0]
        ha, hb = head_xy[s["a"]], head_xy[s["b"]]
        common, ia, ib = np.intersect1d(fa, fb, return_indices=True)
        sel = (common >= lo) & (common <= hi)
        dd = np.hypot(*(hb[ib[sel]] - ha[ia[sel]]).T) if sel.any() else np.zeros(0)
        dd = dd[np.isfinite(dd)]
        seen_d = float(dd.min()) if len(dd) else math.nan
    else:
        fa, ha = per_track[s["a"]][0], head_xy[s["a"]]
        sel = (fa >= lo) & (fa <= hi) & np.isfinite(ha).all(axis=1)
        seen_d = float(rink.distance_to_boards(ha[sel]).min()) if sel.any() else math.nan
    slopes = {}
    for tid in sides:
        fr, xy, _ = per_track[tid]
        slopes[tid] = (_line_slope(fr, xy, f_end - W, f_end, fps, 4),
                       _line_slope(fr, xy, f + 2, f + 2 + post_frames, fps, 4))
    delta = post = math.nan
    if all(v0 is not None and v1 is not None for v0, v1 in slopes.values()):
        if s["b"] is not None:
            (a0, a1), (b0, b1) = slopes[s["a"]], slopes[s["b"]]
            assert a0 is not None and a1 is not None and b0 is not None and b1 is not None
            delta = float(np.hypot(*((a1 - b1) - (a0 - b0))))
            d = pre["b"].xy_m - pre["a"].xy_m
            n = d / max(float(np.hypot(*d)), 1e-9)
            post = float((a1 - b1) @ n)
        else:
            a0, a1 = slopes[s["a"]]
            assert a0 is not None and a1 is not None
            delta = float(np.hypot(*(a1 - a0)))
            post = float(a1 @ rink.boards_normal(pre["a"].xy_m[None])[0])
    gaps, resumes, interp, rows = [], [], 0, []
    for tid in sides:
        fr, xy, _ = per_track[tid]
        ok = np.isfinite(xy).all(axis=1)
        before = fr[ok & (fr <= f)]
        after = fr[ok & (fr > f)]
        gaps.append(min(30, f - int(before.max())) if len(before) else 30)
        resumes.append(min(30, int(after.min()) - f) if len(after) else 30)
        interp += int((interp_by[tid] & (fr >= f - W) & (fr <= f)).sum())
        rows.append(int(ok.sum()))
    speeds = [float(np.hypot(*p.v_mps)) for p in pre.values()]
    brk_gain, brk_dvn, brk_off = math.nan, math.nan, 0
    if s["b"] is not None:
        brk_gain, brk_dvn, brk_off = impulse_break(per_track[s["a"]][:2], per_track[s["b"]][:2], f, fps)
    return {
        "is_boards": s["kind"] == "player-boards", "rule": s.get("rule", "pair"), "closing_mps": closing,
        "relative_speed_mps": rel, "miss_distance_m": dist, "min_seen_distance_m": seen_d, "impulse_ratio": rho,
        "brake_ratio": brake, "delta_rel_mps": delta, "post_closing_mps": post, "refine_frames": f - f_end,
        "coverage": coverage, "score": score, "gap_frames": max(gaps), "resume_frames": max(resumes),
        "interp_rows": interp, "track_rows": min(rows),
        "boards_distance_m": float(rink.distance_to_boards(np.asarray(where, float)[None])[0]),
        "speed_max_mps": max(speeds), "speed_min_mps": min(speeds),
        "noise_m": max(float(sigma[t]) for t in sides),
        "break_log_gain": brk_gain, "break_dvn_mps": brk_dvn, "break_offset": brk_off,
    }
