"""Horizontal registration of the cameras against each other on the objects they all see.

The table plane (tvf_perception.table_plane) gives each camera's tilt and height against
its calibration, but not a horizontal shift or a turn about the vertical: a camera
calibrated 1 cm off sideways still sees a level table at z = 0, and puts every block 1 cm
away from where the other cameras put it. Where only that camera sees a cell beside a
block, the fusion cannot outvote it, so the block grows a rim. The tops of the objects,
seen by every overhead camera, show the shift.

Per camera, its re-levelled points higher than `object_height_m` are binned into a top map
at `grid_m` (the highest point per cell). For each pair of cameras (a, b), the planar motion
that best puts a's object tops onto b's is searched over shifts within `max_shift_m` and
turns within `max_yaw_deg` about the workspace centre, coarse then fine: the score is the
number of a's object cells that land on a cell of b's top map within `height_tolerance_m`
of their own height. The pairwise motions say how the cameras disagree, not which one is
off; the cameras that agree with each other (pairwise within `agree_shift_m` and
`agree_yaw_deg`) form the reference, the largest such group, and every other camera's
correction is the mean of its motions onto the reference's cameras. With no group of two
or more that agree (two cameras that disagree, or three that all do), nothing can be said
about which camera is off and no correction is given.

A correction is the 4 x 4 base-frame motion (a turn about the vertical through `pivot`,
then a shift) that moves a camera's points onto the reference: applied to the camera's
pose after its re-levelling, it is the refined calibration.
"""

from dataclasses import dataclass
from itertools import combinations
import math
import numbers
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from tvf_perception.workspace import Workspace


@dataclass(frozen=True)
class RegistrationConfig:
    """object_height_m: points above the table by more than this are on objects (half a
    block). grid_m: cell size of the top maps. height_tolerance_m: a cell lands on the
    other camera's top when their heights differ by at most this. max_shift_m, max_yaw_deg:
    the search range (max_yaw_deg 0, the default: shifts only; a turn of a degree moves
    a cluster of blocks 10 cm across by less than a cell, so the objects of a scene rarely
    show it); shift_step_m, yaw_step_deg: its coarse steps (the fine search goes to an
    eighth of them). min_object_cells: fewer object cells than this in a camera and it is
    not registered; max_source_cells: at most this many of a camera's object cells (evenly
    spread) are moved in the search. agree_shift_m, agree_yaw_deg: two cameras agree when
    their motion is within both."""

    object_height_m: float = 0.02
    grid_m: float = 0.002
    height_tolerance_m: float = 0.008
    max_shift_m: float = 0.025
    shift_step_m: float = 0.004
    max_yaw_deg: float = 0.0
    yaw_step_deg: float = 0.5
    min_object_cells: int = 200
    max_source_cells: int = 1500
    agree_shift_m: float = 0.003
    agree_yaw_deg: float = 0.3

    def __post_init__(self):
        for name in ('object_height_m', 'grid_m', 'height_tolerance_m', 'max_shift_m',
                     'shift_step_m', 'max_yaw_deg', 'yaw_step_deg', 'agree_shift_m',
                     'agree_yaw_deg'):
            value = getattr(self, name)
            zero_allowed = name == 'max_yaw_deg'
            if isinstance(value, bool) or not isinstance(value, numbers.Real) \
                    or not math.isfinite(value) or value < 0 or (value == 0 and not zero_allowed):
                raise ValueError(f'RegistrationConfig.{name} must be a number '
                                 f'{">= 0" if zero_allowed else "> 0"}, got {value!r}')
            object.__setattr__(self, name, float(value))
        for name in ('min_object_cells', 'max_source_cells'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f'RegistrationConfig.{name} must be an integer >= 1, got '
                                 f'{value!r}')


@dataclass(frozen=True)
class PlanarMotion:
    """A turn by `yaw_deg` about the vertical through `pivot` (x, y), then a shift by
    `shift_m` (x, y), in the base frame."""

    shift_m: Tuple[float, float]
    yaw_deg: float
    pivot: Tuple[float, float]

    @property
    def shift_norm_m(self) -> float:
        return float(math.hypot(*self.shift_m))

    def matrix(self) -> np.ndarray:
        """The 4 x 4 base-frame transform."""
        yaw = math.radians(self.yaw_deg)
        rotation = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        pivot = np.asarray(self.pivot, dtype=np.float64)
        transform = np.eye(4)
        transform[:2, :2] = rotation
        transform[:2, 3] = pivot - rotation @ pivot + np.asarray(self.shift_m)
        return transform

    def inverse(self) -> 'PlanarMotion':
        """The motion back: p = R^T (p' - pivot) + pivot - R^T shift."""
        yaw = math.radians(self.yaw_deg)
        back = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
        shift = -(back @ np.asarray(self.shift_m, dtype=np.float64))
        return PlanarMotion((float(shift[0]), float(shift[1])), -self.yaw_deg, self.pivot)

    def about(self, pivot: Tuple[float, float]) -> 'PlanarMotion':
        """The same motion written as a turn about another pivot c': the shift becomes
        s + R (c' - c) - (c' - c)."""
        matrix = self.matrix()
        moved = np.asarray(pivot, dtype=np.float64) - np.asarray(self.pivot)
        shift = np.asarray(self.shift_m) + matrix[:2, :2] @ moved - moved
        return PlanarMotion((float(shift[0]), float(shift[1])), self.yaw_deg,
                            (float(pivot[0]), float(pivot[1])))

    def apply_xy(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) points moved."""
        matrix = self.matrix()
        return xy @ matrix[:2, :2].T + matrix[:2, 3]


@dataclass(frozen=True)
class CameraRegistration:
    """One camera's result: `correction` (None when none can be given, `message` says why)
    moves its points onto the reference cameras; `motions` holds its pairwise motions onto
    each other camera it was registered with, `object_cells` its object cells."""

    camera: str
    correction: Optional[PlanarMotion]
    in_reference: bool
    object_cells: int
    motions: Dict[str, PlanarMotion]
    message: str


@dataclass(frozen=True)
class _TopMap:
    heights: np.ndarray  # (rows, cols) the highest object point per cell, NaN elsewhere
    origin: Tuple[float, float]  # base-frame (x, y) of cell (0, 0)'s corner
    cells_xy: np.ndarray  # (K, 2) centres of the cells with object points
    cells_z: np.ndarray  # (K,) their heights


def _top_map(points: np.ndarray, workspace: Workspace, config: RegistrationConfig) -> _TopMap:
    margin = config.max_shift_m
    origin = (workspace.x_min - margin, workspace.y_min - margin)
    rows = int(math.ceil((workspace.x_max - workspace.x_min + 2 * margin) / config.grid_m))
    cols = int(math.ceil((workspace.y_max - workspace.y_min + 2 * margin) / config.grid_m))
    heights = np.full(rows * cols, -np.inf)
    above = points[:, points[2] > workspace.z_min + config.object_height_m]
    row = np.floor((above[0] - origin[0]) / config.grid_m).astype(np.int64)
    col = np.floor((above[1] - origin[1]) / config.grid_m).astype(np.int64)
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    np.maximum.at(heights, row[inside] * cols + col[inside], above[2, inside])
    heights = np.where(np.isfinite(heights), heights, np.nan).reshape(rows, cols)
    occupied_row, occupied_col = np.nonzero(~np.isnan(heights))
    cells_xy = np.stack([origin[0] + (occupied_row + 0.5) * config.grid_m,
                         origin[1] + (occupied_col + 0.5) * config.grid_m], axis=1)
    return _TopMap(heights, origin, cells_xy, heights[occupied_row, occupied_col])


def _scores(moved_xy: np.ndarray, z: np.ndarray, target: _TopMap,
            config: RegistrationConfig) -> np.ndarray:
    """(S,) the number of the points of each of S candidate placements (S, N, 2) that land
    on the target's top within the height tolerance."""
    rows, cols = target.heights.shape
    row = np.floor((moved_xy[..., 0] - target.origin[0]) / config.grid_m).astype(np.int64)
    col = np.floor((moved_xy[..., 1] - target.origin[1]) / config.grid_m).astype(np.int64)
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    found = target.heights[np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)]
    with np.errstate(invalid='ignore'):
        hit = inside & (np.abs(found - z) <= config.height_tolerance_m)
    return hit.sum(axis=-1)


def _search(source: _TopMap, target: _TopMap, pivot: Tuple[float, float],
            config: RegistrationConfig) -> Tuple[PlanarMotion, int]:
    """The planar motion of the best score onto the target, coarse then fine. A score is
    flat over motions that move the cells by less than a cell, so each stage takes the
    middle of the best motions (the mean shift of the best-scoring shifts at the middle of
    the best-scoring turns), not the first one found."""
    xy, z = source.cells_xy, source.cells_z
    if len(z) > config.max_source_cells:
        keep = np.linspace(0, len(z) - 1, config.max_source_cells).astype(np.int64)
        xy, z = xy[keep], z[keep]
    # Turns about the objects' centroid leave their mean place alone, so that a turn the
    # objects cannot show (a small cluster) scores flat and its middle is no turn.
    pivot, report_pivot = tuple(float(v) for v in xy.mean(axis=0)), pivot
    centre_shift, centre_yaw, best_score = np.zeros(2), 0.0, 0
    for scale, shift_reach, yaw_reach in (
            (1.0, config.max_shift_m, config.max_yaw_deg),
            (0.125, config.shift_step_m, config.yaw_step_deg if config.max_yaw_deg else 0)):
        shift_step, yaw_step = config.shift_step_m * scale, config.yaw_step_deg * scale
        offsets = np.arange(-shift_reach, shift_reach + 0.5 * shift_step, shift_step)
        shifts = np.stack(np.meshgrid(offsets, offsets, indexing='ij'), -1).reshape(-1, 2) \
            + centre_shift  # (S, 2)
        yaws = np.arange(-yaw_reach, yaw_reach + 0.5 * yaw_step, yaw_step) + centre_yaw \
            if yaw_reach > 0 else np.zeros(1)
        per_yaw = []  # (score, mean shift of the shifts with that score)
        for yaw in yaws:
            turned = PlanarMotion((0.0, 0.0), float(yaw), pivot).apply_xy(xy)  # (N, 2)
            scores = _scores(turned[None] + shifts[:, None], z, target, config)
            top = scores.max()
            per_yaw.append((int(top), shifts[scores == top].mean(axis=0)))
        best_score = max(score for score, _ in per_yaw)
        tied = [index for index, (score, _) in enumerate(per_yaw) if score == best_score]
        middle = tied[len(tied) // 2]
        centre_yaw, centre_shift = float(yaws[middle]), per_yaw[middle][1]
    found = PlanarMotion((float(centre_shift[0]), float(centre_shift[1])), centre_yaw, pivot)
    return found.about(report_pivot), best_score


def _agree(motion: PlanarMotion, config: RegistrationConfig) -> bool:
    return motion.shift_norm_m <= config.agree_shift_m and \
        abs(motion.yaw_deg) <= config.agree_yaw_deg


def _reference(names: Sequence[str], motions: Dict[Tuple[str, str], PlanarMotion],
               config: RegistrationConfig) -> Tuple[str, ...]:
    """The largest group of two or more cameras that pairwise agree (ties: the smallest
    total disagreement); () when there is none or two groups tie."""
    for size in range(len(names), 1, -1):
        groups = [group for group in combinations(names, size)
                  if all(_agree(motions[pair], config) for pair in combinations(group, 2))]
        if len(groups) == 1:
            return groups[0]
        if len(groups) > 1:
            return ()
    return ()


def _mean_motion(motions: Sequence[PlanarMotion], pivot) -> PlanarMotion:
    shifts = np.mean([m.shift_m for m in motions], axis=0)
    return PlanarMotion((float(shifts[0]), float(shifts[1])),
                        float(np.mean([m.yaw_deg for m in motions])), pivot)


def register_cameras(points: Dict[str, np.ndarray], workspace: Workspace,
                     config: RegistrationConfig = RegistrationConfig()
                     ) -> List[CameraRegistration]:
    """Each camera's correction onto the cameras that agree (module docstring). `points`:
    camera name -> its re-levelled (3, N) base-frame points, in the order to report."""
    pivot = (0.5 * (workspace.x_min + workspace.x_max),
             0.5 * (workspace.y_min + workspace.y_max))
    tops = {name: _top_map(np.asarray(p, dtype=np.float64), workspace, config)
            for name, p in points.items()}
    usable = [name for name, top in tops.items() if len(top.cells_z) >= config.min_object_cells]
    motions: Dict[Tuple[str, str], PlanarMotion] = {}
    for first, second in combinations(usable, 2):
        motion, _ = _search(tops[first], tops[second], pivot, config)
        motions[(first, second)] = motion
        motions[(second, first)] = motion.inverse()
    reference = _reference(usable, motions, config)
    results = []
    for name, top in tops.items():
        own = {other: motions[(name, other)] for other in usable
               if (name, other) in motions}
        cells = len(top.cells_z)
        if name not in usable:
            results.append(CameraRegistration(
                name, None, False, cells, own, f'camera {name!r}: {cells} object cells, fewer '
                f'than {config.min_object_cells}: put blocks where every camera sees them'))
        elif not reference:
            results.append(CameraRegistration(
                name, None, False, cells, own, f'camera {name!r}: no two cameras agree '
                f'horizontally ({_describe(own)}): cannot tell which one is off'))
        elif name in reference:
            results.append(CameraRegistration(
                name, PlanarMotion((0.0, 0.0), 0.0, pivot), True, cells, own,
                f'camera {name!r}: agrees with {", ".join(r for r in reference if r != name)}'))
        else:
            correction = _mean_motion([own[other] for other in reference], pivot)
            results.append(CameraRegistration(
                name, correction, False, cells, own, f'camera {name!r}: off the others by '
                f'{_describe({"them": correction})}'))
    return results


def _describe(motions: Dict[str, PlanarMotion]) -> str:
    return ', '.join(f'{name}: shift ({m.shift_m[0] * 1e3:+.1f}, {m.shift_m[1] * 1e3:+.1f}) mm, '
                     f'yaw {m.yaw_deg:+.2f} deg' for name, m in motions.items())
