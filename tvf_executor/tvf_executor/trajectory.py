"""Jerk-limited joint trajectories (ruckig), their sampling, and an independent limit check.

Every motion the executor sends is a chain of rest-to-rest, time-optimal segments that
ruckig computes under the Franka limits scaled by a safety factor below 1; the samples are
exact evaluations of ruckig's piecewise-polynomial trajectory at the sample times.

`check_limits` is written without ruckig so that it can judge any sampled trajectory (ours
or a JointTrajectory message seen by a test). Its finite differences are consistent with
the bounds it asserts: the difference quotient (x(t2) - x(t1)) / (t2 - t1) is the mean of
the derivative over [t1, t2], so it can never exceed a bound that the derivative obeys.
"""

from dataclasses import dataclass
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np
import ruckig

from tvf_executor.kinematics import joint_limit_problems, PandaKinematics
from tvf_executor.robot import JointLimits


@dataclass(frozen=True)
class JointTrajectorySamples:
    """A sampled joint trajectory: times (K,) in s from its start, and (K, N) positions
    (rad), velocities (rad/s) and accelerations (rad/s^2)."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray

    def __post_init__(self):
        # Private read-only copies: the caller's arrays are left alone.
        times = np.array(self.times, dtype=np.float64)
        arrays = [np.array(a, dtype=np.float64)
                  for a in (self.positions, self.velocities, self.accelerations)]
        if times.ndim != 1 or times.size == 0:
            raise ValueError(f'times must be a non-empty 1-D array, got shape {times.shape}')
        for name, array in zip(('positions', 'velocities', 'accelerations'), arrays):
            if array.ndim != 2 or array.shape[0] != times.size:
                raise ValueError(f'{name} must be ({times.size}, N), got {array.shape}')
        if len({a.shape for a in arrays}) != 1:
            raise ValueError('positions, velocities and accelerations must share one shape')
        if not all(np.all(np.isfinite(a)) for a in [times, *arrays]):
            raise ValueError('trajectory samples must be finite')
        if np.any(np.diff(times) <= 0):
            raise ValueError('sample times must be strictly increasing')
        for name, array in zip(('times', 'positions', 'velocities', 'accelerations'),
                               [times, *arrays]):
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    @property
    def num_samples(self) -> int:
        return int(self.times.size)

    @property
    def num_joints(self) -> int:
        return int(self.positions.shape[1])

    @property
    def start_positions(self) -> np.ndarray:
        return self.positions[0].copy()

    @property
    def final_positions(self) -> np.ndarray:
        return self.positions[-1].copy()

    @classmethod
    def concatenate(cls, parts: Sequence['JointTrajectorySamples'],
                    tolerance: float = 1e-9) -> 'JointTrajectorySamples':
        """Chain trajectories end to start; each part's first sample must equal the previous
        part's last one (it is dropped) and the times continue from the previous end."""
        parts = list(parts)
        if not parts:
            raise ValueError('nothing to concatenate')
        times = [parts[0].times - parts[0].times[0]]
        positions, velocities = [parts[0].positions], [parts[0].velocities]
        accelerations = [parts[0].accelerations]
        for index, part in enumerate(parts[1:], start=1):
            previous = parts[index - 1]
            if part.num_joints != previous.num_joints:
                raise ValueError(f'part {index} has {part.num_joints} joints, '
                                 f'part {index - 1} has {previous.num_joints}')
            gap = max(float(np.max(np.abs(part.positions[0] - previous.positions[-1]))),
                      float(np.max(np.abs(part.velocities[0] - previous.velocities[-1]))),
                      float(np.max(np.abs(part.accelerations[0]
                                          - previous.accelerations[-1]))))
            if gap > tolerance:
                raise ValueError(f'part {index} does not start where part {index - 1} ends '
                                 f'(largest state difference {gap:.3g})')
            offset = times[-1][-1]
            times.append(part.times[1:] - part.times[0] + offset)
            positions.append(part.positions[1:])
            velocities.append(part.velocities[1:])
            accelerations.append(part.accelerations[1:])
        return cls(np.concatenate(times), np.concatenate(positions),
                   np.concatenate(velocities), np.concatenate(accelerations))


class TrajectoryError(ValueError):
    """A joint motion cannot be planned (bad input, a target outside the limits, ruckig)."""


def _check_configuration(q, limits: JointLimits, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    size = limits.position_min.size
    if q.shape != (size,) or not np.all(np.isfinite(q)):
        raise TrajectoryError(f'{name} must be {size} finite joint positions, got {q!r}')
    problems = joint_limit_problems(q, limits.position_min, limits.position_max,
                                    [str(j + 1) for j in range(size)])
    if problems:
        raise TrajectoryError(f'{name} lies outside the position limits: '
                              + '; '.join(problems))
    return q


def _sample_times(duration: float, dt: float) -> np.ndarray:
    # Regular samples, then the exact end; a last regular sample closer than dt/2 to the end
    # is dropped so that no interval is tiny (time stamps are rounded to ns in messages).
    times = np.arange(0.0, duration, dt)
    if times.size > 1 and duration - times[-1] < 0.5 * dt:
        times = times[:-1]
    return np.append(times, duration)


def _ruckig_rest_to_rest(start: np.ndarray, goal: np.ndarray, max_velocity: np.ndarray,
                         max_acceleration: np.ndarray, max_jerk: np.ndarray
                         ) -> 'ruckig.Trajectory':
    dofs = start.size
    zeros = [0.0] * dofs
    parameters = ruckig.InputParameter(dofs)
    parameters.current_position = start.tolist()
    parameters.current_velocity = zeros
    parameters.current_acceleration = zeros
    parameters.target_position = goal.tolist()
    parameters.target_velocity = zeros
    parameters.target_acceleration = zeros
    parameters.max_velocity = max_velocity.tolist()
    parameters.max_acceleration = max_acceleration.tolist()
    parameters.max_jerk = max_jerk.tolist()
    # intermediate_positions stays empty: the PyPI build would call a cloud service.
    trajectory = ruckig.Trajectory(dofs)
    result = ruckig.Ruckig(dofs).calculate(parameters, trajectory)
    if result != ruckig.Result.Working:
        raise TrajectoryError(f'ruckig could not plan from {start} to {goal}: {result}')
    return trajectory


def plan_joint_motion(q_start, q_goal, limits: JointLimits, dt: float = 0.01,
                      safety_factor: float = 0.9, straight_line: bool = False,
                      time_scale: float = 1.0) -> JointTrajectorySamples:
    """Time-optimal, jerk-limited, rest-to-rest motion from q_start to q_goal, sampled every
    `dt` seconds plus the exact final time.

    Ruckig plans under `safety_factor` times the velocity, acceleration and jerk limits.
    By default each joint gets its own time-synchronised profile. With `straight_line` the
    motion is q_start + s(t) (q_goal - q_start) for one scalar jerk-limited profile s from 0
    to 1, so the path in joint space is exactly the segment between the ends (ruckig's own
    phase synchronisation silently falls back to time synchronisation when the limiting
    joint's scaled profile breaks another joint's jerk or acceleration limit).
    `time_scale` k >= 1 plays the same path k times slower: ruckig then plans under the
    bounds divided by k, k^2 and k^3, whose time-optimal profile is exactly the original one
    stretched in time (so every speed, Cartesian ones included, drops by k).
    """
    if not dt > 0:
        raise TrajectoryError(f'dt must be positive, got {dt}')
    if not (np.isfinite(time_scale) and time_scale >= 1.0):
        raise TrajectoryError(f'time_scale must be >= 1, got {time_scale}')
    if not 0 < safety_factor <= 1:
        raise TrajectoryError(f'safety_factor must be in (0, 1], got {safety_factor}')
    q_start = _check_configuration(q_start, limits, 'start configuration')
    q_goal = _check_configuration(q_goal, limits, 'goal configuration')
    dofs = q_start.size
    zeros = np.zeros(dofs)
    delta = q_goal - q_start
    if np.all(np.abs(delta) <= 1e-12):
        return JointTrajectorySamples(np.zeros(1), q_goal[None], zeros[None], zeros[None])
    bounds = [safety_factor * limits.velocity_max / time_scale,
              safety_factor * limits.acceleration_max / time_scale ** 2,
              safety_factor * limits.jerk_max / time_scale ** 3]
    if straight_line:
        # Joint j moves delta_j * s, so s may move at most bound_j / |delta_j| for every j.
        moving = np.abs(delta) > 1e-12
        path_bounds = [np.array([np.min(b[moving] / np.abs(delta[moving]))]) for b in bounds]
        trajectory = _ruckig_rest_to_rest(np.zeros(1), np.ones(1), *path_bounds)
    else:
        trajectory = _ruckig_rest_to_rest(q_start, q_goal, *bounds)
    times = _sample_times(float(trajectory.duration), dt)
    positions, velocities, accelerations = (np.empty((times.size, dofs)) for _ in range(3))
    for k, t in enumerate(times):
        position, velocity, acceleration = trajectory.at_time(float(t))
        if straight_line:
            positions[k] = q_start + position[0] * delta
            velocities[k] = velocity[0] * delta
            accelerations[k] = acceleration[0] * delta
        else:
            positions[k], velocities[k], accelerations[k] = position, velocity, acceleration
    # Rest exactly at the goal (ruckig's own end state differs by rounding only).
    positions[-1], velocities[-1], accelerations[-1] = q_goal, zeros, zeros
    samples = JointTrajectorySamples(times, positions, velocities, accelerations)
    problems = check_limits(samples, limits)
    if problems:
        raise TrajectoryError('planned motion breaks the limits: ' + '; '.join(problems[:5]))
    return samples


def check_limits(samples: JointTrajectorySamples, limits: JointLimits,
                 tolerance: float = 1e-6, require_rest_at_ends: bool = False) -> List[str]:
    """Every limit violation of a sampled trajectory, one message per sample and joint
    (empty: all limits hold).

    Checked: sampled positions, velocities and accelerations against their limits; the
    finite-difference velocity of the positions, acceleration of the velocities and jerk of
    the accelerations against the velocity, acceleration and jerk limits; with
    `require_rest_at_ends`, zero velocity and acceleration at the first and last sample.
    Bounds are relaxed by the relative `tolerance` (and positions by `tolerance` rad).
    """
    size = limits.position_min.size
    if samples.num_joints != size:
        raise ValueError(f'trajectory has {samples.num_joints} joints, limits have {size}')
    times = samples.times
    violations: List[str] = []

    def report(kind: str, unit: str, values: np.ndarray, low: np.ndarray, high: np.ndarray,
               slack: np.ndarray, at_times: np.ndarray):
        over = values > high + slack
        under = values < low - slack
        for k, j in zip(*np.nonzero(over | under)):
            side, limit = ('above', high[j]) if over[k, j] else ('below', low[j])
            violations.append(
                f'{kind}: joint {j + 1} at t={at_times[k]:.4f} s (sample {k}) is '
                f'{values[k, j]:.6g} {unit}, {side} its limit {limit:.6g}')

    def symmetric(kind: str, unit: str, values: np.ndarray, bound: np.ndarray,
                  at_times: np.ndarray):
        report(kind, unit, values, -bound, bound, tolerance * bound, at_times)

    report('position', 'rad', samples.positions, limits.position_min, limits.position_max,
           np.full(size, tolerance), times)
    symmetric('velocity', 'rad/s', samples.velocities, limits.velocity_max, times)
    symmetric('acceleration', 'rad/s^2', samples.accelerations, limits.acceleration_max, times)
    if times.size > 1:
        step = np.diff(times)[:, None]
        start = times[:-1]
        symmetric('finite-difference velocity', 'rad/s',
                  np.diff(samples.positions, axis=0) / step, limits.velocity_max, start)
        symmetric('finite-difference acceleration', 'rad/s^2',
                  np.diff(samples.velocities, axis=0) / step, limits.acceleration_max, start)
        symmetric('jerk', 'rad/s^3', np.diff(samples.accelerations, axis=0) / step,
                  limits.jerk_max, start)
    if require_rest_at_ends:
        for k, label in ((0, 'start'), (times.size - 1, 'end')):
            for name, values in (('velocity', samples.velocities),
                                 ('acceleration', samples.accelerations)):
                if np.any(np.abs(values[k]) > tolerance):
                    violations.append(f'rest: {name} at the {label} (t={times[k]:.4f} s) is '
                                      f'{np.array2string(values[k], precision=4)}, not zero')
    return violations


# A motion is slowed until its sampled tip speed peak is at most this fraction of the limit:
# the speed between two samples can exceed the larger of theirs by a little.
TIP_SPEED_MARGIN = 0.95


def tip_speeds(kinematics: PandaKinematics, samples: JointTrajectorySamples) -> np.ndarray:
    """Speed (m/s) of the suction tip at each sample: |J(q) dq/dt|, by FK one short step
    along the joint velocity."""
    step_s = 1e-4
    here = kinematics.fk_batch(samples.positions)[:, :3, 3]
    ahead = kinematics.fk_batch(samples.positions + step_s * samples.velocities)[:, :3, 3]
    return np.linalg.norm(ahead - here, axis=1) / step_s


def limit_tip_speed(plan: Callable[[float], JointTrajectorySamples],
                    kinematics: PandaKinematics,
                    max_tip_speed_m_s: Optional[float]) -> JointTrajectorySamples:
    """`plan(time_scale)`, slowed down (a larger time_scale) until the tip speed stays below
    `max_tip_speed_m_s` at every sample (None: no Cartesian limit, plan(1.0))."""
    samples = plan(1.0)
    if max_tip_speed_m_s is None:
        return samples
    if not (np.isfinite(max_tip_speed_m_s) and max_tip_speed_m_s > 0):
        raise TrajectoryError(f'max_tip_speed_m_s must be positive, got {max_tip_speed_m_s}')
    allowed = TIP_SPEED_MARGIN * float(max_tip_speed_m_s)
    scale = 1.0
    for _ in range(4):
        peak = float(np.max(tip_speeds(kinematics, samples)))
        if peak <= allowed:
            return samples
        # Speeds fall exactly as 1 / time_scale; the extra 1 % absorbs the sampling.
        scale *= 1.01 * peak / allowed
        samples = plan(scale)
    peak = float(np.max(tip_speeds(kinematics, samples)))
    if peak > allowed:
        raise TrajectoryError(f'could not slow the motion below the tip speed limit '
                              f'{max_tip_speed_m_s} m/s (peak {peak:.3f} m/s)')
    return samples


def line_deviation_m(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Distance (K,) of each point (K, 3) from the segment start -> end."""
    points = np.asarray(points, dtype=np.float64)
    axis = end - start
    length_sq = float(axis @ axis)
    if length_sq == 0.0:
        return np.linalg.norm(points - start, axis=1)
    fraction = np.clip((points - start) @ axis / length_sq, 0.0, 1.0)
    return np.linalg.norm(points - (start + fraction[:, None] * axis), axis=1)


def plan_cartesian_line(kinematics: PandaKinematics, q_start, tip_goal, limits: JointLimits,
                        tip_yaw_goal: Optional[float] = None, dt: float = 0.01,
                        safety_factor: float = 0.9, max_deviation_m: float = 0.005,
                        max_tilt_rad: float = 0.05, ik_step_m: float = 0.01,
                        max_segments: int = 16, max_tip_speed_m_s: Optional[float] = None
                        ) -> JointTrajectorySamples:
    """A (near) straight tip move from fk(q_start) to `tip_goal` (3,), tool pointing down,
    its yaw going linearly to `tip_yaw_goal` (default: the start yaw).

    How: solve IK every `ik_step_m` along the line, each seeded by the previous answer, so
    the whole path is known to be reachable on one branch. A `straight_line` joint motion
    follows the straight joint-space segment between its two ends exactly; a
    segment is kept when the tip, swept along that joint segment, stays within
    `max_deviation_m` of the line and the tool within `max_tilt_rad` of vertical, otherwise
    it is split at the IK node nearest its middle.
    Splits meet at rest (ruckig waypoints would need intermediate_positions, which the PyPI
    build sends to a cloud service), so a short vertical move is usually one segment.
    With `max_tip_speed_m_s` each segment is slowed until the tip stays below that speed.
    Raises UnreachableError (from IK) or TrajectoryError.
    """
    q_start = _check_configuration(q_start, limits, 'start configuration')
    goal = np.asarray(tip_goal, dtype=np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise TrajectoryError(f'tip goal must be 3 finite numbers, got {tip_goal!r}')
    if not (max_deviation_m > 0 and max_tilt_rad > 0 and ik_step_m > 0):
        raise TrajectoryError('max_deviation_m, max_tilt_rad and ik_step_m must be positive, '
                              f'got {max_deviation_m}, {max_tilt_rad}, {ik_step_m}')
    start_pose = kinematics.fk(q_start)
    if start_pose[2, 2] > -0.999:
        raise TrajectoryError('a Cartesian line must start with the tool pointing down, '
                              f'tool z axis is {start_pose[:3, 2]}')
    start = start_pose[:3, 3]
    yaw_start = float(np.arctan2(start_pose[1, 0], start_pose[0, 0]))
    # The yaw change is taken literally (not wrapped): the caller decides the turn.
    yaw_change = 0.0 if tip_yaw_goal is None else float(tip_yaw_goal) - yaw_start
    length = float(np.linalg.norm(goal - start))
    steps = max(1, int(np.ceil(max(length / ik_step_m, abs(yaw_change) / 0.1))))
    fractions = np.linspace(0.0, 1.0, steps + 1)
    nodes = [q_start]
    for fraction in fractions[1:]:
        nodes.append(kinematics.ik(start + fraction * (goal - start),
                                   yaw_start + fraction * yaw_change, nodes[-1]))
    nodes = np.array(nodes)

    def off_line(qs: np.ndarray) -> Tuple[float, float]:
        poses = kinematics.fk_batch(qs)
        tilt = np.arccos(np.clip(-poses[:, 2, 2], -1.0, 1.0))
        return (float(np.max(line_deviation_m(poses[:, :3, 3], start, goal))),
                float(np.max(tilt)))

    def acceptable(a: int, b: int, count: int) -> bool:
        blend = np.linspace(0.0, 1.0, count)[:, None]
        distance, tilt = off_line(nodes[a] + blend * (nodes[b] - nodes[a]))
        return distance <= max_deviation_m and tilt <= max_tilt_rad

    # Split [0, steps] until every joint-space segment keeps the tip on the line; each
    # segment is swept at about 2 mm resolution (and at least at its IK nodes).
    cuts, pending = [], [(0, steps)]
    while pending:
        a, b = pending.pop()
        count = max(2 * (b - a) + 1, int(np.ceil(length * (b - a) / steps / 0.002)) + 1)
        if b - a > 1 and not acceptable(a, b, count):
            middle = (a + b) // 2
            pending.extend([(middle, b), (a, middle)])
        else:
            cuts.append((a, b))
    cuts.sort()
    if len(cuts) > max_segments:
        raise TrajectoryError(f'the line from {start} to {goal} needs {len(cuts)} segments '
                              f'(> {max_segments}) to stay within {max_deviation_m} m')
    parts = [limit_tip_speed(
        lambda scale, a=a, b=b: plan_joint_motion(nodes[a], nodes[b], limits, dt,
                                                  safety_factor, straight_line=True,
                                                  time_scale=scale),
        kinematics, max_tip_speed_m_s) for a, b in cuts]
    samples = JointTrajectorySamples.concatenate(parts)
    # Verify the path that will actually be executed (the sweep above is discrete).
    distance, tilt = off_line(samples.positions)
    if distance > max_deviation_m or tilt > max_tilt_rad:
        raise TrajectoryError(
            f'the planned tip path leaves the line from {start} to {goal} by '
            f'{distance * 1e3:.2f} mm (limit {max_deviation_m * 1e3:.2f} mm) and tilts the '
            f'tool by {tilt:.4f} rad (limit {max_tilt_rad:.4f} rad)')
    return samples
