"""``rinkflow detect``: run a person / landmark detector over a video and write the boxes."""

from __future__ import annotations

import time
from pathlib import Path

import typer

_EPILOG = (
    "Examples:\n\n"
    "  rinkflow detect out/game_panning_s7.mp4 --out out/game_panning_s7.detections.parquet\n\n"
    "  rinkflow detect clip.mp4 --backend onnx_yolo --weights best.onnx --mapping published_players\n\n"
    "Writes one row per box (frame, t_s, x1, y1, x2, y2, score, class, role, team) and, for the "
    "default backend, one row per landmark to OUT with suffix .landmarks.parquet. Prints the written "
    "paths on stdout."
)


def register(app: typer.Typer) -> None:
    @app.command("detect", epilog=_EPILOG)
    def detect(
        video: Path = typer.Argument(..., help="Video file (anything cv2 can read)."),
        out: Path = typer.Option(None, "--out", help="Parquet file (default: VIDEO stem + .detections.parquet)."),
        backend: str = typer.Option("default", "--backend", help="Person detector backend name."),
        weights: Path = typer.Option(None, "--weights", help="Weights file for onnx_yolo / ultralytics."),
        mapping: str = typer.Option("published_players", "--mapping", help="Class mapping (name or YAML)."),
        max_frames: int = typer.Option(0, "--max-frames", help="Stop after this many frames (0 = all)."),
        batch: int = typer.Option(8, "--batch", help="Frames per detector call."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress messages."),
    ) -> None:
        """Detect players, goalies and referees (and rink landmarks with the default model)."""
        import cv2
        import pyarrow as pa
        import pyarrow.parquet as pq

        from tasks.detection.base import get_detector
        from tasks.detection.rinknet import RinkNetDetector
        from tasks.errors import VideoError

        kwargs = {} if backend in ("default", "rinknet_torch") else {"weights": weights, "mapping": mapping}
        det = get_detector(backend, **kwargs)
        cap = cv2.VideoCapture(str(video))
        if not cap.isOpened():
            raise VideoError(f"cannot open video {video}")
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        rows: dict[str, list[object]] = {k: [] for k in ("frame", "t_s", "x1", "y1", "x2", "y2", "score", "class", "role", "team")}
        lrows: dict[str, list[object]] = {k: [] for k in ("frame", "t_s", "u_px", "v_px", "score", "group")}
        t0 = time.perf_counter()
        n = 0
        done = False
        while not done:
            frames = []
            while len(frames) < batch:
                ok, f = cap.read()
                if not ok or (max_frames and n + len(frames) >= max_frames):
                    done = True
                    break
                frames.append(f)
            if not frames:
                break
            if isinstance(det, RinkNetDetector):
                persons, lms = det.detect_all(frames)
            else:
                persons, lms = det.detect(frames), []
            for i, d in enumerate(persons):
                k = n + i
                for (x1, y1, x2, y2), s, c, r, t in zip(d.xyxy.tolist(), d.score.tolist(), d.names, d.role, d.team, strict=True):
                    for key, v in zip(rows, (k, k / fps, x1, y1, x2, y2, s, str(c), str(r), str(t)), strict=True):
                        rows[key].append(v)
            for i, lm in enumerate(lms):
                k = n + i
                for (u, v), s, g in zip(lm.uv.tolist(), lm.score.tolist(), lm.group, strict=True):
                    for key, val in zip(lrows, (k, k / fps, u, v, s, str(g)), strict=True):
                        lrows[key].append(val)
            n += len(frames)
            if not quiet:
                typer.echo(f"{n} frames, {n / (time.perf_counter() - t0):.1f} frames/s", err=True)
        cap.release()
        if n == 0:
            raise VideoError(f"no frames decoded from {video}")
        path = out or video.with_name(video.stem + ".detections.parquet")
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(rows), path)
        typer.echo(str(path))
        if lrows["frame"]:
            lpath = path.with_name(path.name.replace(".parquet", "") + ".landmarks.parquet")
            pq.write_table(pa.table(lrows), lpath)
            typer.echo(str(lpath))
