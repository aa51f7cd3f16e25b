"""The observation every model, dataset and node passes around: a top-down colour map and
height map of the workspace grid (see tvf_perception.workspace for the pixel convention)."""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Observation:
    """`color`: (H, W, 3) uint8 RGB; `height_m`: (H, W) float32 metres above the table.

    Pixels that no camera saw, and pixels the background filter removed, hold colour 0
    and height 0, as in the paper.
    """

    color: np.ndarray
    height_m: np.ndarray

    def __post_init__(self):
        if self.color.ndim != 3 or self.color.shape[2] != 3 or self.color.dtype != np.uint8:
            raise ValueError(
                f'color must be (H, W, 3) uint8, got {self.color.shape} {self.color.dtype}')
        if self.height_m.shape != self.color.shape[:2] or self.height_m.dtype != np.float32:
            raise ValueError(
                f'height_m must be {self.color.shape[:2]} float32, got '
                f'{self.height_m.shape} {self.height_m.dtype}')
        if not np.all(np.isfinite(self.height_m)):
            raise ValueError('height_m must be finite everywhere')

    @property
    def shape(self):
        return self.height_m.shape
