"""A chosen pick-and-place aligned to the blocks the height maps show.

GCTN's pick and place are pixels (6.25 mm) and its place yaw a 10 degree bin with a sub-bin
offset; a block counts as placed within 1 cm and 15 degrees. The maps say more than one
pixel does: a block top is a patch of cells whose outline fixes its centre and its yaw
(modulo the cube's quarter turn) to about a millimetre and a degree or two
(`block_top_pose`), and the blocks of a structure share one yaw that all the edges near a
place agree on (`structure_yaw`). `align_to_goal` uses them in three ways:

1. the pick moves to the centre of the block top under it, and the place moves with it so
   that the block's centre lands where GCTN's action would have set it down;
2. where the goal shows a single block top there, at or above the level the block will
   stand at and within `max_place_shift_m`, the place moves to that block's centre; where
   the tops of neighbouring goal blocks merge into one patch (blocks a centimetre apart
   are a cell apart in the map), the patch's outline read as a grid of blocks at the
   stand's tile pitch (`lattice_block_pose`) gives the centre of the block at the place;
3. where the goal is as high there as the block will stand and its edges near the place
   agree on a yaw, the turn changes by the least angle that gives the block that yaw.

Anything the maps do not show clearly (no single block top at the pick, a patch of the
wrong size, a goal block too far from the place, edges near the place that disagree)
leaves that part of the action as it was, and an aligned place outside the workspace
leaves the whole action as it was; `AlignmentReport` says what changed and why. Plain
numpy: the planner node and the simulator's evaluation call the same code through the
policies (`ALIGN_TO_GOAL`).
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np
from scipy import ndimage

from tvf_perception.observation import Observation
from tvf_perception.validation import (require_nonnegative_float, require_positive_float,
                                       require_positive_int)
from tvf_perception.workspace import (BLOCK_SIZE_M, BLOCK_YAW_SYMMETRY, moved_pose, PickPlace,
                                      place_yaw_delta, Pose2D, TILE_PITCH_M, Workspace,
                                      wrap_angle)

# Every learned policy aligns its actions by default (docs/results.md, "Attempt 10");
# `align_to_goal=False` (tvf-evaluate --no-align-to-goal, the planner's parameter) keeps
# GCTN's pixel centres and rotation bins, as the paper does.
ALIGN_TO_GOAL = True


# The square fit, coarse to fine: (yaw step, yaws either side of the last best, both in
# degrees; centres either side of the last best, in pixels, _FIT_OFFSETS across each axis).
# The first stage spans the quarter turn from yaw 0 and two pixels around the patch's mean;
# the last leaves about half a degree and 0.8 mm between candidates.
_FIT_STAGES = ((3.0, 45.0, 1.0), (1.0, 3.0, 0.5), (0.5, 1.0, 0.25))
_FIT_OFFSETS = 5


@dataclass(frozen=True)
class GridConfig:
    """How a merged patch of block tops is read as a grid of blocks (`lattice_block_pose`).

    pitch_m: the centre spacing of blocks side by side in a structure (the stands' tiles).
    window_px: the patch is looked for within this many pixels of the place; one that
        reaches the window's edge is not read.
    tolerance_m: a patch's side may differ by at most this from a whole number of blocks at
        the pitch.
    min_cover: the fraction of the cells of a grid place's block square the patch must hold
        to have a block there.
    """

    pitch_m: float = TILE_PITCH_M
    window_px: int = 24
    tolerance_m: float = 0.008
    min_cover: float = 0.95

    def __post_init__(self):
        require_positive_int('window_px', self.window_px)
        require_positive_float('tolerance_m', self.tolerance_m)
        if not 0.0 < self.min_cover <= 1.0:
            raise ValueError(f'min_cover must lie in (0, 1], got {self.min_cover!r}')
        if not (math.isfinite(self.pitch_m) and self.pitch_m >= BLOCK_SIZE_M):
            raise ValueError(f'pitch_m must be at least the block size {BLOCK_SIZE_M} m, '
                             f'got {self.pitch_m!r}')


@dataclass(frozen=True)
class AlignmentConfig:
    """How block tops are read off a height map and how far an action may move.

    footprint_margin_m: a block's patch in the map is this much wider than the block on
        each side (the fusion keeps a cell that holds any point of the block top).
    top_band_m: cells within this of the patch's top height belong to the top.
    window_px: the patch is looked for within this many pixels of the pixel it holds.
    min_top_m: nothing lower than this above the table is a block top.
    area_range: a patch is one block top when its area is within this range of the
        block's (a smaller one is partly hidden, a larger one several blocks together).
    max_place_shift_m: the goal's block may be at most this far from the chosen place.
    structure_radius_px, smoothing_px, min_coherence: the goal's yaw at a place is read off
        the edges within this radius of it, in the map smoothed by a Gaussian of this
        sigma, where their coherence is at least this (`structure_yaw`).
    grid: how `lattice_block_pose` reads a merged patch of goal block tops (GridConfig);
        None = not read.
    """

    footprint_margin_m: float = 0.002
    top_band_m: float = 0.01
    window_px: int = 7
    min_top_m: float = 0.5 * BLOCK_SIZE_M
    area_range: Tuple[float, float] = (0.85, 1.6)
    max_place_shift_m: float = 0.0125
    structure_radius_px: int = 10
    smoothing_px: float = 0.7
    min_coherence: float = 0.3
    grid: Optional[GridConfig] = GridConfig()

    def __post_init__(self):
        require_positive_int('window_px', self.window_px)
        require_positive_int('structure_radius_px', self.structure_radius_px)
        if self.grid is not None and not isinstance(self.grid, GridConfig):
            raise ValueError(f'grid must be a GridConfig or None, got {self.grid!r}')
        for name in ('top_band_m', 'min_top_m', 'max_place_shift_m', 'smoothing_px'):
            require_positive_float(name, getattr(self, name))
        require_nonnegative_float('footprint_margin_m', self.footprint_margin_m)
        low, high = self.area_range
        if not 0 < low < 1 < high:
            raise ValueError(f'area_range must be (low, high) with 0 < low < 1 < high, got '
                             f'{self.area_range!r}')
        if not 0.0 <= self.min_coherence < 1.0:
            raise ValueError(f'min_coherence must lie in [0, 1), got {self.min_coherence!r}')


@dataclass(frozen=True)
class AlignmentReport:
    """What `align_to_goal` changed: the pick's shift, the place's shift from where the
    block's centre would have landed (m), the change of the turn (rad), and why a part was
    left as it was ('' where it was aligned)."""

    pick_shift_m: float = 0.0
    place_shift_m: float = 0.0
    turn_change_rad: float = 0.0
    pick_reason: str = ''
    place_reason: str = ''
    turn_reason: str = ''

    def as_info(self) -> dict:
        return {'pick_shift_mm': round(1000.0 * self.pick_shift_m, 2),
                'place_shift_mm': round(1000.0 * self.place_shift_m, 2),
                'turn_change_deg': round(math.degrees(self.turn_change_rad), 2),
                'pick': self.pick_reason or 'aligned', 'place': self.place_reason or 'aligned',
                'turn': self.turn_reason or 'aligned'}


def _top_at(height_m: np.ndarray, row: int, col: int,
            config: AlignmentConfig) -> Tuple[Optional[float], str]:
    """The map's height at pixel (row, col) if a block top can stand there, else None and
    the reason (the pixel off the map, or lower than `min_top_m`)."""
    rows, cols = height_m.shape
    if not (0 <= row < rows and 0 <= col < cols):
        return None, f'pixel {(row, col)} lies outside the map'
    top = float(height_m[row, col])
    if top < config.min_top_m:
        return None, f'no block top at the pixel (height {1000 * top:.1f} mm)'
    return top, ''


def block_top_pose(height_m: np.ndarray, workspace: Workspace, row: int, col: int,
                   config: AlignmentConfig = AlignmentConfig()
                   ) -> Tuple[Optional[Pose2D], str]:
    """The pose (centre x, y and yaw in [0, quarter turn)) of the block whose top holds
    pixel (row, col), or None and the reason there is none.

    The top is the patch of cells connected to the pixel within `top_band_m` of its height.
    The pose is the square (the block's side plus twice `footprint_margin_m`) that best
    covers that patch (`_fit_square`), over the cells of the window that are the patch or
    lower than it (a neighbour as high is another block).
    """
    top, reason = _top_at(height_m, row, col, config)
    if top is None:
        return None, reason
    w = config.window_px
    r0, c0 = max(row - w, 0), max(col - w, 0)
    patch = np.asarray(height_m[r0:row + w + 1, c0:col + w + 1], dtype=np.float64)
    in_band = np.abs(patch - top) <= config.top_band_m
    labels, _ = ndimage.label(in_band)
    block = labels == labels[row - r0, col - c0]
    pixel = workspace.pixel_size_m
    area = block.sum() * pixel ** 2 / BLOCK_SIZE_M ** 2
    low, high = config.area_range
    if not low <= area <= high:
        return None, f'the top at the pixel is {area:.2f} blocks in area'
    # Cells deep inside the patch or far outside it cost every candidate the same: compare
    # only the band around its outline.
    compared = (block | (patch < top - config.top_band_m)) \
        & ndimage.binary_dilation(block, iterations=3) \
        & ~ndimage.binary_erosion(block, iterations=2)
    grid_rows, grid_cols = np.nonzero(compared)
    x, y = workspace.pixel_to_world(grid_rows + r0, grid_cols + c0)
    target = block[compared].astype(np.float64)
    block_rows, block_cols = np.nonzero(block)
    mean_x, mean_y = workspace.pixel_to_world(block_rows.mean() + r0, block_cols.mean() + c0)

    side = BLOCK_SIZE_M + 2.0 * config.footprint_margin_m
    best = (mean_x, mean_y, 0.0)
    for yaw_step_deg, yaw_span_deg, offset_span_px in _FIT_STAGES:
        step = math.radians(yaw_step_deg)
        yaws = best[2] + step * np.arange(-(yaw_span_deg // yaw_step_deg),
                                          yaw_span_deg // yaw_step_deg + 1)
        offsets = offset_span_px * pixel * np.linspace(-1.0, 1.0, _FIT_OFFSETS)
        best = _fit_square(x, y, target, side, pixel, best[0] + offsets, best[1] + offsets,
                           yaws)
    return Pose2D(best[0], best[1], float(best[2] % BLOCK_YAW_SYMMETRY)), ''


def _fit_square(x: np.ndarray, y: np.ndarray, target: np.ndarray, side: float, pixel: float,
                centres_x: np.ndarray, centres_y: np.ndarray, yaws: np.ndarray
                ) -> Tuple[float, float, float]:
    """The (x, y, yaw) among the candidates whose square of `side` covers the cells at
    (x, y) most like `target` (1 in the patch, 0 outside): least squared difference from
    each cell's covered fraction, a linear ramp one `pixel` wide across the edge."""
    dx = x[None, :] - centres_x[:, None]                                 # (X, N)
    dy = y[None, :] - centres_y[:, None]                                 # (Y, N)
    cos, sin = np.cos(yaws)[:, None, None, None], np.sin(yaws)[:, None, None, None]
    u = cos * dx[None, :, None, :] + sin * dy[None, None, :, :]          # (R, X, Y, N)
    v = -sin * dx[None, :, None, :] + cos * dy[None, None, :, :]
    inside = 0.5 * side - np.maximum(np.abs(u), np.abs(v))
    covered = np.clip(0.5 + inside / pixel, 0.0, 1.0)
    cost = ((covered - target) ** 2).sum(axis=-1)
    yaw, cx, cy = np.unravel_index(int(np.argmin(cost)), cost.shape)
    return float(centres_x[cx]), float(centres_y[cy]), float(yaws[yaw])


def lattice_block_pose(height_m: np.ndarray, workspace: Workspace, row: int, col: int,
                       config: AlignmentConfig = AlignmentConfig()
                       ) -> Tuple[Optional[Pose2D], str]:
    """The pose of the block at pixel (row, col) of a patch of block tops that merge in the
    map, or None and the reason.

    The patch (cells connected to the pixel within `top_band_m` of its height, opened by a
    3 x 3 square so that a ghost cell or a one-cell bridge does not join it to something
    else) is read in the frame of the structure's yaw (`structure_yaw`): along each axis its
    extent must be a whole number n of blocks at the grid's pitch (n - 1 pitches and a block,
    within its tolerance), and the block centres lie at the pitch, symmetric about the middle
    of that extent (the extent of the cell centres: a block's cells reach half a cell beyond
    its edges). The pose is the centre nearest the pixel, if the patch holds it. A
    structure's blocks side by side stand on its stand's tiles, so its outline's corners are
    block corners whatever its shape.
    """
    grid = config.grid
    if grid is None:
        return None, 'no grid to read merged tops with'
    top, reason = _top_at(height_m, row, col, config)
    if top is None:
        return None, reason
    x, y = workspace.pixel_to_world(row, col)
    yaw, reason = structure_yaw(height_m, workspace, float(x), float(y), config)
    if yaw is None:
        return None, reason
    w = grid.window_px
    r0, c0 = max(row - w, 0), max(col - w, 0)
    window = np.asarray(height_m[r0:row + w + 1, c0:col + w + 1], dtype=np.float64)
    in_band = ndimage.binary_opening(np.abs(window - top) <= config.top_band_m,
                                     structure=np.ones((3, 3), dtype=bool))
    if not in_band[row - r0, col - c0]:
        return None, 'the pixel lies on a sliver of the patch'
    labels, _ = ndimage.label(in_band)
    patch = labels == labels[row - r0, col - c0]
    if patch[0, :].any() or patch[-1, :].any() or patch[:, 0].any() or patch[:, -1].any():
        return None, 'the patch reaches the edge of the window or the map'
    patch_rows, patch_cols = np.nonzero(patch)
    px, py = workspace.pixel_to_world(patch_rows + r0, patch_cols + c0)
    cos, sin = math.cos(yaw), math.sin(yaw)
    pixel = workspace.pixel_size_m
    pitch = grid.pitch_m
    # A cell holds a top when any of its points does: a block's cells reach half a cell,
    # measured along the block's side, beyond each of its edges.
    block = BLOCK_SIZE_M + pixel * (abs(cos) + abs(sin))
    centre = []
    for along, here in ((cos * px + sin * py, cos * x + sin * y),
                        (-sin * px + cos * py, -sin * x + cos * y)):
        low, high = float(along.min()), float(along.max())
        extent = high - low
        count = int(round((extent - block) / pitch)) + 1
        if count < 1 or abs(extent - block - (count - 1) * pitch) > grid.tolerance_m:
            return None, (f'the patch spans {1000 * extent:.0f} mm, not a row of blocks '
                          f'at {1000 * pitch:.0f} mm')
        offset = np.clip(round((here - 0.5 * (low + high)) / pitch + 0.5 * (count - 1)),
                         0, count - 1)
        centre.append(0.5 * (low + high) + (offset - 0.5 * (count - 1)) * pitch)
    u, v = centre
    # The grid place must be a block of the patch: every cell within the block's square
    # there in it (a block half a pitch off the grid, as in a T, leaves half of it out).
    all_rows, all_cols = np.indices(patch.shape)
    wx, wy = workspace.pixel_to_world(all_rows + r0, all_cols + c0)
    inside = (np.abs(cos * wx + sin * wy - u) <= 0.5 * BLOCK_SIZE_M) \
        & (np.abs(-sin * wx + cos * wy - v) <= 0.5 * BLOCK_SIZE_M)
    covered = float(patch[inside].mean()) if inside.any() else 0.0
    if covered < grid.min_cover:
        return None, (f'the patch covers {100 * covered:.0f} % of the block at the nearest '
                      f'grid place')
    bx, by = cos * u - sin * v, sin * u + cos * v
    return Pose2D(float(bx), float(by), yaw), ''


def goal_block_pose(height_m: np.ndarray, workspace: Workspace, row: int, col: int,
                    config: AlignmentConfig = AlignmentConfig()
                    ) -> Tuple[Optional[Pose2D], str, str]:
    """The goal's block at pixel (row, col) as the alignment reads it: a single block top
    (`block_top_pose`), else a block of a merged patch read as a grid (`lattice_block_pose`).
    Returns (pose, how: 'single', 'grid' or '', and the reasons when there is none)."""
    pose, single_reason = block_top_pose(height_m, workspace, row, col, config)
    if pose is not None:
        return pose, 'single', ''
    pose, grid_reason = lattice_block_pose(height_m, workspace, row, col, config)
    if pose is not None:
        return pose, 'grid', ''
    return None, '', f'{single_reason}; {grid_reason}'


def structure_yaw(height_m: np.ndarray, workspace: Workspace, x: float, y: float,
                  config: AlignmentConfig = AlignmentConfig()) -> Tuple[Optional[float], str]:
    """The yaw (modulo the quarter turn, in [0, quarter turn)) of the edges of whatever the
    map shows within `structure_radius_px` of (x, y), or None and the reason.

    The blocks of a structure and the tiles of its stand share one yaw modulo the quarter
    turn, so every edge near a place says that yaw: the gradient directions of the smoothed
    map, quadrupled so that the four sides of a square agree, averaged with the gradients'
    magnitudes as weights (the structure tensor of a four-fold pattern). `coherence`, the
    length of that mean against the mean magnitude, is 1 for edges that all agree and 0
    for none; below `min_coherence` there is no one yaw.
    """
    row, col = workspace.world_to_pixel(x, y)
    r = config.structure_radius_px
    r0, c0 = max(row - r - 2, 0), max(col - r - 2, 0)
    window = np.asarray(height_m[r0:row + r + 3, c0:col + r + 3], dtype=np.float64)
    smooth = ndimage.gaussian_filter(window, config.smoothing_px)
    along_rows, along_cols = ndimage.sobel(smooth, axis=0), ndimage.sobel(smooth, axis=1)
    rows, cols = np.indices(window.shape)
    near = (rows + r0 - row) ** 2 + (cols + c0 - col) ** 2 <= r ** 2
    weight = np.hypot(along_rows, along_cols) * near
    total = float(weight.sum())
    if total <= 0.0:
        return None, 'no edges near the place'
    mean = (weight * np.exp(4j * np.arctan2(along_rows, along_cols))).sum() / total
    coherence = float(abs(mean))
    if coherence < config.min_coherence:
        return None, f'the edges near the place disagree (coherence {coherence:.2f})'
    # Image angles turn the other way from world yaws (rows run along -x, columns along -y).
    return float((-np.angle(mean) / 4.0) % BLOCK_YAW_SYMMETRY), ''


def align_to_goal(action: PickPlace, observation: Observation, goal: Observation,
                  workspace: Workspace, place_surface_m: float,
                  config: AlignmentConfig = AlignmentConfig()
                  ) -> Tuple[PickPlace, AlignmentReport]:
    """`action` aligned to the maps' blocks (module docstring). `place_surface_m`: the
    height of the surface the block will be set on (planning_loop.place_support_m), so that
    its top will stand at place_surface_m + its side."""
    pick_row, pick_col = workspace.world_to_pixel(action.pick.x, action.pick.y)
    picked, pick_reason = block_top_pose(observation.height_m, workspace, pick_row, pick_col,
                                         config)
    if picked is None:
        return action, AlignmentReport(pick_reason=f'pick: {pick_reason}',
                                       place_reason='pick not aligned',
                                       turn_reason='pick not aligned')
    # Where GCTN's action sets the block's centre down: its place is where the pick point
    # lands (the transport correlates a crop centred on the pick pixel), so the centre lands
    # at the place plus the turned offset of the centre from the pick.
    pick = Pose2D(picked.x, picked.y, action.pick.yaw)
    landing = moved_pose(action, pick)
    turn = action.place.yaw - action.pick.yaw
    place_x, place_y, place_reason = landing.x, landing.y, ''
    place_yaw, turn_reason = action.place.yaw, ''
    row, col = workspace.world_to_pixel(landing.x, landing.y)
    level = place_surface_m + BLOCK_SIZE_M
    goal_top = float(goal.height_m[row, col]) if workspace.pixel_in_grid(row, col) else 0.0
    if goal_top < level - config.top_band_m:
        place_reason = turn_reason = (
            f'the goal is lower at the place ({1000 * goal_top:.0f} mm) than the block will '
            f'stand ({1000 * level:.0f} mm)')
    else:
        target, _, reason = goal_block_pose(goal.height_m, workspace, row, col, config)
        shift = math.inf if target is None else math.hypot(target.x - landing.x,
                                                           target.y - landing.y)
        if target is None:
            place_reason = f'goal: {reason}'
        elif shift > config.max_place_shift_m:
            place_reason = f"the goal's block is {1000 * shift:.1f} mm from the place"
        else:
            place_x, place_y = target.x, target.y
        goal_yaw, turn_reason = structure_yaw(goal.height_m, workspace, place_x, place_y,
                                              config)
        if goal_yaw is not None:
            place_yaw = float(wrap_angle(
                action.place.yaw + place_yaw_delta(picked.yaw + turn, goal_yaw)))
    if not workspace.contains(place_x, place_y):
        return action, AlignmentReport(
            pick_reason='aligned place outside the workspace',
            place_reason=f'({place_x:.3f}, {place_y:.3f}) m lies outside the workspace',
            turn_reason='aligned place outside the workspace')
    aligned = PickPlace(pick=pick, place=Pose2D(place_x, place_y, place_yaw))
    return aligned, AlignmentReport(
        pick_shift_m=math.hypot(pick.x - action.pick.x, pick.y - action.pick.y),
        place_shift_m=math.hypot(place_x - landing.x, place_y - landing.y),
        turn_change_rad=float(wrap_angle(place_yaw - action.place.yaw)),
        place_reason=place_reason, turn_reason=turn_reason)
