"""Helpers of the flow tests: tiny clips encoded with PyAV and warehouse table comparison."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pandas as pd
import pyarrow.parquet as pq

W, H, FPS = 320, 180, 25


def encode_clip(path: Path, n_frames: int = 50, shade: int = 40) -> Path:
    """A tiny H.264 clip: a bright block sliding across a flat background."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=FPS)
        st.width, st.height, st.pix_fmt = W, H, "yuv420p"
        st.codec_context.gop_size = 10
        for i in range(n_frames):
            img = np.full((H, W, 3), shade, np.uint8)
            x = (5 * i) % (W - 40)
            img[60:100, x : x + 40] = 220
            for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    return path


def read_tables(warehouse: Path) -> dict[str, pd.DataFrame]:
    """Every Parquet table of a warehouse, rows sorted, run-dependent columns dropped."""
    out = {}
    root = warehouse / "parquet"
    for table_dir in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        files = sorted(table_dir.glob("season=*/game_id=*/*.parquet"))
        df = pd.concat([pq.read_table(f).to_pandas() for f in files], ignore_index=True)
        df = df.drop(columns=[c for c in ("processed_at", "video_path") if c in df.columns])
        out[table_dir.name] = df.sort_values(list(df.columns)).reset_index(drop=True)
    return out


def assert_same_tables(a: dict[str, pd.DataFrame], b: dict[str, pd.DataFrame]) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        pd.testing.assert_frame_equal(a[name], b[name], check_dtype=True, obj=name)
