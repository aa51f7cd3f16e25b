"""The executor's status contract, without ROS: states, status keys, stamps, the report.

The executor publishes one status per change (tvf_executor.status_messages encodes it as a
diagnostic_msgs/DiagnosticArray); the planner, teleop and the demo read it back as an
`ExecutorReport`. Every state name and key is defined here once.
"""

from dataclasses import dataclass
from typing import Optional

NS_PER_S = 1_000_000_000

STATE_IDLE = 'idle'
STATE_EXECUTING = 'executing'
STATE_SUCCEEDED = 'succeeded'
STATE_REJECTED = 'rejected'
STATE_FAILED = 'failed'
# Ended by the stop service (or a signal): the arm holds, a held block stays held.
STATE_STOPPED = 'stopped'
STATES = (STATE_IDLE, STATE_EXECUTING, STATE_SUCCEEDED, STATE_REJECTED, STATE_FAILED,
          STATE_STOPPED)
# A command is over in any of these.
DONE_STATES = (STATE_SUCCEEDED, STATE_REJECTED, STATE_FAILED, STATE_STOPPED)
# The planner may send a new command in these states (after a newer observation).
READY_STATES = (STATE_IDLE, *DONE_STATES)

# The reason of a command that failed because the suction gripped nothing starts with
# this: the tip went back up empty and the scene is as it was, so the planner replans.
REASON_NO_GRASP = 'no grasp'

# The key values of a status, in this order.
KEY_STATE = 'state'
KEY_PHASE = 'phase'
KEY_COMMAND_STAMP = 'command_stamp'
KEY_COMPLETION_TIME = 'completion_time'
KEY_REASON = 'reason'

# diagnostic_msgs/DiagnosticStatus levels, as plain numbers (no ROS import).
LEVEL_OK = 0
LEVEL_WARN = 1
LEVEL_ERROR = 2

# The name of the executor's DiagnosticStatus.
STATUS_NAME = 'tvf_executor'


@dataclass(frozen=True, order=True)
class Stamp:
    """A ROS time (builtin_interfaces/Time) without ROS: whole seconds and nanoseconds."""

    sec: int = 0
    nanosec: int = 0

    def __post_init__(self):
        if not (0 <= int(self.nanosec) < NS_PER_S):
            raise ValueError(f'nanosec must be in [0, 1e9), got {self.nanosec}')
        object.__setattr__(self, 'sec', int(self.sec))
        object.__setattr__(self, 'nanosec', int(self.nanosec))

    @classmethod
    def from_nanoseconds(cls, nanoseconds: int) -> 'Stamp':
        sec, nanosec = divmod(int(nanoseconds), NS_PER_S)
        return cls(sec, nanosec)

    @property
    def nanoseconds(self) -> int:
        return self.sec * NS_PER_S + self.nanosec

    def __str__(self) -> str:
        return f'{self.sec}.{self.nanosec:09d}'


def stamp_text_to_ns(text: str) -> Optional[int]:
    """Nanoseconds of a stamp written as `str(Stamp)`, 'sec.nanosec'; None for '';
    ValueError for anything else."""
    if text == '':
        return None
    sec, dot, nanosec = text.partition('.')
    if not dot or not sec.isdigit() or len(nanosec) != 9 or not nanosec.isdigit():
        raise ValueError(f'stamp {text!r} is not written as <sec>.<9-digit nanosec>')
    return int(sec) * NS_PER_S + int(nanosec)


@dataclass(frozen=True)
class ExecutorReport:
    """One executor status as its readers see it: the state, the stamp of the command it
    refers to and, for a command that is over, its completion time (ns)."""

    state: str
    command_stamp_ns: int
    completion_ns: Optional[int] = None
    message: str = ''

    def __post_init__(self):
        if self.state not in STATES:
            raise ValueError(f'unknown executor state {self.state!r}; expected one of '
                             f'{list(STATES)}')

    @property
    def busy(self) -> bool:
        return self.state == STATE_EXECUTING

    @property
    def done(self) -> bool:
        return self.state in DONE_STATES
