"""What the planner and the teleop node share: both pair perception's fused maps into
observations, send the executor [pick, place] commands, follow its status and may stop it,
and publish their own status (std_msgs/String, latched).

`CommandingTopics` are the topic and service parameters both declare (each node's own names
extend it); `declare_commanding_parameters` declares those, the tip-height settings
(HeightConfig), the robot (whose base frame the commands are in), its workspace and the
health period (CellParameters) alike; `connect` creates what both use on them;
`executor_report_or_log` and `send_command` are the two ends of a command.
"""

from dataclasses import dataclass
import math
from typing import Callable, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.publisher import Publisher
from sensor_msgs.msg import Image
from std_msgs.msg import String

from tvf_executor.status import ExecutorReport
from tvf_executor.status_messages import executor_report
from tvf_executor.stop_client import ExecutorStopClient
from tvf_perception import ros_interfaces
from tvf_perception.image_messages import HeightmapPairs
from tvf_perception.node_main import declare_dataclass_parameters
from tvf_perception.pick_place_messages import pick_place_message
from tvf_perception.workspace import DEFAULT_ROBOT, load_workspace, PickPlace, Workspace
from tvf_planner.runtime.planning_loop import HeightConfig

# Colour and height images wait this many stamps for their partner.
PAIRING_DEPTH = 4
THROTTLE_S = 2.0


@dataclass(frozen=True)
class CommandingTopics:
    """The topic and service parameters both commanding nodes declare, with the
    ros_interfaces names as defaults. Each node's own names extend it (planner_node's
    PlannerTopics, teleop_node's TeleopTopics), its `status_topic` among them."""

    heightmap_color_topic: str = ros_interfaces.HEIGHTMAP_COLOR_TOPIC
    heightmap_height_topic: str = ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC
    executor_status_topic: str = ros_interfaces.EXECUTOR_STATUS_TOPIC
    pick_place_topic: str = ros_interfaces.PICK_PLACE_TOPIC
    executor_stop_service: str = ros_interfaces.EXECUTOR_STOP_SERVICE


@dataclass(frozen=True)
class CellParameters:
    """workspace_file: the workspace ('' = the packaged one); diagnostics_period_s: the
    health period; robot: the arm, whose base frame the commands are in (load_workspace
    checks it)."""

    workspace_file: str = ''
    diagnostics_period_s: float = 1.0
    robot: str = DEFAULT_ROBOT


@dataclass(frozen=True)
class CommandingParameters:
    """The parameters both commanding nodes declare alike, as the node uses them: the
    tip-height settings, the robot and its workspace (the commands' base frame), the health
    period and the topic and service names (CommandingTopics and the node's own)."""

    heights: HeightConfig
    robot: str
    workspace: Workspace
    diagnostics_period_s: float
    topics: CommandingTopics  # the node's: PlannerTopics, TeleopTopics


def declare_commanding_parameters(node: Node,
                                  topics: CommandingTopics) -> CommandingParameters:
    """Declare them on `node`, read-only (`topics`: the node's CommandingTopics, with its
    defaults), and load the robot's workspace; ValueError for a bad value."""
    heights = declare_dataclass_parameters(node, HeightConfig())
    cell = declare_dataclass_parameters(node, CellParameters())
    return CommandingParameters(
        heights, cell.robot, load_workspace(cell.workspace_file or None, robot=cell.robot),
        cell.diagnostics_period_s, declare_dataclass_parameters(node, topics))


@dataclass(frozen=True)
class CommandLink:
    """The map pairing, the command and status publishers and the executor-stop client."""

    maps: HeightmapPairs
    command_pub: Publisher
    status_pub: Publisher
    executor_stop: ExecutorStopClient


def connect(node: Node, topics: CommandingTopics, workspace: Workspace,
            on_map: Callable[[str, Image], None],
            on_executor_status: Callable[[DiagnosticArray], None]) -> CommandLink:
    """On the resolved `topics` (the node's CommandingTopics, with its `status_topic`): the
    command publisher (command QoS), the status publisher (latched), the map subscriptions
    (latched; on_map('color' | 'height', message)), the executor status subscription and
    the executor-stop client."""
    latched = ros_interfaces.LATCHED_QOS
    maps = HeightmapPairs(workspace.shape, PAIRING_DEPTH,
                          now_ns=lambda: node.get_clock().now().nanoseconds,
                          max_height_m=workspace.z_max - workspace.z_min)
    command_pub = node.create_publisher(PoseArray, topics.pick_place_topic,
                                        ros_interfaces.COMMAND_QOS)
    status_pub = node.create_publisher(String, topics.status_topic, latched)
    for kind, topic in (('color', topics.heightmap_color_topic),
                        ('height', topics.heightmap_height_topic)):
        node.create_subscription(Image, topic,
                                 lambda message, kind=kind: on_map(kind, message), latched)
    node.create_subscription(DiagnosticArray, topics.executor_status_topic,
                             on_executor_status, ros_interfaces.EXECUTOR_STATUS_QOS)
    return CommandLink(maps, command_pub, status_pub,
                       ExecutorStopClient(node, topics.executor_stop_service))


def executor_report_or_log(node: Node, message: DiagnosticArray) -> Optional[ExecutorReport]:
    """The executor's report in `message`; None, after logging why (throttled), when the
    message is not a valid executor status."""
    try:
        return executor_report(message)
    except ValueError as error:
        node.get_logger().error(f'ignoring an executor status: {error}',
                                throttle_duration_sec=THROTTLE_S)
        return None


def send_command(node: Node, publisher: Publisher, action: PickPlace, pick_height_m: float,
                 place_height_m: float, frame_id: str) -> Tuple[PoseArray, int]:
    """Publish the [pick, place] command stamped now; (the message, now in nanoseconds)."""
    now = node.get_clock().now()
    message = pick_place_message(action, pick_height_m, place_height_m, frame_id, now.to_msg())
    publisher.publish(message)
    return message, now.nanoseconds


def describe_command(what: str, action: PickPlace, pick_height_m: float,
                     place_height_m: float) -> str:
    """'<what>: pick (x, y) z h, place (x, y) yaw d deg z h', as both nodes log a command."""
    pick, place = action.pick, action.place
    return (f'{what}: pick ({pick.x:.3f}, {pick.y:.3f}) z {pick_height_m:.3f}, place '
            f'({place.x:.3f}, {place.y:.3f}) yaw {math.degrees(place.yaw):.1f} deg z '
            f'{place_height_m:.3f}')
