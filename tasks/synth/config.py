"""Configuration of one synthetic clip: what to render, and the domain-randomisation knobs.

A :class:`ClipConfig` fully determines a clip (together with the code version): the same config
renders the same frames and the same truth, byte for byte.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tasks.errors import InvalidArgumentError
from tasks.rink import NHL, RinkTemplate

SCENARIOS: tuple[str, ...] = ("game", "study3")
CAMERA_MODES: tuple[str, ...] = ("fixed", "panning", "zoom")
REGIONS: tuple[str, ...] = ("A", "B", "C", "D")
MOVEMENTS: tuple[str, ...] = ("lateral", "towards_camera", "diagonal_1", "diagonal_2")
FPS_ALLOWED: tuple[int, ...] = (24, 25, 30, 50, 60)
#: frames of the published study's velocity window at 30 fps (scaled with the fps)
STUDY3_WINDOW_FRAMES_AT_30FPS = 10
MAX_PIXELS = 3840 * 2160
BGR = tuple[int, int, int]


def _check_bgr(name: str, value: Any) -> BGR:
    ok = (
        isinstance(value, tuple | list)
        and len(value) == 3
        and all(isinstance(c, int | np.integer) and 0 <= int(c) <= 255 for c in value)
    )
    if not ok:
        raise InvalidArgumentError(name, value, "a (b, g, r) triple of integers 0..255")
    return (int(value[0]), int(value[1]), int(value[2]))


def _check_range(name: str, value: Any, lo: float, hi: float) -> float:
    if not isinstance(value, int | float) or not math.isfinite(value) or not lo <= value <= hi:
        raise InvalidArgumentError(name, value, f"a number in [{lo}, {hi}]")
    return float(value)


@dataclass(frozen=True)
class ClipConfig:
    """Everything that defines one synthetic clip.

    Scene content: ``scenario`` (``game``: ``n_skaters`` skaters in two teams, two goalies,
    ``n_referees`` referees, scripted collisions; ``study3``: one skater at 4–6 m/s through
    ``region`` doing ``movement``), ``camera`` mode, ``seed``, ``n_frames`` at ``fps``,
    ``width`` × ``height`` pixels (even numbers, for yuv420p).

    Domain randomisation: ``lighting`` (global brightness gain, 1 = well lit arena),
    ``unevenness`` (0 = flat lighting, 1 = strong pools of light and dark corners),
    ``light_bgr`` / ``dark_bgr`` (jersey colours), ``blur`` (motion-blur scale, 0 = none,
    1 = half-frame exposure), ``noise_sigma`` (sensor noise, grey levels), ``crf`` (H.264
    quality when written to mp4), ``jpeg_quality`` (in-memory compression artefacts for
    :func:`tasks.synth.clip.render_frames`; None = none), ``clutter`` (0 = bare stands,
    1 = full crowd and ads).
    """

    scenario: str = "game"
    camera: str = "fixed"
    seed: int = 0
    n_frames: int = 150
    width: int = 1280
    height: int = 720
    fps: int = 30
    region: str | None = None
    movement: str | None = None
    rink: RinkTemplate = field(default=NHL)
    n_skaters: int = 10
    n_referees: int = 2
    light_bgr: BGR = (235, 235, 238)
    dark_bgr: BGR = (110, 40, 25)
    lighting: float = 1.0
    unevenness: float = 0.3
    blur: float = 1.0
    noise_sigma: float = 2.0
    crf: int = 23
    jpeg_quality: int | None = None
    clutter: float = 1.0

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise InvalidArgumentError("scenario", self.scenario, ", ".join(SCENARIOS))
        if self.camera not in CAMERA_MODES:
            raise InvalidArgumentError("camera", self.camera, ", ".join(CAMERA_MODES))
        if not isinstance(self.seed, int | np.integer) or not 0 <= int(self.seed) < 2**63:
            raise InvalidArgumentError("seed", self.seed, "an integer in [0, 2**63)")
        if not isinstance(self.fps, int | np.integer) or int(self.fps) not in FPS_ALLOWED:
            raise InvalidArgumentError("fps", self.fps, ", ".join(map(str, FPS_ALLOWED)))
        if not isinstance(self.n_frames, int | np.integer) or self.n_frames < 2:
            raise InvalidArgumentError("n_frames", self.n_frames, "an integer >= 2")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or v < 64 or v % 2:
                raise InvalidArgumentError(name, v, "an even integer >= 64")
        if self.width * self.height > MAX_PIXELS:
            raise InvalidArgumentError("size", f"{self.width}x{self.height}", "at most 3840x2160 pixels")
        if self.scenario == "study3":
            if self.region not in REGIONS:
                raise InvalidArgumentError("region", self.region, ", ".join(REGIONS))
            if self.movement not in MOVEMENTS:
                raise InvalidArgumentError("movement", self.movement, ", ".join(MOVEMENTS))
        else:
            if self.region is not None:
                raise InvalidArgumentError("region", self.region, "None unless scenario='study3'")
            if self.movement is not None:
                raise InvalidArgumentError("movement", self.movement, "None unless scenario='study3'")
        if not isinstance(self.rink, RinkTemplate):
            raise InvalidArgumentError("rink", type(self.rink).__name__, "a tasks.rink.RinkTemplate")
        if not isinstance(self.n_skaters, int | np.integer) or not 2 <= self.n_skaters <= 24 or self.n_skaters % 2:
            raise InvalidArgumentError("n_skaters", self.n_skaters, "an even integer in [2, 24]")
        if not isinstance(self.n_referees, int | np.integer) or not 1 <= self.n_referees <= 3:
            raise InvalidArgumentError("n_referees", self.n_referees, "1, 2 or 3")
        object.__setattr__(self, "light_bgr", _check_bgr("light_bgr", self.light_bgr))
        object.__setattr__(self, "dark_bgr", _check_bgr("dark_bgr", self.dark_bgr))
        _check_range("lighting", self.lighting, 0.2, 1.5)
        _check_range("unevenness", self.unevenness, 0.0, 1.0)
        _check_range("blur", self.blur, 0.0, 3.0)
        _check_range("noise_sigma", self.noise_sigma, 0.0, 25.0)
        _check_range("clutter", self.clutter, 0.0, 1.0)
        if not isinstance(self.crf, int | np.integer) or not 0 <= self.crf <= 51:
            raise InvalidArgumentError("crf", self.crf, "an integer in [0, 51]")
        if self.jpeg_quality is not None and (
            not isinstance(self.jpeg_quality, int | np.integer) or not 5 <= self.jpeg_quality <= 100
        ):
            raise InvalidArgumentError("jpeg_quality", self.jpeg_quality, "None or an integer in [5, 100]")

    @classmethod
    def from_seconds(cls, seconds: float, fps: int = 30, **kwargs: Any) -> ClipConfig:
        """A config lasting ``seconds`` (rounded to whole frames) at ``fps``."""
        if not isinstance(seconds, int | float) or not math.isfinite(seconds) or seconds <= 0:
            raise InvalidArgumentError("seconds", seconds, "a positive number")
        return cls(n_frames=max(2, round(seconds * fps)), fps=fps, **kwargs)

    @property
    def seconds(self) -> float:
        return self.n_frames / self.fps

    @property
    def clip_id(self) -> str:
        """File-name stem, e.g. ``game_panning_s7`` or ``study3_A_lateral_zoom_s3``."""
        if self.scenario == "study3":
            return f"study3_{self.region}_{self.movement}_{self.camera}_s{self.seed}"
        return f"{self.scenario}_{self.camera}_s{self.seed}"

    @property
    def window_frames(self) -> int:
        """Length of the study's velocity window at this fps (10 frames at 30 fps)."""
        return max(2, round(STUDY3_WINDOW_FRAMES_AT_30FPS * self.fps / 30))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the rink as its field dict)."""
        out = dataclasses.asdict(self)
        out["rink"] = self.rink.to_dict()
        out["light_bgr"] = list(self.light_bgr)
        out["dark_bgr"] = list(self.dark_bgr)
        return out


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x720"`` → (1280, 720); a clear error otherwise."""
    parts = str(text).lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise InvalidArgumentError("size", text, "WIDTHxHEIGHT, e.g. 1280x720 or 1920x1080")
    return int(parts[0]), int(parts[1])


_JERSEY_LIGHT = ((235, 235, 238), (210, 225, 235), (200, 235, 245), (235, 225, 200))
_JERSEY_DARK = ((110, 40, 25), (30, 30, 150), (40, 90, 20), (30, 30, 30), (90, 20, 90), (20, 70, 140))


def randomize(
    seed: int,
    *,
    scenario: str = "game",
    n_frames: int = 60,
    width: int = 1280,
    height: int = 720,
    fps: int = 30,
    **overrides: Any,
) -> ClipConfig:
    """A varied :class:`ClipConfig` for detector training: camera mode, lighting, jersey
    colours, blur, noise, compression and clutter drawn from ``seed``; ``overrides`` win."""
    rng = np.random.default_rng([int(seed), 0x5EED])
    light = np.array(_JERSEY_LIGHT[rng.integers(len(_JERSEY_LIGHT))], dtype=float)
    dark = np.array(_JERSEY_DARK[rng.integers(len(_JERSEY_DARK))], dtype=float)
    light = np.clip(light + rng.normal(0, 8, 3), 0, 255)
    dark = np.clip(dark + rng.normal(0, 12, 3), 0, 255)
    kw: dict[str, Any] = {
        "scenario": scenario,
        "camera": str(rng.choice(CAMERA_MODES, p=[0.3, 0.45, 0.25])),
        "seed": int(seed),
        "n_frames": n_frames,
        "width": width,
        "height": height,
        "fps": fps,
        "light_bgr": tuple(int(c) for c in light),
        "dark_bgr": tuple(int(c) for c in dark),
        "lighting": float(rng.uniform(0.45, 1.2)),
        "unevenness": float(rng.uniform(0.0, 0.9)),
        "blur": float(rng.uniform(0.0, 1.8)),
        "noise_sigma": float(rng.uniform(0.0, 8.0)),
        "jpeg_quality": None if rng.random() < 0.3 else int(rng.integers(35, 95)),
        "clutter": float(rng.uniform(0.2, 1.0)),
        "n_skaters": int(rng.choice([8, 10, 12])),
        "n_referees": int(rng.integers(1, 4)),
    }
    if scenario == "study3":
        kw["region"] = str(rng.choice(REGIONS))
        kw["movement"] = str(rng.choice(MOVEMENTS))
    kw.update(overrides)
    return ClipConfig(**kw)
