"""Where the shipped model checkpoints live, so that nodes and tools default to them.

The folder is, in order: $TVF_MODELS_DIR if set; the repository's `models/` folder when the
package runs from its source tree (an editable install or colcon --symlink-install);
otherwise `share/tvf_planner/models` of the install (ament index, else the interpreter's
prefix). It holds `gctn.pt` and `vf.pt`.
"""

import os
from pathlib import Path
import sys

MODELS_DIR_ENV = 'TVF_MODELS_DIR'
GCTN_FILE = 'gctn.pt'
VF_FILE = 'vf.pt'
_PACKAGE = 'tvf_planner'


def _source_tree_models() -> Path:
    # tvf_planner/tvf_planner/models/shipped.py -> the repository root is three folders up.
    return Path(__file__).resolve().parents[3] / 'models'


def _share_models() -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(_PACKAGE)) / 'models'
    except (ImportError, LookupError, ValueError, OSError):
        return Path(sys.prefix) / 'share' / _PACKAGE / 'models'


def models_dir() -> Path:
    """The folder of the shipped checkpoints (module docstring); it may not exist yet."""
    configured = os.environ.get(MODELS_DIR_ENV, '')
    if configured:
        return Path(configured)
    source = _source_tree_models()
    if source.is_dir() and (source.parent / _PACKAGE / _PACKAGE).is_dir():
        return source
    return _share_models()


def default_gctn_path() -> Path:
    return models_dir() / GCTN_FILE


def default_vf_path() -> Path:
    return models_dir() / VF_FILE


def missing_model_message(kind: str, path) -> str:
    """What to say when the `kind` ('gctn' or 'vf') checkpoint at `path` is missing."""
    return (f'the {kind} checkpoint {path} does not exist. The shipped {kind}.pt is in the '
            f'models/ folder of the repository and is installed into share/{_PACKAGE}/models by '
            f'colcon build or pip install (rebuild, or set {MODELS_DIR_ENV} to that folder); '
            f'or train one: tvf-train --model {kind} (models/README.md)')
