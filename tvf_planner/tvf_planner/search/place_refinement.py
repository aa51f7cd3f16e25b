"""Pick and place at the centres of the block tops the policy chose, to a fraction of a pixel.

GCTN and the search choose pixels: at 6.25 mm a pixel centre lies up to 4.4 mm from where
it stands for, against the task's 1 cm tolerance, and the pick pixel is often a few
millimetres off the block's centre. In a heightmap a block's top face is the set of cells
at its top height, connected to the chosen pixel, and that set's centroid lies within about
a millimetre of the face's centre (tests/tvf_planner/test_place_refinement.py). So:

- **pick**: the suction point moves to the centre of the top face under the pick pixel in
  the current observation, when that face is one block's (`face_cells` bounds) and its
  centre lies within `max_pick_shift_m`;
- **place**: where the chosen action would put the block's centre (the place point plus
  the turned offset from the suction point to the block's centre) moves to the centre of
  the top face there in the goal observation, under the same checks with
  `max_place_shift_m`; the suction point follows.

A face that is not one block's top (two blocks at the same height touching, a block half
hidden under another in the goal, no block at all) leaves that end as the policy chose it.
The place yaw is unchanged. Plain numpy on the heightmaps in metres.
"""

from dataclasses import dataclass
import math
from typing import Any, Dict, Optional, Tuple

import numpy as np

from tvf_perception.observation import Observation
from tvf_perception.workspace import BLOCK_SIZE_M, PickPlace, Pose2D, Workspace

# Module default of every policy's `refine_position` (chosen on validation seeds:
# docs/results.md, "Attempt 8").
REFINE_POSITION = False


@dataclass(frozen=True)
class PlaceRefinementConfig:
    """top_tolerance_m: a cell belongs to the top face when within this of the top height
    (the median of the 3 x 3 cells at the pixel); window_px: the half-width searched around
    the pixel; face_cells: (fewest, most) cells of one block's top face, as a fraction of
    the block's area in cells (the simulated fusion shows a face as about 1.35 of it);
    min_top_height_m: a top lower than this is the table or a stand, not a block."""

    top_tolerance_m: float = 0.008
    window_px: int = 6
    face_cells: Tuple[float, float] = (0.75, 1.7)
    min_top_height_m: float = 0.015
    max_pick_shift_m: float = 0.012
    max_place_shift_m: float = 0.006

    def __post_init__(self):
        for name in ('top_tolerance_m', 'min_top_height_m', 'max_pick_shift_m',
                     'max_place_shift_m'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a positive number, got {value!r}')
        if isinstance(self.window_px, bool) or not isinstance(self.window_px, int) \
                or self.window_px < 1:
            raise ValueError(f'window_px must be an integer >= 1, got {self.window_px!r}')
        low, high = self.face_cells
        if not 0 < low < high:
            raise ValueError(f'face_cells must be (low, high) with 0 < low < high, got '
                             f'{self.face_cells!r}')


def block_top_centre(height_m: np.ndarray, pixel: Tuple[int, int], workspace: Workspace,
                     config: PlaceRefinementConfig = PlaceRefinementConfig()
                     ) -> Optional[Tuple[float, float]]:
    """World (x, y) of the centre of the block top face at `pixel` (row, col) of `height_m`
    (H, W, metres), or None where the cells there are not one block's top."""
    rows, cols = height_m.shape
    row, col = int(pixel[0]), int(pixel[1])
    if not (0 <= row < rows and 0 <= col < cols):
        return None
    top = float(np.median(height_m[max(0, row - 1):row + 2, max(0, col - 1):col + 2]))
    if top < config.min_top_height_m:
        return None
    w = config.window_px
    r0, c0 = max(0, row - w), max(0, col - w)
    window = height_m[r0:row + w + 1, c0:col + w + 1]
    face = _connected_to(np.abs(window - top) <= config.top_tolerance_m, (row - r0, col - c0))
    block_cells = (BLOCK_SIZE_M / workspace.pixel_size_m) ** 2
    count = int(face.sum())
    low, high = config.face_cells
    if not low * block_cells <= count <= high * block_cells:
        return None
    # A face that reaches the window's edge may go on beyond it: not one block's.
    if face[0].any() or face[-1].any() or face[:, 0].any() or face[:, -1].any():
        return None
    face_rows, face_cols = np.nonzero(face)
    x, y = workspace.pixel_to_world(face_rows.mean() + r0, face_cols.mean() + c0)
    return float(x), float(y)


def refine_pick_place(action: PickPlace, observation: Observation, goal: Observation,
                      workspace: Workspace,
                      config: PlaceRefinementConfig = PlaceRefinementConfig()
                      ) -> Tuple[PickPlace, Dict[str, Any]]:
    """`action` with its pick at the picked block's centre and its place at the goal's block
    centre where each is found (module docstring), and a JSON-ready record of the shifts."""
    pick = np.array([action.pick.x, action.pick.y])
    place = np.array([action.place.x, action.place.y])
    yaw = action.place.yaw
    record: Dict[str, Any] = {'pick_shift_mm': None, 'place_shift_mm': None}
    centre = block_top_centre(observation.height_m, workspace.world_to_pixel(*pick),
                              workspace, config)
    new_pick = pick
    if centre is not None and np.hypot(*(np.array(centre) - pick)) <= config.max_pick_shift_m:
        new_pick = np.array(centre)
        record['pick_shift_mm'] = round(1000.0 * float(np.hypot(*(new_pick - pick))), 2)
    # Where the chosen action puts the block's centre: the place point plus the offset from
    # the suction point to the centre, turned by the place yaw.
    cos, sin = math.cos(yaw), math.sin(yaw)
    offset = new_pick - pick
    intended = place + np.array([cos * offset[0] - sin * offset[1],
                                 sin * offset[0] + cos * offset[1]])
    target = intended
    if workspace.contains(*intended):
        found = block_top_centre(goal.height_m, workspace.world_to_pixel(*intended),
                                 workspace, config)
        if found is not None \
                and np.hypot(*(np.array(found) - intended)) <= config.max_place_shift_m:
            target = np.array(found)
            record['place_shift_mm'] = round(1000.0 * float(np.hypot(*(target - place))), 2)
    refined = PickPlace(pick=Pose2D(float(new_pick[0]), float(new_pick[1]), action.pick.yaw),
                        place=Pose2D(float(target[0]), float(target[1]), yaw))
    return refined, record


def _connected_to(mask: np.ndarray, seed: Tuple[int, int]) -> np.ndarray:
    """The 4-connected part of `mask` holding `seed` (none where the seed cell is off)."""
    keep = np.zeros_like(mask, dtype=bool)
    if not mask[seed]:
        return keep
    stack = [seed]
    keep[seed] = True
    while stack:
        r, c = stack.pop()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < mask.shape[0] and 0 <= nc < mask.shape[1] and mask[nr, nc] \
                    and not keep[nr, nc]:
                keep[nr, nc] = True
                stack.append((nr, nc))
    return keep
