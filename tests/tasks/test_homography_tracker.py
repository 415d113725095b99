"""Inter-frame registration over a sequence: InterframeTracker (corners tracked on)."""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import cv2
import numpy as np
import pytest

from tasks.homography import LocalisationError, interframe, static_mask
from tasks.homography.draw import render_view
from tasks.homography.geometry import apply_h
from tasks.homography.interframe import InterframeConfig, InterframeTracker
from tasks.synth.camera import Camera

W, H = 320, 180
PROBE = np.array([[40.0, 120.0], [160.0, 90.0], [300.0, 170.0]])


def _cams(n: int) -> list[Camera]:
    s = W / 1280
    return [Camera(0.5, -28.0, 10.0, 0.10 + 0.01 * i, 0.33, (1150.0 + 8 * i) * s, W, H) for i in range(n)]


def _frames(cams: list[Camera]) -> list[np.ndarray]:
    return [render_view(c.image_to_rink(), (W, H)) for c in cams]


def _true_motion(a: Camera, b: Camera) -> np.ndarray:
    return np.asarray(b.rink_to_image() @ a.image_to_rink())


def _counting_gftt(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = cv2.goodFeaturesToTrack

    def wrapped(*a: Any, **k: Any) -> Any:
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(cv2, "goodFeaturesToTrack", wrapped)
    return calls


def test_tracker_redetecting_every_frame_gives_the_same_registrations_as_interframe() -> None:
    frames = _frames(_cams(6))
    tr = InterframeTracker(replace(InterframeConfig(), redetect_every=1))
    assert tr.step(frames[0]) is None  # nothing to register the first frame to
    prev: Any = None
    for a, b in itertools.pairwise(frames):
        M_ref = interframe(a, b, guess=prev)
        M = tr.step(b, guess=prev)
        assert M is not None and M_ref is not None
        assert np.allclose(M, M_ref, atol=1e-9)
        prev = M


def test_tracker_tracks_corners_on_and_detects_afresh_only_every_k_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    cams = _cams(9)
    frames = _frames(cams)
    calls = _counting_gftt(monkeypatch)
    tr = InterframeTracker(replace(InterframeConfig(), redetect_every=4, keep_share=0.2))
    tr.step(frames[0])
    for i in range(1, len(frames)):
        M = tr.step(frames[i])
        assert M is not None
        assert np.abs(apply_h(M, PROBE) - apply_h(_true_motion(cams[i - 1], cams[i]), PROBE)).max() < 0.5
    assert len(calls) == 2  # 8 registrations: fresh corners at the first and the fifth only


def test_tracker_detects_afresh_when_too_few_tracked_corners_survive_the_mask(monkeypatch: pytest.MonkeyPatch) -> None:
    frames = _frames(_cams(3))
    calls = _counting_gftt(monkeypatch)
    cfg = replace(InterframeConfig(), keep_share=0.3)
    plain, masked = InterframeTracker(cfg), InterframeTracker(cfg)
    for tr in (plain, masked):
        tr.step(frames[0])
        assert tr.step(frames[1]) is not None
    assert len(calls) == 2
    assert plain.step(frames[2]) is not None
    assert len(calls) == 2  # enough corners tracked on: no detection
    # a "player" covering the left 70 % of frame 1 removes most tracked corners: detect afresh
    masked.step(frames[2], static_mask((H, W), np.array([[0, 0, 0.7 * W, H]])))
    assert len(calls) == 3


def test_tracker_returns_none_across_a_cut_and_recovers_after_it() -> None:
    a, b = _frames(_cams(2))
    cut = render_view(Camera(0.5, -28.0, 10.0, 0.6, 0.33, 3000.0 * W / 1280, W, H).image_to_rink(), (W, H))
    tr = InterframeTracker()
    tr.step(a)
    assert tr.step(b) is not None
    assert tr.step(cut) is None
    assert tr.step(cut) is not None  # same view twice: registered with fresh corners


def test_tracker_rejects_a_change_of_frame_size_and_a_bad_config() -> None:
    tr = InterframeTracker()
    tr.step(np.zeros((H, W), np.uint8))
    with pytest.raises(LocalisationError, match="differs from the first frame"):
        tr.step(np.zeros((H + 2, W), np.uint8))
    with pytest.raises(LocalisationError, match="redetect_every"):
        InterframeConfig(redetect_every=0)
    with pytest.raises(LocalisationError, match="keep_share"):
        InterframeConfig(keep_share=1.5)
