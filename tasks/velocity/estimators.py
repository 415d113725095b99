"""Velocity estimators for one gap-free, regularly sampled position sequence.

Each estimator maps positions (T, 2) in metres at ``fps`` to smoothed positions (T, 2),
velocities (T, 2) in m/s and velocity covariances (T, 2, 2) from per-frame position
covariances (T, 2, 2). The linear estimators' covariances are exact propagations through
their linear operator (independent frames assumed): ``Cov v_i = Σ_j M_ij² C_j``.

* ``window``  — published: forward difference over N frames, ``(p[t+N] − p[t]) / (N/fps)``;
  the last N frames of a segment have no estimate (NaN).
* ``savgol``  — Savitzky–Golay derivative (``scipy.signal.savgol_filter``, ``deriv=1``).
* ``butter``  — zero-phase Butterworth low-pass (``butter`` + ``filtfilt``) then central
  differences (``numpy.gradient``).
* ``kalman``  — constant-velocity/acceleration Kalman + RTS smoother (:mod:`.kalman`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.signal import butter, filtfilt, savgol_filter

from tasks.velocity.errors import VelocityArgumentError as InvalidArgumentError
from tasks.velocity.kalman import rts_smooth

FloatArray = npt.NDArray[np.float64]
METHODS: tuple[str, ...] = ("window", "savgol", "butter", "kalman")


@dataclass(frozen=True)
class VelocityConfig:
    """Estimator choice and parameters.

    Attributes:
        method: one of :data:`METHODS`.
        window_frames: window method N (default 10); Savitzky–Golay window length (odd;
            default the odd number nearest 0.7 s). Ignored by ``butter`` and ``kalman``.
        polyorder: Savitzky–Golay polynomial order.
        cutoff_hz, order: Butterworth low-pass.
        model: Kalman motion model ``cv`` (constant velocity, default) or ``ca`` (constant
            acceleration); ``q`` its process-noise spectral density (m²/s³ for cv, default 0.3;
            m²/s⁵ for ca, default 10) — tuned from pixels on the oracle's tuning clips (study3
            seed 2, game seed 9107; docs/benchmarks/velocity.md). On tracks carrying the
            detector's contact points :func:`tasks.velocity.estimate_velocities` uses
            ``tasks.velocity.core.CONTACT_DEFAULTS`` instead (q 0.6 with a Huber pass, round 7).
        max_gap_frames: missing frames bridged inside a segment (interpolated for the linear
            filters, predicted by the Kalman filter); a longer gap splits the track.
        calibrate_noise: inflate given position covariances to the track's measured scatter
            (robust second differences) where that is larger (see ``core._calibrate``).
        huber_k: Kalman only: None (plain smoother) or the Huber threshold in standard
            deviations (default None: measured neutral once tracks are split at jumps); measurements whose normalised residual ``r`` exceeds it get their
            covariance scaled by ``r / huber_k`` and the segment is smoothed again
            (``huber_iter`` passes) — robust to occlusion and mis-detection outliers.
        split_jump_m: None, or split a track where one step between consecutive measured
            frames exceeds this many metres plus 12 m/s × the step's time (a tracking identity
            switch): each side is smoothed on its own instead of across the jump.
        process_dof: Kalman only: None (Gaussian process noise) or the degrees of freedom of
            a Student-t process noise, fitted by EM (``process_iter`` iterations;
            :func:`tasks.velocity.kalman.student_t_smooth`): the smoother follows abrupt
            velocity changes (hits, stops) without letting the jitter through elsewhere.
        q_grid: Kalman only: None (``q`` for every track) or candidate process-noise
            densities; per segment the one with the highest innovation likelihood
            (:func:`tasks.velocity.kalman.log_likelihood`) is used — a steady skater gets a
            stiff smoother, a turning one a looser one.
        step_window: Kalman only: None (off) or the half-window (frames) of the velocity-step
            detector (:func:`tasks.velocity.kalman.velocity_steps`): where straight-line fits
            just before and just after a frame differ in speed by ≥ ``step_min_mps`` (and by
            ≥ ``step_min_z`` standard errors), the smoother gets ``step_gain · |Δv|²`` extra
            velocity variance on that one step, so a hit or a stop stays a step instead of
            being spread over a second on both sides.
        gap_v_sd_mps: Kalman only: None (off) or the velocity change (m/s, per axis, 1 σ)
            allowed across every bridged gap of ≥ ``gap_min_frames`` missing frames, as extra
            velocity variance spread over the gap's steps: players drop out of the detections
            exactly where their velocity jumps (hits, pile-ups), so the smoother should not
            tie the velocity before a gap to the velocity after it.
        end_model: Kalman only: ``auto`` (the default since 0.9.0: ``ca`` with ``end_q`` 100
            and ``end_at`` ``clip`` for the Kalman method, off for the others), None (off, the
            0.8.0 behaviour) or the motion model (``ca`` or ``cv``) of a second smoother whose velocity is blended into the rows near each segment's
            start and end (round 13, issue 6; docs/benchmarks/velocity.md "Round 13"). The
            constant-velocity smoother is a cubic smoothing spline with natural end conditions:
            its velocity is flat at a segment end, so a skater who speeds up or slows down there
            gets the interior's speed (the lag bias of a one-sided smoother). A ``ca`` smoother's
            acceleration is flat there instead, so its velocity follows a linear trend to the
            end. The weight of the second smoother is ``1 − d / end_frames`` at ``d`` frames
            from the nearer segment end (0 from ``end_frames`` on); the velocity covariance is
            the two-model mixture's (both smoothers' covariances plus their disagreement), never
            below the main smoother's, so an end row's interval does not narrow. ``end_q`` is
            its process-noise
            density (None: the model's default, 10 for ``ca``); the Huber pass, velocity steps
            and gap jumps apply to it as to the main smoother. ``end_at``: ``all`` (every
            segment end) or ``clip`` (only ends on the first or last frame of the input's frame
            span — where the recording, not the track, stops; with one track, its own span):
            at a track's own break (a tracker gap, a jump split, an image-border cut) the last
            boxes are often the bad ones, and the more flexible end smoother follows them.
        contact_v_sd_mps: Kalman only, through :func:`tasks.velocity.estimate_velocities`:
            ``auto`` (the default since 0.10.0: 2.0 for the Kalman smoother without
            ``process_dof``, otherwise off), None (off; 0.9.0) or the velocity change (m/s, per
            axis, 1 σ) the smoother
            is allowed at each *contact* found from the tracks themselves (round 14, issue 6;
            :mod:`tasks.velocity.contacts`): a first smoothing pass gives every track's
            positions and velocities; where two tracks come within ``contact_dist_m`` of each
            other while closing at ≥ ``contact_closing_mps`` (``contact_teams``: ``any`` pair or
            only ``opposite`` teams), or, with ``contact_boards_m``, a track comes that close to
            the boards while moving towards them, the steps into the frames ``± contact_spread``
            around the contact's first frame get ``contact_v_sd_mps²`` of extra velocity
            variance (shared evenly), and the tracks are smoothed again. A collision is then a
            velocity step at the contact instead of a change blurred over a second. The
            defaults (``contact_closing_mps`` 2.0, ``contact_teams`` ``opposite``) are the
            round-14 candidate, adopted after two fresh sets (10501–10506, 10601–10606).
    """

    method: str = "kalman"
    window_frames: int | None = None
    polyorder: int = 2
    cutoff_hz: float = 1.5
    order: int = 2
    model: str = "cv"
    q: float | None = None
    max_gap_frames: int = 30
    calibrate_noise: bool = True
    huber_k: float | None = None
    huber_iter: int = 2
    split_jump_m: float | None = None
    process_dof: float | None = None
    process_iter: int = 3
    q_grid: tuple[float, ...] | None = None
    step_window: int | None = None
    step_min_mps: float = 2.0
    step_min_z: float = 5.0
    step_gain: float = 1.0
    gap_v_sd_mps: float | None = None
    gap_min_frames: int = 3
    end_model: str | None = "auto"
    end_q: float | None = None
    end_frames: int = 20
    end_at: str = "clip"
    contact_v_sd_mps: float | str | None = "auto"
    contact_dist_m: float = 1.0
    contact_closing_mps: float = 2.0
    contact_spread: int = 2
    contact_teams: str = "opposite"
    contact_boards_m: float | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InvalidArgumentError("velocity method", self.method, ", ".join(METHODS))
        if self.window_frames is not None and (
            not isinstance(self.window_frames, int | np.integer) or self.window_frames < 1
        ):
            raise InvalidArgumentError("window_frames", self.window_frames, "an integer ≥ 1")
        if (
            self.method == "savgol"
            and self.window_frames is not None
            and (self.window_frames % 2 == 0 or self.window_frames <= self.polyorder)
        ):
            raise InvalidArgumentError(
                "window_frames", self.window_frames,
                f"an odd integer > polyorder ({self.polyorder}) for savgol",
            )
        if not 1 <= self.polyorder <= 5:
            raise InvalidArgumentError("polyorder", self.polyorder, "1..5")
        if not self.cutoff_hz > 0:
            raise InvalidArgumentError("cutoff_hz", self.cutoff_hz, "> 0")
        if not 1 <= self.order <= 8:
            raise InvalidArgumentError("order", self.order, "1..8")
        if self.model not in ("cv", "ca"):
            raise InvalidArgumentError("kalman model", self.model, "cv, ca")
        if self.q is not None and not self.q > 0:
            raise InvalidArgumentError("q", self.q, "> 0")
        if self.max_gap_frames < 0:
            raise InvalidArgumentError("max_gap_frames", self.max_gap_frames, "≥ 0")
        if self.huber_k is not None and not self.huber_k > 0:
            raise InvalidArgumentError("huber_k", self.huber_k, "None or > 0")
        if self.split_jump_m is not None and not self.split_jump_m > 0:
            raise InvalidArgumentError("split_jump_m", self.split_jump_m, "None or > 0")
        if self.process_dof is not None and not self.process_dof > 0:
            raise InvalidArgumentError("process_dof", self.process_dof, "None or > 0")
        if self.q_grid is not None and (len(self.q_grid) == 0 or not all(float(g) > 0 for g in self.q_grid)):
            raise InvalidArgumentError("q_grid", self.q_grid, "None or a non-empty tuple of densities > 0")
        if not 0 <= self.process_iter <= 20:
            raise InvalidArgumentError("process_iter", self.process_iter, "0..20")
        if self.step_window is not None and not (isinstance(self.step_window, int | np.integer) and self.step_window >= 3):
            raise InvalidArgumentError("step_window", self.step_window, "None or an integer ≥ 3")
        if not self.step_min_mps > 0 or not self.step_min_z >= 0 or not self.step_gain > 0:
            raise InvalidArgumentError("step_min_mps / step_min_z / step_gain",
                                       (self.step_min_mps, self.step_min_z, self.step_gain), "> 0 / ≥ 0 / > 0")
        if self.gap_v_sd_mps is not None and not self.gap_v_sd_mps > 0:
            raise InvalidArgumentError("gap_v_sd_mps", self.gap_v_sd_mps, "None or > 0")
        if self.gap_min_frames < 1:
            raise InvalidArgumentError("gap_min_frames", self.gap_min_frames, "≥ 1")
        if not 1 <= self.huber_iter <= 10:
            raise InvalidArgumentError("huber_iter", self.huber_iter, "1..10")
        if self.end_model == "auto":
            # the 0.9.0 default (docs/benchmarks/velocity.md "Round 13", lead): the Kalman
            # smoother's velocity follows a trend at the recording's first and last frames
            kalman = self.method == "kalman"
            object.__setattr__(self, "end_model", "ca" if kalman else None)
            if kalman and self.end_q is None:
                object.__setattr__(self, "end_q", 100.0)
        if self.end_model is not None and self.end_model not in ("cv", "ca"):
            raise InvalidArgumentError("end_model", self.end_model, "auto, None, cv, ca")
        if self.end_model is not None and self.method != "kalman":
            raise InvalidArgumentError("end_model with method", (self.end_model, self.method), "method kalman")
        if self.end_q is not None and not self.end_q > 0:
            raise InvalidArgumentError("end_q", self.end_q, "None or > 0")
        if not (isinstance(self.end_frames, int | np.integer) and self.end_frames >= 1):
            raise InvalidArgumentError("end_frames", self.end_frames, "an integer ≥ 1")
        if self.end_at not in ("all", "clip"):
            raise InvalidArgumentError("end_at", self.end_at, "all, clip")
        if self.contact_v_sd_mps == "auto":
            # the 0.10.0 default (docs/benchmarks/velocity.md "Round 14", lead): contact-aware
            # smoothing with the Kalman smoother (not the Student-t one), off for other methods
            object.__setattr__(self, "contact_v_sd_mps",
                               2.0 if self.method == "kalman" and self.process_dof is None else None)
        if isinstance(self.contact_v_sd_mps, str):
            raise InvalidArgumentError("contact_v_sd_mps", self.contact_v_sd_mps, "auto, None or a number > 0")
        if self.contact_v_sd_mps is not None and not self.contact_v_sd_mps > 0:
            raise InvalidArgumentError("contact_v_sd_mps", self.contact_v_sd_mps, "None or > 0")
        if self.contact_v_sd_mps is not None and self.method != "kalman":
            raise InvalidArgumentError("contact_v_sd_mps with method", self.method, "method kalman")
        if self.contact_v_sd_mps is not None and self.process_dof is not None:
            # the Student-t smoother takes no velocity-jump variances
            raise InvalidArgumentError("contact_v_sd_mps with process_dof", (self.contact_v_sd_mps, self.process_dof),
                                       "one of them")
        if not self.contact_dist_m > 0 or not self.contact_closing_mps >= 0:
            raise InvalidArgumentError("contact_dist_m / contact_closing_mps",
                                       (self.contact_dist_m, self.contact_closing_mps), "> 0 / ≥ 0")
        if not (isinstance(self.contact_spread, int | np.integer) and self.contact_spread >= 0):
            raise InvalidArgumentError("contact_spread", self.contact_spread, "an integer ≥ 0")
        if self.contact_teams not in ("any", "opposite"):
            raise InvalidArgumentError("contact_teams", self.contact_teams, "any, opposite")
        if self.contact_boards_m is not None and not self.contact_boards_m > 0:
            raise InvalidArgumentError("contact_boards_m", self.contact_boards_m, "None or > 0")

    @property
    def end_q_value(self) -> float:
        """The end smoother's process-noise density (its model's default when ``end_q`` is None)."""
        if self.end_q is not None:
            return float(self.end_q)
        return 10.0 if self.end_model == "ca" else 0.3

    @property
    def q_value(self) -> float:
        """The process-noise density in use (the model's default when ``q`` is None)."""
        if self.q is not None:
            return float(self.q)
        return 10.0 if self.model == "ca" else 0.3

    def window_for(self, fps: float) -> int:
        """The window length in frames this config uses at ``fps`` (0 for the Kalman smoother,
        whose support is the whole segment; ``round(fps / cutoff_hz)`` for Butterworth)."""
        if self.method == "window":
            return int(self.window_frames or 10)
        if self.method == "savgol":
            if self.window_frames is not None:
                return int(self.window_frames)
            w = round(0.7 * fps) | 1
            return max(w, self.polyorder + 2 | 1)
        if self.method == "butter":
            return round(fps / self.cutoff_hz)
        return 0

    def min_frames(self, fps: float) -> int:
        """Fewest frames a segment needs for this estimator."""
        if self.method == "window":
            return self.window_for(fps) + 1
        if self.method == "savgol":
            return self.window_for(fps)
        if self.method == "butter":
            return 3 * (self.order + 1) + 1
        return 2


def _operator_cov(apply: Callable[[FloatArray], FloatArray], cov: FloatArray, block: int = 401) -> FloatArray:
    """Σ_j M_ij² C_j for the linear operator ``apply`` (acting along axis 0) on length T.

    Exact for T ≤ ``block``; beyond, edge rows come from the operator on a ``block``-long
    sequence and interior rows from its central row as a convolution kernel.
    """
    T = len(cov)
    flat = cov.reshape(T, 4)
    L = min(T, block)
    M = apply(np.eye(L))  # (L, L): row i = output i's weights
    M2 = M**2
    if T == L:
        return (M2 @ flat).reshape(T, 2, 2)
    out = np.empty((T, 4))
    h = L // 2
    out[:h] = M2[:h] @ flat[:L]
    out[T - (L - h) :] = M2[h:] @ flat[T - L :]
    kernel = M2[h]  # weights of output h over inputs 0..L-1
    for c in range(4):
        # interior output i uses inputs i-h .. i-h+L-1
        out[h : T - L + h, c] = np.correlate(flat[:, c], kernel, mode="valid")[: T - L]
    return out.reshape(T, 2, 2)


def window_method(xy: FloatArray, cov: FloatArray, fps: float, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Published forward-window estimate; rows without ``t + n`` inside the segment are NaN."""
    T = len(xy)
    v = np.full((T, 2), np.nan)
    vc = np.full((T, 2, 2), np.nan)
    if n < T:
        scale = fps / n
        v[: T - n] = (xy[n:] - xy[: T - n]) * scale
        vc[: T - n] = (cov[n:] + cov[: T - n]) * scale**2
    return xy.copy(), v, vc


def savgol_method(
    xy: FloatArray, cov: FloatArray, fps: float, window: int, polyorder: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Savitzky–Golay smoothing (deriv 0) and derivative (deriv 1) with mode ``interp``."""
    dt = 1.0 / fps
    pos = savgol_filter(xy, window, polyorder, deriv=0, axis=0, mode="interp")
    v = savgol_filter(xy, window, polyorder, deriv=1, delta=dt, axis=0, mode="interp")

    def op(eye: FloatArray) -> FloatArray:
        w = min(window, len(eye))
        w = w if w % 2 else w - 1
        return np.asarray(savgol_filter(eye, w, min(polyorder, w - 1), deriv=1, delta=dt, axis=0, mode="interp"))

    return pos, v, _operator_cov(op, cov, block=max(401, 4 * window + 1))


def butter_method(
    xy: FloatArray, cov: FloatArray, fps: float, cutoff_hz: float, order: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Zero-phase Butterworth low-pass then central differences."""
    wn = min(cutoff_hz / (fps / 2.0), 0.99)
    b, a = butter(order, wn)
    dt = 1.0 / fps

    def smooth(x: FloatArray) -> FloatArray:
        # long odd-extension padding so the filter's transient settles (a ramp stays a ramp)
        padlen = min(max(3 * max(len(a), len(b)), int(3 * fps / cutoff_hz)), len(x) - 1)
        return np.asarray(filtfilt(b, a, x, axis=0, padlen=padlen))

    pos = smooth(xy)
    v = np.gradient(pos, dt, axis=0)

    def op(eye: FloatArray) -> FloatArray:
        return np.asarray(np.gradient(smooth(eye), dt, axis=0))

    block = max(401, int(8 * fps / cutoff_hz) | 1)
    return pos, v, _operator_cov(op, cov, block=block)


def kalman_method(
    xy: FloatArray, cov: FloatArray, observed: npt.NDArray[np.bool_], fps: float, model: str, q: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Kalman + RTS on one segment (missing frames = prediction only)."""
    xs, Ps = rts_smooth(xy[None], cov[None], observed[None], 1.0 / fps, model=model, q=q)
    return xs[0, :, :2], xs[0, :, 2:4], Ps[0, :, 2:4, 2:4]
