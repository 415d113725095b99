"""The person refiner network (torch): a tiny crop classifier + box-edge regressor.

Input ``(N, 3, h, w)`` float in [0, 1]: one crop per detector box, cut from the full-resolution
frame around the box expanded by a margin (see :mod:`tasks.detection.refine`). Outputs
``logits`` (N, C + 1) over the person classes plus a last *background* class, and ``delta``
(N, 4): the true box edges x1, y1, x2, y2 relative to the detector's box, in units of its width
(x) and height (y).

:class:`RefinerExport` is the inference graph: ``(N, h, w, 3)`` uint8 BGR → ``prob`` (N, C + 1)
softmax and ``delta`` (N, 4), so onnxruntime only has to decode.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from tasks.detection.rinknet_model import WidthsConfig, _cba
from tasks.detection.types import PERSON_CLASSES
from tasks.errors import InvalidArgumentError


@dataclass(frozen=True)
class RefinerConfig(WidthsConfig):
    """Architecture and crop geometry of the refiner.

    Attributes:
        crop_w, crop_h: crop size fed to the network (multiples of 16).
        margin: the detector box is expanded by this share of its width/height on every side.
        widths: channels of the four stride-2 stages.
        hidden: width of the fully connected layer.
        n_classes: person classes (the network adds one background class).
    """

    crop_w: int = 48
    crop_h: int = 96
    margin: float = 0.2
    widths: tuple[int, int, int, int] = (16, 32, 48, 64)
    hidden: int = 128
    n_classes: int = len(PERSON_CLASSES)

    def __post_init__(self) -> None:
        for name in ("crop_w", "crop_h"):
            v = getattr(self, name)
            if v <= 0 or v % 16:
                raise InvalidArgumentError(name, v, "a positive multiple of 16")
        if not 0.0 <= self.margin <= 1.0:
            raise InvalidArgumentError("margin", self.margin, "a number in [0, 1]")
        if len(self.widths) != 4 or min(self.widths) <= 0:
            raise InvalidArgumentError("widths", self.widths, "four positive channel counts")
        if self.hidden <= 0 or self.n_classes <= 0:
            raise InvalidArgumentError("hidden/n_classes", (self.hidden, self.n_classes), "positive integers")
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))



class PersonRefiner(nn.Module):
    """Four stride-2 conv stages (crop /16), flattened (keeps where the edges are), one FC layer,
    then a class head (C + 1 logits) and a box head (4 edge deltas)."""

    def __init__(self, config: RefinerConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or RefinerConfig()
        w1, w2, w3, w4 = cfg.widths
        self.features = nn.Sequential(
            _cba(3, w1, 2),
            _cba(w1, w2, 2),
            _cba(w2, w2),
            _cba(w2, w3, 2),
            _cba(w3, w3),
            _cba(w3, w4, 2),
        )
        n_flat = w4 * (cfg.crop_h // 16) * (cfg.crop_w // 16)
        self.fc = nn.Sequential(nn.Flatten(), nn.Dropout(0.1), nn.Linear(n_flat, cfg.hidden), nn.ReLU(inplace=True))
        self.cls = nn.Linear(cfg.hidden, cfg.n_classes + 1)
        self.box = nn.Linear(cfg.hidden, 4)
        with torch.no_grad():
            self.box.weight.mul_(0.1)
            self.box.bias.zero_()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (N, 3, crop_h, crop_w) float in [0, 1] → (logits (N, C+1), delta (N, 4))."""
        h = self.fc(self.features(x))
        return self.cls(h), self.box(h)


class RefinerExport(nn.Module):
    """Inference graph: (N, crop_h, crop_w, 3) uint8 BGR → (prob (N, C+1), delta (N, 4))."""

    def __init__(self, net: PersonRefiner) -> None:
        super().__init__()
        self.net = net

    def forward(self, bgr: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = bgr.permute(0, 3, 1, 2).float() * (1.0 / 255.0)
        logits, delta = self.net(x)
        return F.softmax(logits, dim=1), delta


def refiner_loss(
    logits: torch.Tensor,
    delta: torch.Tensor,
    label: torch.Tensor,
    target: torch.Tensor,
    box_weight: float = 2.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Cross-entropy over C + 1 classes (label == C: background) plus smooth-L1 on the edge
    deltas of the non-background crops. Shapes: logits (N, C+1), delta/target (N, 4), label (N,)."""
    n_cls = logits.shape[1] - 1
    ce = F.cross_entropy(logits, label, label_smoothing=0.02)
    fg = label < n_cls
    if bool(fg.any()):
        box = F.smooth_l1_loss(delta[fg], target[fg], beta=0.05)
    else:
        box = delta.sum() * 0.0
    loss = ce + box_weight * box
    return loss, {"ce": float(ce.detach()), "box": float(box.detach())}
