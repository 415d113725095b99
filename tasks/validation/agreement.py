"""Agreement between reference and estimated speeds: grouped error tables, Bland–Altman,
band agreement — the published study's validation statistics as a reusable toolkit."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy import stats

from tasks.errors import VelocityError
from tasks.velocity.bands import BANDS, bands_of

PAIR_COLUMNS: tuple[str, ...] = ("camera", "region", "movement", "reference_mps", "estimate_mps")


class ValidationInputError(VelocityError):
    """A validation pairs table is malformed."""


def check_pairs(df: pd.DataFrame, where: str = "pairs") -> pd.DataFrame:
    """Validate a pairs table (columns :data:`PAIR_COLUMNS`, extra columns kept).

    Labels become strings; speeds must be finite, reference > 0 (percent errors divide by it)
    and estimate ≥ 0. Raises :class:`ValidationInputError` naming the row and column.
    """
    missing = [c for c in PAIR_COLUMNS if c not in df.columns]
    if missing:
        raise ValidationInputError(f"{where}: missing column(s) {missing}; got {list(df.columns)}")
    if len(df) == 0:
        raise ValidationInputError(f"{where}: no rows")
    out = df.reset_index(drop=True).copy()
    for c in ("camera", "region", "movement"):
        if out[c].isna().any():
            i = int(np.flatnonzero(out[c].isna().to_numpy())[0])
            raise ValidationInputError(f"{where}: row {i}: {c} is empty")
        out[c] = out[c].astype(str)
    for c in ("reference_mps", "estimate_mps"):
        vals = pd.to_numeric(out[c], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(vals) | (vals <= 0 if c == "reference_mps" else vals < 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            need = "> 0" if c == "reference_mps" else "≥ 0"
            raise ValidationInputError(f"{where}: row {i}: {c} must be a finite number {need}, got {df[c].iloc[i]!r}")
        out[c] = vals
    return out


def read_pairs(path: str | Path) -> pd.DataFrame:
    """Read and check a pairs CSV (see :func:`check_pairs`)."""
    p = Path(path)
    if not p.exists():
        raise ValidationInputError(f"pairs file {p} does not exist")
    try:
        df = pd.read_csv(p)
    except (ValueError, OSError) as exc:
        raise ValidationInputError(f"pairs file {p}: cannot be read as CSV ({exc})") from exc
    return check_pairs(df, str(p))


def _sd(x: npt.NDArray[np.float64]) -> float:
    return float(np.std(x, ddof=1)) if len(x) > 1 else math.nan


def error_stats(reference: npt.ArrayLike, estimate: npt.ArrayLike) -> dict[str, float | int]:
    """n, mae_mps, sd_mps (sample SD of |error|), mean_pct_error, sd_pct_error, bias_mps.

    ``bias_mps`` is mean(reference − estimate) (the Bland–Altman sign convention).
    """
    ref = np.asarray(reference, dtype=float)
    est = np.asarray(estimate, dtype=float)
    ae = np.abs(ref - est)
    pct = ae / ref * 100.0
    return {
        "n": len(ref),
        "mae_mps": float(ae.mean()),
        "sd_mps": _sd(ae),
        "mean_pct_error": float(pct.mean()),
        "sd_pct_error": _sd(pct),
        "bias_mps": float((ref - est).mean()),
    }


def grouped_errors(pairs: pd.DataFrame, keys: Sequence[str]) -> list[dict[str, Any]]:
    """:func:`error_stats` per group of ``keys``, as records holding the keys."""
    out = []
    for k, g in pairs.groupby(list(keys), sort=True):
        kk = k if isinstance(k, tuple) else (k,)
        rec: dict[str, Any] = dict(zip(keys, (str(x) for x in kk), strict=True))
        rec.update(error_stats(g["reference_mps"], g["estimate_mps"]))
        out.append(rec)
    return out


def bland_altman(reference: npt.ArrayLike, estimate: npt.ArrayLike) -> dict[str, float | int]:
    """Bland–Altman statistics with bias = reference − estimate.

    Returns n, bias_mps, sd_mps, loa_low_mps, loa_high_mps (bias ± 1.96 SD), shapiro_p
    (normality of the differences, n ≥ 3), prop_bias_slope and prop_bias_p (linear regression
    of the difference on the mean, n ≥ 3); NaN where n is too small.
    """
    ref = np.asarray(reference, dtype=float)
    est = np.asarray(estimate, dtype=float)
    diff = ref - est
    mean = (ref + est) / 2.0
    n = len(diff)
    bias = float(diff.mean()) if n else math.nan
    sd = _sd(diff)
    shapiro_p = slope = slope_p = math.nan
    if n >= 3 and np.ptp(diff) > 0:
        shapiro_p = float(stats.shapiro(diff).pvalue)
    if n >= 3 and np.ptp(mean) > 0:
        lr = stats.linregress(mean, diff)
        slope, slope_p = float(lr.slope), float(lr.pvalue)
    return {
        "n": n,
        "bias_mps": bias,
        "sd_mps": sd,
        "loa_low_mps": bias - 1.96 * sd,
        "loa_high_mps": bias + 1.96 * sd,
        "shapiro_p": shapiro_p,
        "prop_bias_slope": slope,
        "prop_bias_p": slope_p,
    }


def band_agreement(reference: npt.ArrayLike, estimate: npt.ArrayLike) -> dict[str, Any]:
    """Share of pairs whose speed bands agree, and the confusion counts (reference → estimate)."""
    rb = bands_of(reference)
    eb = bands_of(estimate)
    confusion = {r: {e: int(((rb == r) & (eb == e)).sum()) for e in BANDS} for r in BANDS}
    return {"n": len(rb), "agreement": float((rb == eb).mean()) if len(rb) else math.nan,
            "confusion": confusion}


def summarize(pairs: pd.DataFrame) -> dict[str, Any]:
    """The whole summary written to summary.json by ``rinkflow validate``."""
    p = check_pairs(pairs)
    ba = []
    bands = []
    for cam, g in p.groupby("camera", sort=True):
        ba.append({"camera": str(cam), **_ba_of(g)})
        bands.append({"camera": str(cam), **band_agreement(g["reference_mps"], g["estimate_mps"])})
    return {
        "n": len(p),
        "overall": error_stats(p["reference_mps"], p["estimate_mps"]),
        "by_camera": grouped_errors(p, ["camera"]),
        "by_camera_region": grouped_errors(p, ["camera", "region"]),
        "by_camera_movement": grouped_errors(p, ["camera", "movement"]),
        "bland_altman": ba,
        "bland_altman_overall": bland_altman(p["reference_mps"], p["estimate_mps"]),
        "band_agreement": bands,
        "band_agreement_overall": band_agreement(p["reference_mps"], p["estimate_mps"]),
    }


def _ba_of(g: pd.DataFrame) -> dict[str, float | int]:
    return bland_altman(g["reference_mps"], g["estimate_mps"])


def mae_table(pairs: pd.DataFrame, value: str = "mae_mps") -> pd.DataFrame:
    """The published table's layout: rows region × movement, columns camera, cells ``value``."""
    recs = []
    for (cam, reg, mov), g in pairs.groupby(["camera", "region", "movement"], sort=True):
        recs.append({"camera": cam, "region": reg, "movement": mov,
                     **error_stats(g["reference_mps"], g["estimate_mps"])})
    df = pd.DataFrame(recs)
    return df.pivot_table(index=["region", "movement"], columns="camera", values=value)
