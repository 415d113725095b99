"""Offline crossing resolver: undo identity swaps of two same-team tracks at a close encounter.

When two players of one team skate into each other, their boxes merge and the online tracker
(which predicts each track on through the contact at constant velocity) can hand each track the
other player's boxes; the class votes cannot tell them apart (same jersey class) and no rink jump
is seen (they are within a metre). Measured on the tuning clips (docs/benchmarks/tracking.md,
round 7), such same-team swaps happen at *collisions*: the players bounce off each other
instead of passing. Two bodies cannot pass through each other, so the side each player is on
relative to the other is kept through a contact, and a swap shows as the separation vector
(B − A) turning round.

For each pair of tracks with the same settled class (``light``/``dark``, at ``min_class_share``)
whose rink foot points come within ``close_m`` on a frame where both have a position (gaps of
≤ ``max_interp_gap`` frames of a track are bridged linearly for this test only: at a contact one
box often covers both players), the encounter is the run of such frames (runs ≤ ``join_gap``
frames apart join; encounters longer than ``max_close_frames`` are left alone: players skating
together). Around it, each track's rows in the ``window`` frames before ``c0 − margin`` and after
``c1 + margin`` are taken (≥ ``min_side_rows`` per side and track) and fitted by a
constant-velocity line each; the separation is evaluated from the fits at the edges next to the
encounter (``sep_in``, ``sep_out``). Two rules (``rule``):

* ``"contact"`` (bodies do not pass through each other): swap when ``cos(sep_in, sep_out) <
  −flip_cos``, both separations are ≥ ``min_sep_m`` and, unless ``cv_ok_m`` is 0, the
  *continue* hypothesis is not already explained by two straight lines (rms residual of the
  joined before + after rows of each track > ``cv_ok_m``: a clean pass).
* ``"cv"`` (players pass and keep their momentum): swap when the constant-velocity residual sum
  of squares of *swap* (A before + B after, B before + A after) is ≤ ``max_ratio`` · that of
  *continue* and smaller by ≥ ``min_gain_m2``.

A swap exchanges the two ids on every row after the frame of closest approach. Encounters are
resolved in frame order; a swap relabels the later encounters of its two tracks. Only rows with
rink positions take part (no homography: nothing is done).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.errors import InvalidArgumentError
from tasks.tracking.errors import TrackingInputError
from tasks.tracking.splitting import settled_class

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class CrossingConfig:
    """Crossing-resolver parameters (module docstring).

    Attributes:
        rule: ``"contact"`` (separation turned round), ``"cv"`` (straight-line fits) or
            ``"appearance"`` (side mean features).
        close_m: rink distance of two foot points that makes an encounter.
        max_interp_gap: track gaps up to this many frames are bridged to find encounters.
        join_gap: close runs at most this many frames apart are one encounter.
        max_close_frames: longer encounters are skipped (skating together).
        window: rows fitted on each side of an encounter (the nearest ones).
        reach: the side rows lie at most this many frames beyond the margin.
        margin: frames left out on each side of the encounter (merged boxes).
        min_side_rows: rows each track needs in each side window.
        flip_cos: contact rule: swap when cos(sep_in, sep_out) < −flip_cos.
        min_sep_m: contact rule: both separations must be at least this long.
        cv_ok_m: contact rule: no swap when the continue hypothesis' straight-line rms residual
            is ≤ this (0: no such check).
        max_ratio: cv rule: swap only when ``rss_swap ≤ max_ratio · rss_continue``.
        min_gain_m2: cv rule: and ``rss_continue − rss_swap ≥ min_gain_m2``.
        min_app_gain: appearance rule: swap when the summed cosine distance of the side mean
            features is lower by at least this for swap than for continue.
        min_class_share: share a track's class needs to be settled (both tracks must share one).
        same_class_only: False also resolves pairs of different or unsettled classes.
    """

    rule: str = "cv"
    close_m: float = 1.5
    max_interp_gap: int = 15
    join_gap: int = 3
    max_close_frames: int = 45
    window: int = 10
    reach: int = 10
    margin: int = 2
    min_side_rows: int = 5
    flip_cos: float = 0.0
    min_sep_m: float = 0.3
    cv_ok_m: float = 0.0
    max_ratio: float = 0.5
    min_gain_m2: float = 0.5
    min_app_gain: float = 0.05
    min_class_share: float = 0.8
    same_class_only: bool = True

    def __post_init__(self) -> None:
        if self.rule not in ("contact", "cv", "appearance"):
            raise InvalidArgumentError("rule", self.rule, "'contact', 'cv' or 'appearance'")
        if not (isinstance(self.flip_cos, int | float) and -1.0 <= self.flip_cos < 1.0):
            raise InvalidArgumentError("flip_cos", self.flip_cos, "a number in [-1, 1)")
        for name in ("min_sep_m", "cv_ok_m", "min_app_gain"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0")
        for name in ("close_m", "max_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidArgumentError(name, v, "a finite number > 0")
        if not (isinstance(self.min_gain_m2, int | float) and math.isfinite(self.min_gain_m2) and self.min_gain_m2 >= 0):
            raise InvalidArgumentError("min_gain_m2", self.min_gain_m2, "a finite number ≥ 0")
        for name in ("join_gap", "margin", "max_interp_gap"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise InvalidArgumentError(name, v, "an integer ≥ 0")
        for name in ("max_close_frames", "window", "min_side_rows", "reach"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidArgumentError(name, v, "an integer ≥ 1")
        if self.min_side_rows < 2:
            raise InvalidArgumentError("min_side_rows", self.min_side_rows, "an integer ≥ 2 (a line needs two rows)")
        if not (isinstance(self.min_class_share, int | float) and 0.5 < self.min_class_share <= 1.0):
            raise InvalidArgumentError("min_class_share", self.min_class_share, "a number in (0.5, 1]")


def _line_fit(t: FloatArray, xy: FloatArray) -> tuple[FloatArray, float, float]:
    """Least-squares constant-velocity line through xy(t): ((2, 2) [position at t0; velocity],
    t0, residual sum of squares in m²)."""
    t0 = float(t.mean())
    A = np.stack([np.ones_like(t), t - t0], axis=1)
    coef, *_ = np.linalg.lstsq(A, xy, rcond=None)
    r = xy - A @ coef
    return np.asarray(coef, float), t0, float((r * r).sum())


def _at(fit: tuple[FloatArray, float, float], t: float) -> FloatArray:
    coef, t0, _ = fit
    return np.asarray(coef[0] + coef[1] * (t - t0), float)


def _dense(tid: IntArray, fr: IntArray, xy: FloatArray, max_gap: int) -> tuple[IntArray, IntArray, FloatArray]:
    """Per track, its positions on every frame of its span, gaps ≤ ``max_gap`` frames (between
    rows with positions) bridged linearly; (track id, frame, xy) rows."""
    ok = np.isfinite(xy).all(axis=1)
    idx = np.flatnonzero(ok)
    order = idx[np.lexsort((fr[idx], tid[idx]))]
    out_t, out_f, out_xy = [], [], []
    for rows in np.split(order, np.flatnonzero(np.diff(tid[order])) + 1):
        if len(rows) == 0:
            continue
        f = fr[rows]
        out_t.append(tid[rows])
        out_f.append(f)
        out_xy.append(xy[rows])
        for k in np.flatnonzero((np.diff(f) > 1) & (np.diff(f) <= max_gap + 1)).tolist():
            miss = np.arange(f[k] + 1, f[k + 1])
            w = ((miss - f[k]) / (f[k + 1] - f[k]))[:, None]
            out_t.append(np.full(len(miss), tid[rows[0]]))
            out_f.append(miss)
            out_xy.append((1 - w) * xy[rows[k]] + w * xy[rows[k + 1]])
    if not out_t:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2))
    return (np.concatenate(out_t).astype(np.int64), np.concatenate(out_f).astype(np.int64),
            np.concatenate(out_xy).astype(float))


def _encounters(tid: IntArray, fr: IntArray, xy: FloatArray, settled: dict[int, str],
                config: CrossingConfig) -> list[tuple[int, int, int, int, int]]:
    """(first close frame, last close frame, frame of closest approach, a, b) per encounter."""
    dt, dfr, dxy = _dense(tid, fr, xy, config.max_interp_gap)
    if len(dt) == 0:
        return []
    order = np.argsort(dfr, kind="stable")
    _, first = np.unique(dfr[order], return_index=True)
    close: dict[tuple[int, int], list[tuple[int, float]]] = {}
    for rows in np.split(order, first[1:]):
        if len(rows) < 2:
            continue
        p = dxy[rows]
        d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        ii, jj = np.nonzero(np.triu(d < config.close_m, 1))
        for i, j in zip(ii.tolist(), jj.tolist(), strict=True):
            a, b = int(dt[rows[i]]), int(dt[rows[j]])
            if a == b:
                continue
            if config.same_class_only and (settled.get(a, "") == "" or settled.get(a) != settled.get(b)):
                continue
            close.setdefault((min(a, b), max(a, b)), []).append((int(dfr[rows[i]]), float(d[i, j])))
    out: list[tuple[int, int, int, int, int]] = []
    for (a, b), hits in close.items():
        hits.sort()
        run = [hits[0]]
        for h in [*hits[1:], (np.iinfo(np.int64).max, 0.0)]:
            if h[0] - run[-1][0] <= config.join_gap + 1:
                run.append(h)
                continue
            c0, c1 = run[0][0], run[-1][0]
            if c1 - c0 + 1 <= config.max_close_frames:
                out.append((c0, c1, min(run, key=lambda r: r[1])[0], a, b))
            run = [h]
    out.sort()
    return out


def encounter_scores(tid: IntArray, fr: IntArray, xy: FloatArray, finite: npt.NDArray[np.bool_], a: int, b: int,
                     c0: int, c1: int, fps: float, config: CrossingConfig, features: FloatArray | None = None,
                     ) -> tuple[float, float, float, float, float, float, float] | None:
    """The evidence at one encounter of tracks ``a`` and ``b`` (close on frames c0…c1):
    (rss_continue, rss_swap, cos(sep_in, sep_out), rms residual of continue, shorter
    separation, appearance distance of continue, of swap — NaN without features), or None when a track has < ``min_side_rows`` rows on a side. A side is the
    track's ``window`` rows nearest the encounter that lie ≥ ``margin`` frames outside it and at
    most ``reach`` frames from it."""
    t = fr.astype(float) / fps
    sides = []
    for tr in (a, b):
        m = (tid == tr) & finite
        before = np.flatnonzero(m & (fr < c0 - config.margin) & (fr >= c0 - config.margin - config.reach))
        after = np.flatnonzero(m & (fr > c1 + config.margin) & (fr <= c1 + config.margin + config.reach))
        before = before[np.argsort(fr[before])][-config.window:]
        after = after[np.argsort(fr[after])][: config.window]
        if len(before) < config.min_side_rows or len(after) < config.min_side_rows:
            return None
        sides.append((before, after))
    (ab, aa), (bb, ba) = sides

    def rss(before: npt.NDArray[np.intp], after: npt.NDArray[np.intp]) -> float:
        rows = np.concatenate([before, after])
        return _line_fit(t[rows], xy[rows])[2]

    r_cont = rss(ab, aa) + rss(bb, ba)
    r_swap = rss(ab, ba) + rss(bb, aa)
    t_in, t_out = (c0 - config.margin - 1) / fps, (c1 + config.margin + 1) / fps
    sep_in = _at(_line_fit(t[bb], xy[bb]), t_in) - _at(_line_fit(t[ab], xy[ab]), t_in)
    sep_out = _at(_line_fit(t[ba], xy[ba]), t_out) - _at(_line_fit(t[aa], xy[aa]), t_out)
    ni, no = float(np.linalg.norm(sep_in)), float(np.linalg.norm(sep_out))
    cos = float(sep_in @ sep_out) / max(ni * no, 1e-12)
    n_rows = len(ab) + len(aa) + len(bb) + len(ba)
    app_cont = app_swap = math.nan
    if features is not None and features.shape[1] > 0:
        def mean(rows: npt.NDArray[np.intp]) -> FloatArray | None:
            fe = features[rows]
            fe = fe[np.isfinite(fe).all(axis=1)]
            if len(fe) == 0:
                return None
            v = fe.mean(axis=0)
            return np.asarray(v / max(float(np.linalg.norm(v)), 1e-12), float)

        m = [mean(r) for r in (ab, aa, bb, ba)]
        if all(v is not None for v in m):
            mab, maa, mbb, mba = (np.asarray(v) for v in m)
            app_cont = float(2 - mab @ maa - mbb @ mba)
            app_swap = float(2 - mab @ mba - mbb @ maa)
    return r_cont, r_swap, cos, math.sqrt(r_cont / n_rows), min(ni, no), app_cont, app_swap


def resolve_crossings(track_ids: npt.ArrayLike, frames: npt.ArrayLike, rink_xy: FloatArray, labels: npt.ArrayLike,
                      fps: float, config: CrossingConfig | None = None, features: FloatArray | None = None,
                      ) -> tuple[IntArray, list[tuple[int, int, int, float, float]]]:
    """Swap the ids of two same-class tracks after an encounter where their trajectories say
    they swapped (module docstring).

    Args:
        track_ids, frames: (N,) per row of the tracks table (one row per track and frame).
        rink_xy: (N, 2) foot points in rink metres (NaN: none).
        labels: (N,) per-row classes from :func:`tasks.tracking.splitting.identity_labels`.
        fps: frame rate (time axis of the fits).
        features: (N, D) appearance per row (NaN rows: none) or None; used by ``rule="appearance"``.

    Returns:
        ((N,) track ids after resolving, one ``(a, b, swap_after_frame, score_continue,
        score_swap)`` per swap made, by the ids the tracks had at that encounter; the scores are
        the residual sums of squares (``cv``) or the separation cosine and −1 (``contact``)).
    """
    config = config or CrossingConfig()
    tid = np.asarray(track_ids, dtype=np.int64).copy()
    fr = np.asarray(frames, dtype=np.int64)
    xy = np.asarray(rink_xy, dtype=float)
    lab = np.asarray(labels, dtype=str)
    n = len(tid)
    if len(fr) != n or xy.shape != (n, 2) or len(lab) != n:
        raise TrackingInputError("frames/rink_xy/labels", f"({n},), ({n}, 2), ({n},) aligned with track_ids",
                                 (fr.shape, xy.shape, lab.shape))
    if not (math.isfinite(fps) and fps > 0):
        raise TrackingInputError("fps", "a positive frame rate", fps)
    if n == 0:
        return tid, []
    order = np.lexsort((fr, tid))
    groups = np.split(order, np.flatnonzero(np.diff(tid[order])) + 1)
    settled = {int(tid[g[0]]): settled_class(lab[g], config.min_class_share) for g in groups}
    events = _encounters(tid, fr, xy, settled, config)
    swaps: list[tuple[int, int, int, float, float]] = []
    finite = np.isfinite(xy).all(axis=1)
    feats = None if features is None else np.asarray(features, dtype=float)
    if feats is not None and len(feats) != n:
        raise TrackingInputError("features", f"{n} rows aligned with track_ids", len(feats))
    applied: list[tuple[int, int, int]] = []  # (after frame, a, b) of the swaps made so far
    for c0, c1, s, a0, b0 in events:
        a, b = a0, b0
        for f_sw, x, y in applied:  # the ids this encounter's rows carry after earlier swaps
            if c0 > f_sw:
                a = y if a == x else x if a == y else a
                b = y if b == x else x if b == y else b
        if a == b:
            continue
        ev = encounter_scores(tid, fr, xy, finite, a, b, c0, c1, fps, config, feats)
        if ev is None:
            continue
        r_cont, r_swap, cos, rms_cont, short, app_cont, app_swap = ev
        if config.rule == "appearance":
            do = math.isfinite(app_cont) and app_cont - app_swap >= config.min_app_gain
            scores = (app_cont, app_swap)
        elif config.rule == "cv":
            do = r_swap <= config.max_ratio * r_cont and r_cont - r_swap >= config.min_gain_m2
            scores = (r_cont, r_swap)
        else:
            do = (short >= config.min_sep_m and cos < -config.flip_cos
                  and (config.cv_ok_m <= 0 or rms_cont > config.cv_ok_m))
            scores = (cos, -1.0)
        if do:
            later = fr > s
            ma, mb = later & (tid == a), later & (tid == b)
            tid[ma], tid[mb] = b, a
            applied.append((s, a, b))
            swaps.append((a, b, s, *scores))
    return tid, swaps
