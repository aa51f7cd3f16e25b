"""Locate the files a package installs under share/<package>/config, read YAML strictly, and
read ROS parameter files without ROS."""

from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union

import yaml


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a mapping key given twice (plain safe_load keeps the
    last value silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                repeated = key in seen
            except TypeError:  # an unhashable key; the base class reports it
                break
            if repeated:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f'duplicate key {str(key)[:40]!r} (line {mark.line + 1}, '
                    f'column {mark.column + 1})')
            seen.add(key)
        return super().construct_mapping(node, deep)


def load_yaml_strict(text: str) -> Any:
    """yaml.safe_load, refusing duplicate keys. ValueError on any YAML problem, saying the
    problem and where (line, column) but never quoting the text: the file may be any file a
    caller pointed at."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = error.problem or error.context or 'invalid YAML'
        raise ValueError(f'not valid YAML{where}: {problem}') from error
    except yaml.YAMLError as error:
        raise ValueError(f'not valid YAML ({type(error).__name__})') from error


def load_config_section(path: Optional[Union[str, Path]], package: str, filename: str,
                        section: str, what: str) -> Tuple[Path, Any]:
    """(the file, its `section`) of a YAML config file (default: `package`'s
    config/`filename`); the section is None when absent. ValueError naming the file when it
    cannot be read."""
    path = Path(path) if path is not None else package_config_path(package, filename)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read {what}: {error}') from error
    return path, data.get(section) if isinstance(data, dict) else None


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


def _first_existing(package: str, relative: str, kind: str) -> Path:
    """The first of `_candidates` that is a `kind` ('file' or 'folder')."""
    exists = Path.is_file if kind == 'file' else Path.is_dir
    tried = []
    for candidate in _candidates(package, relative):
        if exists(candidate):
            return candidate
        tried.append(str(candidate))
    raise FileNotFoundError(
        f'config {kind} {relative!r} of package {package!r} not found (looked in {tried})')


def package_config_path(package: str, relative: str) -> Path:
    """Return the path of the file `config/<relative>` of `package`."""
    return _first_existing(package, relative, 'file')


def package_config_dir(package: str, relative: str) -> Path:
    """Return the path of the folder `config/<relative>` of `package`."""
    return _first_existing(package, relative, 'folder')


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
