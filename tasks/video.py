"""Video probing, fingerprinting, chunk planning and frame decoding (PyAV).

* :func:`probe_video` opens a file, demuxes every packet of its first video stream (cheap: no
  decoding) and decodes the first and last frames, so a missing, corrupt or truncated file fails
  here with a :class:`~tasks.errors.VideoError` naming the file, before any work is spent on it.
* :func:`fingerprint_video` identifies the content cheaply: size + SHA-256 of the first and last
  MiB + frame count. It keys every cache and the "already processed" check.
* :func:`plan_chunks` splits ``[0, n_frames)`` into contiguous :class:`FrameRange` s of about
  ``chunk_s`` seconds (the unit of parallel work).
* :func:`read_frames` decodes one frame range as BGR ``(H, W, 3) uint8`` arrays, seeking to the
  keyframe before ``start`` (frame indices are derived from presentation timestamps, so a chunk
  decodes exactly the frames a sequential decode would give at those indices).
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import numpy.typing as npt

from tasks.errors import InvalidArgumentError, VideoError

#: File name suffixes treated as videos when a season source is a folder.
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".mkv", ".mov", ".avi", ".m4v", ".ts")
_FINGERPRINT_BLOCK = 1 << 20

BGRFrame = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`probe_video` learned about one file.

    Attributes:
        path: the file.
        fps: frames per second used for ``t_s = frame / fps`` (the override when one was given).
        n_frames: number of decodable video frames (counted from packets, not trusted metadata).
        width, height: frame size in pixels.
        codec: decoder name (e.g. ``h264``).
        size_bytes: file size.
    """

    path: Path
    fps: float
    n_frames: int
    width: int
    height: int
    codec: str
    size_bytes: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise VideoError(f"{self.path}: fps must be a positive number, got {self.fps!r}")
        if self.n_frames <= 0:
            raise VideoError(f"{self.path}: expected at least 1 video frame, found {self.n_frames}")
        if self.width <= 0 or self.height <= 0:
            raise VideoError(f"{self.path}: frame size must be positive, got {self.width}x{self.height}")

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps


@dataclass(frozen=True)
class FrameRange:
    """Half-open frame interval ``[start, stop)`` of one video (0-based frame indices)."""

    start: int
    stop: int

    def __post_init__(self) -> None:
        if self.start < 0 or self.stop <= self.start:
            raise InvalidArgumentError("frame range", (self.start, self.stop), "0 <= start < stop")

    def __len__(self) -> int:
        return self.stop - self.start

    @property
    def label(self) -> str:
        return f"{self.start:07d}-{self.stop:07d}"


def _open(path: Path) -> av.container.InputContainer:
    if not path.is_file():
        raise VideoError(f"{path}: video file not found")
    if path.stat().st_size == 0:
        raise VideoError(f"{path}: video file is empty (0 bytes)")
    try:
        return av.open(str(path), mode="r")
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise VideoError(f"{path}: cannot open as a video ({exc})") from exc


def _frame_index(pts: int | None, base_pts: int, time_base: Fraction, fps: Fraction) -> int:
    if pts is None:
        raise VideoError("frame without a presentation timestamp")
    return round((pts - base_pts) * time_base * fps)


def probe_video(path: str | Path, fps_override: float | None = None) -> VideoInfo:
    """Open ``path``, count its frames and check its first and last frames decode.

    Raises:
        VideoError: missing, empty, unreadable, no video stream, truncated (fewer packets than
            the container index promises, or the last frame does not decode).
    """
    p = Path(path)
    if fps_override is not None and not (math.isfinite(fps_override) and fps_override > 0):
        raise InvalidArgumentError("fps_override", fps_override, "a positive number of frames/s")
    with _open(p) as container:
        if not container.streams.video:
            raise VideoError(f"{p}: no video stream (streams: {[s.type for s in container.streams]})")
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate
        if not rate:
            raise VideoError(f"{p}: frame rate unknown; give an fps override")
        promised = int(stream.frames or 0)
        n_packets = 0
        try:
            for packet in container.demux(stream):
                if packet.size > 0:
                    n_packets += 1
        except av.FFmpegError as exc:
            raise VideoError(f"{p}: corrupt or truncated after {n_packets} frames ({exc})") from exc
        if promised and n_packets < promised:
            raise VideoError(
                f"{p}: truncated: the container promises {promised} frames, only {n_packets} are present"
            )
        width, height, codec = stream.codec_context.width, stream.codec_context.height, stream.codec_context.name
    info = VideoInfo(
        path=p,
        fps=float(fps_override if fps_override is not None else rate),
        n_frames=n_packets,
        width=int(width),
        height=int(height),
        codec=str(codec),
        size_bytes=p.stat().st_size,
    )
    # decode the first and the last frame: catches broken bitstreams the demuxer accepts
    first = next(read_frames(p, FrameRange(0, 1)), None)
    last = next(read_frames(p, FrameRange(info.n_frames - 1, info.n_frames)), None)
    if first is None or last is None:
        raise VideoError(f"{p}: the {'first' if first is None else 'last'} frame does not decode")
    return info


def fingerprint_video(path: str | Path, n_frames: int) -> str:
    """Content fingerprint: SHA-256 over size, first and last MiB and ``n_frames`` (hex, 24 chars)."""
    p = Path(path)
    size = p.stat().st_size
    h = hashlib.sha256()
    h.update(f"{size}:{n_frames}:".encode())
    with p.open("rb") as fh:
        h.update(fh.read(_FINGERPRINT_BLOCK))
        if size > _FINGERPRINT_BLOCK:
            fh.seek(max(size - _FINGERPRINT_BLOCK, _FINGERPRINT_BLOCK))
            h.update(fh.read(_FINGERPRINT_BLOCK))
    return h.hexdigest()[:24]


def plan_chunks(n_frames: int, fps: float, chunk_s: float = 10.0) -> list[FrameRange]:
    """Split ``[0, n_frames)`` into ranges of ``round(chunk_s * fps)`` frames; a short tail
    (under half a chunk) is merged into the previous range."""
    if n_frames <= 0:
        raise InvalidArgumentError("n_frames", n_frames, "a positive frame count")
    if not (math.isfinite(chunk_s) and chunk_s > 0) or not (math.isfinite(fps) and fps > 0):
        raise InvalidArgumentError("chunk_s / fps", (chunk_s, fps), "positive numbers")
    size = max(1, round(chunk_s * fps))
    starts = list(range(0, n_frames, size))
    if len(starts) > 1 and n_frames - starts[-1] < size / 2:
        starts.pop()
    bounds = [*starts, n_frames]
    return [FrameRange(a, b) for a, b in itertools.pairwise(bounds)]


def read_frames(path: str | Path, frames: FrameRange) -> Iterator[tuple[int, BGRFrame]]:
    """Yield ``(frame_index, bgr)`` for every frame of ``frames``; ``bgr`` is ``(H, W, 3) uint8``.

    Raises:
        VideoError: the file cannot be opened, or ends / breaks before ``frames.stop``.
    """
    p = Path(path)
    with _open(p) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        rate = stream.average_rate or stream.guessed_rate
        if not rate or stream.time_base is None:
            raise VideoError(f"{p}: frame rate or time base unknown")
        base_pts = int(stream.start_time or 0)
        time_base = Fraction(stream.time_base)
        fps = Fraction(rate)
        if frames.start > 0:
            target = base_pts + int(frames.start / (fps * time_base))
            container.seek(target, stream=stream, backward=True, any_frame=False)
        expected = frames.start
        try:
            for frame in container.decode(stream):
                idx = _frame_index(frame.pts, base_pts, time_base, fps)
                if idx < expected:
                    continue
                if idx >= frames.stop:
                    return
                if idx != expected:
                    raise VideoError(f"{p}: frame {expected} missing (next decoded frame is {idx})")
                yield idx, np.asarray(frame.to_ndarray(format="bgr24"), dtype=np.uint8)
                expected += 1
                if expected >= frames.stop:
                    return
        except av.FFmpegError as exc:
            raise VideoError(f"{p}: decoding failed at frame {expected} ({exc})") from exc
        if expected < frames.stop:
            raise VideoError(
                f"{p}: video ends at frame {expected}, expected frames up to {frames.stop - 1}"
            )


def count_decodable(path: str | Path) -> int:
    """Decode the whole file and count frames (slow; for tests and benchmarks)."""
    n = 0
    with _open(Path(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for _ in container.decode(stream):
            n += 1
    return n
