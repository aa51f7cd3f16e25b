"""Fuse the RGB-D cameras of the cell into the top-down colour and height maps.

For every camera of the calibration file (parameter `calibration_file`, required: the sim
bridge and the demo pass tvf_sim_bridge's sim_cameras.yaml, a real cell its own) the node
subscribes, with sensor-data QoS, to colour (rgb8 or bgr8), depth (32FC1 metres or 16UC1
millimetres, 0 = no data) and camera_info on the `{camera}` topic templates. Colour and
depth images of all cameras are matched by approximate time (frame_sync.FrameSync: every
stamp of a set within `sync_tolerance_s` of the others); camera_info is not part of the
set, the latest one of each camera is used.

Subscriptions are best effort by default, which matches reliable and best-effort drivers.
Between processes, Fast DDS sends a message larger than its shared-memory segment (512 KiB
by default; a 640 x 480 image is 0.9 to 1.2 MB) over UDP, where a best-effort reader loses
most of them with the default socket buffers; `reliable_images: true` subscribes reliably
instead (the publisher must then be reliable, as drivers are). Within one process nothing
is lost either way.

Every complete set is checked before anything is published: image encodings, image sizes
against the calibration, a camera_info received for each camera, whose size and K agree
with the calibration (within K_TOLERANCE_PX), and at least one valid depth pixel per camera.
A set that fails gets one throttled error naming the camera and the problem and is skipped:
a corrupted map is never published. Intrinsics are the calibration file's, always: the file
also holds the extrinsics the fusion needs, so it is the one source of truth and a driver
whose camera_info disagrees with it is reported (its images do not fit the calibration)
rather than silently followed.

The base frame follows the parameter `robot` (fr3: fr3_link0, panda: fer_link0; see
tvf_perception.workspace). A camera's parent frame is that base frame (a fixed camera) or
the arm's hand frame (fr3_hand, fer_hand); any other parent is refused at start. A camera on
the hand rides on the arm: its pose at capture time comes from geometry_msgs/PoseStamped on
`hand_pose_topic` (the pose of the hand in the base frame, which the executor publishes from
joint states). The pose nearest the camera's colour stamp, within `hand_pose_tolerance_s`,
is used; without one the set is skipped.

For `camera_info_grace_s` after the first synchronised set arrives, a set that lacks a
camera_info is skipped quietly (the camera_info topics may be discovered after the image
topics, and the cameras may start long after this node); after that, it is an error like
the others.

Output: the fused map (tvf_perception.fusion.fuse_views with the background filter of the
parameters min_height_m and min_value, and with `robust_fusion` the robust fusion of
config/perception.yaml) on `heightmap_color_topic` (rgb8) and `heightmap_height_topic`
(32FC1, metres above the table), both latched, with ONE stamp, the oldest stamp of the set
(every image of the map was taken at or after it), and frame_id = the workspace frame.
With the robust fusion, a camera that sees no table (no valid depth, a covered lens, depth
at one value) is left out of the map with a throttled warning naming it; the others still
fuse. A set in which no camera is usable is refused.

Temporal filter (`temporal_frames`, default the `temporal_filter` section of
config/perception.yaml; 1 = off, every set is fused and published): each camera's frames go
through tvf_perception.temporal_filter (the per-pixel median over the last `temporal_frames`
frames of the scene at rest). When any camera's new frame shows a scene that moved (the arm
in the view, a block put down; TemporalDepthFilter.moved), or a wrist camera's parent pose
changed by more than 1 mm or 0.1 deg, every camera's window starts afresh with that set. A
map is published only from a full window, once per `temporal_frames` sets (disjoint
windows), stamped with the oldest set of the window: every frame in it was taken at or
after that stamp, so the planner, which waits for a map stamped after the motion it
commanded ended, gets one made only of frames of the scene at rest, within two windows of
the end of the motion (about 0.5 s at 8 frames and 30 fps). While the scene moves, nothing
is published and the last map stays latched.

Calibration self-check (tvf_perception.calibration_check): on the first fused set after
start (`self_check_on_start`) and on a std_srvs/Trigger call of `check_service`, each
camera's table plane is compared with its calibration, and with blocks in view the cameras
are registered against each other horizontally: tilt, height offset, residual and any
sideways offset per camera go to the log (a warning past `self_check_max_tilt_deg` /
`self_check_max_height_offset_m` / `self_check_max_horizontal_shift_m`, naming the camera) and to
diagnostic_msgs/DiagnosticArray on `diagnostics_topic`. A Trigger call of `refine_service`
re-levels every camera that warns to its table (and shifts it back when it is off the
others sideways), writes the calibration file with the refined poses atomically (the old
one kept beside it as `<file>.<UTC time>.bak`) and fuses with them from then on.

Health (tvf_perception.node_health_messages, on `diagnostics_topic` every
`diagnostics_period_s` and on change): one status named after the node (`perception_health`:
ERROR while the latest set was refused, WARN before the first map or when the latest is
older than STALE_HEIGHTMAP_S), followed by the latest calibration check of each camera.
"""

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Deque, Dict, List, Optional

from geometry_msgs.msg import PoseStamped
import numpy as np
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from tvf_perception import ros_interfaces
from tvf_perception.calibration_check import (check_views, ERROR, OK, refine_camera,
                                              SelfCheckConfig, write_refined_calibration)
from tvf_perception.camera import CameraModel, check_parent_frames, load_calibration, pose_matrix
from tvf_perception.frame_sync import FrameSync, StampedHistory, SyncedSet
from tvf_perception.fusion import (BackgroundFilter, CameraView, fuse_views, FusedHeightmap,
                                   load_background_filter, load_robust_fusion, RobustFusionConfig)
from tvf_perception.image_messages import (array_to_image, color_to_rgb, depth_to_metres,
                                           image_to_array, ImageEncodingError)
from tvf_perception.node_health import (format_age, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN,
                                        NodeHealth)
from tvf_perception.node_health_messages import diagnostic_status, NodeHealthPublisher
from tvf_perception.node_main import declare_dataclass_parameters, run_node
from tvf_perception.temporal_filter import (load_temporal_filter, TemporalDepthFilter,
                                            TemporalFilterConfig)
from tvf_perception.workspace import DEFAULT_ROBOT, load_robot_frames, load_workspace

# camera_info's K may differ from the calibration's by float rounding only.
K_TOLERANCE_PX = 1e-3
_THROTTLE_S = 2.0
_COLOR, _DEPTH = 'color', 'depth'
# A wrist camera whose parent moved by more than this since the window began restarts it.
_WRIST_MOTION_M = 0.001
_WRIST_MOTION_RAD = np.radians(0.1)
# A heightmap older than this is reported (WARN): the planner's default
# max_observation_age_s, beyond which it would not plan on it.
STALE_HEIGHTMAP_S = 5.0
_CHECK_LEVELS = {OK: LEVEL_OK, ERROR: LEVEL_ERROR}


def perception_health(published_count: int, rejected_count: int, last_error: str,
                      last_set_refused: bool, heightmap_age_s: Optional[float],
                      cameras: List[str], cameras_with_info: List[str]) -> NodeHealth:
    """The perception node's health (module docstring)."""
    if last_set_refused:
        level, message = LEVEL_ERROR, last_error
    elif heightmap_age_s is None:
        missing = sorted(set(cameras) - set(cameras_with_info))
        level, message = LEVEL_WARN, 'no heightmap yet' + (
            f' (no camera_info from {missing})' if missing else '')
    elif heightmap_age_s > STALE_HEIGHTMAP_S:
        level, message = LEVEL_WARN, f'the latest heightmap is {heightmap_age_s:.1f} s old'
    else:
        level, message = LEVEL_OK, f'fusing {len(cameras)} cameras'
    return NodeHealth.of(level, message, heightmaps_published=published_count,
                         sets_refused=rejected_count, last_error=last_error,
                         heightmap_age_s=format_age(heightmap_age_s),
                         cameras=','.join(cameras),
                         cameras_with_info=','.join(cameras_with_info))


@dataclass(frozen=True)
class PerceptionParameters(ros_interfaces.CameraTopics):
    """The perception node's parameters (module docstring), every one read-only, the camera
    topics (CameraTopics) first. Defaults that belong to a config keep it as their one owner:
    the background filter's thresholds and the temporal window from config/perception.yaml,
    the robust fusion on where that file enables it, the self-check thresholds from
    SelfCheckConfig, topic and service names from ros_interfaces."""

    calibration_file: str = ''
    workspace_file: str = ''
    robot: str = DEFAULT_ROBOT
    hand_pose_topic: str = ros_interfaces.HAND_POSE_TOPIC
    sync_tolerance_s: float = 0.05
    hand_pose_tolerance_s: float = 0.05
    camera_info_grace_s: float = 1.0
    reliable_images: bool = False
    sync_queue_size: int = 8
    min_height_m: float = field(default_factory=lambda: load_background_filter().min_height_m)
    min_value: float = field(default_factory=lambda: load_background_filter().min_value)
    heightmap_color_topic: str = ros_interfaces.HEIGHTMAP_COLOR_TOPIC
    heightmap_height_topic: str = ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC
    robust_fusion: bool = field(default_factory=lambda: load_robust_fusion() is not None)
    self_check_on_start: bool = True
    self_check_max_tilt_deg: float = SelfCheckConfig.max_tilt_deg
    self_check_max_height_offset_m: float = SelfCheckConfig.max_height_offset_m
    self_check_max_horizontal_shift_m: float = SelfCheckConfig.max_horizontal_shift_m
    check_service: str = ros_interfaces.CALIBRATION_CHECK_SERVICE
    refine_service: str = ros_interfaces.CALIBRATION_REFINE_SERVICE
    diagnostics_topic: str = ros_interfaces.DIAGNOSTICS_TOPIC
    diagnostics_period_s: float = 1.0
    temporal_frames: int = field(default_factory=lambda: load_temporal_filter().frames)

    def __post_init__(self):
        if not self.calibration_file:
            raise ValueError('parameter calibration_file is required: the camera calibration '
                             'YAML of this cell (tvf_sim_bridge/config/sim_cameras.yaml in '
                             'simulation)')
        for name in ('reliable_images', 'robust_fusion', 'self_check_on_start'):
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise ValueError(f'parameter {name} must be a bool, got {value!r}')
        for name in ('sync_tolerance_s', 'hand_pose_tolerance_s', 'camera_info_grace_s'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f'parameter {name} must be a finite number >= 0, got {value}')
        frames = self.temporal_frames
        if isinstance(frames, bool) or not isinstance(frames, int):
            raise ValueError(f'parameter temporal_frames must be an integer, got {frames!r}')


class FrameSetError(ValueError):
    """A synchronised set of images that cannot be fused; the message names the camera."""


def _seconds_to_ns(seconds: float) -> int:
    return int(round(seconds * ros_interfaces.NS_PER_S))


class PerceptionNode(Node):
    """See the module docstring. `published_count`, `rejected_count`, `accepted_sets` (sets
    that passed the checks) and `last_error` are public for tests and diagnostics;
    `parameters` holds the PerceptionParameters the node was started with."""

    def __init__(self, **kwargs):
        super().__init__('perception', **kwargs)
        p = self.parameters = declare_dataclass_parameters(self, PerceptionParameters)
        default_robust = load_robust_fusion()
        self._init_temporal_window(replace(load_temporal_filter(), frames=p.temporal_frames))
        self.map_stamp_ns: Optional[int] = None
        self.accepted_sets = 0
        self.calibration_file = p.calibration_file
        self.cameras: List[CameraModel] = load_calibration(p.calibration_file)
        self.robust = (default_robust or RobustFusionConfig()) if p.robust_fusion else None
        self.self_check_config = SelfCheckConfig(
            max_tilt_deg=p.self_check_max_tilt_deg,
            max_height_offset_m=p.self_check_max_height_offset_m,
            max_horizontal_shift_m=p.self_check_max_horizontal_shift_m)
        self._check_pending = p.self_check_on_start
        self._last_views: Optional[List[CameraView]] = None
        self.last_checks = []
        # The maps are in the chosen arm's base frame; a camera hangs from it (fixed) or
        # from the arm's hand frame (wrist), whose pose comes on the hand pose topic.
        self.workspace = load_workspace(p.workspace_file or None, robot=p.robot)
        check_parent_frames(self.cameras, load_robot_frames(p.robot, p.workspace_file or None),
                            p.calibration_file, p.robot)
        self.background = BackgroundFilter(min_height_m=p.min_height_m, min_value=p.min_value)
        self._sync = FrameSync([(c.name, kind) for c in self.cameras for kind in (_COLOR, _DEPTH)],
                               tolerance_ns=_seconds_to_ns(p.sync_tolerance_s),
                               queue_size=p.sync_queue_size)
        self._hand_pose_tolerance_ns = _seconds_to_ns(p.hand_pose_tolerance_s)
        self._hand_poses = StampedHistory()
        self._infos: Dict[str, CameraInfo] = {}
        self._info_grace_ns = _seconds_to_ns(p.camera_info_grace_s)
        # When the first synchronised set arrived: the camera_info grace runs from there.
        self._first_set_ns: Optional[int] = None
        self._info_topics = {c.name: p.camera_info_topic.format(camera=c.name)
                             for c in self.cameras}
        self.published_count = 0
        self.rejected_count = 0
        self.last_error = ''
        self._last_set_refused = False
        self._published_ns: Optional[int] = None
        self._connect(p)
        self.get_logger().info(
            f'fusing {[c.name for c in self.cameras]} into a {self.workspace.rows} x '
            f'{self.workspace.cols} map on {p.heightmap_color_topic} and '
            f'{p.heightmap_height_topic}')

    def _connect(self, p: PerceptionParameters) -> None:
        """Create the publishers, services and subscriptions on the names of `p`, and the
        health publisher."""
        self._color_pub = self.create_publisher(Image, p.heightmap_color_topic,
                                                ros_interfaces.LATCHED_QOS)
        self._height_pub = self.create_publisher(Image, p.heightmap_height_topic,
                                                 ros_interfaces.LATCHED_QOS)
        self.health = NodeHealthPublisher(self, self._health_report, ','.join(
            c.name for c in self.cameras), p.diagnostics_period_s, p.diagnostics_topic,
            extra=self._check_statuses)
        self.create_service(Trigger, p.check_service, self._on_check)
        self.create_service(Trigger, p.refine_service, self._on_refine)
        self._subscribe_cameras(p.color_topic, p.depth_topic, p.reliable_images)
        base = self.workspace.frame_id
        wrist_parents = sorted({c.parent_frame for c in self.cameras if c.parent_frame != base})
        self._hand_parent: Optional[str] = wrist_parents[0] if wrist_parents else None
        self._wrist_cameras = {c.name for c in self.cameras if c.parent_frame != base}
        if self._hand_parent is not None:
            self.create_subscription(PoseStamped, p.hand_pose_topic, self._on_hand_pose,
                                     ros_interfaces.SENSOR_QOS)

    def _init_temporal_window(self, temporal: TemporalFilterConfig) -> None:
        """The temporal filter `temporal` of each camera, its window empty."""
        self.temporal: TemporalFilterConfig = temporal
        self._filters: Dict[str, TemporalDepthFilter] = {}
        self._window_stamps: Deque[int] = deque(maxlen=self.temporal.frames)
        self._window_poses: Dict[str, np.ndarray] = {}
        self._sets_since_map = 0

    def _subscribe_cameras(self, color_topic: str, depth_topic: str,
                           reliable_images: bool) -> None:
        """Subscribe every camera's colour, depth and camera_info (topics with `{camera}`)."""
        qos = ros_interfaces.RELIABLE_SENSOR_QOS if reliable_images else ros_interfaces.SENSOR_QOS
        for camera in self.cameras:
            name = camera.name
            self.create_subscription(
                Image, color_topic.format(camera=name),
                lambda message, name=name: self._on_image(name, _COLOR, message), qos)
            self.create_subscription(
                Image, depth_topic.format(camera=name),
                lambda message, name=name: self._on_image(name, _DEPTH, message), qos)
            info = self.create_subscription(
                CameraInfo, self._info_topics[name],
                lambda message, name=name: self._infos.__setitem__(name, message), qos)
            # Messages name the resolved topic (namespace and remapping applied).
            self._info_topics[name] = info.topic_name

    @property
    def cameras_with_info(self) -> List[str]:
        """Names of the cameras whose camera_info has arrived."""
        return sorted(self._infos)

    # --- inputs -------------------------------------------------------------------------
    def _on_image(self, camera: str, kind: str, message: Image) -> None:
        synced = self._sync.push((camera, kind), ros_interfaces.stamp_to_ns(message.header.stamp),
                                 message)
        if synced is not None:
            self._process(synced)

    def _on_hand_pose(self, message: PoseStamped) -> None:
        if message.header.frame_id != self.workspace.frame_id:
            self._reject(f'hand pose is given in frame {message.header.frame_id!r}, not the '
                         f'base frame {self.workspace.frame_id!r}; ignored')
            return
        position, orientation = message.pose.position, message.pose.orientation
        quat = (orientation.x, orientation.y, orientation.z, orientation.w)
        values = (position.x, position.y, position.z, *quat)
        if not np.all(np.isfinite(values)) or abs(np.linalg.norm(quat) - 1.0) > 1e-3:
            self._reject(f'hand pose is not finite with a unit quaternion: {values}; ignored')
            return
        self._hand_poses.add(ros_interfaces.stamp_to_ns(message.header.stamp),
                             pose_matrix((position.x, position.y, position.z), quat))

    # --- a synchronised set -------------------------------------------------------------
    def _reject(self, message: str) -> None:
        self.rejected_count += 1
        self.last_error = message
        self.get_logger().error(message, throttle_duration_sec=_THROTTLE_S)

    def _refused(self, message: str) -> None:
        """A synchronised set refused: no map from it."""
        self._reject(message)
        self._last_set_refused = True
        self.health.refresh()

    def _health_report(self) -> NodeHealth:
        age = None if self._published_ns is None else \
            (self.get_clock().now().nanoseconds - self._published_ns) / ros_interfaces.NS_PER_S
        return perception_health(self.published_count, self.rejected_count, self.last_error,
                                 self._last_set_refused, age, [c.name for c in self.cameras],
                                 self.cameras_with_info)

    def _process(self, synced: SyncedSet) -> None:
        missing = [c.name for c in self.cameras if c.name not in self._infos]
        now_ns = self.get_clock().now().nanoseconds
        if self._first_set_ns is None:
            self._first_set_ns = now_ns
        if missing and now_ns - self._first_set_ns < self._info_grace_ns:
            # The cameras just came up: their camera_info topics may be discovered after
            # the image topics.
            self.get_logger().info(f'waiting for camera_info of {missing}',
                                   throttle_duration_sec=_THROTTLE_S)
            return
        try:
            fused = self.fuse(synced)
        except (FrameSetError, ImageEncodingError) as error:
            self._refused(f'heightmap skipped: {error}')
            return
        if fused is None:
            return
        for report in fused.skipped:
            self.get_logger().warning(f'camera {report.camera!r} left out of the map: '
                                      f'{report.message}', throttle_duration_sec=_THROTTLE_S)
        if self._check_pending:
            self._check_pending = False
            self.run_self_check()
        stamp = Time(nanoseconds=self.map_stamp_ns).to_msg()
        frame = self.workspace.frame_id
        observation = fused.observation
        self._color_pub.publish(array_to_image(observation.color, 'rgb8', stamp, frame))
        self._height_pub.publish(array_to_image(observation.height_m, '32FC1', stamp, frame))
        self.published_count += 1
        self._published_ns = self.get_clock().now().nanoseconds
        self._last_set_refused = False
        self.health.refresh()

    def fuse(self, synced: SyncedSet) -> Optional[FusedHeightmap]:
        """The heightmap of a synchronised set, or None while the temporal filter's window
        fills (module docstring); FrameSetError when the set must not be fused. The map's
        stamp is `map_stamp_ns`."""
        views = [self._view(camera, synced) for camera in self.cameras]
        self.accepted_sets += 1
        self.map_stamp_ns = synced.stamp_ns
        if self.temporal.frames > 1:
            views = self._filtered(views, synced.stamp_ns)
            if views is None:
                return None
        try:
            fused = fuse_views(views, self.workspace, self.background, self.robust)
        except ValueError as error:
            raise FrameSetError(str(error)) from error
        if len(fused.skipped) == len(views):
            raise FrameSetError('no camera is usable: ' + '; '.join(
                f'camera {report.camera!r}: {report.message}' for report in fused.skipped))
        self._last_views = views
        return fused

    # --- temporal filter ----------------------------------------------------------------
    def _wrist_moved(self, view: CameraView) -> bool:
        previous = self._window_poses.get(view.camera.name)
        if previous is None:
            return False
        current = view.camera.optical_in_base()
        turn = np.clip((np.trace(previous[:3, :3].T @ current[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
        return bool(np.linalg.norm(current[:3, 3] - previous[:3, 3]) > _WRIST_MOTION_M
                    or np.arccos(turn) > _WRIST_MOTION_RAD)

    @property
    def frames_in_window(self) -> int:
        """Sets in the temporal filter's window (0 with the filter off or just reset)."""
        return len(self._window_stamps)

    def reset_temporal_filter(self) -> None:
        """Start every camera's window afresh (the scene moved)."""
        for temporal in self._filters.values():
            temporal.reset()
        self._window_stamps.clear()
        self._window_poses.clear()
        self._sets_since_map = 0

    def _filtered(self, views: List[CameraView], stamp_ns: int) -> Optional[List[CameraView]]:
        """Add a set to the windows; the filtered views when a map is due, else None."""
        for view in views:
            if view.camera.name not in self._filters:
                self._filters[view.camera.name] = TemporalDepthFilter(self.temporal)
        if any(self._filters[view.camera.name].moved(view.depth_m, view.camera.depth_range_m)
               or self._wrist_moved(view) for view in views):
            self.reset_temporal_filter()
        for view in views:
            self._filters[view.camera.name].add(view.color, view.depth_m,
                                                view.camera.depth_range_m)
            if view.camera.name in self._wrist_cameras \
                    and view.camera.name not in self._window_poses:
                self._window_poses[view.camera.name] = view.camera.optical_in_base()
        self._window_stamps.append(stamp_ns)
        self._sets_since_map += 1
        if len(self._window_stamps) < self.temporal.frames \
                or self._sets_since_map < self.temporal.frames:
            return None
        self._sets_since_map = 0
        self.map_stamp_ns = self._window_stamps[0]
        filtered = []
        for view in views:
            color, depth = self._filters[view.camera.name].result()
            filtered.append(CameraView(camera=view.camera, color=color, depth_m=depth))
        return filtered

    # --- calibration self-check ---------------------------------------------------------
    def run_self_check(self) -> list:
        """Check every camera of the latest fused set against the table; log and publish
        diagnostics. Returns the CameraChecks (empty before the first set)."""
        if self._last_views is None:
            return []
        checks = check_views(self._last_views, self.workspace, self.self_check_config)
        self.last_checks = checks
        for check in checks:
            # One call site per severity: rclpy's logger refuses to change it at one site.
            text = f'calibration self-check: {check.message}'
            if check.level == OK:
                self.get_logger().info(text)
            elif check.level == ERROR:
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)
        self.health.publish()
        return checks

    def _check_statuses(self, node_name: str) -> list:
        """The DiagnosticStatus of each camera's latest calibration check."""
        return [diagnostic_status(
            NodeHealth.of(_CHECK_LEVELS.get(check.level, LEVEL_WARN), check.message,
                          tilt_deg=check.tilt_deg, height_offset_m=check.height_offset_m,
                          residual_m=check.residual_m,
                          horizontal_correction_m=None if check.horizontal_m is None
                          else '({:.4f}, {:.4f})'.format(*check.horizontal_m)),
            f'{node_name}: camera {check.camera} calibration', check.camera)
            for check in self.last_checks]

    def _on_check(self, request, response):
        checks = self.run_self_check()
        response.success = bool(checks) and all(check.ok for check in checks)
        response.message = '; '.join(check.message for check in checks) if checks \
            else 'no fused camera set yet: nothing to check'
        return response

    def _on_refine(self, request, response):
        checks = self.run_self_check()
        if not checks:
            response.success, response.message = False, 'no fused camera set yet'
            return response
        by_name = {camera.name: camera for camera in self.cameras}
        refined, problems = {}, []
        for check in checks:
            if check.level == OK:
                continue
            try:
                refined[check.camera] = refine_camera(by_name[check.camera], check,
                                                      self.workspace.frame_id)
            except ValueError as error:
                problems.append(str(error))
        if not refined:
            response.success = not problems
            response.message = '; '.join(problems) or 'every camera is within the thresholds: ' \
                'nothing refined'
            return response
        try:
            backup = write_refined_calibration(self.calibration_file, refined)
        except (OSError, ValueError) as error:
            response.success = False
            response.message = f'refined calibration not written: {error}'
            self.get_logger().error(response.message)
            return response
        self.cameras = [refined.get(camera.name, camera) for camera in self.cameras]
        self._last_views = None  # the next set is fused (and checked) with the new poses
        self._check_pending = True
        response.success = not problems
        response.message = (f'refined {sorted(refined)} in {self.calibration_file} (old file '
                            f'kept as {backup.name})' + ''.join(f'; {p}' for p in problems))
        self.get_logger().warning(f'calibration self-check: {response.message}')
        return response

    def _check_info(self, camera: CameraModel) -> None:
        info = self._infos.get(camera.name)
        if info is None:
            raise FrameSetError(f'camera {camera.name!r}: no camera_info received on '
                                f'{self._info_topics[camera.name]}')
        k = camera.intrinsics
        if (info.width, info.height) != (k.width, k.height):
            raise FrameSetError(f'camera {camera.name!r}: camera_info is {info.width} x '
                                f'{info.height}, the calibration {k.width} x {k.height}')
        info_k = np.asarray(info.k, dtype=np.float64).reshape(3, 3)
        if not np.allclose(info_k, k.matrix, rtol=0.0, atol=K_TOLERANCE_PX):
            raise FrameSetError(f'camera {camera.name!r}: camera_info K {info_k.ravel().tolist()}'
                                f' disagrees with the calibration K {k.matrix.ravel().tolist()}')

    def _view(self, camera: CameraModel, synced: SyncedSet) -> CameraView:
        self._check_info(camera)
        size = (camera.intrinsics.height, camera.intrinsics.width)
        color_message = synced.items[(camera.name, _COLOR)]
        depth_message = synced.items[(camera.name, _DEPTH)]
        color, color_encoding = image_to_array(color_message)
        depth, depth_encoding = image_to_array(depth_message)
        for what, array in (('colour', color), ('depth', depth)):
            if array.shape[:2] != size:
                raise FrameSetError(f'camera {camera.name!r}: {what} image is '
                                    f'{array.shape[1]} x {array.shape[0]}, the calibration '
                                    f'{size[1]} x {size[0]}')
        try:
            color = color_to_rgb(color, color_encoding)
            depth_m = depth_to_metres(depth, depth_encoding)
        except ImageEncodingError as error:
            raise FrameSetError(f'camera {camera.name!r}: {error}') from error
        near, far = camera.depth_range_m
        with np.errstate(invalid='ignore'):
            valid = np.count_nonzero((depth_m > near) & (depth_m < far))
        if valid == 0 and self.robust is None:
            # The robust fusion leaves such a camera out and reports it; the exact one
            # would fuse a map with that camera's cells missing.
            raise FrameSetError(f'camera {camera.name!r}: the depth image has no valid pixel '
                                f'(all NaN, 0 or outside {near}..{far} m)')
        if camera.parent_frame != self.workspace.frame_id:
            stamp_ns = synced.stamps_ns[(camera.name, _COLOR)]
            parent_in_base = self._hand_poses.nearest(stamp_ns, self._hand_pose_tolerance_ns)
            if parent_in_base is None:
                raise FrameSetError(
                    f'camera {camera.name!r}: no hand pose within '
                    f'{self._hand_pose_tolerance_ns * 1e-9:.3f} s of its image stamp')
            camera = camera.with_parent_pose(parent_in_base, self.workspace.frame_id)
        return CameraView(camera=camera, color=np.ascontiguousarray(color),
                          depth_m=np.ascontiguousarray(depth_m))


def main(args=None):
    run_node(PerceptionNode, args, name='perception')


if __name__ == '__main__':
    main()
