"""declare_dataclass_parameters: one parameter per field, from an instance or from the class."""

from dataclasses import dataclass, field
import subprocess
import sys

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from tests.ros_fixtures import RosHarness
from tvf_perception.node_main import declare_dataclass_parameters


@dataclass(frozen=True)
class _Settings:
    path: str = ''  # required: '' is refused
    rate_hz: float = 2.0
    count: int = field(default_factory=lambda: 3)
    on: bool = False

    def __post_init__(self):
        if not self.path:
            raise ValueError('parameter path is required')


@dataclass(frozen=True)
class _Required:
    path: str


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


def _node(ros, **overrides) -> Node:
    return ros.add_node(Node('settings', context=ros.context, parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides.items()]))


@pytest.mark.ros
def test_a_class_gives_its_defaults_and_is_built_only_from_the_given_values(ros):
    settings = declare_dataclass_parameters(_node(ros, path='cell.yaml', rate_hz=5.0),
                                            _Settings)
    assert settings == _Settings(path='cell.yaml', rate_hz=5.0, count=3, on=False)


@pytest.mark.ros
def test_a_class_whose_given_values_are_bad_is_refused(ros):
    with pytest.raises(ValueError, match='parameter path is required'):
        declare_dataclass_parameters(_node(ros), _Settings)


@pytest.mark.ros
def test_a_field_without_default_cannot_be_a_parameter(ros):
    with pytest.raises(TypeError, match='_Required.path has no default'):
        declare_dataclass_parameters(_node(ros), _Required)


@pytest.mark.ros
def test_dynamic_parameters_take_new_values_of_their_own_types(ros):
    node = _node(ros, path='a.yaml')
    declare_dataclass_parameters(node, _Settings(path='b.yaml'), read_only=False, prefix='s.')
    # Each parameter keeps its own type (one descriptor each, not the last field's).
    results = node.set_parameters([Parameter('s.path', value='c.yaml'),
                                   Parameter('s.rate_hz', value=1.0),
                                   Parameter('s.count', value=4), Parameter('s.on', value=True)])
    assert all(result.successful for result in results), results
    assert node.get_parameter('s.count').value == 4
    assert not node.set_parameters([Parameter('s.count', value='four')])[0].successful


@pytest.mark.ros
def test_read_only_parameters_refuse_a_change(ros):
    node = _node(ros, path='a.yaml')
    declare_dataclass_parameters(node, _Settings)
    result = node.set_parameters([Parameter('rate_hz', value=1.0)])[0]
    assert not result.successful and 'read-only' in result.reason


_STOPPED_DURING_START = '''
import rclpy
from rclpy.node import Node
from tvf_perception.node_main import run_node


def make():
    node = Node('starting')
    rclpy.shutdown()  # what rclpy's SIGINT handler does on a Ctrl-C at this moment
    return node


run_node(make)
print('stopped')
'''


def test_a_stop_while_the_node_starts_is_a_clean_exit(tmp_path):
    """A Ctrl-C after the node is made but before it spins (a planner loading its models
    on a busy machine) ends the process with 0 and no traceback, as a Ctrl-C later does."""
    script = tmp_path / 'stopped_during_start.py'
    script.write_text(_STOPPED_DURING_START)
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == 'stopped' and 'Traceback' not in result.stderr
