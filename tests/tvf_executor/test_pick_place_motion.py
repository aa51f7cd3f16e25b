"""Pick-and-place motion plans (tvf_executor.motion)."""

import numpy as np
import pytest

from tvf_executor.kinematics import tip_yaw_of
from tvf_executor.motion import MotionRejected, plan_pick_place
from tvf_executor.trajectory import check_limits, JointTrajectorySamples
from tvf_perception.workspace import load_workspace, PickPlace, Pose2D, wrap_angle

PHASES = ('approach', 'descend_to_pick', 'lift', 'transfer', 'descend_to_place', 'retreat',
          'home')


@pytest.fixture(scope='module')
def workspace():
    return load_workspace()


def plan(kinematics, workspace, action, pick_z, place_z, **options):
    description = kinematics.description
    return plan_pick_place(action, pick_z, place_z, description.home_joint_positions,
                           kinematics, description.joint_limits, workspace, **options)


ACTIONS = [
    (PickPlace(Pose2D(0.40, -0.15, 0.0), Pose2D(0.60, 0.10, 0.5)), 0.04, 0.085),
    (PickPlace(Pose2D(0.70, 0.20, 0.0), Pose2D(0.35, -0.20, -3.1)), 0.125, 0.045),
    (PickPlace(Pose2D(0.30, 0.24, 0.0), Pose2D(0.74, -0.24, np.pi / 2)), 0.02, 0.085),
    (PickPlace(Pose2D(0.55, 0.00, 0.3), Pose2D(0.55, 0.05, 0.3 + 3.1)), 0.045, 0.045),
]


@pytest.mark.parametrize('action, pick_z, place_z', ACTIONS)
def test_plan_reaches_pick_and_place_and_turns_the_wrist(kinematics, workspace, action,
                                                         pick_z, place_z):
    description = kinematics.description
    home = description.home_joint_positions
    result = plan(kinematics, workspace, action, pick_z, place_z, q_home=home)
    assert result.phase_names == PHASES
    assert [p.suction_after for p in result.phases] == [None, True, None, None, False, None,
                                                        None]
    np.testing.assert_allclose(result.phases[0].samples.positions[0], home, atol=1e-12)
    np.testing.assert_array_equal(result.final_positions, home)
    whole = JointTrajectorySamples.concatenate([p.samples for p in result.phases])
    assert whole.duration == pytest.approx(result.duration)
    for phase in result.phases:
        assert check_limits(phase.samples, description.joint_limits,
                            require_rest_at_ends=True) == []
    picked = kinematics.fk(result.phase('descend_to_pick').samples.final_positions)
    placed = kinematics.fk(result.phase('descend_to_place').samples.final_positions)
    assert np.linalg.norm(picked[:3, 3] - [action.pick.x, action.pick.y, pick_z]) < 1e-3
    assert np.linalg.norm(placed[:3, 3] - [action.place.x, action.place.y, place_z]) < 1e-3
    # The held block turns with the tool: by exactly place.yaw - pick.yaw.
    turn = wrap_angle(action.place.yaw - action.pick.yaw)
    assert wrap_angle(tip_yaw_of(placed) - tip_yaw_of(picked) - turn) == pytest.approx(
        0.0, abs=1e-2)
    # While holding the block the tip never goes below the lower of pick and place.
    for name in ('lift', 'transfer'):
        tip_z = kinematics.fk_batch(result.phase(name).samples.positions)[:, 2, 3]
        assert tip_z.min() >= min(pick_z, place_z) - 1e-3
    # Descents and lifts are vertical lines (within 5 mm).
    for name, xy in (('descend_to_pick', action.pick), ('lift', action.pick),
                     ('descend_to_place', action.place), ('retreat', action.place)):
        tips = kinematics.fk_batch(result.phase(name).samples.positions)[:, :3, 3]
        assert np.max(np.hypot(tips[:, 0] - xy.x, tips[:, 1] - xy.y)) <= 5e-3


@pytest.mark.parametrize('transfer_height', [0.0, 0.2, 0.3])
def test_the_held_block_travels_no_lower_than_the_transfer_height(kinematics, workspace,
                                                                  transfer_height):
    action = PickPlace(Pose2D(0.40, -0.15, 0.0), Pose2D(0.60, 0.15, 0.5))
    result = plan(kinematics, workspace, action, 0.04, 0.045,
                  transfer_height_m=transfer_height)
    travel = max(0.045 + 0.10, transfer_height)
    for name in ('lift', 'transfer'):
        tip_z = kinematics.fk_batch(result.phase(name).samples.positions)[:, 2, 3]
        assert tip_z[-1] == pytest.approx(travel, abs=1e-3)
    transfer = kinematics.fk_batch(result.phase('transfer').samples.positions)[:, 2, 3]
    assert transfer.min() >= travel - 5e-3  # the line's own deviation allowance


def test_a_negative_transfer_height_is_refused(kinematics, workspace):
    action = PickPlace(Pose2D(0.40, -0.15, 0.0), Pose2D(0.60, 0.15, 0.5))
    with pytest.raises(MotionRejected, match='transfer_height_m must be >= 0'):
        plan(kinematics, workspace, action, 0.04, 0.045, transfer_height_m=-0.1)


def test_plan_without_home_ends_above_the_place(kinematics, workspace):
    action = PickPlace(Pose2D(0.45, 0.1, 0.0), Pose2D(0.5, -0.1, 1.0))
    result = plan(kinematics, workspace, action, 0.04, 0.04, approach_height_m=0.08)
    assert result.phase_names == PHASES[:-1]
    end = kinematics.fk(result.final_positions)[:3, 3]
    np.testing.assert_allclose(end, [0.5, -0.1, 0.12], atol=1e-3)


def test_given_pick_yaw_is_used(kinematics, workspace):
    action = PickPlace(Pose2D(0.5, 0.0, 0.0), Pose2D(0.5, 0.1, 0.4))
    result = plan(kinematics, workspace, action, 0.04, 0.04, pick_tip_yaw=0.2)
    picked = kinematics.fk(result.phase('descend_to_pick').samples.final_positions)
    assert tip_yaw_of(picked) == pytest.approx(0.2, abs=1e-2)
    assert result.place_tip_yaw == pytest.approx(0.6)


@pytest.mark.parametrize('action, pick_z, place_z, reason', [
    (PickPlace(Pose2D(0.80, 0.0, 0.0), Pose2D(0.5, 0.0, 0.0)), 0.04, 0.04,
     'pick position .* outside the workspace'),
    (PickPlace(Pose2D(0.5, 0.0, 0.0), Pose2D(0.5, -0.26, 0.0)), 0.04, 0.04,
     'place position .* outside the workspace'),
    (PickPlace(Pose2D(0.5, 0.0, 0.0), Pose2D(0.5, 0.1, 0.0)), -0.01, 0.04,
     'pick height'),
    (PickPlace(Pose2D(0.5, 0.0, 0.0), Pose2D(0.5, 0.1, 0.0)), 0.04, 0.30, 'place height'),
    (PickPlace(Pose2D(0.5, 0.0, float('nan')), Pose2D(0.5, 0.1, 0.0)), 0.04, 0.04,
     'not finite'),
    # Inside the workspace but unreachable pointing down (joint 4 would fold too far).
    (PickPlace(Pose2D(0.25, 0.0, 0.0), Pose2D(0.5, 0.1, 0.0)), 0.04, 0.04, 'joint 4'),
])
def test_bad_actions_are_rejected_with_a_reason(kinematics, workspace, action, pick_z,
                                                place_z, reason):
    with pytest.raises(MotionRejected, match=reason):
        plan(kinematics, workspace, action, pick_z, place_z)
    assert issubclass(MotionRejected, ValueError)
