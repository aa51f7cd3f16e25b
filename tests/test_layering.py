"""Dependencies point one way: tvf_sim_bridge -> tvf_planner -> tvf_executor -> tvf_perception.

Nothing that runs on the robot (the perception, executor, planner and teleop nodes) imports
the simulator; pybullet reaches it only through the executor's kinematics (its IK library).
"""

import ast
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import pytest

ROBOT_NODE_MODULES = ('tvf_perception.perception_node', 'tvf_executor.executor_node',
                      'tvf_planner.nodes.planner_node', 'tvf_planner.nodes.teleop_node')
# Modules that may import pybullet on the robot: the executor's IK.
PYBULLET_ALLOWED = {'tvf_perception.perception_node': False,
                    'tvf_executor.executor_node': True,
                    'tvf_planner.nodes.planner_node': True,
                    'tvf_planner.nodes.teleop_node': False}
LAYERS = ('tvf_perception', 'tvf_executor', 'tvf_planner', 'tvf_sim_bridge')
PROBE = '''
import importlib, sys
importlib.import_module({module!r})
loaded = set(sys.modules)
print('sim' if any(m == 'tvf_sim_bridge' or m.startswith('tvf_sim_bridge.') for m in loaded)
      else 'nosim')
print('pybullet' if 'pybullet' in loaded else 'nopybullet')
print('executor_kinematics' if 'tvf_executor.kinematics' in loaded else 'nokinematics')
'''


@pytest.mark.parametrize('module', ROBOT_NODE_MODULES)
def test_robot_node_leaves_the_simulator_out(module):
    result = subprocess.run([sys.executable, '-c', PROBE.format(module=module)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    sim, pybullet, kinematics = result.stdout.split()[-3:]
    assert sim == 'nosim', f'importing {module} loads tvf_sim_bridge'
    if pybullet == 'pybullet':
        assert PYBULLET_ALLOWED[module] and kinematics == 'executor_kinematics', \
            f'importing {module} loads pybullet other than through the executor kinematics'


def _imported_packages(package_dir: Path):
    for path in package_dir.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                yield path, node.module.split('.')[0]
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    yield path, alias.name.split('.')[0]


@pytest.mark.parametrize('package', LAYERS)
def test_no_package_imports_a_layer_above_it(repo_root, package):
    above = set(LAYERS[LAYERS.index(package) + 1:])
    offending = sorted(f'{path.relative_to(repo_root)} imports {name}'
                       for path, name in _imported_packages(repo_root / package / package)
                       if name in above)
    assert not offending, offending


@pytest.mark.parametrize('package', LAYERS)
def test_manifests_declare_only_layers_below(repo_root, package):
    root = ElementTree.parse(repo_root / package / 'package.xml').getroot()
    depends = {element.text for element in root.iter() if element.tag.endswith('depend')}
    above = set(LAYERS[LAYERS.index(package):])
    assert not depends & above, f'{package}/package.xml depends on {sorted(depends & above)}'
    setup = (repo_root / package / 'setup.py').read_text()
    assert not any(f"'{name}'" in setup for name in above - {package}), \
        f'{package}/setup.py requires a package above it'
