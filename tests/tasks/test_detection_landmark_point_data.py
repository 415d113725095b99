"""The landmark refiner's failure-mode training data (tasks.detection.landmark_point_data)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tasks.detection.landmark_point_data import (
    FAST_SPACING,
    FocusDataConfig,
    arena_blur_px,
    blur_summary,
    build_focus_cache,
    focus_configs,
    focus_frames,
)
from tasks.detection.landmark_point_model import LandmarkPointConfig
from tasks.detection.types import LandmarkDetections
from tasks.errors import InvalidArgumentError

TINY = LandmarkPointConfig(crop=32, widths=(8, 8, 8, 8))


def _small(**kw: object) -> FocusDataConfig:
    return FocusDataConfig(**{"clips": 2, "seed0": 3401, "modes": ("panning",), "frames_per_clip": 4, "fast_frames": 2,
                              "n_frames": 30,
                              "size": (320, 180), **kw})  # type: ignore[arg-type]


def test_focus_config_rejects_bad_values() -> None:
    with pytest.raises(InvalidArgumentError):
        FocusDataConfig(modes=("sideways",))
    with pytest.raises(InvalidArgumentError):
        FocusDataConfig(blur=(2.0, 1.0))
    with pytest.raises(InvalidArgumentError):
        FocusDataConfig(frames_per_clip=4, fast_frames=5)
    with pytest.raises(InvalidArgumentError):
        FocusDataConfig(frames_per_clip=12, n_frames=12)


def test_focus_clips_cycle_the_modes_and_draw_the_blur_from_the_range() -> None:
    cfgs = focus_configs(FocusDataConfig(clips=8, blur=(1.5, 2.0)))
    assert [c.camera for c in cfgs] == list(FocusDataConfig().modes)
    assert all(1.5 <= c.blur <= 2.0 for c in cfgs)
    assert [c.seed for c in cfgs] == list(range(3401, 3409))
    assert focus_configs(FocusDataConfig(clips=8, blur=(1.5, 2.0)))[3].blur == cfgs[3].blur  # seeded


def test_arena_blur_is_the_renderers_and_the_fastest_frames_are_taken_apart() -> None:
    from tasks.synth.clip import PreparedClip

    cfg = _small()
    clip = PreparedClip(focus_configs(cfg)[0])
    assert (clip.cfg.width, clip.cfg.height) == (320, 180)
    blur = np.array([arena_blur_px(clip, k) for k in range(clip.cfg.n_frames)])
    assert blur[0] == 0.0 and blur.max() > 0.0
    ks, bl = focus_frames(clip, cfg)
    assert len(ks) == cfg.frames_per_clip == len(set(ks)) and ks == sorted(ks)
    np.testing.assert_allclose(bl, blur[ks])
    assert int(np.argmax(blur)) in ks  # the most blurred frame is always taken
    fast = [k for k in ks if blur[k] >= np.sort(bl)[-cfg.fast_frames]]
    assert all(abs(a - b) >= FAST_SPACING for i, a in enumerate(fast) for b in fast[i + 1:])
    # doubling the blur scale doubles the blur length; no blur, none
    k = int(np.argmax(blur))
    clip.cfg = replace(clip.cfg, blur=clip.cfg.blur * 2)  # same camera path
    assert arena_blur_px(clip, k) == pytest.approx(2 * blur[k])
    clip.cfg = replace(clip.cfg, blur=0.0)
    assert arena_blur_px(clip, k) == 0.0


def test_the_focus_cache_is_built_once_and_reused(tmp_path: Path) -> None:
    class NoLandmarks:
        calls = 0

        def detect_all(self, frames: list[np.ndarray]) -> tuple[None, list[LandmarkDetections]]:
            NoLandmarks.calls += 1
            return None, [LandmarkDetections.empty() for _ in frames]

    cfg = _small(clips=1, frames_per_clip=2, fast_frames=1)
    det = NoLandmarks()
    data = build_focus_cache(tmp_path / "f.npz", cfg, TINY, det)
    assert len(data) and (data.mode == 1).all()  # 1 = panning
    assert data.info["frames"] == 2 and len(data.info["arena_blur_px"]["panning"]) == 2
    assert blur_summary(data.info)["frames"] == 2
    calls = NoLandmarks.calls
    again = build_focus_cache(tmp_path / "f.npz", cfg, TINY, det)
    assert NoLandmarks.calls == calls and len(again) == len(data)
    assert again.info["cache_meta"]["focus"] == cfg.meta() and again.info["cache_meta"]["focus"]["size"] == [320, 180]


def test_extreme_crops_surround_the_circle_extremes_and_label_every_visible_landmark() -> None:
    from types import SimpleNamespace

    from tasks.detection.landmark_point_data import extreme_point_samples, is_circle_extreme
    from tasks.rink import LANDMARK_GROUPS

    names = np.array(["circle_l_n_inner", "hash_l_n_inner_endward", "circle_l_n_outer", "faceoff_l_n"])
    assert is_circle_extreme(names).tolist() == [True, False, True, False]
    ft = SimpleNamespace(
        lm_name=names, lm_group=np.array(["circle_point", "circle_point", "circle_point", "faceoff_spot"]),
        lm_uv=np.array([[200.0, 100.0], [206.0, 103.0], [900.0, 500.0], [202.0, 98.0]]),
        lm_visible=np.array([True, True, False, True]))  # the second extreme is hidden by a body
    frame = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    fine, ctx, labels, src = extreme_point_samples(frame, ft, TINY, 3, 8.0, np.random.default_rng(1))
    assert fine.shape == (3, 32, 32, 3) == ctx.shape and (src == 0).all() and len(labels) == 3
    cp, fs = LANDMARK_GROUPS.index("circle_point"), LANDMARK_GROUPS.index("faceoff_spot")
    for pts, grp, ign, _ in labels:  # 32-px crops at 1280 wide: the extreme within 8 px of the centre, scale 1
        assert len(pts) == 3 and sorted(grp.tolist()) == sorted([cp, cp, fs]) and len(ign) == 0
        ext = pts[0]
        assert 16 - 8 - 1 <= ext[0] <= 16 + 8 + 1 and 16 - 8 - 1 <= ext[1] <= 16 + 8 + 1
        np.testing.assert_allclose(pts[1] - pts[0], [6.0, 3.0], atol=1e-4)  # same crop frame
    none = extreme_point_samples(frame, ft, TINY, 0, 8.0, np.random.default_rng(1))
    assert len(none[0]) == 0 and none[2] == []


def test_the_train_commands_focus_options_parse_and_reject_malformed_values() -> None:
    import typer

    from rinkflow.commands.train import _focus_landmark_data

    assert _focus_landmark_data(None, 48, 3401, 12, 8, "0.6,2.2", "panning", 2) is None
    got = _focus_landmark_data(Path("f.npz"), 8, 3451, 12, 8, "0.5,2.0", "panning,zoom", 2, "circle_point=3", 4)
    assert got is not None
    cache, cfg = got
    assert cache == Path("f.npz") and cfg.modes == ("panning", "zoom") and cfg.blur == (0.5, 2.0)
    assert cfg.group_truth_crops == (("circle_point", 3),) and cfg.extreme_crops == 4
    for bad in ({"blur": "2.0"}, {"modes": "sideways"}, {"group": "nowhere=3"}, {"group": "circle_point"}):
        with pytest.raises(typer.Exit):
            _focus_landmark_data(Path("f.npz"), 8, 3451, 12, 8, bad.get("blur", "0.6,2.2"), bad.get("modes", "panning"), 2,
                                 bad.get("group", ""))
