"""The real-robot defaults (ExecutorConfig(), config/params/executor.yaml) are slow enough for a
first bring-up, for both arms: the suction tip under max_tip_speed_m_s in every phase, the
last final_approach_distance_m onto the block and onto the place under
final_approach_speed_m_s, and the joints under safety_factor of their limits."""

import numpy as np
import pytest

from tvf_executor.execution import command_from_poses, ExecutorConfig, plan_command
from tvf_executor.parameter_files import executor_config, executor_parameters
from tvf_executor.trajectory import check_limits, tip_speeds
from tvf_perception.workspace import load_workspace

DEFAULTS = ExecutorConfig()
# What docs/real_cell_bringup.md promises for the shipped defaults.
DOCUMENTED_TIP_SPEED_M_S = 0.25
DOCUMENTED_FINAL_APPROACH_M_S = 0.05
COMMANDS = [  # (pick x, y, z), (place x, y, z, yaw)
    ((0.50, 0.00, 0.04), (0.50, 0.10, 0.04, 0.4)),
    ((0.30, 0.22, 0.02), (0.72, -0.22, 0.085, -2.5)),
    ((0.70, 0.20, 0.125), (0.35, -0.20, 0.045, 3.0)),
]


def test_the_shipped_parameter_file_is_the_documented_defaults():
    assert executor_config(executor_parameters()) == DEFAULTS
    assert DEFAULTS.max_tip_speed_m_s == DOCUMENTED_TIP_SPEED_M_S
    assert DEFAULTS.final_approach_speed_m_s == DOCUMENTED_FINAL_APPROACH_M_S
    assert DEFAULTS.safety_factor <= 0.5


@pytest.mark.parametrize('pick, place', COMMANDS)
def test_default_motions_stay_under_the_tip_speed_limit_in_every_phase(kinematics, pick,
                                                                       place):
    workspace = load_workspace()
    yaw = place[3]
    command = command_from_poses([pick, place[:3]], [[0, 0, 0, 1],
                                                     [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)]],
                                 '', workspace, DEFAULTS.max_tilt_rad)
    description = kinematics.description
    plan = plan_command(command, description.home_joint_positions, kinematics, workspace,
                        DEFAULTS)
    limits = description.joint_limits
    for phase in plan.phases:
        samples = phase.samples
        speeds = tip_speeds(kinematics, samples)
        # An independent measure as well: the chord between consecutive samples.
        tips = kinematics.fk_batch(samples.positions)[:, :3, 3]
        chords = np.linalg.norm(np.diff(tips, axis=0), axis=1) / np.diff(samples.times)
        assert speeds.max() <= DOCUMENTED_TIP_SPEED_M_S, (phase.name, speeds.max())
        assert chords.max() <= DOCUMENTED_TIP_SPEED_M_S, (phase.name, chords.max())
        # The joints stay within safety_factor of their velocity limits.
        assert np.all(np.abs(samples.velocities) <= DEFAULTS.safety_factor *
                      limits.velocity_max * (1 + 1e-6)), phase.name
        assert check_limits(samples, limits, require_rest_at_ends=True) == []
        assert speeds.max() > 0.3 * DOCUMENTED_TIP_SPEED_M_S or samples.duration < 1.0, \
            f'{phase.name} is needlessly slow'
    for name, goal_z in (('descend_to_pick', pick[2]), ('descend_to_place', place[2])):
        samples = plan.phase(name).samples
        tips = kinematics.fk_batch(samples.positions)[:, :3, 3]
        final = tips[:, 2] < goal_z + DEFAULTS.final_approach_distance_m - 1e-4
        assert final.sum() > 10
        assert tip_speeds(kinematics, samples)[final].max() <= DOCUMENTED_FINAL_APPROACH_M_S
