"""Geometry-guided second landmark pass: recovery of weak points near the fitted projections,
rejection of far ones, empty frames, input checks, and the runner's pre-mask heat output."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.landmark_refine import (
    LandmarkRefineConfig,
    LandmarkRefineError,
    refine_landmarks,
    search_evidence,
)
from tasks.detection.rinknet import (
    MODELS_DIR,
    ONNX_NAME,
    DecodeConfig,
    _with_raw_landmark_heat,
    decode_landmarks,
)
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError
from tasks.homography.simulate import camera_path, visible_landmarks
from tasks.rink import LANDMARK_GROUPS

W, H = 1280, 720
S = 0.5  # network input / original
STRIDE = 4
GRID = (len(LANDMARK_GROUPS), int(H * S) // STRIDE, int(W * S) // STRIDE)


def scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Visible landmarks (uv (K, 2), group ids (K,), isolated (K,) bool) of a panning view."""
    cam = camera_path("panning", 1, seed=3)[0]
    uv, _names, groups, _xy = visible_landmarks(cam, margin_px=8.0)
    gi = np.array([LANDMARK_GROUPS.index(g) for g in groups])
    d = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
    isolated = ~((d < 6 * STRIDE / S) & (gi[:, None] == gi[None])).any(axis=1)
    return uv, gi, isolated


def maps(uv: np.ndarray, gi: np.ndarray, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heat (G, h, w) with ``value`` at each point's cell and offsets that decode exactly."""
    heat = np.zeros(GRID, np.float32)
    reg = np.full((2, *GRID[1:]), 0.5, np.float32)
    c = uv * S / STRIDE
    ix, iy = np.floor(c[:, 0]).astype(int), np.floor(c[:, 1]).astype(int)
    heat[gi, iy, ix] = value
    reg[0, iy, ix] = c[:, 0] - ix
    reg[1, iy, ix] = c[:, 1] - iy
    return heat, reg


def dets(uv: np.ndarray, gi: np.ndarray) -> LandmarkDetections:
    return LandmarkDetections(uv.astype(np.float32), np.full(len(uv), 0.9, np.float32), np.asarray(LANDMARK_GROUPS)[gi])


def test_a_weak_peak_near_a_projected_landmark_is_recovered_at_its_own_position() -> None:
    uv, gi, isolated = scene()
    assert len(uv) >= 10 and isolated.sum() >= 4
    weak = np.flatnonzero(isolated)[:3]
    strong = np.setdiff1d(np.arange(len(uv)), weak)
    value = np.full(len(uv), 0.9, np.float32)
    value[weak] = 0.2  # below the first pass's 0.3, above the second pass's evidence threshold
    heat, reg = maps(uv, gi, value)
    res = refine_landmarks(dets(uv[strong], gi[strong]), heat, reg, (S, S), (W, H))
    assert res.fit.H is not None
    assert res.n_recovered == len(weak)
    for k in weak:
        same = res.detections.group == LANDMARK_GROUPS[gi[k]]
        err = np.linalg.norm(res.detections.uv[same] - uv[k], axis=1).min()
        assert err < 0.05
    # the recovered points carry the heat as score; projections without evidence are only "located"
    assert len(res.detections) == len(uv)
    assert not set(map(tuple, res.located.uv.round(1))) & set(map(tuple, res.detections.uv.round(1)))


def test_a_spurious_peak_far_from_every_projection_is_not_recovered() -> None:
    uv, gi, _ = scene()
    heat, reg = maps(uv, gi, np.full(len(uv), 0.9, np.float32))
    g = int(gi[0])
    # a strong cell of group g at least 60 px from every landmark of that group
    far = np.array([W / 2.0, H / 2.0])
    for u in range(8, W - 8, 16):
        for v in range(8, H - 8, 16):
            if np.linalg.norm(uv[gi == g] - (u, v), axis=1).min() > 60:
                far = np.array([u + 0.3, v + 0.3])
                break
        else:
            continue
        break
    fh, fr = maps(far[None], np.array([g]), np.array([0.95], np.float32))
    heat = np.maximum(heat, fh)
    ix, iy = (far * S / STRIDE).astype(int)
    reg[:, iy, ix] = fr[:, iy, ix]
    res = refine_landmarks(dets(uv, gi), heat, reg, (S, S), (W, H))
    assert res.fit.H is not None
    assert res.n_recovered == 0
    assert np.linalg.norm(res.detections.uv - far, axis=1).min() > 30


def test_evidence_of_another_group_does_not_support_a_projection() -> None:
    uv = np.array([[400.0, 300.0]])
    heat = np.zeros(GRID, np.float32)
    reg = np.full((2, *GRID[1:]), 0.5, np.float32)
    heat[2, int(300 * S / STRIDE), int(400 * S / STRIDE)] = 0.9  # group 2 only
    found, score = search_evidence(uv, [1], heat, reg, (S, S), STRIDE, 0.15, 4.0, 2)
    assert np.isnan(found).all() and score[0] == 0
    found, score = search_evidence(uv, [2], heat, reg, (S, S), STRIDE, 0.15, 4.0, 2)
    assert np.isfinite(found).all() and score[0] == pytest.approx(0.9)


def test_a_frame_without_landmarks_gives_an_empty_result_without_error() -> None:
    heat = np.zeros(GRID, np.float32)
    reg = np.zeros((2, *GRID[1:]), np.float32)
    res = refine_landmarks(LandmarkDetections.empty(), heat, reg, (S, S), (W, H))
    assert len(res.detections) == 0 and len(res.located) == 0 and res.n_recovered == 0
    assert res.fit.H is None and "landmarks to fit" in res.fit.reason
    assert len(decode_landmarks(heat, reg, S, S, DecodeConfig(), raw=heat)) == 0


@pytest.mark.parametrize(
    ("heat_shape", "reg_shape", "dtype", "match"),
    [
        ((3, 90, 160), (2, 90, 160), np.float32, "heat must be"),
        (GRID, (2, 45, 80), np.float32, "reg must be"),
        (GRID, (2, *GRID[1:]), np.int32, "float array"),
    ],
)
def test_malformed_maps_raise_an_error_naming_the_shape_or_dtype(
    heat_shape: tuple[int, ...], reg_shape: tuple[int, ...], dtype: type, match: str
) -> None:
    with pytest.raises(LandmarkRefineError, match=match):
        refine_landmarks(LandmarkDetections.empty(), np.zeros(heat_shape, dtype), np.zeros(reg_shape, dtype), (S, S), (W, H))


def test_bad_sizes_and_settings_are_rejected() -> None:
    heat = np.zeros(GRID, np.float32)
    reg = np.zeros((2, *GRID[1:]), np.float32)
    with pytest.raises(LandmarkRefineError, match="image_wh"):
        refine_landmarks(LandmarkDetections.empty(), heat, reg, (S, S), (0, H))
    with pytest.raises(LandmarkRefineError, match="scale_xy"):
        refine_landmarks(LandmarkDetections.empty(), heat, reg, (S, -1.0), (W, H))
    with pytest.raises(InvalidArgumentError, match="evidence_threshold"):
        LandmarkRefineConfig(evidence_threshold=1.5)
    with pytest.raises(InvalidArgumentError, match="drop_unexplained_px"):
        LandmarkRefineConfig(drop_unexplained_px=0.0)


def test_subpixel_decoding_averages_the_decoded_positions_of_the_3x3_cells() -> None:
    heat = np.zeros(GRID, np.float32)
    reg = np.full((2, *GRID[1:]), 0.5, np.float32)
    raw = np.zeros(GRID, np.float32)
    heat[4, 20, 30] = raw[4, 20, 30] = 0.8
    raw[4, 20, 31] = 0.8  # an equal neighbour to the right: the point moves half a cell
    reg[0, 20, 30] = 0.9
    reg[0, 20, 31] = 0.1
    plain = decode_landmarks(heat, reg, S, S, DecodeConfig(landmark_subpixel=False), raw=raw)
    mean = decode_landmarks(heat, reg, S, S, DecodeConfig(), raw=raw)
    np.testing.assert_allclose(plain.uv[0], [(30 + 0.9) * STRIDE / S, (20 + 0.5) * STRIDE / S], atol=1e-4)
    np.testing.assert_allclose(mean.uv[0], [(31.0) * STRIDE / S, (20 + 0.5) * STRIDE / S], atol=1e-4)
    np.testing.assert_allclose(decode_landmarks(heat, reg, S, S, DecodeConfig()).uv, plain.uv)  # no raw: peak only


def test_the_onnx_runner_exposes_the_heat_before_its_peak_mask() -> None:
    import onnxruntime as ort

    sess = ort.InferenceSession(_with_raw_landmark_heat(MODELS_DIR / ONNX_NAME), providers=["CPUExecutionProvider"])
    frame = np.random.default_rng(0).integers(0, 255, (1, 96, 160, 3), dtype=np.uint8)
    _ph, _pr, lh, _lr, raw = sess.run(None, {sess.get_inputs()[0].name: frame})
    assert raw.shape == lh.shape
    peaks = lh > 0
    assert peaks.any()
    np.testing.assert_allclose(raw[peaks], lh[peaks], atol=1e-6)
    assert (raw >= lh - 1e-6).all() and (raw > lh).any()


def test_the_torch_runner_gives_the_same_pre_mask_heat_as_onnxruntime() -> None:
    from tasks.detection.rinknet import RinkNetDetector

    frame = np.random.default_rng(1).integers(0, 255, (1, 96, 160, 3), dtype=np.uint8)
    o = RinkNetDetector(backend="onnxruntime").runner(frame)
    t = RinkNetDetector(backend="torch").runner(frame)
    assert len(o) == len(t) == 5
    np.testing.assert_allclose(o[4], t[4], atol=1e-4)
