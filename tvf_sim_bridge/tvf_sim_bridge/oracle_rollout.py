"""Roll out the scripted oracle in the simulated world: the demonstrations and the oracle's
success figures both come from here."""

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from tvf_perception.observation import Observation
from tvf_perception.workspace import PickPlace
from tvf_sim_bridge.metrics import PlacementScore
from tvf_sim_bridge.oracle import oracle_action, random_action, random_action_steps
from tvf_sim_bridge.tasks import TaskSpec
from tvf_sim_bridge.world import SimWorld

# Training demos carry exactly two deliberate random actions (REFERENCE section 3).
RANDOM_ACTIONS_PER_TRAINING_DEMO = 2


@dataclass(frozen=True)
class OracleRollout:
    """What happened in one oracle episode. `observations` has one entry more than
    `actions`: the scene before each action and after the last one (the goal)."""

    observations: Tuple[Observation, ...]
    actions: Tuple[PickPlace, ...]
    is_random: Tuple[bool, ...]
    block_poses: Tuple[np.ndarray, ...]
    target_poses: np.ndarray
    score: PlacementScore
    failure: str = ''


def run_oracle_episode(world: SimWorld, spec: TaskSpec, rng: np.random.Generator,
                       random_actions: int = 0, observe: bool = True) -> OracleRollout:
    """Reset `world` to a scene drawn from `rng` and let the oracle build `spec`.

    `random_actions` random pick-and-places are interleaved (never consecutive, never
    last). The oracle gets exactly one action per block, as a test rollout does.
    """
    world.reset(spec, rng)
    random_steps = random_action_steps(spec.num_blocks, rng, count=random_actions) \
        if random_actions else frozenset()
    total_steps = spec.num_blocks + len(random_steps)
    observations: List[Observation] = []
    actions: List[PickPlace] = []
    flags: List[bool] = []
    poses: List[np.ndarray] = []
    failure = ''
    for step in range(total_steps):
        poses.append(world.block_poses())
        if observe:
            observations.append(world.observe().observation)
        is_random = step in random_steps
        if is_random:
            action = random_action(world.block_poses(), world.target_poses(), spec,
                                   world.stand_tile_poses(), world.workspace, rng)
        else:
            action = oracle_action(world.block_poses(), world.target_poses(), spec)
        if action is None:
            failure = f'step {step}: the oracle found no action'
            break
        outcome = world.pick_and_place(action)
        if not outcome.picked:
            failure = f'step {step}: {outcome.message}'
            break
        actions.append(action)
        flags.append(is_random)
    poses.append(world.block_poses())
    if observe:
        observations.append(world.observe().observation)
    if failure and observe:
        # Keep observations aligned with the actions actually taken.
        observations = observations[:len(actions)] + [observations[-1]]
        poses = poses[:len(actions)] + [poses[-1]]
    return OracleRollout(observations=tuple(observations), actions=tuple(actions),
                         is_random=tuple(flags), block_poses=tuple(poses),
                         target_poses=world.target_poses(), score=world.score(),
                         failure=failure)
