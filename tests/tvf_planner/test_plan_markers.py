"""The planner's MarkerArray for a known plan (no rclpy)."""

import math

from builtin_interfaces.msg import Time
import pytest
from visualization_msgs.msg import Marker

from tvf_perception.pick_place_messages import yaw_of
from tvf_perception.workspace import BLOCK_SIZE_M, PickPlace, Pose2D
from tvf_planner.runtime.plan_markers import (alternatives_of, clear_markers, MarkedAction,
                                              plan_markers, PLANNED_NS, PROPOSAL_SCALE,
                                              PROPOSALS_NS)
from tvf_planner.runtime.planning_loop import TipHeights

STAMP = Time(sec=12, nanosec=34)
FRAME = 'panda_link0'
# Pick a block off a one-block stack (top 8 cm), place it turned by 90 degrees on the table.
PLANNED = MarkedAction(PickPlace(Pose2D(0.40, -0.10, 0.0), Pose2D(0.60, 0.10, math.pi / 2)),
                       TipHeights(pick_m=0.08, place_m=0.045, place_surface_m=0.0))
# The same pick, another place on a block (surface 4 cm); another pick altogether.
SAME_PICK = MarkedAction(PickPlace(Pose2D(0.40, -0.10, 0.0), Pose2D(0.50, 0.00, 0.3)),
                         TipHeights(pick_m=0.08, place_m=0.085, place_surface_m=0.04))
OTHER_PICK = MarkedAction(PickPlace(Pose2D(0.30, 0.20, 0.0), Pose2D(0.70, -0.20, -1.0)),
                          TipHeights(pick_m=0.04, place_m=0.045, place_surface_m=0.0))


def _position(marker):
    p = marker.pose.position
    return (p.x, p.y, p.z)


def test_the_planned_step_is_drawn_after_a_deleteall():
    markers = plan_markers(PLANNED, [], FRAME, STAMP, label='step 2').markers
    assert markers[0].action == Marker.DELETEALL
    assert all(m.header.frame_id == FRAME and m.header.stamp == STAMP for m in markers)
    pick, place, pick_yaw, place_yaw, transfer, label = markers[1:]
    assert {m.ns for m in markers[1:]} == {PLANNED_NS}
    assert len({m.id for m in markers[1:]}) == 6
    # Block cubes: the picked block's top at the pick height, the placed block on the table.
    for cube in (pick, place):
        assert cube.type == Marker.CUBE and cube.action == Marker.ADD
        assert (cube.scale.x, cube.scale.y, cube.scale.z) == (BLOCK_SIZE_M,) * 3
    half = BLOCK_SIZE_M / 2
    assert _position(pick) == pytest.approx((0.40, -0.10, 0.08 - half))
    assert _position(place) == pytest.approx((0.60, 0.10, half))
    assert yaw_of(place.pose.orientation) == pytest.approx(math.pi / 2)
    assert (pick.color.r, pick.color.g, pick.color.b) != (place.color.r, place.color.g,
                                                          place.color.b)
    # Yaw arrows on the block tops, along each yaw.
    assert pick_yaw.type == place_yaw.type == Marker.ARROW
    assert _position(pick_yaw) == pytest.approx((0.40, -0.10, 0.08))
    assert _position(place_yaw) == pytest.approx((0.60, 0.10, BLOCK_SIZE_M))
    assert yaw_of(pick_yaw.pose.orientation) == pytest.approx(0.0)
    assert yaw_of(place_yaw.pose.orientation) == pytest.approx(math.pi / 2)
    assert place_yaw.scale.x > BLOCK_SIZE_M  # longer than the block: visible past its edge
    # The transfer from the pick's top to the placed block's top, and the label above it.
    assert transfer.type == Marker.ARROW
    assert [c for p in transfer.points for c in (p.x, p.y, p.z)] == pytest.approx(
        [0.40, -0.10, 0.08, 0.60, 0.10, BLOCK_SIZE_M])
    assert label.type == Marker.TEXT_VIEW_FACING and label.text == 'step 2'
    assert label.pose.position.z > BLOCK_SIZE_M


def test_proposals_are_smaller_and_faded_with_their_own_pick_only_when_it_differs():
    markers = plan_markers(PLANNED, [SAME_PICK, OTHER_PICK], FRAME, STAMP).markers
    planned = [m for m in markers if m.ns == PLANNED_NS]
    proposals = [m for m in markers if m.ns == PROPOSALS_NS]
    assert len(planned) == 5  # no label
    # SAME_PICK: place cube and yaw arrow; OTHER_PICK: those and its pick cube.
    assert [m.type for m in proposals] == [Marker.CUBE, Marker.ARROW, Marker.CUBE,
                                           Marker.ARROW, Marker.CUBE]
    assert len({m.id for m in proposals}) == len(proposals)
    size = PROPOSAL_SCALE * BLOCK_SIZE_M
    half = BLOCK_SIZE_M / 2
    same_place, same_yaw, other_place, other_yaw, other_pick = proposals
    assert _position(same_place) == pytest.approx((0.50, 0.00, 0.04 + half))
    assert yaw_of(same_yaw.pose.orientation) == pytest.approx(0.3)
    assert _position(other_place) == pytest.approx((0.70, -0.20, half))
    assert yaw_of(other_yaw.pose.orientation) == pytest.approx(-1.0)
    assert _position(other_pick) == pytest.approx((0.30, 0.20, 0.04 - half))
    for cube in (same_place, other_place, other_pick):
        assert cube.scale.x == pytest.approx(size)
    faded = max(m.color.a for m in proposals)
    assert faded < min(m.color.a for m in planned)


def test_clear_is_one_deleteall_and_alternatives_leave_the_planned_action_out():
    cleared = clear_markers(FRAME, STAMP).markers
    assert len(cleared) == 1 and cleared[0].action == Marker.DELETEALL
    assert cleared[0].header.frame_id == FRAME
    proposals = (SAME_PICK.action, PLANNED.action, OTHER_PICK.action)
    assert alternatives_of(PLANNED.action, proposals) == (SAME_PICK.action, OTHER_PICK.action)
    assert alternatives_of(PLANNED.action, ()) == ()
