"""tvf-demo's readiness: the goal is captured from a map taken after the goal was shown,
also when the planner has no map yet or only an older one (its driver and a real
planner_node in-process, a probe node standing in for perception), and the protocols'
step limits."""

import os
import random
from xml.etree import ElementTree

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import Image

from tvf_perception import ros_interfaces
from tvf_perception.image_messages import array_to_image
from tvf_planner.nodes.planner_node import PlannerNode
from tvf_sim_bridge.tools.demo import (capture_goal, DemoDriver, DemoError, domain_in_use,
                                       FASTDDS_PROFILE_VARIABLE, protocol_limits,
                                       ProtocolLimits, ros_environment)

pytestmark = pytest.mark.ros

NS = 1_000_000_000


class MapProbe:
    """Publishes height-map pairs on the perception topics: `publish(stamp_ns)` once, or
    every `period_s` from `start_after_s` on (stamped now) once `stream` is called."""

    def __init__(self, node, workspace):
        self.node = node
        self.workspace = workspace
        latched = ros_interfaces.LATCHED_QOS
        self.color = node.create_publisher(Image, ros_interfaces.HEIGHTMAP_COLOR_TOPIC, latched)
        self.height = node.create_publisher(Image, ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC,
                                            latched)
        self.published = []

    def publish(self, stamp_ns: int) -> None:
        stamp = Time(nanoseconds=stamp_ns).to_msg()
        frame = self.workspace.frame_id
        height = np.zeros(self.workspace.shape, np.float32)
        color = np.zeros((*self.workspace.shape, 3), np.uint8)
        self.color.publish(array_to_image(color, 'rgb8', stamp, frame))
        self.height.publish(array_to_image(height, '32FC1', stamp, frame))
        self.published.append(stamp_ns)

    def stream(self, start_after_s: float, period_s: float = 0.2) -> None:
        clock = self.node.get_clock()
        begin_ns = clock.now().nanoseconds + int(start_after_s * NS)

        def tick():
            now = clock.now().nanoseconds
            if now >= begin_ns:
                self.publish(now)
        self.node.create_timer(period_s, tick)


@pytest.fixture
def graph(workspace):
    """(driver, planner, probe) on one private context, all spun by the driver."""
    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = []
    try:
        driver = DemoDriver([], context=context)
        nodes.append(driver)

        def make_planner(**parameters):
            planner = PlannerNode(context=context, parameter_overrides=[
                Parameter(name, value=value) for name, value in
                dict(policy='oracle', **parameters).items()])
            nodes.append(planner)
            driver.spinner.add_node(planner)
            return planner
        probe_node = rclpy.create_node('demo_test_probe', context=context)
        nodes.append(probe_node)
        driver.spinner.add_node(probe_node)
        yield driver, make_planner, MapProbe(probe_node, workspace)
    finally:
        driver.spinner.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_goal_is_captured_from_a_map_after_the_goal_was_shown(graph):
    driver, make_planner, probe = graph
    make_planner()
    # The planner has only a map from before the goal was shown (older maps are recent
    # enough for capture_goal itself); fresh ones start a second later.
    probe.publish(driver.now_ns() - NS // 2)
    driver.spin_until(lambda: driver.maps.count >= 1, 10.0, 'the old map at the driver')
    shown_ns = driver.now_ns()
    probe.stream(start_after_s=1.0)
    answer = capture_goal(driver, shown_ns, timeout_s=15.0)
    assert answer.startswith('goal captured'), answer
    assert driver.goal_maps.latest_stamp_ns > shown_ns
    assert driver.planner_status == 'goal captured'


def test_a_capture_before_the_planner_has_any_map_waits_for_one(graph):
    driver, make_planner, probe = graph
    make_planner(capture_goal_timeout_s=20.0)
    shown_ns = driver.now_ns()
    probe.stream(start_after_s=1.5)
    assert capture_goal(driver, shown_ns, timeout_s=15.0).startswith('goal captured')
    assert driver.goal_maps.latest_stamp_ns > shown_ns


def test_no_map_at_all_is_a_clear_error_within_the_planner_bound(graph):
    driver, make_planner, _ = graph
    make_planner(capture_goal_timeout_s=1.0)
    with pytest.raises(DemoError, match='no observation received yet'):
        capture_goal(driver, driver.now_ns(), timeout_s=15.0)


def test_the_protocols_step_limits():
    # The paper's: one step per block, each sent; the product's: twice that, any kind of
    # step, finishing on a step that would move nothing.
    assert protocol_limits('paper', 3) == ProtocolLimits(3, 0, finish_on_no_op=False)
    assert protocol_limits('product', 3) == ProtocolLimits(6, 0, finish_on_no_op=True)
    assert protocol_limits('product', 3, max_steps=5).max_steps == 5
    assert protocol_limits('product', 3).planner_parameters() == {
        'max_steps': 6, 'max_moves': 0, 'finish_on_no_op': True}
    with pytest.raises(ValueError, match='protocol'):
        protocol_limits('fast', 3)


def test_the_sensor_model_arguments_reach_the_sim_bridge_and_a_bad_one_starts_nothing(
        tmp_path, capsys):
    from tvf_sim_bridge.tools import demo
    args = demo.build_parser().parse_args(['--policy', 'oracle'])
    assert demo.sim_bridge_sensor_parameters(args) == {'sensor_model': 'off', 'sensor_seed': -1}
    args = demo.build_parser().parse_args(['--policy', 'oracle', '--sensor-model',
                                           'd4xx_combined', '--sensor-seed', '4'])
    bridge = next(spec for spec in demo._child_specs(args, protocol_limits('product', 3))
                  if spec.name == 'sim_bridge')
    assert bridge.parameters['sensor_model'] == 'd4xx_combined'
    assert bridge.parameters['sensor_seed'] == 4
    for argv, message in ((['--sensor-model', 'd9'], "unknown sensor model profile 'd9'"),
                          (['--sensor-model', 'd435', '--sensor-seed', '-1'],
                           '--sensor-seed must be >= 0')):
        output = tmp_path / argv[1]
        assert demo.main(['--policy', 'oracle', '--output', str(output), *argv]) == 2
        error = capsys.readouterr().err.strip()
        assert message in error and '\n' not in error and not output.exists()


def test_child_parameters_reach_the_command_line_as_yaml_of_their_own_type():
    import yaml
    from tvf_sim_bridge.tools import demo
    values = {'sensor_model': 'off', 'task': 'yes', 'file': '/a b/c.yaml', 'seed': 3,
              'rate': 2.5, 'silent': False}
    line = demo._command_line(demo.ChildSpec('sim_bridge', 'sim_bridge_node',
                                             'tvf_sim_bridge.sim_bridge_node', values))
    assert line[line.index('--ros-args') + 1::2] == ['-p'] * len(values)
    parsed = dict(argument.split(':=', 1) for argument in line[line.index('--ros-args') + 2::2])
    assert {name: yaml.safe_load(text) for name, text in parsed.items()} == values


def test_demo_refuses_an_output_it_cannot_write_before_starting_anything(tmp_path, capsys):
    from tvf_sim_bridge.tools import demo
    occupied = tmp_path / 'a_file'
    occupied.write_text('')
    assert demo.main(['--policy', 'oracle', '--output', str(occupied)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith('error: --output') and 'existing file' in error
    assert '\n' not in error and not (tmp_path / 'a_file' / 'logs').exists()


def test_the_graph_environment_names_a_shared_memory_profile_for_whole_images(monkeypatch):
    variable = FASTDDS_PROFILE_VARIABLE
    monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv('ROS_DOMAIN_ID', '0')  # restored after the test, as are the others
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    _, env = ros_environment(7)
    assert env['ROS_DOMAIN_ID'] == '7' and env[variable] == os.environ[variable]
    root = ElementTree.parse(env[variable]).getroot()
    segments = [int(element.text) for element in root.iter() if element.tag.endswith(
        'segment_size')]
    # Three 640 x 480 cameras' colour and depth (32FC1) fit in one segment at once.
    assert segments and min(segments) >= 3 * 640 * 480 * (3 + 4)
    monkeypatch.setenv(variable, '/my/profile.xml')  # the user's own profile is kept
    assert ros_environment(7)[1][variable] == '/my/profile.xml'
    assert variable not in ros_environment(7, large_images=False)[1]


def test_a_domain_with_a_node_on_it_is_in_use():
    domain = random.randint(200, 230)  # away from the test suite's and the benches' 1..101
    assert not domain_in_use(domain, listen_s=1.0)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node('another_graph', context=context)
    try:
        assert domain_in_use(domain, listen_s=5.0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
