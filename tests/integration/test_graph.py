"""The whole graph headless: cameras -> perception -> planner -> executor -> sim bridge.

(a) the scripted oracle through the graph builds a 3-block tower, also when its first grasp
misses (the step is retried from a fresh observation); (b) TVF with the shipped
checkpoints makes progress on an unseen task; (c) faults (an unreachable command, a command
while busy, capture_goal before any observation, the robot going silent mid-motion) each
give a clear error, move nothing, and leave the graph working. Every trajectory sent is
checked against the Franka limits (conftest's `trajectories`).
"""

import time

from geometry_msgs.msg import PoseArray
import pytest

from tvf_executor.parameter_files import sim_executor_config
from tvf_perception import ros_interfaces
from tvf_perception.pick_place_messages import tip_pose
from tvf_perception.ros_interfaces import stamp_to_ns
from tvf_perception.workspace import Pose2D
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.models.shipped import default_gctn_path, default_vf_path

pytestmark = pytest.mark.ros

SEED = episode_seed('test', 0)
# A full pick-and-place takes about 5 s of motion; planning and fresh maps add a little,
# but a TVF-Large step took 24 s of planning on two cores shared with other work.
RUN_TIMEOUT_S = 180.0
ORACLE_BUILT = ('finished: goal reached', 'finished: the oracle has nothing left to do')


def run_planner(graph, task: str, seed: int, **parameters):
    """Goal shown and captured, scene reset, planner started; returns its final status."""
    graph.start_planner(**parameters)
    graph.new_scene(task, seed, goal=True)
    wait_until_planner_has_the_map(graph)
    response = graph.trigger(ros_interfaces.CAPTURE_GOAL_SERVICE)
    assert response.success, response.message
    graph.new_scene(task, seed)
    response = graph.trigger(ros_interfaces.START_SERVICE)
    assert response.success, response.message
    return graph.planner_finished(RUN_TIMEOUT_S)


def wait_until_planner_has_the_map(graph):
    # The goal must be captured from a map of the goal scene, not an older one.
    latest = graph.heights.latest.header.stamp
    deadline = time.monotonic() + 10.0
    while graph.planner.loop.observation_stamp_ns is None or \
            graph.planner.loop.observation_stamp_ns < latest.sec * 10**9 + latest.nanosec:
        assert time.monotonic() < deadline, 'the planner never got the goal map'
        time.sleep(0.02)


def test_oracle_through_the_graph_builds_a_tower(graph, trajectories):
    status = run_planner(graph, 'tower', SEED, policy='oracle', max_steps=5)
    score = graph.evaluate()
    assert score['success'], (status, score)
    # The strict goal test stops only on a map identical to the goal's; a tower rebuilt
    # within tolerance differs by a few pixels, and the run ends when the oracle is done.
    assert status in ORACLE_BUILT, status
    # Three blocks, three steps; two more are allowed for a grasp that misses (the planner
    # then repeats it from a fresh observation).
    assert 3 <= graph.planner.loop.steps <= 5
    assert len(trajectories) > 0


def test_a_missed_grasp_is_retried_from_a_fresh_observation_then_the_tower_is_built(
        graph, trajectories, monkeypatch):
    # The suction cup fails to seal at the first pick (the bridge answers 'touches no
    # block'), at its height and at every step of the executor's pick search below it: the
    # executor reports the missed grasp, the planner plans that step again from a fresh
    # observation, and the tower is built in one step more than it has blocks.
    world = graph.bridge.world
    real_suction_on, calls = world.suction_on, []
    config = sim_executor_config()
    tries_at_a_pick = 1 + round(config.pick_search_depth_m / config.pick_search_step_m)

    def suction_on_failing_once(*args, **kwargs):
        calls.append(time.monotonic())
        return False if len(calls) <= tries_at_a_pick else real_suction_on(*args, **kwargs)

    monkeypatch.setattr(world, 'suction_on', suction_on_failing_once)
    commands = graph.record(PoseArray, ros_interfaces.PICK_PLACE_TOPIC,
                            ros_interfaces.COMMAND_QOS)
    began = time.monotonic()
    # Two steps to spare (replanning after any failure) for a watchdog a loaded machine
    # may trip; the grasp miss itself is replanned by default.
    status = run_planner(graph, 'tower', SEED, policy='oracle', max_steps=6,
                         replan_after_failure=True)
    score = graph.evaluate()
    assert score['success'], (status, score)
    assert status in ORACLE_BUILT, status
    assert 4 <= graph.planner.loop.steps <= 6
    sent = commands.messages()
    first, _ = graph.executor_outcome(sent[0])
    assert first.startswith('failed: no grasp') and 'touches no block' in first, first
    searched = f'nor down to {config.pick_search_depth_m * 1000:.0f} mm below the pick height'
    assert searched in first and len(calls) > tries_at_a_pick, first
    # The retry: the same block (the scene did not change), planned from a map taken after
    # the miss was over.
    retry = sent[1]
    assert (retry.poses[0].position.x, retry.poses[0].position.y) == \
        (sent[0].poses[0].position.x, sent[0].poses[0].position.y)
    assert stamp_to_ns(retry.header.stamp) > stamp_to_ns(sent[0].header.stamp)
    assert len(calls) >= 4 and began < calls[0]


def test_tvf_with_the_shipped_models_makes_progress_on_an_unseen_task(graph, trajectories):
    for path in (default_gctn_path(), default_vf_path()):
        assert path.is_file(), f'shipped checkpoint {path} is missing: train the models first'
    # One step per block (the paper's protocol): the strict goal test rarely stops a run
    # early, and each TVF-Large step takes seconds on a loaded machine.
    status = run_planner(graph, 'plane-t', SEED, policy='tvf-large', max_steps=3)
    score = graph.evaluate()
    assert not status.startswith('error'), status
    assert score['progress'] > 0.0, (status, score)
    assert 1 <= graph.planner.loop.steps <= 3


def test_faults_give_clear_errors_move_nothing_and_leave_the_graph_working(
        graph, trajectories):
    graph.new_scene('row', SEED)

    # capture_goal before any observation: a planner listening to a topic nobody publishes.
    graph.start_planner(policy='oracle', heightmap_color_topic='/tvf/test/no_color',
                        heightmap_height_topic='/tvf/test/no_height',
                        capture_goal_timeout_s=0.5)
    response = graph.trigger(ros_interfaces.CAPTURE_GOAL_SERVICE)
    assert not response.success and 'no observation' in response.message
    response = graph.trigger(ros_interfaces.START_SERVICE)
    assert not response.success and 'no goal' in response.message
    graph.stop_planner()

    # An unreachable command: rejected with the reason, no trajectory.
    sent_at = time.monotonic()
    outside = graph.send(graph.command(
        tip_pose(Pose2D(0.95, 0.0), 0.04), tip_pose(Pose2D(0.5, 0.0), 0.05)))
    message, values = graph.executor_outcome(outside)
    assert values['state'] == 'rejected' and 'outside the workspace' in message, message
    time.sleep(0.3)
    assert trajectories.messages(since_s=sent_at) == []

    # A command while busy: rejected, and the running command goes on and succeeds.
    first = graph.send(graph.oracle_command())
    began = time.monotonic()
    time.sleep(0.5)
    second = graph.send(graph.command(*first.poses))
    message, values = graph.executor_outcome(second)
    assert values['state'] == 'rejected' and 'busy' in message, message
    message, values = graph.executor_outcome(first)
    assert values['state'] == 'succeeded', message
    phases = graph.executing_phases(first)
    assert len(trajectories.messages(since_s=began - 0.5)) == len(phases) == 7, phases

    # The robot goes silent during the approach: the run fails with the reason, and no
    # trajectory goes out later than the joint-state timeout.
    graph.fresh_map()
    third = graph.send(graph.oracle_command())
    deadline = time.monotonic() + 10.0
    while 'approach' not in graph.executing_phases(third):
        assert time.monotonic() < deadline, 'the third command never started'
        time.sleep(0.01)
    graph.set_silent(True)
    silent_at = time.monotonic()
    try:
        message, values = graph.executor_outcome(third)
        assert values['state'] == 'failed' and 'stopped answering' in message, message
        time.sleep(0.5)
        timeout_s = graph.executor_node.config.joint_state_timeout_s
        late = [t - silent_at for t, _ in trajectories.items(since_s=silent_at + timeout_s
                                                             + 0.2)]
        assert late == [], f'trajectories sent {late} s after the robot went silent'
    finally:
        graph.set_silent(False)

    # And the graph still works: the next command succeeds.
    graph.fresh_map()
    fourth = graph.send(graph.oracle_command())
    message, values = graph.executor_outcome(fourth)
    assert values['state'] == 'succeeded', message
