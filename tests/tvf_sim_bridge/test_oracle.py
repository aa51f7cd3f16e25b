"""The scripted oracle and the random actions, checked in a kinematic stand-in for the world.

The stand-in moves a picked block by the action's SE(2) transform (computed here with 3 x 3
matrices, independently of oracle.moved_pose) and drops it onto whatever is below: the
table, a stand tile or the highest block whose footprint it overlaps. A block placed above
an empty target therefore lands too low and the build would not finish.
"""

from dataclasses import replace
import itertools
import math

import numpy as np
import pytest

from tvf_perception.workspace import (load_workspace, moved_pose, PickPlace, place_yaw_delta,
                                      Pose2D)
from tvf_sim_bridge.metrics import block_on_target, score_placement
from tvf_sim_bridge.oracle import oracle_action, random_action, random_action_steps
from tvf_sim_bridge.scene import SCENE_CLEARANCE_M
from tvf_sim_bridge.tasks import (BLOCK_SIZE_M, load_task, load_task_spec, stand_tiles_in_world,
                                  targets_in_world, task_names, TILE_SIZE_M)

WORKSPACE = load_workspace()
MARGIN_M = 0.05


def se2(x, y, yaw):
    return np.array([[math.cos(yaw), -math.sin(yaw), x], [math.sin(yaw), math.cos(yaw), y],
                     [0.0, 0.0, 1.0]])


def stand_frame_xy(point_xy, tile_pose):
    offset = np.asarray(point_xy) - tile_pose[:2]
    cos, sin = math.cos(tile_pose[3]), math.sin(tile_pose[3])
    return np.array([cos * offset[0] + sin * offset[1], -sin * offset[0] + cos * offset[1]])


class KinematicWorld:
    """Blocks as (x, y, z, yaw) rows; actions applied rigidly, then the block drops."""

    def __init__(self, blocks, tiles):
        self.blocks = np.array(blocks, dtype=np.float64)
        self.tiles = np.asarray(tiles)

    def apply(self, action: PickPlace) -> int:
        distances = np.hypot(*(self.blocks[:, :2] - [action.pick.x, action.pick.y]).T)
        index = int(np.argmin(distances))
        assert distances[index] < 1e-9, 'the pick must be at a block centre'
        assert action.pick.yaw == 0.0
        transform = (se2(action.place.x, action.place.y, action.place.yaw)
                     @ np.linalg.inv(se2(action.pick.x, action.pick.y, 0.0)))
        x, y, _, yaw = self.blocks[index]
        new_x, new_y, _ = transform @ [x, y, 1.0]
        self.blocks[index] = [new_x, new_y, self.drop_height(index, new_x, new_y),
                              yaw + action.place.yaw]
        return index

    def drop_height(self, index, x, y) -> float:
        top = 0.0
        for tile in self.tiles:
            local = stand_frame_xy((x, y), tile)
            if np.all(np.abs(local) < 0.5 * (TILE_SIZE_M[0] + BLOCK_SIZE_M)):
                top = max(top, TILE_SIZE_M[2])
        for other, block in enumerate(self.blocks):
            if other != index and math.hypot(block[0] - x, block[1] - y) < BLOCK_SIZE_M:
                top = max(top, block[2] + 0.5 * BLOCK_SIZE_M)
        return top + 0.5 * BLOCK_SIZE_M


def scatter(spec, rng):
    """A random stand pose and blocks at random poses clear of it and of each other."""
    stand = Pose2D(rng.uniform(0.42, 0.58), rng.uniform(-0.08, 0.03),
                   rng.uniform(-math.pi, math.pi))
    tiles = stand_tiles_in_world(spec, stand)
    block_radius, tile_radius = BLOCK_SIZE_M / math.sqrt(2), TILE_SIZE_M[0] / math.sqrt(2)
    blocks = []
    while len(blocks) < spec.num_blocks:
        x = rng.uniform(WORKSPACE.x_min + 0.05, WORKSPACE.x_max - 0.05)
        y = rng.uniform(WORKSPACE.y_min + 0.05, WORKSPACE.y_max - 0.05)
        clear_of_tiles = all(math.hypot(x - t[0], y - t[1]) > block_radius + tile_radius + 0.005
                             for t in tiles)
        clear_of_blocks = all(math.hypot(x - b[0], y - b[1]) > 2 * block_radius + 0.005
                              for b in blocks)
        if clear_of_tiles and clear_of_blocks:
            blocks.append([x, y, 0.5 * BLOCK_SIZE_M, rng.uniform(0, 2 * math.pi)])
    return KinematicWorld(blocks, tiles), targets_in_world(spec, stand)


def square_corners(pose, size):
    half = 0.5 * size
    return [se2(pose[0], pose[1], pose[3]) @ [sx * half, sy * half, 1.0]
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]


def point_segment_distance(p, a, b):
    ab, ap = b - a, p - a
    t = min(1.0, max(0.0, float(ap @ ab) / float(ab @ ab)))
    return float(np.linalg.norm(ap - t * ab))


def segments_cross(a, b, c, d):
    def side(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    return side(a, b, c) * side(a, b, d) < 0 and side(c, d, a) * side(c, d, b) < 0


def square_distance(pose_a, size_a, pose_b, size_b):
    """Exact distance between two rotated squares (0 when they overlap)."""
    first = [np.asarray(c[:2]) for c in square_corners(pose_a, size_a)]
    second = [np.asarray(c[:2]) for c in square_corners(pose_b, size_b)]
    if math.hypot(pose_a[0] - pose_b[0], pose_a[1] - pose_b[1]) < 0.5 * min(size_a, size_b):
        return 0.0
    best = math.inf
    for a, b in zip(first, first[1:] + first[:1]):
        for c, d in zip(second, second[1:] + second[:1]):
            if segments_cross(a, b, c, d):
                return 0.0
            best = min(best, point_segment_distance(a, c, d), point_segment_distance(b, c, d),
                       point_segment_distance(c, a, b), point_segment_distance(d, a, b))
    return best


def run_episode(spec, world, targets, random_steps, rng):
    """Run oracle actions, and random ones at `random_steps`, until the oracle says done."""
    steps = 0
    while True:
        before = score_placement(world.blocks, targets)
        if steps in random_steps:
            action = random_action(world.blocks, targets, spec, world.tiles, WORKSPACE, rng,
                                   margin_m=MARGIN_M)
            moved = world.apply(action)
            assert moved not in before.matched_blocks()
            assert score_placement(world.blocks, targets).matches == before.matches
            check_clear(world, moved)
        else:
            action = oracle_action(world.blocks, targets, spec)
            if action is None:
                return steps
            occupied = before.matched_targets()
            moved = world.apply(action)
            assert moved not in before.matched_blocks()
            landed = [t for t in range(spec.num_blocks)
                      if block_on_target(world.blocks[moved], targets[t])]
            assert len(landed) == 1 and landed[0] not in occupied
            assert spec.supports_of(landed[0]) <= occupied
            assert abs(world.blocks[moved, 2] - targets[landed[0], 2]) < 1e-9
            after = score_placement(world.blocks, targets)
            assert set(after.matches) >= set(before.matches)
            assert len(after.matches) == len(before.matches) + 1
        steps += 1
        assert steps <= spec.num_blocks + len(random_steps)


def check_clear(world, index):
    block = world.blocks[index]
    for corner in square_corners(block, BLOCK_SIZE_M):
        assert WORKSPACE.contains(corner[0], corner[1], MARGIN_M)
    for other, pose in enumerate(world.blocks):
        if other != index:
            assert square_distance(block, BLOCK_SIZE_M, pose, BLOCK_SIZE_M) \
                >= SCENE_CLEARANCE_M - 1e-9
    for tile in world.tiles:
        assert square_distance(block, BLOCK_SIZE_M, tile, TILE_SIZE_M[0]) \
            >= SCENE_CLEARANCE_M - 1e-9


@pytest.mark.parametrize('name', task_names())
def test_oracle_builds_every_task_in_num_blocks_steps(name):
    spec = load_task(name)
    for seed in range(4):
        rng = np.random.default_rng(seed)
        world, targets = scatter(spec, rng)
        assert run_episode(spec, world, targets, frozenset(), rng) == spec.num_blocks
        assert score_placement(world.blocks, targets).success


@pytest.mark.parametrize('name', task_names())
def test_demo_with_two_random_actions_still_builds_the_task(name):
    spec = load_task(name)
    for seed in range(3):
        rng = np.random.default_rng(100 + seed)
        world, targets = scatter(spec, rng)
        random_steps = random_action_steps(spec.num_blocks, rng)
        assert run_episode(spec, world, targets, random_steps, rng) == spec.num_blocks + 2
        assert score_placement(world.blocks, targets).success


def test_a_new_spec_file_is_built_by_the_oracle(tmp_path):
    path = tmp_path / 'arch.yaml'
    path.write_text('name: arch\nsplit: unseen\nstand: square\n'
                    'targets: [[0, 0, 0], [0.05, 0, 0], [0.025, 0, 1], [0.025, 0, 2]]\n')
    spec = load_task_spec(path)
    world, targets = scatter(spec, np.random.default_rng(7))
    assert run_episode(spec, world, targets, frozenset(), np.random.default_rng(8)) == 4


def test_oracle_moves_the_farthest_block_to_its_nearest_fillable_target():
    spec = load_task('pyramid')
    targets = targets_in_world(spec, Pose2D(0.5, 0.0, 0.0))
    blocks = np.array([
        targets[0], targets[1],                      # on targets 0 and 1
        [0.5, 0.3, 0.02, 0.4],                       # far, nearest fillable is target 2
        [0.3, 0.03, 0.02, 1.0],                      # nearest fillable is the bridge 3
        [0.5, 0.09, 0.02, 0.0],                      # close to 2, and to 4 which is not fillable
        [0.52, 0.078, 0.02, 0.0]])                   # right next to target 4
    action = oracle_action(blocks, targets, spec)
    assert action.pick == Pose2D(0.3, 0.03, 0.0)
    assert (action.place.x, action.place.y) == pytest.approx(tuple(targets[3, :2]))
    assert action.place.yaw == pytest.approx(place_yaw_delta(1.0, 0.0))
    assert action == oracle_action(blocks.copy(), targets.copy(), spec)  # deterministic
    blocks[3] = [0.5, 0.005, 0.02, 0.0]
    action = oracle_action(blocks, targets, spec)
    assert action.pick == Pose2D(0.5, 0.3, 0.0)
    assert (action.place.x, action.place.y) == pytest.approx(tuple(targets[2, :2]))


def test_oracle_never_builds_on_an_empty_target():
    spec = load_task('tower')
    targets = targets_in_world(spec, Pose2D(0.5, 0.0, 0.7))
    blocks = np.array([targets[0], [0.3, 0.2, 0.02, 0.0], [0.72, -0.2, 0.02, 0.0]])
    action = oracle_action(blocks, targets, spec)
    assert action.pick == Pose2D(0.72, -0.2, 0.0)  # the farther of the two
    world = KinematicWorld(blocks, stand_tiles_in_world(spec, Pose2D(0.5, 0.0, 0.7)))
    moved = world.apply(action)
    assert block_on_target(world.blocks[moved], targets[1])


def test_oracle_returns_none_when_done_or_out_of_blocks():
    spec = load_task('tower')
    targets = targets_in_world(spec, Pose2D(0.5, 0.0, 0.0))
    assert oracle_action(targets + [0, 0, 0, math.pi / 2], targets, spec) is None
    assert oracle_action(targets[:2], targets, spec) is None
    with pytest.raises(ValueError, match=r'shape \(3, 4\)'):
        oracle_action(targets, targets[:2], spec)


def test_place_yaw_delta_and_moved_pose():
    rng = np.random.default_rng(1)
    for _ in range(200):
        block_yaw, target_yaw = rng.uniform(-7, 7, size=2)
        delta = place_yaw_delta(block_yaw, target_yaw)
        assert -math.pi / 4 <= delta < math.pi / 4
        assert math.cos(4 * (block_yaw + delta - target_yaw)) == pytest.approx(1.0)
        pick = Pose2D(rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2), 0.0)
        place = Pose2D(rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3))
        pose = Pose2D(pick.x + rng.uniform(-0.02, 0.02), pick.y + rng.uniform(-0.02, 0.02),
                      rng.uniform(-3, 3))
        expected = se2(place.x, place.y, place.yaw) @ np.linalg.inv(se2(pick.x, pick.y, 0.0)) \
            @ se2(pose.x, pose.y, pose.yaw)
        result = moved_pose(PickPlace(pick, place), pose)
        np.testing.assert_allclose(se2(result.x, result.y, result.yaw), expected, atol=1e-12)
        np.testing.assert_allclose(moved_pose(PickPlace(pick, place), pick).as_array(),
                                   place.as_array(), atol=1e-12)


def test_random_action_leaves_targets_alone_and_lands_clear():
    spec = load_task('pallet')
    rng = np.random.default_rng(5)
    for _ in range(30):
        world, targets = scatter(spec, rng)
        world.blocks[:3] = targets[:3]   # three blocks are already on targets
        matched = score_placement(world.blocks, targets).matches
        action = random_action(world.blocks, targets, spec, world.tiles, WORKSPACE, rng)
        moved = world.apply(action)
        assert moved >= 3
        assert score_placement(world.blocks, targets).matches == matched
        check_clear(world, moved)


def test_random_action_yaw_is_spread_over_the_circle():
    spec = load_task('row')
    rng = np.random.default_rng(2)
    world, targets = scatter(spec, rng)
    yaws = [random_action(world.blocks, targets, spec, world.tiles, WORKSPACE, rng).place.yaw
            for _ in range(200)]
    assert min(yaws) >= -math.pi and max(yaws) < math.pi
    assert np.histogram(yaws, bins=4, range=(-math.pi, math.pi))[0].min() > 25


def test_random_action_errors():
    spec = load_task('tower')
    targets = targets_in_world(spec, Pose2D(0.5, 0.0, 0.0))
    tiles = stand_tiles_in_world(spec, Pose2D(0.5, 0.0, 0.0))
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match='every block is on a target'):
        random_action(targets, targets, spec, tiles, WORKSPACE, rng)
    blocks = np.array([targets[0], [0.3, 0.2, 0.02, 0.0], [0.33, 0.2, 0.02, 0.0]])
    tiny = replace(WORKSPACE, x_min=0.40, x_max=0.60, y_min=-0.1, y_max=0.1)
    with pytest.raises(ValueError, match='cannot put block .* no collision-free'):
        random_action(blocks, targets, spec, tiles, tiny, rng, margin_m=0.04)
    with pytest.raises(ValueError, match='occupied footprints must have shape'):
        random_action(blocks, targets, spec, tiles[:, :3], WORKSPACE, rng)


def valid_step_sets(num_oracle_steps, count):
    total = num_oracle_steps + count
    return {frozenset(c) for c in itertools.combinations(range(total - 1), count)
            if all(b - a > 1 for a, b in zip(c, c[1:]))}


def test_random_action_steps_exhaustively_for_small_episodes():
    rng = np.random.default_rng(0)
    for num_oracle_steps in range(0, 7):
        for count in range(0, 4):
            if count > num_oracle_steps:
                with pytest.raises(ValueError, match='oracle steps'):
                    random_action_steps(num_oracle_steps, rng, count)
                continue
            valid = valid_step_sets(num_oracle_steps, count)
            assert len(valid) == math.comb(num_oracle_steps, count)
            draws = 60 * len(valid)
            seen = [random_action_steps(num_oracle_steps, rng, count) for _ in range(draws)]
            assert set(seen) == valid
            counts = [seen.count(v) for v in valid]
            assert min(counts) > 0.5 * draws / len(valid)   # close to uniform


def test_random_action_steps_over_many_seeds():
    for seed in range(500):
        steps = random_action_steps(6, np.random.default_rng(seed))
        assert len(steps) == 2 and max(steps) < 7
        first, second = sorted(steps)
        assert second - first > 1
    assert random_action_steps(5, np.random.default_rng(9)) == \
        random_action_steps(5, np.random.default_rng(9))
    for bad in (-1, 2.5, 'three'):
        with pytest.raises(ValueError, match='num_oracle_steps'):
            random_action_steps(bad, np.random.default_rng(0))
