"""The nodes of a cell as the launch files start them, built in one place.

Every node reads its package's config/params/<node>.yaml, in a simulated cell the
<node>_sim.yaml beside it over that, then the launch file's own values; every node runs in
the namespace given by the launch argument `namespace`, its output on the screen.

The launch files import this module. launch and launch_ros are imported only when an action
is built, so the tables and `parameter_files` can be read without ROS (as
tests/test_launch_files.py does).
"""

from typing import Any, Dict, List, Mapping, Optional, Tuple

from tvf_perception.config_files import package_config_path

# executable -> (package, node name, stem of its parameter files under config/params/)
CELL_NODES: Dict[str, Tuple[str, str, str]] = {
    'sim_bridge_node': ('tvf_sim_bridge', 'sim_bridge', 'sim_bridge'),
    'perception_node': ('tvf_perception', 'perception', 'perception'),
    'executor_node': ('tvf_executor', 'executor_node', 'executor'),
    'planner_node': ('tvf_planner', 'planner', 'planner'),
    'teleop_node': ('tvf_planner', 'teleop', 'teleop'),
}

# (package, path under config/) of the simulated cameras' calibration, which perception
# reads in a simulated cell.
SIM_CAMERAS = ('tvf_sim_bridge', 'sim_cameras.yaml')


def parameter_files(executable: str, sim: bool) -> List[Tuple[str, str]]:
    """(package, path under config/) of the parameter files `executable` reads, in order."""
    package, _, stem = CELL_NODES[executable]
    files = [(package, f'params/{stem}.yaml')]
    if sim:
        files.append((package, f'params/{stem}_sim.yaml'))
    return files


def sim_values(executable: str) -> Dict[str, str]:
    """The parameter values `executable` takes in every simulated cell, beyond its
    _sim.yaml (file paths, which depend on where the packages are installed)."""
    if executable == 'perception_node':
        return {'calibration_file': str(package_config_path(*SIM_CAMERAS))}
    return {}


def namespace_argument():
    """The launch argument `namespace` that every cell node runs in."""
    from launch.actions import DeclareLaunchArgument
    return DeclareLaunchArgument('namespace', default_value='',
                                 description='namespace of the cell (e.g. /cell1)')


def node_arguments(executable: str, sim: bool = False,
                   values: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """package, executable, name and parameters of `executable`'s Node: its parameter files
    (with the simulator's when `sim`), then the values (`sim_values`, then `values`)."""
    package, name, _ = CELL_NODES[executable]
    parameters: List[Any] = [str(package_config_path(*reference))
                             for reference in parameter_files(executable, sim)]
    overrides = {**(sim_values(executable) if sim else {}), **(values or {})}
    if overrides:
        parameters.append(overrides)
    return {'package': package, 'executable': executable, 'name': name,
            'parameters': parameters}


def cell_node(executable: str, sim: bool = False, values: Optional[Mapping[str, Any]] = None,
              condition=None):
    """The launch_ros Node of `executable` (`node_arguments`) in the cell's namespace,
    started only where `condition` (a launch condition; None: always) holds."""
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node
    return Node(**node_arguments(executable, sim, values),
                namespace=LaunchConfiguration('namespace'), output='screen',
                condition=condition)
