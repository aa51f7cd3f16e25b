"""What the simulator's command-line tools and the bench scripts share: how a command line
is refused (one line `error: <why>` on stderr, exit status 2, nothing written) and how an
earlier JSON output is read back."""

import json
from pathlib import Path
import sys
from typing import Any, Union

# The exit status of a refused command line (as argparse's own).
REFUSED = 2


def refuse(reason: Any) -> int:
    """Print `error: <reason>` on stderr; returns REFUSED, the status to exit with."""
    print(f'error: {reason}', file=sys.stderr)
    return REFUSED


def read_json(path: Union[str, Path], what: str = '') -> Any:
    """The JSON value in the file `path`; ValueError 'cannot read <what> <path>: <why>'."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f'cannot read {what + " " if what else ""}{path}: {error}') from error
