"""The planner's decision for RViz: a visualization_msgs/MarkerArray, built without rclpy.

`plan_markers(planned, alternatives, frame_id, stamp)` draws one planning step in the
workspace frame; its first marker is a DELETEALL, so the array replaces whatever the
previous step drew. Each action is a `MarkedAction`, the action with its tip heights
(planning_loop.TipHeights):

- namespace `planned` (opaque): the block to pick as a green cube (the block's footprint,
  its top at the pick height), the block as placed as a blue cube (its bottom on the
  surface under the place), a yellow arrow on each showing its yaw (the place arrow is the
  block's x axis after the turn), a white arrow from pick to place, and the label (e.g.
  'step 3') above the place;
- namespace `proposals` (smaller, faded orange): each other action the search compared,
  its place cube and yaw arrow, and its pick cube when its pick differs from the planned
  one (TVF proposes every place for the same argmax pick).

`clear_markers(frame_id, stamp)` is the array with the DELETEALL alone (a new goal, a
start, a stop).
"""

from dataclasses import dataclass
import math
from typing import Sequence, Tuple

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from tvf_perception.pick_place_messages import tip_pose
from tvf_perception.workspace import BLOCK_SIZE_M, PickPlace, Pose2D
from tvf_planner.runtime.planning_loop import TipHeights

PLANNED_NS = 'planned'
PROPOSALS_NS = 'proposals'
# RGBA.
PICK_COLOR = (0.15, 0.8, 0.25, 0.9)
PLACE_COLOR = (0.2, 0.45, 1.0, 0.9)
YAW_COLOR = (1.0, 0.85, 0.1, 1.0)
TRANSFER_COLOR = (1.0, 1.0, 1.0, 0.8)
LABEL_COLOR = (1.0, 1.0, 1.0, 1.0)
PROPOSAL_COLOR = (1.0, 0.55, 0.1, 0.35)
# Proposals are drawn at this fraction of the planned markers' size.
PROPOSAL_SCALE = 0.6
# Yaw arrows: length as a multiple of the block size, shaft width (m).
_YAW_ARROW_LENGTH = 1.25
_ARROW_SHAFT_M = 0.006
_LABEL_HEIGHT_M = 0.025


@dataclass(frozen=True)
class MarkedAction:
    """A pick-and-place with its tip heights, as the planner would command it."""

    action: PickPlace
    heights: TipHeights


def _color(rgba) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _marker(frame_id: str, stamp, namespace: str, marker_id: int, kind: int, rgba
            ) -> Marker:
    marker = Marker()
    marker.header.frame_id = frame_id
    marker.header.stamp = stamp
    marker.ns = namespace
    marker.id = marker_id
    marker.type = kind
    marker.action = Marker.ADD
    marker.color = _color(rgba)
    marker.pose.orientation.w = 1.0
    return marker


def _cube(frame_id, stamp, namespace, marker_id, pose: Pose2D, centre_z: float, size: float,
          rgba) -> Marker:
    marker = _marker(frame_id, stamp, namespace, marker_id, Marker.CUBE, rgba)
    marker.pose = tip_pose(pose, centre_z)
    marker.scale.x = marker.scale.y = marker.scale.z = float(size)
    return marker


def _yaw_arrow(frame_id, stamp, namespace, marker_id, pose: Pose2D, z: float, length: float,
               rgba, width_scale: float = 1.0) -> Marker:
    """An arrow from (x, y, z) along the yaw of `pose` (RViz: scale.x length, y and z the
    width and height of the shaft)."""
    marker = _marker(frame_id, stamp, namespace, marker_id, Marker.ARROW, rgba)
    marker.pose = tip_pose(pose, z)
    marker.scale.x = float(length)
    marker.scale.y = marker.scale.z = _ARROW_SHAFT_M * width_scale
    return marker


def _transfer_arrow(frame_id, stamp, marker_id, start, end) -> Marker:
    """An arrow between two points (RViz: scale.x shaft diameter, y head diameter)."""
    marker = _marker(frame_id, stamp, PLANNED_NS, marker_id, Marker.ARROW, TRANSFER_COLOR)
    marker.points = [Point(x=float(start[0]), y=float(start[1]), z=float(start[2])),
                     Point(x=float(end[0]), y=float(end[1]), z=float(end[2]))]
    marker.scale.x = 0.5 * _ARROW_SHAFT_M
    marker.scale.y = 2.0 * _ARROW_SHAFT_M
    marker.scale.z = 0.0
    return marker


def _same_position(a: Pose2D, b: Pose2D) -> bool:
    return math.isclose(a.x, b.x, abs_tol=1e-9) and math.isclose(a.y, b.y, abs_tol=1e-9)


def clear_markers(frame_id: str, stamp) -> MarkerArray:
    """The array that removes every marker this topic drew."""
    marker = Marker()
    marker.header.frame_id = frame_id
    marker.header.stamp = stamp
    marker.action = Marker.DELETEALL
    return MarkerArray(markers=[marker])


def plan_markers(planned: MarkedAction, alternatives: Sequence[MarkedAction], frame_id: str,
                 stamp, label: str = '', block_size_m: float = BLOCK_SIZE_M) -> MarkerArray:
    """The markers of one planning step (module docstring), after a DELETEALL."""
    array = clear_markers(frame_id, stamp)
    markers = array.markers
    half = 0.5 * block_size_m
    pick, place = planned.action.pick, planned.action.place
    pick_top, place_top = planned.heights.pick_m, planned.heights.place_surface_m + block_size_m
    arrow = _YAW_ARROW_LENGTH * block_size_m
    markers.append(_cube(frame_id, stamp, PLANNED_NS, 0, pick, pick_top - half, block_size_m,
                         PICK_COLOR))
    markers.append(_cube(frame_id, stamp, PLANNED_NS, 1, place, place_top - half,
                         block_size_m, PLACE_COLOR))
    markers.append(_yaw_arrow(frame_id, stamp, PLANNED_NS, 2, pick, pick_top, arrow,
                              YAW_COLOR))
    markers.append(_yaw_arrow(frame_id, stamp, PLANNED_NS, 3, place, place_top, arrow,
                              YAW_COLOR))
    markers.append(_transfer_arrow(frame_id, stamp, 4, (pick.x, pick.y, pick_top),
                                   (place.x, place.y, place_top)))
    if label:
        text = _marker(frame_id, stamp, PLANNED_NS, 5, Marker.TEXT_VIEW_FACING, LABEL_COLOR)
        text.pose = tip_pose(place, place_top + 2.0 * _LABEL_HEIGHT_M)
        text.scale.z = _LABEL_HEIGHT_M
        text.text = str(label)
        markers.append(text)
    size = PROPOSAL_SCALE * block_size_m
    marker_id = 0
    for other in alternatives:
        other_pick, other_place = other.action.pick, other.action.place
        top = other.heights.place_surface_m + block_size_m
        markers.append(_cube(frame_id, stamp, PROPOSALS_NS, marker_id, other_place,
                             top - half, size, PROPOSAL_COLOR))
        markers.append(_yaw_arrow(frame_id, stamp, PROPOSALS_NS, marker_id + 1, other_place,
                                  top, PROPOSAL_SCALE * arrow, PROPOSAL_COLOR, PROPOSAL_SCALE))
        marker_id += 2
        if not _same_position(other_pick, pick):
            markers.append(_cube(frame_id, stamp, PROPOSALS_NS, marker_id, other_pick,
                                 other.heights.pick_m - half, size, PROPOSAL_COLOR))
            marker_id += 1
    return array


def alternatives_of(planned: PickPlace, proposals: Sequence[PickPlace]
                    ) -> Tuple[PickPlace, ...]:
    """The proposals other than the planned action, in their order."""
    return tuple(proposal for proposal in proposals if proposal != planned)
