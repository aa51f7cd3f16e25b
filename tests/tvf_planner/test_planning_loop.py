"""The planner's ROS-free core: goal test, tip heights from the height map, and the loop's
decisions (when to plan, finish and wait) with its step accounting."""

import math

import numpy as np
import pytest

from tvf_executor.status import ExecutorReport, stamp_text_to_ns
from tvf_perception.observation import Observation
from tvf_perception.workspace import BLOCK_SIZE_M, PickPlace, Pose2D
from tvf_planner.runtime.planning_loop import (FINISH, goal_difference, goal_reached, GoalTest,
                                               HeightConfig, LoopConfig, moves_nothing,
                                               place_support_m, PlaceAttempts, PLAN,
                                               PlanningLoop, tip_heights, WAIT)

S = 1_000_000_000


def scene(workspace, blocks):
    """An observation with square blocks: (x, y, yaw, bottom_m) each, BLOCK_SIZE_M tall;
    a pixel belongs to a block when its centre lies inside the footprint."""
    rows, cols = np.indices(workspace.shape)
    px, py = workspace.pixel_to_world(rows, cols)
    height = np.zeros(workspace.shape, dtype=np.float32)
    for x, y, yaw, bottom in blocks:
        c, s = math.cos(yaw), math.sin(yaw)
        u = c * (px - x) + s * (py - y)
        v = -s * (px - x) + c * (py - y)
        inside = (np.abs(u) <= BLOCK_SIZE_M / 2) & (np.abs(v) <= BLOCK_SIZE_M / 2)
        height = np.where(inside, np.maximum(height, bottom + BLOCK_SIZE_M), height)
    color = np.where(height[..., None] > 0, [230, 25, 25], [0, 0, 0]).astype(np.uint8)
    return Observation(color, height.astype(np.float32))


GOAL_BLOCKS = [(0.50, 0.00, 0.3, 0.0), (0.50, 0.05, 0.3, 0.0), (0.50, 0.00, 0.3, 0.04)]


# --- goal test -----------------------------------------------------------------------------
def near_misses(workspace, rng):
    """Goal scenes with one block just outside the success tolerance: moved 1.2-2.5 cm, or
    turned 20-35 degrees (not the bottom block under the top one: turned under a block of
    the same footprint it cannot be seen from above at all)."""
    covered = {0}
    for _ in range(10):
        for block in range(len(GOAL_BLOCKS)):
            blocks = list(GOAL_BLOCKS)
            x, y, yaw, z = blocks[block]
            distance, angle = rng.uniform(0.012, 0.025), rng.uniform(0, 2 * math.pi)
            blocks[block] = (x + distance * math.cos(angle), y + distance * math.sin(angle),
                             yaw, z)
            yield 'moved', blocks
            if block in covered:
                continue
            blocks = list(GOAL_BLOCKS)
            blocks[block] = (x, y, yaw + rng.choice([-1, 1]) * rng.uniform(0.35, 0.61), z)
            yield 'turned', blocks


def test_the_goal_itself_reaches_the_goal(workspace):
    goal = scene(workspace, GOAL_BLOCKS)
    assert goal_reached(goal, goal, GoalTest.for_workspace(workspace))
    assert goal_reached(goal, goal)


def test_no_near_miss_reaches_the_goal(workspace):
    # A block 1.2-2.5 cm off or turned 20-35 degrees fails the simulator's score: the
    # planner must not stop there.
    test = GoalTest.for_workspace(workspace)
    goal = scene(workspace, GOAL_BLOCKS)
    for kind, blocks in near_misses(workspace, np.random.default_rng(5)):
        assert not goal_reached(scene(workspace, blocks), goal, test), (kind, blocks)


def test_a_tolerant_test_takes_near_misses_for_the_goal(workspace):
    # Why the default has no tolerance: at 1 cm (the success tolerance) the test accepts
    # blocks moved or turned beyond it.
    tolerant = GoalTest.for_workspace(workspace, 0.01, max_pixels=6)
    goal = scene(workspace, GOAL_BLOCKS)
    wrong = [kind for kind, blocks in near_misses(workspace, np.random.default_rng(5))
             if goal_reached(scene(workspace, blocks), goal, tolerant)]
    assert 'moved' in wrong and 'turned' in wrong


def test_placements_within_tolerance_are_not_certain_so_the_run_goes_on(workspace):
    # Every block off by up to 0.7 cm per axis and 15 degrees: built, but the map cannot
    # tell it from a near miss, so the strict test does not stop on it.
    test = GoalTest.for_workspace(workspace)
    goal = scene(workspace, GOAL_BLOCKS)
    rng = np.random.default_rng(3)
    for _ in range(20):
        moved = [(x + rng.uniform(-0.007, 0.007), y + rng.uniform(-0.007, 0.007),
                  yaw + rng.uniform(-0.26, 0.26), z) for x, y, yaw, z in GOAL_BLOCKS]
        observation = scene(workspace, moved)
        if np.any(goal_difference(observation, goal, test)):
            assert not goal_reached(observation, goal, test)


@pytest.mark.parametrize('change', ['missing top', 'missing bottom', 'shifted 2.5 cm',
                                    'shifted 3 cm diagonally', 'on the wrong block'])
def test_a_missing_or_misplaced_block_does_not_reach_the_goal(workspace, change):
    test = GoalTest.for_workspace(workspace)
    goal = scene(workspace, GOAL_BLOCKS)
    blocks = list(GOAL_BLOCKS)
    if change == 'missing top':
        blocks[2] = (0.35, -0.15, 0.0, 0.0)
    elif change == 'missing bottom':
        blocks = [blocks[0], (0.35, -0.15, 1.0, 0.0)]
    elif change == 'shifted 2.5 cm':
        blocks[1] = (0.50, 0.075, 0.3, 0.0)
    elif change == 'shifted 3 cm diagonally':
        blocks[1] = (0.52, 0.07, 0.3, 0.0)
    else:
        blocks[2] = (0.50, 0.05, 0.3, 0.04)
    observation = scene(workspace, blocks)
    assert not goal_reached(observation, goal, test)
    if change == 'missing top':
        # The differences: where the top block should be and where it is instead.
        rows, cols = np.nonzero(goal_difference(observation, goal, test))
        x, y = workspace.pixel_to_world(rows, cols)
        at_target = np.hypot(x - 0.50, y - 0.00) < 0.03
        at_stray = np.hypot(x - 0.35, y + 0.15) < 0.03
        assert np.all(at_target | at_stray) and at_target.sum() > 6 and at_stray.sum() > 6


def test_goal_test_scales_its_match_radius_with_the_grid(workspace):
    assert GoalTest.for_workspace(workspace).match_radius_px == pytest.approx(0.5)
    assert GoalTest.for_workspace(workspace, 0.01).match_radius_px == pytest.approx(2.6)
    assert GoalTest.for_workspace(workspace.scaled(2), 0.01).match_radius_px == \
        pytest.approx(1.8)
    with pytest.raises(ValueError, match='max_pixels'):
        GoalTest(max_pixels=-1)
    with pytest.raises(ValueError, match='level_step_m'):
        GoalTest(level_step_m=0.0)


def test_goal_test_rejects_observations_of_another_shape(workspace):
    goal = scene(workspace, GOAL_BLOCKS)
    small = Observation(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32))
    with pytest.raises(ValueError, match='goal is'):
        goal_reached(small, goal)


# --- heights -------------------------------------------------------------------------------
def test_pick_is_the_block_top_and_place_the_surface_plus_block_plus_clearance(workspace):
    observation = scene(workspace, [(0.40, -0.10, 0.5, 0.0), (0.60, 0.10, 0.0, 0.0),
                                    (0.60, 0.10, 0.2, 0.04)])
    config = HeightConfig()
    # Onto the two-block tower: the tip releases 5 mm above its top + one block.
    onto = tip_heights(observation.height_m, PickPlace(Pose2D(0.40, -0.10), Pose2D(
        0.60, 0.10, 1.0)), workspace, config)
    assert onto.pick_m == pytest.approx(BLOCK_SIZE_M, abs=1e-6)
    assert onto.place_surface_m == pytest.approx(2 * BLOCK_SIZE_M, abs=1e-6)
    assert onto.place_m == pytest.approx(3 * BLOCK_SIZE_M + 0.005, abs=1e-6)
    # The top of the tower onto the table.
    down = tip_heights(observation.height_m, PickPlace(Pose2D(0.60, 0.10), Pose2D(
        0.40, 0.10)), workspace, config)
    assert down.pick_m == pytest.approx(2 * BLOCK_SIZE_M, abs=1e-6)
    assert down.place_m == pytest.approx(BLOCK_SIZE_M + 0.005, abs=1e-6)


def test_the_picked_block_is_not_its_own_support(workspace):
    observation = scene(workspace, [(0.50, 0.00, 0.0, 0.0)])
    # Shifted by 2 cm: half the new footprint lies where the block stands now.
    heights = tip_heights(observation.height_m, PickPlace(Pose2D(0.50, 0.00), Pose2D(
        0.50, 0.02, 0.3)), workspace)
    assert heights.place_surface_m == pytest.approx(0.0)
    # ...but a neighbour 5 cm away under the new footprint is a support.
    observation = scene(workspace, [(0.50, 0.00, 0.0, 0.0), (0.50, 0.05, 0.0, 0.0)])
    heights = tip_heights(observation.height_m, PickPlace(Pose2D(0.50, 0.00), Pose2D(
        0.50, 0.04)), workspace)
    assert heights.place_surface_m == pytest.approx(BLOCK_SIZE_M, abs=1e-6)


def test_a_bridge_block_rests_on_the_taller_side(workspace):
    observation = scene(workspace, [(0.50, 0.000, 0.0, 0.0), (0.50, 0.050, 0.0, 0.0),
                                    (0.50, 0.050, 0.0, 0.04), (0.30, -0.2, 0.0, 0.0)])
    heights = tip_heights(observation.height_m, PickPlace(Pose2D(0.30, -0.2), Pose2D(
        0.50, 0.025)), workspace)
    assert heights.place_surface_m == pytest.approx(2 * BLOCK_SIZE_M, abs=1e-6)


def test_the_place_support_is_what_most_of_the_footprint_rests_on(workspace):
    # A block on the table beside a two-block tower 5 cm away (a pallet's row), and a
    # column of ghost cells at the tower's near edge, as a camera a centimetre off its
    # calibration shows: the release height must clear the ghost, the level must not.
    observation = scene(workspace, [(0.50, 0.00, 0.0, 0.0), (0.50, 0.05, 0.0, 0.0),
                                    (0.50, 0.05, 0.0, 0.04), (0.30, -0.2, 0.0, 0.0)])
    height = observation.height_m.copy()
    rows, cols = np.indices(workspace.shape)
    px, py = workspace.pixel_to_world(rows, cols)
    gap = (py > 0.02) & (py < 0.03) & (np.abs(px - 0.50) < 0.02)
    ghost = gap & (py == py[gap].max())                 # the gap's cells beside the tower
    height[ghost] = 2 * BLOCK_SIZE_M
    # a place 9 mm off the block's centre: the footprint's disc reaches the ghost
    action = PickPlace(Pose2D(0.30, -0.2), Pose2D(0.50, 0.009))
    assert tip_heights(height, action, workspace).place_surface_m == \
        pytest.approx(2 * BLOCK_SIZE_M, abs=1e-6)
    assert place_support_m(height, action, workspace) == pytest.approx(BLOCK_SIZE_M, abs=1e-6)
    # without the ghost both read the block; on the tower both read the tower; the picked
    # block is lifted out as for the tip heights
    assert place_support_m(observation.height_m, action, workspace) == \
        pytest.approx(BLOCK_SIZE_M, abs=1e-6)
    assert place_support_m(height, PickPlace(Pose2D(0.30, -0.2), Pose2D(0.50, 0.05)),
                           workspace) == pytest.approx(2 * BLOCK_SIZE_M, abs=1e-6)
    assert place_support_m(height, PickPlace(Pose2D(0.30, -0.2), Pose2D(0.30, -0.2)),
                           workspace) == pytest.approx(0.0)
    with pytest.raises(ValueError, match='height map'):
        place_support_m(np.zeros((4, 4)), action, workspace)
    with pytest.raises(ValueError, match='place'):
        place_support_m(height, PickPlace(Pose2D(0.3, -0.2), Pose2D(0.9, 0.0)), workspace)


def test_heights_reject_actions_off_the_grid_and_bad_maps(workspace):
    observation = scene(workspace, GOAL_BLOCKS)
    with pytest.raises(ValueError, match='place'):
        tip_heights(observation.height_m, PickPlace(Pose2D(0.5, 0.0), Pose2D(0.9, 0.0)),
                    workspace)
    with pytest.raises(ValueError, match='pick'):
        tip_heights(observation.height_m, PickPlace(Pose2D(0.5, -0.3), Pose2D(0.5, 0.0)),
                    workspace)
    with pytest.raises(ValueError, match='height map'):
        tip_heights(np.zeros((4, 4)), PickPlace(Pose2D(0.5, 0.0), Pose2D(0.5, 0.0)), workspace)
    with pytest.raises(ValueError, match='release_clearance_m'):
        HeightConfig(release_clearance_m=-0.001)


# --- an action that moves nothing ----------------------------------------------------------
@pytest.mark.parametrize('shift_m, turn_deg, centred, nothing', [
    (0.0, 0.0, True, True),
    (0.002, 2.0, True, True),       # within 3 mm and 3 degrees
    (0.002, 90.0, True, True),      # a quarter turn about the centre: the same cube
    (0.002, -88.5, True, True),
    (0.002, 90.0, False, False),    # about a point off the centre it moves the block
    (0.004, 0.0, True, False),      # 4 mm is a move (a correction inside the tolerance)
    (0.0, 5.0, True, False),
    (0.0, 45.0, True, False),
])
def test_an_action_moves_nothing_when_its_block_lands_where_it_stands(shift_m, turn_deg,
                                                                      centred, nothing):
    pick = Pose2D(0.5, 0.1, 0.0)
    place = Pose2D(0.5 + shift_m * 0.6, 0.1 + shift_m * 0.8, math.radians(turn_deg))
    action = PickPlace(pick, place)
    assert moves_nothing(action, BLOCK_SIZE_M, picked_at_centre=centred) is nothing
    # Nothing under the pick (the bare table, or less than half a block): nothing to move.
    assert moves_nothing(action, 0.0, picked_at_centre=centred)
    assert moves_nothing(action, 0.45 * BLOCK_SIZE_M, picked_at_centre=centred)


def test_finish_on_no_op_must_be_a_bool():
    with pytest.raises(ValueError, match='finish_on_no_op'):
        LoopConfig(finish_on_no_op='yes')


# --- the loop ------------------------------------------------------------------------------
def test_stamp_text():
    assert stamp_text_to_ns('12.000000250') == 12 * S + 250
    assert stamp_text_to_ns('') is None
    for bad in ('12', '12.25', 'a.000000000', '-1.000000000'):
        with pytest.raises(ValueError, match='stamp'):
            stamp_text_to_ns(bad)


def done(state, command_s, completion_s, message=''):
    return ExecutorReport(state, int(command_s * S), int(completion_s * S), message)


GRASP_MISS = 'failed: no grasp: the grasp sensor reported no grip within 0.50 s'


@pytest.fixture
def loop(workspace):
    loop = PlanningLoop(LoopConfig(max_steps=2, command_ack_timeout_s=3.0),
                        GoalTest.for_workspace(workspace))
    loop.observe(scene(workspace, GOAL_BLOCKS), 10 * S)
    loop.set_goal(loop.observation)
    loop.report(ExecutorReport('idle', 0))
    return loop


def test_the_loop_plans_only_from_fresh_observations_while_the_executor_is_idle(loop,
                                                                                workspace):
    start = scene(workspace, GOAL_BLOCKS[:2] + [(0.3, -0.2, 0.0, 0.0)])
    assert loop.next_decision(11 * S).reason == 'not running'
    loop.start(11 * S)
    assert loop.next_decision(11 * S).reason == 'waiting for a fresh observation'
    loop.observe(start, 12 * S)
    decision = loop.next_decision(12 * S)
    assert decision.kind == PLAN and decision.step == 1 and decision.observation is start
    run = loop.begin_planning()
    assert loop.next_decision(13 * S).kind == WAIT
    assert loop.command_sent(run, 14 * S, 14 * S) == 1
    # Another command's status, or ours still executing: wait.
    assert loop.report(done('succeeded', 5, 6)) is None
    loop.report(ExecutorReport('executing', 14 * S))
    assert loop.next_decision(20 * S).reason == 'executing step 1'
    assert loop.report(done('succeeded', 14, 30)) is not None
    # Observations older than the completion do not count.
    loop.observe(start, 29 * S)
    assert loop.next_decision(31 * S).reason == 'waiting for a fresh observation'
    loop.observe(start, 31 * S)
    assert loop.next_decision(31 * S).step == 2
    run = loop.begin_planning()
    loop.command_sent(run, 32 * S, 32 * S)
    loop.report(done('failed', 32, 40, GRASP_MISS))
    loop.observe(start, 41 * S)
    decision = loop.next_decision(41 * S)
    assert (decision.kind, decision.reason) == (FINISH, 'finished: step limit')
    assert loop.steps == 2


def run_one_step(loop, observation, outcome):
    """Start, plan from `observation`, send, and conclude with `outcome` (at 20 s)."""
    loop.start(11 * S)
    loop.observe(observation, 12 * S)
    assert loop.next_decision(12 * S).kind == PLAN
    loop.command_sent(loop.begin_planning(), 14 * S, 14 * S)
    assert loop.report(outcome) is outcome


def test_a_missed_grasp_is_replanned_from_a_fresh_observation(loop, workspace):
    start = scene(workspace, GOAL_BLOCKS[:2] + [(0.3, -0.2, 0.0, 0.0)])
    run_one_step(loop, start, done('failed', 14, 20, GRASP_MISS))
    assert loop.next_decision(20 * S).reason == 'waiting for a fresh observation'
    loop.observe(start, 21 * S)
    decision = loop.next_decision(21 * S)
    assert decision.kind == PLAN and decision.step == 2 and decision.observation is start


@pytest.mark.parametrize('outcome', [
    done('failed', 14, 20, 'failed: suction service did not answer within 3.00 s '
                           '(switching it on after descend_to_pick)'),
    done('failed', 14, 20, 'failed: robot stopped answering: no joint_states for 2.10 s'),
    done('rejected', 14, 20, 'rejected: pick position (0.9500, 0.0000) m lies outside the '
                             'workspace'),
])
def test_any_other_executor_failure_ends_the_run_with_its_reason(workspace, outcome):
    for replan in (False, True):
        loop = PlanningLoop(LoopConfig(max_steps=3, replan_after_failure=replan),
                            GoalTest.for_workspace(workspace))
        loop.observe(scene(workspace, GOAL_BLOCKS), 10 * S)
        loop.set_goal(loop.observation)
        loop.report(ExecutorReport('idle', 0))
        start = scene(workspace, GOAL_BLOCKS[:2] + [(0.3, -0.2, 0.0, 0.0)])
        run_one_step(loop, start, outcome)
        loop.observe(start, 21 * S)
        decision = loop.next_decision(21 * S)
        if replan:  # the parameter says otherwise: plan again
            assert decision.kind == PLAN and decision.step == 2
        else:
            assert decision.kind == FINISH
            assert decision.reason == f'error: step 1: executor {outcome.message}'


def test_the_loop_finishes_at_the_goal_and_a_busy_executor_blocks_planning(loop, workspace):
    loop.start(11 * S)
    loop.report(ExecutorReport('executing', 3 * S))
    loop.observe(loop.goal, 12 * S)
    assert loop.next_decision(12 * S).reason == 'the executor is busy'
    loop.report(done('rejected', 3, 12))
    decision = loop.next_decision(12 * S)
    assert (decision.kind, decision.reason) == (FINISH, 'finished: goal reached')
    assert loop.steps == 0


def test_an_unanswered_command_ends_the_run_and_stop_drops_a_plan(loop, workspace):
    loop.start(11 * S)
    loop.observe(scene(workspace, GOAL_BLOCKS[:1]), 12 * S)
    run = loop.begin_planning()
    loop.command_sent(run, 13 * S, 13 * S)
    assert loop.next_decision(15 * S).kind == WAIT
    decision = loop.next_decision(17 * S)
    assert decision.kind == FINISH and decision.reason.startswith('error: the executor')
    loop.finish()
    loop.start(20 * S)
    loop.observe(scene(workspace, GOAL_BLOCKS[:1]), 21 * S)
    run = loop.begin_planning()
    assert loop.stop()
    assert not loop.plan_is_current(run)
    with pytest.raises(RuntimeError, match='over'):
        loop.command_sent(run, 22 * S, 22 * S)


def test_start_needs_a_goal_and_the_goal_is_fixed_while_running(workspace):
    loop = PlanningLoop()
    with pytest.raises(ValueError, match='no goal'):
        loop.start(0)
    loop.set_goal(scene(workspace, GOAL_BLOCKS))
    loop.start(0)
    with pytest.raises(ValueError, match='already running'):
        loop.start(1)
    with pytest.raises(ValueError, match='while running'):
        loop.set_goal(scene(workspace, GOAL_BLOCKS))
    with pytest.raises(ValueError, match='max_steps'):
        LoopConfig(max_steps=0)
    with pytest.raises(ValueError, match='executor state'):
        ExecutorReport('sleeping', 0)


# --- places that do not hold ----------------------------------------------------------------
# A tower of two and a block on the table; the action stacks the loose block on the tower.
TOWER = [(0.50, 0.00, 0.0, 0.0), (0.50, 0.00, 0.0, 0.04)]
LOOSE = (0.35, -0.15, 0.0, 0.0)
STACK = PickPlace(Pose2D(0.35, -0.15, 0.0), Pose2D(0.50, 0.00, 0.0))


def fell_off(workspace):
    """The map after the block slid off the tower's top: it lies on the table beside it."""
    return scene(workspace, TOWER + [(0.58, 0.02, 0.4, 0.0)])


def test_a_third_try_where_blocks_twice_did_not_stay_is_refused(workspace):
    before = scene(workspace, TOWER + [LOOSE])
    places = PlaceAttempts()
    for tries in range(2):
        # The block set down on the tower slid off: the map there is as high as before.
        observation = before if tries == 0 else fell_off(workspace)
        assert not places.repeats_a_failed_place(STACK, observation, workspace)
        places.record(STACK, observation, workspace)
    after = fell_off(workspace)
    assert places.repeats_a_failed_place(STACK, after, workspace)
    assert [attempt.stayed for attempt in places.attempts] == [False, False]
    # Within a centimetre is the same place; two centimetres off is another one.
    near = PickPlace(STACK.pick, Pose2D(0.507, 0.005, 0.3))
    far = PickPlace(STACK.pick, Pose2D(0.52, 0.00, 0.0))
    assert places.repeats_a_failed_place(near, after, workspace)
    assert not places.repeats_a_failed_place(far, after, workspace)


def test_a_block_that_stayed_or_a_changed_level_allows_the_place_again(workspace):
    before = scene(workspace, TOWER + [LOOSE])
    stayed = PlaceAttempts()
    for observation in (before, scene(workspace, TOWER + [(0.50, 0.00, 0.0, 0.08)])):
        assert not stayed.repeats_a_failed_place(STACK, observation, workspace)
        stayed.record(STACK, observation, workspace)
    # The second block was set down a level higher (the first one stayed): both stayed.
    assert not stayed.repeats_a_failed_place(
        STACK, scene(workspace, TOWER + [(0.50, 0.00, 0.0, 0.08), (0.50, 0.00, 0.0, 0.12)]),
        workspace)
    assert [attempt.stayed for attempt in stayed.attempts] == [True, True]
    # Two that did not stay on the tower, then the tower grown by a block by other means:
    # the place is a level higher now, so it is tried again.
    failed = PlaceAttempts()
    for observation in (before, fell_off(workspace)):
        failed.repeats_a_failed_place(STACK, observation, workspace)
        failed.record(STACK, observation, workspace)
    failed.repeats_a_failed_place(STACK, fell_off(workspace), workspace)
    taller = scene(workspace, TOWER + [(0.50, 0.00, 0.0, 0.08)])
    assert not failed.repeats_a_failed_place(STACK, taller, workspace)


def test_a_missed_grasp_placed_nothing_so_it_is_no_try_and_a_new_run_forgets(loop, workspace):
    before = scene(workspace, TOWER + [LOOSE])
    loop.start(11 * S)
    for step, outcome in enumerate((GRASP_MISS, ''), start=1):
        loop.observe(before, (10 * step + 2) * S)
        assert loop.next_decision((10 * step + 2) * S).kind == PLAN
        loop.command_sent(loop.begin_planning(), (10 * step + 3) * S, (10 * step + 3) * S)
        loop.places.record(STACK, before, workspace)
        loop.report(done('failed' if outcome else 'succeeded', 10 * step + 3, 10 * step + 8,
                         outcome))
        # The missed grasp's place is dropped; the command that set its block down stays.
        assert len(loop.places.attempts) == step - 1
    loop.stop()
    loop.start(40 * S)
    assert loop.places.attempts == []
