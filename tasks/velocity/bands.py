"""Speed bands of the published study: very_low < 2, low 2–4, medium 4–6, high 6–8, very_high > 8 m/s.

Edges: each band includes its lower edge (2.0 is ``low``, 4.0 ``medium``, 6.0 ``high``) and
``high`` also includes 8.0 (``very_high`` is strictly above 8).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from tasks.errors import VelocityError

BANDS: tuple[str, ...] = ("very_low", "low", "medium", "high", "very_high")
#: Band for a missing (NaN) speed in tables.
UNKNOWN_BAND = "unknown"


def band_of(speed_mps: float) -> str:
    """The band of one speed (m/s). Raises :class:`VelocityError` for NaN or negative speeds."""
    s = float(speed_mps)
    if not math.isfinite(s) or s < 0:
        raise VelocityError(f"band_of: speed must be a finite number ≥ 0 m/s, got {speed_mps!r}")
    if s < 2.0:
        return "very_low"
    if s < 4.0:
        return "low"
    if s < 6.0:
        return "medium"
    if s <= 8.0:
        return "high"
    return "very_high"


def bands_of(speed_mps: npt.ArrayLike) -> npt.NDArray[np.object_]:
    """Vectorised :func:`band_of` for table columns: (N,) speeds → (N,) band names.

    NaN becomes ``"unknown"``; negative values raise (a speed is a magnitude).
    """
    s = np.asarray(speed_mps, dtype=float).reshape(-1)
    if (s[np.isfinite(s)] < 0).any():
        bad = s[np.isfinite(s) & (s < 0)][:5].tolist()
        raise VelocityError(f"bands_of: speeds must be ≥ 0 m/s, got negative values {bad}")
    idx = np.searchsorted(np.array([2.0, 4.0, 6.0]), s, side="right")
    idx = np.where(s > 8.0, 4, idx)
    names = np.array(BANDS, dtype=object)[np.clip(idx, 0, 4)]
    names[~np.isfinite(s)] = UNKNOWN_BAND
    return names


def bootstrap_ci(
    hits: npt.ArrayLike, groups: npt.ArrayLike | None = None, n_boot: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the share of true values in ``hits`` (N,) bool,
    e.g. band agreement. With ``groups`` (N,) labels, whole groups are resampled (the frames of
    one track are correlated; resampling frames alone would make the interval far too narrow).
    (NaN, NaN) for no rows."""
    h = np.asarray(hits, dtype=float).reshape(-1)
    if n_boot < 1:
        raise VelocityError(f"bootstrap_ci: n_boot must be ≥ 1, got {n_boot}")
    if not len(h):
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    if groups is None:
        shares = h[rng.integers(0, len(h), (n_boot, len(h)))].mean(axis=1)
    else:
        g = np.asarray(groups).reshape(-1)
        if len(g) != len(h):
            raise VelocityError(f"bootstrap_ci: {len(g)} group labels for {len(h)} rows")
        codes, inv = np.unique(g, return_inverse=True)
        sums = np.bincount(inv, weights=h, minlength=len(codes))
        counts = np.bincount(inv, minlength=len(codes)).astype(float)
        pick = rng.integers(0, len(codes), (n_boot, len(codes)))
        shares = sums[pick].sum(axis=1) / counts[pick].sum(axis=1)
    lo, hi = np.quantile(shares, [0.025, 0.975])
    return (float(lo), float(hi))
