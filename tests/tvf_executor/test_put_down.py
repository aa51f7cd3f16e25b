"""Putting a held block down after an abort: the free spot (tvf_executor.put_down) and the
motion (motion.plan_put_down)."""

import numpy as np
import pytest

from tvf_executor.kinematics import PandaKinematics, tip_yaw_of
from tvf_executor.motion import MotionRejected, plan_put_down
from tvf_executor.put_down import nearest_free_spot, NoFreeSpot
from tvf_executor.robot import load_robot_description, ROBOTS
from tvf_executor.trajectory import check_limits
from tvf_perception.workspace import load_workspace

WORKSPACE = load_workspace()


def table(value=0.0):
    return np.full(WORKSPACE.shape, value, dtype=np.float32)


def put_block(heights, x, y, size=0.04, height=0.04, grid=WORKSPACE):
    xs, ys = grid.pixel_to_world(*np.indices(heights.shape))
    heights[(np.abs(xs - x) < size / 2) & (np.abs(ys - y) < size / 2)] = height
    return heights


def test_on_an_empty_table_the_spot_is_right_below():
    x, y = nearest_free_spot(table(), WORKSPACE, (0.5, 0.05))
    assert np.hypot(x - 0.5, y - 0.05) <= WORKSPACE.pixel_size_m


def test_the_spot_keeps_clear_of_blocks_and_of_the_workspace_edge():
    heights = put_block(table(), 0.5, 0.05)
    x, y = nearest_free_spot(heights, WORKSPACE, (0.5, 0.05), footprint_m=0.06)
    # Its 6 cm square holds no cell of the 4 cm block: at least 5 cm from its centre in x or y.
    assert max(abs(x - 0.5), abs(y - 0.05)) >= 0.05 - 1e-9
    assert max(abs(x - 0.5), abs(y - 0.05)) <= 0.05 + 2 * WORKSPACE.pixel_size_m
    x, y = nearest_free_spot(table(), WORKSPACE, (0.9, 0.4), edge_margin_m=0.03)
    assert WORKSPACE.contains(x, y, margin_m=0.03)
    assert x == pytest.approx(WORKSPACE.x_max - 0.03, abs=WORKSPACE.pixel_size_m)


def test_no_data_counts_as_occupied_and_a_full_table_is_refused():
    heights = table()
    heights[:, : WORKSPACE.cols // 2] = np.nan
    x, y = nearest_free_spot(heights, WORKSPACE, (0.5, 0.2))
    assert y < 0.0 - 0.03 + 1e-9  # only the half with data (low y: high columns) is free
    with pytest.raises(NoFreeSpot, match='is free'):
        nearest_free_spot(table(0.05), WORKSPACE, (0.5, 0.0))
    with pytest.raises(NoFreeSpot, match='does not fit'):
        nearest_free_spot(np.zeros((7, 9)), WORKSPACE, (0.5, 0.0))


def test_a_coarser_heightmap_maps_to_the_same_world():
    coarse = WORKSPACE.scaled(2)
    heights = put_block(np.zeros(coarse.shape, dtype=np.float32), 0.5, 0.05, grid=coarse)
    x, y = nearest_free_spot(heights, WORKSPACE, (0.5, 0.05))
    assert max(abs(x - 0.5), abs(y - 0.05)) >= 0.05 - 1e-9


@pytest.mark.parametrize('robot', ROBOTS)
def test_put_down_from_mid_transfer_lowers_the_block_onto_the_spot(robot):
    description = load_robot_description(robot=robot)
    with PandaKinematics(description) as kinematics:
        held = kinematics.ik([0.55, 0.05, 0.2], 0.7, description.home_joint_positions)
        plan = plan_put_down(held, (0.45, -0.1), 0.045, kinematics, description.joint_limits,
                             WORKSPACE, transfer_height_m=0.2,
                             q_home=description.home_joint_positions,
                             max_tip_speed_m_s=0.25, final_approach_distance_m=0.03,
                             final_approach_speed_m_s=0.05)
        assert plan.phase_names == ('put_down_lift', 'put_down_transfer', 'put_down',
                                    'put_down_retreat', 'home')
        assert [p.suction_after for p in plan.phases] == [None, None, False, None, None]
        released = kinematics.fk(plan.phase('put_down').samples.final_positions)
        np.testing.assert_allclose(released[:3, 3], [0.45, -0.1, 0.045], atol=1e-3)
        assert tip_yaw_of(released) == pytest.approx(0.7, abs=1e-2)  # the block does not turn
        for phase in plan.phases:
            assert check_limits(phase.samples, description.joint_limits,
                                require_rest_at_ends=True) == []
        # Never below the travel height before it is above the spot.
        transfer = kinematics.fk_batch(plan.phase('put_down_transfer').samples.positions)
        assert transfer[:, 2, 3].min() >= 0.2 - 0.02
        with pytest.raises(MotionRejected, match='outside the workspace'):
            plan_put_down(held, (0.9, 0.0), 0.045, kinematics, description.joint_limits,
                          WORKSPACE)
