"""Sensitivity of the window method to foot-point pixel error (the published Figures 5-10 /
5-11 as a tool): truth foot points perturbed in pixels, projected through the true H.

Two perturbation modes:

* ``endpoint`` — the window's end point is off by the offset (one mislocated detection);
* ``constant`` — every foot point is off by the same offset (a systematic contact-point bias;
  it changes speed only through perspective, so it matters most far from the camera).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from tasks.velocity.errors import VelocityArgumentError
from tasks.velocity.positions import project_points

FloatArray = npt.NDArray[np.float64]
SENSITIVITY_COLUMNS: tuple[str, ...] = (
    "clip_id", "camera", "region", "movement", "mode", "axis", "offset_px", "window_frames", "n",
    "mean_abs_change_mps", "mean_change_mps", "mae_vs_truth_mps", "mae_unperturbed_mps",
)


@dataclass(frozen=True)
class SensitivityClip:
    """One study3 clip's truth.

    Attributes:
        H: (F, 3, 3) exact image→rink homographies.
        foot_uv: (F, 2) true foot point pixels of the skater (NaN where not in frame).
        speed_mps: (F,) true speed.
    """

    clip_id: str
    camera: str
    region: str
    movement: str
    fps: float
    H: FloatArray
    foot_uv: FloatArray
    speed_mps: FloatArray

    def __post_init__(self) -> None:
        F = len(self.H)
        for name, arr, shape in (("H", self.H, (F, 3, 3)), ("foot_uv", self.foot_uv, (F, 2)),
                                 ("speed_mps", self.speed_mps, (F,))):
            if np.shape(arr) != shape:
                raise VelocityArgumentError(f"SensitivityClip {self.clip_id}.{name}", np.shape(arr), f"shape {shape}")
        if not self.fps > 0:
            raise VelocityArgumentError("fps", self.fps, "> 0")


def _window_speed(xy0: FloatArray, xy1: FloatArray, n: int, fps: float) -> FloatArray:
    return np.asarray(np.hypot(*(xy1 - xy0).T) * fps / n)


def clip_sensitivity(
    clip: SensitivityClip,
    offsets_px: Sequence[float] = (5, 10, 15),
    windows: Sequence[int] = (5, 10, 20, 30),
    modes: Sequence[str] = ("endpoint", "constant"),
) -> pd.DataFrame:
    """Rows of :data:`SENSITIVITY_COLUMNS` for one clip, both signs of each offset, x and y."""
    for m in modes:
        if m not in ("endpoint", "constant"):
            raise VelocityArgumentError("mode", m, "endpoint, constant")
    uv = np.asarray(clip.foot_uv, dtype=float)
    base = project_points(clip.H, uv)
    # the truth speed over each window is the mean of the per-frame truth in it
    rows = []
    for n in windows:
        if len(uv) <= n:
            continue
        i0 = np.arange(len(uv) - n)
        i1 = i0 + n
        ok = np.isfinite(base[i0]).all(axis=1) & np.isfinite(base[i1]).all(axis=1)
        i0, i1 = i0[ok], i1[ok]
        if len(i0) == 0:
            continue
        cs = np.r_[0.0, np.cumsum(np.nan_to_num(clip.speed_mps))]
        truth = (cs[i1] - cs[i0]) / n
        s0 = _window_speed(base[i0], base[i1], n, clip.fps)
        for mode in modes:
            for axis, e in (("x", np.array([1.0, 0.0])), ("y", np.array([0.0, 1.0]))):
                for k in offsets_px:
                    for sign in (-1.0, 1.0):
                        d = sign * float(k) * e
                        p1 = project_points(clip.H[i1], uv[i1] + d)
                        p0 = project_points(clip.H[i0], uv[i0] + d) if mode == "constant" else base[i0]
                        s = _window_speed(p0, p1, n, clip.fps)
                        ch = s - s0
                        rows.append({
                            "clip_id": clip.clip_id, "camera": clip.camera, "region": clip.region,
                            "movement": clip.movement, "mode": mode, "axis": axis,
                            "offset_px": sign * float(k), "window_frames": int(n), "n": len(s),
                            "mean_abs_change_mps": float(np.nanmean(np.abs(ch))),
                            "mean_change_mps": float(np.nanmean(ch)),
                            "mae_vs_truth_mps": float(np.nanmean(np.abs(s - truth))),
                            "mae_unperturbed_mps": float(np.nanmean(np.abs(s0 - truth))),
                        })
    return pd.DataFrame(rows, columns=list(SENSITIVITY_COLUMNS))


def sensitivity_table(
    clips: Sequence[SensitivityClip],
    offsets_px: Sequence[float] = (5, 10, 15),
    windows: Sequence[int] = (5, 10, 20, 30),
    modes: Sequence[str] = ("endpoint", "constant"),
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per-clip rows and the per-region summary (mean over clips, weighted by windows)."""
    parts = [clip_sensitivity(c, offsets_px, windows, modes) for c in clips]
    rows = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=list(SENSITIVITY_COLUMNS))
    if len(rows) == 0:
        return rows, rows.copy()
    keys = ["camera", "region", "mode", "axis", "offset_px", "window_frames"]
    w = rows["n"].astype(float)
    agg = rows.assign(
        _wa=rows["mean_abs_change_mps"] * w, _wc=rows["mean_change_mps"] * w,
        _wt=rows["mae_vs_truth_mps"] * w, _w=w,
    ).groupby(keys, sort=True)[["_wa", "_wc", "_wt", "_w"]].sum()
    summary = pd.DataFrame({
        "mean_abs_change_mps": agg["_wa"] / agg["_w"],
        "mean_change_mps": agg["_wc"] / agg["_w"],
        "mae_vs_truth_mps": agg["_wt"] / agg["_w"],
        "n": agg["_w"].astype(int),
    }).reset_index()
    return rows, summary


def clip_from_truth(truth_dir: str | Path) -> SensitivityClip:
    """A :class:`SensitivityClip` from an oracle study3 truth directory (``<clip>.truth``):
    the exact H per frame and the skater's true foot point and speed."""
    from tasks.synth.truth import load_truth

    t = load_truth(truth_dir)
    meta = t.meta
    if meta.get("scenario") != "study3":
        raise VelocityArgumentError(f"clip {truth_dir} scenario", meta.get("scenario"), "study3")
    H = t.homographies()
    obj = t.objects[t.objects["role"] == "player"]
    if len(obj) == 0:
        raise VelocityArgumentError(f"clip {truth_dir} skaters", 0, "one player in objects.parquet")
    oid = obj["object_id"].value_counts().idxmax()
    o = obj[obj["object_id"] == oid].sort_values("frame")
    F = len(H)
    uv = np.full((F, 2), np.nan)
    sp = np.full(F, np.nan)
    fr = o["frame"].to_numpy(dtype=np.int64)
    uv[fr] = o[["foot_u_px", "foot_v_px"]].to_numpy(dtype=float)
    sp[fr] = np.hypot(o["vx_mps"].to_numpy(dtype=float), o["vy_mps"].to_numpy(dtype=float))
    return SensitivityClip(
        clip_id=str(meta.get("clip_id", Path(truth_dir).name)), camera=str(meta["camera"]),
        region=str(meta["region"]), movement=str(meta["movement"]), fps=float(meta["fps"]),
        H=H, foot_uv=uv, speed_mps=sp,
    )
