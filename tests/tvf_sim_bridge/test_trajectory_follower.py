"""The sim bridge's JointTrajectoryController stand-in (ROS-free)."""

import numpy as np
import pytest

from tvf_executor.robot import load_robot_description
from tvf_sim_bridge.trajectory_follower import JointTrajectoryCommand, TrajectoryFollower

ROBOT = load_robot_description(robot='panda')
NAMES = ROBOT.arm_joint_names
HOME = ROBOT.home_joint_positions


def _follower():
    return TrajectoryFollower(NAMES, ROBOT.joint_limits, HOME)


def _command(times, positions, velocities=None, names=NAMES):
    return JointTrajectoryCommand(joint_names=names, times_s=times, positions=positions,
                                  velocities=velocities)


def test_linear_interpolation_from_the_held_setpoint_and_holding_after_the_end():
    follower = _follower()
    goal = HOME + 0.2
    follower.start(_command([1.0], [goal]), start_time_s=10.0, now_s=9.5)
    # Before the start: the setpoint it had on arrival.
    assert follower.sample(9.9).positions == pytest.approx(HOME)
    assert follower.sample(10.0).positions == pytest.approx(HOME)
    middle = follower.sample(10.25)
    assert middle.positions == pytest.approx(HOME + 0.05)
    assert middle.velocities == pytest.approx(np.full(7, 0.2))
    assert follower.is_active(10.9) and not follower.is_active(11.0)
    end = follower.sample(12.0)
    assert end.positions == pytest.approx(goal) and np.all(end.velocities == 0)
    assert follower.goal_positions == pytest.approx(goal)


def test_cubic_interpolation_passes_the_waypoints_with_their_velocities():
    follower = _follower()
    q1, q2 = HOME + 0.1, HOME + 0.3
    v1 = np.full(7, 0.4)
    follower.start(_command([0.0, 0.5, 1.0], [HOME, q1, q2], [np.zeros(7), v1, np.zeros(7)]),
                   start_time_s=0.0, now_s=0.0)
    at = follower.sample(0.5)
    assert at.positions == pytest.approx(q1) and at.velocities == pytest.approx(v1)
    assert follower.sample(0.0).velocities == pytest.approx(np.zeros(7))
    # Numerical derivative of the positions matches the velocity setpoint.
    for t in (0.2, 0.7, 0.93):
        step = 1e-6
        slope = (follower.sample(t + step).positions - follower.sample(t - step).positions) \
            / (2 * step)
        assert slope == pytest.approx(follower.sample(t).velocities, abs=1e-5)


def test_a_partial_trajectory_moves_only_its_joints_and_a_new_one_replaces_it():
    follower = _follower()
    follower.start(_command([1.0], [[HOME[1] + 0.5]], names=(NAMES[1],)), 0.0, 0.0)
    half = follower.sample(0.5).positions
    expected = HOME.copy()
    expected[1] += 0.25
    assert half == pytest.approx(expected)
    # Replaced half way: the new one starts from the setpoint at its arrival.
    follower.start(_command([1.0], [HOME]), start_time_s=0.5, now_s=0.5)
    assert follower.sample(0.5).positions == pytest.approx(expected)
    assert follower.sample(1.0).positions == pytest.approx((expected + HOME) / 2)
    assert follower.sample(2.0).positions == pytest.approx(HOME)


@pytest.mark.parametrize('build, match', [
    (lambda: _command([0.5, 0.5], [HOME, HOME]), 'strictly increasing'),
    (lambda: _command([0.5, 0.4], [HOME, HOME]), 'strictly increasing'),
    (lambda: _command([-0.1], [HOME]), '>= 0'),
    (lambda: _command([0.5], [np.full(7, np.nan)]), 'finite'),
    (lambda: _command([np.nan], [HOME]), 'finite'),
    (lambda: _command([0.5], [HOME[:6]]), 'shape'),
    (lambda: _command([0.5], [HOME], [np.zeros(6)]), 'shape'),
    (lambda: _command([], np.zeros((0, 7))), 'at least one waypoint'),
    (lambda: _command([0.5], [HOME[:2]], names=(NAMES[0], NAMES[0])), 'more than once'),
])
def test_malformed_commands_are_rejected(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_unknown_joints_limits_and_stale_trajectories_are_rejected_without_change():
    follower = _follower()
    follower.start(_command([1.0], [HOME + 0.1]), 0.0, 0.0)
    before = follower.sample(0.5).positions
    with pytest.raises(ValueError, match='unknown joints'):
        follower.start(_command([1.0], [[0.0]], names=('finger',)), 0.2, 0.2)
    with pytest.raises(ValueError, match='joint limits'):
        follower.start(_command([1.0], [np.full(7, 3.5)]), 0.2, 0.2)
    with pytest.raises(ValueError, match='before it arrived'):
        follower.start(_command([1.0], [HOME]), start_time_s=-5.0, now_s=0.2)
    assert follower.sample(0.5).positions == pytest.approx(before)
    with pytest.raises(ValueError, match='joint limits'):
        follower.hold(np.full(7, 3.5))
    follower.hold(HOME)
    assert not follower.is_active(0.5)
    assert follower.sample(0.5).positions == pytest.approx(HOME)
