"""Robot descriptions (config/robots/<robot>.yaml): joints, suction tool, home pose, limits.

One file per supported arm, chosen by name (the nodes' `robot` parameter): `fr3` (Franka
Research 3, franka_ros2 joint names fr3_joint1..7) and `panda` (Franka Emika Panda, robot
type `fer`, fer_joint1..7). Both arms share one kinematic model (the pybullet Panda URDF),
whose own joint names (`model_joint_names`) are mapped to the names on the wire
(`arm_joint_names`) by position. The model's base link (panda_link0) is the arm's base frame
and its `tool_mount_link` (panda_hand) the arm's hand frame; their names on the wire
(fr3_link0, fr3_hand; fer_link0, fer_hand) are the workspace file's `robot_frames`, read by
tvf_perception.workspace.load_robot_frames, the one owner of frame names.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np
import yaml

from tvf_perception.config_files import package_config_path
from tvf_perception.workspace import DEFAULT_ROBOT, ROBOTS

__all__ = ['DEFAULT_ROBOT', 'JointLimits', 'load_robot_description', 'RobotDescription',
           'robot_description_path', 'ROBOTS', 'SuctionTool']


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, each a (7,) array in rad, rad/s, rad/s^2, rad/s^3."""

    position_min: np.ndarray
    position_max: np.ndarray
    velocity_max: np.ndarray
    acceleration_max: np.ndarray
    jerk_max: np.ndarray

    def __post_init__(self):
        sizes = {a.shape for a in (self.position_min, self.position_max, self.velocity_max,
                                   self.acceleration_max, self.jerk_max)}
        if len(sizes) != 1:
            raise ValueError(f'joint limit arrays must share one shape, got {sizes}')
        if np.any(self.position_min >= self.position_max):
            raise ValueError('position_min must be below position_max for every joint')
        for name in ('velocity_max', 'acceleration_max', 'jerk_max'):
            if np.any(getattr(self, name) <= 0):
                raise ValueError(f'{name} must be positive for every joint')

    def positions_within(self, q: np.ndarray, tolerance: float = 0.0) -> bool:
        q = np.asarray(q)
        return bool(np.all(q >= self.position_min - tolerance)
                    and np.all(q <= self.position_max + tolerance))


@dataclass(frozen=True)
class SuctionTool:
    tip_offset_m: float
    tip_radius_m: float
    tip_length_m: float


@dataclass(frozen=True)
class RobotDescription:
    """robot_type: franka_ros2's name of the arm (fr3, fer), which names its joints and its
    trajectory controller. arm_joint_names: the joints as commands and joint states name
    them; model_joint_names: the same joints in the kinematic model, in the same order."""

    robot_type: str
    arm_joint_names: Tuple[str, ...]
    model_joint_names: Tuple[str, ...]
    tool_mount_link: str
    suction_tool: SuctionTool
    home_joint_positions: np.ndarray
    joint_limits: JointLimits
    cartesian_speed_max_m_s: float


def robot_description_path(robot: str) -> Path:
    """The shipped description file of `robot` (one of ROBOTS)."""
    if robot not in ROBOTS:
        raise ValueError(f'unknown robot {robot!r}: expected one of {list(ROBOTS)}')
    return package_config_path('tvf_executor', f'robots/{robot}.yaml')


def load_robot_description(path: Optional[Union[str, Path]] = None,
                           robot: str = DEFAULT_ROBOT) -> RobotDescription:
    """Read the shipped description of `robot` (config/robots/<robot>.yaml), or `path`."""
    path = Path(path) if path is not None else robot_description_path(robot)
    try:
        data = yaml.safe_load(path.read_text())
        limits = data['joint_limits']
        tool = data['suction_tool']
        description = RobotDescription(
            robot_type=str(data['robot_type']),
            arm_joint_names=tuple(str(n) for n in data['arm_joint_names']),
            model_joint_names=tuple(str(n) for n in data['model_joint_names']),
            tool_mount_link=str(data['tool_mount_link']),
            suction_tool=SuctionTool(float(tool['tip_offset_m']), float(tool['tip_radius_m']),
                                     float(tool['tip_length_m'])),
            home_joint_positions=np.asarray(data['home_joint_positions'], dtype=np.float64),
            joint_limits=JointLimits(
                *(np.asarray(limits[key], dtype=np.float64) for key in (
                    'position_min_rad', 'position_max_rad', 'velocity_max_rad_s',
                    'acceleration_max_rad_s2', 'jerk_max_rad_s3'))),
            cartesian_speed_max_m_s=float(data['cartesian_speed_max_m_s']))
    except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
        raise ValueError(f'{path}: bad robot description: {error!r}') from error
    joints = len(description.arm_joint_names)
    if len(description.model_joint_names) != joints or \
            len(set(description.arm_joint_names)) != joints:
        raise ValueError(f'{path}: arm_joint_names and model_joint_names need {joints} '
                         'distinct names each')
    if not description.cartesian_speed_max_m_s > 0:
        raise ValueError(f'{path}: cartesian_speed_max_m_s must be positive')
    if description.joint_limits.position_min.shape != (joints,) or \
            description.home_joint_positions.shape != (joints,):
        raise ValueError(f'{path}: limits and home pose need {joints} values')
    if not description.joint_limits.positions_within(description.home_joint_positions):
        raise ValueError(f'{path}: home_joint_positions lie outside the joint limits')
    return description
