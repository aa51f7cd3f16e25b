"""The executor's ROS-free core (tvf_executor.execution), on a simulated robot link."""

from dataclasses import replace
import math

import numpy as np
import pytest

from tvf_executor.execution import (command_from_poses, CommandRejected, ExecutorConfig,
                                    ExecutorStatus, hand_pose_from_tip, hold_samples,
                                    joint_positions_by_name, JointReading, PickPlaceRun,
                                    plan_command, reversed_samples, Stamp, StatusBoard,
                                    SuctionReply)
from tvf_executor.kinematics import PandaKinematics, UnreachableError
from tvf_executor.trajectory import check_limits, JointTrajectorySamples, plan_joint_motion
from tvf_perception.workspace import load_workspace

WORKSPACE = load_workspace()
CONFIG = ExecutorConfig()


def yaw_quat(yaw):
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


GOOD_POSITIONS = [[0.5, 0.0, 0.04], [0.5, 0.1, 0.04]]
GOOD_QUATS = [yaw_quat(0.0), yaw_quat(0.4)]


@pytest.fixture(scope='module')
def kinematics():
    with PandaKinematics() as panda:
        yield panda


@pytest.fixture(scope='module')
def plan(kinematics):
    command = command_from_poses(GOOD_POSITIONS, GOOD_QUATS, WORKSPACE.frame_id, WORKSPACE,
                                 CONFIG.max_tilt_rad)
    return plan_command(command, kinematics.description.home_joint_positions, kinematics,
                        WORKSPACE, CONFIG)


# --- commands -----------------------------------------------------------------------------
@pytest.mark.parametrize('frame', ['', 'fr3_link0'])
def test_command_from_poses_reads_positions_heights_and_yaws(frame):
    quats = [yaw_quat(0.3), [0.0, 0.0, -math.sin(1.4), -math.cos(1.4)]]  # -q: same rotation
    command = command_from_poses(GOOD_POSITIONS, quats, frame, WORKSPACE, 0.01)
    assert (command.action.pick.x, command.action.pick.y) == (0.5, 0.0)
    assert (command.pick_height_m, command.place_height_m) == (0.04, 0.04)
    assert command.action.pick.yaw == pytest.approx(0.3)
    assert math.remainder(command.action.place.yaw - 2.8, 2 * math.pi) == pytest.approx(0.0)


@pytest.mark.parametrize('positions, quats, frame, reason', [
    (GOOD_POSITIONS, GOOD_QUATS, 'world', "frame 'world'"),
    # The old pybullet name and the other arm's base frame are not the FR3's fr3_link0.
    (GOOD_POSITIONS, GOOD_QUATS, 'panda_link0', "frame 'panda_link0'.*'fr3_link0'"),
    (GOOD_POSITIONS, GOOD_QUATS, 'fer_link0', "frame 'fer_link0'.*'fr3_link0'"),
    (GOOD_POSITIONS[:1], GOOD_QUATS[:1], '', r'exactly 2 poses \[pick, place\], got 1'),
    ([GOOD_POSITIONS[0]] * 3, [GOOD_QUATS[0]] * 3, '', 'exactly 2 poses .*, got 3'),
    ([[0.5, math.nan, 0.04], GOOD_POSITIONS[1]], GOOD_QUATS, '', 'pick pose has non-finite'),
    (GOOD_POSITIONS, [GOOD_QUATS[0], [0.0, 0.0, math.inf, 1.0]], '', 'place pose has non'),
    (GOOD_POSITIONS, [[0.0, 0.0, 0.0, 0.0], GOOD_QUATS[1]], '', 'not a rotation'),
    # 0.02 rad of roll: more than the 0.01 rad allowed.
    (GOOD_POSITIONS, [[math.sin(0.01), 0.0, 0.0, math.cos(0.01)], GOOD_QUATS[1]], '',
     'pick orientation is tilted by 0.0200 rad'),
])
def test_malformed_commands_are_rejected(positions, quats, frame, reason):
    with pytest.raises(CommandRejected, match=reason):
        command_from_poses(positions, quats, frame, WORKSPACE, 0.01)


def test_a_small_tilt_within_tolerance_is_accepted():
    quat = [math.sin(0.002), 0.0, math.sin(0.2), math.cos(0.2)]
    command = command_from_poses(GOOD_POSITIONS, [quat, GOOD_QUATS[1]], '', WORKSPACE, 0.01)
    assert command.action.pick.yaw == pytest.approx(0.4, abs=1e-3)


def test_plan_command_checks_every_phase(plan, kinematics):
    assert plan.phase_names == ('approach', 'descend_to_pick', 'lift', 'transfer',
                                'descend_to_place', 'retreat', 'home')
    for phase in plan.phases:
        assert check_limits(phase.samples, kinematics.description.joint_limits,
                            require_rest_at_ends=True) == []
    no_home = plan_command(
        command_from_poses(GOOD_POSITIONS, GOOD_QUATS, '', WORKSPACE, 0.01),
        kinematics.description.home_joint_positions, kinematics, WORKSPACE,
        ExecutorConfig(return_home=False))
    assert no_home.phase_names[-1] == 'retreat'


@pytest.mark.parametrize('positions, reason', [
    ([[0.80, 0.0, 0.04], GOOD_POSITIONS[1]], 'pick position .* outside the workspace'),
    ([GOOD_POSITIONS[0], [0.5, 0.3, 0.04]], 'place position .* outside the workspace'),
    ([[0.5, 0.0, -0.05], GOOD_POSITIONS[1]], 'pick height'),
    ([[0.25, 0.0, 0.04], GOOD_POSITIONS[1]], 'unreachable'),
])
def test_plan_command_rejects_what_cannot_be_done(kinematics, positions, reason):
    command = command_from_poses(positions, GOOD_QUATS, '', WORKSPACE, 0.01)
    with pytest.raises(CommandRejected, match=reason):
        plan_command(command, kinematics.description.home_joint_positions, kinematics,
                     WORKSPACE, CONFIG)


def test_plan_command_rejects_when_ik_fails(kinematics, monkeypatch):
    def unreachable(*args, **kwargs):
        raise UnreachableError('no solution (test)')

    monkeypatch.setattr(kinematics, 'ik', unreachable)
    command = command_from_poses(GOOD_POSITIONS, GOOD_QUATS, '', WORKSPACE, 0.01)
    with pytest.raises(CommandRejected, match='no solution'):
        plan_command(command, kinematics.description.home_joint_positions, kinematics,
                     WORKSPACE, CONFIG)


# --- helpers ------------------------------------------------------------------------------
def test_reversed_and_hold_samples_stay_within_limits(plan, kinematics):
    limits = kinematics.description.joint_limits
    descent = plan.phase('descend_to_pick').samples
    back = reversed_samples(descent)
    assert back.duration == pytest.approx(descent.duration)
    np.testing.assert_array_equal(back.positions[0], descent.positions[-1])
    np.testing.assert_array_equal(back.positions[-1], descent.positions[0])
    assert check_limits(back, limits, require_rest_at_ends=True) == []
    # Mid-way the velocity is the descent's, mirrored in time and sign.
    np.testing.assert_allclose(back.velocities[5], -descent.velocities[-6])
    hold = hold_samples(descent.positions[-1], 0.2)
    assert hold.num_samples == 1 and hold.times[0] == 0.2
    assert check_limits(hold, limits, require_rest_at_ends=True) == []


def test_hand_pose_is_the_tip_moved_back_along_the_tool_axis(kinematics):
    q = kinematics.description.home_joint_positions
    tip = kinematics.fk(q)
    hand = hand_pose_from_tip(tip, 0.105)
    np.testing.assert_allclose(hand[:3, :3], tip[:3, :3])
    np.testing.assert_allclose(tip[:3, 3] - hand[:3, 3], 0.105 * tip[:3, 2], atol=1e-12)
    # Pointing down: the hand is 0.105 m above the tip.
    assert hand[2, 3] - tip[2, 3] == pytest.approx(0.105, abs=1e-3)


def test_joint_positions_by_name():
    names = ['finger', 'b', 'a']
    np.testing.assert_array_equal(joint_positions_by_name(names, [9.0, 2.0, 1.0], ['a', 'b']),
                                  [1.0, 2.0])
    with pytest.raises(ValueError, match=r"lacks joints \['c'\]"):
        joint_positions_by_name(names, [9.0, 2.0, 1.0], ['a', 'c'])
    with pytest.raises(ValueError, match='3 names but 2 positions'):
        joint_positions_by_name(names, [9.0, 2.0], ['a'])
    with pytest.raises(ValueError, match='non-finite'):
        joint_positions_by_name(names, [9.0, math.nan, 1.0], ['a', 'b'])


@pytest.mark.parametrize('field, value', [
    ('goal_tolerance_rad', 0.0), ('motion_timeout_s', -1.0), ('joint_state_timeout_s', math.nan),
    ('safety_factor', 1.5), ('safety_factor', 0.0), ('return_home', 'yes'),
    ('suction_timeout_s', 'fast'), ('transfer_height_m', -0.01), ('transfer_height_m', math.inf)])
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        ExecutorConfig(**{field: value})


def test_stamp_formats_and_orders():
    assert str(Stamp(12, 5)) == '12.000000005'
    assert Stamp.from_nanoseconds(3_000_000_007) == Stamp(3, 7)
    assert Stamp(1, 999) < Stamp(2, 0)
    with pytest.raises(ValueError, match='nanosec'):
        Stamp(1, 1_000_000_000)


# --- status -------------------------------------------------------------------------------
def test_status_board_reports_each_change_in_order():
    published = []
    board = StatusBoard(published.append)
    board.republish()
    board.begin(Stamp(7, 1), 'approach')
    board.executing('descend_to_pick')
    with pytest.raises(RuntimeError, match='already executing'):
        board.begin(Stamp(8, 0), 'approach')
    assert board.reject(Stamp(8, 0), 'busy', Stamp(9, 0)) is True
    board.finish(False, 'no grasp: test', Stamp(10, 0))
    assert board.reject(Stamp(11, 0), 'frame', Stamp(12, 0)) is False
    board.begin(Stamp(13, 0), 'approach')
    board.finish(True, '', Stamp(14, 0))
    assert [(s.message, str(s.command_stamp)) for s in published] == [
        ('idle', '0.000000000'),
        ('executing approach', '7.000000001'),
        ('executing descend_to_pick', '7.000000001'),
        ('rejected: busy', '8.000000000'),
        ('executing descend_to_pick', '7.000000001'),  # the running command stays current
        ('failed: no grasp: test', '7.000000001'),
        ('rejected: frame', '11.000000000'),
        ('executing approach', '13.000000000'),
        ('succeeded', '13.000000000')]
    assert [s.level for s in published] == [0, 0, 0, 1, 0, 2, 1, 0, 0]
    values = dict(published[5].key_values())
    assert values == {'state': 'failed', 'phase': 'descend_to_pick',
                      'command_stamp': '7.000000001', 'completion_time': '10.000000000',
                      'reason': 'no grasp: test'}
    assert dict(published[0].key_values())['completion_time'] == ''
    assert board.status.state == 'succeeded' and not board.status.busy
    with pytest.raises(ValueError, match='unknown executor state'):
        ExecutorStatus(state='dancing')


# --- runs on a simulated robot ------------------------------------------------------------
class SimulatedLink:
    """execution.RobotLink with a virtual clock: the arm follows each trajectory exactly
    (linear between samples) as time advances in wait_s."""

    def __init__(self, q0, grasp=True, sensor=True, suction_answers=True, refuse=False):
        self.t = 0.0
        self.q = np.array(q0, dtype=np.float64)
        self.grasp, self.sensor, self.refuse = grasp, sensor, refuse
        self.suction_answers = suction_answers
        self.silent_after = math.inf  # joint states stop (and the arm freezes) from this time
        self.stuck = False            # the arm ignores trajectories
        self.events = []
        self._active = None

    def now_s(self):
        return self.t

    def wait_s(self, seconds):
        self.t += seconds
        if self._active is not None and self.t < self.silent_after:
            samples, start = self._active
            local = self.t - start
            self.q = np.array([np.interp(local, samples.times, samples.positions[:, j])
                               for j in range(samples.num_joints)])
            if local >= samples.times[-1]:
                self._active = None
        return False

    def send_trajectory(self, samples):
        self.events.append(('trajectory', samples))
        if not self.stuck:
            self._active = (samples, self.t)

    def latest_joint_reading(self):
        return JointReading(self.q.copy(), min(self.t, self.silent_after))

    def call_suction(self, on, timeout_s):
        self.events.append(('suction', on))
        if not self.suction_answers:
            self.t += timeout_s
            return None
        return SuctionReply(not self.refuse, 'refused' if self.refuse else 'ok')

    def wait_for_grasp(self, since_s, timeout_s):
        if not self.sensor:
            return None
        if not self.grasp:
            self.t += timeout_s
        return self.grasp

    def kinds(self):
        return [kind if kind == 'trajectory' else ('on' if on else 'off')
                for kind, on in self.events]


def run(plan, kinematics, link, **config):
    phases = []
    runner = PickPlaceRun(plan, link, kinematics.description.joint_limits,
                          kinematics.description, ExecutorConfig(**config), phases.append)
    return runner.execute(), phases, runner


def test_run_executes_every_phase_and_switches_the_suction(plan, kinematics):
    link = SimulatedLink(kinematics.description.home_joint_positions)
    outcome, phases, runner = run(plan, kinematics, link)
    assert outcome.succeeded and outcome.phase == 'home' and outcome.reason == ''
    assert tuple(phases) == plan.phase_names
    assert link.kinds() == ['trajectory'] * 2 + ['on'] + ['trajectory'] * 3 + ['off'] + \
        ['trajectory'] * 2
    assert [s for kind, s in link.events if kind == 'trajectory'] == \
        [p.samples for p in plan.phases] == runner.sent
    # A phase is done once every joint is within the goal tolerance of its final point.
    np.testing.assert_allclose(link.q, kinematics.description.home_joint_positions,
                               atol=CONFIG.goal_tolerance_rad)
    # Each phase waits for its final point, so the run lasts at least the motion's duration.
    assert link.t >= plan.duration


class LaggingLink(SimulatedLink):
    """The controller starts each trajectory `lag_s` after it is sent (delivery and start-up
    latency); the positions at each suction call are recorded."""

    def __init__(self, q0, lag_s):
        super().__init__(q0)
        self.lag_s = lag_s
        self.q_at_suction = []

    def send_trajectory(self, samples):
        super().send_trajectory(samples)
        self._active = (samples, self.t + self.lag_s)

    def call_suction(self, on, timeout_s):
        self.q_at_suction.append(self.q.copy())
        return super().call_suction(on, timeout_s)


def test_the_suction_switches_only_once_the_arm_has_come_to_rest(plan, kinematics):
    bottoms = [p.samples.final_positions for p in plan.phases if p.suction_after is not None]
    link = LaggingLink(kinematics.description.home_joint_positions, lag_s=0.3)
    outcome, _, _ = run(plan, kinematics, link)
    assert outcome.succeeded and len(link.q_at_suction) == 2
    for q, bottom in zip(link.q_at_suction, bottoms):
        np.testing.assert_allclose(q, bottom, atol=1e-9)
    # Without the rest check the suction switches while the arm is still coming down.
    link = LaggingLink(kinematics.description.home_joint_positions, lag_s=0.3)
    outcome, _, _ = run(plan, kinematics, link, settle_speed_rad_s=1e6)
    assert outcome.succeeded
    assert max(float(np.max(np.abs(q - bottom)))
               for q, bottom in zip(link.q_at_suction, bottoms)) > 1e-4


@pytest.mark.parametrize('options, detail', [
    ({'grasp': False}, 'the grasp sensor reported no grip'),
    ({'refuse': True}, 'the suction service refused: refused'),
])
def test_missed_grasp_searches_down_then_releases_and_backs_up_without_lifting(
        plan, kinematics, options, detail):
    link = SimulatedLink(kinematics.description.home_joint_positions, **options)
    outcome, phases, _ = run(plan, kinematics, link)
    assert not outcome.succeeded
    assert outcome.reason.startswith(f'no grasp: {detail}'), outcome.reason
    assert '(nor down to 6 mm below the pick height)' in outcome.reason
    # Three 2 mm steps down, the suction switched on at each, then back up the same way.
    assert len(plan.pick_search) == 3
    assert phases == ['approach', 'descend_to_pick'] + ['search_pick'] * 3 + \
        ['retreat_from_pick', 'home']
    assert link.kinds() == ['trajectory', 'trajectory', 'on'] + ['trajectory', 'on'] * 3 + \
        ['off', 'trajectory', 'trajectory']
    touch = kinematics.fk(plan.phase('descend_to_pick').samples.final_positions)
    lowest = kinematics.fk(plan.pick_search[-1].final_positions)
    assert touch[2, 3] - lowest[2, 3] == pytest.approx(0.006, abs=1e-4)
    np.testing.assert_allclose(lowest[:2, 3], touch[:2, 3], atol=1e-4)
    retreat = link.events[10][1]
    way_down = JointTrajectorySamples.concatenate(
        [plan.phase('descend_to_pick').samples, *plan.pick_search])
    np.testing.assert_array_equal(retreat.positions, way_down.positions[::-1])
    np.testing.assert_allclose(link.q, kinematics.description.home_joint_positions,
                               atol=CONFIG.goal_tolerance_rad)


def test_without_a_pick_search_a_missed_grasp_backs_up_at_once(kinematics):
    config = ExecutorConfig(pick_search_depth_m=0.0)
    command = command_from_poses(GOOD_POSITIONS, GOOD_QUATS, WORKSPACE.frame_id, WORKSPACE,
                                 config.max_tilt_rad)
    plan = plan_command(command, kinematics.description.home_joint_positions, kinematics,
                        WORKSPACE, config)
    assert plan.pick_search == ()
    link = SimulatedLink(kinematics.description.home_joint_positions, grasp=False)
    outcome, phases, _ = run(plan, kinematics, link, pick_search_depth_m=0.0)
    assert outcome.reason == 'no grasp: the grasp sensor reported no grip within 0.50 s of ' \
        'switching the suction on'
    assert phases == ['approach', 'descend_to_pick', 'retreat_from_pick', 'home']
    assert link.kinds() == ['trajectory', 'trajectory', 'on', 'off', 'trajectory',
                            'trajectory']


class LowBlockLink(SimulatedLink):
    """The block's top stands `below_m` under the commanded pick height: the suction takes
    hold only with the tip within `reach_m` of it."""

    def __init__(self, q0, kinematics, top_m, reach_m=0.002):
        super().__init__(q0)
        self.kinematics, self.top_m, self.reach_m = kinematics, top_m, reach_m

    def call_suction(self, on, timeout_s):
        self.events.append(('suction', on))
        tip_z = float(self.kinematics.fk(self.q)[2, 3])
        holds = abs(tip_z - self.top_m) <= self.reach_m
        return SuctionReply(holds or not on, 'ok' if holds else 'touches no block')


def test_the_pick_search_grips_a_block_whose_top_the_map_read_high(plan, kinematics):
    # The map read the top 5 mm high: the second 2 mm step (4 mm down) is within reach.
    link = LowBlockLink(kinematics.description.home_joint_positions, kinematics,
                        top_m=GOOD_POSITIONS[0][2] - 0.005)
    outcome, phases, _ = run(plan, kinematics, link)
    assert outcome.succeeded, outcome.reason
    assert outcome.gripped_below_m == pytest.approx(0.004)
    assert phases[:6] == ['approach', 'descend_to_pick', 'search_pick', 'search_pick',
                          'back_from_search', 'lift']
    assert link.kinds()[:8] == ['trajectory', 'trajectory', 'on', 'trajectory', 'on',
                                'trajectory', 'on', 'trajectory']
    # Back up at the bottom of the descent before the plan's lift starts from there.
    back = link.events[7][1]
    np.testing.assert_allclose(back.final_positions,
                               plan.phase('descend_to_pick').samples.final_positions,
                               atol=1e-9)


def test_missed_grasp_without_going_home(plan, kinematics):
    link = SimulatedLink(kinematics.description.home_joint_positions, grasp=False)
    outcome, phases, _ = run(plan, kinematics, link, return_home=False)
    assert phases[-1] == 'retreat_from_pick' and not outcome.succeeded
    np.testing.assert_allclose(link.q, plan.phase('approach').samples.final_positions,
                               atol=CONFIG.goal_tolerance_rad)


def test_without_a_grasp_sensor_the_service_answer_decides(plan, kinematics):
    link = SimulatedLink(kinematics.description.home_joint_positions, sensor=False)
    outcome = run(plan, kinematics, link)[0]
    assert outcome.succeeded and outcome.gripped_below_m == 0.0


def test_silent_robot_aborts_without_a_hold(plan, kinematics):
    link = SimulatedLink(kinematics.description.home_joint_positions)
    link.silent_after = plan.phase('approach').samples.duration + 0.3  # during the descent
    outcome, phases, _ = run(plan, kinematics, link, joint_state_timeout_s=0.25)
    assert not outcome.succeeded and outcome.phase == 'descend_to_pick'
    assert outcome.reason.startswith('robot stopped answering: no joint_states for 0.2')
    assert link.kinds() == ['trajectory', 'trajectory']  # no hold, suction never switched on


def test_silence_while_holding_leaves_the_suction_on(plan, kinematics):
    link = SimulatedLink(kinematics.description.home_joint_positions)
    start_of_lift = sum(p.samples.duration for p in plan.phases[:2])
    link.silent_after = start_of_lift + 0.2
    outcome, _, _ = run(plan, kinematics, link)
    assert outcome.phase == 'lift' and 'no joint_states' in outcome.reason
    # No hold towards a silent robot, and the held block is not dropped from the lift.
    assert link.kinds() == ['trajectory', 'trajectory', 'on', 'trajectory']
    assert outcome.suction_left_on and not outcome.stopped
    assert 'suction left on' in outcome.reason


def test_final_point_not_reached_aborts_with_a_hold(plan, kinematics):
    link = SimulatedLink(kinematics.description.home_joint_positions)
    link.stuck = True
    outcome, _, runner = run(plan, kinematics, link, motion_timeout_s=0.5, hold_time_s=0.3)
    assert not outcome.succeeded and outcome.phase == 'approach'
    assert 'approach: final point not reached within' in outcome.reason
    assert link.kinds() == ['trajectory', 'trajectory']
    hold = link.events[-1][1]
    assert hold.num_samples == 1 and hold.times[0] == 0.3
    np.testing.assert_array_equal(hold.positions[0], kinematics.description.home_joint_positions)
    assert runner.sent[-1] is hold


def test_an_unanswered_switch_on_then_a_confirmed_off_is_a_missed_grasp(plan, kinematics):
    # The request to switch on got no answer, switching off did: the block is where it
    # was, so the run retreats and goes home as after a missed grasp (the planner replans).
    link = SimulatedLink(kinematics.description.home_joint_positions)
    answers = iter([None])
    real = link.call_suction

    def switch_on_unanswered(on, timeout_s):
        if on and next(answers, 'answer') is None:
            link.events.append(('suction', on))
            link.t += timeout_s
            return None
        return real(on, timeout_s)
    link.call_suction = switch_on_unanswered
    outcome, phases, _ = run(plan, kinematics, link, suction_timeout_s=0.3)
    assert not outcome.succeeded
    assert outcome.reason.startswith('no grasp: the suction service did not answer within '
                                     '0.30 s (switching it on after descend_to_pick; '
                                     'switched off again)'), outcome.reason
    assert phases[-2:] == ['retreat_from_pick', 'home']
    assert link.kinds() == ['trajectory', 'trajectory', 'on', 'off', 'trajectory',
                            'trajectory']


def test_unanswered_suction_aborts_with_a_hold_and_leaves_the_suction(plan, kinematics):
    link = SimulatedLink(kinematics.description.home_joint_positions, suction_answers=False)
    outcome, _, _ = run(plan, kinematics, link, suction_timeout_s=0.3)
    assert outcome.phase == 'descend_to_pick'
    assert outcome.reason.startswith('suction service did not answer within 0.30 s '
                                     '(switching it on after descend_to_pick)')
    # It may have gripped, and switching off got no answer either: the suction is left as
    # it is for the operator to decide (the one off request was the recovery's).
    assert outcome.suction_left_on and 'suction left on' in outcome.reason
    assert link.kinds() == ['trajectory', 'trajectory', 'on', 'off', 'trajectory']
    assert link.events[4][1].num_samples == 1  # the hold: joint states are still live


class StoppingLink(SimulatedLink):
    """Calls `runner.stop` (as the node's stop service does from another thread) once the
    virtual clock passes `stop_at`, from inside a wait."""

    def __init__(self, q0, stop_at, **options):
        super().__init__(q0, **options)
        self.stop_at, self.runner, self.stop_reply, self.stop_index = stop_at, None, None, None

    def wait_s(self, seconds):
        result = super().wait_s(seconds)
        if self.stop_reply is None and self.t >= self.stop_at:
            self.stop_reply = self.runner.stop('operator stop')
            self.stop_index = len(self.events)
        return result


def run_with_stop(plan, kinematics, link, **config):
    phases = []
    runner = PickPlaceRun(plan, link, kinematics.description.joint_limits,
                          kinematics.description, ExecutorConfig(**config), phases.append)
    link.runner = runner
    return runner.execute(), phases, runner


def test_stop_mid_transfer_holds_keeps_the_block_and_sends_nothing_more(plan, kinematics):
    home = kinematics.description.home_joint_positions
    mid_transfer = sum(p.samples.duration for p in plan.phases[:3]) + \
        0.5 * plan.phase('transfer').samples.duration
    link = StoppingLink(home, mid_transfer)
    outcome, phases, runner = run_with_stop(plan, kinematics, link)
    assert not outcome.succeeded and outcome.stopped and outcome.phase == 'transfer'
    assert outcome.reason.startswith('operator stop (during transfer)')
    assert link.stop_reply == 'holding at the measured joint positions'
    # The hold is the last thing sent, sent by stop() itself; the suction stays on.
    assert link.kinds() == ['trajectory', 'trajectory', 'on', 'trajectory', 'trajectory',
                            'trajectory']
    assert link.stop_index == len(link.events)
    hold = link.events[-1][1]
    assert hold.num_samples == 1 and runner.sent[-1] is hold
    assert outcome.suction_left_on and 'suction left on' in outcome.reason
    assert phases == ['approach', 'descend_to_pick', 'lift', 'transfer']
    # A second stop changes nothing.
    assert runner.stop('again').startswith('already stopped') and len(link.events) == 6


def test_stop_with_stale_joint_states_sends_no_hold(plan, kinematics):
    home = kinematics.description.home_joint_positions
    # Joint states end at 0.1 s; the stop at about 0.255 s comes just before the watchdog
    # would see them 0.152 s old at the next poll.
    link = StoppingLink(home, 0.253)
    link.silent_after = 0.1
    outcome, _, _ = run_with_stop(plan, kinematics, link, joint_state_timeout_s=0.152)
    assert outcome.stopped and link.stop_reply.endswith('old: no hold sent')
    assert link.kinds() == ['trajectory']


def test_a_trajectory_breaking_the_limits_is_never_sent(plan, kinematics):
    limits = kinematics.description.joint_limits
    fast = plan_joint_motion(kinematics.description.home_joint_positions,
                             plan.phase('approach').samples.final_positions, limits,
                             safety_factor=1.0)
    # Claim the same path in half the time: twice the velocity of a time-optimal motion.
    too_fast = type(fast)(fast.times / 2, fast.positions, 2 * fast.velocities,
                          4 * fast.accelerations)
    phases = (replace(plan.phases[0], samples=too_fast),) + plan.phases[1:]
    link = SimulatedLink(kinematics.description.home_joint_positions)
    outcome, _, _ = run(replace(plan, phases=phases), kinematics, link)
    assert outcome.reason.startswith('refused to send approach: ')
    assert link.kinds() == ['trajectory']  # only the hold at the (unmoved) start
    assert link.events[0][1].num_samples == 1
