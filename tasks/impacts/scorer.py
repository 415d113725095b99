"""Second-stage contact-candidate scorer (issue 6, round 9).

:func:`tasks.impacts.find_impacts` generates contact candidates with hand-set rules (pair
distance, stop / merge, boards) and gates (impulse ratio, miss distance, brake ratio). With
``ImpactConfig(scorer=PATH)`` the candidates are instead generated with the looser rules the
scorer was trained on (its ``generation`` overrides) and each one is kept when the scorer's
probability is at least the threshold (``ImpactConfig.scorer_threshold``, else the file's);
the probability becomes the candidate's ``confidence``. The features of every candidate
(:data:`FEATURES`, computed whether or not a scorer is used) are in
``impacts_df.attrs['candidate_features']``.

The model is an L2-regularised logistic regression on standardised features
(:func:`fit_logistic`, scipy L-BFGS), kept in a small JSON file::

    {"format": "rinkflow-impact-scorer", "version": 1, "sha256": "<hex>", "payload": {...}}

``sha256`` is the digest of the canonical JSON of ``payload`` (sorted keys, no spaces);
:func:`load_scorer` refuses a missing, unreadable, corrupt (digest mismatch), other-version
or other-feature-set file with :class:`ScorerError`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize
from scipy.special import expit

from tasks.errors import VelocityError

FORMAT = "rinkflow-impact-scorer"
VERSION = 1

#: the candidate features, in the model's order (see :func:`feature_vector`)
FEATURES: tuple[str, ...] = (
    "is_boards", "rule_pair", "rule_stop", "rule_merge", "rule_boards_stop",
    "closing_mps", "closing_excess_mps", "relative_speed_mps", "closing_cos", "miss_distance_m",
    "min_seen_distance_m", "min_seen_missing", "log_impulse_ratio", "impulse_missing", "log_brake_ratio",
    "brake_missing", "log_delta_rel", "post_closing_mps", "post_missing", "refine_frames", "coverage", "score",
    "gap_frames", "resume_frames", "interp_rows", "log_track_rows", "boards_distance_m",
    "speed_max_mps", "speed_min_mps", "noise_m",
)

#: round 11 (issue 6): :data:`FEATURES` plus the evidence of a momentum exchange at the contact
#: in the pair's relative path (:func:`tasks.impacts.core.impulse_break`): the residual
#: reduction of a path broken at the contact over one straight relative path, the change of
#: the separating relative velocity there (absolute and per m/s of closing), a missing flag
FEATURES_V2: tuple[str, ...] = (*FEATURES, "break_log_gain", "break_dvn_mps", "break_dvn_ratio", "break_missing")

#: the feature lists a scorer file may name (its ``features``), by the version that added them
FEATURE_SETS: tuple[tuple[str, ...], ...] = (FEATURES, FEATURES_V2)

#: raw per-candidate quantities find_impacts records (NaN where not defined)
RAW: tuple[str, ...] = (
    "is_boards", "rule", "closing_mps", "relative_speed_mps", "miss_distance_m", "min_seen_distance_m",
    "impulse_ratio", "brake_ratio", "delta_rel_mps", "post_closing_mps", "refine_frames", "coverage",
    "score", "gap_frames", "resume_frames", "interp_rows", "track_rows", "boards_distance_m",
    "speed_max_mps", "speed_min_mps", "noise_m", "break_log_gain", "break_dvn_mps", "break_offset",
)

RULES = ("pair", "stop", "merge", "boards", "boards_stop")


class ScorerError(VelocityError):
    """A scorer file that is missing, unreadable, corrupt or incompatible with this code."""


def _num(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def feature_vector(raw: dict[str, Any], features: tuple[str, ...] = FEATURES) -> npt.NDArray[np.float64]:
    """``features`` (:data:`FEATURES`, or another list of :data:`FEATURE_SETS`, e.g.
    :data:`FEATURES_V2`) of one candidate from its raw quantities (:data:`RAW`): rule one-hot
    (``boards`` is the reference level), log ratios and log relative velocity change,
    missing-value indicators (a missing value contributes 0 after the indicator), clipped
    distances, gaps and track noise (≤ 0.06 m: a few noisy tracks must not decide), and the
    closing above 6 m/s (``closing_excess_mps``: the hardest hits, often the ones whose
    hidden player's track ends at contact, so impulse and brake are missing)."""
    rule = str(raw.get("rule", "pair"))
    if rule not in RULES:
        raise ScorerError(f"unknown candidate rule {rule!r}; expected one of {RULES}")

    def fin(name: str, default: float = 0.0, lo: float = -math.inf, hi: float = math.inf) -> tuple[float, float]:
        v = _num(raw.get(name))
        return (float(np.clip(v, lo, hi)), 0.0) if math.isfinite(v) else (default, 1.0)

    closing, _ = fin("closing_mps", 0.0, -5, 15)
    rel, _ = fin("relative_speed_mps", 0.0, 0, 20)
    miss, _ = fin("miss_distance_m", 0.0, 0, 3)
    seen, seen_miss = fin("min_seen_distance_m", 0.0, 0, 3)
    imp, imp_miss = fin("impulse_ratio", 0.0, 0, 20)
    brk, brk_miss = fin("brake_ratio", 0.0, 0, 20)
    dlt, _ = fin("delta_rel_mps", 0.0, 0, 30)
    post, post_miss = fin("post_closing_mps", 0.0, -15, 15)
    vals = {
        "is_boards": 1.0 if bool(raw.get("is_boards")) else 0.0,
        "rule_pair": float(rule == "pair"), "rule_stop": float(rule == "stop"), "rule_merge": float(rule == "merge"),
        "rule_boards_stop": float(rule == "boards_stop"),
        "closing_mps": closing, "closing_excess_mps": max(closing - 6.0, 0.0), "relative_speed_mps": rel,
        "closing_cos": float(np.clip(closing / rel, -1, 1)) if rel > 1e-6 else 0.0,
        "miss_distance_m": miss, "min_seen_distance_m": seen, "min_seen_missing": seen_miss,
        "log_impulse_ratio": math.log1p(imp), "impulse_missing": imp_miss,
        "log_brake_ratio": math.log1p(brk), "brake_missing": brk_miss,
        "log_delta_rel": math.log1p(dlt), "post_closing_mps": post, "post_missing": post_miss,
        "refine_frames": fin("refine_frames", 0.0, -30, 30)[0], "coverage": fin("coverage", 0.0, 0, 1)[0],
        "score": fin("score", 1.0, 0, 1)[0], "gap_frames": fin("gap_frames", 30.0, 0, 30)[0],
        "resume_frames": fin("resume_frames", 30.0, 0, 30)[0], "interp_rows": fin("interp_rows", 0.0, 0, 60)[0],
        "log_track_rows": math.log1p(fin("track_rows", 0.0, 0, 1e6)[0]),
        "boards_distance_m": fin("boards_distance_m", 0.0, 0, 15)[0],
        "speed_max_mps": fin("speed_max_mps", 0.0, 0, 15)[0], "speed_min_mps": fin("speed_min_mps", 0.0, 0, 15)[0],
        "noise_m": fin("noise_m", 0.0, 0, 0.06)[0],
    }
    if features != FEATURES:
        if features not in FEATURE_SETS:
            raise ScorerError(f"unknown feature list {list(features)}")
        gain, brk_miss = fin("break_log_gain", 0.0, -1, 5)
        dvn, _ = fin("break_dvn_mps", 0.0, -15, 15)
        vals.update({"break_log_gain": gain, "break_dvn_mps": dvn, "break_missing": brk_miss,
                     "break_dvn_ratio": float(np.clip(dvn / max(closing, 0.3), -5, 5))})
    return np.array([vals[k] for k in features], dtype=float)


def feature_matrix(rows: list[dict[str, Any]], features: tuple[str, ...] = FEATURES) -> npt.NDArray[np.float64]:
    """(N, len(features)) of :func:`feature_vector` per row."""
    if not rows:
        return np.zeros((0, len(features)))
    return np.stack([feature_vector(r, features) for r in rows])


def fit_logistic(X: npt.ArrayLike, y: npt.ArrayLike, l2: float = 1.0,
                 weights: npt.ArrayLike | None = None) -> tuple[npt.NDArray[np.float64], float]:
    """L2-regularised logistic regression: minimise Σ wᵢ·logloss(xᵢ·β + β₀, yᵢ) + l2/2·|β|²
    (the intercept is not penalised) by L-BFGS. Returns (β, β₀)."""
    Xa = np.asarray(X, dtype=float)
    ya = np.asarray(y, dtype=float)
    if Xa.ndim != 2 or len(Xa) != len(ya) or len(ya) == 0:
        raise ScorerError(f"fit_logistic: X {Xa.shape} and y {ya.shape} do not match")
    if not np.isin(ya, (0.0, 1.0)).all():
        raise ScorerError("fit_logistic: labels must be 0 or 1")
    w = np.ones(len(ya)) if weights is None else np.asarray(weights, dtype=float)
    d = Xa.shape[1]

    def fun(theta: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
        z = Xa @ theta[:d] + theta[d]
        # log(1 + e^z) − y z, stable
        loss = float(np.sum(w * (np.logaddexp(0.0, z) - ya * z))) + 0.5 * l2 * float(theta[:d] @ theta[:d])
        g = w * (expit(z) - ya)
        grad = np.r_[Xa.T @ g + l2 * theta[:d], g.sum()]
        return loss, grad

    res = minimize(fun, np.zeros(d + 1), jac=True, method="L-BFGS-B", options={"maxiter": 2000})
    return np.asarray(res.x[:d], dtype=float), float(res.x[d])


@dataclass(frozen=True)
class ImpactScorer:
    """A fitted candidate scorer: standardisation, coefficients, threshold and the candidate
    generation overrides (:class:`tasks.impacts.ImpactConfig` fields) it was trained with."""

    mean: tuple[float, ...]
    scale: tuple[float, ...]
    coef: tuple[float, ...]
    intercept: float
    threshold: float = 0.5
    generation: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    features: tuple[str, ...] = FEATURES

    def __post_init__(self) -> None:
        n = len(self.features)
        if not (len(self.mean) == len(self.scale) == len(self.coef) == n):
            raise ScorerError(f"scorer: {n} features but {len(self.mean)} / {len(self.scale)} / {len(self.coef)} "
                              "means / scales / coefficients")
        if not 0.0 <= self.threshold <= 1.0:
            raise ScorerError(f"scorer: threshold {self.threshold} not in [0, 1]")

    @classmethod
    def fit(cls, X: npt.ArrayLike, y: npt.ArrayLike, l2: float = 1.0, threshold: float = 0.5,
            generation: dict[str, Any] | None = None, info: dict[str, Any] | None = None,
            features: tuple[str, ...] | None = None) -> ImpactScorer:
        """Standardise X (mean / sd; sd 1 for a constant column) and :func:`fit_logistic`;
        ``features`` names X's columns (one of :data:`FEATURE_SETS`; None: the one of X's width)."""
        Xa = np.asarray(X, dtype=float)
        if features is None:
            fits = [fs for fs in FEATURE_SETS if len(fs) == Xa.shape[-1]]
            if not fits:
                raise ScorerError(f"scorer: X has {Xa.shape[-1]} columns, no feature list of that length")
            features = fits[0]
        mu = Xa.mean(axis=0)
        sd = Xa.std(axis=0)
        sd = np.where(sd > 1e-9, sd, 1.0)
        beta, b0 = fit_logistic((Xa - mu) / sd, y, l2)
        return cls(tuple(float(v) for v in mu), tuple(float(v) for v in sd), tuple(float(v) for v in beta), b0,
                   float(threshold), dict(generation or {}), dict(info or {}), tuple(features))

    def proba(self, X: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """P(candidate is a true contact) per row of the (N, len(FEATURES)) matrix."""
        Xa = np.asarray(X, dtype=float).reshape(-1, len(self.features))
        z = ((Xa - np.asarray(self.mean)) / np.asarray(self.scale)) @ np.asarray(self.coef) + self.intercept
        return np.asarray(expit(z), dtype=float)

    def payload(self) -> dict[str, Any]:
        return {"features": list(self.features), "mean": list(self.mean), "scale": list(self.scale),
                "coef": list(self.coef), "intercept": self.intercept, "threshold": self.threshold,
                "generation": self.generation, "info": self.info}

    def save(self, path: str | Path) -> Path:
        """Write the JSON file (format, version, sha256 of the payload, payload)."""
        p = Path(path)
        payload = self.payload()
        blob = {"format": FORMAT, "version": VERSION, "sha256": _digest(payload), "payload": payload}
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(p.suffix + ".partial")
        tmp.write_text(json.dumps(blob, indent=1, sort_keys=True) + "\n")
        tmp.replace(p)
        return p


def _digest(payload: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


_CACHE: dict[tuple[str, int, int], ImpactScorer] = {}


def load_scorer(path: str | Path) -> ImpactScorer:
    """Read and check a scorer file (cached by path, size and modification time)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise ScorerError(f"impact scorer {p}: file not found ({exc.strerror}); train one with "
                          "`python benchmarks/impacts_scorer.py` or leave ImpactConfig.scorer unset") from exc
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key in _CACHE:
        return _CACHE[key]
    try:
        blob = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ScorerError(f"impact scorer {p}: not readable JSON ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ScorerError(f"impact scorer {p}: not a {FORMAT} file")
    if blob.get("version") != VERSION:
        raise ScorerError(f"impact scorer {p}: version {blob.get('version')!r}, this code reads version {VERSION}")
    payload = blob.get("payload")
    if not isinstance(payload, dict) or blob.get("sha256") != _digest(payload):
        raise ScorerError(f"impact scorer {p}: checksum mismatch (corrupt or edited file)")
    feats = tuple(payload.get("features", ()))
    if feats not in FEATURE_SETS:
        raise ScorerError(f"impact scorer {p}: trained on features {list(feats)}, this code computes "
                          f"{[list(fs) for fs in FEATURE_SETS]}")
    try:
        sc = ImpactScorer(tuple(map(float, payload["mean"])), tuple(map(float, payload["scale"])),
                          tuple(map(float, payload["coef"])), float(payload["intercept"]),
                          float(payload["threshold"]), dict(payload.get("generation", {})),
                          dict(payload.get("info", {})), feats)
    except (KeyError, TypeError, ValueError) as exc:
        raise ScorerError(f"impact scorer {p}: incomplete payload ({exc})") from exc
    _CACHE[key] = sc
    return sc


def _pair_key(a: Any, b: Any) -> tuple[int, int]:
    """Unordered track pair; a boards candidate (no ``b``) is (a, -1)."""
    ai = int(a)
    if b is None or not math.isfinite(_num(b)):
        return (ai, -1)
    bi = int(b)
    return (min(ai, bi), max(ai, bi))


def gate_by_probability(cand: Any, loose: Any, min_probability: float, window_frames: int = 4) -> Any:
    """Issue 6 round 13b: the hand rules' candidates gated by a scorer's probability.

    ``cand``: an impacts table (e.g. :func:`tasks.impacts.find_impacts` with the hand rules);
    ``loose``: candidate rows with a ``probability`` (e.g. :func:`tasks.impacts.candidate_features`
    of a scorer run, before its threshold). A row of ``cand`` with ``source == "candidate"`` is
    dropped when the most probable ``loose`` row of the same track pair (boards: same track)
    within ``window_frames`` frames has probability < ``min_probability``; rows with no such
    ``loose`` row, and upstream-event rows, are kept. Returns the kept rows (``attrs`` kept, and
    ``attrs["probability_gated"]``: the dropped rows' ``impact_id`` and probability)."""
    import pandas as pd  # local: this module is otherwise pandas-free

    if not (math.isfinite(min_probability) and 0.0 <= min_probability <= 1.0):
        raise ScorerError(f"gate_by_probability: min_probability {min_probability!r} not in [0, 1]")
    if window_frames < 0:
        raise ScorerError(f"gate_by_probability: window_frames {window_frames!r} < 0")
    by_pair: dict[tuple[int, int], list[tuple[int, float]]] = {}
    for r in loose.itertuples(index=False):
        p = _num(r.probability)
        if math.isfinite(p):
            by_pair.setdefault(_pair_key(r.track_a, r.track_b), []).append((int(r.frame), p))
    keep: list[bool] = []
    gated: list[dict[str, Any]] = []
    for r in cand.itertuples(index=False):
        if getattr(r, "source", "candidate") != "candidate":
            keep.append(True)
            continue
        near = [p for f, p in by_pair.get(_pair_key(r.track_a, r.track_b), []) if abs(f - int(r.frame)) <= window_frames]
        ok = not near or max(near) >= min_probability
        keep.append(ok)
        if not ok:
            gated.append({"impact_id": r.impact_id, "probability": max(near)})
    out = cand[pd.Series(keep, index=cand.index, dtype=bool)] if len(cand) else cand.copy()
    out.attrs = {**cand.attrs, "probability_gated": gated}
    return out
