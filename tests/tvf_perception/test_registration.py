"""tvf_perception.registration: cameras registered against each other on the blocks' tops.

The scenes are point clouds built by hand: the table and the tops of a few blocks (one of
them on another), sampled anew for every camera, as overhead cameras see them."""

import math

import numpy as np
import pytest

from tvf_perception.registration import PlanarMotion, register_cameras, RegistrationConfig

BLOCKS = [(0.45, -0.08, 0.04), (0.52, 0.05, 0.04), (0.58, -0.02, 0.08), (0.42, 0.10, 0.04)]
HALF = 0.02


def camera_points(seed, moved=PlanarMotion((0.0, 0.0), 0.0, (0.5, 0.0)), spacing_m=0.0015):
    """(3, N) points of the scene as one camera puts them: the table and the blocks' tops,
    about one point per `spacing_m` square, with 0.5 mm of noise, moved by `moved`."""
    rng = np.random.default_rng(seed)
    parts = []
    count = int((0.5 / spacing_m) ** 2)
    table = np.stack([rng.uniform(0.25, 0.75, count), rng.uniform(-0.25, 0.25, count),
                      np.zeros(count)])
    parts.append(table)
    for x, y, top in BLOCKS:
        n = int((2 * HALF / spacing_m) ** 2)
        parts.append(np.stack([rng.uniform(x - HALF, x + HALF, n),
                               rng.uniform(y - HALF, y + HALF, n), np.full(n, top)]))
    points = np.concatenate(parts, axis=1)
    points[2] += rng.normal(0.0, 0.0005, points.shape[1])
    points[:2] = moved.apply_xy(points[:2].T).T
    return points


def by_name(results):
    return {result.camera: result for result in results}


def test_the_camera_that_is_off_gets_the_correction_and_the_others_agree(workspace):
    off = PlanarMotion((0.006, -0.004), 0.0, (0.5, 0.0))
    results = by_name(register_cameras(
        {'front': camera_points(1), 'left': camera_points(2, off), 'right': camera_points(3)},
        workspace))
    left = results['left']
    assert not left.in_reference and 'off the others' in left.message
    # The correction undoes the offset to within about a millimetre (a top map cell is 2 mm).
    assert left.correction.shift_m == pytest.approx((-0.006, 0.004), abs=0.0015)
    for name in ('front', 'right'):
        assert results[name].in_reference and results[name].correction.shift_norm_m == 0.0
        onto_left = results[name].motions['left'].shift_m
        assert onto_left == pytest.approx((0.006, -0.004), abs=0.0015)


def test_exact_cameras_all_agree(workspace):
    results = register_cameras({name: camera_points(seed) for seed, name in
                                enumerate(('front', 'left', 'right'))}, workspace)
    assert all(result.in_reference for result in results)
    assert all(m.shift_norm_m < 0.0015 for r in results for m in r.motions.values())


def test_two_cameras_that_disagree_cannot_say_which_one_is_off(workspace):
    off = PlanarMotion((0.008, 0.0), 0.0, (0.5, 0.0))
    results = register_cameras({'front': camera_points(1), 'left': camera_points(2, off)},
                               workspace)
    assert all(result.correction is None for result in results)
    assert all('cannot tell which one is off' in result.message for result in results)
    assert results[0].motions['left'].shift_m == pytest.approx((0.008, 0.0), abs=0.0015)


def test_a_camera_without_objects_is_not_registered_and_says_why(workspace):
    table_only = camera_points(4)
    table_only = table_only[:, table_only[2] < 0.01]
    results = by_name(register_cameras(
        {'front': camera_points(1), 'left': table_only, 'right': camera_points(3)}, workspace))
    assert results['left'].correction is None
    assert 'fewer than 200' in results['left'].message
    assert results['front'].in_reference and results['right'].in_reference


def test_a_turn_is_found_when_asked_for_and_the_objects_spread_wide(workspace):
    global BLOCKS
    wide, BLOCKS = BLOCKS, [(0.32, -0.18, 0.04), (0.68, -0.18, 0.04), (0.32, 0.18, 0.04),
                            (0.68, 0.18, 0.04), (0.5, 0.0, 0.08)]
    try:
        off = PlanarMotion((0.003, 0.0), 1.0, (0.5, 0.0))
        config = RegistrationConfig(max_yaw_deg=2.0)
        results = by_name(register_cameras(
            {'front': camera_points(1), 'left': camera_points(2, off),
             'right': camera_points(3)}, workspace, config))
    finally:
        BLOCKS = wide
    correction = results['left'].correction
    assert correction.yaw_deg == pytest.approx(-1.0, abs=0.15)
    # Composed with the offset, the correction leaves the blocks within 1 mm.
    corners = np.array([[0.32, -0.18], [0.68, 0.18], [0.5, 0.0]])
    back = correction.apply_xy(off.apply_xy(corners))
    assert np.abs(back - corners).max() < 0.001


def test_a_motion_and_its_inverse_and_another_pivot_are_the_same_motion():
    motion = PlanarMotion((0.01, -0.02), 3.0, (0.5, 0.1))
    points = np.array([[0.3, 0.2], [0.7, -0.1]])
    assert motion.inverse().apply_xy(motion.apply_xy(points)) == pytest.approx(points)
    assert motion.about((0.0, 0.0)).apply_xy(points) == pytest.approx(motion.apply_xy(points))
    turn = math.radians(3)
    assert motion.matrix()[:2, :2] == pytest.approx(
        np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]]))


@pytest.mark.parametrize('field, value', [('grid_m', 0.0), ('max_shift_m', -1.0),
                                          ('max_yaw_deg', -0.5), ('min_object_cells', 0),
                                          ('agree_shift_m', float('nan')), ('grid_m', True)])
def test_bad_settings_are_refused_in_one_line(field, value):
    with pytest.raises(ValueError, match=f'RegistrationConfig.{field} must be'):
        RegistrationConfig(**{field: value})
