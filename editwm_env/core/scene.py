"""Plain-array snapshots of a highway-env scene: what cameras, metrics and plots read.

Rendering and scoring never touch highway-env objects directly; they read these arrays, so they cannot change the
simulation and can be tested on hand-built scenes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.vehicle.objects import Landmark, Obstacle

__all__ = ["Boxes", "road_users", "boxes_from_road", "ego_state_of"]


@dataclass(frozen=True)
class Boxes:
    """Oriented boxes of M road users (not the ego), highway-env world frame. Every field has leading shape (M,).

    ``kind`` is 0 for a vehicle and 1 for a static obstacle (e.g. the end of a merge ramp).
    """

    xy: np.ndarray  # (M, 2) centre [m]
    heading: np.ndarray  # (M,) [rad]
    length: np.ndarray  # (M,) [m]
    width: np.ndarray  # (M,) [m]
    speed: np.ndarray  # (M,) [m/s]
    kind: np.ndarray  # (M,) int

    def __post_init__(self) -> None:
        m = self.xy.shape[0]
        if self.xy.shape != (m, 2):
            raise ValueError(f"Boxes.xy must be (M, 2), got {self.xy.shape}")
        for name in ("heading", "length", "width", "speed", "kind"):
            if getattr(self, name).shape != (m,):
                raise ValueError(f"Boxes.{name} must be ({m},), got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return self.xy.shape[0]

    @staticmethod
    def empty() -> "Boxes":
        z = np.zeros(0)
        return Boxes(np.zeros((0, 2)), z, z, z, z, np.zeros(0, dtype=np.int64))

    def corners(self) -> np.ndarray:
        """(M, 4, 2) corners, counter-clockwise in the world frame's own orientation: rear-left, rear-right,
        front-right, front-left with 'left' = -r side."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        hl, hw = self.length / 2, self.width / 2
        local = np.stack(
            [np.stack([-hl, -hw], -1), np.stack([-hl, hw], -1), np.stack([hl, hw], -1), np.stack([hl, -hw], -1)],
            axis=1,
        )  # (M, 4, 2)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], axis=1)  # (M, 2, 2)
        return np.einsum("mij,mkj->mki", rot, local) + self.xy[:, None, :]


def road_users(road, exclude=None) -> list:
    """Every vehicle and solid obstacle of a highway-env ``Road`` except ``exclude``, in a fixed order."""
    return [v for v in road.vehicles if v is not exclude] + [
        o for o in road.objects if not isinstance(o, Landmark) and o is not exclude
    ]


def boxes_from_road(road, exclude=None) -> Boxes:
    """Snapshot every vehicle and obstacle of a highway-env ``Road`` except ``exclude`` (the ego)."""
    objs = road_users(road, exclude)
    if not objs:
        return Boxes.empty()
    return Boxes(
        xy=np.array([o.position for o in objs], dtype=np.float64),
        heading=np.array([o.heading for o in objs], dtype=np.float64),
        length=np.array([o.LENGTH for o in objs], dtype=np.float64),
        width=np.array([o.WIDTH for o in objs], dtype=np.float64),
        speed=np.array([o.speed for o in objs], dtype=np.float64),
        kind=np.array([1 if isinstance(o, Obstacle) else 0 for o in objs], dtype=np.int64),
    )


def ego_state_of(vehicle) -> np.ndarray:
    """(4,) world state (x, y, heading, speed) of a highway-env vehicle."""
    return np.array([vehicle.position[0], vehicle.position[1], vehicle.heading, vehicle.speed], dtype=np.float64)
