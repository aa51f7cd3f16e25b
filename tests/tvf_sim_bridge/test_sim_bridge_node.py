"""The sim bridge node in-process: joint states, trajectories, suction, sim services, oracle
action, cameras and silent mode."""

import json
import time

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tests.ros_fixtures import latest_status_named, RosHarness
from tvf_executor.kinematics import PandaKinematics
from tvf_perception import ros_interfaces
from tvf_perception.image_messages import image_to_array
from tvf_perception.workspace import BLOCK_SIZE_M
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.sim_bridge_node import (depth_to_millimetres, SIM_SET_SILENT_SERVICE,
                                            SimBridgeNode)
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.world import SimWorld

pytestmark = pytest.mark.ros

BRIDGE = '/sim_bridge'


@pytest.fixture(scope='module')
def ros():
    with RosHarness() as harness:
        yield harness


@pytest.fixture(scope='module')
def bridge(ros):
    """A bridge without cameras (rendering is tested on its own), task 'tower' seed 0."""
    node = ros.add_node(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter('camera_rate_hz', value=0.0)]))
    yield node


@pytest.fixture(scope='module')
def joint_states(ros, bridge):
    return ros.subscribe(JointState, ros_interfaces.JOINT_STATES_TOPIC)


@pytest.fixture(scope='module')
def trajectory_pub(ros, bridge):
    # The bridge's default robot is the Panda (robot type fer): fer_arm_controller.
    publisher = ros.publisher(JointTrajectory, ros_interfaces.JOINT_TRAJECTORY_TOPIC.format(
        robot_type=bridge.world.robot.robot_type), ros_interfaces.COMMAND_QOS)
    assert ros.wait_for_subscribers(publisher)
    return publisher


@pytest.fixture(scope='module')
def kinematics(bridge):
    with PandaKinematics(bridge.world.robot) as model:
        yield model


def _reset(ros, task='tower', seed=0):
    results = ros.set_parameters(BRIDGE, {'task': task, 'seed': seed})
    assert all(result.successful for result in results)
    response = ros.call(Trigger, ros_interfaces.SIM_RESET_SERVICE, Trigger.Request())
    assert response.success, response.message


def _trajectory(names, times, positions, velocities=None):
    message = JointTrajectory()
    message.joint_names = list(names)
    for index, (t, q) in enumerate(zip(times, positions)):
        point = JointTrajectoryPoint()
        point.positions = [float(v) for v in q]
        if velocities is not None:
            point.velocities = [float(v) for v in velocities[index]]
        point.time_from_start = Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9)))
        message.points.append(point)
    return message


def _latest_q(joint_states):
    return np.array(joint_states.latest.position)


def test_joint_states_are_published_at_the_configured_rate(ros, bridge, joint_states):
    joint_states.clear()
    began = time.monotonic()
    # 100 Hz nominal; a quarter of it on a shared, loaded 2-core machine.
    assert ros.spin_until(lambda: len(joint_states) >= 25, timeout_s=5.0)
    assert len(joint_states) / (time.monotonic() - began) >= 25.0
    latest = joint_states.latest
    assert tuple(latest.name) == bridge.world.robot.arm_joint_names
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in joint_states]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert _latest_q(joint_states) == pytest.approx(bridge.world.joint_positions())
    assert np.abs(latest.velocity).max() < 1e-2  # holding still


def test_a_trajectory_is_followed_to_its_last_point(ros, bridge, joint_states, trajectory_pub,
                                                    kinematics):
    _reset(ros)
    home = bridge.world.robot.home_joint_positions
    goal = home + np.array([0.3, 0.2, -0.2, 0.25, 0.2, -0.2, 0.4])
    middle = 0.5 * (home + goal)
    trajectory_pub.publish(_trajectory(
        bridge.world.robot.arm_joint_names, [0.4, 0.8], [middle, goal],
        velocities=[(goal - home) / 0.8, np.zeros(7)]))
    assert ros.spin_until(lambda: joint_states.latest is not None and np.max(np.abs(
        _latest_q(joint_states) - goal)) < 1e-3, timeout_s=4.0)
    ros.spin_for(0.2)
    assert _latest_q(joint_states) == pytest.approx(goal, abs=1e-3)
    tip_error = np.linalg.norm(bridge.world.suction_tip_point() - kinematics.fk(goal)[:3, 3])
    assert tip_error < 1e-3

    # A linear trajectory of one joint only, back towards home.
    partial = goal.copy()
    partial[0] = home[0]
    trajectory_pub.publish(_trajectory([bridge.world.robot.arm_joint_names[0]], [0.5],
                                       [[home[0]]]))
    assert ros.spin_until(lambda: np.max(np.abs(_latest_q(joint_states) - partial)) < 1e-3,
                          timeout_s=3.0)


@pytest.mark.parametrize('mutate, match', [
    (lambda m: m.joint_names.__setitem__(0, 'panda_finger_joint1'), 'unknown joints'),
    (lambda m: setattr(m.points[1], 'time_from_start', Duration(sec=0, nanosec=100)),
     'strictly increasing'),
    (lambda m: m.points[1].positions.__setitem__(2, float('nan')), 'finite'),
    (lambda m: m.points.clear(), 'no points'),
])
def test_bad_trajectories_are_rejected_and_the_arm_holds(ros, bridge, joint_states,
                                                         trajectory_pub, mutate, match):
    _reset(ros)
    home = bridge.world.robot.home_joint_positions
    message = _trajectory(bridge.world.robot.arm_joint_names, [0.2, 0.4],
                          [home + 0.1, home + 0.2])
    message.joint_names = list(message.joint_names)
    for point in message.points:
        point.positions = list(point.positions)
    mutate(message)
    bridge.last_error = ''
    trajectory_pub.publish(message)
    assert ros.spin_until(lambda: bridge.last_error != '', timeout_s=2.0)
    assert match in bridge.last_error
    ros.spin_for(0.5)
    assert _latest_q(joint_states) == pytest.approx(home, abs=1e-3)


def _move_tip(ros, bridge, trajectory_pub, joint_states, kinematics, tip_xyz, duration_s=0.8):
    """Drive the arm (through the trajectory topic) until the tip rests at `tip_xyz`."""
    q_now = _latest_q(joint_states)
    goal = kinematics.ik(np.asarray(tip_xyz), 0.0, q_now)
    trajectory_pub.publish(_trajectory(bridge.world.robot.arm_joint_names, [duration_s],
                                       [goal]))
    assert ros.spin_until(lambda: np.max(np.abs(_latest_q(joint_states) - goal)) < 1e-3,
                          timeout_s=duration_s + 2.0)
    ros.spin_for(0.1)


def test_suction_grips_the_block_under_the_tip_and_reports_an_empty_table(
        ros, bridge, joint_states, trajectory_pub, kinematics):
    _reset(ros)
    grasped = ros.subscribe(Bool, ros_interfaces.SUCTION_GRASPED_TOPIC, ros_interfaces.LATCHED_QOS)
    actions = ros.subscribe(PoseArray, ros_interfaces.SIM_ORACLE_ACTION_TOPIC,
                            ros_interfaces.LATCHED_QOS)
    assert ros.spin_until(lambda: len(grasped) > 0 and len(actions) > 0)
    assert grasped.latest.data is False
    empty = ros.call(SetBool, ros_interfaces.SUCTION_SERVICE, SetBool.Request(data=True))
    assert not empty.success and 'touches no block' in empty.message
    assert not bridge.world.suction_holding()

    block = bridge.world.block_poses()[1]
    top = block[:3] + np.array([0.0, 0.0, 0.5 * BLOCK_SIZE_M])
    _move_tip(ros, bridge, trajectory_pub, joint_states, kinematics, top + [0, 0, 0.001])
    gripped = ros.call(SetBool, ros_interfaces.SUCTION_SERVICE, SetBool.Request(data=True))
    assert gripped.success and 'block 1' in gripped.message
    assert bridge.world.held_block_index() == 1
    assert ros.spin_until(lambda: grasped.latest.data is True)
    _move_tip(ros, bridge, trajectory_pub, joint_states, kinematics, top + [0, 0, 0.05])
    assert bridge.world.block_poses()[1, 2] == pytest.approx(block[2] + 0.05, abs=3e-3)

    # Release in the air: the block drops, and once it rests the oracle action is renewed.
    count = len(actions)
    released = ros.call(SetBool, ros_interfaces.SUCTION_SERVICE, SetBool.Request(data=False))
    assert released.success and 'released block 1' in released.message
    assert ros.spin_until(lambda: grasped.latest.data is False)
    assert not bridge.world.suction_holding()
    assert ros.spin_until(lambda: len(actions) > count, timeout_s=4.0)
    assert bridge.world.block_poses()[1, 2] == pytest.approx(0.5 * BLOCK_SIZE_M, abs=2e-3)
    assert len(actions.latest.poses) == 2


def test_reset_show_goal_and_evaluate(ros, bridge):
    _reset(ros, 'row', 2)
    with SimWorld(with_robot=False) as reference:
        reference.reset(load_task('row'), scene_rng('row', 2))
        expected = reference.block_poses()
    assert bridge.world.spec.name == 'row'
    assert bridge.world.block_poses() == pytest.approx(expected, abs=1e-4)
    before = json.loads(ros.call(Trigger, ros_interfaces.SIM_EVALUATE_SERVICE,
                                 Trigger.Request()).message)
    assert before == {'success': False, 'progress': 0.0, 'matched': 0,
                      'blocks': load_task('row').num_blocks}
    shown = ros.call(Trigger, ros_interfaces.SIM_SHOW_GOAL_SERVICE, Trigger.Request())
    assert shown.success, shown.message
    after = json.loads(ros.call(Trigger, ros_interfaces.SIM_EVALUATE_SERVICE,
                                Trigger.Request()).message)
    assert after['success'] is True and after['progress'] == 1.0
    assert after['matched'] == after['blocks'] == load_task('row').num_blocks
    # A bad task is refused by the parameter, and the scene stays.
    results = ros.set_parameters(BRIDGE, {'task': 'no-such-task'})
    assert not results[0].successful and 'unknown task' in results[0].reason
    assert bridge.world.spec.name == 'row'


def test_the_oracle_action_follows_resets_and_settled_releases(ros, bridge):
    actions = ros.subscribe(PoseArray, ros_interfaces.SIM_ORACLE_ACTION_TOPIC,
                            ros_interfaces.LATCHED_QOS)
    _reset(ros, 'tower', 1)
    assert ros.spin_until(lambda: len(actions) > 0 and len(actions.latest.poses) == 2)
    pick, place = actions.latest.poses
    assert actions.latest.header.frame_id == bridge.world.workspace.frame_id
    blocks = bridge.world.block_poses()
    picked = int(np.argmin(np.hypot(blocks[:, 0] - pick.position.x,
                                    blocks[:, 1] - pick.position.y)))
    # Physics has run on since the action was published: blocks at rest creep by < 1 um.
    assert (pick.position.x, pick.position.y) == pytest.approx(tuple(blocks[picked, :2]),
                                                               abs=1e-5)
    assert pick.position.z == pytest.approx(blocks[picked, 2] + 0.5 * BLOCK_SIZE_M, abs=1e-5)
    assert (pick.orientation.z, pick.orientation.w) == (0.0, 1.0)
    targets = bridge.world.target_poses()
    assert min(np.hypot(targets[:, 0] - place.position.x, targets[:, 1] - place.position.y)) \
        < 1e-9
    assert place.position.z == pytest.approx(targets[0, 2] + 0.5 * BLOCK_SIZE_M)
    place_yaw = 2 * np.arctan2(place.orientation.z, place.orientation.w)
    assert abs(place_yaw) <= np.pi / 4 + 1e-9

    assert ros.call(Trigger, ros_interfaces.SIM_SHOW_GOAL_SERVICE, Trigger.Request()).success
    assert ros.spin_until(lambda: len(actions.latest.poses) == 0)


def test_silent_mode_stops_joint_states_and_trajectories(ros, bridge, joint_states,
                                                         trajectory_pub):
    _reset(ros)
    home = bridge.world.robot.home_joint_positions
    assert ros.call(SetBool, SIM_SET_SILENT_SERVICE, SetBool.Request(data=True)).success
    assert bridge.get_parameter('silent').value is True
    ros.spin_for(0.05)
    joint_states.clear()
    trajectory_pub.publish(_trajectory(bridge.world.robot.arm_joint_names, [0.3], [home + 0.2]))
    ros.spin_for(0.6)
    assert len(joint_states) == 0
    assert bridge.world.joint_positions() == pytest.approx(home, abs=1e-3)
    assert ros.call(SetBool, SIM_SET_SILENT_SERVICE, SetBool.Request(data=False)).success
    assert ros.spin_until(lambda: len(joint_states) >= 3)

    # The same through the parameter.
    assert ros.set_parameters(BRIDGE, {'silent': True})[0].successful
    ros.spin_for(0.05)
    joint_states.clear()
    ros.spin_for(0.3)
    assert len(joint_states) == 0
    assert ros.set_parameters(BRIDGE, {'silent': False})[0].successful
    assert ros.spin_until(lambda: len(joint_states) >= 3)


def test_health_on_diagnostics_names_the_task_and_reports_silence_and_refusals(
        ros, bridge, trajectory_pub):
    diagnostics = ros.subscribe(DiagnosticArray, ros_interfaces.DIAGNOSTICS_TOPIC)

    def health():
        return latest_status_named(diagnostics, BRIDGE)

    _reset(ros, 'pyramid', 3)
    # At the latest the periodic report (1 s).
    assert ros.spin_until(lambda: health() is not None and health().level == DiagnosticStatus.OK
                          and 'pyramid' in health().message, timeout_s=3.0)
    assert health().message == "simulating task 'pyramid' seed 3"
    assert health().hardware_id == 'pybullet'
    values = {item.key: item.value for item in health().values}
    assert (values['task'], values['seed'], values['silent']) == ('pyramid', '3', 'false')
    assert 0.0 <= float(values['physics_lag_s']) < 0.25
    # On change, at once: silent is an error, a refused trajectory a warning until a reset.
    assert ros.set_parameters(BRIDGE, {'silent': True})[0].successful
    assert ros.spin_until(lambda: health().level == DiagnosticStatus.ERROR, timeout_s=2.0)
    assert health().message.startswith('silent')
    assert ros.set_parameters(BRIDGE, {'silent': False})[0].successful
    assert ros.spin_until(lambda: health().level == DiagnosticStatus.OK, timeout_s=2.0)
    trajectory_pub.publish(_trajectory(['nobody'] * 7, [0.3], [[0.0] * 7]))
    assert ros.spin_until(lambda: health().level == DiagnosticStatus.WARN, timeout_s=2.0)
    assert health().message.startswith('rejected joint trajectory')
    _reset(ros)
    assert ros.spin_until(lambda: health().level == DiagnosticStatus.OK, timeout_s=2.0)


def test_cameras_publish_colour_depth_and_info_with_one_stamp():
    with RosHarness() as ros:
        node = ros.add_node(SimBridgeNode(context=ros.context, parameter_overrides=[
            Parameter('camera_rate_hz', value=5.0), Parameter('depth_encoding', value='16UC1'),
            Parameter('joint_state_rate_hz', value=20.0)]))
        logs = {}
        for camera in node.world.cameras:
            for kind, message_type, template in (
                    ('color', Image, ros_interfaces.CAMERA_COLOR_TOPIC),
                    ('depth', Image, ros_interfaces.CAMERA_DEPTH_TOPIC),
                    ('info', CameraInfo, ros_interfaces.CAMERA_INFO_TOPIC)):
                logs[camera.name, kind] = ros.subscribe(
                    message_type, template.format(camera=camera.name), ros_interfaces.SENSOR_QOS)
        assert ros.spin_until(lambda: all(len(log) >= 1 for log in logs.values()),
                              timeout_s=5.0)
        stamps = {(log[0].header.stamp.sec, log[0].header.stamp.nanosec)
                  for log in logs.values()}
        assert len(stamps) == 1
        # The scene has barely changed since the capture (blocks at rest creep by micrometres
        # and a freshly reset scene settles for a moment): nearly every pixel is the same.
        views = node.world.render_views(workspace_only=True)
        for camera, view in zip(node.world.cameras, views):
            info = logs[camera.name, 'info'][0]
            assert info.header.frame_id == camera.frame_id
            assert (info.width, info.height) == (640, 480)
            assert np.reshape(info.k, (3, 3)) == pytest.approx(camera.intrinsics.matrix)
            color, encoding = image_to_array(logs[camera.name, 'color'][0])
            assert encoding == 'rgb8' and color.shape == view.color.shape
            assert np.mean(np.all(color == view.color, axis=2)) > 0.99
            depth, encoding = image_to_array(logs[camera.name, 'depth'][0])
            assert encoding == '16UC1' and depth.dtype == np.uint16
            expected = depth_to_millimetres(view.depth_m)
            assert np.array_equal(depth == 0, expected == 0)  # the same window has no data
            assert np.mean(np.abs(depth.astype(np.int64) - expected) <= 1) > 0.99
            assert np.count_nonzero(depth) > 0.3 * depth.size


def test_the_sensor_model_parameter_publishes_a_filtered_real_camera_drawn_while_physics_runs():
    with RosHarness() as ros:
        node = ros.add_node(SimBridgeNode(context=ros.context, parameter_overrides=[
            Parameter('camera_rate_hz', value=5.0), Parameter('depth_encoding', value='16UC1'),
            Parameter('joint_state_rate_hz', value=20.0),
            Parameter('sensor_model', value='d4xx_combined'), Parameter('sensor_seed', value=3)]))
        sensor = node.world.sensor
        assert sensor is not None and sensor.config.seed == 3
        assert node.world.observation_frames == node.world.temporal.frames > 1
        # Physics time when each camera's faults are drawn: it must move on meanwhile.
        draw = node.world.sensor_view
        drawn_at, exact_views = [], []

        def slow_draw(view, frames, noise_key):
            drawn_at.append(node._physics_ns())
            exact_views.append(view)
            time.sleep(0.2)
            return draw(view, frames, noise_key)
        node.world.sensor_view = slow_draw
        log = ros.subscribe(Image, ros_interfaces.CAMERA_DEPTH_TOPIC.format(camera='front'),
                            ros_interfaces.SENSOR_QOS)
        assert ros.spin_until(lambda: len(log) >= 1, timeout_s=10.0)
        assert len(drawn_at) >= len(node.world.cameras)
        assert drawn_at[len(node.world.cameras) - 1] - drawn_at[0] > 0.2e9
        captured_ns = log[0].header.stamp.sec * 10**9 + log[0].header.stamp.nanosec
        assert captured_ns <= drawn_at[0]  # stamped when the scene was rendered
        depth, _ = image_to_array(log[0])
        exact_view = node.world.render_exact_view(0, workspace_only=True)
        exact = depth_to_millimetres(exact_view.depth_m)
        _, one_frame_m = sensor.apply(exact_view.color, exact_view.depth_m,
                                      exact_view.camera.depth_range_m)
        one_frame = depth_to_millimetres(one_frame_m)
        both = (depth > 0) & (exact > 0) & (one_frame > 0)
        # Noise of millimetres on most pixels, less than one raw frame's, and fewer holes
        # than one frame has: the temporal filter's median over the window.
        assert np.mean(depth[both] != exact[both]) > 0.5
        error = np.abs(depth[both].astype(np.int64) - exact[both]).mean()
        raw_error = np.abs(one_frame[both].astype(np.int64) - exact[both]).mean()
        assert error < 0.7 * raw_error
        holes = np.count_nonzero((depth == 0) & (exact > 0))
        raw_holes = np.count_nonzero((one_frame == 0) & (exact > 0))
        assert raw_holes > 0.02 * np.count_nonzero(exact) and holes < 0.5 * raw_holes
        # The faults are those a SimWorld draws for the scene the capture rendered (the
        # scene's own noise key: what tvf-evaluate's maps of it draw), not the next ones.
        redrawn = draw(exact_views[0], node.world.observation_frames, node.world.noise_key)
        assert exact_views[0].camera.name == 'front'
        assert np.array_equal(depth, depth_to_millimetres(redrawn.depth_m))


def test_an_unknown_sensor_model_is_refused_by_name():
    with RosHarness() as ros, pytest.raises(ValueError, match="unknown sensor model profile 'x'"):
        SimBridgeNode(context=ros.context, parameter_overrides=[
            Parameter('camera_rate_hz', value=0.0), Parameter('sensor_model', value='x')])


def test_a_suction_request_is_answered_between_the_renders_of_a_slow_capture():
    # Each camera takes slow_render_s to render, as on a loaded machine. The cameras render
    # one per callback, so a request that arrives as a capture begins is served before
    # the capture's last camera renders, not after the whole capture; which callback ran
    # when is the bridge's own record. The capture is then published whole.
    slow_render_s = 0.6
    with RosHarness() as ros:
        node = ros.add_node(SimBridgeNode(context=ros.context, parameter_overrides=[
            Parameter('camera_rate_hz', value=1.0), Parameter('max_camera_duty', value=1.0),
            Parameter('joint_state_rate_hz', value=20.0)]))
        cameras = len(node.world.cameras)
        assert cameras >= 3
        client = ros.probe.create_client(SetBool, ros_interfaces.SUCTION_SERVICE)
        assert ros.spin_until(client.service_is_ready, timeout_s=10.0)
        infos = ros.subscribe(CameraInfo, ros_interfaces.CAMERA_INFO_TOPIC.format(
            camera=node.world.cameras[-1].name), ros_interfaces.SENSOR_QOS)
        render = node.world.render_exact_view
        sent, renders = [], []  # renders: (camera index, start) of the slow capture

        def slow_render(index, *args, **kwargs):
            if index == 0 and not sent:  # the request goes out as a capture begins
                sent.append(client.call_async(SetBool.Request(data=False)))
            if sent:
                renders.append((index, time.monotonic()))
            time.sleep(slow_render_s)
            return render(index, *args, **kwargs)
        node.world.render_exact_view = slow_render
        published_before = len(infos)
        assert ros.spin_until(lambda: sent and sent[0].done() and len(renders) >= cameras
                              and len(infos) > published_before, timeout_s=15.0)
        assert sent[0].result().success
        assert [index for index, _ in renders[:cameras]] == list(range(cameras))
        served = next(began for name, began, _ in node.callback_times if name == 'suction')
        assert renders[0][1] < served, 'the request was served before the capture began'
        assert served < renders[cameras - 1][1], \
            f'served {served - renders[0][1]:.2f} s after the first render, after the last'
        assert node.busy_before(time.monotonic(), window_s=60.0, min_s=slow_render_s)
