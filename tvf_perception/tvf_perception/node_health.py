"""Node health as an operator reads it on /diagnostics, without ROS: levels, one report.

Every TVF node publishes one diagnostic_msgs/DiagnosticStatus about itself on
`ros_interfaces.DIAGNOSTICS_TOPIC` (the codec and the publisher:
tvf_perception.node_health_messages), named by the node's fully qualified name so that two
cells in two namespaces stay apart. What goes into it is a `NodeHealth`: a level, a one-line
message and the key values an operator needs (ages in seconds, counts, the last error).
Each node builds its own from its state (a plain function beside the node's core), so the
rules that set the level are tested without ROS.

`ChangeFilter` says when a report differs from the last one published (its level or its
message; key values such as ages change all the time and are not a change).
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

# diagnostic_msgs/DiagnosticStatus levels, as plain numbers (no ROS import).
LEVEL_OK = 0
LEVEL_WARN = 1
LEVEL_ERROR = 2
LEVELS = (LEVEL_OK, LEVEL_WARN, LEVEL_ERROR)
LEVEL_NAMES = {LEVEL_OK: 'OK', LEVEL_WARN: 'WARN', LEVEL_ERROR: 'ERROR'}

# Key values that say "nothing yet" (an age of something never received, no error).
NEVER = 'never'
NONE = ''


def format_value(value) -> str:
    """A key value as text: bools as true/false, floats to 4 significant digits, None as
    NONE, anything else as str()."""
    if value is None:
        return NONE
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.4g}' if math.isfinite(value) else str(value)
    return str(value)


def format_age(age_s: Optional[float]) -> str:
    """An age in seconds, or NEVER when the thing never came."""
    return NEVER if age_s is None else f'{age_s:.3f}'


def one_line(text: str) -> str:
    """`text` on one line (a multi-line error joined with ' | ')."""
    return ' | '.join(part.strip() for part in str(text).splitlines() if part.strip())


@dataclass(frozen=True)
class NodeHealth:
    """One node's health: level (LEVELS), a one-line message, (key, value) text pairs."""

    level: int
    message: str
    values: Tuple[Tuple[str, str], ...] = ()

    def __post_init__(self):
        if isinstance(self.level, bool) or self.level not in LEVELS:
            raise ValueError(f'level must be one of {LEVELS}, got {self.level!r}')
        if '\n' in self.message:
            raise ValueError(f'message must be one line, got {self.message!r}')
        for pair in self.values:
            if len(pair) != 2 or not all(isinstance(item, str) for item in pair):
                raise ValueError(f'values must be (key, value) text pairs, got {pair!r}')

    @classmethod
    def of(cls, level: int, message: str, **values) -> 'NodeHealth':
        """A report with `message` made one line and every value formatted (format_value),
        in the order given."""
        return cls(level, one_line(message),
                   tuple((key, format_value(value)) for key, value in values.items()))

    @property
    def value_dict(self):
        return dict(self.values)


class ChangeFilter:
    """Whether a report differs, in level or message, from the last one passed as
    published."""

    def __init__(self):
        self._last: Optional[Tuple[int, str]] = None

    def changed(self, health: NodeHealth) -> bool:
        return self._last != (health.level, health.message)

    def published(self, health: NodeHealth) -> None:
        self._last = (health.level, health.message)
