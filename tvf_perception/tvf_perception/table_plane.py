"""The table plane as one camera sees it, and the correction that re-levels the camera to it.

The table top is z = 0 of the base frame (the workspace floor). A camera whose calibration
is exact sees its table points on that plane; a camera tilted by a degree sees them on a
plane tilted by a degree, a camera mounted a centimetre low sees them a centimetre high.
`fit_table_plane` fits z = a x + b y + c to a camera's points near the floor, robustly (the
stand, the blocks and their sides are outliers), and `TablePlane.leveling_transform` is the
rigid motion that takes the camera's points back onto z = 0: a rotation about the optical
centre that turns the fitted normal to vertical, then a vertical shift. This is what both
the fusion (per frame, tvf_perception.fusion) and the calibration self-check
(tvf_perception.calibration_check) use, so they cannot disagree.

A plane leaves three of the six degrees of freedom of a camera's pose unobserved (the
horizontal shift and the turn about the vertical); the fusion's agreement between cameras
deals with those.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

from tvf_perception.validation import (require_number, require_positive_float,
                                       require_positive_int)


@dataclass(frozen=True)
class TablePlaneConfig:
    """How a camera's table plane is found.

    search_band_m: points within this of z = 0 start the fit (it must exceed the largest
    calibration error to be absorbed). inlier_bands_m: the fit is repeated keeping points
    within each band of the previous plane in turn (the last one also at least
    `noise_factor` robust standard deviations of the residuals, so that noise is not cut).
    sample_points: at most this many points are fitted (evenly strided over the image).
    A plane is a table only if at least `min_points` points and `min_inlier_fraction` of the
    points in the search band are inliers, its tilt is at most `max_tilt_deg` and its height
    at the workspace centre at most `max_offset_m`.
    """

    search_band_m: float = 0.04
    inlier_bands_m: tuple = (0.015, 0.006, 0.003)
    noise_factor: float = 3.0
    sample_points: int = 8000
    min_points: int = 200
    min_inlier_fraction: float = 0.3
    max_tilt_deg: float = 6.0
    max_offset_m: float = 0.04

    def __post_init__(self):
        for name in ('search_band_m', 'noise_factor', 'max_tilt_deg', 'max_offset_m'):
            object.__setattr__(self, name, require_positive_float(
                f'TablePlaneConfig.{name}', getattr(self, name)))
        bands = tuple(float(band) for band in self.inlier_bands_m)
        if not bands or any(not math.isfinite(band) or band <= 0 for band in bands):
            raise ValueError(f'TablePlaneConfig.inlier_bands_m must be numbers > 0, got '
                             f'{self.inlier_bands_m!r}')
        object.__setattr__(self, 'inlier_bands_m', bands)
        for name in ('sample_points', 'min_points'):
            require_positive_int(f'TablePlaneConfig.{name}', getattr(self, name), minimum=3)
        require_number('TablePlaneConfig.min_inlier_fraction', self.min_inlier_fraction,
                       low=0.0, high=1.0, low_open=True)


@dataclass(frozen=True)
class TablePlane:
    """z = slope_x * (x - centre_x) + slope_y * (y - centre_y) + offset_m, in the base frame
    as the camera's calibration places its points; `residual_m` is the RMS distance of the
    inliers from it and `inliers` their number."""

    slope_x: float
    slope_y: float
    offset_m: float
    centre_xy: tuple
    residual_m: float
    inliers: int

    @property
    def normal(self) -> np.ndarray:
        normal = np.array([-self.slope_x, -self.slope_y, 1.0])
        return normal / np.linalg.norm(normal)

    @property
    def tilt_deg(self) -> float:
        """Angle between the fitted table and the horizontal."""
        return math.degrees(math.acos(min(1.0, float(self.normal[2]))))

    def height_at(self, x, y):
        return self.slope_x * (np.asarray(x) - self.centre_xy[0]) \
            + self.slope_y * (np.asarray(y) - self.centre_xy[1]) + self.offset_m

    def leveling_rotation(self) -> np.ndarray:
        """The smallest rotation that turns this plane's normal to vertical."""
        normal = self.normal
        up = np.array([0.0, 0.0, 1.0])
        axis = np.cross(normal, up)
        sine, cosine = float(np.linalg.norm(axis)), float(normal @ up)
        rotation = np.eye(3)
        if sine > 1e-12:
            k = axis / sine
            skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
            rotation = np.eye(3) + sine * skew + (1.0 - cosine) * skew @ skew
        return rotation

    def height_after_leveling(self, optical_centre) -> float:
        """Height of the plane once the camera is turned about its optical centre so that
        the plane is level: the part of the error that a vertical shift explains."""
        origin = np.asarray(optical_centre, dtype=np.float64)
        centre = np.array([self.centre_xy[0], self.centre_xy[1], self.offset_m])
        return float((self.leveling_rotation() @ (centre - origin) + origin)[2])

    def leveling_transform(self, optical_centre) -> np.ndarray:
        """4 x 4 base-frame motion that puts this plane on z = 0: rotate about the optical
        centre so the normal is vertical, then shift the plane down to z = 0."""
        rotation = self.leveling_rotation()
        origin = np.asarray(optical_centre, dtype=np.float64)
        transform = np.eye(4)
        transform[:3, :3] = rotation
        transform[:3, 3] = origin - rotation @ origin \
            - np.array([0.0, 0.0, self.height_after_leveling(origin)])
        return transform


def _fit(x, y, z, centre):
    """Least-squares (slope_x, slope_y, offset) by the 3 x 3 normal equations (the points
    are centred on the workspace, so they are well conditioned)."""
    dx, dy = x - centre[0], y - centre[1]
    normal = np.array([[dx @ dx, dx @ dy, dx.sum()], [dx @ dy, dy @ dy, dy.sum()],
                       [dx.sum(), dy.sum(), float(len(x))]])
    if np.linalg.cond(normal) > 1e12:
        return None  # the points lie on a line: no plane
    return np.linalg.solve(normal, np.array([dx @ z, dy @ z, z.sum()]))


def fit_table_plane(points: np.ndarray, centre_xy, config: TablePlaneConfig = TablePlaneConfig()
                    ) -> Optional[TablePlane]:
    """The table plane in (3, N) base-frame points of one camera, or None if they hold no
    plane that passes for the table (see TablePlaneConfig)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[0] != 3:
        raise ValueError(f'fit_table_plane needs (3, N) points, got {points.shape}')
    finite = np.all(np.isfinite(points), axis=0)
    points = points[:, finite]
    if points.shape[1] > config.sample_points:
        points = points[:, ::-(-points.shape[1] // config.sample_points)]
    x, y, z = points
    candidates = np.abs(z) <= config.search_band_m
    if np.count_nonzero(candidates) < config.min_points:
        return None
    x, y, z = x[candidates], y[candidates], z[candidates]
    # Most candidate points are table: start from a level plane at their median height.
    solution = np.array([0.0, 0.0, float(np.median(z))])
    inliers = np.ones(len(z), dtype=bool)
    for band in config.inlier_bands_m:
        residual = z - (solution[0] * (x - centre_xy[0]) + solution[1] * (y - centre_xy[1])
                        + solution[2])
        spread = 1.4826 * float(np.median(np.abs(residual[inliers]))) if inliers.any() else 0.0
        inliers = np.abs(residual) <= max(band, config.noise_factor * spread)
        if np.count_nonzero(inliers) < config.min_points:
            return None
        solution = _fit(x[inliers], y[inliers], z[inliers], centre_xy)
        if solution is None:
            return None
    residual = z[inliers] - (solution[0] * (x[inliers] - centre_xy[0])
                             + solution[1] * (y[inliers] - centre_xy[1]) + solution[2])
    count = int(np.count_nonzero(inliers))
    plane = TablePlane(slope_x=float(solution[0]), slope_y=float(solution[1]),
                       offset_m=float(solution[2]),
                       centre_xy=(float(centre_xy[0]), float(centre_xy[1])),
                       residual_m=float(np.sqrt(np.mean(np.square(residual)))), inliers=count)
    if count < config.min_inlier_fraction * len(z) or plane.tilt_deg > config.max_tilt_deg \
            or abs(plane.offset_m) > config.max_offset_m:
        return None
    return plane
