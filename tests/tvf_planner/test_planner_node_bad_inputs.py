"""The planner and teleop nodes against bad inputs (issue 14): a map stamped an hour ahead
and a map of negative heights are refused with a throttled error, neither becomes the
observation, later correct maps are taken, nothing is sent; a teleop task that cannot name a
folder is refused at start-up."""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.time import Time

from tests.ros_fixtures import RosHarness
from tests.tvf_planner.test_planner_node import blocks_map, GOAL, Graph, NS, START
from tvf_perception import ros_interfaces
from tvf_perception.image_messages import array_to_image
from tvf_planner.nodes.teleop_node import TeleopNode

pytestmark = pytest.mark.ros


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


def _publish_raw(graph, observation, stamp_ns):
    stamp = Time(nanoseconds=stamp_ns).to_msg()
    frame = graph.workspace.frame_id
    graph.color_pub.publish(array_to_image(observation.color, 'rgb8', stamp, frame))
    graph.height_pub.publish(array_to_image(observation.height_m, '32FC1', stamp, frame))


def test_future_stamps_and_negative_heights_never_become_the_observation(ros, workspace):
    graph = Graph(ros, workspace, policy='oracle')
    good = graph.publish_map(blocks_map(workspace, GOAL))
    # An hour ahead: refused; the goal is still captured from the good map.
    _publish_raw(graph, blocks_map(workspace, START), graph.now_ns() + 3600 * NS)
    ros.spin_for(0.3)
    assert graph.node.loop.observation_stamp_ns == good
    response = graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE)
    assert response.success and '-' not in response.message.split('of ')[-1], response.message
    # Running: neither a future map nor -1 m heights on the table lead to a plan.
    graph.executor('idle')
    assert graph.call(ros_interfaces.START_SERVICE).success
    _publish_raw(graph, blocks_map(workspace, START), graph.now_ns() + 3600 * NS)
    table = blocks_map(workspace, START)
    negative = type(table)(table.color, np.full(workspace.shape, -1.0, np.float32))
    _publish_raw(graph, negative, graph.now_ns())
    ros.spin_for(0.5)
    assert graph.node.loop.observation_stamp_ns == good
    assert len(graph.commands) == 0 and graph.node.status == 'running step 1'
    # A correctly stamped map after both is taken.
    assert graph.call(ros_interfaces.STOP_SERVICE).success
    later = graph.publish_map(blocks_map(workspace, START))
    assert later > good
    assert len(graph.commands) == 0


@pytest.mark.parametrize('task', ['t' * 300, 'a/b', '../up', ''])
def test_teleop_refuses_a_task_that_cannot_name_a_folder_at_start_up(ros, tmp_path, task):
    with pytest.raises(ValueError, match='task') as error:
        TeleopNode(context=ros.context, parameter_overrides=[
            Parameter('output_dir', value=str(tmp_path)), Parameter('task', value=task)])
    assert '\n' not in str(error.value) and len(str(error.value)) < 200
    assert list(tmp_path.iterdir()) == []
