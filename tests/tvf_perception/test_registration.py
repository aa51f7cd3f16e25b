"""tvf_perception.registration: cameras registered against each other on the blocks' tops.

The scenes are point clouds built by hand: the table and the tops of a few blocks (one of
them on another), sampled anew for every camera, about as densely as a depth camera at a
metre samples them, with noise; a camera off its calibration has its points shifted."""

import math

import numpy as np
import pytest

from tvf_perception import registration
from tvf_perception.registration import (pair_shift, register_cameras, RegistrationConfig,
                                         shift_matrix)

BLOCKS = [(0.45, -0.08, 0.04), (0.52, 0.05, 0.04), (0.58, -0.02, 0.08), (0.42, 0.10, 0.04)]
HALF = 0.02


def camera_points(seed, shift_m=(0.0, 0.0), spacing_m=0.002, noise_m=0.002):
    """(3, N) points of the scene as one camera puts them: the table and the blocks' tops,
    about one point per `spacing_m` square, heights with `noise_m` of noise, shifted."""
    rng = np.random.default_rng(seed)
    parts = []
    count = int((0.5 / spacing_m) ** 2)
    parts.append(np.stack([rng.uniform(0.25, 0.75, count), rng.uniform(-0.25, 0.25, count),
                           np.zeros(count)]))
    for x, y, top in BLOCKS:
        n = int((2 * HALF / spacing_m) ** 2)
        parts.append(np.stack([rng.uniform(x - HALF, x + HALF, n),
                               rng.uniform(y - HALF, y + HALF, n), np.full(n, top)]))
    points = np.concatenate(parts, axis=1)
    points[2] += rng.normal(0.0, noise_m, points.shape[1])
    points[0] += shift_m[0]
    points[1] += shift_m[1]
    return points


def by_name(results):
    return {result.camera: result for result in results}


def test_the_camera_that_is_off_gets_the_correction_and_the_others_agree(workspace):
    results = by_name(register_cameras(
        {'front': camera_points(1), 'left': camera_points(2, (0.006, -0.004)),
         'right': camera_points(3)}, workspace))
    left = results['left']
    assert not left.in_reference and "'left': off front, right by" in left.message
    # The correction undoes the offset to a fraction of a 2 mm cell.
    assert left.correction_m == pytest.approx((-0.006, 0.004), abs=0.0005)
    for name in ('front', 'right'):
        assert results[name].in_reference and results[name].correction_m == (0.0, 0.0)
        assert results[name].shifts_m['left'] == pytest.approx((0.006, -0.004), abs=0.0005)


def test_exact_cameras_all_agree(workspace):
    results = register_cameras({name: camera_points(seed) for seed, name in
                                enumerate(('front', 'left', 'right'))}, workspace)
    assert all(result.in_reference for result in results)
    assert all(math.hypot(*shift) < 0.001 for r in results for shift in r.shifts_m.values())


def test_two_cameras_that_disagree_cannot_say_which_one_is_off(workspace):
    results = register_cameras({'front': camera_points(1),
                                'left': camera_points(2, (0.008, 0.0))}, workspace)
    assert all(result.correction_m is None for result in results)
    assert all('cannot tell which one is off' in result.message for result in results)
    assert results[0].shifts_m['left'] == pytest.approx((0.008, 0.0), abs=0.0005)


def test_a_camera_without_objects_is_not_registered_and_says_why(workspace):
    table_only = camera_points(4)
    table_only = table_only[:, table_only[2] < 0.01]
    results = by_name(register_cameras(
        {'front': camera_points(1), 'left': table_only, 'right': camera_points(3)}, workspace))
    assert results['left'].correction_m is None
    assert 'fewer than 150' in results['left'].message
    assert results['front'].in_reference and results['right'].in_reference


def test_maps_of_different_scenes_do_not_correlate(workspace):
    global BLOCKS
    config = RegistrationConfig()
    first, _ = registration._height_map(camera_points(1), workspace, config)
    scene, BLOCKS = BLOCKS, [(0.70, 0.20, 0.04)]
    try:
        other, _ = registration._height_map(camera_points(2), workspace, config)
    finally:
        BLOCKS = scene
    shift, score = pair_shift(first, other, config)
    assert shift is None and score < config.min_correlation


def test_a_shift_matrix_moves_points_sideways_only():
    matrix = shift_matrix((0.01, -0.02))
    assert matrix @ np.array([0.5, 0.1, 0.04, 1.0]) == pytest.approx([0.51, 0.08, 0.04, 1.0])


@pytest.mark.parametrize('field, value', [('grid_m', 0.0), ('max_shift_m', -1.0),
                                          ('min_object_cells', 0), ('agree_m', float('nan')),
                                          ('grid_m', True), ('min_correlation', 'high')])
def test_bad_settings_are_refused_in_one_line(field, value):
    with pytest.raises(ValueError, match=f'RegistrationConfig.{field} must be'):
        RegistrationConfig(**{field: value})
