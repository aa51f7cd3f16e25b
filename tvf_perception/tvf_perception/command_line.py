"""How every command-line tool of the project refuses its input: one line
`[<prog>: ]error: <why>` on stderr (whitespace folded, so the reason stays on one line),
exit status 2 (argparse's own for a bad command line), nothing written."""

import sys
from typing import Any

# The exit status of a refused command line.
REFUSED = 2


def refuse(reason: Any, prog: str = '') -> int:
    """Print the refusal of `reason` on stderr; returns REFUSED, the status to exit with."""
    text = ' '.join(str(reason).split())
    print(f'{prog}: error: {text}' if prog else f'error: {text}', file=sys.stderr)
    return REFUSED
