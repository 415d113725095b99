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
