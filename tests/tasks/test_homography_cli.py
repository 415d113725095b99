"""``rinkflow localize`` draws the localisation of a rendered clip and fails cleanly."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from rinkflow.cli import main
from tasks.synth import ClipConfig, write_clip


def test_localize_writes_a_picture_and_a_summary_for_a_rendered_clip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paths = write_clip(ClipConfig(camera="panning", seed=3, n_frames=16, width=320, height=180), tmp_path)
    png = tmp_path / "loc.png"
    rc = main(["localize", str(paths.video), "--png", str(png), "--detector", "truth_replay", "--samples", "2", "-q"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 16
    assert summary["coverage"] >= 0.9
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] == 2 * 480


def test_localize_of_a_missing_clip_exits_non_zero_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["localize", str(tmp_path / "nope.mp4"), "--png", str(tmp_path / "x.png")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.mp4" in err[0]
