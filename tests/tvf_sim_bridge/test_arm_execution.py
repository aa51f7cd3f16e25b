"""The executor's pick-and-place run on the simulated arm without ROS
(tvf_sim_bridge.arm_execution): where the block ends up, what a refused or missed command
leaves unchanged, and that every sample sent stays inside the Franka limits."""

import math

import numpy as np
import pytest

from tvf_executor.trajectory import check_limits
from tvf_perception.workspace import BLOCK_SIZE_M, moved_pose, PickPlace, Pose2D, wrap_angle
from tvf_planner.runtime.planning_loop import HeightConfig
from tvf_sim_bridge.arm_execution import home_pose_error_rad, SimulatedArmExecutor
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.world import SimWorld

RELEASE_CLEARANCE_M = HeightConfig().release_clearance_m  # the planner node's


@pytest.fixture(scope='module')
def world():
    with SimWorld() as sim:
        yield sim


@pytest.fixture(scope='module')
def arm(world):
    with SimulatedArmExecutor(world) as executor:
        yield executor


def free_table_spot(world, x_range=(0.35, 0.65), y_range=(-0.2, 0.2)):
    """A point at least 8 cm from every block and stand tile."""
    occupied = np.concatenate([world.block_poses()[:, :2], world.stand_tile_poses()[:, :2]])
    for x in np.linspace(*x_range, 7):
        for y in np.linspace(*y_range, 9):
            if np.min(np.hypot(occupied[:, 0] - x, occupied[:, 1] - y)) > 0.08:
                return float(x), float(y)
    raise AssertionError('no free spot on the table')


def test_needs_a_world_with_a_robot():
    with SimWorld(with_robot=False) as bare:
        assert not bare.has_robot
        with pytest.raises(ValueError, match='with_robot=True'):
            SimulatedArmExecutor(bare)


def test_a_block_goes_where_the_command_puts_it_and_the_arm_returns_home(world, arm):
    world.reset(load_task('row'), scene_rng('row', 3))
    block = world.block_poses()[0]
    x, y = free_table_spot(world)
    action = PickPlace(Pose2D(block[0], block[1], 0.0), Pose2D(x, y, 0.6))
    others = world.block_poses()[1:]
    outcome = arm.execute(action, block[2] + 0.5 * BLOCK_SIZE_M,
                          BLOCK_SIZE_M + RELEASE_CLEARANCE_M)
    assert outcome.succeeded, outcome
    wanted = moved_pose(action, Pose2D(block[0], block[1], block[3]))
    placed = world.block_poses()[0]
    assert math.hypot(placed[0] - wanted.x, placed[1] - wanted.y) < 0.01
    assert placed[2] == pytest.approx(0.5 * BLOCK_SIZE_M, abs=2e-3)
    # A cube's yaw is only defined modulo pi/2.
    turn = wrap_angle(placed[3] - wanted.yaw)
    assert min(abs(wrap_angle(turn - k * math.pi / 2)) for k in range(-2, 3)) < math.radians(5)
    np.testing.assert_allclose(world.block_poses()[1:, :3], others[:, :3], atol=2e-3)
    assert not world.suction_holding()
    assert home_pose_error_rad(world) < 0.01
    assert arm.sent and all(check_limits(s, world.robot.joint_limits) == [] for s in arm.sent)


def test_a_refused_command_moves_nothing(world, arm):
    world.reset(load_task('row'), scene_rng('row', 5))
    before, q_before = world.block_poses(), world.joint_positions()
    block = before[0]
    action = PickPlace(Pose2D(block[0], block[1], 0.0), Pose2D(0.5, 0.0, 0.0))
    outcome = arm.execute(action, block[2] + 0.5 * BLOCK_SIZE_M, 0.5)  # above the workspace
    assert not outcome.succeeded and outcome.phase == 'planning'
    assert 'place height 0.5 m lies outside the workspace' in outcome.reason
    np.testing.assert_array_equal(world.block_poses(), before)
    np.testing.assert_array_equal(world.joint_positions(), q_before)


def test_a_pick_on_the_bare_table_misses_goes_home_and_moves_no_block(world, arm):
    world.reset(load_task('row'), scene_rng('row', 7))
    before = world.block_poses()
    x, y = free_table_spot(world)
    outcome = arm.execute(PickPlace(Pose2D(x, y, 0.0), Pose2D(0.5, 0.0, 0.0)), 0.0, 0.045)
    assert not outcome.succeeded and outcome.reason.startswith('no grasp'), outcome
    np.testing.assert_allclose(world.block_poses()[:, :3], before[:, :3], atol=1e-3)
    assert not world.suction_holding()
    assert home_pose_error_rad(world) < 0.01
