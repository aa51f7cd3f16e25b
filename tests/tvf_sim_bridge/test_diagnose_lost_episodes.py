"""bench/diagnose_lost_episodes.py: a placed block's error against its nearest target and the
tolerance it misses (the runs themselves are the bench's)."""

import math
import runpy

import numpy as np
import pytest


@pytest.fixture(scope='module')
def bench(repo_root):
    return runpy.run_path(str(repo_root / 'bench' / 'diagnose_lost_episodes.py'))


TARGETS = np.array([[0.5, 0.0, 0.02, 0.3], [0.5, 0.0, 0.06, 0.3], [0.6, 0.1, 0.02, 0.3]])


def test_a_block_is_compared_with_the_target_of_its_own_layer(bench):
    error = bench['placement_error']([0.503, 0.004, 0.0605, 0.3 + math.radians(100)], TARGETS)
    assert error['xy_mm'] == pytest.approx(5.0)
    assert error['z_mm'] == pytest.approx(0.5)
    # 100 degrees is 10 degrees past a quarter turn of the cube.
    assert error['yaw_deg'] == pytest.approx(10.0)
    error = bench['placement_error']([0.6, 0.1, 0.02, 0.3 - math.radians(50)], TARGETS)
    assert error['xy_mm'] == pytest.approx(0.0) and error['yaw_deg'] == pytest.approx(40.0)


def test_the_missed_tolerance_is_named_in_order(bench):
    missed = bench['missed_tolerance']
    assert missed({'xy_mm': 9.9, 'z_mm': -4.9, 'yaw_deg': 14.9}) == ''
    assert missed({'xy_mm': 10.5, 'z_mm': 9.0, 'yaw_deg': 40.0}) == 'xy'
    assert missed({'xy_mm': 2.0, 'z_mm': -6.0, 'yaw_deg': 40.0}) == 'z'
    assert missed({'xy_mm': 2.0, 'z_mm': 1.0, 'yaw_deg': -15.5}) == 'yaw'


def test_the_table_says_which_seeds_it_read(bench):
    assert bench['seeds_kind'](0) == "the results tables' test seeds"
    assert bench['seeds_kind'](1000) == 'validation'
