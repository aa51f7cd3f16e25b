"""The scripted oracle behind the planner's policy interface, and policies by name for the
simulator's tools.

`OraclePolicy(world)` reads the true block and target poses of the `SimWorld` an episode
runs in; `load_sim_policy` is `tvf_planner.search.policies.load_policy` plus 'oracle'.
"""

from pathlib import Path
from typing import Optional, Union

from tvf_perception.observation import Observation
from tvf_planner.search.goal_alignment import ALIGN_TO_GOAL
from tvf_planner.search.policies import load_policy, NoActionError, PlanStep, Policy
from tvf_planner.search.proposals import REFINE_ROTATION
from tvf_sim_bridge.oracle import oracle_action
from tvf_sim_bridge.world import SimWorld


class OraclePolicy(Policy):
    """The scripted oracle (simulation only): reads the true block and target poses of the
    world the episode runs in, ignoring the observations."""

    name = 'oracle'

    def __init__(self, world: SimWorld):
        if not isinstance(world, SimWorld):
            raise ValueError(f'OraclePolicy needs the SimWorld it acts in, got '
                             f'{type(world).__name__}')
        self.world = world

    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        if self.world.spec is None:
            raise ValueError('OraclePolicy: the world has no scene; reset it first')
        action = oracle_action(self.world.block_poses(), self.world.target_poses(),
                               self.world.spec)
        if action is None:
            raise NoActionError('the oracle finds no free block or no fillable target')
        return PlanStep(action=action, imagined_next=None, info={})


def load_sim_policy(name: str, world: SimWorld, gctn_path: Optional[Union[str, Path]] = None,
                    vf_path: Optional[Union[str, Path]] = None, k: Optional[int] = None,
                    depth: Optional[int] = None,
                    refine_rotation: bool = REFINE_ROTATION,
                    align_to_goal: bool = ALIGN_TO_GOAL) -> Policy:
    """A policy by name for an episode in `world`: the oracle, or a learned policy loaded
    from its checkpoints on the world's workspace grid."""
    if name == 'oracle':
        if k is not None or depth is not None:
            raise ValueError("policy 'oracle' takes no k or depth (only 'tvf' does)")
        return OraclePolicy(world)
    return load_policy(name, gctn_path=gctn_path, vf_path=vf_path, k=k, depth=depth,
                       workspace=world.workspace, refine_rotation=refine_rotation,
                       align_to_goal=align_to_goal)
