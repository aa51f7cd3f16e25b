"""tvf-demo: the whole TVF graph in simulation, headless, on one block task.

    tvf-demo [--policy tvf-large] [--task stair-2] [--seed 1] [--output runs/demo]
        [--sensor-model d4xx_combined]

Starts, as a launch file would, sim_bridge_node, perception_node (with the sim camera
calibration), executor_node and planner_node as subprocesses of their console scripts, on
a private random ROS_DOMAIN_ID with discovery kept on this host and Fast DDS's shared
memory sized for whole camera images (tvf_perception's fastdds_large_images.xml, unless
FASTRTPS_DEFAULT_PROFILES_FILE is set); their logs go to OUTPUT/logs. An in-process
driver node then sets the bridge's task and seed, shows the goal (the oracle builds it),
captures it as the planner's goal from a heightmap taken after that (`capture_goal`),
resets the scene, starts the planner, prints every pick-and-place it sends, waits for it
to finish, and asks the bridge to score the structure. `--sensor-model` makes the bridge's
cameras those of a real cell (tvf_sim_bridge.sensor_model: depth noise, holes, colour
noise, a camera off its calibration). It writes OUTPUT/rollout.png
(the goal, the observation before each action with the action drawn on it, and under each
real observation the one TVF imagined for it) and OUTPUT/summary.json, both atomically.
Every child process is stopped on exit, on Ctrl-C and on errors. The exit code is 0 only
when the bridge scores the structure built (1 when it is not or the graph failed, 2 for a
bad argument, 130 on Ctrl-C).

The pieces are reusable for many episodes on one set of children (bench/bench_graph.py):
`ros_environment`, `start_children` / `restart_child` / `stop_children`, `DemoDriver`
(which also records when each heightmap, command and final executor status arrived),
`wait_for_graph` and `run_episode`.
"""

import argparse
from contextlib import contextmanager
from dataclasses import dataclass, replace
import json
import math
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from tvf_executor.parameter_files import sim_executor_parameters
from tvf_executor.status import DONE_STATES, KEY_PHASE, STATE_EXECUTING, STATE_IDLE
from tvf_executor.status_messages import executor_report
from tvf_perception import ros_interfaces
from tvf_perception.atomic_io import atomic_write_json, check_output_dir, check_output_file
from tvf_perception.config_files import package_config_path
from tvf_perception.image_messages import HeightmapPairs, ImageEncodingError
from tvf_perception.observation import Observation
from tvf_perception.pick_place_messages import action_of
from tvf_perception.ros_interfaces import stamp_to_ns
from tvf_perception.workspace import load_workspace
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.models.shipped import default_gctn_path, default_vf_path
from tvf_planner.search.policies import POLICY_NAMES
from tvf_sim_bridge.sensor_model import add_sensor_model_arguments, load_sensor_model_config
from tvf_sim_bridge.sim_cameras import load_sim_cameras
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.tools.evaluate import rollout_picture, timing_summary, write_picture

DEFAULT_TASK = 'stair-2'
DEFAULT_SEED = episode_seed('test', 0)
PROTOCOLS = ('paper', 'product')
# Node names of the children (their default names), for parameter services.
BRIDGE_NODE = 'sim_bridge'
STARTUP_TIMEOUT_S = 90.0
SERVICE_TIMEOUT_S = 30.0
FRESH_MAP_TIMEOUT_S = 15.0
STOP_GRACE_S = 5.0
_SPIN_SLICE_S = 0.02
FASTDDS_PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
FASTDDS_LARGE_IMAGES_PROFILE = 'fastdds_large_images.xml'
# A random domain is taken only if no node is heard on it for DOMAIN_PROBE_S (of at most
# DOMAIN_TRIES domains; the last is taken regardless).
DOMAIN_PROBE_S = 1.5
DOMAIN_TRIES = 8
_DOMAIN_PROBE_NODE = 'tvf_domain_probe'


class DemoError(RuntimeError):
    """The demo cannot go on; the message says why."""


@dataclass(frozen=True)
class ChildSpec:
    name: str
    script: str
    module: str
    parameters: Dict[str, object]


@dataclass
class Child:
    name: str
    process: subprocess.Popen
    log_path: Path


@dataclass(frozen=True)
class StampedArrival:
    """A message's header stamp and when it reached the driver (ROS clock, ns)."""

    stamp_ns: int
    arrival_ns: int


@dataclass(frozen=True)
class ExecutorFinal:
    """The first status of a command that is over: its state (succeeded, rejected or
    failed), the executor's completion time (ns; None when it gave none), when the status
    reached the driver (ns), its message and the phase it ended in."""

    state: str
    completion_ns: Optional[int]
    arrival_ns: int
    message: str = ''
    phase: str = ''


@dataclass(frozen=True)
class EpisodeRun:
    """One episode through the graph (`run_episode`). `started_ns`: the driver's ROS time
    just before it called the planner's start service; `setup_s` (new scene, goal shown and
    captured, reset) and `run_s` (start to the planner's final status) are wall seconds;
    `score` the bridge's evaluation."""

    task: str
    seed: int
    planner_status: str
    score: Dict[str, object]
    started_ns: int
    setup_s: float
    run_s: float


def _command_line(spec: ChildSpec) -> List[str]:
    """The child's console script beside this interpreter, else `python -m module`."""
    script = Path(sys.executable).parent / spec.script
    base = [str(script)] if script.is_file() else [sys.executable, '-m', spec.module]
    arguments = ['--ros-args']
    for name, value in spec.parameters.items():
        # rcl reads each value as YAML: a string goes quoted, or 'off' would be a bool.
        text = json.dumps(value) if isinstance(value, (bool, str)) else str(value)
        arguments += ['-p', f'{name}:={text}']
    return base + arguments


def start_children(specs: Sequence[ChildSpec], env: Dict[str, str],
                   log_dir: Path) -> List[Child]:
    log_dir.mkdir(parents=True, exist_ok=True)
    children = []
    try:
        for spec in specs:
            log_path = log_dir / f'{spec.name}.log'
            with open(log_path, 'wb') as log:
                process = subprocess.Popen(_command_line(spec), env=env, stdout=log,
                                           stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                           start_new_session=True)
            children.append(Child(spec.name, process, log_path))
    except BaseException:
        stop_children(children)
        raise
    return children


def _signal_group(child: Child, sig: int) -> None:
    try:
        os.killpg(child.process.pid, sig)  # the group the child leads (start_new_session)
    except ProcessLookupError:
        pass


def restart_child(children: List[Child], name: str, spec: ChildSpec, env: Dict[str, str],
                  log_dir: Path) -> Child:
    """Stop the child `name` and start `spec` in its place in `children`, logging to
    <log_dir>/<spec.name>.log."""
    index = next((i for i, child in enumerate(children) if child.name == name), None)
    if index is None:
        raise ValueError(f'no child named {name!r} among {[c.name for c in children]}')
    stop_children([children[index]])
    children[index] = start_children([spec], env, log_dir)[0]
    return children[index]


def stop_children(children: Sequence[Child]) -> None:
    """SIGINT (rclpy shuts down cleanly), then SIGTERM, then SIGKILL for what is left."""
    for sig, grace in ((signal.SIGINT, STOP_GRACE_S), (signal.SIGTERM, 2.0),
                       (signal.SIGKILL, 2.0)):
        alive = [child for child in children if child.process.poll() is None]
        if not alive:
            return
        for child in alive:
            _signal_group(child, sig)
        deadline = time.monotonic() + grace
        for child in alive:
            try:
                child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def log_tail(child: Child, lines: int = 15) -> str:
    try:
        text = child.log_path.read_text(errors='replace').splitlines()
    except OSError:
        return ''
    return '\n'.join(f'    {line}' for line in text[-lines:])


class MapRecorder:
    """The colour + height maps of one topic pair (perception's, the goal, the imagined),
    paired by `HeightmapPairs` and kept by stamp (the last 8), with arrival statistics.

    With `now_ns` (a clock), `arrivals` records every pair's stamp and the time it was
    completed, i.e. when the second of its two images arrived (the last ARRIVALS_KEPT).
    """

    ARRIVALS_KEPT = 100_000

    def __init__(self, grid_shape, now_ns: Optional[Callable[[], int]] = None):
        self._pairs = HeightmapPairs(grid_shape)
        self.by_stamp: Dict[int, Observation] = {}
        self.latest_stamp_ns: Optional[int] = None
        self.count = 0
        self.longest_gap_s = 0.0
        self._last_arrival: Optional[float] = None
        self._now_ns = now_ns
        self.arrivals: List[StampedArrival] = []

    def add(self, kind: str, message: Image) -> None:
        try:
            paired = self._pairs.add(kind, message)
        except ImageEncodingError:
            return
        if paired is None:
            return
        stamp, self.by_stamp[stamp] = paired
        if self.latest_stamp_ns is None or stamp > self.latest_stamp_ns:
            self.latest_stamp_ns = stamp
        if self._now_ns is not None:
            self.arrivals.append(StampedArrival(stamp, self._now_ns()))
            del self.arrivals[:-self.ARRIVALS_KEPT]
        now = time.monotonic()
        if self._last_arrival is not None:
            self.longest_gap_s = max(self.longest_gap_s, now - self._last_arrival)
        self._last_arrival = now
        self.count += 1
        for old in sorted(self.by_stamp)[:-8]:
            del self.by_stamp[old]

    @property
    def latest(self) -> Optional[Observation]:
        return None if self.latest_stamp_ns is None else self.by_stamp[self.latest_stamp_ns]


class DemoDriver(Node):
    """Watches the graph's topics and calls its services (module docstring)."""

    def __init__(self, children: Sequence[Child], **kwargs):
        super().__init__('tvf_demo_driver', **kwargs)
        self.children = list(children)
        self.spinner = SingleThreadedExecutor(context=self.context)
        self.spinner.add_node(self)
        latched = ros_interfaces.LATCHED_QOS
        grid = load_workspace().shape
        self.maps = MapRecorder(grid, self.now_ns)
        self.goal_maps, self.imagined = MapRecorder(grid), MapRecorder(grid)
        for pairs, color_topic, height_topic in (
                (self.maps, ros_interfaces.HEIGHTMAP_COLOR_TOPIC,
                 ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC),
                (self.goal_maps, ros_interfaces.GOAL_COLOR_TOPIC,
                 ros_interfaces.GOAL_HEIGHT_TOPIC),
                (self.imagined, ros_interfaces.IMAGINED_COLOR_TOPIC,
                 ros_interfaces.IMAGINED_HEIGHT_TOPIC)):
            self.create_subscription(Image, color_topic,
                                     lambda m, p=pairs: p.add('color', m), latched)
            self.create_subscription(Image, height_topic,
                                     lambda m, p=pairs: p.add('height', m), latched)
        self.commands: List[PoseArray] = []
        self.command_observations: List[Optional[Observation]] = []
        self.command_arrivals: List[StampedArrival] = []
        # The first final status of each command, by command stamp.
        self.executor_finals: Dict[int, ExecutorFinal] = {}
        # ROS time just before the planner's start service was called (run_episode).
        self.run_started_ns: Optional[int] = None
        self.planner_status = ''
        self.create_subscription(PoseArray, ros_interfaces.PICK_PLACE_TOPIC, self._on_command,
                                 ros_interfaces.COMMAND_QOS)
        # When each capture's camera_info came (the bridge publishes it once the capture is
        # rendered, just before its images), by stamp: splits a map's latency into the
        # bridge's part (rendering the cameras) and the rest (images to the map).
        self.rendered_ns: Dict[int, int] = {}
        for camera in load_sim_cameras():
            self.create_subscription(
                CameraInfo, ros_interfaces.CAMERA_INFO_TOPIC.format(camera=camera.name),
                self._on_camera_info, ros_interfaces.DRIVER_QOS)
        self.create_subscription(String, ros_interfaces.PLANNER_STATUS_TOPIC,
                                 self._on_planner_status, latched)
        self._executor_said: Dict[int, str] = {}
        self.create_subscription(DiagnosticArray, ros_interfaces.EXECUTOR_STATUS_TOPIC,
                                 self._on_executor_status, 10)
        self._started = time.monotonic()

    # --- printing -----------------------------------------------------------------------
    def say(self, text: str) -> None:
        print(f'[{time.monotonic() - self._started:6.1f} s] {text}', flush=True)

    def begin_episode(self) -> None:
        """Forget the commands, executor outcomes and map arrivals of earlier episodes."""
        self.commands.clear()
        self.command_observations.clear()
        self.command_arrivals.clear()
        self.executor_finals.clear()
        self.maps.arrivals.clear()
        self.rendered_ns.clear()
        self.run_started_ns = None

    def _on_command(self, message: PoseArray) -> None:
        self.command_arrivals.append(StampedArrival(stamp_to_ns(message.header.stamp),
                                                    self.now_ns()))
        self.commands.append(message)
        self.command_observations.append(self.maps.latest)
        try:
            action, pick_z, place_z = action_of(message)
        except ValueError:
            return
        pick, place = action.pick, action.place
        self.say(f'step {len(self.commands)}: pick ({pick.x:.3f}, {pick.y:.3f}, z {pick_z:.3f})'
                 f' -> place ({place.x:.3f}, {place.y:.3f}, z {place_z:.3f}, yaw '
                 f'{math.degrees(place.yaw):.0f} deg)')

    def _on_camera_info(self, message: CameraInfo) -> None:
        stamp = stamp_to_ns(message.header.stamp)
        self.rendered_ns[stamp] = max(self.rendered_ns.get(stamp, 0), self.now_ns())
        if len(self.rendered_ns) > MapRecorder.ARRIVALS_KEPT:
            del self.rendered_ns[min(self.rendered_ns)]

    def _on_planner_status(self, message: String) -> None:
        if message.data != self.planner_status:
            self.planner_status = message.data
            self.say(f'planner: {message.data}')

    def _on_executor_status(self, message: DiagnosticArray) -> None:
        if not message.status:
            return
        arrival_ns = self.now_ns()
        status = message.status[0]
        stamp = stamp_to_ns(message.header.stamp)
        try:
            report = executor_report(message)
        except ValueError:
            report = None
        if report is not None and report.state in DONE_STATES \
                and stamp not in self.executor_finals:
            phase = next((item.value for item in status.values if item.key == KEY_PHASE), '')
            self.executor_finals[stamp] = ExecutorFinal(report.state, report.completion_ns,
                                                        arrival_ns, report.message, phase)
        final = not status.message.startswith(STATE_EXECUTING) and status.message != STATE_IDLE
        if final and self._executor_said.get(stamp) != status.message:
            self._executor_said[stamp] = status.message
            self.say(f'executor: {status.message}')

    # --- waiting ------------------------------------------------------------------------
    def check_children(self) -> None:
        for child in self.children:
            if child.process.poll() is not None:
                raise DemoError(f'{child.name} exited with code {child.process.returncode}; '
                                f'the end of {child.log_path}:\n{log_tail(child)}')

    def spin_until(self, predicate, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while True:
            value = predicate()
            if value:
                return value
            self.check_children()
            if time.monotonic() > deadline:
                raise DemoError(f'timed out after {timeout_s:.0f} s waiting for {what}')
            self.spinner.spin_once(timeout_sec=_SPIN_SLICE_S)

    def call(self, service_type, name: str, request, timeout_s: float = SERVICE_TIMEOUT_S):
        client = self.create_client(service_type, name)
        try:
            self.spin_until(client.service_is_ready, timeout_s, f'service {name}')
            future = client.call_async(request)
            self.spin_until(future.done, timeout_s, f'the answer of {name}')
            return future.result()
        finally:
            self.destroy_client(client)

    def trigger(self, name: str, timeout_s: float = SERVICE_TIMEOUT_S) -> str:
        response = self.call(Trigger, name, Trigger.Request(), timeout_s)
        if not response.success:
            raise DemoError(f'{name} failed: {response.message}')
        return response.message

    def set_parameters(self, node: str, values: Dict[str, object]) -> None:
        request = SetParameters.Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()
                              for name, value in values.items()]
        results = self.call(SetParameters, f'/{node}/set_parameters', request).results
        refused = [result.reason for result in results if not result.successful]
        if refused:
            raise DemoError(f'{node} refused parameters {values}: {refused}')

    def fresh_map(self, after_ns: int) -> Observation:
        """The first heightmap stamped after `after_ns`."""
        self.spin_until(lambda: (self.maps.latest_stamp_ns or 0) > after_ns,
                        FRESH_MAP_TIMEOUT_S, 'a fresh heightmap')
        return self.maps.latest

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds


def wait_for_graph(driver: DemoDriver, timeout_s: float = STARTUP_TIMEOUT_S) -> float:
    """Wait until the bridge's and the planner's services are up and a heightmap has come;
    returns the seconds it took."""
    began = time.monotonic()
    driver.say('waiting for the nodes')
    for service in (ros_interfaces.SIM_SHOW_GOAL_SERVICE, ros_interfaces.START_SERVICE):
        client = driver.create_client(Trigger, service)
        driver.spin_until(client.service_is_ready, timeout_s, f'service {service}')
        driver.destroy_client(client)
    driver.spin_until(lambda: driver.maps.latest is not None, timeout_s,
                      'the first heightmap')
    return time.monotonic() - began


def capture_goal(driver: DemoDriver, after_ns: int,
                 timeout_s: float = FRESH_MAP_TIMEOUT_S) -> str:
    """Capture the planner's goal from a map stamped after `after_ns` (when the goal was
    shown). The planner takes its latest map, which on a busy machine may still be one from
    before; the goal it publishes carries that map's stamp, so capture again until it is
    recent enough. Returns the planner's answer."""
    deadline = time.monotonic() + timeout_s
    while True:
        published = driver.goal_maps.count
        answer = driver.trigger(ros_interfaces.CAPTURE_GOAL_SERVICE)
        driver.spin_until(lambda: driver.goal_maps.count > published, SERVICE_TIMEOUT_S,
                          'the captured goal on its topic')
        if (driver.goal_maps.latest_stamp_ns or 0) > after_ns:
            return answer
        if time.monotonic() > deadline:
            raise DemoError(f'the planner captured no map taken after the goal was shown '
                            f'within {timeout_s:.0f} s (its latest: {answer})')
        driver.say('the planner captured a map from before the goal was shown; again')
        _spin_for(driver, 0.25)


def _spin_for(driver: DemoDriver, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        driver.spinner.spin_once(timeout_sec=_SPIN_SLICE_S)


def run_episode(driver: DemoDriver, task: str, seed: int, timeout_s: float) -> EpisodeRun:
    """One episode on running children: the bridge's task and seed set, the goal shown and
    captured once a fresh heightmap shows it, the scene reset, the planner started and
    waited for (at most `timeout_s`), the structure scored. The driver's records of
    commands, executor outcomes and map arrivals then hold this episode's only."""
    began = time.monotonic()
    driver.begin_episode()
    driver.set_parameters(BRIDGE_NODE, {'task': task, 'seed': seed})
    shown = driver.trigger(ros_interfaces.SIM_SHOW_GOAL_SERVICE)
    shown_ns = driver.now_ns()
    driver.say(f'task {task}, seed {seed}: {shown}')
    driver.fresh_map(shown_ns)
    driver.say(f'capture goal: {capture_goal(driver, shown_ns)}')
    driver.say(f'reset: {driver.trigger(ros_interfaces.SIM_RESET_SERVICE)}')
    driver.fresh_map(driver.now_ns())
    setup_s = time.monotonic() - began

    run_began = time.monotonic()
    started_ns = driver.run_started_ns = driver.now_ns()
    driver.say(f'start: {driver.trigger(ros_interfaces.START_SERVICE)}')
    driver.spin_until(lambda: driver.planner_status.startswith(('finished', 'error',
                                                                'stopped')),
                      timeout_s, 'the planner to finish')
    run_s = time.monotonic() - run_began
    score = json.loads(driver.trigger(ros_interfaces.SIM_EVALUATE_SERVICE))
    driver.say(f'evaluation: success {score["success"]}, progress {score["progress"]:.2f} '
               f'({score["matched"]} of {score["blocks"]} blocks on their targets)')
    return EpisodeRun(task, seed, driver.planner_status, score, started_ns, setup_s, run_s)


def run_demo(args, driver: DemoDriver) -> Dict[str, object]:
    """The scripted episode (module docstring); returns the summary."""
    timings = {}
    began = time.monotonic()
    timings['startup_s'] = wait_for_graph(driver)
    episode = run_episode(driver, args.task, args.seed, args.timeout)
    timings['run_s'] = episode.run_s
    final = driver.maps.latest
    score = episode.score

    goal = driver.spin_until(lambda: driver.goal_maps.latest, 5.0, 'the goal on its topic')
    commands = [c for c in driver.commands if len(c.poses) == 2]
    frames = {'observations': [o if o is not None else final
                               for o in driver.command_observations[:len(commands)]] + [final],
              'imagined': [driver.imagined.by_stamp.get(stamp_to_ns(c.header.stamp))
                           for c in commands],
              'actions': [action_of(c)[0] for c in commands]}
    picture_path = args.output / 'rollout.png'
    write_picture(picture_path, rollout_picture(goal, frames, load_workspace()))
    timings['total_s'] = time.monotonic() - began
    summary = {
        'policy': args.policy, 'task': args.task, 'seed': args.seed, 'protocol': args.protocol,
        'sensor_model': args.sensor_model,
        'planner_status': driver.planner_status, 'evaluation': score,
        'steps': [{'pick': [a.pick.x, a.pick.y, pick_z], 'place': [a.place.x, a.place.y, place_z],
                   'place_yaw': a.place.yaw}
                  for a, pick_z, place_z in (action_of(c) for c in commands)],
        'heightmaps': {'received': driver.maps.count,
                       'longest_gap_s': driver.maps.longest_gap_s,
                       # Capture stamp to arrival at the driver, over the run's maps.
                       'latency_s': timing_summary(
                           [(m.arrival_ns - m.stamp_ns) / ros_interfaces.NS_PER_S
                            for m in driver.maps.arrivals]),
                       # Of that, capture stamp to the capture's camera_info (the bridge).
                       'rendered_s': timing_summary(
                           [(driver.rendered_ns[m.stamp_ns] - m.stamp_ns) / ros_interfaces.NS_PER_S
                            for m in driver.maps.arrivals if m.stamp_ns in driver.rendered_ns])},
        'timings_s': timings, 'picture': str(picture_path)}
    atomic_write_json(args.output / 'summary.json', summary)
    driver.say(f'wrote {picture_path} and {args.output / "summary.json"}')
    return summary


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='tvf-demo', description=__doc__.split('\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--policy', choices=POLICY_NAMES, default='tvf-large')
    parser.add_argument('--task', default=DEFAULT_TASK, help='block task name')
    parser.add_argument('--seed', type=int, default=DEFAULT_SEED,
                        help='scene seed (odd seeds are test seeds)')
    parser.add_argument('--protocol', choices=PROTOCOLS, default='product',
                        help="'paper': at most one step per block; 'product': up to "
                             '--max-steps steps, retries and further moves included, '
                             'finishing when the next step would move nothing')
    parser.add_argument('--max-steps', type=int, default=None,
                        help='total step limit (default: the number of blocks for paper, '
                             'twice that for product)')
    parser.add_argument('--gctn', type=Path, default=default_gctn_path())
    parser.add_argument('--vf', type=Path, default=default_vf_path())
    parser.add_argument('--output', type=Path, default=Path('runs/demo'))
    parser.add_argument('--timeout', type=float, default=240.0,
                        help='seconds the planner may take to finish')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default: random in 1..101)')
    add_sensor_model_arguments(parser)
    return parser


def sim_bridge_sensor_parameters(args) -> Dict[str, object]:
    """The sim bridge's sensor_model / sensor_seed parameters for --sensor-model and
    --sensor-seed (ValueError for an unknown profile or a negative seed)."""
    profile = getattr(args, 'sensor_model', 'off')
    seed = getattr(args, 'sensor_seed', None)
    if seed is not None and seed < 0:
        raise ValueError(f'--sensor-seed must be >= 0, got {seed}')
    load_sensor_model_config(profile, seed=seed)  # refuses an unknown profile here
    return {'sensor_model': profile, 'sensor_seed': -1 if seed is None else seed}


@dataclass(frozen=True)
class ProtocolLimits:
    """The planner's step limits under a protocol (planner_node's parameters of the same
    names)."""

    max_steps: int
    max_moves: int = 0
    finish_on_no_op: bool = False

    def planner_parameters(self) -> Dict[str, object]:
        return {'max_steps': self.max_steps, 'max_moves': self.max_moves,
                'finish_on_no_op': self.finish_on_no_op}

    def describe(self) -> str:
        moves = f', {self.max_moves} that move something' if self.max_moves else ''
        stop = ', finishing when the next step would move nothing' \
            if self.finish_on_no_op else ''
        return f'at most {self.max_steps} steps{moves}{stop}'


def protocol_limits(protocol: str, num_blocks: int,
                    max_steps: Optional[int] = None) -> ProtocolLimits:
    """The planner's limits under a protocol: 'paper', at most one step per block (every
    step counts, whatever it did, and every planned step is sent); 'product' (the planner
    node's defaults), up to `max_steps` steps (default twice the blocks) of any kind:
    retries of steps that moved nothing (a missed grasp, a rejected command) and
    further moves where the structure is not yet built, finishing early when the step
    planned would move nothing."""
    if protocol == 'paper':
        return ProtocolLimits(num_blocks if max_steps is None else max_steps)
    if protocol == 'product':
        return ProtocolLimits(2 * num_blocks if max_steps is None else max_steps,
                              finish_on_no_op=True)
    raise ValueError(f'protocol must be one of {PROTOCOLS}, got {protocol!r}')


def _child_specs(args, limits: ProtocolLimits) -> List[ChildSpec]:
    executor = sim_executor_parameters()
    # Every node names the simulated arm's frames (fer_link0: sim_cameras.yaml's parent).
    robot = executor['robot']
    planner = {'policy': args.policy, **limits.planner_parameters(), 'robot': robot}
    if args.policy != 'oracle':
        planner.update(gctn_checkpoint=str(args.gctn.resolve()),
                       vf_checkpoint=str(args.vf.resolve()))
    cameras = package_config_path('tvf_sim_bridge', 'sim_cameras.yaml')
    return [
        ChildSpec('sim_bridge', 'sim_bridge_node', 'tvf_sim_bridge.sim_bridge_node',
                  {'task': args.task, 'seed': args.seed, **sim_bridge_sensor_parameters(args)}),
        ChildSpec('perception', 'perception_node', 'tvf_perception.perception_node',
                  # Between processes only reliable delivery gets megabyte images through;
                  # the sim cameras' 2 Hz would make a temporal window hold maps back.
                  {'calibration_file': str(cameras), 'reliable_images': True,
                   'temporal_frames': 1, 'robot': robot}),
        ChildSpec('executor', 'executor_node', 'tvf_executor.executor_node', executor),
        ChildSpec('planner', 'planner_node', 'tvf_planner.nodes.planner_node', planner),
    ]


def planner_spec(specs: Sequence[ChildSpec], limits: ProtocolLimits) -> ChildSpec:
    """The planner of `specs` (from `_child_specs`) with other limits; its log is
    planner_<max_steps>steps[_<max_moves>moves][_noop].log (the node keeps its name)."""
    planner = next(spec for spec in specs if spec.name == 'planner')
    suffix = (f'_{limits.max_moves}moves' if limits.max_moves else '') \
        + ('_noop' if limits.finish_on_no_op else '')
    return replace(planner, name=f'planner_{limits.max_steps}steps{suffix}',
                   parameters=dict(planner.parameters, **limits.planner_parameters()))


def domain_in_use(domain_id: int, listen_s: float = DOMAIN_PROBE_S) -> bool:
    """Whether any ROS node (another graph on this host) is heard on `domain_id` within
    `listen_s`, with this process's discovery settings."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = None
    try:
        node = Node(_DOMAIN_PROBE_NODE, context=context)
        spinner = SingleThreadedExecutor(context=context)
        spinner.add_node(node)
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline:
            spinner.spin_once(timeout_sec=_SPIN_SLICE_S)
            if any(name != _DOMAIN_PROBE_NODE
                   for name, _ in node.get_node_names_and_namespaces()):
                return True
        return False
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def ros_environment(domain_id: Optional[int], large_images: bool = True
                    ) -> Tuple[int, Dict[str, str]]:
    """A private ROS_DOMAIN_ID with discovery kept on this host, set in this process's
    environment; returns it and the children's environment. When `domain_id` is None, a
    random one of 1..101 on which no node is heard (domain_in_use): two graphs on one
    domain call each other's services (one's show_goal moves the other's arm home).
    With `large_images`, Fast DDS takes tvf_perception's fastdds_large_images.xml (shared
    memory that carries whole camera images) unless FASTRTPS_DEFAULT_PROFILES_FILE names
    a profile already; without, no profile file. Fast DDS reads it once per process, when
    the process's first participant is created."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if large_images:
        os.environ.setdefault(FASTDDS_PROFILE_VARIABLE, str(package_config_path(
            'tvf_perception', FASTDDS_LARGE_IMAGES_PROFILE)))
    else:
        os.environ.pop(FASTDDS_PROFILE_VARIABLE, None)
    if domain_id is None:
        candidates = random.sample(range(1, 102), DOMAIN_TRIES)
        domain_id = next((d for d in candidates if not domain_in_use(d)), candidates[-1])
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    return domain_id, dict(os.environ, PYTHONUNBUFFERED='1')


@contextmanager
def running_graph(specs: Sequence[ChildSpec], env: Dict[str, str],
                  log_dir: Path) -> Iterator['DemoDriver']:
    """The nodes of `specs` started as children and a DemoDriver on a private context;
    on leaving, however that happens, the driver goes and every child is stopped."""
    children: List[Child] = []
    context = None
    driver = None
    try:
        children = start_children(specs, env, log_dir)
        context = rclpy.Context()
        rclpy.init(context=context)
        driver = DemoDriver(children, context=context)
        yield driver
    finally:
        if driver is not None:
            driver.spinner.shutdown(timeout_sec=1.0)
            driver.destroy_node()
            children = driver.children  # restart_child may have replaced some
        if context is not None:
            rclpy.try_shutdown(context=context)
        stop_children(children)


def raise_on_sigterm(signum, frame):
    """A SIGTERM handler that unwinds like Ctrl-C does, so the children get stopped."""
    raise SystemExit(128 + signum)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    started = time.monotonic()
    try:
        spec = load_task(args.task)
        if args.seed < 0:
            raise ValueError(f'--seed must be >= 0, got {args.seed}')
        limits = protocol_limits(args.protocol, spec.num_blocks, args.max_steps)
        if limits.max_steps < 1:
            raise ValueError(f'--max-steps must be >= 1, got {limits.max_steps}')
        needed = {'oracle': (), 'gctn': (args.gctn,)}.get(args.policy, (args.gctn, args.vf))
        for path in needed:
            if not path.is_file():
                raise ValueError(f'checkpoint {path} does not exist (train the models, or '
                                 f'pass --gctn / --vf, or --policy oracle)')
        sim_bridge_sensor_parameters(args)
        check_output_dir(args.output, '--output')
        check_output_file(args.output / 'summary.json', '--output summary')
    except ValueError as error:
        return refuse(error)
    domain_id, env = ros_environment(args.domain_id)
    args.output.mkdir(parents=True, exist_ok=True)
    print(f'tvf-demo: policy {args.policy}, task {args.task} ({spec.num_blocks} blocks, '
          f'{spec.split}), seed {args.seed}, {args.protocol} protocol: {limits.describe()}; '
          f'sensor model {args.sensor_model}; '
          f'ROS_DOMAIN_ID={domain_id}; logs in {args.output / "logs"}', flush=True)
    previous_handler = signal.signal(signal.SIGTERM, raise_on_sigterm)
    code = 1
    try:
        with running_graph(_child_specs(args, limits), env,
                           args.output / 'logs') as driver:
            summary = run_demo(args, driver)
        built = bool(summary['evaluation'].get('success'))
        code = 0 if built else 1
        print(f'tvf-demo: the structure is {"built" if built else "NOT built"} (planner: '
              f'{summary["planner_status"]})', flush=True)
    except DemoError as error:
        print(f'error: {error}', file=sys.stderr)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        code = 130
    finally:
        signal.signal(signal.SIGTERM, previous_handler)
        print(f'tvf-demo: wall time {time.monotonic() - started:.1f} s', flush=True)
    return code


if __name__ == '__main__':
    sys.exit(main())
