"""tvf-import-calibration: put a hand-eye calibration into this cell's camera calibration file.

    tvf-import-calibration cell_cameras.yaml --camera camera --robot fr3 \
        --easy-handeye ~/.ros2/easy_handeye2/calibrations/cell.calib
    ros2 run tf2_ros tf2_echo fr3_link0 camera_color_optical_frame > echo.txt   # Ctrl-C
    tvf-import-calibration cell_cameras.yaml --camera camera --robot fr3 \
        --tf2-echo echo.txt --frames fr3_link0 camera_color_optical_frame

Inputs (either):
- an easy_handeye2 result file (`<name>.calib`, YAML): `parameters` (calibration_type
  eye_on_base | eye_in_hand, robot_base_frame, robot_effector_frame, tracking_base_frame,
  ...) and `transform` (translation x, y, z; rotation x, y, z, w), the pose of
  tracking_base_frame (the camera) in robot_base_frame (eye on base) or in
  robot_effector_frame (eye in hand). Older easy_handeye2 versions wrote `eye_on_hand: bool`
  and a flat `transformation: {x, y, z, qx, qy, qz, qw}`; both forms are read.
- the text `ros2 run tf2_ros tf2_echo PARENT CHILD` prints (`- Translation: [x, y, z]`,
  `- Rotation: in Quaternion (xyzw) [x, y, z, w]`, older releases without `(xyzw)`, once
  per second; the RPY and matrix lines are not read), pasted into a file or given
  on standard input (`-`), with `--frames PARENT CHILD` as given to tf2_echo: it is the pose
  of CHILD in PARENT. Every printed transform must agree (the TF did not change meanwhile).

Frames. The parent must be the chosen arm's base frame (a camera fixed to the cell, eye on
base) or its hand frame (a wrist camera, eye in hand), as tvf_perception.workspace names
them (fr3_link0 / fr3_hand, fer_link0 / fer_hand). The calibration file holds the pose of
the camera's optical frame (z forward, x right, y down). The child frame is taken as that
optical frame when its name ends in `optical_frame`; `--camera-frame body` declares it a
REP 103 camera body frame (x forward, y left, z up) with the optical frame's origin (such as
realsense2_camera's camera_color_frame), which is turned into the optical frame here. Any
other child frame is refused: realsense2_camera's camera_link, for one, is not at the colour
optical frame's origin; echo the transform to camera_color_optical_frame instead.

Only the camera's `parent_frame` and `pose_in_parent` change; its intrinsics and the other
cameras stay as they are (comments are not kept: the previous file is). The file is written
atomically after the previous version is copied to `<file>.bak`. Every bad input is one
line on stderr and exit status 2, and then nothing is written.
"""

import argparse
import math
from pathlib import Path
import re
import sys
from typing import Optional, Sequence, Tuple

import numpy as np
import yaml

from tvf_perception.atomic_io import atomic_write_bytes, check_output_file
from tvf_perception.camera import (check_parent_frames, matrix_to_quat_xyzw, parse_camera,
                                   quat_xyzw_to_matrix)
from tvf_perception.command_line import refuse, REFUSED
from tvf_perception.workspace import DEFAULT_ROBOT, load_robot_frames, RobotFrames, ROBOTS

BACKUP_SUFFIX = '.bak'
# A quaternion read from a file must be this close to unit length; tf2_echo prints three
# decimals by default, so its quaternions are held to a looser bound and then normalised.
UNIT_TOLERANCE = 1e-3
ECHO_UNIT_TOLERANCE = 1e-2
# Transforms that tf2_echo printed more than once must agree to within its print precision.
ECHO_AGREEMENT_M = 2e-3
ECHO_AGREEMENT_RAD = math.radians(0.5)
# The optical frame (z forward, x right, y down) in a REP 103 camera body frame (x forward,
# y left, z up) at the same origin: optical x = -body y, y = -body z, z = body x.
OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
OPTICAL_SUFFIX = 'optical_frame'

_NUMBER = r'[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)'
_VECTOR = rf'\[\s*({_NUMBER})\s*,\s*({_NUMBER})\s*,\s*({_NUMBER})\s*(?:,\s*({_NUMBER})\s*)?\]'
_TRANSLATION = re.compile(rf'Translation:\s*{_VECTOR}', re.IGNORECASE)
# Current tf2_echo writes 'in Quaternion (xyzw) [...]', older ones 'in Quaternion [...]'.
_QUATERNION = re.compile(rf'Rotation:\s*in Quaternion\s*(?:\(xyzw\)\s*)?{_VECTOR}',
                         re.IGNORECASE)


class Transform:
    """The pose of `child` in `parent`: a position (m) and a unit quaternion (x, y, z, w)."""

    def __init__(self, parent: str, child: str, position, quat_xyzw, what: str,
                 unit_tolerance: float = UNIT_TOLERANCE):
        self.parent, self.child = parent, child
        self.position = _finite(position, 3, f'{what} translation')
        quat = _finite(quat_xyzw, 4, f'{what} rotation')
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > unit_tolerance:
            raise ValueError(f'{what} rotation {quat.tolist()} is not a unit quaternion '
                             f'(norm {norm:.4f})')
        self.quat_xyzw = quat / norm


def _finite(values, count: int, what: str) -> np.ndarray:
    try:
        array = np.array([float(v) for v in values], dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{what} must be {count} numbers, got {values!r} ({error})') from None
    if array.shape != (count,) or not np.all(np.isfinite(array)):
        raise ValueError(f'{what} must be {count} finite numbers, got {values!r}')
    return array


def _text(value, what: str) -> str:
    if not isinstance(value, str) or not value.strip() or value.strip() != value:
        raise ValueError(f'{what} must be a frame name, got {value!r}')
    return value


def read_easy_handeye(path: Path) -> Tuple[Transform, str]:
    """The transform of an easy_handeye2 result file and its calibration type
    ('eye_on_base' or 'eye_in_hand')."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read the easy_handeye2 file: '
                         f'{str(error).splitlines()[0]}') from None
    where = f'{path}'
    if not isinstance(data, dict) or not isinstance(data.get('parameters'), dict):
        raise ValueError(f'{where}: not an easy_handeye2 calibration (no "parameters" mapping)')
    parameters = data['parameters']
    if 'calibration_type' in parameters:
        kind = parameters['calibration_type']
        if kind not in ('eye_on_base', 'eye_in_hand'):
            raise ValueError(f'{where}: calibration_type must be eye_on_base or eye_in_hand, '
                             f'got {kind!r}')
    elif isinstance(parameters.get('eye_on_hand'), bool):
        kind = 'eye_in_hand' if parameters['eye_on_hand'] else 'eye_on_base'
    else:
        raise ValueError(f'{where}: parameters need calibration_type (eye_on_base or '
                         f'eye_in_hand) or eye_on_hand (true or false)')
    parent_key = 'robot_effector_frame' if kind == 'eye_in_hand' else 'robot_base_frame'
    for key in (parent_key, 'tracking_base_frame'):
        if key not in parameters:
            raise ValueError(f'{where}: parameters lack {key} (needed for {kind})')
    parent = _text(parameters[parent_key], f'{where}: {parent_key}')
    child = _text(parameters['tracking_base_frame'], f'{where}: tracking_base_frame')
    if isinstance(data.get('transform'), dict):
        transform = data['transform']
        translation, rotation = transform.get('translation'), transform.get('rotation')
        if not isinstance(translation, dict) or not isinstance(rotation, dict):
            raise ValueError(f'{where}: transform needs translation {{x, y, z}} and rotation '
                             f'{{x, y, z, w}}')
        try:
            position = [translation[k] for k in 'xyz']
            quat = [rotation[k] for k in 'xyzw']
        except KeyError as error:
            raise ValueError(f'{where}: transform lacks {error.args[0]!r}') from None
    elif isinstance(data.get('transformation'), dict):
        flat = data['transformation']
        try:
            position = [flat[k] for k in ('x', 'y', 'z')]
            quat = [flat[k] for k in ('qx', 'qy', 'qz', 'qw')]
        except KeyError as error:
            raise ValueError(f'{where}: transformation lacks {error.args[0]!r}') from None
    else:
        raise ValueError(f'{where}: no transform (translation, rotation) or transformation '
                         f'(x, y, z, qx, qy, qz, qw) in the file')
    return Transform(parent, child, position, quat, where), kind


def read_tf2_echo(text: str, source: str, parent: str, child: str) -> Transform:
    """The transform that `tf2_echo parent child` printed in `text` (every print agreeing)."""
    translations = [m.groups()[:3] for m in _TRANSLATION.finditer(text)
                    if m.group(4) is None]
    quaternions = [m.groups() for m in _QUATERNION.finditer(text) if m.group(4) is not None]
    if not translations or not quaternions:
        raise ValueError(f'{source}: no tf2_echo output ("- Translation: [x, y, z]" and '
                         f'"- Rotation: in Quaternion (xyzw) [x, y, z, w]") found')
    if len(translations) != len(quaternions):
        raise ValueError(f'{source}: {len(translations)} translations but '
                         f'{len(quaternions)} quaternions: paste whole tf2_echo prints')
    transforms = [Transform(parent, child, t, q, f'{source} (print {i + 1})',
                            ECHO_UNIT_TOLERANCE)
                  for i, (t, q) in enumerate(zip(translations, quaternions))]
    last = transforms[-1]
    for i, other in enumerate(transforms[:-1]):
        moved = float(np.linalg.norm(other.position - last.position))
        turned = 2.0 * math.acos(min(1.0, abs(float(np.dot(other.quat_xyzw, last.quat_xyzw)))))
        if moved > ECHO_AGREEMENT_M or turned > ECHO_AGREEMENT_RAD:
            raise ValueError(f'{source}: print {i + 1} differs from the last by '
                             f'{moved * 1000:.1f} mm and {math.degrees(turned):.2f} deg: the '
                             f'transform changed while tf2_echo ran')
    return last


def optical_pose(transform: Transform, camera_frame: Optional[str]) -> Tuple[np.ndarray,
                                                                             np.ndarray]:
    """Position and quaternion of the camera's optical frame in the transform's parent."""
    convention = camera_frame
    if convention is None:
        if not transform.child.endswith(OPTICAL_SUFFIX):
            raise ValueError(
                f'camera frame {transform.child!r} is not an optical frame (name ending in '
                f'{OPTICAL_SUFFIX!r}): use the transform to the optical frame (e.g. '
                f'camera_color_optical_frame), or pass --camera-frame body if it is a '
                f'z-up REP 103 frame at the origin of the optical frame (e.g. '
                f'camera_color_frame)')
        convention = 'optical'
    if convention == 'optical':
        return transform.position, transform.quat_xyzw
    rotation = quat_xyzw_to_matrix(transform.quat_xyzw) @ OPTICAL_IN_BODY
    return transform.position, matrix_to_quat_xyzw(rotation)


def check_parent(transform: Transform, frames: RobotFrames, robot: str, kind: str) -> None:
    """The transform's parent must be the arm's base frame (eye on base), its hand frame (eye
    in hand) or, for a tf2_echo transform (kind 'any'), either."""
    allowed = {'eye_on_base': (frames.base_frame,), 'eye_in_hand': (frames.hand_frame,),
               'any': (frames.base_frame, frames.hand_frame)}[kind]
    if transform.parent not in allowed:
        wanted = ' or '.join(repr(frame) for frame in allowed)
        raise ValueError(
            f'the transform is given in {transform.parent!r}, but robot {robot!r} needs '
            f'{wanted}: the maps are in {frames.base_frame!r} and the executor publishes the '
            f'pose of {frames.hand_frame!r} (check --robot, or calibrate against that frame)')


def updated_calibration(path: Path, camera: str, parent: str, position: np.ndarray,
                        quat_xyzw: np.ndarray) -> Tuple[dict, dict]:
    """The calibration file's YAML data with `camera`'s pose replaced, and that entry."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read the calibration file: '
                         f'{str(error).splitlines()[0]}') from None
    entries = data.get('cameras') if isinstance(data, dict) else None
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ValueError(f'{path}: not a camera calibration file (no "cameras" list)')
    names = [str(entry.get('camera_name')) for entry in entries]
    if names.count(camera) != 1:
        raise ValueError(f'{path}: has no single camera {camera!r} (cameras: {names}); add '
                         f'its intrinsics entry first (docs/real_robot.md)')
    entry = entries[names.index(camera)]
    entry['parent_frame'] = parent
    entry['pose_in_parent'] = {'position': [round(float(v), 9) for v in position],
                               'quat_xyzw': [round(float(v), 9) for v in quat_xyzw]}
    return data, entry


class _OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line (and exit status 2, as argparse's)."""

    def error(self, message):
        self.exit(REFUSED, f'{self.prog}: error: {message}\n')


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(
        prog='tvf-import-calibration',
        description='Write a hand-eye calibration (easy_handeye2 .calib file or tf2_echo '
                    'output) into one camera of a TVF camera calibration file.')
    parser.add_argument('calibration_file', type=Path,
                        help="the cell's camera calibration YAML (rewritten in place; the "
                             'previous version is kept as <file>.bak)')
    parser.add_argument('--camera', required=True, help='camera_name of the entry to update')
    parser.add_argument('--robot', choices=ROBOTS, default=DEFAULT_ROBOT,
                        help='the arm, which names the base and hand frames (default: '
                             f'{DEFAULT_ROBOT})')
    parser.add_argument('--workspace-file', type=Path, default=None,
                        help='workspace YAML naming the frames (default: the shipped one)')
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--easy-handeye', type=Path, metavar='CALIB',
                        help='easy_handeye2 result file (~/.ros2/easy_handeye2/calibrations/'
                             '<name>.calib)')
    source.add_argument('--tf2-echo', metavar='TEXT',
                        help='file with the output of "ros2 run tf2_ros tf2_echo PARENT '
                             'CHILD" (- for standard input)')
    parser.add_argument('--frames', nargs=2, metavar=('PARENT', 'CHILD'),
                        help='with --tf2-echo: the two frames given to tf2_echo')
    parser.add_argument('--camera-frame', choices=('optical', 'body'), default=None,
                        help='what the camera (child) frame is: optical (z forward; the '
                             'default for names ending in optical_frame) or body (REP 103, '
                             'x forward, z up, at the origin of the optical frame)')
    return parser


def import_calibration(args) -> str:
    """Do the import; returns the summary line. Raises ValueError before writing anything."""
    if args.tf2_echo is not None:
        if args.frames is None:
            raise ValueError('--tf2-echo needs --frames PARENT CHILD (the frames given to '
                             'tf2_echo; its output does not name them)')
        parent, child = (_text(f, '--frames') for f in args.frames)
        source = '<stdin>' if args.tf2_echo == '-' else args.tf2_echo
        try:
            text = sys.stdin.read() if args.tf2_echo == '-' else Path(args.tf2_echo).read_text()
        except (OSError, UnicodeDecodeError) as error:
            raise ValueError(f'{source}: cannot read: {error}') from None
        transform, kind = read_tf2_echo(text, source, parent, child), 'any'
    else:
        if args.frames is not None:
            raise ValueError('--frames is for --tf2-echo: an easy_handeye2 file names its '
                             'frames')
        transform, kind = read_easy_handeye(args.easy_handeye)
    frames = load_robot_frames(args.robot, args.workspace_file)
    check_parent(transform, frames, args.robot, kind)
    position, quat = optical_pose(transform, args.camera_frame)
    path = args.calibration_file
    check_output_file(path, 'calibration file')
    data, entry = updated_calibration(path, args.camera, transform.parent, position, quat)
    # The result must load as perception will load it.
    camera = parse_camera(entry, str(path))
    check_parent_frames([camera], frames, str(path), args.robot)
    old = path.read_bytes()
    new = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=99).encode()
    check_output_file(path.with_name(path.name + BACKUP_SUFFIX), 'backup file')
    atomic_write_bytes(path.with_name(path.name + BACKUP_SUFFIX), old)
    atomic_write_bytes(path, new)
    return (f'camera {args.camera!r}: optical frame in {transform.parent} at '
            f'{np.round(position, 4).tolist()} m, quat_xyzw {np.round(quat, 6).tolist()} '
            f'(from {transform.child}); wrote {path} (previous version: {path.name}'
            f'{BACKUP_SUFFIX})')


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        summary = import_calibration(args)
    except ValueError as error:
        return refuse(error, prog='tvf-import-calibration')
    print(summary)
    return 0


if __name__ == '__main__':
    sys.exit(main())
