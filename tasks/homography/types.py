"""Data types of the localisation stage (CONTRACTS §3).

``FrameHomography`` is one frame's measurement (from landmarks only); ``HomographySeries`` is
the whole clip after temporal stabilisation. Homographies map full-resolution image pixels
(u right, v down) to rink metres (:mod:`tasks.rink`) and are normalised so that ``H[2, 2] = 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from tasks.errors import HomographyError

FloatArray = npt.NDArray[np.float64]


class LocalisationError(HomographyError, ValueError):
    """Localisation input is malformed (wrong shapes, lengths or parameter values)."""


class FrameStatus(StrEnum):
    """How a frame's homography in a :class:`HomographySeries` was obtained."""

    MEASURED = "measured"  # from this frame's landmarks (fused with its neighbours)
    PROPAGATED = "propagated"  # from a measured frame through inter-frame registration
    INTERPOLATED = "interpolated"  # between two measured frames, no usable registration
    MISSING = "missing"  # no usable homography


STATUSES: tuple[str, ...] = tuple(s.value for s in FrameStatus)


def _check_h(name: str, H: npt.ArrayLike | None) -> FloatArray | None:
    if H is None:
        return None
    arr = np.asarray(H, dtype=np.float64)
    if arr.shape != (3, 3):
        raise LocalisationError(f"{name}: expected a 3×3 homography, got shape {arr.shape}")
    if not np.isfinite(arr).all() or abs(arr[2, 2]) < 1e-12:
        raise LocalisationError(f"{name}: homography must be finite with H[2,2] != 0, got {arr.tolist()}")
    return arr / arr[2, 2]


@dataclass(frozen=True)
class CameraPose:
    """A pinhole camera recovered from an image→rink homography (principal point at the centre).

    Angles follow :class:`tasks.synth.camera.Camera`: ``pan_rad`` 0 looks across the rink (+y),
    positive turns towards +x; ``tilt_rad`` > 0 looks down; ``roll_rad`` 0 keeps the horizon level.
    """

    x_m: float
    y_m: float
    z_m: float
    pan_rad: float
    tilt_rad: float
    roll_rad: float
    focal_px: float

    def __post_init__(self) -> None:
        vals = [self.x_m, self.y_m, self.z_m, self.pan_rad, self.tilt_rad, self.roll_rad, self.focal_px]
        if not all(math.isfinite(v) for v in vals):
            raise LocalisationError(f"CameraPose: all fields must be finite, got {vals}")
        if self.focal_px <= 0:
            raise LocalisationError(f"CameraPose: focal_px must be positive, got {self.focal_px}")


@dataclass(frozen=True)
class CameraPrior:
    """Where a broadcast camera can plausibly be; hypotheses outside are rejected.

    Defaults fit a main camera in the stands on the near side (``y < 0``) near centre ice, as
    in DESIGN §5. Focal bounds are multiples of the image width.
    """

    x_range_m: tuple[float, float] = (-20.0, 20.0)
    #: camera ``y``: behind the near boards (the upper bound is added to ``-width/2``)
    y_behind_boards_m: tuple[float, float] = (0.0, 45.0)
    z_range_m: tuple[float, float] = (2.5, 45.0)
    tilt_range_rad: tuple[float, float] = (0.02, 1.4)
    max_abs_roll_rad: float = 0.12
    focal_range_w: tuple[float, float] = (0.3, 20.0)
    #: how far the recovered rotation columns may be from orthonormal (noise makes them inexact)
    max_ortho_err: float = 0.2
    #: where the optical axis meets the ice: at most this far (m) behind the near boards or
    #: beyond the end boards (None = not checked, the default here). A broadcast camera looks
    #: at the play; Round 10's wrong zoom fits looked 15 m into the near stands
    #: (:data:`tasks.homography.chunk.CHUNK_PRIOR` sets it for the chunk stage).
    aim_margin_m: float | None = None

    def __post_init__(self) -> None:
        if self.aim_margin_m is not None and not (math.isfinite(self.aim_margin_m) and self.aim_margin_m >= 0):
            raise LocalisationError(f"CameraPrior.aim_margin_m must be None or finite and >= 0, got {self.aim_margin_m}")
        for name in ("x_range_m", "y_behind_boards_m", "z_range_m", "tilt_range_rad", "focal_range_w"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise LocalisationError(f"CameraPrior.{name}: expected (low, high) with low < high, got {(lo, hi)}")
        if not self.max_abs_roll_rad > 0:
            raise LocalisationError(f"CameraPrior.max_abs_roll_rad must be positive, got {self.max_abs_roll_rad}")


@dataclass(frozen=True)
class FrameHomography:
    """One frame's landmark-based measurement.

    Attributes:
        H: (3, 3) image px → rink m, or None when no usable estimate exists.
        n_landmarks: landmark detections given for the frame.
        n_inliers: correspondences consistent with ``H`` (0 without ``H``).
        reproj_rmse_m: RMS distance (m, on the ice) between inlier landmarks mapped through ``H``
            and their template positions (NaN without ``H``).
        uv_px: (K, 2) inlier image points; xy_m: (K, 2) their template positions;
        names: (K,) their resolved instance names.
        reason: why ``H`` is None (or "" when it is set).
        camera: the decomposed camera, when the image size was known.
    """

    H: FloatArray | None
    n_landmarks: int
    n_inliers: int = 0
    reproj_rmse_m: float = math.nan
    uv_px: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    xy_m: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    names: tuple[str, ...] = ()
    reason: str = ""
    camera: CameraPose | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "H", _check_h("FrameHomography.H", self.H))
        uv = np.asarray(self.uv_px, dtype=np.float64).reshape(-1, 2)
        xy = np.asarray(self.xy_m, dtype=np.float64).reshape(-1, 2)
        if len(uv) != len(xy) or len(self.names) not in (0, len(uv)):
            raise LocalisationError(
                f"FrameHomography: uv_px ({len(uv)}), xy_m ({len(xy)}) and names ({len(self.names)}) differ in length"
            )
        if self.n_landmarks < 0 or self.n_inliers < 0 or self.n_inliers > max(self.n_landmarks, len(uv)):
            raise LocalisationError(
                f"FrameHomography: need 0 <= n_inliers <= n_landmarks, got n_inliers={self.n_inliers}, "
                f"n_landmarks={self.n_landmarks}"
            )
        if self.H is None and self.n_inliers:
            raise LocalisationError(f"FrameHomography: n_inliers={self.n_inliers} without a homography")
        object.__setattr__(self, "uv_px", uv)
        object.__setattr__(self, "xy_m", xy)
        object.__setattr__(self, "names", tuple(self.names))

    @classmethod
    def none(cls, n_landmarks: int, reason: str) -> FrameHomography:
        """A frame without a usable measurement, saying why."""
        return cls(H=None, n_landmarks=n_landmarks, reason=reason)


@dataclass(frozen=True)
class HomographySeries:
    """The stabilised homographies of a whole clip.

    Attributes:
        H: (F, 3, 3) float64 image px → rink m; NaN where ``status == "missing"``.
        status: (F,) one of :data:`STATUSES`.
        n_landmarks, n_inliers: (F,) int32 from the per-frame measurements.
        reproj_rmse_m: (F,) float64 of the per-frame measurements (NaN where none).
        sigma_m: (F,) float64 estimated 1-σ position uncertainty (m) of the stabilised estimate
            on the ice near the image centre (NaN where missing).
    """

    H: FloatArray
    status: npt.NDArray[np.str_]
    n_landmarks: npt.NDArray[np.int32]
    n_inliers: npt.NDArray[np.int32]
    reproj_rmse_m: FloatArray
    sigma_m: FloatArray

    def __post_init__(self) -> None:
        H = np.asarray(self.H, dtype=np.float64)
        if H.ndim != 3 or H.shape[1:] != (3, 3):
            raise LocalisationError(f"HomographySeries.H: expected shape (F, 3, 3), got {H.shape}")
        F = len(H)
        status = np.asarray(self.status, dtype="<U12").reshape(-1)
        arrays = {
            "status": status,
            "n_landmarks": np.asarray(self.n_landmarks, dtype=np.int32).reshape(-1),
            "n_inliers": np.asarray(self.n_inliers, dtype=np.int32).reshape(-1),
            "reproj_rmse_m": np.asarray(self.reproj_rmse_m, dtype=np.float64).reshape(-1),
            "sigma_m": np.asarray(self.sigma_m, dtype=np.float64).reshape(-1),
        }
        for name, arr in arrays.items():
            if len(arr) != F:
                raise LocalisationError(f"HomographySeries.{name}: expected length {F} (frames), got {len(arr)}")
        bad = sorted(set(status.tolist()) - set(STATUSES))
        if bad:
            raise LocalisationError(f"HomographySeries.status: unknown value(s) {bad}; allowed: {list(STATUSES)}")
        missing = status == FrameStatus.MISSING.value
        if np.isnan(H[~missing]).any():
            raise LocalisationError("HomographySeries.H: NaN in a frame whose status is not 'missing'")
        object.__setattr__(self, "H", H)
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.H)

    @property
    def usable(self) -> npt.NDArray[np.bool_]:
        """(F,) whether the frame has a homography."""
        return np.asarray(self.status != FrameStatus.MISSING.value)

    @property
    def coverage(self) -> float:
        """Share of frames with a homography (0 for an empty series)."""
        return float(self.usable.mean()) if len(self) else 0.0
