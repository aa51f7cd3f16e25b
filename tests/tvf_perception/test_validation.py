"""The configuration checks every config dataclass uses: one-line ValueErrors naming the
field, nothing accepted that is not what the field says."""

import math

import pytest

from tvf_executor.execution import ExecutorConfig
from tvf_perception.validation import (require_bool, require_nonnegative_float,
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
    with pytest.raises(ValueError, match=r'^x must be a positive finite number, got '):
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
    ({'motion_timeout_s': 0}, 'executor motion_timeout_s must be a positive finite number'),
    ({'safety_factor': 1.5}, r'executor safety_factor must be in \(0, 1\]'),
    ({'safety_factor': 0}, 'executor safety_factor must be a positive finite number'),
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
    with pytest.raises(ValueError, match='block_height_m must be a positive finite number'):
        HeightConfig(block_height_m=0.0)
    with pytest.raises(ValueError, match='xy_tolerance_m must be a finite number >= 0'):
        GoalTest.for_workspace(None, xy_tolerance_m=-0.01)
