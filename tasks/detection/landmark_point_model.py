"""The landmark point refiner network (torch): a fine heatmap over a full-resolution crop.

Input: two crops centred on the same point of the full-resolution frame (all sizes at the
1280-px-wide scale, see :mod:`tasks.detection.landmark_point`):

* ``fine`` (N, 3, c, c) float in [0, 1]: ``c`` px around the point at full resolution;
* ``context`` (N, 3, c, c): ``context_factor × c`` px around the same point, downscaled
  ``context_factor``× (zoomed-in views need metres of context to tell a circle extreme or a
  hash-mark foot from a plain line).

The context stream's stride-4 map is cut to the cells that cover the fine crop and fused into
the fine stream at stride 8; a top-down path brings it back to the output stride ``s = 2``.
Output ``(N, G + 2, c/s, c/s)``: one heatmap logit per landmark group of
:data:`tasks.rink.LANDMARK_GROUPS` and a sub-cell offset (x, y in cells). Landmarks 4 px apart
(two cells) get separate peaks — the stride-4 RinkNet head gives them one.

:class:`LandmarkPointExport` is the inference graph: (N, c, c, 3) uint8 BGR twice → sigmoid heat
peak-masked by a 3×3 max-pool (N, G, c/s, c/s) and offsets (N, 2, c/s, c/s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from torch import nn

from tasks.detection.rinknet_model import WidthsConfig, _cba, focal_loss
from tasks.errors import InvalidArgumentError
from tasks.rink import LANDMARK_GROUPS


@dataclass(frozen=True)
class LandmarkPointConfig(WidthsConfig):
    """Architecture and crop geometry of the landmark point refiner.

    Attributes:
        crop: fine crop side (px at the 1280-px scale; also the network input side), a multiple of 16.
        context_factor: the context crop covers ``context_factor × crop`` px, downscaled to ``crop``
            (a power of two, 2…8).
        stride: output stride over the fine crop (1 or 2).
        widths: channels of the fine stream at strides 2, 4, 8 and of the context stream.
        n_groups: landmark groups (heatmap channels).
    """

    crop: int = 64
    context_factor: int = 8
    stride: int = 2
    widths: tuple[int, int, int, int] = (16, 32, 48, 32)
    n_groups: int = len(LANDMARK_GROUPS)

    def __post_init__(self) -> None:
        if self.crop <= 0 or self.crop % 16:
            raise InvalidArgumentError("crop", self.crop, "a positive multiple of 16")
        if self.context_factor not in (2, 4, 8):
            raise InvalidArgumentError("context_factor", self.context_factor, "2, 4 or 8")
        if self.stride not in (1, 2):
            raise InvalidArgumentError("stride", self.stride, "1 or 2")
        if len(self.widths) != 4 or min(self.widths) <= 0:
            raise InvalidArgumentError("widths", self.widths, "four positive channel counts")
        if self.n_groups <= 0:
            raise InvalidArgumentError("n_groups", self.n_groups, "a positive integer")
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))

    @property
    def out_size(self) -> int:
        """Side of the output grid (cells)."""
        return self.crop // self.stride


class LandmarkPointNet(nn.Module):
    """Fine stream (strides 1…8) + context stream (stride 4 of the context crop, cut to the fine
    crop and upsampled to stride 8) → fused top-down to the output stride."""

    def __init__(self, config: LandmarkPointConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or LandmarkPointConfig()
        w2, w4, w8, wc = cfg.widths
        self.f1 = _cba(3, w2 // 2) if cfg.stride == 1 else nn.Identity()
        self.f2 = nn.Sequential(_cba(w2 // 2 if cfg.stride == 1 else 3, w2, 2), _cba(w2, w2))
        self.f4 = nn.Sequential(_cba(w2, w4, 2), _cba(w4, w4))
        self.f8 = nn.Sequential(_cba(w4, w8, 2), _cba(w8, w8))
        self.c4 = nn.Sequential(_cba(3, wc // 2, 2), _cba(wc // 2, wc, 2), _cba(wc, wc))
        self.c8 = nn.Sequential(_cba(wc, wc, 2), _cba(wc, wc))
        self.fuse8 = _cba(w8 + wc, w8)
        self.lat4 = nn.Conv2d(w4, w8, 1)
        self.up4 = _cba(w8, w4)
        self.lat2 = nn.Conv2d(w2, w4, 1)
        self.up2 = _cba(w4, w4)
        if cfg.stride == 1:
            self.lat1 = nn.Conv2d(w2 // 2, w4, 1)
            self.up1 = _cba(w4, w4)
        self.head = nn.Sequential(nn.Conv2d(w4, cfg.n_groups + 2, 1))
        last = self.head[-1]
        assert isinstance(last, nn.Conv2d) and last.bias is not None
        with torch.no_grad():
            last.bias[: cfg.n_groups].fill_(-4.6)  # CenterNet prior: sigmoid ≈ 0.01
            last.bias[cfg.n_groups :].fill_(0.5)  # offsets start at the cell centre

    def forward(self, fine: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """fine, context: (N, 3, c, c) float in [0, 1] → (N, G + 2, c/s, c/s) logits + offsets."""
        cfg = self.config
        x1 = self.f1(fine)
        x2 = self.f2(x1)
        x4 = self.f4(x2)
        x8 = self.f8(x4)
        k4 = self.c4(context)
        k8 = self.c8(k4)
        k4 = k4 + F.interpolate(k8, scale_factor=2.0, mode="nearest")
        # context cells (stride 4 of the context crop) covering the fine crop: the middle 1/factor
        n4 = k4.shape[-1]
        span = n4 // cfg.context_factor
        a = (n4 - span) // 2
        k = k4[:, :, a : a + span, a : a + span]
        k = F.interpolate(k, size=x8.shape[-2:], mode="bilinear", align_corners=False)
        p = self.fuse8(torch.cat([x8, k], dim=1))
        p = F.interpolate(p, scale_factor=2.0, mode="nearest") + self.lat4(x4)
        p = self.up4(p)
        p = F.interpolate(p, scale_factor=2.0, mode="nearest") + self.lat2(x2)
        p = self.up2(p)
        if cfg.stride == 1:
            p = self.up1(F.interpolate(p, scale_factor=2.0, mode="nearest") + self.lat1(x1))
        out: torch.Tensor = self.head(p)
        return out


class LandmarkPointExport(nn.Module):
    """Inference graph: fine, context (N, c, c, 3) uint8 BGR → heat (N, G, c/s, c/s) sigmoid
    scores zero except at 3×3 local maxima, offset (N, 2, c/s, c/s) in cells."""

    def __init__(self, net: LandmarkPointNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, fine: torch.Tensor, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = fine.permute(0, 3, 1, 2).float() * (1.0 / 255.0)
        c = context.permute(0, 3, 1, 2).float() * (1.0 / 255.0)
        out = self.net(f, c)
        g = self.net.config.n_groups
        heat = torch.sigmoid(out[:, :g])
        heat = heat * (F.max_pool2d(heat, 3, 1, 1) == heat).float()
        return heat, out[:, g:]


# --- targets and loss ----------------------------------------------------------------------


def encode_point_targets(
    points_uv: npt.ArrayLike,
    point_group: npt.ArrayLike,
    ignore_uv: npt.ArrayLike,
    ignore_group: npt.ArrayLike,
    config: LandmarkPointConfig,
    sigma_cells: float = 0.7,
) -> dict[str, npt.NDArray[np.float32]]:
    """Dense targets of one crop, points in fine-crop pixels (continuous, [0, crop)).

    points_uv: (M, 2) visible landmarks, point_group: (M,) group ids; ignore_uv / ignore_group:
    (K, 2) / (K,) landmarks inside the crop but not visible (occluded): neither positive nor
    negative within 2 cells. Returns ``heat`` (G, n, n) (Gaussian max-splat, 1 at each point's
    cell), ``weight`` (G, n, n), ``offset`` (2, n, n) (the nearest point's position in cells
    relative to the cell's corner, on the 3×3 cells around each point) and ``mask`` (n, n).
    """
    n = config.out_size
    s = float(config.stride)
    G = config.n_groups
    heat = np.zeros((G, n, n), np.float32)
    weight = np.ones((G, n, n), np.float32)
    offset = np.zeros((2, n, n), np.float32)
    mask = np.zeros((n, n), np.float32)
    best = np.full((n, n), np.inf)
    pts = np.asarray(points_uv, np.float64).reshape(-1, 2) / s
    grp = np.asarray(point_group, np.int64).reshape(-1)
    yy, xx = np.mgrid[0:n, 0:n]
    r = max(1, int(np.ceil(3 * sigma_cells)))
    for (cx, cy), g in zip(pts, grp, strict=True):
        if not (0 <= cx < n and 0 <= cy < n):
            continue
        ix, iy = int(cx), int(cy)
        x0, x1, y0, y1 = max(0, ix - r), min(n, ix + r + 1), max(0, iy - r), min(n, iy + r + 1)
        # Gaussian of the distance from each cell's centre to the point, 1 at the point's cell
        d2 = (xx[y0:y1, x0:x1] + 0.5 - cx) ** 2 + (yy[y0:y1, x0:x1] + 0.5 - cy) ** 2
        gauss = np.exp(-d2 / (2 * sigma_cells**2)).astype(np.float32)
        np.maximum(heat[g, y0:y1, x0:x1], gauss, out=heat[g, y0:y1, x0:x1])
        heat[g, iy, ix] = 1.0
        for oy in (-1, 0, 1):
            for ox in (-1, 0, 1):
                jx, jy = ix + ox, iy + oy
                if not (0 <= jx < n and 0 <= jy < n):
                    continue
                d = (jx + 0.5 - cx) ** 2 + (jy + 0.5 - cy) ** 2
                if d < best[jy, jx]:
                    best[jy, jx] = d
                    offset[:, jy, jx] = (cx - jx, cy - jy)
                    mask[jy, jx] = 1.0
    ign = np.asarray(ignore_uv, np.float64).reshape(-1, 2) / s
    igg = np.asarray(ignore_group, np.int64).reshape(-1)
    for (cx, cy), g in zip(ign, igg, strict=True):
        if not (-2 <= cx < n + 2 and -2 <= cy < n + 2):
            continue
        ix, iy = int(np.floor(cx)), int(np.floor(cy))
        weight[g, max(0, iy - 2) : max(0, iy + 3), max(0, ix - 2) : max(0, ix + 3)] = 0.0
    weight[heat >= 1.0] = 1.0
    return {"heat": heat, "weight": weight, "offset": offset, "mask": mask}


def point_loss(
    out: torch.Tensor, t: dict[str, torch.Tensor], offset_weight: float = 1.0
) -> tuple[torch.Tensor, dict[str, float]]:
    """Focal heatmap loss + masked L1 on the offsets. out: (N, G + 2, n, n); targets batched from
    :func:`encode_point_targets` (heat / weight (N, G, n, n), offset (N, 2, n, n), mask (N, n, n))."""
    g = t["heat"].shape[1]
    hm = focal_loss(out[:, :g], t["heat"], t["weight"])
    m = t["mask"][:, None]
    off = (F.l1_loss(out[:, g:], t["offset"], reduction="none") * m).sum() / m.sum().clamp(min=1.0)
    total = hm + offset_weight * off
    return total, {"hm": float(hm.detach()), "off": float(off.detach())}


def count_parameters(net: Any) -> int:
    return int(sum(p.numel() for p in net.parameters()))
