"""Round 10 fast paths of the landmark point refiner give the same results as the code they
replace: crops from block means of the integral image, vectorised per-group NMS, and peaks
decoded once for several thresholds."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tasks.detection.landmark_point import (
    LandmarkPointDecodeConfig,
    LandmarkPointError,
    _block_mean_exact,
    area_crops,
    crop_peaks,
    crop_side_px,
    decode_crops,
    extract_point_crops,
    nms_points,
    point_regions,
)
from tasks.detection.landmark_point_model import LandmarkPointConfig, LandmarkPointNet
from tasks.detection.refine import extract_crops
from tasks.detection.types import LandmarkDetections
from tasks.rink import LANDMARK_GROUPS

G = len(LANDMARK_GROUPS)


def _reference_nms(uv: np.ndarray, score: np.ndarray, group: np.ndarray, radius: float) -> np.ndarray:
    """The greedy loop nms_points had before Round 10."""
    p = np.asarray(uv, np.float64).reshape(-1, 2)
    s = np.asarray(score, np.float64).reshape(-1)
    g = np.asarray(group).reshape(-1)
    kept: list[int] = []
    for i in np.argsort(-s, kind="stable"):
        k = np.asarray(kept, np.int64)
        if len(k) and bool(((g[k] == g[i]) & (np.hypot(*(p[k] - p[i]).T) <= radius)).any()):
            continue
        kept.append(int(i))
    return np.asarray(kept, np.int64)


def _reference_point_crops(frame: np.ndarray, centres: np.ndarray, crop: int, context_factor: int):
    """extract_point_crops as it was before Round 10: one cv2 resize per crop."""
    side = crop_side_px(crop, frame.shape[1])
    fine_reg = point_regions(centres, side)
    ctx_reg = point_regions(centres, side * context_factor)
    return extract_crops(frame, fine_reg, (crop, crop)), extract_crops(frame, ctx_reg, (crop, crop)), fine_reg


@pytest.mark.parametrize(("wh", "context_factor"), [((1280, 720), 8), ((640, 360), 8), ((1920, 1080), 8),
                                                   ((1000, 600), 8), ((1280, 720), 3)])
def test_point_crops_equal_one_resize_per_crop_bit_for_bit_inside_across_and_beyond_the_edges(
    wh: tuple[int, int], context_factor: int
) -> None:
    W, H = wh
    rng = np.random.default_rng(W + context_factor)
    frame = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    frame[: H // 3] = 255  # saturated and flat areas too
    centres = np.stack([rng.integers(-W // 4, W + W // 4, 16), rng.integers(-H // 4, H + H // 4, 16)], axis=1)
    centres[:3] = [[0, 0], [W - 1, H - 1], [W // 2, H // 2]]
    got = extract_point_crops(frame, centres, 64, context_factor)
    want = _reference_point_crops(frame, centres, 64, context_factor)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == w.dtype and g.shape == w.shape
        np.testing.assert_array_equal(g, w)


def test_point_crops_of_no_centres_are_empty_and_a_bad_frame_is_refused() -> None:
    frame = np.zeros((72, 128, 3), np.uint8)
    fine, ctx, reg = extract_point_crops(frame, np.zeros((0, 2), np.int64), 64, 8)
    assert fine.shape == ctx.shape == (0, 64, 64, 3) and reg.shape == (0, 4)
    with pytest.raises(LandmarkPointError, match="uint8"):
        area_crops(frame.astype(np.float32), np.array([[0, 0, 64, 64]]), 64)


def test_block_means_hold_exactly_where_checked_and_other_sizes_fall_back_to_resizing() -> None:
    rng = np.random.default_rng(3)
    frame = rng.integers(0, 256, (300, 400, 3), dtype=np.uint8)
    # the integer factors the refiner uses at common widths (1280: 8, 640/960: 4 and 8 ...)
    assert _block_mean_exact(8) and _block_mean_exact(4) and _block_mean_exact(1)
    for side in (64, 128, 96, 100, 40, 512):  # k = 1, 2, non-integer, smaller than the crop
        reg = point_regions(np.array([[50, 60], [390, 10], [200, 150]]), side)
        np.testing.assert_array_equal(area_crops(frame, reg, 64), extract_crops(frame, reg, (64, 64)))


def test_nms_points_keeps_the_same_points_in_the_same_order_as_the_greedy_loop() -> None:
    rng = np.random.default_rng(7)
    for case in range(200):
        n = int(rng.integers(0, 120))
        uv = rng.uniform(0, 40, (n, 2)).astype(np.float32)
        if n > 3 and case % 4 == 0:
            uv[1:3] = uv[0]  # exact duplicates
        score = np.round(rng.uniform(0, 1, n), 1)  # many ties
        group = np.asarray(LANDMARK_GROUPS)[rng.integers(0, 3, n)]
        got = nms_points(uv, score, group, 2.0)
        want = _reference_nms(uv, score, group, 2.0)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want)
    assert nms_points(np.zeros((0, 2)), np.zeros(0), np.zeros(0, str), 2.0).shape == (0,)
    # a group too large for the pairwise matrix: one distance row per kept point, same result
    uv = rng.uniform(0, 80, (1500, 2))
    score = np.round(rng.uniform(0, 1, 1500), 2)
    group = np.asarray(LANDMARK_GROUPS)[rng.integers(0, 2, 1500)]
    np.testing.assert_array_equal(nms_points(uv, score, group, 2.0), _reference_nms(uv, score, group, 2.0))


def _refiner_outputs(seed: int, n_crops: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = 32
    u = rng.uniform(0, 1, (n_crops, G, n, n))
    heat = np.where(u > 0.99, (u - 0.99) * 100, 0.0).astype(np.float32)  # sparse peaks, as a peak-masked map
    off = rng.uniform(0, 1, (n_crops, 2, n, n)).astype(np.float32)
    reg = point_regions(rng.integers(0, 1280, (n_crops, 2)), 64)
    return heat, off, reg


def test_decodes_from_shared_peaks_equal_decoding_the_heat_again() -> None:
    base = LandmarkPointDecodeConfig()
    configs = [
        base,
        replace(base, threshold=0.1, group_threshold=(("circle_point", 0.5),)),
        replace(base, corroborated_threshold=0.15, corroborate_px=30.0),
    ]
    for seed in range(5):
        heat, off, reg = _refiner_outputs(seed)
        anchors = LandmarkDetections(reg[:4, :2].astype(np.float32) + 30, np.ones(4, np.float32),
                                     np.asarray(LANDMARK_GROUPS)[:4])
        peaks = crop_peaks(heat, off, reg, 64, np.full(G, 0.05), base.interior_px)
        for cfg in configs:
            for a in (None, anchors):
                want = decode_crops(heat, off, reg, 64, cfg, 1280, a)
                got = decode_crops(heat, off, reg, 64, cfg, 1280, a, peaks)
                assert len(want) > 0
                np.testing.assert_array_equal(got.uv, want.uv)
                np.testing.assert_array_equal(got.score, want.score)
                np.testing.assert_array_equal(got.group, want.group)
    # peaks taken at a floor above a decode's threshold are not used for it
    heat, off, reg = _refiner_outputs(9)
    high = crop_peaks(heat, off, reg, 64, np.full(G, 0.9), base.interior_px)
    low_cfg = replace(base, threshold=0.1)
    np.testing.assert_array_equal(decode_crops(heat, off, reg, 64, low_cfg, 1280, peaks=high).uv,
                                  decode_crops(heat, off, reg, 64, low_cfg, 1280).uv)


def test_refiner_points_and_weak_peaks_are_unchanged_by_the_shared_decode(monkeypatch: pytest.MonkeyPatch) -> None:
    """LandmarkPointRefiner.refine with peaks decoded once equals refine with every decode
    starting from the heat."""
    import torch

    from tasks.detection import landmark_point as lp
    from tasks.detection.landmark_point import FrameLandmarkInput, LandmarkPointRefiner

    torch.manual_seed(0)
    net = LandmarkPointNet(LandmarkPointConfig(crop=32, widths=(8, 8, 8, 8))).eval()
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (360, 640, 3), dtype=np.uint8) for _ in range(2)]
    first = LandmarkDetections(rng.uniform(20, 340, (6, 2)).astype(np.float32), np.full(6, 0.6, np.float32),
                               np.asarray(LANDMARK_GROUPS)[rng.integers(0, G, 6)])
    inputs = [FrameLandmarkInput(first) for _ in frames]
    # thresholds from the untrained net's own peak scores: some points, more weak peaks
    probe = LandmarkPointRefiner(net=net, config=LandmarkPointDecodeConfig())
    fine, ctx, _ = extract_point_crops(frames[0], probe.centres((640, 360), inputs[0]), probe.crop, probe.context_factor)
    heat = probe.predict(fine, ctx)[0]
    pos = heat[heat > 0]
    cfg = LandmarkPointDecodeConfig(threshold=float(np.quantile(pos, 0.9)), weak_threshold=float(np.quantile(pos, 0.3)))

    def run() -> tuple[list[LandmarkDetections], list[LandmarkDetections]]:
        r = LandmarkPointRefiner(net=net, config=cfg)
        pts = r.refine(frames, inputs)
        return pts, [rec.weak for rec in r.last_records]

    shared = run()
    real = lp.decode_crops  # every decode from the heat: drop the shared peaks
    monkeypatch.setattr(lp, "decode_crops", lambda *a, **k: real(*a[:7], **{n: v for n, v in k.items() if n != "peaks"}))
    fresh = run()
    assert sum(len(p) for p in shared[0]) > 0 and sum(len(w) for w in shared[1]) > 0
    for a, b in zip(shared[0] + shared[1], fresh[0] + fresh[1], strict=True):
        np.testing.assert_array_equal(a.uv, b.uv)
        np.testing.assert_array_equal(a.score, b.score)
        np.testing.assert_array_equal(a.group, b.group)


def _reference_crop_centres(cand_uv, cand_score, image_wh, cover_px, max_crops):
    """crop_centres as it was before Round 10."""
    uv = np.asarray(cand_uv, np.float64).reshape(-1, 2)
    sc = np.asarray(cand_score, np.float64).reshape(-1)
    W, H = image_wh
    ok = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    uv, sc = uv[ok], sc[ok]
    covered = np.zeros(len(uv), bool)
    centres: list[tuple[int, int]] = []
    for i in np.argsort(-sc, kind="stable"):
        if covered[i]:
            continue
        near = ~covered & (np.abs(uv - uv[i]).max(axis=1) <= cover_px / 2)
        c = np.round(uv[near].mean(axis=0))
        centres.append((int(c[0]), int(c[1])))
        covered |= np.abs(uv - c).max(axis=1) <= cover_px
        covered[i] = True
        if len(centres) >= max_crops:
            break
    return np.asarray(centres, np.int64).reshape(-1, 2)


def test_crop_centres_are_the_same_as_the_per_row_maximum_version() -> None:
    from tasks.detection.landmark_point import crop_centres

    rng = np.random.default_rng(11)
    for case in range(100):
        n = int(rng.integers(0, 400))
        uv = rng.uniform(-50, 700, (n, 2))
        if n > 5 and case % 3 == 0:
            uv[:5] = np.round(uv[:5])  # points exactly cover_px apart on an axis
            uv[1] = uv[0] + [20.0, 0.0]
            uv[2] = uv[0] + [10.0, 10.0]
        if n and case % 5 == 0:
            uv[0] = np.nan
        score = np.round(rng.uniform(0, 1, n), 1)
        for cover, most in ((20.0, 96), (26.0, 96), (20.0, 5)):
            np.testing.assert_array_equal(crop_centres(uv, score, (640, 640), cover, most),
                                          _reference_crop_centres(uv, score, (640, 640), cover, most))


def test_refiner_decode_fields_can_be_overridden_by_a_mapping_as_pipeline_options_give_them() -> None:
    from tasks.detection.landmark_point import load_point_manifest
    from tasks.detection.rinknet import RinkNetDetector
    from tasks.errors import InvalidArgumentError

    shipped = LandmarkPointDecodeConfig(**load_point_manifest()["decode"])
    det = RinkNetDetector(refine=False, landmark_points_config={"cover_px": 26, "candidate_threshold": 0.25})
    assert det.landmark_points.config == replace(shipped, cover_px=26.0, candidate_threshold=0.25)
    assert RinkNetDetector(refine=False, landmark_points_config={}).landmark_points.config == shipped
    with pytest.raises(InvalidArgumentError, match="landmark_points_config"):
        RinkNetDetector(refine=False, landmark_points_config={"no_such_field": 1})
