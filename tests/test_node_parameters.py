"""Each node's parameters are the fields of its parameter dataclasses: every key of its
parameter files is one (a misspelt or retired key fails here, without ROS), each dataclass
refuses a bad value with one line naming the parameter, and the node declares exactly those
fields, read-only or dynamic as the node has them, each with its own type."""

from dataclasses import fields
import math

import pytest
from rclpy.parameter import Parameter

from tests.ros_fixtures import RosHarness
from tvf_executor.execution import ExecutorConfig
from tvf_executor.executor_node import ExecutorNode, ExecutorNodeParameters
from tvf_perception.config_files import load_parameter_file, package_config_path
from tvf_perception.perception_node import PerceptionNode, PerceptionParameters
from tvf_planner.nodes.commanding import CellParameters
from tvf_planner.nodes.planner_node import PlannerNode, PlannerParameters, PlannerTopics
from tvf_planner.nodes.teleop_node import (TeleopDynamicParameters, TeleopNode,
                                           TeleopParameters, TeleopTopics)
from tvf_planner.runtime.planning_loop import HeightConfig
from tvf_sim_bridge.sim_bridge_node import (SimBridgeDynamicParameters, SimBridgeNode,
                                            SimBridgeParameters)

# node: (its parameter files, its read-only dataclasses, its dynamic ones)
NODES = {
    'perception': ('tvf_perception/config/params/perception*.yaml',
                   (PerceptionParameters,), ()),
    'sim_bridge': ('tvf_sim_bridge/config/params/sim_bridge*.yaml',
                   (SimBridgeParameters,), (SimBridgeDynamicParameters,)),
    # Every executor parameter is declared without a read-only descriptor.
    'executor': ('tvf_executor/config/params/executor*.yaml',
                 (), (ExecutorConfig, ExecutorNodeParameters)),
    'planner': ('tvf_planner/config/params/planner*.yaml',
                (PlannerParameters, PlannerTopics, HeightConfig, CellParameters), ()),
    'teleop': ('tvf_planner/config/params/teleop*.yaml',
               (TeleopParameters, TeleopTopics, HeightConfig, CellParameters),
               (TeleopDynamicParameters,)),
}
CALIBRATION = str(package_config_path('tvf_sim_bridge', 'sim_cameras.yaml'))


def _field_names(*dataclasses) -> set:
    return {field.name for dataclass in dataclasses for field in fields(dataclass)}


@pytest.mark.parametrize('node', sorted(NODES))
def test_every_key_of_a_parameter_file_is_a_field_of_the_nodes_dataclasses(node, repo_root):
    pattern, read_only, dynamic = NODES[node]
    files = sorted(repo_root.glob(pattern))
    assert files, pattern
    names = _field_names(*read_only, *dynamic)
    for path in files:
        unknown = set(load_parameter_file(path, node)) - names
        assert not unknown, f'{path.relative_to(repo_root)}: no such parameter {sorted(unknown)}'


@pytest.mark.parametrize('node', sorted(NODES))
def test_a_nodes_dataclasses_share_no_parameter_name(node):
    _, read_only, dynamic = NODES[node]
    dataclasses = read_only + dynamic
    assert sum(len(fields(d)) for d in dataclasses) == len(_field_names(*dataclasses))


BAD_VALUES = [
    (PerceptionParameters, {'calibration_file': ''}, 'parameter calibration_file is required'),
    (PerceptionParameters, {'reliable_images': 1}, 'parameter reliable_images must be a bool'),
    (PerceptionParameters, {'robust_fusion': 'yes'}, 'parameter robust_fusion must be a bool'),
    (PerceptionParameters, {'self_check_on_start': None},
     'parameter self_check_on_start must be a bool'),
    (PerceptionParameters, {'sync_tolerance_s': -0.01},
     r'parameter sync_tolerance_s must be a finite number >= 0, got -0.01'),
    (PerceptionParameters, {'hand_pose_tolerance_s': math.nan},
     'parameter hand_pose_tolerance_s must be a finite number >= 0'),
    (PerceptionParameters, {'camera_info_grace_s': math.inf},
     'parameter camera_info_grace_s must be a finite number >= 0'),
    (PerceptionParameters, {'temporal_frames': 2.0},
     'parameter temporal_frames must be an integer, got 2.0'),
    (PerceptionParameters, {'temporal_frames': True},
     'parameter temporal_frames must be an integer, got True'),
    (SimBridgeParameters, {'robot': 'ur5'}, r"parameter robot must be one of \[.*'panda'"),
    (SimBridgeParameters, {'camera_rate_hz': -1.0}, 'parameter camera_rate_hz must be a finite'),
    (SimBridgeParameters, {'joint_state_rate_hz': 0.0},
     'parameter joint_state_rate_hz must be a finite rate > 0'),
    (SimBridgeParameters, {'suction_state_rate_hz': math.nan},
     'parameter suction_state_rate_hz must be a finite rate'),
    (SimBridgeParameters, {'max_camera_duty': 0.0},
     r'parameter max_camera_duty must be a finite number in \(0, 1\]'),
    (SimBridgeParameters, {'max_camera_duty': 1.5},
     r'parameter max_camera_duty must be a finite number in \(0, 1\]'),
    (SimBridgeParameters, {'max_catch_up_s': 0.0},
     'parameter max_catch_up_s must be a finite number > 0'),
    (SimBridgeDynamicParameters, {'task': 'no-such-task'},
     r'parameter task: .*unknown task.*\(a spec file goes in parameter task_file\)'),
    (SimBridgeDynamicParameters, {'task_file': 3},
     'parameter task_file must be a path string, got int'),
    (SimBridgeDynamicParameters, {'task_file': '/no/such/task.yaml'}, 'parameter task_file: '),
    (SimBridgeDynamicParameters, {'seed': -1}, 'parameter seed must be an integer >= 0'),
    (SimBridgeDynamicParameters, {'seed': True}, 'parameter seed must be an integer >= 0'),
    (SimBridgeDynamicParameters, {'depth_encoding': '16UC3'},
     'parameter depth_encoding must be one of'),
    (SimBridgeDynamicParameters, {'silent': 'no'}, 'parameter silent must be a bool'),
    (ExecutorNodeParameters, {'status_period_s': 0.0},
     'parameter status_period_s must be positive, got 0.0'),
    (ExecutorNodeParameters, {'robot': 'ur5'}, 'parameter robot must be one of'),
    (PlannerParameters, {'policy': 'tvf-huge'},
     r"parameter policy must be one of \[.*'tvf-large'.*\], got 'tvf-huge'"),
    (PlannerParameters, {'decide_period_s': 0.0},
     'parameter decide_period_s must be positive, got 0.0'),
    (PlannerParameters, {'torch_threads': -1},
     r'parameter torch_threads must be an integer >= 0 \(0: one per core\), got -1'),
    (PlannerParameters, {'torch_threads': 1.5}, 'parameter torch_threads must be an integer'),
    (TeleopParameters, {}, r'parameter output_dir \(the dataset root folder\) is required'),
    (TeleopDynamicParameters, {'place_yaw_deg': 'ninety'},
     "parameter place_yaw_deg must be a finite number, got 'ninety'"),
    (TeleopDynamicParameters, {'max_image_age_s': 0},
     'parameter max_image_age_s must be positive, got 0'),
]


@pytest.mark.parametrize('dataclass, values, message', BAD_VALUES,
                         ids=lambda item: getattr(item, '__name__', None) or str(item)[:30])
def test_a_parameter_dataclass_refuses_a_bad_value_in_one_line(dataclass, values, message):
    if dataclass is PerceptionParameters:
        values = {'calibration_file': CALIBRATION, **values}
    with pytest.raises(ValueError, match=message) as error:
        dataclass(**values)
    assert '\n' not in str(error.value)


def test_the_boundary_values_are_accepted():
    PerceptionParameters(calibration_file=CALIBRATION, sync_tolerance_s=0.0,
                         hand_pose_tolerance_s=0.0, camera_info_grace_s=0.0)
    SimBridgeParameters(camera_rate_hz=0.0, suction_state_rate_hz=0.0, max_camera_duty=1.0)
    SimBridgeDynamicParameters(task_file='', seed=0, depth_encoding='16UC1', silent=True)


def _nodes(ros, tmp_path):
    yield 'perception', PerceptionNode(context=ros.context, parameter_overrides=[
        Parameter('calibration_file', value=CALIBRATION), Parameter('robot', value='panda')])
    yield 'sim_bridge', SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter('camera_rate_hz', value=0.0)])
    yield 'executor', ExecutorNode(context=ros.context)
    yield 'planner', PlannerNode(context=ros.context, parameter_overrides=[
        Parameter('policy', value='oracle')])
    yield 'teleop', TeleopNode(context=ros.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('task', value='tower')])


@pytest.mark.ros
def test_each_node_declares_its_dataclass_fields_read_only_or_dynamic_with_their_types(
        tmp_path):
    with RosHarness() as ros:
        for name, node in _nodes(ros, tmp_path):
            ros.add_node(node)
            _, read_only, dynamic = NODES[name]
            declared = set(node._parameters) - {'use_sim_time', 'start_type_description_service'}
            assert declared == _field_names(*read_only, *dynamic), name
            for parameter in sorted(declared):
                descriptor = node.describe_parameter(parameter)
                assert descriptor.name == parameter, (name, parameter)
                assert descriptor.read_only == (parameter in _field_names(*read_only)), \
                    (name, parameter)
                assert descriptor.type == node.get_parameter(parameter).type_.value, \
                    (name, parameter)
