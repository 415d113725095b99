"""The pipeline functions under the flows, called directly (no Prefect)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from flowkit import encode_clip

from flows import stages
from flows.store import ChunkCache
from tasks.config import ChunkConfig, PipelineConfig
from tasks.video import fingerprint_video, plan_chunks, probe_video


def _jobs(video: Path, chunk_s: float) -> list[stages.ChunkJob]:
    info = probe_video(video)
    fp = fingerprint_video(video, info.n_frames)
    return [
        stages.ChunkJob("g", str(video), fp, c.start, c.stop, i, info.width, info.height)
        for i, c in enumerate(plan_chunks(info.n_frames, info.fps, chunk_s))
    ]


def test_chunk_files_tile_the_video_and_are_reused_from_the_cache(tmp_path: Path) -> None:
    video = encode_clip(tmp_path / "g.mp4", 30)
    cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=0.4, detector=None, landmark_detector=None))
    cache = ChunkCache(tmp_path / "cache")
    jobs = _jobs(video, 0.4)
    paths = [stages.analyze_chunk(j, cfg, cache) for j in reversed(jobs)]
    arrays = stages.load_chunks(paths)
    assert arrays["frame"].tolist() == list(range(30))
    assert arrays["hm_H"].shape == (30, 3, 3)
    mtimes = [p.stat().st_mtime_ns for p in paths]
    again = [stages.analyze_chunk(j, cfg, cache) for j in reversed(jobs)]
    assert again == paths and [p.stat().st_mtime_ns for p in again] == mtimes


def test_chunks_that_leave_a_gap_are_refused(tmp_path: Path) -> None:
    video = encode_clip(tmp_path / "g.mp4", 30)
    cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=0.4, detector=None, landmark_detector=None))
    cache = ChunkCache(tmp_path / "cache")
    jobs = _jobs(video, 0.4)
    paths = [stages.analyze_chunk(j, cfg, cache) for j in (jobs[0], jobs[2])]
    with pytest.raises(Exception, match="gaps or overlaps"):
        stages.load_chunks(paths)


def test_an_injected_failure_leaves_no_chunk_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    video = encode_clip(tmp_path / "g.mp4", 30)
    cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=0.4, detector=None, landmark_detector=None))
    cache = ChunkCache(tmp_path / "cache")
    job = _jobs(video, 0.4)[1]
    monkeypatch.setenv("RINKFLOW_FAIL_AT", "chunk:g:1")
    with pytest.raises(stages.InjectedFailure, match="chunk:g:1"):
        stages.analyze_chunk(job, cfg, cache)
    assert not list((tmp_path / "cache").rglob("*.npz"))


def test_the_chunk_key_changes_with_the_chunk_config_only(tmp_path: Path) -> None:
    video = encode_clip(tmp_path / "g.mp4", 10)
    job = _jobs(video, 10)[0]
    cache = ChunkCache(tmp_path)
    base = PipelineConfig(chunk=ChunkConfig(detector=None))
    assert stages.chunk_key(cache, job, base) == stages.chunk_key(cache, job, PipelineConfig(chunk=ChunkConfig(detector=None), velocity_window_frames=9))
    assert stages.chunk_key(cache, job, base) != stages.chunk_key(cache, job, PipelineConfig(chunk=ChunkConfig(detector=None, batch_frames=4)))


def test_stage_availability_names_what_is_missing() -> None:
    avail = stages.stage_availability()
    assert set(avail) == set(stages.STAGE_FUNCTIONS)
    for stage, why in avail.items():
        assert why == "ok" or why.startswith("missing tasks."), (stage, why)


def test_detections_table_numbers_boxes_within_each_frame() -> None:
    arrays = {
        "det_frame": np.array([3, 1, 3, 3]),
        "det_xyxy": np.arange(16, dtype=np.float32).reshape(4, 4),
        "det_score": np.array([0.9, 0.8, 0.7, 0.6], np.float32),
        "det_class_id": np.array([0, 1, 4, 2], np.int32),
        "class_names": np.array([], dtype=str),
    }
    df = stages.detections_table(arrays)
    assert df["frame"].tolist() == [1, 3, 3, 3]
    assert df["detection_id"].tolist() == [0, 0, 1, 2]
    assert df["class_name"].tolist() == ["player_dark", "player_light", "referee", "goalie_light"]
    assert df["team"].tolist() == ["dark", "light", "none", "light"]


def test_one_model_for_persons_and_landmarks_runs_one_forward_pass_per_batch(tmp_path: Path) -> None:
    """The default RinkNet gives persons and landmarks together: the chunk builds one detector
    and calls ``detect_all`` once per batch (an untrained tiny net: only the wiring is checked)."""
    training = pytest.importorskip("tasks.detection.training", reason="needs tasks.detection.training")
    from tasks.detection.rinknet_model import RinkNet, RinkNetConfig

    net = RinkNet(RinkNetConfig(input_w=128, input_h=64, widths=(8, 8, 16, 16), head=8))
    training.save_model(net, tmp_path / "model", {"training": {"note": "flows test"}})
    video = encode_clip(tmp_path / "g.mp4", 20)
    opts = {"model_dir": str(tmp_path / "model")}
    cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=10, batch_frames=8, detector="default", detector_options=opts,
                                           landmark_detector="default", landmark_options=opts))
    job = _jobs(video, 10)[0]
    stages._DETECTORS.clear()
    calls = []
    path = stages.analyze_chunk(job, cfg, ChunkCache(tmp_path / "cache"))
    (det,) = stages._DETECTORS.values()
    original = det.detect_all
    det.detect_all = lambda frames: calls.append(len(frames)) or original(frames)
    again = stages.analyze_chunk(job, PipelineConfig(chunk=ChunkConfig(**{**cfg.chunk.__dict__, "batch_frames": 7})),
                                 ChunkCache(tmp_path / "cache"))
    assert again != path and calls == [7, 7, 6]
    assert len(stages._DETECTORS) == 1
    arrays = stages.load_chunks([again])
    assert {"person_detection", "landmark_detection", "localize_chunk"} <= set(arrays["stages"].tolist())
    stages._DETECTORS.clear()


def test_the_landmark_point_refiner_is_switched_on_from_the_pipeline_config(tmp_path: Path) -> None:
    """The default config (Round 8) gives one shared RinkNet with the shipped landmark point
    refiner loaded; ``{landmark_points: false}`` in both option mappings gives none."""
    from tasks.detection.landmark_point import LANDMARK_POINT_MANIFEST
    from tasks.detection.rinknet import MODELS_DIR

    if not (MODELS_DIR / LANDMARK_POINT_MANIFEST).is_file():
        pytest.skip("models/landmarks.json is not shipped")
    video = encode_clip(tmp_path / "g.mp4", 6)
    job = _jobs(video, 10)[0]
    for opts, on in (({"landmark_points": False}, False), ({}, True)):
        cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=10, batch_frames=6, detector_options=opts, landmark_options=opts))
        stages._DETECTORS.clear()
        path = stages.analyze_chunk(job, cfg, ChunkCache(tmp_path / f"cache{on}"))
        (det,) = stages._DETECTORS.values()
        assert (det.landmark_points is not None) is on
        assert "landmark_detection" in stages.load_chunks([path])["stages"].tolist()
    stages._DETECTORS.clear()


def test_the_step_after_localisation_adds_landmarks_to_the_chunk_and_keeps_its_homographies(tmp_path: Path) -> None:
    """``landmark_after`` (Round 8) in the landmark options: the chunk stores the refiner's
    points plus the weak peaks its homographies confirm (snapping off: points are only added);
    without ``refit`` the homographies are those of the run without the step."""
    from tasks.detection.landmark_point import LANDMARK_POINT_MANIFEST
    from tasks.detection.rinknet import MODELS_DIR

    if not (MODELS_DIR / LANDMARK_POINT_MANIFEST).is_file():
        pytest.skip("models/landmarks.json is not shipped")
    video = encode_clip(tmp_path / "g.mp4", 6)
    job = _jobs(video, 10)[0]
    out = {}
    for name, opts in (("plain", {"landmark_points": True}), ("after", {"landmark_points": True, "landmark_after": {"min_score": 0.1, "snap_px": None}})):
        cfg = PipelineConfig(chunk=ChunkConfig(chunk_s=10, batch_frames=3, detector_options=opts, landmark_options=opts))
        stages._DETECTORS.clear()
        out[name] = stages.load_chunks([stages.analyze_chunk(job, cfg, ChunkCache(tmp_path / name))])
    stages._DETECTORS.clear()
    a, b = out["plain"], out["after"]
    np.testing.assert_array_equal(np.isnan(a["hm_H"]), np.isnan(b["hm_H"]))
    np.testing.assert_allclose(a["hm_H"][~np.isnan(a["hm_H"])], b["hm_H"][~np.isnan(b["hm_H"])])
    for f in np.unique(a["frame"]):
        pa = {tuple(np.round(u, 3)) for u in a["lm_uv"][a["lm_frame"] == f]}
        pb = {tuple(np.round(u, 3)) for u in b["lm_uv"][b["lm_frame"] == f]}
        assert pa <= pb  # the step only adds points


def test_each_chunk_gets_its_own_landmark_state_on_the_shared_detector() -> None:
    """Chunks share one loaded RinkNet but not the camera its landmark passes carry from frame
    to frame: a chunk that ran before (or runs beside) another must not seed its first frame."""
    import numpy as np

    stages._DETECTORS.clear()
    try:
        first = stages._detector("person_detection", "default", {"landmark_points": True}, 0)
        first._lm_prev_H = np.eye(3)  # as a chunk leaves it after a fitted frame
        first._lm_misses = 4
        if first.landmark_points is not None:
            first.landmark_points._prev_fit_H = np.eye(3)
        second = stages._detector("person_detection", "default", {"landmark_points": True}, 300)
        assert second is not first and len(stages._DETECTORS) == 1
        assert second._lm_prev_H is None and second._lm_misses == 0
        assert second.runner is first.runner  # the models are shared, not reloaded
        if first.landmark_points is not None:
            assert second.landmark_points is not first.landmark_points
            assert second.landmark_points._prev_fit_H is None
            assert second.landmark_points.runner is first.landmark_points.runner
        (shared,) = stages._DETECTORS.values()
        assert shared._lm_prev_H is None  # the views' state never reaches the shared instance
    finally:
        stages._DETECTORS.clear()


def test_the_chunk_guide_is_opt_in_and_its_settings_are_checked_by_name() -> None:
    """``chunk.landmark_guide`` (Round 15) is off by default; ``{}`` gives the guide's own
    defaults; an unknown or bad field fails when the config is made, naming it; the chunk key
    follows it."""
    from tasks.detection.chunk_guide import ChunkGuideConfig
    from tasks.errors import InvalidArgumentError

    assert ChunkConfig().guide_config() is None
    assert ChunkConfig(landmark_guide={}).guide_config() == ChunkGuideConfig()
    assert ChunkConfig(landmark_guide={"max_age": 10}).guide_config().max_age == 10
    with pytest.raises(InvalidArgumentError, match="max_ages"):
        ChunkConfig(landmark_guide={"max_ages": 10})
    with pytest.raises(InvalidArgumentError, match="max_age"):
        ChunkConfig(landmark_guide={"max_age": 0})
    with pytest.raises(InvalidArgumentError, match="landmark_guide"):
        ChunkConfig(landmark_guide=[("max_age", 3)])  # type: ignore[arg-type]
    on, off = PipelineConfig(chunk=ChunkConfig(landmark_guide={})), PipelineConfig()
    assert on.stage_digest("chunk") != off.stage_digest("chunk")
    assert PipelineConfig(chunk=ChunkConfig(landmark_guide=None)).stage_digest("chunk") == off.stage_digest("chunk")


def test_measuring_a_chunk_again_batch_by_batch_reproduces_its_localisation(tmp_path: Path) -> None:
    """The chunk guide measures the batches from its first changed frame on again with
    ``measure_chunk``, each from the previous batch's last homography. With the landmarks
    unchanged that must give exactly what ``localize_chunk`` gave batch by batch (the invariant
    the guide relies on), on an oracle panning clip with the default landmark detector."""
    import cv2

    from tasks.detection import get_landmark_detector
    from tasks.homography import localize_chunk
    from tasks.homography.chunk import measure_chunk
    from tasks.synth import ClipConfig, write_clip
    from tasks.video import FrameRange, read_frames

    cfg = ClipConfig(camera="panning", seed=5, n_frames=12, width=640, height=360)
    paths = write_clip(cfg, tmp_path)
    imgs = [img for _, img in read_frames(paths.video, FrameRange(0, 12))]
    det = get_landmark_detector("default").for_video()
    lms = det.detect(imgs)
    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in imgs]
    locs, prev_gray, prev_H = [], None, None
    for b in range(0, len(imgs), 4):
        loc = localize_chunk(grays[b:b + 4], lms[b:b + 4], cfg.rink, image_wh=(640, 360), prev_gray=prev_gray, prev_H=prev_H)
        locs.append((b, prev_gray is not None, loc))
        prev_gray, prev_H = loc.last_gray, loc.last_H
    assert sum(m.H is not None for _, _, loc in locs for m in loc.measured) >= 6
    prev_H = None
    for b, has_prev, loc in locs:
        again = measure_chunk(lms[b:b + 4], loc.interframe, cfg.rink, image_wh=(640, 360), prev_H=prev_H, first_has_prev=has_prev)
        for m1, m2 in zip(loc.measured, again.measured, strict=True):
            assert (m1.H is None) == (m2.H is None) and m1.reason == m2.reason
            if m1.H is not None:
                np.testing.assert_allclose(m1.H, m2.H, rtol=1e-12, atol=1e-12)
        prev_H = again.last_H
