"""ROS 2 node executing [pick, place] commands on the Panda (core: tvf_executor.execution).

Subscribes the planner's geometry_msgs/PoseArray [pick, place] and the robot's joint states;
sends trajectory_msgs/JointTrajectory (every 10 ms sample, as a ros2_control
JointTrajectoryController takes it), switches the suction through std_srvs/SetBool and reads
the grasp from std_msgs/Bool. Reports a diagnostic_msgs/DiagnosticArray status (latched, on
every change and at 1 Hz) stamped with the command it refers to, and publishes the pose of the
tool mount link for every joint-state message (wrist cameras are located from it).

Threads: a command is checked and planned in its callback; a worker thread then runs it
while the executor keeps serving joint states, the grasp topic and the service responses.
Every callback is short (planning a command takes about 65 ms), so main() spins a
SingleThreadedExecutor: rclpy's MultiThreadedExecutor busy-waits while a callback is queued
for its thread pool (ros2/rclpy#1223), here one core at 100 % with 50 Hz joint states, which
starved the run's own thread of the GIL for over a second. The callbacks are reentrant all
the same, with a lock each for commands and for the hand-pose kinematics (one pybullet
client each), so the node stays correct on a multi-threaded executor.
"""

from dataclasses import fields
import threading
import time
from typing import Optional

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tvf_executor.execution import (command_from_poses, CommandRejected, ExecutorConfig,
                                    hand_pose_from_tip, joint_positions_by_name, JointReading,
                                    PickPlaceRun, plan_command, Stamp, StatusBoard, SuctionReply)
from tvf_executor.kinematics import PandaKinematics
from tvf_executor.motion import MotionPlan
from tvf_executor.robot import load_robot_description
from tvf_executor.status_messages import status_message
from tvf_executor.trajectory import JointTrajectorySamples
from tvf_perception.node_main import run_node
from tvf_perception.pick_place_messages import message_arrays
from tvf_perception.ros_interfaces import (COMMAND_QOS, EXECUTOR_STATUS_TOPIC, HAND_POSE_TOPIC,
                                           JOINT_STATES_TOPIC, JOINT_TRAJECTORY_TOPIC, LATCHED_QOS,
                                           PICK_PLACE_TOPIC, SENSOR_QOS, SUCTION_GRASPED_TOPIC,
                                           SUCTION_SERVICE)
from tvf_perception.workspace import load_workspace


def trajectory_message(samples: JointTrajectorySamples, joint_names, stamp: Time
                       ) -> JointTrajectory:
    message = JointTrajectory()
    message.header.stamp = stamp
    message.joint_names = list(joint_names)
    for k, t in enumerate(samples.times):
        sec, nanosec = divmod(int(round(float(t) * 1e9)), 1_000_000_000)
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


class ExecutorNode(Node):

    def __init__(self, **kwargs):
        super().__init__('executor_node', **kwargs)
        defaults = ExecutorConfig()
        self.config = ExecutorConfig(**{
            field.name: self.declare_parameter(field.name, getattr(defaults, field.name)).value
            for field in fields(ExecutorConfig)})
        topic = {name: self.declare_parameter(name, default).value for name, default in (
            ('pick_place_topic', PICK_PLACE_TOPIC), ('trajectory_topic', JOINT_TRAJECTORY_TOPIC),
            ('joint_states_topic', JOINT_STATES_TOPIC), ('suction_service', SUCTION_SERVICE),
            ('suction_grasped_topic', SUCTION_GRASPED_TOPIC),
            ('status_topic', EXECUTOR_STATUS_TOPIC), ('hand_pose_topic', HAND_POSE_TOPIC))}
        status_period_s = float(self.declare_parameter('status_period_s', 1.0).value)
        workspace_file = self.declare_parameter('workspace_file', '').value
        robot_file = self.declare_parameter('robot_description_file', '').value
        if not status_period_s > 0:
            raise ValueError(f'status_period_s must be positive, got {status_period_s}')
        self.workspace = load_workspace(workspace_file or None)
        self.description = load_robot_description(robot_file or None)
        if self.description.base_frame != self.workspace.frame_id:
            raise ValueError(f'robot base frame {self.description.base_frame!r} differs from '
                             f'the workspace frame {self.workspace.frame_id!r}')
        self.suction_grasped_topic = topic['suction_grasped_topic']
        self.shutting_down = threading.Event()
        self._joint_lock = threading.Lock()
        self._joint_reading: Optional[JointReading] = None
        self._grasp_condition = threading.Condition()
        self._grasp_reading = None  # (value, steady-clock seconds received)
        self._worker: Optional[threading.Thread] = None
        # One pybullet client per callback group that uses one: they never run concurrently.
        self.planning_kinematics = PandaKinematics(self.description)
        self._hand_kinematics = PandaKinematics(self.description)

        # Reentrant, with locks for what must not run twice at once (module docstring).
        callbacks = ReentrantCallbackGroup()
        self._command_lock = threading.Lock()
        self._hand_lock = threading.Lock()
        self._trajectory_publisher = self.create_publisher(
            JointTrajectory, topic['trajectory_topic'], 10)
        self._status_publisher = self.create_publisher(
            DiagnosticArray, topic['status_topic'], LATCHED_QOS)
        self._hand_publisher = self.create_publisher(PoseStamped, topic['hand_pose_topic'], 10)
        self._suction_client = self.create_client(SetBool, topic['suction_service'],
                                                  callback_group=callbacks)
        self.create_subscription(JointState, topic['joint_states_topic'], self._on_joint_state,
                                 SENSOR_QOS, callback_group=callbacks)
        self.create_subscription(Bool, self.suction_grasped_topic, self._on_grasped, SENSOR_QOS,
                                 callback_group=callbacks)
        self.create_subscription(PoseArray, topic['pick_place_topic'], self._on_command,
                                 COMMAND_QOS, callback_group=callbacks)
        self.board = StatusBoard(lambda status: self._status_publisher.publish(
            status_message(status)))
        self.board.republish()
        self.create_timer(status_period_s, self.board.republish, callback_group=callbacks)
        self._link = _RosRobotLink(self)
        self.get_logger().info(
            f'executor ready: commands on {topic["pick_place_topic"]}, trajectories on '
            f'{topic["trajectory_topic"]}, suction {topic["suction_service"]}')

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
        pose.header.frame_id = self.description.base_frame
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
        deadline = time.monotonic() + timeout_s
        if not self._suction_client.wait_for_service(timeout_sec=timeout_s):
            return None
        future = self._suction_client.call_async(SetBool.Request(data=bool(on)))
        answered = threading.Event()
        future.add_done_callback(lambda _: answered.set())
        if not answered.wait(max(0.0, deadline - time.monotonic())) or \
                future.result() is None:
            self._suction_client.remove_pending_request(future)
            return None
        return SuctionReply(bool(future.result().success), str(future.result().message))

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
            reading = self.latest_joint_reading()
            if reading is None:
                raise CommandRejected('no joint_states received yet')
            age = time.monotonic() - reading.received_s
            if age > self.config.joint_state_timeout_s:
                raise CommandRejected(f'robot not answering: no joint_states for {age:.2f} s')
            plan = plan_command(command, reading.positions, self.planning_kinematics,
                                self.workspace, self.config)
        except CommandRejected as error:
            self._reject(stamp, str(error))
            return
        self.board.begin(stamp, plan.phases[0].name)
        self.get_logger().info(f'executing command {stamp}: {command.action} '
                               f'({plan.duration:.2f} s of motion)')
        self._worker = threading.Thread(target=self._execute, args=(plan,), daemon=True,
                                        name='tvf_executor_run')
        self._worker.start()

    def _execute(self, plan: MotionPlan):
        run = PickPlaceRun(plan, self._link, self.description.joint_limits, self.description,
                           self.config, self.board.executing, log=self.get_logger().info)
        try:
            outcome = run.execute()
            succeeded, reason = outcome.succeeded, outcome.reason
        except Exception as error:  # a bug must not kill the node: report it and stay alive
            succeeded, reason = False, f'internal error: {error!r}'
        if succeeded:
            self.get_logger().info('command succeeded')
        else:
            self.get_logger().error(f'command failed: {reason}')
        self.board.finish(succeeded, reason, self._now_stamp())

    def destroy_node(self):
        self.shutting_down.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        self.planning_kinematics.close()
        self._hand_kinematics.close()
        return super().destroy_node()


def main(args=None):
    run_node(ExecutorNode, args, name='executor')


if __name__ == '__main__':
    main()
