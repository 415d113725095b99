"""Landmarks after localisation (Round 8): weak refiner peaks confirmed by the chunk's homography.

The landmark point refiner (:mod:`tasks.detection.landmark_point`) sees most landmarks it misses,
but below its threshold (docs/benchmarks/detection.md, Round 7: 269 of 527 misses are peaks
0.1–0.3 within 3 px of the truth). Inside the detector a weak peak can only be checked against a
camera fitted to that one frame, which zoomed-in views seldom allow. The localisation stage
(:func:`tasks.homography.localize_chunk`) knows a homography for nearly every frame of a chunk —
measured, or carried from an earlier frame through the inter-frame registrations. This step uses
it: for each frame, the template landmarks are projected with the frame's homography and a weak
peak of the right group within ``px`` of a projection that has no point yet becomes a point
(one per projection, nearest first). Optionally points far from every projection of their group
are dropped (only under a well-supported measured fit), and the chunk is measured again with the
added points (:func:`after_chunk` with ``refit``).

Projections never become points; only refiner peaks do. Pixel settings are at 1280 px wide.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tasks.detection.landmark_point import nearest_first_matches
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.homography.chunk import ChunkLocalisation, measure_chunk
from tasks.homography.identity import catalogue
from tasks.homography.measure import MeasureConfig
from tasks.rink import NHL, RinkTemplate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class AfterLocalisationConfig:
    """Settings of :func:`add_landmarks_after` (px at 1280 px wide). The defaults are Round 8's
    choice on the tuning sets (docs/benchmarks/detection.md): add weak peaks ≥ 0.1 within 3 px,
    snap within 8 px in frames measured with ≥ 8 inliers, carry homographies both ways.

    Attributes:
        min_score: weakest refiner peak that may become a point.
        px: a peak becomes a point within this distance of a projection of its group.
        merge_px: a projection with a point of its group within this distance is taken.
        use_measured: a frame's own measured homography is used when it has ≥ ``min_inliers``
            inliers and RMS ≤ ``max_rmse_m``.
        use_carried: otherwise the homography carried to the frame through the registrations,
            when it is at most ``max_carry_age`` registrations old.
        min_inliers / max_rmse_m / max_carry_age: see above.
        drop_px: when set, a point farther than this from every projection of its group is
            dropped — only in frames measured with ≥ ``drop_min_inliers`` inliers. None: off.
        drop_min_inliers: see ``drop_px``.
        replace_px: when set, a point of the group farther than ``merge_px`` but within this
            distance of a projection where a weak peak is added is removed (the peak replaces
            it: the refiner's own point sat a few px off the landmark). None: off.
        snap_px: when set, in frames measured with ≥ ``snap_min_inliers`` inliers (RMS ≤
            ``max_rmse_m``), a point (or weak peak ≥ ``min_score``) of a group within this
            distance of a projection of that group moves onto the projection (one per
            projection, nearest first): the fitted homography places landmarks more exactly
            than single detections (motion blur). The detection decides *that* there is a
            landmark, the chunk's geometry *where*. None: off.
        snap_min_inliers: see ``snap_px``.
        backward: frames before the chunk's first trusted homography (and between trusted
            ones) also take the next trusted one carried back through the registrations
            (chunk-wide; within ``max_carry_age``); the forward-carried one is preferred.
        refit: :func:`after_chunk` measures the chunk again with the added points and runs the
            step once more with those homographies.
    """

    min_score: float = 0.1
    px: float = 3.0
    merge_px: float = 3.0
    use_measured: bool = True
    use_carried: bool = True
    min_inliers: int = 4
    max_rmse_m: float = 0.3
    max_carry_age: int = 90
    drop_px: float | None = None
    drop_min_inliers: int = 10
    replace_px: float | None = None
    snap_px: float | None = 8.0
    snap_min_inliers: int = 8
    backward: bool = True
    refit: bool = False

    def __post_init__(self) -> None:
        if not 0.0 < self.min_score < 1.0:
            raise InvalidArgumentError("min_score", self.min_score, "a number in (0, 1)")
        for name in ("px", "merge_px", "max_rmse_m"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(name, getattr(self, name), "a number > 0")
        for name in ("drop_px", "replace_px", "snap_px"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise InvalidArgumentError(name, v, "None or a number > 0")
        if self.min_inliers < 4 or self.drop_min_inliers < 4 or self.snap_min_inliers < 4:
            raise InvalidArgumentError("min_inliers", (self.min_inliers, self.drop_min_inliers), "integers >= 4")
        if self.max_carry_age < 0:
            raise InvalidArgumentError("max_carry_age", self.max_carry_age, "an integer >= 0")


def frame_homographies(loc: ChunkLocalisation, config: AfterLocalisationConfig) -> list[tuple[FloatArray | None, bool, bool]]:
    """Per frame of ``loc``: the homography the step trusts (or None), whether it is the
    frame's own measurement with ≥ ``drop_min_inliers`` inliers (``drop_px`` may act) and with
    ≥ ``snap_min_inliers`` (``snap_px`` may act)."""
    out: list[tuple[FloatArray | None, bool, bool]] = []
    n = len(loc.measured)
    priors = loc.prior if len(loc.prior) == n else [None] * n
    ages = loc.prior_age if len(loc.prior_age) == n else [0] * n
    own = [m.H is not None and m.n_inliers >= config.min_inliers and m.reproj_rmse_m <= config.max_rmse_m
           for m in loc.measured]
    for m, ok, p, age in zip(loc.measured, own, priors, ages, strict=True):
        if config.use_measured and ok:
            out.append((m.H, m.n_inliers >= config.drop_min_inliers, m.n_inliers >= config.snap_min_inliers))
        elif config.use_carried and p is not None and age <= config.max_carry_age:
            out.append((p, False, False))
        else:
            out.append((None, False, False))
    if config.backward and config.use_carried:
        # H_{i-1} = H_i @ M_i (M_i: image i-1 → image i): carry the next trusted homography back
        nxt: FloatArray | None = None
        age = 0
        for i in range(n - 1, -1, -1):
            if config.use_measured and own[i]:
                nxt, age = loc.measured[i].H, 0
            elif out[i][0] is None and nxt is not None and age <= config.max_carry_age:
                out[i] = (nxt, False, False)
            if i > 0:
                M = loc.interframe[i] if i < len(loc.interframe) else None
                if nxt is not None and M is not None:
                    c = nxt @ M
                    nxt, age = c / c[2, 2], age + 1
                else:
                    nxt, age = None, 0
    return out


def _project(H: FloatArray, xy: FloatArray, image_wh: tuple[int, int]) -> FloatArray:
    """Rink points (L, 2) → image pixels (L, 2) through the inverse of image→rink ``H`` (NaN
    where a point lies on or beyond the horizon: its image point would map back with the
    opposite sign of w from the bottom centre of the image, which shows the ice)."""
    Hi = np.linalg.inv(H)
    q = np.c_[xy, np.ones(len(xy))] @ Hi.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = q[:, :2] / q[:, 2:3]
    # H @ (u, v, 1) of a projected point = (x, y, 1) / q_w: in front of the camera where q_w has
    # the sign of w at a pixel surely on the ice
    w_ice = float(H[2] @ np.array([image_wh[0] / 2.0, image_wh[1] - 1.0, 1.0]))
    bad = ~np.isfinite(uv).all(axis=1) | ~(q[:, 2] * w_ice > 0)
    uv[bad] = np.nan
    return np.asarray(uv, np.float64)


def add_landmarks_after(
    landmarks: LandmarkDetections,
    weak: LandmarkDetections | None,
    H: npt.ArrayLike | None,
    image_wh: tuple[int, int],
    rink: RinkTemplate = NHL,
    config: AfterLocalisationConfig = AfterLocalisationConfig(),
    allow_drop: bool = False,
    allow_snap: bool = False,
) -> LandmarkDetections:
    """One frame: ``landmarks`` plus the ``weak`` peaks (≥ ``min_score``) that lie within
    ``px`` of a projection (through image→rink ``H``) of a template landmark of their group
    that has no point within ``merge_px``; with ``allow_drop`` and ``drop_px``, minus the points
    farther than that from every projection of their group; with ``allow_snap`` and
    ``snap_px``, points near a projection moved onto it (see :class:`AfterLocalisationConfig`).
    Sorted by score; unchanged when ``H`` is None."""
    if H is None:
        return landmarks
    Hm = np.asarray(H, np.float64)
    W, Hh = int(image_wh[0]), int(image_wh[1])
    s = W / 1280.0
    cat = catalogue(rink)
    puv = _project(Hm, cat.xy, (W, Hh))
    margin = config.px * s
    inimg = np.isfinite(puv).all(axis=1) & (puv[:, 0] >= -margin) & (puv[:, 0] < W + margin) \
        & (puv[:, 1] >= -margin) & (puv[:, 1] < Hh + margin)
    puv, pgr = puv[inimg], np.asarray(cat.group_of)[inimg]
    base = landmarks
    if allow_drop and config.drop_px is not None and len(base):
        d = _dist(base, puv, pgr)
        base = base[np.flatnonzero(d.min(axis=1, initial=np.inf) <= config.drop_px * s)]
    if allow_snap and config.snap_px is not None:
        return _snap(base, weak, puv, pgr, config, s)
    if weak is None or not len(weak) or not len(puv):
        return base if base is landmarks else _sorted(base)
    w = weak[np.flatnonzero(weak.score >= config.min_score)]
    if not len(w):
        return base if base is landmarks else _sorted(base)
    taken: npt.NDArray[np.bool_] = np.asarray((_dist(base, puv, pgr) <= config.merge_px * s).any(axis=0), bool) \
        if len(base) else np.zeros(len(puv), bool)
    dw = np.where(~taken[None, :], _dist(w, puv, pgr), np.inf)
    add, used = nearest_first_matches(dw, config.px * s)
    if not add.any():
        return base if base is landmarks else _sorted(base)
    if config.replace_px is not None and len(base):
        proj = np.fromiter(used, np.int64)
        d = _dist(base, puv[proj], pgr[proj])
        off = ((d > config.merge_px * s) & (d <= config.replace_px * s)).any(axis=1)
        base = base[np.flatnonzero(~off)]
    extra = w[np.flatnonzero(add)]
    return _sorted(LandmarkDetections(
        np.concatenate([base.uv, extra.uv]), np.concatenate([base.score, extra.score]),
        np.concatenate([np.asarray(base.group, dtype=str), np.asarray(extra.group, dtype=str)]),
        np.concatenate([np.asarray(base.name, dtype=str), np.asarray(extra.name, dtype=str)]),
    ))


def after_chunk(
    landmarks: Sequence[LandmarkDetections],
    weak: Sequence[LandmarkDetections | None] | None,
    loc: ChunkLocalisation,
    image_wh: tuple[int, int],
    rink: RinkTemplate = NHL,
    config: AfterLocalisationConfig = AfterLocalisationConfig(),
    *,
    prev_H: npt.ArrayLike | None = None,
    first_has_prev: bool = False,
    measure_config: MeasureConfig = MeasureConfig(),
) -> tuple[list[LandmarkDetections], ChunkLocalisation]:
    """The step over a chunk localised by :func:`tasks.homography.localize_chunk`: the
    landmarks each frame keeps, and the localisation (measured again with them when
    ``config.refit``; else ``loc``). ``prev_H`` / ``first_has_prev``: as given to
    ``localize_chunk`` (used by the refit)."""
    if len(landmarks) != len(loc.measured) or (weak is not None and len(weak) != len(landmarks)):
        raise InvalidArgumentError("landmarks", len(landmarks), f"one list per frame of the chunk ({len(loc.measured)})")
    ws: Sequence[LandmarkDetections | None] = weak if weak is not None else [None] * len(landmarks)

    def once(lc: ChunkLocalisation) -> list[LandmarkDetections]:
        return [add_landmarks_after(lm, wk, H, image_wh, rink, config, allow_drop=drop, allow_snap=snap)
                for lm, wk, (H, drop, snap) in zip(landmarks, ws, frame_homographies(lc, config), strict=True)]

    out = once(loc)
    if not config.refit:
        return out, loc
    loc2 = measure_chunk(out, loc.interframe, rink, image_wh=image_wh, prev_H=prev_H, first_has_prev=first_has_prev,
                         measure_config=measure_config)
    loc2 = ChunkLocalisation(loc2.measured, loc2.interframe, loc.last_gray, loc2.last_H, loc2.prior, loc2.prior_age)
    return once(loc2), loc2


def _snap(base: LandmarkDetections, weak: LandmarkDetections | None, puv: FloatArray, pgr: npt.NDArray[np.str_],
          config: AfterLocalisationConfig, s: float) -> LandmarkDetections:
    """Points (then weak peaks ≥ ``min_score``) within ``snap_px`` of a same-group projection
    moved onto it, one per projection, nearest pairs first; the other points stay as they are."""
    pool = base
    nb = len(base)
    if weak is not None and len(weak):
        w = weak[np.flatnonzero(weak.score >= config.min_score)]
        pool = LandmarkDetections(np.concatenate([base.uv, w.uv]), np.concatenate([base.score, w.score]),
                                  np.concatenate([np.asarray(base.group, dtype=str), np.asarray(w.group, dtype=str)]),
                                  np.concatenate([np.asarray(base.name, dtype=str), np.asarray(w.name, dtype=str)]))
    if not len(pool) or not len(puv):
        return base
    d = _dist(pool, puv, pgr)
    # points of the frame's own set pair first, weak peaks only with projections left over
    key = d + np.where(np.arange(len(pool)) < nb, 0.0, 1e6)[:, None]
    a, b = np.nonzero(d <= float(config.snap_px or 0.0) * s)
    uv = pool.uv.copy()
    keep = np.zeros(len(pool), bool)
    keep[:nb] = True
    used_p: set[int] = set()
    used_q: set[int] = set()
    for j in np.argsort(key[a, b], kind="stable"):
        i, q = int(a[j]), int(b[j])
        if i in used_p or q in used_q:
            continue
        used_p.add(i)
        used_q.add(q)
        uv[i] = puv[q]
        keep[i] = True
    idx = np.flatnonzero(keep)
    return _sorted(LandmarkDetections(uv[idx], pool.score[idx], np.asarray(pool.group)[idx], np.asarray(pool.name)[idx]))


def _dist(pts: LandmarkDetections, puv: FloatArray, pgr: npt.NDArray[np.str_]) -> FloatArray:
    """(N, P) pixel distance of each point to each projection of its group (inf across groups)."""
    d = np.hypot(pts.uv[:, None, 0] - puv[None, :, 0], pts.uv[:, None, 1] - puv[None, :, 1])
    return np.asarray(np.where(np.asarray(pts.group)[:, None] == pgr[None, :], d, np.inf), np.float64)


def _sorted(p: LandmarkDetections) -> LandmarkDetections:
    return p[np.argsort(-p.score, kind="stable")]
