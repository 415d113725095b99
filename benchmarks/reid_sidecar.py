"""Re-ID features for every cached detection of the benchmark game clips (a sidecar per clip).

For each clip (``game_<camera>_s<seed>.mp4`` under ``--video-dir``) the newest chain-cache
entry with chunk arrays (``$RINKFLOW_CHAIN_CACHE``, default data/bench/velocity/chain_r6) gives
``det_frame`` / ``det_xyxy``; the video is decoded (cv2) and every detection is embedded with
:func:`tasks.tracking.reid.ReidEmbedder`. Written: ``--out/<chain entry name>.npz`` with
``reid`` (N_det, D) float32 in the order of the chunk arrays' detections (NaN rows: no crop),
``onnx_sha256`` (the model's) and ``n_det`` (a check against the chunk arrays).
:func:`load_sidecar` reads it back for :mod:`benchmarks.identity_sources`.

Run: OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/reid_sidecar.py --seeds 9102-9116
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tasks.tracking.reid import REID_ONNX, ReidEmbedder, crop_boxes  # noqa: E402

SIDECAR_DIR = ROOT / "data" / "bench" / "identity_r8" / "reid"


def embed_detections(video: Path, det_frame: npt.NDArray[np.int64], det_xyxy: npt.NDArray[np.float64],
                     embedder: ReidEmbedder) -> npt.NDArray[np.float32]:
    """(N_det, D) embeddings of the detections, decoding ``video`` once."""
    out = np.full((len(det_frame), embedder.dim), np.nan, np.float32)
    order = np.argsort(det_frame, kind="stable")
    fs = det_frame[order]
    cap = cv2.VideoCapture(str(video))
    k = 0
    pos = 0
    while pos < len(fs):
        ok, raw = cap.read()
        if not ok:
            break
        frame = np.asarray(raw, dtype=np.uint8)
        end = int(np.searchsorted(fs, k, side="right"))
        if end > pos:
            idx = order[pos:end]
            crops, valid = crop_boxes(frame, det_xyxy[idx], embedder.config.crop_h, embedder.config.crop_w,
                                      embedder.context)
            if valid.any():
                out[idx[valid]] = embedder.embed_crops(crops[valid])
            pos = end
        k += 1
    cap.release()
    return out


def latest_entry(chain_cache: Path, stem: str, detector: str = "default") -> Path | None:
    found = sorted((d for d in chain_cache.glob(f"{stem}.{detector}.*") if (d / "done").exists()
                    and (d / "chunks.npz").exists()), key=lambda d: d.stat().st_mtime)
    return found[-1] if found else None


def load_sidecar(entry: Path, n_det: int, sidecar_dir: Path = SIDECAR_DIR) -> npt.NDArray[np.float32]:
    """The sidecar of chain entry ``entry`` (raises FileNotFoundError / ValueError when missing or
    not matching the chunk arrays' ``n_det`` detections)."""
    path = sidecar_dir / f"{entry.name}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"no re-ID sidecar {path}; run benchmarks/reid_sidecar.py for this clip")
    with np.load(path, allow_pickle=False) as z:
        if int(z["n_det"]) != n_det:
            raise ValueError(f"re-ID sidecar {path} has {int(z['n_det'])} detections, the chunk arrays {n_det}")
        return np.asarray(z["reid"], np.float32)


def main(argv: list[str] | None = None) -> int:
    import os

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--video-dir", type=Path, default=ROOT / "data" / "bench" / "impacts" / "video")
    ap.add_argument("--chain-cache", type=Path,
                    default=Path(os.environ.get("RINKFLOW_CHAIN_CACHE", ROOT / "data" / "bench" / "velocity" / "chain_r6")))
    ap.add_argument("--seeds", default="9102-9116", help="a-b or comma-separated")
    ap.add_argument("--cameras", default="fixed,panning")
    ap.add_argument("--model-dir", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=SIDECAR_DIR)
    args = ap.parse_args(argv)
    if "-" in args.seeds:
        a, _, b = args.seeds.partition("-")
        seeds = list(range(int(a), int(b) + 1))
    else:
        seeds = [int(s) for s in args.seeds.split(",")]
    embedder = ReidEmbedder(args.model_dir, num_threads=1)
    sha = embedder.manifest["sha256"][REID_ONNX]
    args.out.mkdir(parents=True, exist_ok=True)
    for cam in args.cameras.split(","):
        for s in seeds:
            video = args.video_dir / f"game_{cam}_s{s}.mp4"
            entry = latest_entry(args.chain_cache, video.stem)
            if entry is None or not video.is_file():
                print(f"skip {video.stem}: no chain entry or video", file=sys.stderr)
                continue
            t0 = time.process_time()
            with np.load(entry / "chunks.npz", allow_pickle=False) as z:
                det_frame, det_xyxy = z["det_frame"].astype(np.int64), z["det_xyxy"].astype(float)
            reid = embed_detections(video, det_frame, det_xyxy, embedder)
            np.savez(args.out / f"{entry.name}.npz", reid=reid, onnx_sha256=np.array(sha), n_det=np.array(len(reid)))
            dt = time.process_time() - t0
            print(f"{entry.name}: {len(reid)} detections, {np.isnan(reid[:, 0]).sum()} without crop, "
                  f"{dt:.1f} s CPU ({1000 * dt / max(len(reid), 1):.2f} ms per detection incl. decode)",
                  file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
