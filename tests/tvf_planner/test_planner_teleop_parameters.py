"""The planner's and the teleop node's parameter dataclasses beyond what
tests/test_node_parameters.py checks of every node: the shipped files' values have the
declared types, each check refuses every kind of bad value with its one-line error, and the
teleop node's dynamic parameters take an int and refuse a bad change with the dataclass's
reason."""

from dataclasses import fields
import math

import pytest
from rclpy.parameter import Parameter

from tests.conftest import REPO_ROOT
from tests.ros_fixtures import RosHarness
from tests.test_node_parameters import NODES
from tvf_perception.config_files import load_parameter_file
from tvf_planner.nodes.planner_node import PlannerParameters
from tvf_planner.nodes.teleop_node import (TeleopDynamicParameters, TeleopNode,
                                           TeleopParameters, TeleopTopics)

BAD_FLOATS = (0.0, -1.0, math.nan, math.inf)


def _defaults(node: str) -> dict:
    """{parameter: default} of the node's dataclasses (TeleopParameters given a folder)."""
    _, read_only, dynamic = NODES[node]
    values = {}
    for dataclass in read_only + dynamic:
        instance = dataclass(output_dir='dataset') if dataclass is TeleopParameters \
            else dataclass()
        values.update({field.name: getattr(instance, field.name) for field in fields(instance)})
    return values


def _of_another_type(path, node: str) -> dict:
    """{key: value} of the file whose value is not of its default's type: an int where a
    double is declared is refused at start-up."""
    defaults = _defaults(node)
    return {name: value for name, value in load_parameter_file(path, node).items()
            if type(value) is not type(defaults[name])}


@pytest.mark.parametrize('node', ['planner', 'teleop'])
def test_the_shipped_files_give_each_parameter_a_value_of_its_type(node):
    files = sorted(REPO_ROOT.glob(NODES[node][0]))
    assert len(files) == 2
    for path in files:
        assert _of_another_type(path, node) == {}, path.name


def test_a_value_of_another_type_is_caught(tmp_path):
    path = tmp_path / 'planner.yaml'
    path.write_text('/**:\n  ros__parameters:\n    max_steps: 8\n'
                    '    max_observation_age_s: 5\n    refine_rotation: 1\n')
    assert _of_another_type(path, 'planner') == {'max_observation_age_s': 5,
                                                 'refine_rotation': 1}


def _one_line_error(make, match: str) -> str:
    with pytest.raises(ValueError, match=match) as error:
        make()
    text = str(error.value)
    assert '\n' not in text and len(text) < 200, text
    return text


@pytest.mark.parametrize('name', ['max_observation_age_s', 'capture_goal_timeout_s',
                                  'oracle_timeout_s', 'decide_period_s'])
@pytest.mark.parametrize('value', BAD_FLOATS)
def test_planner_parameters_refuse_a_period_or_age_that_is_not_positive(name, value):
    text = _one_line_error(lambda: PlannerParameters(**{name: value}),
                           f'^parameter {name} must be positive, got ')
    assert text.endswith(f'got {value}')


def test_planner_parameters_refuse_an_unknown_policy_and_take_the_known_ones():
    text = _one_line_error(lambda: PlannerParameters(policy='tvf-huge'),
                           '^parameter policy must be one of ')
    assert "'tvf-large'" in text and text.endswith("got 'tvf-huge'")
    for policy in ('oracle', 'gctn', 'tvf-small', 'tvf-large', 'tvf'):
        assert PlannerParameters(policy=policy).policy == policy


@pytest.mark.parametrize('name', ['place_yaw_deg', 'max_image_age_s'])
@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf, True, 'ninety', None])
def test_teleop_dynamic_parameters_refuse_what_is_not_a_finite_number(name, value):
    expected = f'parameter {name} must be a finite number, got {value!r}'
    assert _one_line_error(lambda: TeleopDynamicParameters(**{name: value}),
                           '^parameter ') == expected
    # The same check refuses a change while the node runs.
    assert TeleopDynamicParameters.problem(name, value) == expected


@pytest.mark.parametrize('value', [0, 0.0, -2.5])
def test_teleop_refuses_a_max_image_age_that_is_not_positive(value):
    expected = f'parameter max_image_age_s must be positive, got {value!r}'
    assert _one_line_error(lambda: TeleopDynamicParameters(max_image_age_s=value),
                           '^parameter ') == expected
    assert TeleopDynamicParameters.problem('max_image_age_s', value) == expected


def test_teleop_takes_any_finite_place_yaw_and_leaves_other_parameters_alone():
    assert TeleopDynamicParameters(place_yaw_deg=-400, max_image_age_s=1).place_yaw_deg == -400
    for name, value in (('place_yaw_deg', 90), ('place_yaw_deg', -12.5),
                        ('max_image_age_s', 0.1), ('task', 'anything'), ('seed', True)):
        assert TeleopDynamicParameters.problem(name, value) == ''


def test_teleop_resolves_the_pixel_click_topic_from_the_colour_topic():
    assert TeleopTopics(heightmap_color_topic='maps/color').resolved().pixel_click_topic == \
        'maps/color_mouse_left'
    assert TeleopTopics(pixel_click_topic='clicks').resolved().pixel_click_topic == 'clicks'


@pytest.mark.ros
def test_teleop_takes_an_int_yaw_and_refuses_a_bad_change_with_the_reason(tmp_path):
    with RosHarness() as ros:
        node = ros.add_node(TeleopNode(context=ros.context, parameter_overrides=[
            Parameter('output_dir', value=str(tmp_path)), Parameter('task', value='tower'),
            Parameter('place_yaw_deg', value=45)]))
        assert node.session.place_yaw == pytest.approx(math.radians(45))
        assert node.set_parameters([Parameter('place_yaw_deg', value=90)])[0].successful
        assert node.session.place_yaw == pytest.approx(math.pi / 2)
        result = node.set_parameters([Parameter('max_image_age_s', value='old')])[0]
        assert not result.successful
        assert result.reason == "parameter max_image_age_s must be a finite number, got 'old'"
        assert node.session.max_image_age_s == 5.0
        assert not node.set_parameters([Parameter('split', value='test')])[0].successful
