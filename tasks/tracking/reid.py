"""Learned re-identification embedding for the tracker (issue 6: telling teammates apart).

A small CNN (``ReidNet``, ≈ 0.3 M parameters) maps a person crop (the detection box widened by
``CONTEXT``, resized to ``CROP_H`` × ``CROP_W``) to a ``dim``-d L2-normalised embedding. It is
trained on oracle renders (:mod:`tasks.tracking.reid_training`) with batches drawn from one clip
and one team, so the negatives it learns from are teammates (same jersey colours; the cues left
are jersey numbers, stature and shading).

:func:`reid_features` keeps the contract of :func:`tasks.tracking.appearance.appearance_features`:
``(N, D)`` float32 L2-normalised rows, NaN rows where a box gives no crop. Inference runs the
shipped ONNX graph through onnxruntime; the weights are checked against the manifest's sha256
first (``models/reid.json``), and a missing or corrupt file raises
:class:`tasks.errors.ModelError` with the path and what was expected.
"""

from __future__ import annotations

import functools
import itertools
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.types import Detections
from tasks.tracking.errors import TrackingInputError

REID_ONNX = "reid.onnx"
REID_WEIGHTS = "reid.safetensors"
REID_MANIFEST = "reid.json"
#: crop size fed to the network (height, width) and the share of the box added on each side
CROP_H, CROP_W = 64, 32
CONTEXT = 0.08
#: boxes smaller than this (px, after clipping to the frame) give NaN rows
MIN_BOX_PX = 4.0


@dataclass(frozen=True)
class ReidConfig:
    """Architecture of :class:`ReidNet` (saved in the manifest)."""

    dim: int = 64
    widths: tuple[int, ...] = (32, 48, 64, 128)
    crop_h: int = CROP_H
    crop_w: int = CROP_W

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReidConfig:
        return cls(dim=int(d["dim"]), widths=tuple(int(w) for w in d["widths"]), crop_h=int(d["crop_h"]),
                   crop_w=int(d["crop_w"]))


def crop_boxes(frame_bgr: npt.NDArray[np.uint8], xyxy: npt.ArrayLike, crop_h: int = CROP_H, crop_w: int = CROP_W,
               context: float = CONTEXT) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
    """(N, crop_h, crop_w, 3) uint8 BGR crops of the boxes widened by ``context`` on each side
    (bilinear resampling of the continuous box, the frame edge replicated) and (N,) valid flags
    (False: non-finite box or under ``MIN_BOX_PX`` after clipping; its crop is zeros)."""
    boxes = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    n = len(boxes)
    out = np.zeros((n, crop_h, crop_w, 3), np.uint8)
    ok = np.zeros(n, bool)
    H, W = frame_bgr.shape[:2]
    for i, (x1, y1, x2, y2) in enumerate(boxes):
        if not np.isfinite([x1, y1, x2, y2]).all():
            continue
        if min(x2, W) - max(x1, 0) < MIN_BOX_PX or min(y2, H) - max(y1, 0) < MIN_BOX_PX:
            continue
        w, h = x2 - x1, y2 - y1
        x1, x2 = x1 - context * w, x2 + context * w
        y1, y2 = y1 - context * h, y2 + context * h
        # affine map of the crop's pixel centres onto the box (continuous pixel-edge convention)
        sx, sy = (x2 - x1) / crop_w, (y2 - y1) / crop_h
        M = np.array([[sx, 0.0, x1 + 0.5 * sx - 0.5], [0.0, sy, y1 + 0.5 * sy - 0.5]])
        out[i] = cv2.warpAffine(frame_bgr, M, (crop_w, crop_h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_REPLICATE)
        ok[i] = True
    return out, ok


def build_net(cfg: ReidConfig) -> Any:
    """The torch module (imported lazily: inference needs only onnxruntime)."""
    import torch
    from torch import nn

    def block(cin: int, cout: int, stride: int) -> list[nn.Module]:
        return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

    class ReidNet(nn.Module):
        """uint8 BGR NHWC crops → L2-normalised embeddings (normalisation inside the graph)."""

        def __init__(self, config: ReidConfig) -> None:
            super().__init__()
            self.config = config
            w = config.widths
            layers: list[nn.Module] = [nn.Conv2d(3, w[0], 3, 2, 1, bias=False), nn.BatchNorm2d(w[0]), nn.ReLU(inplace=True)]
            layers += block(w[0], w[1], 1)
            for a, b in itertools.pairwise(w[1:]):
                layers += block(a, b, 2)
            self.body = nn.Sequential(*layers)
            self.head = nn.Linear(2 * w[-1], config.dim)

        def forward(self, bgr: torch.Tensor) -> torch.Tensor:
            x = bgr.permute(0, 3, 1, 2).float() / 255.0 - 0.5
            f = self.body(x)
            pooled = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=1)
            e = self.head(pooled)
            return e / e.norm(dim=1, keepdim=True).clamp_min(1e-6)

    return ReidNet(cfg)


def _model_dir(model_dir: str | Path | None) -> Path:
    from tasks.detection.rinknet import MODELS_DIR

    return Path(model_dir) if model_dir is not None else MODELS_DIR


def load_reid_manifest(model_dir: str | Path | None = None) -> dict[str, Any]:
    """``reid.json`` from ``model_dir`` (default the repository's ``models/``)."""
    from tasks.detection.rinknet import load_manifest

    return load_manifest(_model_dir(model_dir), REID_MANIFEST, "reid",
                         hint="; train it with `rinkflow train --stage reid`")


class ReidEmbedder:
    """The verified ONNX re-ID model in an onnxruntime session; call it on a frame + detections."""

    def __init__(self, model_dir: str | Path | None = None, num_threads: int | None = 1) -> None:
        from tasks.detection.rinknet import ort_session, verified_path

        d = _model_dir(model_dir)
        self.manifest = load_reid_manifest(d)
        self.config = ReidConfig.from_dict(self.manifest["config"])
        self.context = float(self.manifest.get("context", CONTEXT))
        path = verified_path(d, REID_ONNX, REID_MANIFEST, "reid")
        self.session = ort_session(path, num_threads, label="reid model")
        self.input_name = self.session.get_inputs()[0].name
        self.dim = self.config.dim

    def embed_crops(self, crops: npt.NDArray[np.uint8], batch: int = 256) -> npt.NDArray[np.float32]:
        """(N, dim) embeddings of (N, crop_h, crop_w, 3) uint8 BGR crops."""
        out = np.empty((len(crops), self.dim), np.float32)
        for s in range(0, len(crops), batch):
            out[s : s + batch] = self.session.run(None, {self.input_name: np.ascontiguousarray(crops[s : s + batch])})[0]
        return out

    def __call__(self, frame_bgr: npt.NDArray[np.uint8], detections: Detections) -> npt.NDArray[np.float32]:
        raw = np.asarray(frame_bgr)
        if raw.ndim != 3 or raw.shape[2] != 3 or raw.dtype != np.uint8:
            raise TrackingInputError("frame_bgr", "an (H, W, 3) uint8 BGR image", (raw.shape, str(raw.dtype)))
        out = np.full((len(detections), self.dim), np.nan, dtype=np.float32)
        if len(detections) == 0:
            return out
        crops, ok = crop_boxes(raw, detections.xyxy, self.config.crop_h, self.config.crop_w, self.context)
        if ok.any():
            out[ok] = self.embed_crops(crops[ok])
        return out


@functools.lru_cache(maxsize=4)
def _embedder(model_dir: str | None, num_threads: int | None) -> ReidEmbedder:
    return ReidEmbedder(model_dir, num_threads)


def reid_features(frame_bgr: npt.NDArray[np.uint8], detections: Detections, model_dir: str | Path | None = None,
                  num_threads: int | None = 1) -> npt.NDArray[np.float32]:
    """(N, D) float32 L2-normalised re-ID embeddings, one row per detection (NaN row: box outside
    the frame or too small), the same contract as
    :func:`tasks.tracking.appearance.appearance_features`. The model (``models/reid.*`` unless
    ``model_dir``) is loaded once per (model_dir, threads) and verified by sha256."""
    return _embedder(None if model_dir is None else str(model_dir), num_threads)(frame_bgr, detections)


def manifest_summary(model_dir: str | Path | None = None) -> str:
    """One line: name, config and the sha256 of the ONNX graph (for logs)."""
    m = load_reid_manifest(model_dir)
    return json.dumps({"config": m["config"], "onnx_sha256": m["sha256"].get(REID_ONNX, "")})


@dataclass(frozen=True)
class ReidUse:
    """Where :func:`tasks.tracking.game.track_game` uses the re-ID rows it is given.

    Attributes:
        tracker_weight: share of the re-ID cosine distance in the online tracker's appearance
            distance (:func:`blend_features` of colour and re-ID; 0: colour only).
        merge_app_max / merge_app_weight: :class:`tasks.tracking.splitting.SplitConfig` gate and
            cost weight of the re-ID distance at a merge link (0: off).
        crossing: the crossing resolver's appearance (``rule="appearance"``) reads the re-ID rows.
        cut_jump: split a track where the windowed mean re-ID rows jump by more than this cosine
            distance (``SplitConfig.appearance_jump`` on re-ID rows; 0: off).
    """

    tracker_weight: float = 0.0
    merge_app_max: float = 0.0
    merge_app_weight: float = 0.0
    crossing: bool = True
    cut_jump: float = 0.0

    def __post_init__(self) -> None:
        from tasks.errors import InvalidArgumentError

        if not (isinstance(self.tracker_weight, int | float) and 0.0 <= self.tracker_weight <= 1.0):
            raise InvalidArgumentError("tracker_weight", self.tracker_weight, "a number in [0, 1]")
        for name in ("merge_app_max", "merge_app_weight", "cut_jump"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise InvalidArgumentError(name, v, "a finite number ≥ 0 (0: off)")


def blend_features(colour: npt.NDArray[np.floating[Any]] | None, reid: npt.NDArray[np.floating[Any]] | None,
                   weight: float) -> npt.NDArray[np.float32] | None:
    """Rows ``[√(1−w)·colour, √w·reid]``: unit length when both parts are, so their cosine
    distance is ``(1 − w)·d_colour + w·d_reid``. A row missing either part is NaN; with only one
    of the inputs given, that one is returned."""
    if reid is None or weight <= 0:
        return None if colour is None else np.asarray(colour, np.float32)
    if colour is None:
        return np.asarray(reid, np.float32)
    c, r = np.asarray(colour, np.float64), np.asarray(reid, np.float64)
    if len(c) != len(r):
        raise TrackingInputError("reid", f"{len(c)} rows aligned with the colour features", len(r))
    out = np.concatenate([np.sqrt(1 - weight) * c, np.sqrt(weight) * r], axis=1)
    out[~(np.isfinite(c).all(axis=1) & np.isfinite(r).all(axis=1))] = np.nan
    return out.astype(np.float32)
