"""The teleop core: clicks to commands, steps recorded on success only with the right
frames, yaw, random flag, undo, every rejection changing nothing, finish and abort, the
temporary files of a killed writer, and a session killed mid-episode writing nothing."""

import math
import os
from pathlib import Path
import re
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.tvf_planner.conftest import block_box, render
from tvf_executor.status import ExecutorReport
from tvf_perception.workspace import load_workspace, Pose2D
from tvf_planner.learning.dataset import (episode_path, EpisodeStep, list_episodes, read_episode,
                                          write_episode)
from tvf_planner.runtime.planning_loop import tip_heights
from tvf_planner.teleop.session import (image_click_pixel, next_free_seed, PickStored,
                                        remove_stale_temp_files, TeleopCommand, TeleopConfig,
                                        TeleopRejected, TeleopSession)

NS = 1_000_000_000
FRAME = load_workspace().frame_id  # the default arm's (FR3's) base frame
BLOCK_A = (0.40, 0.10, 0.02, 0.0)  # x, y, centre z, yaw
BLOCK_B = (0.60, -0.10, 0.02, 0.0)
PICK_A, PLACE_A = (0.40, 0.10), (0.55, 0.05)


def scene(workspace, blocks, marker: int) -> 'object':
    """The blocks' map; colour pixel (0, 0) holds `marker` so frames can be told apart."""
    observation = render(workspace, [block_box(b) for b in blocks])
    observation.color[0, 0] = marker
    return observation


def marker(observation) -> int:
    return int(observation.color[0, 0, 0])


class Clock:
    def __init__(self):
        self.ns = 100 * NS

    def tick(self, seconds: float = 0.1) -> int:
        self.ns += int(seconds * NS)
        return self.ns


@pytest.fixture
def clock():
    return Clock()


def ready_session(workspace, clock, **config) -> TeleopSession:
    session = TeleopSession(workspace, TeleopConfig('tower', **config), seed=0)
    session.report(ExecutorReport('idle', 0))
    session.observe(scene(workspace, [BLOCK_A, BLOCK_B], 1), clock.tick())
    return session


def execute(session, clock, command, state='succeeded', after_marker=None, workspace=None):
    """Send `command`, let the executor run it and end in `state`; then a newer map."""
    stamp = clock.tick()
    session.command_sent(command, stamp, stamp)
    session.report(ExecutorReport('executing', stamp, message='executing approach'))
    completion = clock.tick(5.0)
    outcome = session.report(ExecutorReport(state, stamp, completion, state))
    if after_marker is not None:
        session.observe(scene(workspace, [BLOCK_B], after_marker), clock.tick(0.3))
    return outcome


def snapshot(session):
    return (session.pending_pick, session.steps, session.num_frames, session.executing,
            session.is_random, session.place_yaw, session.status_text)


def test_pick_then_place_makes_a_command_in_the_oracle_convention(workspace, clock):
    session = ready_session(workspace, clock)
    assert 'waiting for the pick click' in session.status_text
    pick = session.click_world(*PICK_A, FRAME)
    assert isinstance(pick, PickStored)
    assert pick.pick == Pose2D(*PICK_A, 0.0)
    assert pick.pixel == workspace.world_to_pixel(*PICK_A)
    assert 'waiting for the place click (place yaw 0.0 deg)' in session.status_text
    session.set_place_yaw(math.radians(30.0))
    command = session.click_world(*PLACE_A, FRAME)
    assert isinstance(command, TeleopCommand)
    assert command.step == 1 and not command.is_random
    assert command.action.pick == Pose2D(*PICK_A, 0.0)
    place = command.action.place
    assert (place.x, place.y) == PLACE_A and place.yaw == pytest.approx(math.radians(30.0))
    expected = tip_heights(session.observation.height_m, command.action, workspace)
    assert command.heights == expected
    assert command.heights.pick_m == pytest.approx(0.04)
    # The place click changes nothing until the command goes out.
    assert session.pending_pick == pick and not session.executing
    outcome = execute(session, clock, command, after_marker=2, workspace=workspace)
    assert outcome.recorded and outcome.step == 1
    assert session.steps == (EpisodeStep.from_action(command.action, workspace),)
    assert 'step 2: waiting for the pick click (1 steps recorded)' in session.status_text


def test_the_yaw_can_change_until_the_place_click_and_is_wrapped(workspace, clock):
    session = ready_session(workspace, clock)
    session.set_place_yaw(math.radians(10.0))
    session.click_world(*PICK_A, FRAME)
    session.set_place_yaw(math.radians(270.0))
    assert session.place_yaw == pytest.approx(-math.pi / 2)
    command = session.click_world(*PLACE_A, FRAME)
    assert command.action.place.yaw == pytest.approx(-math.pi / 2)
    assert command.action.pick.yaw == 0.0
    with pytest.raises(TeleopRejected, match='finite'):
        session.set_place_yaw(float('nan'))
    assert session.place_yaw == pytest.approx(-math.pi / 2)


def test_pixel_clicks_map_through_the_workspace(workspace, clock):
    session = ready_session(workspace, clock)
    image_stamp = session.observation_stamp_ns
    pick = session.click_pixel(20, 30, image_stamp, clock.tick())
    assert pick.pick == Pose2D(*workspace.pixel_to_world(20, 30), 0.0)
    command = session.click_pixel(50, 60, image_stamp, clock.tick())
    execute(session, clock, command, after_marker=2, workspace=workspace)
    assert session.steps[0].pick_pixel == (20, 30)
    assert session.steps[0].place_pixel == (50, 60)
    assert image_click_pixel(30.0, 20.0, workspace) == (20, 30)  # x column, y row
    assert image_click_pixel(80.0, 80.0, workspace) == (79, 79)  # rqt rounds up the edge
    for x, y in ((81.0, 5.0), (5.0, -1.0), (float('nan'), 3.0)):
        with pytest.raises(TeleopRejected):
            image_click_pixel(x, y, workspace)


def test_only_succeeded_commands_are_steps_and_frames_follow_the_completions(workspace, clock):
    session = ready_session(workspace, clock)
    session.observe(scene(workspace, [BLOCK_A, BLOCK_B], 5), clock.tick())  # latest: frame 0
    session.click_world(*PICK_A, FRAME)
    command = session.click_world(*PLACE_A, FRAME)
    stamp = clock.tick()
    session.command_sent(command, stamp, stamp)
    assert session.status_text == 'episode 0, step 1: executing'
    # A map taken during the motion, a status of another command: neither counts.
    session.observe(scene(workspace, [BLOCK_A, BLOCK_B], 6), clock.tick())
    assert session.report(ExecutorReport('rejected', stamp + 1, clock.tick(), 'busy')) is None
    completion = clock.tick(5.0)
    # The first map after the completion arrives before the executor's report of it.
    session.observe(scene(workspace, [BLOCK_B], 7), completion + 1)
    session.observe(scene(workspace, [BLOCK_B], 8), completion + 2)
    outcome = session.report(ExecutorReport('succeeded', stamp, completion, 'succeeded'))
    assert outcome.recorded
    assert [marker(session.finish().observation(i)) for i in range(2)] == [5, 7]
    # Step 2 fails: nothing recorded; the latest map when the next command goes out (the
    # scene as the operator left it) replaces frame 1.
    session.click_world(*PLACE_A, FRAME)
    command = session.click_world(0.30, -0.20, FRAME)
    outcome = execute(session, clock, command, state='failed', after_marker=9,
                      workspace=workspace)
    assert not outcome.recorded and 'failed' in outcome.message
    assert len(session.steps) == 1
    # Finished now, the goal is the scene after the failure.
    assert [marker(session.finish().observation(i)) for i in range(2)] == [5, 9]
    session.observe(scene(workspace, [BLOCK_B], 12), clock.tick())
    session.click_world(*PLACE_A, FRAME)
    command = session.click_world(0.30, -0.20, FRAME)
    execute(session, clock, command, after_marker=10, workspace=workspace)
    session.observe(scene(workspace, [BLOCK_B], 11), clock.tick())  # later maps: not frames
    episode = session.finish()
    assert [marker(episode.observation(i)) for i in range(3)] == [5, 12, 10]
    assert episode.num_steps == 2 and episode.info == {'commands_not_recorded': 1}


def test_a_step_is_recorded_only_for_the_stamp_sent(workspace, clock):
    session = ready_session(workspace, clock)
    session.click_world(*PICK_A, FRAME)
    command = session.click_world(*PLACE_A, FRAME)
    session.command_sent(command, clock.tick(), clock.ns)
    session.report(ExecutorReport('succeeded', 12345, clock.tick(), 'succeeded'))
    assert session.steps == () and session.executing


def test_undo_forgets_the_pick_but_never_an_executed_step(workspace, clock):
    session = ready_session(workspace, clock)
    with pytest.raises(TeleopRejected, match='no pick is pending'):
        session.undo()
    session.click_world(*PICK_A, FRAME)
    assert 'undone' in session.undo()
    assert session.pending_pick is None
    assert 'waiting for the pick click' in session.status_text
    pick = session.click_world(*PICK_A, FRAME)
    command = session.click_world(*PLACE_A, FRAME)
    session.command_sent(command, clock.tick(), clock.ns)
    with pytest.raises(TeleopRejected, match='sent to the executor and cannot be undone'):
        session.undo()
    session.report(ExecutorReport('succeeded', command_stamp_ns=clock.ns,
                                  completion_ns=clock.tick(), message='succeeded'))
    with pytest.raises(TeleopRejected, match='executed and recorded and cannot be undone'):
        session.undo()
    assert len(session.steps) == 1 and session.steps[0].action.pick == pick.pick


def test_the_random_flag_marks_the_next_step_only(workspace, clock):
    session = ready_session(workspace, clock)
    session.mark_random(True)
    assert 'marked random' in session.status_text
    session.click_world(*PICK_A, FRAME)
    command = session.click_world(*PLACE_A, FRAME)
    assert command.is_random
    execute(session, clock, command, after_marker=2, workspace=workspace)
    assert not session.is_random
    session.mark_random(True)
    session.mark_random(False)
    session.click_world(*PLACE_A, FRAME)
    command = session.click_world(*PICK_A, FRAME)
    execute(session, clock, command, after_marker=3, workspace=workspace)
    assert [s.is_random for s in session.steps] == [True, False]


def _rejections(workspace, clock):
    """(name, prepare(session) -> click callable, expected message part)."""
    def busy_own(session):
        session.click_world(*PICK_A, FRAME)
        command = session.click_world(*PLACE_A, FRAME)
        session.command_sent(command, clock.tick(), clock.ns)
        return lambda: session.click_world(*PLACE_A, FRAME)

    def busy_other(session):
        session.report(ExecutorReport('executing', 777, message='executing lift'))
        return lambda: session.click_world(*PICK_A, FRAME)

    def stale(session):
        session.report(ExecutorReport('succeeded', 778, clock.tick(), 'succeeded'))
        return lambda: session.click_world(*PICK_A, FRAME)

    def stale_pixel(session):
        # The map after the last command came 0.3 s after its end: 1 s before is before it.
        image_stamp = session.observation_stamp_ns - NS
        session.observe(scene(workspace, [BLOCK_A], 3), clock.tick())
        return lambda: session.click_pixel(10, 10, image_stamp, clock.ns)

    def old_pixel(session):
        return lambda: session.click_pixel(10, 10, session.observation_stamp_ns,
                                           clock.tick(6.0))

    def no_executor(session):
        session.executor = None
        return lambda: session.click_world(*PICK_A, FRAME)

    return [
        ('outside', lambda s: (lambda: s.click_world(0.80, 0.0, FRAME)), 'outside the workspace'),
        ('outside pixel', lambda s: (lambda: s.click_pixel(80, 3, s.observation_stamp_ns,
                                                           clock.ns)), 'outside'),
        ('wrong frame', lambda s: (lambda: s.click_world(*PICK_A, 'camera_link')),
         "frame 'camera_link'"),
        ('empty frame', lambda s: (lambda: s.click_world(*PICK_A, '')), "frame ''"),
        ('busy, ours', busy_own, 'busy with step 2'),
        ('busy, another command', busy_other, 'busy (executing lift)'),
        ('stale', stale, 'stale: no heightmap taken after the last command'),
        ('stale pixel', stale_pixel, 'stale image: the colour map was taken before'),
        ('old pixel', old_pixel, 'stale image: the colour map is 6.'),
        ('no executor', no_executor, 'no executor status'),
    ]


@pytest.mark.parametrize('with_pick', [False, True], ids=['first click', 'second click'])
@pytest.mark.parametrize('case', range(10))
def test_every_rejection_says_why_and_changes_nothing(workspace, clock, case, with_pick):
    name, prepare, expected = _rejections(workspace, clock)[case]
    session = ready_session(workspace, clock)
    # A step already recorded, so a stale map and undo have something to guard.
    session.click_world(*PICK_A, FRAME)
    execute(session, clock, session.click_world(*PLACE_A, FRAME), after_marker=2,
            workspace=workspace)
    if with_pick and name != 'busy, ours':
        session.click_world(*PICK_A, FRAME)
    click = prepare(session)
    before = snapshot(session)
    with pytest.raises(TeleopRejected, match=re.escape(expected)):
        click()
    assert snapshot(session) == before, name


def test_finish_gives_an_episode_that_read_episode_loads(workspace, clock, tmp_path):
    session = ready_session(workspace, clock)
    with pytest.raises(TeleopRejected, match='no step recorded'):
        session.finish()
    session.click_world(*PICK_A, FRAME)
    first = session.click_world(*PLACE_A, FRAME)
    execute(session, clock, first, after_marker=2, workspace=workspace)
    session.set_place_yaw(0.5)
    stamp = session.observation_stamp_ns
    session.click_pixel(30, 40, stamp, clock.tick())
    second = session.click_pixel(60, 20, stamp, clock.tick())
    session.command_sent(second, clock.tick(), clock.ns)
    with pytest.raises(TeleopRejected, match='executing'):
        session.finish()
    session.report(ExecutorReport('succeeded', clock.ns, clock.tick(4.0), 'succeeded'))
    with pytest.raises(TeleopRejected, match='waiting for the heightmap after'):
        session.finish()
    session.observe(scene(workspace, [], 3), clock.tick())
    session.click_world(*PICK_A, FRAME)  # a pending pick is not part of the episode
    episode = session.finish()
    assert session.pending_pick is not None  # finish changes nothing
    path = write_episode(tmp_path, episode)
    assert path == episode_path(tmp_path, 'tower', 'train', 0)
    loaded = read_episode(path, workspace)
    assert loaded.source == 'teleop' and loaded.task == 'tower' and loaded.split == 'train'
    assert loaded.steps == (EpisodeStep.from_action(first.action, workspace),
                            EpisodeStep.from_action(second.action, workspace))
    assert loaded.steps[1].pick_pixel == (30, 40) and loaded.steps[1].place_pixel == (60, 20)
    assert loaded.steps[1].action.place.yaw == pytest.approx(0.5)
    assert [marker(loaded.observation(i)) for i in range(3)] == [1, 2, 3]
    np.testing.assert_array_equal(loaded.goal.height_m, scene(workspace, [], 3).height_m)


def test_abort_drops_the_episode_and_the_next_one_starts_clean(workspace, clock, tmp_path):
    session = ready_session(workspace, clock)
    session.mark_random(True)
    session.click_world(*PICK_A, FRAME)
    execute(session, clock, session.click_world(*PLACE_A, FRAME), after_marker=2,
            workspace=workspace)
    session.click_world(*PICK_A, FRAME)
    message = session.abort()
    assert '1 recorded steps dropped' in message
    assert session.steps == () and session.pending_pick is None and not session.is_random
    assert list(tmp_path.iterdir()) == []
    session.click_world(*PLACE_A, FRAME)
    execute(session, clock, session.click_world(*PICK_A, FRAME), after_marker=4,
            workspace=workspace)
    assert [marker(session.finish().observation(i)) for i in range(2)] == [2, 4]


def test_abort_while_executing_waits_for_that_command_to_end(workspace, clock):
    session = ready_session(workspace, clock)
    session.click_world(*PICK_A, FRAME)
    command = session.click_world(*PLACE_A, FRAME)
    stamp = clock.tick()
    session.command_sent(command, stamp, stamp)
    session.report(ExecutorReport('executing', stamp, message='executing lift'))
    assert 'runs to its end' in session.abort()
    with pytest.raises(TeleopRejected, match='busy'):
        session.click_world(*PICK_A, FRAME)
    session.report(ExecutorReport('succeeded', stamp, clock.tick(), 'succeeded'))
    with pytest.raises(TeleopRejected, match='stale'):
        session.click_world(*PICK_A, FRAME)
    session.observe(scene(workspace, [BLOCK_B], 3), clock.tick())
    assert isinstance(session.click_world(*PICK_A, FRAME), PickStored)
    assert session.steps == ()


def test_a_command_the_executor_never_reports_is_given_up(workspace, clock):
    session = ready_session(workspace, clock, command_ack_timeout_s=2.0)
    session.click_world(*PICK_A, FRAME)
    command = session.click_world(*PLACE_A, FRAME)
    sent = clock.tick()
    session.command_sent(command, sent, sent)
    assert session.check_ack(sent + 1 * NS) is None
    message = session.check_ack(sent + 3 * NS)
    assert 'reported nothing' in message and not session.executing
    assert session.steps == ()


def test_config_and_seed_are_checked(workspace):
    for bad in ('', '../x', 'a b', '.hidden'):
        with pytest.raises(ValueError, match='task'):
            TeleopConfig(bad)
    with pytest.raises(ValueError, match='split'):
        TeleopConfig('tower', split='val')
    with pytest.raises(ValueError, match='max_image_age_s'):
        TeleopConfig('tower', max_image_age_s=0.0)
    with pytest.raises(ValueError, match='seed'):
        TeleopSession(workspace, TeleopConfig('my-task'), seed=-2)


def test_next_free_seed_keeps_the_split_parity(tmp_path):
    assert next_free_seed(tmp_path, 'tower', 'train') == 0
    assert next_free_seed(tmp_path, 'tower', 'test') == 1
    for seed in (0, 2):
        path = episode_path(tmp_path, 'tower', 'train', seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b'x')
    assert next_free_seed(tmp_path, 'tower', 'train') == 4
    assert next_free_seed(tmp_path, 'other', 'train') == 0


def test_only_old_temporary_episode_files_are_removed(tmp_path):
    old = tmp_path / '.episode_000002.npz.abc123.tmp'
    young = tmp_path / '.episode_000004.npz.def456.tmp'
    other = tmp_path / '.notes.txt.tmp'
    for path in (old, young, other):
        path.write_bytes(b'partial')
    os.utime(old, (time.time() - 120, time.time() - 120))
    assert remove_stale_temp_files(tmp_path, min_age_s=60.0) == [old]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([young.name, other.name])
    assert remove_stale_temp_files(tmp_path / 'missing', min_age_s=60.0) == []


_KILLED_SESSION = r'''
import os, sys, time
import numpy as np
from tvf_perception.observation import Observation
from tvf_perception.workspace import load_workspace
from tvf_executor.status import ExecutorReport
from tvf_planner.learning.dataset import write_episode
from tvf_planner.teleop.session import TeleopConfig, TeleopSession

workspace, now = load_workspace(), 10**11
session = TeleopSession(workspace, TeleopConfig('tower'), seed=0)
session.report(ExecutorReport('idle', 0))
flat = Observation(np.zeros((*workspace.shape, 3), np.uint8),
                   np.zeros(workspace.shape, np.float32))
session.observe(flat, now)
for step in range(2):
    session.click_world(0.4, 0.1, workspace.frame_id)
    command = session.click_world(0.5, 0.0, workspace.frame_id)
    now += 10**8
    session.command_sent(command, now, now)
    session.report(ExecutorReport('succeeded', now, now + 10**8))
    now += 2 * 10**8
    session.observe(flat, now)
session.click_world(0.4, 0.1, workspace.frame_id)
print('mid-episode', flush=True)
sys.stdin.readline()


def stuck_replace(source, target):  # the kill comes between the temp file and the rename
    print('writing', flush=True)
    time.sleep(60)


os.replace = stuck_replace
write_episode(sys.argv[1], session.finish())
'''


def _read_line(process, timeout_s: float) -> str:
    """The child's next line, or '' when it printed none within timeout_s or exited."""
    ready, _, _ = select.select([process.stdout], [], [], timeout_s)
    return process.stdout.readline().strip() if ready else ''


def test_a_session_killed_mid_episode_or_mid_write_leaves_no_episode(tmp_path, repo_root):
    root = tmp_path / 'data'
    process = subprocess.Popen(
        [sys.executable, '-c', _KILLED_SESSION, str(root)], cwd=repo_root,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = _read_line(process, 60.0)
        if line != 'mid-episode':
            process.kill()
            pytest.fail(f'the session printed {line!r}: {process.communicate()[1]}')
        assert not root.exists()  # nothing is written before finish
        process.stdin.write('finish\n')
        process.stdin.flush()
        assert _read_line(process, 30.0) == 'writing'
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10.0)
    assert process.returncode == -signal.SIGKILL
    folder = episode_path(root, 'tower', 'train', 0).parent
    leftovers = sorted(folder.iterdir())
    # The killed writer's whole-but-unrenamed temp file: no episode to list_episodes or a user.
    assert [p.name.startswith('.episode_000000.npz.') for p in leftovers] == [True]
    assert list_episodes(root, 'train') == [] and list(folder.glob('episode_*')) == []
    assert remove_stale_temp_files(folder, min_age_s=60.0, now_s=time.time() + 120) \
        == leftovers
    assert list(Path(folder).iterdir()) == []
