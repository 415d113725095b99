"""``rinkflow validate`` (agreement statistics of reference vs estimated speeds) and
``rinkflow sensitivity`` (window-method sensitivity to foot-point pixel error on oracle
study3 clips)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import typer

from tasks.errors import RinkflowError

_VALIDATE_EPILOG = (
    "Example:\n\n"
    "  rinkflow validate trials.csv --out results/validation\n\n"
    "PAIRS.csv columns: camera, region, movement, reference_mps, estimate_mps (extra columns "
    "such as trial_id are kept; labels are free text). Instead of reference_mps a row may name "
    "a Kinovea export in reference_file with t_start_s and t_end_s (relative to PAIRS.csv's "
    "folder): CSV with a Time (ms|s) column and X, Y in m/cm/mm or Speed in m/s or km/h.\n\n"
    "Writes DIR/summary.json (by_camera, by_camera_region, by_camera_movement, bland_altman, "
    "band_agreement), DIR/pairs_resolved.csv and DIR/bland_altman_<camera>.png."
)
_SENS_EPILOG = (
    "Example:\n\n"
    "  rinkflow sensitivity data/study3 --out results/sensitivity\n\n"
    "Each argument is a <clip>.truth folder of the oracle or a folder holding several; only "
    "study3 clips are used. Writes sensitivity_rows.csv (per clip), sensitivity.csv (per camera "
    "× region × mode × axis × offset × window) and sensitivity_<mode>.png."
)


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def _ints(text: str, name: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise typer.BadParameter(f"{name} must be comma-separated integers, got {text!r}") from exc
    if not vals:
        raise typer.BadParameter(f"{name} is empty")
    return vals


def register(app: typer.Typer) -> None:
    @app.command("validate", epilog=_VALIDATE_EPILOG)
    def validate(
        pairs_csv: Path = typer.Argument(..., help="CSV of reference/estimate speed pairs."),
        out: Path = typer.Option(..., "--out", help="Output folder."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress on stderr."),
    ) -> None:
        """Agreement of estimated speeds with a reference: MAE tables, Bland–Altman, bands."""
        import pandas as pd

        from tasks.validation import (
            ValidationInputError,
            check_pairs,
            resolve_references,
            summarize,
        )
        from tasks.validation.plots import bland_altman_plot

        if not pairs_csv.exists():
            raise ValidationInputError(f"pairs file {pairs_csv} does not exist")
        try:
            raw = pd.read_csv(pairs_csv)
        except (ValueError, OSError) as exc:
            raise ValidationInputError(f"pairs file {pairs_csv}: cannot be read as CSV ({exc})") from exc
        pairs = check_pairs(resolve_references(raw, pairs_csv.parent), str(pairs_csv))
        summary = summarize(pairs)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(_clean(summary), indent=2) + "\n")
        pairs.to_csv(out / "pairs_resolved.csv", index=False)
        for cam, g in pairs.groupby("camera", sort=True):
            safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in str(cam))
            bland_altman_plot(g["reference_mps"], g["estimate_mps"], out / f"bland_altman_{safe}.png",
                              title=f"Bland–Altman: {cam} (n={len(g)})")
        if not quiet:
            typer.echo(f"wrote {out / 'summary.json'} and {pairs['camera'].nunique()} plot(s)", err=True)
        for rec in summary["by_camera"]:
            ba = next(b for b in summary["bland_altman"] if b["camera"] == rec["camera"])
            bands = next(b for b in summary["band_agreement"] if b["camera"] == rec["camera"])
            typer.echo(
                f"{rec['camera']}: n={rec['n']} MAE={rec['mae_mps']:.3f} m/s "
                f"({rec['mean_pct_error']:.1f} %) bias={ba['bias_mps']:+.3f} "
                f"LoA=[{ba['loa_low_mps']:+.3f}, {ba['loa_high_mps']:+.3f}] bands={bands['agreement']:.1%}"
            )

    @app.command("sensitivity", epilog=_SENS_EPILOG)
    def sensitivity(
        clips: list[Path] = typer.Argument(..., help="Oracle <clip>.truth folders, or folders of them."),
        out: Path = typer.Option(..., "--out", help="Output folder."),
        offsets: str = typer.Option("5,10,15", help="Pixel offsets (each applied with both signs)."),
        windows: str = typer.Option("5,10,20,30", help="Window lengths in frames."),
        modes: str = typer.Option("endpoint,constant", help="Perturbation modes: endpoint, constant."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress on stderr."),
    ) -> None:
        """Window-method speed change when the foot point is off by ±5/10/15 px in x or y."""
        import json as _json

        from tasks.validation.plots import sensitivity_plot
        from tasks.validation.sensitivity import clip_from_truth, sensitivity_table

        dirs: list[Path] = []
        for c in clips:
            if (c / "meta.json").exists():
                dirs.append(c)
            elif c.is_dir():
                dirs.extend(sorted(d for d in c.glob("*.truth") if (d / "meta.json").exists()))
            else:
                raise RinkflowError(f"sensitivity: {c} is neither a <clip>.truth folder nor a folder of them")
        study = []
        for d in dirs:
            meta = _json.loads((d / "meta.json").read_text())
            if meta.get("scenario") == "study3":
                study.append(clip_from_truth(d))
        if not study:
            raise RinkflowError(f"sensitivity: no study3 truth folders among {[str(c) for c in clips]}")
        mode_list = [m.strip() for m in modes.split(",") if m.strip()]
        rows, summary = sensitivity_table(study, _ints(offsets, "--offsets"), _ints(windows, "--windows"), mode_list)
        out.mkdir(parents=True, exist_ok=True)
        rows.to_csv(out / "sensitivity_rows.csv", index=False)
        summary.to_csv(out / "sensitivity.csv", index=False)
        for m in mode_list:
            sensitivity_plot(summary, out / f"sensitivity_{m}.png", mode=m)
        if not quiet:
            typer.echo(f"{len(study)} study3 clip(s) → {out}", err=True)
        piv = summary[summary["mode"] == mode_list[0]].assign(off=lambda d: d["offset_px"].abs()).pivot_table(
            index=["region", "axis", "off"], columns="window_frames", values="mean_abs_change_mps")
        typer.echo(f"mean |speed change| (m/s), mode {mode_list[0]}:\n{piv.round(3).to_string()}")
