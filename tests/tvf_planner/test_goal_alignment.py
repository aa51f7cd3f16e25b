"""Block tops read off height maps, and a pick-and-place aligned to them (goal_alignment)."""

import math

import numpy as np
import pytest
import torch

from tvf_perception.observation import Observation
from tvf_perception.workspace import (BLOCK_SIZE_M, load_workspace, moved_pose, PickPlace,
                                      Pose2D, yaw_error)
from tvf_planner.search.goal_alignment import (align_to_goal, AlignmentConfig, block_top_pose,
                                               goal_block_pose, GridConfig, lattice_block_pose,
                                               structure_yaw)
from tvf_planner.search.policies import make_policy

WORKSPACE = load_workspace()
CONFIG = AlignmentConfig()
MERGING_MARGIN_M = 0.004


def height_map(*blocks, margin=CONFIG.footprint_margin_m):
    """A height map of cubes (x, y, yaw, bottom height) as the fusion shows them: a cell
    holds a block's top where its centre lies within the block grown by `margin` (the
    fusion keeps a cell with any point of the top; 4 mm merges the tops of blocks 1 cm
    apart, as in the simulator's maps)."""
    rows, cols = np.indices(WORKSPACE.shape)
    x, y = WORKSPACE.pixel_to_world(rows, cols)
    height = np.zeros(WORKSPACE.shape, dtype=np.float32)
    half = 0.5 * BLOCK_SIZE_M + margin
    for bx, by, yaw, bottom in blocks:
        u = math.cos(yaw) * (x - bx) + math.sin(yaw) * (y - by)
        v = -math.sin(yaw) * (x - bx) + math.cos(yaw) * (y - by)
        inside = (np.abs(u) <= half) & (np.abs(v) <= half)
        height[inside] = np.maximum(height[inside], bottom + BLOCK_SIZE_M)
    return height


def observation(*blocks, margin=CONFIG.footprint_margin_m):
    height = height_map(*blocks, margin=margin)
    color = np.where(height[..., None] > 0, 200, 0).astype(np.uint8).repeat(3, axis=2)
    return Observation(color, height)


def pixel(x, y):
    return WORKSPACE.world_to_pixel(x, y)


def test_block_top_pose_finds_centre_and_yaw_to_about_a_millimetre_and_a_degree():
    rng = np.random.default_rng(3)
    xy_errors, yaw_errors = [], []
    for _ in range(40):
        x, y = WORKSPACE.center[0] + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)
        yaw = rng.uniform(-math.pi, math.pi)
        pose, reason = block_top_pose(height_map((x, y, yaw, 0.0)), WORKSPACE, *pixel(x, y))
        assert pose is not None, reason
        xy_errors.append(math.hypot(pose.x - x, pose.y - y))
        yaw_errors.append(math.degrees(float(yaw_error(pose.yaw, yaw))))
        assert 0.0 <= pose.yaw < math.pi / 2
    # A binary map leaves some poses ambiguous by up to half a cell (3 mm) in the plane.
    assert np.median(xy_errors) < 0.001 and np.percentile(xy_errors, 90) < 0.002
    assert max(xy_errors) < 0.0035
    assert np.median(yaw_errors) < 1.5 and np.percentile(yaw_errors, 90) < 4.0
    assert max(yaw_errors) < 8.0


def test_block_top_pose_reads_the_top_of_a_stack_and_ignores_a_lower_neighbour():
    x, y = WORKSPACE.center
    alone, _ = block_top_pose(height_map((x, y, 0.5, 0.0)), WORKSPACE, *pixel(x, y))
    stack = height_map((x, y, 0.0, 0.0), (x, y, 0.5, BLOCK_SIZE_M), (x + 0.045, y, 0.0, 0.0))
    on_top, reason = block_top_pose(stack, WORKSPACE, *pixel(x, y))
    assert on_top is not None, reason
    assert on_top == alone
    assert math.hypot(on_top.x - x, on_top.y - y) < 0.0015
    assert math.degrees(float(yaw_error(on_top.yaw, 0.5))) < 4.0


@pytest.mark.parametrize('blocks, at, reason', [
    ((), (0.0, 0.0), 'no block top'),
    # two blocks side by side at one height, touching: one patch of two blocks' area
    (((0.0, 0.0, 0.0, 0.0), (0.0, 0.04, 0.0, 0.0)), (0.0, 0.0), 'blocks in area'),
    # a block half hidden under a block bridging it and its neighbour: its visible top is
    # too small to be a block's
    (((0.0, 0.0, 0.0, 0.0), (0.0, 0.05, 0.0, 0.0), (0.0, 0.025, 0.0, BLOCK_SIZE_M)),
     (0.0, -0.015), 'blocks in area'),
])
def test_block_top_pose_refuses_what_is_not_one_block_top(blocks, at, reason):
    x0, y0 = WORKSPACE.center
    shifted = [(x0 + bx, y0 + by, yaw, bottom) for bx, by, yaw, bottom in blocks]
    pose, why = block_top_pose(height_map(*shifted), WORKSPACE, *pixel(x0 + at[0], y0 + at[1]))
    assert pose is None and reason in why


def test_align_to_goal_centres_the_pick_and_sets_the_block_on_the_goals_block():
    x0, y0 = WORKSPACE.center
    block = (x0 - 0.08, y0 + 0.05, 0.4)                  # the block to move, yaw 0.4
    target = (x0 + 0.06, y0 - 0.03, -0.2)                # where the goal has it, yaw -0.2
    current = observation((*block, 0.0))
    goal = observation((*target, 0.0))
    # GCTN's action: a pick 4 mm off the centre, a place 5 mm off, a turn 8 degrees off
    turn = -0.6 + math.radians(8)
    action = PickPlace(Pose2D(block[0] + 0.004, block[1] - 0.002, 0.0),
                       Pose2D(target[0] + 0.003, target[1] + 0.004, turn))
    aligned, report = align_to_goal(action, current, goal, WORKSPACE, place_surface_m=0.0)
    assert report.pick_reason == '' and report.place_reason == ''
    assert math.hypot(aligned.pick.x - block[0], aligned.pick.y - block[1]) < 0.0015
    assert aligned.pick.yaw == 0.0
    landed = moved_pose(aligned, Pose2D(*block))
    assert math.hypot(landed.x - target[0], landed.y - target[1]) < 0.002
    assert math.degrees(float(yaw_error(landed.yaw, target[2]))) < 5.0
    assert report.as_info()['pick'] == 'aligned' and abs(report.as_info()['turn_change_deg']) > 3


def test_align_to_goal_keeps_the_landing_where_the_goal_has_no_block_there():
    x0, y0 = WORKSPACE.center
    block = (x0 - 0.08, y0 + 0.05, 0.4)
    current = observation((*block, 0.0))
    action = PickPlace(Pose2D(block[0] + 0.004, block[1] - 0.002, 0.0),
                       Pose2D(x0 + 0.06, y0 - 0.03, 0.3))
    aligned, report = align_to_goal(action, current, observation(), WORKSPACE, 0.0)
    assert 'lower at the place' in report.place_reason
    assert 'lower at the place' in report.turn_reason
    # the pick moved to the centre, the block lands where GCTN's action put it
    wanted = moved_pose(action, Pose2D(*block))
    got = moved_pose(aligned, Pose2D(*block))
    assert got.as_array() == pytest.approx(wanted.as_array(), abs=1e-9)


def turned_layer(offsets, yaw):
    """Blocks at the layer's (dx, dy) offsets from the workspace centre, turned by `yaw`."""
    x0, y0 = WORKSPACE.center
    c, s = math.cos(yaw), math.sin(yaw)
    return [(x0 + c * dx - s * dy, y0 + s * dx + c * dy, yaw, 0.0) for dx, dy in offsets]


def test_align_to_goal_sets_the_block_on_its_place_in_a_layer_whose_tops_merge():
    x0, y0 = WORKSPACE.center
    block = (x0 - 0.1, y0 + 0.08, 0.4)
    current = observation((*block, 0.0))
    # the goal: a 2 x 2 layer of blocks 1 cm apart, turned by 0.25 rad, whose tops merge in
    # the map into one patch, so the place's block cannot be fitted alone
    goal = observation(*turned_layer([(dx, dy) for dx in (0.0, 0.05) for dy in (0.0, 0.05)],
                                     0.25), margin=MERGING_MARGIN_M)
    turn = 0.25 - 0.4 + math.radians(11)          # GCTN's turn, 11 degrees off
    action = PickPlace(Pose2D(block[0], block[1], 0.0), Pose2D(x0 + 0.004, y0 - 0.003, turn))
    aligned, report = align_to_goal(action, current, goal, WORKSPACE, 0.0)
    assert report.place_reason == '' and report.turn_reason == ''
    landed = moved_pose(aligned, Pose2D(*block))
    assert math.degrees(float(yaw_error(landed.yaw, 0.25))) < 4.0
    assert math.hypot(landed.x - x0, landed.y - y0) < 0.002


@pytest.mark.parametrize('offsets', [
    [(dx, dy) for dx in (0.0, 0.05) for dy in (0.0, 0.05)],       # a 2 x 2 layer
    [(0.0, dy) for dy in (-0.05, 0.0, 0.05)],                      # a row of three
    [(0.0, 0.0), (0.05, 0.0), (0.0, 0.05), (0.0, 0.10)],           # an L
])
@pytest.mark.parametrize('yaw', [0.0, 0.25, -0.6])
def test_lattice_block_pose_finds_each_block_of_a_merged_patch(offsets, yaw):
    blocks = turned_layer(offsets, yaw)
    height = height_map(*blocks, margin=MERGING_MARGIN_M)
    for bx, by, _, _ in blocks:
        block_alone, reason = block_top_pose(height, WORKSPACE, *pixel(bx, by))
        assert block_alone is None and 'blocks in area' in reason       # the tops merge
        # from the block's centre and from a pixel 8 mm off it, inside the block
        for ox, oy in ((0.0, 0.0), (0.008 * math.cos(yaw + 1), 0.008 * math.sin(yaw + 1))):
            pose, reason = lattice_block_pose(height, WORKSPACE, *pixel(bx + ox, by + oy))
            assert pose is not None, reason
            assert math.hypot(pose.x - bx, pose.y - by) < 0.0035
            assert math.degrees(float(yaw_error(pose.yaw, yaw))) < 3.0


def test_lattice_block_pose_refuses_a_block_off_the_grid_and_a_patch_of_no_whole_blocks():
    # a T whose third block stands half a pitch along: the grid place nearest it is half
    # empty
    blocks = turned_layer([(0.0, 0.0), (0.0, 0.05), (0.05, 0.025)], 0.0)
    x, y = blocks[2][:2]
    pose, reason = lattice_block_pose(height_map(*blocks, margin=MERGING_MARGIN_M), WORKSPACE,
                                      *pixel(x, y))
    assert pose is None and 'covers' in reason
    # two blocks 3 cm apart (centres): 7 cm of tops, no whole number of 5 cm pitches
    x0, y0 = WORKSPACE.center
    pose, reason = lattice_block_pose(
        height_map((x0, y0, 0.0, 0.0), (x0, y0 + 0.03, 0.0, 0.0)), WORKSPACE, *pixel(x0, y0))
    assert pose is None and 'not a row of blocks' in reason
    # no grid: not read
    pose, reason = lattice_block_pose(height_map(*turned_layer([(0.0, 0.0), (0.0, 0.05)], 0.0)),
                                      WORKSPACE, *pixel(x0, y0), AlignmentConfig(grid=None))
    assert pose is None and 'no grid' in reason


@pytest.mark.parametrize('change', [{'pitch_m': 0.03}, {'pitch_m': float('inf')},
                                    {'window_px': 0}, {'tolerance_m': 0.0},
                                    {'min_cover': 0.0}, {'min_cover': 1.5}])
def test_grid_config_rejects_bad_values(change):
    with pytest.raises(ValueError):
        GridConfig(**change)


def test_goal_block_pose_reads_a_single_top_first_then_the_grid_and_gives_both_reasons():
    x0, y0 = WORKSPACE.center
    alone = height_map((x0, y0, 0.3, 0.0))
    pose, how, reason = goal_block_pose(alone, WORKSPACE, *pixel(x0, y0))
    assert how == 'single' and reason == '' and pose == block_top_pose(
        alone, WORKSPACE, *pixel(x0, y0))[0]
    layer = height_map(*turned_layer([(dx, dy) for dx in (0.0, 0.05) for dy in (0.0, 0.05)],
                                     0.25), margin=MERGING_MARGIN_M)
    pose, how, reason = goal_block_pose(layer, WORKSPACE, *pixel(x0, y0))
    assert how == 'grid' and reason == '' and pose == lattice_block_pose(
        layer, WORKSPACE, *pixel(x0, y0))[0]
    pose, how, reason = goal_block_pose(height_map(), WORKSPACE, *pixel(x0, y0))
    assert pose is None and how == '' and reason.count('no block top') == 2


def test_align_to_goal_turns_onto_a_structure_whose_block_it_cannot_place():
    x0, y0 = WORKSPACE.center
    block = (x0 - 0.1, y0 + 0.08, 0.4)
    current = observation((*block, 0.0))
    # the goal: a T turned by 0.25 rad whose third block stands half a pitch along, so the
    # grid of its merged tops has no block where the place is; its edges still say the yaw
    goal_blocks = turned_layer([(0.0, 0.0), (0.0, 0.05), (0.05, 0.025)], 0.25)
    goal = observation(*goal_blocks, margin=MERGING_MARGIN_M)
    turn = 0.25 - 0.4 + math.radians(11)          # GCTN's turn, 11 degrees off
    place = goal_blocks[2]
    action = PickPlace(Pose2D(block[0], block[1], 0.0), Pose2D(place[0], place[1], turn))
    aligned, report = align_to_goal(action, current, goal, WORKSPACE, 0.0)
    assert report.turn_reason == '' and 'covers' in report.place_reason
    landed, wanted = moved_pose(aligned, Pose2D(*block)), moved_pose(action, Pose2D(*block))
    assert math.degrees(float(yaw_error(landed.yaw, 0.25))) < 4.0
    assert math.hypot(landed.x - wanted.x, landed.y - wanted.y) < 0.002


def test_structure_yaw_reads_the_shared_yaw_of_a_structure_and_refuses_mixed_edges():
    x0, y0 = WORKSPACE.center
    for yaw in (0.0, 0.25, -0.6, 1.2):
        c, s = math.cos(yaw), math.sin(yaw)
        blocks = [(x0 + c * dx - s * dy, y0 + s * dx + c * dy, yaw, 0.0)
                  for dx, dy in ((0.0, 0.0), (0.0, 0.05), (0.05, 0.025))]
        found, reason = structure_yaw(height_map(*blocks), WORKSPACE, x0, y0)
        assert found is not None, reason
        assert math.degrees(float(yaw_error(found, yaw))) < 3.0
    assert structure_yaw(height_map(), WORKSPACE, x0, y0)[1] == 'no edges near the place'
    # two blocks an eighth of a turn apart: their edges cancel
    mixed = height_map((x0, y0 - 0.025, 0.0, 0.0), (x0, y0 + 0.025, math.pi / 4, 0.0))
    found, reason = structure_yaw(mixed, WORKSPACE, x0, y0)
    assert found is None and 'disagree' in reason


def test_align_to_goal_leaves_an_action_whose_pick_finds_no_single_block():
    x0, y0 = WORKSPACE.center
    current = observation((x0, y0, 0.0, 0.0), (x0, y0 + 0.04, 0.0, 0.0))
    action = PickPlace(Pose2D(x0, y0, 0.0), Pose2D(x0 + 0.1, y0, 0.2))
    aligned, report = align_to_goal(action, current, observation(), WORKSPACE, 0.0)
    assert aligned == action and report.pick_reason.startswith('pick:')


def test_align_to_goal_never_moves_a_place_out_of_the_workspace():
    x0, y0 = WORKSPACE.center
    block = (x0, y0, 0.0)
    current = observation((*block, 0.0))
    # a pick 8 mm off the block's centre, at a place on the workspace's edge: the block's
    # centre would land 8 mm beyond it
    edge = WORKSPACE.x_max - 0.001
    action = PickPlace(Pose2D(x0 - 0.008, y0, 0.0), Pose2D(edge, y0, 0.0))
    aligned, report = align_to_goal(action, current, observation(), WORKSPACE, 0.0)
    assert aligned == action and 'outside the workspace' in report.place_reason


def test_align_to_goal_does_not_match_a_goal_block_below_the_level_it_will_stand_at():
    x0, y0 = WORKSPACE.center
    current = observation((x0 - 0.08, y0, 0.0, 0.0), (x0 + 0.06, y0, 0.0, 0.0))
    goal = observation((x0 + 0.06, y0 + 0.002, 0.1, 0.0))
    action = PickPlace(Pose2D(x0 - 0.08, y0, 0.0), Pose2D(x0 + 0.06, y0, 0.0))
    # onto the block already there: the block's top will stand at 8 cm, the goal's at 4
    _, report = align_to_goal(action, current, goal, WORKSPACE, place_surface_m=BLOCK_SIZE_M)
    assert 'lower at the place' in report.place_reason


@pytest.mark.parametrize('change', [
    {'top_band_m': 0.0}, {'footprint_margin_m': -0.001}, {'area_range': (1.2, 1.6)},
    {'window_px': 0}, {'max_place_shift_m': float('nan')}, {'grid': 0.05},
    {'structure_radius_px': 0}, {'smoothing_px': 0.0}, {'min_coherence': 1.0},
])
def test_alignment_config_rejects_bad_values(change):
    with pytest.raises(ValueError):
        AlignmentConfig(**change)


class FixedGctn:
    """Q_pick peaked at one pixel, Q_place at one pixel and rotation bin (of 36)."""

    def __init__(self, pick_px, place_px, rotation):
        rows, cols = WORKSPACE.shape
        self.q_pick = torch.full((1, rows, cols), 1e-6)
        self.q_pick[0, pick_px[0], pick_px[1]] = 1.0
        self.q_place = torch.full((1, rows, cols, 36), 1e-6)
        self.q_place[0, place_px[0], place_px[1], rotation] = 1.0

    def predict(self, obs, goal):
        batch = obs.shape[0]
        return (self.q_pick.expand(batch, -1, -1), self.q_place.expand(batch, -1, -1, -1))


@pytest.mark.parametrize('align', [True, False])
def test_the_policies_execute_the_aligned_action_and_say_what_moved(align):
    x0, y0 = WORKSPACE.center
    block = (x0 - 0.1, y0 + 0.08, 0.35)
    target = (x0 + 0.05, y0 - 0.04, -0.3)
    # GCTN: the pick one pixel off the block's centre, the bin 10 degrees from the turn
    # that would set the block on the goal's yaw
    pick_px = pixel(block[0] + 0.006, block[1])
    place_px = pixel(*target[:2])
    rotation = int(round(math.degrees(-0.65) / 10)) % 36 + 1
    policy = make_policy('gctn', gctn=FixedGctn(pick_px, place_px, rotation),
                         workspace=WORKSPACE, align_to_goal=align, refine_rotation=False)
    step = policy.select_action(observation((*block, 0.0)), observation((*target, 0.0)))
    landed = moved_pose(step.action, Pose2D(*block))
    yaw_off = math.degrees(float(yaw_error(landed.yaw, target[2])))
    if align:
        assert step.info['alignment']['pick'] == 'aligned'
        assert step.info['alignment']['turn'] == 'aligned'
        assert yaw_off < 4.0
        assert math.hypot(landed.x - target[0], landed.y - target[1]) < 0.002
        assert math.hypot(step.action.pick.x - block[0], step.action.pick.y - block[1]) < 0.0015
    else:
        assert 'alignment' not in step.info
        assert yaw_off > 5.0
        assert WORKSPACE.pose_to_pixel(step.action.pick) == pick_px
