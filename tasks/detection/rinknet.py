"""rinkflow's default detector: RinkNet weights shipped in ``models/``, run by onnxruntime.

``models/rinknet.json`` is the manifest: architecture config, the sha256 of every weight file
(verified on load; a mismatch or unreadable file raises :class:`ModelError`), the training
command and figures. Two files hold the same weights: ``rinknet.safetensors`` (torch, for
training and the ``rinknet_torch`` backend) and ``rinknet.onnx`` (the default, onnxruntime).

One forward pass serves both detectors: :meth:`RinkNetDetector.detect_all` returns persons and
landmarks together; ``detect`` / :class:`RinkNetLandmarkDetector` expose each half as the
:class:`~tasks.detection.base.Detector` protocols want, sharing one loaded model.
"""

from __future__ import annotations

import copy
import hashlib
import json
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from tasks.detection.base import Frame, validate_frames
from tasks.detection.landmark_refine import LandmarkRefineConfig
from tasks.detection.postprocess import PostprocessConfig, postprocess
from tasks.detection.types import PERSON_CLASSES, Detections, LandmarkDetections
from tasks.errors import InvalidArgumentError, ModelError
from tasks.rink import LANDMARK_GROUPS

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
MANIFEST_NAME = "rinknet.json"
WEIGHTS_NAME = "rinknet.safetensors"
ONNX_NAME = "rinknet.onnx"
STRIDE = 4
BACKENDS = ("onnxruntime", "torch", "cv2")
#: extra runner output: landmark heat before the peak mask (see _with_raw_landmark_heat)
RAW_LANDMARK_OUTPUT = "landmark_heat_raw"

RawOutputs = tuple[npt.NDArray[np.float32], ...]


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_manifest(
    model_dir: str | Path | None = None, manifest_name: str = MANIFEST_NAME, label: str = "model", hint: str = ""
) -> dict[str, Any]:
    """Read a model manifest (default ``rinknet.json``) from ``model_dir`` (default: the
    repository's ``models/``); ``label`` names the model in errors, ``hint`` says how to make it."""
    d = Path(model_dir) if model_dir is not None else MODELS_DIR
    path = d / manifest_name
    if not path.is_file():
        raise ModelError(f"{label} manifest {path} not found (expected {manifest_name} in {d}{hint})")
    try:
        manifest: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ModelError(f"{label} manifest {path}: invalid JSON ({exc})") from exc
    for key in ("config", "sha256"):
        if key not in manifest:
            raise ModelError(f"{label} manifest {path}: missing key {key!r}; found {sorted(manifest)}")
    return manifest


def verified_path(
    model_dir: str | Path | None, name: str, manifest_name: str = MANIFEST_NAME, label: str = "model"
) -> Path:
    """Path of weight file ``name`` after checking its sha256 against the manifest."""
    d = Path(model_dir) if model_dir is not None else MODELS_DIR
    manifest = load_manifest(d, manifest_name, label)
    expected = manifest["sha256"].get(name)
    path = d / name
    what = "model" if label == "model" else f"{label} model"
    if expected is None:
        raise ModelError(f"{label} manifest in {d} lists no checksum for {name}; lists {sorted(manifest['sha256'])}")
    if not path.is_file():
        raise ModelError(f"{what} file {path} not found")
    actual = sha256_file(path)
    if actual != expected:
        raise ModelError(f"{what} file {path}: sha256 {actual} does not match the manifest's {expected}")
    return path


def load_torch_model(model_dir: str | Path | None = None) -> Any:
    """The RinkNet torch module (eval mode) from verified safetensors weights."""
    from safetensors.torch import load_file

    from tasks.detection.rinknet_model import RinkNet, RinkNetConfig

    manifest = load_manifest(model_dir)
    path = verified_path(model_dir, WEIGHTS_NAME)
    net = RinkNet(RinkNetConfig.from_dict(manifest["config"]))
    try:
        state = load_file(str(path))
        net.load_state_dict(state)
    except Exception as exc:  # safetensors raises its own error types
        raise ModelError(f"model file {path}: cannot load weights ({exc})") from exc
    return net.eval()


class _Runner(Protocol):
    def __call__(self, batch: npt.NDArray[np.uint8]) -> RawOutputs: ...


def ort_session(onnx_path: Path, num_threads: int | None, label: str = "model",
                load: Callable[[Path], str | bytes] = str) -> Any:
    """A CPU onnxruntime session of ``load(onnx_path)`` (a path or serialized graph) with
    ``num_threads`` intra-op threads; a file onnxruntime cannot load raises :class:`ModelError`."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    if num_threads:
        so.intra_op_num_threads = num_threads
        so.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(load(onnx_path), so, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelError(f"{label} file {onnx_path}: onnxruntime cannot load it ({exc})") from exc


class _OrtRunner:
    def __init__(self, onnx_path: Path, num_threads: int | None) -> None:
        self.session = ort_session(onnx_path, num_threads, load=_with_raw_landmark_heat)
        self.input_name = self.session.get_inputs()[0].name

    def __call__(self, batch: npt.NDArray[np.uint8]) -> RawOutputs:
        outs = self.session.run(None, {self.input_name: batch})
        return tuple(np.asarray(o, dtype=np.float32) for o in outs)


def _with_raw_landmark_heat(onnx_path: Path) -> bytes:
    """The ONNX graph of ``onnx_path`` with one more output: the landmark heat before its
    peak mask (the ``Sigmoid`` input of the ``Mul`` that produces ``landmark_heat``). Same weights,
    same four outputs first; the file itself is not changed (its checksum stays valid)."""
    import onnx

    model = onnx.load(str(onnx_path))
    graph = model.graph
    if any(o.name == RAW_LANDMARK_OUTPUT for o in graph.output):
        return bytes(model.SerializeToString())
    mul = [n for n in graph.node if "landmark_heat" in n.output and n.op_type == "Mul"]
    if len(mul) != 1:
        raise ModelError(f"model file {onnx_path}: expected one Mul node producing landmark_heat, found {len(mul)}")
    producer = {out: n.op_type for n in graph.node for out in n.output}
    raw = [i for i in mul[0].input if producer.get(i) == "Sigmoid"]
    if len(raw) != 1:
        raise ModelError(f"model file {onnx_path}: landmark_heat is not a Sigmoid times its peak mask (inputs {list(mul[0].input)})")
    graph.node.append(onnx.helper.make_node("Identity", raw, [RAW_LANDMARK_OUTPUT]))
    graph.output.append(onnx.helper.make_tensor_value_info(RAW_LANDMARK_OUTPUT, onnx.TensorProto.FLOAT, None))
    return bytes(model.SerializeToString())


class _CvDnnRunner:
    def __init__(self, onnx_path: Path, num_threads: int | None) -> None:
        if num_threads:
            cv2.setNumThreads(num_threads)
        try:
            self.net = cv2.dnn.readNetFromONNX(str(onnx_path))
        except cv2.error as exc:
            raise ModelError(f"model file {onnx_path}: cv2.dnn cannot load it ({exc})") from exc
        self.names = self.net.getUnconnectedOutLayersNames()

    def __call__(self, batch: npt.NDArray[np.uint8]) -> RawOutputs:
        self.net.setInput(np.ascontiguousarray(batch))
        outs = self.net.forward(self.names)
        return tuple(np.asarray(o, dtype=np.float32) for o in outs)


class _TorchRunner:
    def __init__(self, net: Any, num_threads: int | None) -> None:
        import torch

        from tasks.detection.rinknet_model import RinkNetExport

        if num_threads:
            torch.set_num_threads(num_threads)
        self.torch = torch
        self.graph = RinkNetExport(net).eval()
        self._n_landmark = int(net.config.n_landmark)

    def __call__(self, batch: npt.NDArray[np.uint8]) -> RawOutputs:
        captured: list[Any] = []
        # the landmark heat before peak masking (5th output, as the onnxruntime runner gives)
        hook = self.graph.net.register_forward_hook(lambda _m, _i, out: captured.append(out[1]))
        try:
            with self.torch.inference_mode():
                outs = self.graph(self.torch.from_numpy(np.ascontiguousarray(batch)))
                raw = self.torch.sigmoid(captured[0][:, : self._n_landmark])
        finally:
            hook.remove()
        return (*(o.numpy().astype(np.float32) for o in outs), raw.numpy().astype(np.float32))


@dataclass(frozen=True)
class DecodeConfig:
    """Score thresholds of the heads and the person post-processing."""

    person_threshold: float = 0.3
    landmark_threshold: float = 0.3
    max_landmarks: int = 200
    post: PostprocessConfig = field(default_factory=lambda: PostprocessConfig(score_threshold=0.0))
    #: landmark position = heat²-weighted mean of the decoded positions of the 3×3 cells
    #: around the peak (needs the heat before peak masking; measured better in zoomed views,
    #: docs/benchmarks/detection.md "Landmarks"); False: the peak cell's own offset only
    landmark_subpixel: bool = True

    def __post_init__(self) -> None:
        for name in ("person_threshold", "landmark_threshold"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise InvalidArgumentError(name, v, "a number in (0, 1)")


def decode_persons(
    heat: npt.NDArray[np.float32], reg: npt.NDArray[np.float32], sx: float, sy: float, cfg: DecodeConfig
) -> Detections:
    """One frame: peak-masked heat (P, h, w), reg (4, h, w) → boxes in original pixels.

    ``sx, sy``: network-input size / original size per axis.
    """
    c, iy, ix = np.nonzero(heat > cfg.person_threshold)
    if len(c) == 0:
        return Detections.empty()
    score = heat[c, iy, ix]
    lw, lh, dx, dy = reg[:, iy, ix]
    w = np.exp(np.clip(lw, -4, 6)) * STRIDE
    h = np.exp(np.clip(lh, -4, 6)) * STRIDE
    cx = (ix + dx) * STRIDE
    cy = (iy + dy) * STRIDE
    xyxy = np.stack([(cx - w / 2) / sx, (cy - h / 2) / sy, (cx + w / 2) / sx, (cy + h / 2) / sy], axis=1)
    return postprocess(Detections(xyxy, score, c.astype(np.int32), PERSON_CLASSES), cfg.post)


def decode_landmarks(
    heat: npt.NDArray[np.float32],
    reg: npt.NDArray[np.float32],
    sx: float,
    sy: float,
    cfg: DecodeConfig,
    raw: npt.NDArray[np.float32] | None = None,
) -> LandmarkDetections:
    """One frame: peak-masked heat (G, h, w), reg (2, h, w) → points in original pixels.

    ``raw``: (G, h, w) the heat before peak masking; with it (and ``cfg.landmark_subpixel``)
    a point is the heat²-weighted mean of the decoded positions (cell + offset) of the 3×3
    cells around its peak, else the peak cell's own decoded position.
    Continuous pixel coordinates (pixel c spans [c, c+1), the oracle's convention)."""
    g, iy, ix = np.nonzero(heat > cfg.landmark_threshold)
    if len(g) == 0:
        return LandmarkDetections.empty()
    score = heat[g, iy, ix]
    order = np.argsort(-score, kind="stable")[: cfg.max_landmarks]
    g, iy, ix, score = g[order], iy[order], ix[order], score[order]
    if raw is not None and cfg.landmark_subpixel:
        if raw.shape != heat.shape:
            raise InvalidArgumentError("raw", raw.shape, f"the heat's shape {heat.shape}")
        h, w = heat.shape[1:]
        d = np.arange(-1, 2)
        oy, ox = (a.reshape(-1) for a in np.meshgrid(d, d, indexing="ij"))
        cy, cx = iy[:, None] + oy[None, :], ix[:, None] + ox[None, :]  # (N, 9)
        inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        cyc, cxc = np.clip(cy, 0, h - 1), np.clip(cx, 0, w - 1)
        wgt = np.where(inside, raw[g[:, None], cyc, cxc], 0.0) ** 2
        wsum = wgt.sum(axis=1)
        wgt[wsum <= 0, 4] = 1.0  # (cannot happen with a positive peak; keeps the peak's own offset)
        wgt /= wgt.sum(axis=1, keepdims=True)
        u = ((cxc + reg[0, cyc, cxc]) * wgt).sum(axis=1) * STRIDE / sx
        v = ((cyc + reg[1, cyc, cxc]) * wgt).sum(axis=1) * STRIDE / sy
    else:
        u = (ix + reg[0, iy, ix]) * STRIDE / sx
        v = (iy + reg[1, iy, ix]) * STRIDE / sy
    groups = np.asarray(LANDMARK_GROUPS)[g]
    return LandmarkDetections(np.stack([u, v], axis=1), score, groups)


_CACHE: dict[tuple[str, str, int | None], tuple[_Runner, dict[str, Any]]] = {}
_CACHE_LOCK = threading.Lock()
#: id(runner) → (key of the last frames, persons, landmarks): see RinkNetDetector.detect_all
_MEMO: dict[int, tuple[Any, list[Detections], list[LandmarkDetections], list[Any]]] = {}


_STAGE_CACHE: dict[tuple[str, str, int | None], tuple[Any, dict[str, Any]]] = {}


def load_second_stage(
    model_dir: str | Path | None, num_threads: int | None, kind: str,
    read_manifest: Callable[[Path], dict[str, Any]], make_runner: Callable[[Path], Any],
) -> tuple[Any, dict[str, Any]]:
    """(runner, manifest) of a second-stage model (``kind``: person refiner, landmark refiner) in
    ``model_dir`` (default ``models/``), loaded once per (folder, kind, threads) and shared by
    every detector built on it: ``read_manifest(folder)``, then ``make_runner(folder)`` (which
    verifies its file's checksum)."""
    d = Path(model_dir) if model_dir is not None else MODELS_DIR
    key = (str(d.resolve()), kind, num_threads)
    with _CACHE_LOCK:
        if key not in _STAGE_CACHE:
            manifest = read_manifest(d)
            _STAGE_CACHE[key] = (make_runner(d), manifest)
        return _STAGE_CACHE[key]


def second_stage_runner(
    model_dir: str | Path | None, num_threads: int | None, kind: str,
    read_manifest: Callable[[Path], dict[str, Any]], make_runner: Callable[[Path], Any],
    net: Any, make_torch_runner: Callable[[Any], Any], max_batch: int,
) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """(runner, manifest, architecture) of a second-stage model for its constructor: the
    in-memory torch ``net`` through ``make_torch_runner`` (training, tests; no files, empty
    manifest) or the shipped files through :func:`load_second_stage`; ``max_batch`` (crops per
    runtime call) is checked here for both."""
    if max_batch < 1:
        raise InvalidArgumentError("max_batch", max_batch, "an integer >= 1")
    if net is not None:
        return make_torch_runner(net), {}, net.config.to_dict()
    runner, manifest = load_second_stage(model_dir, num_threads, kind, read_manifest, make_runner)
    return runner, manifest, manifest["config"]


def _load_runner(model_dir: Path, backend: str, num_threads: int | None) -> tuple[_Runner, dict[str, Any]]:
    key = (str(model_dir.resolve()), backend, num_threads)
    with _CACHE_LOCK:
        if key not in _CACHE:
            manifest = load_manifest(model_dir)
            runner: _Runner
            if backend == "onnxruntime":
                runner = _OrtRunner(verified_path(model_dir, ONNX_NAME), num_threads)
            elif backend == "cv2":
                runner = _CvDnnRunner(verified_path(model_dir, ONNX_NAME), num_threads)
            else:
                runner = _TorchRunner(load_torch_model(model_dir), num_threads)
            _CACHE[key] = (runner, manifest)
        return _CACHE[key]


class RinkNetDetector:
    """Default person + landmark detector.

    Args:
        model_dir: folder with ``rinknet.json`` and weights (default: the shipped ``models/``).
        backend: ``onnxruntime`` (default, fastest here), ``torch`` (eager) or ``cv2`` (cv2.dnn).
        num_threads: intra-op threads (default 1: measured faster than 2 on this shared 2-core
            machine, and the pipeline runs chunks in parallel; None: the runtime's default).
        batch_size: frames per forward pass.
        decode: thresholds (see :class:`DecodeConfig`).
        net: an in-memory torch RinkNet (used during training; skips the files).
        scales: input scales run per frame; ``(1.0, 0.5)`` adds a half-size pass that finds
            the large players of zoomed-in views (+25 % compute; see docs/benchmarks/detection.md).
        scale_switch_px: box height (network-input px) from which the reduced pass is trusted.
        refine: run the person refiner (:mod:`tasks.detection.refine`) on every person box
            (default; ``False``: RinkNet's own classes and boxes).
        refiner_dir: folder with ``refiner.json`` (default: ``model_dir`` when it holds one,
            else the shipped ``models/``); a missing or corrupt file raises :class:`ModelError`.
        refine_config: :class:`~tasks.detection.refine.RefineConfig` (default: the manifest's).
        landmark_refine: run the geometry-guided second landmark pass
            (:mod:`tasks.detection.landmark_refine`); ``landmark_refine_config`` tunes it.
        landmark_points: run the landmark point refiner (:mod:`tasks.detection.landmark_point`:
            fine heatmaps over full-resolution crops at the landmark candidates) after it
            (default since Round 8); ``False`` keeps RinkNet's own landmark points.
        landmark_points_dir: folder with ``landmarks.json`` (default: ``model_dir`` when it holds
            one, else the shipped ``models/``); a missing or corrupt file raises :class:`ModelError`.
        landmark_points_config: :class:`~tasks.detection.landmark_point.LandmarkPointDecodeConfig`
            (default: the manifest's), or a mapping of its fields that override the manifest's
            (how a pipeline config's ``detector_options`` sets them, e.g. ``{"cover_px": 26}``).
        landmark_after: the step after localisation (Round 8,
            :mod:`tasks.homography.landmarks_after`): the flows' chunk stage adds the refiner's weak
            peaks that the chunk's homography confirms to the landmarks it stores. ``True``: its
            default :class:`~tasks.homography.landmarks_after.AfterLocalisationConfig`; a mapping
            of its fields or a config; None (the default) / ``False``: off; ``"default"``: on
            exactly when ``landmark_points`` is. Needs ``landmark_points``; the refiner then keeps
            its weak peaks (:attr:`weak_landmarks`). Opt-in: its snapping moves stored points onto
            the chunk's fitted homography, so they are no longer independent detections, and no
            downstream stage reads the stored landmarks (docs/benchmarks/detection.md, Round 8).
    """

    def __init__(
        self,
        model_dir: str | Path | None = None,
        backend: str = "onnxruntime",
        num_threads: int | None = 1,
        batch_size: int = 4,
        decode: DecodeConfig | None = None,
        net: Any = None,
        scales: Sequence[float] = (1.0,),
        scale_switch_px: float = 64.0,
        refine: bool = True,
        refiner_dir: str | Path | None = None,
        refine_config: Any = None,
        landmark_refine: bool = True,
        landmark_refine_config: LandmarkRefineConfig | None = None,
        landmark_points: bool = True,
        landmark_points_dir: str | Path | None = None,
        landmark_points_config: Any = None,
        landmark_after: Any = None,
    ) -> None:
        if backend not in BACKENDS:
            raise InvalidArgumentError("backend", backend, ", ".join(BACKENDS))
        self.scales = tuple(float(s) for s in scales)
        if not self.scales or self.scales[0] != 1.0 or any(not 0 < s < 1 for s in self.scales[1:]):
            raise InvalidArgumentError("scales", scales, "1.0 first, then factors in (0, 1), e.g. (1.0, 0.5)")
        self.scale_switch_px = float(scale_switch_px)
        if batch_size < 1:
            raise InvalidArgumentError("batch_size", batch_size, "an integer >= 1")
        self.decode = decode or DecodeConfig()
        self.batch_size = batch_size
        self.runner: _Runner
        if net is not None:
            self.runner = _TorchRunner(net, num_threads)
            cfg = net.config
            self.input_wh = (cfg.input_w, cfg.input_h)
        else:
            d = Path(model_dir) if model_dir is not None else MODELS_DIR
            self.runner, manifest = _load_runner(d, backend, num_threads)
            self.input_wh = (int(manifest["config"]["input_w"]), int(manifest["config"]["input_h"]))
        # geometry-guided second landmark pass (tasks.detection.landmark_refine); the camera
        # fitted on one frame is the identity prior of the next (verified by measure_frame)
        self.landmark_refine = LandmarkRefineConfig() if landmark_refine_config is None else landmark_refine_config
        self.landmark_refine_enabled = bool(landmark_refine)
        self._lm_prev_H: npt.NDArray[np.float64] | None = None
        self._lm_misses = 0  # frames since the last fit (cold starts are rationed after one)
        #: per frame of the last detect_all (landmark point refiner on): its RefinerRecord
        self.last_refiner_records: list[Any] = []
        # landmark point refiner (tasks.detection.landmark_point): fine heatmaps over
        # full-resolution crops at the landmark candidates; files as the person refiner's
        self.landmark_points: Any = None
        if landmark_points:
            from tasks.detection.landmark_point import LANDMARK_POINT_MANIFEST, LandmarkPointRefiner

            if landmark_points_dir is None:
                own_lp = Path(model_dir) / LANDMARK_POINT_MANIFEST if model_dir is not None else None
                landmark_points_dir = own_lp.parent if own_lp is not None and own_lp.is_file() else MODELS_DIR
            overrides = dict(landmark_points_config) if isinstance(landmark_points_config, Mapping) else None
            self.landmark_points = LandmarkPointRefiner(
                landmark_points_dir, num_threads=num_threads, config=None if overrides is not None else landmark_points_config
            )
            if overrides:
                from dataclasses import replace as _replace_lp

                try:
                    self.landmark_points.config = _replace_lp(self.landmark_points.config, **overrides)
                except TypeError as exc:
                    raise InvalidArgumentError("landmark_points_config", overrides,
                                               "fields of LandmarkPointDecodeConfig") from exc
        self.landmark_after: Any = None
        if landmark_after == "default":  # on with the refiner, off without it
            landmark_after = True if self.landmark_points is not None else None
        if landmark_after is not None and landmark_after is not False:
            from dataclasses import replace as _replace

            from tasks.homography.landmarks_after import AfterLocalisationConfig

            if self.landmark_points is None:
                raise InvalidArgumentError("landmark_after", landmark_after, "None or False without landmark_points")
            after = AfterLocalisationConfig() if landmark_after is True else (
                landmark_after if isinstance(landmark_after, AfterLocalisationConfig)
                else AfterLocalisationConfig(**dict(landmark_after)))
            self.landmark_after = after
            lpc = self.landmark_points.config
            if lpc.weak_threshold is None or lpc.weak_threshold > after.min_score:
                self.landmark_points.config = _replace(lpc, weak_threshold=after.min_score)
        # second stage (tasks.detection.refine): re-classify / tighten each person box from a
        # full-resolution crop; its files come from refiner_dir, else model_dir when that holds
        # a refiner.json, else the shipped models/
        self.refiner: Any = None
        if refine:
            from tasks.detection.refine import REFINER_MANIFEST, Refiner

            if refiner_dir is None:
                own = Path(model_dir) / REFINER_MANIFEST if model_dir is not None else None
                refiner_dir = own.parent if own is not None and own.is_file() else MODELS_DIR
            self.refiner = Refiner(refiner_dir, num_threads=num_threads, config=refine_config)

    def preprocess(
        self, frames: Sequence[Frame], input_wh: tuple[int, int] | None = None
    ) -> tuple[npt.NDArray[np.uint8], list[tuple[float, float]]]:
        """Resize to the network input: → (B, h_in, w_in, 3) uint8 and per-frame (sx, sy)."""
        W, H = input_wh or self.input_wh
        out = np.empty((len(frames), H, W, 3), np.uint8)
        scales = []
        for i, f in enumerate(frames):
            out[i] = cv2.resize(f, (W, H), interpolation=cv2.INTER_AREA) if f.shape[:2] != (H, W) else f
            scales.append((W / f.shape[1], H / f.shape[0]))
        return out, scales

    def detect_all(self, frames: Sequence[Frame]) -> tuple[list[Detections], list[LandmarkDetections]]:
        """Persons and landmarks of each frame from one forward pass per batch.

        The last result is remembered per loaded model, so a person detector and a landmark
        detector called one after the other on the same frames (as the pipeline does) share
        one forward pass.
        """
        frames = validate_frames(frames)
        key = (
            self.decode,
            self.landmark_refine if self.landmark_refine_enabled else None,
            None if self.landmark_points is None else (id(self.landmark_points.runner), self.landmark_points.config),
            None if self.refiner is None else (id(self.refiner.runner), self.refiner.config),
            tuple((id(f), f.shape, hashlib.blake2b(f[::47, ::53].tobytes(), digest_size=8).digest()) for f in frames),
        )
        memo = _MEMO.get(id(self.runner))
        if memo is not None and memo[0] == key:
            self.last_refiner_records = list(memo[3])
            return list(memo[1]), list(memo[2])
        self.last_refiner_records = []
        persons, lms = self._run(frames)
        if self.refiner is not None:
            persons = self.refiner.refine(frames, persons)
        _MEMO[id(self.runner)] = (key, persons, lms, list(self.last_refiner_records))
        return list(persons), list(lms)

    @property
    def weak_landmarks(self) -> list[LandmarkDetections] | None:
        """Per frame of the last :meth:`detect_all`: the landmark point refiner's peaks below its
        threshold but ≥ its ``weak_threshold`` (None when the refiner or ``weak_threshold`` is
        off) — the candidates of :func:`tasks.homography.landmarks_after.add_landmarks_after`."""
        if self.landmark_points is None or self.landmark_points.config.weak_threshold is None:
            return None
        return [r.weak for r in self.last_refiner_records]

    def _run(self, frames: list[Frame]) -> tuple[list[Detections], list[LandmarkDetections]]:
        persons: list[Detections] = []
        lms: list[LandmarkDetections] = []
        W, H = self.input_wh
        for b0 in range(0, len(frames), self.batch_size):
            chunk = frames[b0 : b0 + self.batch_size]
            per_scale = []
            for scale in self.scales:
                wh = (W, H) if scale == 1.0 else (max(32, round(W * scale / 32) * 32), max(32, round(H * scale / 32) * 32))
                batch, factors = self.preprocess(chunk, wh)
                outs = self.runner(batch)
                ph, pr, lh, lr = outs[:4]
                lraw = outs[4] if len(outs) > 4 else None  # cv2.dnn: no pre-mask heat
                rows = []
                lp_inputs = []
                for j, (sx, sy) in enumerate(factors):
                    raw_j = None if lraw is None else lraw[j]
                    lm_j, located_j = self._landmarks(chunk[j], lh[j], lr[j], raw_j, sx, sy, scale == 1.0)
                    rows.append((decode_persons(ph[j], pr[j], sx, sy, self.decode), lm_j, sy))
                    if self.landmark_points is not None and scale == 1.0:
                        from tasks.detection.landmark_point import FrameLandmarkInput

                        lp_inputs.append(FrameLandmarkInput(
                            lm_j, lh[j] if raw_j is None else raw_j, lr[j], (sx, sy), STRIDE, located_j,
                            self._lm_prev_H if located_j is not None else None,
                            person_xyxy=rows[-1][0].xyxy))  # masked in the refiner's temporal_camera
                if lp_inputs:  # one batched refiner call for the chunk's full-scale landmarks
                    refined = self.landmark_points.refine(chunk, lp_inputs)
                    self.last_refiner_records += self.landmark_points.last_records
                    rows = [(p, r, s) for (p, _l, s), r in zip(rows, refined, strict=True)]
                per_scale.append(rows)
            for j in range(len(chunk)):
                if len(self.scales) == 1:
                    persons.append(per_scale[0][j][0])
                    lms.append(per_scale[0][j][1])
                else:
                    p, lm = _merge_scales([ps[j] for ps in per_scale], self.scale_switch_px, self.decode)
                    persons.append(p)
                    lms.append(lm)
        return persons, lms

    def _landmarks(
        self,
        frame: Frame,
        heat: npt.NDArray[np.float32],
        reg: npt.NDArray[np.float32],
        raw: npt.NDArray[np.float32] | None,
        sx: float,
        sy: float,
        full_scale: bool,
    ) -> tuple[LandmarkDetections, LandmarkDetections | None]:
        """One frame's landmarks: the peak decode, then (full-scale pass, when enabled) the
        geometry-guided second pass on the heat before peak masking (or the masked heat
        where the runtime gives no other). Also returns the pass's ``located`` projections
        (None when it did not run)."""
        first = decode_landmarks(heat, reg, sx, sy, self.decode, raw)
        if not (self.landmark_refine_enabled and full_scale):
            return first, None
        from tasks.detection.landmark_refine import refine_landmarks

        if self._lm_prev_H is None and self._lm_misses % self.landmark_refine.cold_start_every:
            self._lm_misses += 1
            return first, None
        peak_uv = None
        if raw is not None and self.decode.landmark_subpixel and self.landmark_refine.crowded_peak_position:
            peak_uv = decode_landmarks(heat, reg, sx, sy, self.decode).uv  # same points, peak positions
        res = refine_landmarks(
            first, heat if raw is None else raw, reg, (sx, sy), (frame.shape[1], frame.shape[0]),
            prev_H=self._lm_prev_H, first_peak_uv=peak_uv, stride=STRIDE, config=self.landmark_refine,
        )
        self._lm_prev_H = res.fit.H
        self._lm_misses = 0 if res.fit.H is not None else self._lm_misses + 1
        return res.detections, (res.located if res.fit.H is not None else None)

    def reset_landmark_prior(self) -> None:
        """Forget the camera carried from the last frame (call between unrelated videos; not
        named ``reset``, which the flows take for a per-chunk stateful backend)."""
        self._lm_prev_H = None
        self._lm_misses = 0
        if self.landmark_points is not None:
            self.landmark_points.reset()

    def for_video(self) -> RinkNetDetector:
        """A view of this detector for one video segment (a flow chunk): the same loaded
        models (shared, not copied) with its own landmark state — the camera carried from
        frame to frame by the geometry pass and the point refiner. The flows share one loaded
        detector between chunks that run concurrently, so each chunk takes a view: otherwise
        one chunk's (or game's) last camera would seed another's first frame and the results
        would depend on the order chunks run in."""
        view = copy.copy(self)
        if self.landmark_points is not None:
            view.landmark_points = self.landmark_points.for_video()
        view._lm_prev_H = None
        view._lm_misses = 0
        view.last_refiner_records = []
        return view

    def detect(self, frames: Sequence[Frame]) -> list[Detections]:
        return self.detect_all(frames)[0]

    def detect_landmarks(self, frames: Sequence[Frame]) -> list[LandmarkDetections]:
        return self.detect_all(frames)[1]


def _merge_scales(
    results: list[tuple[Detections, LandmarkDetections, float]], switch_px: float, cfg: DecodeConfig
) -> tuple[Detections, LandmarkDetections]:
    """Merge per-scale results of one frame (first = full network input, then smaller ones).

    Boxes: each scale is trusted in its own size range (as SNIP), measured in full-pass input
    pixels: the full pass below ``switch_px``, the next pass from there up (each further one
    an octave higher); then NMS + cross-class de-duplication. Landmarks: the union, a
    point dropped when a higher-scored one of the same group lies within 4 px (input pixels
    of the full pass).
    """
    boxes, lms = [], []
    sy_full = results[0][2]
    for i, (d, lm, _sy) in enumerate(results):
        h_full = (d.xyxy[:, 3] - d.xyxy[:, 1]) * sy_full  # height in full-pass input pixels
        keep = h_full < switch_px if i == 0 else h_full >= switch_px * 2 ** (i - 1)
        if 0 < i < len(results) - 1:
            keep &= h_full < switch_px * 2**i  # a middle scale covers one octave
        boxes.append(d[np.flatnonzero(keep)])
        lms.append(lm)
    xyxy = np.concatenate([b.xyxy for b in boxes])
    score = np.concatenate([b.score for b in boxes])
    cid = np.concatenate([b.class_id for b in boxes])
    # contact points travel with their boxes (when every scale's detections carry them)
    contacts = [b.contact_uv for b in boxes]
    contact = None if any(c is None for c in contacts) else np.concatenate([c for c in contacts if c is not None])
    merged = postprocess(Detections(xyxy, score, cid, PERSON_CLASSES, contact), cfg.post)
    uv = np.concatenate([m.uv for m in lms])
    sc = np.concatenate([m.score for m in lms])
    gr = np.concatenate([m.group for m in lms]) if len(uv) else np.zeros(0, dtype=str)
    order = np.argsort(-sc, kind="stable")
    radius = 4.0 / sy_full
    kept: list[int] = []
    for i in order:
        if all(gr[k] != gr[i] or np.hypot(*(uv[k] - uv[i])) > radius for k in kept):
            kept.append(int(i))
    idx = np.asarray(kept, dtype=np.int64)
    return merged, LandmarkDetections(uv[idx], sc[idx], gr[idx])


class RinkNetLandmarkDetector:
    """The landmark half of :class:`RinkNetDetector` (same arguments; shares the loaded model)."""

    @property
    def landmark_after(self) -> Any:
        """The shared detector's step after localisation (see :class:`RinkNetDetector`)."""
        return self.shared.landmark_after

    @property
    def weak_landmarks(self) -> list[LandmarkDetections] | None:
        """See :attr:`RinkNetDetector.weak_landmarks`."""
        return self.shared.weak_landmarks

    @property
    def last_refiner_records(self) -> list[Any]:
        """See :attr:`RinkNetDetector.last_refiner_records` (the point refiner's per-frame records)."""
        return self.shared.last_refiner_records

    @property
    def landmark_points(self) -> Any:
        """The shared detector's landmark point refiner (None without it)."""
        return self.shared.landmark_points

    def __init__(self, shared: RinkNetDetector | None = None, **kwargs: Any) -> None:
        self.shared = shared or RinkNetDetector(**kwargs)

    def for_video(self) -> RinkNetLandmarkDetector:
        """A view with its own landmark state (see :meth:`RinkNetDetector.for_video`)."""
        return RinkNetLandmarkDetector(self.shared.for_video())

    def detect(self, frames: Sequence[Frame]) -> list[LandmarkDetections]:
        return self.shared.detect_landmarks(frames)


def rinknet_torch_detector(**kwargs: Any) -> RinkNetDetector:
    """RinkNet run by torch eager (for comparison; slower than onnxruntime here)."""
    return RinkNetDetector(backend="torch", **kwargs)


def rinknet_torch_landmark_detector(**kwargs: Any) -> RinkNetLandmarkDetector:
    return RinkNetLandmarkDetector(backend="torch", **kwargs)
