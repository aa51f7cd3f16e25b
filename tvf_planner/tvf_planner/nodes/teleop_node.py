"""Collect demonstrations by clicking: the teleop node (core: tvf_planner.teleop.session).

Clicks: geometry_msgs/PointStamped on `clicked_point_topic` (RViz "Publish Point", in the
workspace frame) and geometry_msgs/Point pixel clicks on the colour map (rqt_image_view's
`<image topic>_mouse_left`: x the column, y the row). The first click is the pick, the
second the place; the place yaw is the dynamic parameter `place_yaw_deg`, also set by
std_msgs/Float64 on `place_yaw_topic`. The pair goes to the executor as the planner sends
its commands (geometry_msgs/PoseArray [pick tip pose, place tip pose] on `pick_place_topic`,
stamped now, tip heights from the height map) and becomes a step once the executor reports
that command succeeded.

Services: `finish_service` (std_srvs/Trigger) writes the episode atomically to
`<output_dir>/<split>/<task>/episode_<seed>.npz` (message: the path) and starts the next one
with the next free seed; `abort_service` drops it (nothing written) and stops the executor's
motion; `undo_service` forgets the pending pick; `mark_random_service` (std_srvs/SetBool)
marks the next step as a deliberate random action. std_msgs/String on `status_topic`
(latched) says what the node waits for; a refused click or request is logged and published there as
'rejected: <why> -- <what it waits for>'. At start-up, temporary episode files that a killed
writer left in the task folder are removed. Health on /diagnostics
(tvf_planner.teleop.session.teleop_health: episode, recorded steps) every
`diagnostics_period_s` and on change.
"""

from dataclasses import dataclass, fields, replace
import math
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point, PointStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import Float64, String
from std_srvs.srv import SetBool, Trigger

from tvf_perception import ros_interfaces
from tvf_perception.node_health import NodeHealth
from tvf_perception.node_health_messages import NodeHealthPublisher
from tvf_perception.node_main import (declare_dataclass_parameters,
                                      refuse_bad_parameter_changes, run_node)
from tvf_planner.learning.dataset import episode_path, write_episode
from tvf_planner.nodes import commanding
from tvf_planner.teleop.session import (image_click_pixel, next_free_seed, PickStored,
                                        remove_stale_temp_files, teleop_health, TeleopCommand,
                                        TeleopConfig, TeleopRejected, TeleopSession)

_THROTTLE_S = commanding.THROTTLE_S
# The command acknowledgement timeout is checked this often.
_TIMER_PERIOD_S = 0.5
# A temporary episode file untouched this long has no live writer (a write takes < 1 s).
STALE_TEMP_AGE_S = 60.0


@dataclass(frozen=True)
class TeleopTopics(commanding.CommandingTopics):
    """Teleop's topic and service parameters: the shared ones and its own;
    pixel_click_topic '' = the heightmap colour topic + IMAGE_CLICK_SUFFIX (`resolved`)."""

    pixel_click_topic: str = ''
    clicked_point_topic: str = ros_interfaces.CLICKED_POINT_TOPIC
    place_yaw_topic: str = ros_interfaces.TELEOP_PLACE_YAW_TOPIC
    status_topic: str = ros_interfaces.TELEOP_STATUS_TOPIC
    finish_service: str = ros_interfaces.TELEOP_FINISH_SERVICE
    abort_service: str = ros_interfaces.TELEOP_ABORT_SERVICE
    undo_service: str = ros_interfaces.TELEOP_UNDO_SERVICE
    mark_random_service: str = ros_interfaces.TELEOP_MARK_RANDOM_SERVICE

    def resolved(self) -> 'TeleopTopics':
        """These names with the pixel click topic resolved."""
        if self.pixel_click_topic:
            return self
        return replace(self, pixel_click_topic=(self.heightmap_color_topic
                                                + ros_interfaces.IMAGE_CLICK_SUFFIX))


@dataclass(frozen=True)
class TeleopParameters:
    """Teleop's own read-only parameters (module docstring; docs/interfaces.md), beside the
    commanding ones and its topics. output_dir is required (its default '' is refused), so
    the node declares them from the class, and TeleopParameters() alone is refused."""

    output_dir: str = ''
    task: str = ''
    split: str = 'train'
    seed: int = -1
    command_ack_timeout_s: float = 5.0

    def __post_init__(self):
        if not self.output_dir:
            raise ValueError('parameter output_dir (the dataset root folder) is required')


@dataclass(frozen=True)
class TeleopDynamicParameters:
    """The parameters that take effect when changed while the node runs. They take a value
    of any type; `problem` refuses a bad one, at start-up and on a change. A value may be an
    int: the node uses float(value)."""

    place_yaw_deg: float = 0.0
    max_image_age_s: float = 5.0

    def __post_init__(self):
        for field in fields(self):
            problem = self.problem(field.name, getattr(self, field.name))
            if problem:
                raise ValueError(problem)

    @staticmethod
    def problem(name: str, value) -> str:
        """Why `value` cannot be the parameter `name`; '' when it can or when `name` is
        none of these."""
        if name not in {field.name for field in fields(TeleopDynamicParameters)}:
            return ''
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            return f'parameter {name} must be a finite number, got {value!r}'
        if name == 'max_image_age_s' and value <= 0:
            return f'parameter {name} must be positive, got {value!r}'
        return ''


class TeleopNode(Node):
    """See the module docstring. `session` (the core state) is public for tests;
    `parameters` holds the TeleopParameters it was started with (the dynamic ones are node
    parameters)."""

    def __init__(self, **kwargs):
        super().__init__('teleop', **kwargs)
        params = self.parameters = declare_dataclass_parameters(self, TeleopParameters)
        common = commanding.declare_commanding_parameters(self, TeleopTopics())
        dynamic = declare_dataclass_parameters(self, TeleopDynamicParameters(), read_only=False,
                                               dynamic_typing=True)
        self.workspace = common.workspace
        self._topics = topics = common.topics.resolved()
        config = TeleopConfig(task=params.task, split=params.split,
                              max_image_age_s=float(dynamic.max_image_age_s),
                              command_ack_timeout_s=params.command_ack_timeout_s,
                              heights=common.heights)
        self.output_dir = Path(params.output_dir)
        seed = self._first_seed(config, params.seed)
        self.session = TeleopSession(self.workspace, config, seed)
        self.session.set_place_yaw(math.radians(float(dynamic.place_yaw_deg)))
        self._status = ''
        self._lost_command = ''  # why the last command was given up on, until the next one
        self.health = NodeHealthPublisher(self, self._health_report, 'tvf_teleop',
                                          common.diagnostics_period_s)
        self._connect(topics)
        refuse_bad_parameter_changes(self, TeleopDynamicParameters.problem)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.create_timer(_TIMER_PERIOD_S, self._on_timer)
        self._publish_status()
        folder = episode_path(self.output_dir, config.task, config.split, 0).parent
        self.get_logger().info(
            f'teleop up: task {config.task!r}, split {config.split}, episode {seed} into '
            f'{folder}; clicks on {topics.clicked_point_topic} and {topics.pixel_click_topic}')

    def _first_seed(self, config: TeleopConfig, seed: int) -> int:
        """Remove what killed writers left in the task folder; `seed`, or the next free seed
        when it is -1 (ValueError when its episode exists)."""
        folder = episode_path(self.output_dir, config.task, config.split, 0).parent
        for path in remove_stale_temp_files(folder, STALE_TEMP_AGE_S):
            self.get_logger().warn(f'removed {path}, left by a writer that was killed')
        if seed < 0:
            return next_free_seed(self.output_dir, config.task, config.split)
        path = episode_path(self.output_dir, config.task, config.split, seed)
        if path.exists():
            raise ValueError(f'{path} exists already: choose another seed, or leave seed '
                             f'unset (-1)')
        return seed

    def _connect(self, topics: TeleopTopics) -> None:
        """Create the publishers, subscriptions, services and the executor-stop client on the
        resolved `topics`."""
        link = commanding.connect(self, topics, self.workspace, self._on_map,
                                  self._on_executor_status)
        self._maps, self._command_pub = link.maps, link.command_pub
        self._status_pub, self._executor_stop = link.status_pub, link.executor_stop
        self.create_subscription(PointStamped, topics.clicked_point_topic,
                                 self._on_clicked_point, 10)
        self.create_subscription(Point, topics.pixel_click_topic, self._on_pixel_click, 10)
        self.create_subscription(Float64, topics.place_yaw_topic, self._on_place_yaw, 10)
        self.create_service(Trigger, topics.finish_service, self._on_finish)
        self.create_service(Trigger, topics.abort_service, self._on_abort)
        self.create_service(Trigger, topics.undo_service, self._on_undo)
        self.create_service(SetBool, topics.mark_random_service, self._on_mark_random)

    # --- status -------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    @property
    def status(self) -> str:
        return self._status

    def _publish_status(self, prefix: str = '') -> None:
        text = prefix + self.session.status_text
        if text == self._status:
            return
        self._status = text
        self._status_pub.publish(String(data=text))
        self.health.refresh()

    def _health_report(self) -> NodeHealth:
        return teleop_health(self.session, self._status, self._lost_command)

    def _reject(self, what: str, reason: str) -> None:
        self.get_logger().warn(f'{what} rejected: {reason}', throttle_duration_sec=_THROTTLE_S)
        self._publish_status(f'rejected: {reason} -- ')

    # --- parameters ---------------------------------------------------------------------
    def _after_set_parameters(self, parameters) -> None:
        for parameter in parameters:
            if parameter.name == 'place_yaw_deg':
                self.session.set_place_yaw(math.radians(float(parameter.value)))
                self.get_logger().info(f'place yaw {float(parameter.value):.1f} deg')
            elif parameter.name == 'max_image_age_s':
                self.session.set_max_image_age(float(parameter.value))
        self._publish_status()

    def _on_place_yaw(self, message: Float64) -> None:
        result = self.set_parameters([Parameter('place_yaw_deg', value=float(message.data))])[0]
        if not result.successful:
            self._reject('place yaw', result.reason)

    # --- inputs -------------------------------------------------------------------------
    def _on_map(self, kind: str, message: Image) -> None:
        try:
            paired = self._maps.add(kind, message)
            if paired is None:
                return
            self.session.observe(paired[1], paired[0])
        except ValueError as error:  # ImageEncodingError included
            self.get_logger().error(f'ignoring a heightmap: {error}',
                                    throttle_duration_sec=_THROTTLE_S)
            return
        self._publish_status()

    def _on_executor_status(self, message: DiagnosticArray) -> None:
        report = commanding.executor_report_or_log(self, message)
        if report is None:
            return
        outcome = self.session.report(report)
        if outcome is not None:
            # rclpy ties a severity to each logging call site: one call per severity.
            if outcome.recorded:
                self.get_logger().info(outcome.message)
            else:
                self.get_logger().warn(outcome.message)
        self._publish_status()

    def _on_clicked_point(self, message: PointStamped) -> None:
        point = message.point
        try:
            result = self.session.click_world(point.x, point.y, message.header.frame_id)
        except TeleopRejected as error:
            self._reject('clicked point', str(error))
            return
        self._take(result)

    def _on_pixel_click(self, message: Point) -> None:
        try:
            row, col = image_click_pixel(message.x, message.y, self.workspace)
            result = self.session.click_pixel(row, col, self._maps.latest_color_stamp_ns,
                                              self._now_ns())
        except TeleopRejected as error:
            self._reject('pixel click', str(error))
            return
        self._take(result)

    def _take(self, result) -> None:
        if isinstance(result, PickStored):
            self.get_logger().info(f'step {result.step}: pick at ({result.pick.x:.3f}, '
                                   f'{result.pick.y:.3f}) m, pixel {result.pixel}')
        else:
            self._send(result)
        self._publish_status()

    def _send(self, command: TeleopCommand) -> None:
        _, now_ns = commanding.send_command(self, self._command_pub, command.action,
                                            command.heights.pick_m, command.heights.place_m,
                                            self.workspace.frame_id)
        self.session.command_sent(command, now_ns, now_ns)
        self._lost_command = ''
        self.get_logger().info(
            commanding.describe_command(f'step {command.step}', command.action,
                                        command.heights.pick_m, command.heights.place_m)
            + (' (random)' if command.is_random else ''))

    def _on_timer(self) -> None:
        lost = self.session.check_ack(self._now_ns())
        if lost:
            self.get_logger().error(lost)
            self._lost_command = lost
            self.health.refresh()
        self._publish_status()

    # --- services -----------------------------------------------------------------------
    def _on_finish(self, request: Trigger.Request, response: Trigger.Response):
        session = self.session
        try:
            episode = session.finish()
            path = episode_path(self.output_dir, episode.task, episode.split, episode.seed)
            if path.exists():
                raise TeleopRejected(f'{path} exists already (written by another process?); '
                                     f'not overwritten')
            path = write_episode(self.output_dir, episode)
        except (TeleopRejected, OSError) as error:
            response.success, response.message = False, str(error)
            self._reject('finish', str(error))
            return response
        dropped = session.pending_pick is not None
        session.start_episode(next_free_seed(self.output_dir, episode.task, episode.split))
        response.success = True
        response.message = str(path)
        self.get_logger().info(f'wrote {path}: {episode.num_steps} steps'
                               + (' (the pending pick was dropped)' if dropped else ''))
        self._publish_status(f'finished: wrote {path} -- ')
        return response

    def _on_abort(self, request: Trigger.Request, response: Trigger.Response):
        stopping = self._executor_stop.request('teleop abort', self.get_logger().info)
        response.success = True
        response.message = f'{self.session.abort()}; nothing written; {stopping}'
        self.get_logger().info(response.message)
        self._publish_status()
        return response

    def _on_undo(self, request: Trigger.Request, response: Trigger.Response):
        try:
            response.message = self.session.undo()
            response.success = True
        except TeleopRejected as error:
            response.success, response.message = False, str(error)
            self._reject('undo', str(error))
            return response
        self.get_logger().info(response.message)
        self._publish_status()
        return response

    def _on_mark_random(self, request: SetBool.Request, response: SetBool.Response):
        self.session.mark_random(request.data)
        response.success = True
        response.message = ('the next step is marked as a random action' if request.data
                            else 'the next step is a demonstration step')
        self._publish_status()
        return response


def main(args=None):
    run_node(TeleopNode, args, name='teleop')


if __name__ == '__main__':
    main()
