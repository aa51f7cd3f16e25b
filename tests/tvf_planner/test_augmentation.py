import math

import numpy as np
import pytest
import torch

from tests.tvf_planner.conftest import BLOCK_RGB, render
from tvf_perception.workspace import Pose2D
from tvf_planner.learning.augmentation import augment, RigidTransform, sample_rigid_transform
from tvf_planner.models.layers import rigid_move
from tvf_planner.models.normalization import BACKGROUND, normalize_arrays

pytestmark = pytest.mark.usefixtures('one_torch_thread')


def _normalised(observation):
    return normalize_arrays(observation.color, observation.height_m)


def _block_mask(image):
    """Pixels of a normalised image that show a block (taller than 2 cm)."""
    return image[3] > (0.02 - 0.00509261) / 0.00903967


def test_positive_angle_is_a_positive_world_yaw(workspace):
    # Turning the image by +a must be turning the world by yaw +a about the image centre,
    # as tvf_perception.workspace defines the pixel convention.
    transform = RigidTransform(math.radians(35), (0.0, 0.0), workspace.shape)
    centre_x, centre_y = workspace.pixel_to_world((workspace.rows - 1) / 2,
                                                  (workspace.cols - 1) / 2)
    for x, y in ((0.62, 0.1), (0.4, -0.15), (0.7, -0.2)):
        dx, dy = x - centre_x, y - centre_y
        c, s = math.cos(math.radians(35)), math.sin(math.radians(35))
        turned = (centre_x + c * dx - s * dy, centre_y + s * dx + c * dy)
        expected = np.array(workspace.world_to_pixel(*turned))
        got = np.array(transform.apply_to_pixel(workspace.world_to_pixel(x, y)))
        assert np.abs(got - expected).max() <= 1


def test_block_and_action_move_together(workspace):
    # An oblong box (asymmetric under a quarter turn) at the pick; the next frame shows it
    # moved by the action. After one random transform of both frames and both pixels, the
    # box is under the new pick, lands under the new place, and moving the augmented
    # current frame with the augmented action (same turn) reproduces the augmented next one.
    rng = np.random.default_rng(3)
    pick_pose, place_pose = Pose2D(0.52, 0.06, 0.0), Pose2D(0.45, -0.08, math.radians(50))
    long_box = (0.06, 0.03)

    def scene(pose, yaw0):
        # Two overlapping squares make an oblong 6 x 3 cm red box at `pose` turned by yaw0.
        offset = (long_box[0] - long_box[1]) / 2
        c, s = math.cos(yaw0), math.sin(yaw0)
        return render(workspace, [
            (pose.x + c * offset * t, pose.y + s * offset * t, yaw0, long_box[1], 0.04,
             BLOCK_RGB) for t in (-1, 0, 1)])

    current = _normalised(scene(pick_pose, 0.3))
    following = _normalised(scene(place_pose, 0.3 + place_pose.yaw))
    pick_px = workspace.pose_to_pixel(pick_pose)
    place_px = workspace.pose_to_pixel(place_pose)
    for _ in range(10):
        (cur, nxt), (pick, place), transform = augment(rng, [current, following], BACKGROUND,
                                                       [pick_px, place_px])
        assert _block_mask(cur)[pick] and _block_mask(nxt)[place]
        overlaps = {}
        for turn in (place_pose.yaw, -place_pose.yaw):
            moved = rigid_move(torch.from_numpy(cur)[None], torch.tensor([pick]),
                               torch.tensor([place]), torch.tensor([turn]))[0].numpy()
            predicted, actual = _block_mask(moved), _block_mask(nxt)
            overlaps[turn] = (predicted & actual).sum() / (predicted | actual).sum()
        # Pixel rounding limits the overlap of a 10 x 5 px box; the opposite turn is far worse.
        assert overlaps[place_pose.yaw] > 0.6, (transform, overlaps)
        assert overlaps[place_pose.yaw] > overlaps[-place_pose.yaw] + 0.2, (transform, overlaps)


def test_uncovered_pixels_become_empty_table(workspace):
    image = np.full((4, *workspace.shape), 5.0, np.float32)
    transform = RigidTransform(math.radians(45), (0.0, 0.0), workspace.shape)
    out = transform.apply_to_image(image, BACKGROUND)
    np.testing.assert_allclose(out[:, 0, 0], BACKGROUND)
    np.testing.assert_allclose(out[:, 40, 40], 5.0)


def test_draws_keep_pixels_inside_and_follow_the_published_spread(workspace):
    rng = np.random.default_rng(0)
    edge_pixels = [(0, 0), (79, 40)]
    angles, shifts = [], []
    for _ in range(300):
        transform = sample_rigid_transform(rng, workspace.shape, edge_pixels)
        for pixel in edge_pixels:
            row, col = transform.apply_to_pixel(pixel)
            assert 0 <= row < 80 and 0 <= col < 80
    for _ in range(2000):
        transform = sample_rigid_transform(rng, workspace.shape, [(40, 40)])
        angles.append(transform.angle_rad)
        shifts.extend(transform.shift_px)
    assert np.std(angles) == pytest.approx(math.radians(60), rel=0.1)
    assert np.std(shifts) == pytest.approx(80 / 6, rel=0.15)


def test_same_seed_same_transform_and_bad_pixels_raise(workspace):
    first = sample_rigid_transform(np.random.default_rng(5), workspace.shape, [(10, 10)])
    second = sample_rigid_transform(np.random.default_rng(5), workspace.shape, [(10, 10)])
    assert first == second
    with pytest.raises(ValueError, match=r'\(80, 3\)'):
        sample_rigid_transform(np.random.default_rng(5), workspace.shape, [(80, 3)])
    with pytest.raises(ValueError, match='image'):
        first.apply_to_image(np.zeros((4, 10, 10), np.float32), BACKGROUND)
