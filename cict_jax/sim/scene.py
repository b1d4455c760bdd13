"""What the sensors see: a static bird's-eye ground texture plus a list of boxes.

The world (town, traffic, pedestrians) produces a :class:`Scene` for each instant; the camera
renderer and the LiDAR ray caster consume it together with the ego pose. Keeping this the only
interface between simulation and sensors lets either side change independently.

World frame: x east, y north, z up, metres; yaw is counter-clockwise from +x, radians.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Box kinds, for colours, LiDAR intensities and labels.
KIND_BUILDING = 0
KIND_CAR = 1
KIND_PARKED_CAR = 2
KIND_PEDESTRIAN = 3


@dataclasses.dataclass(frozen=True)
class GroundTexture:
    """A bird's-eye RGB image of the ground of the whole town.

    Pixel (row r, col c) has its centre at world (x0 + c * resolution, y0 + r * resolution):
    columns grow with x, rows grow with y (so the image is north-down when shown as is).

    Attributes:
      image: (H, W, 3) uint8 RGB (asphalt, lane markings, kerbs, sidewalks, grass).
      origin: (x0, y0) world metres of the centre of pixel (0, 0).
      resolution: metres per pixel.
    """

    image: np.ndarray
    origin: tuple[float, float]
    resolution: float


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything above the ground at one instant.

    Attributes:
      ground: the static ground texture.
      boxes: (N, 7) float64 world frame: centre x, centre y, bottom z, yaw, length, width,
        height (metres, radians); length is along the yaw direction.
      colors: (N, 3) uint8 RGB base colour of each box.
      kinds: (N,) int32, one of the ``KIND_*`` constants.
    """

    ground: GroundTexture
    boxes: np.ndarray
    colors: np.ndarray
    kinds: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.boxes)
        if self.boxes.shape != (n, 7):
            raise ValueError(f"Scene.boxes: expected shape (N, 7), got {self.boxes.shape}")
        if self.colors.shape != (n, 3) or self.kinds.shape != (n,):
            raise ValueError(
                f"Scene: colors (N, 3) and kinds (N,) must match boxes (N={n}); got "
                f"{self.colors.shape} and {self.kinds.shape}"
            )
