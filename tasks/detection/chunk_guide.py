"""A camera guide for a chunk's no-fit frames, carried from its nearest fit (Round 15, issue 3).

In zoomed-in views the landmark refiner's geometric check often finds no camera fit (too few
landmarks in the frame, or an ambiguous cold start), and then none of the camera-guided steps
runs there: the check's add rule for weak peaks, the circle extremes
(:mod:`tasks.detection.circle_extremes`), hash-mark feet (:mod:`tasks.detection.hash_feet`),
crease apexes (:mod:`tasks.detection.crease_apex`) and the arc refit
(:mod:`tasks.detection.circle_refit`). docs/benchmarks/detection.md Round 15 finds that where a
no-fit zoom frame lies within a few dozen frames of a frame with a fit (98 of 359 such tuning
frames; most of the others are in chunks with no fit at all), the chunk's inter-frame
registrations carry that fit to it well enough to *guide* those steps (median 0.9 px at the
truth landmarks). The refiner itself runs causally, one batch at a time, so
it can carry a fit forward only; this step runs per chunk, after detection and registration, and
carries the nearest fit in either direction.

What the carried camera is used for, and what it is not:

- it is a **guide only**: weak refiner peaks within ``add_px`` of a projection of their group
  become points (:func:`tasks.homography.landmarks_after.add_landmarks_after`, the Round-8 rule),
  and the paint steps measure the painted lines with it as their search window and vanishing
  points. A reported point is always a refiner peak or a paint measurement of this frame, never a
  projection of the carried camera;
- frames with their own fit are left alone (their steps already ran in the refiner);
- a carried camera is at most ``max_age`` registrations from its fit; a failed registration
  (None) breaks the chain.

:func:`carried_guides` carries the fits; with the ``mosaic`` option, a chunk with no fit at all gets
one camera fitted to the mosaic of its refiner points (:func:`mosaic_fit`), carried the same way
(:func:`chunk_guides`); :func:`refine_with_guide` runs the steps on one frame; :func:`guide_chunk`
does all of it for a chunk. Homographies are image→rink (as the check's
``fit_H``); registrations are image ``i−1`` → image ``i`` (as
:class:`tasks.homography.interframe.InterframeTracker` returns them).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate

if TYPE_CHECKING:
    from tasks.detection.landmark_point import LandmarkPointDecodeConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ChunkGuideConfig:
    """Settings of the chunk guide (pixels at 1280 px wide).

    Attributes:
        max_age: a fit is carried at most this many registrations (frames) from its own frame.
        both_ways: carry fits backward (from later frames) as well as forward; the nearer one
            wins, forward on a tie. False: forward only (what a causal refiner could do).
        add_weak: weak refiner peaks ≥ ``min_score`` within ``add_px`` of a projection of their
            group that has no point within ``merge_px`` become points.
        min_score / add_px / merge_px: see ``add_weak``.
        circle_refit: also run the Round-14 arc refit with the carried camera
            (:func:`tasks.detection.circle_refit.refine_refit_extremes`), whether or not the
            decode config turns it on in frames with a fit; it corrects a carried camera that
            has drifted at the large circles.
        circle_refit_options: overrides of :class:`~tasks.detection.circle_refit.CircleRefitConfig`
            for that call (default: the decode config's ``circle_refit_options``).
        mosaic: in a chunk where no frame has a fit, fit one camera to the *mosaic* of the
            chunk's refiner points (:func:`mosaic_fit`: every frame's points ≥ ``mosaic_min_score``
            mapped into the middle frame through the registrations, clustered per group within
            ``mosaic_cluster_px``, clusters seen in ≥ ``mosaic_min_frames`` frames, then the
            identity search of a cold start); that camera is then carried like a fit. False: off.
        mosaic_min_score / mosaic_cluster_px / mosaic_min_frames: see ``mosaic``.
        mosaic_min_inliers / mosaic_max_rmse_m: the mosaic's fit is accepted with at least this
            many inliers and at most this inlier RMS on the ice.
    """

    max_age: int = 45
    both_ways: bool = True
    add_weak: bool = True
    min_score: float = 0.1
    add_px: float = 3.0
    merge_px: float = 3.0
    circle_refit: bool = True
    circle_refit_options: Mapping[str, Any] | None = field(default=None, hash=False)
    mosaic: bool = False
    mosaic_min_score: float = 0.5
    mosaic_cluster_px: float = 8.0
    mosaic_min_frames: int = 5
    mosaic_min_inliers: int = 5
    mosaic_max_rmse_m: float = 0.1

    def __post_init__(self) -> None:
        if int(self.max_age) < 1:
            raise InvalidArgumentError("max_age", self.max_age, "an integer >= 1")
        if not 0.0 <= self.mosaic_min_score <= 1.0:
            raise InvalidArgumentError("mosaic_min_score", self.mosaic_min_score, "a number in [0, 1]")
        if int(self.mosaic_min_frames) < 1:
            raise InvalidArgumentError("mosaic_min_frames", self.mosaic_min_frames, "an integer >= 1")
        if int(self.mosaic_min_inliers) < 4:
            raise InvalidArgumentError("mosaic_min_inliers", self.mosaic_min_inliers, "an integer >= 4")
        for name in ("mosaic_cluster_px", "mosaic_max_rmse_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidArgumentError(name, v, "a finite number > 0")
        if not 0.0 <= self.min_score <= 1.0:
            raise InvalidArgumentError("min_score", self.min_score, "a number in [0, 1]")
        for name in ("add_px", "merge_px"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidArgumentError(name, v, "a finite number > 0")
        if self.circle_refit_options is not None:
            from tasks.detection.circle_refit import CircleRefitConfig

            CircleRefitConfig(**dict(self.circle_refit_options))  # validated here, not at the first frame


def _normalised(H: FloatArray) -> FloatArray | None:
    if not np.isfinite(H).all() or abs(H[2, 2]) < 1e-12:
        return None
    return H / H[2, 2]


def carried_guides(
    fit_H: Sequence[npt.ArrayLike | None],
    registrations: Sequence[npt.ArrayLike | None],
    config: ChunkGuideConfig = ChunkGuideConfig(),
) -> list[tuple[FloatArray | None, int]]:
    """Per frame of a chunk: (the image→rink camera carried to it from its nearest fit, the
    number of registrations it was carried through), or (None, 0) for frames with a fit of their
    own and frames no fit reaches within ``max_age``.

    Args:
        fit_H: per frame, the check's image→rink fit or None.
        registrations: per frame ``i``, the (3, 3) homography image ``i−1`` → image ``i``, or None
            (the first frame, a failed registration: the chain breaks there).
    """
    n = len(fit_H)
    if len(registrations) != n:
        raise InvalidArgumentError("registrations", len(registrations), f"one per frame ({n})")
    fits = [None if h is None else _normalised(np.asarray(h, np.float64).reshape(3, 3)) for h in fit_H]
    regs = [None if m is None else np.asarray(m, np.float64).reshape(3, 3) for m in registrations]
    fwd: list[tuple[FloatArray | None, int]] = [(None, 0)] * n
    cur: FloatArray | None = None
    age = 0
    for i in range(n):
        if fits[i] is not None:
            cur, age = fits[i], 0
            continue
        M = regs[i]
        if cur is not None and M is not None and age < config.max_age:
            try:
                cur, age = _normalised(cur @ np.linalg.inv(M)), age + 1  # image i → i−1 → rink
            except np.linalg.LinAlgError:
                cur, age = None, 0
        else:
            cur, age = None, 0
        fwd[i] = (cur, age) if cur is not None else (None, 0)
    if not config.both_ways:
        return fwd
    out = list(fwd)
    cur, age = None, 0
    for i in range(n - 1, -1, -1):
        if fits[i] is not None:
            cur, age = fits[i], 0
        else:
            if cur is not None and (out[i][0] is None or age < out[i][1]):
                out[i] = (cur, age)
        if i == 0:
            break
        M = regs[i]  # image i−1 → image i
        if cur is not None and M is not None and age < config.max_age:
            cur, age = _normalised(cur @ M), age + 1
        else:
            cur, age = None, 0
    return out


def chunk_guides(
    points: Sequence[LandmarkDetections],
    fit_H: Sequence[npt.ArrayLike | None],
    registrations: Sequence[npt.ArrayLike | None],
    image_wh: tuple[int, int] | None,
    rink: RinkTemplate = NHL,
    config: ChunkGuideConfig = ChunkGuideConfig(),
) -> list[tuple[FloatArray | None, int]]:
    """:func:`carried_guides`, and with ``config.mosaic`` in a chunk where no frame has a fit,
    the :func:`mosaic_fit` camera carried from its reference frame (which gets it at age 0).
    ``image_wh`` None: no mosaic."""
    if not (config.mosaic and image_wh is not None and all(h is None for h in fit_H)):
        return carried_guides(fit_H, registrations, config)
    m = mosaic_fit(points, registrations, image_wh, rink, config)
    if m is None:
        return carried_guides(fit_H, registrations, config)
    ref, H = m
    seeded: list[npt.ArrayLike | None] = [None] * len(fit_H)
    seeded[ref] = H
    out = carried_guides(seeded, registrations, config)
    out[ref] = (H / H[2, 2], 0)
    return out


def to_reference(registrations: Sequence[npt.ArrayLike | None], ref: int) -> list[FloatArray | None]:
    """Per frame ``k`` of a chunk, the homography image ``k`` → image ``ref`` composed from the
    registrations (image ``i−1`` → image ``i``), or None where the chain to ``ref`` is broken."""
    n = len(registrations)
    if not 0 <= ref < n:
        raise InvalidArgumentError("ref", ref, f"a frame index in [0, {n})")
    regs = [None if m is None else np.asarray(m, np.float64).reshape(3, 3) for m in registrations]
    out: list[FloatArray | None] = [None] * n
    out[ref] = np.eye(3)
    for k in range(ref + 1, n):
        prev, R = out[k - 1], regs[k]
        if prev is None or R is None:
            break
        try:
            out[k] = prev @ np.linalg.inv(R)
        except np.linalg.LinAlgError:
            break
    for k in range(ref - 1, -1, -1):
        nxt, R = out[k + 1], regs[k + 1]
        if nxt is None or R is None:
            break
        out[k] = nxt @ R
    return out


def mosaic_fit(
    points: Sequence[LandmarkDetections],
    registrations: Sequence[npt.ArrayLike | None],
    image_wh: tuple[int, int],
    rink: RinkTemplate = NHL,
    config: ChunkGuideConfig = ChunkGuideConfig(),
) -> tuple[int, FloatArray] | None:
    """One camera for a chunk without any fit: (the reference frame, its image→rink homography)
    fitted to the mosaic of the chunk's refiner points, or None.

    Every frame's points ≥ ``mosaic_min_score`` are mapped into the middle frame through the
    registrations; per group, points within ``mosaic_cluster_px`` of the strongest unclustered
    one form a cluster, and clusters with ≥ ``mosaic_min_frames`` members become one point each
    (their median). A panning zoomed-in view shows a few landmarks per frame but more over a
    chunk. :func:`tasks.homography.measure.measure_frame` then resolves identities by a cold start
    (the refiner check's identity search, distinct points ≥ 6 px apart) and fits; the fit is kept
    with ≥ ``mosaic_min_inliers`` inliers and RMS ≤ ``mosaic_max_rmse_m``."""
    from tasks.detection.landmark_refine import _REFINE_IDENTITY
    from tasks.homography.measure import MeasureConfig, measure_frame

    n = len(points)
    if n == 0:
        return None
    ref = n // 2
    to_ref = to_reference(registrations, ref)
    uv, score, group = [], [], []
    for d, M in zip(points, to_ref, strict=True):
        if M is None or not len(d):
            continue
        keep = np.flatnonzero(d.score >= config.mosaic_min_score)
        if not len(keep):
            continue
        q = np.c_[d.uv[keep].astype(np.float64), np.ones(len(keep))] @ M.T
        with np.errstate(divide="ignore", invalid="ignore"):
            p = q[:, :2] / q[:, 2:3]
        ok = np.isfinite(p).all(axis=1)
        uv.append(p[ok])
        score.append(d.score[keep][ok])
        group.append(np.asarray(d.group)[keep][ok])
    if not uv:
        return None
    all_uv, all_s, all_g = np.concatenate(uv), np.concatenate(score), np.concatenate(group)
    px = image_wh[0] / 1280.0
    c_uv: list[FloatArray] = []
    c_s: list[float] = []
    c_g: list[str] = []
    for g in sorted(set(all_g.tolist())):
        sel = all_g == g
        q, w = all_uv[sel], all_s[sel]
        used = np.zeros(len(q), bool)
        for i in np.argsort(-w, kind="stable"):
            if used[i]:
                continue
            near = ~used & (np.hypot(*(q - q[i]).T) <= config.mosaic_cluster_px * px)
            if int(near.sum()) >= config.mosaic_min_frames:
                c_uv.append(np.median(q[near], axis=0))
                c_s.append(float(w[near].mean()))
                c_g.append(g)
            used |= near
    if len(c_uv) < config.mosaic_min_inliers:
        return None
    lm = LandmarkDetections(np.asarray(c_uv, np.float32), np.asarray(c_s, np.float32), np.asarray(c_g))
    mcfg = MeasureConfig(identity=_REFINE_IDENTITY, min_distinct_px=6.0)
    fit = measure_frame(lm, rink, None, image_wh=image_wh, config=mcfg, allow_cold_start=True)
    if fit.H is None or fit.n_inliers < config.mosaic_min_inliers or not fit.reproj_rmse_m <= config.mosaic_max_rmse_m:
        return None
    return ref, np.asarray(fit.H, np.float64)


def refine_with_guide(
    image_bgr: npt.NDArray[np.uint8],
    points: LandmarkDetections,
    weak: LandmarkDetections | None,
    guide_H: npt.ArrayLike | None,
    rink: RinkTemplate = NHL,
    decode: LandmarkPointDecodeConfig | None = None,
    config: ChunkGuideConfig = ChunkGuideConfig(),
) -> LandmarkDetections:
    """One no-fit frame's points after the camera-guided steps with the carried camera
    ``guide_H`` (image→rink): the add rule for ``weak`` peaks (``config.add_weak``), then the
    paint steps that ``decode`` turns on, in the refiner's order (circle extremes, hash feet,
    crease apexes, spot centres, local extremes), each with its decode options, then the arc
    refit (``config.circle_refit``). ``decode`` None: the shipped manifest's decoding
    (:func:`tasks.detection.landmark_point.load_point_manifest`). Unchanged when ``guide_H`` is None."""
    from tasks.detection import circle_extremes as ce
    from tasks.detection import circle_refit as cr
    from tasks.detection import crease_apex as ca
    from tasks.detection import hash_feet as hf
    from tasks.detection import local_extremes as le
    from tasks.detection import spot_centre as sc
    from tasks.detection.landmark_point import LandmarkPointDecodeConfig, load_point_manifest

    if guide_H is None:
        return points
    G = np.asarray(guide_H, np.float64).reshape(3, 3)
    if decode is None:
        decode = LandmarkPointDecodeConfig(**load_point_manifest().get("decode", {}))
    d = points
    if config.add_weak and weak is not None and len(weak):
        from tasks.homography.landmarks_after import AfterLocalisationConfig, add_landmarks_after

        acfg = AfterLocalisationConfig(min_score=config.min_score, px=config.add_px, merge_px=config.merge_px)
        d = add_landmarks_after(d, weak, G, (image_bgr.shape[1], image_bgr.shape[0]), rink, acfg)
    if decode.circle_extremes:
        d = ce.refine_circle_extremes(image_bgr, d, G, rink, ce.CircleExtremeConfig(**dict(decode.circle_extremes_options)))
    if decode.hash_feet:
        d = hf.refine_hash_feet(image_bgr, d, G, rink, hf.HashFootConfig(**dict(decode.hash_feet_options)))
    if decode.crease_apexes:
        d = ca.refine_crease_apexes(image_bgr, d, G, rink, ca.CreaseApexConfig(**dict(decode.crease_apex_options)))
    if decode.spot_centres:
        d = sc.refine_spots(image_bgr, d, G, rink, sc.SpotCentreConfig(**dict(decode.spot_centre_options)))
    if decode.local_extremes:
        d = le.refine_local_extremes(image_bgr, d, G, rink, le.LocalExtremeConfig(**dict(decode.local_extremes_options)))
    if config.circle_refit:
        opts = config.circle_refit_options if config.circle_refit_options is not None else dict(decode.circle_refit_options)
        d = cr.refine_refit_extremes(image_bgr, d, G, rink, cr.CircleRefitConfig(**dict(opts)))
    return d


def guide_chunk(
    images: Sequence[npt.NDArray[np.uint8] | None],
    points: Sequence[LandmarkDetections],
    weak: Sequence[LandmarkDetections | None],
    fit_H: Sequence[npt.ArrayLike | None],
    registrations: Sequence[npt.ArrayLike | None],
    rink: RinkTemplate = NHL,
    decode: LandmarkPointDecodeConfig | None = None,
    config: ChunkGuideConfig = ChunkGuideConfig(),
) -> list[LandmarkDetections]:
    """A chunk's points with :func:`refine_with_guide` applied to each frame without a fit that
    a fit reaches (:func:`carried_guides`); other frames, and frames whose image is None, are
    returned unchanged. All sequences have one entry per frame, in order."""
    n = len(points)
    for name, seq in (("images", images), ("weak", weak), ("fit_H", fit_H)):
        if len(seq) != n:
            raise InvalidArgumentError(name, len(seq), f"one per frame ({n})")
    wh = next(((int(im.shape[1]), int(im.shape[0])) for im in images if im is not None), None)
    guides = chunk_guides(points, fit_H, registrations, wh, rink, config)
    out = list(points)
    for i, (G, _age) in enumerate(guides):
        img = images[i]
        if G is None or img is None or fit_H[i] is not None:
            continue
        out[i] = refine_with_guide(img, points[i], weak[i], G, rink, decode, config)
    return out
