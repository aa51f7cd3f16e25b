"""What the simulator's command-line tools and the bench scripts share: how a command line
is refused (one line `error: <why>` on stderr, exit status 2, nothing written) and how an
earlier JSON output is read back."""

import json
from pathlib import Path
from typing import Any, Union

from tvf_perception.command_line import refuse, REFUSED  # noqa: F401 (the tools' refusal)


def read_json(path: Union[str, Path], what: str = '') -> Any:
    """The JSON value in the file `path`; ValueError 'cannot read <what> <path>: <why>'."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f'cannot read {what + " " if what else ""}{path}: {error}') from error
