"""executor_node in-process against the fake Panda (tests/tvf_executor/fake_robot.py).

Every JointTrajectory the executor sends is rebuilt into samples and checked against the
Franka limits with trajectory.check_limits.
"""

import math
from pathlib import Path
import re
import signal
import subprocess
import sys
import threading
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger
import yaml

from tests.ros_fixtures import latest_status_named, RosHarness
from tests.tvf_executor.fake_robot import FakePanda, samples_from_trajectory
from tvf_executor.executor_node import ExecutorNode
from tvf_executor.kinematics import PandaKinematics
from tvf_executor.robot import load_robot_description
from tvf_executor.trajectory import check_limits, JointTrajectorySamples
from tvf_perception.image_messages import array_to_image
from tvf_perception.ros_interfaces import (COMMAND_QOS, DIAGNOSTICS_TOPIC,
                                           EXECUTOR_PUT_DOWN_SERVICE,
                                           EXECUTOR_RELEASE_SERVICE, EXECUTOR_STATUS_TOPIC,
                                           EXECUTOR_STOP_SERVICE, HAND_POSE_TOPIC,
                                           HEIGHTMAP_HEIGHT_TOPIC, LATCHED_QOS, PICK_PLACE_TOPIC)
from tvf_perception.workspace import load_workspace

pytestmark = pytest.mark.ros

STATUS_RECORD_QOS = QoSProfile(depth=100, reliability=LATCHED_QOS.reliability,
                               durability=LATCHED_QOS.durability)

DESCRIPTION = load_robot_description()
# The default robot's (the FR3's) base frame, as franka_description names it.
BASE_FRAME = load_workspace().frame_id
LIMITS = DESCRIPTION.joint_limits
# Generous enough for a loaded 2-core CI machine (the fake robot shares the process and its
# GIL), short enough to keep the suite fast; the simulator's speeds rather than the
# real-robot defaults (whose tip speeds test_execution checks).
FAST = {'joint_state_timeout_s': 1.0, 'suction_timeout_s': 3.0, 'safety_factor': 0.9,
        'max_tip_speed_m_s': 1.5, 'final_approach_distance_m': 0.0}
PICK = (0.50, 0.00, 0.04)
PLACE = (0.50, 0.10, 0.04)
FULL_PHASES = ['approach', 'descend_to_pick', 'lift', 'transfer', 'descend_to_place', 'retreat',
               'home']


def pose(x, y, z, yaw=0.0, quat=None) -> Pose:
    result = Pose()
    result.position.x, result.position.y, result.position.z = float(x), float(y), float(z)
    qx, qy, qz, qw = quat if quat is not None else (0.0, 0.0, math.sin(yaw / 2),
                                                    math.cos(yaw / 2))
    result.orientation.x, result.orientation.y = float(qx), float(qy)
    result.orientation.z, result.orientation.w = float(qz), float(qw)
    return result


def command(sec: int, poses, frame_id=BASE_FRAME) -> PoseArray:
    message = PoseArray()
    message.header.stamp = Time(sec=sec, nanosec=250)
    message.header.frame_id = frame_id
    message.poses = list(poses)
    return message


def pick_place(sec: int, pick=PICK, place=PLACE, place_yaw=0.4) -> PoseArray:
    return command(sec, [pose(*pick), pose(*place, yaw=place_yaw)])


class ExecutorRig:
    """The executor node and the fake robot on a RosHarness, with the probe's command
    publisher and logs of statuses and hand poses; `wait` spins the harness."""

    def __init__(self, ros: RosHarness, parameters=None, description=DESCRIPTION,
                 **robot_options):
        self.ros = ros
        self.robot = ros.add_node(FakePanda(description, context=ros.context, **robot_options))
        overrides = [Parameter(k, value=v) for k, v in {**FAST, **(parameters or {})}.items()]
        self.node = ros.add_node(ExecutorNode(context=ros.context,
                                              parameter_overrides=overrides))
        # Deeper than LATCHED_QOS's 1: a refusal while busy is followed at once by the
        # executing status, and the test wants to see both.
        self.status_log = ros.subscribe(DiagnosticArray, EXECUTOR_STATUS_TOPIC,
                                        STATUS_RECORD_QOS)
        self.hand_log = ros.subscribe(PoseStamped, HAND_POSE_TOPIC)
        self.commands = ros.publisher(PoseArray, PICK_PLACE_TOPIC, COMMAND_QOS)

    def stop(self):
        """Nothing to stop: the RosHarness spins (and closes) everything."""

    def ready(self) -> 'ExecutorRig':
        self.wait(lambda: self.commands.get_subscription_count() > 0, 10.0, 'the executor')
        self.wait(lambda: len(self.hand_log) > 0, 10.0, 'hand poses (joint states arriving)')
        return self

    def wait(self, predicate, timeout_s: float, what: str):
        assert self.ros.spin_until(predicate, timeout_s), \
            f'timed out after {timeout_s} s waiting for {what}'

    def hand_poses(self):
        return list(self.hand_log.messages)

    def statuses(self, sec=None):
        """(message, values dict, level) of each status received, optionally only those of
        the command stamped `sec`."""
        result = []
        for array in list(self.status_log.messages):
            assert len(array.status) == 1 and array.status[0].name == 'tvf_executor'
            status = array.status[0]
            if sec is None or array.header.stamp.sec == sec:
                result.append((status.message, {v.key: v.value for v in status.values},
                               status.level))
        return result

    def send(self, message: PoseArray):
        self.commands.publish(message)

    def wait_final(self, sec: int, timeout_s: float = 20.0):
        """The first status of command `sec` that is not 'executing'."""
        def final():
            return [s for s in self.statuses(sec) if s[1]['state'] != 'executing']
        self.wait(final, timeout_s, f'the outcome of command {sec}')
        return final()[0]

    def phases(self, sec: int):
        """Distinct executing phases reported for a command, in order."""
        phases = []
        for message, values, _ in self.statuses(sec):
            if values['state'] == 'executing' and (not phases or phases[-1] != values['phase']):
                phases.append(values['phase'])
        return phases


class BackgroundRig(ExecutorRig):
    """The executor node spun as main() spins it (a SingleThreadedExecutor), in a background
    thread; the robot and the probe, other processes in real life, on a second one. The test
    thread only polls."""

    def __init__(self, ros: RosHarness, parameters=None, **robot_options):
        super().__init__(ros, parameters, **robot_options)
        self._groups = ((self.node,), (self.robot, ros.probe))
        self._executors = []
        for nodes in self._groups:
            executor = SingleThreadedExecutor(context=ros.context)
            for node in nodes:
                ros.executor.remove_node(node)
                executor.add_node(node)
            self._executors.append(executor)
        self._spins = [threading.Thread(target=executor.spin, daemon=True)
                       for executor in self._executors]
        for spin in self._spins:
            spin.start()

    def wait(self, predicate, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, \
                f'timed out after {timeout_s} s waiting for {what}'
            time.sleep(0.01)

    def stop(self):
        for executor, spin, nodes in zip(self._executors, self._spins, self._groups):
            for node in nodes:
                executor.remove_node(node)
            executor.shutdown(timeout_sec=5.0)
            spin.join(timeout=5.0)


@pytest.fixture
def ros():
    # Function scope: one executor node alive at a time (every context shares the session's
    # DDS domain, so two would both take each command).
    with RosHarness() as harness:
        yield harness


@pytest.fixture
def rig(ros):
    """rig(kind=ExecutorRig, parameters=None, **robot_options): a ready rig on `ros`."""
    made = []

    def make(kind=ExecutorRig, parameters=None, **robot_options):
        made.append(kind(ros, parameters, **robot_options).ready())
        return made[-1]

    yield make
    for each in made:
        each.stop()


def at_home(robot: FakePanda) -> bool:
    return bool(np.allclose(robot.positions, DESCRIPTION.home_joint_positions, atol=1e-9,
                            rtol=0))


def assert_trajectories_within_limits(robot: FakePanda):
    messages = robot.trajectories()
    for message in messages:
        assert list(message.joint_names) == list(DESCRIPTION.arm_joint_names)
        assert message.header.stamp.sec > 0 or message.header.stamp.nanosec > 0
        samples = samples_from_trajectory(message, DESCRIPTION.arm_joint_names)
        assert check_limits(samples, LIMITS, require_rest_at_ends=True) == []
    return messages


@pytest.mark.parametrize('kind', [ExecutorRig, BackgroundRig], ids=['harness', 'background'])
def test_pick_and_place_succeeds_and_reports_each_phase(rig, kind):
    harness = rig(kind)
    harness.send(pick_place(101))
    message, values, level = harness.wait_final(101)
    assert (message, values['state'], level) == ('succeeded', 'succeeded', DiagnosticStatus.OK)
    assert values['command_stamp'] == '101.000000250'
    assert values['completion_time'] != ''
    assert harness.phases(101) == FULL_PHASES
    executing = [m for m, v, _ in harness.statuses(101) if v['state'] == 'executing']
    assert set(executing) == {f'executing {phase}' for phase in FULL_PHASES}
    messages = assert_trajectories_within_limits(harness.robot)
    assert len(messages) == len(FULL_PHASES)
    assert all(len(m.points) > 10 for m in messages)  # every 10 ms sample is sent
    # Suction on after the pick descent (before the lift), off after the place descent.
    events = [what if what == 'trajectory' else ('on' if on else 'off')
              for what, on in harness.robot.events]
    assert events == ['trajectory'] * 2 + ['on'] + ['trajectory'] * 3 + ['off'] + \
        ['trajectory'] * 2
    harness.wait(lambda: at_home(harness.robot), 1.0, 'the robot at home')
    with PandaKinematics(DESCRIPTION) as kinematics:
        descent = samples_from_trajectory(messages[1], DESCRIPTION.arm_joint_names)
        tip = kinematics.fk(descent.final_positions)
        np.testing.assert_allclose(tip[:3, 3], PICK, atol=1e-3)
        placed = samples_from_trajectory(messages[4], DESCRIPTION.arm_joint_names)
        np.testing.assert_allclose(kinematics.fk(placed.final_positions)[:3, 3], PLACE,
                                   atol=1e-3)
        # The hand pose of each joint-state message (here every 10th, at rest and moving):
        # the mount link, stamped like the joint states it was computed from, tip_offset_m
        # above the tip along the tool axis.
        offset = DESCRIPTION.suction_tool.tip_offset_m
        for hand in harness.hand_poses()[::10]:
            assert hand.header.frame_id == BASE_FRAME
            q = harness.robot.published[(hand.header.stamp.sec, hand.header.stamp.nanosec)]
            tip = kinematics.fk(q)
            position = np.array([hand.pose.position.x, hand.pose.position.y,
                                 hand.pose.position.z])
            np.testing.assert_allclose(position + offset * tip[:3, 2], tip[:3, 3], atol=1e-9)
            x, y, z, w = (hand.pose.orientation.x, hand.pose.orientation.y,
                          hand.pose.orientation.z, hand.pose.orientation.w)
            rotation = np.array([
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            np.testing.assert_allclose(rotation, tip[:3, :3], atol=1e-9)
    # The status is repeated at 1 Hz while nothing changes.
    count = len(harness.statuses(101))
    harness.wait(lambda: len(harness.statuses(101)) > count, 3.0, 'a periodic status')


@pytest.mark.parametrize('sec, message, reason', [
    (201, pick_place(201, pick=(0.80, 0.0, 0.04)), 'pick position .* outside the workspace'),
    (202, pick_place(202, place=(0.5, -0.30, 0.04)), 'place position .* outside the workspace'),
    (203, pick_place(203, pick=(0.5, 0.0, 0.40)), 'pick height'),
    # Inside the workspace, but the arm cannot point down there (IK breaks joint 4's limit).
    (204, pick_place(204, pick=(0.25, 0.0, 0.04)), 'unreachable.*joint 4'),
    (205, command(205, [pose(*PICK), pose(*PLACE)], frame_id='world'), "frame 'world'"),
    # The Panda's base frame, and the pybullet model's, are not the FR3's.
    (210, command(210, [pose(*PICK), pose(*PLACE)], frame_id='fer_link0'),
     "frame 'fer_link0' is not the workspace frame 'fr3_link0'"),
    (211, command(211, [pose(*PICK), pose(*PLACE)], frame_id='panda_link0'),
     "frame 'panda_link0' is not the workspace frame 'fr3_link0'"),
    (206, command(206, [pose(*PICK)]), 'exactly 2 poses'),
    (207, command(207, [pose(*PICK), pose(*PLACE), pose(*PLACE)]), 'exactly 2 poses'),
    (208, command(208, [pose(0.5, float('nan'), 0.04), pose(*PLACE)]), 'non-finite'),
    (209, command(209, [pose(*PICK, quat=(0.2, 0.0, 0.0, 0.98)), pose(*PLACE)]), 'tilted'),
])
def test_bad_commands_are_rejected_without_motion(rig, sec, message, reason):
    harness = rig()
    harness.send(message)
    text, values, level = harness.wait_final(sec, 10.0)
    assert values['state'] == 'rejected' and level == DiagnosticStatus.WARN
    assert text.startswith('rejected: ')
    assert values['reason'] and text == f'rejected: {values["reason"]}'
    assert re.search(reason, text), text
    harness.ros.spin_for(0.2)
    assert harness.robot.events == []


def test_a_panda_works_in_its_own_base_frame(rig):
    """robot panda: commands and hand poses in fer_link0 (franka_ros2's FER names); a
    command in the FR3's fr3_link0 is refused, one in fer_link0 runs to success."""
    harness = rig(parameters={'robot': 'panda'},
                  description=load_robot_description(robot='panda'))
    assert {hand.header.frame_id for hand in harness.hand_poses()} == {'fer_link0'}
    harness.send(command(221, [pose(*PICK), pose(*PLACE)], frame_id='fr3_link0'))
    text, values, _ = harness.wait_final(221, 10.0)
    assert values['state'] == 'rejected', text
    assert "frame 'fr3_link0' is not the workspace frame 'fer_link0'" in text, text
    harness.send(command(222, [pose(*PICK), pose(*PLACE)], frame_id='fer_link0'))
    text, values, _ = harness.wait_final(222, 30.0)
    assert values['state'] == 'succeeded', text
    assert harness.robot.joint_names == tuple(f'fer_joint{j}' for j in range(1, 8))


def test_command_while_busy_is_rejected_and_the_first_completes(rig):
    harness = rig()
    harness.send(pick_place(301))
    harness.wait(lambda: 'lift' in harness.phases(301), 10.0, 'the lift of the first command')
    harness.send(pick_place(302, pick=(0.45, 0.1, 0.04)))
    text, values, _ = harness.wait_final(302, 5.0)
    assert values['state'] == 'rejected' and 'busy' in text, text
    assert harness.wait_final(301)[1]['state'] == 'succeeded'
    assert harness.phases(301) == FULL_PHASES
    assert len(assert_trajectories_within_limits(harness.robot)) == len(FULL_PHASES)
    assert harness.robot.suction_calls() == [True, False]


def test_silent_robot_fails_the_command_and_the_node_recovers(rig):
    harness = rig()
    harness.send(pick_place(401))
    harness.wait(lambda: len(harness.robot.trajectories()) == 4, 10.0, 'the transfer')
    harness.robot.go_silent()
    text, values, level = harness.wait_final(401, 5.0)
    assert values['state'] == 'failed' and level == DiagnosticStatus.ERROR
    assert 'no joint_states' in text, text
    # No hold trajectory towards a robot that does not answer; the held block stays held.
    assert len(harness.robot.trajectories()) == 4
    assert harness.phases(401)[-1] == values['phase'] == 'transfer'
    assert harness.robot.suction_calls() == [True]
    assert harness.robot.suction_on and 'suction left on' in text
    harness.robot.go_silent(False)
    seen = len(harness.hand_poses())
    harness.wait(lambda: len(harness.hand_poses()) > seen, 5.0, 'joint states again')
    harness.send(pick_place(402, pick=(0.45, -0.1, 0.04), place=(0.55, 0.05, 0.08)))
    assert harness.wait_final(402)[0] == 'succeeded'
    assert_trajectories_within_limits(harness.robot)


def test_missing_suction_service_fails_and_holds(rig):
    harness = rig(parameters={'suction_timeout_s': 0.5}, offer_suction=False)
    harness.send(pick_place(501))
    text, values, _ = harness.wait_final(501)
    assert values['state'] == 'failed' and 'suction service did not answer' in text, text
    assert values['phase'] == 'descend_to_pick'
    # The hold and the status travel on different topics: either may arrive first.
    harness.wait(lambda: len(harness.robot.trajectories()) == 3, 5.0, 'the hold')
    messages = assert_trajectories_within_limits(harness.robot)
    # Approach and descent, then a one-point hold at the last known position.
    assert len(messages) == 3 and len(messages[2].points) == 1
    np.testing.assert_allclose(messages[2].points[0].positions, harness.robot.positions,
                               atol=1e-9)
    # The node accepts the next command (here it fails the same way, after moving).
    harness.send(pick_place(502, pick=(0.45, -0.1, 0.04)))
    final = harness.wait_final(502)
    assert final[1]['state'] == 'failed', final
    harness.wait(lambda: len(harness.robot.trajectories()) == 6, 5.0, 'the second hold')
    assert len(assert_trajectories_within_limits(harness.robot)) == 6


def test_a_late_suction_answer_counts_while_the_request_is_sent_again(rig):
    # The first switch-on takes 0.9 s to answer; the node asks again every 0.3 s, and the
    # first answer to any of its requests counts: the command succeeds.
    harness = rig(kind=BackgroundRig, parameters={'suction_timeout_s': 3.0,
                                                  'suction_retry_s': 0.3})
    harness.robot.suction_delays = [0.9]
    harness.send(pick_place(451))
    text, values, _ = harness.wait_final(451)
    assert values['state'] == 'succeeded', text
    calls = harness.robot.suction_calls()
    assert calls[:2] == [True, True] and calls.count(False) >= 1, calls


def test_each_grip_is_counted_for_the_pick_height_health(rig):
    harness = rig()
    harness.send(pick_place(471))
    text, values, _ = harness.wait_final(471)
    assert values['state'] == 'succeeded', text
    assert harness.node.pick_heights.summary() == \
        '0 of the last 1 grips below the pick height'


@pytest.mark.parametrize('switch', ['grasp_works', 'refuse_suction'])
def test_no_grasp_retreats_straight_up_without_lifting(rig, switch):
    harness = rig()
    setattr(harness.robot, switch, switch == 'refuse_suction')
    harness.send(pick_place(601))
    text, values, _ = harness.wait_final(601)
    assert values['state'] == 'failed' and text.startswith('failed: no grasp'), text
    # The default pick search: three 2 mm steps further down (one phase in the status),
    # switching on at each.
    assert harness.phases(601) == ['approach', 'descend_to_pick', 'search_pick',
                                   'retreat_from_pick', 'home']
    messages = assert_trajectories_within_limits(harness.robot)
    assert len(messages) == 7
    approach, descent, *searched, retreat, _ = (
        samples_from_trajectory(m, DESCRIPTION.arm_joint_names) for m in messages)
    # Back up the way down's own path: the same straight vertical line, reversed.
    way_down = JointTrajectorySamples.concatenate([descent, *searched])
    np.testing.assert_allclose(retreat.positions, way_down.positions[::-1], atol=1e-12)
    np.testing.assert_allclose(retreat.final_positions, approach.final_positions, atol=1e-12)
    assert harness.robot.suction_calls() == [True] * 4 + [False]
    harness.wait(lambda: at_home(harness.robot), 1.0, 'the robot at home')


def test_parameter_file_holds_the_node_defaults(repo_root, ros):
    path = Path(repo_root) / 'tvf_executor' / 'config' / 'params' / 'executor.yaml'
    parameters = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    node = ros.add_node(ExecutorNode(context=ros.context))
    declared = set(node.list_parameters([], 0).names)
    declared -= {'use_sim_time', 'start_type_description_service'}  # every node has them
    assert declared == set(parameters)
    for name, value in parameters.items():
        assert node.get_parameter(name).value == value, name


# --- stop, release, checks before motion --------------------------------------------------
def call_from_test_thread(harness, service_type, name, timeout_s=5.0):
    """Call a service of the node while the BackgroundRig spins the probe; returns
    (response, monotonic time of the call)."""
    client = harness.ros.probe.create_client(service_type, name)
    harness.wait(client.service_is_ready, timeout_s, f'service {name}')
    called = time.monotonic()
    future = client.call_async(service_type.Request())
    harness.wait(future.done, timeout_s, f'the answer of {name}')
    return future.result(), called


def test_stop_mid_phase_holds_within_50_ms_and_nothing_follows(rig):
    harness = rig(BackgroundRig)
    harness.send(pick_place(701))
    harness.wait(lambda: len(harness.robot.trajectories()) == 4, 15.0, 'the transfer')
    harness.wait(lambda: not np.allclose(harness.robot.positions,
                                         harness.robot.trajectories()[3].points[0].positions),
                 5.0, 'the arm moving in the transfer')
    response, called = call_from_test_thread(harness, Trigger, EXECUTOR_STOP_SERVICE)
    assert response.success and 'holding at the measured joint positions' in response.message
    text, values, level = harness.wait_final(701, 5.0)
    assert (values['state'], values['phase'], level) == ('stopped', 'transfer',
                                                         DiagnosticStatus.WARN)
    assert text.startswith('stopped: stop requested (during transfer)'), text
    harness.wait(lambda: len(harness.robot.trajectories()) == 5, 2.0, 'the hold')
    time.sleep(0.5)  # nothing else may come
    events = harness.robot.events
    assert [kind for kind, _ in events] == ['trajectory'] * 2 + ['suction'] + \
        ['trajectory'] * 3
    hold, arrived = events[-1][1], harness.robot.arrival_s[-1]
    assert len(hold.points) == 1 and list(hold.points[0].velocities) == [0.0] * 7
    assert arrived - called < 0.05, f'hold {1e3 * (arrived - called):.1f} ms after the call'
    # Held where the arm was when stopped: the robot settles there, mid-transfer.
    settled = harness.robot.positions
    np.testing.assert_allclose(hold.points[0].positions, settled, atol=0.02)
    assert harness.robot.suction_on  # the held block stays held
    assert_trajectories_within_limits(harness.robot)
    # Idle again: a second stop has nothing to stop; the operator releases the block.
    response, _ = call_from_test_thread(harness, Trigger, EXECUTOR_STOP_SERVICE)
    assert response.success and 'nothing to stop' in response.message
    response, _ = call_from_test_thread(harness, Trigger, EXECUTOR_RELEASE_SERVICE)
    assert response.success and 'released' in response.message
    assert not harness.robot.suction_on and harness.robot.suction_calls() == [True, False]
    assert len(harness.robot.trajectories()) == 5


def test_release_is_refused_while_a_command_runs(rig):
    harness = rig()
    harness.send(pick_place(801))
    harness.wait(lambda: 'lift' in harness.phases(801), 15.0, 'the lift')
    response = harness.ros.call(Trigger, EXECUTOR_RELEASE_SERVICE, Trigger.Request())
    assert not response.success and 'stop it first' in response.message
    assert harness.wait_final(801)[1]['state'] == 'succeeded'
    assert harness.robot.suction_calls() == [True, False]


def test_command_without_a_trajectory_subscriber_is_refused_naming_the_topic(rig):
    harness = rig(parameters={'trajectory_topic': 'nobody/joint_trajectory'})
    harness.send(pick_place(901))
    text, values, _ = harness.wait_final(901, 10.0)
    assert values['state'] == 'rejected'
    assert 'nothing subscribes to /nobody/joint_trajectory' in text, text
    assert harness.robot.events == []


def test_health_on_diagnostics_is_ok_when_connected_and_an_error_when_the_robot_is_silent(
        rig, ros):
    diagnostics = ros.subscribe(DiagnosticArray, DIAGNOSTICS_TOPIC)
    harness = rig(parameters={'joint_state_timeout_s': 0.3, 'diagnostics_period_s': 0.2})

    def latest():
        return latest_status_named(diagnostics, '/executor_node')

    harness.wait(lambda: latest() is not None and latest().level == DiagnosticStatus.OK, 5.0,
                 'a healthy executor')
    values = {item.key: item.value for item in latest().values}
    assert latest().hardware_id == harness.node.get_parameter('robot').value
    assert (latest().message, values['state'], values['trajectory_subscribers']) == \
        ('idle', 'idle', '1')
    assert float(values['joint_states_age_s']) < 0.3 and values['last_failure'] == ''
    assert values['pick_heights'] == 'no grips yet'
    harness.robot.go_silent()
    harness.wait(lambda: latest().level == DiagnosticStatus.ERROR, 5.0, 'the silent robot')
    assert latest().message == 'not ready: joint states on /joint_states are stale'
    # A refused command is the last failure.
    harness.send(pick_place(903))
    harness.wait_final(903, 10.0)
    harness.wait(lambda: 'rejected: joint states' in latest().values[2].value, 5.0,
                 'the refusal as last failure')
    assert latest().values[2].key == 'last_failure'


def test_command_with_stale_joint_states_is_refused_naming_the_topic(rig):
    harness = rig(parameters={'joint_state_timeout_s': 0.3})
    harness.robot.go_silent()

    def stale():  # spun, so that joint states still queued are taken before the command
        reading = harness.node.latest_joint_reading()
        return time.monotonic() - reading.received_s > 0.5
    harness.wait(stale, 10.0, 'joint states older than 0.5 s')
    harness.send(pick_place(902))
    text, values, _ = harness.wait_final(902, 10.0)
    assert values['state'] == 'rejected'
    assert re.search(r'joint states on /joint_states are \d\.\d\d s old', text), text
    assert harness.robot.events == []


def test_a_namespaced_executor_puts_every_name_under_the_namespace(ros):
    node = ros.add_node(ExecutorNode(context=ros.context, namespace='/cell1'))
    assert node.trajectory_topic == '/cell1/fr3_arm_controller/joint_trajectory'
    assert node.joint_states_topic == '/cell1/joint_states'
    topics = {name for name, _ in node.get_publisher_names_and_types_by_node(
        'executor_node', '/cell1')}
    topics |= {name for name, _ in node.get_subscriber_names_and_types_by_node(
        'executor_node', '/cell1')}
    services = {name for name, _ in node.get_service_names_and_types_by_node(
        'executor_node', '/cell1')}
    clients = {name for name, _ in node.get_client_names_and_types_by_node(
        'executor_node', '/cell1')}
    assert {'/cell1/tvf/executor/status', '/cell1/tvf/planner/pick_place',
            '/cell1/suction/grasped', '/cell1/tvf/executor/hand_pose'} <= topics
    assert {'/cell1/tvf/executor/stop', '/cell1/tvf/executor/release'} <= services
    assert '/cell1/suction/set' in clients
    # /diagnostics (the node's health) is global by ROS convention, as rosout is.
    assert not [name for name in topics | services | clients
                if not name.startswith('/cell1/') and not name.startswith('/rosout')
                and not name.startswith('/parameter_events') and name != DIAGNOSTICS_TOPIC]


# --- SIGINT / SIGTERM in a real process -------------------------------------------------
@pytest.mark.parametrize('signal_number', [signal.SIGINT, signal.SIGTERM],
                         ids=['SIGINT', 'SIGTERM'])
def test_a_signal_mid_transfer_sends_the_hold_and_exits_0(ros, signal_number):
    robot = ros.add_node(FakePanda(DESCRIPTION, context=ros.context))
    status_log = ros.subscribe(DiagnosticArray, EXECUTOR_STATUS_TOPIC, STATUS_RECORD_QOS)
    commands = ros.publisher(PoseArray, PICK_PLACE_TOPIC, COMMAND_QOS)
    arguments = [f'{name}:={value}' for name, value in FAST.items()]
    process = subprocess.Popen(
        [sys.executable, '-m', 'tvf_executor.executor_node', '--ros-args',
         *[item for argument in arguments for item in ('-p', argument)]],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert ros.spin_until(lambda: commands.get_subscription_count() > 0 and
                              robot.count_publishers(robot.trajectory_topic) > 0 and
                              len(status_log) > 0, 30.0), 'the executor process never came up'
        # Discovery is per process: until the executor has seen the robot's subscription it
        # refuses commands ('nothing subscribes to ...'); send again until it takes one.
        for attempt in range(10):
            commands.publish(pick_place(1001))
            if ros.spin_until(lambda: len(robot.trajectories()) > 0 or any(
                    array.header.stamp.sec == 1001 and array.status[0].message.startswith(
                        'rejected') for array in status_log.messages), 10.0) and \
                    robot.trajectories():
                break
            status_log.clear()
        assert ros.spin_until(lambda: len(robot.trajectories()) == 4, 20.0), 'no transfer'
        ros.spin_for(0.2)
        moving = robot.positions
        process.send_signal(signal_number)
        assert ros.spin_until(lambda: process.poll() is not None, 20.0), 'still running'
        ros.spin_for(0.3)
    finally:
        if process.poll() is None:
            process.kill()
        output = process.communicate(timeout=10)[0]
    assert process.returncode == 0, output
    assert 'RCLError' not in output and 'Traceback' not in output, output
    messages = robot.trajectories()
    assert len(messages) == 5, output
    hold = messages[-1]
    assert len(hold.points) == 1
    np.testing.assert_allclose(hold.points[0].positions, robot.positions, atol=0.02)
    assert np.max(np.abs(robot.positions - moving)) < 0.3  # held, not carried to the end
    final = [status for array in status_log.messages for status in array.status
             if array.header.stamp.sec == 1001 and
             {v.key: v.value for v in status.values}['state'] == 'stopped']
    assert final and signal.Signals(signal_number).name in final[0].message, output
    assert robot.suction_on and robot.suction_calls() == [True]


def test_put_down_after_a_stop_lowers_the_held_block_onto_a_free_spot(rig):
    harness = rig(BackgroundRig)
    harness.send(pick_place(1101, pick=(0.45, -0.1, 0.04), place=(0.55, 0.1, 0.04)))
    harness.wait(lambda: len(harness.robot.trajectories()) == 4, 15.0, 'the transfer')
    time.sleep(0.3)
    response, _ = call_from_test_thread(harness, Trigger, EXECUTOR_STOP_SERVICE)
    assert response.success
    assert harness.wait_final(1101)[1]['state'] == 'stopped'
    # Without a heightmap the put-down is refused, and nothing moves.
    response, _ = call_from_test_thread(harness, Trigger, EXECUTOR_PUT_DOWN_SERVICE)
    assert not response.success and 'no heightmap received on /tvf/heightmap/height' in \
        response.message, response.message
    # A table with a block right below the held one: the spot must avoid it.
    with PandaKinematics(DESCRIPTION) as kinematics:
        harness.wait(lambda: len(harness.robot.trajectories()) == 5, 2.0, 'the hold')
        below = kinematics.fk(harness.robot.positions)[:2, 3]
        workspace = harness.node.workspace
        heights = np.zeros(workspace.shape, dtype=np.float32)
        xs, ys = workspace.pixel_to_world(*np.indices(workspace.shape))
        heights[(np.abs(xs - below[0]) < 0.02) & (np.abs(ys - below[1]) < 0.02)] = 0.04
        maps = harness.ros.publisher(Image, HEIGHTMAP_HEIGHT_TOPIC, LATCHED_QOS)
        maps.publish(array_to_image(heights, '32FC1', frame_id=workspace.frame_id))
        harness.wait(lambda: harness.node._heightmap is not None, 5.0, 'the heightmap')
        response, _ = call_from_test_thread(harness, Trigger, EXECUTOR_PUT_DOWN_SERVICE)
        assert response.success and 'putting the block down at' in response.message, \
            response.message
        stamp = int(re.search(r'command (\d+)\.', response.message).group(1))
        text, values, _ = harness.wait_final(stamp, 30.0)
        assert values['state'] == 'succeeded', text
        assert harness.phases(stamp) == ['put_down_lift', 'put_down_transfer', 'put_down',
                                         'put_down_retreat', 'home']
        kinds = [kind if kind == 'trajectory' else on for kind, on in harness.robot.events]
        assert kinds == ['trajectory'] * 2 + [True] + ['trajectory'] * 6 + [False] + \
            ['trajectory'] * 2
        released = samples_from_trajectory(harness.robot.trajectories()[7],
                                           DESCRIPTION.arm_joint_names).final_positions
        spot = kinematics.fk(released)[:3, 3]
        assert spot[2] == pytest.approx(0.045, abs=1e-3)
        assert max(abs(spot[0] - below[0]), abs(spot[1] - below[1])) >= 0.05 - 1e-3
        assert np.hypot(*(spot[:2] - below)) < 0.1  # the nearest free spot, not any
    assert_trajectories_within_limits(harness.robot)
    harness.wait(lambda: at_home(harness.robot), 5.0, 'the robot at home')
