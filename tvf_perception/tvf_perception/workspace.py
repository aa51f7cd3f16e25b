"""The tabletop workspace: bounds, heightmap grid and the pixel <-> world mapping.

This module is the one owner of that geometry and of the arm's frame names. Every package
(perception, planner, executor, sim bridge) builds its `Workspace` from
`config/workspace.yaml` through `load_workspace(robot=...)` and maps between pixels and the
base frame only through it. The base frame's name follows the arm (`robot`: fr3_link0 for
the FR3, fer_link0 for the Panda, as franka_ros2 names them); `load_robot_frames` gives it
with the hand frame that wrist cameras hang from.

Pixel convention (a top-down view with the robot at the bottom of the image):
    row grows as x decreases (x_max is row 0), col grows as y decreases (y_max is col 0).
    Pixels are `(row, col)` integer pairs; `pixel_to_world` returns the pixel centre.
    The map from (x, y) to (row, col) is a rotation by pi, so it keeps orientation:
    a world yaw of +theta about z is a counter-clockwise rotation by theta of the image
    as displayed (row down, col right), which is what `cv2.getRotationMatrix2D(angle)`
    with a positive angle in degrees does.
"""

from dataclasses import dataclass, replace
import math
from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np
import yaml

from tvf_perception.config_files import package_config_path

# The arms with a shipped description (tvf_executor/config/robots/<robot>.yaml) and frames
# (config/workspace.yaml); the real-robot default is the current Franka arm.
ROBOTS = ('fr3', 'panda')
DEFAULT_ROBOT = 'fr3'

# The blocks of every task: cubes of this side, whose yaw matters only modulo a quarter turn.
BLOCK_SIZE_M = 0.04
BLOCK_YAW_SYMMETRY = math.pi / 2
# The stands' tiles are this square: blocks side by side in a structure stand this far apart
# (centre to centre), a centimetre between them.
TILE_PITCH_M = 0.05
# A block is on its target within these tolerances (the tasks' success; GCTN's accuracy).
XY_TOLERANCE_M = 0.01
Z_TOLERANCE_M = 0.005
YAW_TOLERANCE_RAD = math.radians(15)


def yaw_error(yaw_a, yaw_b):
    """Absolute yaw difference modulo BLOCK_YAW_SYMMETRY, in [0, BLOCK_YAW_SYMMETRY / 2]."""
    half = 0.5 * BLOCK_YAW_SYMMETRY
    delta = (np.asarray(yaw_a, dtype=np.float64) - np.asarray(yaw_b, dtype=np.float64) + half)
    return np.abs(delta % BLOCK_YAW_SYMMETRY - half)


ArrayLike = Union[float, np.ndarray]


def wrap_angle(angle: ArrayLike) -> ArrayLike:
    """Wrap an angle (or an array of angles) to [-pi, pi)."""
    wrapped = (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi
    return float(wrapped) if wrapped.ndim == 0 else wrapped


@dataclass(frozen=True)
class Pose2D:
    """An SE(2) pose in the base frame: position in metres, yaw in radians about +z."""

    x: float
    y: float
    yaw: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw], dtype=np.float64)

    @classmethod
    def from_array(cls, values) -> 'Pose2D':
        x, y, yaw = (float(v) for v in values)
        return cls(x, y, yaw)


@dataclass(frozen=True)
class PickPlace:
    """One pick-and-place action. The pick yaw is 0 for a suction cup; the place yaw is
    the block's rotation between pick and place."""

    pick: Pose2D
    place: Pose2D


def moved_pose(action: PickPlace, pose: Pose2D) -> Pose2D:
    """Where a pose held rigidly by the suction cup ends up: T_place * T_pick^-1 * pose."""
    pick, place = action.pick, action.place
    turn = place.yaw - pick.yaw
    dx, dy = pose.x - pick.x, pose.y - pick.y
    cos, sin = math.cos(turn), math.sin(turn)
    return Pose2D(place.x + cos * dx - sin * dy, place.y + sin * dx + cos * dy,
                  float(wrap_angle(pose.yaw + turn)))


def place_yaw_delta(block_yaw: float, target_yaw: float) -> float:
    """The place yaw that turns a block of yaw `block_yaw` onto `target_yaw`, modulo the
    block's symmetry, in [-BLOCK_YAW_SYMMETRY / 2, BLOCK_YAW_SYMMETRY / 2)."""
    half = 0.5 * BLOCK_YAW_SYMMETRY
    return float((target_yaw - block_yaw + half) % BLOCK_YAW_SYMMETRY - half)


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned workspace in the base frame and its orthographic pixel grid."""

    frame_id: str
    x_min: float
    x_max: float
    y_min: float
    y_max: float
    z_min: float
    z_max: float
    pixel_size_m: float

    def __post_init__(self):
        for low, high, axis in ((self.x_min, self.x_max, 'x'), (self.y_min, self.y_max, 'y'),
                                (self.z_min, self.z_max, 'z')):
            if not low < high:
                raise ValueError(f'workspace {axis} range must be increasing, got [{low}, {high}]')
        if not self.pixel_size_m > 0:
            raise ValueError(f'pixel_size_m must be positive, got {self.pixel_size_m}')
        for span, axis in ((self.x_max - self.x_min, 'x'), (self.y_max - self.y_min, 'y')):
            cells = span / self.pixel_size_m
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(
                    f'workspace {axis} span {span} m is not a whole number of '
                    f'{self.pixel_size_m} m pixels')

    # --- grid -------------------------------------------------------------------------
    @property
    def rows(self) -> int:
        """Number of image rows (along x)."""
        return int(round((self.x_max - self.x_min) / self.pixel_size_m))

    @property
    def cols(self) -> int:
        """Number of image columns (along y)."""
        return int(round((self.y_max - self.y_min) / self.pixel_size_m))

    @property
    def shape(self) -> Tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def center(self) -> Tuple[float, float]:
        return (0.5 * (self.x_min + self.x_max), 0.5 * (self.y_min + self.y_max))

    def scaled(self, factor: int) -> 'Workspace':
        """The same workspace on a grid `factor` times coarser (for lower-resolution models)."""
        if int(factor) != factor or factor < 1:
            raise ValueError(f'scale factor must be a positive integer, got {factor}')
        return replace(self, pixel_size_m=self.pixel_size_m * factor)

    # --- mapping ----------------------------------------------------------------------
    def world_to_pixel(self, x: ArrayLike, y: ArrayLike) -> Tuple[ArrayLike, ArrayLike]:
        """(row, col) of the pixel containing world point (x, y); may lie outside the grid."""
        row = np.floor((self.x_max - np.asarray(x, dtype=np.float64)) / self.pixel_size_m)
        col = np.floor((self.y_max - np.asarray(y, dtype=np.float64)) / self.pixel_size_m)
        if np.ndim(row) == 0:
            return int(row), int(col)
        return row.astype(np.int64), col.astype(np.int64)

    def pixel_to_world(self, row: ArrayLike, col: ArrayLike) -> Tuple[ArrayLike, ArrayLike]:
        """World (x, y) of the centre of pixel (row, col); accepts fractional pixels."""
        x = self.x_max - (np.asarray(row, dtype=np.float64) + 0.5) * self.pixel_size_m
        y = self.y_max - (np.asarray(col, dtype=np.float64) + 0.5) * self.pixel_size_m
        if np.ndim(x) == 0:
            return float(x), float(y)
        return x, y

    def pixel_in_grid(self, row: ArrayLike, col: ArrayLike) -> ArrayLike:
        row, col = np.asarray(row), np.asarray(col)
        inside = (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)
        return bool(inside) if inside.ndim == 0 else inside

    def contains(self, x: ArrayLike, y: ArrayLike, margin_m: float = 0.0) -> ArrayLike:
        """Whether (x, y) lies inside the bounds shrunk by `margin_m` on every side."""
        x, y = np.asarray(x), np.asarray(y)
        inside = ((x >= self.x_min + margin_m) & (x <= self.x_max - margin_m)
                  & (y >= self.y_min + margin_m) & (y <= self.y_max - margin_m))
        return bool(inside) if inside.ndim == 0 else inside

    def contains_point(self, x: float, y: float, z: float, margin_m: float = 0.0) -> bool:
        return bool(self.contains(x, y, margin_m) and self.z_min <= z <= self.z_max)

    def pose_to_pixel(self, pose: Pose2D) -> Tuple[int, int]:
        return self.world_to_pixel(pose.x, pose.y)


@dataclass(frozen=True)
class RobotFrames:
    """The frames of one arm on the wire: the base frame and the hand (wrist-camera parent)."""

    base_frame: str
    hand_frame: str


def _read_workspace_file(path: Optional[Union[str, Path]]) -> Tuple[Path, dict]:
    path = Path(path) if path is not None else package_config_path(
        'tvf_perception', 'workspace.yaml')
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read workspace config: {error}') from error
    expected = {'robot_frames', 'x_range_m', 'y_range_m', 'z_range_m', 'pixel_size_m'}
    if not isinstance(data, dict) or set(data) != expected:
        got = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise ValueError(f'{path}: workspace config needs exactly {sorted(expected)}, got {got}')
    return path, data


def _robot_frames(path: Path, data: dict, robot: str) -> RobotFrames:
    if robot not in ROBOTS:
        raise ValueError(f'unknown robot {robot!r}: expected one of {list(ROBOTS)}')
    frames = data['robot_frames']
    entry = frames.get(robot) if isinstance(frames, dict) else None
    if not isinstance(entry, dict) or set(entry) != {'base_frame', 'hand_frame'} or \
            not all(isinstance(v, str) and v and v.strip() == v for v in entry.values()):
        raise ValueError(f'{path}: robot_frames needs {robot}: {{base_frame: ..., '
                         f'hand_frame: ...}} (two non-empty names), got {entry!r}')
    if entry['base_frame'] == entry['hand_frame']:
        raise ValueError(f'{path}: robot_frames.{robot}: base_frame and hand_frame are one '
                         f'name {entry["base_frame"]!r}')
    return RobotFrames(entry['base_frame'], entry['hand_frame'])


def load_robot_frames(robot: str = DEFAULT_ROBOT,
                      path: Optional[Union[str, Path]] = None) -> RobotFrames:
    """The base and hand frames of `robot` (one of ROBOTS) from the workspace file."""
    return _robot_frames(*_read_workspace_file(path), robot)


def load_workspace(path: Optional[Union[str, Path]] = None,
                   robot: str = DEFAULT_ROBOT) -> Workspace:
    """Read the workspace from YAML (default: tvf_perception's config/workspace.yaml); its
    frame is the base frame of `robot`."""
    path, data = _read_workspace_file(path)
    frames = _robot_frames(path, data, robot)
    try:
        return Workspace(
            frame_id=frames.base_frame,
            x_min=float(data['x_range_m'][0]), x_max=float(data['x_range_m'][1]),
            y_min=float(data['y_range_m'][0]), y_max=float(data['y_range_m'][1]),
            z_min=float(data['z_range_m'][0]), z_max=float(data['z_range_m'][1]),
            pixel_size_m=float(data['pixel_size_m']))
    except (TypeError, IndexError, ValueError) as error:
        raise ValueError(f'{path}: bad workspace config: {error}') from error
