"""The planner node's ROS-free core: when to plan, when the goal is reached, and the
suction-tip heights of a pick-and-place read off the height map.

`PlanningLoop` is the state of one closed-loop run (goal, running, steps sent, the command
in flight) and answers `next_decision(now_ns)` with wait, plan or finish:

1. not running, a plan being computed, or our last command not yet over: wait;
2. our last command failed or was rejected for any reason but a missed grasp, and
   `LoopConfig.replan_after_failure` is off (the default): finish with an error naming
   the step and the executor's reason (fault policy);
3. no executor status seen yet, or the executor busy (with anything): wait;
4. no observation stamped after our last command's completion (or after start): wait;
5. the observation matches the goal (`goal_reached`): finish, goal reached;
6. `max_steps` commands sent, or `max_moves` of them moved something: finish, step
   limit;
7. otherwise plan from that observation: after a missed grasp (or, with
   replan_after_failure, any failure) that is the retry, from a fresh observation. A
   plan whose action would leave the scene as it is (`moves_nothing`: no block under its
   pick, or its block set down where it stands) is not sent when
   `LoopConfig.finish_on_no_op` is on: the next plan, from the same scene, would be the
   same one; the run finishes, nothing left to move. With the same option, a plan that
   would set its block down, a third time, where a block twice did not stay (the map
   there no higher after the step, the level under it as it was: `PlaceAttempts`) is not
   sent either: the run finishes, the place does not hold, instead of dropping blocks
   there until the step limit.

Every command sent is a step, whatever the executor makes of it (succeeded, failed or
rejected), so `max_steps` is the total step limit retries included. A step moved
something unless it was rejected (refused before anything moved) or missed its grasp (the
tip went back up empty); `max_moves` (0: no such limit) bounds the steps that did, so that
retries do not eat the per-block budget: the paper's protocol is max_steps = the number
of blocks, the product's max_moves = the number of blocks with max_steps above it. Times
are integer nanoseconds of the ROS clock (message stamps).

`planner_health` is the planner node's report on /diagnostics (tvf_perception.node_health).

Heights (the executor's command convention, see tvf_executor.execution): the pick height is
the block top, the largest height in a small window at the pick pixel; the place height is
where the tip must be to release the held block `release_clearance_m` above the surface
under it: that surface (the height map with the picked block taken out, its largest value
over the disc inscribed in the block's footprint, centred at the place) + the block's
height + the clearance.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np
from scipy import ndimage

from tvf_executor.status import (DONE_STATES, ExecutorReport, NS_PER_S, REASON_NO_GRASP,
                                 STATE_FAILED, STATE_REJECTED)
from tvf_perception.node_health import format_age, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, NodeHealth
from tvf_perception.observation import Observation
from tvf_perception.validation import (require_bool, require_nonnegative_float,
                                       require_positive_float, require_positive_int)
from tvf_perception.workspace import (BLOCK_SIZE_M, PickPlace, Workspace, wrap_angle,
                                      yaw_error)


# Decision kinds.
WAIT = 'wait'
PLAN = 'plan'
FINISH = 'finish'

FINISHED_NOTHING_TO_MOVE = 'finished: nothing left to move'
# An action moves nothing when the map shows no block top under its pick lower than this
# above the table (half a block: the suction cup would find nothing), or when its block
# would land within these of where it stands: well inside the success tolerance (1 cm, 15
# degrees) and above the map's reading of a block top (about 1 mm and 1 to 3 degrees,
# search.goal_alignment).
NO_OP_MIN_PICK_TOP_M = 0.5 * BLOCK_SIZE_M
NO_OP_SHIFT_M = 0.003
NO_OP_TURN_RAD = math.radians(3.0)

FINISHED_PLACE_DOES_NOT_HOLD = 'finished: the place does not hold'
# A place is the same as an earlier one within this (the success tolerance), and tried at
# most this many times while its block does not stay and the level under it is unchanged.
SAME_PLACE_M = 0.01
MAX_TRIES_AT_A_PLACE = 2


def moves_nothing(action: PickPlace, pick_top_m: float, picked_at_centre: bool,
                  max_shift_m: float = NO_OP_SHIFT_M,
                  max_turn_rad: float = NO_OP_TURN_RAD) -> bool:
    """Whether `action` would leave the scene as it is: the map's top under its pick,
    `pick_top_m` (tip_heights' pick height), is below NO_OP_MIN_PICK_TOP_M, so there is no
    block to pick (a policy that sees its structure built points at the bare table), or
    it would set its block down where it stands: its place within `max_shift_m` of its
    pick and its turn within `max_turn_rad` of no turn or, when the pick is the block's
    centre (`picked_at_centre`, as the goal alignment makes it), of any quarter turn (a
    cube turned by a quarter about its centre looks the same)."""
    if pick_top_m < NO_OP_MIN_PICK_TOP_M:
        return True
    shift = math.hypot(action.place.x - action.pick.x, action.place.y - action.pick.y)
    turn = float(yaw_error(action.place.yaw, action.pick.yaw)) if picked_at_centre \
        else abs(float(wrap_angle(action.place.yaw - action.pick.yaw)))
    return shift <= max_shift_m and turn <= max_turn_rad


# --- goal test -----------------------------------------------------------------------------
@dataclass(frozen=True)
class GoalTest:
    """When an observation counts as the goal, on the height maps only.

    Both height maps are cut at the levels first_level_m + k level_step_m (k = 0, 1, ...;
    by default 2, 6, 10, ... cm, half-way between the block tops on the table and on a
    stand, so that no level runs through a top). At each level a pixel differs when it is
    above the level in one map and not in the other, unless each map's state there is
    matched by the other map within `match_radius_px` (below 1: no pixel but itself). The
    goal is reached while at most `max_pixels` pixels differ at any level.

    The default is strict: the maps agree at every pixel of every level. Measured against
    the simulator's score (bench/bench_goal_test.py, 14 tasks x 20 test seeds), any
    tolerance that accepts a structure rebuilt within the success tolerance (1 cm, 15
    degrees; largest differing patch 3-56 pixels, median 11) also accepts near misses that
    fail it: a block turned 20-35 degrees leaves 1-11 pixels (median 3) at 6.25 mm per
    pixel, and a block moved 1.2-2.5 cm is explained by a 1 cm match radius (the previous
    test, 2.6 px and 6 pixels, said 'reached' for all 280 turned and 131 of 280 moved
    blocks). The height map cannot tell them apart, so the planner does not stop on it:
    it stops on the goal only when nothing differs, otherwise at its step limit
    (max_steps / max_moves).
    """

    first_level_m: float = 0.02
    level_step_m: float = BLOCK_SIZE_M
    match_radius_px: float = 0.5
    max_pixels: int = 0

    def __post_init__(self):
        for name in ('first_level_m', 'level_step_m', 'match_radius_px'):
            require_positive_float(name, getattr(self, name))
        require_positive_int('max_pixels', self.max_pixels, minimum=0)

    @classmethod
    def for_workspace(cls, workspace: Workspace, xy_tolerance_m: float = 0.0,
                      **options) -> 'GoalTest':
        """The test whose match radius is `xy_tolerance_m` on the workspace grid, plus one
        pixel for the partly covered pixels along block edges; 0 (the default): no
        tolerance (class docstring)."""
        require_nonnegative_float('xy_tolerance_m', xy_tolerance_m)
        radius = xy_tolerance_m / workspace.pixel_size_m + 1.0 if xy_tolerance_m > 0 \
            else cls.match_radius_px
        return cls(match_radius_px=radius, **options)


def _disc(radius_px: float) -> np.ndarray:
    reach = int(math.floor(radius_px))
    rows, cols = np.mgrid[-reach:reach + 1, -reach:reach + 1]
    return rows * rows + cols * cols <= radius_px * radius_px


def goal_difference(observation: Observation, goal: Observation,
                    test: GoalTest = GoalTest()) -> np.ndarray:
    """(H, W) bool: the pixels where observation and goal differ at some level (see
    GoalTest)."""
    for name, value in (('observation', observation), ('goal', goal)):
        if not isinstance(value, Observation):
            raise ValueError(f'{name} must be an Observation, got {type(value).__name__}')
    if observation.shape != goal.shape:
        raise ValueError(f'observation is {observation.shape} but the goal is {goal.shape}')
    seen, wanted = observation.height_m, goal.height_m
    disc = _disc(test.match_radius_px)
    top = max(float(seen.max()), float(wanted.max()))
    unexplained = np.zeros(seen.shape, dtype=bool)
    level = test.first_level_m
    while level < top:
        above_seen, above_wanted = seen > level, wanted > level
        differs = above_seen != above_wanted
        if differs.any():
            def near(mask):
                return ndimage.binary_dilation(mask, structure=disc)

            # Each map's state at the pixel occurs in the other map close by.
            seen_in_wanted = np.where(above_seen, near(above_wanted), near(~above_wanted))
            wanted_in_seen = np.where(above_wanted, near(above_seen), near(~above_seen))
            unexplained |= differs & ~(seen_in_wanted & wanted_in_seen)
        level += test.level_step_m
    return unexplained


def goal_reached(observation: Observation, goal: Observation,
                 test: GoalTest = GoalTest()) -> bool:
    """Whether `observation` shows the goal structure (see GoalTest)."""
    return int(np.count_nonzero(goal_difference(observation, goal, test))) <= test.max_pixels


# --- heights -------------------------------------------------------------------------------
@dataclass(frozen=True)
class HeightConfig:
    """How the tip heights of a command come from the height map.

    pick_window_px: the pick height is the largest height within this many pixels of the
        pick pixel (a (2 w + 1) square), the top of the block under the suction cup.
    block_height_m: the height of the blocks (the picked block's height).
    release_clearance_m: the held block's bottom is released this far above the surface.
    """

    pick_window_px: int = 1
    block_height_m: float = BLOCK_SIZE_M
    release_clearance_m: float = 0.005

    def __post_init__(self):
        require_positive_int('pick_window_px', self.pick_window_px, minimum=0)
        require_positive_float('block_height_m', self.block_height_m)
        require_nonnegative_float('release_clearance_m', self.release_clearance_m)


@dataclass(frozen=True)
class TipHeights:
    """Suction-tip heights of one command (metres in the base frame) and the surface the
    held block is released onto."""

    pick_m: float
    place_m: float
    place_surface_m: float


def _grid_pixel(workspace: Workspace, x: float, y: float, what: str):
    row, col = workspace.world_to_pixel(x, y)
    if not workspace.pixel_in_grid(row, col):
        raise ValueError(f'{what} ({x:.3f}, {y:.3f}) m lies outside the workspace grid')
    return row, col


def _distance_m(workspace: Workspace, shape, x: float, y: float) -> np.ndarray:
    """(H, W) distance of every pixel centre from (x, y)."""
    rows, cols = np.indices(shape)
    pixel_x, pixel_y = workspace.pixel_to_world(rows, cols)
    return np.hypot(pixel_x - x, pixel_y - y)


def tip_heights(height_m: np.ndarray, action: PickPlace, workspace: Workspace,
                config: HeightConfig = HeightConfig()) -> TipHeights:
    """The pick and place tip heights of `action` on height map `height_m` (module
    docstring); ValueError if the pick or place lies outside the grid."""
    pick_top, under = _under_the_place(height_m, action, workspace, config)
    surface = max(float(under.max()) if under.size else 0.0, 0.0)
    return TipHeights(pick_m=pick_top,
                      place_m=surface + config.block_height_m + config.release_clearance_m,
                      place_surface_m=surface)


def place_support_m(height_m: np.ndarray, action: PickPlace, workspace: Workspace,
                    config: HeightConfig = HeightConfig()) -> float:
    """The height most of the block's footprint at the place would rest on: the median of
    the map (the picked block taken out) over the disc inscribed in the footprint. Unlike
    `tip_heights`' surface (the largest value there, which the release height must clear),
    one cell of a neighbour at the disc's rim, a flying pixel or a calibration ghost beside
    a block, does not lift it by a block (what the alignment's level test needs)."""
    _, under = _under_the_place(height_m, action, workspace, config)
    return max(float(np.median(under)) if under.size else 0.0, 0.0)


def _footprint_disc(workspace: Workspace, shape, x: float, y: float,
                    block_m: float) -> np.ndarray:
    """The cells of the disc inscribed in a block's footprint centred at (x, y)."""
    return _distance_m(workspace, shape, x, y) <= 0.5 * block_m


def _under_the_place(height_m: np.ndarray, action: PickPlace, workspace: Workspace,
                     config: HeightConfig):
    """The pick height and the map's values under the place's footprint disc once the
    picked block is lifted; ValueError if the map is not the workspace grid or the pick or
    place lies outside it."""
    height_m = np.asarray(height_m, dtype=np.float64)
    if height_m.shape != tuple(workspace.shape):
        raise ValueError(f'height map is {height_m.shape}, the workspace grid '
                         f'{workspace.shape}')
    pick, place = action.pick, action.place
    row, col = _grid_pixel(workspace, pick.x, pick.y, 'pick')
    _grid_pixel(workspace, place.x, place.y, 'place')
    w = config.pick_window_px
    window = height_m[max(row - w, 0):row + w + 1, max(col - w, 0):col + w + 1]
    pick_top = max(float(window.max()), workspace.z_min)

    # The scene once the block is lifted: within the block's circumscribed circle around the
    # pick, whatever stands higher than the picked block's bottom is that block.
    block = config.block_height_m
    bottom = max(pick_top - block, 0.0)
    near_pick = _distance_m(workspace, height_m.shape, pick.x, pick.y) <= block / math.sqrt(2)
    lifted = np.where(near_pick & (height_m > bottom + 0.5 * block), bottom, height_m)
    return pick_top, lifted[_footprint_disc(workspace, height_m.shape, place.x, place.y, block)]


# --- places that do not hold ----------------------------------------------------------------
@dataclass
class PlaceAttempt:
    """A block set down by a command: where (the place's x, y), the level under it before
    (`place_support_m`), and whether it stayed, read off the first map after the command
    (None until then)."""

    x: float
    y: float
    support_m: float
    stayed: Optional[bool] = None


class PlaceAttempts:
    """The places of a run's commands and whether their blocks stayed, so that the planner
    does not set blocks down again and again where they do not stay: a block that slides
    off a tilted or too narrow top, whose next plan, from the same scene, is the same.

    attempts.record(action, observation, ...)   # a command sent, planned on `observation`
    attempts.discard_last()                     # it moved nothing (a missed grasp)
    attempts.repeats_a_failed_place(action, observation, ...)   # before the next command
    """

    def __init__(self):
        self.attempts = []

    def record(self, action: PickPlace, observation: Observation, workspace: Workspace,
               config: HeightConfig = HeightConfig()) -> None:
        support = place_support_m(observation.height_m, action, workspace, config)
        self.attempts.append(PlaceAttempt(action.place.x, action.place.y, support))

    def discard_last(self) -> None:
        if self.attempts:
            self.attempts.pop()

    def repeats_a_failed_place(self, action: PickPlace, observation: Observation,
                               workspace: Workspace,
                               config: HeightConfig = HeightConfig()) -> bool:
        """Whether `action` would set its block down where MAX_TRIES_AT_A_PLACE blocks did
        not stay on the same level; first reads, on `observation` (the first map after the
        last command), whether the last command's block stayed: the map's median over its
        footprint at least half a block above the level it was set down on."""
        height_m = np.asarray(observation.height_m, dtype=np.float64)
        block = config.block_height_m
        last = self.attempts[-1] if self.attempts else None
        if last is not None and last.stayed is None:
            here = _footprint_disc(workspace, height_m.shape, last.x, last.y, block)
            last.stayed = bool(np.median(height_m[here]) >= last.support_m + 0.5 * block)
        support = place_support_m(height_m, action, workspace, config)
        failed = [a for a in self.attempts
                  if a.stayed is False
                  and math.hypot(a.x - action.place.x, a.y - action.place.y) <= SAME_PLACE_M
                  and abs(a.support_m - support) <= 0.25 * block]
        return len(failed) >= MAX_TRIES_AT_A_PLACE


# --- the loop ------------------------------------------------------------------------------
def is_grasp_miss(report: ExecutorReport) -> bool:
    """Whether a concluded command failed because the suction gripped nothing."""
    return report.state == STATE_FAILED and \
        report.message.startswith(f'{STATE_FAILED}: {REASON_NO_GRASP}')


def moved_nothing(report: ExecutorReport) -> bool:
    """Whether a concluded command left the scene as it was: refused before moving, or
    its grasp missed (the tip went back up empty)."""
    return report.state == STATE_REJECTED or is_grasp_miss(report)


@dataclass(frozen=True)
class Decision:
    """What to do now: WAIT (reason says for what), PLAN (from `observation`, the
    `step`-th command) or FINISH (reason says why)."""

    kind: str
    reason: str = ''
    observation: Optional[Observation] = None
    step: int = 0


@dataclass(frozen=True)
class LoopConfig:
    """max_steps: commands per run, retries included; command_ack_timeout_s: how long the
    executor may take to report anything about a command before the run stops with an
    error; replan_after_failure: plan again after any failed or rejected command (by
    default only after a missed grasp; any other failure ends the run); max_moves: at most
    this many steps that moved something (module docstring; 0 = no such limit);
    finish_on_no_op: finish instead of sending an action that moves nothing
    (`moves_nothing`)."""

    max_steps: int = 8
    command_ack_timeout_s: float = 5.0
    replan_after_failure: bool = False
    max_moves: int = 0
    finish_on_no_op: bool = True

    def __post_init__(self):
        require_positive_int('max_moves', self.max_moves, minimum=0)
        for name in ('replan_after_failure', 'finish_on_no_op'):
            require_bool(name, getattr(self, name))
        require_positive_int('max_steps', self.max_steps)
        require_positive_float('command_ack_timeout_s', self.command_ack_timeout_s)


class PlanningLoop:
    """The state of the closed loop (module docstring). Not thread-safe: the node calls it
    under one lock."""

    def __init__(self, config: LoopConfig = LoopConfig(), goal_test: GoalTest = GoalTest()):
        self.config = config
        self.goal_test = goal_test
        self.goal: Optional[Observation] = None
        self.running = False
        self.planning = False
        self.steps = 0
        self.moves = 0
        self.run_id = 0
        self.observation: Optional[Observation] = None
        self.observation_stamp_ns: Optional[int] = None
        self.executor: Optional[ExecutorReport] = None
        self.last_outcome: Optional[ExecutorReport] = None
        self.places = PlaceAttempts()  # the blocks this run's commands set down
        self._pending_stamp_ns: Optional[int] = None
        self._pending_acked = False
        self._pending_sent_ns = 0
        self._fresh_after_ns = 0

    # --- inputs -------------------------------------------------------------------------
    def observe(self, observation: Observation, stamp_ns: int) -> None:
        if self.observation_stamp_ns is not None and stamp_ns < self.observation_stamp_ns:
            return  # an older map arriving late changes nothing
        self.observation, self.observation_stamp_ns = observation, int(stamp_ns)

    def report(self, report: ExecutorReport) -> Optional[ExecutorReport]:
        """Take an executor status; returns it when it concludes our pending command."""
        self.executor = report
        if self._pending_stamp_ns is None or report.command_stamp_ns != self._pending_stamp_ns:
            return None
        self._pending_acked = True
        if report.state not in DONE_STATES:
            return None
        completion = report.completion_ns if report.completion_ns is not None \
            else report.command_stamp_ns
        self._fresh_after_ns = max(self._fresh_after_ns, completion)
        self._pending_stamp_ns = None
        self.last_outcome = report
        if moved_nothing(report):
            self.places.discard_last()
        else:
            self.moves += 1
        return report

    def observation_age_s(self, now_ns: int) -> Optional[float]:
        if self.observation_stamp_ns is None:
            return None
        return (now_ns - self.observation_stamp_ns) / NS_PER_S

    # --- control ------------------------------------------------------------------------
    def set_goal(self, goal: Observation) -> None:
        if self.running:
            raise ValueError('cannot change the goal while running; stop first')
        if self.observation is not None and goal.shape != self.observation.shape:
            raise ValueError(f'goal is {goal.shape}, observations are {self.observation.shape}')
        self.goal = goal

    def start(self, now_ns: int) -> None:
        """Begin a run: steps from 0, planning only from observations after `now_ns`."""
        if self.goal is None:
            raise ValueError('no goal: capture one first')
        if self.running:
            raise ValueError(f'already running (step {self.steps}); stop first')
        self.running = True
        self.planning = False
        self.steps = 0
        self.moves = 0
        self.run_id += 1
        self.last_outcome = None
        self.places = PlaceAttempts()
        self._pending_stamp_ns = None
        self._fresh_after_ns = int(now_ns)

    def stop(self) -> bool:
        """End the run (a plan being computed is then dropped); whether one was running."""
        was_running = self.running
        self.running = False
        self.planning = False
        self.run_id += 1
        return was_running

    # --- decisions ----------------------------------------------------------------------
    def next_decision(self, now_ns: int) -> Decision:
        if not self.running:
            return Decision(WAIT, 'not running')
        if self.planning:
            return Decision(WAIT, f'planning step {self.steps + 1}')
        if self._pending_stamp_ns is not None:
            waited_s = (now_ns - self._pending_sent_ns) / NS_PER_S
            if not self._pending_acked and waited_s > self.config.command_ack_timeout_s:
                return Decision(FINISH, f'error: the executor reported nothing about step '
                                        f'{self.steps} within '
                                        f'{self.config.command_ack_timeout_s:.1f} s')
            return Decision(WAIT, f'executing step {self.steps}')
        outcome = self.last_outcome
        if outcome is not None and outcome.state in (STATE_FAILED, STATE_REJECTED) \
                and not is_grasp_miss(outcome) and not self.config.replan_after_failure:
            return Decision(FINISH, f'error: step {self.steps}: executor {outcome.message}')
        if self.executor is None:
            return Decision(WAIT, 'no executor status yet')
        if self.executor.busy:
            return Decision(WAIT, 'the executor is busy')
        if self.observation_stamp_ns is None or self.observation_stamp_ns <= self._fresh_after_ns:
            return Decision(WAIT, 'waiting for a fresh observation')
        if goal_reached(self.observation, self.goal, self.goal_test):
            return Decision(FINISH, 'finished: goal reached')
        if self.steps >= self.config.max_steps or \
                0 < self.config.max_moves <= self.moves:
            return Decision(FINISH, 'finished: step limit')
        return Decision(PLAN, observation=self.observation, step=self.steps + 1)

    def begin_planning(self) -> int:
        """Mark a plan as being computed; returns the run id to hand back with it."""
        if not self.running or self.planning:
            raise RuntimeError('begin_planning needs a running loop that is not planning')
        self.planning = True
        return self.run_id

    def plan_is_current(self, run_id: int) -> bool:
        """Whether a plan begun under `run_id` still belongs to the running run."""
        return self.running and self.planning and run_id == self.run_id

    def command_sent(self, run_id: int, stamp_ns: int, now_ns: int) -> int:
        """Record the command of a finished plan; returns its step number."""
        if not self.plan_is_current(run_id):
            raise RuntimeError('command_sent for a plan of a run that is over')
        self.planning = False
        self.steps += 1
        self._pending_stamp_ns = int(stamp_ns)
        self._pending_acked = False
        self._pending_sent_ns = int(now_ns)
        return self.steps

    def finish(self) -> None:
        """The run ends (goal reached, step limit, an error)."""
        self.running = False
        self.planning = False
        self.run_id += 1


# --- health --------------------------------------------------------------------------------
def planner_health(loop: PlanningLoop, status: str, now_ns: int, max_observation_age_s: float,
                   last_plan_s: Optional[float], last_error: str, policy: str) -> NodeHealth:
    """The planner node's health: ERROR while its status is an error (the run ended on a
    fault), WARN while it has no heightmap or the latest is older than
    `max_observation_age_s` (it would not plan on it), else OK; the message is the status
    (with the heightmap's problem after it)."""
    age_s = loop.observation_age_s(now_ns)
    if status.startswith('error'):
        level, message = LEVEL_ERROR, status
    elif age_s is None:
        level, message = LEVEL_WARN, f'{status}; no heightmap yet'
    elif age_s > max_observation_age_s:
        level, message = LEVEL_WARN, f'{status}; the latest heightmap is {age_s:.1f} s old'
    else:
        level, message = LEVEL_OK, status
    return NodeHealth.of(level, message, policy=policy, running=loop.running,
                         has_goal=loop.goal is not None, has_map=age_s is not None,
                         map_age_s=format_age(age_s), steps=loop.steps, moves=loop.moves,
                         last_plan_s=format_age(last_plan_s), last_error=last_error)
