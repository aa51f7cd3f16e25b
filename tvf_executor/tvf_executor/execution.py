"""The executor's ROS-free core: commands, the status it reports, and one pick-and-place run.

A command is a pick pose and a place pose in the base frame (position x, y: the SE(2)
position; position z: the suction-tip height to reach; orientation: a yaw about the
vertical). `command_from_poses` turns the raw numbers into a `PickPlaceCommand` or raises
`CommandRejected`; `plan_command` plans it (`motion.plan_pick_place`) and checks every
sample against the limits once more, still before anything moves.

`PickPlaceRun` executes a plan through a `RobotLink` (the node's publishers, subscriptions
and suction client; a plain fake in the tests): per phase it sends the samples, waits until
the trajectory's duration has passed and the joint states show its final point reached
(within duration + motion_timeout_s), and switches the suction at the bottom of the
descents. The grasp is checked before lifting; without one the suction is switched off and
the tip goes straight back up (and home).

Ending a run early:
- `stop(reason)` (the stop service, SIGINT/SIGTERM), from any thread: the hold (a one-point
  trajectory at the measured joint positions) is sent before it returns, and nothing is
  sent after it; the run ends in state `stopped`.
- a fault (the robot or the suction service stops answering, a phase misses its deadline):
  the run aborts in state `failed`, sending the same hold while the joint states are live.
Either way the suction is left as it is, so a held block stays held; the operator decides
what happens to it (the node's release service).

`StatusBoard` owns the state the node reports (idle, executing <phase>, succeeded,
rejected, failed, stopped), thread-safe, so the worker thread and the node's callbacks share
it. Watchdog times are steady-clock seconds (`time.monotonic` in the node): a robot that
stops answering is a wall-clock matter even when the ROS clock runs on simulation time.
"""

from dataclasses import dataclass, replace
import threading
from typing import Callable, List, Optional, Protocol, Sequence, Tuple

import numpy as np

from tvf_executor.kinematics import PandaKinematics
from tvf_executor.motion import MotionPlan, MotionRejected, plan_pick_place, plan_pick_search
from tvf_executor.robot import JointLimits, RobotDescription
from tvf_executor.status import (KEY_COMMAND_STAMP, KEY_COMPLETION_TIME, KEY_PHASE, KEY_REASON,
                                 KEY_STATE, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, READY_STATES,
                                 REASON_NO_GRASP, Stamp, STATE_EXECUTING, STATE_FAILED, STATE_IDLE,
                                 STATE_REJECTED, STATE_STOPPED, STATE_SUCCEEDED)
from tvf_executor.trajectory import (check_limits, JointTrajectorySamples, limit_tip_speed,
                                     plan_joint_motion, TrajectoryError)
from tvf_perception.validation import (require_bool, require_nonnegative_float, require_number,
                                       require_positive_float)
from tvf_perception.workspace import PickPlace, Pose2D, Workspace

# Phases the run adds to the plan's own (motion.PHASE_*): going down the plan's pick
# search, and after a failed grasp.
PHASE_SEARCH_PICK = 'search_pick'
PHASE_BACK_FROM_SEARCH = 'back_from_search'
PHASE_RETREAT_FROM_PICK = 'retreat_from_pick'
PHASE_HOME_AFTER_MISS = 'home'


class CommandRejected(ValueError):
    """A command that is refused before anything moves; the message says why."""


class ExecutionFailed(RuntimeError):
    """A run that had to stop; the message is the reason reported as 'failed: <reason>'."""


class RunStopped(ExecutionFailed):
    """The run was stopped on request (PickPlaceRun.stop); reported as 'stopped: <reason>'."""


@dataclass(frozen=True)
class ExecutorConfig:
    """Tuning of the executor (the node's parameters of the same names).

    goal_tolerance_rad: a phase is done when every joint is this close to its final point
        (and the trajectory's duration has passed).
    motion_timeout_s: extra time beyond a trajectory's duration to reach its final point.
    joint_state_timeout_s: joint states older than this mean the robot stopped answering.
    suction_timeout_s: how long a suction service call (and finding the service) may take.
    suction_retry_s: the node sends a suction request unanswered this long once more
        (within suction_timeout_s, the earlier ones still pending): switching is
        idempotent, and one lost reply must not fail the command.
    grasp_timeout_s: how long to wait for the grasp sensor to report a grip.
    approach_height_m: the tip's height above pick and place before and after a descent.
    transfer_height_m: the lowest tip height while carrying a block from pick to place (its
        bottom then hangs one block lower): above the tallest structure on the table plus a
        block, or the held block sweeps the top off a tower it passes (0 = no floor).
    safety_factor: fraction of the robot's joint velocity, acceleration and jerk limits
        planned to.
    max_tip_speed_m_s: the fastest the suction tip moves in any phase (Cartesian limit).
    final_approach_distance_m: the last part of both descents (onto the block, onto the
        place), planned as its own line at final_approach_speed_m_s (0 = no separate part).
    final_approach_speed_m_s: the tip speed limit of that final approach.
    put_down_tip_height_m: the tip height at which the put-down service releases a held
        block: a block standing on the table, plus a small release clearance.
    sample_dt_s: trajectory sample period (every sample is sent).
    max_tilt_rad: the largest tilt of a command's orientation from a pure yaw.
    hold_time_s: time_from_start of the single point of a hold trajectory.
    return_home: end each command (and a missed grasp) at the home pose, clear of the cameras.
    poll_period_s: how often a waiting run looks at the joint states.
    settle_speed_rad_s: before the suction switches (at the bottom of a descent) every joint
        must move slower than this, measured over settle_window_s of joint states: a
        controller starts a trajectory when it arrives, so the arm can still be closing the
        last millimetres when the run's own clock says the motion is over.
    settle_window_s: the span of joint states that speed is measured over.
    pick_search_depth_m: where the suction holds nothing at the pick height the command
        gave, the tip goes on down, `pick_search_step_m` at a time at the final approach
        speed, switching the suction on at each step, this far at most (0 = no search): a
        map made from real depth cameras reads a block's top a few millimetres high now and
        then, and a fresh map of the same scene reads it the same. The retreat after a
        missed grasp goes back up the same way.
    pick_search_step_m: the step of that search; at most the distance at which the
        gripper takes hold of a block (a suction cup's compliance).
    """

    goal_tolerance_rad: float = 5e-3
    motion_timeout_s: float = 2.0
    joint_state_timeout_s: float = 0.5
    suction_timeout_s: float = 1.0
    suction_retry_s: float = 0.5
    grasp_timeout_s: float = 0.5
    approach_height_m: float = 0.10
    transfer_height_m: float = 0.20
    # Conservative real-robot speeds (docs/real_cell_bringup.md); the simulator's parameter
    # file (config/params/executor_sim.yaml) runs faster.
    safety_factor: float = 0.4
    max_tip_speed_m_s: float = 0.25
    final_approach_distance_m: float = 0.03
    final_approach_speed_m_s: float = 0.05
    put_down_tip_height_m: float = 0.045
    sample_dt_s: float = 0.01
    max_tilt_rad: float = 0.01
    hold_time_s: float = 0.2
    return_home: bool = True
    poll_period_s: float = 0.005
    settle_speed_rad_s: float = 0.005
    settle_window_s: float = 0.05
    pick_search_depth_m: float = 0.006
    pick_search_step_m: float = 0.002

    def __post_init__(self):
        for name in ('goal_tolerance_rad', 'motion_timeout_s', 'joint_state_timeout_s',
                     'suction_timeout_s', 'suction_retry_s', 'grasp_timeout_s',
                     'approach_height_m', 'sample_dt_s', 'max_tilt_rad', 'hold_time_s',
                     'poll_period_s', 'max_tip_speed_m_s', 'final_approach_speed_m_s',
                     'settle_speed_rad_s', 'settle_window_s',
                     'put_down_tip_height_m', 'pick_search_step_m'):
            require_positive_float(f'executor {name}', getattr(self, name))
        require_number('executor safety_factor', self.safety_factor, low=0.0, high=1.0,
                       low_open=True)
        require_nonnegative_float('executor transfer_height_m', self.transfer_height_m)
        require_nonnegative_float('executor pick_search_depth_m', self.pick_search_depth_m)
        require_nonnegative_float('executor final_approach_distance_m',
                                  self.final_approach_distance_m, below=self.approach_height_m)
        require_bool('executor return_home', self.return_home)


@dataclass(frozen=True)
class PickPlaceCommand:
    """A checked command: the SE(2) action and the two suction-tip heights (m)."""

    action: PickPlace
    pick_height_m: float
    place_height_m: float


def _tilt_and_yaw(quat_xyzw: np.ndarray) -> Tuple[float, float]:
    x, y, z, w = quat_xyzw / np.linalg.norm(quat_xyzw)
    # The rotated z axis has z component 1 - 2 (x^2 + y^2): its angle from vertical is the tilt.
    tilt = float(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))
    return tilt, float(2.0 * np.arctan2(z, w))


def command_from_poses(positions, quats_xyzw, frame_id: str, workspace: Workspace,
                       max_tilt_rad: float) -> PickPlaceCommand:
    """The command of a [pick, place] pose pair given as positions (N, 3) and orientations
    (N, 4, xyzw) in `frame_id` ('' means the workspace frame).

    Raises CommandRejected for another frame, not exactly two poses, non-finite numbers, a
    zero quaternion or an orientation tilted from a pure yaw by more than `max_tilt_rad`.
    Workspace bounds and reachability are judged by `plan_command`.
    """
    if frame_id not in ('', workspace.frame_id):
        raise CommandRejected(f'frame {frame_id!r} is not the workspace frame '
                              f'{workspace.frame_id!r}')
    positions = np.asarray(positions, dtype=np.float64)
    quats = np.asarray(quats_xyzw, dtype=np.float64)
    count = len(positions)
    if count != 2 or positions.shape != (2, 3) or quats.shape != (2, 4):
        raise CommandRejected(f'a command needs exactly 2 poses [pick, place], got {count}')
    poses = []
    for label, position, quat in zip(('pick', 'place'), positions, quats):
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))):
            raise CommandRejected(f'{label} pose has non-finite values: position '
                                  f'{position.tolist()}, orientation {quat.tolist()}')
        with np.errstate(over='ignore'):  # a huge quaternion's norm overflows to inf
            norm = np.linalg.norm(quat)
        if not (1e-6 <= norm < 1e150):
            raise CommandRejected(f'{label} orientation {quat.tolist()} is not a rotation')
        tilt, yaw = _tilt_and_yaw(quat)
        if tilt > max_tilt_rad:
            raise CommandRejected(f'{label} orientation is tilted by {tilt:.4f} rad from a '
                                  f'yaw about z (limit {max_tilt_rad:.4f} rad)')
        poses.append((Pose2D(float(position[0]), float(position[1]), yaw), float(position[2])))
    (pick, pick_height), (place, place_height) = poses
    return PickPlaceCommand(PickPlace(pick, place), pick_height, place_height)


def plan_command(command: PickPlaceCommand, q_start, kinematics: PandaKinematics,
                 workspace: Workspace, config: ExecutorConfig) -> MotionPlan:
    """The motion plan of `command` from q_start, every phase re-checked against the limits;
    CommandRejected (with the planner's reason) if there is none."""
    description = kinematics.description
    q_home = description.home_joint_positions if config.return_home else None
    try:
        plan = plan_pick_place(command.action, command.pick_height_m, command.place_height_m,
                               q_start, kinematics, description.joint_limits, workspace,
                               approach_height_m=config.approach_height_m,
                               transfer_height_m=config.transfer_height_m, q_home=q_home,
                               dt=config.sample_dt_s, safety_factor=config.safety_factor,
                               max_tip_speed_m_s=config.max_tip_speed_m_s,
                               final_approach_distance_m=config.final_approach_distance_m,
                               final_approach_speed_m_s=config.final_approach_speed_m_s)
        plan = plan_pick_search(plan, kinematics, description.joint_limits, workspace,
                                config.pick_search_step_m, config.pick_search_depth_m,
                                dt=config.sample_dt_s, safety_factor=config.safety_factor,
                                speed_m_s=min(config.final_approach_speed_m_s,
                                              config.max_tip_speed_m_s))
    except MotionRejected as error:
        raise CommandRejected(str(error)) from error
    checked = [(phase.name, phase.samples) for phase in plan.phases] \
        + [(PHASE_SEARCH_PICK, samples) for samples in plan.pick_search]
    for name, samples in checked:
        problems = check_limits(samples, description.joint_limits, require_rest_at_ends=True)
        if problems:
            raise CommandRejected(f'phase {name} fails the limit check: '
                                  + '; '.join(problems[:3]))
    return plan


def reversed_samples(samples: JointTrajectorySamples) -> JointTrajectorySamples:
    """The same motion played backwards: same path, limits and duration (velocity flips sign,
    acceleration does not, jerk flips sign)."""
    times = samples.times[-1] - samples.times[::-1]
    return JointTrajectorySamples(times, samples.positions[::-1], -samples.velocities[::-1],
                                  samples.accelerations[::-1])


def hold_samples(q, hold_time_s: float) -> JointTrajectorySamples:
    """A one-point trajectory: stay at q, at rest, `hold_time_s` after the message stamp."""
    q = np.asarray(q, dtype=np.float64)
    zeros = np.zeros((1, q.size))
    return JointTrajectorySamples(np.array([hold_time_s]), q[None], zeros, zeros)


# --- status --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExecutorStatus:
    """What the executor reports: its state, the phase, why (rejected/failed), the stamp of
    the command it refers to and, once that command is over, when (node clock)."""

    state: str = STATE_IDLE
    phase: str = ''
    reason: str = ''
    command_stamp: Stamp = Stamp()
    completion_time: Optional[Stamp] = None

    def __post_init__(self):
        if self.state not in (STATE_EXECUTING, *READY_STATES):
            raise ValueError(f'unknown executor state {self.state!r}')

    @property
    def message(self) -> str:
        if self.state == STATE_EXECUTING:
            return f'executing {self.phase}'
        if self.state in (STATE_REJECTED, STATE_FAILED, STATE_STOPPED):
            return f'{self.state}: {self.reason}'
        return self.state

    @property
    def level(self) -> int:
        return {STATE_REJECTED: LEVEL_WARN, STATE_FAILED: LEVEL_ERROR,
                STATE_STOPPED: LEVEL_WARN}.get(self.state, LEVEL_OK)

    @property
    def busy(self) -> bool:
        return self.state == STATE_EXECUTING

    def key_values(self) -> List[Tuple[str, str]]:
        completion = '' if self.completion_time is None else str(self.completion_time)
        return [(KEY_STATE, self.state), (KEY_PHASE, self.phase),
                (KEY_COMMAND_STAMP, str(self.command_stamp)), (KEY_COMPLETION_TIME, completion),
                (KEY_REASON, self.reason)]


class StatusBoard:
    """The current ExecutorStatus; every change goes to `publish` (called under the lock, so
    published statuses keep their order)."""

    def __init__(self, publish: Callable[[ExecutorStatus], None]):
        self._publish = publish
        self._lock = threading.Lock()
        self._status = ExecutorStatus()

    @property
    def status(self) -> ExecutorStatus:
        with self._lock:
            return self._status

    def _set(self, status: ExecutorStatus):
        self._status = status
        self._publish(status)

    def republish(self):
        with self._lock:
            self._publish(self._status)

    def begin(self, command_stamp: Stamp, phase: str):
        with self._lock:
            if self._status.busy:
                raise RuntimeError('a command is already executing')
            self._set(ExecutorStatus(STATE_EXECUTING, phase, '', command_stamp))

    def executing(self, phase: str):
        with self._lock:
            if not self._status.busy:
                raise RuntimeError('no command is executing')
            self._set(replace(self._status, phase=phase))

    def finish(self, succeeded: bool, reason: str, completion_time: Stamp,
               stopped: bool = False):
        with self._lock:
            if not self._status.busy:
                raise RuntimeError('no command is executing')
            state = STATE_SUCCEEDED if succeeded else STATE_STOPPED if stopped else \
                STATE_FAILED
            self._set(replace(self._status, state=state, reason='' if succeeded else reason,
                              completion_time=completion_time))

    def reject(self, command_stamp: Stamp, reason: str, completion_time: Stamp) -> bool:
        """Report a refused command. While another one executes, the refusal is published
        once and the executing status right after it (so the running command stays the
        current state); returns whether a command was executing."""
        with self._lock:
            refusal = ExecutorStatus(STATE_REJECTED, '', reason, command_stamp,
                                     completion_time)
            if self._status.busy:
                self._publish(refusal)
                self._publish(self._status)
                return True
            self._set(refusal)
            return False


# --- one run ------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointReading:
    """The latest joint states: arm positions (7,) and when they arrived (steady clock, s)."""

    positions: np.ndarray
    received_s: float


@dataclass(frozen=True)
class SuctionReply:
    """The answer of the suction service (std_srvs/SetBool response)."""

    success: bool
    message: str = ''


class RobotLink(Protocol):
    """What a run needs from the robot. Implemented by the node over ROS."""

    def now_s(self) -> float:
        """Steady-clock seconds."""

    def wait_s(self, seconds: float) -> bool:
        """Sleep; True if the executor is shutting down (the run must stop)."""

    def send_trajectory(self, samples: JointTrajectorySamples) -> None:
        """Send the samples as one joint trajectory starting now."""

    def latest_joint_reading(self) -> Optional[JointReading]:
        """The newest joint states, or None if none arrived yet."""

    def call_suction(self, on: bool, timeout_s: float) -> Optional[SuctionReply]:
        """Switch the suction; None if the service did not answer within timeout_s."""

    def wait_for_grasp(self, since_s: float, timeout_s: float) -> Optional[bool]:
        """Whether the grasp sensor reported a grip after `since_s` (waiting up to timeout_s
        for True); None if there is no grasp sensor."""


@dataclass(frozen=True)
class RunOutcome:
    """succeeded; the phase it ended in; why not; stopped: ended by PickPlaceRun.stop;
    suction_left_on: the run ended with the suction (maybe) on, holding what it holds;
    gripped_below_m: how far below the commanded pick height the pick search found the
    block (0: at the height, or no grip)."""

    succeeded: bool
    phase: str
    reason: str = ''
    stopped: bool = False
    suction_left_on: bool = False
    gripped_below_m: float = 0.0


class PickPlaceRun:
    """Executes one MotionPlan through a RobotLink; `report_phase(name)` announces each
    phase. Not reusable: one object per command."""

    def __init__(self, plan: MotionPlan, robot: RobotLink, limits: JointLimits,
                 description: RobotDescription, config: ExecutorConfig,
                 report_phase: Callable[[str], None],
                 log: Callable[[str], None] = lambda message: None,
                 kinematics: Optional[PandaKinematics] = None):
        self._plan = plan
        # For the tip speed limit of the way home after a missed grasp (None: no limit).
        self._kinematics = kinematics
        self._robot = robot
        self._limits = limits
        self._description = description
        self._config = config
        self._report_phase = report_phase
        self._log = log
        self._suction_maybe_on = False
        self._gripped_below_m = 0.0
        self._phase = plan.phases[0].name if plan.phases else ''
        self.sent: List[JointTrajectorySamples] = []
        # Sending and stopping exclude each other, so nothing is sent after a stop's hold.
        self._send_lock = threading.Lock()
        self._stop_reason: Optional[str] = None
        self._stopped = threading.Event()

    # --- stopping ---------------------------------------------------------------------
    def stop(self, reason: str) -> str:
        """End the run now, from any thread: the hold at the measured joint positions is
        sent before this returns (when they are live), and the run sends nothing after it
        and leaves the suction as it is. Returns what was done, for the caller's reply."""
        with self._send_lock:
            if self._stop_reason is not None:
                return f'already stopped ({self._stop_reason})'
            self._stop_reason = reason
            self._stopped.set()
            return self._send_hold_locked()

    @property
    def stopped(self) -> bool:
        return self._stopped.is_set()

    def _send_hold_locked(self) -> str:
        reading = self._robot.latest_joint_reading()
        if reading is None:
            return 'no joint states ever received: no hold sent'
        age = self._robot.now_s() - reading.received_s
        if age > self._config.joint_state_timeout_s:
            # A hold at a stale position would pull the arm back to where it was.
            return f'joint states are {age:.2f} s old: no hold sent'
        hold = hold_samples(reading.positions, self._config.hold_time_s)
        problems = check_limits(hold, self._limits)
        if problems:
            return f'the measured positions break the limits ({problems[0]}): no hold sent'
        self._robot.send_trajectory(hold)
        self.sent.append(hold)
        return 'holding at the measured joint positions'

    def _check_stopped(self):
        if self._stopped.is_set():
            raise RunStopped(f'{self._stop_reason} (during {self._phase})')

    # --- motion -----------------------------------------------------------------------
    def _fresh_reading(self) -> JointReading:
        reading = self._robot.latest_joint_reading()
        now = self._robot.now_s()
        limit = self._config.joint_state_timeout_s
        if reading is None:
            raise ExecutionFailed(f'no joint_states received (during {self._phase})')
        age = now - reading.received_s
        if age > limit:
            raise ExecutionFailed(f'robot stopped answering: no joint_states for {age:.2f} s '
                                  f'(limit {limit:.2f} s) during {self._phase}')
        return reading

    def _await_fresh_reading(self):
        """Wait (up to joint_state_timeout_s) for joint states that arrived after the run
        began: the node plans a command in a callback, during which a single-threaded
        executor delivers none, so the reading at hand can be as old as the planning."""
        began = self._robot.now_s()
        deadline = began + self._config.joint_state_timeout_s
        while True:
            self._check_stopped()
            reading = self._robot.latest_joint_reading()
            if reading is not None and reading.received_s >= began:
                return
            if self._robot.now_s() > deadline:
                self._fresh_reading()  # raises, with the reason
                return
            if self._robot.wait_s(self._config.poll_period_s):
                self._check_stopped()
                raise ExecutionFailed(f'executor shut down before {self._phase}')

    def _send(self, samples: JointTrajectorySamples):
        problems = check_limits(samples, self._limits)
        if problems:
            raise ExecutionFailed(f'refused to send {self._phase}: ' + '; '.join(problems[:3]))
        with self._send_lock:
            self._check_stopped()
            self._robot.send_trajectory(samples)
            self.sent.append(samples)

    def _move(self, phase: str, samples: JointTrajectorySamples, settle: bool = False):
        """Send `samples` and wait until the joints reach their final point (and, with
        `settle`, come to rest there: `_settle`) within the motion deadline."""
        self._check_stopped()
        self._phase = phase
        self._report_phase(phase)
        self._fresh_reading()
        self._send(samples)
        target = samples.final_positions
        allowed = samples.duration + self._config.motion_timeout_s
        sent_s = self._robot.now_s()
        end_s, deadline = sent_s + samples.duration, sent_s + allowed
        while True:
            self._check_stopped()
            error = float(np.max(np.abs(self._fresh_reading().positions - target)))
            # Done once the joints are there and the controller's own trajectory is over
            # (its command is at rest), so the next phase starts from rest without a jump.
            if error <= self._config.goal_tolerance_rad and self._robot.now_s() >= end_s:
                if settle:
                    self._settle(phase, deadline, allowed)
                return
            if self._robot.now_s() > deadline:
                raise ExecutionFailed(f'{phase}: final point not reached within {allowed:.2f} s '
                                      f'(still {error:.4f} rad away, tolerance '
                                      f'{self._config.goal_tolerance_rad:.4f} rad)')
            if self._robot.wait_s(self._config.poll_period_s):
                self._check_stopped()
                raise ExecutionFailed(f'executor shut down during {phase}')

    def _settle(self, phase: str, deadline: float, allowed: float) -> None:
        """Wait until the joints move slower than settle_speed_rad_s over settle_window_s
        of joint states; ExecutionFailed past the phase's deadline."""
        config = self._config
        first = self._fresh_reading()
        while True:
            reading = self._fresh_reading()
            span = reading.received_s - first.received_s
            if span >= config.settle_window_s:
                speed = float(np.max(np.abs(reading.positions - first.positions))) / span
                if speed <= config.settle_speed_rad_s:
                    return
                first = reading
            if self._robot.now_s() > deadline:
                raise ExecutionFailed(f'{phase}: the arm did not come to rest within '
                                      f'{allowed:.2f} s (joints still moving)')
            if self._robot.wait_s(config.poll_period_s):
                self._check_stopped()
                raise ExecutionFailed(f'executor shut down during {phase}')
            self._check_stopped()

    # --- suction ----------------------------------------------------------------------
    def _suction(self, on: bool) -> SuctionReply:
        self._check_stopped()
        if on:
            self._suction_maybe_on = True
        timeout = self._config.suction_timeout_s
        reply = self._robot.call_suction(on, timeout)
        if reply is None:
            raise ExecutionFailed(f'suction service did not answer within {timeout:.2f} s '
                                  f'(switching it {"on" if on else "off"} after {self._phase})')
        if not on and reply.success:
            self._suction_maybe_on = False
        return reply

    def _grasp_problem(self, reply: SuctionReply, since_s: float) -> Optional[str]:
        """None if the suction holds something, else what went wrong."""
        if not reply.success:
            return f'the suction service refused: {reply.message or "no message"}'
        sensed = self._robot.wait_for_grasp(since_s, self._config.grasp_timeout_s)
        if sensed is None:
            self._log('no grasp sensor publishes: trusting the suction service answer')
            return None
        if not sensed:
            return (f'the grasp sensor reported no grip within '
                    f'{self._config.grasp_timeout_s:.2f} s of switching the suction on')
        return None

    def _unanswered_at_pick(self, descent: JointTrajectorySamples) -> Optional[RunOutcome]:
        """Switching the suction on at the pick got no answer: switch it off; once that is
        confirmed, retreat and go home as after a missed grasp (None if unconfirmed)."""
        reply = self._robot.call_suction(False, self._config.suction_timeout_s)
        if reply is None or not reply.success:
            return None
        self._suction_maybe_on = False
        return self._after_missed_grasp(
            descent, f'the suction service did not answer within '
                     f'{self._config.suction_timeout_s:.2f} s (switching it on after '
                     f'{self._phase}; switched off again)', already_off=True)

    def _after_missed_grasp(self, descent: JointTrajectorySamples, problem: str,
                            already_off: bool = False) -> RunOutcome:
        reason = f'{REASON_NO_GRASP}: {problem}'
        self._check_stopped()
        self._log(f'{reason}; switching the suction off and retreating straight up')
        reply = SuctionReply(True) if already_off else \
            self._robot.call_suction(False, self._config.suction_timeout_s)
        if reply is not None and reply.success:
            self._suction_maybe_on = False
        else:
            reason += ' (switching the suction off got no confirmation)'
        try:
            self._move(PHASE_RETREAT_FROM_PICK, reversed_samples(descent))
            if self._config.return_home:
                try:
                    home = limit_tip_speed(
                        lambda scale: plan_joint_motion(
                            descent.start_positions, self._description.home_joint_positions,
                            self._limits, self._config.sample_dt_s,
                            self._config.safety_factor, straight_line=True,
                            time_scale=scale),
                        self._kinematics,
                        None if self._kinematics is None else self._config.max_tip_speed_m_s)
                except TrajectoryError as error:
                    raise ExecutionFailed(f'cannot plan the way home: {error}') from error
                self._move(PHASE_HOME_AFTER_MISS, home)
        except RunStopped:
            raise
        except ExecutionFailed as error:
            raise ExecutionFailed(f'{reason}; then {error}') from error
        return RunOutcome(False, self._phase, reason)

    # --- the run ----------------------------------------------------------------------
    def execute(self) -> RunOutcome:
        """Run every phase; never raises for robot trouble (a failed RunOutcome instead)."""
        try:
            self._await_fresh_reading()
            for phase in self._plan.phases:
                self._move(phase.name, phase.samples, settle=phase.suction_after is not None)
                if phase.suction_after is True:
                    outcome = self._grip_at_pick(phase.samples)
                    if outcome is not None:
                        return outcome
                elif phase.suction_after is False:
                    reply = self._suction(False)
                    if not reply.success:
                        raise ExecutionFailed('the suction service refused to release: '
                                              f'{reply.message or "no message"}')
            return RunOutcome(True, self._phase, gripped_below_m=self._gripped_below_m)
        except RunStopped as stop:
            # The hold went out with the stop itself.
            reason = str(stop) + self._suction_note()
            self._log(f'stopped: {reason}')
            return RunOutcome(False, self._phase, reason, stopped=True,
                              suction_left_on=self._suction_maybe_on)
        except ExecutionFailed as failure:
            return self._abort(str(failure))

    def _grip_at_pick(self, descent: JointTrajectorySamples) -> Optional[RunOutcome]:
        """Switch the suction on at the bottom of the pick descent and, while it holds
        nothing, go down the plan's pick search a step at a time, switching it on at each.
        None once it holds (back up at the bottom of the descent, where the plan's lift
        starts); else the outcome of the missed grasp, retreating up the way the tip came
        down."""
        way_down = [descent]
        for step in (None, *self._plan.pick_search):
            if step is not None:
                self._move(PHASE_SEARCH_PICK, step, settle=True)
                way_down.append(step)
            request_s = self._robot.now_s()
            self._check_stopped()
            self._suction_maybe_on = True
            reply = self._robot.call_suction(True, self._config.suction_timeout_s)
            if reply is None:
                # Unanswered at the pick: once switching off is confirmed the block is
                # where it was, as after a missed grasp.
                outcome = self._unanswered_at_pick(JointTrajectorySamples.concatenate(way_down))
                if outcome is not None:
                    return outcome
                raise ExecutionFailed(
                    f'suction service did not answer within '
                    f'{self._config.suction_timeout_s:.2f} s (switching it on after '
                    f'{self._phase}); switching it off got no confirmation either')
            problem = self._grasp_problem(reply, request_s)
            if problem is None:
                break
        searched_m = (len(way_down) - 1) * self._config.pick_search_step_m
        if problem is None:
            self._gripped_below_m = searched_m
            if searched_m:
                self._log(f'gripped {searched_m * 1000:.0f} mm below the pick height')
                self._move(PHASE_BACK_FROM_SEARCH, reversed_samples(
                    JointTrajectorySamples.concatenate(way_down[1:])))
            return None
        if searched_m:
            problem += f' (nor down to {searched_m * 1000:.0f} mm below the pick height)'
        return self._after_missed_grasp(JointTrajectorySamples.concatenate(way_down), problem)

    def _suction_note(self) -> str:
        return ('; suction left on, a held block stays held (release it with the release '
                'service)' if self._suction_maybe_on else '')

    def _abort(self, reason: str) -> RunOutcome:
        self._log(f'aborting: {reason}')
        with self._send_lock:
            if not self._stopped.is_set():  # a stop's hold, if any, was the last word
                self._send_hold_locked()
        reason += self._suction_note()
        return RunOutcome(False, self._phase, reason, stopped=self._stopped.is_set(),
                          suction_left_on=self._suction_maybe_on)


def joint_positions_by_name(names: Sequence[str], positions: Sequence[float],
                            wanted: Sequence[str]) -> np.ndarray:
    """The positions of the `wanted` joints, in that order, from a joint-state name list;
    ValueError naming what is missing or malformed."""
    if len(names) != len(positions):
        raise ValueError(f'joint state has {len(names)} names but {len(positions)} positions')
    index = {name: i for i, name in enumerate(names)}
    missing = [name for name in wanted if name not in index]
    if missing:
        raise ValueError(f'joint state lacks joints {missing}')
    values = np.array([positions[index[name]] for name in wanted], dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise ValueError(f'joint state has non-finite positions {values.tolist()}')
    return values


def hand_pose_from_tip(tip_pose: np.ndarray, tip_offset_m: float) -> np.ndarray:
    """4x4 pose of the tool mount link given the suction tip's (tip = mount + offset along the
    mount's z axis)."""
    hand = np.array(tip_pose, dtype=np.float64)
    hand[:3, 3] -= hand[:3, :3] @ np.array([0.0, 0.0, tip_offset_m])
    return hand
