"""The pick-and-place command on the wire: a geometry_msgs/PoseArray [pick, place].

Both poses are suction-tip poses in the workspace frame: the position is where the tip
touches the top of the block (pick) or where that point goes (place), the orientation a pure
yaw (the pick's 0, the place's the block's turn). An empty array means "nothing to do"
(the sim bridge's oracle). The planner, teleop and the sim bridge's oracle write it; the
executor and the demo read it.
"""

import math
from typing import Optional, Tuple

from geometry_msgs.msg import Pose, PoseArray
import numpy as np

from tvf_perception.workspace import PickPlace, Pose2D, wrap_angle


def yaw_of(orientation) -> float:
    """Yaw about z of a geometry_msgs/Quaternion (assumed a pure yaw)."""
    return wrap_angle(2.0 * math.atan2(orientation.z, orientation.w))


def tip_pose(pose: Pose2D, z: float) -> Pose:
    """A geometry_msgs/Pose at (pose.x, pose.y, z) turned by pose.yaw about z."""
    message = Pose()
    message.position.x, message.position.y, message.position.z = (
        float(pose.x), float(pose.y), float(z))
    message.orientation.z = math.sin(0.5 * pose.yaw)
    message.orientation.w = math.cos(0.5 * pose.yaw)
    return message


def pick_place_message(action: Optional[PickPlace], pick_z: float, place_z: float,
                       frame_id: str, stamp) -> PoseArray:
    """The command [pick, place] at the given tip heights; None gives the empty array."""
    message = PoseArray()
    message.header.stamp = stamp
    message.header.frame_id = frame_id
    if action is not None:
        message.poses = [tip_pose(action.pick, pick_z), tip_pose(action.place, place_z)]
    return message


def message_arrays(message: PoseArray) -> Tuple[np.ndarray, np.ndarray]:
    """Positions (N, 3) and orientations (N, 4, xyzw) of every pose, unchecked (the
    executor's `command_from_poses` judges them)."""
    positions = np.array([[p.position.x, p.position.y, p.position.z] for p in message.poses],
                         dtype=np.float64).reshape(-1, 3)
    quats = np.array([[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
                      for p in message.poses], dtype=np.float64).reshape(-1, 4)
    return positions, quats


def action_of(message: PoseArray) -> Tuple[PickPlace, float, float]:
    """(action, pick tip z, place tip z) of a [pick, place] array; ValueError otherwise
    (not 2 poses, or a non-finite number in either)."""
    if len(message.poses) != 2:
        raise ValueError(f'a pick-and-place needs exactly 2 poses, got {len(message.poses)}')
    positions, quats = message_arrays(message)
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(quats))):
        raise ValueError('a pick-and-place pose holds non-finite values')
    pick, place = message.poses
    return (PickPlace(Pose2D(pick.position.x, pick.position.y, yaw_of(pick.orientation)),
                      Pose2D(place.position.x, place.position.y, yaw_of(place.orientation))),
            float(pick.position.z), float(place.position.z))
