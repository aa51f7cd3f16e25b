"""Horizontal registration of the cameras against each other on the objects they all see.

The table plane (tvf_perception.table_plane) gives each camera's tilt and height against
its calibration, but not a horizontal shift: a camera calibrated 1 cm off sideways still
sees a level table at z = 0, and puts every block 1 cm away from where the other cameras
put it. Where only that camera sees a cell beside a block, the fusion cannot outvote it, so
the block grows a rim. The tops of the objects, seen by every overhead camera, show the
shift.

Per camera, its re-levelled points higher than `object_height_m` are binned at `grid_m`
into a map of their mean height (0 where there is none), smoothed by a Gaussian of
`smoothing_m` so that a depth camera's sparse, noisy points make a continuous surface. For
each pair of cameras (a, b) the shift that best puts a's map onto b's is the peak of their
cross-correlation (by FFT) within `max_shift_m`, refined to a fraction of a cell by a
parabola through the peak and its neighbours; the peak over the smaller map's own energy
says how much of it the other map holds there (below `min_correlation`: too few or too
different objects, no shift). Blocks stand at least a block's width apart, more than the
search reaches, so a block cannot be matched to its neighbour. The pairwise shifts say
how the cameras disagree, not which one is off; the cameras that agree with each other
(pairwise within `agree_m`) form the reference, the largest such group, and every other
camera's correction is the mean of its shifts onto the reference's cameras that it
correlates with. With no group of two or more that agree
(two cameras that disagree, or three that all do), nothing can be said about which camera
is off and no correction is given.

A turn about the vertical is not estimated: a degree moves a cluster of blocks 10 cm across
by less than a millimetre at its edge, which the objects of a scene rarely show.
"""

from dataclasses import dataclass
from itertools import combinations
import math
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from tvf_perception.validation import require_positive_float, require_positive_int
from tvf_perception.workspace import Workspace


@dataclass(frozen=True)
class RegistrationConfig:
    """object_height_m: points above the table by more than this are on objects (half a
    block). grid_m: cell of the height maps; smoothing_m: the Gaussian's sigma; a cell more
    than top_drop_m below the highest cell within top_window_m is left out (a side face, a
    flying pixel).
    max_shift_m: the largest shift looked for. min_object_cells: a camera with fewer cells
    of object points is not registered. min_correlation: a pair whose peak holds less of
    the smaller map's energy gives no shift. agree_m: two cameras agree when their shift
    is at most this."""

    object_height_m: float = 0.02
    grid_m: float = 0.002
    smoothing_m: float = 0.003
    top_window_m: float = 0.004
    top_drop_m: float = 0.008
    max_shift_m: float = 0.025
    min_object_cells: int = 150
    min_correlation: float = 0.6
    agree_m: float = 0.004

    def __post_init__(self):
        for name in ('object_height_m', 'grid_m', 'smoothing_m', 'top_window_m', 'top_drop_m',
                     'max_shift_m', 'min_correlation', 'agree_m'):
            require_positive_float(f'RegistrationConfig.{name}', getattr(self, name))
        require_positive_int('RegistrationConfig.min_object_cells', self.min_object_cells)


def shift_matrix(shift_m: Tuple[float, float]) -> np.ndarray:
    """The 4 x 4 base-frame transform that moves points by `shift_m` (x, y)."""
    transform = np.eye(4)
    transform[:2, 3] = shift_m
    return transform


@dataclass(frozen=True)
class CameraRegistration:
    """One camera's result. `correction_m`: the (x, y) shift that moves its points onto the
    reference cameras ((0, 0) for a camera of the reference; None when none can be given,
    `message` says why). `shifts_m`: its pairwise shifts onto each camera it could be
    compared with; `object_cells`: its cells of object points."""

    camera: str
    correction_m: Optional[Tuple[float, float]]
    in_reference: bool
    object_cells: int
    shifts_m: Dict[str, Tuple[float, float]]
    message: str

    @property
    def correction_norm_m(self) -> Optional[float]:
        return None if self.correction_m is None else float(math.hypot(*self.correction_m))


def _height_map(points: np.ndarray, workspace: Workspace, config: RegistrationConfig
                ) -> Tuple[np.ndarray, int]:
    """(rows, cols) the smoothed mean height of the object points over the workspace and a
    margin of max_shift_m, and how many cells hold object points."""
    margin = config.max_shift_m
    rows = int(math.ceil((workspace.x_max - workspace.x_min + 2 * margin) / config.grid_m))
    cols = int(math.ceil((workspace.y_max - workspace.y_min + 2 * margin) / config.grid_m))
    above = points[:, points[2] > workspace.z_min + config.object_height_m]
    row = np.floor((above[0] - workspace.x_min + margin) / config.grid_m).astype(np.int64)
    col = np.floor((above[1] - workspace.y_min + margin) / config.grid_m).astype(np.int64)
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    cell = row[inside] * cols + col[inside]
    count = np.bincount(cell, minlength=rows * cols)
    total = np.bincount(cell, weights=above[2, inside] - workspace.z_min,
                        minlength=rows * cols)
    heights = np.where(count > 0, total / np.maximum(count, 1), 0.0).reshape(rows, cols)
    # Tops only: a cell lower than the highest cell within top_window_m by more than
    # top_drop_m is a side face or a flying pixel beside a top, which each camera sees on
    # its own side of a block (and which would pull the maps apart).
    reach = int(round(config.top_window_m / config.grid_m))
    padded = np.pad(heights, reach)
    local_top = np.zeros_like(heights)
    for d_row in range(2 * reach + 1):
        for d_col in range(2 * reach + 1):
            np.maximum(local_top, padded[d_row:d_row + rows, d_col:d_col + cols],
                       out=local_top)
    heights = np.where(heights >= local_top - config.top_drop_m, heights, 0.0)
    occupied = heights > 0
    # Smoothed as the mean height over the cells that hold points, so that the holes
    # between a camera's sparse points do not pull the surface down.
    weight = _smooth(occupied.astype(np.float64), config)
    smoothed = _smooth(heights, config)
    surface = np.where(weight > 0.05, smoothed / np.maximum(weight, 1e-9), 0.0)
    return surface, int(np.count_nonzero(occupied))


def _smooth(image: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    sigma = config.smoothing_m / config.grid_m
    freq_rows = np.fft.fftfreq(image.shape[0])[:, None]
    freq_cols = np.fft.rfftfreq(image.shape[1])[None, :]
    gaussian = np.exp(-2.0 * (math.pi * sigma) ** 2 * (freq_rows ** 2 + freq_cols ** 2))
    return np.fft.irfft2(np.fft.rfft2(image) * gaussian, s=image.shape)


def _parabola_peak(before: float, at: float, after: float) -> float:
    """Offset (-0.5..0.5) of the top of the parabola through three values at -1, 0, 1."""
    curvature = before - 2.0 * at + after
    if curvature >= 0:
        return 0.0
    return float(np.clip(0.5 * (before - after) / curvature, -0.5, 0.5))


def pair_shift(source: np.ndarray, target: np.ndarray, config: RegistrationConfig
               ) -> Tuple[Optional[Tuple[float, float]], float]:
    """The (x, y) shift (m) that puts the source map onto the target map and their
    normalised correlation there; None as the shift when it is below min_correlation."""
    spectrum = np.conj(np.fft.rfft2(source)) * np.fft.rfft2(target)
    correlation = np.fft.irfft2(spectrum, s=source.shape)  # [d] = sum source(p) target(p+d)
    reach = int(math.floor(config.max_shift_m / config.grid_m))
    window = np.roll(np.roll(correlation, reach, axis=0), reach, axis=1)[
        :2 * reach + 1, :2 * reach + 1]  # [reach + d] for d in -reach..reach
    peak_row, peak_col = np.unravel_index(int(np.argmax(window)), window.shape)
    # Against the smaller map's own energy: a camera that sees only some of the objects
    # (the others hidden or out of its view) still matches them all at the peak.
    norm = min(float(np.sum(source ** 2)), float(np.sum(target ** 2)))
    score = float(window[peak_row, peak_col]) / norm if norm > 0 else 0.0
    if score < config.min_correlation:
        return None, score
    offsets = []
    for axis, peak in ((0, peak_row), (1, peak_col)):
        if 0 < peak < 2 * reach:
            line = window[:, peak_col] if axis == 0 else window[peak_row]
            sub = _parabola_peak(line[peak - 1], line[peak], line[peak + 1])
        else:
            sub = 0.0  # at the edge of the search: no finer place
        offsets.append((peak - reach + sub) * config.grid_m)
    return (float(offsets[0]), float(offsets[1])), score


def _agree(shift: Tuple[float, float], config: RegistrationConfig) -> bool:
    return math.hypot(*shift) <= config.agree_m


def _reference(names: Sequence[str], shifts: Dict[Tuple[str, str], Tuple[float, float]],
               config: RegistrationConfig) -> Tuple[str, ...]:
    """The largest group of two or more cameras that pairwise agree; () when there is none
    or two such groups are as large."""
    for size in range(len(names), 1, -1):
        groups = [group for group in combinations(names, size)
                  if all(pair in shifts and _agree(shifts[pair], config)
                         for pair in combinations(group, 2))]
        if len(groups) == 1:
            return groups[0]
        if len(groups) > 1:
            return ()
    return ()


def _describe(shifts: Dict[str, Tuple[float, float]]) -> str:
    return ', '.join(f'{name} ({x * 1e3:+.1f}, {y * 1e3:+.1f}) mm'
                     for name, (x, y) in shifts.items()) or 'no pair correlates'


def register_cameras(points: Dict[str, np.ndarray], workspace: Workspace,
                     config: RegistrationConfig = RegistrationConfig()
                     ) -> List[CameraRegistration]:
    """Each camera's correction onto the cameras that agree (module docstring). `points`:
    camera name -> its re-levelled (3, N) base-frame points, in the order to report."""
    maps = {name: _height_map(np.asarray(p, dtype=np.float64), workspace, config)
            for name, p in points.items()}
    usable = [name for name, (_, cells) in maps.items() if cells >= config.min_object_cells]
    shifts: Dict[Tuple[str, str], Tuple[float, float]] = {}
    for first, second in combinations(usable, 2):
        shift, _ = pair_shift(maps[first][0], maps[second][0], config)
        if shift is not None:
            shifts[(first, second)] = shift
            shifts[(second, first)] = (-shift[0], -shift[1])
    reference = _reference(usable, shifts, config)
    results = []
    for name, (_, cells) in maps.items():
        own = {other: shifts[(name, other)] for other in usable if (name, other) in shifts}
        if name not in usable:
            correction, message = None, (
                f'{cells} cells of objects, fewer than {config.min_object_cells}: put blocks '
                f'where every camera sees them')
        elif not reference:
            correction, message = None, (
                f'no two cameras agree ({_describe(own)}): cannot tell which one is off')
        elif name in reference:
            correction = (0.0, 0.0)
            message = f'agrees with {", ".join(r for r in reference if r != name)}'
        elif not any(other in own for other in reference):
            correction, message = None, (
                f'its objects do not correlate with {", ".join(reference)}\'s')
        else:
            seen_by = [other for other in reference if other in own]
            mean = np.mean([own[other] for other in seen_by], axis=0)
            correction = (float(mean[0]), float(mean[1]))
            message = (f'off {", ".join(seen_by)} by ({-correction[0] * 1e3:+.1f}, '
                       f'{-correction[1] * 1e3:+.1f}) mm')
        results.append(CameraRegistration(name, correction, name in reference, cells, own,
                                          f'camera {name!r}: {message}'))
    return results
