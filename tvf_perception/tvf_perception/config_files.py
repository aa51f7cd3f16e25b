"""Locate the files a package installs under share/<package>/config."""

from pathlib import Path


def package_config_path(package: str, relative: str) -> Path:
    """Return the path of `config/<relative>` of `package`.

    An installed package (colcon, `ros2 run`) keeps its config in the ament share
    directory; an editable pip install keeps it next to the sources. The source tree is
    tried first so that an edit is seen without reinstalling.
    """
    module_dir = Path(__import__(package).__file__).resolve().parent
    source_candidate = module_dir.parent / 'config' / relative
    if source_candidate.is_file():
        return source_candidate
    try:
        from ament_index_python.packages import get_package_share_directory
        share_candidate = Path(get_package_share_directory(package)) / 'config' / relative
    except (ImportError, LookupError, ValueError):
        share_candidate = None
    if share_candidate is not None and share_candidate.is_file():
        return share_candidate
    raise FileNotFoundError(
        f'config file {relative!r} of package {package!r} not found (looked in '
        f'{source_candidate} and the ament share directory)')
