"""The perception node in-process: synchronised camera messages in, the fused heightmap out,
bad sets refused; and the sim bridge feeding it in one executor."""

from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger
import yaml

from tests.heightmap_truth import check_block_tops
from tests.ros_fixtures import latest_status_named, RosHarness
from tvf_perception import ros_interfaces
from tvf_perception.config_files import package_config_path
from tvf_perception.fusion import (CameraView, fuse_views, load_background_filter,
                                   load_robust_fusion)
from tvf_perception.image_messages import array_to_image, depth_to_metres, image_to_array
from tvf_perception.perception_node import PerceptionNode
from tvf_perception.temporal_filter import (load_temporal_filter, TemporalDepthFilter,
                                            TemporalFilterConfig)
from tvf_perception.workspace import load_robot_frames, load_workspace
from tvf_sim_bridge.oracle import oracle_action
from tvf_sim_bridge.sim_bridge_node import (camera_info_message, depth_to_millimetres, DRIVER_QOS,
                                            SimBridgeNode)
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.world import SIM_ROBOT, SimWorld

pytestmark = pytest.mark.ros

SIM_CALIBRATION = str(package_config_path('tvf_sim_bridge', 'sim_cameras.yaml'))
# The simulated cameras hang from the simulated arm's (the Panda's) base frame, fer_link0.
SIM_WORKSPACE = load_workspace(robot=SIM_ROBOT)
SIM_FRAMES = load_robot_frames(SIM_ROBOT)
STAMP_NS = 1_700_000_000_123_456_789


@pytest.fixture(scope='module')
def views():
    """Renders of a half-built pyramid (two layers) by the three sim cameras."""
    with SimWorld(with_robot=False) as world:
        spec = load_task('pyramid')
        world.reset(spec, np.random.default_rng(7))
        for _ in range(4):
            world.pick_and_place(oracle_action(world.block_poses(), world.target_poses(), spec))
        return world.render_views(workspace_only=True)


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


class CameraFeed:
    """Reliable publishers of colour, depth and camera_info of each camera, as a driver."""

    def __init__(self, ros, names):
        self.ros = ros
        self.publishers = {}
        for name in names:
            for kind, message_type, template in (
                    ('color', Image, ros_interfaces.CAMERA_COLOR_TOPIC),
                    ('depth', Image, ros_interfaces.CAMERA_DEPTH_TOPIC),
                    ('info', CameraInfo, ros_interfaces.CAMERA_INFO_TOPIC)):
                publisher = ros.publisher(message_type, template.format(camera=name), DRIVER_QOS)
                assert ros.wait_for_subscribers(publisher)
                self.publishers[name, kind] = publisher

    def send_infos(self, node, infos):
        for name, info in infos.items():
            self.publishers[name, 'info'].publish(info)
        assert self.ros.spin_until(lambda: set(infos) <= set(node.cameras_with_info))

    def send_images(self, images):
        for (name, kind), message in images.items():
            self.publishers[name, kind].publish(message)


def _stamp(offset_ns=0):
    return Time(nanoseconds=STAMP_NS + offset_ns).to_msg()


def _infos(views, stamp):
    return {view.camera.name: camera_info_message(view.camera, stamp) for view in views}


def _images(views, stamp, color_encoding='rgb8', depth_encoding='32FC1'):
    images = {}
    for view in views:
        color = view.color if color_encoding == 'rgb8' else view.color[:, :, ::-1]
        depth = view.depth_m if depth_encoding == '32FC1' else depth_to_millimetres(view.depth_m)
        frame = view.camera.frame_id
        images[view.camera.name, 'color'] = array_to_image(color, color_encoding, stamp, frame)
        images[view.camera.name, 'depth'] = array_to_image(depth, depth_encoding, stamp, frame)
    return images


def _perception(ros, calibration=SIM_CALIBRATION, **parameters):
    parameters.setdefault('temporal_frames', 1)  # one map per set unless a test asks
    parameters.setdefault('robot', SIM_ROBOT)
    overrides = [Parameter('calibration_file', value=str(calibration))] + [
        Parameter(name, value=value) for name, value in parameters.items()]
    return ros.add_node(PerceptionNode(context=ros.context, parameter_overrides=overrides))


def _heightmap_logs(ros):
    return (ros.subscribe(Image, ros_interfaces.HEIGHTMAP_COLOR_TOPIC, ros_interfaces.LATCHED_QOS),
            ros.subscribe(Image, ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC,
                          ros_interfaces.LATCHED_QOS))


def _fed_perception(ros, views, **parameters):
    """(perception node, a CameraFeed of the views' cameras, the colour and the height map
    logs)."""
    node = _perception(ros, **parameters)
    feed = CameraFeed(ros, [view.camera.name for view in views])
    return (node, feed) + _heightmap_logs(ros)


def _send_corrupted(feed, node, views, corrupt):
    """The views' camera_infos and images of one stamp, after corrupt(infos, images)."""
    infos, images = _infos(views, _stamp()), _images(views, _stamp())
    corrupt(infos, images)
    feed.send_infos(node, infos)
    feed.send_images(images)


def _assert_map_equals(color_log, height_log, expected, stamp_ns):
    workspace = SIM_WORKSPACE
    color_message, height_message = color_log.latest, height_log.latest
    for message in (color_message, height_message):
        assert message.header.frame_id == workspace.frame_id
        assert Time.from_msg(message.header.stamp).nanoseconds == stamp_ns
    color, color_encoding = image_to_array(color_message)
    height, height_encoding = image_to_array(height_message)
    assert (color_encoding, height_encoding) == ('rgb8', '32FC1')
    assert np.array_equal(color, expected.observation.color)
    assert np.array_equal(height, expected.observation.height_m)


def test_the_heightmap_is_the_fusion_of_the_synchronised_views(ros, views):
    node, feed, color_log, height_log = _fed_perception(ros, views)
    feed.send_infos(node, _infos(views, _stamp()))
    # Cameras a few milliseconds apart, as unsynchronised hardware stamps them.
    images = {}
    for index, view in enumerate(views):
        images.update(_images([view], _stamp(index * 3_000_000)))
    feed.send_images(images)
    assert ros.spin_until(lambda: len(color_log) and len(height_log), timeout_s=5.0)
    expected = fuse_views(views, SIM_WORKSPACE, load_background_filter(),
                          load_robust_fusion())
    assert expected.observation.height_m.max() > 0.07  # two layers of blocks
    _assert_map_equals(color_log, height_log, expected, STAMP_NS)  # the oldest stamp
    assert node.published_count == 1 and node.rejected_count == 0


def test_bgr8_colour_and_16uc1_millimetre_depth_subscribed_reliably(ros, views):
    node, feed, color_log, height_log = _fed_perception(ros, views, reliable_images=True)
    feed.send_infos(node, _infos(views, _stamp()))
    feed.send_images(_images(views, _stamp(), 'bgr8', '16UC1'))
    assert ros.spin_until(lambda: len(color_log) and len(height_log), timeout_s=5.0)
    quantised = [CameraView(camera=view.camera, color=view.color,
                            depth_m=depth_to_metres(depth_to_millimetres(view.depth_m), '16UC1'))
                 for view in views]
    expected = fuse_views(quantised, SIM_WORKSPACE, load_background_filter(),
                          load_robust_fusion())
    _assert_map_equals(color_log, height_log, expected, STAMP_NS)


def _wrong_size(infos, images):
    small = np.zeros((240, 320, 3), dtype=np.uint8)
    images['left', 'color'] = array_to_image(small, 'rgb8', images['left', 'color'].header.stamp)


def _no_camera_info(infos, images):
    del infos['right']


def _all_nan_depth(infos, images):
    nan = np.full((480, 640), np.nan, dtype=np.float32)
    images['front', 'depth'] = array_to_image(nan, '32FC1', images['front', 'depth'].header.stamp)


def _other_intrinsics(infos, images):
    k = list(infos['left'].k)
    k[0] = 500.0
    infos['left'].k = k


def _mono_colour(infos, images):
    grey = np.zeros((480, 640), dtype=np.uint8)
    images['front', 'color'] = array_to_image(grey, 'mono8', images['front', 'color'].header.stamp)


def _little_endian_flagged_big(infos, images):
    images['front', 'depth'].is_bigendian = 1


@pytest.mark.parametrize('corrupt, error', [
    (_wrong_size, "camera 'left': colour image is 320 x 240, the calibration 640 x 480"),
    (_no_camera_info, "camera 'right': no camera_info received on /right/color/camera_info"),
    (_other_intrinsics, "camera 'left': camera_info K"),
    (_mono_colour, "camera 'front': colour images must be rgb8 or bgr8"),
    (_little_endian_flagged_big, '32FC1 image flagged is_bigendian=1'),
])
def test_a_bad_set_is_refused_with_an_error_and_no_map(ros, views, capfd, corrupt, error):
    node, feed, color_log, height_log = _fed_perception(ros, views, camera_info_grace_s=0.0)
    _send_corrupted(feed, node, views, corrupt)
    assert ros.spin_until(lambda: node.rejected_count > 0, timeout_s=5.0)
    assert error in node.last_error
    ros.spin_for(0.2)
    assert len(color_log) == 0 and len(height_log) == 0 and node.published_count == 0
    assert error in capfd.readouterr().err  # logged through the node's logger

    # The next good set goes through.
    feed.send_infos(node, _infos(views, _stamp()))
    feed.send_images(_images(views, _stamp(1_000_000_000)))
    assert ros.spin_until(lambda: len(height_log) > 0, timeout_s=5.0)


def test_health_on_diagnostics_warns_before_a_map_errs_on_a_refused_set(ros, views):
    diagnostics = ros.subscribe(DiagnosticArray, ros_interfaces.DIAGNOSTICS_TOPIC)
    node = _perception(ros, camera_info_grace_s=0.0, diagnostics_period_s=0.2)

    def latest():
        return latest_status_named(diagnostics, '/perception')

    assert ros.spin_until(lambda: latest() is not None, timeout_s=5.0)
    assert latest().level == DiagnosticStatus.WARN and 'no heightmap yet' in latest().message
    assert latest().hardware_id == 'front,left,right'
    feed = CameraFeed(ros, [view.camera.name for view in views])
    infos, images = _infos(views, _stamp()), _images(views, _stamp())
    _wrong_size(infos, images)
    feed.send_infos(node, infos)
    feed.send_images(images)
    assert ros.spin_until(lambda: latest().level == DiagnosticStatus.ERROR, timeout_s=5.0)
    values = {item.key: item.value for item in latest().values}
    assert "camera 'left': colour image is 320 x 240" in latest().message
    assert values['sets_refused'] == '1' and values['heightmaps_published'] == '0'
    feed.send_images(_images(views, _stamp(1_000_000_000)))
    assert ros.spin_until(lambda: latest().level == DiagnosticStatus.OK, timeout_s=5.0)
    values = {item.key: item.value for item in latest().values}
    assert values['heightmaps_published'] == '1' and float(values['heightmap_age_s']) < 5.0


def test_a_missing_camera_info_is_waited_for_just_after_start(ros, views):
    node, feed, color_log, height_log = _fed_perception(ros, views, camera_info_grace_s=30.0)
    infos = _infos(views, _stamp())
    del infos['left']
    feed.send_infos(node, infos)
    feed.send_images(_images(views, _stamp()))
    ros.spin_for(0.5)
    assert len(height_log) == 0 and node.rejected_count == 0
    feed.send_infos(node, _infos(views, _stamp()))
    feed.send_images(_images(views, _stamp(1_000_000_000)))
    assert ros.spin_until(lambda: len(height_log) > 0, timeout_s=5.0)


def test_the_camera_info_grace_runs_from_the_first_set_not_from_the_start(ros, views):
    # The cameras come up 1.5 s after the node, past its 1 s grace: their first set, whose
    # left camera_info is not in yet, is waited for, not an error; a set still lacking it
    # once the grace from that first set is over is refused.
    node, feed, color_log, height_log = _fed_perception(ros, views, camera_info_grace_s=1.0)
    ros.spin_for(1.5)
    infos = _infos(views, _stamp())
    del infos['left']
    feed.send_infos(node, infos)
    feed.send_images(_images(views, _stamp()))
    ros.spin_for(0.3)
    assert node.rejected_count == 0 and len(height_log) == 0
    ros.spin_for(1.0)
    feed.send_images(_images(views, _stamp(1_000_000_000)))
    assert ros.spin_until(lambda: node.rejected_count > 0, timeout_s=5.0)
    assert "camera 'left': no camera_info received" in node.last_error


@pytest.mark.parametrize('robot, other', [('fr3', 'panda'), ('panda', 'fr3')])
def test_the_maps_are_in_the_chosen_robots_base_frame(ros, tmp_path, robot, other):
    """The simulated cameras moved to `robot`'s base frame: the node starts and names that
    frame; the same cameras in the other arm's base frame are refused at start."""
    data = yaml.safe_load(Path(SIM_CALIBRATION).read_text())
    for name, arm in ((robot, robot), ('other', other)):
        for entry in data['cameras']:
            entry['parent_frame'] = load_robot_frames(arm).base_frame
        (tmp_path / f'{name}.yaml').write_text(yaml.safe_dump(data))
    node = _perception(ros, tmp_path / f'{robot}.yaml', robot=robot)
    assert node.workspace.frame_id == load_workspace(robot=robot).frame_id
    with pytest.raises(ValueError, match=f"parent_frame '{load_workspace(robot=other).frame_id}'"
                                         f".*robot '{robot}'"):
        _perception(ros, tmp_path / 'other.yaml', robot=robot)


def test_a_calibration_file_is_required(ros):
    with pytest.raises(ValueError, match='calibration_file is required'):
        PerceptionNode(context=ros.context)


def _wrist_calibration(tmp_path: Path) -> Path:
    """The front camera as a camera on the hand, its optical frame the hand's own."""
    data = yaml.safe_load(Path(SIM_CALIBRATION).read_text())
    entry = dict(data['cameras'][0], camera_name='wrist', frame_id='wrist_optical_frame',
                 parent_frame=SIM_FRAMES.hand_frame,
                 pose_in_parent={'position': [0.0, 0.0, 0.0], 'quat_xyzw': [0.0, 0.0, 0.0, 1.0]})
    path = tmp_path / 'wrist.yaml'
    path.write_text(yaml.safe_dump({'cameras': [entry]}))
    return path


def test_a_wrist_camera_takes_the_hand_pose_nearest_its_stamp(ros, views, tmp_path):
    front = views[0]
    node = _perception(ros, _wrist_calibration(tmp_path))
    feed = CameraFeed(ros, ['wrist'])
    color_log, height_log = _heightmap_logs(ros)
    poses = ros.publisher(PoseStamped, ros_interfaces.HAND_POSE_TOPIC, DRIVER_QOS)
    assert ros.wait_for_subscribers(poses)
    wrist = node.cameras[0]
    infos = {'wrist': camera_info_message(wrist, _stamp())}
    wrist_view = CameraView(camera=wrist, color=front.color, depth_m=front.depth_m)
    feed.send_infos(node, infos)

    # No hand pose yet: the set is skipped.
    feed.send_images(_images([wrist_view], _stamp()))
    assert ros.spin_until(lambda: node.rejected_count > 0, timeout_s=5.0)
    assert "camera 'wrist': no hand pose within" in node.last_error

    # The pose of the front camera 10 ms after the image, and a wrong one 200 ms before.
    position = front.camera.optical_in_base()[:3, 3]
    quat = yaml.safe_load(Path(SIM_CALIBRATION).read_text())['cameras'][0]['pose_in_parent'][
        'quat_xyzw']
    for offset_ns, shift in ((800_000_000, 0.3), (1_010_000_000, 0.0)):
        message = PoseStamped()
        message.header.stamp = _stamp(offset_ns)
        message.header.frame_id = SIM_WORKSPACE.frame_id
        message.pose.position.x = float(position[0]) + shift
        message.pose.position.y, message.pose.position.z = float(position[1]), float(position[2])
        (message.pose.orientation.x, message.pose.orientation.y, message.pose.orientation.z,
         message.pose.orientation.w) = quat
        poses.publish(message)
    ros.spin_for(0.1)
    feed.send_images(_images([wrist_view], _stamp(1_000_000_000)))
    assert ros.spin_until(lambda: len(height_log) > 0, timeout_s=5.0)
    expected = fuse_views([front], SIM_WORKSPACE, load_background_filter(),
                          load_robust_fusion())
    _assert_map_equals(color_log, height_log, expected, STAMP_NS + 1_000_000_000)


def test_the_sim_bridge_feeds_perception_in_one_executor(ros):
    bridge = ros.add_node(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter('task', value='pyramid'), Parameter('seed', value=3),
        Parameter('camera_rate_hz', value=4.0), Parameter('joint_state_rate_hz', value=50.0)]))
    # On a loaded machine the first capture can come before perception's camera_info
    # subscriptions match; that set waits for its camera_info, it is not refused.
    node = _perception(ros, camera_info_grace_s=30.0)
    color_log, height_log = _heightmap_logs(ros)
    shown = ros.call(Trigger, ros_interfaces.SIM_SHOW_GOAL_SERVICE, Trigger.Request())
    assert shown.success, shown.message
    built_ns = bridge.get_clock().now().nanoseconds

    def fresh_map():
        return len(height_log) > 0 and \
            Time.from_msg(height_log.latest.header.stamp).nanoseconds >= built_ns
    assert ros.spin_until(fresh_map, timeout_s=6.0)
    height, _ = image_to_array(height_log.latest)
    poses = bridge.world.block_poses()
    # Every block's cell is checked; how many of them lie on one top face depends on where
    # the settled blocks fall on the grid.
    assert check_block_tops(height, poses, node.workspace) >= len(poses) // 2
    assert node.rejected_count == 0


def test_a_camera_without_valid_depth_is_left_out_and_named(ros, views, capfd):
    node, feed, color_log, height_log = _fed_perception(ros, views, camera_info_grace_s=0.0,
                                                        self_check_on_start=False)
    _send_corrupted(feed, node, views, _all_nan_depth)
    assert ros.spin_until(lambda: len(color_log) and len(height_log), timeout_s=5.0)
    blind = [CameraView(views[0].camera, views[0].color,
                        np.full_like(views[0].depth_m, np.nan))] + list(views[1:])
    expected = fuse_views(blind, SIM_WORKSPACE, load_background_filter(),
                          load_robust_fusion())
    assert [report.camera for report in expected.skipped] == ['front']
    _assert_map_equals(color_log, height_log, expected, STAMP_NS)
    assert expected.observation.height_m.max() > 0.07  # the blocks are still there
    assert "camera 'front' left out of the map: no valid depth" in capfd.readouterr().err


def _calibration_with_left_moved(tmp_path, rotation_deg=0.0, lift_m=0.0):
    """A copy of the sim calibration whose left camera is tilted about its optical x axis
    (horizontal for these cameras) and lifted, as if the calibration were that far off."""
    from tvf_perception.camera import load_calibration, matrix_to_quat_xyzw
    from tvf_sim_bridge.sensor_model import rotation_from_vector
    data = yaml.safe_load(Path(SIM_CALIBRATION).read_text())
    left = {camera.name: camera for camera in load_calibration(SIM_CALIBRATION)}['left']
    pose = left.optical_in_parent.copy()
    pose[:3, :3] = pose[:3, :3] @ rotation_from_vector([np.radians(rotation_deg), 0.0, 0.0])
    pose[2, 3] += lift_m
    for entry in data['cameras']:
        if entry['camera_name'] == 'left':
            entry['pose_in_parent'] = {'position': pose[:3, 3].tolist(),
                                       'quat_xyzw': matrix_to_quat_xyzw(pose[:3, :3]).tolist()}
    path = tmp_path / 'cameras.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize('rotation_deg, lift_m', [(1.0, 0.0), (0.0, 0.01)])
def test_self_check_names_the_camera_and_refinement_relevels_it(ros, views, tmp_path,
                                                                rotation_deg, lift_m):
    calibration = _calibration_with_left_moved(tmp_path, rotation_deg, lift_m)
    node = _perception(ros, calibration=calibration, camera_info_grace_s=0.0)
    diagnostics = ros.subscribe(DiagnosticArray, ros_interfaces.DIAGNOSTICS_TOPIC)
    feed = CameraFeed(ros, [view.camera.name for view in views])
    feed.send_infos(node, _infos(views, _stamp()))
    feed.send_images(_images(views, _stamp()))
    # The start-up check runs on the first set; its statuses follow the node's own (OK once
    # that set's map is out).
    assert ros.spin_until(lambda: len(diagnostics) > 0
                          and len(diagnostics.latest.status) == 4
                          and diagnostics.latest.status[0].level == DiagnosticStatus.OK,
                          timeout_s=5.0)
    node_status, *checks = diagnostics.latest.status
    assert node_status.name == '/perception'
    assert [status.name for status in checks] == [
        f'/perception: camera {name} calibration' for name in ('front', 'left', 'right')]
    levels = {status.hardware_id: status.level for status in checks}
    assert levels == {'front': DiagnosticStatus.OK, 'left': DiagnosticStatus.WARN,
                      'right': DiagnosticStatus.OK}
    response = ros.call(Trigger, ros_interfaces.CALIBRATION_CHECK_SERVICE, Trigger.Request())
    assert not response.success and "camera 'left': calibration off" in response.message

    response = ros.call(Trigger, ros_interfaces.CALIBRATION_REFINE_SERVICE, Trigger.Request())
    assert response.success, response.message
    assert "refined ['left']" in response.message
    backups = list(tmp_path.glob('cameras.yaml.*.bak'))
    assert len(backups) == 1 and backups[0].read_text() != calibration.read_text()
    # The refined file is back within millimetres and hundredths of a degree of the truth.
    from tvf_perception.camera import load_calibration
    refined = {camera.name: camera for camera in load_calibration(calibration)}['left']
    truth = {camera.name: camera for camera in load_calibration(SIM_CALIBRATION)}['left']
    tilt = np.degrees(np.arccos(np.clip(
        refined.optical_in_parent[:3, 2] @ truth.optical_in_parent[:3, 2], -1, 1)))
    assert tilt < 0.05
    assert abs(refined.optical_in_parent[2, 3] - truth.optical_in_parent[2, 3]) < 0.002

    feed.send_infos(node, _infos(views, _stamp(1_000_000_000)))
    feed.send_images(_images(views, _stamp(1_000_000_000)))
    assert ros.spin_until(lambda: node.published_count >= 2, timeout_s=5.0)
    response = ros.call(Trigger, ros_interfaces.CALIBRATION_CHECK_SERVICE, Trigger.Request())
    assert response.success, response.message


def test_self_check_is_quiet_on_the_exact_calibration(ros, views):
    node = _perception(ros, camera_info_grace_s=0.0)
    feed = CameraFeed(ros, [view.camera.name for view in views])
    feed.send_infos(node, _infos(views, _stamp()))
    feed.send_images(_images(views, _stamp()))
    assert ros.spin_until(lambda: node.published_count >= 1, timeout_s=5.0)
    response = ros.call(Trigger, ros_interfaces.CALIBRATION_CHECK_SERVICE, Trigger.Request())
    assert response.success, response.message
    response = ros.call(Trigger, ros_interfaces.CALIBRATION_REFINE_SERVICE, Trigger.Request())
    assert response.success and 'nothing refined' in response.message


def _noisy(views, seed, arm=False):
    """The views with 3 mm of depth noise; with `arm`, a block of pixels 0.5 m closer."""
    rng = np.random.default_rng(seed)
    noisy = []
    for view in views:
        depth = (view.depth_m + rng.normal(0.0, 0.003, view.depth_m.shape)).astype(np.float32)
        if arm:
            depth[100:300, 150:450] -= 0.5
        noisy.append(CameraView(camera=view.camera, color=view.color, depth_m=depth))
    return noisy


def _expected_median_map(frames_of_views):
    """fuse_views of each camera's temporal filter result over these sets."""
    config = TemporalFilterConfig(**{**load_temporal_filter().__dict__,
                                     'frames': len(frames_of_views)})
    filtered = []
    for index, view in enumerate(frames_of_views[0]):
        temporal = TemporalDepthFilter(config)
        for views in frames_of_views:
            temporal.add(views[index].color, views[index].depth_m, view.camera.depth_range_m)
        color, depth = temporal.result()
        filtered.append(CameraView(camera=view.camera, color=color, depth_m=depth))
    return fuse_views(filtered, SIM_WORKSPACE, load_background_filter(), load_robust_fusion())


def _send_set(ros, node, feed, views, offset_ns):
    before = node.accepted_sets
    feed.send_images(_images(views, _stamp(offset_ns)))
    assert ros.spin_until(lambda: node.accepted_sets > before, timeout_s=30.0)


def test_temporal_frames_publish_the_median_of_a_full_window_with_its_oldest_stamp(ros, views):
    node = _perception(ros, temporal_frames=3)
    feed = CameraFeed(ros, [view.camera.name for view in views])
    color_log, height_log = _heightmap_logs(ros)
    feed.send_infos(node, _infos(views, _stamp()))
    sets = [_noisy(views, seed) for seed in range(6)]
    period = 100_000_000
    for index in range(2):
        _send_set(ros, node, feed, sets[index], index * period)
    ros.spin_for(0.2)
    assert node.published_count == 0 and len(height_log) == 0  # the window fills
    _send_set(ros, node, feed, sets[2], 2 * period)
    assert ros.spin_until(lambda: len(color_log) and len(height_log), timeout_s=30.0)
    first = _expected_median_map(sets[:3])
    _assert_map_equals(color_log, height_log, first, STAMP_NS)  # the window's oldest set
    single = fuse_views(sets[2], SIM_WORKSPACE, load_background_filter(),
                        load_robust_fusion())
    assert not np.array_equal(first.observation.height_m, single.observation.height_m)
    # The next map comes from the next three sets only (disjoint windows).
    for index in (3, 4):
        _send_set(ros, node, feed, sets[index], index * period)
    assert node.published_count == 1
    _send_set(ros, node, feed, sets[5], 5 * period)
    assert ros.spin_until(lambda: len(height_log) >= 2, timeout_s=30.0)
    _assert_map_equals(color_log, height_log, _expected_median_map(sets[3:]),
                       STAMP_NS + 3 * period)
    assert node.rejected_count == 0


def test_a_motion_restarts_the_window_so_the_next_map_is_of_the_scene_at_rest(ros, views):
    node = _perception(ros, temporal_frames=3)
    feed = CameraFeed(ros, [view.camera.name for view in views])
    color_log, height_log = _heightmap_logs(ros)
    feed.send_infos(node, _infos(views, _stamp()))
    period = 100_000_000
    for index in range(3):
        _send_set(ros, node, feed, _noisy(views, index), index * period)
    assert ros.spin_until(lambda: len(height_log) == 1, timeout_s=30.0)
    # The arm passes through the view for three sets, then the scene is at rest again.
    for index in range(3, 6):
        _send_set(ros, node, feed, _noisy(views, index, arm=index % 2 == 1), index * period)
        assert node.frames_in_window == 1  # every set differs from the one before
    ros.spin_for(0.2)
    assert node.published_count == 1  # nothing while the scene moves
    rest = [_noisy(views, index) for index in range(6, 8)]
    _send_set(ros, node, feed, rest[0], 6 * period)  # the scene moved back: a restart
    assert node.frames_in_window == 1
    _send_set(ros, node, feed, rest[1], 7 * period)
    assert node.published_count == 1
    last = _noisy(views, 8)
    _send_set(ros, node, feed, last, 8 * period)
    assert ros.spin_until(lambda: len(height_log) == 2, timeout_s=30.0)
    # Only frames of the scene at rest, stamped with the first of them.
    _assert_map_equals(color_log, height_log, _expected_median_map(rest + [last]),
                       STAMP_NS + 6 * period)
