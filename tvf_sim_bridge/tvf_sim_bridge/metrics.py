"""Success and progress of a block structure, in world units (never pixels).

A block is on a target when its centre is within XY_TOLERANCE_M in the plane (Euclidean
distance), within Z_TOLERANCE_M in height and its yaw within YAW_TOLERANCE_RAD of the
target's modulo BLOCK_YAW_SYMMETRY (a cube turned by 90 degrees looks the same). Blocks and
targets are matched one to one with a maximum bipartite matching, so two blocks near one
target count once. Poses are (x, y, z, yaw) rows in the base frame.
"""

from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from tvf_perception.workspace import XY_TOLERANCE_M, yaw_error, YAW_TOLERANCE_RAD, Z_TOLERANCE_M


@dataclass(frozen=True)
class PlacementScore:
    """Result of matching blocks to targets: `matches` holds (block index, target index)
    pairs sorted by block index; progress = matched targets / all targets."""

    success: bool
    progress: float
    matches: Tuple[Tuple[int, int], ...]

    def matched_blocks(self) -> frozenset:
        return frozenset(block for block, _ in self.matches)

    def matched_targets(self) -> frozenset:
        return frozenset(target for _, target in self.matches)


def _check_poses(poses, what: str) -> np.ndarray:
    array = np.asarray(poses, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 4:
        raise ValueError(f'{what} must have shape (N, 4) (x, y, z, yaw), got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{what} contain non-finite values: {array.tolist()}')
    return array


def _compatible(blocks: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(N, M) boolean: block i is within every tolerance of target j."""
    delta = blocks[:, None, :] - targets[None, :, :]
    close_xy = np.hypot(delta[..., 0], delta[..., 1]) <= XY_TOLERANCE_M
    close_z = np.abs(delta[..., 2]) <= Z_TOLERANCE_M
    close_yaw = yaw_error(blocks[:, None, 3], targets[None, :, 3]) <= YAW_TOLERANCE_RAD
    return close_xy & close_z & close_yaw


def block_on_target(block_pose, target_pose) -> bool:
    """Whether one block pose (x, y, z, yaw) is within all tolerances of one target pose."""
    block = _check_poses(np.reshape(block_pose, (1, -1)), 'block pose')
    target = _check_poses(np.reshape(target_pose, (1, -1)), 'target pose')
    return bool(_compatible(block, target)[0, 0])


def _maximum_matching(compatible: np.ndarray) -> List[Optional[int]]:
    """Maximum bipartite matching by augmenting paths: for each target, its block or None.

    Blocks are tried in index order, so the result is deterministic.
    """
    num_blocks, num_targets = compatible.shape
    block_of_target: List[Optional[int]] = [None] * num_targets

    def augment(block: int, visited: set) -> bool:
        for target in map(int, np.flatnonzero(compatible[block])):
            if target in visited:
                continue
            visited.add(target)
            holder = block_of_target[target]
            if holder is None or augment(holder, visited):
                block_of_target[target] = block
                return True
        return False

    for block in range(num_blocks):
        augment(block, set())
    return block_of_target


def score_placement(block_poses, target_poses) -> PlacementScore:
    """Match blocks (N, 4) to targets (M, 4) one to one; success when every target is met."""
    blocks = _check_poses(block_poses, 'block poses')
    targets = _check_poses(target_poses, 'target poses')
    if len(targets) == 0:
        raise ValueError('target poses must hold at least one target, got shape (0, 4)')
    block_of_target = _maximum_matching(_compatible(blocks, targets))
    matches = tuple(sorted((block, target) for target, block in enumerate(block_of_target)
                           if block is not None))
    return PlacementScore(success=len(matches) == len(targets),
                          progress=len(matches) / len(targets), matches=matches)
