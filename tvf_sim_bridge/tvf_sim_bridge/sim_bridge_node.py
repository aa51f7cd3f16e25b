"""The simulated cell behind the topics a real Panda, its suction cup and RGB-D cameras offer.

The node owns a `SimWorld` (with the arm) and steps its physics in real time on the node's
clock: a timer at `joint_state_rate_hz` runs every 1/240 s step that is due, commanding the
arm's position targets from the latest trajectory at each step, then publishes the joint
states stamped with the physics time.

Robot interface (what a ros2_control Panda with a suction gripper offers):
- publishes sensor_msgs/JointState on `joint_states_topic` (the arm joint names of
  tvf_executor's description of `robot`, fer_joint* or fr3_joint*, mapped onto the pybullet
  Panda's joints; positions, and velocities as the mean over the last
  tick), stamped with the physics time. While the cameras of a capture render (about
  0.15 s, see below) physics and joint states pause and then catch up;
- follows trajectory_msgs/JointTrajectory on `trajectory_topic` like a
  JointTrajectoryController (see trajectory_follower.py): time_from_start counts from
  header.stamp, or from receipt when the stamp is 0 or already past (a late trajectory
  is played whole rather than joined mid-way); positions are interpolated linearly,
  or by cubic splines when every point has velocities; a new trajectory replaces the
  current one. A trajectory with unknown joint names, non-increasing times, NaN or points
  outside the joint limits is rejected (error logged, the current motion goes on).
  Accelerations and efforts of the points are ignored;
- serves std_srvs/SetBool on `suction_service`: true grips the block the tip touches
  (success False and the reason when there is none), false releases; publishes
  std_msgs/Bool "a block is gripped" on `suction_grasped_topic` (latched) when it changes
  and at `suction_state_rate_hz`.

Cameras: every camera of the calibration (default tvf_sim_bridge's sim_cameras.yaml) is
rendered at `camera_rate_hz` (only the pixels that see the workspace; the rest is colour 0
and no depth) and published, all with one stamp, on the `{camera}` topic templates: colour
rgb8, depth 32FC1 metres (NaN = no data) or 16UC1 millimetres (0 = no data) as
`depth_encoding` says, and camera_info (K, P, size, frame_id = the camera's frame_id). The
stamp is when the scene was captured: a capture first brings physics up to now, then holds
it while the cameras render, one camera per callback of the node's single-threaded
executor, so that a suction request or a trajectory waits for at most about two renders
of one camera (tens of milliseconds, a few tenths of a second on a loaded machine), never
for the whole capture; each suction request logs the callbacks that kept the node busy
before it (`callback_times`). Rendering three cameras takes about 0.15 s; on a loaded
machine it can take longer than the camera period: a capture is skipped while the renders
would take more than `max_camera_duty` of the node's time (default 0.5), so the camera rate
drops instead. `sensor_model` names a profile of config/sensor_model.yaml
(tvf_sim_bridge.sensor_model; default 'off', exact images) and `sensor_seed` its seed (-1:
the profile's): the cameras then render from their mounted poses (calibration plus the
profile's calibration errors) and publish a real camera's noise, holes and quantisation,
while camera_info and the calibration stay as they were. Each image published is then the
temporal filter's result over the perception config's window of noise draws of one
render (SimWorld.observation_frames): what the perception node's temporal filter makes of
a 30 fps camera, which the sim cameras at 2 Hz cannot feed it (perception_sim.yaml turns
that filter off), so the graph sees the maps tvf-evaluate's SimWorld sees. The faults are
drawn after the last camera rendered, one camera per callback, with physics running again,
from the world's noise key when the capture rendered (SimWorld.noise_key: the draws
tvf-evaluate makes in the same episode state): they need no scene, and a capture with them
takes about three times as long.

Simulation services (std_srvs/Trigger; the task and seed are the node parameters `task`
and `seed`: set them first, e.g. with rclpy's AsyncParameterClient). `task` takes only the
name of a packaged task (config/tasks/<name>.yaml); a spec file elsewhere goes in the
separate parameter `task_file` (a path; when set it replaces `task`, '' = unset). A refused
value keeps the current task, and the refusal never quotes the file:
- `reset_service`: a new scene, world.reset(the task, scene_rng(its name, seed)), arm
  at home, suction off;
- `show_goal_service`: the goal of (task, seed) laid out by the oracle, kinematically (the
  arm stays home), so the cameras see the built structure; success = the oracle built it;
- `evaluate_service`: always success True, message JSON
  {"success": bool, "progress": float, "matched": int, "blocks": int}.
- `set_silent_service` (std_srvs/SetBool, default SIM_SET_SILENT_SERVICE), which sets
  the parameter `silent` (setting it directly does the same): while silent the bridge
  publishes no joint states and ignores trajectories, and the arm stops and holds where
  it is (the robot "going silent" of the fault tests). Physics, suction and cameras go on.

Oracle action: geometry_msgs/PoseArray [pick, place] on `oracle_action_topic` (latched),
the scripted oracle's next action for the current scene, published after each reset and
after show_goal, and whenever the blocks have come to rest after the suction released a
block; an empty PoseArray when the oracle has nothing left to do. Pose convention (shared
with the executor, frame_id = the workspace frame):
- position x, y: the SE(2) position of the pick or place (metres, base frame);
- position z: the suction tip height to reach. Pick: the top of the block (its centre z
  + half a block). Place: the top of the block once placed, i.e. the target centre z +
  half a block (the tip height at release);
- orientation: a rotation by yaw about +z. Pick yaw is 0; place yaw is the turn of the
  block between pick and place (the PickPlace action semantics of tvf_sim_bridge.oracle).

Health on /diagnostics (`sim_bridge_health`: task, seed, the last camera tick's duration,
how far physics was behind real time at the last tick) every `diagnostics_period_s` and on
change.
"""

import collections
from dataclasses import dataclass, field, fields
import json
import math
import time
from typing import Deque, Optional, Tuple
import warnings

from geometry_msgs.msg import PoseArray
import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from tvf_executor.robot import ROBOTS
from tvf_perception import ros_interfaces
from tvf_perception.camera import CameraModel, load_calibration
from tvf_perception.image_messages import array_to_image
from tvf_perception.node_health import (format_age, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN,
                                        NodeHealth)
from tvf_perception.node_health_messages import NodeHealthPublisher
from tvf_perception.node_main import (declare_dataclass_parameters,
                                      refuse_bad_parameter_changes, run_node)
from tvf_perception.pick_place_messages import pick_place_message
from tvf_perception.validation import require_number, require_positive_float
from tvf_perception.workspace import BLOCK_SIZE_M, PickPlace
from tvf_sim_bridge.oracle import oracle_action
from tvf_sim_bridge.oracle_rollout import run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.sensor_model import load_sensor_model_config
from tvf_sim_bridge.sim_cameras import load_sim_cameras
from tvf_sim_bridge.tasks import load_packaged_task, load_task_spec, TaskSpec
from tvf_sim_bridge.trajectory_follower import JointTrajectoryCommand, TrajectoryFollower
from tvf_sim_bridge.world import (SETTLE_ANGULAR_SPEED_RAD_S, SETTLE_LINEAR_SPEED_M_S, SIM_ROBOT,
                                  SimWorld, TIME_STEP_S)

SIM_SET_SILENT_SERVICE = ros_interfaces.SIM_SET_SILENT_SERVICE
DRIVER_QOS = ros_interfaces.DRIVER_QOS
DEPTH_ENCODINGS = ('32FC1', '16UC1')
# After the suction releases, the blocks count as settled once they have moved slower than
# the world's rest thresholds over one physics tick, no sooner than this after the release
# (the block is still motionless at the instant of release) and no later than the timeout.
SETTLE_MIN_DELAY_S = 0.1
SETTLE_TIMEOUT_S = 3.0
_STEPS_PER_S = round(1.0 / TIME_STEP_S)
_THROTTLE_S = 2.0
# A capture longer than this is logged: physics holds while it renders.
_SLOW_CAMERA_TICK_S = 0.5
# Each suction request logs the callbacks of at least _BUSY_MIN_S in the _BUSY_WINDOW_S before.
_BUSY_WINDOW_S = 3.0
_BUSY_MIN_S = 0.03
# Between two cameras of a capture the executor serves what is waiting; it takes ready timers
# first, so a request that came during one render is served after the next at the latest.
_CAPTURE_CHUNK_PERIOD_S = 0.001


@dataclass
class _Capture:
    """A capture in progress: its stamp, depth encoding, when it began (monotonic s), the
    world's noise_key then (the sensor's faults are drawn after physics ran on), the exact
    views rendered so far, the views with the sensor's faults made of them so far,
    and the seconds spent on both."""

    stamp: object
    encoding: str
    began_s: float
    noise_key: tuple
    exact: list = field(default_factory=list)
    views: list = field(default_factory=list)
    render_s: float = 0.0

    def rendering(self, cameras: int) -> bool:
        """Whether cameras are still to render the scene (physics holds meanwhile)."""
        return len(self.exact) < cameras


def sim_bridge_health(task: str, seed: int, silent: bool, camera_tick_s: Optional[float],
                      physics_lag_s: float, max_catch_up_s: float, last_error: str
                      ) -> NodeHealth:
    """The sim bridge's health: ERROR while silent (the simulated robot does not answer),
    WARN after a refused trajectory or a failed reset or show_goal (`last_error`, until the
    next reset), while a camera tick takes longer than _SLOW_CAMERA_TICK_S or physics is
    further behind real time than `max_catch_up_s` (it skips ahead), else OK."""
    if silent:
        level, message = LEVEL_ERROR, 'silent: no joint states, trajectories ignored'
    elif last_error:
        level, message = LEVEL_WARN, last_error
    elif camera_tick_s is not None and camera_tick_s > _SLOW_CAMERA_TICK_S:
        level, message = LEVEL_WARN, f'slow cameras: the last tick took {camera_tick_s:.2f} s'
    elif physics_lag_s > max_catch_up_s:
        level, message = LEVEL_WARN, f'physics {physics_lag_s:.2f} s behind real time'
    else:
        level, message = LEVEL_OK, f'simulating task {task!r} seed {seed}'
    return NodeHealth.of(level, message, task=task, seed=seed, silent=silent,
                         camera_tick_s=format_age(camera_tick_s), physics_lag_s=physics_lag_s,
                         last_error=last_error)


def command_from_message(message: JointTrajectory) -> JointTrajectoryCommand:
    """The trajectory of a JointTrajectory message; ValueError on inconsistent points."""
    if not message.points:
        raise ValueError('joint trajectory has no points')
    joints = len(message.joint_names)
    times, positions, velocities = [], [], []
    for index, point in enumerate(message.points):
        if len(point.positions) != joints:
            raise ValueError(f'point {index} has {len(point.positions)} positions for '
                             f'{joints} joints')
        if len(point.velocities) not in (0, joints):
            raise ValueError(f'point {index} has {len(point.velocities)} velocities for '
                             f'{joints} joints')
        times.append(point.time_from_start.sec + point.time_from_start.nanosec * 1e-9)
        positions.append(list(point.positions))
        velocities.append(list(point.velocities))
    with_velocities = [bool(v) for v in velocities]
    if any(with_velocities) and not all(with_velocities):
        raise ValueError('either every point or no point of a joint trajectory must have '
                         'velocities')
    return JointTrajectoryCommand(joint_names=tuple(message.joint_names), times_s=times,
                                  positions=positions,
                                  velocities=velocities if all(with_velocities) else None)


def camera_info_message(camera: CameraModel, stamp) -> CameraInfo:
    """CameraInfo of a rectified pinhole camera (no distortion), frame_id = its frame."""
    k = camera.intrinsics
    info = CameraInfo()
    info.header.stamp = stamp
    info.header.frame_id = camera.frame_id
    info.width, info.height = k.width, k.height
    info.distortion_model = 'plumb_bob'
    info.d = [0.0] * 5
    info.k = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def depth_to_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """16UC1 millimetres of a float depth image in metres; no data (NaN, inf, <= 0 or beyond
    the uint16 range) becomes 0, as RealSense drivers write it."""
    with np.errstate(invalid='ignore'):
        millimetres = np.round(depth_m.astype(np.float64) * 1000.0)
        valid = np.isfinite(millimetres) & (millimetres > 0) & (millimetres <= 65535)
    return np.where(valid, millimetres, 0).astype(np.uint16)


def dynamic_parameter_problem(name: str, value) -> str:
    """Why `value` is not acceptable for the dynamic parameter `name` ('' when it is): the
    check of a new value, and of the value the node starts with."""
    if name == 'task':
        try:
            load_packaged_task(str(value))
        except ValueError as error:
            return f'parameter task: {error} (a spec file goes in parameter task_file)'
    elif name == 'task_file':
        if not isinstance(value, str):
            return f'parameter task_file must be a path string, got {type(value).__name__}'
        try:
            if value:
                load_task_spec(value)
        except ValueError as error:
            return f'parameter task_file: {error}'
    elif name == 'seed':
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            return f'parameter seed must be an integer >= 0, got {value!r}'
    elif name == 'depth_encoding':
        if value not in DEPTH_ENCODINGS:
            return f'parameter depth_encoding must be one of {DEPTH_ENCODINGS}, got {value!r}'
    elif name == 'silent':
        if not isinstance(value, bool):
            return f'parameter silent must be a bool, got {value!r}'
    return ''


@dataclass(frozen=True)
class SimBridgeParameters(ros_interfaces.CameraTopics):
    """The sim bridge's read-only parameters (module docstring), the camera topics
    (CameraTopics) first; topic and service names default to ros_interfaces'."""

    calibration_file: str = ''  # '' = tvf_sim_bridge's config/sim_cameras.yaml
    robot: str = SIM_ROBOT
    joint_states_topic: str = ros_interfaces.JOINT_STATES_TOPIC
    trajectory_topic: str = ros_interfaces.JOINT_TRAJECTORY_TOPIC
    suction_service: str = ros_interfaces.SUCTION_SERVICE
    suction_grasped_topic: str = ros_interfaces.SUCTION_GRASPED_TOPIC
    camera_rate_hz: float = 2.0
    max_camera_duty: float = 0.5
    joint_state_rate_hz: float = 100.0
    suction_state_rate_hz: float = 10.0
    max_catch_up_s: float = 0.25
    reset_service: str = ros_interfaces.SIM_RESET_SERVICE
    show_goal_service: str = ros_interfaces.SIM_SHOW_GOAL_SERVICE
    evaluate_service: str = ros_interfaces.SIM_EVALUATE_SERVICE
    set_silent_service: str = SIM_SET_SILENT_SERVICE
    oracle_action_topic: str = ros_interfaces.SIM_ORACLE_ACTION_TOPIC
    sensor_model: str = 'off'
    sensor_seed: int = -1  # -1: the profile's seed
    diagnostics_period_s: float = 1.0

    def __post_init__(self):
        if self.robot not in ROBOTS:
            raise ValueError(f'parameter robot must be one of {list(ROBOTS)}, got '
                             f'{self.robot!r}')
        for name in ('camera_rate_hz', 'joint_state_rate_hz', 'suction_state_rate_hz'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0) or \
                    (value == 0 and name == 'joint_state_rate_hz'):
                raise ValueError(f'parameter {name} must be a finite rate > 0 (camera and '
                                 f'suction rates: >= 0, 0 = off), got {value}')
        require_number('parameter max_camera_duty', self.max_camera_duty, low=0.0, high=1.0,
                       low_open=True)
        require_positive_float('parameter max_catch_up_s', self.max_catch_up_s)


@dataclass(frozen=True)
class SimBridgeDynamicParameters:
    """The sim bridge's parameters that may change while it runs (module docstring), each
    value checked by dynamic_parameter_problem."""

    task: str = 'tower'
    task_file: str = ''
    seed: int = 0
    depth_encoding: str = '32FC1'
    silent: bool = False

    def __post_init__(self):
        for name in (f.name for f in fields(self)):
            problem = dynamic_parameter_problem(name, getattr(self, name))
            if problem:
                raise ValueError(problem)


class SimBridgeNode(Node):
    """See the module docstring. `world` is public for in-process tests; `parameters` holds
    the SimBridgeParameters it was started with (the dynamic ones are node parameters)."""

    def __init__(self, **kwargs):
        super().__init__('sim_bridge', **kwargs)
        p = self.parameters = declare_dataclass_parameters(self, SimBridgeParameters)
        dynamic = declare_dataclass_parameters(self, SimBridgeDynamicParameters, read_only=False)
        self._task, self._task_file, self._seed = dynamic.task, dynamic.task_file, dynamic.seed
        self._depth_encoding, self._silent = dynamic.depth_encoding, dynamic.silent
        sensor_model = load_sensor_model_config(
            p.sensor_model, seed=None if p.sensor_seed < 0 else p.sensor_seed)

        cameras = load_calibration(p.calibration_file) if p.calibration_file \
            else load_sim_cameras()
        self.world = SimWorld(cameras=cameras, robot=p.robot, sensor_model=sensor_model)
        self.last_error = ''
        robot = self.world.robot
        self._joint_names = robot.arm_joint_names
        self._follower = TrajectoryFollower(self._joint_names, robot.joint_limits,
                                            robot.home_joint_positions)
        self._origin_ns = self.get_clock().now().nanoseconds
        self._physics_epoch_ns = self._origin_ns
        self._physics_steps = 0
        self._last_q: Optional[np.ndarray] = None
        self._grasped_published: Optional[bool] = None
        self._settle_since_ns: Optional[int] = None
        self._last_block_poses: Optional[np.ndarray] = None
        try:
            self._new_scene()
        except BaseException:
            self.world.close()
            raise

        # `{robot_type}` in the topic (the default) names the chosen arm's controller.
        trajectory_topic = p.trajectory_topic.format(robot_type=robot.robot_type)
        self._connect(p, trajectory_topic)
        self._publish_grasped()
        self._publish_oracle_action()
        self.get_logger().info(
            f'sim bridge up: task {self.world.spec.name!r} seed {self._seed}, '
            f'{len(self.world.cameras)} cameras at {p.camera_rate_hz} Hz, joint states at '
            f'{p.joint_state_rate_hz} Hz on {p.joint_states_topic}, trajectories on '
            f'{trajectory_topic}')

    def _connect(self, p: SimBridgeParameters, trajectory_topic: str) -> None:
        """Create the publishers, subscriptions, services, parameter callbacks and timers on
        the topic and service names of `p` (the trajectory topic resolved), and the health
        publisher."""
        # (callback name, start, end) in monotonic seconds of the latest callbacks (_timed).
        self.callback_times: Deque[Tuple[str, float, float]] = collections.deque(maxlen=600)
        self._camera_not_before_s = 0.0
        self._capture: Optional[_Capture] = None
        self._camera_tick_s: Optional[float] = None  # the last capture's duration
        self._physics_lag_s = 0.0  # how far physics was behind real time at the last tick
        self.health = NodeHealthPublisher(self, self._health_report, 'pybullet',
                                          p.diagnostics_period_s)
        self._joint_state_pub = self.create_publisher(JointState, p.joint_states_topic,
                                                      DRIVER_QOS)
        self._grasped_pub = self.create_publisher(Bool, p.suction_grasped_topic,
                                                  ros_interfaces.LATCHED_QOS)
        self._oracle_pub = self.create_publisher(PoseArray, p.oracle_action_topic,
                                                 ros_interfaces.LATCHED_QOS)
        self._camera_pubs = [
            (camera,
             self.create_publisher(CameraInfo, p.camera_info_topic.format(camera=camera.name),
                                   DRIVER_QOS),
             self.create_publisher(Image, p.color_topic.format(camera=camera.name),
                                   DRIVER_QOS),
             self.create_publisher(Image, p.depth_topic.format(camera=camera.name),
                                   DRIVER_QOS))
            for camera in self.world.cameras]
        timed = self._timed
        self.create_subscription(JointTrajectory, trajectory_topic,
                                 timed('trajectory', self._on_trajectory),
                                 ros_interfaces.COMMAND_QOS)
        self.create_service(SetBool, p.suction_service, timed('suction', self._on_suction))
        self.create_service(Trigger, p.reset_service, timed('reset', self._on_reset))
        self.create_service(Trigger, p.show_goal_service,
                            timed('show_goal', self._on_show_goal))
        self.create_service(Trigger, p.evaluate_service, timed('evaluate', self._on_evaluate))
        self.create_service(SetBool, p.set_silent_service, self._on_set_silent)
        refuse_bad_parameter_changes(self, dynamic_parameter_problem)
        self.add_post_set_parameters_callback(self._after_set_parameters)

        self.create_timer(1.0 / p.joint_state_rate_hz, timed('physics', self._on_physics_tick))
        if p.camera_rate_hz > 0:
            self.create_timer(1.0 / p.camera_rate_hz, timed('camera', self._on_camera_tick))
        # Renders the next camera of a capture in progress; started by the camera tick.
        self._capture_timer = self.create_timer(_CAPTURE_CHUNK_PERIOD_S,
                                                timed('render', self._on_capture_chunk))
        self._capture_timer.cancel()
        if p.suction_state_rate_hz > 0:
            self.create_timer(1.0 / p.suction_state_rate_hz, self._publish_grasped)

    def _timed(self, name: str, callback):
        """`callback` recording (name, start, end) in `callback_times` (monotonic s): what
        kept the node's one thread busy, logged with each suction request."""
        def timed(*args):
            began = time.monotonic()
            try:
                return callback(*args)
            finally:
                self.callback_times.append((name, began, time.monotonic()))
        return timed

    def busy_before(self, now_s: float, window_s: float = _BUSY_WINDOW_S,
                    min_s: float = _BUSY_MIN_S) -> list:
        """(name, began s before now_s, took s) of each callback of the last window_s that
        took min_s or more."""
        return [(name, round(now_s - began, 3), round(end - began, 3))
                for name, began, end in self.callback_times
                if now_s - began <= window_s and end - began >= min_s]

    # --- parameters ---------------------------------------------------------------------
    def _after_set_parameters(self, parameters) -> None:
        for parameter in parameters:
            if parameter.name == 'task':
                self._task = str(parameter.value)
            elif parameter.name == 'task_file':
                self._task_file = str(parameter.value)
            elif parameter.name == 'seed':
                self._seed = int(parameter.value)
            elif parameter.name == 'depth_encoding':
                self._depth_encoding = str(parameter.value)
            elif parameter.name == 'silent':
                self._apply_silent(bool(parameter.value))

    # --- time and physics ---------------------------------------------------------------
    def _health_report(self) -> NodeHealth:
        return sim_bridge_health(self.world.spec.name, self._seed, self._silent,
                                 self._camera_tick_s, self._physics_lag_s,
                                 self.parameters.max_catch_up_s, self.last_error)

    def _physics_ns(self) -> int:
        return (self._physics_epoch_ns
                + self._physics_steps * ros_interfaces.NS_PER_S // _STEPS_PER_S)

    def _seconds(self, stamp_ns: int) -> float:
        """Follower time: seconds since the node started."""
        return (stamp_ns - self._origin_ns) * 1e-9

    def _on_physics_tick(self) -> None:
        if self._capture is not None and self._capture.rendering(len(self.world.cameras)):
            return  # the scene holds while the cameras of a capture render; caught up after
        now_ns = self.get_clock().now().nanoseconds
        due = (now_ns - self._physics_ns()) * _STEPS_PER_S // ros_interfaces.NS_PER_S
        self._physics_lag_s = max(int(due), 0) * TIME_STEP_S
        max_steps = max(1, int(self.parameters.max_catch_up_s * _STEPS_PER_S))
        if due > max_steps:
            self.get_logger().warn(
                f'physics fell {due * TIME_STEP_S:.3f} s behind real time; skipping ahead',
                throttle_duration_sec=_THROTTLE_S)
            self._physics_epoch_ns = now_ns - max_steps * ros_interfaces.NS_PER_S // _STEPS_PER_S
            self._physics_steps = 0
            due = max_steps
        for _ in range(max(int(due), 0)):
            self._physics_steps += 1
            if not self._silent:
                setpoint = self._follower.sample(self._seconds(self._physics_ns()))
                self.world.set_joint_targets(setpoint.positions, setpoint.velocities)
            self.world.step(1)
        if due <= 0:
            return
        stamp = Time(nanoseconds=self._physics_ns()).to_msg()
        q = self.world.joint_positions()
        previous, self._last_q = self._last_q, q
        if not self._silent:
            state = JointState()
            state.header.stamp = stamp
            state.name = list(self._joint_names)
            state.position = q.tolist()
            if previous is not None:
                state.velocity = ((q - previous) / (due * TIME_STEP_S)).tolist()
            self._joint_state_pub.publish(state)
        if self._grasped_published != self.world.suction_holding():
            self._publish_grasped()
        if self._settle_since_ns is not None:
            self._watch_settling(due)

    def _watch_settling(self, steps: int) -> None:
        poses = self.world.block_poses()
        previous, self._last_block_poses = self._last_block_poses, poses
        elapsed_s = (self._physics_ns() - self._settle_since_ns) * 1e-9
        if previous is None or previous.shape != poses.shape or elapsed_s < SETTLE_MIN_DELAY_S:
            return
        dt = steps * TIME_STEP_S
        speed = np.linalg.norm(poses[:, :3] - previous[:, :3], axis=1) / dt
        turn = np.abs(np.angle(np.exp(1j * (poses[:, 3] - previous[:, 3])))) / dt
        resting = bool(np.all(speed < SETTLE_LINEAR_SPEED_M_S)
                       and np.all(turn < SETTLE_ANGULAR_SPEED_RAD_S))
        if resting or elapsed_s > SETTLE_TIMEOUT_S:
            self._settle_since_ns = None
            self._last_block_poses = None
            self._publish_oracle_action()

    # --- robot interface ----------------------------------------------------------------
    def _error(self, message: str) -> None:
        self.last_error = message
        self.get_logger().error(message, throttle_duration_sec=_THROTTLE_S)
        self.health.refresh()

    def _refuse(self, response: Trigger.Response, service: str, error: Exception):
        """`response` refusing a call of `service` for `error` (logged, kept as last_error)."""
        self._error(f'{service} failed: {error}')
        response.success, response.message = False, str(error)
        return response

    def _on_trajectory(self, message: JointTrajectory) -> None:
        if self._silent:
            self.get_logger().warn('silent: ignoring a joint trajectory',
                                   throttle_duration_sec=_THROTTLE_S)
            return
        now_ns = self.get_clock().now().nanoseconds
        stamp_ns = ros_interfaces.stamp_to_ns(message.header.stamp)
        # A trajectory stamped in the past (a loaded machine delivered it late) is played
        # whole from its arrival: sampling it mid-way would make the arm jump.
        start_ns = max(stamp_ns, now_ns)
        try:
            command = command_from_message(message)
            self._follower.start(command, self._seconds(start_ns), self._seconds(now_ns))
        except ValueError as error:
            self._error(f'rejected joint trajectory: {error}')

    def _on_suction(self, request: SetBool.Request, response: SetBool.Response):
        busy = self.busy_before(time.monotonic())
        self.get_logger().info(f'suction {"on" if request.data else "off"} requested; callbacks '
                               f'of {_BUSY_MIN_S:.2f} s or more in the last {_BUSY_WINDOW_S} s '
                               f'(name, began s ago, took s): {busy}')
        world = self.world
        if request.data:
            if world.suction_holding():
                response.success = True
                response.message = f'already holding block {world.held_block_index()}'
            elif world.suction_on():
                response.success = True
                response.message = f'gripped block {world.held_block_index()}'
            else:
                x, y, z = world.suction_tip_point()
                response.success = False
                response.message = (f'the suction tip at ({x:.3f}, {y:.3f}, {z:.3f}) m touches '
                                    f'no block')
        else:
            held = world.held_block_index()
            world.suction_off()
            response.success = True
            response.message = 'suction off (nothing was held)' if held is None \
                else f'released block {held}'
            if held is not None:
                self._settle_since_ns = self._physics_ns()
                self._last_block_poses = None
        self._publish_grasped()
        return response

    def _publish_grasped(self) -> None:
        holding = self.world.suction_holding()
        self._grasped_pub.publish(Bool(data=holding))
        self._grasped_published = holding

    def _apply_silent(self, silent: bool) -> None:
        if silent and not self._silent:
            # The arm stops where it is.
            limits = self.world.robot.joint_limits
            self._follower.hold(np.clip(self.world.joint_positions(), limits.position_min,
                                        limits.position_max))
            self.get_logger().warn('silent: no joint states, trajectories ignored')
        elif not silent and self._silent:
            self.get_logger().info('silent mode off')
        self._silent = silent
        self.health.refresh()

    def _on_set_silent(self, request: SetBool.Request, response: SetBool.Response):
        # Through the parameter, so that it always tells the mode.
        result = self.set_parameters([Parameter('silent', value=bool(request.data))])[0]
        response.success = bool(result.successful)
        response.message = ('silent' if self._silent else 'publishing') if result.successful \
            else result.reason
        return response

    # --- cameras ------------------------------------------------------------------------
    def _on_camera_tick(self) -> None:
        """Start a capture: physics catches up to now, then holds while the cameras render
        one per `_on_capture_chunk` callback, so that services and trajectories are served
        between two renders instead of waiting for all of them."""
        if self._capture is not None:
            return  # the previous capture is still rendering
        if time.monotonic() < self._camera_not_before_s:
            return  # rendering would take more than max_camera_duty of the node's time
        # The stamp is when the scene is captured: the physics state rendered is that of now
        # (not of the last physics tick, which may be a catch-up behind).
        self._on_physics_tick()
        self._capture = _Capture(stamp=Time(nanoseconds=self._physics_ns()).to_msg(),
                                 encoding=self._depth_encoding, began_s=time.monotonic(),
                                 noise_key=self.world.noise_key)
        self._capture_timer.reset()

    def _on_capture_chunk(self) -> None:
        capture = self._capture
        if capture is None:
            self._capture_timer.cancel()
            return
        began = time.monotonic()
        cameras = len(self.world.cameras)
        if capture.rendering(cameras):
            capture.exact.append(self.world.render_exact_view(len(capture.exact),
                                                              workspace_only=True))
        else:  # the sensor's faults need no scene: physics runs again between these
            capture.views.append(self.world.sensor_view(capture.exact[len(capture.views)],
                                                        self.world.observation_frames,
                                                        capture.noise_key))
        capture.render_s += time.monotonic() - began
        views = capture.views if self.world.sensor is not None else capture.exact
        if len(views) < cameras:
            return
        self._capture_timer.cancel()
        self._capture = None
        published = time.monotonic()
        stamp = capture.stamp
        for (camera, info_pub, color_pub, depth_pub), view in zip(self._camera_pubs, views):
            depth = view.depth_m if capture.encoding == '32FC1' \
                else depth_to_millimetres(view.depth_m)
            info_pub.publish(camera_info_message(camera, stamp))
            color_pub.publish(array_to_image(view.color, 'rgb8', stamp, camera.frame_id))
            depth_pub.publish(array_to_image(depth, capture.encoding, stamp, camera.frame_id))
        done = time.monotonic()
        busy_s = capture.render_s + (done - published)
        self._camera_tick_s = done - capture.began_s
        self._camera_not_before_s = capture.began_s + busy_s / self.parameters.max_camera_duty
        if done - capture.began_s > _SLOW_CAMERA_TICK_S:
            self.get_logger().warn(f'camera capture took {done - capture.began_s:.2f} s '
                                   f'(render {capture.render_s:.2f} s, publish '
                                   f'{done - published:.2f} s)')

    # --- simulation services ------------------------------------------------------------
    def _spec(self) -> TaskSpec:
        """The task to lay out: the spec in `task_file` when set, else packaged `task`."""
        return load_task_spec(self._task_file) if self._task_file else \
            load_packaged_task(self._task)

    def _new_scene(self) -> None:
        spec = self._spec()
        self.world.reset(spec, scene_rng(spec.name, self._seed))
        self._after_world_change()

    def _after_world_change(self) -> None:
        """The world was reset or rearranged: the arm holds home, nothing waits to settle,
        a capture of the old scene is dropped."""
        self._capture = None
        self._follower.hold(self.world.robot.home_joint_positions)
        self._settle_since_ns = None
        self._last_block_poses = None
        self._last_q = None
        # The rearrangement took wall time but is instantaneous for the arm: physics resumes
        # from now instead of catching up.
        self._physics_epoch_ns = max(self.get_clock().now().nanoseconds, self._physics_ns())
        self._physics_steps = 0

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        try:
            self._new_scene()
        except ValueError as error:
            return self._refuse(response, 'reset', error)
        self.last_error = ''  # a new scene: earlier refusals are history
        self.health.refresh()
        self._publish_grasped()
        self._publish_oracle_action()
        response.success = True
        response.message = (f'task {self.world.spec.name!r} seed {self._seed}: '
                            f'{len(self.world.block_ids)} blocks')
        return response

    def _on_show_goal(self, request: Trigger.Request, response: Trigger.Response):
        try:
            spec = self._spec()
            rollout = run_oracle_episode(self.world, spec, scene_rng(spec.name, self._seed),
                                         observe=False)
        except ValueError as error:
            return self._refuse(response, 'show_goal', error)
        self._after_world_change()
        self._publish_grasped()
        self._publish_oracle_action()
        response.success = bool(rollout.score.success) and not rollout.failure
        response.message = rollout.failure or (
            f'goal of task {spec.name!r} seed {self._seed}: progress '
            f'{rollout.score.progress:.2f}')
        return response

    def _on_evaluate(self, request: Trigger.Request, response: Trigger.Response):
        score = self.world.score()
        response.success = True
        response.message = json.dumps({'success': bool(score.success),
                                       'progress': float(score.progress),
                                       'matched': len(score.matches),
                                       'blocks': len(self.world.block_ids)})
        return response

    def oracle_command(self) -> Tuple[Optional[PickPlace], float, float]:
        """The oracle's next action and the tip heights of its pick (the top of the block it
        picks) and place (the top of the target it fills); (None, 0, 0) when it has nothing
        left to do."""
        blocks, targets = self.world.block_poses(), self.world.target_poses()
        action = oracle_action(blocks, targets, self.world.spec)
        if action is None:
            return None, 0.0, 0.0
        half = 0.5 * BLOCK_SIZE_M
        block = int(np.argmin(np.hypot(blocks[:, 0] - action.pick.x,
                                       blocks[:, 1] - action.pick.y)))
        target = int(np.argmin(np.hypot(targets[:, 0] - action.place.x,
                                        targets[:, 1] - action.place.y)))
        return action, float(blocks[block, 2] + half), float(targets[target, 2] + half)

    def _publish_oracle_action(self) -> None:
        self._oracle_pub.publish(pick_place_message(
            *self.oracle_command(), self.world.workspace.frame_id,
            Time(nanoseconds=self._physics_ns()).to_msg()))

    def destroy_node(self):
        self.world.close()
        return super().destroy_node()


def main(args=None):
    # rclpy drops a service response the middleware could not send (the client's reader not
    # matched in time) with a RuntimeWarning, shown once per process by default: show each.
    warnings.filterwarnings('always', message='failed to send response')
    run_node(SimBridgeNode, args, name='sim_bridge')


if __name__ == '__main__':
    main()
