"""The TVF planner as a ROS 2 node: observe, plan one pick-and-place, let the executor run
it, observe again, until the goal is reached or `max_steps` commands were sent.

Inputs: the fused maps (sensor_msgs/Image rgb8 on `heightmap_color_topic` and 32FC1 metres
on `heightmap_height_topic`, latched; a colour and a height image with the same stamp make
one observation) and the executor's diagnostic_msgs/DiagnosticArray status (header.stamp =
the command it refers to, key values state / command_stamp / completion_time). With
`policy` 'oracle' (simulation only) the actions are the sim bridge's oracle actions
(geometry_msgs/PoseArray [pick, place] on `oracle_action_topic`; empty = nothing left).

Services (std_srvs/Trigger): `capture_goal_service` stores the latest observation as the
goal and publishes it on the goal topics (latched) with the observation's stamp. Without
an observation, or while the latest is older than `max_observation_age_s`, it waits up to
`capture_goal_timeout_s` for one (so a client may call it right after starting the
graph), then refuses with the reason; the wait runs in the service's own callback group,
so maps keep arriving meanwhile. A client that must have a map taken after some moment
(e.g. after rearranging the scene) checks the stamp of the goal published.
`start_service` starts a run (refused without a goal); `stop_service` ends it and asks the
executor to stop the command it runs (the arm holds; a held block stays held).

When to plan, the goal test, the fault policy and the tip heights are the ROS-free
planning_loop's: `max_steps` is the total step limit, retries included, and `max_moves`
(0: none) limits the steps that moved something (not rejected, no missed grasp); after a
missed grasp the planner plans again from a fresh observation; any other executor failure
or rejection ends the run with 'error: step i: executor failed: <reason>' unless
`replan_after_failure` is true. With `finish_on_no_op` (the default) a planned action that
would leave the scene as it is (no block under its pick, or its block set down where it
stands) is not sent and the run finishes ('finished: nothing left to move';
planning_loop.moves_nothing); so is one that would set its block down a third time where
blocks twice did not stay ('finished: the place does not hold'; planning_loop.PlaceAttempts).
Planning runs on a worker thread, so
the services stay responsive while TVF-Large thinks. The command goes out on
`pick_place_topic` (command QoS) as geometry_msgs/PoseArray [pick, place] stamped now in
the workspace frame: position x, y the SE(2) position, z the suction-tip height (pick: the
block top; place: surface under the held block + block height + release clearance),
orientation the yaw about z.
The predicted next observation (TVF) goes out on the imagined topics with the command's
stamp. std_msgs/String statuses on `status_topic` (latched): 'waiting for goal', 'goal
captured', 'running step i', 'finished: goal reached', 'finished: step limit', 'finished:
nothing left to move', 'finished: the place does not hold', 'finished: the oracle has
nothing left to do', 'stopped', 'error: ...'.

Operator view: with each command, visualization_msgs/MarkerArray on `markers_topic`
(latched; tvf_planner.runtime.plan_markers): the planned pick and place and the other
actions the policy compared, in the workspace frame; cleared (DELETEALL) when a goal is
captured, a run starts and on stop. Health on /diagnostics (planning_loop.planner_health)
every `diagnostics_period_s` and on change.
"""

from dataclasses import dataclass, field
import math
import threading
import time
from typing import Any, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger
import torch
from visualization_msgs.msg import MarkerArray

from tvf_executor.status import ExecutorReport, STATE_SUCCEEDED
from tvf_perception import ros_interfaces
from tvf_perception.image_messages import array_to_image, ImageEncodingError
from tvf_perception.node_health import NodeHealth
from tvf_perception.node_health_messages import NodeHealthPublisher
from tvf_perception.node_main import declare_dataclass_parameters, run_node
from tvf_perception.observation import Observation
from tvf_perception.pick_place_messages import action_of
from tvf_perception.workspace import PickPlace
from tvf_planner.models.shipped import default_gctn_path, default_vf_path
from tvf_planner.nodes import commanding
from tvf_planner.runtime.plan_markers import (alternatives_of, clear_markers, MarkedAction,
                                              plan_markers)
from tvf_planner.runtime.planning_loop import (Decision, FINISH, FINISHED_NOTHING_TO_MOVE,
                                               FINISHED_PLACE_DOES_NOT_HOLD,
                                               GoalTest, LoopConfig, moves_nothing, PLAN,
                                               planner_health, PlanningLoop, tip_heights,
                                               TipHeights, WAIT)
from tvf_planner.search.goal_alignment import ALIGN_TO_GOAL
from tvf_planner.search.policies import (load_policy, models_needed, NoActionError,
                                         POLICY_NAMES)
from tvf_planner.search.proposals import REFINE_ROTATION

_THROTTLE_S = commanding.THROTTLE_S
# While running, what the loop waits for is logged this often.
_WAIT_LOG_PERIOD_S = 10.0
STATUS_WAITING = 'waiting for goal'
STATUS_GOAL = 'goal captured'
STATUS_STOPPED = 'stopped'
FINISHED_ORACLE_DONE = 'finished: the oracle has nothing left to do'


class _NextTurn:
    """Awaiting it hands control back to the executor once: a coroutine callback waits
    in steps without holding up the node's other callbacks."""

    def __await__(self):
        yield


@dataclass(frozen=True)
class PlannedCommand:
    """A finished plan: the action, its tip heights, the imagined next observation and
    the other actions the policy compared (with their tip heights, for the markers)."""

    action: PickPlace
    heights: TipHeights
    imagined: Optional[Observation] = None
    info: Dict[str, Any] = field(default_factory=dict)
    alternatives: Tuple[MarkedAction, ...] = ()


@dataclass(frozen=True)
class PlannerTopics(commanding.CommandingTopics):
    """The planner's topic and service parameters: the shared ones and its own."""

    oracle_action_topic: str = ros_interfaces.SIM_ORACLE_ACTION_TOPIC
    imagined_color_topic: str = ros_interfaces.IMAGINED_COLOR_TOPIC
    imagined_height_topic: str = ros_interfaces.IMAGINED_HEIGHT_TOPIC
    goal_color_topic: str = ros_interfaces.GOAL_COLOR_TOPIC
    goal_height_topic: str = ros_interfaces.GOAL_HEIGHT_TOPIC
    status_topic: str = ros_interfaces.PLANNER_STATUS_TOPIC
    markers_topic: str = ros_interfaces.PLANNER_MARKERS_TOPIC
    capture_goal_service: str = ros_interfaces.CAPTURE_GOAL_SERVICE
    start_service: str = ros_interfaces.START_SERVICE
    stop_service: str = ros_interfaces.STOP_SERVICE


@dataclass(frozen=True)
class PlannerParameters:
    """The planner's own read-only parameters (module docstring; docs/interfaces.md), beside
    the commanding ones (commanding.declare_commanding_parameters) and its topics. The
    checkpoints default to the shipped models as found when the node starts."""

    policy: str = 'tvf-large'
    k: int = 0
    depth: int = 0
    refine_rotation: bool = REFINE_ROTATION
    align_to_goal: bool = ALIGN_TO_GOAL
    gctn_checkpoint: str = field(default_factory=lambda: str(default_gctn_path()))
    vf_checkpoint: str = field(default_factory=lambda: str(default_vf_path()))
    max_steps: int = 8
    max_observation_age_s: float = 5.0
    capture_goal_timeout_s: float = 10.0
    command_ack_timeout_s: float = 5.0
    replan_after_failure: bool = False
    max_moves: int = 0
    finish_on_no_op: bool = True
    oracle_timeout_s: float = 5.0
    decide_period_s: float = 0.05
    goal_xy_tolerance_m: float = 0.0
    goal_max_pixels: int = GoalTest.max_pixels
    # One thread plans fastest on a 2-core machine (docs/results.md, "Planning latency");
    # 0 leaves torch's default, one per core.
    torch_threads: int = 1

    def __post_init__(self):
        if isinstance(self.torch_threads, bool) or not isinstance(self.torch_threads, int) \
                or self.torch_threads < 0:
            raise ValueError(f'parameter torch_threads must be an integer >= 0 (0: one per '
                             f'core), got {self.torch_threads!r}')
        if self.policy not in POLICY_NAMES:
            raise ValueError(f'parameter policy must be one of {list(POLICY_NAMES)}, got '
                             f'{self.policy!r}')
        for name in ('max_observation_age_s', 'capture_goal_timeout_s', 'oracle_timeout_s',
                     'decide_period_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'parameter {name} must be positive, got {value}')


class PlannerNode(Node):
    """See the module docstring. `loop` (the planning state) is public for tests;
    `parameters` holds the PlannerParameters it was started with."""

    def __init__(self, **kwargs):
        super().__init__('planner', **kwargs)
        self.parameters = params = declare_dataclass_parameters(self, PlannerParameters())
        self.policy_name = params.policy
        common = commanding.declare_commanding_parameters(self, PlannerTopics())
        self.workspace, self.heights = common.workspace, common.heights
        self._topics = common.topics
        self.loop = PlanningLoop(
            LoopConfig(max_steps=params.max_steps,
                       command_ack_timeout_s=params.command_ack_timeout_s,
                       replan_after_failure=params.replan_after_failure,
                       max_moves=params.max_moves, finish_on_no_op=params.finish_on_no_op),
            GoalTest.for_workspace(self.workspace, params.goal_xy_tolerance_m,
                                   max_pixels=params.goal_max_pixels))
        self.policy = self._load_policy(params)
        self._lock = threading.Lock()
        self._oracle_condition = threading.Condition()
        self._oracle: Optional[PoseArray] = None
        self._oracle_received_ns = 0
        self._last_sent_ns = 0
        self._worker: Optional[threading.Thread] = None
        self._status = ''
        self.last_error = ''
        self.last_plan_s: Optional[float] = None

        self._connect(self._topics)
        self.health = NodeHealthPublisher(self, self._health_report, f'policy {self.policy_name}',
                                          common.diagnostics_period_s)
        self.create_timer(params.decide_period_s, self._on_decide)
        self._set_status(STATUS_WAITING)
        paths = {'gctn': params.gctn_checkpoint, 'vf': params.vf_checkpoint}
        models = ', '.join(f'{kind} {paths[kind]}' for kind in models_needed(self.policy_name))
        self.get_logger().info(
            f'planner up: policy {self.policy_name} (models: {models or "none"}), at most '
            f'{params.max_steps} steps, commands on {self._topics.pick_place_topic}')

    def _load_policy(self, params: PlannerParameters):
        """The policy of `params` (None for the oracle); ValueError for a missing model."""
        if params.policy == 'oracle':
            return None
        tvf = params.policy == 'tvf'
        if params.torch_threads:
            torch.set_num_threads(params.torch_threads)  # before ONNX Runtime's sessions
        try:
            return load_policy(params.policy, gctn_path=params.gctn_checkpoint,
                               vf_path=params.vf_checkpoint, k=params.k if tvf else None,
                               depth=params.depth if tvf else None, workspace=self.workspace,
                               refine_rotation=params.refine_rotation,
                               align_to_goal=params.align_to_goal)
        except FileNotFoundError as error:
            raise ValueError(str(error)) from error

    def _connect(self, topics: PlannerTopics) -> None:
        """Create the publishers, subscriptions, services and the executor-stop client on the
        resolved `topics`."""
        link = commanding.connect(self, topics, self.workspace, self._on_map,
                                  self._on_executor_status)
        self._maps, self._command_pub = link.maps, link.command_pub
        self._status_pub, self._executor_stop = link.status_pub, link.executor_stop
        latched = ros_interfaces.LATCHED_QOS
        self._imagined_pubs = (
            self.create_publisher(Image, topics.imagined_color_topic, latched),
            self.create_publisher(Image, topics.imagined_height_topic, latched))
        self._goal_pubs = (self.create_publisher(Image, topics.goal_color_topic, latched),
                           self.create_publisher(Image, topics.goal_height_topic, latched))
        self._markers_pub = self.create_publisher(MarkerArray, topics.markers_topic, latched)
        if self.policy_name == 'oracle':
            self.create_subscription(PoseArray, topics.oracle_action_topic,
                                     self._on_oracle_action, latched)
        # Its own group: while a capture waits for a fresh map, the map callbacks (default
        # group) still run on a single-threaded executor.
        self.create_service(Trigger, topics.capture_goal_service, self._on_capture_goal,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, topics.start_service, self._on_start)
        self.create_service(Trigger, topics.stop_service, self._on_stop)

    # --- status -------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _set_status(self, text: str) -> None:
        if text == self._status:
            return
        self._status = text
        self._status_pub.publish(String(data=text))
        if text.startswith('error'):
            self.last_error = text
            self.get_logger().error(text)
        else:
            self.get_logger().info(f'status: {text}')
        self.health.refresh()

    def _health_report(self) -> NodeHealth:
        # Reads the loop without the lock: callers may hold it, and each field read is
        # atomic (a report mixing two moments is still right at one of them).
        return planner_health(self.loop, self._status, self._now_ns(),
                              self.parameters.max_observation_age_s, self.last_plan_s,
                              self.last_error, self.policy_name)

    def _clear_markers(self) -> None:
        self._markers_pub.publish(clear_markers(self.workspace.frame_id,
                                                self.get_clock().now().to_msg()))

    @property
    def status(self) -> str:
        return self._status

    # --- inputs -------------------------------------------------------------------------
    def _on_map(self, kind: str, message: Image) -> None:
        try:
            paired = self._maps.add(kind, message)
        except ImageEncodingError as error:
            self.get_logger().error(f'ignoring a heightmap image: {error}',
                                    throttle_duration_sec=_THROTTLE_S)
            return
        if paired is not None:
            stamp, observation = paired
            with self._lock:
                self.loop.observe(observation, stamp)
            self.health.refresh()

    def _on_executor_status(self, message: DiagnosticArray) -> None:
        report = commanding.executor_report_or_log(self, message)
        if report is None:
            return
        with self._lock:
            concluded = self.loop.report(report)
            step = self.loop.steps
        if concluded is None:
            return
        # rclpy ties a severity to each logging call site: one call per severity.
        if concluded.state == STATE_SUCCEEDED:
            self.get_logger().info(f'step {step}: executor {concluded.message}')
        else:
            self.get_logger().warn(f'step {step}: executor {concluded.message}')

    def _on_oracle_action(self, message: PoseArray) -> None:
        with self._oracle_condition:
            self._oracle = message
            self._oracle_received_ns = self._now_ns()
            self._oracle_condition.notify_all()

    # --- services -----------------------------------------------------------------------
    async def _on_capture_goal(self, request: Trigger.Request, response: Trigger.Response):
        max_age_s, timeout_s = (self.parameters.max_observation_age_s,
                                self.parameters.capture_goal_timeout_s)
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                age = self.loop.observation_age_s(self._now_ns())
                if age is not None and age <= max_age_s:
                    self._capture(response)
                    break
            if time.monotonic() >= deadline:
                response.success = False
                response.message = (
                    f'no observation received yet on {self._topics.heightmap_height_topic}'
                    if age is None else
                    f'the latest observation is {age:.1f} s old (at most '
                    f'{max_age_s:.1f} s): is perception running?')
                response.message += f' (waited {timeout_s:.1f} s)'
                break
            await _NextTurn()
        if not response.success:
            self.get_logger().error(f'capture_goal refused: {response.message}',
                                    throttle_duration_sec=_THROTTLE_S)
        return response

    def _capture(self, response: Trigger.Response) -> None:
        """The latest observation becomes the goal (under the lock)."""
        loop = self.loop
        age = loop.observation_age_s(self._now_ns())
        try:
            loop.set_goal(loop.observation)
        except ValueError as error:
            response.success, response.message = False, str(error)
            return
        stamp = Time(nanoseconds=loop.observation_stamp_ns).to_msg()
        self._publish_pair(self._goal_pubs, loop.goal, stamp)
        self._clear_markers()
        self._set_status(STATUS_GOAL)
        response.success = True
        response.message = f'goal captured from the observation of {age:.2f} s ago'

    def _on_start(self, request: Trigger.Request, response: Trigger.Response):
        with self._lock:
            try:
                self.loop.start(self._now_ns())
            except ValueError as error:
                response.success, response.message = False, str(error)
            else:
                self._clear_markers()
                self._set_status('running step 1')
                response.success = True
                response.message = (f'started: policy {self.policy_name}, at most '
                                    f'{self.loop.config.max_steps} steps')
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response):
        with self._lock:
            was_running = self.loop.stop()
            if was_running:
                self._set_status(STATUS_STOPPED)
            self._clear_markers()
        # Whatever the loop's state, a command may still be moving the arm.
        stopping = self._executor_stop.request('planner stop', self.get_logger().info)
        response.success = True
        response.message = ('stopped' if was_running else 'was not running') + f'; {stopping}'
        return response

    # --- the loop -----------------------------------------------------------------------
    def _on_decide(self) -> None:
        with self._lock:
            decision = self.loop.next_decision(self._now_ns())
            if decision.kind == FINISH:
                self.loop.finish()
                self._set_status(decision.reason)
            elif decision.kind == WAIT and self.loop.running:
                self.get_logger().info(f'{self._status}: {decision.reason}',
                                       throttle_duration_sec=_WAIT_LOG_PERIOD_S)
            elif decision.kind == PLAN:
                run_id = self.loop.begin_planning()
                goal = self.loop.goal
                last_outcome = self.loop.last_outcome
                self._set_status(f'running step {decision.step}')
                self._worker = threading.Thread(
                    target=self._plan_and_send, args=(run_id, decision, goal, last_outcome),
                    daemon=True, name='tvf_planner_plan')
                self._worker.start()

    def _plan_and_send(self, run_id: int, decision: Decision, goal: Observation,
                       last_outcome: Optional[ExecutorReport]) -> None:
        started = time.perf_counter()
        finish_reason = ''
        try:
            if self.policy is None:
                command = self._oracle_command(decision.observation, last_outcome)
            else:
                command = self._policy_command(decision.observation, goal)
                if self.loop.config.finish_on_no_op and moves_nothing(
                        command.action, command.heights.pick_m, picked_at_centre=command.info
                        .get('alignment', {}).get('pick') == 'aligned'):
                    self.get_logger().info(commanding.describe_command(
                        f'step {decision.step} not sent: it moves nothing', command.action,
                        command.heights.pick_m, command.heights.place_m))
                    command, finish_reason = None, FINISHED_NOTHING_TO_MOVE
        except NoActionError as error:
            command, finish_reason = None, FINISHED_ORACLE_DONE
            self.get_logger().info(f'no action: {error}')
        except Exception as error:  # a planning bug must end the run, not the node
            command, finish_reason = None, f'error: planning step {decision.step} failed: ' \
                                           f'{error}'
        planning_s = time.perf_counter() - started
        self.last_plan_s = planning_s
        with self._lock:
            if not self.loop.plan_is_current(run_id):
                self.get_logger().info(f'dropping the plan of step {decision.step}: the run '
                                       f'was stopped meanwhile')
                return
            if command is not None and self.loop.config.finish_on_no_op and \
                    self.loop.places.repeats_a_failed_place(command.action, decision.observation,
                                                            self.workspace, self.heights):
                self.get_logger().info(commanding.describe_command(
                    f'step {decision.step} not sent: blocks set down there did not stay',
                    command.action, command.heights.pick_m, command.heights.place_m))
                command, finish_reason = None, FINISHED_PLACE_DOES_NOT_HOLD
            if command is None:
                self.loop.finish()
                self._set_status(finish_reason)
                return
            message, now_ns = commanding.send_command(
                self, self._command_pub, command.action, command.heights.pick_m,
                command.heights.place_m, self.workspace.frame_id)
            self._last_sent_ns = now_ns
            step = self.loop.command_sent(run_id, now_ns, now_ns)
            self.loop.places.record(command.action, decision.observation, self.workspace,
                                    self.heights)
            if command.imagined is not None:
                self._publish_pair(self._imagined_pubs, command.imagined, message.header.stamp)
            self._markers_pub.publish(plan_markers(
                MarkedAction(command.action, command.heights), command.alternatives,
                self.workspace.frame_id, message.header.stamp, label=f'step {step}'))
        self.get_logger().info(
            commanding.describe_command(f'step {step} ({planning_s:.2f} s)', command.action,
                                        command.heights.pick_m, command.heights.place_m)
            + (f', value {command.info["value"]:.4f}' if 'value' in command.info else ''))

    def _policy_command(self, observation: Observation, goal: Observation) -> PlannedCommand:
        plan = self.policy.select_action(observation, goal)
        heights = tip_heights(observation.height_m, plan.action, self.workspace, self.heights)
        alternatives = tuple(
            MarkedAction(other, tip_heights(observation.height_m, other, self.workspace,
                                            self.heights))
            for other in alternatives_of(plan.action, plan.proposals))
        return PlannedCommand(plan.action, heights, plan.imagined_next, plan.info,
                              alternatives)

    def _oracle_command(self, observation: Observation,
                        last_outcome: Optional[ExecutorReport]) -> PlannedCommand:
        """The bridge's oracle action (after a command that succeeded, one published after
        it was sent: the bridge republishes once the released block has settled), with the
        tip heights read off the observation as for every other policy."""
        needed_after = self._last_sent_ns if last_outcome is not None and \
            last_outcome.state == STATE_SUCCEEDED else -1
        with self._oracle_condition:
            fresh = self._oracle_condition.wait_for(
                lambda: self._oracle is not None and self._oracle_received_ns > needed_after,
                timeout=self.parameters.oracle_timeout_s)
            message = self._oracle
        if not fresh:
            raise RuntimeError(f'no oracle action on {self._topics.oracle_action_topic} '
                               f'within {self.parameters.oracle_timeout_s:.1f} s')
        if not message.poses:
            raise NoActionError('the sim bridge oracle has nothing left to do')
        try:
            action, _, _ = action_of(message)
        except ValueError as error:
            raise RuntimeError(f'oracle action: {error}') from error
        heights = tip_heights(observation.height_m, action, self.workspace, self.heights)
        return PlannedCommand(action, heights)

    def _publish_pair(self, publishers, observation: Observation, stamp) -> None:
        frame = self.workspace.frame_id
        publishers[0].publish(array_to_image(observation.color, 'rgb8', stamp, frame))
        publishers[1].publish(array_to_image(observation.height_m, '32FC1', stamp, frame))

    def destroy_node(self):
        with self._lock:
            self.loop.stop()
        with self._oracle_condition:
            self._oracle_condition.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=10.0)
        return super().destroy_node()


def main(args=None):
    run_node(PlannerNode, args, name='planner')


if __name__ == '__main__':
    main()
