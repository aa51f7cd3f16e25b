"""The pybullet world: scenes, the pick-and-place primitive, suction, and perception."""

from dataclasses import replace
import math

import numpy as np
import pybullet as p
import pytest

from tests.heightmap_truth import check_block_tops
from tvf_perception.workspace import BLOCK_SIZE_M, PickPlace, Pose2D
from tvf_sim_bridge.oracle import oracle_action
from tvf_sim_bridge.scene import (block_footprint, footprint_inside, footprints_overlap,
                                  sample_scene, SCENE_CLEARANCE_M, SCENE_MARGIN_M,
                                  tile_footprints)
from tvf_sim_bridge.sim_cameras import load_sim_cameras
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.world import SimWorld

# Settling may nudge a block by a fraction of a millimetre.
SETTLE_SLACK_M = 0.002


@pytest.fixture(scope='module')
def world():
    with SimWorld() as sim:
        yield sim


@pytest.fixture(scope='module')
def bare_world():
    with SimWorld(with_robot=False) as sim:
        yield sim


def _blocks_of(world):
    return [block_footprint(x, y, yaw) for x, y, _, yaw in world.block_poses()]


def _free_point(world, rng):
    """A workspace point at least 3 cm from every block and tile centre footprint."""
    obstacles = _blocks_of(world) + tile_footprints(world.stand_tile_poses())
    for _ in range(1000):
        x = rng.uniform(world.workspace.x_min + 0.01, world.workspace.x_max - 0.01)
        y = rng.uniform(world.workspace.y_min + 0.01, world.workspace.y_max - 0.01)
        probe = block_footprint(x, y, 0.0)
        if not any(footprints_overlap(probe, other, 0.01) for other in obstacles):
            return x, y
    raise AssertionError('no free point found')


def test_same_seed_gives_the_same_scene_whatever_came_before(world):
    spec = load_task('pyramid')
    world.reset(spec, np.random.default_rng(11))
    first = world.block_poses()
    stand = world.stand_pose
    world.reset(load_task('palace'), np.random.default_rng(12))
    world.pick_and_place(oracle_action(world.block_poses(), world.target_poses(),
                                       world.spec))
    world.reset(spec, np.random.default_rng(11))
    assert world.stand_pose == stand
    assert np.array_equal(world.block_poses(), first)
    world.reset(spec, np.random.default_rng(13))
    assert not np.allclose(world.block_poses(), first)


def test_a_fresh_world_reproduces_a_seed(world, bare_world):
    spec = load_task('row')
    world.reset(spec, np.random.default_rng(4))
    bare_world.reset(spec, np.random.default_rng(4))
    assert np.array_equal(world.block_poses(), bare_world.block_poses())


@pytest.mark.parametrize('name', ['tower', 'pyramid', 'palace', 'pallet', 'plane-t'])
def test_initial_scenes_are_collision_free_and_inside_the_margin(world, name):
    spec = load_task(name)
    for seed in range(4):
        world.reset(spec, np.random.default_rng(seed))
        poses = world.block_poses()
        assert poses.shape == (spec.num_blocks, 4)
        assert np.allclose(poses[:, 2], 0.5 * BLOCK_SIZE_M, atol=SETTLE_SLACK_M)
        blocks = _blocks_of(world)
        tiles = tile_footprints(world.stand_tile_poses())
        for tile in tiles:
            assert footprint_inside(tile, world.workspace, SCENE_MARGIN_M - 1e-9)
        for index, block in enumerate(blocks):
            assert footprint_inside(block, world.workspace, SCENE_MARGIN_M - SETTLE_SLACK_M)
            others = blocks[index + 1:] + tiles
            assert not any(footprints_overlap(block, other, SCENE_CLEARANCE_M - SETTLE_SLACK_M)
                           for other in others)
        assert np.allclose(world.target_poses()[:, 3], world.stand_tile_poses()[0, 3])


def test_scene_sampler_draws_the_stand_first_then_the_blocks(workspace):
    spec = load_task('tower')
    stand, blocks = sample_scene(spec, workspace, np.random.default_rng(2))
    assert len(blocks) == spec.num_blocks
    assert all(0.0 <= block.yaw < 2 * math.pi for block in blocks)
    with pytest.raises(ValueError, match='margin_m'):
        sample_scene(spec, workspace, np.random.default_rng(2), margin_m=-0.1)


def test_oracle_builds_a_tower_in_three_actions(world):
    spec = load_task('tower')
    world.reset(spec, np.random.default_rng(21))
    assert not world.score().success
    for step in range(spec.num_blocks):
        action = oracle_action(world.block_poses(), world.target_poses(), spec)
        outcome = world.pick_and_place(action)
        assert outcome.picked, outcome.message
        assert world.score().progress == pytest.approx((step + 1) / spec.num_blocks)
    assert world.score().success
    heights = np.sort(world.block_poses()[:, 2])
    assert np.allclose(heights, np.sort(world.target_poses()[:, 2]), atol=0.002)


def test_pick_and_place_moves_the_block_rigidly(world):
    world.reset(load_task('row'), np.random.default_rng(5))
    x, y, z, yaw = world.block_poses()[1]
    # Grip 1 cm off the block centre: the offset turns with the block.
    pick = Pose2D(x + 0.01, y, 0.0)
    place = Pose2D(0.5, 0.0, math.pi / 2)
    rng = np.random.default_rng(0)
    for _ in range(20):  # a place free of the other blocks and the stand
        place = Pose2D(*_free_point(world, rng), math.pi / 2)
        if math.hypot(place.x - x, place.y - y) > 0.06:
            break
    outcome = world.pick_and_place(PickPlace(pick, place))
    assert outcome.picked and outcome.block_index == 1
    moved = world.block_poses()[1]
    assert moved[0] == pytest.approx(place.x, abs=1e-3)
    assert moved[1] == pytest.approx(place.y - 0.01, abs=1e-3)
    assert moved[2] == pytest.approx(0.5 * BLOCK_SIZE_M, abs=1e-3)
    turn = (moved[3] - yaw - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi
    assert abs(turn) < math.radians(1)


def test_a_pick_on_empty_table_or_stand_moves_nothing(world):
    world.reset(load_task('pyramid'), np.random.default_rng(8))
    before = world.block_poses()
    x, y = _free_point(world, np.random.default_rng(1))
    outcome = world.pick_and_place(PickPlace(Pose2D(x, y), Pose2D(0.5, 0.0, 0.3)))
    assert not outcome.picked and outcome.block_index is None
    assert 'table' in outcome.message
    tile = world.stand_tile_poses()[1]
    outcome = world.pick_and_place(PickPlace(Pose2D(tile[0], tile[1]), Pose2D(0.5, 0.0)))
    assert not outcome.picked and 'stand' in outcome.message
    assert np.array_equal(world.block_poses(), before)


def test_picks_and_places_outside_the_workspace_are_refused(world):
    world.reset(load_task('tower'), np.random.default_rng(9))
    before = world.block_poses()
    x, y = before[0, :2]
    outside = Pose2D(world.workspace.x_max + 0.05, 0.0)
    for action in (PickPlace(outside, Pose2D(0.5, 0.0)), PickPlace(Pose2D(x, y), outside)):
        outcome = world.pick_and_place(action)
        assert not outcome.picked and 'outside the workspace' in outcome.message
    assert np.array_equal(world.block_poses(), before)
    with pytest.raises(ValueError, match='PickPlace'):
        world.pick_and_place((x, y))
    with pytest.raises(ValueError, match='finite'):
        world.pick_and_place(PickPlace(Pose2D(math.nan, y), Pose2D(0.5, 0.0)))


def test_suction_grips_the_touched_block_follows_the_arm_and_releases(world):
    world.reset(load_task('tower'), np.random.default_rng(3))
    assert not world.suction_on() and not world.suction_holding()
    tip = world.suction_tip_point()
    assert tip == pytest.approx(np.array([0.2096, 0.0, 0.3236]), abs=1e-3)  # home (robot.yaml)
    block = world.block_ids[2]
    # Put the block's top face just under the tip.
    p.resetBasePositionAndOrientation(block, (tip[0], tip[1], tip[2] - 0.5 * BLOCK_SIZE_M
                                              - 0.0005), (0, 0, 0, 1),
                                      physicsClientId=world.client_id)
    assert world.suction_on() and world.suction_holding()
    assert world.held_block_index() == 2
    # Two grasp attempts (the sensor model's noise key counts them); on while holding is none.
    assert world.suction_on() and world.noise_key[1:] == (0, 2)
    q_home = world.joint_positions()
    q_turned = q_home + np.array([0.5, 0, 0, 0, 0, 0, 0])
    world.set_joint_targets(q_turned)
    world.step(480)
    assert world.joint_positions() == pytest.approx(q_turned, abs=1e-3)
    held = world.block_poses()[2]
    tip = world.suction_tip_point()
    assert held[:2] == pytest.approx(tip[:2], abs=1e-3)
    assert held[2] == pytest.approx(tip[2] - 0.5 * BLOCK_SIZE_M, abs=2e-3)
    world.suction_off()
    assert not world.suction_holding() and world.held_block_index() is None
    world.step(240)
    assert world.block_poses()[2, 2] == pytest.approx(0.5 * BLOCK_SIZE_M, abs=SETTLE_SLACK_M)
    world.set_joint_targets(q_home)


def test_robot_inputs_are_checked(world, bare_world):
    with pytest.raises(ValueError, match='7 finite'):
        world.set_joint_targets(np.zeros(6))
    with pytest.raises(ValueError, match='joint limits'):
        world.set_joint_targets(np.full(7, 3.5))
    with pytest.raises(ValueError, match='step count'):
        world.step(-1)
    with pytest.raises(RuntimeError, match='with_robot=False'):
        bare_world.suction_on()
    with pytest.raises(ValueError, match='TaskSpec'):
        world.reset('tower', np.random.default_rng(0))
    with pytest.raises(ValueError, match='Generator'):
        world.reset(load_task('tower'), 0)


def test_heightmap_matches_the_true_block_tops(world):
    spec = load_task('pyramid')
    world.reset(spec, np.random.default_rng(30))
    for _ in range(4):  # a partly built pyramid: two layers stacked
        world.pick_and_place(oracle_action(world.block_poses(), world.target_poses(), spec))
    fused = world.observe()
    height = fused.observation.height_m
    assert fused.valid.mean() >= 0.99
    ws = world.workspace
    poses = world.block_poses()
    assert check_block_tops(height, poses, ws) >= 4
    for x, y, _, _ in poses:
        row, col = ws.world_to_pixel(x, y)
        assert fused.observation.color[row, col, 0] > 150  # red
    # The background filter leaves the empty table at 0.
    x, y = _free_point(world, np.random.default_rng(2))
    assert height[ws.world_to_pixel(x, y)] == 0.0


def test_the_arm_at_home_changes_nothing_in_the_heightmap(world, bare_world):
    spec = load_task('palace')
    world.reset(spec, np.random.default_rng(6))
    bare_world.reset(spec, np.random.default_rng(6))
    with_arm, without_arm = world.observe(), bare_world.observe()
    assert np.array_equal(with_arm.valid, without_arm.valid)
    assert np.abs(with_arm.observation.height_m - without_arm.observation.height_m).max() < 1e-4
    assert np.array_equal(with_arm.observation.color, without_arm.observation.color)


def test_render_views_gives_full_rgbd_images(world):
    world.reset(load_task('tower'), np.random.default_rng(0))
    views = world.render_views()
    assert [view.camera.name for view in views] == [camera.name for camera in world.cameras]
    for view in views:
        assert view.color.dtype == np.uint8 and view.depth_m.dtype == np.float32
        assert np.all(np.isfinite(view.depth_m)) and view.depth_m.min() > 0.3


def test_the_simulated_arm_takes_the_chosen_robots_names_and_limits(world):
    assert world.joint_names == tuple(f'fer_joint{j}' for j in range(1, 8))  # the default
    # sim_cameras.yaml hangs from the simulated Panda's fer_link0: for the FR3 the same
    # cameras in fr3_link0, and one on its hand (the model's panda_hand).
    front, left = load_sim_cameras()[:2]
    cameras = [replace(front, parent_frame='fr3_link0'),
               replace(left, parent_frame='fr3_hand', optical_in_parent=np.eye(4))]
    with pytest.raises(ValueError, match="'fer_link0' is neither the base frame 'fr3_link0' "
                                         "nor the hand frame 'fr3_hand' of robot 'fr3'"):
        SimWorld(robot='fr3')
    with SimWorld(robot='fr3', cameras=cameras) as fr3:
        assert fr3.workspace.frame_id == 'fr3_link0'
        views = fr3.render_views(workspace_only=False)
        state = p.getLinkState(fr3._robot_id, fr3._link_index['panda_hand'],
                               computeForwardKinematics=True, physicsClientId=fr3.client_id)
        hand = np.eye(4)
        hand[:3, :3] = np.reshape(p.getMatrixFromQuaternion(state[5]), (3, 3))
        hand[:3, 3] = state[4]
        np.testing.assert_allclose(views[1].camera.optical_in_base(), hand, atol=1e-9)
        assert fr3.joint_names == tuple(f'fr3_joint{j}' for j in range(1, 8))
        assert fr3.robot.joint_limits.position_min[5] == pytest.approx(0.5445)
        # The same pybullet Panda underneath, starting at the shared home pose (tip at
        # about (0.21, 0, 0.32) m, as test_world's home check above).
        np.testing.assert_allclose(fr3.joint_positions(), world.robot.home_joint_positions,
                                   atol=1e-6)
        np.testing.assert_allclose(fr3.suction_tip_point(), [0.2096, 0.0, 0.3236], atol=1e-3)
