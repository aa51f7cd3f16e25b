"""Run the executor's own pick-and-place (tvf_executor.execution.PickPlaceRun) on the
simulated arm without ROS, on simulation time.

`world.pick_and_place` carries a block kinematically; the ROS graph moves it with the arm:
the planned tip heights, the jerk-limited trajectories followed by position control, the
suction constraint, and the release. `SimulatedArmLink` is the RobotLink a run needs,
implemented straight on a SimWorld: waiting steps physics (1/240 s per step) with the
trajectory follower the bridge uses, joint states are read from the simulation, and the
suction and grasp sensor are the world's. No wall clock is involved, so a rollout is
deterministic and cannot be starved by a loaded machine. `SimulatedArmExecutor.execute` is
one command, from the home pose back to it; evaluating a policy with it separates what the
arm changes from what ROS timing changes.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from tvf_executor.execution import (CommandRejected, ExecutorConfig, JointReading,
                                    PickPlaceCommand, PickPlaceRun, plan_command, SuctionReply)
from tvf_executor.kinematics import PandaKinematics
from tvf_executor.parameter_files import sim_executor_config
from tvf_executor.trajectory import JointTrajectorySamples
from tvf_perception.workspace import PickPlace
from tvf_sim_bridge.trajectory_follower import JointTrajectoryCommand, TrajectoryFollower
from tvf_sim_bridge.world import SimWorld, TIME_STEP_S

# After the release the blocks settle for at least this long on the way home; the outcome is
# read once they are at rest (the graph's perception waits for the same).
SETTLE_AFTER_RUN_MAX_STEPS = 480


class SimulatedArmLink:
    """tvf_executor.execution.RobotLink on a SimWorld with a robot (module docstring)."""

    def __init__(self, world: SimWorld):
        self.world = world
        robot = world.robot
        self._names = robot.arm_joint_names
        self._follower = TrajectoryFollower(self._names, robot.joint_limits,
                                            world.joint_positions())
        self._time_s = 0.0

    def now_s(self) -> float:
        return self._time_s

    def wait_s(self, seconds: float) -> bool:
        for _ in range(max(1, int(round(seconds / TIME_STEP_S)))):
            setpoint = self._follower.sample(self._time_s)
            self.world.set_joint_targets(setpoint.positions, setpoint.velocities)
            self.world.step(1)
            self._time_s += TIME_STEP_S
        return False

    def send_trajectory(self, samples: JointTrajectorySamples) -> None:
        command = JointTrajectoryCommand(self._names, samples.times, samples.positions,
                                         samples.velocities)
        self._follower.start(command, self._time_s, self._time_s)

    def latest_joint_reading(self) -> Optional[JointReading]:
        return JointReading(self.world.joint_positions(), self._time_s)

    def call_suction(self, on: bool, timeout_s: float) -> Optional[SuctionReply]:
        world = self.world
        if not on:
            world.suction_off()
            return SuctionReply(True, 'suction off')
        if world.suction_holding() or world.suction_on():
            return SuctionReply(True, f'holding block {world.held_block_index()}')
        return SuctionReply(False, 'the suction tip touches no block')

    def wait_for_grasp(self, since_s: float, timeout_s: float) -> Optional[bool]:
        return self.world.suction_holding()


@dataclass(frozen=True)
class ArmOutcome:
    """What one command did: whether the executor's run succeeded, the phase it ended in and
    why it failed ('' on success; a rejected command never moved)."""

    succeeded: bool
    phase: str
    reason: str = ''


class SimulatedArmExecutor:
    """Runs commands on `world`'s arm with the executor's core (module docstring). Holds a
    kinematics model (its own pybullet client): close it, or use it as a context manager."""

    def __init__(self, world: SimWorld, config: Optional[ExecutorConfig] = None):
        """`config` defaults to the simulator's (tvf_executor config/params/executor_sim.yaml)."""
        if not world.has_robot:
            raise ValueError('SimulatedArmExecutor needs a SimWorld made with with_robot=True')
        self.world = world
        self.config = config if config is not None else sim_executor_config()
        self.kinematics = PandaKinematics(world.robot)
        self.sent: tuple = ()  # the samples the last command sent

    def execute(self, action: PickPlace, pick_height_m: float,
                place_height_m: float) -> ArmOutcome:
        """Plan and run one pick-and-place from where the arm is; afterwards the blocks are
        left to settle (at most SETTLE_AFTER_RUN_MAX_STEPS). A command the motion planner
        refuses moves nothing."""
        world = self.world
        link = SimulatedArmLink(world)
        command = PickPlaceCommand(action, float(pick_height_m), float(place_height_m))
        try:
            plan = plan_command(command, world.joint_positions(), self.kinematics,
                                world.workspace, self.config)
        except CommandRejected as error:
            return ArmOutcome(False, 'planning', str(error))
        run = PickPlaceRun(plan, link, world.robot.joint_limits, world.robot, self.config,
                           report_phase=lambda phase: None, kinematics=self.kinematics)
        outcome = run.execute()
        self.sent = tuple(run.sent)
        world.settle(SETTLE_AFTER_RUN_MAX_STEPS)
        return ArmOutcome(bool(outcome.succeeded), outcome.phase, outcome.reason)

    def close(self) -> None:
        self.kinematics.close()

    def __enter__(self) -> 'SimulatedArmExecutor':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def home_pose_error_rad(world: SimWorld) -> float:
    """How far (max over joints, rad) the arm is from its home pose."""
    return float(np.max(np.abs(world.joint_positions() - world.robot.home_joint_positions)))
