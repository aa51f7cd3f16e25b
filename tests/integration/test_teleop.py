"""teleop_node in the whole graph: a 3-block tower demonstrated by clicks (the sim bridge's
oracle action scripts them: world points as RViz sends them, pixel clicks as rqt_image_view
sends them, and a mix), the yaw set on its topic before each place click; the written
episode loads, matches the clicks and trains tvf-train for one step. Refused clicks (outside
the workspace, another frame, while the executor is busy, on a stale image) each say why,
send nothing and write nothing. Start-up removes what a killed writer left behind."""

from dataclasses import dataclass
import math
import os
from pathlib import Path
import time

from geometry_msgs.msg import Point, PointStamped, PoseArray
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, String
from std_srvs.srv import SetBool

from tests.integration.conftest import Recorder, SIM_WORKSPACE, wait_for
from tvf_perception import ros_interfaces
from tvf_perception.pick_place_messages import yaw_of
from tvf_perception.ros_interfaces import stamp_to_ns as stamp_ns
from tvf_planner.learning.dataset import episode_path, episode_seed, list_episodes, read_episode
from tvf_planner.learning.train import main as train_main
from tvf_planner.nodes.teleop_node import TeleopNode

pytestmark = pytest.mark.ros

SEED = episode_seed('test', 0)
TASK = 'tower'
STEP_TIMEOUT_S = 60.0


@dataclass
class Teleop:
    node: TeleopNode
    root: Path
    killed_temp: Path
    commands: Recorder
    statuses: Recorder
    clicked: object
    pixel: object
    yaw: object

    def wait_status(self, part: str, timeout_s: float = 30.0) -> str:
        return wait_for(lambda: self.node.status if part in self.node.status else None,
                        timeout_s, f'teleop status with {part!r}')

    def wait_rejection(self, part: str, since_s: float) -> str:
        return wait_for(lambda: next((m.data for m in self.statuses.messages(since_s)
                                      if m.data.startswith('rejected:') and part in m.data),
                                     None), 10.0, f'a rejection with {part!r}')

    def click_world(self, x: float, y: float, frame: str = SIM_WORKSPACE.frame_id) -> None:
        message = PointStamped()
        message.header.frame_id = frame
        message.header.stamp = self.node.get_clock().now().to_msg()
        message.point.x, message.point.y = float(x), float(y)
        self.clicked.publish(message)

    def click_pixel(self, row: int, col: int) -> None:
        self.pixel.publish(Point(x=float(col), y=float(row), z=0.0))


@pytest.fixture(scope='module')
def teleop(graph, tmp_path_factory):
    root = tmp_path_factory.mktemp('teleop_data')
    folder = episode_path(root, TASK, 'train', 0).parent
    folder.mkdir(parents=True)
    killed_temp = folder / '.episode_000000.npz.k1ll3d.tmp'
    killed_temp.write_bytes(b'half an episode')
    an_hour_ago = time.time() - 3600
    os.utime(killed_temp, (an_hour_ago, an_hour_ago))
    commands = graph.record(PoseArray, ros_interfaces.PICK_PLACE_TOPIC,
                            ros_interfaces.COMMAND_QOS)
    statuses = graph.record(String, ros_interfaces.TELEOP_STATUS_TOPIC, 50)
    node = graph.start_teleop(output_dir=str(root), task=TASK)
    probe = graph.probe
    io = Teleop(node, root, killed_temp, commands, statuses,
                probe.create_publisher(PointStamped, ros_interfaces.CLICKED_POINT_TOPIC, 10),
                probe.create_publisher(Point, ros_interfaces.HEIGHTMAP_COLOR_TOPIC
                                       + ros_interfaces.IMAGE_CLICK_SUFFIX, 10),
                probe.create_publisher(Float64, ros_interfaces.TELEOP_PLACE_YAW_TOPIC, 10))
    for publisher in (io.clicked, io.pixel, io.yaw):
        wait_for(lambda: publisher.get_subscription_count() > 0, 10.0, 'the teleop node')
    return io


def set_max_image_age(graph, seconds: float) -> None:
    response = graph.call(SetParameters, '/teleop/set_parameters', SetParameters.Request(
        parameters=[Parameter('max_image_age_s', value=seconds).to_parameter_msg()]))
    assert response.results[0].successful, response.results[0].reason


def test_startup_removes_what_a_killed_writer_left(teleop):
    assert not teleop.killed_temp.exists()
    assert teleop.node.session.seed == 0


def test_refused_clicks_say_why_send_nothing_and_write_nothing(graph, teleop, trajectories):
    teleop.wait_status('step 1: waiting for the pick click')
    since = time.monotonic()
    files = sorted(teleop.root.rglob('*'))
    teleop.click_world(0.95, 0.0)
    teleop.wait_rejection('outside the workspace', since)
    teleop.click_world(0.5, 0.0, frame='camera_color_optical_frame')
    teleop.wait_rejection("frame 'camera_color_optical_frame'", since)
    teleop.pixel.publish(Point(x=120.0, y=3.0, z=0.0))
    teleop.wait_rejection('outside the 80 x 80 colour map', since)
    # A map is always older than 50 ms when it arrives (a capture takes longer).
    set_max_image_age(graph, 0.05)
    try:
        teleop.click_pixel(40, 40)
        teleop.wait_rejection('stale image: the colour map is', since)
    finally:
        set_max_image_age(graph, 5.0)
    # A pick, then refused place clicks keep the pick; undo forgets it, and only it.
    teleop.click_world(0.5, 0.1)
    teleop.wait_status('step 1: waiting for the place click')
    teleop.click_world(0.5, -0.3)
    teleop.wait_rejection('outside the workspace', since)
    assert teleop.node.session.pending_pick is not None
    response = graph.trigger(ros_interfaces.TELEOP_UNDO_SERVICE)
    assert response.success and 'undone' in response.message, response.message
    response = graph.trigger(ros_interfaces.TELEOP_UNDO_SERVICE)
    assert not response.success and 'no pick is pending' in response.message
    response = graph.trigger(ros_interfaces.TELEOP_FINISH_SERVICE)
    assert not response.success and 'no step recorded' in response.message
    time.sleep(0.5)
    assert teleop.commands.messages(since) == []
    assert trajectories.messages(since_s=since) == []
    assert sorted(teleop.root.rglob('*')) == files
    assert teleop.node.session.steps == ()


def oracle_action_after(graph, since_s: float):
    """(pick (x, y), place (x, y, yaw)) of the latest oracle action received after since_s."""
    message = wait_for(lambda: next((m for t, m in reversed(graph.oracle.items(since_s))
                                     if len(m.poses) == 2), None), 30.0,
                       'an oracle action published after the previous step')
    pick, place = message.poses
    return ((pick.position.x, pick.position.y),
            (place.position.x, place.position.y, yaw_of(place.orientation)))


def demonstrate(graph, teleop, step: int, since_s: float, pick_kind: str, place_kind: str,
                check_busy: bool = False):
    """One oracle step by clicks; returns (pick, place, command, when it was sent)."""
    workspace = graph.workspace
    pick, place = oracle_action_after(graph, since_s)
    teleop.wait_status(f'step {step}: waiting for the pick click', STEP_TIMEOUT_S)
    sent_before = len(teleop.commands)
    for index, (kind, (x, y)) in enumerate(((pick_kind, pick), (place_kind, place[:2]))):
        if kind == 'pixel':
            teleop.click_pixel(*workspace.world_to_pixel(x, y))
        else:
            teleop.click_world(x, y)
        if index == 0:
            teleop.wait_status(f'step {step}: waiting for the place click')
            teleop.yaw.publish(Float64(data=math.degrees(place[2])))
            teleop.wait_status(f'place yaw {math.degrees(place[2]):.1f} deg')
    command = wait_for(lambda: teleop.commands.latest if len(teleop.commands) > sent_before
                       else None, 10.0, f'the command of step {step}')
    sent_s = time.monotonic()
    if check_busy:
        teleop.click_world(*pick)
        teleop.wait_rejection('the executor is busy', sent_s)
    return pick, place, command, sent_s


def test_a_tower_demonstrated_by_clicks_becomes_an_episode_tvf_train_learns_from(
        graph, teleop, trajectories, tmp_path):
    # A loaded CI machine has been seen to leave 5.25 s between colour maps (three cameras
    # rendered beside the physics in one process); the staleness rule is tested above.
    set_max_image_age(graph, 60.0)
    try:
        demonstrate_tower(graph, teleop, tmp_path)
    finally:
        set_max_image_age(graph, 5.0)


def demonstrate_tower(graph, teleop, tmp_path):
    started = time.monotonic()
    graph.new_scene(TASK, SEED)
    clicks = [('world', 'world'), ('pixel', 'pixel'), ('pixel', 'world')]
    demonstrated = []
    attempts = 0
    first_try = []  # steps recorded without a failed attempt before them
    since = started
    for step, (pick_kind, place_kind) in enumerate(clicks, start=1):
        if step == 3:
            response = graph.call(SetBool, ros_interfaces.TELEOP_MARK_RANDOM_SERVICE,
                                  SetBool.Request(data=True))
            assert response.success, response.message
        step_since = since
        for attempt in range(3):  # a starved simulation may miss a motion deadline
            pick, place, command, since = demonstrate(graph, teleop, step, step_since,
                                                      pick_kind, place_kind,
                                                      check_busy=step == 1)
            attempts += 1
            message, values = graph.executor_outcome(command, STEP_TIMEOUT_S)
            if values['state'] == 'succeeded':
                break
            assert attempt < 2, f'step {step} failed three times: {message}'
            print(f'step {step}, attempt {attempt + 1}: {message}; trying again')
        wait_for(lambda: len(teleop.node.session.steps) == step, 10.0, f'step {step} recorded')
        if attempt == 0:
            first_try.append(step - 1)
        demonstrated.append((pick, place, command))
    # One command per attempt: the click while busy sent nothing.
    assert len(teleop.commands.messages(started)) == attempts
    teleop.wait_status('step 4: waiting for the pick click', STEP_TIMEOUT_S)
    score = graph.evaluate()
    response = graph.trigger(ros_interfaces.TELEOP_FINISH_SERVICE)
    assert response.success, response.message
    path = Path(response.message)
    assert path == episode_path(teleop.root, TASK, 'train', 0)
    assert list_episodes(teleop.root, 'train') == [path]
    assert teleop.node.session.seed == 2 and teleop.node.session.steps == ()

    episode = read_episode(path, graph.workspace)
    assert episode.source == 'teleop' and episode.task == TASK and episode.num_steps == 3
    assert [s.is_random for s in episode.steps] == [False, False, True]
    for step, (pick, place, command) in zip(episode.steps, demonstrated):
        for recorded, wanted in ((step.pick_pixel, pick), (step.place_pixel, place[:2])):
            row, col = graph.workspace.world_to_pixel(*wanted)
            assert abs(recorded[0] - row) <= 1 and abs(recorded[1] - col) <= 1, \
                (recorded, (row, col))
        assert step.action.pick.yaw == 0.0
        assert step.action.place.yaw == pytest.approx(place[2], abs=1e-9)
        sent = command.poses
        assert (sent[0].position.x, sent[0].position.y) == pytest.approx(
            (step.action.pick.x, step.action.pick.y))
        assert yaw_of(sent[1].orientation) == pytest.approx(place[2], abs=1e-6)
        assert stamp_ns(command.header.stamp) > 0
    # Each frame is the scene before its step, the next one the scene after it: the tower
    # grows by a block at the place pixel from one frame to the next. (A failed attempt,
    # which only a starved simulation makes, may leave the arm in view and knock blocks.)
    for index in first_try:
        place_pixel = episode.steps[index].place_pixel
        before, after = (episode.heights_m[index + k][place_pixel] for k in (0, 1))
        assert after > before + 0.03, (index, before, after)
    if attempts == len(clicks):
        assert score['success'], score

    checkpoint = tmp_path / 'gctn.pt'
    assert train_main(['--model', 'gctn', '--data', str(teleop.root), '--demos-per-task', '1',
                       '--steps', '1', '--batch-size', '1', '--val-episodes', '0',
                       '--threads', '1', '--no-progress', '--output', str(checkpoint)]) == 0
    assert checkpoint.is_file()
