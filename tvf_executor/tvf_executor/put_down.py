"""Where to put a held block down after an abort: the nearest free spot on the table.

`nearest_free_spot` reads the latest fused heightmap (metres above the table, one cell per
workspace pixel): a spot is free when no cell within `footprint_m` / 2 of it (a square, the
block plus a margin) is higher than `max_height_m` (the table, and nothing on it; the
background filter sets the bare table to 0), and it lies `edge_margin_m` inside the
workspace. Cells without data (NaN) count as occupied, and so do the arm and the held
block themselves, which the cameras see; so the spot is never right below the arm.
"""

from typing import Tuple

import numpy as np
from scipy.ndimage import maximum_filter

from tvf_perception.workspace import Workspace


class NoFreeSpot(ValueError):
    """No spot of the heightmap is free; the message says why."""


def nearest_free_spot(heights_m: np.ndarray, workspace: Workspace, from_xy,
                      footprint_m: float = 0.06, max_height_m: float = 0.003,
                      edge_margin_m: float = 0.03) -> Tuple[float, float]:
    """(x, y) of the free spot (module docstring) nearest `from_xy`."""
    heights = np.asarray(heights_m, dtype=np.float64)
    if heights.ndim != 2 or heights.shape[0] == 0 or \
            workspace.rows % heights.shape[0] or workspace.cols % heights.shape[1] or \
            workspace.rows // heights.shape[0] != workspace.cols // heights.shape[1]:
        raise NoFreeSpot(f'heightmap of shape {heights.shape} does not fit the workspace grid '
                         f'{workspace.shape}')
    grid = workspace.scaled(workspace.rows // heights.shape[0])
    occupied = ~(heights <= max_height_m)  # NaN: occupied
    half = int(np.ceil(0.5 * footprint_m / grid.pixel_size_m))
    blocked = maximum_filter(occupied, size=2 * half + 1, mode='constant', cval=True)
    rows, cols = np.nonzero(~blocked)
    if rows.size == 0:
        raise NoFreeSpot(f'no {footprint_m * 100:.0f} cm square of the table is free')
    xs, ys = grid.pixel_to_world(rows, cols)
    inside = grid.contains(xs, ys, margin_m=edge_margin_m)
    if not np.any(inside):
        raise NoFreeSpot('no free spot lies inside the workspace margins')
    xs, ys = xs[inside], ys[inside]
    nearest = int(np.argmin(np.hypot(xs - from_xy[0], ys - from_xy[1])))
    return float(xs[nearest]), float(ys[nearest])
