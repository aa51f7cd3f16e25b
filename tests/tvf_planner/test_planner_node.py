"""planner_node in-process: goal capture, start/stop, the closed loop against a scripted
executor (statuses built with the executor's own message code), the command's pose
convention and heights, oracle mode, and staying responsive while a plan is computed."""

import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Pose, PoseArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger
import torch
from visualization_msgs.msg import Marker, MarkerArray

from tests.ros_fixtures import latest_status_named, RosHarness
from tvf_executor.execution import ExecutorStatus, Stamp
from tvf_executor.status_messages import status_message
from tvf_perception import ros_interfaces
from tvf_perception.image_messages import array_to_image, image_to_array
from tvf_perception.observation import Observation
from tvf_perception.workspace import BLOCK_SIZE_M, PickPlace, Pose2D
from tvf_planner.models import GCTN, GCTNConfig
from tvf_planner.models.checkpoint import save_checkpoint
from tvf_planner.nodes.planner_node import PlannerNode
from tvf_planner.runtime.planning_loop import tip_heights
from tvf_planner.search.policies import PlanStep

pytestmark = pytest.mark.ros

NS = 1_000_000_000


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


@pytest.fixture(scope='module')
def gctn_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp('models') / 'gctn.pt', GCTN(GCTNConfig()),
                           {'purpose': 'untrained, for node tests'})


def blocks_map(workspace, blocks):
    """An observation of axis-aligned 4 cm blocks (x, y, bottom_m)."""
    rows, cols = np.indices(workspace.shape)
    x, y = workspace.pixel_to_world(rows, cols)
    height = np.zeros(workspace.shape, np.float32)
    for bx, by, bottom in blocks:
        inside = (np.abs(x - bx) <= BLOCK_SIZE_M / 2) & (np.abs(y - by) <= BLOCK_SIZE_M / 2)
        height[inside] = np.maximum(height[inside], bottom + BLOCK_SIZE_M)
    color = np.where(height[..., None] > 0, [200, 20, 20], [0, 0, 0]).astype(np.uint8)
    return Observation(color, height)


GOAL = [(0.50, 0.00, 0.0), (0.50, 0.00, 0.04), (0.60, 0.10, 0.0)]
START = [(0.50, 0.00, 0.0), (0.35, -0.15, 0.0), (0.60, 0.10, 0.0)]


class Graph:
    """The planner with a test probe standing in for perception and the executor."""

    def __init__(self, ros, workspace, **parameters):
        self.ros = ros
        self.workspace = workspace
        self.node = ros.add_node(PlannerNode(context=ros.context, parameter_overrides=[
            Parameter(name, value=value) for name, value in parameters.items()]))
        latched = ros_interfaces.LATCHED_QOS
        self.color_pub = ros.publisher(Image, ros_interfaces.HEIGHTMAP_COLOR_TOPIC, latched)
        self.height_pub = ros.publisher(Image, ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC, latched)
        self.status_pub = ros.publisher(type(status_message(ExecutorStatus())),
                                        ros_interfaces.EXECUTOR_STATUS_TOPIC, latched)
        self.oracle_pub = ros.publisher(PoseArray, ros_interfaces.SIM_ORACLE_ACTION_TOPIC,
                                        latched)
        self.commands = ros.subscribe(PoseArray, ros_interfaces.PICK_PLACE_TOPIC,
                                      ros_interfaces.COMMAND_QOS)
        self.statuses = ros.subscribe(String, ros_interfaces.PLANNER_STATUS_TOPIC, 50)
        self.goal_heights = ros.subscribe(Image, ros_interfaces.GOAL_HEIGHT_TOPIC, latched)
        assert ros.wait_for_subscribers(self.height_pub)
        assert ros.wait_for_subscribers(self.status_pub)

    def now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def publish_map(self, observation: Observation, stamp_ns=None) -> int:
        stamp_ns = self.now_ns() if stamp_ns is None else stamp_ns
        stamp = Time(nanoseconds=stamp_ns).to_msg()
        frame = self.workspace.frame_id
        self.color_pub.publish(array_to_image(observation.color, 'rgb8', stamp, frame))
        self.height_pub.publish(array_to_image(observation.height_m, '32FC1', stamp, frame))
        assert self.ros.spin_until(lambda: self.node.loop.observation_stamp_ns == stamp_ns)
        return stamp_ns

    def executor(self, state='idle', command: PoseArray = None, completed=False, reason=''):
        stamp = Stamp() if command is None else Stamp(
            command.header.stamp.sec, command.header.stamp.nanosec)
        completion = Stamp.from_nanoseconds(self.now_ns()) if completed else None
        self.status_pub.publish(status_message(ExecutorStatus(
            state, 'approach' if state == 'executing' else '', reason, stamp, completion)))

    def call(self, service) -> Trigger.Response:
        return self.ros.call(Trigger, service, Trigger.Request())

    def wait_status(self, prefix: str, timeout_s: float = 10.0) -> str:
        assert self.ros.spin_until(lambda: self.node.status.startswith(prefix), timeout_s), \
            f'planner status {self.node.status!r}, waited for {prefix!r}'
        return self.node.status

    def wait_command(self, count: int, timeout_s: float = 10.0) -> PoseArray:
        assert self.ros.spin_until(lambda: len(self.commands) >= count, timeout_s), \
            f'{len(self.commands)} commands, status {self.node.status!r}'
        return self.commands[count - 1]


def yaw(pose: Pose) -> float:
    return 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)


def test_goal_capture_needs_a_recent_observation_and_start_a_goal(ros, workspace):
    graph = Graph(ros, workspace, policy='oracle', capture_goal_timeout_s=0.5)
    assert graph.node.status == 'waiting for goal'
    response = graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE)
    assert not response.success and 'no observation' in response.message
    assert 'waited 0.5 s' in response.message
    response = graph.call(ros_interfaces.START_SERVICE)
    assert not response.success and 'no goal' in response.message
    # A map ten seconds old is refused, a fresh one taken and published as the goal.
    goal = blocks_map(workspace, GOAL)
    graph.publish_map(goal, graph.now_ns() - 10 * NS)
    response = graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE)
    assert not response.success and 'old' in response.message
    graph.publish_map(goal)
    response = graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE)
    assert response.success, response.message
    assert ros.spin_until(lambda: len(graph.goal_heights) == 1)
    published, _ = image_to_array(graph.goal_heights.latest)
    np.testing.assert_array_equal(published, goal.height_m)
    assert graph.node.status == 'goal captured'
    # Maps of the wrong size are ignored: the last good observation stays.
    stamp = graph.node.loop.observation_stamp_ns
    bad = Observation(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32))
    frame = workspace.frame_id
    now = Time(nanoseconds=graph.now_ns()).to_msg()
    graph.color_pub.publish(array_to_image(bad.color, 'rgb8', now, frame))
    graph.height_pub.publish(array_to_image(bad.height_m, '32FC1', now, frame))
    ros.spin_for(0.3)
    assert graph.node.loop.observation_stamp_ns == stamp


def test_a_capture_goal_issued_before_any_map_succeeds_once_a_map_arrives(ros, workspace):
    graph = Graph(ros, workspace, policy='oracle', capture_goal_timeout_s=20.0)
    client = ros.probe.create_client(Trigger, ros_interfaces.CAPTURE_GOAL_SERVICE)
    assert ros.spin_until(client.service_is_ready)
    pending = client.call_async(Trigger.Request())
    ros.spin_for(1.0)
    assert not pending.done(), 'capture_goal answered before any map came'
    # The node stays responsive meanwhile: start answers (no goal yet).
    response = graph.call(ros_interfaces.START_SERVICE)
    assert not response.success and 'no goal' in response.message
    goal = blocks_map(workspace, GOAL)
    stamp_ns = graph.publish_map(goal)
    response = ros.wait_for_future(pending, 10.0, 'the waiting capture_goal')
    assert response.success, response.message
    assert graph.node.status == 'goal captured'
    assert ros.spin_until(lambda: len(graph.goal_heights) == 1)
    published = graph.goal_heights.latest
    assert published.header.stamp.sec * NS + published.header.stamp.nanosec == stamp_ns


def test_gctn_closed_loop_commands_heights_and_finishes_at_the_goal(ros, workspace,
                                                                    gctn_checkpoint):
    graph = Graph(ros, workspace, policy='gctn', gctn_checkpoint=str(gctn_checkpoint),
                  max_steps=3)
    goal, start = blocks_map(workspace, GOAL), blocks_map(workspace, START)
    graph.publish_map(goal)
    assert graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE).success
    graph.executor('idle')
    assert graph.call(ros_interfaces.START_SERVICE).success
    ros.spin_for(0.3)
    assert len(graph.commands) == 0, 'planned from a map older than start'
    graph.publish_map(start)
    command = graph.wait_command(1, timeout_s=30.0)
    assert graph.node.status == 'running step 1'
    assert command.header.frame_id == workspace.frame_id
    assert abs(command.header.stamp.sec * NS + command.header.stamp.nanosec
               - graph.now_ns()) < 30 * NS
    pick, place = command.poses
    assert yaw(pick) == pytest.approx(0.0, abs=1e-9)
    for pose in (pick, place):
        assert (pose.orientation.x, pose.orientation.y) == (0.0, 0.0)
        assert workspace.contains(pose.position.x, pose.position.y)
    action = PickPlace(Pose2D(pick.position.x, pick.position.y, 0.0),
                       Pose2D(place.position.x, place.position.y, yaw(place)))
    expected = tip_heights(start.height_m, action, workspace)
    assert pick.position.z == pytest.approx(expected.pick_m, abs=1e-6)
    assert place.position.z == pytest.approx(expected.place_m, abs=1e-6)
    # No second plan while our command runs, nor from a map older than its completion.
    graph.executor('executing', command)
    graph.publish_map(start)
    ros.spin_for(0.3)
    graph.executor('succeeded', command, completed=True)
    assert ros.spin_until(lambda: graph.node.loop.last_outcome is not None)
    graph.publish_map(start, graph.node.loop.last_outcome.completion_ns - NS // 20)
    ros.spin_for(0.3)
    assert len(graph.commands) == 1
    # The fresh map shows the goal: done after one step.
    graph.publish_map(goal)
    assert graph.wait_status('finished') == 'finished: goal reached'
    assert graph.node.loop.steps == 1 and len(graph.commands) == 1


def test_the_step_limit_ends_the_run_missed_grasps_count_other_failures_stop_it(
        ros, workspace, gctn_checkpoint):
    graph = Graph(ros, workspace, policy='gctn', gctn_checkpoint=str(gctn_checkpoint),
                  max_steps=2)
    graph.publish_map(blocks_map(workspace, GOAL))
    assert graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE).success
    graph.executor('idle')
    assert graph.call(ros_interfaces.START_SERVICE).success
    start = blocks_map(workspace, START)
    # Two missed grasps: each is replanned, and each counts as a step.
    for step in (1, 2):
        graph.publish_map(start)
        command = graph.wait_command(step, timeout_s=30.0)
        graph.executor('failed', command, completed=True, reason='no grasp: for the test')
    graph.publish_map(start)
    assert graph.wait_status('finished') == 'finished: step limit'
    assert len(graph.commands) == 2
    # A new start counts from zero again; a rejected command ends the run with its reason.
    assert graph.call(ros_interfaces.START_SERVICE).success
    graph.publish_map(start)
    command = graph.wait_command(3, timeout_s=30.0)
    assert graph.node.loop.steps == 1
    graph.executor('rejected', command, completed=True, reason='unreachable for the test')
    graph.publish_map(start)
    assert graph.wait_status('error') == \
        'error: step 1: executor rejected: unreachable for the test'
    assert len(graph.commands) == 3


def oracle_message(workspace, pick_xy, place_xyz_yaw) -> PoseArray:
    message = PoseArray()
    message.header.frame_id = workspace.frame_id
    for x, y, z, yaw_rad in ((*pick_xy, 0.04, 0.0), place_xyz_yaw):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        pose.orientation.z, pose.orientation.w = math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)
        message.poses.append(pose)
    return message


def test_oracle_mode_takes_the_bridge_action_with_heights_from_the_map(ros, workspace):
    graph = Graph(ros, workspace, policy='oracle', max_steps=4)
    graph.publish_map(blocks_map(workspace, GOAL))
    assert graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE).success
    graph.executor('idle')
    # The oracle's place z (here 0.123, not the map's) is not used: heights come from the map.
    graph.oracle_pub.publish(oracle_message(workspace, (0.35, -0.15), (0.50, 0.0, 0.123, 0.5)))
    assert graph.call(ros_interfaces.START_SERVICE).success
    graph.publish_map(blocks_map(workspace, START))
    command = graph.wait_command(1)
    pick, place = command.poses
    assert (pick.position.x, pick.position.y) == pytest.approx((0.35, -0.15))
    assert (place.position.x, place.position.y, yaw(place)) == pytest.approx((0.50, 0.0, 0.5))
    assert pick.position.z == pytest.approx(BLOCK_SIZE_M, abs=1e-6)
    assert place.position.z == pytest.approx(2 * BLOCK_SIZE_M + 0.005, abs=1e-6)
    # After a success the planner waits for the oracle's next action; empty means done.
    graph.executor('succeeded', command, completed=True)
    graph.publish_map(blocks_map(workspace, START))
    ros.spin_for(0.3)
    assert len(graph.commands) == 1
    graph.oracle_pub.publish(PoseArray())
    assert graph.wait_status('finished') == 'finished: the oracle has nothing left to do'


class SlowPolicy:
    """Stands in for TVF-Large: takes its time, then answers a fixed action."""

    name = 'slow'

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.calls = 0
        self.release = threading.Event()

    def select_action(self, observation, goal):
        self.calls += 1
        self.release.wait(self.seconds)
        return PlanStep(PickPlace(Pose2D(0.35, -0.15), Pose2D(0.6, 0.1, 0.2)),
                        imagined_next=goal, info={'value': 0.5})


class ProposingPolicy:
    """Answers a fixed action among three proposals, as TVF reports them."""

    name = 'proposing'
    PLANNED = PickPlace(Pose2D(0.35, -0.15), Pose2D(0.6, 0.1, 0.2))
    PROPOSALS = (PickPlace(Pose2D(0.35, -0.15), Pose2D(0.5, 0.0, 0.0)), PLANNED,
                 PickPlace(Pose2D(0.35, -0.15), Pose2D(0.4, 0.2, 1.0)))

    def select_action(self, observation, goal):
        return PlanStep(self.PLANNED, imagined_next=goal, proposals=self.PROPOSALS)


class FixedPolicy:
    """Answers one action, its pick reported as aligned to a block's centre."""

    name = 'fixed'

    def __init__(self, action: PickPlace):
        self.action = action

    def select_action(self, observation, goal):
        return PlanStep(self.action, imagined_next=goal, info={'alignment': {'pick': 'aligned'}})


# Picking the block at (0.5, 0) by its centre and setting it down 1 mm away turned by a
# quarter, and picking at the bare table: what a policy does on a structure it sees built.
PUT_BACK = PickPlace(Pose2D(0.5, 0.0, 0.0), Pose2D(0.501, 0.0, math.pi / 2))
BARE_TABLE = PickPlace(Pose2D(0.7, 0.2, 0.0), Pose2D(0.45, 0.0, 0.3))


@pytest.mark.parametrize('action, finish_on_no_op', [(PUT_BACK, True), (BARE_TABLE, True),
                                                     (PUT_BACK, False)])
def test_a_step_that_would_move_nothing_finishes_the_run_unless_told_to_send_it(
        ros, workspace, action, finish_on_no_op):
    graph = Graph(ros, workspace, policy='oracle', finish_on_no_op=finish_on_no_op)
    graph.node.policy = FixedPolicy(action)
    graph.publish_map(blocks_map(workspace, GOAL))
    assert graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE).success
    graph.executor('idle')
    assert graph.call(ros_interfaces.START_SERVICE).success
    graph.publish_map(blocks_map(workspace, START))
    if finish_on_no_op:
        assert graph.wait_status('finished') == 'finished: nothing left to move'
        assert len(graph.commands) == 0 and graph.node.loop.steps == 0
    else:
        pick, place = graph.wait_command(1).poses
        assert (place.position.x, place.position.y) == pytest.approx((0.501, 0.0))


class SequencePolicy(FixedPolicy):
    """Answers its actions in turn."""

    def __init__(self, actions):
        super().__init__(actions[0])
        self.actions = list(actions)

    def select_action(self, observation, goal):
        self.action = self.actions.pop(0)
        return super().select_action(observation, goal)


@pytest.mark.parametrize('finish_on_no_op', [True, False])
def test_a_place_where_blocks_twice_did_not_stay_is_not_tried_a_third_time(
        ros, workspace, finish_on_no_op):
    graph = Graph(ros, workspace, policy='oracle', finish_on_no_op=finish_on_no_op)
    # The loose block of START is stacked on the block at (0.5, 0) and slides off each
    # time, coming to rest elsewhere on the table, where the next step picks it.
    loose = [(0.35, -0.15), (0.42, -0.06), (0.40, 0.08)]
    graph.node.policy = SequencePolicy([PickPlace(Pose2D(x, y, 0.0), Pose2D(0.5, 0.0, 0.0))
                                        for x, y in loose])
    graph.publish_map(blocks_map(workspace, GOAL))
    assert graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE).success
    graph.executor('idle')
    assert graph.call(ros_interfaces.START_SERVICE).success
    for step, (x, y) in enumerate(loose, start=1):
        graph.publish_map(blocks_map(workspace, [START[0], (x, y, 0.0), START[2]]))
        if step == 3 and finish_on_no_op:
            assert graph.wait_status('finished') == 'finished: the place does not hold'
            assert len(graph.commands) == 2
            return
        command = graph.wait_command(step)
        graph.executor('succeeded', command, completed=True)
        assert ros.spin_until(lambda: graph.node.loop.last_outcome is not None
                              and graph.node.loop.steps == step)
    assert not finish_on_no_op and len(graph.commands) == 3


def test_markers_and_health_follow_the_run(ros, workspace):
    diagnostics = ros.subscribe(DiagnosticArray, ros_interfaces.DIAGNOSTICS_TOPIC)
    markers = ros.subscribe(MarkerArray, ros_interfaces.PLANNER_MARKERS_TOPIC,
                            ros_interfaces.LATCHED_QOS)
    # Started as the oracle (no model to load), then given a policy in its place.
    graph = Graph(ros, workspace, policy='oracle', diagnostics_period_s=0.2)
    graph.node.policy = ProposingPolicy()

    def health():
        return latest_status_named(diagnostics, '/planner')

    assert ros.spin_until(lambda: health() is not None)
    assert (health().level, health().message) == (DiagnosticStatus.WARN,
                                                  'waiting for goal; no heightmap yet')
    assert health().hardware_id == 'policy oracle'
    graph.publish_map(blocks_map(workspace, GOAL))
    assert graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE).success
    assert ros.spin_until(lambda: health().message == 'goal captured')
    assert health().level == DiagnosticStatus.OK
    graph.executor('idle')
    assert graph.call(ros_interfaces.START_SERVICE).success
    graph.publish_map(blocks_map(workspace, START))
    command = graph.wait_command(1)
    # The plan's markers: a DELETEALL, the planned step, the two other proposals.
    assert ros.spin_until(lambda: len(markers) and len(markers.latest.markers) > 1)
    drawn = markers.latest.markers
    assert drawn[0].action == Marker.DELETEALL
    assert all(m.header.frame_id == workspace.frame_id for m in drawn)
    assert all(m.header.stamp == command.header.stamp for m in drawn)
    planned = [m for m in drawn if m.ns == 'planned']
    assert planned[-1].text == 'step 1'
    others = [m for m in drawn if m.ns == 'proposals' and m.type == Marker.CUBE]
    assert sorted((round(m.pose.position.x, 3), round(m.pose.position.y, 3))
                  for m in others) == [(0.4, 0.2), (0.5, 0.0)]

    def values():
        return {item.key: item.value for item in health().values}
    # Key values change without a change of level or message: the periodic report has them.
    assert ros.spin_until(lambda: values()['steps'] == '1', timeout_s=5.0)
    assert values()['has_goal'] == 'true' and float(values()['last_plan_s']) >= 0.0
    # A failed command ends the run: an error on /diagnostics; stop clears the markers.
    graph.executor('failed', command, completed=True, reason='motion timeout')
    assert ros.spin_until(lambda: health().level == DiagnosticStatus.ERROR)
    assert health().message == 'error: step 1: executor failed: motion timeout'
    assert graph.call(ros_interfaces.STOP_SERVICE).success
    assert ros.spin_until(lambda: len(markers.latest.markers) == 1)
    assert markers.latest.markers[0].action == Marker.DELETEALL


def test_services_answer_while_planning_and_stop_drops_the_plan(ros, workspace,
                                                                gctn_checkpoint):
    graph = Graph(ros, workspace, policy='gctn', gctn_checkpoint=str(gctn_checkpoint))
    graph.node.policy = slow = SlowPolicy(seconds=20.0)
    imagined = ros.subscribe(Image, ros_interfaces.IMAGINED_HEIGHT_TOPIC,
                             ros_interfaces.LATCHED_QOS)
    graph.publish_map(blocks_map(workspace, GOAL))
    assert graph.call(ros_interfaces.CAPTURE_GOAL_SERVICE).success
    graph.executor('idle')
    assert graph.call(ros_interfaces.START_SERVICE).success
    graph.publish_map(blocks_map(workspace, START))
    assert ros.spin_until(lambda: slow.calls == 1)
    began = time.monotonic()
    response = graph.call(ros_interfaces.STOP_SERVICE)
    assert response.success and response.message.startswith('stopped; ')
    assert 'executor stop service' in response.message and 'not available' in response.message
    assert time.monotonic() - began < 2.0
    slow.release.set()
    ros.spin_for(0.5)
    assert len(graph.commands) == 0 and graph.node.status == 'stopped'
    # Started again, the plan goes out with the imagined observation stamped like it.
    slow.release.clear()
    slow.seconds = 0.0
    assert graph.call(ros_interfaces.START_SERVICE).success
    graph.publish_map(blocks_map(workspace, START))
    command = graph.wait_command(1)
    assert ros.spin_until(lambda: len(imagined) == 1)
    assert imagined.latest.header.stamp == command.header.stamp


def test_stop_asks_the_executor_to_stop_even_when_idle(ros, workspace, gctn_checkpoint):
    graph = Graph(ros, workspace, policy='gctn', gctn_checkpoint=str(gctn_checkpoint))
    requests = []

    def on_stop(request, response):
        requests.append(request)
        response.success, response.message = True, 'stopped: held at the measured joints'
        return response
    ros.probe.create_service(Trigger, ros_interfaces.EXECUTOR_STOP_SERVICE, on_stop)
    assert ros.spin_until(lambda: graph.node._executor_stop._client.service_is_ready())
    response = graph.call(ros_interfaces.STOP_SERVICE)
    assert response.success and response.message.startswith('was not running; ')
    assert 'executor stop requested' in response.message
    assert ros.spin_until(lambda: len(requests) == 1)


@pytest.mark.parametrize('torch_threads, expected', [(1, 1), (0, 2)])
def test_the_planner_plans_with_the_torch_threads_it_is_given(ros, workspace, gctn_checkpoint,
                                                              torch_threads, expected):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        Graph(ros, workspace, policy='gctn', gctn_checkpoint=str(gctn_checkpoint),
              torch_threads=torch_threads)
        assert torch.get_num_threads() == expected  # 0 leaves torch's setting alone
    finally:
        torch.set_num_threads(before)
