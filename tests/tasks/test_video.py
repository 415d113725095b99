"""Video probing, fingerprinting, chunk planning and decoding on tiny clips encoded here."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest

from tasks.errors import InvalidArgumentError, VideoError
from tasks.video import (
    FrameRange,
    count_decodable,
    fingerprint_video,
    plan_chunks,
    probe_video,
    read_frames,
)

W, H, FPS, N = 320, 180, 25, 60


def _frame(i: int) -> np.ndarray:
    """Frame ``i`` carries its own index as 8 black/white 40×40 squares (bits, robust to H.264)."""
    img = np.full((H, W, 3), 128, np.uint8)
    for b in range(8):
        img[60:100, 40 * b : 40 * b + 40] = 255 if (i >> b) & 1 else 0
    return img


def _encode(path: Path, n: int = N, fps: int = FPS, faststart: bool = False) -> Path:
    opts = {"movflags": "+faststart"} if faststart else {}
    with av.open(str(path), "w", options=opts) as out:
        st = out.add_stream("libx264", rate=fps)
        st.width, st.height, st.pix_fmt = W, H, "yuv420p"
        st.codec_context.gop_size = 12
        for i in range(n):
            for pkt in st.encode(av.VideoFrame.from_ndarray(_frame(i), format="bgr24")):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _encode(tmp_path_factory.mktemp("video") / "clip.mp4")


def _index_of(bgr: np.ndarray) -> int:
    bits = [bgr[70:90, 40 * b + 10 : 40 * b + 30].mean() > 128 for b in range(8)]
    return sum(1 << b for b, on in enumerate(bits) if on)


def test_probe_reports_fps_frame_count_and_size(clip: Path) -> None:
    info = probe_video(clip)
    assert (info.fps, info.n_frames, info.width, info.height, info.codec) == (FPS, N, W, H, "h264")
    assert info.duration_s == pytest.approx(N / FPS)
    assert probe_video(clip, fps_override=30.0).fps == 30.0


def test_a_chunk_decodes_exactly_the_frames_a_sequential_decode_gives(clip: Path) -> None:
    whole = [i for i, _ in read_frames(clip, FrameRange(0, N))]
    assert whole == list(range(N))
    got = list(read_frames(clip, FrameRange(25, 37)))
    assert [i for i, _ in got] == list(range(25, 37))
    assert [_index_of(f) for _, f in got] == list(range(25, 37))
    assert got[0][1].shape == (H, W, 3) and got[0][1].dtype == np.uint8


def test_reading_past_the_end_fails_naming_the_file(clip: Path) -> None:
    with pytest.raises(VideoError, match=r"clip\.mp4.*ends at frame 60"):
        list(read_frames(clip, FrameRange(50, 70)))


def test_fingerprint_is_stable_and_changes_with_content(clip: Path, tmp_path: Path) -> None:
    fp = fingerprint_video(clip, N)
    assert fp == fingerprint_video(clip, N) and len(fp) == 24
    assert fingerprint_video(clip, N - 1) != fp
    other = _encode(tmp_path / "other.mp4", n=N - 5)
    assert fingerprint_video(other, N - 5) != fp


@pytest.mark.parametrize("faststart", [False, True])
def test_a_truncated_file_fails_probe_with_a_clear_message(tmp_path: Path, faststart: bool) -> None:
    full = _encode(tmp_path / "full.mp4", faststart=faststart)
    data = full.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(VideoError, match=r"cut\.mp4"):
        probe_video(cut)


def test_missing_empty_and_garbage_files_fail_probe(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match="not found"):
        probe_video(tmp_path / "nope.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(VideoError, match="empty"):
        probe_video(tmp_path / "empty.mp4")
    (tmp_path / "junk.mp4").write_bytes(np.random.default_rng(0).bytes(50_000))
    with pytest.raises(VideoError, match=r"junk\.mp4"):
        probe_video(tmp_path / "junk.mp4")


def test_count_decodable_agrees_with_probe(clip: Path) -> None:
    assert count_decodable(clip) == probe_video(clip).n_frames


@pytest.mark.parametrize(
    ("n_frames", "fps", "chunk_s", "expected"),
    [
        (60, 25, 1.0, [(0, 25), (25, 60)]),  # tail of 10 < 12.5 merged
        (75, 25, 1.0, [(0, 25), (25, 50), (50, 75)]),
        (10, 25, 10.0, [(0, 10)]),
        (1, 30, 10.0, [(0, 1)]),
        (64, 25, 1.0, [(0, 25), (25, 50), (50, 64)]),  # tail of 14 ≥ 12.5 kept
    ],
)
def test_chunks_tile_the_video_without_gaps(
    n_frames: int, fps: float, chunk_s: float, expected: list[tuple[int, int]]
) -> None:
    chunks = plan_chunks(n_frames, fps, chunk_s)
    assert [(c.start, c.stop) for c in chunks] == expected
    assert sum(len(c) for c in chunks) == n_frames


def test_bad_chunk_parameters_are_rejected() -> None:
    with pytest.raises(InvalidArgumentError, match="n_frames"):
        plan_chunks(0, 25, 10)
    with pytest.raises(InvalidArgumentError, match="chunk_s"):
        plan_chunks(10, 25, -1)
    with pytest.raises(InvalidArgumentError, match="frame range"):
        FrameRange(5, 5)
