"""The whole graph in one process: sim bridge (cameras on), perception, executor and, per
test, a planner, each node spun by its own SingleThreadedExecutor in a background thread
on a private context, as separate processes would be (one MultiThreadedExecutor for all of
them busy-waits while any node's mutually exclusive callback group is busy, and the sim
bridge's physics and cameras starve: ros2/rclpy#1223), plus a probe node for the tests' own
publishers, subscriptions and clients.

`trajectories` records every JointTrajectory sent to the simulated arm; after each test
every one of them is rebuilt into samples and checked against the Franka limits with
tvf_executor.trajectory.check_limits, sample by sample.
"""

import json
import threading
import time
from typing import Callable, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Pose, PoseArray
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from tests.tvf_executor.fake_robot import samples_from_trajectory
from tvf_executor.executor_node import ExecutorNode
from tvf_executor.parameter_files import sim_executor_parameters
from tvf_executor.robot import load_robot_description
from tvf_executor.trajectory import check_limits
from tvf_perception import ros_interfaces
from tvf_perception.config_files import package_config_path
from tvf_perception.image_messages import image_to_array
from tvf_perception.perception_node import PerceptionNode
from tvf_perception.pick_place_messages import tip_pose, yaw_of
from tvf_perception.ros_interfaces import EXECUTOR_STATUS_QOS, stamp_to_ns as stamp_ns
from tvf_perception.workspace import load_workspace, PickPlace, Pose2D
from tvf_planner.nodes.planner_node import PlannerNode
from tvf_planner.nodes.teleop_node import TeleopNode
from tvf_planner.runtime.planning_loop import tip_heights
from tvf_sim_bridge.sim_bridge_node import SimBridgeNode

SIM_EXECUTOR_PARAMETERS = sim_executor_parameters()
# The simulated arm: every node of the graph names its frames (fer_link0).
SIM_ROBOT = SIM_EXECUTOR_PARAMETERS['robot']
DESCRIPTION = load_robot_description(robot=SIM_ROBOT)
SIM_WORKSPACE = load_workspace(robot=SIM_ROBOT)
TRAJECTORY_TOPIC = ros_interfaces.JOINT_TRAJECTORY_TOPIC.format(
    robot_type=DESCRIPTION.robot_type)
STARTUP_TIMEOUT_S = 30.0


class Recorder:
    """Messages of one topic with their arrival times (steady clock), thread-safe."""

    def __init__(self):
        self._lock = threading.Lock()
        self._items = []

    def __call__(self, message) -> None:
        with self._lock:
            self._items.append((time.monotonic(), message))

    def items(self, since_s: float = float('-inf')) -> list:
        with self._lock:
            return [(t, m) for t, m in self._items if t >= since_s]

    def messages(self, since_s: float = float('-inf')) -> list:
        return [m for _, m in self.items(since_s)]

    @property
    def latest(self):
        with self._lock:
            return self._items[-1][1] if self._items else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


def wait_for(predicate: Callable, timeout_s: float, what: str):
    """The first truthy value of predicate() (polled every 20 ms), or AssertionError."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_s:.0f} s waiting for {what}')
        time.sleep(0.02)


class Graph:
    """See the module docstring."""

    def __init__(self, namespace: str = ''):
        """`namespace`: every node (the probe too) starts in it, as `__ns:=/cell1` does."""
        self.namespace = namespace
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.workspace = SIM_WORKSPACE
        self._nodes: List[Node] = []
        self._spins: List[Tuple[SingleThreadedExecutor, threading.Thread]] = []
        self.planner: Optional[PlannerNode] = None
        self._planner_spin = None
        try:
            self.probe = self._add(Node('integration_probe', context=self.context,
                                        namespace=namespace))
            self.trajectories = self.record(JointTrajectory, TRAJECTORY_TOPIC, 100)
            self.joint_states = self.record(JointState, ros_interfaces.JOINT_STATES_TOPIC, 10)
            self.executor_status = self.record(
                DiagnosticArray, ros_interfaces.EXECUTOR_STATUS_TOPIC, EXECUTOR_STATUS_QOS)
            self.planner_status = self.record(String, ros_interfaces.PLANNER_STATUS_TOPIC, 50)
            self.heights = self.record(Image, ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC,
                                       ros_interfaces.LATCHED_QOS)
            self.oracle = self.record(PoseArray, ros_interfaces.SIM_ORACLE_ACTION_TOPIC,
                                      ros_interfaces.LATCHED_QOS)
            self.diagnostics = self.record(DiagnosticArray, ros_interfaces.DIAGNOSTICS_TOPIC,
                                           ros_interfaces.DIAGNOSTICS_QOS)
            self.commands = self.probe.create_publisher(
                PoseArray, ros_interfaces.PICK_PLACE_TOPIC, ros_interfaces.COMMAND_QOS)
            self.bridge = self._add(SimBridgeNode(context=self.context, namespace=namespace))
            cameras = package_config_path('tvf_sim_bridge', 'sim_cameras.yaml')
            self.perception = self._add(PerceptionNode(
                context=self.context, namespace=namespace,
                # The sim cameras render at 2 Hz: no temporal window (perception_sim.yaml).
                parameter_overrides=[Parameter('calibration_file', value=str(cameras)),
                                     Parameter('temporal_frames', value=1),
                                     Parameter('robot', value=SIM_ROBOT)]))
            # The simulator's executor parameters (config/params/executor_sim.yaml): four nodes
            # share one process and two cores here.
            self.executor_node = self._add(ExecutorNode(
                context=self.context, namespace=namespace,
                parameter_overrides=[Parameter(name, value=value)
                                     for name, value in SIM_EXECUTOR_PARAMETERS.items()]))
            wait_for(lambda: len(self.heights) > 0, STARTUP_TIMEOUT_S, 'the first heightmap')
            wait_for(lambda: len(self.joint_states) > 0, STARTUP_TIMEOUT_S, 'joint states')
        except BaseException:
            self.close()
            raise

    def _add(self, node: Node) -> Node:
        self._nodes.append(node)
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True,
                                  name=f'{node.get_name()}_spin')
        thread.start()
        self._spins.append((executor, thread))
        return node

    def record(self, message_type, topic: str, qos) -> Recorder:
        recorder = Recorder()
        self.probe.create_subscription(message_type, topic, recorder, qos)
        return recorder

    # --- the planner ----------------------------------------------------------------------
    def start_planner(self, **parameters) -> PlannerNode:
        """A new planner node (the previous one destroyed), spun by its own executor: a node
        destroyed while another thread's executor waits on it breaks that executor."""
        self.stop_planner()
        parameters.setdefault('robot', SIM_ROBOT)
        node = PlannerNode(context=self.context, namespace=self.namespace, parameter_overrides=[
            Parameter(name, value=value) for name, value in parameters.items()])
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True, name='planner_spin')
        thread.start()
        self.planner, self._planner_spin = node, (executor, thread)
        return node

    def stop_planner(self) -> None:
        if self.planner is None:
            return
        executor, thread = self._planner_spin
        executor.shutdown(timeout_sec=5.0)
        thread.join(timeout=5.0)
        self.planner.destroy_node()
        self.planner, self._planner_spin = None, None

    # --- teleop ---------------------------------------------------------------------------
    def start_teleop(self, **parameters) -> TeleopNode:
        """A teleop node, spun with the graph until the graph closes: one per graph (it
        answers the clicks and services at their default names)."""
        parameters.setdefault('robot', SIM_ROBOT)
        return self._add(TeleopNode(
            context=self.context, namespace=self.namespace,
            parameter_overrides=[Parameter(name, value=value)
                                 for name, value in parameters.items()]))

    # --- services -------------------------------------------------------------------------
    def call(self, service_type, name: str, request, timeout_s: float = 30.0):
        client = self.probe.create_client(service_type, name)
        try:
            wait_for(client.service_is_ready, timeout_s, f'service {name}')
            future = client.call_async(request)
            done = threading.Event()
            future.add_done_callback(lambda _: done.set())
            if not done.wait(timeout_s):
                client.remove_pending_request(future)
                raise AssertionError(f'{name} did not answer within {timeout_s} s')
            return future.result()
        finally:
            self.probe.destroy_client(client)

    def trigger(self, name: str, timeout_s: float = 30.0) -> Trigger.Response:
        return self.call(Trigger, name, Trigger.Request(), timeout_s)

    def set_silent(self, silent: bool) -> None:
        response = self.call(SetBool, ros_interfaces.SIM_SET_SILENT_SERVICE,
                             SetBool.Request(data=silent))
        assert response.success, response.message

    def new_scene(self, task: str, seed: int, goal: bool = False) -> None:
        """Set the bridge's task and seed, then lay out the goal (`goal`) or reset to the
        initial scene, and wait for a heightmap of it."""
        self.bridge.set_parameters([Parameter('task', value=task), Parameter('seed', value=seed)])
        response = self.trigger(ros_interfaces.SIM_SHOW_GOAL_SERVICE if goal
                                else ros_interfaces.SIM_RESET_SERVICE)
        assert response.success, response.message
        self.fresh_map()

    def evaluate(self) -> dict:
        response = self.trigger(ros_interfaces.SIM_EVALUATE_SERVICE)
        assert response.success, response.message
        return json.loads(response.message)

    # --- maps, statuses, commands ---------------------------------------------------------
    def now_ns(self) -> int:
        return self.probe.get_clock().now().nanoseconds

    def fresh_map(self, timeout_s: float = 15.0) -> Image:
        """The first heightmap stamped after now."""
        after = self.now_ns()
        return wait_for(lambda: next((m for m in reversed(self.heights.messages())
                                      if stamp_ns(m.header.stamp) > after), None),
                        timeout_s, 'a fresh heightmap')

    def executor_outcome(self, command: PoseArray, timeout_s: float = 30.0):
        """(message, values) of the first status of `command` that is not 'executing'."""
        stamp = stamp_ns(command.header.stamp)

        def outcome():
            for array in self.executor_status.messages():
                status = array.status[0]
                if stamp_ns(array.header.stamp) == stamp and \
                        not status.message.startswith('executing'):
                    return status.message, {v.key: v.value for v in status.values}
            return None
        return wait_for(outcome, timeout_s, f'the outcome of command {stamp}')

    def executing_phases(self, command: PoseArray) -> List[str]:
        stamp = stamp_ns(command.header.stamp)
        phases: List[str] = []
        for array in self.executor_status.messages():
            values = {v.key: v.value for v in array.status[0].values}
            if stamp_ns(array.header.stamp) == stamp and values['state'] == 'executing' \
                    and (not phases or phases[-1] != values['phase']):
                phases.append(values['phase'])
        return phases

    def planner_finished(self, timeout_s: float) -> str:
        return wait_for(lambda: self.planner.status if self.planner.status.startswith(
            ('finished', 'error', 'stopped')) else None, timeout_s, 'the planner to finish')

    def oracle_command(self) -> PoseArray:
        """The bridge oracle's current action as a command, with the tip heights of the
        latest heightmap (the planner's convention)."""
        message = wait_for(lambda: self.oracle.latest if self.oracle.latest is not None
                           and len(self.oracle.latest.poses) == 2 else None, 10.0,
                           'an oracle action')
        pick, place = message.poses
        action = PickPlace(Pose2D(pick.position.x, pick.position.y, 0.0),
                           Pose2D(place.position.x, place.position.y, yaw_of(place.orientation)))
        height, _ = image_to_array(self.heights.latest)
        heights = tip_heights(height, action, self.workspace)
        return self.command(tip_pose(action.pick, heights.pick_m),
                            tip_pose(action.place, heights.place_m))

    def command(self, *poses: Pose) -> PoseArray:
        message = PoseArray()
        message.header.stamp = self.probe.get_clock().now().to_msg()
        message.header.frame_id = self.workspace.frame_id
        message.poses = list(poses)
        return message

    def send(self, message: PoseArray) -> PoseArray:
        self.commands.publish(message)
        return message

    # --- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.stop_planner()
            for executor, thread in self._spins:
                executor.shutdown(timeout_sec=5.0)
                thread.join(timeout=5.0)
        finally:
            for node in reversed(self._nodes):
                node.destroy_node()
            self._nodes.clear()
            rclpy.try_shutdown(context=self.context)


@pytest.fixture(scope='module')
def graph():
    built = Graph()
    try:
        yield built
    finally:
        built.close()


@pytest.fixture
def namespaced_graph():
    """The graph with every node in /cell1."""
    built = Graph(namespace='/cell1')
    try:
        yield built
    finally:
        built.close()


def limit_problems(message: JointTrajectory) -> List[str]:
    """check_limits of the samples rebuilt from a JointTrajectory message."""
    samples = samples_from_trajectory(message, DESCRIPTION.arm_joint_names)
    return check_limits(samples, DESCRIPTION.joint_limits, require_rest_at_ends=True)


@pytest.fixture
def trajectories(graph):
    """The trajectory recorder; every trajectory sent during the test is checked against
    the Franka limits afterwards."""
    began = time.monotonic()
    yield graph.trajectories
    sent = graph.trajectories.messages(since_s=began)
    for index, message in enumerate(sent):
        problems = limit_problems(message)
        assert not problems, f'trajectory {index} of {len(sent)}: ' + '; '.join(problems[:5])
