"""RinkNet: rinkflow's default detector network (torch), its training targets and decoding.

One small fully-convolutional backbone (strides 4…32, top-down fusion back to stride 4) feeds
two CenterNet-style heads, so a single forward pass serves both detectors:

* person head: one centre heatmap per class of :data:`PERSON_CLASSES`, box size as
  ``log(w/stride), log(h/stride)`` and a sub-cell centre offset;
* landmark head: one keypoint heatmap per group of :data:`tasks.rink.LANDMARK_GROUPS` and a
  sub-cell offset.

Shapes (input ``(B, 3, H, W)`` float in [0, 1], H and W multiples of 32, stride ``S = 4``):
``person`` (B, P + 4, H/S, W/S) and ``landmark`` (B, G + 2, H/S, W/S) logits / regressions.
The export wrapper :class:`RinkNetExport` takes ``(B, H, W, 3)`` uint8 BGR, applies sigmoid
and a 3×3 max-pool peak mask inside the graph, so the runtime only thresholds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Self

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from torch import nn

from tasks.detection.types import PERSON_CLASSES
from tasks.errors import InvalidArgumentError
from tasks.rink import LANDMARK_GROUPS

STRIDE = 4


class WidthsConfig:
    """JSON round trip of a frozen dataclass config with a ``widths`` tuple (RinkNet's and the
    refiner's): ``to_dict`` for the model manifest, ``from_dict`` to rebuild it."""

    widths: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)  # type: ignore[call-overload]
        d["widths"] = list(self.widths)
        return dict(d)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        d = dict(d)
        d["widths"] = tuple(d["widths"])
        return cls(**d)


@dataclass(frozen=True)
class RinkNetConfig(WidthsConfig):
    """Architecture and input geometry of RinkNet.

    Attributes:
        input_w, input_h: network input size (frames are resized to it), multiples of 32.
        widths: channels at strides 4, 8, 16, 32.
        head: channels of the fused stride-4 map and of the heads.
        n_person, n_landmark: number of person classes and landmark groups.
    """

    input_w: int = 640
    input_h: int = 352
    widths: tuple[int, int, int, int] = (24, 48, 80, 128)
    head: int = 32
    n_person: int = len(PERSON_CLASSES)
    n_landmark: int = len(LANDMARK_GROUPS)

    def __post_init__(self) -> None:
        for name in ("input_w", "input_h"):
            v = getattr(self, name)
            if v <= 0 or v % 32:
                raise InvalidArgumentError(name, v, "a positive multiple of 32")
        if len(self.widths) != 4 or min(self.widths) <= 0:
            raise InvalidArgumentError("widths", self.widths, "four positive channel counts")
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))



def _cba(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


def _dws(c: int) -> nn.Sequential:
    """Depthwise-separable 3×3 block (the stride-4 heads are most of the cost)."""
    return nn.Sequential(
        nn.Conv2d(c, c, 3, 1, 1, groups=c, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
        nn.Conv2d(c, c, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
    )


class RinkNet(nn.Module):
    """Backbone + person head + landmark head; see the module docstring for shapes."""

    def __init__(self, config: RinkNetConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or RinkNetConfig()
        w4, w8, w16, w32 = cfg.widths
        h = cfg.head
        self.stem = nn.Sequential(_cba(3, 16, 2), _cba(16, w4, 2), _cba(w4, w4))
        self.s8 = nn.Sequential(_cba(w4, w8, 2), _cba(w8, w8))
        self.s16 = nn.Sequential(_cba(w8, w16, 2), _cba(w16, w16))
        self.s32 = nn.Sequential(_cba(w16, w32, 2), _cba(w32, w32))
        self.lat32 = nn.Conv2d(w32, h, 1)
        self.lat16 = nn.Conv2d(w16, h, 1)
        self.lat8 = nn.Conv2d(w8, h, 1)
        self.lat4 = nn.Conv2d(w4, h, 1)
        self.fuse = _cba(h, h)
        self.person = nn.Sequential(_dws(h), nn.Conv2d(h, cfg.n_person + 4, 1))
        self.landmark = nn.Sequential(_dws(h), nn.Conv2d(h, cfg.n_landmark + 2, 1))
        # CenterNet prior: heatmap logits start near sigmoid = 0.01
        for head_seq, n in ((self.person, cfg.n_person), (self.landmark, cfg.n_landmark)):
            last = head_seq[-1]
            assert isinstance(last, nn.Conv2d) and last.bias is not None
            with torch.no_grad():
                last.bias[:n].fill_(-4.6)
                last.bias[n:].zero_()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (B, 3, H, W) float in [0, 1] → (person (B, P+4, H/4, W/4), landmark (B, G+2, …))."""
        f4 = self.stem(x)
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        f32 = self.s32(f16)
        p = self.lat32(f32)
        p = F.interpolate(p, scale_factor=2.0, mode="nearest") + self.lat16(f16)
        p = F.interpolate(p, scale_factor=2.0, mode="nearest") + self.lat8(f8)
        p = F.interpolate(p, scale_factor=2.0, mode="nearest") + self.lat4(f4)
        p = self.fuse(p)
        return self.person(p), self.landmark(p)


class RinkNetExport(nn.Module):
    """Inference graph: (B, H, W, 3) uint8 BGR → peak-masked heatmaps and regressions.

    Outputs ``person_heat`` (B, P, h, w) (sigmoid scores, zero except at 3×3 local maxima),
    ``person_reg`` (B, 4, h, w) (log-w, log-h, dx, dy), ``landmark_heat`` (B, G, h, w),
    ``landmark_reg`` (B, 2, h, w).
    """

    def __init__(self, net: RinkNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, bgr: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = bgr.permute(0, 3, 1, 2).float() * (1.0 / 255.0)
        person, landmark = self.net(x)
        n_p = self.net.config.n_person
        n_l = self.net.config.n_landmark
        ph = torch.sigmoid(person[:, :n_p])
        lh = torch.sigmoid(landmark[:, :n_l])
        ph = ph * (F.max_pool2d(ph, 3, 1, 1) == ph).float()
        lh = lh * (F.max_pool2d(lh, 3, 1, 1) == lh).float()
        return ph, person[:, n_p:], lh, landmark[:, n_l:]


# --- targets -------------------------------------------------------------------------------


def _gaussian_patch(
    heat: npt.NDArray[np.float32], cx: float, cy: float, sx: float, sy: float
) -> None:
    """Max-splat an axis-aligned Gaussian (peak 1 at the cell of (cx, cy)) into heat (h, w)."""
    h, w = heat.shape
    ix, iy = int(cx), int(cy)
    rx, ry = max(1, int(3 * sx)), max(1, int(3 * sy))
    x0, x1 = max(0, ix - rx), min(w, ix + rx + 1)
    y0, y1 = max(0, iy - ry), min(h, iy + ry + 1)
    if x0 >= x1 or y0 >= y1:
        return
    xs = np.arange(x0, x1, dtype=np.float32) - ix
    ys = np.arange(y0, y1, dtype=np.float32) - iy
    g = np.exp(-(xs[None, :] ** 2) / (2 * sx * sx) - (ys[:, None] ** 2) / (2 * sy * sy))
    np.maximum(heat[y0:y1, x0:x1], g, out=heat[y0:y1, x0:x1])


def encode_targets(
    boxes_xyxy: npt.ArrayLike,
    box_class: npt.ArrayLike,
    box_ignore: npt.ArrayLike,
    points_uv: npt.ArrayLike,
    point_group: npt.ArrayLike,
    input_hw: tuple[int, int],
    n_person: int = len(PERSON_CLASSES),
    n_landmark: int = len(LANDMARK_GROUPS),
    landmark_sigma: float = 0.8,
) -> dict[str, npt.NDArray[Any]]:
    """Dense training targets for one image, in network-input pixel coordinates.

    boxes_xyxy: (N, 4) boxes; box_class: (N,) int; box_ignore: (N,) bool (region neither
    positive nor negative); points_uv: (M, 2) visible landmarks (continuous pixel coordinates, as the oracle);
    point_group: (M,) int. Returns float32 maps at stride 4: ``p_heat`` (P, h, w), ``p_weight``
    (h, w) (0 inside ignored boxes), ``p_reg`` (4, h, w), ``p_mask`` (h, w), ``l_heat`` (G, h, w),
    ``l_reg`` (2, h, w), ``l_mask`` (h, w).
    """
    H, W = input_hw
    h, w = H // STRIDE, W // STRIDE
    p_heat = np.zeros((n_person, h, w), np.float32)
    p_weight = np.ones((h, w), np.float32)
    p_reg = np.zeros((4, h, w), np.float32)
    p_mask = np.zeros((h, w), np.float32)
    l_heat = np.zeros((n_landmark, h, w), np.float32)
    l_reg = np.zeros((2, h, w), np.float32)
    l_mask = np.zeros((h, w), np.float32)
    boxes = np.asarray(boxes_xyxy, np.float64).reshape(-1, 4)
    cls = np.asarray(box_class, np.int64).reshape(-1)
    ign = np.asarray(box_ignore, bool).reshape(-1)
    for (x1, y1, x2, y2), c, ig in zip(boxes, cls, ign, strict=True):
        bw, bh = (x2 - x1) / STRIDE, (y2 - y1) / STRIDE
        if bw <= 0.25 or bh <= 0.25:
            continue
        cx, cy = (x1 + x2) / 2 / STRIDE, (y1 + y2) / 2 / STRIDE
        if not (0 <= cx < w and 0 <= cy < h):
            continue
        if ig:
            gx0, gx1 = int(max(0, x1 / STRIDE)), int(min(w, np.ceil(x2 / STRIDE)))
            gy0, gy1 = int(max(0, y1 / STRIDE)), int(min(h, np.ceil(y2 / STRIDE)))
            p_weight[gy0:gy1, gx0:gx1] = 0.0
            continue
        _gaussian_patch(p_heat[c], cx, cy, max(0.5, 0.54 * bw / 6), max(0.5, 0.54 * bh / 6))
        ix, iy = int(cx), int(cy)
        p_reg[:, iy, ix] = (np.log(bw), np.log(bh), cx - ix, cy - iy)
        p_mask[iy, ix] = 1.0
    pts = np.asarray(points_uv, np.float64).reshape(-1, 2)
    grp = np.asarray(point_group, np.int64).reshape(-1)
    for (u, v), g in zip(pts, grp, strict=True):
        # continuous pixel coordinates (pixel c spans [c, c+1)) → grid (cell ix spans [ix, ix+1))
        cx, cy = u / STRIDE, v / STRIDE
        if not (0 <= cx < w and 0 <= cy < h):
            continue
        _gaussian_patch(l_heat[g], cx, cy, landmark_sigma, landmark_sigma)
        ix, iy = int(cx), int(cy)
        l_reg[:, iy, ix] = (cx - ix, cy - iy)
        l_mask[iy, ix] = 1.0
    # positives are never ignored
    p_weight[p_heat.max(axis=0) >= 1.0] = 1.0
    return {
        "p_heat": p_heat,
        "p_weight": p_weight,
        "p_reg": p_reg,
        "p_mask": p_mask,
        "l_heat": l_heat,
        "l_reg": l_reg,
        "l_mask": l_mask,
    }


def focal_loss(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss; target == 1 at peaks, Gaussian elsewhere.

    logits/target: (B, C, h, w); weight: (B, 1, h, w) (0 = ignore). Normalised by the
    number of positives (at least 1).
    """
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = (target >= 1.0).float()
    neg = (1.0 - pos) * weight
    log_p = F.logsigmoid(logits)
    log_1p = F.logsigmoid(-logits)
    pos_loss = (pos * (1 - p) ** 2 * log_p).sum()
    neg_loss = (neg * (1 - target) ** 4 * p**2 * log_1p).sum()
    n_pos = pos.sum().clamp(min=1.0)
    return -(pos_loss + neg_loss) / n_pos


def rinknet_loss(
    person: torch.Tensor, landmark: torch.Tensor, t: dict[str, torch.Tensor], n_person: int, n_landmark: int
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts for network outputs and batched targets of :func:`encode_targets`."""
    hm_p = focal_loss(person[:, :n_person], t["p_heat"], t["p_weight"][:, None])
    pm = t["p_mask"][:, None]
    n_pm = pm.sum().clamp(min=1.0)
    reg = person[:, n_person:]
    wh = (F.l1_loss(reg[:, :2], t["p_reg"][:, :2], reduction="none") * pm).sum() / n_pm
    off = (F.l1_loss(reg[:, 2:], t["p_reg"][:, 2:], reduction="none") * pm).sum() / n_pm
    hm_l = focal_loss(landmark[:, :n_landmark], t["l_heat"], torch.ones_like(t["l_mask"][:, None]))
    lm = t["l_mask"][:, None]
    l_off = (F.l1_loss(landmark[:, n_landmark:], t["l_reg"], reduction="none") * lm).sum() / lm.sum().clamp(min=1.0)
    total = hm_p + wh + off + hm_l + 2.0 * l_off
    parts = {
        "hm_p": float(hm_p.detach()),
        "wh": float(wh.detach()),
        "off": float(off.detach()),
        "hm_l": float(hm_l.detach()),
        "l_off": float(l_off.detach()),
    }
    return total, parts
