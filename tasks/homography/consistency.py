"""Camera-centre consistency: a per-frame check that a homography belongs to the game's camera.

A broadcast or rink-side camera stands still: it pans, tilts and zooms about one point. Each
frame's image→rink homography, decomposed with square pixels and the principal point at the
image centre (:func:`tasks.homography.geometry.decompose_batch`, the model of the camera fit
and of the oracle), gives a camera centre. A wrong fit (a mirrored circle, a 4-point cold start
built from duplicate detections, a zoomed view that drifted along its optical axis) puts that
centre metres away from where the other frames put it, while the landmark residuals of the fit
can look fine (docs/benchmarks/homography.md, Round 10: the ``frames`` table's ``n_inliers`` and
``reproj_rmse_m`` do not separate them).

:func:`camera_centres` decomposes a clip's homographies; :func:`centre_deviation` compares each
frame's centre with the median centre of the *measured* frames within a sliding window (a
running median, so a feed that cuts to another camera re-centres after half a window). The
deviation is stored per frame in the ``frames`` table (``camera_dev_m``) with the centre itself,
and the warehouse view ``suspect_frames`` lists frames above a threshold.

This is the project's own check (no library computes it); the decomposition is the closed form
already used by the camera prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.homography.geometry import decompose_batch

FloatArray = npt.NDArray[np.float64]

#: Frames whose camera centre is further than this from the window's median centre are
#: listed by the warehouse view ``suspect_frames`` (docs/benchmarks/homography.md, Round 11).
SUSPECT_DEV_M = 3.0


@dataclass(frozen=True)
class CentreCheckConfig:
    """Settings of :func:`centre_deviation`.

    Attributes:
        window_frames: half-width of the sliding window, in frames (default 300 = 10 s at 30 fps).
        min_reference: fewest measured frames with a centre needed in the window for a
            reference; with fewer the deviation is NaN (unknown).
    """

    window_frames: int = 300
    min_reference: int = 5

    def __post_init__(self) -> None:
        if int(self.window_frames) < 1:
            raise ValueError(f"CentreCheckConfig.window_frames must be >= 1, got {self.window_frames}")
        if int(self.min_reference) < 1:
            raise ValueError(f"CentreCheckConfig.min_reference must be >= 1, got {self.min_reference}")


def camera_centres(H_i2r: npt.ArrayLike, image_wh: tuple[int, int]) -> FloatArray:
    """(F, 3) camera centres (x, y, z in rink metres) of image→rink homographies.

    NaN rows where the homography is missing (NaN), singular, or has no pinhole camera with the
    principal point at the image centre.
    """
    H = np.asarray(H_i2r, dtype=np.float64).reshape(-1, 3, 3)
    out = np.full((len(H), 3), np.nan)
    ok = np.isfinite(H).all(axis=(1, 2))
    if not ok.any():
        return out
    idx = np.flatnonzero(ok)
    with np.errstate(all="ignore"):
        det = np.linalg.det(H[idx])
    idx = idx[np.isfinite(det) & (np.abs(det) > 1e-300)]
    if len(idx) == 0:
        return out
    p = decompose_batch(np.linalg.inv(H[idx]), image_wh)
    c = np.stack([p["x_m"], p["y_m"], p["z_m"]], axis=1)
    good = np.isfinite(p["focal_px"]) & np.isfinite(c).all(axis=1)
    out[idx[good]] = c[good]
    return out


def centre_deviation(
    centres: npt.ArrayLike,
    reference: npt.ArrayLike,
    config: CentreCheckConfig | None = None,
) -> FloatArray:
    """(F,) distance (m) of each frame's camera centre from the window's median centre.

    Args:
        centres: (F, 3) from :func:`camera_centres`.
        reference: (F,) bool, the frames whose centres form the reference (the measured ones;
            propagated frames inherit their measured frame's camera and are only checked).
        config: window and minimum reference count.
    Returns:
        NaN where the frame has no centre or its window holds fewer than ``min_reference``
        reference frames with a centre.
    """
    cfg = config or CentreCheckConfig()
    C = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(reference, dtype=bool).reshape(-1)
    if len(ref) != len(C):
        raise ValueError(f"centre_deviation: {len(C)} centres but {len(ref)} reference flags")
    has = np.isfinite(C).all(axis=1)
    ref_idx = np.flatnonzero(ref & has)
    out = np.full(len(C), np.nan)
    if len(ref_idx) < cfg.min_reference:
        return out
    w = int(cfg.window_frames)
    lo = np.searchsorted(ref_idx, np.arange(len(C)) - w, side="left")
    hi = np.searchsorted(ref_idx, np.arange(len(C)) + w, side="right")
    cache: dict[tuple[int, int], FloatArray] = {}
    for i in np.flatnonzero(has):
        a, b = int(lo[i]), int(hi[i])
        if b - a < cfg.min_reference:
            continue
        med = cache.get((a, b))
        if med is None:
            med = np.median(C[ref_idx[a:b]], axis=0)
            cache[(a, b)] = med
        out[i] = float(np.linalg.norm(C[i] - med))
    return out
