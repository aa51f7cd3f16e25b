"""The executor's status contract, without ROS: states, status keys, stamps, the report.

The executor publishes one status per change (tvf_executor.status_messages encodes it as a
diagnostic_msgs/DiagnosticArray); the planner, teleop and the demo read it back as an
`ExecutorReport`. Every state name and key is defined here once. `executor_health` is the
executor node's report on /diagnostics (tvf_perception.node_health), a separate contract.
"""

from collections import deque
from dataclasses import dataclass
import threading
from typing import Optional

from tvf_perception.frame_sync import NS_PER_S  # noqa: F401 (re-exported)
# diagnostic_msgs/DiagnosticStatus levels, as plain numbers (re-exported for the executor).
from tvf_perception.node_health import (format_age, LEVEL_ERROR, LEVEL_OK,  # noqa: F401
                                        LEVEL_WARN, NodeHealth)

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


class PickHeightMonitor:
    """How often the recent grips needed the pick search: a suction cup that finds its block
    below the height the map gave, pick after pick, says the cameras read block tops high
    (a height calibration off, or depth noise the fusion does not take out).

    monitor.record(gripped_below_m)   # after each grip (0: at the commanded height)
    monitor.warning()                 # '' or the one-line reason to check the cameras

    Thread-safe: the executor records from its run thread, the health timer reads.
    """

    def __init__(self, window: int = 10, warn_count: int = 3):
        if not 1 <= warn_count <= window:
            raise ValueError(f'PickHeightMonitor needs 1 <= warn_count <= window, got '
                             f'{warn_count} and {window}')
        self.warn_count = warn_count
        self._lock = threading.Lock()
        self._recent = deque(maxlen=window)

    def record(self, gripped_below_m: float) -> None:
        with self._lock:
            self._recent.append(max(0.0, float(gripped_below_m)))

    def _depths(self):
        with self._lock:
            return list(self._recent)

    @property
    def searched(self) -> int:
        """How many of the recent grips were below the commanded height."""
        return _below(self._depths())

    def summary(self) -> str:
        """'k of n' recent grips below the commanded height, with the deepest."""
        return _grips_summary(self._depths())

    def warning(self) -> str:
        depths = self._depths()  # one snapshot for the count and the text
        if _below(depths) < self.warn_count:
            return ''
        return (f'{_grips_summary(depths)}: the map reads block tops high; check the height '
                'calibration of the cameras (perception check_calibration)')


def _below(depths) -> int:
    return sum(1 for depth in depths if depth > 0)


def _grips_summary(depths) -> str:
    if not depths:
        return 'no grips yet'
    deepest = max(depths)
    return (f'{_below(depths)} of the last {len(depths)} grips below the pick height'
            + (f' (down to {deepest * 1000:.0f} mm)' if deepest > 0 else ''))


def executor_health(status, last_failure: str, joint_states_age_s: Optional[float],
                    joint_state_timeout_s: float, trajectory_subscribers: int,
                    trajectory_topic: str, joint_states_topic: str,
                    pick_heights: Optional[PickHeightMonitor] = None) -> NodeHealth:
    """The executor node's health from its current status (an execution.ExecutorStatus:
    state, phase, message, level) and its link to the robot.

    ERROR while a command would be refused before moving: nothing subscribes to the
    trajectory topic, or the joint states are missing or older than
    `joint_state_timeout_s`. Otherwise the status's own level (a failed command ERROR, a
    rejected or stopped one WARN) with its message; OK when idle, executing or succeeded.
    `last_failure` is the message of the latest command that failed, was rejected or was
    stopped ('' for none). With `pick_heights`, an otherwise OK report is a WARN while its
    warning holds, and the grips' summary is a value."""
    problems = []
    if trajectory_subscribers == 0:
        problems.append(f'nothing subscribes to {trajectory_topic}')
    if joint_states_age_s is None:
        problems.append(f'no joint states on {joint_states_topic}')
    elif joint_states_age_s > joint_state_timeout_s:
        problems.append(f'joint states on {joint_states_topic} are stale')
    if problems:
        level, message = LEVEL_ERROR, 'not ready: ' + '; '.join(problems)
    else:
        level, message = status.level, status.message
    values = {}
    if pick_heights is not None:
        warning = pick_heights.warning()
        if warning and level == LEVEL_OK:
            level, message = LEVEL_WARN, warning
        values['pick_heights'] = pick_heights.summary()
    return NodeHealth.of(level, message, state=status.state, phase=status.phase,
                         last_failure=last_failure,
                         joint_states_age_s=format_age(joint_states_age_s),
                         trajectory_subscribers=trajectory_subscribers, **values)
