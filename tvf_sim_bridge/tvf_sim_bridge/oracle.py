"""The scripted demonstrator: oracle pick-and-place actions and the random actions of a demo.

Action semantics. `PickPlace.pick` is where the suction cup grips the block, at the top
centre of the block; its yaw is always 0. The held block then moves rigidly by the SE(2)
transform T_place * inverse(T_pick): it is carried to the place position and turned by the
place yaw. To move a block centred at (bx, by) with yaw byaw onto a target (tx, ty, tyaw):

    pick = Pose2D(bx, by, 0), place = Pose2D(tx, ty, delta),

where delta = tyaw - byaw reduced modulo BLOCK_YAW_SYMMETRY to [-pi/4, pi/4) (a cube needs
at most an eighth of a turn). `tvf_perception.workspace.moved_pose` applies an action to a pose.

Everything here is a pure function of its arguments; randomness comes from the
`np.random.Generator` passed in. Poses are (x, y, z, yaw) rows in the base frame, targets in
the spec's primary order (as `tasks.targets_in_world` returns them).
"""

from typing import FrozenSet, Optional

import numpy as np

from tvf_perception.workspace import PickPlace, place_yaw_delta, Pose2D, Workspace, wrap_angle
from tvf_sim_bridge.metrics import score_placement
from tvf_sim_bridge.scene import (block_footprint, sample_free_block_pose, SCENE_CLEARANCE_M,
                                  tile_footprints)
from tvf_sim_bridge.tasks import TaskSpec


def _check_poses(poses, what: str, rows: Optional[int] = None) -> np.ndarray:
    array = np.asarray(poses, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 4 or (rows is not None and len(array) != rows):
        wanted = f'({rows}, 4)' if rows is not None else '(N, 4)'
        raise ValueError(f'{what} must have shape {wanted} (x, y, z, yaw), got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{what} contain non-finite values: {array.tolist()}')
    return array


def oracle_action(block_poses, target_poses, spec: TaskSpec) -> Optional[PickPlace]:
    """The scripted oracle's next action, or None when every target is occupied or no free
    target can be filled yet.

    Blocks already on a target (the one-to-one matching of `metrics.score_placement`) stay.
    A free target is fillable when every target that supports it is occupied. For each
    free block take the distance (in the plane) to its nearest fillable target; the block
    with the largest such distance goes onto that target. Ties go to the lower block index
    and to the earlier target of the primary order, so the result is deterministic.
    """
    targets = _check_poses(target_poses, f'target poses of task {spec.name!r}',
                           rows=spec.num_blocks)
    blocks = _check_poses(block_poses, 'block poses')
    score = score_placement(blocks, targets)
    occupied = score.matched_targets()
    fillable = [t for t in range(spec.num_blocks)
                if t not in occupied and spec.supports_of(t) <= occupied]
    taken = score.matched_blocks()
    free_blocks = [b for b in range(len(blocks)) if b not in taken]
    if not fillable or not free_blocks:
        return None
    offsets = blocks[free_blocks, None, :2] - targets[None, fillable, :2]
    distances = np.hypot(offsets[..., 0], offsets[..., 1])  # (free blocks, fillable)
    nearest = np.argmin(distances, axis=1)
    chosen = int(np.argmax(distances[np.arange(len(free_blocks)), nearest]))
    block = blocks[free_blocks[chosen]]
    target = targets[fillable[int(nearest[chosen])]]
    return PickPlace(pick=Pose2D(float(block[0]), float(block[1]), 0.0),
                     place=Pose2D(float(target[0]), float(target[1]),
                                  place_yaw_delta(block[3], target[3])))


def random_action(block_poses, target_poses, spec: TaskSpec, occupied_footprints,
                  workspace: Workspace, rng: np.random.Generator,
                  margin_m: float = 0.05) -> PickPlace:
    """A random action of a demonstration: a random block that is not on a target, put down
    at a random collision-free pose with a uniform yaw.

    The new pose comes from the scene sampler (`scene.sample_free_block_pose`, the one owner
    of "collision-free"): the block's footprint stays SCENE_CLEARANCE_M (1 cm) clear of every
    other block and of every stand tile in `occupied_footprints` (K, 4: x, y, z, yaw of
    TILE_SIZE_M tiles), and its corners stay `margin_m` inside the workspace bounds. The
    place yaw is the block's turn, wrapped to [-pi, pi). ValueError when every block is on
    a target or when no free pose was found.
    """
    targets = _check_poses(target_poses, f'target poses of task {spec.name!r}',
                           rows=spec.num_blocks)
    blocks = _check_poses(block_poses, 'block poses')
    tiles = _check_poses(occupied_footprints, 'occupied footprints')
    if not margin_m >= 0:
        raise ValueError(f'margin_m must be >= 0, got {margin_m}')
    taken = score_placement(blocks, targets).matched_blocks()
    free_blocks = [b for b in range(len(blocks)) if b not in taken]
    if not free_blocks:
        raise ValueError(f'task {spec.name!r}: every block is on a target, so no block can '
                         f'be moved by a random action')
    index = free_blocks[int(rng.integers(len(free_blocks)))]
    obstacles = tile_footprints(tiles) + [
        block_footprint(float(x), float(y), float(yaw))
        for other, (x, y, _, yaw) in enumerate(blocks) if other != index]
    try:
        pose = sample_free_block_pose(obstacles, workspace, rng, margin_m, SCENE_CLEARANCE_M)
    except RuntimeError as error:
        raise ValueError(f'task {spec.name!r}: cannot put block {index} down (margin '
                         f'{margin_m} m): {error}') from error
    block = blocks[index]
    return PickPlace(pick=Pose2D(float(block[0]), float(block[1]), 0.0),
                     place=Pose2D(pose.x, pose.y, float(wrap_angle(pose.yaw - block[3]))))


def random_action_steps(num_oracle_steps: int, rng: np.random.Generator,
                        count: int = 2) -> FrozenSet[int]:
    """Indices, in an episode of num_oracle_steps + count steps, of its random actions:
    exactly `count` of them, no two consecutive, never the last step; every such set is
    equally likely.

    Choosing `count` sorted distinct values c_0 < c_1 < ... from range(num_oracle_steps)
    and spreading them to c_i + i is a bijection onto those sets.
    """
    for value, what in ((num_oracle_steps, 'num_oracle_steps'), (count, 'count')):
        if type(value) is not int and not isinstance(value, np.integer) or value < 0:
            raise ValueError(f'{what} must be an integer >= 0, got {value!r}')
    if count > num_oracle_steps:
        raise ValueError(f'{count} random actions need at least {count} oracle steps to '
                         f'keep them apart and off the last step, got {num_oracle_steps}')
    chosen = np.sort(rng.choice(int(num_oracle_steps), size=int(count), replace=False))
    return frozenset(int(value) + shift for shift, value in enumerate(chosen))
