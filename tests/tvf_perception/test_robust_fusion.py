"""Robust fusion and the calibration self-check on constructed scenes seen through the sensor
model: a stand with blocks on it, noisy depth, holes, a camera off its calibration."""

from dataclasses import replace
import runpy

import numpy as np
import pytest
import yaml

from tvf_perception.calibration_check import (check_views, ERROR, OK, refine_camera,
                                              table_residual_m, WARN, write_refined_calibration)
from tvf_perception.camera import load_calibration
from tvf_perception.config_files import package_config_path
from tvf_perception.fusion import (CameraView, fuse_views, load_background_filter,
                                   load_robust_fusion, RobustFusionConfig)
from tvf_perception.table_plane import fit_table_plane, TablePlaneConfig
from tvf_perception.workspace import load_workspace
from tvf_sim_bridge.sensor_model import CalibrationError, load_sensor_model_config, SensorModel

SIM_CALIBRATION = package_config_path('tvf_sim_bridge', 'sim_cameras.yaml')
STAND_TOP_M = 0.005
# (name, x, y, height of the top) of the constructed scene's boxes; the stand is a 10 x 10
# cm tile, one block stands on it and two are stacked on the table.
BLOCK_TOPS = {'on_stand': (0.45, 0.05, STAND_TOP_M + 0.04), 'stack': (0.60, -0.10, 0.08),
              'single': (0.38, -0.12, 0.04)}


@pytest.fixture(scope='module')
def renderer(repo_root):
    return runpy.run_path(str(repo_root / 'bench' / 'bench_fusion.py'))


@pytest.fixture(scope='module')
def scene(renderer):
    box = renderer['Box']
    stand = box(0.45, 0.05, 0.0, 0.10, 0.10, STAND_TOP_M, (115, 120, 128))
    boxes = [stand]
    for x, y, top in BLOCK_TOPS.values():
        # A box from the table up to the block's top (what the cameras see of a stack).
        boxes.append(box(x, y, 0.4, 0.04, 0.04, top, (230, 25, 25)))
    return boxes


@pytest.fixture(scope='module')
def workspace():
    return load_workspace(robot='panda')  # sim_cameras.yaml's arm


@pytest.fixture(scope='module')
def cameras():
    return load_calibration(SIM_CALIBRATION)


def render(renderer, cameras, scene, sensor=None):
    """Views of `scene` by `cameras`, each rendered from where the sensor model mounts it
    and carrying the calibration's camera; with the sensor's faults on the images."""
    views = []
    for camera in cameras:
        mounted = camera if sensor is None else sensor.render_camera(camera)
        exact = renderer['render_view'](mounted, scene)
        color, depth = exact.color, exact.depth_m
        if sensor is not None:
            color, depth = sensor.apply(color, depth, camera.depth_range_m)
        views.append(CameraView(camera=camera, color=color, depth_m=depth))
    return views


def tilt_error(camera, degrees=1.0):
    """The camera rotated about its optical x axis, which is horizontal for the sim cameras:
    the table it sees tilts by `degrees`."""
    assert abs(camera.optical_in_parent[2, 0]) < 1e-6  # optical x is horizontal
    return CalibrationError(camera.name, rotation_deg=(degrees, 0.0, 0.0))


def lift_error(camera, metres=0.01):
    """The camera mounted `metres` higher than calibrated."""
    up_in_optical = camera.optical_in_parent[:3, :3].T @ np.array([0.0, 0.0, metres])
    return CalibrationError(camera.name, translation_m=tuple(up_in_optical))


def noisy_sensor(*errors, seed=0):
    """D435 noise, 16UC1, holes and edge effects, colour noise, and `errors`."""
    config = load_sensor_model_config('d4xx_combined', seed=seed)
    return SensorModel(replace(config, calibration_errors=tuple(errors)))


def cell(workspace, x, y):
    return workspace.world_to_pixel(x, y)


def table_cells(workspace, scene, margin_m=0.03):
    """Cells at least `margin_m` from every box (plain table for every camera)."""
    rows, cols = np.mgrid[0:workspace.rows, 0:workspace.cols]
    x, y = workspace.pixel_to_world(rows, cols)
    far = np.ones(workspace.shape, dtype=bool)
    for box in scene:
        reach = 0.5 * max(box.size_x, box.size_y) * np.sqrt(2) + margin_m
        far &= np.hypot(x - box.x, y - box.y) > reach
    return far


def stand_cells(workspace):
    """Cells of the stand tile (10 x 10 cm), less a 1 cm rim and the block on it."""
    rows, cols = np.mgrid[0:workspace.rows, 0:workspace.cols]
    x, y = workspace.pixel_to_world(rows, cols)
    tile = (np.abs(x - 0.45) < 0.04) & (np.abs(y - 0.05) < 0.04)
    block = (np.abs(x - 0.45) < 0.03) & (np.abs(y - 0.05) < 0.03)  # the yawed 4 cm block
    return tile & ~block


def test_filter_keeps_the_blocks_and_the_stand_and_drops_a_noisy_tilted_table(
        renderer, cameras, scene, workspace):
    background = load_background_filter()
    sensor = noisy_sensor(tilt_error(cameras[1]), seed=1)
    views = render(renderer, cameras, scene, sensor)
    robust = fuse_views(views, workspace, background, load_robust_fusion())
    exact = fuse_views(views, workspace, background)
    table = table_cells(workspace, scene)
    # The exact fusion keeps the noise and the tilted table (the failure this fixes) ...
    assert np.mean(exact.observation.height_m[table] > 0) > 0.3
    # ... the robust one drops them,
    height = robust.observation.height_m
    assert np.mean(height[table] > 0) < 0.002
    assert np.all(robust.observation.color[table & (height == 0)] == 0)
    # keeps every block at its height,
    for name, (x, y, top) in BLOCK_TOPS.items():
        row, col = cell(workspace, x, y)
        assert height[row, col] == pytest.approx(top, abs=0.003), name
    # and the stand around the block on it.
    stand = stand_cells(workspace)
    assert np.mean(height[stand] > 0) > 0.9
    assert np.median(height[stand]) == pytest.approx(STAND_TOP_M, abs=0.0015)
    assert [report.camera for report in robust.cameras if report.used] == \
        ['front', 'left', 'right']
    assert robust.cameras[1].plane.tilt_deg == pytest.approx(1.0, abs=0.1)


def true_heights(workspace, scene, offsets):
    """The scene's true height at points of every cell (offsets in cells from its centre)."""
    rows, cols = np.mgrid[0:workspace.rows, 0:workspace.cols]
    heights = []
    for d_row, d_col in offsets:
        x, y = workspace.pixel_to_world(rows + d_row, cols + d_col)
        height = np.zeros(workspace.shape)
        for box in scene:
            cos, sin = np.cos(box.yaw), np.sin(box.yaw)
            local_x = cos * (x - box.x) + sin * (y - box.y)
            local_y = -sin * (x - box.x) + cos * (y - box.y)
            inside = (np.abs(local_x) <= box.size_x / 2) & (np.abs(local_y) <= box.size_y / 2)
            height = np.where(inside, np.maximum(height, box.size_z), height)
        heights.append(height)
    return np.stack(heights)


def test_robust_fusion_of_exact_views_is_as_right_as_the_exact_fusion(
        renderer, cameras, scene, workspace):
    background = load_background_filter()
    views = render(renderer, cameras, scene)
    exact = fuse_views(views, workspace, background).observation
    robust = fuse_views(views, workspace, background, load_robust_fusion()).observation
    for name, (x, y, top) in BLOCK_TOPS.items():
        row, col = cell(workspace, x, y)
        assert robust.height_m[row, col] == pytest.approx(exact.height_m[row, col], abs=1e-4)
    # Cells that no box edge crosses (the same true height at the centre and a cell beyond
    # each corner) have one right answer; both fusions must give it.
    truth = true_heights(workspace, scene, [(0, 0)] + [(a, b) for a in (-1, 1)
                                                       for b in (-1, 1)])
    clear = np.all(truth == truth[0], axis=0)
    for fused in (exact, robust):
        assert np.mean((fused.height_m[clear] > 0) == (truth[0][clear] > 0)) > 0.995
        assert np.median(np.abs(fused.height_m[clear] - truth[0][clear])) < 1e-4
    # Across the edges, the two differ in few cells.
    differ = np.count_nonzero((exact.height_m > 0) != (robust.height_m > 0))
    assert differ <= 0.2 * np.count_nonzero(exact.height_m > 0)


def test_a_flying_pixel_seen_by_one_camera_is_outvoted(renderer, cameras, scene, workspace):
    views = render(renderer, cameras, scene)
    target = cell(workspace, 0.55, 0.15)  # plain table
    front = views[0]
    depth = front.depth_m.copy()
    pose, k = front.camera.optical_in_base(), front.camera.intrinsics
    # The front camera's pixels whose rays cross 5 cm above that cell read that depth.
    v, u = np.mgrid[0:k.height, 0:k.width]
    rays = pose[:3, :3] @ np.stack([(u.ravel() - k.cx) / k.fx, (v.ravel() - k.cy) / k.fy,
                                    np.ones(u.size)])  # unit optical z: the parameter is depth
    flying_depth = (0.05 - pose[2, 3]) / rays[2]
    points = pose[:3, 3][:, None] + rays * flying_depth
    rows, cols = workspace.world_to_pixel(points[0], points[1])
    hit = (rows == target[0]) & (cols == target[1])
    assert hit.sum() >= 2
    depth.ravel()[hit] = flying_depth[hit]
    views[0] = CameraView(front.camera, front.color, depth)
    config = load_robust_fusion()
    fused = fuse_views(views, workspace, load_background_filter(), config).observation
    assert fused.height_m[target] == 0.0
    alone = fuse_views(views[:1], workspace, load_background_filter(),
                       replace(config, min_neighbors=0)).observation
    assert alone.height_m[target] > 0.02  # only the other cameras outvote it


@pytest.mark.parametrize('blind', ['all_nan', 'one_value', 'covered_lens'])
def test_a_camera_that_sees_no_table_is_named_and_skipped(renderer, cameras, scene,
                                                          workspace, blind):
    background, config = load_background_filter(), load_robust_fusion()
    views = render(renderer, cameras, scene, noisy_sensor(seed=2))
    left = views[1]
    depth = {'all_nan': np.full_like(left.depth_m, np.nan),
             'one_value': np.full_like(left.depth_m, 0.9),
             'covered_lens': np.full_like(left.depth_m, 0.012)}[blind]
    with_blind = views[:1] + [CameraView(left.camera, left.color, depth)] + views[2:]
    fused = fuse_views(with_blind, workspace, background, config)
    assert [report.camera for report in fused.skipped] == ['left']
    assert fused.skipped[0].message
    without = fuse_views(views[:1] + views[2:], workspace, background, config)
    assert np.array_equal(fused.observation.height_m, without.observation.height_m)
    assert np.array_equal(fused.observation.color, without.observation.color)
    row, col = cell(workspace, *BLOCK_TOPS['stack'][:2])
    assert fused.observation.height_m[row, col] == pytest.approx(0.08, abs=0.003)


def test_every_camera_blind_gives_an_empty_map_and_names_them(cameras, workspace):
    views = [CameraView(camera, np.zeros((480, 640, 3), dtype=np.uint8),
                        np.full((480, 640), np.nan, dtype=np.float32)) for camera in cameras]
    fused = fuse_views(views, workspace, load_background_filter(), load_robust_fusion())
    assert [report.camera for report in fused.skipped] == ['front', 'left', 'right']
    assert not fused.valid.any() and not fused.observation.height_m.any()


def test_table_plane_fit_recovers_a_tilted_plane_and_refuses_a_wall():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0.25, 0.75, 20000), rng.uniform(-0.25, 0.25, 20000)
    slope = np.tan(np.radians(1.0))
    z = slope * (x - 0.5) + 0.004 + rng.normal(0, 0.003, x.size)
    z[:2000] += 0.04  # blocks
    plane = fit_table_plane(np.stack([x, y, z]), (0.5, 0.0))
    assert plane.tilt_deg == pytest.approx(1.0, abs=0.05)
    assert plane.offset_m == pytest.approx(0.004, abs=3e-4)
    assert plane.residual_m == pytest.approx(0.003, rel=0.15)
    wall = np.stack([np.full(x.size, 0.5), y, rng.uniform(-0.03, 0.03, x.size)])
    assert fit_table_plane(wall, (0.5, 0.0)) is None
    assert fit_table_plane(np.zeros((3, 10)), (0.5, 0.0)) is None
    with pytest.raises(ValueError, match='inlier_bands_m'):
        TablePlaneConfig(inlier_bands_m=())
    with pytest.raises(ValueError, match='min_neighbors'):
        RobustFusionConfig(min_neighbors=9)


# --- calibration self-check -------------------------------------------------------------
def test_self_check_is_quiet_on_an_exact_calibration(renderer, cameras, scene, workspace):
    checks = check_views(render(renderer, cameras, scene, noisy_sensor(seed=3)), workspace)
    assert [check.level for check in checks] == [OK, OK, OK]
    assert all(check.tilt_deg < 0.1 and abs(check.height_offset_m) < 0.002
               for check in checks)


@pytest.mark.parametrize('error', ['tilt', 'lift'])
def test_self_check_names_the_camera_and_refinement_relevels_it(renderer, cameras, scene,
                                                                workspace, tmp_path, error):
    left = cameras[1]
    sensor = noisy_sensor(tilt_error(left) if error == 'tilt' else lift_error(left), seed=4)
    views = render(renderer, cameras, scene, sensor)
    checks = check_views(views, workspace)
    assert [check.level for check in checks] == [OK, WARN, OK]
    assert "camera 'left'" in checks[1].message
    if error == 'tilt':
        assert checks[1].tilt_deg == pytest.approx(1.0, abs=0.1)
        assert abs(checks[1].height_offset_m) < 0.003
    else:
        assert checks[1].tilt_deg < 0.1
        assert checks[1].height_offset_m == pytest.approx(-0.01, abs=0.0015)

    refined = refine_camera(left, checks[1], workspace.frame_id)
    before = table_residual_m(views[1], workspace)
    after = table_residual_m(CameraView(refined, views[1].color, views[1].depth_m), workspace)
    noise = table_residual_m(views[0], workspace)  # an exactly calibrated camera's
    assert before > 2 * noise
    assert after < 1.2 * max(noise, table_residual_m(views[2], workspace))

    path = tmp_path / 'cameras.yaml'
    original = SIM_CALIBRATION.read_text()
    path.write_text(original)
    backup = write_refined_calibration(path, {'left': refined})
    assert backup.read_text() == original
    reloaded = {camera.name: camera for camera in load_calibration(path)}
    assert np.allclose(reloaded['left'].optical_in_parent, refined.optical_in_parent,
                       atol=1e-8)
    for camera in (cameras[0], cameras[2]):
        assert np.allclose(reloaded[camera.name].optical_in_parent, camera.optical_in_parent)
    assert yaml.safe_load(path.read_text())['cameras'][1]['image_width'] == 640
    rechecked = check_views([CameraView(reloaded[view.camera.name], view.color, view.depth_m)
                             for view in views], workspace)
    assert [check.level for check in rechecked] == [OK, OK, OK]


def shift_error(camera, x_m, y_m):
    """The camera mounted (x_m, y_m) away sideways in the base frame from its calibration."""
    in_optical = camera.optical_in_parent[:3, :3].T @ np.array([x_m, y_m, 0.0])
    return CalibrationError(camera.name, translation_m=tuple(in_optical))


def test_self_check_finds_a_sideways_shift_on_the_blocks_and_refinement_undoes_it(
        renderer, cameras, scene, workspace):
    left = cameras[1]
    views = render(renderer, cameras, scene, noisy_sensor(shift_error(left, 0.008, -0.006),
                                                          seed=5))
    checks = check_views(views, workspace)
    # The table cannot show it: tilt and height are fine, the blocks are not.
    assert checks[1].tilt_deg < 0.15 and abs(checks[1].height_offset_m) < 0.002
    assert [check.level for check in checks] == [OK, WARN, OK]
    assert "camera 'left': off front, right by" in checks[1].message
    # Mounted 8 mm, -6 mm from its calibration, the camera puts the blocks -8, +6 mm off
    # where they are: the correction moves them back.
    assert checks[1].horizontal_m == pytest.approx((0.008, -0.006), abs=0.002)
    assert checks[0].horizontal_m is None and checks[2].horizontal_m is None

    refined = refine_camera(left, checks[1], workspace.frame_id)
    rechecked = check_views([CameraView(refined if view.camera.name == 'left' else view.camera,
                                        view.color, view.depth_m) for view in views], workspace)
    assert [check.level for check in rechecked] == [OK, OK, OK]
    assert 'agrees with' in rechecked[1].message


def test_self_check_without_blocks_leaves_the_horizontal_part_alone(renderer, cameras,
                                                                    workspace):
    table = [renderer['Box'](0.45, 0.05, 0.0, 0.10, 0.10, STAND_TOP_M, (115, 120, 128))]
    left = cameras[1]
    views = render(renderer, cameras, table, noisy_sensor(shift_error(left, 0.008, 0.0),
                                                          seed=6))
    checks = check_views(views, workspace)
    assert [check.level for check in checks] == [OK, OK, OK]
    assert all('fewer than' in check.message and check.horizontal_m is None
               for check in checks)


def test_self_check_reports_a_camera_without_a_table_as_an_error(cameras, workspace):
    view = CameraView(cameras[0], np.zeros((480, 640, 3), dtype=np.uint8),
                      np.full((480, 640), 0.9, dtype=np.float32))
    (check,) = check_views([view], workspace)
    assert check.level == ERROR and "camera 'front'" in check.message
    with pytest.raises(ValueError, match='without a table plane'):
        refine_camera(cameras[0], check, workspace.frame_id)


def test_write_refined_calibration_refuses_unknown_cameras(cameras, tmp_path):
    path = tmp_path / 'cameras.yaml'
    path.write_text(SIM_CALIBRATION.read_text())
    with pytest.raises(ValueError, match="no camera entries named \\['wrist'\\]"):
        write_refined_calibration(path, {'wrist': replace(cameras[0], name='wrist')})
    assert path.read_text() == SIM_CALIBRATION.read_text()
    assert not list(tmp_path.glob('*.bak'))
