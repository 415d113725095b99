"""PNG figures (matplotlib, Agg backend): Bland–Altman plots and sensitivity curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.validation.agreement import bland_altman


def _plt():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def bland_altman_plot(reference: npt.ArrayLike, estimate: npt.ArrayLike, path: str | Path, title: str = "") -> Path:
    """Difference (reference − estimate) against the mean, with bias and 95 % limits."""
    plt = _plt()
    ref = np.asarray(reference, dtype=float)
    est = np.asarray(estimate, dtype=float)
    st = bland_altman(ref, est)
    fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=110)
    ax.scatter((ref + est) / 2, ref - est, s=14, alpha=0.7)
    for y, style, label in ((st["bias_mps"], "-", "bias"), (st["loa_low_mps"], "--", "−1.96 SD"),
                            (st["loa_high_mps"], "--", "+1.96 SD")):
        if np.isfinite(y):
            ax.axhline(y, linestyle=style, color="k", linewidth=1)
            ax.annotate(f"{label} {y:+.3f}", (1.0, y), xycoords=("axes fraction", "data"),
                        ha="right", va="bottom", fontsize=8)
    ax.set_xlabel("mean of reference and estimate (m/s)")
    ax.set_ylabel("reference − estimate (m/s)")
    ax.set_title(title or f"Bland–Altman (n={st['n']})")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def sensitivity_plot(summary: pd.DataFrame, path: str | Path, mode: str = "endpoint") -> Path:
    """Mean |speed change| against window length; one panel per axis, a line per region ×
    |offset| (both signs averaged)."""
    plt = _plt()
    s = summary[summary["mode"] == mode].copy()
    s["abs_offset"] = s["offset_px"].abs()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110, sharey=True)
    regions = sorted(s["region"].unique())
    offsets = sorted(s["abs_offset"].unique())
    colours = {r: f"C{i % 10}" for i, r in enumerate(regions)}
    styles = {o: ("-", "--", ":", "-.")[i % 4] for i, o in enumerate(offsets)}
    for ax, axis in zip(axes, ("x", "y"), strict=True):
        sub = s[s["axis"] == axis]
        for (region, off), g in sub.groupby(["region", "abs_offset"], sort=True):
            gg = g.groupby("window_frames")["mean_abs_change_mps"].mean()
            ax.plot(gg.index, gg.to_numpy(), marker="o", color=colours[region], linestyle=styles[off],
                    label=f"region {region} ±{off:g} px")
        ax.set_title(f"foot point off in image {axis} ({mode}; mean over cameras)")
        ax.set_xlabel("window (frames)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean |speed change| (m/s)")
    axes[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
