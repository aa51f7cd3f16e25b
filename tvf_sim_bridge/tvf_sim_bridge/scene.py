"""Random initial scenes of a task: where the stand and the blocks start (plain geometry).

A scene is drawn as the paper's tasks draw it: the stand at a random pose and yaw, then each
block at a random collision-free pose with yaw uniform in [0, 2 pi). Footprints are the
squares seen from above (tiles and blocks); two footprints are "collision-free" when they
stay `clearance_m` apart, tested with the separating-axis theorem on the squares grown by
half the clearance each (a slightly conservative test at the corners).
"""

from dataclasses import dataclass
import math
from typing import List, Sequence, Tuple
import zlib

import numpy as np

from tvf_perception.workspace import BLOCK_SIZE_M, Pose2D, Workspace
from tvf_sim_bridge.tasks import (SCENE_CLEARANCE_M, SCENE_MARGIN_M, stand_tiles_in_world,
                                  TaskSpec, TILE_SIZE_M)

# Rejection sampling gives up after this many draws per object (a full workspace).
MAX_DRAWS_PER_OBJECT = 2000


@dataclass(frozen=True)
class Footprint:
    """A square (or rectangle) seen from above: centre, half sizes along its own axes, yaw."""

    x: float
    y: float
    half_x: float
    half_y: float
    yaw: float

    def corners(self) -> np.ndarray:
        """(4, 2) corner coordinates in the base frame."""
        cos, sin = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[-self.half_x, -self.half_y], [self.half_x, -self.half_y],
                          [self.half_x, self.half_y], [-self.half_x, self.half_y]])
        return local @ np.array([[cos, sin], [-sin, cos]]) + np.array([self.x, self.y])

    def axes(self) -> np.ndarray:
        """(2, 2) unit axes of the rectangle (its x and y directions)."""
        cos, sin = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[cos, sin], [-sin, cos]])

    def grown(self, margin_m: float) -> 'Footprint':
        return Footprint(self.x, self.y, self.half_x + margin_m, self.half_y + margin_m,
                         self.yaw)


def block_footprint(x: float, y: float, yaw: float) -> Footprint:
    half = 0.5 * BLOCK_SIZE_M
    return Footprint(x, y, half, half, yaw)


def tile_footprints(tile_poses: np.ndarray) -> List[Footprint]:
    """Footprints of tiles given as (M, 4) x, y, z, yaw rows."""
    return [Footprint(float(x), float(y), 0.5 * TILE_SIZE_M[0], 0.5 * TILE_SIZE_M[1],
                      float(yaw)) for x, y, _, yaw in np.asarray(tile_poses)]


def footprints_overlap(first: Footprint, second: Footprint, clearance_m: float = 0.0) -> bool:
    """Whether two footprints come closer than `clearance_m` (separating-axis test)."""
    a = first.grown(0.5 * clearance_m).corners()
    b = second.grown(0.5 * clearance_m).corners()
    for axis in np.concatenate([first.axes(), second.axes()]):
        project_a, project_b = a @ axis, b @ axis
        if project_a.max() <= project_b.min() or project_b.max() <= project_a.min():
            return False
    return True


def footprint_inside(footprint: Footprint, workspace: Workspace, margin_m: float) -> bool:
    corners = footprint.corners()
    return bool(np.all(workspace.contains(corners[:, 0], corners[:, 1], margin_m)))


def stand_footprints(spec: TaskSpec, stand_pose: Pose2D) -> List[Footprint]:
    return tile_footprints(stand_tiles_in_world(spec, stand_pose))


def sample_stand_pose(spec: TaskSpec, workspace: Workspace, rng: np.random.Generator,
                      margin_m: float = SCENE_MARGIN_M) -> Pose2D:
    """A stand pose (origin at its (0, 0) tile) with every tile `margin_m` inside the bounds."""
    for _ in range(MAX_DRAWS_PER_OBJECT):
        pose = Pose2D(float(rng.uniform(workspace.x_min, workspace.x_max)),
                      float(rng.uniform(workspace.y_min, workspace.y_max)),
                      float(rng.uniform(0.0, 2.0 * math.pi)))
        if all(footprint_inside(tile, workspace, margin_m)
               for tile in stand_footprints(spec, pose)):
            return pose
    raise RuntimeError(f'task {spec.name!r}: no stand pose fits {margin_m} m inside the '
                       f'workspace after {MAX_DRAWS_PER_OBJECT} draws')


def sample_free_block_pose(obstacles: Sequence[Footprint], workspace: Workspace,
                           rng: np.random.Generator, margin_m: float = SCENE_MARGIN_M,
                           clearance_m: float = SCENE_CLEARANCE_M) -> Pose2D:
    """A block pose `margin_m` inside the bounds and `clearance_m` from every obstacle."""
    for _ in range(MAX_DRAWS_PER_OBJECT):
        pose = Pose2D(float(rng.uniform(workspace.x_min, workspace.x_max)),
                      float(rng.uniform(workspace.y_min, workspace.y_max)),
                      float(rng.uniform(0.0, 2.0 * math.pi)))
        footprint = block_footprint(pose.x, pose.y, pose.yaw)
        if footprint_inside(footprint, workspace, margin_m) and not any(
                footprints_overlap(footprint, other, clearance_m) for other in obstacles):
            return pose
    raise RuntimeError(f'no collision-free block pose among {len(obstacles)} obstacles after '
                       f'{MAX_DRAWS_PER_OBJECT} draws')


def sample_scene(spec: TaskSpec, workspace: Workspace, rng: np.random.Generator,
                 margin_m: float = SCENE_MARGIN_M,
                 clearance_m: float = SCENE_CLEARANCE_M) -> Tuple[Pose2D, Tuple[Pose2D, ...]]:
    """The stand pose, then `spec.num_blocks` block poses, drawn from `rng` in that order."""
    if margin_m < 0 or clearance_m < 0:
        raise ValueError(f'margin_m and clearance_m must be >= 0, got {margin_m}, {clearance_m}')
    stand_pose = sample_stand_pose(spec, workspace, rng, margin_m)
    obstacles = stand_footprints(spec, stand_pose)
    blocks = []
    for _ in range(spec.num_blocks):
        pose = sample_free_block_pose(obstacles, workspace, rng, margin_m, clearance_m)
        blocks.append(pose)
        obstacles.append(block_footprint(pose.x, pose.y, pose.yaw))
    return stand_pose, tuple(blocks)


def block_tops_in_cell(block_poses: np.ndarray, workspace: Workspace, row: int, col: int,
                       samples: int = 7) -> Tuple[float, float]:
    """Ground truth for a max-binned heightmap: the (lowest, highest) height of the top of
    the highest block over a `samples` x `samples` grid of points of cell (row, col); 0 is
    bare table. Blocks are taken as upright (x, y, z, yaw rows). The two differ where the
    cell straddles a block edge."""
    centre_x, centre_y = workspace.pixel_to_world(row, col)
    offsets = (np.linspace(0.0, 1.0, samples) - 0.5) * workspace.pixel_size_m
    points = np.array([(centre_x + dx, centre_y + dy) for dx in offsets for dy in offsets])
    tops = np.zeros(len(points))
    for x, y, z, yaw in np.asarray(block_poses, dtype=np.float64):
        footprint = block_footprint(x, y, yaw)
        local = (points - (x, y)) @ footprint.axes().T  # (P, 2) in the block's axes
        inside = np.max(np.abs(local), axis=1) <= footprint.half_x
        tops[inside] = np.maximum(tops[inside], z + 0.5 * BLOCK_SIZE_M)
    return float(tops.min()), float(tops.max())


def scene_rng(task: str, seed: int) -> np.random.Generator:
    """The generator that lays out (and drives) episode `seed` of `task`: different tasks
    with the same seed get different scenes."""
    return np.random.default_rng([int(seed), zlib.crc32(task.encode())])
