"""The per-game pipeline as plain functions over files (no Prefect import, testable directly).

The Prefect tasks in :mod:`flows.game` are one-line wrappers around these. Each function takes
paths and small values and writes its result to a file in the content-addressed cache
(:class:`flows.store.ChunkCache`), returning the path — never arrays — so results travel between
tasks, threads, processes and Dask workers as file names.

Stages come from the stage packages in ``tasks/`` (CONTRACTS.md). They land independently;
:func:`stage_availability` reports which ones can be imported right now, and a missing one is
simply absent from the run (its outputs are not written), never replaced by a stand-in.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from flows.store import ChunkCache, atomic_path
from tasks.config import PipelineConfig
from tasks.errors import RinkflowError
from tasks.video import FrameRange, read_frames

REPO_ROOT = Path(__file__).resolve().parents[1]

#: stage → candidate ("module", "attribute") of the real function / factory it needs, in order
STAGE_FUNCTIONS: dict[str, tuple[tuple[str, str], ...]] = {
    "person_detection": (("tasks.detection.base", "get_detector"),),
    "landmark_detection": (("tasks.detection.base", "get_landmark_detector"),),
    "localize_chunk": (("tasks.homography", "localize_chunk"),),
    "appearance_features": (("tasks.tracking", "appearance_features"),),
    "stabilize": (("tasks.homography", "stabilize"), ("tasks.homography.stabilize", "stabilize")),
    "track_game": (("tasks.tracking", "track_game"),),
    "estimate_velocities": (("tasks.velocity", "estimate_velocities"),),
    "find_impacts": (("tasks.impacts", "find_impacts"),),
    "write_tables": (("tasks.io.parquet", "write_game_tables"),),
    "write_mcap": (("tasks.io.mcap", "write_game_trace"),),
    "refresh_warehouse": (("tasks.warehouse", "refresh_warehouse"),),
}


class InjectedFailure(RinkflowError):
    """Raised on purpose by the ``RINKFLOW_FAIL_AT`` test hook (crash/resume tests)."""


def fail_point(name: str) -> None:
    """Raise :class:`InjectedFailure` when ``name`` is listed in ``$RINKFLOW_FAIL_AT``
    (comma-separated, e.g. ``chunk:g1:2,write:g2``): lets tests crash a run at a chosen place."""
    wanted = {s.strip() for s in os.environ.get("RINKFLOW_FAIL_AT", "").split(",") if s.strip()}
    if name in wanted:
        raise InjectedFailure(f"injected failure at {name} (RINKFLOW_FAIL_AT)")


def resolve_stage(stage: str) -> Callable[..., Any] | None:
    """The real function of ``stage``, or None when its module or attribute is not there yet."""
    for module_name, attr in STAGE_FUNCTIONS[stage]:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and (module_name == exc.name or module_name.startswith(exc.name + ".")):
                continue
            raise
        fn = getattr(module, attr, None)
        if callable(fn):
            return fn
    return None


def stage_availability() -> dict[str, str]:
    """stage → "ok" or the reason it is absent (the missing ``module:attribute``)."""
    out = {}
    for stage, candidates in STAGE_FUNCTIONS.items():
        out[stage] = "ok" if resolve_stage(stage) is not None else "missing " + " / ".join(
            f"{m}:{a}" for m, a in candidates
        )
    return out


def model_digest() -> str:
    """SHA-256 (16 hex) over the model manifests in ``models/`` (each lists its weights' sha256)."""
    h = hashlib.sha256()
    models = REPO_ROOT / "models"
    for p in sorted(models.glob("*.json")) if models.is_dir() else []:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


# --- detectors: loaded once per process, shared by the chunk tasks -------------------------

_DETECTORS: dict[tuple[str, str, str], Any] = {}
_DETECTORS_LOCK = threading.Lock()


def _detector(kind: str, name: str, options: Mapping[str, Any], start_frame: int) -> Any:
    """A detector instance. Backends are loaded once per process and shared; one with
    per-video state keeps the models shared and gives each chunk its own state through
    ``for_video()`` (RinkNet: the camera its landmark passes carry from frame to frame — without
    it, chunks running at the same time would seed each other's frames and a game's result would
    depend on the order its chunks ran in); a stateful one with ``reset(frame)`` (e.g.
    ``truth_replay``, which counts frames) is built for each chunk and positioned at the chunk's
    first frame."""
    key = (kind, name, json.dumps(dict(options), sort_keys=True, default=str))
    factory = resolve_stage(kind)
    if factory is None:
        raise RinkflowError(f"stage {kind} is not available ({STAGE_FUNCTIONS[kind]})")
    with _DETECTORS_LOCK:
        shared = _DETECTORS.get(key)
    if shared is None:
        det = factory(name, **dict(options))
        if hasattr(det, "reset"):
            det.reset(start_frame)
            return det
        with _DETECTORS_LOCK:
            shared = _DETECTORS.setdefault(key, det)
    return shared.for_video() if hasattr(shared, "for_video") else shared


# --- chunk results --------------------------------------------------------------------------


@dataclass(frozen=True)
class ChunkJob:
    """What one ``analyze_chunk`` needs: small values only (the video is opened by path)."""

    game_id: str
    video: str
    fingerprint: str
    start: int
    stop: int
    index: int
    width: int
    height: int
    rink: str = "nhl"
    truth_dir: str | None = None

    @property
    def frames(self) -> FrameRange:
        return FrameRange(self.start, self.stop)


def chunk_key(cache: ChunkCache, job: ChunkJob, config: PipelineConfig) -> str:
    return cache.key(
        stage="chunk",
        fingerprint=job.fingerprint,
        start=job.start,
        stop=job.stop,
        config=config.stage_digest("chunk"),
        models=model_digest(),
        stages=sorted(s for s, fn in _chunk_stages(config.chunk).items() if fn is not None),
    )


def _concat(parts: Sequence[npt.NDArray[Any]], shape_tail: tuple[int, ...], dtype: Any) -> npt.NDArray[Any]:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros((0, *shape_tail), dtype)


def _rink_for(job: ChunkJob) -> Any:
    from tasks.rink import load_rink

    return load_rink(job.rink)


def _gray(img: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    import cv2

    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), dtype=np.uint8)


CHUNK_STAGES: tuple[str, ...] = ("person_detection", "landmark_detection", "localize_chunk", "appearance_features")


def _chunk_stages(cfg: Any) -> dict[str, Callable[..., Any] | None]:
    """The per-frame stages a chunk runs under ``cfg`` (None: absent or switched off)."""
    have = {s: resolve_stage(s) for s in CHUNK_STAGES}
    if cfg.detector is None:
        have["person_detection"] = None
    if cfg.landmark_detector is None:
        have["landmark_detection"] = None
    if have["person_detection"] is None:
        have["appearance_features"] = None
    if have["landmark_detection"] is None:
        have["localize_chunk"] = None
    return have


def analyze_chunk(
    job: ChunkJob, config: PipelineConfig, cache: ChunkCache, timings: dict[str, float] | None = None
) -> Path:
    """Decode one frame range and run every per-frame stage that exists; save an ``.npz``.

    Stages, in batches of ``config.chunk.batch_frames`` frames: person detection (+ class-aware
    de-dup inside the detector), landmark detection (one forward pass when one model does both),
    appearance features, and ``tasks.homography.localize_chunk`` (per-frame measurement +
    inter-frame registration masked by the person boxes, carrying the previous batch's last
    frame and homography). The chunk decodes the frame before ``start`` so its first
    registration is defined.

    Arrays in the file (F = frames in the chunk, N = detections, L = landmarks, K = inliers):
    ``frame`` (F,) int64; ``det_frame`` (N,), ``det_xyxy`` (N, 4), ``det_score`` (N,),
    ``det_class_id`` (N,), ``det_contact_uv`` (N, 2) the detector's ground-contact point (NaN
    where it gives none), ``class_names`` (C,); ``feat`` (N, D) float32;
    ``lm_frame`` (L,), ``lm_uv`` (L, 2), ``lm_score`` (L,), ``lm_group`` (L,), ``lm_name`` (L,);
    ``hm_H`` (F, 3, 3) NaN where none, ``hm_n_landmarks`` / ``hm_n_inliers`` (F,),
    ``hm_rmse_m`` (F,), ``hm_reason`` (F,), ``hm_in_frame`` (K,), ``hm_uv`` / ``hm_xy`` (K, 2),
    ``hm_names`` (K,); ``inter_H`` (F, 3, 3): image of frame i−1 → frame i, NaN where none;
    ``stages`` the per-frame stages that ran. Returns the cached path (existing → no work).
    ``timings``, when given, accumulates seconds per step (decode, detect, features, localize,
    save) for benchmarks.
    """
    tick = _Ticker(timings)
    out = cache.path("chunk", chunk_key(cache, job, config))
    if out.is_file():
        return out
    cfg = config.chunk
    have = _chunk_stages(cfg)
    person = _detector("person_detection", cfg.detector, _detector_options(cfg.detector_options, job),
                       job.start) if have["person_detection"] and cfg.detector else None
    # one model that gives persons and landmarks in one pass (RinkNet): no second detector
    joint = (person is not None and have["landmark_detection"] is not None and hasattr(person, "detect_all")
             and cfg.detector == cfg.landmark_detector and dict(cfg.detector_options) == dict(cfg.landmark_options))
    landmark = _detector("landmark_detection", cfg.landmark_detector,
                         _detector_options(cfg.landmark_options, job), job.start) \
        if have["landmark_detection"] and cfg.landmark_detector and not joint else None
    localize, features_fn = have["localize_chunk"], have["appearance_features"]
    guide_cfg = cfg.guide_config() if localize is not None else None
    if guide_cfg is not None:  # the guide's add rule needs the refiner's weak peaks (this chunk's view only)
        refiner = getattr(person if joint else landmark, "landmark_points", None)
        lpc = getattr(refiner, "config", None)
        if lpc is not None and (lpc.weak_threshold is None or lpc.weak_threshold > guide_cfg.min_score):
            refiner.config = replace(lpc, weak_threshold=guide_cfg.min_score)
    rink = _rink_for(job) if localize is not None else None
    static_mask: Callable[..., Any] | None = None
    if localize is not None:
        from tasks.homography.interframe import static_mask as _static_mask

        static_mask = _static_mask

    F = job.stop - job.start
    det: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in ("frame", "xyxy", "score", "cid", "contact", "feat")}
    lmk: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in ("frame", "uv", "score", "group", "name")}
    inl: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in ("frame", "uv", "xy", "names")}
    hm_H = np.full((F, 3, 3), np.nan)
    hm_nl = np.zeros(F, np.int32)
    hm_ni = np.zeros(F, np.int32)
    hm_rmse = np.full(F, np.nan)
    hm_reason = np.full(F, "", dtype=object)
    inter_H = np.full((F, 3, 3), np.nan)
    class_names: tuple[str, ...] = ()
    prev_gray: npt.NDArray[np.uint8] | None = None
    prev_H: npt.NDArray[np.float64] | None = None
    batch: list[tuple[int, npt.NDArray[np.uint8]]] = []
    # per frame of the chunk (index − start): its landmarks, the refiner's weak peaks and check fit;
    # per batch: its frames, the homography it started from, and its localisation (for the guide)
    f_lms: list[Any] = [None] * F
    f_weak: list[Any] = [None] * F
    f_fit: list[Any] = [None] * F
    locs: list[tuple[list[int], Any, bool, Any]] = []
    guide_decode: Any = None

    def flush() -> None:
        nonlocal prev_gray, prev_H, class_names, guide_decode
        if not batch:
            return
        idxs = [idx for idx, _ in batch]
        imgs = [img for _, img in batch]
        for idx in idxs:
            fail_point(f"frame:{job.game_id}:{idx}")
        tick("decode")
        if joint and person is not None:  # one forward pass gives both (RinkNet)
            dets, lms = person.detect_all(imgs)
        else:
            dets = person.detect(imgs) if person is not None else None
            lms = landmark.detect(imgs) if landmark is not None else None
        tick("detect")
        if dets is not None:
            for idx, img, d in zip(idxs, imgs, dets, strict=True):
                class_names = d.class_names
                det["frame"].append(np.full(len(d), idx, np.int64))
                det["xyxy"].append(d.xyxy)
                det["score"].append(d.score)
                det["cid"].append(d.class_id)
                det["contact"].append(np.full((len(d), 2), np.nan, np.float32) if d.contact_uv is None else d.contact_uv)
                if features_fn is not None and len(d):
                    det["feat"].append(np.asarray(features_fn(img, d), dtype=np.float32).reshape(len(d), -1))
        tick("features")
        if localize is not None and lms is not None and static_mask is not None:
            grays = [_gray(img) for img in imgs]
            masks = [static_mask(g.shape[:2], d.xyxy) for g, d in zip(grays, dets, strict=True)] \
                if dets is not None else None
            batch_prev_H, batch_has_prev = prev_H, prev_gray is not None
            loc = localize(grays, lms, rink, image_wh=(job.width, job.height), masks=masks,
                           prev_gray=prev_gray, prev_H=prev_H)
            # the step after localisation (Round 8; RinkNet's ``landmark_after``): weak refiner
            # peaks the chunk's homographies confirm join the stored landmarks (and, with
            # ``refit``, the chunk is measured again with them)
            lm_src = person if joint else landmark
            after_cfg = getattr(lm_src, "landmark_after", None)
            weak = getattr(lm_src, "weak_landmarks", None) if after_cfg is not None else None
            if after_cfg is not None and weak is not None and len(weak) == len(lms) and rink is not None:
                from tasks.homography.landmarks_after import after_chunk

                lms, loc = after_chunk(lms, weak, loc, (job.width, job.height), rink, after_cfg,
                                       prev_H=prev_H, first_has_prev=prev_gray is not None)
            prev_gray, prev_H = loc.last_gray, loc.last_H
            # kept for the frames' tables (and the guide); its last frame image is not needed again
            locs.append((idxs, batch_prev_H, batch_has_prev, replace(loc, last_gray=None)))
            if guide_cfg is not None:
                records = getattr(lm_src, "last_refiner_records", None) or []
                if len(records) == len(lms):
                    for idx, r in zip(idxs, records, strict=True):
                        f_weak[idx - job.start], f_fit[idx - job.start] = r.weak, r.fit_H
                guide_decode = getattr(getattr(lm_src, "landmark_points", None), "config", None)
        if lms is not None:
            for idx, lm in zip(idxs, lms, strict=True):
                f_lms[idx - job.start] = lm
        tick("localize")
        batch.clear()

    tick("setup")
    for idx, img in read_frames(job.video, FrameRange(max(0, job.start - 1), job.stop)):
        if idx < job.start:  # the frame before the chunk: only its image, for registration
            prev_gray = _gray(img) if localize is not None else None
            continue
        batch.append((idx, img))
        if len(batch) >= cfg.batch_frames:
            flush()
    flush()
    tick("decode")
    if guide_cfg is not None and rink is not None and locs:
        locs = _guide_chunk(job, f_lms, f_weak, f_fit, locs, rink, guide_cfg, guide_decode)
        tick("guide")
    for idxs, _, _, loc in locs:
        for idx, fh, M in zip(idxs, loc.measured, loc.interframe, strict=True):
            i = idx - job.start
            hm_nl[i], hm_ni[i], hm_rmse[i], hm_reason[i] = fh.n_landmarks, fh.n_inliers, fh.reproj_rmse_m, fh.reason
            if fh.H is not None:
                hm_H[i] = fh.H
                inl["frame"].append(np.full(len(fh.uv_px), idx, np.int64))
                inl["uv"].append(fh.uv_px)
                inl["xy"].append(fh.xy_m)
                inl["names"].append(np.asarray(fh.names, dtype=object).reshape(-1))
            if M is not None:
                inter_H[i] = M
    for i, lm in enumerate(f_lms):
        if lm is not None:
            lmk["frame"].append(np.full(len(lm), job.start + i, np.int64))
            lmk["uv"].append(lm.uv)
            lmk["score"].append(lm.score)
            lmk["group"].append(lm.group.astype(object))
            lmk["name"].append(lm.name.astype(object))

    arrays: dict[str, npt.NDArray[Any]] = {
        "frame": np.arange(job.start, job.stop, dtype=np.int64),
        "det_frame": _concat(det["frame"], (), np.int64),
        "det_xyxy": _concat(det["xyxy"], (4,), np.float32),
        "det_score": _concat(det["score"], (), np.float32),
        "det_class_id": _concat(det["cid"], (), np.int32),
        "det_contact_uv": _concat(det["contact"], (2,), np.float32),
        "class_names": np.asarray(class_names, dtype=str),
        "feat": np.concatenate(det["feat"]).astype(np.float32) if det["feat"] else np.zeros((0, 0), np.float32),
        "lm_frame": _concat(lmk["frame"], (), np.int64),
        "lm_uv": _concat(lmk["uv"], (2,), np.float32),
        "lm_score": _concat(lmk["score"], (), np.float32),
        "lm_group": _concat(lmk["group"], (), object).astype(str),
        "lm_name": _concat(lmk["name"], (), object).astype(str),
        "hm_H": hm_H,
        "hm_n_landmarks": hm_nl,
        "hm_n_inliers": hm_ni,
        "hm_rmse_m": hm_rmse,
        "hm_reason": hm_reason.astype(str),
        "hm_in_frame": _concat(inl["frame"], (), np.int64),
        "hm_uv": _concat(inl["uv"], (2,), np.float64),
        "hm_xy": _concat(inl["xy"], (2,), np.float64),
        "hm_names": _concat(inl["names"], (), object).astype(str),
        "inter_H": inter_H,
        "stages": np.asarray(sorted(s for s, fn in have.items() if fn is not None), dtype=str),
    }
    fail_point(f"chunk:{job.game_id}:{job.index}")
    with atomic_path(out) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]
    tick("save")
    return out


def _guide_chunk(
    job: ChunkJob, lms: list[Any], weak: list[Any], fit_H: list[Any],
    locs: list[tuple[list[int], Any, bool, Any]], rink: Any, guide_cfg: Any, decode: Any,
) -> list[tuple[list[int], Any, bool, Any]]:
    """The chunk guide (:mod:`tasks.detection.chunk_guide`) over a localised chunk: frames
    without a check fit that the chunk's nearest fit reaches through its registrations get the
    camera-guided steps (their images decoded again); ``lms`` is updated in place, and the
    batches from the first changed frame on are measured again (``measure_chunk``, each from the
    previous batch's last homography, exactly as ``localize_chunk`` measured them). Returns the
    batches' localisations (unchanged when no frame changed)."""
    from tasks.detection.chunk_guide import chunk_guides, refine_with_guide
    from tasks.homography.chunk import measure_chunk

    F = job.stop - job.start
    inter: list[Any] = [None] * F
    for idxs, _, _, loc in locs:
        for idx, M in zip(idxs, loc.interframe, strict=True):
            inter[idx - job.start] = M
    if any(lm is None for lm in lms) or all(h is not None for h in fit_H):
        return locs
    guides = chunk_guides(lms, fit_H, inter, (job.width, job.height), rink, guide_cfg)
    todo = {i for i, (G, _) in enumerate(guides) if G is not None and fit_H[i] is None}
    if not todo:
        return locs
    changed: set[int] = set()
    first, last = job.start + min(todo), job.start + max(todo) + 1
    for idx, img in read_frames(job.video, FrameRange(first, last)):
        i = idx - job.start
        if i not in todo:
            continue
        new = refine_with_guide(img, lms[i], weak[i], guides[i][0], rink, decode, guide_cfg)
        if len(new) != len(lms[i]) or not (np.array_equal(new.uv, lms[i].uv) and np.array_equal(new.score, lms[i].score)
                                           and np.array_equal(np.asarray(new.name), np.asarray(lms[i].name))):
            changed.add(i)
        lms[i] = new
    if not changed:
        return locs
    out: list[tuple[list[int], Any, bool, Any]] = []
    prev_H: Any = None
    for idxs, batch_prev_H, has_prev, loc in locs:
        # a batch is measured again when a frame of it changed, or when it starts from another
        # homography than it did (the only state one batch hands the next)
        same_start = (prev_H is None and batch_prev_H is None) or (
            prev_H is not None and batch_prev_H is not None and np.allclose(prev_H, batch_prev_H, rtol=1e-12, atol=1e-12))
        if same_start and not any(idx - job.start in changed for idx in idxs):
            out.append((idxs, batch_prev_H, has_prev, loc))
            prev_H = loc.last_H
            continue
        loc2 = measure_chunk([lms[idx - job.start] for idx in idxs], loc.interframe, rink,
                             image_wh=(job.width, job.height), prev_H=prev_H, first_has_prev=has_prev)
        out.append((idxs, prev_H, has_prev, loc2))
        prev_H = loc2.last_H
    return out


class _Ticker:
    """Adds the seconds since the previous call to ``timings[step]`` (no-op without timings)."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        import time

        self.timings, self._clock = timings, time.perf_counter
        self.last = self._clock()

    def __call__(self, step: str) -> None:
        now = self._clock()
        if self.timings is not None:
            self.timings[step] = self.timings.get(step, 0.0) + now - self.last
        self.last = now


def _detector_options(options: Mapping[str, Any], job: ChunkJob) -> dict[str, Any]:
    """Detector options; ``"{truth_dir}"`` in a value is replaced by the game's truth folder
    (how the ``truth_replay`` test detector finds the clip's ground truth)."""
    out: dict[str, Any] = {}
    for k, v in options.items():
        if isinstance(v, str) and "{truth_dir}" in v:
            if job.truth_dir is None:
                raise RinkflowError(f"game {job.game_id}: detector option {k}={v!r} needs a truth folder")
            v = v.replace("{truth_dir}", job.truth_dir)
        out[k] = v
    return out


def load_chunks(paths: Sequence[str | Path]) -> dict[str, npt.NDArray[Any]]:
    """Concatenate chunk files (in frame order) into one game's arrays (same keys as a chunk)."""
    parts = [dict(np.load(p, allow_pickle=False)) for p in paths]
    parts.sort(key=lambda d: int(d["frame"][0]))
    keys = [k for k in parts[0] if k not in ("class_names", "stages")]
    out = {k: np.concatenate([d[k] for d in parts]) for k in keys if parts[0][k].ndim and k != "feat"}
    feats = [d["feat"] for d in parts if d["feat"].size]
    out["feat"] = np.concatenate(feats) if feats else np.zeros((0, 0), np.float32)
    names = [tuple(d["class_names"].tolist()) for d in parts if len(d["class_names"])]
    out["class_names"] = np.asarray(names[0] if names else (), dtype=str)
    out["stages"] = parts[0]["stages"]
    frames = out["frame"]
    if len(frames) and not np.array_equal(frames, np.arange(frames[0], frames[0] + len(frames))):
        raise RinkflowError("chunk files do not tile the video: frame indices have gaps or overlaps")
    return out


# --- game-level assembly (chunk arrays → stage inputs → tables) -----------------------------


def measured_from_chunks(arrays: Mapping[str, npt.NDArray[Any]]) -> list[Any]:
    """(F,) ``FrameHomography`` per frame, rebuilt from the chunk arrays."""
    from tasks.homography.types import FrameHomography

    F = len(arrays["frame"])
    first = int(arrays["frame"][0]) if F else 0
    in_frame = arrays["hm_in_frame"] - first
    order = np.argsort(in_frame, kind="stable")
    bounds = np.searchsorted(in_frame[order], np.arange(F + 1))
    out = []
    for i in range(F):
        sel = order[bounds[i] : bounds[i + 1]]
        H = arrays["hm_H"][i]
        has_h = bool(np.isfinite(H).all())
        out.append(
            FrameHomography(
                H=H if has_h else None,
                n_landmarks=int(arrays["hm_n_landmarks"][i]),
                n_inliers=int(arrays["hm_n_inliers"][i]) if has_h else 0,
                reproj_rmse_m=float(arrays["hm_rmse_m"][i]),
                uv_px=arrays["hm_uv"][sel] if has_h else np.zeros((0, 2)),
                xy_m=arrays["hm_xy"][sel] if has_h else np.zeros((0, 2)),
                names=tuple(arrays["hm_names"][sel].tolist()) if has_h else (),
                reason=str(arrays["hm_reason"][i]),
            )
        )
    return out


def interframe_from_chunks(arrays: Mapping[str, npt.NDArray[Any]]) -> list[npt.NDArray[np.float64] | None]:
    """(F,) image of frame i−1 → frame i (3×3), None where registration failed (and frame 0)."""
    return [M if np.isfinite(M).all() else None for M in arrays["inter_H"]]


def _split_by_frame(frame_of_row: npt.NDArray[np.int64], frames: npt.NDArray[np.int64]) -> list[npt.NDArray[np.intp]]:
    order = np.argsort(frame_of_row, kind="stable")
    bounds = np.searchsorted(frame_of_row[order], np.concatenate([frames, [frames[-1] + 1]]) if len(frames) else [0])
    return [order[bounds[i] : bounds[i + 1]] for i in range(len(frames))]


def detections_from_chunks(arrays: Mapping[str, npt.NDArray[Any]]) -> tuple[list[Any], list[npt.NDArray[np.float32]]]:
    """Per frame: ``Detections`` and its (N, D) appearance features (D = 0 without features)."""
    from tasks.detection.types import PERSON_CLASSES, Detections

    names = tuple(arrays["class_names"].tolist()) or PERSON_CLASSES
    feat = arrays["feat"]
    rows = _split_by_frame(arrays["det_frame"], arrays["frame"])
    # chunks written before the contact point existed have no det_contact_uv
    contact = arrays.get("det_contact_uv")
    dets, feats = [], []
    for sel in rows:
        c = None if contact is None else contact[sel]
        if c is not None and not np.isfinite(c).all():
            c = None
        dets.append(Detections(arrays["det_xyxy"][sel], arrays["det_score"][sel], arrays["det_class_id"][sel], names, c))
        feats.append(feat[sel] if feat.size else np.zeros((len(sel), 0), np.float32))
    return dets, feats


def detections_table(arrays: Mapping[str, npt.NDArray[Any]]) -> Any:
    """The ``detections`` table rows (contract column names) from the chunk arrays."""
    import pandas as pd

    from tasks.detection.types import CLASS_ROLE_TEAM, PERSON_CLASSES

    names = np.asarray(tuple(arrays["class_names"].tolist()) or PERSON_CLASSES, dtype=object)
    frame = arrays["det_frame"]
    order = np.lexsort((np.arange(len(frame)), frame))
    frame = frame[order]
    # index of each box within its frame
    first_of_frame = np.searchsorted(frame, frame, side="left")
    det_id = np.arange(len(frame)) - first_of_frame
    xyxy = arrays["det_xyxy"][order]
    cls = names[arrays["det_class_id"][order]] if len(frame) else np.zeros(0, dtype=object)
    return pd.DataFrame(
        {
            "frame": frame.astype(np.int32),
            "detection_id": det_id.astype(np.int32),
            "x1": xyxy[:, 0], "y1": xyxy[:, 1], "x2": xyxy[:, 2], "y2": xyxy[:, 3],
            "score": arrays["det_score"][order],
            "class_name": cls.astype(str),
            "role": [CLASS_ROLE_TEAM.get(c, (None, None))[0] for c in cls],
            "team": [CLASS_ROLE_TEAM.get(c, (None, None))[1] for c in cls],
        }
    )


def frames_table(series: Any, frames: npt.NDArray[np.int64], image_wh: tuple[int, int]) -> Any:
    """The ``frames`` table rows from a ``HomographySeries``, with each frame's camera centre and
    its deviation from the measured frames' running median (:mod:`tasks.homography.consistency`)."""
    import pandas as pd

    from tasks.homography.consistency import camera_centres, centre_deviation

    H = np.asarray(series.H, dtype=np.float64).reshape(-1, 9)
    C = camera_centres(H, image_wh)
    dev = centre_deviation(C, np.asarray(series.status) == "measured")
    cols: dict[str, Any] = {"frame": frames.astype(np.int32)}
    for k in range(9):
        cols[f"h{k // 3}{k % 3}"] = H[:, k]
    cols.update(
        n_landmarks=series.n_landmarks, n_inliers=series.n_inliers,
        reproj_rmse_m=series.reproj_rmse_m, status=series.status.astype(str),
        camera_x_m=C[:, 0], camera_y_m=C[:, 1], camera_z_m=C[:, 2], camera_dev_m=dev,
    )
    return pd.DataFrame(cols)
