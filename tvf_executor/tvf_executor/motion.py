"""Joint-space plans for one suction pick-and-place: approach, descend, lift, transfer,
descend, retreat and optionally home, each a sampled jerk-limited trajectory.

Heights are suction-tip heights in the base frame that the caller computes (the top of the
block to pick; where the tip must be when the held block sits at its place). The tip points
straight down throughout. A suction cup is symmetric, so the wrist yaw at the pick is free;
what matters is that the held block turns by place.yaw - pick.yaw, so the wrist turns by
exactly that during the transfer. The free pick yaw is chosen so that joint 7 ends up about
equally far from its centre at the pick and at the place, which leaves room for any turn in
[-pi, pi).
"""

from dataclasses import dataclass, replace
import math
from typing import Optional, Tuple

import numpy as np

from tvf_executor.kinematics import PandaKinematics, tip_yaw_of, UnreachableError
from tvf_executor.robot import JointLimits
from tvf_executor.trajectory import (check_limits, JointTrajectorySamples, limit_tip_speed,
                                     plan_cartesian_line, plan_joint_motion, TrajectoryError)
from tvf_perception.workspace import PickPlace, Workspace, wrap_angle


class MotionRejected(ValueError):
    """The pick-and-place cannot be planned; nothing was planned. The message says why."""


@dataclass(frozen=True)
class MotionPhase:
    """One motion of a plan. suction_after: True to switch suction on once the phase ends,
    False to release, None to leave it as it is."""

    name: str
    samples: JointTrajectorySamples
    suction_after: Optional[bool] = None


@dataclass(frozen=True)
class MotionPlan:
    """The phases of a command, the wrist yaws at pick and place, and `pick_search`: short
    descents below the pick, each from where the previous one ends, taken one by one only
    while the suction finds no block there (plan_pick_search; empty: none)."""

    phases: Tuple[MotionPhase, ...]
    pick_tip_yaw: float
    place_tip_yaw: float
    pick_search: Tuple[JointTrajectorySamples, ...] = ()

    @property
    def duration(self) -> float:
        return float(sum(phase.samples.duration for phase in self.phases))

    @property
    def final_positions(self) -> np.ndarray:
        return self.phases[-1].samples.final_positions

    @property
    def phase_names(self) -> Tuple[str, ...]:
        return tuple(phase.name for phase in self.phases)

    def phase(self, name: str) -> MotionPhase:
        for phase in self.phases:
            if phase.name == name:
                return phase
        raise KeyError(f'no phase {name!r} in plan {self.phase_names}')


PHASE_APPROACH = 'approach'
PHASE_DESCEND_TO_PICK = 'descend_to_pick'
PHASE_LIFT = 'lift'
PHASE_TRANSFER = 'transfer'
PHASE_DESCEND_TO_PLACE = 'descend_to_place'
PHASE_RETREAT = 'retreat'
PHASE_HOME = 'home'


def _wrist_yaw_constant(kinematics: PandaKinematics, position: np.ndarray,
                        seed: np.ndarray) -> float:
    # With the arm posture fixed, joint 7 turns the tool about the vertical one to one in the
    # opposite sense, so q7 + tip_yaw is (nearly) a constant of the position. Any tip yaw
    # whose IK succeeds measures it; some yaws fail because joint 7 spans less than 2 pi.
    reasons = []
    for yaw in (0.0, 0.5 * np.pi, -0.5 * np.pi, np.pi):
        try:
            return float(wrap_angle(kinematics.ik(position, yaw, seed)[-1] + yaw))
        except UnreachableError as error:
            reasons.append(str(error))
    raise UnreachableError(reasons[0])


def choose_tip_yaws(kinematics: PandaKinematics, pick_above: np.ndarray,
                    place_above: np.ndarray, turn: float, seed: np.ndarray
                    ) -> Tuple[float, float]:
    """Pick and place tip yaws differing by exactly `turn` that put joint 7 symmetrically
    about the centre of its range."""
    pick_constant = _wrist_yaw_constant(kinematics, pick_above, seed)
    place_constant = _wrist_yaw_constant(kinematics, place_above, seed)
    place_constant = pick_constant + float(wrap_angle(place_constant - pick_constant))
    centre = 0.5 * float(kinematics.limits.position_min[-1] + kinematics.limits.position_max[-1])
    # q7_pick = c_pick - yaw, q7_place = c_place - (yaw + turn); their mean is the centre.
    pick_yaw = float(wrap_angle(0.5 * (pick_constant + place_constant - turn) - centre))
    return pick_yaw, pick_yaw + turn


class _PhaseChain:
    """Phases planned one after the other, each from where the previous one ends, under one
    set of limits: straight tip lines, descents with a slow final approach, joint moves."""

    def __init__(self, kinematics: PandaKinematics, limits: JointLimits, dt: float,
                 safety_factor: float, line_max_deviation_m: float,
                 max_tip_speed_m_s: Optional[float], final_approach_distance_m: float,
                 final_approach_speed_m_s: Optional[float]):
        self.kinematics, self.limits, self.dt = kinematics, limits, dt
        self.safety_factor = safety_factor
        self.line_max_deviation_m = line_max_deviation_m
        self.max_tip_speed_m_s = max_tip_speed_m_s
        self.final_approach_distance_m = final_approach_distance_m
        self.final_approach_speed_m_s = final_approach_speed_m_s
        self.phases = []

    def segment(self, q_from, goal, yaw=None, deviation=None, speed=None):
        return plan_cartesian_line(
            self.kinematics, q_from, goal, self.limits, tip_yaw_goal=yaw, dt=self.dt,
            safety_factor=self.safety_factor,
            max_deviation_m=self.line_max_deviation_m if deviation is None else deviation,
            max_tip_speed_m_s=self.max_tip_speed_m_s if speed is None else speed)

    def line(self, name, goal, yaw=None, deviation=None, suction=None):
        self.phases.append(MotionPhase(name, self.segment(
            self.phases[-1].samples.final_positions, goal, yaw, deviation), suction))

    def descent(self, name, goal, suction):
        # Down to final_approach_distance_m above the goal, then slowly the rest.
        q_from = self.phases[-1].samples.final_positions
        if self.final_approach_distance_m <= 0:
            self.phases.append(MotionPhase(name, self.segment(q_from, goal), suction))
            return
        slow = self.final_approach_speed_m_s
        if self.max_tip_speed_m_s is not None:
            slow = self.max_tip_speed_m_s if slow is None else \
                min(slow, self.max_tip_speed_m_s)
        above = goal + np.array([0.0, 0.0, self.final_approach_distance_m])
        fast = self.segment(q_from, above)
        self.phases.append(MotionPhase(name, JointTrajectorySamples.concatenate(
            [fast, self.segment(fast.final_positions, goal, speed=slow)]), suction))

    def joint_move(self, q_from, q_to):
        return limit_tip_speed(
            lambda scale: plan_joint_motion(q_from, q_to, self.limits, self.dt,
                                            self.safety_factor, straight_line=True,
                                            time_scale=scale),
            self.kinematics, self.max_tip_speed_m_s)


def _check_pick_place_inputs(action: PickPlace, pick_height_m: float, place_height_m: float,
                             workspace: Workspace, approach_height_m: float,
                             transfer_height_m: float, final_approach_distance_m: float) -> float:
    """MotionRejected unless both poses and heights lie in the workspace and the heights are
    sane; returns the travel height of the transfer."""
    pick, place = action.pick, action.place
    for label, pose in (('pick', pick), ('place', place)):
        if not all(np.isfinite([pose.x, pose.y, pose.yaw])):
            raise MotionRejected(f'{label} pose {pose} is not finite')
        if not workspace.contains(pose.x, pose.y):
            raise MotionRejected(
                f'{label} position ({pose.x:.4f}, {pose.y:.4f}) m lies outside the workspace '
                f'x [{workspace.x_min}, {workspace.x_max}], y [{workspace.y_min}, '
                f'{workspace.y_max}]')
    if not (np.isfinite(approach_height_m) and approach_height_m > 0):
        raise MotionRejected(f'approach_height_m must be positive, got {approach_height_m}')
    if not (np.isfinite(transfer_height_m) and transfer_height_m >= 0):
        raise MotionRejected(f'transfer_height_m must be >= 0, got {transfer_height_m}')
    if not (np.isfinite(final_approach_distance_m)
            and 0 <= final_approach_distance_m < approach_height_m):
        raise MotionRejected(f'final_approach_distance_m must be in [0, approach_height_m '
                             f'{approach_height_m}), got {final_approach_distance_m}')
    for label, height in (('pick', pick_height_m), ('place', place_height_m)):
        if not (np.isfinite(height) and workspace.z_min <= height <= workspace.z_max):
            raise MotionRejected(f'{label} height {height} m lies outside the workspace z '
                                 f'[{workspace.z_min}, {workspace.z_max}]')
    travel_z = max(max(pick_height_m, place_height_m) + approach_height_m, transfer_height_m)
    ceiling = workspace.z_max + approach_height_m
    if travel_z > ceiling:
        raise MotionRejected(f'travel height {travel_z} m is above {ceiling} m')
    return travel_z


def _verify_pick_place(phases, kinematics: PandaKinematics, limits: JointLimits, pick_touch,
                       place_touch, place_travel, place_yaw: float) -> None:
    """MotionRejected unless every phase keeps the limits and ends where it must: on the
    block, above and on the place, at the place's wrist yaw."""
    targets = {PHASE_DESCEND_TO_PICK: pick_touch, PHASE_DESCEND_TO_PLACE: place_touch,
               PHASE_TRANSFER: place_travel}
    for phase in phases:
        problems = check_limits(phase.samples, limits, require_rest_at_ends=True)
        if problems:
            raise MotionRejected(f'phase {phase.name} breaks the limits: '
                                 + '; '.join(problems[:5]))
        if phase.name in targets:
            end = kinematics.fk(phase.samples.final_positions)
            miss = float(np.linalg.norm(end[:3, 3] - targets[phase.name]))
            if miss > kinematics.position_tolerance_m:
                raise MotionRejected(f'phase {phase.name} ends {miss * 1e3:.2f} mm from its '
                                     'target')
    final_yaw = tip_yaw_of(kinematics.fk(
        next(p for p in phases if p.name == PHASE_DESCEND_TO_PLACE).samples.final_positions))
    if abs(wrap_angle(final_yaw - place_yaw)) > kinematics.orientation_tolerance_rad:
        raise MotionRejected(f'the place ends at tip yaw {final_yaw:.4f} rad, not '
                             f'{place_yaw:.4f} rad')


def plan_pick_place(action: PickPlace, pick_height_m: float, place_height_m: float, q_start,
                    kinematics: PandaKinematics, limits: JointLimits, workspace: Workspace,
                    approach_height_m: float = 0.10, transfer_height_m: float = 0.0,
                    q_home=None,
                    pick_tip_yaw: Optional[float] = None, dt: float = 0.01,
                    safety_factor: float = 0.9, line_max_deviation_m: float = 0.005,
                    transfer_max_deviation_m: float = 0.02,
                    max_tip_speed_m_s: Optional[float] = None,
                    final_approach_distance_m: float = 0.0,
                    final_approach_speed_m_s: Optional[float] = None) -> MotionPlan:
    """Plan one pick-and-place from q_start (7,), or raise MotionRejected with the reason.

    The tip goes to `approach_height_m` above the pick, straight down to `pick_height_m`
    (suction on), straight up to the travel height max(pick, place) + approach (at least
    `transfer_height_m`, so that the held block clears what stands between), across to
    above the place while the wrist turns by place.yaw - pick.yaw, straight down to
    `place_height_m` (release) and straight up by `approach_height_m`; then to `q_home` if
    given. `pick_tip_yaw` fixes the wrist yaw at the pick (default: chosen, see module doc).
    Every phase is rest-to-rest and passes check_limits. With `max_tip_speed_m_s` no phase
    moves the tip faster; the last `final_approach_distance_m` of both descents (onto the
    block and onto the place) are a separate, rest-to-rest line at no more than
    `final_approach_speed_m_s` (0: no separate final approach).
    """
    pick, place = action.pick, action.place
    travel_z = _check_pick_place_inputs(action, pick_height_m, place_height_m, workspace,
                                        approach_height_m, transfer_height_m,
                                        final_approach_distance_m)
    q_start = np.asarray(q_start, dtype=np.float64)
    pick_above = np.array([pick.x, pick.y, pick_height_m + approach_height_m])
    pick_touch = np.array([pick.x, pick.y, pick_height_m])
    pick_travel = np.array([pick.x, pick.y, travel_z])
    place_travel = np.array([place.x, place.y, travel_z])
    place_touch = np.array([place.x, place.y, place_height_m])
    place_retreat = np.array([place.x, place.y, place_height_m + approach_height_m])
    turn = float(wrap_angle(place.yaw - pick.yaw))
    step = 'choosing the wrist yaw'
    try:
        if pick_tip_yaw is None:
            pick_yaw, place_yaw = choose_tip_yaws(kinematics, pick_above, place_travel, turn,
                                                  q_start)
        else:
            pick_yaw, place_yaw = float(pick_tip_yaw), float(pick_tip_yaw) + turn
        chain = _PhaseChain(kinematics, limits, dt, safety_factor, line_max_deviation_m,
                            max_tip_speed_m_s, final_approach_distance_m,
                            final_approach_speed_m_s)
        phases = chain.phases
        line, descent, joint_move = chain.line, chain.descent, chain.joint_move

        step = PHASE_APPROACH
        q_pick_above = kinematics.ik(pick_above, pick_yaw, q_start)
        phases.append(MotionPhase(PHASE_APPROACH, joint_move(q_start, q_pick_above)))
        step = PHASE_DESCEND_TO_PICK
        descent(PHASE_DESCEND_TO_PICK, pick_touch, suction=True)
        step = PHASE_LIFT
        line(PHASE_LIFT, pick_travel)
        step = PHASE_TRANSFER
        line(PHASE_TRANSFER, place_travel, yaw=place_yaw, deviation=transfer_max_deviation_m)
        step = PHASE_DESCEND_TO_PLACE
        descent(PHASE_DESCEND_TO_PLACE, place_touch, suction=False)
        step = PHASE_RETREAT
        line(PHASE_RETREAT, place_retreat)
        if q_home is not None:
            step = PHASE_HOME
            phases.append(MotionPhase(PHASE_HOME, joint_move(
                phases[-1].samples.final_positions, q_home)))
    except (UnreachableError, TrajectoryError) as error:
        raise MotionRejected(f'pick-and-place {action} rejected while planning {step}: '
                             f'{error}') from error
    _verify_pick_place(phases, kinematics, limits, pick_touch, place_touch, place_travel,
                       place_yaw)
    return MotionPlan(tuple(phases), pick_yaw, place_yaw)


def plan_pick_search(plan: MotionPlan, kinematics: PandaKinematics, limits: JointLimits,
                     workspace: Workspace, step_m: float, depth_m: float, dt: float = 0.01,
                     safety_factor: float = 0.9, speed_m_s: Optional[float] = None,
                     line_max_deviation_m: float = 0.005) -> MotionPlan:
    """`plan` with its pick search: straight down from the bottom of the pick descent in
    steps of `step_m`, at most `depth_m` in all and never below the workspace's z_min, each
    at no more than `speed_m_s`. A map from real cameras can read a block's top a few
    millimetres high; a suction gripper that finds nothing at the top the map gave goes
    on down a step at a time until it holds (execution.PickPlaceRun). MotionRejected when
    a step cannot be planned."""
    if not (math.isfinite(step_m) and step_m > 0 and math.isfinite(depth_m) and depth_m >= 0):
        raise MotionRejected(f'pick search step must be > 0 and depth >= 0, got {step_m} '
                             f'and {depth_m}')
    q = plan.phase(PHASE_DESCEND_TO_PICK).samples.final_positions
    touch = kinematics.fk(q)[:3, 3]
    chain = _PhaseChain(kinematics, limits, dt, safety_factor, line_max_deviation_m,
                        speed_m_s, 0.0, None)
    steps = []
    for index in range(1, int(math.floor(depth_m / step_m + 1e-9)) + 1):
        goal = touch - np.array([0.0, 0.0, index * step_m])
        if goal[2] < workspace.z_min:
            break
        try:
            steps.append(chain.segment(q, goal))
        except (UnreachableError, TrajectoryError) as error:
            raise MotionRejected(f'the pick search {index * step_m * 1000:.0f} mm below the '
                                 f'pick cannot be planned: {error}') from error
        q = steps[-1].final_positions
    return replace(plan, pick_search=tuple(steps))


PHASE_PUT_DOWN_LIFT = 'put_down_lift'
PHASE_PUT_DOWN_TRANSFER = 'put_down_transfer'
PHASE_PUT_DOWN = 'put_down'
PHASE_PUT_DOWN_RETREAT = 'put_down_retreat'


def plan_put_down(q_start, spot_xy, place_height_m: float, kinematics: PandaKinematics,
                  limits: JointLimits, workspace: Workspace, approach_height_m: float = 0.10,
                  transfer_height_m: float = 0.0, q_home=None, dt: float = 0.01,
                  safety_factor: float = 0.9, line_max_deviation_m: float = 0.005,
                  transfer_max_deviation_m: float = 0.02,
                  max_tip_speed_m_s: Optional[float] = None,
                  final_approach_distance_m: float = 0.0,
                  final_approach_speed_m_s: Optional[float] = None) -> MotionPlan:
    """Put a held block down at `spot_xy`, from wherever the arm holds it (tool pointing
    down): straight up to the travel height (at least `transfer_height_m` and the current
    height), across to above the spot with the wrist yaw unchanged, down to
    `place_height_m` (release), up by `approach_height_m`, then to `q_home` if given.
    MotionRejected with the reason when it cannot be planned."""
    x, y = (float(v) for v in spot_xy)
    if not (np.isfinite([x, y]).all() and workspace.contains(x, y)):
        raise MotionRejected(f'put-down spot ({x:.4f}, {y:.4f}) m lies outside the workspace')
    if not (np.isfinite(place_height_m)
            and workspace.z_min <= place_height_m <= workspace.z_max):
        raise MotionRejected(f'put-down height {place_height_m} m lies outside the workspace')
    q_start = np.asarray(q_start, dtype=np.float64)
    start = kinematics.fk(q_start)
    if start[2, 2] > -0.999:
        raise MotionRejected('the tool does not point down: put the block down by hand')
    yaw = tip_yaw_of(start)
    travel_z = max(float(start[2, 3]), transfer_height_m, place_height_m + approach_height_m)
    spot_travel = np.array([x, y, travel_z])
    spot_touch = np.array([x, y, place_height_m])
    spot_retreat = np.array([x, y, place_height_m + approach_height_m])
    chain = _PhaseChain(kinematics, limits, dt, safety_factor, line_max_deviation_m,
                        max_tip_speed_m_s, final_approach_distance_m, final_approach_speed_m_s)
    step = PHASE_PUT_DOWN_LIFT
    try:
        lift_goal = np.array([start[0, 3], start[1, 3], travel_z])
        chain.phases.append(MotionPhase(PHASE_PUT_DOWN_LIFT,
                                        chain.segment(q_start, lift_goal)))
        step = PHASE_PUT_DOWN_TRANSFER
        chain.line(PHASE_PUT_DOWN_TRANSFER, spot_travel, yaw=yaw,
                   deviation=transfer_max_deviation_m)
        step = PHASE_PUT_DOWN
        chain.descent(PHASE_PUT_DOWN, spot_touch, suction=False)
        step = PHASE_PUT_DOWN_RETREAT
        chain.line(PHASE_PUT_DOWN_RETREAT, spot_retreat)
        if q_home is not None:
            step = PHASE_HOME
            chain.phases.append(MotionPhase(PHASE_HOME, chain.joint_move(
                chain.phases[-1].samples.final_positions, q_home)))
    except (UnreachableError, TrajectoryError) as error:
        raise MotionRejected(f'put-down at ({x:.4f}, {y:.4f}) rejected while planning '
                             f'{step}: {error}') from error
    for phase in chain.phases:
        problems = check_limits(phase.samples, limits, require_rest_at_ends=True)
        if problems:
            raise MotionRejected(f'phase {phase.name} breaks the limits: '
                                 + '; '.join(problems[:5]))
    end = kinematics.fk(chain.phases[2].samples.final_positions)[:3, 3]
    if np.linalg.norm(end - spot_touch) > kinematics.position_tolerance_m:
        raise MotionRejected('the put-down ends away from its spot')
    return MotionPlan(tuple(chain.phases), yaw, yaw)
