"""Locate the files a package installs under share/<package>/config, and read ROS parameter
files without ROS."""

from pathlib import Path
from typing import Any, Dict, Union

import yaml


def _candidates(package: str, relative: str):
    """The source-tree location first (an editable install sees edits at once), then the
    ament share directory (colcon install, `ros2 run`)."""
    module_dir = Path(__import__(package).__file__).resolve().parent
    yield module_dir.parent / 'config' / relative
    try:
        from ament_index_python.packages import get_package_share_directory
        yield Path(get_package_share_directory(package)) / 'config' / relative
    except (ImportError, LookupError, ValueError, OSError):
        # Not installed through ament (or AMENT_PREFIX_PATH unset): only the source tree.
        return


def package_config_path(package: str, relative: str) -> Path:
    """Return the path of the file `config/<relative>` of `package`."""
    tried = []
    for candidate in _candidates(package, relative):
        if candidate.is_file():
            return candidate
        tried.append(str(candidate))
    raise FileNotFoundError(
        f'config file {relative!r} of package {package!r} not found (looked in {tried})')


def package_config_dir(package: str, relative: str) -> Path:
    """Return the path of the folder `config/<relative>` of `package`."""
    tried = []
    for candidate in _candidates(package, relative):
        if candidate.is_dir():
            return candidate
        tried.append(str(candidate))
    raise FileNotFoundError(
        f'config folder {relative!r} of package {package!r} not found (looked in {tried})')


def load_parameter_file(path: Union[str, Path], node_name: str) -> Dict[str, Any]:
    """The parameters a ROS parameter file (`--ros-args --params-file`) sets for the node
    `node_name`: those under the wildcard key `/**` and those under the node's own name
    (with or without a leading '/'), the latter winning, as rcl applies them. ValueError
    naming the file when it is not such a file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read the parameter file: {error}') from error
    if not isinstance(data, dict):
        raise ValueError(f'{path}: a parameter file maps node names to ros__parameters')
    parameters: Dict[str, Any] = {}
    for key in ('/**', node_name, '/' + node_name.lstrip('/')):
        entry = data.get(key)
        if entry is None:
            continue
        if not isinstance(entry, dict) or not isinstance(entry.get('ros__parameters'), dict):
            raise ValueError(f'{path}: {key!r} must hold a ros__parameters mapping')
        parameters.update(entry['ros__parameters'])
    return parameters
