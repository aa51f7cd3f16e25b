"""The shipped RViz config (tvf_planner/config/rviz/tvf.rviz) against the real graph: every
topic it shows is one a node publishes, with that message type, and a display asking for
the latest message (transient local) reads a latched publisher; its click tool publishes
where teleop listens; the fixed frame is the workspace frame. rviz2 itself is not
installable here: the nodes are started in-process, in a namespace, and asked."""

import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
import yaml

from tvf_perception import ros_interfaces
from tvf_perception.config_files import package_config_path
from tvf_perception.perception_node import PerceptionNode
from tvf_perception.workspace import load_workspace
from tvf_planner.nodes.planner_node import PlannerNode
from tvf_planner.nodes.teleop_node import TeleopNode

pytestmark = pytest.mark.ros

CONFIG = package_config_path('tvf_planner', 'rviz/tvf.rviz')
NAMESPACE = '/cell1'
# Display (or tool) class -> the message type it reads (or publishes).
MESSAGE_TYPES = {'rviz_default_plugins/Image': 'sensor_msgs/msg/Image',
                 'rviz_default_plugins/MarkerArray': 'visualization_msgs/msg/MarkerArray',
                 'rviz_default_plugins/PublishPoint': 'geometry_msgs/msg/PointStamped'}


def _topic(entry):
    """(name, durability) of a display's or tool's Topic property (a string in older
    configs, a mapping with Value and the QoS in RViz 2), or None."""
    topic = entry.get('Topic')
    if topic is None:
        return None
    if isinstance(topic, str):
        return topic, 'Volatile'
    return topic['Value'], topic.get('Durability Policy', 'Volatile')


def _displays(displays):
    for display in displays:
        yield display
        yield from _displays(display.get('Displays', []))


def _config():
    return yaml.safe_load(CONFIG.read_text())


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    """Perception, planner and teleop in /cell1 (teleop: the node behind the click tool)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = []
    try:
        cameras = package_config_path('tvf_sim_bridge', 'sim_cameras.yaml')
        for make, parameters in (
                # The simulated cameras hang from the simulated Panda's fer_link0.
                (PerceptionNode, {'calibration_file': str(cameras), 'robot': 'panda'}),
                (PlannerNode, {'policy': 'oracle'}),
                (TeleopNode, {'output_dir': str(tmp_path_factory.mktemp('teleop')),
                              'task': 'tower'})):
            nodes.append(make(context=context, namespace=NAMESPACE, parameter_overrides=[
                Parameter(name, value=value) for name, value in parameters.items()]))
        yield nodes
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def _endpoints(nodes, kind):
    """{(topic, type)} the nodes publish ('pub') or subscribe ('sub')."""
    found = set()
    for node in nodes:
        query = node.get_publisher_names_and_types_by_node if kind == 'pub' else \
            node.get_subscriber_names_and_types_by_node
        for topic, types in query(node.get_name(), node.get_namespace()):
            found |= {(topic, message_type) for message_type in types}
    return found


def test_every_display_reads_a_topic_a_node_publishes(graph):
    published = _endpoints(graph, 'pub')
    shown = []
    for display in _displays(_config()['Visualization Manager']['Displays']):
        topic = _topic(display)
        if topic is None:
            continue
        name, durability = topic
        assert not name.startswith('/'), f'{display["Name"]}: {name} is not relative'
        message_type = MESSAGE_TYPES[display['Class']]
        resolved = f'{NAMESPACE}/{name}'
        assert (resolved, message_type) in published, \
            f'{display["Name"]}: no node publishes {message_type} on {resolved}'
        if durability == 'Transient Local':
            infos = graph[0].get_publishers_info_by_topic(resolved)
            assert infos and all(info.qos_profile.durability ==
                                 DurabilityPolicy.TRANSIENT_LOCAL for info in infos), resolved
        shown.append(name)
    # What the operator view must show: the heightmap, the goal, the imagined map, the plan.
    assert {ros_interfaces.HEIGHTMAP_COLOR_TOPIC, ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC,
            ros_interfaces.GOAL_COLOR_TOPIC, ros_interfaces.IMAGINED_COLOR_TOPIC,
            ros_interfaces.PLANNER_MARKERS_TOPIC} <= set(shown)


def test_the_click_tool_publishes_where_teleop_listens_and_the_frame_is_the_workspace(graph):
    manager = _config()['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == load_workspace().frame_id
    tools = [tool for tool in manager['Tools'] if _topic(tool) is not None]
    assert [tool['Class'] for tool in tools] == ['rviz_default_plugins/PublishPoint']
    name, _ = _topic(tools[0])
    assert name == ros_interfaces.CLICKED_POINT_TOPIC
    assert (f'{NAMESPACE}/{name}', MESSAGE_TYPES['rviz_default_plugins/PublishPoint']) in \
        _endpoints(graph, 'sub')
