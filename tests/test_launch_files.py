"""Static check of the shipped launch and parameter files (the launch library is not
installable here, so nothing is launched).

Each `tvf_*/launch/*.launch.py` is parsed with ast: it must define
generate_launch_description; every node it starts, through `cell_node(executable, sim=...,
values={...})` (tvf_perception.launch_nodes, which names the package and the parameter
files) or a plain `Node(...)`, must name a package of this repository and an executable
among that package's console_scripts; every parameter file and every
`package_config_path(package, relative)` must name a file that exists (and that setup.py
installs); the parameter files and the dict keys of the values must set only parameters
that the node declares.
The declared parameters are read from the node itself: its class (the Node subclass of the
console script's module) is instantiated in-process with the files' values, which also
shows that the node accepts them; started in the namespace /cell1, every topic and service
of the node lies under it. Every parameter file in config/params/ uses the `/**`
key only and is used by some launch file. A node of another ROS package (EXTERNAL_NODES:
rviz2) is checked by name only, takes no parameter files, and starts only when the launch
argument that enables it, declared with default 'false', says so.
"""

import ast
from dataclasses import dataclass, field
import importlib
import inspect
from pathlib import Path
from typing import Dict, List, Set, Tuple

import pytest
import rclpy
from rclpy.node import Node as RosNode
from rclpy.parameter import Parameter
import yaml

from tests.conftest import REPO_ROOT
from tvf_perception import launch_nodes, ros_interfaces
from tvf_perception.config_files import load_parameter_file
from tvf_perception.workspace import DEFAULT_ROBOT, load_robot_frames

PACKAGES = ('tvf_perception', 'tvf_sim_bridge', 'tvf_executor', 'tvf_planner')
# (package, executable) of other ROS packages a launch file may start, with the launch
# argument that enables each.
EXTERNAL_NODES = {('rviz2', 'rviz2'): 'rviz'}
LAUNCH_FILES = sorted(REPO_ROOT.glob('tvf_*/launch/*.launch.py'))
# What the issue asks for: the simulated demo, the real cell and teleop.
REQUIRED_LAUNCH_FILES = {'tvf_sim_bridge/launch/sim_demo.launch.py',
                         'tvf_planner/launch/real_cell.launch.py',
                         'tvf_planner/launch/teleop.launch.py'}


def _calibration_for(tmp, values) -> Dict[str, str]:
    """The simulated cameras in the base frame of the files' robot (sim_cameras.yaml hangs
    from the simulated Panda's fer_link0)."""
    data = yaml.safe_load((REPO_ROOT / 'tvf_sim_bridge' / 'config' / 'sim_cameras.yaml')
                          .read_text())
    for entry in data['cameras']:
        entry['parent_frame'] = load_robot_frames(values.get('robot', DEFAULT_ROBOT)).base_frame
    path = tmp / 'cameras.yaml'
    path.write_text(yaml.safe_dump(data))
    return {'calibration_file': str(path)}


# Parameters without a default that a launch file always passes as an argument; the value
# here only lets the node start (given the files' values).
REQUIRED_VALUES = {
    'perception_node': _calibration_for,
    'teleop_node': lambda tmp, values: {'output_dir': str(tmp), 'task': 'tower'},
    'sim_bridge_node': lambda tmp, values: {'camera_rate_hz': 0.0},
}


@dataclass
class NodeUse:
    launch_file: str
    package: str
    executable: str
    parameter_files: List[Tuple[str, str]] = field(default_factory=list)
    parameter_keys: Set[str] = field(default_factory=set)


def _constant(node) -> str:
    if not (isinstance(node, ast.Constant) and isinstance(node.value, str)):
        raise AssertionError(f'line {node.lineno}: expected a string literal, got '
                             f'{ast.dump(node)}')
    return node.value


def _call_name(call: ast.Call) -> str:
    func = call.func
    return func.id if isinstance(func, ast.Name) else \
        func.attr if isinstance(func, ast.Attribute) else ''


def _config_reference(call: ast.Call) -> Tuple[str, str]:
    assert len(call.args) == 2 and not call.keywords, \
        f'line {call.lineno}: package_config_path(package, relative) with two literals'
    return _constant(call.args[0]), _constant(call.args[1])


def _literal_keys(item: ast.AST, path) -> Set[str]:
    assert isinstance(item, ast.Dict), f'{path} line {item.lineno}: values must be a dict'
    return {_constant(key) for key in item.keys}


def _node_use(call: ast.Call, path) -> NodeUse:
    """A plain launch_ros `Node(package=..., executable=..., parameters=[...])`."""
    keywords = {k.arg: k.value for k in call.keywords}
    use = NodeUse(str(path.relative_to(REPO_ROOT)), _constant(keywords['package']),
                  _constant(keywords['executable']))
    parameters = keywords.get('parameters')
    if parameters is not None:
        assert isinstance(parameters, ast.List), f'{path}: parameters must be a list'
        for item in parameters.elts:
            if isinstance(item, ast.Call) and _call_name(item) == 'str':
                item = item.args[0]
            if isinstance(item, ast.Call) and _call_name(item) == 'package_config_path':
                use.parameter_files.append(_config_reference(item))
            elif isinstance(item, ast.Dict):
                use.parameter_keys |= _literal_keys(item, path)
            else:
                raise AssertionError(f'{path} line {item.lineno}: a parameter entry must '
                                     'be package_config_path(...) or a dict')
    return use


def _cell_node_use(call: ast.Call, path) -> NodeUse:
    """`cell_node('<executable>', sim=<literal bool>, values={<literal keys>: ...},
    condition=...)`: its package and parameter files as launch_nodes resolves them."""
    assert len(call.args) == 1, f'{path} line {call.lineno}: cell_node(executable, ...)'
    executable = _constant(call.args[0])
    assert executable in launch_nodes.CELL_NODES, \
        f'{path} line {call.lineno}: {executable} is not in launch_nodes.CELL_NODES'
    keywords = {k.arg: k.value for k in call.keywords}
    unknown = set(keywords) - {'sim', 'values', 'condition'}
    assert not unknown, f'{path} line {call.lineno}: unknown cell_node arguments {unknown}'
    sim = keywords.get('sim', ast.Constant(False))
    assert isinstance(sim, ast.Constant) and isinstance(sim.value, bool), \
        f'{path} line {call.lineno}: sim must be True or False'
    use = NodeUse(str(path.relative_to(REPO_ROOT)), launch_nodes.CELL_NODES[executable][0],
                  executable, launch_nodes.parameter_files(executable, sim.value))
    if sim.value:  # resolving the paths also shows that the files exist
        use.parameter_keys |= set(launch_nodes.sim_values(executable))
    if 'values' in keywords:
        use.parameter_keys |= _literal_keys(keywords['values'], path)
    return use


def parse_launch_file(path) -> Tuple[List[NodeUse], List[Tuple[str, str]]]:
    """The nodes one launch file starts and every package_config_path reference in it."""
    tree = ast.parse(path.read_text(), filename=str(path))
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions, f'{path}: no generate_launch_description'
    references = [_config_reference(call) for call in ast.walk(tree)
                  if isinstance(call, ast.Call) and _call_name(call) == 'package_config_path']
    builders = {'Node': _node_use, 'cell_node': _cell_node_use}
    uses = [builders[_call_name(call)](call, path) for call in ast.walk(tree)
            if isinstance(call, ast.Call) and _call_name(call) in builders]
    return uses, references


def console_scripts(package: str) -> Dict[str, str]:
    """name -> 'module:function' of the package's setup.py entry points (parsed, not run)."""
    tree = ast.parse((REPO_ROOT / package / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = [_constant(item) for item in value.elts]
                    return dict(tuple(part.strip() for part in entry.split('='))
                                for entry in entries)
    raise AssertionError(f'{package}/setup.py has no console_scripts')


ALL_USES = [use for path in LAUNCH_FILES for use in parse_launch_file(path)[0]]


def test_the_required_launch_files_exist_and_setup_installs_them():
    found = {str(path.relative_to(REPO_ROOT)) for path in LAUNCH_FILES}
    assert REQUIRED_LAUNCH_FILES <= found, found
    for package in {path.relative_to(REPO_ROOT).parts[0] for path in LAUNCH_FILES}:
        setup = (REPO_ROOT / package / 'setup.py').read_text()
        assert "glob('launch/*.py')" in setup and "share_tree('config')" in setup, package


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_names_existing_executables_and_files(path):
    uses, references = parse_launch_file(path)
    assert uses, f'{path} starts no node'
    for use in uses:
        if (use.package, use.executable) in EXTERNAL_NODES:
            assert not use.parameter_files and not use.parameter_keys, use
            continue
        assert use.package in PACKAGES, use
        scripts = console_scripts(use.package)
        assert use.executable in scripts, \
            f'{path}: {use.package} has no executable {use.executable} ({sorted(scripts)})'
    for package, relative in references + [file for use in uses
                                           for file in use.parameter_files]:
        assert package in PACKAGES, (path, package)
        assert (REPO_ROOT / package / 'config' / relative).is_file(), \
            f'{path}: {package}/config/{relative} does not exist'


def test_every_cell_node_names_an_executable_of_its_package():
    for executable, (package, name, _) in launch_nodes.CELL_NODES.items():
        assert package in PACKAGES, executable
        assert executable in console_scripts(package), (package, executable)
        assert name and '/' not in name, (executable, name)


def test_a_cell_node_reads_its_files_then_the_simulators_then_the_launch_values():
    config = REPO_ROOT / 'tvf_perception' / 'config'
    arguments = launch_nodes.node_arguments('perception_node', sim=True,
                                            values={'max_depth_m': 2.0})
    assert {key: arguments[key] for key in ('package', 'executable', 'name')} == {
        'package': 'tvf_perception', 'executable': 'perception_node', 'name': 'perception'}
    files, values = arguments['parameters'][:-1], arguments['parameters'][-1]
    assert [Path(file).resolve() for file in files] == [
        config / 'params' / 'perception.yaml', config / 'params' / 'perception_sim.yaml']
    assert values == {'calibration_file': str(
        REPO_ROOT / 'tvf_sim_bridge' / 'config' / 'sim_cameras.yaml'), 'max_depth_m': 2.0}
    # A real cell: no simulator file, no simulated cameras; no values, no dict.
    real = launch_nodes.node_arguments('executor_node')['parameters']
    assert [Path(file).resolve() for file in real] == [
        REPO_ROOT / 'tvf_executor' / 'config' / 'params' / 'executor.yaml']


def test_every_parameter_file_is_wildcard_keyed_and_used():
    used = {(p, r) for use in ALL_USES for p, r in use.parameter_files}
    for path in sorted(REPO_ROOT.glob('tvf_*/config/params/*.yaml')):
        data = yaml.safe_load(path.read_text())
        assert list(data) == ['/**'], f'{path}: keys {list(data)}, expected only /**'
        assert set(data['/**']) == {'ros__parameters'}, path
        package = path.relative_to(REPO_ROOT).parts[0]
        assert (package, f'params/{path.name}') in used, f'{path} is used by no launch file'


def _node_class(package: str, executable: str):
    module = importlib.import_module(console_scripts(package)[executable].split(':')[0])
    classes = [value for value in vars(module).values() if inspect.isclass(value)
               and issubclass(value, RosNode) and value.__module__ == module.__name__]
    assert len(classes) == 1, f'{module.__name__}: expected one Node class, got {classes}'
    return classes[0]


def _graph_names(node) -> Set[str]:
    """Every topic and service name `node` publishes, subscribes, serves or calls."""
    name, namespace = node.get_name(), node.get_namespace()
    names = set()
    for query in (node.get_publisher_names_and_types_by_node,
                  node.get_subscriber_names_and_types_by_node,
                  node.get_service_names_and_types_by_node,
                  node.get_client_names_and_types_by_node):
        names |= {topic for topic, _ in query(name, namespace)}
    return names


def _declared_arguments(tree) -> dict:
    """name -> default (None when required) of every DeclareLaunchArgument."""
    arguments = {}
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and _call_name(call) == 'DeclareLaunchArgument':
            defaults = [k.value for k in call.keywords if k.arg == 'default_value']
            arguments[_constant(call.args[0])] = _constant(defaults[0]) if defaults else None
    return arguments


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_other_packages_nodes_start_only_when_their_argument_says_so(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    arguments = _declared_arguments(tree)
    for call in ast.walk(tree):
        if not (isinstance(call, ast.Call) and _call_name(call) == 'Node'):
            continue
        keywords = {k.arg: k.value for k in call.keywords}
        key = (_constant(keywords['package']), _constant(keywords['executable']))
        if key not in EXTERNAL_NODES:
            continue
        argument = EXTERNAL_NODES[key]
        assert arguments.get(argument) == 'false', \
            f'{path}: {key} needs the launch argument {argument!r} with default false'
        condition = keywords.get('condition')
        assert isinstance(condition, ast.Call) and _call_name(condition) == 'IfCondition', \
            f'{path}: {key} must start under IfCondition(LaunchConfiguration({argument!r}))'
        configuration = condition.args[0]
        assert _call_name(configuration) == 'LaunchConfiguration' and \
            _constant(configuration.args[0]) == argument, path


def _distinct_uses():
    seen, result = set(), []
    for use in ALL_USES:
        key = (use.package, use.executable, tuple(use.parameter_files))
        if (use.package, use.executable) in EXTERNAL_NODES:
            continue
        if key not in seen:
            seen.add(key)
            result.append(use)
    return result


@pytest.mark.ros
@pytest.mark.parametrize('use', _distinct_uses(),
                         ids=lambda u: f'{u.executable}-' + '+'.join(
                             r.split('/')[-1] for _, r in u.parameter_files))
def test_parameter_files_set_only_declared_parameters(use, tmp_path):
    values = {}
    for package, relative in use.parameter_files:
        values.update(load_parameter_file(REPO_ROOT / package / 'config' / relative, 'any'))
    required = REQUIRED_VALUES.get(use.executable, lambda tmp, values: {})(tmp_path, values)
    overrides = [Parameter(name, value=value) for name, value in {**values, **required}.items()]
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node_class = _node_class(use.package, use.executable)
        # In a namespace, as a launch file's `namespace:=/cell1` starts it.
        node = node_class(context=context, parameter_overrides=overrides, namespace='/cell1')
        try:
            declared = set(node._parameters)
            names = _graph_names(node)
            assert len([name for name in names if name.startswith('/cell1/tvf/')]) >= 2, names
            # rosout, parameter events and /diagnostics (what diagnostic aggregators and
            # rqt_robot_monitor read) are global by ROS convention.
            outside = [name for name in names if not name.startswith('/cell1/')
                       and name not in ('/rosout', '/parameter_events',
                                        ros_interfaces.DIAGNOSTICS_TOPIC)]
            assert not outside, f'{use.executable} in /cell1 still uses {outside}'
            for name, value in values.items():
                if name in declared and name not in required:
                    assert node.get_parameter(name).value == value, name
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    undeclared = (set(values) | use.parameter_keys) - declared
    assert not undeclared, f'{use.launch_file}: {use.executable} does not declare {undeclared}'


def test_the_simulated_cell_names_one_arm():
    """Every node of a simulated cell is told the simulator's arm (the Panda): the sim
    bridge's default, each *_sim.yaml, and the simulated cameras' base frame agree."""
    from tvf_perception.camera import load_calibration
    from tvf_sim_bridge.world import SIM_ROBOT
    files = sorted(REPO_ROOT.glob('tvf_*/config/params/*_sim.yaml')) + [
        REPO_ROOT / 'tvf_sim_bridge' / 'config' / 'params' / 'sim_bridge.yaml']
    robots = {path.name: load_parameter_file(path, 'any').get('robot') for path in files}
    assert set(robots) >= {'executor_sim.yaml', 'perception_sim.yaml', 'planner_sim.yaml',
                           'teleop_sim.yaml', 'sim_bridge.yaml'}
    assert set(robots.values()) == {SIM_ROBOT}, robots
    cameras = load_calibration(REPO_ROOT / 'tvf_sim_bridge' / 'config' / 'sim_cameras.yaml')
    assert {camera.parent_frame for camera in cameras} == \
        {load_robot_frames(SIM_ROBOT).base_frame}
