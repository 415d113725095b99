"""Core detection containers: parallel NumPy arrays, validated on construction.

Modelled on supervision's ``Detections``: one frame's boxes as ``xyxy`` (N, 4) float32 pixels,
``score`` (N,), ``class_id`` (N,) indexing ``class_names``. Roles and teams are derived from
the class names through :data:`CLASS_ROLE_TEAM` (the project's canonical person classes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from tasks.errors import InvalidArgumentError, RinkflowError

#: Canonical person classes of rinkflow's default detector, in class-id order.
PERSON_CLASSES: tuple[str, ...] = (
    "player_light",
    "player_dark",
    "goalie_light",
    "goalie_dark",
    "referee",
)
#: class name → (role, team); team "none" for referees.
CLASS_ROLE_TEAM: dict[str, tuple[str, str]] = {
    "player_light": ("player", "light"),
    "player_dark": ("player", "dark"),
    "goalie_light": ("goalie", "light"),
    "goalie_dark": ("goalie", "dark"),
    "referee": ("referee", "none"),
}
ROLES: tuple[str, ...] = ("player", "goalie", "referee")
TEAMS: tuple[str, ...] = ("light", "dark", "none")


class DetectionError(RinkflowError):
    """Detection input or output is malformed."""


@dataclass(frozen=True)
class Detections:
    """Person boxes of one frame.

    Attributes:
        xyxy: (N, 4) float32, pixel corners x1, y1, x2, y2 (x2 > x1, y2 > y1).
        score: (N,) float32 in [0, 1].
        class_id: (N,) int32, index into ``class_names``.
        class_names: the class vocabulary (default :data:`PERSON_CLASSES`).
        contact_uv: (N, 2) float32 pixel point where the detector puts the skater's ground
            contact (the point under the body on the ice), or None when the detector does not
            estimate it (then :attr:`foot_uv` is the box's bottom-centre).
    """

    xyxy: npt.NDArray[np.float32]
    score: npt.NDArray[np.float32]
    class_id: npt.NDArray[np.int32]
    class_names: tuple[str, ...] = PERSON_CLASSES
    contact_uv: npt.NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        xyxy = np.asarray(self.xyxy, dtype=np.float32).reshape(-1, 4)
        score = np.asarray(self.score, dtype=np.float32).reshape(-1)
        cid = np.asarray(self.class_id, dtype=np.int32).reshape(-1)
        if not (len(xyxy) == len(score) == len(cid)):
            raise DetectionError(
                f"Detections arrays differ in length: xyxy {len(xyxy)}, score {len(score)}, "
                f"class_id {len(cid)}"
            )
        if len(cid) and (cid.min() < 0 or cid.max() >= len(self.class_names)):
            raise DetectionError(
                f"class_id out of range 0..{len(self.class_names) - 1}: {sorted(set(cid.tolist()))}"
            )
        if self.contact_uv is not None:
            contact = np.asarray(self.contact_uv, dtype=np.float32).reshape(-1, 2)
            if len(contact) != len(xyxy):
                raise DetectionError(f"Detections contact_uv has {len(contact)} rows for {len(xyxy)} boxes")
            if not np.isfinite(contact).all():
                raise DetectionError("Detections contact_uv must be finite (omit it: None)")
            object.__setattr__(self, "contact_uv", contact)
        object.__setattr__(self, "xyxy", xyxy)
        object.__setattr__(self, "score", score)
        object.__setattr__(self, "class_id", cid)
        object.__setattr__(self, "class_names", tuple(self.class_names))

    @classmethod
    def empty(cls, class_names: Sequence[str] = PERSON_CLASSES) -> Detections:
        return cls(
            np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32), tuple(class_names)
        )

    @classmethod
    def from_names(
        cls,
        xyxy: npt.ArrayLike,
        score: npt.ArrayLike,
        names: Sequence[str],
        class_names: Sequence[str] = PERSON_CLASSES,
    ) -> Detections:
        """Build from per-box class names; an unknown name lists the valid ones."""
        lookup = {n: i for i, n in enumerate(class_names)}
        ids = []
        for n in names:
            if n not in lookup:
                raise InvalidArgumentError("class", n, ", ".join(class_names))
            ids.append(lookup[n])
        return cls(np.asarray(xyxy), np.asarray(score), np.asarray(ids, dtype=np.int32), tuple(class_names))

    def __len__(self) -> int:
        return len(self.score)

    def __getitem__(self, index: npt.ArrayLike | slice) -> Detections:
        idx = index if isinstance(index, slice) else np.asarray(index)
        contact = None if self.contact_uv is None else self.contact_uv[idx]
        return Detections(self.xyxy[idx], self.score[idx], self.class_id[idx], self.class_names, contact)

    @property
    def names(self) -> npt.NDArray[np.str_]:
        """(N,) class name per box."""
        return np.asarray(self.class_names, dtype=object)[self.class_id].astype(str) if len(self) else np.zeros(0, dtype=str)

    @property
    def role(self) -> npt.NDArray[np.str_]:
        """(N,) role per box (``player``/``goalie``/``referee``; ``unknown`` if unmapped)."""
        return np.array([CLASS_ROLE_TEAM.get(n, ("unknown", "none"))[0] for n in self.names], dtype=str)

    @property
    def team(self) -> npt.NDArray[np.str_]:
        """(N,) team per box (``light``/``dark``/``none``)."""
        return np.array([CLASS_ROLE_TEAM.get(n, ("unknown", "none"))[1] for n in self.names], dtype=str)

    @property
    def foot_uv(self) -> npt.NDArray[np.float32]:
        """(N, 2) foot point per box: the detector's :attr:`contact_uv` when it gives one, else
        the bottom-centre of the box (the published skate-contact estimate)."""
        if self.contact_uv is not None:
            return self.contact_uv
        return np.stack([(self.xyxy[:, 0] + self.xyxy[:, 2]) / 2, self.xyxy[:, 3]], axis=1)


@dataclass(frozen=True)
class LandmarkDetections:
    """Rink landmark points detected in one frame.

    Attributes:
        uv: (N, 2) float32 pixel positions.
        score: (N,) float32.
        group: (N,) grouped class name (one of :data:`tasks.rink.LANDMARK_GROUPS`).
        name: (N,) resolved instance name, or "" where the detector gave only the group.
    """

    uv: npt.NDArray[np.float32]
    score: npt.NDArray[np.float32]
    group: npt.NDArray[np.str_]
    name: npt.NDArray[np.str_] = field(default_factory=lambda: np.zeros(0, dtype="<U40"))

    def __post_init__(self) -> None:
        uv = np.asarray(self.uv, dtype=np.float32).reshape(-1, 2)
        score = np.asarray(self.score, dtype=np.float32).reshape(-1)
        group = np.asarray(self.group, dtype=str).reshape(-1)
        name = np.asarray(self.name, dtype=str).reshape(-1)
        if len(name) == 0 and len(uv):
            name = np.full(len(uv), "", dtype="<U40")
        if not (len(uv) == len(score) == len(group) == len(name)):
            raise DetectionError(
                f"LandmarkDetections arrays differ in length: uv {len(uv)}, score {len(score)}, "
                f"group {len(group)}, name {len(name)}"
            )
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "score", score)
        object.__setattr__(self, "group", group)
        object.__setattr__(self, "name", name)

    @classmethod
    def empty(cls) -> LandmarkDetections:
        return cls(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros(0, dtype=str))

    def __len__(self) -> int:
        return len(self.score)

    def __getitem__(self, index: npt.ArrayLike | slice) -> LandmarkDetections:
        idx = index if isinstance(index, slice) else np.asarray(index)
        return LandmarkDetections(self.uv[idx], self.score[idx], self.group[idx], self.name[idx])
