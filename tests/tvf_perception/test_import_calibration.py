"""tvf-import-calibration: easy_handeye2 results and tf2_echo output into a calibration file.

Round trips with a known transform (the file perception then loads has the camera's optical
frame exactly there), both easy_handeye2 file forms, the REP 103 body-frame convention, and
bad inputs: each is one line on stderr, exit status 2, and the files are left untouched.
"""

import io
import math
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import yaml

from tvf_perception.camera import (load_calibration, matrix_to_quat_xyzw, pose_matrix,
                                   quat_xyzw_to_matrix)
from tvf_perception.config_files import package_config_path
from tvf_perception.import_calibration import main, OPTICAL_IN_BODY

SIM_CAMERAS = package_config_path('tvf_sim_bridge', 'sim_cameras.yaml')
# A known camera pose in front of an FR3: 2.2 rad about a skew axis, no special angle.
POSITION = [1.05, -0.12, 0.83]
_AXIS = np.array([0.3, -0.8, 0.52]) / np.linalg.norm([0.3, -0.8, 0.52])
QUAT = [float(v) for v in np.append(_AXIS * math.sin(1.1), math.cos(1.1))]


def cell_file(tmp_path: Path) -> Path:
    """A cell calibration: the simulated cameras, here in the FR3's base frame."""
    data = yaml.safe_load(SIM_CAMERAS.read_text())
    for entry in data['cameras']:
        entry['parent_frame'] = 'fr3_link0'
    path = tmp_path / 'cell.yaml'
    path.write_text('# the cell\n' + yaml.safe_dump(data, sort_keys=False))
    return path


def easy_handeye(tmp_path: Path, kind='eye_on_base', base='fr3_link0', effector='fr3_hand',
                 tracking='camera_color_optical_frame', position=POSITION, quat=QUAT,
                 old_format=False, name='cell.calib') -> Path:
    parameters = {'name': 'cell', 'robot_base_frame': base, 'robot_effector_frame': effector,
                  'tracking_base_frame': tracking, 'tracking_marker_frame': 'marker',
                  'freehand_robot_movement': True}
    if old_format:
        parameters['eye_on_hand'] = kind == 'eye_in_hand'
        data = {'parameters': parameters,
                'transformation': dict(zip(('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw'),
                                           list(position) + list(quat)))}
    else:
        parameters['calibration_type'] = kind
        data = {'parameters': parameters,
                'transform': {'translation': dict(zip('xyz', position)),
                              'rotation': dict(zip('xyzw', quat))}}
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def tf2_echo_text(position=POSITION, quat=QUAT, prints=3, digits=6, jazzy=True) -> str:
    """What `ros2 run tf2_ros tf2_echo` prints, once a second (`in Quaternion (xyzw)
    [...]`; older releases without `(xyzw)`)."""
    lines = []
    label = 'in Quaternion (xyzw) [' if jazzy else 'in Quaternion ['
    for i in range(prints):
        lines += [f'At time 1734270000.{i}',
                  '- Translation: [' + ', '.join(f'{v:.{digits}f}' for v in position) + ']',
                  f'- Rotation: {label}' + ', '.join(f'{v:.{digits}f}' for v in quat) + ']',
                  '- Rotation: in RPY (radian) [0.100, -0.200, 0.300]',
                  '- Rotation: in RPY (degree) [5.730, -11.459, 17.189]',
                  '- Matrix:', '  1.000  0.000  0.000  1.050', '  0.000  0.000  0.000  1.000']
    return '\n'.join(lines) + '\n'


def camera(path: Path, name: str):
    return next(c for c in load_calibration(path) if c.name == name)


def run(args, capsys):
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize('old_format', [False, True])
def test_an_eye_on_base_result_lands_in_the_chosen_camera(tmp_path, capsys, old_format):
    cell = cell_file(tmp_path)
    before = load_calibration(cell)
    code, out, err = run([cell, '--camera', 'left', '--robot', 'fr3', '--easy-handeye',
                          easy_handeye(tmp_path, old_format=old_format)], capsys)
    assert (code, err) == (0, ''), err
    assert "camera 'left'" in out and 'fr3_link0' in out and 'cell.yaml.bak' in out
    after = {c.name: c for c in load_calibration(cell)}
    np.testing.assert_allclose(after['left'].optical_in_parent, pose_matrix(POSITION, QUAT),
                               atol=1e-8)
    assert after['left'].parent_frame == 'fr3_link0'
    for old in before:  # intrinsics and every other camera as they were
        assert after[old.name].intrinsics == old.intrinsics
        if old.name != 'left':
            np.testing.assert_array_equal(after[old.name].optical_in_parent,
                                          old.optical_in_parent)
    # The previous file, comments and all, is the backup.
    assert (tmp_path / 'cell.yaml.bak').read_text().startswith('# the cell\n')
    assert not list(tmp_path.glob('.*.tmp'))


def test_an_eye_in_hand_result_hangs_the_camera_from_the_hand(tmp_path, capsys):
    cell = cell_file(tmp_path)
    result = easy_handeye(tmp_path, kind='eye_in_hand', effector='fer_hand', base='fer_link0',
                          position=[0.05, 0.0, 0.04])
    with_fer = yaml.safe_load(cell.read_text())
    for entry in with_fer['cameras']:
        entry['parent_frame'] = 'fer_link0'
    cell.write_text(yaml.safe_dump(with_fer))
    code, _, err = run([cell, '--camera', 'front', '--robot', 'panda', '--easy-handeye',
                        result], capsys)
    assert code == 0, err
    front = camera(cell, 'front')
    assert front.parent_frame == 'fer_hand'
    np.testing.assert_allclose(front.optical_in_parent, pose_matrix([0.05, 0.0, 0.04], QUAT),
                               atol=1e-8)


def test_a_pasted_tf2_echo_on_stdin_gives_the_same_pose(tmp_path, capsys, monkeypatch):
    cell = cell_file(tmp_path)
    monkeypatch.setattr(sys, 'stdin', io.StringIO(tf2_echo_text()))
    code, _, err = run([cell, '--camera', 'right', '--tf2-echo', '-', '--frames', 'fr3_link0',
                        'camera_color_optical_frame'], capsys)
    assert code == 0, err
    right = camera(cell, 'right')
    assert right.parent_frame == 'fr3_link0'
    np.testing.assert_allclose(right.optical_in_parent, pose_matrix(POSITION, QUAT), atol=2e-6)


@pytest.mark.parametrize('jazzy', [True, False])
def test_tf2_echo_three_decimals_are_normalised(tmp_path, capsys, jazzy):
    cell, echo = cell_file(tmp_path), tmp_path / 'echo.txt'
    echo.write_text(tf2_echo_text(prints=1, digits=3, jazzy=jazzy))
    code, _, err = run([cell, '--camera', 'right', '--tf2-echo', echo, '--frames',
                        'fr3_link0', 'camera_color_optical_frame'], capsys)
    assert code == 0, err
    pose = camera(cell, 'right').optical_in_parent
    np.testing.assert_allclose(pose[:3, 3], POSITION, atol=5e-4)
    np.testing.assert_allclose(pose[:3, :3], quat_xyzw_to_matrix(QUAT), atol=2e-3)


def test_a_body_frame_is_turned_into_the_optical_frame(tmp_path, capsys):
    """camera_color_frame (REP 103: x forward, z up) at the optical frame's origin: the file
    gets the optical frame (z forward), whose z axis is the body frame's x axis."""
    cell = cell_file(tmp_path)
    result = easy_handeye(tmp_path, tracking='camera_color_frame')
    code, _, err = run([cell, '--camera', 'front', '--easy-handeye', result], capsys)
    assert code == 2 and 'not an optical frame' in err and '--camera-frame body' in err
    code, _, err = run([cell, '--camera', 'front', '--easy-handeye', result,
                        '--camera-frame', 'body'], capsys)
    assert code == 0, err
    pose = camera(cell, 'front').optical_in_parent
    body = quat_xyzw_to_matrix(QUAT)
    np.testing.assert_allclose(pose[:3, 3], POSITION, atol=1e-8)
    np.testing.assert_allclose(pose[:3, 2], body[:, 0], atol=1e-8)   # optical z = body x
    np.testing.assert_allclose(pose[:3, 0], -body[:, 1], atol=1e-8)  # optical x = -body y
    np.testing.assert_allclose(pose[:3, 1], -body[:, 2], atol=1e-8)  # optical y = -body z
    # realsense2_camera's link-to-optical rotation, rpy (-pi/2, 0, -pi/2).
    np.testing.assert_allclose(matrix_to_quat_xyzw(OPTICAL_IN_BODY), [-0.5, 0.5, -0.5, 0.5])


BAD_CASES = {
    'other robot base': (['--robot', 'panda'], {},
                         "given in 'fr3_link0', but robot 'panda' needs 'fer_link0'"),
    'pybullet base name': ([], {'base': 'panda_link0'}, "given in 'panda_link0'"),
    'flange, not hand': ([], {'kind': 'eye_in_hand', 'effector': 'fr3_link8'},
                         "given in 'fr3_link8', but robot 'fr3' needs 'fr3_hand'"),
    'camera link': ([], {'tracking': 'camera_link'}, "'camera_link' is not an optical frame"),
    'unknown camera': (['--camera', 'wrist'], {}, "no single camera 'wrist'"),
    'non-unit quaternion': ([], {'quat': [0.0, 0.0, 0.5, 0.5]}, 'not a unit quaternion'),
    'nan translation': ([], {'position': [float('nan'), 0.0, 0.5]}, 'finite numbers'),
    'text translation': ([], {'position': ['a', 0.0, 0.5]}, 'must be 3 numbers'),
    'bad type': ([], {'kind': 'eye_to_hand'}, 'calibration_type must be eye_on_base'),
    'frames with a calib file': (['--frames', 'a', 'b'], {}, '--frames is for --tf2-echo'),
}


@pytest.mark.parametrize('case', sorted(BAD_CASES))
def test_bad_easy_handeye_inputs_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, case):
    cell = cell_file(tmp_path)
    before = cell.read_bytes()
    extra, changes, message = BAD_CASES[case]
    args = [cell, '--camera', 'left', '--easy-handeye', easy_handeye(tmp_path, **changes)]
    if '--camera' in extra:
        args = [cell, '--easy-handeye', easy_handeye(tmp_path, **changes)]
    code, out, err = run(args + extra, capsys)
    assert code == 2 and out == ''
    assert err.startswith('tvf-import-calibration: error: ') and err.count('\n') == 1, err
    assert message in err, err
    assert cell.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['cell.calib', 'cell.yaml']


@pytest.mark.parametrize('text, frames, message', [
    ('', ['fr3_link0', 'cam_optical_frame'], 'no tf2_echo output'),
    ('Failure at 1734270000.0\nException thrown:"fr3_link0" passed to lookupTransform '
     'argument target_frame does not exist.\n', ['fr3_link0', 'cam_optical_frame'],
     'no tf2_echo output'),
    (tf2_echo_text(prints=1) + tf2_echo_text([1.0, -0.12, 0.83], prints=1),
     ['fr3_link0', 'cam_optical_frame'], 'the transform changed while tf2_echo ran'),
    (tf2_echo_text(prints=2).replace('- Rotation: in Quaternion (xyzw)', '- Rot', 1),
     ['fr3_link0', 'cam_optical_frame'], '2 translations but 1 quaternions'),
    (tf2_echo_text(), ['world', 'cam_optical_frame'],
     "given in 'world', but robot 'fr3' needs 'fr3_link0' or 'fr3_hand'"),
    (tf2_echo_text(), None, '--tf2-echo needs --frames PARENT CHILD'),
    (tf2_echo_text(quat=[0.1, 0.2, 0.3, 0.4]), ['fr3_link0', 'cam_optical_frame'],
     'not a unit quaternion'),
])
def test_bad_tf2_echo_inputs_are_refused(tmp_path, capsys, text, frames, message):
    cell, echo = cell_file(tmp_path), tmp_path / 'echo.txt'
    before = cell.read_bytes()
    echo.write_text(text)
    args = [cell, '--camera', 'left', '--tf2-echo', echo]
    code, _, err = run(args + (['--frames', *frames] if frames else []), capsys)
    assert code == 2 and err.count('\n') == 1 and message in err, err
    assert cell.read_bytes() == before and not (tmp_path / 'cell.yaml.bak').exists()


def test_missing_and_broken_files_are_named(tmp_path, capsys):
    cell = cell_file(tmp_path)
    result = easy_handeye(tmp_path)
    for args, message in (
            ([tmp_path / 'none.yaml', '--camera', 'left', '--easy-handeye', result],
             'none.yaml: cannot read the calibration file'),
            ([cell, '--camera', 'left', '--easy-handeye', tmp_path / 'none.calib'],
             'none.calib: cannot read the easy_handeye2 file'),
            ([cell, '--camera', 'left', '--tf2-echo', tmp_path / 'none.txt', '--frames', 'a',
              'b_optical_frame'], 'none.txt: cannot read')):
        code, _, err = run(args, capsys)
        assert code == 2 and message in err and err.count('\n') == 1, err
    (tmp_path / 'bad.calib').write_text('parameters: [1, 2\n')
    code, _, err = run([cell, '--camera', 'left', '--easy-handeye', tmp_path / 'bad.calib'],
                       capsys)
    assert code == 2 and 'bad.calib: cannot read the easy_handeye2 file' in err
    (tmp_path / 'cameras.yaml').write_text('cameras: 3\n')
    code, _, err = run([tmp_path / 'cameras.yaml', '--camera', 'left', '--easy-handeye',
                        result], capsys)
    assert code == 2 and 'not a camera calibration file' in err


def test_usage_errors_are_one_line_with_exit_2(tmp_path):
    """As installed: the console script's own argument errors are one line too."""
    result = subprocess.run(
        [sys.executable, '-m', 'tvf_perception.import_calibration', str(tmp_path / 'c.yaml'),
         '--camera', 'left'], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and result.stdout == ''
    assert result.stderr.count('\n') == 1 and 'one of the arguments --easy-handeye' in \
        result.stderr, result.stderr
    assert not (tmp_path / 'c.yaml').exists()
