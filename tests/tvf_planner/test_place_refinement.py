"""Pick and place at the block centres found in the heightmaps (place_refinement)."""

import math

import numpy as np
import pytest

from tvf_perception.observation import Observation
from tvf_perception.workspace import load_workspace, PickPlace, Pose2D
from tvf_planner.search.place_refinement import (block_top_centre, PlaceRefinementConfig,
                                                 refine_pick_place)

WORKSPACE = load_workspace()
SIDE = 0.04


def heightmap(blocks, size=WORKSPACE.shape):
    """Heights of cubes (x, y, yaw, top_m) rasterised at the cell centres, as a top-down
    fusion sees them."""
    rows, cols = np.meshgrid(np.arange(size[0]), np.arange(size[1]), indexing='ij')
    x, y = WORKSPACE.pixel_to_world(rows, cols)
    height = np.zeros(size, dtype=np.float32)
    for bx, by, yaw, top in blocks:
        u = (x - bx) * math.cos(yaw) + (y - by) * math.sin(yaw)
        v = -(x - bx) * math.sin(yaw) + (y - by) * math.cos(yaw)
        inside = (np.abs(u) <= SIDE / 2) & (np.abs(v) <= SIDE / 2)
        height[inside] = np.maximum(height[inside], top)
    return height


def observation(blocks):
    height = heightmap(blocks)
    color = np.where(height[..., None] > 0, 200, 0).astype(np.uint8).repeat(3, axis=2)
    return Observation(color, height)


@pytest.mark.parametrize('yaw_deg', [0.0, 17.0, 40.0])
def test_block_top_centre_is_within_a_millimetre_or_two_of_the_block(yaw_deg):
    rng = np.random.default_rng(int(yaw_deg))
    for _ in range(10):
        bx, by = 0.5 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)
        height = heightmap([(bx, by, math.radians(yaw_deg), 0.04)])
        row, col = WORKSPACE.world_to_pixel(bx + 0.006, by - 0.006)
        centre = block_top_centre(height, (row, col), WORKSPACE)
        assert centre is not None
        assert math.hypot(centre[0] - bx, centre[1] - by) < 0.002


def test_no_centre_on_the_table_on_touching_blocks_or_on_a_half_hidden_block():
    table = np.zeros(WORKSPACE.shape, dtype=np.float32)
    assert block_top_centre(table, (40, 40), WORKSPACE) is None
    touching = heightmap([(0.5, 0.0, 0.0, 0.04), (0.5, 0.04, 0.0, 0.04)])
    assert block_top_centre(touching, WORKSPACE.world_to_pixel(0.5, 0.0), WORKSPACE) is None
    # A lower block half under a higher one: its visible face is a strip, not a top.
    bridged = heightmap([(0.5, 0.0, 0.0, 0.08), (0.5, 0.025, 0.0, 0.12)])
    assert block_top_centre(bridged, WORKSPACE.world_to_pixel(0.5, -0.015),
                            WORKSPACE) is None
    assert block_top_centre(table, (-1, 3), WORKSPACE) is None


def test_refine_moves_the_pick_to_the_block_and_the_place_to_the_goal_block():
    current = observation([(0.40, 0.10, 0.3, 0.04)])
    goal = observation([(0.60, -0.05, 0.0, 0.04)])
    yaw = -0.3
    # The policy's suction point 5 mm off the block's centre, and a place that would put
    # the centre 3.6 mm off the goal's block.
    pick, off_centre, miss = np.array([0.404, 0.097]), np.array([-0.004, 0.003]), (0.003, -0.002)
    turned = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]) \
        @ off_centre
    place = np.array([0.60, -0.05]) + miss - turned
    chosen = PickPlace(pick=Pose2D(*pick, 0.0), place=Pose2D(*place, yaw))
    refined, record = refine_pick_place(chosen, current, goal, WORKSPACE)
    assert math.hypot(refined.pick.x - 0.40, refined.pick.y - 0.10) < 0.002
    assert math.hypot(refined.place.x - 0.60, refined.place.y + 0.05) < 0.002
    assert refined.place.yaw == yaw and refined.pick.yaw == 0.0
    assert record['pick_shift_mm'] > 3.0 and record['place_shift_mm'] > 2.0


def test_without_a_goal_face_the_block_centre_goes_where_the_policy_sent_it():
    current = observation([(0.40, 0.10, 0.0, 0.04)])
    empty_goal = observation([])
    yaw = math.pi / 2
    chosen = PickPlace(pick=Pose2D(0.41, 0.10, 0.0), place=Pose2D(0.60, 0.0, yaw))
    refined, record = refine_pick_place(chosen, current, empty_goal, WORKSPACE)
    # The suction point moved 1 cm to -x on the block; turned a quarter turn, the block's
    # centre was to land 1 cm to -y of the place point: the place point goes there.
    assert refined.place.x == pytest.approx(0.60, abs=0.002)
    assert refined.place.y == pytest.approx(-0.01, abs=0.002)
    assert record['place_shift_mm'] is None


def test_a_far_centre_is_not_taken():
    current = observation([(0.40, 0.10, 0.0, 0.04)])
    goal = observation([(0.60, 0.0, 0.0, 0.04)])
    strict = PlaceRefinementConfig(max_pick_shift_m=0.001, max_place_shift_m=0.001)
    chosen = PickPlace(pick=Pose2D(0.41, 0.11, 0.0), place=Pose2D(0.61, 0.01, 0.0))
    refined, record = refine_pick_place(chosen, current, goal, WORKSPACE, strict)
    assert refined == chosen
    assert record == {'pick_shift_mm': None, 'place_shift_mm': None}


@pytest.mark.parametrize('bad', [{'max_pick_shift_m': 0.0}, {'window_px': 0},
                                 {'face_cells': (1.5, 1.0)}, {'top_tolerance_m': math.nan}])
def test_bad_configuration_is_refused(bad):
    with pytest.raises(ValueError):
        PlaceRefinementConfig(**bad)
