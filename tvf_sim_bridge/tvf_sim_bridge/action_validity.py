"""Whether one pick-and-place is a valid step of a task, judged on the true poses.

`one_step_validity` is the offline check of GCTN's proposals (tvf-train's validation and
bench_proposals); `TaskStepValidity` applies it to recorded episodes of packaged tasks.
"""

import math
from typing import Dict, Optional, Tuple

import numpy as np

from tvf_perception.workspace import (BLOCK_SIZE_M, moved_pose, PickPlace, Pose2D,
                                      XY_TOLERANCE_M, yaw_error, YAW_TOLERANCE_RAD)
from tvf_sim_bridge.metrics import score_placement
from tvf_sim_bridge.tasks import load_task, TaskSpec


def one_step_validity(action: PickPlace, block_poses: np.ndarray, target_poses: np.ndarray,
                      spec: TaskSpec) -> Tuple[bool, bool]:
    """(pick valid, action valid) of one GCTN action in a scene with known poses.

    The pick is valid on a block that is not on a target yet and has nothing on top (the
    suction point inside the top face of the highest block under it). The action is valid
    when, moreover, the block moved by it lies within 1 cm and 15 degrees (modulo its
    symmetry) of a target that is free and whose supports are all occupied.
    """
    blocks = np.asarray(block_poses, dtype=np.float64)
    targets = np.asarray(target_poses, dtype=np.float64)
    pick = np.array([action.pick.x, action.pick.y])
    offset = pick - blocks[:, :2]
    cos, sin = np.cos(blocks[:, 3]), np.sin(blocks[:, 3])
    local = np.stack([cos * offset[:, 0] + sin * offset[:, 1],
                      -sin * offset[:, 0] + cos * offset[:, 1]], 1)
    under = np.flatnonzero(np.abs(local).max(1) <= BLOCK_SIZE_M / 2)
    if len(under) == 0:
        return False, False
    block = int(under[np.argmax(blocks[under, 2])])
    centre_gaps = np.hypot(*(blocks[:, :2] - blocks[block, :2]).T)
    on_top = (blocks[:, 2] > blocks[block, 2] + BLOCK_SIZE_M / 2) & (centre_gaps < BLOCK_SIZE_M)
    score = score_placement(blocks, targets)
    if on_top.any() or block in score.matched_blocks():
        return False, False
    occupied = score.matched_targets()
    fillable = [t for t in range(len(targets))
                if t not in occupied and spec.supports_of(t) <= occupied]
    x, y, _, yaw = blocks[block]
    moved = moved_pose(action, Pose2D(x, y, yaw))
    for target in targets[fillable]:
        if (math.hypot(moved.x - target[0], moved.y - target[1]) <= XY_TOLERANCE_M
                and yaw_error(moved.yaw, target[3]) <= YAW_TOLERANCE_RAD):
            return True, True
    return True, False


class TaskStepValidity:
    """`tvf_planner.learning.train.StepValidity` for episodes of packaged tasks that record
    the true block poses: None for any other episode."""

    def __init__(self):
        self._specs: Dict[str, Optional[TaskSpec]] = {}

    def __call__(self, episode, step: int, action: PickPlace) -> Optional[Tuple[bool, bool]]:
        if episode.task not in self._specs:
            try:
                self._specs[episode.task] = load_task(episode.task)
            except (OSError, ValueError):
                self._specs[episode.task] = None
        spec = self._specs[episode.task]
        if spec is None or episode.block_poses is None:
            return None
        return one_step_validity(action, episode.block_poses[step], episode.target_poses, spec)
