"""Localisation metrics against ground truth (standard sports-field registration measures).

* ``iou_part``: IoU, inside the image, of the rink template projected with the estimated and
  with the true homography (pixels whose ground point falls on the ice).
* ``iou_whole``: IoU on the whole template: template points (in front of the true camera and
  within a few image sizes of the view) versus the template as re-projected through the
  estimate, ``H_est ∘ H_true⁻¹``.
* foot-point error: distance (m) between the true skate pixel mapped through the estimate and
  the true rink position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.homography.geometry import apply_h_w
from tasks.homography.types import LocalisationError
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


def _on_ice(H_i2r: FloatArray, uv: FloatArray, rink: RinkTemplate, front_sign: float) -> npt.NDArray[np.bool_]:
    xy, w = apply_h_w(H_i2r, uv)
    ok = (w * front_sign > 0) & np.isfinite(xy).all(axis=1)
    out = np.zeros(len(uv), dtype=bool)
    out[ok] = rink.contains(xy[ok])
    return out


def _front_sign(H_i2r: FloatArray, image_wh: tuple[int, int]) -> float:
    _, w = apply_h_w(H_i2r, [[image_wh[0] / 2.0, image_wh[1] - 1.0]])
    return float(np.sign(w[0])) or 1.0


def iou_part(H_est: npt.ArrayLike, H_true: npt.ArrayLike, image_wh: tuple[int, int], rink: RinkTemplate = NHL, step_px: int = 4) -> float:
    """IoU of the ice regions of the image under the two image→rink homographies."""
    He, Ht = np.asarray(H_est, float), np.asarray(H_true, float)
    w, h = image_wh
    u, v = np.meshgrid(np.arange(step_px / 2, w, step_px), np.arange(step_px / 2, h, step_px))
    uv = np.c_[u.ravel(), v.ravel()]
    a = _on_ice(He, uv, rink, _front_sign(He, image_wh))
    b = _on_ice(Ht, uv, rink, _front_sign(Ht, image_wh))
    union = int((a | b).sum())
    return float((a & b).sum() / union) if union else 1.0


def iou_whole(H_est: npt.ArrayLike, H_true: npt.ArrayLike, image_wh: tuple[int, int], rink: RinkTemplate = NHL, step_m: float = 0.25) -> float:
    """IoU over the whole template of the truth and the estimate (see module docstring)."""
    He, Ht = np.asarray(H_est, float), np.asarray(H_true, float)
    x, y = np.meshgrid(
        np.arange(-rink.half_length_m - 5 + step_m / 2, rink.half_length_m + 5, step_m),
        np.arange(-rink.half_width_m - 5 + step_m / 2, rink.half_width_m + 5, step_m),
    )
    xy = np.c_[x.ravel(), y.ravel()]
    uv, w = apply_h_w(np.linalg.inv(Ht), xy)
    # rink→image: points in front of the true camera have w of the sign of the image's ice
    _, w_ref = apply_h_w(np.linalg.inv(Ht), apply_h_w(Ht, [[image_wh[0] / 2.0, image_wh[1] - 1.0]])[0])
    front = (w * np.sign(w_ref[0]) > 0) & np.isfinite(uv).all(axis=1)
    # beyond a few image sizes from the view the template is near the horizon, where the
    # mapping is numerically meaningless: leave those points out of both sets
    iw, ih = image_wh
    front &= (uv[:, 0] > -2 * iw) & (uv[:, 0] < 3 * iw) & (uv[:, 1] > -2 * ih) & (uv[:, 1] < 3 * ih)
    truth = rink.contains(xy) & front
    est = np.zeros(len(xy), dtype=bool)
    back, wb = apply_h_w(He, uv[front])
    ok = np.isfinite(back).all(axis=1) & (wb * _front_sign(He, image_wh) > 0)
    idx = np.flatnonzero(front)[ok]
    est[idx] = rink.contains(back[ok])
    union = int((truth | est).sum())
    return float((truth & est).sum() / union) if union else 1.0


def foot_errors_m(H_est: npt.ArrayLike, foot_uv_px: npt.ArrayLike, xy_true_m: npt.ArrayLike) -> FloatArray:
    """(N,) distance (m) between ``foot_uv_px`` (N, 2) mapped through ``H_est`` and ``xy_true_m``."""
    He = np.asarray(H_est, float)
    uv = np.asarray(foot_uv_px, float).reshape(-1, 2)
    xy = np.asarray(xy_true_m, float).reshape(-1, 2)
    if len(uv) != len(xy):
        raise LocalisationError(f"foot_errors_m: {len(uv)} pixels but {len(xy)} rink positions")
    if np.isnan(He).any():
        return np.full(len(uv), np.nan)
    est, _ = apply_h_w(He, uv)
    return np.asarray(np.linalg.norm(est - xy, axis=1), dtype=np.float64)


@dataclass(frozen=True)
class ClipScores:
    """Localisation scores of one clip (NaN where undefined)."""

    n_frames: int
    coverage: float
    iou_part_mean: float
    iou_whole_mean: float
    foot_median_m: float
    foot_p95_m: float
    n_foot: int


def score_clip(
    H_est: npt.ArrayLike,
    H_true: npt.ArrayLike,
    image_wh: tuple[int, int],
    foot_frame: npt.ArrayLike,
    foot_uv_px: npt.ArrayLike,
    foot_xy_m: npt.ArrayLike,
    rink: RinkTemplate = NHL,
    iou_every: int = 1,
) -> ClipScores:
    """Score estimated homographies (F, 3, 3) (NaN = missing) against the truth (F, 3, 3).

    Foot points: ``foot_frame`` (N,), ``foot_uv_px`` (N, 2), ``foot_xy_m`` (N, 2); points in
    frames without an estimate are left out (coverage accounts for them). IoU is averaged over
    covered frames (every ``iou_every``-th).
    """
    He, Ht = np.asarray(H_est, float), np.asarray(H_true, float)
    if He.shape != Ht.shape or He.ndim != 3:
        raise LocalisationError(f"score_clip: H_est {He.shape} and H_true {Ht.shape} must both be (F, 3, 3)")
    F = len(He)
    usable = ~np.isnan(He).any(axis=(1, 2))
    ip, iw = [], []
    for i in np.flatnonzero(usable)[::iou_every]:
        ip.append(iou_part(He[i], Ht[i], image_wh, rink, step_px=8))
        iw.append(iou_whole(He[i], Ht[i], image_wh, rink, step_m=0.5))
    fr = np.asarray(foot_frame, dtype=np.int64).reshape(-1)
    uv = np.asarray(foot_uv_px, float).reshape(-1, 2)
    xy = np.asarray(foot_xy_m, float).reshape(-1, 2)
    errs: list[float] = []
    for i in np.unique(fr):
        if 0 <= i < F and usable[i]:
            sel = fr == i
            errs.extend(foot_errors_m(He[i], uv[sel], xy[sel]).tolist())
    e = np.asarray(errs)
    return ClipScores(
        n_frames=F,
        coverage=float(usable.mean()) if F else 0.0,
        iou_part_mean=float(np.mean(ip)) if ip else float("nan"),
        iou_whole_mean=float(np.mean(iw)) if iw else float("nan"),
        foot_median_m=float(np.median(e)) if len(e) else float("nan"),
        foot_p95_m=float(np.percentile(e, 95)) if len(e) else float("nan"),
        n_foot=len(e),
    )
