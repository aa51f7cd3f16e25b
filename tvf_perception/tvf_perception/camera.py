"""Pinhole RGB-D camera models and the calibration file that describes them.

A calibration file lists cameras in the form a real calibration takes: the ROS
camera_calibration intrinsics (image size, camera_matrix, distortion) plus the pose of the
camera's optical frame (z forward, x right, y down) in a parent frame. A camera fixed to
the cell has the base frame as parent; a wrist camera has a link of the arm as parent and
its pose in the base frame is computed from joint states at capture time. Simulated
cameras come from the same kind of file, so the fusion code cannot tell them apart.
"""

from dataclasses import dataclass, replace
from pathlib import Path
from typing import List, Tuple, Union

import numpy as np
import yaml

from tvf_perception.workspace import RobotFrames

_KNOWN_CAMERA_FIELDS = {
    'camera_name', 'frame_id', 'image_width', 'image_height', 'camera_matrix',
    'distortion_model', 'distortion_coefficients', 'depth_range_m', 'parent_frame',
    'pose_in_parent',
}


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f'image size must be positive, got {self.width} x {self.height}')
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f'focal lengths must be positive, got fx={self.fx} fy={self.fy}')

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def quat_xyzw_to_matrix(quat_xyzw) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as (x, y, z, w)."""
    x, y, z, w = np.asarray(quat_xyzw, dtype=np.float64) / np.linalg.norm(quat_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat_xyzw(rotation) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a 3 x 3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = float(np.trace(m))
    if trace > max(m[0, 0], m[1, 1], m[2, 2]):
        w = 0.5 * np.sqrt(1.0 + trace)
        quat = np.array([(m[2, 1] - m[1, 2]), (m[0, 2] - m[2, 0]), (m[1, 0] - m[0, 1]),
                         4.0 * w * w]) / (4.0 * w)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        r = np.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k, k], 0.0))
        quat = np.zeros(4)
        quat[i] = 0.5 * r
        quat[j] = (m[j, i] + m[i, j]) / (2.0 * r)
        quat[k] = (m[k, i] + m[i, k]) / (2.0 * r)
        quat[3] = (m[k, j] - m[j, k]) / (2.0 * r)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def pose_matrix(position, quat_xyzw) -> np.ndarray:
    """4 x 4 homogeneous transform from a position and an (x, y, z, w) quaternion."""
    transform = np.eye(4)
    transform[:3, :3] = quat_xyzw_to_matrix(quat_xyzw)
    transform[:3, 3] = np.asarray(position, dtype=np.float64)
    return transform


@dataclass(frozen=True)
class CameraModel:
    """One calibrated RGB-D camera.

    `optical_in_parent` is the 4 x 4 pose of the optical frame in `parent_frame`. For a
    fixed camera the parent is the base frame and `optical_in_base()` needs nothing more;
    for a wrist camera pass the parent link's pose in the base frame.
    """

    name: str
    frame_id: str
    intrinsics: CameraIntrinsics
    parent_frame: str
    optical_in_parent: np.ndarray
    depth_range_m: Tuple[float, float] = (0.01, 10.0)

    def optical_in_base(self, parent_in_base: np.ndarray = None) -> np.ndarray:
        if parent_in_base is None:
            return self.optical_in_parent
        return np.asarray(parent_in_base, dtype=np.float64) @ self.optical_in_parent

    def with_parent_pose(self, parent_in_base: np.ndarray, base_frame: str) -> 'CameraModel':
        """This camera with its pose resolved into the base frame (a wrist camera at capture)."""
        return replace(self, parent_frame=base_frame,
                       optical_in_parent=self.optical_in_base(parent_in_base))


def _matrix_field(entry: dict, key: str, rows: int, cols: int, source: str) -> np.ndarray:
    value = entry.get(key)
    data = value.get('data') if isinstance(value, dict) else None
    if data is None or len(data) != rows * cols:
        raise ValueError(f'{source}: {key} needs {rows * cols} values in data')
    return np.asarray(data, dtype=np.float64).reshape(rows, cols)


def parse_camera(entry: dict, source: str) -> CameraModel:
    """Build a CameraModel from one entry of a calibration file; `source` names it in errors."""
    if not isinstance(entry, dict):
        raise ValueError(f'{source}: a camera entry must be a mapping')
    unknown = set(entry) - _KNOWN_CAMERA_FIELDS
    if unknown:
        raise ValueError(f'{source}: unknown camera fields {sorted(unknown)}')
    for required in ('camera_name', 'image_width', 'image_height', 'camera_matrix',
                     'parent_frame', 'pose_in_parent'):
        if required not in entry:
            raise ValueError(f'{source}: camera entry is missing {required!r}')
    name = str(entry['camera_name'])
    where = f'{source} (camera {name!r})'
    distortion = entry.get('distortion_coefficients', {'data': []}).get('data', [])
    if any(abs(float(d)) > 1e-12 for d in distortion):
        # The fusion back-projects with a pinhole model; drivers publish rectified, aligned
        # depth, so a non-zero distortion here means the wrong stream was calibrated.
        raise ValueError(f'{where}: expects rectified images (zero distortion), got {distortion}')
    k = _matrix_field(entry, 'camera_matrix', 3, 3, where)
    pose = entry['pose_in_parent']
    try:
        position = [float(v) for v in pose['position']]
        quat = [float(v) for v in pose['quat_xyzw']]
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f'{where}: pose_in_parent needs position and quat_xyzw: {error}')
    if len(position) != 3 or len(quat) != 4 or abs(np.linalg.norm(quat) - 1.0) > 1e-3:
        raise ValueError(f'{where}: pose_in_parent needs 3 positions and a unit quaternion')
    near, far = (float(v) for v in entry.get('depth_range_m', (0.01, 10.0)))
    if not 0 <= near < far:
        raise ValueError(f'{where}: depth_range_m must be 0 <= near < far, got {near}, {far}')
    intrinsics = CameraIntrinsics(
        width=int(entry['image_width']), height=int(entry['image_height']),
        fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]))
    return CameraModel(
        name=name, frame_id=str(entry.get('frame_id', f'{name}_optical_frame')),
        intrinsics=intrinsics, parent_frame=str(entry['parent_frame']),
        optical_in_parent=pose_matrix(position, quat), depth_range_m=(near, far))


def load_calibration(path: Union[str, Path]) -> List[CameraModel]:
    """Read every camera of a calibration YAML file (`cameras:` list)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read calibration: {error}') from error
    if not isinstance(data, dict) or not isinstance(data.get('cameras'), list) \
            or not data['cameras']:
        raise ValueError(f'{path}: calibration needs a non-empty "cameras" list')
    cameras = [parse_camera(entry, str(path)) for entry in data['cameras']]
    names = [camera.name for camera in cameras]
    if len(set(names)) != len(names):
        raise ValueError(f'{path}: camera names must be unique, got {names}')
    return cameras


def check_parent_frames(cameras: List[CameraModel], frames: RobotFrames, source: str,
                        robot: str) -> None:
    """Refuse (ValueError, one line) a camera whose parent is neither the arm's base frame
    (a fixed camera) nor its hand frame (a wrist camera): a calibration made for another
    arm, or against another link, would put every point in the wrong place."""
    for camera in cameras:
        if camera.parent_frame not in (frames.base_frame, frames.hand_frame):
            raise ValueError(
                f'{source}: camera {camera.name!r} has parent_frame {camera.parent_frame!r}, '
                f'neither the base frame {frames.base_frame!r} nor the hand frame '
                f'{frames.hand_frame!r} of robot {robot!r} (check the robot parameter, or '
                f'import the calibration again with tvf-import-calibration --robot {robot})')
