"""planner_node against bad heightmaps (issue 14): a map stamped an hour ahead and a map of
negative heights are refused with a throttled error; neither becomes the observation, later
correct maps are taken, and nothing is sent."""

import numpy as np
import pytest
from rclpy.time import Time

from tests.ros_fixtures import RosHarness
from tests.tvf_planner.test_planner_node import blocks_map, GOAL, Graph, NS, START
from tvf_perception import ros_interfaces
from tvf_perception.image_messages import array_to_image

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
