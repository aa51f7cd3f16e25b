"""tvf_sim_bridge.sensor_model: a real RGB-D camera's faults added to rendered views."""

from dataclasses import replace

import numpy as np
import pytest

from tvf_perception.camera import load_calibration
from tvf_perception.config_files import package_config_path
from tvf_sim_bridge.oracle import oracle_action
from tvf_sim_bridge.sensor_model import (CalibrationError, load_sensor_model_config,
                                         rotation_from_vector, sensor_model_from_arguments,
                                         sensor_model_profiles, SensorModel, SensorModelConfig,
                                         stereo_noise_coefficient)
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.tools.evaluate import build_parser as evaluate_parser
from tvf_sim_bridge.tools.generate_demos import build_parser as demos_parser
from tvf_sim_bridge.world import SimWorld

SHAPE = (480, 640)
RANGE = (0.01, 10.0)


def flat_view(depth_m, color=(120, 100, 80)):
    return (np.broadcast_to(np.array(color, dtype=np.uint8), SHAPE + (3,)).copy(),
            np.full(SHAPE, depth_m, dtype=np.float32))


def test_d415_and_d435_coefficients_are_intels_figures():
    # REFERENCE.md section 9: 1.45 mm and 3.77 mm RMS at 1 m.
    d415, d435 = (load_sensor_model_config(name) for name in ('d415', 'd435'))
    assert d415.depth_sigma_m(1.0) == pytest.approx(1.45e-3, rel=0.01)
    assert d435.depth_sigma_m(1.0) == pytest.approx(3.77e-3, rel=0.01)
    assert d435.depth_sigma_m(0.5) == pytest.approx(0.94e-3, rel=0.01)
    assert stereo_noise_coefficient(0.05, 424.0, 0.08) == pytest.approx(
        d435.depth_noise_coefficient)


@pytest.mark.parametrize('distance_m', [0.5, 1.0])
def test_depth_noise_statistics_grow_with_the_square_of_the_distance(distance_m):
    config = replace(load_sensor_model_config('d435'), quantize_mm=False, seed=11)
    _, depth = SensorModel(config).apply(*flat_view(distance_m), RANGE)
    error = depth.astype(np.float64) - distance_m
    expected = 0.08 / (424.0 * 0.05) * distance_m ** 2  # Intel's RMS formula
    assert abs(error.mean()) < 0.02 * expected  # zero mean (307k samples)
    assert error.std() == pytest.approx(expected, rel=0.02)
    # Gaussian: about 68 % within one sigma.
    assert np.mean(np.abs(error) < expected) == pytest.approx(0.683, abs=0.01)


def test_16uc1_quantisation_gives_whole_millimetres():
    config = SensorModelConfig(quantize_mm=True)
    _, depth = SensorModel(config).apply(*flat_view(0.73449), RANGE)
    assert np.all(depth == np.float32(0.734))
    color, depth = flat_view(0.9)
    depth[0, :10] = np.nan
    depth[1, :10] = 70.0  # beyond 16 bits of millimetres: no data
    _, out = SensorModel(config).apply(color, depth, (0.01, 100.0))
    assert np.all(np.isnan(out[:2, :10])) and np.all(np.isfinite(out[2:]))


def test_holes_edges_and_the_left_band():
    config = SensorModelConfig(hole_fraction=0.05, hole_size_px=4, edge_dropout=1.0,
                               edge_jump_m=0.01, left_band_px=8, seed=2)
    color, depth = flat_view(0.9)
    depth[200:280, 300:380] = 0.85  # a box 5 cm nearer than the table
    _, out = SensorModel(config).apply(color, depth, RANGE)
    invalid = np.isnan(out)
    assert np.all(invalid[:, :8])
    # Every pixel on either side of the box's outline is dropped, its inside kept
    # (except for random holes).
    assert np.all(invalid[199:201, 310:370]) and np.all(invalid[279:281, 310:370])
    assert np.all(invalid[210:270, 299:301]) and np.all(invalid[210:270, 379:381])
    holes = invalid[:, 8:].copy()
    holes[195:285, 295:385] = False
    assert np.mean(holes) == pytest.approx(0.05, abs=0.01)
    assert np.array_equal(out[~invalid], depth[~invalid])  # no noise asked for


def test_flying_pixels_lie_between_the_two_sides():
    config = SensorModelConfig(edge_dropout=0.0, flying_pixel=1.0, seed=4)
    color, depth = flat_view(0.9)
    depth[:, 320:] = 0.8
    _, out = SensorModel(config).apply(color, depth, RANGE)
    edge = out[:, 319:321]
    assert np.all((edge >= 0.8 - 1e-6) & (edge <= 0.9 + 1e-6))
    assert np.mean(np.abs(edge - depth[:, 319:321]) > 1e-3) > 0.5
    assert np.array_equal(out[:, :318], depth[:, :318])


def test_colour_exposure_and_noise():
    color, depth = flat_view(0.9)
    out, _ = SensorModel(SensorModelConfig(exposure_gain=1.5)).apply(color, depth, RANGE)
    assert np.all(out == (180, 150, 120))
    out, _ = SensorModel(SensorModelConfig(color_noise_sigma=4.0, seed=1)).apply(
        color, depth, RANGE)
    assert np.std(out[..., 0].astype(float) - 120.0) == pytest.approx(4.0, rel=0.05)
    frames = SensorModel(SensorModelConfig(exposure_sigma=0.2, seed=1))
    means = [frames.apply(color, depth, RANGE)[0].mean() for _ in range(20)]
    assert np.std(means) > 5.0  # each frame its own exposure


def test_inputs_are_not_modified_and_the_same_seed_repeats():
    config = load_sensor_model_config('d4xx_combined', seed=5)
    color, depth = flat_view(0.9)
    depth[100:200, 100:200] = 0.8
    before = (color.copy(), depth.copy())
    first = SensorModel(config).apply(color, depth, RANGE)
    second = SensorModel(config).apply(color, depth, RANGE)
    other = SensorModel(replace(config, seed=6)).apply(color, depth, RANGE)
    assert np.array_equal(color, before[0]) and np.array_equal(depth, before[1],
                                                               equal_nan=True)
    assert np.array_equal(first[0], second[0])
    assert np.array_equal(first[1], second[1], equal_nan=True)
    assert not np.array_equal(first[1], other[1], equal_nan=True)


def test_calibration_error_moves_the_rendered_pose_by_its_size():
    cameras = load_calibration(package_config_path('tvf_sim_bridge', 'sim_cameras.yaml'))
    config = load_sensor_model_config('calib_1')
    (error,) = config.calibration_errors
    assert error.camera == 'left'
    assert np.linalg.norm(error.translation_m) == pytest.approx(0.01)
    assert np.linalg.norm(error.rotation_deg) == pytest.approx(1.0)
    model = SensorModel(config)
    for camera in cameras:
        mounted = model.render_camera(camera)
        relative = np.linalg.inv(camera.optical_in_parent) @ mounted.optical_in_parent
        if camera.name != 'left':
            assert mounted is camera
            continue
        angle = np.degrees(np.arccos((np.trace(relative[:3, :3]) - 1) / 2))
        assert angle == pytest.approx(1.0, abs=1e-6)
        assert np.linalg.norm(relative[:3, 3]) == pytest.approx(0.01)
    with pytest.raises(ValueError, match="unknown cameras \\['nowhere'\\]"):
        SensorModel(SensorModelConfig(calibration_errors=(CalibrationError('nowhere'),))
                    ).check_cameras([c.name for c in cameras])


def test_rotation_from_vector_is_a_rotation_by_its_length():
    rotation = rotation_from_vector([0.0, 0.0, np.pi / 2])
    assert np.allclose(rotation @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert np.allclose(rotation_from_vector([0.0, 0.0, 0.0]), np.eye(3))


@pytest.mark.parametrize('kwargs, message', [
    (dict(hole_fraction=1.5), 'hole_fraction'), (dict(depth_subpixel=-1.0), 'depth_subpixel'),
    (dict(seed=-1), 'seed'), (dict(hole_size_px=0), 'hole_size_px'),
    (dict(quantize_mm=1), 'quantize_mm'),
    (dict(calibration_errors=(CalibrationError('a'), CalibrationError('a'))), 'twice'),
])
def test_bad_configs_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SensorModelConfig(**kwargs)


def test_profiles_load_and_unknown_ones_are_named():
    for name in sensor_model_profiles():
        assert isinstance(load_sensor_model_config(name), SensorModelConfig)
    assert load_sensor_model_config('off') is None
    with pytest.raises(ValueError, match="unknown sensor model profile 'd999'"):
        load_sensor_model_config('d999')


def test_the_sensor_model_is_off_unless_asked_for():
    for parser, argv in ((evaluate_parser(), ['--policy', 'oracle', '--output', 'x']),
                         (demos_parser(), ['--output', 'x'])):
        args = parser.parse_args(argv)
        assert sensor_model_from_arguments(args) is None
        args = parser.parse_args(argv + ['--sensor-model', 'd435', '--sensor-seed', '3'])
        assert sensor_model_from_arguments(args) == load_sensor_model_config('d435', seed=3)
    spec = load_task('tower')
    with SimWorld(with_robot=False) as clean, SimWorld(
            with_robot=False, sensor_model=load_sensor_model_config('d4xx_combined')) as noisy:
        assert clean.sensor is None
        views = {}
        for name, world in (('clean', clean), ('noisy', noisy)):
            world.reset(spec, np.random.default_rng(3))
            views[name] = world.render_views(workspace_only=True)
        for exact, perturbed in zip(*views.values()):
            # The view carries the calibration's camera either way.
            assert np.array_equal(exact.camera.optical_in_parent,
                                  perturbed.camera.optical_in_parent)
            assert not np.array_equal(exact.depth_m, perturbed.depth_m, equal_nan=True)
        # Exact images: the same scene renders the same, frame after frame.
        again = clean.render_views(workspace_only=True)
        for first, second in zip(views['clean'], again):
            assert np.array_equal(first.depth_m, second.depth_m, equal_nan=True)


def test_frames_of_a_scene_at_rest_go_through_the_temporal_filter():
    spec = load_task('tower')
    with SimWorld(with_robot=False) as clean, SimWorld(
            with_robot=False, sensor_model=load_sensor_model_config('d435', seed=5)) as noisy:
        for world in (clean, noisy):
            world.reset(spec, np.random.default_rng(3))
        exact = clean.render_views(workspace_only=True)[0].depth_m
        errors = {}
        for frames in (1, 8):
            depth = noisy.render_views(workspace_only=True, frames=frames)[0].depth_m
            both = np.isfinite(exact) & np.isfinite(depth)
            errors[frames] = np.std((depth - exact)[both])
        # The median of eight frames: well under half a single frame's noise.
        assert errors[8] < 0.5 * errors[1]


def test_a_view_draws_its_faults_from_its_scene_and_camera():
    """Two worlds that reach the same scene draw the same faults however many captures each
    rendered before (the graph and tvf-evaluate see the same noise); another camera, another
    scene or a kinematic move draws other faults; a bad key is refused."""
    spec = load_task('tower')
    config = load_sensor_model_config('d4xx_combined', seed=4)
    with SimWorld(with_robot=False, sensor_model=config) as first, \
            SimWorld(with_robot=False, sensor_model=config) as second:
        for world in (first, second):
            world.reset(spec, np.random.default_rng(3))
        for _ in range(3):
            second.render_views(workspace_only=True)
        ours = first.render_views(workspace_only=True, frames=2)
        theirs = second.render_views(workspace_only=True, frames=2)
        for mine, other in zip(ours, theirs):
            assert np.array_equal(mine.depth_m, other.depth_m, equal_nan=True)
            assert np.array_equal(mine.color, other.color)
        # Each camera its own draws: the noise of camera 0 is not camera 1's.
        exact = [first.render_exact_view(i, workspace_only=True) for i in (0, 1)]
        noise = [first.sensor_view(view).depth_m - view.depth_m for view in exact]
        both = np.isfinite(noise[0]) & np.isfinite(noise[1])
        assert both.sum() > 1000 and not np.allclose(noise[0][both], noise[1][both])
        # The key a capture took is the key its faults come from, whenever they are drawn.
        key = first.noise_key
        second.reset(spec, np.random.default_rng(4))
        assert second.noise_key != key
        moved = second.sensor_view(exact[0], 1, key)
        assert np.array_equal(moved.depth_m, first.sensor_view(exact[0]).depth_m,
                              equal_nan=True)
        blocks, targets = first.block_poses(), first.target_poses()
        assert first.pick_and_place(oracle_action(blocks, targets, spec)).picked
        assert first.noise_key == (key[0], 1, 0)
        with pytest.raises(ValueError, match='must be an integer >= 0'):
            first.sensor.reseed((1, -2))


def test_refining_the_calibration_moves_the_views_not_the_cameras():
    """A camera mounted 1 cm sideways off its calibration: the world's refinement (the
    perception node's refine service on the sim scene) finds it on the blocks, corrects its
    calibration, and the fused map comes closer to the exact one; the camera still renders
    from where it is mounted."""
    spec = load_task('pallet')
    calibration = {camera.name: camera for camera in load_calibration(
        package_config_path('tvf_sim_bridge', 'sim_cameras.yaml'))}
    left = calibration['left']
    shift = tuple(left.optical_in_parent[:3, :3].T @ np.array([0.01, 0.0, 0.0]))
    # Exact images from a camera mounted off its calibration.
    error = CalibrationError('left', translation_m=shift)
    sideways = SensorModelConfig(calibration_errors=(error,))
    with SimWorld(with_robot=False) as exact, \
            SimWorld(with_robot=False, sensor_model=sideways) as world:
        for each in (exact, world):
            each.reset(spec, np.random.default_rng(1))
        truth = exact.observe().observation.height_m
        before = world.observe().observation.height_m
        mounted = world.sensor.render_camera(world.cameras[1])
        checks = world.refine_calibration()
        assert [check.level for check in checks] == ['ok', 'warn', 'ok']
        # Mounted 1 cm further along x, it puts the blocks 1 cm short: moved back by +1 cm.
        assert checks[1].horizontal_m == pytest.approx((0.01, 0.0), abs=0.002)
        after = world.observe().observation.height_m
        assert not np.array_equal(world.cameras[1].optical_in_parent, left.optical_in_parent)
        assert np.array_equal(world._mounted[1].optical_in_parent, mounted.optical_in_parent)
        wrong = lambda height: np.count_nonzero(np.abs(height - truth) > 0.01)  # noqa: E731
        assert wrong(after) < 0.5 * wrong(before)
