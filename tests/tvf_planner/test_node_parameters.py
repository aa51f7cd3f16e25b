"""The planner's and the teleop node's parameters, declared from their dataclasses: every key
of the shipped parameter files is a field of one (a misspelt key fails here) with a value of
the field's type, each dataclass refuses a bad value with a one-line error naming the
parameter, and a node declares exactly its dataclasses' fields, the teleop node's dynamic ones
changeable (an int included) and checked on a change, the others read-only."""

from dataclasses import fields
import math

import pytest
from rclpy.parameter import Parameter

from tests.conftest import REPO_ROOT
from tests.ros_fixtures import RosHarness
from tvf_perception.config_files import load_parameter_file
from tvf_planner.nodes.commanding import CellParameters
from tvf_planner.nodes.planner_node import PlannerNode, PlannerParameters, PlannerTopics
from tvf_planner.nodes.teleop_node import (TeleopDynamicParameters, TeleopNode,
                                           TeleopParameters, TeleopTopics)
from tvf_planner.runtime.planning_loop import HeightConfig

PARAMS_DIR = REPO_ROOT / 'tvf_planner' / 'config' / 'params'
# Each node's parameters: one instance of each of its dataclasses, with their defaults.
NODE_DEFAULTS = {
    'planner': (PlannerParameters(), PlannerTopics(), HeightConfig(), CellParameters()),
    'teleop': (TeleopParameters(output_dir='dataset'), TeleopDynamicParameters(),
               TeleopTopics(), HeightConfig(), CellParameters()),
}
BAD_FLOATS = (0.0, -1.0, math.nan, math.inf)


def _defaults(node: str) -> dict:
    values = {}
    for instance in NODE_DEFAULTS[node]:
        for field in fields(instance):
            assert field.name not in values, f'{field.name} has two owners'
            values[field.name] = getattr(instance, field.name)
    return values


def _one_line_error(make, match: str) -> str:
    with pytest.raises(ValueError, match=match) as error:
        make()
    text = str(error.value)
    assert '\n' not in text and len(text) < 200, text
    return text


def _file_problems(path, node: str):
    """(keys that are no parameter of the node, {key: value} of another type than the
    default: an int where a double is declared is refused at start-up)."""
    defaults = _defaults(node)
    values = load_parameter_file(path, node)
    assert values, path
    unknown = sorted(set(values) - set(defaults))
    wrong = {name: value for name, value in values.items()
             if name in defaults and type(value) is not type(defaults[name])}
    return unknown, wrong


@pytest.mark.parametrize('path', sorted(PARAMS_DIR.glob('planner*.yaml'))
                         + sorted(PARAMS_DIR.glob('teleop*.yaml')), ids=lambda path: path.name)
def test_every_key_of_a_parameter_file_is_a_field_of_the_nodes_dataclasses(path):
    assert _file_problems(path, path.stem.split('_')[0]) == ([], {})


def test_a_misspelt_key_or_a_value_of_another_type_is_caught(tmp_path):
    path = tmp_path / 'planner.yaml'
    path.write_text('/**:\n  ros__parameters:\n    max_step: 8\n    policy: gctn\n'
                    '    max_observation_age_s: 5\n    max_image_age_s: 5.0\n')
    assert _file_problems(path, 'planner') == (['max_image_age_s', 'max_step'],
                                               {'max_observation_age_s': 5})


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


def test_teleop_parameters_need_the_dataset_folder():
    _one_line_error(TeleopParameters, r'^parameter output_dir \(the dataset root folder\) '
                                      r'is required$')
    assert TeleopParameters(output_dir='/data').split == 'train'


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


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


def _declared(node) -> dict:
    # Less the two every rclpy node declares.
    names = set(node.get_parameters_by_prefix('')) - {'use_sim_time',
                                                      'start_type_description_service'}
    return {name: node.describe_parameter(name) for name in names}


@pytest.mark.ros
def test_the_planner_declares_its_dataclasses_fields_read_only(ros):
    node = ros.add_node(PlannerNode(context=ros.context, parameter_overrides=[
        Parameter('policy', value='oracle')]))
    declared = _declared(node)
    defaults = _defaults('planner')
    assert set(declared) == set(defaults)
    for name, descriptor in declared.items():
        assert descriptor.name == name and descriptor.read_only, name
        assert descriptor.type == Parameter.Type.from_parameter_value(defaults[name]).value
    assert node.parameters.policy == 'oracle' and node.parameters.max_steps == 8
    assert not node.set_parameters([Parameter('max_steps', value=3)])[0].successful


@pytest.mark.ros
def test_teleop_declares_its_fields_and_checks_a_change_of_the_dynamic_ones(ros, tmp_path):
    node = ros.add_node(TeleopNode(context=ros.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('task', value='tower'),
        Parameter('place_yaw_deg', value=45)]))
    declared = _declared(node)
    assert set(declared) == set(_defaults('teleop'))
    dynamic = {field.name for field in fields(TeleopDynamicParameters)}
    assert {name for name, d in declared.items() if not d.read_only} == dynamic
    assert node.session.place_yaw == pytest.approx(math.radians(45))
    # An int is a number of degrees; a string is refused with the dataclass's reason.
    assert node.set_parameters([Parameter('place_yaw_deg', value=90)])[0].successful
    assert node.session.place_yaw == pytest.approx(math.pi / 2)
    result = node.set_parameters([Parameter('max_image_age_s', value='old')])[0]
    assert not result.successful
    assert result.reason == "parameter max_image_age_s must be a finite number, got 'old'"
    assert node.session.max_image_age_s == 5.0
    assert not node.set_parameters([Parameter('split', value='test')])[0].successful
