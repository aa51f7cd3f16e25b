"""The configuration checks every config dataclass uses: one-line ValueErrors naming the
field, nothing accepted that is not what the field says."""

import math

import pytest

from tvf_executor.execution import ExecutorConfig
from tvf_perception.calibration_check import SelfCheckConfig
from tvf_perception.fusion import BackgroundFilter, RobustFusionConfig
from tvf_perception.table_plane import TablePlaneConfig
from tvf_perception.temporal_filter import TemporalFilterConfig
from tvf_perception.validation import (require_bool, require_nonnegative_float, require_number,
                                       require_odd_int, require_positive_float,
                                       require_positive_int)
from tvf_planner.runtime.planning_loop import GoalTest, HeightConfig


@pytest.mark.parametrize('value', [1, 3, 100])
def test_positive_ints_pass(value):
    require_positive_int('k', value)


@pytest.mark.parametrize('value', [0, -1, 1.0, True, '2', None])
def test_positive_int_refuses_what_is_not_a_positive_int(value):
    with pytest.raises(ValueError, match=r'^k must be an integer >= 1, got '):
        require_positive_int('k', value)


def test_odd_int_refuses_an_even_window():
    require_odd_int('window', 5)
    with pytest.raises(ValueError, match='window must be odd'):
        require_odd_int('window', 4)


@pytest.mark.parametrize('value', [0, -0.1, math.inf, math.nan, False, '0.1'])
def test_positive_float_refuses_zero_negative_infinite_and_other_types(value):
    with pytest.raises(ValueError, match=r'^x must be a finite number > 0, got '):
        require_positive_float('x', value)


@pytest.mark.parametrize('value', [0, 0.0, 0.02, 7])
def test_nonnegative_float_takes_zero_and_positive_numbers(value):
    require_nonnegative_float('x', value)


@pytest.mark.parametrize('value', [-1e-9, math.inf, math.nan, True, None, '0'])
def test_nonnegative_float_refuses_negative_infinite_and_other_types(value):
    with pytest.raises(ValueError, match=r'^x must be a finite number >= 0, got '):
        require_nonnegative_float('x', value)


def test_nonnegative_float_with_an_upper_bound_excludes_the_bound():
    require_nonnegative_float('x', 0.099, below=0.1)
    with pytest.raises(ValueError, match=r'^x must be a finite number in \[0, 0.1\), got 0.1$'):
        require_nonnegative_float('x', 0.1, below=0.1)


@pytest.mark.parametrize('value', [1, 0, 'yes', None])
def test_bool_refuses_ints_and_strings(value):
    with pytest.raises(ValueError, match=r'^flag must be a bool, got '):
        require_bool('flag', value)


@pytest.mark.parametrize('fields, message', [
    ({'motion_timeout_s': 0}, 'executor motion_timeout_s must be a finite number > 0'),
    ({'safety_factor': 1.5}, r'executor safety_factor must be a finite number in \(0, 1\]'),
    ({'safety_factor': 0}, r'executor safety_factor must be a finite number in \(0, 1\]'),
    ({'transfer_height_m': -0.01}, 'executor transfer_height_m must be a finite number >= 0'),
    ({'pick_search_depth_m': math.nan}, 'executor pick_search_depth_m must be a finite'),
    ({'final_approach_distance_m': 0.1}, r'executor final_approach_distance_m must be a '
                                         r'finite number in \[0, 0.1\)'),
    ({'return_home': 1}, 'executor return_home must be a bool'),
])
def test_executor_config_refuses_bad_values_naming_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        ExecutorConfig(**fields)


def test_executor_config_takes_zero_where_zero_means_off():
    config = ExecutorConfig(transfer_height_m=0.0, pick_search_depth_m=0.0,
                            final_approach_distance_m=0.0)
    assert config.pick_search_depth_m == 0.0


def test_planner_height_and_goal_configs_refuse_negative_clearances():
    with pytest.raises(ValueError, match='release_clearance_m must be a finite number >= 0'):
        HeightConfig(release_clearance_m=-0.001)
    with pytest.raises(ValueError, match='block_height_m must be a finite number > 0'):
        HeightConfig(block_height_m=0.0)
    with pytest.raises(ValueError, match='xy_tolerance_m must be a finite number >= 0'):
        GoalTest.for_workspace(None, xy_tolerance_m=-0.01)


@pytest.mark.parametrize('bounds, value, message', [
    ({'low': 0.0, 'high': 1.0}, 1.5, r'in \[0, 1\]'),
    ({'low': 0.0, 'high': 1.0, 'low_open': True}, 0.0, r'in \(0, 1\]'),
    ({'low': 0.0, 'high': 1.0, 'high_open': True}, 1.0, r'in \[0, 1\)'),
    ({'high': 10.0}, 11, r'<= 10'),
    ({'high': 10.0, 'high_open': True}, 10, r'< 10'),
])
def test_number_bounds_are_closed_unless_said_open(bounds, value, message):
    with pytest.raises(ValueError, match=f'^x must be a finite number {message}, got '):
        require_number('x', value, **bounds)


def test_a_number_in_bounds_comes_back_as_a_float():
    import numpy as np
    value = require_number('x', np.float32(0.5), low=0.0, high=1.0, low_open=True)
    assert value == 0.5 and type(value) is float
    assert require_number('x', 1.0, low=0.0, high=1.0) == 1.0


def test_an_int_range_names_both_ends():
    require_positive_int('n', 64, maximum=64)
    with pytest.raises(ValueError, match=r'^n must be an integer in 1..64, got 65$'):
        require_positive_int('n', 65, maximum=64)


@pytest.mark.parametrize('make, message', [
    (lambda: TemporalFilterConfig(frames=0), 'TemporalFilterConfig.frames must be an integer '
                                             r'in 1..64'),
    (lambda: TemporalFilterConfig(motion_m=0.0), r'TemporalFilterConfig.motion_m must be a '
                                                 r'finite number in \(0, 1\]'),
    (lambda: TablePlaneConfig(min_points=2), 'TablePlaneConfig.min_points must be an integer '
                                             '>= 3'),
    (lambda: TablePlaneConfig(min_inlier_fraction=0.0), 'min_inlier_fraction'),
    (lambda: BackgroundFilter(min_value=300.0), r'BackgroundFilter.min_value must be a finite '
                                                r'number in \[0, 255\]'),
    (lambda: RobustFusionConfig(min_neighbors=9), 'min_neighbors must be an integer in 0..8'),
    (lambda: SelfCheckConfig(max_tilt_deg=-1.0), 'SelfCheckConfig.max_tilt_deg must be a '
                                                 'finite number > 0'),
])
def test_the_perception_configs_refuse_out_of_range_values(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_perception_configs_keep_their_numbers_as_floats():
    assert type(TablePlaneConfig(max_offset_m=1).max_offset_m) is float
    assert type(BackgroundFilter(min_value=3).min_value) is float
    assert type(SelfCheckConfig(max_tilt_deg=2).max_tilt_deg) is float
