"""Tip FK / tool-down IK (tvf_executor.kinematics), on the Panda's description (its joint
limits set the numbers below); the FR3 shares the model (test at the end)."""

import os

import numpy as np
import pybullet
import pybullet_data
import pytest

from tvf_executor.execution import ExecutorConfig
from tvf_executor.kinematics import PandaKinematics, tip_rotation, tip_yaw_of, UnreachableError
from tvf_executor.robot import load_robot_description
from tvf_perception.workspace import wrap_angle

SUCTION_EXTENSION_M = 0.06


@pytest.fixture(scope='module')
def kinematics():
    with PandaKinematics(load_robot_description(robot='panda')) as panda:
        yield panda


@pytest.fixture(scope='module')
def home(kinematics):
    return kinematics.description.home_joint_positions


def assert_tip_pose(kinematics, q, position, yaw):
    pose = kinematics.fk(q)
    assert np.linalg.norm(pose[:3, 3] - position) < 1e-3
    assert pose[2, 2] < -0.9999, 'the tool must point straight down'
    assert abs(wrap_angle(tip_yaw_of(pose) - yaw)) < 1e-2
    assert kinematics.limits.positions_within(q)


def test_home_tip_is_above_the_workspace_pointing_down(kinematics, home):
    pose = kinematics.fk(home)
    # config/robots/panda.yaml: tip at about (0.21, 0, 0.32) m, above the workspace's 0.28 m.
    np.testing.assert_allclose(pose[:3, 3], [0.21, 0.0, 0.32], atol=5e-3)
    np.testing.assert_allclose(pose[:3, :3], tip_rotation(0.0), atol=1e-3)


def test_tip_is_the_suction_extension_beyond_the_urdf_grasp_target(kinematics, home):
    # The URDF's panda_grasptarget link lies 0.105 m below panda_hand: an independent
    # reference; config/robots/panda.yaml's tip is a 6 cm extension further along the tool axis.
    client = pybullet.connect(pybullet.DIRECT)
    try:
        robot = pybullet.loadURDF(
            os.path.join(pybullet_data.getDataPath(), 'franka_panda/panda.urdf'),
            useFixedBase=True, physicsClientId=client)
        names = {pybullet.getJointInfo(robot, j, physicsClientId=client)[12].decode(): j
                 for j in range(pybullet.getNumJoints(robot, physicsClientId=client))}
        rng = np.random.default_rng(3)
        limits = kinematics.limits
        for q in [home] + [rng.uniform(limits.position_min, limits.position_max)
                           for _ in range(5)]:
            for joint, value in enumerate(q):
                pybullet.resetJointState(robot, joint, value, physicsClientId=client)
            target = pybullet.getLinkState(robot, names['panda_grasptarget'],
                                           computeForwardKinematics=True,
                                           physicsClientId=client)[4]
            tip = kinematics.fk(q)
            np.testing.assert_allclose(tip[:3, 3] - SUCTION_EXTENSION_M * tip[:3, 2], target,
                                       atol=1e-6)
    finally:
        pybullet.disconnect(physicsClientId=client)


def test_turning_joint_7_spins_the_tip_about_its_axis(kinematics, home):
    turned = home.copy()
    turned[-1] -= 1.0
    a, b = kinematics.fk(home), kinematics.fk(turned)
    np.testing.assert_allclose(a[:3, 3], b[:3, 3], atol=1e-9)
    # The tool points down, so -1 rad on joint 7 is +1 rad of tip yaw.
    assert wrap_angle(tip_yaw_of(b) - tip_yaw_of(a)) == pytest.approx(1.0, abs=1e-6)


def test_ik_round_trip_across_the_workspace(kinematics, home):
    rng = np.random.default_rng(7)
    for _ in range(60):
        position = np.array([rng.uniform(0.30, 0.75), rng.uniform(-0.25, 0.25),
                             rng.uniform(0.02, 0.25)])
        # Yaws in the band joint 7 can reach from the natural posture (its range < 2 pi).
        yaw = float(wrap_angle(np.arctan2(position[1], position[0]) + rng.uniform(-1.2, 1.2)))
        q = kinematics.ik(position, yaw, home)
        assert_tip_pose(kinematics, q, position, yaw)


@pytest.mark.parametrize('x', [0.25, 0.75])
@pytest.mark.parametrize('y', [-0.25, 0.25])
@pytest.mark.parametrize('z', [0.02, ExecutorConfig().transfer_height_m])
def test_workspace_corners_are_reachable(kinematics, home, x, y, z):
    for yaw in (0.0, 0.785):
        q = kinematics.ik([x, y, z], yaw, home)
        assert_tip_pose(kinematics, q, np.array([x, y, z]), yaw)


def test_ik_from_a_nearby_seed_stays_close(kinematics, home):
    q = kinematics.ik([0.5, 0.1, 0.1], 0.3, home)
    q_next = kinematics.ik([0.5, 0.1, 0.09], 0.3, q)
    assert np.max(np.abs(q_next - q)) < 0.05


def test_wrist_turn_is_taken_modulo_two_pi_within_joint_7_limits(kinematics, home):
    # At (0.5, 0, 0.1) joint 7 is about 0.785 - yaw: yaw -2.9 needs 3.69 rad, above the
    # limit, but the same pose is reached with 3.69 - 2 pi = -2.60 rad.
    q = kinematics.ik([0.5, 0.0, 0.1], -2.9, home)
    assert q[-1] == pytest.approx(3.685 - 2 * np.pi, abs=0.02)
    assert_tip_pose(kinematics, q, np.array([0.5, 0.0, 0.1]), -2.9)
    np.testing.assert_allclose(kinematics.ik([0.5, 0.0, 0.1], -2.9 + 2 * np.pi, home), q,
                               atol=1e-4)
    # Yaw -2.5 needs 3.29 or -3.00 rad: both outside [-2.8973, 2.8973].
    with pytest.raises(UnreachableError, match='joint 7'):
        kinematics.ik([0.5, 0.0, 0.1], -2.5, home)


def test_far_target_is_unreachable_with_its_position_error(kinematics, home):
    with pytest.raises(UnreachableError, match=r'position error \d+\.\d+ mm'):
        kinematics.ik([1.2, 0.0, 0.1], 0.0, home)
    assert issubclass(UnreachableError, ValueError)


def test_target_needing_joint_4_beyond_its_limit_is_rejected(kinematics, home):
    # Close to the base the elbow must fold beyond joint 4's minimum (-3.0718 rad); the
    # pybullet solver's soft limits return it anyway, and ik must refuse it.
    with pytest.raises(UnreachableError, match=r'joint 4 \(fer_joint4\) at -3\.\d+ rad is '
                                               r'0\.\d+ rad below its minimum -3\.0718'):
        kinematics.ik([0.2, 0.0, 0.2], 0.0, home)


def test_near_base_strip_of_the_workspace_is_unreachable_pointing_down(kinematics, home):
    # A known limitation: the middle of the workspace edge nearest the robot, at low
    # heights, needs joint 4 folded beyond its limit with the tool pointing down.
    with pytest.raises(UnreachableError, match='joint 4'):
        kinematics.ik([0.25, 0.0, 0.10], 0.785, home)


def test_bad_inputs_raise_value_error(kinematics, home):
    with pytest.raises(ValueError, match='tip position'):
        kinematics.ik([0.5, 0.0], 0.0, home)
    with pytest.raises(ValueError, match='seed'):
        kinematics.ik([0.5, 0.0, 0.1], 0.0, home[:6])
    with pytest.raises(ValueError, match='yaw'):
        kinematics.ik([0.5, 0.0, 0.1], float('nan'), home)
    with pytest.raises(ValueError, match='joint positions'):
        kinematics.fk([0.0] * 6)


def test_closed_kinematics_refuses_work():
    panda = PandaKinematics()
    panda.close()
    with pytest.raises(RuntimeError, match='closed'):
        panda.fk(np.zeros(7))
    panda.close()


def test_the_fr3_uses_the_same_model_under_its_own_names_and_limits(kinematics, home):
    fr3 = load_robot_description(robot='fr3')
    assert fr3.arm_joint_names == tuple(f'fr3_joint{j}' for j in range(1, 8))
    assert fr3.robot_type == 'fr3'
    with PandaKinematics(fr3) as model:
        np.testing.assert_allclose(model.fk(home), kinematics.fk(home), atol=1e-12)
        # Joint 6 of the FR3 cannot go below 0.5445 rad (the Panda's: -0.0175 rad).
        low_wrist = home.copy()
        low_wrist[5] = 0.3
        assert kinematics.limits.positions_within(low_wrist)
        assert not model.limits.positions_within(low_wrist)
