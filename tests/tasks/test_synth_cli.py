"""`rinkflow synth` writes a playable H.264 clip, its truth and a preview; bad input fails clearly."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from rinkflow.cli import main
from tasks.synth.truth import load_truth


def test_synth_command_writes_h264_video_truth_and_preview(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["synth", str(tmp_path), "--scenario", "study3", "--region", "D", "--movement", "diagonal_2",
               "--camera", "panning", "--seed", "3", "--seconds", "1", "--size", "320x180", "--preview", "--quiet"])
    assert rc == 0
    out = capsys.readouterr()
    assert out.err == ""
    lines = out.out.split()
    assert lines[0].endswith("study3_D_diagonal_2_panning_s3.mp4") and Path(lines[0]).exists()
    assert lines[2].endswith(".preview.png") and cv2.imread(lines[2]) is not None
    cap = cv2.VideoCapture(lines[0])
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 30
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape == (180, 320, 3)
    truth = load_truth(lines[1])
    assert truth.meta["region"] == "D" and truth.meta["movement"] == "diagonal_2"
    assert truth.meta["study3"]["window_frames"] == 10
    assert not list(tmp_path.glob(".*partial"))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--camera", "wide"], "invalid camera='wide'; allowed: fixed, panning, zoom"),
        (["--size", "big"], "invalid size='big'"),
        (["--fps", "29"], "invalid fps=29"),
        (["--region", "A"], "only with --scenario study3"),
        (["--scenario", "study3", "--region", "E"], "invalid region='E'; allowed: A, B, C, D"),
    ],
)
def test_synth_command_rejects_bad_arguments_with_a_one_line_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    rc = main(["synth", str(tmp_path), "--seconds", "0.1", "--size", "320x180", *args])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
