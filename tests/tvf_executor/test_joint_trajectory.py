"""Ruckig joint motions, their samples, the limit checker and Cartesian lines."""

import numpy as np
import pytest

from tvf_executor.kinematics import UnreachableError
from tvf_executor.trajectory import (check_limits, JointTrajectorySamples, line_deviation_m,
                                     plan_cartesian_line, plan_joint_motion, TrajectoryError)


@pytest.fixture(scope='module')
def limits(robot):
    return robot.joint_limits


def random_configurations(limits, rng, count):
    # Keep a small margin so that the pairs are valid starts and goals.
    span = limits.position_max - limits.position_min
    return [rng.uniform(limits.position_min + 0.01 * span, limits.position_max - 0.01 * span)
            for _ in range(count)]


def kinds(violations):
    return {message.split(':')[0] for message in violations}


@pytest.mark.parametrize('straight_line', [False, True])
def test_motion_is_rest_to_rest_between_the_targets_within_limits(limits, straight_line):
    rng = np.random.default_rng(11)
    configurations = random_configurations(limits, rng, 12)
    for q_start, q_goal in zip(configurations[::2], configurations[1::2]):
        samples = plan_joint_motion(q_start, q_goal, limits, dt=0.01,
                                    straight_line=straight_line)
        np.testing.assert_allclose(samples.positions[0], q_start, atol=1e-12)
        np.testing.assert_array_equal(samples.positions[-1], q_goal)
        for k in (0, -1):
            np.testing.assert_allclose(samples.velocities[k], 0.0, atol=1e-9)
            np.testing.assert_allclose(samples.accelerations[k], 0.0, atol=1e-9)
        assert samples.times[0] == 0.0
        steps = np.diff(samples.times)
        np.testing.assert_allclose(steps[:-1], 0.01, atol=1e-9)
        assert 0.005 <= steps[-1] < 0.015
        assert check_limits(samples, limits, require_rest_at_ends=True) == []
        # The safety factor 0.9 keeps every sample clear of the real limits.
        assert np.all(np.abs(samples.velocities) <= 0.9 * limits.velocity_max * (1 + 1e-9))
        assert np.all(np.abs(samples.accelerations)
                      <= 0.9 * limits.acceleration_max * (1 + 1e-9))
        if straight_line:
            delta = q_goal - q_start
            fraction = (samples.positions - q_start) @ delta / (delta @ delta)
            np.testing.assert_allclose(samples.positions,
                                       q_start + fraction[:, None] * delta, atol=1e-9)
            assert np.all(np.diff(fraction) >= -1e-12)


def test_motion_is_time_optimal_for_a_single_joint(limits):
    # One joint, long move: cruise at 0.9 * v_max for most of it.
    q_start = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    q_goal = q_start.copy()
    q_goal[0] = 2.0
    samples = plan_joint_motion(q_start, q_goal, limits)
    v = 0.9 * limits.velocity_max[0]
    a = 0.9 * limits.acceleration_max[0]
    # Lower bound: a trapezoid with infinite jerk; jerk adds a little.
    lower = 2.0 / v + v / a
    assert lower <= samples.duration <= lower + 0.05
    assert np.max(np.abs(samples.velocities[:, 0])) == pytest.approx(v, rel=1e-6)


def test_zero_length_motion_is_one_sample(limits):
    q = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    samples = plan_joint_motion(q, q, limits)
    assert samples.num_samples == 1 and samples.duration == 0.0


def test_targets_outside_the_position_limits_are_rejected(limits):
    q = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    bad = q.copy()
    bad[3] = 0.0
    with pytest.raises(TrajectoryError, match='goal configuration.*joint 4'):
        plan_joint_motion(q, bad, limits)
    with pytest.raises(TrajectoryError, match='start configuration'):
        plan_joint_motion(bad, q, limits)
    with pytest.raises(ValueError, match='safety_factor'):
        plan_joint_motion(q, q, limits, safety_factor=1.5)
    with pytest.raises(ValueError, match='dt'):
        plan_joint_motion(q, q, limits, dt=0.0)


@pytest.fixture(scope='module')
def valid_samples(limits):
    q_start = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.5])
    q_goal = np.array([0.8, 0.2, -0.4, -1.2, 0.3, 2.0, -0.5])
    samples = plan_joint_motion(q_start, q_goal, limits)
    assert check_limits(samples, limits) == []
    return samples


def modified(samples, **arrays):
    fields = {name: getattr(samples, name).copy()
              for name in ('times', 'positions', 'velocities', 'accelerations')}
    fields.update(arrays)
    return JointTrajectorySamples(**fields)


def test_check_limits_catches_a_position_violation(limits, valid_samples):
    positions = valid_samples.positions.copy()
    positions[:, 3] = np.minimum(positions[:, 3] + 2.0, limits.position_max[3] + 0.01)
    found = check_limits(modified(valid_samples, positions=positions), limits)
    assert 'position' in kinds(found)
    bound = f'above its limit {limits.position_max[3]:.6g}'
    assert any('joint 4' in m and bound in m for m in found)


def test_check_limits_catches_a_velocity_violation(limits, valid_samples):
    velocities = valid_samples.velocities.copy()
    k = valid_samples.num_samples // 2
    velocities[k, 1] = 1.01 * limits.velocity_max[1]
    found = check_limits(modified(valid_samples, velocities=velocities), limits)
    assert f'velocity: joint 2 at t={valid_samples.times[k]:.4f} s (sample {k})' in \
        ' '.join(found)


def test_check_limits_catches_a_position_jump_as_velocity(limits, valid_samples):
    # The sampled velocities are fine, but one position jumps 0.1 rad in 10 ms and back.
    positions = valid_samples.positions.copy()
    k = valid_samples.num_samples // 3
    positions[k, 2] += 0.1
    found = check_limits(modified(valid_samples, positions=positions), limits)
    assert kinds(found) == {'finite-difference velocity'}
    assert len(found) == 2 and all('joint 3' in m for m in found)


def test_check_limits_catches_an_acceleration_violation(limits, valid_samples):
    accelerations = valid_samples.accelerations.copy()
    accelerations[5, 6] = -1.05 * limits.acceleration_max[6]
    found = check_limits(modified(valid_samples, accelerations=accelerations), limits)
    bound = f'below its limit {-limits.acceleration_max[6]:.6g}'
    assert any(m.startswith('acceleration: joint 7') and bound in m for m in found)


def test_check_limits_catches_a_jerk_violation(limits):
    # Accelerations within limits that flip sign every millisecond: only jerk breaks.
    count = 50
    times = np.arange(count) * 1e-3
    accelerations = np.zeros((count, 7))
    accelerations[:, 0] = 5.0 * (-1.0) ** np.arange(count)
    positions = np.tile([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0], (count, 1))
    samples = JointTrajectorySamples(times, positions, np.zeros((count, 7)), accelerations)
    found = check_limits(samples, limits)
    assert kinds(found) == {'jerk'}
    assert len(found) == count - 1
    assert all('joint 1' in m for m in found)


def test_check_limits_rest_requirement(limits, valid_samples):
    velocities = valid_samples.velocities.copy()
    velocities[-1, 0] = 0.1
    samples = modified(valid_samples, velocities=velocities)
    assert not any(m.startswith('rest') for m in check_limits(samples, limits))
    assert any(m.startswith('rest: velocity at the end')
               for m in check_limits(samples, limits, require_rest_at_ends=True))


def test_samples_validate_and_concatenate(limits, valid_samples):
    with pytest.raises(ValueError, match='strictly increasing'):
        modified(valid_samples, times=np.zeros(valid_samples.num_samples))
    with pytest.raises(ValueError, match='positions'):
        modified(valid_samples, positions=valid_samples.positions[:, :6])
    back = plan_joint_motion(valid_samples.final_positions, valid_samples.start_positions,
                             limits)
    both = JointTrajectorySamples.concatenate([valid_samples, back])
    assert both.num_samples == valid_samples.num_samples + back.num_samples - 1
    assert both.duration == pytest.approx(valid_samples.duration + back.duration)
    assert check_limits(both, limits, require_rest_at_ends=True) == []
    with pytest.raises(ValueError, match='does not start where'):
        JointTrajectorySamples.concatenate([valid_samples, valid_samples])
    with pytest.raises(ValueError, match='read-only'):
        both.positions[0, 0] = 1.0


def test_line_deviation():
    points = np.array([[0.0, 0.0, 0.5], [0.0, 0.1, 0.5], [0.0, 0.0, 2.0]])
    np.testing.assert_allclose(
        line_deviation_m(points, np.zeros(3), np.array([0.0, 0.0, 1.0])), [0.0, 0.1, 1.0])


@pytest.mark.parametrize('x, y, z', [(0.3, -0.2, 0.02), (0.5, 0.0, 0.05), (0.74, 0.24, 0.15)])
def test_vertical_line_stays_straight_and_ends_at_the_goal(kinematics, limits, x, y, z):
    home = kinematics.description.home_joint_positions
    q_above = kinematics.ik([x, y, z + 0.10], 0.4, home)
    samples = plan_cartesian_line(kinematics, q_above, [x, y, z], limits)
    poses = kinematics.fk_batch(samples.positions)
    assert np.max(line_deviation_m(poses[:, :3, 3], np.array([x, y, z + 0.1]),
                                   np.array([x, y, z]))) <= 0.005
    assert np.linalg.norm(poses[-1, :3, 3] - [x, y, z]) < 1e-3
    assert np.all(poses[:, 2, 2] < np.cos(np.pi - 0.05))
    assert check_limits(samples, limits, require_rest_at_ends=True) == []
    # Time-optimal, not crawling: 10 cm takes well under 2 s.
    assert samples.duration < 2.0


def test_line_turning_the_wrist_ends_at_the_new_yaw(kinematics, limits):
    home = kinematics.description.home_joint_positions
    q_start = kinematics.ik([0.4, -0.1, 0.2], 0.0, home)
    samples = plan_cartesian_line(kinematics, q_start, [0.6, 0.1, 0.2], limits,
                                  tip_yaw_goal=1.5, max_deviation_m=0.02)
    end = kinematics.fk(samples.final_positions)
    assert np.arctan2(end[1, 0], end[0, 0]) == pytest.approx(1.5, abs=1e-2)
    assert check_limits(samples, limits, require_rest_at_ends=True) == []


def test_line_through_an_unreachable_region_is_rejected(kinematics, limits):
    home = kinematics.description.home_joint_positions
    q_start = kinematics.ik([0.6, 0.0, 0.2], 0.0, home)
    with pytest.raises(UnreachableError):
        plan_cartesian_line(kinematics, q_start, [1.2, 0.0, 0.2], limits)
