"""``rinkflow localize``: picture of the rink localisation of a clip (template projected onto
sampled frames, and the same frames warped top-down), plus a one-line summary on stdout."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer

from tasks.errors import InvalidArgumentError, VideoError

_EPILOG = (
    "Examples:\n\n"
    "  rinkflow localize out/game_panning_s7.mp4 --png loc.png\n\n"
    "  rinkflow localize out/ --png loc.png --detector truth_replay --samples 6\n\n"
    "CLIP_DIR_OR_VIDEO is a video file or a folder holding one (the first .mp4). With "
    "--detector truth_replay the clip's <clip_id>.truth/ folder (beside the video) gives noisy "
    "true landmarks. Writes the PNG (top row: template drawn through the stabilised homography, "
    "colour = status; bottom row: frame warped onto the template) and prints a JSON summary "
    "(coverage, frames per status) on stdout."
)

_STATUS_BGR = {"measured": (0, 255, 0), "propagated": (0, 200, 255), "interpolated": (255, 160, 0)}


def _video_of(path: Path) -> Path:
    if path.is_dir():
        vids = sorted(path.glob("*.mp4"))
        if not vids:
            raise VideoError(f"localize: folder {path} holds no .mp4 video")
        return vids[0]
    if not path.is_file():
        raise VideoError(f"localize: {path} is neither a video file nor a folder")
    return path


def _landmark_detector(name: str, video: Path, noise_px: float) -> Any:
    from tasks.detection.base import get_landmark_detector

    if name != "truth_replay":
        return get_landmark_detector(name)
    from tasks.detection.truth_replay import ReplayNoise

    truth_dir = video.with_suffix(".truth")
    if not truth_dir.is_dir():
        raise InvalidArgumentError("--detector", name, f"a clip with its truth folder ({truth_dir} is missing)")
    return get_landmark_detector(
        "truth_replay", truth=truth_dir, noise=ReplayNoise(landmark_noise_px=noise_px, miss_rate=0.1, false_positives=0.3)
    )


def register(app: typer.Typer) -> None:
    @app.command("localize", epilog=_EPILOG)
    def localize(
        clip: Path = typer.Argument(..., help="Video file, or a folder with one."),
        png: Path = typer.Option(..., "--png", help="Output PNG picture."),
        detector: str = typer.Option("default", "--detector", help="Landmark detector backend (default, truth_replay, ...)."),
        samples: int = typer.Option(4, "--samples", help="Frames shown in the picture."),
        max_frames: int = typer.Option(300, "--max-frames", help="Frames localised from the start of the clip."),
        noise_px: float = typer.Option(2.0, "--noise-px", help="Landmark noise for truth_replay (px)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress messages."),
    ) -> None:
        """Localise a clip against the rink template and draw a picture of the result."""
        import cv2
        import numpy as np

        from tasks.homography import localize_chunk, stabilize
        from tasks.homography.draw import overlay_template, warp_top_down
        from tasks.rink import NHL

        if samples < 1 or max_frames < 1:
            raise InvalidArgumentError("--samples/--max-frames", (samples, max_frames), "integers >= 1")
        video = _video_of(clip)
        cap = cv2.VideoCapture(str(video))
        if not cap.isOpened():
            raise VideoError(f"localize: cannot open video {video}")
        frames = []
        while len(frames) < max_frames:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(img)
        cap.release()
        if not frames:
            raise VideoError(f"localize: video {video} has no decodable frames")
        h, w = frames[0].shape[:2]
        if not quiet:
            print(f"localize: {len(frames)} frames {w}x{h} from {video}", file=sys.stderr)
        lms = _landmark_detector(detector, video, noise_px).detect(frames)
        loc = localize_chunk([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames], lms, NHL, image_wh=(w, h))
        series = stabilize(loc.measured, loc.interframe, image_wh=(w, h))
        picks = np.linspace(0, len(frames) - 1, samples).round().astype(int)
        tiles_top, tiles_bottom = [], []
        tw = 480
        for i in picks:
            img = frames[i]
            st = str(series.status[i])
            if series.usable[i]:
                top = overlay_template(img, series.H[i], NHL, _STATUS_BGR.get(st, (0, 0, 255)))
                bottom = warp_top_down(img, series.H[i], NHL)
            else:
                top = img.copy()
                bottom = np.zeros((260, 640, 3), np.uint8)
            cv2.putText(top, f"frame {i}: {st}", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (0, 0, 255), 2)
            tiles_top.append(cv2.resize(top, (tw, round(tw * h / w))))
            tiles_bottom.append(cv2.resize(bottom, (tw, round(tw * bottom.shape[0] / bottom.shape[1]))))
        sheet = np.vstack([np.hstack(tiles_top), np.hstack(tiles_bottom)])
        png.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(png), sheet):
            raise InvalidArgumentError("--png", str(png), "a writable .png path")
        counts = {s: int((series.status == s).sum()) for s in ("measured", "propagated", "interpolated", "missing")}
        typer.echo(json.dumps({"video": str(video), "frames": len(frames), "coverage": round(series.coverage, 4),
                               "status": counts, "png": str(png)}))
