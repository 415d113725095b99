"""The landmark point refiner: candidates and crops, target encoding, decoding of fine heatmaps,
merging with RinkNet's points, model files and the wiring into RinkNetDetector."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tasks.detection.landmark_point import (
    LANDMARK_POINT_MANIFEST,
    LANDMARK_POINT_ONNX,
    FrameLandmarkInput,
    LandmarkPointDecodeConfig,
    LandmarkPointError,
    LandmarkPointRefiner,
    crop_centres,
    crop_side_px,
    decode_crops,
    extract_point_crops,
    heat_candidates,
    merge_points,
    nms_points,
)
from tasks.detection.landmark_point_model import (
    LandmarkPointConfig,
    LandmarkPointNet,
    encode_point_targets,
)
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError, ModelError
from tasks.rink import LANDMARK_GROUPS

G = len(LANDMARK_GROUPS)
SPOT = LANDMARK_GROUPS.index("faceoff_spot")
CIRCLE = LANDMARK_GROUPS.index("circle_point")
TINY = LandmarkPointConfig(crop=32, widths=(8, 8, 8, 8))


def _tiny_net(seed: int = 0) -> LandmarkPointNet:
    import torch

    torch.manual_seed(seed)
    return LandmarkPointNet(TINY).eval()


def test_crop_centres_cover_clustered_candidates_with_few_crops_and_drop_those_outside_the_image() -> None:
    cand = np.array([[100.0, 100.0], [104.0, 98.0], [110.0, 105.0], [300.0, 200.0], [-5.0, 10.0], [50.0, 900.0]])
    score = np.array([0.9, 0.5, 0.4, 0.8, 1.0, 1.0])
    c = crop_centres(cand, score, (1280, 720), cover_px=20.0, max_crops=10)
    assert c.dtype == np.int64 and c.shape == (2, 2)
    # the first crop opens at the best candidate, centred on the mean of its close neighbours
    np.testing.assert_array_equal(c[0], np.round(cand[:3].mean(axis=0)))
    np.testing.assert_array_equal(c[1], [300, 200])
    inside = cand[:4]
    assert all((np.abs(inside[i] - c).max(axis=1) <= 20.0).any() for i in range(4))
    assert len(crop_centres(cand, score, (1280, 720), 20.0, max_crops=1)) == 1
    assert crop_centres(np.zeros((0, 2)), np.zeros(0), (1280, 720), 20.0, 4).shape == (0, 2)
    with pytest.raises(LandmarkPointError, match="3 candidates but 2 scores"):
        crop_centres(cand[:3], score[:2], (1280, 720), 20.0, 4)


def test_fine_and_context_crops_share_their_centre_and_scale_with_the_frame_width() -> None:
    frame = np.zeros((720, 1280, 3), np.uint8)
    frame[:, :, 1] = (np.arange(1280) % 256).astype(np.uint8)[None, :]  # green = column index mod 256
    frame[:, :, 2] = (np.arange(720) % 256).astype(np.uint8)[:, None]  # red = row index mod 256
    fine, ctx, reg = extract_point_crops(frame, np.array([[200, 100]]), crop=64, context_factor=4)
    assert fine.shape == ctx.shape == (1, 64, 64, 3)
    np.testing.assert_array_equal(reg, [[168, 68, 232, 132]])
    np.testing.assert_array_equal(fine[0, 0, :, 1], np.arange(168, 232))  # 1:1 at 1280 px wide
    np.testing.assert_array_equal(fine[0, :, 0, 2], np.arange(68, 132))
    # context: 256 px around the same centre shrunk 4×: its middle quarter is the fine window
    assert abs(int(ctx[0, 32, 32, 1]) - 200) <= 2 and abs(int(ctx[0, 32, 32, 2]) - 100) <= 2
    assert (ctx[0, :7] == 0).all()  # rows above the image (100 − 128 < 0) are black
    assert crop_side_px(64, 1920) == 96 and crop_side_px(64, 1280) == 64 and crop_side_px(64, 640) == 32


def test_heat_candidates_are_the_decoded_positions_of_cells_above_the_threshold() -> None:
    heat = np.zeros((G, 10, 20), np.float32)
    reg = np.full((2, 10, 20), 0.5, np.float32)
    heat[SPOT, 3, 4] = 0.6
    heat[CIRCLE, 3, 4] = 0.2  # same cell, another group: one candidate with the higher heat
    heat[CIRCLE, 7, 10] = 0.1  # below the threshold
    reg[:, 3, 4] = (0.25, 0.75)
    uv, s = heat_candidates(heat, reg, (0.5, 0.5), 4, 0.15)
    np.testing.assert_allclose(uv, [[(4.25) * 8, (3.75) * 8]])
    np.testing.assert_allclose(s, [0.6])
    with pytest.raises(LandmarkPointError, match=r"\(G, h, w\)"):
        heat_candidates(heat[0], reg, (1, 1), 4, 0.1)
    with pytest.raises(LandmarkPointError, match="float"):
        heat_candidates(heat.astype(np.int32), reg, (1, 1), 4, 0.1)


def test_two_landmarks_4_px_apart_get_separate_target_peaks_and_their_own_offsets() -> None:
    cfg = LandmarkPointConfig()
    t = encode_point_targets([[20.3, 30.6], [24.3, 30.6]], [CIRCLE, CIRCLE], [[50.0, 50.0]], [SPOT], cfg)
    h = t["heat"][CIRCLE]
    assert h.shape == (32, 32) and h[15, 10] == 1.0 and h[15, 12] == 1.0
    assert h[15, 11] < 0.7  # a valley between the two peaks
    np.testing.assert_allclose(t["offset"][:, 15, 10], [20.3 / 2 - 10, 30.6 / 2 - 15], atol=1e-5)
    np.testing.assert_allclose(t["offset"][:, 15, 12], [24.3 / 2 - 12, 30.6 / 2 - 15], atol=1e-5)
    assert t["mask"][15, 9:14].all()
    assert t["weight"][SPOT, 25, 25] == 0.0 and t["weight"][SPOT, 5, 5] == 1.0  # hidden landmark: don't care
    assert t["heat"][SPOT].max() == 0.0


def _two_peak_outputs() -> tuple[np.ndarray, np.ndarray]:
    heat = np.zeros((1, G, 32, 32), np.float32)
    off = np.zeros((1, 2, 32, 32), np.float32)
    heat[0, CIRCLE, 15, 10] = 0.9
    heat[0, CIRCLE, 15, 12] = 0.8
    off[0, :, 15, 10] = (0.15, 0.3)
    off[0, :, 15, 12] = (0.15, 0.3)
    heat[0, SPOT, 0, 0] = 0.95  # at the crop's edge: not decoded
    heat[0, SPOT, 20, 20] = 0.1  # below the threshold
    return heat, off


def test_a_fine_heatmap_with_two_close_peaks_decodes_into_two_points_in_frame_pixels() -> None:
    heat, off = _two_peak_outputs()
    reg = np.array([[100, 200, 164, 264]])
    d = decode_crops(heat, off, reg, 64, LandmarkPointDecodeConfig(), 1280)
    assert len(d) == 2 and list(d.group) == ["circle_point"] * 2 and (d.name == "").all()
    np.testing.assert_allclose(d.uv, [[100 + 20.3, 200 + 30.6], [100 + 24.3, 200 + 30.6]], atol=1e-4)
    np.testing.assert_allclose(d.score, [0.9, 0.8])
    # at 1920 px wide the same crop covers a 1.5× larger window
    d2 = decode_crops(heat, off, np.array([[100, 200, 196, 296]]), 64, LandmarkPointDecodeConfig(), 1920)
    np.testing.assert_allclose(d2.uv[0], [100 + 20.3 * 1.5, 200 + 30.6 * 1.5], atol=1e-4)


def test_overlapping_crops_report_a_landmark_once_and_nms_keeps_the_best_of_a_group() -> None:
    heat, off = _two_peak_outputs()
    # a second crop shifted by 8 px sees the same two points 4 cells to the left
    h2 = np.zeros_like(heat)
    o2 = np.zeros_like(off)
    h2[0, CIRCLE, 15, 6], h2[0, CIRCLE, 15, 8] = 0.7, 0.85
    o2[0, :, 15, 6] = o2[0, :, 15, 8] = (0.15, 0.3)
    d = decode_crops(np.concatenate([heat, h2]), np.concatenate([off, o2]),
                     np.array([[100, 200, 164, 264], [108, 200, 172, 264]]), 64, LandmarkPointDecodeConfig(), 1280)
    assert len(d) == 2
    np.testing.assert_allclose(np.sort(d.score), [0.85, 0.9])
    keep = nms_points([[0, 0], [1, 0], [1, 0]], [0.5, 0.9, 0.7], ["a", "a", "b"], 2.0)
    np.testing.assert_array_equal(keep, [1, 2])


def test_decoding_rejects_maps_of_the_wrong_shape_or_dtype() -> None:
    heat, off = _two_peak_outputs()
    reg = np.array([[0, 0, 64, 64]])
    cfg = LandmarkPointDecodeConfig()
    with pytest.raises(LandmarkPointError, match=r"heat must be \(C, G=9, n, n\)"):
        decode_crops(heat[:, :3], off, reg, 64, cfg, 1280)
    with pytest.raises(LandmarkPointError, match="offset must be"):
        decode_crops(heat, off[:, :1], reg, 64, cfg, 1280)
    with pytest.raises(LandmarkPointError, match="1 crops but 2 regions"):
        decode_crops(heat, off, np.zeros((2, 4), np.int64), 64, cfg, 1280)
    with pytest.raises(LandmarkPointError, match="float"):
        decode_crops(heat.astype(np.int64), off, reg, 64, cfg, 1280)
    with pytest.raises(InvalidArgumentError, match="merge"):
        LandmarkPointDecodeConfig(merge="average")
    with pytest.raises(LandmarkPointError, match="heat and reg together"):
        FrameLandmarkInput(LandmarkDetections.empty(), heat=np.zeros((G, 4, 4), np.float32))


def test_inside_the_crops_the_refiners_points_replace_rinknets_and_outside_they_stay() -> None:
    first = LandmarkDetections(np.array([[120.0, 230.0], [500.0, 500.0]], np.float32), np.array([0.9, 0.6], np.float32),
                               np.array(["circle_point", "faceoff_spot"]))
    refined = LandmarkDetections(np.array([[120.3, 230.6], [124.3, 230.6]], np.float32), np.array([0.9, 0.8], np.float32),
                                 np.array(["circle_point", "circle_point"]))
    reg = np.array([[100, 200, 164, 264]])
    m = merge_points(first, refined, reg, LandmarkPointDecodeConfig(), 1280)
    assert len(m) == 3
    np.testing.assert_allclose(np.sort(m.uv[:, 0]), [120.3, 124.3, 500.0], atol=1e-4)
    # union: RinkNet's point stays unless a refiner point of its group lies within merge_px
    far = LandmarkDetections(np.array([[140.0, 250.0]], np.float32), np.array([0.5], np.float32), np.array(["circle_point"]))
    u = merge_points(first, far, reg, LandmarkPointDecodeConfig(merge="union"), 1280)
    assert len(u) == 3
    u2 = merge_points(first, refined, reg, LandmarkPointDecodeConfig(merge="union"), 1280)
    assert len(u2) == 3 and 120.0 not in u2.uv[:, 0].tolist()


def test_a_frame_without_candidates_gives_an_empty_result_and_no_crops() -> None:
    ref = LandmarkPointRefiner(net=_tiny_net())
    frame = np.zeros((180, 320, 3), np.uint8)
    out = ref.refine([frame], [FrameLandmarkInput(LandmarkDetections.empty())])
    assert len(out) == 1 and len(out[0]) == 0
    assert len(ref.centres((320, 180), FrameLandmarkInput(LandmarkDetections.empty()))) == 0
    heat, off = ref.predict(np.zeros((0, 32, 32, 3), np.uint8), np.zeros((0, 32, 32, 3), np.uint8))
    assert heat.shape == (0, G, 16, 16) and off.shape == (0, 2, 16, 16)
    with pytest.raises(LandmarkPointError, match=r"\(N, 32, 32, 3\) uint8"):
        ref.predict(np.zeros((1, 64, 64, 3), np.uint8), np.zeros((1, 64, 64, 3), np.uint8))
    with pytest.raises(LandmarkPointError, match="2 frames but 1"):
        ref.refine([frame, frame], [FrameLandmarkInput(LandmarkDetections.empty())])


def test_a_few_training_steps_run_and_the_exported_onnx_graph_matches_torch(tmp_path: Path) -> None:
    from tasks.detection.training import (
        LandmarkPointData,
        LandmarkPointTrainConfig,
        save_landmark_points,
        train_landmark_points,
    )

    rng = np.random.default_rng(0)
    n = 6
    data = LandmarkPointData(
        rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8), rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8),
        np.array([[10.0, 12.0], [14.0, 12.0], [20.0, 5.0]], np.float32), np.array([CIRCLE, CIRCLE, SPOT]),
        np.array([2, 1, 0, 0, 0, 0]), np.zeros((0, 2), np.float32), np.zeros(0, np.int64), np.zeros(n, np.int64),
        np.array([0, 1, 2, 0, 1, 2]), np.zeros(n, np.int64),
    )
    net, log = train_landmark_points(data, LandmarkPointTrainConfig(steps=2, batch_size=4, log_every=1), net=LandmarkPointNet(TINY))
    assert log["steps_done"] == 2 and all(np.isfinite(h["hm"]) for h in log["history"])
    m = save_landmark_points(net, tmp_path, {"decode": {"threshold": 0.3}})
    assert set(m["sha256"]) == {"landmarks.safetensors", "landmarks.onnx"}
    ort = LandmarkPointRefiner(tmp_path)
    torch_ref = LandmarkPointRefiner(net=net)
    h1, o1 = ort.predict(data.fine[:3], data.context[:3])
    h2, o2 = torch_ref.predict(data.fine[:3], data.context[:3])
    np.testing.assert_allclose(h1, h2, atol=1e-4)
    np.testing.assert_allclose(o1, o2, atol=1e-4)
    # a corrupt graph file is caught by its checksum, naming the file
    (tmp_path / LANDMARK_POINT_ONNX).write_bytes(b"not a model")
    with pytest.raises(ModelError, match=r"landmarks\.onnx.*sha256"):
        LandmarkPointRefiner(tmp_path, num_threads=2)


def test_missing_or_corrupt_landmark_refiner_files_raise_model_error_naming_the_file(tmp_path: Path) -> None:
    from tasks.detection.rinknet import RinkNetDetector

    with pytest.raises(ModelError, match=r"landmarks\.json.*not found.*--stage landmarks"):
        LandmarkPointRefiner(tmp_path)
    (tmp_path / LANDMARK_POINT_MANIFEST).write_text("{broken")
    with pytest.raises(ModelError, match=r"landmarks\.json: invalid JSON"):
        LandmarkPointRefiner(tmp_path)
    (tmp_path / LANDMARK_POINT_MANIFEST).write_text(json.dumps({"config": TINY.to_dict(), "sha256": {LANDMARK_POINT_ONNX: "0" * 64}}))
    with pytest.raises(ModelError, match=r"landmarks\.onnx not found"):
        LandmarkPointRefiner(tmp_path)
    with pytest.raises(ModelError, match=r"landmarks\.onnx not found"):
        RinkNetDetector(refine=False, landmark_points=True, landmark_points_dir=tmp_path)


def test_the_detector_with_the_refiner_returns_valid_points_on_a_rendered_frame() -> None:
    from tasks.detection.rinknet import RinkNetDetector
    from tasks.synth.clip import PreparedClip
    from tasks.synth.config import randomize

    cfg = randomize(11, scenario="game", n_frames=4, camera="fixed", width=640, height=360)
    img, _ = PreparedClip(cfg).render(0, cfg.jpeg_quality)
    det = RinkNetDetector(refine=False, landmark_points=False)
    det.landmark_points = LandmarkPointRefiner(net=_tiny_net())
    lms = det.detect_landmarks([img])[0]
    assert lms.uv.dtype == np.float32 and ((lms.score >= 0) & (lms.score <= 1)).all()
    assert (lms.name == "").all() and set(lms.group) <= set(LANDMARK_GROUPS)


def test_the_refiner_keeps_its_weak_peaks_for_the_step_after_localisation() -> None:
    from tasks.detection.rinknet import RinkNetDetector
    from tasks.synth.clip import PreparedClip
    from tasks.synth.config import randomize

    cfg = randomize(11, scenario="game", n_frames=4, camera="fixed", width=640, height=360)
    clip = PreparedClip(cfg)
    imgs = [clip.render(k, cfg.jpeg_quality)[0] for k in (0, 2)]
    det = RinkNetDetector(refine=False, landmark_points=False)
    assert det.weak_landmarks is None
    det.landmark_points = LandmarkPointRefiner(net=_tiny_net(), config=LandmarkPointDecodeConfig(weak_threshold=0.01, max_crops=6))
    lms = det.detect_landmarks(imgs)
    weak = det.weak_landmarks
    assert weak is not None and len(weak) == 2 and len(det.last_refiner_records) == 2
    for w, lm, rec in zip(weak, lms, det.last_refiner_records, strict=True):
        assert ((w.score >= 0.01) & (w.score < det.landmark_points.config.threshold)).all()
        assert set(w.group) <= set(LANDMARK_GROUPS)
        assert len(rec.unchecked) == len(lm)  # no geometric check: the output is the unchecked set
    # a second detector on the same frames (the pipeline's landmark half) hits the memo: same peaks
    view = det.for_video()
    assert view.last_refiner_records == []
    view.detect_landmarks(imgs)
    assert [len(w) for w in view.weak_landmarks or []] == [len(w) for w in weak]


def test_the_step_after_localisation_needs_the_refiner_and_sets_its_weak_threshold() -> None:
    from tasks.detection.rinknet import RinkNetDetector

    with pytest.raises(InvalidArgumentError, match="landmark_after"):
        RinkNetDetector(refine=False, landmark_points=False, landmark_after=True)
    if not (TRAINED_DIR / LANDMARK_POINT_MANIFEST).is_file():
        pytest.skip("no trained landmark point refiner")
    det = RinkNetDetector(refine=False, landmark_points=True, landmark_points_dir=TRAINED_DIR,
                          landmark_after={"min_score": 0.12, "px": 2.5})
    assert det.landmark_after.px == 2.5 and det.landmark_points.config.weak_threshold == 0.12


def test_the_refiner_with_its_check_is_on_by_default_and_the_step_after_localisation_is_opt_in() -> None:
    from tasks.detection.rinknet import RinkNetDetector

    off = RinkNetDetector(refine=False, landmark_points=False)
    assert off.landmark_points is None and off.landmark_after is None and off.weak_landmarks is None
    if not (TRAINED_DIR / LANDMARK_POINT_MANIFEST).is_file():
        pytest.skip("no trained landmark point refiner")
    on = RinkNetDetector(refine=False)  # Round 8: refiner + geometric check; the step is opt-in
    assert on.landmark_points is not None and on.landmark_after is None
    assert on.landmark_points.config.geometry_threshold == 0.1
    both = RinkNetDetector(refine=False, landmark_after="default")
    assert both.landmark_after is not None and both.landmark_points is not None
    assert both.landmark_points.config.weak_threshold == 0.1


#: a trained landmark point refiner: models/ when it holds one, or the folder named by
#: RINKFLOW_TEST_LANDMARK_POINTS_DIR (e.g. the --out of `rinkflow train --stage landmarks`)
TRAINED_DIR = Path(os.environ.get("RINKFLOW_TEST_LANDMARK_POINTS_DIR") or Path(__file__).resolve().parents[2] / "models")


@pytest.mark.skipif(
    not (TRAINED_DIR / LANDMARK_POINT_MANIFEST).is_file(),
    reason=f"no trained landmark point refiner in {TRAINED_DIR} (rinkflow train --stage landmarks)",
)
def test_a_trained_refiner_finds_more_landmarks_within_3_px_than_rinknet_alone() -> None:
    from tasks.detection.metrics import landmark_scores
    from tasks.detection.rinknet import RinkNetDetector
    from tasks.detection.training import truth_labels
    from tasks.synth.clip import PreparedClip
    from tasks.synth.config import randomize

    cfg = randomize(100_123, scenario="game", n_frames=2, camera="fixed")
    img, ft = PreparedClip(cfg).render(0, cfg.jpeg_quality)
    *_, pts, grp = truth_labels(ft, 1.0, 1.0)
    truth = [(pts, [LANDMARK_GROUPS[g] for g in grp])]
    on = RinkNetDetector(refine=False, landmark_points=True, landmark_points_dir=TRAINED_DIR)
    assert on.landmark_points is not None
    off = RinkNetDetector(refine=False, landmark_points=False)
    r_on = landmark_scores(on.detect_landmarks([img]), truth, 3.0)
    r_off = landmark_scores(off.detect_landmarks([img.copy()]), truth, 3.0)
    assert r_on["n_true"] >= 20
    assert r_on["recall"] >= r_off["recall"] + 0.05 and r_on["recall"] >= 0.85


def test_per_group_thresholds_override_the_global_one_and_come_from_json_objects() -> None:
    heat, off = _two_peak_outputs()
    reg = np.array([[100, 200, 164, 264]])
    low_spot = LandmarkPointDecodeConfig(**json.loads('{"group_threshold": {"faceoff_spot": 0.05}}'))  # a manifest
    assert low_spot.group_threshold == (("faceoff_spot", 0.05),) and hash(low_spot) == hash(
        LandmarkPointDecodeConfig(**json.loads('{"group_threshold": [["faceoff_spot", 0.05]]}')))
    d = decode_crops(heat, off, reg, 64, low_spot, 1280)
    assert sorted(d.group.tolist()) == ["circle_point", "circle_point", "faceoff_spot"]
    np.testing.assert_allclose(d.uv[d.group == "faceoff_spot"], [[140.0, 240.0]], atol=1e-4)
    high_circle = decode_crops(heat, off, reg, 64, LandmarkPointDecodeConfig(group_threshold=(("circle_point", 0.85),)), 1280)
    np.testing.assert_allclose(high_circle.score, [0.9])
    assert LandmarkPointDecodeConfig().group_thresholds().tolist() == [0.3] * G
    with pytest.raises(InvalidArgumentError, match="group_threshold"):
        LandmarkPointDecodeConfig(group_threshold=(("blue_line", 0.2),))
    with pytest.raises(InvalidArgumentError, match="group_threshold"):
        LandmarkPointDecodeConfig(group_threshold=(("circle_point", 1.5),))
    with pytest.raises(InvalidArgumentError, match="corroborate"):
        LandmarkPointDecodeConfig(corroborate="nearby")


def test_a_weak_peak_is_kept_only_when_an_anchor_of_its_group_lies_within_corroborate_px() -> None:
    heat, off = _two_peak_outputs()  # faceoff_spot peak of 0.1 at (140, 240) in frame pixels
    reg = np.array([[100, 200, 164, 264]])
    cfg = LandmarkPointDecodeConfig(corroborated_threshold=0.1, corroborate_px=3.0)

    def spots(anchor_uv: list[float], group: str) -> int:
        a = LandmarkDetections(np.array([anchor_uv], np.float32), np.zeros(1, np.float32), np.array([group]))
        d = decode_crops(heat, off, reg, 64, cfg, 1280, a)
        assert (d.group == "circle_point").sum() == 2  # strong peaks unaffected
        return int((d.group == "faceoff_spot").sum())

    assert spots([141.5, 241.0], "faceoff_spot") == 1
    assert spots([145.0, 240.0], "faceoff_spot") == 0  # too far
    assert spots([140.0, 240.0], "centre_dot") == 0  # other group
    assert len(decode_crops(heat, off, reg, 64, cfg, 1280)) == 2  # no anchors: threshold only
    # the refiner's anchors follow `corroborate`
    first = LandmarkDetections(np.array([[1.0, 2.0]], np.float32), np.ones(1, np.float32), np.array(["goalpost"]))
    located = LandmarkDetections(np.array([[3.0, 4.0]], np.float32), np.zeros(1, np.float32), np.array(["centre_dot"]))
    inp = FrameLandmarkInput(first, located=located)
    ref = LandmarkPointRefiner(net=_tiny_net())
    assert ref.anchors(inp) is None  # off by default
    for mode, groups in (("located", ["centre_dot"]), ("first", ["goalpost"]), ("both", ["centre_dot", "goalpost"])):
        ref.config = LandmarkPointDecodeConfig(corroborated_threshold=0.1, corroborate=mode)
        a = ref.anchors(inp)
        assert a is not None and a.group.tolist() == groups


def test_fallback_merge_keeps_rinknets_point_where_the_refiner_found_none_of_its_group() -> None:
    first = LandmarkDetections(np.array([[120.0, 230.0], [130.0, 240.0]], np.float32), np.array([0.9, 0.7], np.float32),
                               np.array(["circle_point", "faceoff_spot"]))
    refined = LandmarkDetections(np.array([[124.3, 230.6]], np.float32), np.array([0.8], np.float32), np.array(["circle_point"]))
    reg = np.array([[100, 200, 164, 264]])
    rep = merge_points(first, refined, reg, LandmarkPointDecodeConfig(), 1280)
    assert rep.group.tolist() == ["circle_point"]
    fb = merge_points(first, refined, reg, LandmarkPointDecodeConfig(merge="fallback"), 1280)
    # the circle point has a refiner point 4.3 px away (replaced); the spot has none (kept)
    assert sorted(fb.group.tolist()) == ["circle_point", "faceoff_spot"] and 120.0 not in fb.uv[:, 0].tolist()
    fb2 = merge_points(first, refined, reg, LandmarkPointDecodeConfig(merge="fallback", fallback_px=4.0), 1280)
    assert len(fb2) == 3


def test_per_group_truth_crops_add_jittered_crops_around_that_group_and_keep_them_under_the_cap() -> None:
    from types import SimpleNamespace

    from tasks.detection.training import LandmarkPointDataConfig, landmark_point_frame_samples

    frame = np.zeros((720, 1280, 3), np.uint8)
    groups = ["circle_point"] * 3 + ["faceoff_spot"] * 5
    uv = np.array([[100.0 + 120 * i, 300.0] for i in range(len(groups))])
    ft = SimpleNamespace(lm_uv=uv, lm_visible=np.ones(len(groups), bool), lm_group=np.array(groups))
    pcfg = LandmarkPointConfig(crop=32)
    none = LandmarkDetections.empty()

    def sources(cfg: LandmarkPointDataConfig) -> tuple[np.ndarray, np.ndarray]:
        fine, _ctx, labels, src = landmark_point_frame_samples(frame, ft, none, pcfg, cfg, np.random.default_rng(0))
        assert len(fine) == len(labels) == len(src)
        # each truth crop holds the point it was opened at: count crops holding a circle point
        circle = np.array([(lab[1] == CIRCLE).any() for lab, s in zip(labels, src, strict=True) if s == 0])
        return src, circle

    base = LandmarkPointDataConfig(jitter_px=4.0, random_crops=0, false_crops=0)
    src, circle = sources(base)
    assert (src == 0).sum() == 8 and circle.sum() == 3
    more = LandmarkPointDataConfig(jitter_px=4.0, random_crops=0, false_crops=0, group_truth_crops={"circle_point": 3})  # type: ignore[arg-type]
    assert more.group_truth_crops == (("circle_point", 3),)
    np.testing.assert_array_equal(more.crops_per_point(np.array([CIRCLE, SPOT])), [3, 1])
    src, circle = sources(more)
    assert (src == 0).sum() == 3 * 3 + 5 and circle.sum() == 9
    # under a tight cap the override group's crops come first and the cap grows by its extra crops
    capped = LandmarkPointDataConfig(jitter_px=4.0, random_crops=0, false_crops=0, max_truth_crops=2,
                                     group_truth_crops=(("circle_point", 3),))
    src, circle = sources(capped)
    assert (src == 0).sum() == 2 + 3 * 2 and circle.sum() == 8
    # the default config's cache key is unchanged by the new field (old caches stay reusable)
    assert "group_truth_crops" not in base.cache_meta()
    assert more.cache_meta()["group_truth_crops"] == [["circle_point", 3]]
    with pytest.raises(InvalidArgumentError, match="group_truth_crops"):
        LandmarkPointDataConfig(group_truth_crops={"no_such_group": 2})  # type: ignore[arg-type]
    with pytest.raises(InvalidArgumentError, match="group_truth_crops"):
        LandmarkPointDataConfig(group_truth_crops=(("circle_point", -1),))


def test_landmark_clips_cycle_the_given_camera_modes_and_reject_unknown_ones() -> None:
    from tasks.detection.training import LANDMARK_POINT_MODES, landmark_point_configs

    default = landmark_point_configs(8, 5000, n_frames=4)
    assert [c.camera for c in default] == list(LANDMARK_POINT_MODES)
    extra = landmark_point_configs(5, 5000, n_frames=4, modes=("zoom", "panning"))
    assert [c.camera for c in extra] == ["zoom", "panning", "zoom", "panning", "zoom"]
    assert [c.seed for c in extra] == [5000, 5001, 5002, 5003, 5004]
    with pytest.raises(InvalidArgumentError, match="modes"):
        landmark_point_configs(2, 5000, modes=("closeup",))


def _tiny_data(n: int, seed: int, mode: int) -> object:
    from tasks.detection.training import LandmarkPointData

    rng = np.random.default_rng(seed)
    return LandmarkPointData(
        rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8), rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8),
        np.full((n, 2), 12.0, np.float32), np.full(n, CIRCLE), np.ones(n, np.int64),
        np.full((1, 2), 3.0, np.float32), np.array([SPOT]), np.array([1] + [0] * (n - 1)),
        np.full(n, mode, np.int64), np.zeros(n, np.int64), {"frames": n, "build_minutes": 0.5},
    )


def test_concatenated_caches_keep_each_crops_points_and_sum_frames_and_build_time() -> None:
    from tasks.detection.training import LandmarkPointData

    a, b = _tiny_data(3, 0, 0), _tiny_data(2, 1, 2)
    cat = LandmarkPointData.concat([a, b])  # type: ignore[list-item]
    assert len(cat) == 5 and cat.info["frames"] == 5 and cat.info["build_minutes"] == 1.0
    np.testing.assert_array_equal(cat.fine[3:], b.fine)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(cat.mode, [0, 0, 0, 2, 2])
    for i, j, src in ((0, 0, a), (3, 0, b), (4, 1, b)):
        for x, y in zip(cat.crop_points(i), src.crop_points(j), strict=True):  # type: ignore[attr-defined]
            np.testing.assert_array_equal(x, y)
    assert LandmarkPointData.concat([a]) is a  # type: ignore[list-item]
    with pytest.raises(InvalidArgumentError):
        LandmarkPointData.concat([])


def test_fine_tuning_starts_from_the_saved_weights(tmp_path: Path) -> None:
    import torch

    from tasks.detection.training import (
        LandmarkPointTrainConfig,
        load_landmark_points_torch,
        save_landmark_points,
        train_landmark_points,
    )

    data = _tiny_data(6, 2, 1)
    net = _tiny_net(3)
    save_landmark_points(net, tmp_path / "a", {"decode": {}})
    loaded = load_landmark_points_torch(tmp_path / "a")
    assert loaded.config == TINY
    for k, v in net.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    # a tiny learning rate: the fine-tuned weights stay near the start, unlike a fresh net's
    tuned, log = train_landmark_points(data, LandmarkPointTrainConfig(steps=2, batch_size=4, lr=1e-6, log_every=1),  # type: ignore[arg-type]
                                       net=loaded)
    assert log["train_config"]["lr"] == 1e-6
    w0 = next(iter(net.state_dict().values()))
    w1 = next(iter(tuned.state_dict().values()))
    assert float((w1 - w0).abs().max()) < 1e-3
    assert float((next(iter(_tiny_net(4).state_dict().values())) - w0).abs().max()) > 1e-2


def test_the_cli_parses_the_extra_landmark_cache_options_and_rejects_bad_ones(tmp_path: Path) -> None:
    import typer

    from rinkflow.commands.train import _extra_landmark_data

    assert _extra_landmark_data(None, 48, 8, 3201, "zoom,panning", "circle_point=3") is None
    x = _extra_landmark_data(tmp_path / "x.npz", 4, 2, 3201, "zoom, panning", "circle_point=3, crease_point=2")
    assert x is not None and x["modes"] == ("zoom", "panning")
    assert x["group_truth_crops"] == (("circle_point", 3), ("crease_point", 2))
    for modes, crops in (("zoom,closeup", ""), ("", ""), ("zoom", "circle_point"), ("zoom", "circle_point=x")):
        with pytest.raises(typer.Exit):
            _extra_landmark_data(tmp_path / "x.npz", 4, 2, 3201, modes, crops)


def test_the_cache_builder_renders_the_camera_modes_it_is_given_and_records_them(tmp_path: Path) -> None:
    from tasks.detection.training import (
        LandmarkPointData,
        LandmarkPointDataConfig,
        build_landmark_point_cache,
    )

    class NoLandmarks:
        def detect_all(self, frames: list[np.ndarray]) -> tuple[None, list[LandmarkDetections]]:
            return None, [LandmarkDetections.empty() for _ in frames]

    cfg = LandmarkPointDataConfig(random_crops=2, false_crops=0, max_truth_crops=4)
    data = build_landmark_point_cache(tmp_path / "c.npz", 2, 1, 5000, TINY, NoLandmarks(), cfg, modes=("zoom",))
    assert len(data) and (data.mode == 2).all()  # 2 = zoom in ("fixed", "panning", "zoom")
    assert data.info["cache_meta"]["modes"] == ["zoom"]
    again = LandmarkPointData.load(tmp_path / "c.npz")
    assert again.info["cache_meta"] == data.info["cache_meta"]


def test_the_geometric_check_adds_weak_peaks_at_projected_landmarks_and_drops_unexplained_points() -> None:
    from tasks.detection.landmark_point import geometry_check
    from tasks.homography.simulate import visible_landmarks
    from tasks.rink import NHL
    from tasks.synth.camera import Camera

    W, H = 1280, 720
    cam = Camera(width_px=W, height_px=H, x_m=0.5, y_m=-28.0, z_m=10.0, pan_rad=0.15, tilt_rad=0.33, focal_px=1150.0)
    uv, _, gr_list, _ = visible_landmarks(cam, NHL, 4.0)
    uv = uv + np.random.default_rng(0).normal(0, 0.3, uv.shape)
    gr = np.array(gr_list)
    n = len(uv)
    assert n >= 12
    a, b = 3, 7  # two landmarks the strong peaks missed
    rest = np.setdiff1d(np.arange(n), [a, b])
    false = np.array([[uv[rest[0], 0] + 40.0, uv[rest[0], 1] + 25.0]])  # a strong point no landmark explains
    merged = LandmarkDetections(np.concatenate([uv[rest], false]).astype(np.float32), np.full(len(rest) + 1, 0.9, np.float32),
                                np.concatenate([gr[rest], gr[rest[:1]]]))
    weak = LandmarkDetections(np.array([uv[a] + (0.8, 0.5), uv[b] + (6.0, 0.0)], np.float32), np.array([0.2, 0.25], np.float32),
                              gr[[a, b]])
    prior = Camera(width_px=W, height_px=H, x_m=0.5, y_m=-28.0, z_m=10.0, pan_rad=0.16, tilt_rad=0.33, focal_px=1140.0).image_to_rink()
    cfg = LandmarkPointDecodeConfig(geometry_threshold=0.1, geometry_px=2.0)
    pts, fit_H = geometry_check(merged, weak, prior, (W, H), cfg)
    assert fit_H is not None and len(pts) == len(merged) + 1  # the peak 1 px from landmark a, not the one 6 px from b
    assert np.hypot(*(pts.uv - uv[a]).T).min() < 1.0 and np.hypot(*(pts.uv - uv[b]).T).min() > 5.0
    assert (np.diff(pts.score) <= 0).all()
    dropped, _ = geometry_check(merged, weak, prior, (W, H), replace(cfg, geometry_drop_px=4.0))
    assert len(dropped) == len(merged) and np.hypot(*(dropped.uv - false[0]).T).min() > 10.0
    # no prior (and no cold start): unchanged
    same, none_H = geometry_check(merged, weak, None, (W, H), cfg)
    assert none_H is None and same is merged
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(geometry_threshold=1.5)
    with pytest.raises(InvalidArgumentError):
        LandmarkPointDecodeConfig(geometry_drop_px=0.0)
