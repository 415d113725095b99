"""The person refiner network (torch): a tiny crop classifier + box-edge regressor.

Input ``(N, 3, h, w)`` float in [0, 1]: one crop per detector box, cut from the full-resolution
frame around the box expanded by a margin (see :mod:`tasks.detection.refine`). Outputs
``logits`` (N, C + 1) over the person classes plus a last *background* class, and ``delta``
(N, 4): the true box edges x1, y1, x2, y2 relative to the detector's box, in units of its width
(x) and height (y). With ``contact_head`` a third output ``contact`` (N, 2): the skater's
ground-contact point (the oracle's ``foot_uv``, the body centre's projection on the ice) relative
to the detector's box, ``((u − cx) / w, (v − y2) / h)`` (cx: the box's centre column, y2: its
bottom edge; :func:`tasks.detection.refine.contact_offsets`).

:class:`RefinerExport` is the inference graph: ``(N, h, w, 3)`` uint8 BGR → ``prob`` (N, C + 1)
softmax and ``delta`` (N, 4) (and ``contact`` (N, 2) with the head), so onnxruntime only has to
decode.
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
        contact_head: add the ground-contact point head (output ``contact``); False in manifests
            written before it existed.
    """

    crop_w: int = 48
    crop_h: int = 96
    margin: float = 0.2
    widths: tuple[int, int, int, int] = (16, 32, 48, 64)
    hidden: int = 128
    n_classes: int = len(PERSON_CLASSES)
    contact_head: bool = False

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
        object.__setattr__(self, "contact_head", bool(self.contact_head))


class PersonRefiner(nn.Module):
    """Four stride-2 conv stages (crop /16), flattened (keeps where the edges are), one FC layer,
    then a class head (C + 1 logits), a box head (4 edge deltas) and, with
    ``config.contact_head``, a contact head (2 offsets)."""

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
        self.contact: nn.Linear | None = None
        if cfg.contact_head:
            self.contact = nn.Linear(cfg.hidden, 2)
            self.init_contact_head()

    def init_contact_head(self) -> None:
        """Small weights, zero bias: the head starts at the box's bottom-centre (fine-tuning
        from a refiner without the head keeps its other outputs at first)."""
        if self.contact is None:
            return
        with torch.no_grad():
            self.contact.weight.mul_(0.01)
            self.contact.bias.zero_()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """x: (N, 3, crop_h, crop_w) float in [0, 1] → (logits (N, C+1), delta (N, 4)) plus
        contact (N, 2) with the contact head."""
        h = self.fc(self.features(x))
        if self.contact is None:
            return self.cls(h), self.box(h)
        return self.cls(h), self.box(h), self.contact(h)


class RefinerExport(nn.Module):
    """Inference graph: (N, crop_h, crop_w, 3) uint8 BGR → (prob (N, C+1), delta (N, 4)) plus
    contact (N, 2) with the contact head."""

    def __init__(self, net: PersonRefiner) -> None:
        super().__init__()
        self.net = net

    def forward(self, bgr: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = bgr.permute(0, 3, 1, 2).float() * (1.0 / 255.0)
        out = self.net(x)
        return (F.softmax(out[0], dim=1), *out[1:])


def refiner_loss(
    logits: torch.Tensor,
    delta: torch.Tensor,
    label: torch.Tensor,
    target: torch.Tensor,
    box_weight: float = 2.0,
    contact: torch.Tensor | None = None,
    contact_target: torch.Tensor | None = None,
    contact_weight: float = 2.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Cross-entropy over C + 1 classes (label == C: background) plus smooth-L1 on the edge
    deltas of the non-background crops; with ``contact`` (N, 2) and ``contact_target`` (N, 2)
    also ``contact_weight`` × smooth-L1 on the contact offsets of the non-background crops whose
    target is finite (NaN: no target). Shapes: logits (N, C+1), delta/target (N, 4), label (N,)."""
    n_cls = logits.shape[1] - 1
    ce = F.cross_entropy(logits, label, label_smoothing=0.02)
    fg = label < n_cls
    if bool(fg.any()):
        box = F.smooth_l1_loss(delta[fg], target[fg], beta=0.05)
    else:
        box = delta.sum() * 0.0
    loss = ce + box_weight * box
    parts = {"ce": float(ce.detach()), "box": float(box.detach())}
    if contact is not None and contact_target is not None:
        ok = fg & torch.isfinite(contact_target).all(dim=1)
        if bool(ok.any()):
            c_loss = F.smooth_l1_loss(contact[ok], contact_target[ok], beta=0.02)
        else:
            c_loss = contact.sum() * 0.0
        loss = loss + contact_weight * c_loss
        parts["contact"] = float(c_loss.detach())
    return loss, parts
