"""Locate the files a package installs under share/<package>/config."""

from pathlib import Path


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
