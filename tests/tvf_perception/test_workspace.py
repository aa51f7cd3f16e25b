"""Tests of tvf_perception.workspace (grid and pixel mapping) and tvf_perception.camera."""

from dataclasses import replace

import numpy as np
import pytest
import yaml

from tvf_perception.camera import (CameraIntrinsics, check_parent_frames, load_calibration,
                                   parse_camera, pose_matrix, quat_xyzw_to_matrix)
from tvf_perception.config_files import package_config_path
from tvf_perception.workspace import (load_robot_frames, load_workspace, PickPlace, Pose2D,
                                      ROBOTS, Workspace, wrap_angle)


@pytest.fixture(scope='module')
def workspace():
    return load_workspace()


def make_workspace(**changes):
    fields = dict(frame_id='base', x_min=0.25, x_max=0.75, y_min=-0.25, y_max=0.25,
                  z_min=0.0, z_max=0.28, pixel_size_m=0.003125)
    fields.update(changes)
    return Workspace(**fields)


# --- workspace: the configured one -------------------------------------------------------

def test_default_config_is_the_reference_table(workspace):
    assert (workspace.x_min, workspace.x_max) == (0.25, 0.75)
    assert (workspace.y_min, workspace.y_max) == (-0.25, 0.25)
    assert (workspace.z_min, workspace.z_max) == (0.0, 0.28)
    assert workspace.frame_id == 'fr3_link0'  # the default robot's base frame
    assert workspace.shape == (round(0.5 / workspace.pixel_size_m),) * 2
    assert workspace.center == (0.5, 0.0)


# --- workspace: pixel <-> world ----------------------------------------------------------

def test_every_pixel_centre_maps_back_to_its_pixel(workspace):
    rows, cols = np.mgrid[0:workspace.rows, 0:workspace.cols]
    x, y = workspace.pixel_to_world(rows, cols)
    assert workspace.contains(x, y).all()
    back_row, back_col = workspace.world_to_pixel(x, y)
    assert back_row.dtype == np.int64 and back_col.dtype == np.int64
    np.testing.assert_array_equal(back_row, rows)
    np.testing.assert_array_equal(back_col, cols)


def test_world_points_round_trip_within_half_a_pixel(workspace):
    rng = np.random.default_rng(0)
    x = rng.uniform(workspace.x_min, workspace.x_max, 1000)
    y = rng.uniform(workspace.y_min, workspace.y_max, 1000)
    row, col = workspace.world_to_pixel(x, y)
    assert workspace.pixel_in_grid(row, col).all()
    centre_x, centre_y = workspace.pixel_to_world(row, col)
    half = workspace.pixel_size_m / 2 + 1e-12
    assert np.abs(centre_x - x).max() <= half and np.abs(centre_y - y).max() <= half


def test_pixel_orientation_and_corners(workspace):
    size = workspace.pixel_size_m
    # Row 0 is x_max, column 0 is y_max: the robot sits at the bottom of the image.
    assert workspace.world_to_pixel(workspace.x_max - 1e-9, workspace.y_max - 1e-9) == (0, 0)
    assert workspace.world_to_pixel(workspace.x_min + 1e-9, workspace.y_min + 1e-9) == (
        workspace.rows - 1, workspace.cols - 1)
    row, col = workspace.world_to_pixel(0.5, 0.0)
    assert workspace.world_to_pixel(0.5 + 2 * size, 0.0) == (row - 2, col)
    assert workspace.world_to_pixel(0.5, 0.0 + 3 * size) == (row, col - 3)
    assert workspace.pixel_to_world(0, 0) == pytest.approx(
        (workspace.x_max - size / 2, workspace.y_max - size / 2))
    # Fractional pixels: the corner of pixel (0, 0) is the workspace corner.
    assert workspace.pixel_to_world(-0.5, -0.5) == pytest.approx(
        (workspace.x_max, workspace.y_max))


def test_scalar_and_array_return_types(workspace):
    row, col = workspace.world_to_pixel(0.5, 0.0)
    assert type(row) is int and type(col) is int
    x, y = workspace.pixel_to_world(3, 4)
    assert type(x) is float and type(y) is float
    assert isinstance(workspace.pixel_in_grid(3, 4), bool)
    assert isinstance(workspace.contains(0.5, 0.0), bool)
    assert workspace.pose_to_pixel(Pose2D(0.5, 0.0, 1.0)) == (row, col)


def test_points_outside_map_outside_the_grid(workspace):
    size = workspace.pixel_size_m
    outside = [(workspace.x_max + size / 10, 0.0), (workspace.x_min - size / 10, 0.0),
               (0.5, workspace.y_max + size / 10), (0.5, workspace.y_min - size / 10)]
    for x, y in outside:
        assert not workspace.contains(x, y)
        assert not workspace.pixel_in_grid(*workspace.world_to_pixel(x, y))
    row = np.array([-1, 0, workspace.rows - 1, workspace.rows, 0])
    col = np.array([0, -1, workspace.cols - 1, 0, workspace.cols])
    np.testing.assert_array_equal(workspace.pixel_in_grid(row, col),
                                  [False, False, True, False, False])


def test_contains_with_margin_and_height(workspace):
    assert workspace.contains(workspace.x_min + 0.02, 0.0)
    assert not workspace.contains(workspace.x_min + 0.02, 0.0, margin_m=0.03)
    assert workspace.contains(workspace.x_min + 0.04, workspace.y_max - 0.04, margin_m=0.03)
    assert workspace.contains_point(0.5, 0.0, 0.1)
    assert not workspace.contains_point(0.5, 0.0, workspace.z_max + 0.01)
    assert not workspace.contains_point(0.5, 0.0, workspace.z_min - 0.01)
    np.testing.assert_array_equal(workspace.contains(np.array([0.5, 0.9]), np.array([0.0, 0.0])),
                                  [True, False])


# --- workspace: scaled grids and bad configs ---------------------------------------------

def test_scaled_keeps_bounds_and_coarsens_the_grid():
    fine = make_workspace()
    coarse = fine.scaled(2)
    assert fine.shape == (160, 160) and coarse.shape == (80, 80)
    assert (coarse.x_min, coarse.x_max, coarse.y_min, coarse.y_max) == (
        fine.x_min, fine.x_max, fine.y_min, fine.y_max)
    assert coarse.pixel_size_m == pytest.approx(2 * fine.pixel_size_m)
    assert fine.scaled(1) == fine
    # A coarse pixel covers exactly 2 x 2 fine pixels.
    rows, cols = np.mgrid[0:160, 0:160]
    x, y = fine.pixel_to_world(rows, cols)
    coarse_row, coarse_col = coarse.world_to_pixel(x, y)
    np.testing.assert_array_equal(coarse_row, rows // 2)
    np.testing.assert_array_equal(coarse_col, cols // 2)


@pytest.mark.parametrize('factor', [0, -2, 1.5, 3])
def test_bad_scale_factors_are_rejected(factor):
    with pytest.raises(ValueError):
        make_workspace().scaled(factor)  # 3 does not divide 160 pixels


@pytest.mark.parametrize('changes', [
    {'x_min': 0.75}, {'y_max': -0.3}, {'z_max': 0.0}, {'pixel_size_m': 0.0},
    {'pixel_size_m': -0.003}, {'pixel_size_m': 0.003},
])
def test_bad_workspaces_are_rejected(changes):
    with pytest.raises(ValueError):
        make_workspace(**changes)


def write_yaml(tmp_path, data, name='workspace.yaml'):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


FRAMES = {'fr3': {'base_frame': 'base', 'hand_frame': 'hand'},
          'panda': {'base_frame': 'fer_base', 'hand_frame': 'fer_hand'}}
GOOD_WORKSPACE = {'robot_frames': FRAMES, 'x_range_m': [0.25, 0.75], 'y_range_m': [-0.25, 0.25],
                  'z_range_m': [0.0, 0.28], 'pixel_size_m': 0.003125}


def test_load_workspace_from_a_file(tmp_path):
    assert load_workspace(write_yaml(tmp_path, GOOD_WORKSPACE)) == make_workspace()
    assert load_workspace(write_yaml(tmp_path, GOOD_WORKSPACE), robot='panda') == \
        make_workspace(frame_id='fer_base')


# franka_description's link names on ROS 2 Jazzy: <robot_type>_link0 and <robot_type>_hand,
# robot_type fr3 for the FR3 and fer for the Panda.
@pytest.mark.parametrize('robot, base, hand', [('fr3', 'fr3_link0', 'fr3_hand'),
                                               ('panda', 'fer_link0', 'fer_hand')])
def test_the_base_frame_follows_the_robot(robot, base, hand):
    assert load_workspace(robot=robot).frame_id == base
    frames = load_robot_frames(robot)
    assert (frames.base_frame, frames.hand_frame) == (base, hand)


def test_every_robot_has_frames_and_an_unknown_robot_is_refused():
    assert {load_workspace(robot=robot).frame_id for robot in ROBOTS} == \
        {'fr3_link0', 'fer_link0'}
    with pytest.raises(ValueError, match=r"unknown robot 'ur5'.*\['fr3', 'panda'\]"):
        load_workspace(robot='ur5')


@pytest.mark.parametrize('frames', [
    {'fr3': FRAMES['fr3']},  # no panda entry
    dict(FRAMES, panda={'base_frame': 'fer_base'}),
    dict(FRAMES, panda={'base_frame': 'x', 'hand_frame': 'x'}),
    dict(FRAMES, panda={'base_frame': '', 'hand_frame': 'h'}),
    dict(FRAMES, panda={'base_frame': 'b ', 'hand_frame': 'h'}),
    'fer_link0',
])
def test_load_workspace_rejects_bad_robot_frames(tmp_path, frames):
    path = write_yaml(tmp_path, dict(GOOD_WORKSPACE, robot_frames=frames))
    with pytest.raises(ValueError, match='workspace.yaml.*robot_frames'):
        load_workspace(path, robot='panda')


@pytest.mark.parametrize('data', [
    {key: value for key, value in GOOD_WORKSPACE.items() if key != 'pixel_size_m'},
    dict(GOOD_WORKSPACE, extra=1),
    dict({k: v for k, v in GOOD_WORKSPACE.items() if k != 'robot_frames'}, frame_id='base'),
    dict(GOOD_WORKSPACE, x_range_m=[0.25]),
    dict(GOOD_WORKSPACE, x_range_m=['a', 'b']),
    dict(GOOD_WORKSPACE, z_range_m=[0.3, 0.0]),
    'x_range_m: [0.25, 0.75\n',
    '- a list\n',
])
def test_load_workspace_rejects_bad_files(tmp_path, data):
    path = write_yaml(tmp_path, data)
    with pytest.raises(ValueError, match='workspace.yaml'):
        load_workspace(path)


def test_load_workspace_missing_file_names_it(tmp_path):
    with pytest.raises(ValueError, match='nowhere.yaml'):
        load_workspace(tmp_path / 'nowhere.yaml')


# --- SE(2) helpers -----------------------------------------------------------------------

def test_wrap_angle_range():
    angles = np.linspace(-10, 10, 101)
    wrapped = wrap_angle(angles)
    assert np.all(wrapped >= -np.pi) and np.all(wrapped < np.pi)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angles), atol=1e-12)
    assert wrap_angle(np.pi) == pytest.approx(-np.pi)
    assert isinstance(wrap_angle(0.5), float)


def test_pose2d_array_round_trip():
    pose = Pose2D(0.4, -0.1, 1.2)
    assert Pose2D.from_array(pose.as_array()) == pose
    action = PickPlace(pick=Pose2D(0.4, 0.0), place=pose)
    assert action.pick.yaw == 0.0
    with pytest.raises(ValueError):
        Pose2D.from_array([0.1, 0.2])


# --- cameras ------------------------------------------------------------------------------

def test_quaternion_to_matrix_is_a_rotation():
    rng = np.random.default_rng(2)
    for quat in rng.normal(size=(20, 4)):
        rotation = quat_xyzw_to_matrix(quat)  # normalises the quaternion
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0)
    half = np.sqrt(0.5)
    np.testing.assert_allclose(quat_xyzw_to_matrix([0, 0, half, half]),
                               [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(quat_xyzw_to_matrix([1, 0, 0, 0]), np.diag([1, -1, -1]),
                               atol=1e-12)


def test_pose_matrix_maps_points():
    half = np.sqrt(0.5)
    transform = pose_matrix([1.0, 2.0, 3.0], [0, 0, half, half])
    np.testing.assert_allclose(transform @ [1.0, 0.0, 0.0, 1.0], [1.0, 3.0, 3.0, 1.0],
                               atol=1e-12)
    np.testing.assert_array_equal(transform[3], [0, 0, 0, 1])


@pytest.fixture(scope='module')
def sim_cameras():
    return load_calibration(package_config_path('tvf_sim_bridge', 'sim_cameras.yaml'))


def test_sim_calibration_matches_the_reference(sim_cameras, workspace):
    assert [camera.name for camera in sim_cameras] == ['front', 'left', 'right']
    positions = {'front': (1.0, 0.0, 0.75), 'left': (0.0, 0.5, 0.75),
                 'right': (0.0, -0.5, 0.75)}
    for camera in sim_cameras:
        k = camera.intrinsics
        assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (640, 480, 450, 450, 320, 240)
        assert camera.depth_range_m == (0.01, 10.0)
        # Fixed in the simulated arm's (the Panda's) base frame.
        assert camera.parent_frame == load_workspace(robot='panda').frame_id == 'fer_link0'
        pose = camera.optical_in_base()
        np.testing.assert_allclose(pose[:3, 3], positions[camera.name])
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
        assert pose[2, 2] < -0.7  # the optical axis points down at the table
        # The workspace centre is in view, on the vertical midline of the image.
        centre = np.linalg.inv(pose) @ [*workspace.center, 0.0, 1.0]
        u = k.fx * centre[0] / centre[2] + k.cx
        v = k.fy * centre[1] / centre[2] + k.cy
        assert centre[2] > 0 and abs(u - k.cx) < 1.0 and abs(v - k.cy) < 100


def test_intrinsics_matrix_and_bad_values():
    k = CameraIntrinsics(640, 480, 450.0, 451.0, 320.0, 240.0)
    np.testing.assert_array_equal(k.matrix, [[450, 0, 320], [0, 451, 240], [0, 0, 1]])
    for bad in [(0, 480, 450, 450, 320, 240), (640, -1, 450, 450, 320, 240),
                (640, 480, 0, 450, 320, 240), (640, 480, 450, -2, 320, 240)]:
        with pytest.raises(ValueError):
            CameraIntrinsics(*bad)


def test_with_parent_pose_resolves_a_wrist_camera(sim_cameras):
    camera = replace(sim_cameras[0], parent_frame='panda_hand')
    hand_in_base = pose_matrix([0.1, 0.2, 0.3], [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(camera.optical_in_base(hand_in_base),
                               hand_in_base @ camera.optical_in_parent)
    resolved = camera.with_parent_pose(hand_in_base, 'panda_link0')
    assert resolved.parent_frame == 'panda_link0'
    np.testing.assert_allclose(resolved.optical_in_base(),
                               hand_in_base @ camera.optical_in_parent)
    assert camera.parent_frame == 'panda_hand'  # frozen: the original is unchanged


@pytest.mark.parametrize('robot', ROBOTS)
def test_cameras_hang_from_the_robots_base_or_hand_frame(sim_cameras, robot):
    frames = load_robot_frames(robot)
    fixed = replace(sim_cameras[0], parent_frame=frames.base_frame)
    wrist = replace(sim_cameras[1], parent_frame=frames.hand_frame)
    check_parent_frames([fixed, wrist], frames, 'cell.yaml', robot)
    other = 'fer_link0' if robot == 'fr3' else 'fr3_link0'
    for parent in (other, 'panda_link0', 'panda_hand', f'{frames.base_frame[:-1]}8'):
        with pytest.raises(ValueError, match=f"cell.yaml: camera 'left' has parent_frame "
                                             f"'{parent}'.*robot '{robot}'"):
            check_parent_frames([fixed, replace(wrist, parent_frame=parent)], frames,
                                'cell.yaml', robot)


def good_camera_entry(**changes):
    entry = {
        'camera_name': 'wrist',
        'image_width': 640, 'image_height': 480,
        'camera_matrix': {'rows': 3, 'cols': 3,
                          'data': [600.0, 0, 320.0, 0, 600.0, 240.0, 0, 0, 1]},
        'distortion_model': 'plumb_bob',
        'distortion_coefficients': {'rows': 1, 'cols': 5, 'data': [0, 0, 0, 0, 0]},
        'depth_range_m': [0.1, 2.0],
        'parent_frame': 'panda_hand',
        'pose_in_parent': {'position': [0.05, 0.0, 0.04], 'quat_xyzw': [0, 0, 0, 1]},
    }
    entry.update(changes)
    return entry


def test_parse_camera_reads_a_wrist_camera():
    camera = parse_camera(good_camera_entry(), 'test')
    assert camera.name == 'wrist' and camera.frame_id == 'wrist_optical_frame'
    assert camera.intrinsics == CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0)
    assert camera.depth_range_m == (0.1, 2.0)
    np.testing.assert_allclose(camera.optical_in_parent[:3, 3], [0.05, 0.0, 0.04])


@pytest.mark.parametrize('changes', [
    {'distortion_coefficients': {'rows': 1, 'cols': 5, 'data': [0.1, 0, 0, 0, 0]}},
    {'camera_matrix': {'rows': 3, 'cols': 3, 'data': [600.0, 0, 320.0]}},
    {'camera_matrix': [600.0, 0, 320.0, 0, 600.0, 240.0, 0, 0, 1]},
    {'pose_in_parent': {'position': [0.0, 0.0], 'quat_xyzw': [0, 0, 0, 1]}},
    {'pose_in_parent': {'position': [0.0, 0.0, 0.0], 'quat_xyzw': [0, 0, 0, 2]}},
    {'pose_in_parent': {'position': [0.0, 0.0, 0.0]}},
    {'depth_range_m': [2.0, 0.1]},
    {'depth_range_m': [-0.1, 2.0]},
    {'image_width': 0},
    {'unknown_field': 1},
])
def test_parse_camera_rejects_bad_entries(changes):
    with pytest.raises(ValueError):
        parse_camera(good_camera_entry(**changes), 'test')


def test_parse_camera_rejects_missing_fields():
    for required in ('camera_name', 'image_width', 'camera_matrix', 'parent_frame',
                     'pose_in_parent'):
        entry = good_camera_entry()
        del entry[required]
        with pytest.raises(ValueError, match=required):
            parse_camera(entry, 'test')
    with pytest.raises(ValueError):
        parse_camera(['not', 'a', 'mapping'], 'test')


@pytest.mark.parametrize('data', [
    {'cameras': []},
    {'cameras': 'front'},
    {'other': 1},
    {'cameras': [good_camera_entry(), good_camera_entry()]},  # duplicate names
    'cameras: [\n',
])
def test_load_calibration_rejects_bad_files(tmp_path, data):
    path = write_yaml(tmp_path, data, name='calibration.yaml')
    with pytest.raises(ValueError, match='calibration.yaml'):
        load_calibration(path)


def test_load_calibration_reads_a_file(tmp_path):
    path = write_yaml(tmp_path, {'cameras': [good_camera_entry(),
                                             good_camera_entry(camera_name='other')]},
                      name='calibration.yaml')
    assert [camera.name for camera in load_calibration(path)] == ['wrist', 'other']
