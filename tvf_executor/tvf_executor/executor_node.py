"""ROS 2 node executing [pick, place] commands on a Franka arm (core: tvf_executor.execution).

The arm is the parameter `robot` (fr3 or panda: config/robots/<robot>.yaml), which names the
joints in commands and joint states and, through `{robot_type}` in the default
`trajectory_topic`, the franka_ros2 controller. Before anything moves a command is refused
(status `rejected`, the reason naming the topic) when nothing subscribes to the trajectory
topic or the joint states are missing or stale.

Services (std_srvs/Trigger): `stop_service` ends the running command at once with a hold at
the measured joint positions (state `stopped`; the suction stays as it is). While no command
runs, the operator's decisions after a stop or an abort with a held block:
`put_down_service` carries the block to the free table spot nearest the tip (in the latest
heightmap on `heightmap_height_topic`), releases it there and goes home, as a command of its
own (status `executing put_down...`); `release_service` switches the suction off where the
arm is. SIGINT and SIGTERM stop the running command the same way before
the node shuts down (main()).

Subscribes the planner's geometry_msgs/PoseArray [pick, place] and the robot's joint states;
sends trajectory_msgs/JointTrajectory (every 10 ms sample, as a ros2_control
JointTrajectoryController takes it), switches the suction through std_srvs/SetBool and reads
the grasp from std_msgs/Bool. Reports a diagnostic_msgs/DiagnosticArray status (latched, on
every change and at 1 Hz) stamped with the command it refers to, and publishes the pose of the
tool mount link for every joint-state message (wrist cameras are located from it). Its health
(tvf_executor.status.executor_health: state, last failure, joint-state age, trajectory
subscribers, how many recent grips the pick search found below the map's height, a WARN when
3 of the last 10 did) goes to /diagnostics every `diagnostics_period_s` and on change.

Threads: a command is checked and planned in its callback; a worker thread then runs it
while the executor keeps serving joint states, the grasp topic and the service responses.
Every callback is short (planning a command takes about 65 ms), so main() spins a
SingleThreadedExecutor: rclpy's MultiThreadedExecutor busy-waits while a callback is queued
for its thread pool (ros2/rclpy#1223), here one core at 100 % with 50 Hz joint states, which
starved the run's own thread of the GIL for over a second. The callbacks are reentrant all
the same, with a lock each for commands and for the hand-pose kinematics (one pybullet
client each), so the node stays correct on a multi-threaded executor.
"""

from dataclasses import dataclass
import signal
import threading
import time
from typing import Optional, Tuple

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration as RclpyDuration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tvf_executor.execution import (command_from_poses, CommandRejected, ExecutorConfig,
                                    ExecutorStatus, hand_pose_from_tip, joint_positions_by_name,
                                    JointReading, PickPlaceRun, plan_command, Stamp, StatusBoard,
                                    SuctionReply)
from tvf_executor.kinematics import PandaKinematics
from tvf_executor.motion import MotionRejected, plan_put_down
from tvf_executor.put_down import nearest_free_spot, NoFreeSpot
from tvf_executor.robot import DEFAULT_ROBOT, load_robot_description, ROBOTS
from tvf_executor.status import (executor_health, PickHeightMonitor, STATE_FAILED,
                                 STATE_REJECTED, STATE_STOPPED)
from tvf_executor.status_messages import status_message
from tvf_executor.trajectory import JointTrajectorySamples
from tvf_perception.frame_sync import NS_PER_S
from tvf_perception.image_messages import image_to_array
from tvf_perception.node_health import NodeHealth
from tvf_perception.node_health_messages import NodeHealthPublisher
from tvf_perception.node_main import declare_dataclass_parameters, STARTUP_ERRORS
from tvf_perception.pick_place_messages import message_arrays
from tvf_perception.ros_interfaces import (COMMAND_QOS, EXECUTOR_PUT_DOWN_SERVICE,
                                           EXECUTOR_RELEASE_SERVICE, EXECUTOR_STATUS_TOPIC,
                                           EXECUTOR_STOP_SERVICE, HAND_POSE_TOPIC,
                                           HEIGHTMAP_HEIGHT_TOPIC, JOINT_STATES_TOPIC,
                                           JOINT_TRAJECTORY_TOPIC, LATCHED_QOS, PICK_PLACE_TOPIC,
                                           SENSOR_QOS, SUCTION_GRASPED_TOPIC, SUCTION_SERVICE)
from tvf_perception.workspace import load_workspace


def trajectory_message(samples: JointTrajectorySamples, joint_names, stamp: Time
                       ) -> JointTrajectory:
    message = JointTrajectory()
    message.header.stamp = stamp
    message.joint_names = list(joint_names)
    for k, t in enumerate(samples.times):
        sec, nanosec = divmod(int(round(float(t) * NS_PER_S)), NS_PER_S)
        message.points.append(JointTrajectoryPoint(
            positions=samples.positions[k].tolist(), velocities=samples.velocities[k].tolist(),
            accelerations=samples.accelerations[k].tolist(),
            time_from_start=Duration(sec=sec, nanosec=nanosec)))
    return message


class _RosRobotLink:
    """execution.RobotLink over the node's publisher, joint-state cache and suction client."""

    def __init__(self, node: 'ExecutorNode'):
        self._node = node

    def now_s(self) -> float:
        return time.monotonic()

    def wait_s(self, seconds: float) -> bool:
        return self._node.shutting_down.wait(seconds)

    def send_trajectory(self, samples: JointTrajectorySamples) -> None:
        self._node.publish_trajectory(samples)

    def latest_joint_reading(self) -> Optional[JointReading]:
        return self._node.latest_joint_reading()

    def call_suction(self, on: bool, timeout_s: float) -> Optional[SuctionReply]:
        return self._node.call_suction(on, timeout_s)

    def wait_for_grasp(self, since_s: float, timeout_s: float) -> Optional[bool]:
        return self._node.wait_for_grasp(since_s, timeout_s)


@dataclass(frozen=True)
class ExecutorNodeParameters:
    """The executor node's parameters besides ExecutorConfig's (module docstring): the arm and
    its files, topic and service names (default: ros_interfaces'), the status and health
    periods."""

    pick_place_topic: str = PICK_PLACE_TOPIC
    trajectory_topic: str = JOINT_TRAJECTORY_TOPIC
    joint_states_topic: str = JOINT_STATES_TOPIC
    suction_service: str = SUCTION_SERVICE
    suction_grasped_topic: str = SUCTION_GRASPED_TOPIC
    status_topic: str = EXECUTOR_STATUS_TOPIC
    hand_pose_topic: str = HAND_POSE_TOPIC
    stop_service: str = EXECUTOR_STOP_SERVICE
    release_service: str = EXECUTOR_RELEASE_SERVICE
    put_down_service: str = EXECUTOR_PUT_DOWN_SERVICE
    heightmap_height_topic: str = HEIGHTMAP_HEIGHT_TOPIC
    status_period_s: float = 1.0
    diagnostics_period_s: float = 1.0
    robot: str = DEFAULT_ROBOT
    workspace_file: str = ''  # '' = tvf_perception's config/workspace.yaml
    robot_description_file: str = ''  # '' = config/robots/<robot>.yaml

    def __post_init__(self):
        if not self.status_period_s > 0:
            raise ValueError(f'parameter status_period_s must be positive, got '
                             f'{self.status_period_s}')
        if self.robot not in ROBOTS:
            raise ValueError(f'parameter robot must be one of {list(ROBOTS)}, got '
                             f'{self.robot!r}')


class ExecutorNode(Node):
    """See the module docstring. `config` (ExecutorConfig) and `parameters`
    (ExecutorNodeParameters) hold the parameters it was started with."""

    def __init__(self, **kwargs):
        super().__init__('executor_node', **kwargs)
        # Not read-only, as every parameter of this node has always been declared.
        self.config = declare_dataclass_parameters(self, ExecutorConfig(), read_only=False)
        p = self.parameters = declare_dataclass_parameters(self, ExecutorNodeParameters(),
                                                           read_only=False)
        # Commands, the status and the hand pose are in the chosen arm's base frame.
        self.workspace = load_workspace(p.workspace_file or None, robot=p.robot)
        self.description = load_robot_description(p.robot_description_file or None,
                                                  robot=p.robot)
        if self.config.max_tip_speed_m_s >= self.description.cartesian_speed_max_m_s:
            raise ValueError(f'max_tip_speed_m_s {self.config.max_tip_speed_m_s} m/s is not '
                             f'below the {p.robot} limit '
                             f'{self.description.cartesian_speed_max_m_s} m/s')
        self.suction_grasped_topic = p.suction_grasped_topic
        self.shutting_down = threading.Event()
        self._joint_lock = threading.Lock()
        self._joint_reading: Optional[JointReading] = None
        self._grasp_condition = threading.Condition()
        self._grasp_reading = None  # (value, steady-clock seconds received)
        self._worker: Optional[threading.Thread] = None
        self._run: Optional[PickPlaceRun] = None
        self._closing = False
        self._stop_count = 0  # stop requests so far (a command planned meanwhile is dropped)
        # One pybullet client per callback group that uses one: they never run concurrently.
        self.planning_kinematics = PandaKinematics(self.description)
        self._hand_kinematics = PandaKinematics(self.description)
        self._command_lock = threading.Lock()
        self._run_lock = threading.Lock()
        self._hand_lock = threading.Lock()
        self._heightmap = None  # (heights (H, W) in m, Stamp) of the latest map
        # What the health report reads: the board's status as last published (the board
        # calls back under its lock, so the report must not ask the board).
        self._current_status = ExecutorStatus()
        self._last_failure = ''
        self._connect(p)
        self._link = _RosRobotLink(self)
        self.get_logger().info(
            f'executor ready ({p.robot}, base frame {self.workspace.frame_id}): commands on '
            f'{p.pick_place_topic}, '
            f'trajectories on {self.trajectory_topic}, joint states on '
            f'{self.joint_states_topic}, suction {p.suction_service}, stop '
            f'{p.stop_service}')

    def _connect(self, p: ExecutorNodeParameters) -> None:
        """Create the publishers, subscriptions, client, services and timer on the names of
        `p`, the health publisher and the status board (which publishes at once)."""
        # Reentrant, with locks for what must not run twice at once (module docstring).
        callbacks = ReentrantCallbackGroup()
        # `{robot_type}` in the topic (the default) names the chosen arm's controller.
        self._trajectory_publisher = self.create_publisher(
            JointTrajectory, p.trajectory_topic.format(robot_type=self.description.robot_type),
            10)
        self._status_publisher = self.create_publisher(
            DiagnosticArray, p.status_topic, LATCHED_QOS)
        self._hand_publisher = self.create_publisher(PoseStamped, p.hand_pose_topic, 10)
        self._suction_client = self.create_client(SetBool, p.suction_service,
                                                  callback_group=callbacks)
        self._joint_state_subscription = self.create_subscription(
            JointState, p.joint_states_topic, self._on_joint_state, SENSOR_QOS,
            callback_group=callbacks)
        self.create_subscription(Bool, p.suction_grasped_topic, self._on_grasped, SENSOR_QOS,
                                 callback_group=callbacks)
        self.create_subscription(PoseArray, p.pick_place_topic, self._on_command,
                                 COMMAND_QOS, callback_group=callbacks)
        self.create_service(Trigger, p.stop_service, self._on_stop,
                            callback_group=callbacks)
        self.create_service(Trigger, p.release_service, self._on_release,
                            callback_group=callbacks)
        self.create_service(Trigger, p.put_down_service, self._on_put_down,
                            callback_group=callbacks)
        self._heightmap_subscription = self.create_subscription(
            Image, p.heightmap_height_topic, self._on_heightmap, LATCHED_QOS,
            callback_group=callbacks)
        # How often grips need the pick search: a WARN on /diagnostics when the map's
        # block tops read high pick after pick.
        self.pick_heights = PickHeightMonitor()
        self.health = NodeHealthPublisher(self, self._health_report, p.robot,
                                          p.diagnostics_period_s)
        self.board = StatusBoard(self._publish_status)
        self.board.republish()
        self.create_timer(p.status_period_s, self.board.republish, callback_group=callbacks)

    def _publish_status(self, status: ExecutorStatus) -> None:
        self._status_publisher.publish(status_message(status))
        self._current_status = status
        if status.state in (STATE_FAILED, STATE_REJECTED, STATE_STOPPED):
            self._last_failure = status.message
        self.health.refresh()

    def _health_report(self) -> NodeHealth:
        reading = self.latest_joint_reading()
        age = None if reading is None else time.monotonic() - reading.received_s
        return executor_health(self._current_status, self._last_failure, age,
                               self.config.joint_state_timeout_s,
                               self._trajectory_publisher.get_subscription_count(),
                               self.trajectory_topic, self.joint_states_topic,
                               self.pick_heights)

    @property
    def trajectory_topic(self) -> str:
        """The resolved (namespaced, remapped) trajectory topic."""
        return self._trajectory_publisher.topic_name

    @property
    def joint_states_topic(self) -> str:
        return self._joint_state_subscription.topic_name

    # --- robot state ------------------------------------------------------------------
    def latest_joint_reading(self) -> Optional[JointReading]:
        with self._joint_lock:
            return self._joint_reading

    def _on_joint_state(self, message: JointState):
        try:
            q = joint_positions_by_name(message.name, message.position,
                                        self.description.arm_joint_names)
        except ValueError as error:
            self.get_logger().error(f'ignoring joint states: {error}',
                                    throttle_duration_sec=2.0)
            return
        received = time.monotonic()
        with self._hand_lock:
            with self._joint_lock:
                # Two callbacks may overlap: never replace a reading by an older one.
                if self._joint_reading is None or self._joint_reading.received_s <= received:
                    self._joint_reading = JointReading(q, received)
            hand = hand_pose_from_tip(self._hand_kinematics.fk(q),
                                      self.description.suction_tool.tip_offset_m)
        pose = PoseStamped()
        pose.header.stamp = message.header.stamp
        pose.header.frame_id = self.workspace.frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
            float(v) for v in hand[:3, 3])
        (pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z,
         pose.pose.orientation.w) = (float(v) for v in Rotation.from_matrix(hand[:3, :3])
                                     .as_quat())
        self._hand_publisher.publish(pose)

    def _on_grasped(self, message: Bool):
        with self._grasp_condition:
            self._grasp_reading = (bool(message.data), time.monotonic())
            self._grasp_condition.notify_all()

    def wait_for_grasp(self, since_s: float, timeout_s: float) -> Optional[bool]:
        if self.count_publishers(self.suction_grasped_topic) == 0:
            return None
        deadline = time.monotonic() + timeout_s
        with self._grasp_condition:
            while True:
                reading = self._grasp_reading
                if reading is not None and reading[1] >= since_s and reading[0]:
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.shutting_down.is_set():
                    return False
                self._grasp_condition.wait(min(remaining, 0.05))

    def call_suction(self, on: bool, timeout_s: float) -> Optional[SuctionReply]:
        """Switch the suction; None if no answer came within `timeout_s`. A request left
        unanswered for `suction_retry_s` is sent once more (and so on), while the earlier
        ones stay pending: the first answer to any of them counts (switching is
        idempotent). On a loaded graph a reply can be lost until the transport's next
        repair, seconds later; a busy server answers late but does answer."""
        began = time.monotonic()
        deadline = began + timeout_s
        if not self._suction_client.wait_for_service(timeout_sec=timeout_s):
            self.get_logger().error(f'suction service not available within {timeout_s:.2f} s')
            return None
        answered = threading.Event()
        pending = []
        result = None
        try:
            while result is None:
                now = time.monotonic()
                if now >= deadline:
                    break
                future = self._suction_client.call_async(SetBool.Request(data=bool(on)))
                future.add_done_callback(lambda _: answered.set())
                pending.append(future)
                answered.wait(max(0.0, min(self.config.suction_retry_s, deadline - now)))
                answered.clear()
                result = next((f.result() for f in pending
                               if f.done() and f.result() is not None), None)
        finally:
            for future in pending:
                if not future.done():
                    self._suction_client.remove_pending_request(future)
        if result is None:
            self.get_logger().warn(f'suction {"on" if on else "off"}: no answer to '
                                   f'{len(pending)} request(s) within {timeout_s:.2f} s')
            return None
        reply = SuctionReply(bool(result.success), str(result.message))
        self.get_logger().info(f'suction {"on" if on else "off"}: answered in '
                               f'{time.monotonic() - began:.3f} s ({len(pending)} '
                               f'request(s)): {reply.message}')
        return reply

    def publish_trajectory(self, samples: JointTrajectorySamples):
        self._trajectory_publisher.publish(trajectory_message(
            samples, self.description.arm_joint_names, self.get_clock().now().to_msg()))

    # --- commands ---------------------------------------------------------------------
    def _now_stamp(self) -> Stamp:
        return Stamp.from_nanoseconds(self.get_clock().now().nanoseconds)

    def _reject(self, stamp: Stamp, reason: str):
        self.get_logger().error(f'command {stamp} rejected: {reason}', throttle_duration_sec=2.0)
        self.board.reject(stamp, reason, self._now_stamp())

    def _on_command(self, message: PoseArray):
        with self._command_lock:  # one command at a time: the second one sees 'busy'
            self._take_command(message)

    def _take_command(self, message: PoseArray):
        stamp = Stamp(message.header.stamp.sec, message.header.stamp.nanosec)
        current = self.board.status
        if current.busy:
            self._reject(stamp, f'busy executing {current.phase} of command '
                                f'{current.command_stamp}')
            return
        try:
            positions, orientations = message_arrays(message)
            command = command_from_poses(positions, orientations, message.header.frame_id,
                                         self.workspace, self.config.max_tilt_rad)
            reading = self._check_robot_connected()
            stops_before = self._stop_count
            plan = plan_command(command, reading.positions, self.planning_kinematics,
                                self.workspace, self.config)
            # Checked again after planning (about 0.5 s): a controller that went away, or a
            # stop that came meanwhile (on a multi-threaded executor). The joint states are
            # not: on a single-threaded executor none can arrive while this callback plans;
            # the run itself waits for fresh ones before it moves.
            self._check_trajectory_subscriber()
            if self._stop_count != stops_before:
                raise CommandRejected('a stop came while the command was being planned')
        except CommandRejected as error:
            self._reject(stamp, str(error))
            return
        if self._start_run(stamp, plan):
            self.get_logger().info(f'executing command {stamp}: {command.action} '
                                   f'({plan.duration:.2f} s of motion)')

    def _start_run(self, stamp: Stamp, plan) -> bool:
        """Run `plan` on the worker thread as the command `stamp`; False if shutting down."""
        run = PickPlaceRun(plan, self._link, self.description.joint_limits, self.description,
                           self.config, self.board.executing, log=self.get_logger().info,
                           kinematics=self.planning_kinematics)
        with self._run_lock:
            if self._closing:
                self._reject(stamp, 'the executor is shutting down')
                return False
            self.board.begin(stamp, plan.phases[0].name)
            self._run = run
        self._worker = threading.Thread(target=self._execute, args=(run,), daemon=True,
                                        name='tvf_executor_run')
        self._worker.start()
        return True

    def _check_robot_connected(self) -> JointReading:
        """The latest joint reading; CommandRejected naming the topic when nothing listens to
        the trajectories or the joint states are missing or stale."""
        self._check_trajectory_subscriber()
        reading = self.latest_joint_reading()
        if reading is None:
            raise CommandRejected(f'no joint states received on {self.joint_states_topic}')
        age = time.monotonic() - reading.received_s
        if age > self.config.joint_state_timeout_s:
            raise CommandRejected(f'joint states on {self.joint_states_topic} are {age:.2f} s '
                                  f'old (limit {self.config.joint_state_timeout_s:.2f} s): '
                                  'the robot is not answering')
        return reading

    def _check_trajectory_subscriber(self):
        if self._trajectory_publisher.get_subscription_count() == 0:
            raise CommandRejected(f'nothing subscribes to {self.trajectory_topic}: is the '
                                  'trajectory controller running, and is this its topic?')

    def _execute(self, run: PickPlaceRun):
        stopped = False
        try:
            outcome = run.execute()
            succeeded, reason, stopped = outcome.succeeded, outcome.reason, outcome.stopped
            if succeeded:
                self.pick_heights.record(outcome.gripped_below_m)
        except Exception as error:  # a bug must not kill the node: report it and stay alive
            succeeded, reason = False, f'internal error: {error!r}'
            run.stop(reason)  # and hold the arm
        if succeeded:
            self.get_logger().info('command succeeded')
        elif stopped:
            self.get_logger().warn(f'command stopped: {reason}')
        else:
            self.get_logger().error(f'command failed: {reason}')
        with self._run_lock:
            self._run = None
            self.board.finish(succeeded, reason, self._now_stamp(), stopped=stopped)

    # --- stop and operator services -----------------------------------------------------
    def stop_motion(self, reason: str) -> Tuple[bool, str]:
        """Stop the running command now (PickPlaceRun.stop); (whether a command was
        running, what was done)."""
        with self._run_lock:
            run = self._run
            self._stop_count += 1
        if run is None:
            return False, 'no command running: nothing to stop'
        done = run.stop(reason)
        self.get_logger().warn(f'stop: {reason}: {done}')
        return True, done

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response):
        running, done = self.stop_motion('stop requested')
        response.success = True
        response.message = done if not running else f'stopped the running command: {done}'
        return response

    def _on_heightmap(self, message: Image):
        try:
            heights, encoding = image_to_array(message)
        except ValueError as error:
            self.get_logger().error(f'ignoring heightmap: {error}', throttle_duration_sec=2.0)
            return
        if encoding != '32FC1':
            self.get_logger().error(f'ignoring heightmap: encoding {encoding}, not 32FC1',
                                    throttle_duration_sec=2.0)
            return
        self._heightmap = (heights, Stamp(message.header.stamp.sec,
                                          message.header.stamp.nanosec))

    def _on_put_down(self, request: Trigger.Request, response: Trigger.Response):
        with self._command_lock:  # as a command: one at a time
            response.success, response.message = self._put_down()
        if response.success:
            self.get_logger().warn(f'put down: {response.message}')
        else:
            self.get_logger().error(f'put down: {response.message}')
        return response

    def _put_down(self) -> Tuple[bool, str]:
        current = self.board.status
        if current.busy:
            return False, (f'refused: command {current.command_stamp} is executing '
                           f'({current.phase}); stop it first')
        with self._grasp_condition:
            grasp = self._grasp_reading
        if grasp is not None and not grasp[0]:
            return False, f'refused: {self.suction_grasped_topic} reports nothing held'
        if self._heightmap is None:
            return False, (f'refused: no heightmap received on '
                           f'{self._heightmap_subscription.topic_name}')
        heights, map_stamp = self._heightmap
        try:
            reading = self._check_robot_connected()
            tip = self.planning_kinematics.fk(reading.positions)[:3, 3]
            spot = nearest_free_spot(heights, self.workspace, tip[:2])
            config = self.config
            plan = plan_put_down(
                reading.positions, spot, config.put_down_tip_height_m,
                self.planning_kinematics, self.description.joint_limits, self.workspace,
                approach_height_m=config.approach_height_m,
                transfer_height_m=config.transfer_height_m,
                q_home=self.description.home_joint_positions if config.return_home else None,
                dt=config.sample_dt_s, safety_factor=config.safety_factor,
                max_tip_speed_m_s=config.max_tip_speed_m_s,
                final_approach_distance_m=config.final_approach_distance_m,
                final_approach_speed_m_s=config.final_approach_speed_m_s)
        except (CommandRejected, MotionRejected, NoFreeSpot) as error:
            return False, f'refused: {error}'
        stamp = self._now_stamp()
        if not self._start_run(stamp, plan):
            return False, 'refused: the executor is shutting down'
        return True, (f'putting the block down at ({spot[0]:.3f}, {spot[1]:.3f}) m, the free '
                      f'spot nearest the tip in the heightmap of {map_stamp}: command '
                      f'{stamp}, {plan.duration:.1f} s of motion (status follows)')

    async def _on_release(self, request: Trigger.Request, response: Trigger.Response):
        # A coroutine: the suction call's answer arrives through this same executor, which a
        # blocking wait inside the callback would never let spin.
        current = self.board.status
        timeout_s = self.config.suction_timeout_s
        if current.busy:
            response.success = False
            response.message = (f'refused: command {current.command_stamp} is executing '
                                f'({current.phase}); stop it first')
            return response
        if not self._suction_client.service_is_ready():
            response.success = False
            response.message = (f'the suction service {self._suction_client.srv_name} is not '
                                'available')
            return response
        future = self._suction_client.call_async(SetBool.Request(data=False))
        timer = self.create_timer(timeout_s, future.cancel)
        try:
            reply = await future
        finally:
            self.destroy_timer(timer)
        if reply is None:
            self._suction_client.remove_pending_request(future)
            response.success = False
            response.message = f'the suction service did not answer within {timeout_s:.2f} s'
        else:
            response.success = bool(reply.success)
            response.message = ('suction off: a held block was released where it is'
                                if reply.success else f'the suction service refused: '
                                f'{reply.message or "no message"}')
        self.get_logger().warn(f'release: {response.message}')
        return response

    def shut_down(self, reason: str) -> None:
        """Stop any running command (its hold is sent now, while the publisher still works)
        and end the worker; the node accepts no command afterwards. Idempotent."""
        with self._run_lock:
            self._closing = True  # no new command from here on
        # The stop first: its reason is what the run reports, not the wake-up below.
        self.stop_motion(reason)
        self.shutting_down.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        # Let the reliable hold reach the controller before the publisher goes away.
        self._trajectory_publisher.wait_for_all_acked(RclpyDuration(seconds=1.0))

    def destroy_node(self):
        self.shut_down('executor shutting down')
        self.planning_kinematics.close()
        self._hand_kinematics.close()
        return super().destroy_node()


def main(args=None):
    """Spin the node until SIGINT or SIGTERM; then stop the running command (the hold goes
    out while the context is still valid), destroy the node and exit 0.

    rclpy's own signal handler would shut the context down first, after which the run's
    thread can no longer publish (RCLError: publisher's context is invalid) and the arm
    plays its last trajectory to the end; so rclpy installs none here, and the spin loop
    wakes every 50 ms to see the signal."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    received = threading.Event()
    names = {}

    def on_signal(number, frame):
        names.setdefault('signal', signal.Signals(number).name)
        received.set()

    previous = {number: signal.signal(number, on_signal)
                for number in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        node = ExecutorNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not received.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
        if received.is_set():
            node.get_logger().warn(f'{names["signal"]}: stopping')
            node.shut_down(f'executor received {names["signal"]}')
    except ExternalShutdownException:
        pass
    except STARTUP_ERRORS as error:
        get_logger('executor').fatal(str(error))
        raise SystemExit(1)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for number, handler in previous.items():
            signal.signal(number, handler)


if __name__ == '__main__':
    main()
