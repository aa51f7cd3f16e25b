"""Tests of tvf_perception.fusion: RGB-D views fused into the top-down observation."""

from dataclasses import replace

import numpy as np
import pytest

from tvf_perception.camera import CameraIntrinsics, CameraModel, load_calibration, pose_matrix
from tvf_perception.config_files import package_config_path
from tvf_perception.fusion import (apply_background_filter, BackgroundFilter,
                                   BELOW_FLOOR_TOLERANCE_M, CameraView, fuse_views, FusedHeightmap,
                                   load_background_filter)
from tvf_perception.observation import Observation
from tvf_perception.workspace import load_workspace

# The simulated cameras' arm (the Panda): its base frame fer_link0 is the one of
# sim_cameras.yaml, and the tiny cameras hang from it too.
WORKSPACE = load_workspace(robot='panda')
BASE = WORKSPACE.frame_id
# Optical frame looking straight down: optical x = base -y, optical y = base -x, z = -z.
# Entries are exactly 0 and +-1, so heights seen by this camera are exact.
LOOK_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@pytest.fixture(scope='module')
def workspace():
    return WORKSPACE


def tiny_camera(name, rotation, position, width=16, height=12, fx=21.3, fy=20.7,
                cx=7.37, cy=5.61, depth_range=(0.01, 10.0)):
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = position
    return CameraModel(name=name, frame_id=f'{name}_optical_frame',
                       intrinsics=CameraIntrinsics(width, height, fx, fy, cx, cy),
                       parent_frame=BASE, optical_in_parent=pose, depth_range_m=depth_range)


def oblique_camera(name='oblique', width=16, height=12):
    """A camera beside the workspace looking down at its centre at about 50 degrees."""
    position = np.array([0.5, 0.62, 0.55])
    forward = np.array([0.5, 0.0, 0.0]) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return tiny_camera(name, np.stack([right, down, forward], axis=1), position,
                       width=width, height=height)


def random_view(camera, rng, invalid_fraction=0.2):
    """Depths aimed at random heights around the workspace, with every kind of bad value."""
    k = camera.intrinsics
    pose = camera.optical_in_base()
    v, u = np.mgrid[0:k.height, 0:k.width]
    direction_z = pose[2, :3] @ np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy,
                                          np.ones_like(u, dtype=float)]).reshape(3, -1)
    target_z = rng.uniform(-0.03, 0.31, size=u.size)
    depth = ((target_z - pose[2, 3]) / direction_z).reshape(k.height, k.width)
    bad = rng.random(depth.shape) < invalid_fraction
    depth[bad] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -0.3, 0.005, 12.0], size=bad.sum())
    color = rng.integers(0, 256, size=(k.height, k.width, 3), dtype=np.uint8)
    return CameraView(camera=camera, color=color, depth_m=depth.astype(np.float32))


def reference_fusion(views, workspace):
    """Obviously correct, one point at a time: the semantics of fuse_views."""
    rows, cols = workspace.shape
    per_view = []
    for view in views:
        k, pose = view.camera.intrinsics, view.camera.optical_in_base()
        near, far = view.camera.depth_range_m
        best = {}
        for v in range(k.height):
            for u in range(k.width):  # ascending image index, so ties go to the later pixel
                # The range test runs in the image's float32, as the limits are given.
                if not (np.isfinite(view.depth_m[v, u]) and near < view.depth_m[v, u] < far):
                    continue
                d = float(view.depth_m[v, u])
                point = pose[:3, :3] @ np.array(
                    [(u - k.cx) * d / k.fx, (v - k.cy) * d / k.fy, d]) + pose[:3, 3]
                if not workspace.z_min - BELOW_FLOOR_TOLERANCE_M <= point[2] <= workspace.z_max:
                    continue
                row, col = workspace.world_to_pixel(point[0], point[1])
                if not workspace.pixel_in_grid(row, col):
                    continue
                height = max(point[2] - workspace.z_min, 0.0)  # just below: the table
                if (row, col) not in best or height >= best[(row, col)][0]:
                    best[(row, col)] = (height, view.color[v, u].astype(int))
        per_view.append(best)
    height = np.zeros((rows, cols), dtype=np.float32)
    color = np.zeros((rows, cols, 3), dtype=np.uint8)
    valid = np.zeros((rows, cols), dtype=bool)
    for row in range(rows):
        for col in range(cols):
            hits = [best[(row, col)] for best in per_view if (row, col) in best]
            if hits:
                valid[row, col] = True
                height[row, col] = max(h for h, _ in hits)
                total = sum(c for _, c in hits)
                color[row, col] = [(2 * t + len(hits)) // (2 * len(hits)) for t in total]
    return height, color, valid


def assert_fused_equal(fused, expected):
    height, color, valid = expected
    np.testing.assert_array_equal(fused.valid, valid)
    np.testing.assert_array_equal(fused.observation.height_m, height)
    np.testing.assert_array_equal(fused.observation.color, color)


def box_scene_view(camera, boxes, table_color=(90, 90, 96)):
    """Exact depth along the optical axis of the table plane z = 0 and axis-aligned boxes
    ((x_low, y_low, x_high, y_high, top_z, rgb) tuples) standing on it."""
    k = camera.intrinsics
    pose = camera.optical_in_base()
    v, u = np.mgrid[0:k.height, 0:k.width]
    rays = pose[:3, :3] @ np.stack([(u.ravel() - k.cx) / k.fx, (v.ravel() - k.cy) / k.fy,
                                    np.ones(u.size)])  # (3, N), unit optical z
    origin = pose[:3, 3]
    with np.errstate(divide='ignore', invalid='ignore'):
        depth = np.where(rays[2] < 0, -origin[2] / rays[2], np.inf)
        color = np.tile(np.array(table_color, dtype=np.uint8), (u.size, 1))
        for x_low, y_low, x_high, y_high, top, rgb in boxes:
            low = np.array([x_low, y_low, 0.0])[:, None]
            high = np.array([x_high, y_high, top])[:, None]
            t0, t1 = (low - origin[:, None]) / rays, (high - origin[:, None]) / rays
            enter = np.nanmax(np.minimum(t0, t1), axis=0)
            leave = np.nanmin(np.maximum(t0, t1), axis=0)
            hit = (enter <= leave) & (enter > 0) & (enter < depth)
            depth[hit] = enter[hit]
            color[hit] = rgb
    depth[~np.isfinite(depth)] = 10.0
    return CameraView(camera=camera, color=color.reshape(k.height, k.width, 3),
                      depth_m=depth.reshape(k.height, k.width).astype(np.float32))


# --- against the reference loop ----------------------------------------------------------

def test_matches_reference_loop_on_tiny_cameras(workspace):
    rng = np.random.default_rng(7)
    coarse = workspace.scaled(10)  # a few points per cell, so the per-cell max matters
    views = [random_view(oblique_camera(), rng),
             random_view(tiny_camera('down', LOOK_DOWN, [0.5013, 0.0021, 0.6]), rng),
             random_view(oblique_camera('oblique_wide', width=20, height=15), rng)]
    fused = fuse_views(views, coarse)
    expected = reference_fusion(views, coarse)
    assert expected[2].sum() > 0.5 * expected[2].size  # the scene covers most cells
    assert_fused_equal(fused, expected)
    # Finer grid: mostly one point per cell.
    assert_fused_equal(fuse_views(views, workspace), reference_fusion(views, workspace))


def test_exact_height_ties_go_to_the_later_pixel(workspace):
    rng = np.random.default_rng(3)
    camera = tiny_camera('down', LOOK_DOWN, [0.5013, 0.0021, 0.6], fx=12.0, fy=12.0)
    view = random_view(camera, rng, invalid_fraction=0.0)
    # Whole centimetres: many points per cell share the exact same height.
    depth = np.round(view.depth_m, 2).astype(np.float32)
    view = replace(view, depth_m=depth)
    coarse = workspace.scaled(16)
    fused = fuse_views([view], coarse)
    assert_fused_equal(fused, reference_fusion([view], coarse))


# --- a rendered scene --------------------------------------------------------------------

@pytest.fixture(scope='module')
def sim_cameras():
    return load_calibration(package_config_path('tvf_sim_bridge', 'sim_cameras.yaml'))


@pytest.fixture(scope='module')
def box_views(sim_cameras):
    """The three sim cameras looking at a red 4 cm cube centred at (0.5, 0.05)."""
    box = (0.48, 0.03, 0.52, 0.07, 0.04, (220, 40, 40))
    return [box_scene_view(camera, [box]) for camera in sim_cameras]


def test_box_top_height_from_the_sim_cameras(workspace, box_views):
    views = box_views
    fused = fuse_views(views, workspace)
    row, col = workspace.world_to_pixel(0.5, 0.05)
    obs = fused.observation
    assert abs(obs.height_m[row, col] - 0.04) < 1e-3
    assert tuple(obs.color[row, col]) == (220, 40, 40)
    assert fused.valid.mean() > 0.995  # three cameras see nearly every cell of the table
    # The top of the box covers exactly the cells its footprint touches, at most; at least
    # those fully inside it.
    top_row, left_col = workspace.world_to_pixel(0.52 - 1e-9, 0.07 - 1e-9)
    bottom_row, right_col = workspace.world_to_pixel(0.48 + 1e-9, 0.03 + 1e-9)
    touched = np.zeros(workspace.shape, dtype=bool)
    touched[top_row:bottom_row + 1, left_col:right_col + 1] = True
    high = obs.height_m > 0.039
    assert not np.any(high & ~touched)
    assert np.all(high[top_row + 1:bottom_row, left_col + 1:right_col])
    assert np.abs(obs.height_m[~touched]).max() < 1e-3  # the table
    table_row, table_col = workspace.world_to_pixel(0.3, -0.2)
    assert tuple(obs.color[table_row, table_col]) == (90, 90, 96)


def test_background_filter_removes_table_keeps_box(workspace, box_views):
    fused = fuse_views(box_views, workspace, BackgroundFilter(min_height_m=0.0025))
    obs = fused.observation
    row, col = workspace.world_to_pixel(0.5, 0.05)
    assert abs(obs.height_m[row, col] - 0.04) < 1e-3
    assert tuple(obs.color[row, col]) == (220, 40, 40)
    low = obs.height_m < 0.0025
    assert low.sum() > 0.9 * low.size
    assert not obs.color[low].any() and not obs.height_m[low].any()
    assert fused.valid.all()  # filtered cells stay valid


# --- bad depth and empty views -----------------------------------------------------------

def test_invalid_depth_everywhere_gives_an_empty_valid_observation(workspace):
    camera = tiny_camera('down', LOOK_DOWN, [0.5, 0.0, 0.6])
    depth = np.zeros((12, 16), dtype=np.float32)
    depth[0] = np.nan
    depth[1] = np.inf
    depth[2] = -np.inf
    depth[3] = -0.5
    depth[4] = 0.005  # nearer than the depth range
    depth[5] = 10.0  # the far limit itself: a simulator's "no hit"
    depth[6] = 1e30
    color = np.full((12, 16, 3), 200, dtype=np.uint8)
    fused = fuse_views([CameraView(camera, color, depth)], workspace)
    assert isinstance(fused, FusedHeightmap)
    assert not fused.valid.any()
    assert not fused.observation.color.any() and not fused.observation.height_m.any()
    assert fused.observation.shape == workspace.shape


def test_depth_range_is_open_at_both_ends(workspace):
    camera = tiny_camera('short', LOOK_DOWN, [0.5, 0.0, 0.62], depth_range=(0.4, 0.6))
    color = np.full((12, 16, 3), 50, dtype=np.uint8)
    depth = np.full((12, 16), 0.6, dtype=np.float32)  # the far limit: no data
    depth[:, :4] = 0.4  # the near limit: no data
    depth[:, 4:8] = 0.59  # kept at height 0.03
    fused = fuse_views([CameraView(camera, color, depth)], workspace)
    alone = fuse_views([CameraView(camera, color, np.where(depth == 0.59, depth, np.nan)
                                   .astype(np.float32))], workspace)
    assert fused.valid.sum() > 0
    np.testing.assert_array_equal(fused.valid, alone.valid)
    np.testing.assert_allclose(fused.observation.height_m[fused.valid], 0.03, atol=1e-6)


def test_points_outside_the_height_range_are_dropped(workspace):
    camera = tiny_camera('down', LOOK_DOWN, [0.5, 0.0, 0.6])
    color = np.full((12, 16, 3), 50, dtype=np.uint8)
    depth = np.full((12, 16), 0.6, dtype=np.float32)  # z = 0: the table, kept
    depth[:6] = 0.25  # z = 0.35 above z_max: the arm, left out
    depth[6:, :8] = 0.7  # 10 cm below the table, left out
    depth[6:, 8:12] = 0.6015  # 1.5 mm below: table seen through sensor noise, height 0
    fused = fuse_views([CameraView(camera, color, depth)], workspace)
    assert fused.valid.sum() == 6 * 8
    assert np.all(fused.observation.height_m[fused.valid] == 0.0)


def test_camera_looking_away_contributes_nothing(workspace):
    rng = np.random.default_rng(1)
    seeing = random_view(oblique_camera(), rng)
    up = LOOK_DOWN @ np.diag([1.0, -1.0, -1.0])  # optical z now points up
    away = random_view(tiny_camera('up', up, [0.5, 0.0, 0.6]), rng)
    behind = random_view(tiny_camera('behind', LOOK_DOWN, [2.5, 0.0, 0.6]), rng)
    alone = fuse_views([seeing], workspace)
    both = fuse_views([seeing, away, behind], workspace)
    np.testing.assert_array_equal(both.valid, alone.valid)
    np.testing.assert_array_equal(both.observation.color, alone.observation.color)
    np.testing.assert_array_equal(both.observation.height_m, alone.observation.height_m)
    nothing = fuse_views([away, behind], workspace)
    assert not nothing.valid.any() and not nothing.observation.height_m.any()


def test_camera_inside_the_workspace_box_still_fuses(workspace):
    # Below z_max the box is partly behind the camera: every pixel is a candidate.
    rng = np.random.default_rng(5)
    view = random_view(tiny_camera('low', LOOK_DOWN, [0.5013, 0.0021, 0.2]), rng)
    assert_fused_equal(fuse_views([view], workspace.scaled(8)),
                       reference_fusion([view], workspace.scaled(8)))


def test_moving_a_camera_moves_the_heightmap(workspace):
    size = workspace.pixel_size_m
    camera = tiny_camera('wrist', LOOK_DOWN, [0.5 + 0.3 * size, 0.0 + 0.3 * size, 0.6])
    depth = np.full((12, 16), 0.55, dtype=np.float32)
    color = np.full((12, 16, 3), 90, dtype=np.uint8)
    first = fuse_views([CameraView(camera, color, depth)], workspace)
    shift = pose_matrix([-3 * size, 2 * size, 0.0], [0.0, 0.0, 0.0, 1.0])
    moved = camera.with_parent_pose(shift, BASE)
    second = fuse_views([CameraView(moved, color, depth)], workspace)
    # -3 cells in x is +3 rows, +2 cells in y is -2 columns.
    np.testing.assert_array_equal(np.roll(first.valid, (3, -2), axis=(0, 1)), second.valid)
    assert abs(second.observation.height_m[second.valid] - 0.05).max() < 1e-6


def test_empty_view_list_is_rejected(workspace):
    with pytest.raises(ValueError, match='at least one'):
        fuse_views([], workspace)


# --- colour fusion -----------------------------------------------------------------------

def test_colour_is_the_mean_over_views_and_height_the_max(workspace):
    camera_a = tiny_camera('a', LOOK_DOWN, [0.5, 0.0, 0.6])
    camera_b = tiny_camera('b', LOOK_DOWN, [0.5, 0.0, 0.6])
    shape = (12, 16)
    view_a = CameraView(camera_a, np.full(shape + (3,), (10, 20, 30), dtype=np.uint8),
                        np.full(shape, 0.58, dtype=np.float32))
    view_b = CameraView(camera_b, np.full(shape + (3,), (11, 40, 201), dtype=np.uint8),
                        np.full(shape, 0.57, dtype=np.float32))
    fused = fuse_views([view_a, view_b], workspace)
    only_a = fuse_views([view_a], workspace)
    only_b = fuse_views([view_b], workspace)
    both = only_a.valid & only_b.valid
    assert both.sum() > 10 and (only_a.valid & ~only_b.valid).sum() > 10
    np.testing.assert_array_equal(fused.valid, only_a.valid | only_b.valid)
    np.testing.assert_array_equal(fused.observation.color[both],
                                  np.tile([11, 30, 116], (both.sum(), 1)))  # half rounds up
    np.testing.assert_allclose(fused.observation.height_m[both], 0.03, atol=1e-6)
    a_alone = only_a.valid & ~only_b.valid
    np.testing.assert_array_equal(fused.observation.color[a_alone],
                                  np.tile([10, 20, 30], (a_alone.sum(), 1)))
    np.testing.assert_allclose(fused.observation.height_m[a_alone], 0.02, atol=1e-6)


def test_colour_of_each_view_is_its_highest_point(workspace):
    camera = tiny_camera('down', LOOK_DOWN, [0.5, 0.0, 0.6], fx=20.0, fy=20.0)
    coarse = workspace.scaled(40)  # 2 x 2 cells: many pixels per cell
    depth = np.full((12, 16), 0.6, dtype=np.float32)
    color = np.zeros((12, 16, 3), dtype=np.uint8)
    color[..., 0] = 30
    depth[2, 3], color[2, 3] = 0.52, (250, 1, 2)  # one tall point in a corner cell
    fused = fuse_views([CameraView(camera, color, depth)], coarse)
    heights = fused.observation.height_m
    row, col = np.unravel_index(np.argmax(heights), heights.shape)
    assert abs(heights[row, col] - 0.08) < 1e-6
    assert tuple(fused.observation.color[row, col]) == (250, 1, 2)
    others = np.ones(coarse.shape, dtype=bool)
    others[row, col] = False
    assert np.all(fused.observation.color[others][:, 0] == 30)


# --- background filter -------------------------------------------------------------------

def test_background_filter_semantics():
    color = np.array([[[200, 10, 10], [200, 10, 10]], [[5, 8, 3], [40, 40, 40]]],
                     dtype=np.uint8)
    height = np.array([[0.001, 0.04], [0.04, 0.04]], dtype=np.float32)
    observation = Observation(color=color.copy(), height_m=height.copy())
    filtered = apply_background_filter(
        observation, BackgroundFilter(min_height_m=0.0025, min_value=10))
    keep = np.array([[False, True], [False, True]])
    np.testing.assert_array_equal(filtered.color, np.where(keep[..., None], color, 0))
    np.testing.assert_array_equal(filtered.height_m, np.where(keep, height, 0))
    np.testing.assert_array_equal(observation.color, color)  # the input is left alone
    np.testing.assert_array_equal(observation.height_m, height)
    untouched = apply_background_filter(observation, BackgroundFilter(0.0, 0.0))
    np.testing.assert_array_equal(untouched.color, color)
    np.testing.assert_array_equal(untouched.height_m, height)


@pytest.mark.parametrize('kwargs', [{'min_height_m': -0.001}, {'min_value': 256},
                                    {'min_value': -1}, {'min_height_m': float('nan')},
                                    {'min_height_m': True}, {'min_value': '10'},
                                    {'min_height_m': float('inf')}])
def test_bad_background_filter_is_rejected(kwargs):
    with pytest.raises(ValueError, match='BackgroundFilter'):
        BackgroundFilter(**kwargs)


def test_load_background_filter_default_config():
    background = load_background_filter()
    assert background == BackgroundFilter(min_height_m=0.0025, min_value=0.0)
    assert isinstance(background.min_value, float)


@pytest.mark.parametrize('text', [
    'background_filter: {min_height_m: 0.01}\n',
    'background_filter: {min_height_m: 0.01, min_value: 5, extra: 1}\n',
    'background_filter: {min_height_m: -1, min_value: 5}\n',
    'other: 1\n',
    'background_filter: [\n',
])
def test_load_background_filter_rejects_bad_files(tmp_path, text):
    path = tmp_path / 'perception.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match='perception.yaml'):
        load_background_filter(path)
    with pytest.raises(ValueError, match='missing.yaml'):
        load_background_filter(tmp_path / 'missing.yaml')


def test_load_background_filter_reads_a_file(tmp_path):
    path = tmp_path / 'perception.yaml'
    path.write_text('background_filter: {min_height_m: 0.004, min_value: 35}\n')
    assert load_background_filter(path) == BackgroundFilter(0.004, 35.0)


# --- input validation --------------------------------------------------------------------

def test_bad_images_are_rejected_naming_the_camera():
    camera = tiny_camera('cam_x', LOOK_DOWN, [0.5, 0.0, 0.6])
    color = np.zeros((12, 16, 3), dtype=np.uint8)
    depth = np.zeros((12, 16), dtype=np.float32)
    bad = [
        (np.zeros((12, 16, 4), dtype=np.uint8), depth),  # RGBA
        (np.zeros((12, 16), dtype=np.uint8), depth),  # mono
        (np.zeros((16, 12, 3), dtype=np.uint8), depth),  # transposed
        (color.astype(np.float32), depth),
        (color, np.zeros((12, 16), dtype=np.uint16)),  # 16UC1 millimetres
        (color, np.zeros((12, 16), dtype=np.float64)),
        (color, np.zeros((12, 15), dtype=np.float32)),
        (color, np.zeros((12, 16, 1), dtype=np.float32)),
        (color.tolist(), depth),
    ]
    for bad_color, bad_depth in bad:
        with pytest.raises(ValueError, match="'cam_x'"):
            CameraView(camera, bad_color, bad_depth)


def test_bad_views_and_poses_are_rejected(workspace):
    camera = tiny_camera('cam_y', LOOK_DOWN, [0.5, 0.0, 0.6])
    view = CameraView(camera, np.zeros((12, 16, 3), dtype=np.uint8),
                      np.zeros((12, 16), dtype=np.float32))
    with pytest.raises(ValueError, match='CameraModel'):
        CameraView('cam_y', view.color, view.depth_m)
    with pytest.raises(ValueError, match=r'views\[1\]'):
        fuse_views([view, (view.color, view.depth_m)], workspace)
    wrist = replace(camera, parent_frame='panda_hand')
    with pytest.raises(ValueError, match="'cam_y'.*panda_hand"):
        fuse_views([view, replace(view, camera=wrist)], workspace)
    skewed = camera.optical_in_parent.copy()
    skewed[:3, :3] *= 1.1
    with pytest.raises(ValueError, match="'cam_y'"):
        fuse_views([replace(view, camera=replace(camera, optical_in_parent=skewed))],
                   workspace)
    broken = camera.optical_in_parent.copy()
    broken[0, 3] = np.nan
    with pytest.raises(ValueError, match="'cam_y'"):
        fuse_views([replace(view, camera=replace(camera, optical_in_parent=broken))],
                   workspace)
    with pytest.raises(ValueError, match='BackgroundFilter'):
        fuse_views([view], workspace, background={'min_height_m': 0.01})
    with pytest.raises(ValueError, match='Workspace'):
        fuse_views([view], (0.25, 0.75, -0.25, 0.25))


def test_output_arrays_have_the_observation_contract(workspace):
    rng = np.random.default_rng(11)
    fused = fuse_views([random_view(oblique_camera(), rng)], workspace,
                       BackgroundFilter(min_height_m=0.01, min_value=20))
    obs = fused.observation
    assert obs.color.dtype == np.uint8 and obs.color.shape == workspace.shape + (3,)
    assert obs.height_m.dtype == np.float32 and obs.height_m.shape == workspace.shape
    assert fused.valid.dtype == np.bool_ and fused.valid.shape == workspace.shape
    assert np.all(np.isfinite(obs.height_m))
    assert obs.height_m.max() <= workspace.z_max - workspace.z_min
    with pytest.raises(ValueError, match='valid'):
        FusedHeightmap(obs, fused.valid.astype(np.uint8))
