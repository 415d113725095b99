"""The shipped default model: files match their checksums, load, and find players."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.detection.base import get_detector, get_landmark_detector
from tasks.detection.metrics import GroundTruthBoxes, evaluate_boxes
from tasks.detection.rinknet import MODELS_DIR, RinkNetDetector, load_manifest, sha256_file
from tasks.detection.training import truth_labels
from tasks.detection.types import PERSON_CLASSES, Detections


def test_the_shipped_weights_match_the_manifest_checksums_and_stay_small() -> None:
    manifest = load_manifest()
    assert set(manifest["sha256"]) == {"rinknet.safetensors", "rinknet.onnx"}
    total = 0
    for name, digest in manifest["sha256"].items():
        path = MODELS_DIR / name
        assert sha256_file(path) == digest
        total += path.stat().st_size
    assert total <= 10 * 2**20
    assert (MODELS_DIR / "MODEL_CARD.md").read_text().count(manifest["sha256"]["rinknet.onnx"]) == 1


@pytest.fixture(scope="module")
def panning_frame() -> tuple[np.ndarray, object]:
    from tasks.synth.clip import PreparedClip
    from tasks.synth.config import ClipConfig

    clip = PreparedClip(ClipConfig(camera="panning", seed=4242, n_frames=2, width=640, height=360))
    return clip.render(1)


def test_the_default_detector_finds_the_players_of_a_small_rendered_frame(panning_frame: tuple[np.ndarray, object]) -> None:
    img, ft = panning_frame
    det = get_detector("default", num_threads=1)
    assert isinstance(det, RinkNetDetector)
    (found,) = det.detect([img])
    boxes, cls, ign, _pts, _grp = truth_labels(ft, 1.0, 1.0)
    truth = GroundTruthBoxes(Detections(boxes, np.ones(len(boxes)), cls.astype(np.int32), PERSON_CLASSES), ign)
    assert int((~ign).sum()) >= 5
    scores = evaluate_boxes([found], [truth], class_agnostic=True)["all"]
    assert scores["recall"] >= 0.8, scores
    assert scores["precision"] >= 0.8, scores


def test_the_default_landmark_detector_finds_rink_points_near_the_truth(panning_frame: tuple[np.ndarray, object]) -> None:
    from tasks.detection.metrics import landmark_scores
    from tasks.rink import LANDMARK_GROUPS

    img, ft = panning_frame
    (lms,) = get_landmark_detector("default", num_threads=1).detect([img])
    _b, _c, _i, pts, grp = truth_labels(ft, 1.0, 1.0)
    assert len(pts) >= 4
    s = landmark_scores([lms], [(pts, [LANDMARK_GROUPS[g] for g in grp])], tol_px=3.0)  # 3 px at 640×360
    assert s["recall"] >= 0.5, s


def test_the_detect_command_writes_boxes_and_landmarks_of_a_video(tmp_path: object) -> None:
    from pathlib import Path

    import pyarrow.parquet as pq

    from rinkflow.cli import main
    from tasks.synth.clip import write_clip
    from tasks.synth.config import ClipConfig

    out = Path(str(tmp_path))
    paths = write_clip(ClipConfig(camera="panning", seed=77, n_frames=4, width=640, height=360), out)
    assert paths.video is not None
    rc = main(["detect", str(paths.video), "--out", str(out / "d.parquet"), "--quiet"])
    assert rc == 0
    boxes = pq.read_table(out / "d.parquet").to_pandas()
    assert sorted(boxes["frame"].unique().tolist()) == [0, 1, 2, 3]
    assert set(boxes["role"]) <= {"player", "goalie", "referee"}
    assert len(pq.read_table(out / "d.landmarks.parquet")) > 0
    assert main(["detect", str(out / "missing.mp4"), "--quiet"]) == 2
