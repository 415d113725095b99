"""Second-stage person refiner: re-classifies and tightens every detector box from a crop of the
full-resolution frame.

RinkNet sees the frame at 640×352, where goalie vs player and light vs dark are hard to tell
(docs/benchmarks/detection.md). The refiner cuts, for every person box, the box expanded by
``margin`` on each side from the **full-resolution** frame (padded with black beyond the image),
resizes it to ``crop_w × crop_h`` and runs one tiny network (:mod:`tasks.detection.refine_model`,
shipped as ``models/refiner.onnx``) over all crops of a batch of frames in one onnxruntime call.
It returns class probabilities over the person classes plus background, and edge corrections;
a refiner trained with the contact head (``config.contact_head`` in the manifest) also returns the
skater's ground-contact point relative to the box (:func:`contact_offsets`), decoded into
:attr:`Detections.contact_uv` (full-resolution pixels).

Decoding (:func:`apply_refinement`): class = the most probable person class; score =
``det_score ** det_power × p(class)`` (background probability lowers it), boxes moved by the
predicted edge deltas; boxes whose score falls below ``keep_threshold`` are dropped and the
result goes through the usual class-aware NMS + cross-class de-duplication (which carries
``contact_uv``). The contact point is decoded from the detector's box the crop was cut around
(:func:`apply_contact`), as the refined edges are.

``models/refiner.json`` is the manifest (architecture, sha256 of both weight files, the RinkNet
weights it was trained against, training command and figures).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.base import Frame
from tasks.detection.postprocess import PostprocessConfig, postprocess
from tasks.detection.rinknet import (
    load_manifest,
    ort_session,
    second_stage_runner,
    verified_path,
)
from tasks.detection.types import PERSON_CLASSES, DetectionError, Detections
from tasks.errors import InvalidArgumentError, ModelError

REFINER_MANIFEST = "refiner.json"
REFINER_WEIGHTS = "refiner.safetensors"
REFINER_ONNX = "refiner.onnx"


# --- crop geometry ---------------------------------------------------------------------------


def crop_regions(xyxy: npt.ArrayLike, margin: float) -> npt.NDArray[np.int64]:
    """Integer crop windows (N, 4) x0, y0, x1, y1 (pixel edges, may extend beyond the image):
    each box (N, 4) expanded by ``margin`` × its width/height on every side, rounded outwards,
    at least 2 px on each axis."""
    b = np.asarray(xyxy, np.float64).reshape(-1, 4)
    if not np.isfinite(b).all():
        raise DetectionError(f"crop_regions: boxes must be finite; got {b[~np.isfinite(b).all(axis=1)][:3].tolist()}")
    w = np.maximum(b[:, 2] - b[:, 0], 1.0)
    h = np.maximum(b[:, 3] - b[:, 1], 1.0)
    x0 = np.floor(b[:, 0] - margin * w)
    y0 = np.floor(b[:, 1] - margin * h)
    x1 = np.maximum(np.ceil(b[:, 2] + margin * w), x0 + 2)
    y1 = np.maximum(np.ceil(b[:, 3] + margin * h), y0 + 2)
    return np.stack([x0, y0, x1, y1], axis=1).astype(np.int64)


def extract_crops(
    frame: Frame, regions: npt.NDArray[np.int64], crop_wh: tuple[int, int]
) -> npt.NDArray[np.uint8]:
    """Crops (N, crop_h, crop_w, 3) uint8 of ``frame`` (H, W, 3) uint8 over ``regions`` (N, 4)
    from :func:`crop_regions`; the parts outside the image are black. Shrinking uses area
    interpolation, enlarging bilinear (both map pixel edges linearly: crop [0, crop_w] ↔
    region [x0, x1])."""
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise DetectionError(f"extract_crops: frame must be (H, W, 3) uint8; got {frame.shape} {frame.dtype}")
    regions = np.asarray(regions, np.int64).reshape(-1, 4)
    cw, ch = crop_wh
    H, W = frame.shape[:2]
    out = np.zeros((len(regions), ch, cw, 3), np.uint8)
    for i, (x0, y0, x1, y1) in enumerate(regions.tolist()):
        rw, rh = x1 - x0, y1 - y0
        if rw <= 0 or rh <= 0:
            raise DetectionError(f"extract_crops: empty region {i}: {(x0, y0, x1, y1)}")
        ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if ix1 <= ix0 or iy1 <= iy0:
            continue  # wholly outside the image: stays black
        patch = frame[iy0:iy1, ix0:ix1]
        if (ix0, iy0, ix1, iy1) != (x0, y0, x1, y1):
            patch = np.asarray(
                cv2.copyMakeBorder(patch, iy0 - y0, y1 - iy1, ix0 - x0, x1 - ix1, cv2.BORDER_CONSTANT, value=(0, 0, 0)),
                np.uint8,
            )
        interp = cv2.INTER_AREA if (rw >= cw and rh >= ch) else cv2.INTER_LINEAR
        out[i] = cv2.resize(patch, (cw, ch), interpolation=interp)
    return out


def box_deltas(det_xyxy: npt.ArrayLike, true_xyxy: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """Edge deltas (N, 4) that move ``det_xyxy`` onto ``true_xyxy`` (both (N, 4)): x edges in
    units of the detector box's width, y edges in units of its height (inverse of
    :func:`apply_deltas`)."""
    d = np.asarray(det_xyxy, np.float64).reshape(-1, 4)
    t = np.asarray(true_xyxy, np.float64).reshape(-1, 4)
    wh = np.maximum(np.stack([d[:, 2] - d[:, 0], d[:, 3] - d[:, 1]] * 2, axis=1), 1.0)
    return ((t - d) / wh).astype(np.float32)


def apply_deltas(det_xyxy: npt.ArrayLike, delta: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """Boxes (N, 4) moved by edge deltas (N, 4) (see :func:`box_deltas`)."""
    d = np.asarray(det_xyxy, np.float64).reshape(-1, 4)
    wh = np.maximum(np.stack([d[:, 2] - d[:, 0], d[:, 3] - d[:, 1]] * 2, axis=1), 1.0)
    return (d + np.asarray(delta, np.float64).reshape(-1, 4) * wh).astype(np.float32)


def contact_offsets(det_xyxy: npt.ArrayLike, contact_uv: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """Contact target (N, 2) of points ``contact_uv`` (N, 2) relative to boxes ``det_xyxy``
    (N, 4): ``((u − cx) / w, (v − y2) / h)`` with cx the box's centre column, y2 its bottom
    edge, w/h its width/height (at least 1 px); (0, 0) is the bottom-centre. Non-finite points
    stay non-finite (no target). Inverse of :func:`apply_contact`."""
    d = np.asarray(det_xyxy, np.float64).reshape(-1, 4)
    c = np.asarray(contact_uv, np.float64).reshape(-1, 2)
    w = np.maximum(d[:, 2] - d[:, 0], 1.0)
    h = np.maximum(d[:, 3] - d[:, 1], 1.0)
    return np.stack([(c[:, 0] - (d[:, 0] + d[:, 2]) / 2) / w, (c[:, 1] - d[:, 3]) / h], axis=1).astype(np.float32)


def apply_contact(det_xyxy: npt.ArrayLike, offsets: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """Contact points (N, 2) in pixels from boxes (N, 4) and offsets (N, 2) (see
    :func:`contact_offsets`)."""
    d = np.asarray(det_xyxy, np.float64).reshape(-1, 4)
    o = np.asarray(offsets, np.float64).reshape(-1, 2)
    w = np.maximum(d[:, 2] - d[:, 0], 1.0)
    h = np.maximum(d[:, 3] - d[:, 1], 1.0)
    return np.stack([(d[:, 0] + d[:, 2]) / 2 + o[:, 0] * w, d[:, 3] + o[:, 1] * h], axis=1).astype(np.float32)


# --- decoding --------------------------------------------------------------------------------


@dataclass(frozen=True)
class RefineConfig:
    """How refiner outputs become detections.

    Attributes:
        det_power: final score = ``det_score ** det_power × p(class)`` (0: the refiner alone).
        keep_threshold: boxes whose final score is below it are dropped.
        refine_boxes: move the box edges by the predicted deltas.
        max_delta: deltas are clipped to ± this (share of the box size).
        contact: decode the contact head (when the model has one) into ``contact_uv``.
        max_contact: contact offsets are clipped to ± this (share of the box size).
        post: NMS / cross-class de-duplication after refinement.
    """

    det_power: float = 0.5
    keep_threshold: float = 0.05
    refine_boxes: bool = True
    max_delta: float = 0.5
    contact: bool = True
    max_contact: float = 2.0
    post: PostprocessConfig = field(default_factory=lambda: PostprocessConfig(score_threshold=0.0))

    def __post_init__(self) -> None:
        if not 0.0 <= self.det_power <= 4.0:
            raise InvalidArgumentError("det_power", self.det_power, "a number in [0, 4]")
        if not 0.0 <= self.keep_threshold < 1.0:
            raise InvalidArgumentError("keep_threshold", self.keep_threshold, "a number in [0, 1)")
        if not 0.0 < self.max_delta <= 2.0:
            raise InvalidArgumentError("max_delta", self.max_delta, "a number in (0, 2]")
        if not 0.0 < self.max_contact <= 4.0:
            raise InvalidArgumentError("max_contact", self.max_contact, "a number in (0, 4]")


def apply_refinement(
    det: Detections,
    prob: npt.NDArray[np.float32],
    delta: npt.NDArray[np.float32],
    image_wh: tuple[int, int],
    cfg: RefineConfig,
    contact: npt.NDArray[np.float32] | None = None,
) -> Detections:
    """One frame: detector boxes ``det`` (N) + refiner outputs ``prob`` (N, C + 1; last column
    background) and ``delta`` (N, 4) → refined :class:`Detections` (same class vocabulary).
    ``contact`` (N, 2): the contact head's offsets (:func:`contact_offsets` of ``det``'s boxes);
    with it (and ``cfg.contact``) the result carries ``contact_uv`` in the frame's pixels (not
    clipped to the image: a hidden skate may lie below it)."""
    n_cls = len(det.class_names)
    prob = np.asarray(prob, np.float32)
    delta = np.asarray(delta, np.float32)
    if prob.shape != (len(det), n_cls + 1):
        raise DetectionError(f"refiner prob: expected shape {(len(det), n_cls + 1)}, got {prob.shape}")
    if delta.shape != (len(det), 4):
        raise DetectionError(f"refiner delta: expected shape {(len(det), 4)}, got {delta.shape}")
    contact_uv = None
    if contact is not None and cfg.contact:
        contact = np.asarray(contact, np.float32)
        if contact.shape != (len(det), 2):
            raise DetectionError(f"refiner contact: expected shape {(len(det), 2)}, got {contact.shape}")
        if not np.isfinite(contact).all():
            raise DetectionError("refiner contact: non-finite outputs")
        contact_uv = apply_contact(det.xyxy, np.clip(contact, -cfg.max_contact, cfg.max_contact))
    if len(det) == 0:
        return det if contact_uv is None else Detections(det.xyxy, det.score, det.class_id, det.class_names, contact_uv)
    cls = np.argmax(prob[:, :n_cls], axis=1).astype(np.int32)
    p_cls = prob[np.arange(len(det)), cls]
    score = np.power(det.score.astype(np.float64), cfg.det_power) * p_cls
    xyxy = det.xyxy
    if cfg.refine_boxes:
        xyxy = apply_deltas(det.xyxy, np.clip(delta, -cfg.max_delta, cfg.max_delta))
        W, H = image_wh
        xyxy[:, [0, 2]] = xyxy[:, [0, 2]].clip(0, W)
        xyxy[:, [1, 3]] = xyxy[:, [1, 3]].clip(0, H)
        xyxy[:, 2] = np.maximum(xyxy[:, 2], xyxy[:, 0] + 1.0)
        xyxy[:, 3] = np.maximum(xyxy[:, 3], xyxy[:, 1] + 1.0)
    keep = np.flatnonzero(score >= cfg.keep_threshold)
    out = Detections(xyxy[keep], np.clip(score[keep], 0, 1), cls[keep], det.class_names,
                     None if contact_uv is None else contact_uv[keep])
    return postprocess(out, cfg.post)


# --- model files and runtime -----------------------------------------------------------------


def load_refiner_manifest(model_dir: str | Path | None = None) -> dict[str, Any]:
    """Read ``refiner.json`` from ``model_dir`` (default: the repository's ``models/``)."""
    return load_manifest(model_dir, REFINER_MANIFEST, "refiner",
                         hint="; train it with `rinkflow train --stage refiner` or pass refine=False")


def verified_refiner_path(model_dir: str | Path | None, name: str) -> Path:
    """Path of refiner file ``name`` after checking its sha256 against ``refiner.json``."""
    return verified_path(model_dir, name, REFINER_MANIFEST, "refiner")


class _OrtRefiner:
    def __init__(self, onnx_path: Path, num_threads: int | None) -> None:
        self.session = ort_session(onnx_path, num_threads, label="refiner model")
        self.input_name = self.session.get_inputs()[0].name

    def __call__(self, crops: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.float32], ...]:
        """prob, delta (and contact with the contact head)."""
        return tuple(np.asarray(o, np.float32) for o in self.session.run(None, {self.input_name: crops}))


class _TorchRefiner:
    def __init__(self, net: Any) -> None:
        import torch

        from tasks.detection.refine_model import RefinerExport

        self.torch = torch
        self.graph = RefinerExport(net.eval()).eval()

    def __call__(self, crops: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.float32], ...]:
        with self.torch.inference_mode():
            out = self.graph(self.torch.from_numpy(np.ascontiguousarray(crops)))
        return tuple(o.numpy().astype(np.float32) for o in out)




class Refiner:
    """Runs the shipped refiner over detector boxes.

    Args:
        model_dir: folder with ``refiner.json`` and ``refiner.onnx`` (default: ``models/``).
        num_threads: onnxruntime intra-op threads (default 1, as RinkNet).
        config: decoding (see :class:`RefineConfig`; default: the manifest's measured choice).
        net: an in-memory torch :class:`~tasks.detection.refine_model.PersonRefiner` (training;
            skips the files).
        max_batch: crops per runtime call.
    """

    def __init__(
        self,
        model_dir: str | Path | None = None,
        num_threads: int | None = 1,
        config: RefineConfig | None = None,
        net: Any = None,
        max_batch: int = 512,
    ) -> None:
        self.runner: _OrtRefiner | _TorchRefiner
        self.runner, manifest, arch = second_stage_runner(
            model_dir, num_threads, "refiner", load_refiner_manifest,
            lambda d: _OrtRefiner(verified_refiner_path(d, REFINER_ONNX), num_threads), net, _TorchRefiner, max_batch)
        self.max_batch = max_batch
        self.crop_wh = (int(arch["crop_w"]), int(arch["crop_h"]))
        self.margin = float(arch["margin"])
        self.n_classes = int(arch["n_classes"])
        #: the model has the ground-contact head (third output)
        self.contact_head = bool(arch.get("contact_head", False))
        if self.n_classes != len(PERSON_CLASSES):
            raise ModelError(f"refiner has {self.n_classes} classes; expected {len(PERSON_CLASSES)} ({PERSON_CLASSES})")
        self.config = config or RefineConfig(**manifest.get("decode", {}))

    def crops(self, frame: Frame, det: Detections) -> npt.NDArray[np.uint8]:
        """Crops (N, crop_h, crop_w, 3) uint8 of one frame's boxes."""
        return extract_crops(frame, crop_regions(det.xyxy, self.margin), self.crop_wh)

    def predict(self, crops: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """Crops (N, crop_h, crop_w, 3) uint8 → prob (N, C + 1), delta (N, 4), ``max_batch`` at a time."""
        prob, delta, _contact = self.predict_all(crops)
        return prob, delta

    def predict_all(
        self, crops: npt.NDArray[np.uint8]
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32] | None]:
        """As :meth:`predict`, plus the contact offsets (N, 2) (None without the contact head)."""
        cw, ch = self.crop_wh
        if crops.ndim != 4 or crops.shape[1:] != (ch, cw, 3) or crops.dtype != np.uint8:
            raise DetectionError(f"refiner crops must be (N, {ch}, {cw}, 3) uint8; got {crops.shape} {crops.dtype}")
        if len(crops) == 0:
            return (np.zeros((0, self.n_classes + 1), np.float32), np.zeros((0, 4), np.float32),
                    np.zeros((0, 2), np.float32) if self.contact_head else None)
        parts: list[tuple[npt.NDArray[np.float32], ...]] = []
        for b0 in range(0, len(crops), self.max_batch):
            out = self.runner(np.ascontiguousarray(crops[b0 : b0 + self.max_batch]))
            if len(out) != (3 if self.contact_head else 2):
                raise ModelError(f"refiner model gave {len(out)} outputs; its config says contact_head={self.contact_head}")
            parts.append(out)
        prob = np.concatenate([p[0] for p in parts])
        delta = np.concatenate([p[1] for p in parts])
        return prob, delta, (np.concatenate([p[2] for p in parts]) if self.contact_head else None)

    def refine(self, frames: Sequence[Frame], detections: Sequence[Detections]) -> list[Detections]:
        """Refine each frame's detections; all crops of ``frames`` go through one runtime call
        (``max_batch`` permitting). ``frames`` are the full-resolution images the boxes refer to."""
        if len(frames) != len(detections):
            raise DetectionError(f"refine: {len(frames)} frames but {len(detections)} detection sets")
        crops = [self.crops(f, d) for f, d in zip(frames, detections, strict=True)]
        counts = [len(c) for c in crops]
        cw, ch = self.crop_wh
        prob, delta, contact = self.predict_all(np.concatenate(crops) if crops else np.zeros((0, ch, cw, 3), np.uint8))
        out = []
        for f, d, s, e in zip(frames, detections, np.cumsum([0, *counts[:-1]]), np.cumsum(counts), strict=True):
            out.append(apply_refinement(d, prob[s:e], delta[s:e], (f.shape[1], f.shape[0]), self.config,
                                        None if contact is None else contact[s:e]))
        return out
