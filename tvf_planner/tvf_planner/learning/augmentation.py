"""SE(2) data augmentation: one random rigid transform of the image plane applied to every
image of a training example (current, goal, next) and to its pick and place pixels.

The dynamics are SE(2) equivariant (paper appendix A): turning and shifting the scene and
the action together turns and shifts the outcome. The place rotation stored with an
action is the block's turn relative to the pick (place yaw - pick yaw); both poses turn by
the same angle, so that label is unchanged by the transform and only the pixels move.

Rotation about the image centre ~ N(0, 60 deg), translation ~ N(0, H / 6 px) per axis, as
published; a draw that sends the pick or the place out of the image is rejected and drawn
again. Images are resampled with the nearest pixel, so heightmaps keep the sharp block
edges that fused observations have, and uncovered pixels become empty table.
Angles follow tvf_perception.workspace: +a turns the displayed image counter-clockwise,
as cv2.getRotationMatrix2D(+degrees) does, which is a world yaw of +a.
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

import cv2
import numpy as np

ROTATION_STD_RAD = math.radians(60.0)
TRANSLATION_STD_FRACTION = 1.0 / 6.0
MAX_DRAWS = 100

Pixel = Tuple[int, int]


@dataclass(frozen=True)
class RigidTransform:
    """Turn by `angle_rad` about the image centre, then shift by `shift_px` (rows, cols)."""

    angle_rad: float
    shift_px: Tuple[float, float]
    image_shape: Tuple[int, int]

    def matrix(self) -> np.ndarray:
        """2 x 3 affine map of (col, row) source coordinates to destination ones (cv2's)."""
        rows, cols = self.image_shape
        centre = ((cols - 1) / 2.0, (rows - 1) / 2.0)
        matrix = cv2.getRotationMatrix2D(centre, math.degrees(self.angle_rad), 1.0)
        matrix[0, 2] += self.shift_px[1]
        matrix[1, 2] += self.shift_px[0]
        return matrix

    def apply_to_points(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) fractional (row, col) -> transformed (N, 2) fractional (row, col)."""
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        col_row = pixels[:, ::-1]
        moved = col_row @ self.matrix()[:, :2].T + self.matrix()[:, 2]
        return moved[:, ::-1]

    def apply_to_pixel(self, pixel: Pixel) -> Pixel:
        """The pixel that the centre of `pixel` lands in (may lie outside the image)."""
        row, col = np.rint(self.apply_to_points([pixel])[0]).astype(int)
        return int(row), int(col)

    def apply_to_image(self, image: np.ndarray, fill: Sequence[float]) -> np.ndarray:
        """(C, H, W) float32 with C <= 4 -> the transformed image; `fill` per channel."""
        channels = image.shape[0]
        if image.ndim != 3 or tuple(image.shape[1:]) != tuple(self.image_shape) \
                or not 1 <= channels <= 4 or len(fill) != channels:
            raise ValueError(f'need a (C <= 4, {self.image_shape}) image and C fill values, got '
                             f'{image.shape} and {len(fill)} values')
        rows, cols = self.image_shape
        warped = cv2.warpAffine(np.ascontiguousarray(np.moveaxis(image, 0, -1)),
                                self.matrix(), (cols, rows), flags=cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_CONSTANT,
                                borderValue=tuple(float(v) for v in fill))
        if warped.ndim == 2:
            warped = warped[..., None]
        return np.ascontiguousarray(np.moveaxis(warped, -1, 0))

    @classmethod
    def identity(cls, image_shape: Tuple[int, int]) -> 'RigidTransform':
        return cls(0.0, (0.0, 0.0), tuple(image_shape))


def _inside(pixel: Pixel, image_shape: Tuple[int, int]) -> bool:
    return 0 <= pixel[0] < image_shape[0] and 0 <= pixel[1] < image_shape[1]


def sample_rigid_transform(rng: np.random.Generator, image_shape: Tuple[int, int],
                           keep_inside: Sequence[Pixel],
                           rotation_std_rad: float = ROTATION_STD_RAD,
                           translation_std_px: Optional[float] = None) -> RigidTransform:
    """A random transform that keeps every pixel of `keep_inside` in the image.

    After MAX_DRAWS rejected draws (pixels at the very edge) it returns the identity.
    """
    image_shape = (int(image_shape[0]), int(image_shape[1]))
    for pixel in keep_inside:
        if not _inside(pixel, image_shape):
            raise ValueError(f'pixel {pixel} lies outside the {image_shape} image')
    if translation_std_px is None:
        translation_std_px = TRANSLATION_STD_FRACTION * image_shape[0]
    if rotation_std_rad < 0 or translation_std_px < 0:
        raise ValueError(f'standard deviations must be >= 0, got {rotation_std_rad} rad and '
                         f'{translation_std_px} px')
    for _ in range(MAX_DRAWS):
        transform = RigidTransform(
            angle_rad=float(rng.normal(0.0, rotation_std_rad)),
            shift_px=tuple(float(v) for v in rng.normal(0.0, translation_std_px, size=2)),
            image_shape=image_shape)
        if all(_inside(transform.apply_to_pixel(p), image_shape) for p in keep_inside):
            return transform
    return RigidTransform.identity(image_shape)


def augment(rng: np.random.Generator, images: Sequence[np.ndarray], fill: Sequence[float],
            pixels: Sequence[Pixel], rotation_std_rad: float = ROTATION_STD_RAD,
            translation_std_px: Optional[float] = None
            ) -> Tuple[List[np.ndarray], List[Pixel], RigidTransform]:
    """One random rigid transform applied to all `images` ((C, H, W) each, filled with `fill`
    where uncovered) and all `pixels` (row, col); returns both and the transform."""
    if not images:
        raise ValueError('augment needs at least one image')
    shape = tuple(images[0].shape[1:])
    transform = sample_rigid_transform(rng, shape, pixels, rotation_std_rad,
                                       translation_std_px)
    return ([transform.apply_to_image(image, fill) for image in images],
            [transform.apply_to_pixel(p) for p in pixels], transform)
