"""Per-track velocity estimation: segmentation at gaps, estimator dispatch, uncertainty, and
the DataFrame entry point of docs/CONTRACTS.md §5."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.errors import VelocityError
from tasks.velocity.bands import bands_of
from tasks.velocity.errors import NonFinitePositionError, TrackTooShortError
from tasks.velocity.errors import VelocityArgumentError as InvalidArgumentError
from tasks.velocity.estimators import (
    VelocityConfig,
    butter_method,
    savgol_method,
    window_method,
)
from tasks.velocity.kalman import log_likelihood, rts_smooth, student_t_smooth, velocity_steps
from tasks.velocity.positions import (
    foot_points,
    homography_jacobian,
    position_covariance,
    project_points,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

TRACK_COLUMNS: tuple[str, ...] = ("frame", "track_id", "x_m", "y_m")
VELOCITY_COLUMNS: tuple[str, ...] = (
    "frame", "track_id", "x_m", "y_m", "vx_mps", "vy_mps", "speed_mps", "speed_ci95_mps",
    "method", "window_frames", "band", "segment",
)
#: default position noise (m) when neither H nor covariances are given and the data are too
#: short to estimate it
DEFAULT_SIGMA_M = 0.1
#: ``split_jump_m`` used by :func:`estimate_velocities` when positions come from boxes + H
DEFAULT_SPLIT_JUMP_M = 1.0
#: what :func:`estimate_velocities` uses by default on tracks carrying the detector's
#: ground-contact points (round 7, issue 6: box-height pixel noise with a 2 px floor, a
#: Huber pass at 1.5 σ against occluded / merged contact points, and q 0.6 so the smoother
#: follows turns, stops and segment ends; docs/benchmarks/velocity.md "Round 7")
CONTACT_DEFAULTS: dict[str, float] = {"q": 0.6, "huber_k": 1.5, "sigma_floor_px": 2.0}
_Z95 = 1.959963984540054
#: foot points computed from the whole track's box history (image-edge boxes included, then
#: dropped), rather than box by box
_HISTORY_FOOT_POINTS = ("head_anchored", "centre_height")


@dataclass(frozen=True)
class TrackVelocity:
    """One track's estimate.

    Attributes:
        frames: (T,) int frame indices (the input frames).
        xy_m: (T, 2) smoothed positions (m); NaN outside any segment.
        v_mps: (T, 2) velocity (m/s); NaN where the estimator has none.
        v_cov: (T, 2, 2) velocity covariance (m²/s²).
        segment: (T,) segment index (−1 where the frame belongs to no estimated segment).
    """

    frames: IntArray
    xy_m: FloatArray
    v_mps: FloatArray
    v_cov: FloatArray
    segment: IntArray

    def __post_init__(self) -> None:
        T = len(self.frames)
        shapes = {
            "xy_m": (self.xy_m.shape, (T, 2)),
            "v_mps": (self.v_mps.shape, (T, 2)),
            "v_cov": (self.v_cov.shape, (T, 2, 2)),
            "segment": (self.segment.shape, (T,)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise VelocityError(f"TrackVelocity.{name}: expected shape {want}, got {got}")

    @property
    def speed_mps(self) -> FloatArray:
        return speed_and_ci(self.v_mps, self.v_cov)[0]

    @property
    def speed_ci95_mps(self) -> FloatArray:
        return speed_and_ci(self.v_mps, self.v_cov)[1]


def speed_and_ci(v: npt.ArrayLike, v_cov: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Speed (N,) and its 95 % half-interval (N,) from velocities (N, 2) and covariances
    (N, 2, 2), by the delta method along the velocity direction (trace/2 at zero speed)."""
    vv = np.asarray(v, dtype=float).reshape(-1, 2)
    C = np.asarray(v_cov, dtype=float).reshape(-1, 2, 2)
    s = np.hypot(vv[:, 0], vv[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        u = vv / s[:, None]
        var = np.einsum("ni,nij,nj->n", u, C, u)
    var = np.where(s > 1e-9, var, np.trace(C, axis1=1, axis2=2) / 2.0)
    return s, _Z95 * np.sqrt(np.maximum(var, 0.0))


def estimate_noise_m(frames: npt.ArrayLike, xy_m: npt.ArrayLike) -> float:
    """Position noise σ (m) from second differences of consecutive frames (robust, MAD).

    For white noise σ, Δ²x has variance 6σ²; the median of a squared standard normal is
    0.4549. Returns :data:`DEFAULT_SIGMA_M` when fewer than 5 consecutive triples exist.
    """
    f = np.asarray(frames, dtype=np.int64)
    p = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    ok = (np.diff(f)[:-1] == 1) & (np.diff(f)[1:] == 1) if len(f) >= 3 else np.zeros(0, bool)
    d2 = p[2:] - 2 * p[1:-1] + p[:-2]
    d2 = d2[ok & np.isfinite(d2).all(axis=1)] if len(ok) else d2[:0]
    if len(d2) < 5:
        return DEFAULT_SIGMA_M
    var = float(np.median(d2.ravel() ** 2)) / (6 * 0.4549)
    return max(np.sqrt(var), 1e-4)


def pixel_noise_px(
    frames: npt.ArrayLike, uv: npt.ArrayLike, floor_px: float = 0.5, default_px: float = 2.0
) -> FloatArray:
    """Per-axis foot-point noise (σ_u, σ_v) in pixels of one track, from robust second
    differences of consecutive finite points (as :func:`estimate_noise_m`, per axis).

    Args:
        frames: (N,) frame indices, increasing. uv: (N, 2) foot points (NaN = missing).

    Returns:
        (2,) σ per axis, at least ``floor_px``; ``default_px`` on both axes when fewer than
        5 consecutive triples exist.
    """
    f = np.asarray(frames, dtype=np.int64)
    p = np.asarray(uv, dtype=float).reshape(-1, 2)
    if len(f) < 3:
        return np.full(2, max(default_px, floor_px))
    ok = (np.diff(f)[:-1] == 1) & (np.diff(f)[1:] == 1)
    d2 = p[2:] - 2 * p[1:-1] + p[:-2]
    d2 = d2[ok & np.isfinite(d2).all(axis=1)]
    if len(d2) < 5:
        return np.full(2, max(default_px, floor_px))
    sig = np.sqrt(np.median(d2**2, axis=0) / (6 * 0.4549))
    return np.asarray(np.maximum(sig, floor_px), dtype=float)


def _calibrate(frames: IntArray, xy: FloatArray, cov: FloatArray, finite: npt.NDArray[np.bool_]) -> FloatArray:
    """Inflate modelled covariances when the track's own scatter (second differences) shows
    more noise than they predict — e.g. per-frame homography jitter the model leaves out.
    Never deflates (second differences miss slowly varying errors)."""
    f = np.asarray(frames)
    consecutive = (np.diff(f)[:-1] == 1) & (np.diff(f)[1:] == 1) if len(f) >= 3 else np.zeros(0, bool)
    if consecutive.sum() < 5:
        return cov
    sigma = estimate_noise_m(f, xy)
    model_var = float(np.median(np.trace(cov[finite], axis1=1, axis2=2))) / 2.0
    if model_var <= 0 or sigma**2 <= model_var:
        return cov
    return cov * (sigma**2 / model_var)


def _segments(
    frames: IntArray, max_gap: int, xy: FloatArray | None = None, fps: float = 30.0,
    jump_m: float | None = None, max_speed_mps: float = 12.0,
) -> list[tuple[int, int]]:
    """[start, stop) index ranges of rows whose frame gaps are ≤ max_gap missing frames and,
    with ``jump_m``, whose consecutive positions ``xy`` (N, 2) move less than ``jump_m +
    max_speed_mps · Δt`` (a longer step is a tracking identity switch, not skating)."""
    if len(frames) == 0:
        return []
    cut = np.diff(frames) - 1 > max_gap
    if jump_m is not None and xy is not None and len(frames) > 1:
        step = np.hypot(*np.diff(xy, axis=0).T)
        cut |= step > jump_m + max_speed_mps * np.diff(frames) / fps
    breaks = np.flatnonzero(cut) + 1
    edges = [0, *breaks.tolist(), len(frames)]
    return list(itertools.pairwise(edges))


@dataclass
class _Segment:
    track: int  # index into the inputs
    rows: npt.NDArray[np.int64]  # input rows of this segment
    grid_idx: npt.NDArray[np.int64]  # position of each row on the grid
    xy: FloatArray  # (G, 2) grid positions (interpolated at missing)
    cov: FloatArray  # (G, 2, 2)
    observed: npt.NDArray[np.bool_]  # (G,)
    #: whether the end smoother (``VelocityConfig.end_model``) applies at the segment's start / end
    blend_start: bool = True
    blend_end: bool = True
    #: (G,) extra velocity variance on the step into each grid frame (``estimate_tracks``'
    #: ``v_jump_var``; the contact option), or None
    vj: FloatArray | None = None


def _interp_rows(grid: IntArray, at: IntArray, values: FloatArray) -> FloatArray:
    flat = values.reshape(len(values), -1)
    out = np.stack([np.interp(grid, at, flat[:, c]) for c in range(flat.shape[1])], axis=1)
    return out.reshape((len(grid), *values.shape[1:]))


def estimate_tracks(
    inputs: Sequence[tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike | None]],
    fps: float,
    config: VelocityConfig | None = None,
    track_ids: Sequence[Any] | None = None,
    short: str = "raise",
    v_jump_var: Sequence[npt.ArrayLike | None] | None = None,
) -> list[TrackVelocity]:
    """Estimate velocities for several tracks at once (Kalman segments run batched).

    Args:
        inputs: per track ``(frames (T,), xy_m (T, 2), cov_m2 (T, 2, 2) | None)``; frames
            strictly increasing; a NaN position marks a missing frame only where the frame
            lies inside a bridged gap — it raises :class:`NonFinitePositionError` otherwise.
            ``cov_m2`` None → isotropic noise estimated from the track itself.
        fps: frames per second.
        config: estimator (default Kalman CV).
        track_ids: labels used in error messages.
        short: ``raise`` (:class:`TrackTooShortError`) or ``nan`` (leave NaN) when a segment
            is shorter than the estimator needs.
        v_jump_var: None, or per track None / (T,) extra velocity variance (m²/s² per axis) on
            the step *into* each input row's frame (Kalman only; added to the smoother's
            ``v_jump_var``, see :func:`tasks.velocity.kalman.rts_smooth`): where the caller knows
            the velocity may jump (a contact found by :mod:`tasks.velocity.contacts`). A segment's
            first row's value is unused.
    """
    cfg = config or VelocityConfig()
    if not fps > 0:
        raise InvalidArgumentError("fps", fps, "> 0")
    if short not in ("raise", "nan"):
        raise InvalidArgumentError("short", short, "raise, nan")
    ids = list(track_ids) if track_ids is not None else list(range(len(inputs)))
    if v_jump_var is not None and len(v_jump_var) != len(inputs):
        raise VelocityError(f"v_jump_var: {len(v_jump_var)} entries for {len(inputs)} tracks")
    if v_jump_var is not None and cfg.method != "kalman" and any(j is not None for j in v_jump_var):
        raise InvalidArgumentError("v_jump_var with method", cfg.method, "method kalman")
    need = cfg.min_frames(fps)
    # the input's frame span (end_at='clip': only segment ends on its first / last frame blend)
    spans = [np.asarray(f) for f, _, _ in inputs]
    span_lo = min((int(f.min()) for f in spans if len(f)), default=0)
    span_hi = max((int(f.max()) for f in spans if len(f)), default=0)
    results: list[dict[str, Any]] = []
    segs: list[_Segment] = []
    for k, (f_in, xy_in, cov_in) in enumerate(inputs):
        frames = np.asarray(f_in)
        xy = np.asarray(xy_in, dtype=float).reshape(-1, 2)
        tid = ids[k]
        if frames.shape != (len(xy),):
            raise VelocityError(f"track {tid}: {len(frames)} frames but {len(xy)} positions")
        if (
            len(frames)
            and not np.issubdtype(frames.dtype, np.integer)
            and (not np.isfinite(frames).all() or (frames != np.round(frames)).any())
        ):
            raise NonFinitePositionError(f"track {tid}: frame indices must be finite integers")
        frames = frames.astype(np.int64)
        if len(frames) > 1 and (np.diff(frames) <= 0).any():
            bad = frames[1:][np.diff(frames) <= 0][:5].tolist()
            raise VelocityError(f"track {tid}: frames must be strictly increasing; repeated/unsorted at {bad}")
        finite = np.isfinite(xy).all(axis=1)
        if cov_in is None:
            sigma = estimate_noise_m(frames[finite], xy[finite])
            cov = np.broadcast_to(sigma**2 * np.eye(2), (len(xy), 2, 2)).copy()
        else:
            cov = np.asarray(cov_in, dtype=float).reshape(-1, 2, 2)
            if len(cov) != len(xy):
                raise VelocityError(f"track {tid}: {len(cov)} covariances for {len(xy)} positions")
            finite &= np.isfinite(cov).all(axis=(1, 2))
            if cfg.calibrate_noise and finite.sum() >= 8:
                cov = _calibrate(frames[finite], xy[finite], cov, finite)
        res = {
            "frames": frames,
            "xy": np.full((len(frames), 2), np.nan),
            "v": np.full((len(frames), 2), np.nan),
            "vc": np.full((len(frames), 2, 2), np.nan),
            "seg": np.full(len(frames), -1, dtype=np.int64),
        }
        results.append(res)
        # segments over the finite rows; NaN rows inside a bridged gap are filled from the grid
        fin_rows = np.flatnonzero(finite)
        if len(fin_rows) == 0:
            if short == "raise":
                raise NonFinitePositionError(
                    f"track {tid}: all {len(frames)} positions are NaN/inf (frames "
                    f"{frames[:1].tolist()}…{frames[-1:].tolist()}); no velocity can be estimated"
                )
            continue
        seg_ranges = _segments(frames[fin_rows], cfg.max_gap_frames, xy[fin_rows], fps, cfg.split_jump_m)
        for si, (a, b) in enumerate(seg_ranges):
            rows_f = fin_rows[a:b]
            f0, f1 = int(frames[rows_f[0]]), int(frames[rows_f[-1]])
            grid = np.arange(f0, f1 + 1)
            if len(grid) < need:
                if short == "raise":
                    raise TrackTooShortError(
                        f"track {tid}: segment frames {f0}–{f1} spans {len(grid)} frames; "
                        f"method '{cfg.method}' needs at least {need}"
                    )
                continue
            all_rows = np.flatnonzero((frames >= f0) & (frames <= f1))
            obs = np.zeros(len(grid), dtype=bool)
            obs[frames[rows_f] - f0] = True
            if cfg.method == "window":
                gxy = np.full((len(grid), 2), np.nan)
                gcov = np.full((len(grid), 2, 2), np.nan)
                gxy[frames[rows_f] - f0] = xy[rows_f]
                gcov[frames[rows_f] - f0] = cov[rows_f]
            else:
                gxy = _interp_rows(grid, frames[rows_f], xy[rows_f])
                gcov = _interp_rows(grid, frames[rows_f], cov[rows_f])
            res["seg"][all_rows] = si
            at_edge = (f0 == span_lo, f1 == span_hi) if cfg.end_at == "clip" else (True, True)
            seg_vj: FloatArray | None = None
            if v_jump_var is not None and v_jump_var[k] is not None:
                jv = np.asarray(v_jump_var[k], dtype=float).reshape(-1)
                if len(jv) != len(frames):
                    raise VelocityError(f"track {tid}: v_jump_var has {len(jv)} rows for {len(frames)} frames")
                if not (np.isfinite(jv).all() and (jv >= 0).all()):
                    raise VelocityError(f"track {tid}: v_jump_var must be finite and ≥ 0")
                seg_vj = np.zeros(len(grid))
                seg_vj[frames[all_rows] - f0] = jv[all_rows]
                seg_vj[0] = 0.0
            segs.append(_Segment(k, all_rows, frames[all_rows] - f0, gxy, gcov, obs, *at_edge, vj=seg_vj))
        bad_nan = (~finite) & (res["seg"] < 0)
        if short == "raise" and bad_nan.any():
            bf = frames[bad_nan][:5].tolist()
            raise NonFinitePositionError(
                f"track {tid}: NaN/inf positions at frames {bf} outside any bridged gap "
                f"(max_gap_frames={cfg.max_gap_frames})"
            )

    if cfg.method == "kalman":
        outs = _kalman_batched(segs, fps, cfg)
    else:
        outs = [_linear(s, fps, cfg) for s in segs]
    for s, (pxy, pv, pvc) in zip(segs, outs, strict=True):
        r = results[s.track]
        r["xy"][s.rows] = pxy[s.grid_idx]
        r["v"][s.rows] = pv[s.grid_idx]
        r["vc"][s.rows] = pvc[s.grid_idx]
    return [TrackVelocity(r["frames"], r["xy"], r["v"], r["vc"], r["seg"]) for r in results]


def _linear(s: _Segment, fps: float, cfg: VelocityConfig) -> tuple[FloatArray, FloatArray, FloatArray]:
    if cfg.method == "window":
        return window_method(s.xy, s.cov, fps, cfg.window_for(fps))
    if cfg.method == "savgol":
        return savgol_method(s.xy, s.cov, fps, cfg.window_for(fps), cfg.polyorder)
    return butter_method(s.xy, s.cov, fps, cfg.cutoff_hz, cfg.order)


def _kalman_batched(
    segs: list[_Segment], fps: float, cfg: VelocityConfig, budget_steps: int = 120_000
) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    out: list[tuple[FloatArray, FloatArray, FloatArray] | None] = [None] * len(segs)
    order = sorted(range(len(segs)), key=lambda i: -len(segs[i].observed))
    i = 0
    while i < len(order):
        T = len(segs[order[i]].observed)
        nb = max(1, budget_steps // max(T, 1))
        batch = order[i : i + nb]
        i += nb
        B = len(batch)
        z = np.zeros((B, T, 2))
        R = np.broadcast_to(np.eye(2), (B, T, 2, 2)).copy()
        obs = np.zeros((B, T), dtype=bool)
        for j, si in enumerate(batch):
            s = segs[si]
            G = len(s.observed)
            z[j, :G] = np.nan_to_num(s.xy)
            R[j, :G] = np.where(s.observed[:, None, None], s.cov, np.eye(2))
            obs[j, :G] = s.observed
        q_scale: FloatArray | None = None
        q_row: FloatArray | float = cfg.q_value
        if cfg.q_grid is not None:
            grid = np.asarray(cfg.q_grid, dtype=float)
            ll = np.stack([log_likelihood(z, R, obs, 1.0 / fps, model=cfg.model, q=float(g)) for g in grid])
            q_row = grid[np.argmax(ll, axis=0)]
            # the smoother takes one q per call: q_scale carries each row's q relative to the first
            q_scale = np.broadcast_to((q_row / grid[0])[:, None], obs.shape).copy()
        q0 = float(cfg.q_grid[0]) if cfg.q_grid is not None else cfg.q_value
        vj: FloatArray | None = None
        if cfg.step_window is not None:
            if cfg.process_dof is not None:
                raise InvalidArgumentError("process_dof with step_window", (cfg.process_dof, cfg.step_window),
                                           "one of them")
            vj = velocity_steps(z, obs, fps, cfg.step_window, cfg.step_min_mps, cfg.step_min_z, R, cfg.step_gain)
        if cfg.gap_v_sd_mps is not None:
            gv = gap_jump_variance(obs, cfg.gap_v_sd_mps, cfg.gap_min_frames)
            vj = gv if vj is None else vj + gv
        if any(segs[si].vj is not None for si in batch):
            ev = np.zeros((B, T))
            for j, si in enumerate(batch):
                sv = segs[si].vj
                if sv is not None:
                    ev[j, : len(sv)] = sv
            vj = ev if vj is None else vj + ev
        if cfg.process_dof is not None:
            if q_scale is not None:
                raise InvalidArgumentError("process_dof with q_grid", (cfg.process_dof, cfg.q_grid), "one of them")
            xs, Ps, q_scale = student_t_smooth(z, R, obs, 1.0 / fps, model=cfg.model, q=q0,
                                               dof=cfg.process_dof, n_iter=cfg.process_iter)
        else:
            xs, Ps = rts_smooth(z, R, obs, 1.0 / fps, model=cfg.model, q=q0, q_scale=q_scale, v_jump_var=vj)
        if cfg.huber_k is not None:
            xs, Ps = _huber_passes(z, R, obs, xs, Ps, fps, cfg, q_scale, q0, vj)
        v_out, vc_out = xs[..., 2:4], Ps[..., 2:4, 2:4]
        if cfg.end_model is not None:
            sides = np.array([(segs[si].blend_start, segs[si].blend_end) for si in batch], dtype=bool).reshape(-1, 2)
            # only segments with a blended end run the end smoother (the others keep the main
            # smoother's rows exactly; with end_at='clip' that is most of them)
            need = np.flatnonzero(sides.any(axis=1))
            if len(need):
                lengths = np.array([len(segs[batch[j]].observed) for j in need])
                v_out, vc_out = v_out.copy(), vc_out.copy()
                v_out[need], vc_out[need] = _end_blend(
                    z[need], R[need], obs[need], lengths, v_out[need], vc_out[need], fps, cfg,
                    vj[need] if vj is not None else None, sides[need])
        for j, si in enumerate(batch):
            G = len(segs[si].observed)
            out[si] = (xs[j, :G, :2], v_out[j, :G], vc_out[j, :G])
    return [o for o in out if o is not None]


def end_weights(lengths: npt.ArrayLike, T: int, end_frames: int, sides: npt.ArrayLike | None = None) -> FloatArray:
    """(B, T) weight of the end smoother (``VelocityConfig.end_model``): ``1 − d / end_frames``
    at ``d`` steps from an end of a sequence of ``lengths[b]`` steps (1 at the end, 0 from
    ``end_frames`` steps in; the larger of the two ends' weights, and 0 on the padding beyond the
    sequence). ``sides``: None (both ends) or (B, 2) bool, whether the start / the end counts."""
    n = np.asarray(lengths, dtype=np.int64).reshape(-1, 1)
    sd = np.ones((len(n), 2), dtype=bool) if sides is None else np.asarray(sides, dtype=bool).reshape(-1, 2)
    t = np.arange(T)[None, :]
    w_start = np.clip(1.0 - t / float(end_frames), 0.0, 1.0) * sd[:, :1]
    w_end = np.clip(1.0 - (n - 1 - t) / float(end_frames), 0.0, 1.0) * sd[:, 1:]
    w = np.maximum(w_start, w_end)
    return np.asarray(np.where(t < n, w, 0.0), dtype=float)


def _end_blend(
    z: FloatArray, R: FloatArray, obs: npt.NDArray[np.bool_], lengths: npt.NDArray[np.int64], v: FloatArray,
    vc: FloatArray, fps: float, cfg: VelocityConfig, vj: FloatArray | None, sides: npt.NDArray[np.bool_] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Velocities (B, T, 2) and covariances (B, T, 2, 2) with the end smoother (``cfg.end_model``,
    ``cfg.end_q``; the same Huber pass and velocity-jump variances) blended into the rows near
    each segment's ends by :func:`end_weights` (weight ``w``). The covariance is the two-model
    mixture's, ``(1 − w) C + w C_e + w (1 − w) δ δᵀ`` (δ the two velocities' difference: the
    interval widens where the smoothers disagree), raised where needed so that it is never
    below the main smoother's ``C`` (a row whose estimate changes does not get a narrower
    interval); rows with ``w = 0`` keep ``C`` exactly."""
    assert cfg.end_model is not None
    ecfg = dataclasses.replace(cfg, model=cfg.end_model, q=cfg.end_q_value, q_grid=None, process_dof=None,
                               step_window=None, end_model=None)
    xe, Pe = rts_smooth(z, R, obs, 1.0 / fps, model=ecfg.model, q=ecfg.q_value, v_jump_var=vj)
    if cfg.huber_k is not None:
        xe, Pe = _huber_passes(z, R, obs, xe, Pe, fps, ecfg, None, ecfg.q_value, vj)
    w = end_weights(lengths, obs.shape[1], cfg.end_frames, sides)
    ve = xe[..., 2:4]
    v_b = (1.0 - w)[..., None] * v + w[..., None] * ve
    # the two-model mixture's covariance (each smoother's own, plus their disagreement) …
    dv = ve - v
    vc_b = ((1.0 - w)[..., None, None] * vc + w[..., None, None] * Pe[..., 2:4, 2:4]
            + (w * (1.0 - w))[..., None, None] * np.einsum("...i,...j->...ij", dv, dv))
    # … and never below the main smoother's: adding the positive part of (main − mixture) gives a
    # matrix above both in the Loewner order (equal to the mixture where it is already above)
    diff = vc - vc_b
    diff = (diff + np.swapaxes(diff, -1, -2)) / 2.0
    lam, U = np.linalg.eigh(np.nan_to_num(diff))
    vc_b = vc_b + np.einsum("...ik,...k,...jk->...ij", U, np.maximum(lam, 0.0), U)
    return v_b, vc_b


def gap_jump_variance(observed: npt.ArrayLike, v_sd_mps: float, min_frames: int = 3) -> FloatArray:
    """(B, T) extra velocity variance (m²/s² per axis, the ``v_jump_var`` of
    :func:`tasks.velocity.kalman.rts_smooth`) that lets the velocity change by ``v_sd_mps``
    (1 σ) across every run of ≥ ``min_frames`` unobserved steps of ``observed`` (B, T): the
    variance is spread evenly over the gap's steps, from the first missing frame up to and
    including the next observed one. Shorter gaps and trailing unobserved padding get none."""
    obs = np.asarray(observed, dtype=bool)
    out = np.zeros(obs.shape)
    for b in range(obs.shape[0]):
        idx = np.flatnonzero(obs[b])
        if len(idx) < 2:
            continue
        gaps = np.diff(idx) - 1
        for i in np.flatnonzero(gaps >= min_frames):
            a, c = idx[i] + 1, idx[i + 1]  # steps into frames a..c
            out[b, a : c + 1] = v_sd_mps**2 / (c - a + 1)
    return out


def _huber_passes(
    z: FloatArray, R: FloatArray, obs: npt.NDArray[np.bool_], xs: FloatArray, Ps: FloatArray,
    fps: float, cfg: VelocityConfig, q_scale: FloatArray | None = None, q0: float | None = None,
    v_jump_var: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Iteratively reweighted smoothing: (B, T, 2) measurements z with covariances R (B, T, 2, 2)
    whose Mahalanobis residual ``r`` to the smoothed position exceeds ``huber_k`` get ``R · r /
    huber_k`` (the Huber weight ``k / r`` on the measurement's information)."""
    assert cfg.huber_k is not None
    k = float(cfg.huber_k)
    for _ in range(cfg.huber_iter):
        e = z - xs[..., :2]
        Rinv = np.linalg.inv(R)
        r = np.sqrt(np.maximum(np.einsum("bti,btij,btj->bt", e, Rinv, e), 0.0))
        scale = np.where(obs & (r > k), r / k, 1.0)
        xs, Ps = rts_smooth(z, R * scale[..., None, None], obs, 1.0 / fps, model=cfg.model,
                            q=cfg.q_value if q0 is None else q0, q_scale=q_scale, v_jump_var=v_jump_var)
    return xs, Ps


def estimate_track(
    frames: npt.ArrayLike,
    xy_m: npt.ArrayLike,
    fps: float,
    config: VelocityConfig | None = None,
    cov_m2: npt.ArrayLike | None = None,
    track_id: Any = 0,
    short: str = "raise",
) -> TrackVelocity:
    """One track: frames (T,), positions (T, 2) m, optional covariances (T, 2, 2) m².

    NaN positions raise unless they fall inside a gap short enough to bridge; a segment
    shorter than the estimator needs raises :class:`TrackTooShortError` (``short='raise'``).
    """
    return estimate_tracks([(frames, xy_m, cov_m2)], fps, config, [track_id], short=short)[0]


def _cut_by_border(boxes: FloatArray, image_wh: tuple[int, int], border_px: float) -> npt.NDArray[np.bool_]:
    """(N,) whether each box (N, 4) touches the left, right or bottom image edge."""
    w, h = float(image_wh[0]), float(image_wh[1])
    return np.asarray((boxes[:, 0] <= border_px) | (boxes[:, 2] >= w - border_px) | (boxes[:, 3] >= h - border_px))


def _box_sigma_px(
    g: pd.DataFrame, det_rows: npt.NDArray[np.bool_], sigma_px: float, floor_px: float, rel_h: float,
    interp_factor: float,
) -> FloatArray:
    """(N, 2) per-row foot-point σ (px) for ``pixel_noise='box'``: ``max(floor_px, rel_h · h)``
    on the detector-contact rows ``det_rows`` (× ``interp_factor`` where the tracker filled the
    row in), ``sigma_px`` elsewhere."""
    h = (g["y2"] - g["y1"]).to_numpy(dtype=float)
    sig = np.where(det_rows, np.maximum(floor_px, rel_h * np.nan_to_num(h, nan=0.0)), sigma_px)
    if "interpolated" in g.columns:
        filled = g["interpolated"].fillna(False).to_numpy(dtype=bool)
        sig = np.where(det_rows & filled, sig * interp_factor, sig)
    return np.repeat(sig[:, None], 2, axis=1)


def _check_columns(df: pd.DataFrame, cols: Sequence[str], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise VelocityError(f"{what}: missing column(s) {missing}; got {list(df.columns)}")


def estimate_velocities(
    tracks: pd.DataFrame,
    fps: float,
    method: str = "kalman",
    *,
    H: npt.ArrayLike | None = None,
    reproj_rmse_m: npt.ArrayLike | None = None,
    sigma_px: float = 2.0,
    foot_point: str | None = None,
    image_wh: tuple[int, int] | None = None,
    border_px: float = 2.0,
    short_tracks: str = "nan",
    nan_positions: str = "gap",
    pixel_noise: str | None = None,
    sigma_floor_px: float | None = None,
    sigma_rel_h: float = 0.03,
    sigma_interp_factor: float = 2.0,
    skip_interpolated: bool = False,
    occlusion_sigma_gain: float | str | None = "auto",
    **params: Any,
) -> pd.DataFrame:
    """Velocities for every track of a tracks table (docs/CONTRACTS.md §4 → §5).

    Args:
        tracks: columns frame, track_id, x_m, y_m (+ x1, y1, x2, y2 when ``H`` is given, or
            foot_u_px, foot_v_px for ``foot_point='tracker'``).
        fps: frames per second.
        method: ``window`` (published), ``savgol``, ``butter``, ``kalman``.
        H: (F, 3, 3) image→rink homographies indexed by frame (NaN where missing). With it,
            positions are re-projected from the chosen foot point and the uncertainty comes
            from ``sigma_px`` through the local Jacobian plus ``reproj_rmse_m`` (F,). Without
            it, x_m / y_m are used as given and the noise is estimated from each track.
        foot_point: None (default: ``contact`` with ``H`` — the detector's ground-contact
            point where the tracks carry one, ``centre_height`` elsewhere —, else the table's
            x_m / y_m),
            ``bottom_centre`` (published), ``robust`` (stride-compensated),
            ``head_anchored`` (box top + the track's box height, averaged with the bottom;
            :func:`tasks.velocity.positions.head_anchored_foot_points`), ``tracker`` (the
            table's foot_u_px / foot_v_px) or ``contact`` (the table's foot point on rows
            whose ``foot_source`` is ``detector`` — the detector's ground-contact estimate —
            and ``centre_height`` on the others).
        pixel_noise: None (default: ``box`` when the foot points include the detector's
            ground-contact rows — see :data:`CONTACT_DEFAULTS` —, else ``fixed``),
            ``fixed`` — isotropic ``sigma_px`` for every foot point; ``track`` — per
            track, σ_u and σ_v (px) measured from the foot points' own second differences
            (:func:`pixel_noise_px`, at least ``sigma_floor_px``), so the measurement
            covariance ``J diag(σ_u², σ_v²) Jᵀ`` follows both the detector's jitter per axis
            and each frame's homography; ``box`` — per row, on rows whose foot point is the
            detector's ground-contact estimate (``foot_point='contact'``), σ = max(
            ``sigma_floor_px``, ``sigma_rel_h`` × box height) px, × ``sigma_interp_factor`` on
            rows the tracker interpolated (the contact head's error grows with the box:
            ≈ 0.02 h px median-equivalent σ on the oracle's game clips, twice that on filled
            rows); other rows keep ``sigma_px``. ``sigma_floor_px`` None: 0.5 px for
            ``track``, :data:`CONTACT_DEFAULTS`' 2 px for ``box``.
        occlusion_sigma_gain: ``auto`` (the default since 0.10.0: 2.0 with the Kalman method,
            otherwise off), None (off; 0.9.0) or ``g``: with ``H`` and boxes, each
            row's foot-point σ (px) is multiplied by ``1 + g · c``, ``c`` the largest fraction
            of the box's lower half covered by another track's box in front of it on the same
            frame (:func:`tasks.velocity.contacts.front_cover`; round 14, an occlusion proxy:
            the contact point of a partly hidden player is the noisy one).
        skip_interpolated: treat rows the tracker filled in (``interpolated`` true) as missing
            frames (the smoother bridges them) rather than as measurements.
        image_wh: (width, height) px; with it, boxes cut by the left, right or bottom image
            edge (within ``border_px``) give no foot point (treated as missing frames): the
            skates are outside the picture, so the box bottom is not the contact point.
        short_tracks: ``nan`` (rows kept with NaN velocity, band ``unknown``) or ``raise``.
        nan_positions: ``gap`` (NaN rows are missing frames) or ``raise``.
        **params: :class:`VelocityConfig` fields (window_frames, polyorder, cutoff_hz, order,
            model, q, max_gap_frames, huber_k, split_jump_m). With ``H`` (positions from the
            detector's boxes) ``split_jump_m`` defaults to :data:`DEFAULT_SPLIT_JUMP_M`: a
            track is split where it jumps further than skating allows (an identity switch).
            Where the foot points include the detector's ground-contact rows (``contact``
            with a ``foot_source == 'detector'`` row), ``q`` and ``huber_k`` default to
            :data:`CONTACT_DEFAULTS` (round 7, docs/benchmarks/velocity.md); other tables keep
            the model's q and no Huber pass.

    Returns:
        DataFrame with :data:`VELOCITY_COLUMNS` (``segment`` extends the contract), one row
        per input row, sorted by track_id, frame.
    """
    if H is not None:
        params.setdefault("split_jump_m", DEFAULT_SPLIT_JUMP_M)
    foot_point = foot_point or ("contact" if H is not None else "bottom_centre")
    contact_rows = (H is not None and foot_point == "contact" and "foot_source" in tracks.columns
                    and bool((tracks["foot_source"] == "detector").any()))
    if contact_rows and method == "kalman":
        for k in ("q", "huber_k"):
            params.setdefault(k, CONTACT_DEFAULTS[k])
    if pixel_noise is None:
        pixel_noise = "box" if contact_rows else "fixed"
    if sigma_floor_px is None:
        sigma_floor_px = float(CONTACT_DEFAULTS["sigma_floor_px"]) if pixel_noise == "box" else 0.5
    cfg = VelocityConfig(method=method, **params)
    if short_tracks not in ("nan", "raise"):
        raise InvalidArgumentError("short_tracks", short_tracks, "nan, raise")
    if nan_positions not in ("gap", "raise"):
        raise InvalidArgumentError("nan_positions", nan_positions, "gap, raise")
    _check_columns(tracks, TRACK_COLUMNS, "estimate_velocities tracks")
    df = tracks.sort_values(["track_id", "frame"], kind="stable").reset_index(drop=True)
    dup = df.duplicated(["track_id", "frame"])
    if dup.any():
        r = df.loc[dup].iloc[0]
        raise VelocityError(f"tracks: duplicate row for track {r['track_id']} at frame {int(r['frame'])}")
    frames_all = df["frame"].to_numpy()
    if len(df) and (not np.isfinite(frames_all.astype(float)).all() or (frames_all < 0).any()):
        raise NonFinitePositionError("tracks: frame column must hold non-negative integers")
    frames_all = frames_all.astype(np.int64)
    Hs: FloatArray | None = None
    if H is not None:
        Hs = np.asarray(H, dtype=float).reshape(-1, 3, 3)
        if len(df) and frames_all.max() >= len(Hs):
            raise VelocityError(
                f"H has {len(Hs)} frames but tracks reach frame {int(frames_all.max())}"
            )
    elif foot_point != "bottom_centre":
        raise InvalidArgumentError("foot_point", foot_point, "bottom_centre when H is not given")
    if pixel_noise not in ("fixed", "track", "box"):
        raise InvalidArgumentError("pixel_noise", pixel_noise, "fixed, track, box")
    if not sigma_rel_h > 0:
        raise InvalidArgumentError("sigma_rel_h", sigma_rel_h, "> 0")
    if not sigma_interp_factor > 0:
        raise InvalidArgumentError("sigma_interp_factor", sigma_interp_factor, "> 0")
    rmse = None if reproj_rmse_m is None else np.asarray(reproj_rmse_m, dtype=float).reshape(-1)
    if rmse is not None and Hs is not None and len(rmse) != len(Hs):
        raise VelocityError(f"reproj_rmse_m has {len(rmse)} frames, H has {len(Hs)}")

    inputs: list[tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike | None]] = []
    ids: list[Any] = []
    if occlusion_sigma_gain == "auto":
        # the 0.10.0 default (docs/benchmarks/velocity.md "Round 14", lead)
        occlusion_sigma_gain = 2.0 if cfg.method == "kalman" else None
    if isinstance(occlusion_sigma_gain, str):
        raise InvalidArgumentError("occlusion_sigma_gain", occlusion_sigma_gain, "auto, None or a number ≥ 0")
    if occlusion_sigma_gain is not None and not occlusion_sigma_gain >= 0:
        raise InvalidArgumentError("occlusion_sigma_gain", occlusion_sigma_gain, "None or ≥ 0")
    cover_all: FloatArray | None = None
    if occlusion_sigma_gain is not None and Hs is not None and all(c in df.columns for c in ("x1", "y1", "x2", "y2")):
        from tasks.velocity.contacts import front_cover

        cover_all = front_cover(frames_all, df["track_id"].to_numpy(), df[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float))
    groups = list(df.groupby("track_id", sort=False).indices.items())
    for tid, idx in groups:
        g = df.iloc[idx]
        fr = frames_all[idx]
        det_rows = np.zeros(len(g), dtype=bool)
        if Hs is not None:
            if foot_point == "tracker":
                _check_columns(g, ("foot_u_px", "foot_v_px"), "tracks (foot_point='tracker')")
                uv = g[["foot_u_px", "foot_v_px"]].to_numpy(dtype=float)
            else:
                box_point = "centre_height" if foot_point == "contact" else foot_point
                _check_columns(g, ("x1", "y1", "x2", "y2"), f"tracks (foot_point='{foot_point}')")
                boxes = g[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float)
                ok = np.isfinite(boxes).all(axis=1)
                if skip_interpolated and "interpolated" in g.columns:
                    ok &= ~g["interpolated"].fillna(False).to_numpy(dtype=bool)
                uv = np.full((len(g), 2), np.nan)
                if box_point in _HISTORY_FOOT_POINTS and ok.any():
                    # the box-height history runs over every finite box, cut ones included
                    uv[ok] = foot_points(boxes[ok], box_point)
                if image_wh is not None:
                    ok &= ~_cut_by_border(boxes, image_wh, border_px)
                if box_point in _HISTORY_FOOT_POINTS:
                    uv[~ok] = np.nan
                elif ok.any():
                    uv[ok] = foot_points(boxes[ok], box_point)
                if foot_point == "contact" and "foot_source" in g.columns:
                    # the detector's ground-contact point where it gave one (same row mask)
                    _check_columns(g, ("foot_u_px", "foot_v_px"), "tracks (foot_point='contact')")
                    det_uv = g[["foot_u_px", "foot_v_px"]].to_numpy(dtype=float)
                    use = ok & (g["foot_source"].to_numpy() == "detector") & np.isfinite(det_uv).all(axis=1)
                    uv[use] = det_uv[use]
                    det_rows = use
            Hf = Hs[fr]
            xy = project_points(Hf, uv)
            J = homography_jacobian(Hf, uv)
            sig: float | FloatArray = sigma_px
            if pixel_noise == "track":
                sig = pixel_noise_px(fr, uv, floor_px=sigma_floor_px, default_px=sigma_px)
            elif pixel_noise == "box" and det_rows.any():
                sig = _box_sigma_px(g, det_rows, sigma_px, sigma_floor_px, sigma_rel_h, sigma_interp_factor)
            if cover_all is not None and occlusion_sigma_gain is not None:
                factor = 1.0 + float(occlusion_sigma_gain) * cover_all[idx]
                sig = np.broadcast_to(np.asarray(sig, dtype=float), (len(g), 2)) * factor[:, None]
            cov: npt.ArrayLike | None = position_covariance(J, sig, None if rmse is None else rmse[fr])
        else:
            xy = g[["x_m", "y_m"]].to_numpy(dtype=float)
            if image_wh is not None and all(c in g.columns for c in ("x1", "y1", "x2", "y2")):
                cut = _cut_by_border(g[["x1", "y1", "x2", "y2"]].to_numpy(dtype=float), image_wh, border_px)
                xy = np.where(cut[:, None], np.nan, xy)
            cov = None
        if nan_positions == "raise" and not np.isfinite(xy).all():
            bad = fr[~np.isfinite(xy).all(axis=1)][:5].tolist()
            raise NonFinitePositionError(f"track {tid}: NaN/inf positions at frames {bad}")
        inputs.append((fr, xy, cov))
        ids.append(tid)
    short_mode = "raise" if short_tracks == "raise" else "nan"
    est = estimate_tracks(inputs, fps, cfg, ids, short=short_mode)
    if cfg.contact_v_sd_mps is not None and len(ids):
        # round 14: contacts found from the first pass's positions and velocities, then a
        # second pass with a velocity-jump variance at each contact (tasks.velocity.contacts)
        from tasks.velocity.contacts import contact_events, contact_jump_variance

        team_of: dict[Any, str] = {}
        if "team" in df.columns:
            for tid, idx in groups:
                tm = df["team"].iloc[idx].astype(str).mode()
                team_of[tid] = str(tm.iloc[0]) if len(tm) else "none"
        first = pd.DataFrame({
            "frame": np.concatenate([tv.frames for tv in est]),
            "track_id": np.concatenate([np.full(len(tv.frames), k) for k, tv in enumerate(est)]),
            "x_m": np.concatenate([tv.xy_m[:, 0] for tv in est]),
            "y_m": np.concatenate([tv.xy_m[:, 1] for tv in est]),
            "vx_mps": np.concatenate([tv.v_mps[:, 0] for tv in est]),
            "vy_mps": np.concatenate([tv.v_mps[:, 1] for tv in est]),
        })
        first["team"] = [team_of.get(ids[k], "none") for k in first["track_id"].to_numpy()]
        events = contact_events(first, dist_m=cfg.contact_dist_m, closing_mps=cfg.contact_closing_mps,
                                teams=cfg.contact_teams, boards_m=cfg.contact_boards_m)
        if len(events):
            jv = contact_jump_variance([tv.frames for tv in est], list(range(len(est))), events,
                                       float(cfg.contact_v_sd_mps), cfg.contact_spread)
            est = estimate_tracks(inputs, fps, cfg, ids, short=short_mode, v_jump_var=jv)
    parts = []
    win = cfg.window_for(fps)
    for tid, tv in zip(ids, est, strict=True):
        speed, ci = speed_and_ci(tv.v_mps, tv.v_cov)
        parts.append(
            pd.DataFrame(
                {
                    "frame": tv.frames,
                    "track_id": np.full(len(tv.frames), tid),
                    "x_m": tv.xy_m[:, 0],
                    "y_m": tv.xy_m[:, 1],
                    "vx_mps": tv.v_mps[:, 0],
                    "vy_mps": tv.v_mps[:, 1],
                    "speed_mps": speed,
                    "speed_ci95_mps": ci,
                }
            )
        )
        parts[-1]["segment"] = tv.segment
    if parts:
        out = pd.concat(parts, ignore_index=True)
    else:
        out = pd.DataFrame({c: pd.Series(dtype=float) for c in VELOCITY_COLUMNS if c not in ("method", "band")})
    out["method"] = method
    out["window_frames"] = np.int64(win)
    out["band"] = bands_of(out["speed_mps"].to_numpy(dtype=float)).astype(str)
    if len(df):
        out["track_id"] = out["track_id"].astype(df["track_id"].dtype)
    return out[list(VELOCITY_COLUMNS)]
