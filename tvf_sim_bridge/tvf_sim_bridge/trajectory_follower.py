"""Follow joint trajectories the way a ros2_control JointTrajectoryController does (no ROS).

A trajectory is a list of waypoints, each with a time from the trajectory's start and the
positions (and optionally velocities) of some of the arm's joints. The follower turns it
into a position setpoint for every arm joint at any time:

- before the start time it holds the setpoint it had when the trajectory arrived;
- if the first waypoint lies after the start, it moves there from that held setpoint
  (starting at the velocity setpoint it had), as the controller does from its current
  state;
- between waypoints it interpolates linearly, or with cubic Hermite splines when every
  waypoint carries velocities;
- after the last waypoint it holds the last positions at zero velocity;
- joints the trajectory does not name hold their setpoint.

A new trajectory replaces the current one at once. Anything the controller would reject
raises ValueError before the follower changes: unknown or repeated joint names, times that
are not strictly increasing, non-finite values, waypoints outside the joint limits, or a
trajectory that ends before it arrived.
"""

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from tvf_executor.robot import JointLimits

# Waypoints this close to a joint limit still count as inside it (float rounding of a
# message's float64 values is far below this).
LIMIT_TOLERANCE_RAD = 1e-9


@dataclass(frozen=True)
class JointTrajectoryCommand:
    """A trajectory as received: `times_s` (K,) from its start, strictly increasing and
    >= 0; `positions` (K, J) in rad for `joint_names`; `velocities` (K, J) in rad/s or None."""

    joint_names: Tuple[str, ...]
    times_s: np.ndarray
    positions: np.ndarray
    velocities: Optional[np.ndarray] = None

    def __post_init__(self):
        names = tuple(str(name) for name in self.joint_names)
        if not names:
            raise ValueError('a joint trajectory needs at least one joint name, got none')
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise ValueError(f'joint trajectory names joints more than once: {repeated}')
        times = np.array(self.times_s, dtype=np.float64)
        if times.ndim != 1 or times.size == 0:
            raise ValueError(f'a joint trajectory needs at least one waypoint, got times of '
                             f'shape {times.shape}')
        if not np.all(np.isfinite(times)) or times[0] < 0:
            raise ValueError(f'waypoint times must be finite and >= 0, got {times.tolist()}')
        if np.any(np.diff(times) <= 0):
            raise ValueError(f'waypoint times must be strictly increasing, got {times.tolist()}')
        arrays = {'positions': self.positions}
        if self.velocities is not None:
            arrays['velocities'] = self.velocities
        for field, value in arrays.items():
            array = np.array(value, dtype=np.float64)
            if array.shape != (times.size, len(names)):
                raise ValueError(f'{field} must have shape ({times.size}, {len(names)}) for '
                                 f'{times.size} waypoints of {len(names)} joints, got '
                                 f'{array.shape}')
            if not np.all(np.isfinite(array)):
                raise ValueError(f'{field} must be finite, got {array.tolist()}')
            array.setflags(write=False)
            object.__setattr__(self, field, array)
        times.setflags(write=False)
        object.__setattr__(self, 'joint_names', names)
        object.__setattr__(self, 'times_s', times)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])


@dataclass(frozen=True)
class JointSetpoint:
    """Position (rad) and velocity (rad/s) setpoints of every arm joint, each (J,)."""

    positions: np.ndarray
    velocities: np.ndarray


@dataclass(frozen=True)
class _ActiveTrajectory:
    """A command spread over every arm joint: knot times relative to `start_time_s`."""

    start_time_s: float
    times_s: np.ndarray  # (K,)
    positions: np.ndarray  # (K, J)
    velocities: Optional[np.ndarray]  # (K, J), None: linear interpolation
    held: np.ndarray  # (J,) setpoint before the start

    @property
    def end_time_s(self) -> float:
        return self.start_time_s + float(self.times_s[-1])


class TrajectoryFollower:
    """Position setpoints of the arm's joints from the latest trajectory; see the module
    docstring. Times are seconds on one clock shared by `start` and `sample`."""

    def __init__(self, joint_names: Sequence[str], limits: JointLimits, hold_positions):
        self._names = tuple(str(name) for name in joint_names)
        if not self._names or len(set(self._names)) != len(self._names):
            raise ValueError(f'the follower needs distinct joint names, got {self._names}')
        if limits.position_min.shape != (len(self._names),):
            raise ValueError(f'joint limits are for {limits.position_min.shape[0]} joints, '
                             f'not the {len(self._names)} of {self._names}')
        self._limits = limits
        self._active: Optional[_ActiveTrajectory] = None
        self._hold = self._checked_positions(hold_positions, 'hold positions')

    @property
    def joint_names(self) -> Tuple[str, ...]:
        return self._names

    def _checked_positions(self, q, what: str) -> np.ndarray:
        q = np.array(q, dtype=np.float64)
        if q.shape != (len(self._names),) or not np.all(np.isfinite(q)):
            raise ValueError(f'{what} must be {len(self._names)} finite values, got '
                             f'{q.tolist()}')
        if not self._limits.positions_within(q, LIMIT_TOLERANCE_RAD):
            raise ValueError(f'{what} {q.tolist()} lie outside the joint limits')
        q.setflags(write=False)
        return q

    def hold(self, positions) -> None:
        """Drop any trajectory and hold `positions` (rad, every arm joint)."""
        self._hold = self._checked_positions(positions, 'hold positions')
        self._active = None

    def start(self, command: JointTrajectoryCommand, start_time_s: float,
              now_s: float) -> None:
        """Replace the current trajectory by `command`, which starts at `start_time_s`;
        `now_s` is when it arrived (the setpoint then is where it starts from)."""
        if not isinstance(command, JointTrajectoryCommand):
            raise ValueError(f'start needs a JointTrajectoryCommand, got '
                             f'{type(command).__name__}')
        if not np.isfinite(start_time_s) or not np.isfinite(now_s):
            raise ValueError(f'times must be finite, got start {start_time_s}, now {now_s}')
        unknown = [name for name in command.joint_names if name not in self._names]
        if unknown:
            raise ValueError(f'joint trajectory names unknown joints {unknown}; the arm has '
                             f'{list(self._names)}')
        late_s = now_s - (start_time_s + command.duration_s)
        if late_s > 0:
            raise ValueError(f'joint trajectory ended {late_s:.3f} s before it arrived (its '
                             f'stamp is too old)')
        current = self.sample(now_s)
        columns = [self._names.index(name) for name in command.joint_names]
        positions = np.tile(current.positions, (len(command.times_s), 1))
        positions[:, columns] = command.positions
        for index, row in enumerate(positions):
            if not self._limits.positions_within(row, LIMIT_TOLERANCE_RAD):
                raise ValueError(f'waypoint {index} {row.tolist()} lies outside the joint '
                                 f'limits')
        velocities = None
        if command.velocities is not None:
            velocities = np.zeros_like(positions)
            velocities[:, columns] = command.velocities
        times = command.times_s
        if times[0] > 0:
            # Move from the setpoint at arrival to the first waypoint, as the controller
            # moves from its current state.
            times = np.concatenate([[0.0], times])
            positions = np.vstack([current.positions, positions])
            if velocities is not None:
                velocities = np.vstack([current.velocities, velocities])
        self._active = _ActiveTrajectory(start_time_s=float(start_time_s), times_s=times,
                                         positions=positions, velocities=velocities,
                                         held=current.positions)

    def is_active(self, time_s: float) -> bool:
        """Whether a trajectory is loaded and has not ended at `time_s`."""
        return self._active is not None and time_s < self._active.end_time_s

    @property
    def goal_positions(self) -> np.ndarray:
        """The positions the follower ends at: the last waypoint, or the hold positions."""
        if self._active is None:
            return self._hold.copy()
        return self._active.positions[-1].copy()

    def sample(self, time_s: float) -> JointSetpoint:
        """The setpoint at `time_s`."""
        zero = np.zeros(len(self._names))
        active = self._active
        if active is None:
            return JointSetpoint(self._hold.copy(), zero)
        t = float(time_s) - active.start_time_s
        if t < 0.0:
            return JointSetpoint(active.held.copy(), zero)
        if t >= active.times_s[-1]:
            return JointSetpoint(active.positions[-1].copy(), zero)
        segment = int(np.searchsorted(active.times_s, t, side='right')) - 1
        t0, t1 = active.times_s[segment], active.times_s[segment + 1]
        h = t1 - t0
        s = (t - t0) / h
        p0, p1 = active.positions[segment], active.positions[segment + 1]
        if active.velocities is None:
            return JointSetpoint(p0 + s * (p1 - p0), (p1 - p0) / h)
        v0, v1 = active.velocities[segment], active.velocities[segment + 1]
        # Cubic Hermite basis and its derivative with respect to s.
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        d00, d10 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1
        d01, d11 = -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        positions = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
        velocities = (d00 * p0 + d01 * p1) / h + d10 * v0 + d11 * v1
        # A spline may overshoot between waypoints that lie inside the limits.
        positions = np.clip(positions, self._limits.position_min, self._limits.position_max)
        return JointSetpoint(positions, velocities)
