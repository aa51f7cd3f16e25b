"""teleop_node in-process against a probe standing in for perception and the executor: its
health on /diagnostics (the clicking itself is tested on the whole graph, in
tests/integration/test_teleop.py)."""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import Image

from tests.ros_fixtures import latest_status_named, RosHarness
from tvf_executor.execution import ExecutorStatus
from tvf_executor.status_messages import status_message
from tvf_perception import ros_interfaces
from tvf_perception.image_messages import array_to_image
from tvf_planner.nodes.teleop_node import TeleopNode

pytestmark = pytest.mark.ros


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


def test_health_warns_without_a_map_or_after_a_refusal_and_errs_on_a_lost_command(
        ros, workspace, tmp_path):
    diagnostics = ros.subscribe(DiagnosticArray, ros_interfaces.DIAGNOSTICS_TOPIC)
    commands = ros.subscribe(PoseArray, ros_interfaces.PICK_PLACE_TOPIC,
                             ros_interfaces.COMMAND_QOS)
    latched = ros_interfaces.LATCHED_QOS
    color_pub = ros.publisher(Image, ros_interfaces.HEIGHTMAP_COLOR_TOPIC, latched)
    height_pub = ros.publisher(Image, ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC, latched)
    status_pub = ros.publisher(DiagnosticArray, ros_interfaces.EXECUTOR_STATUS_TOPIC, latched)
    clicks = ros.publisher(PointStamped, ros_interfaces.CLICKED_POINT_TOPIC)
    node = ros.add_node(TeleopNode(context=ros.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('task', value='tower'),
        Parameter('command_ack_timeout_s', value=0.5),
        Parameter('diagnostics_period_s', value=0.2)]))

    def health():
        return latest_status_named(diagnostics, '/teleop')

    def values():
        return {item.key: item.value for item in health().values}

    assert ros.spin_until(lambda: health() is not None)
    assert health().level == DiagnosticStatus.WARN
    assert health().message == 'episode 0, step 1: waiting for a heightmap'
    assert (values()['task'], values()['episode'], values()['recorded_steps']) == \
        ('tower', '0', '0')
    # A map and an idle executor: ready for the pick click.
    assert ros.wait_for_subscribers(height_pub) and ros.wait_for_subscribers(clicks)
    stamp = node.get_clock().now().to_msg()
    shape = workspace.shape
    color_pub.publish(array_to_image(np.zeros((*shape, 3), np.uint8), 'rgb8', stamp,
                                     workspace.frame_id))
    height_pub.publish(array_to_image(np.zeros(shape, np.float32), '32FC1', stamp,
                                      workspace.frame_id))
    status_pub.publish(status_message(ExecutorStatus()))
    assert ros.spin_until(lambda: 'waiting for the pick click' in health().message)
    assert health().level == DiagnosticStatus.OK
    # A click outside the workspace is refused: a warning.
    click = PointStamped()
    click.header.frame_id = workspace.frame_id
    click.point.x, click.point.y = 0.95, 0.0
    clicks.publish(click)
    assert ros.spin_until(lambda: health().level == DiagnosticStatus.WARN)
    assert health().message.startswith('rejected: ') and 'outside' in health().message
    # A pick and a place: the command goes out, the executor never answers.
    for x, y in ((0.5, 0.0), (0.5, 0.1)):
        click.header.stamp = Time(nanoseconds=node.get_clock().now().nanoseconds).to_msg()
        click.point.x, click.point.y = x, y
        clicks.publish(click)
        assert ros.spin_until(lambda: node.session.pending_pick is not None
                              or len(commands) > 0)
    assert ros.spin_until(lambda: len(commands) == 1)
    assert ros.spin_until(lambda: health().level == DiagnosticStatus.ERROR, timeout_s=5.0)
    assert 'the executor reported nothing about its command' in health().message
    assert values()['failed_steps'] == '1' and values()['recorded_steps'] == '0'
