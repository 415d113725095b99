"""Kinovea-style trajectory exports as the reference speed.

Accepted CSV (Kinovea's "export to spreadsheet" of a trajectory or of a speed measurement):

* delimiter ``,``, ``;`` or tab (sniffed); decimal comma accepted with ``;`` / tab;
* optional preamble lines (e.g. the object's name) before the header row, which is the first
  row holding a time column;
* a time column named ``Time``/``T``/``t`` with its unit in brackets — ``(ms)`` or ``(s)``
  (no unit: milliseconds, Kinovea's default);
* either position columns ``X`` and ``Y`` with a metric unit — ``(m)``, ``(cm)``, ``(mm)``
  (pixels are refused: calibrate the plane in Kinovea first) — or a speed column
  ``Speed``/``Velocity``/``V`` in ``(m/s)`` or ``(km/h)``.

:func:`read_kinovea` normalises to ``t_s``, ``x_m``, ``y_m``, ``speed_mps`` (NaN where not
given); :func:`reference_speed` turns one trial into a reference speed over an interval.
"""

from __future__ import annotations

import io
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from tasks.validation.agreement import ValidationInputError

_UNIT = re.compile(r"^\s*([A-Za-z ]+?)\s*(?:[\(\[]\s*([^\)\]]*)\s*[\)\]])?\s*$")
_TIME_NAMES = {"time", "t"}
_SPEED_NAMES = {"speed", "velocity", "v"}
_LEN_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_SPEED_UNITS = {"m/s": 1.0, "km/h": 1 / 3.6}


def _split(name: str) -> tuple[str, str]:
    m = _UNIT.match(str(name))
    if not m:
        return str(name).strip().lower(), ""
    return m.group(1).strip().lower(), (m.group(2) or "").strip().lower()


def read_kinovea(path: str | Path) -> pd.DataFrame:
    """Read one Kinovea export → DataFrame t_s, x_m, y_m, speed_mps (sorted by time)."""
    p = Path(path)
    if not p.exists():
        raise ValidationInputError(f"Kinovea export {p} does not exist")
    text = p.read_text(encoding="utf-8-sig", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise ValidationInputError(f"Kinovea export {p}: empty file")
    header_at, delim = None, ","
    for i, ln in enumerate(lines):
        for cand in (";", "\t", ","):
            names = [_split(c)[0] for c in ln.split(cand)]
            if len(names) > 1 and any(n in _TIME_NAMES for n in names):
                header_at, delim = i, cand
                break
        if header_at is not None:
            break
    if header_at is None:
        raise ValidationInputError(f"Kinovea export {p}: no header row with a Time column found")
    decimal = "," if delim in (";", "\t") else "."
    df = pd.read_csv(io.StringIO("\n".join(lines[header_at:])), sep=delim, decimal=decimal)
    cols = {c: _split(c) for c in df.columns}
    tcol = next(c for c, (n, _) in cols.items() if n in _TIME_NAMES)
    tunit = cols[tcol][1] or "ms"
    if tunit not in ("ms", "s"):
        raise ValidationInputError(f"Kinovea export {p}: time unit '{tunit}' not supported; use ms or s")
    out = pd.DataFrame({"t_s": pd.to_numeric(df[tcol], errors="coerce") * (0.001 if tunit == "ms" else 1.0)})
    xcol = next((c for c, (n, _) in cols.items() if n == "x"), None)
    ycol = next((c for c, (n, _) in cols.items() if n == "y"), None)
    scol = next((c for c, (n, _) in cols.items() if n in _SPEED_NAMES), None)
    if xcol is None and scol is None:
        raise ValidationInputError(
            f"Kinovea export {p}: needs X and Y position columns or a Speed column; got {list(df.columns)}"
        )
    out["x_m"] = np.nan
    out["y_m"] = np.nan
    out["speed_mps"] = np.nan
    if xcol is not None:
        if ycol is None:
            raise ValidationInputError(f"Kinovea export {p}: X column without a Y column")
        for col, dst in ((xcol, "x_m"), (ycol, "y_m")):
            unit = cols[col][1] or "m"
            if unit not in _LEN_UNITS:
                raise ValidationInputError(
                    f"Kinovea export {p}: column {col!r} in '{unit}'; calibrate to m, cm or mm"
                )
            out[dst] = pd.to_numeric(df[col], errors="coerce") * _LEN_UNITS[unit]
    if scol is not None:
        unit = cols[scol][1] or "m/s"
        if unit not in _SPEED_UNITS:
            raise ValidationInputError(f"Kinovea export {p}: speed unit '{unit}' not supported; use m/s or km/h")
        out["speed_mps"] = pd.to_numeric(df[scol], errors="coerce") * _SPEED_UNITS[unit]
    out = out[np.isfinite(out["t_s"])].sort_values("t_s").reset_index(drop=True)
    if len(out) < 2:
        raise ValidationInputError(f"Kinovea export {p}: fewer than 2 timed rows")
    return out


def reference_speed(kin: pd.DataFrame, t_start_s: float, t_end_s: float, mode: str = "displacement") -> float:
    """Reference speed (m/s) of one trial over ``[t_start_s, t_end_s]``.

    With positions: ``displacement`` = |p(t_end) − p(t_start)| / Δt (interpolated; the
    window method's definition) or ``path`` = path length / Δt. With only a speed column:
    the mean of the speeds inside the interval.
    """
    if not t_end_s > t_start_s:
        raise ValidationInputError(f"reference interval must have t_end_s > t_start_s, got {t_start_s}–{t_end_s}")
    t = kin["t_s"].to_numpy(dtype=float)
    if t_start_s < t[0] - 1e-9 or t_end_s > t[-1] + 1e-9:
        raise ValidationInputError(
            f"reference interval {t_start_s:g}–{t_end_s:g} s lies outside the export's {t[0]:g}–{t[-1]:g} s"
        )
    pos_ok = np.isfinite(kin["x_m"]).any()
    if pos_ok:
        ok = np.isfinite(kin["x_m"]) & np.isfinite(kin["y_m"])
        tt, x, y = t[ok], kin["x_m"].to_numpy()[ok], kin["y_m"].to_numpy()[ok]
        if mode == "displacement":
            dx = np.interp(t_end_s, tt, x) - np.interp(t_start_s, tt, x)
            dy = np.interp(t_end_s, tt, y) - np.interp(t_start_s, tt, y)
            return float(math.hypot(dx, dy) / (t_end_s - t_start_s))
        if mode == "path":
            inner = tt[(tt > t_start_s) & (tt < t_end_s)]
            grid = np.r_[t_start_s, inner, t_end_s]
            gx, gy = np.interp(grid, tt, x), np.interp(grid, tt, y)
            return float(np.hypot(np.diff(gx), np.diff(gy)).sum() / (t_end_s - t_start_s))
        raise ValidationInputError(f"reference mode '{mode}' unknown; use displacement or path")
    sel = (t >= t_start_s) & (t <= t_end_s) & np.isfinite(kin["speed_mps"].to_numpy())
    if not sel.any():
        raise ValidationInputError(f"no speed samples in {t_start_s:g}–{t_end_s:g} s")
    return float(kin["speed_mps"].to_numpy()[sel].mean())


def resolve_references(pairs: pd.DataFrame, base_dir: str | Path = ".") -> pd.DataFrame:
    """Fill ``reference_mps`` from Kinovea exports where a row names ``reference_file`` (with
    ``t_start_s`` and ``t_end_s``; relative paths against ``base_dir``). Other rows keep theirs."""
    if "reference_file" not in pairs.columns:
        return pairs
    out = pairs.copy()
    if "reference_mps" not in out.columns:
        out["reference_mps"] = np.nan
    out["reference_mps"] = pd.to_numeric(out["reference_mps"], errors="coerce")
    cache: dict[Path, pd.DataFrame] = {}
    for i, row in out.iterrows():
        ref = row["reference_file"]
        if pd.isna(ref) or str(ref).strip() == "":
            continue
        for c in ("t_start_s", "t_end_s"):
            if c not in out.columns or pd.isna(row[c]):
                raise ValidationInputError(f"pairs row {i}: reference_file given without {c}")
        path = Path(str(ref))
        path = path if path.is_absolute() else Path(base_dir) / path
        if path not in cache:
            cache[path] = read_kinovea(path)
        out.loc[i, "reference_mps"] = reference_speed(cache[path], float(row["t_start_s"]), float(row["t_end_s"]))
    return out
