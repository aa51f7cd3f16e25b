"""Demonstrations by clicking, ROS-free: the state of one teleop episode.

An operator clicks a pick, then a place (world points from RViz or pixels of the colour
map); the place yaw (the block's turn, as the oracle writes it; the pick yaw is always 0)
can be changed until the second click. The pair becomes a command for the executor; once
the executor reports that command (by its stamp) succeeded, it is recorded as a step in the
dataset format (tvf_planner.learning.dataset). Nothing is written before `finish`.

Observations (the episode's frames, N + 1 for N steps; the last one is the goal):
- after step k (= before step k + 1): the first observation stamped after the executor's
  completion time of step k's command;
- before step 1, and before a step whose command follows one that failed or was rejected
  (it records nothing and may have moved things): the latest observation when the step's
  command is sent, which also replaces the frame after the previous step; when the episode
  is finished right after such a command, the latest observation is the goal.
The operator may thus set the scene up, or put it right, before the next command.

Clicks are refused (TeleopRejected, nothing changes) outside the workspace grid, in another
frame than the workspace's, while a command executes or the executor reports busy, before
any executor status, and while no observation is newer than the end of the last command.
A pixel click is also refused when the colour map it was made on is older than the end of
the last command or older than `max_image_age_s`. Times are integer nanoseconds of the ROS
clock (message stamps).

`teleop_health` is the teleop node's report on /diagnostics (tvf_perception.node_health).
"""

from collections import deque
from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Deque, List, Optional, Tuple, Union

import numpy as np

from tvf_executor.status import DONE_STATES, ExecutorReport, NS_PER_S, STATE_SUCCEEDED
from tvf_perception import atomic_io
from tvf_perception.node_health import LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, NodeHealth
from tvf_perception.observation import Observation
from tvf_perception.workspace import PickPlace, Pose2D, Workspace, wrap_angle
from tvf_planner.learning.dataset import (check_task_name, Episode, episode_path, episode_seed,
                                          EpisodeStep, SPLITS)
from tvf_planner.runtime.planning_loop import HeightConfig, tip_heights, TipHeights

SOURCE = 'teleop'
# Observations kept to find the first one after a completion reported late.
_RECENT_OBSERVATIONS = 8
# tvf_perception.atomic_io writes `<folder>/.<name>.<random>.tmp` and renames it over
# `<folder>/<name>`; a writer killed in between leaves this behind.
EPISODE_FILE_PATTERN = 'episode_*.npz'


class TeleopRejected(ValueError):
    """A click or request the session refuses; the message says why. Nothing changed."""


@dataclass(frozen=True)
class TeleopConfig:
    """task: the task name stored in the episode (any name; it is the dataset folder);
    split: 'train' or 'test'; source: the episode's `source`; max_image_age_s: a pixel click
    on an older colour map is refused; command_ack_timeout_s: how long the executor may take
    to report anything about a command before it counts as lost; heights: the tip heights.
    """

    task: str
    split: str = 'train'
    source: str = SOURCE
    max_image_age_s: float = 5.0
    command_ack_timeout_s: float = 5.0
    heights: HeightConfig = field(default_factory=HeightConfig)

    def __post_init__(self):
        check_task_name(self.task)
        if self.split not in SPLITS:
            raise ValueError(f'split must be one of {SPLITS}, got {self.split!r}')
        for name in ('max_image_age_s', 'command_ack_timeout_s'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be positive, got {value!r}')


@dataclass(frozen=True)
class PickStored:
    """The first click of step `step`: the pick (yaw 0) and its pixel (row, col)."""

    step: int
    pick: Pose2D
    pixel: Tuple[int, int]


@dataclass(frozen=True)
class TeleopCommand:
    """The second click of step `step`: the command to send (action and tip heights)."""

    step: int
    action: PickPlace
    heights: TipHeights
    is_random: bool


@dataclass(frozen=True)
class CommandOutcome:
    """The end of a command: its step, whether the step was recorded, and why."""

    step: int
    recorded: bool
    message: str


@dataclass
class _InFlight:
    command: TeleopCommand
    stamp_ns: int
    sent_ns: int
    acked: bool = False


def next_free_seed(root: Union[str, Path], task: str, split: str) -> int:
    """The first seed of the split's sequence (even for train, odd for test) that has no
    episode file of `task` under `root`."""
    index = 0
    while episode_path(root, task, split, episode_seed(split, index)).exists():
        index += 1
    return episode_seed(split, index)


def remove_stale_temp_files(folder: Union[str, Path], min_age_s: float,
                            now_s: Optional[float] = None) -> List[Path]:
    """Delete the temporary episode files a killed writer left in `folder` (those last
    modified at least `min_age_s` ago: a younger one may belong to a writer at work);
    returns the files removed."""
    return atomic_io.remove_stale_temp_files(folder, min_age_s, now_s, EPISODE_FILE_PATTERN)


def image_click_pixel(x: float, y: float, workspace: Workspace) -> Tuple[int, int]:
    """(row, col) of an rqt_image_view click: x is the column, y the row, in image pixels.
    rqt_image_view rounds to whole pixels, so a click on the last half of the last row or
    column reads as the image size: that is the last pixel. TeleopRejected outside."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise TeleopRejected(f'pixel click ({x}, {y}) is not finite')
    if not (0 <= x <= workspace.cols and 0 <= y <= workspace.rows):
        raise TeleopRejected(f'pixel click at column {x:g}, row {y:g} is outside the '
                             f'{workspace.rows} x {workspace.cols} colour map')
    return min(int(math.floor(y)), workspace.rows - 1), min(int(math.floor(x)),
                                                            workspace.cols - 1)


class TeleopSession:
    """One episode being demonstrated (module docstring). Not thread-safe: the node calls
    it from one callback group."""

    def __init__(self, workspace: Workspace, config: TeleopConfig, seed: int):
        self.workspace = workspace
        self.config = config
        self.place_yaw = 0.0
        self.max_image_age_s = float(config.max_image_age_s)
        self.observation: Optional[Observation] = None
        self.observation_stamp_ns: Optional[int] = None
        self.executor: Optional[ExecutorReport] = None
        self._recent: Deque[Tuple[int, Observation]] = deque(maxlen=_RECENT_OBSERVATIONS)
        self._fresh_after_ns: Optional[int] = None
        self._in_flight: Optional[_InFlight] = None
        self.start_episode(seed)

    # --- the episode ----------------------------------------------------------------------
    def start_episode(self, seed: int) -> None:
        """Begin a new episode with id `seed`: no steps, no pending pick, not random. The
        yaw, the observations and what the executor does carry over."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f'seed must be an integer >= 0, got {seed!r}')
        self.seed = int(seed)
        self._pick: Optional[PickStored] = None
        self._random = False
        self._frames: List[Observation] = []
        # Whether the next frame is the first observation after the last step's completion.
        self._awaiting_after = False
        self._steps: List[EpisodeStep] = []
        self._failed = 0
        # A command still executing goes on, but is no longer part of an episode.
        self._in_flight = None

    @property
    def steps(self) -> Tuple[EpisodeStep, ...]:
        return tuple(self._steps)

    @property
    def num_frames(self) -> int:
        return len(self._frames)

    @property
    def failed_steps(self) -> int:
        """Commands of this episode that were not recorded (failed, rejected, lost)."""
        return self._failed

    @property
    def pending_pick(self) -> Optional[PickStored]:
        return self._pick

    @property
    def is_random(self) -> bool:
        """Whether the next step is marked as a deliberate random action."""
        return self._random

    @property
    def executing(self) -> bool:
        """Whether a command of this episode was sent and is not over yet."""
        return self._in_flight is not None

    def _step_number(self) -> int:
        return self._in_flight.command.step if self._in_flight else len(self._steps) + 1

    # --- inputs -------------------------------------------------------------------------
    def observe(self, observation: Observation, stamp_ns: int) -> None:
        """A new observation (colour and height map of one stamp); older ones are ignored."""
        if observation.shape != tuple(self.workspace.shape):
            raise ValueError(f'observation is {observation.shape}, the workspace grid '
                             f'{self.workspace.shape}')
        stamp_ns = int(stamp_ns)
        if self.observation_stamp_ns is not None and stamp_ns <= self.observation_stamp_ns:
            return
        self.observation, self.observation_stamp_ns = observation, stamp_ns
        self._recent.append((stamp_ns, observation))
        if self._awaiting_after and stamp_ns > self._fresh_after_ns:
            self._frames.append(observation)
            self._awaiting_after = False

    def report(self, report: ExecutorReport) -> Optional[CommandOutcome]:
        """An executor status; returns the outcome when it concludes our command."""
        self.executor = report
        flight = self._in_flight
        completion = report.completion_ns if report.completion_ns is not None \
            else report.command_stamp_ns
        if flight is not None and report.command_stamp_ns == flight.stamp_ns:
            flight.acked = True
            if report.state not in DONE_STATES:
                return None
            self._in_flight = None
            command = flight.command
            if report.state == STATE_SUCCEEDED:
                self._steps.append(EpisodeStep.from_action(command.action, self.workspace,
                                                           command.is_random))
                self._random = False
                message = f'step {command.step} recorded'
            else:
                self._failed += 1
                message = f'step {command.step} not recorded: executor {report.message}'
            self._after_command(completion, report.state == STATE_SUCCEEDED)
            return CommandOutcome(command.step, report.state == STATE_SUCCEEDED, message)
        if flight is None and report.state in DONE_STATES and (
                self._fresh_after_ns is None or completion > self._fresh_after_ns):
            # Another command (not ours, or one we gave up on) ended: the scene may differ.
            self._after_command(completion, succeeded=False)
        return None

    def _after_command(self, completion_ns: int, succeeded: bool) -> None:
        """A command ended: the frames wait for the first map after it (a step was
        recorded) or for the next command (module docstring)."""
        self._fresh_after_ns = max(int(completion_ns), self._fresh_after_ns or 0)
        del self._frames[len(self._steps):]
        self._awaiting_after = succeeded
        if succeeded:
            fresh = next((o for s, o in self._recent if s > self._fresh_after_ns), None)
            if fresh is not None:  # it arrived before the executor's report
                self._frames.append(fresh)
                self._awaiting_after = False

    def check_ack(self, now_ns: int) -> Optional[str]:
        """Give up on a command the executor reported nothing about within
        command_ack_timeout_s (nothing recorded); returns why, or None."""
        flight = self._in_flight
        if flight is None or flight.acked:
            return None
        waited_s = (now_ns - flight.sent_ns) / NS_PER_S
        if waited_s <= self.config.command_ack_timeout_s:
            return None
        self._in_flight = None
        self._failed += 1
        self._after_command(now_ns, succeeded=False)
        return (f'step {flight.command.step} not recorded: the executor reported nothing about '
                f'its command within {self.config.command_ack_timeout_s:.1f} s (is it running?)')

    # --- clicks -------------------------------------------------------------------------
    def click_world(self, x: float, y: float, frame_id: str
                    ) -> Union[PickStored, TeleopCommand]:
        """A clicked point (metres in `frame_id`): the pick, or the place and its command."""
        workspace = self.workspace
        if frame_id != workspace.frame_id:
            raise TeleopRejected(f'clicked point is in frame {frame_id!r}, not the workspace '
                                 f'frame {workspace.frame_id!r} (set it as the fixed frame)')
        if not (math.isfinite(x) and math.isfinite(y)):
            raise TeleopRejected(f'clicked point ({x}, {y}) is not finite')
        row, col = workspace.world_to_pixel(x, y)
        if not (workspace.contains(x, y) and workspace.pixel_in_grid(row, col)):
            raise TeleopRejected(
                f'click at ({x:.3f}, {y:.3f}) m is outside the workspace (x {workspace.x_min}'
                f'..{workspace.x_max} m, y {workspace.y_min}..{workspace.y_max} m)')
        self._check_ready()
        return self._click(Pose2D(float(x), float(y)), (row, col))

    def click_pixel(self, row: int, col: int, image_stamp_ns: Optional[int], now_ns: int
                    ) -> Union[PickStored, TeleopCommand]:
        """A click on pixel (row, col) of the colour map stamped `image_stamp_ns`."""
        workspace = self.workspace
        if not workspace.pixel_in_grid(row, col):
            raise TeleopRejected(f'pixel ({row}, {col}) is outside the {workspace.rows} x '
                                 f'{workspace.cols} colour map')
        self._check_ready()
        if image_stamp_ns is None:
            raise TeleopRejected('no colour map received yet: nothing to click on')
        if self._fresh_after_ns is not None and image_stamp_ns <= self._fresh_after_ns:
            raise TeleopRejected('stale image: the colour map was taken before the last '
                                 'command ended; click on the new one')
        age_s = (now_ns - image_stamp_ns) / NS_PER_S
        if age_s > self.max_image_age_s:
            raise TeleopRejected(f'stale image: the colour map is {age_s:.2f} s old (at most '
                                 f'{self.max_image_age_s:.2f} s): is perception running?')
        x, y = workspace.pixel_to_world(row, col)
        return self._click(Pose2D(x, y), (int(row), int(col)))

    def _check_ready(self) -> None:
        if self._in_flight is not None:
            raise TeleopRejected(f'the executor is busy with step {self._in_flight.command.step}'
                                 f': click again once it is over')
        if self.executor is None:
            raise TeleopRejected('no executor status received yet: is the executor running?')
        if self.executor.busy:
            raise TeleopRejected(f'the executor is busy ({self.executor.message}): click '
                                 f'again once it is over')
        if self.observation_stamp_ns is None:
            raise TeleopRejected('no heightmap received yet: is perception running?')
        if self._fresh_after_ns is not None and \
                self.observation_stamp_ns <= self._fresh_after_ns:
            raise TeleopRejected('stale: no heightmap taken after the last command ended yet; '
                                 'click again in a moment')

    def _click(self, position: Pose2D, pixel: Tuple[int, int]
               ) -> Union[PickStored, TeleopCommand]:
        step = len(self._steps) + 1
        if self._pick is None:
            self._pick = PickStored(step, Pose2D(position.x, position.y, 0.0), pixel)
            return self._pick
        action = PickPlace(self._pick.pick, Pose2D(position.x, position.y, self.place_yaw))
        try:
            heights = tip_heights(self.observation.height_m, action, self.workspace,
                                  self.config.heights)
        except ValueError as error:
            raise TeleopRejected(str(error)) from error
        return TeleopCommand(step, action, heights, self._random)

    def command_sent(self, command: TeleopCommand, stamp_ns: int, now_ns: int) -> None:
        """The node published `command` (the place click's result) stamped `stamp_ns`."""
        if self._in_flight is not None:
            raise RuntimeError('command_sent while another command is executing')
        if self._pick is None or command.action.pick != self._pick.pick:
            raise RuntimeError('command_sent for a command other than the pending pick')
        if len(self._frames) == len(self._steps):  # step 1, or after a failed command
            self._frames.append(self.observation)  # fresh: the click was accepted
        self._in_flight = _InFlight(command, int(stamp_ns), int(now_ns))
        self._pick = None

    # --- requests -----------------------------------------------------------------------
    def set_place_yaw(self, yaw_rad: float) -> None:
        """The place yaw of the next place click (radians, wrapped to [-pi, pi))."""
        if not (isinstance(yaw_rad, (int, float)) and math.isfinite(yaw_rad)):
            raise TeleopRejected(f'place yaw must be a finite number, got {yaw_rad!r}')
        self.place_yaw = float(wrap_angle(yaw_rad))

    def set_max_image_age(self, seconds: float) -> None:
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
            raise TeleopRejected(f'max image age must be positive, got {seconds!r}')
        self.max_image_age_s = float(seconds)

    def mark_random(self, is_random: bool) -> None:
        """Mark the next step as a deliberate random action (cleared once it is recorded)."""
        self._random = bool(is_random)

    def undo(self) -> str:
        """Forget the pending pick; TeleopRejected when there is none (a step sent to the
        executor cannot be undone)."""
        if self._pick is not None:
            pick = self._pick.pick
            self._pick = None
            return f'pick at ({pick.x:.3f}, {pick.y:.3f}) m undone'
        if self._in_flight is not None:
            raise TeleopRejected(f'nothing to undo: step {self._in_flight.command.step} was '
                                 f'sent to the executor and cannot be undone')
        if self._steps:
            raise TeleopRejected(f'nothing to undo: step {len(self._steps)} was executed and '
                                 f'recorded and cannot be undone (abort drops the episode)')
        raise TeleopRejected('nothing to undo: no pick is pending')

    def finish(self) -> Episode:
        """The episode so far (a pending pick is not part of it); changes nothing, so the
        caller writes it and then starts the next episode."""
        if self._in_flight is not None:
            raise TeleopRejected(f'step {self._in_flight.command.step} is executing: finish '
                                 f'once it is over')
        if not self._steps:
            raise TeleopRejected('no step recorded yet: nothing to write')
        frames = list(self._frames)
        if len(frames) == len(self._steps) and not self._awaiting_after and \
                self.observation_stamp_ns > self._fresh_after_ns:
            frames.append(self.observation)  # the last command failed: the scene now
        if len(frames) != len(self._steps) + 1:
            raise TeleopRejected('waiting for the heightmap after the last command (the goal '
                                 'image): finish again in a moment')
        return Episode.from_observations(
            task=self.config.task, split=self.config.split, seed=self.seed,
            source=self.config.source, workspace=self.workspace, observations=frames,
            steps=self._steps, info={'commands_not_recorded': self._failed})

    def abort(self) -> str:
        """Drop the episode (nothing is written); the same seed is used for the next one."""
        message = f'episode {self.seed} aborted: {len(self._steps)} recorded steps dropped'
        if self._in_flight is not None:
            message += (f'; the command of step {self._in_flight.command.step} runs to its end '
                        f'on the executor')
        self.start_episode(self.seed)
        return message

    # --- status -------------------------------------------------------------------------
    @property
    def status_text(self) -> str:
        """What the session waits for next."""
        head = f'episode {self.seed}, step {self._step_number()}'
        if self._in_flight is not None:
            return f'{head}: executing'
        if self.observation_stamp_ns is None:
            return f'{head}: waiting for a heightmap'
        if self.executor is None:
            return f'{head}: waiting for the executor status'
        if self.executor.busy:
            return f'{head}: waiting, the executor is busy'
        if self._fresh_after_ns is not None and \
                self.observation_stamp_ns <= self._fresh_after_ns:
            return f'{head}: waiting for a heightmap taken after the last command'
        random = ', marked random' if self._random else ''
        if self._pick is not None:
            return (f'{head}: waiting for the place click (place yaw '
                    f'{math.degrees(self.place_yaw):.1f} deg{random})')
        return f'{head}: waiting for the pick click ({len(self._steps)} steps recorded{random})'


def teleop_health(session: TeleopSession, status: str, lost_command: str = '') -> NodeHealth:
    """The teleop node's health: ERROR while `lost_command` says the executor reported
    nothing about the last command, WARN after a refused click or request (`status`
    'rejected: ...') or while no heightmap has come, else OK; the message is the status (or
    the lost command)."""
    if lost_command:
        level, message = LEVEL_ERROR, lost_command
    elif status.startswith('rejected') or session.observation is None:
        level, message = LEVEL_WARN, status
    else:
        level, message = LEVEL_OK, status
    return NodeHealth.of(level, message, task=session.config.task, split=session.config.split,
                         episode=session.seed, recorded_steps=len(session.steps),
                         failed_steps=session.failed_steps,
                         pending_pick=session.pending_pick is not None,
                         executing=session.executing)
