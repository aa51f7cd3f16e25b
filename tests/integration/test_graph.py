"""The whole graph headless: cameras -> perception -> planner -> executor -> sim bridge.

(a) the scripted oracle through the graph builds a 3-block tower; (b) TVF with the shipped
checkpoints makes progress on an unseen task; (c) faults (an unreachable command, a command
while busy, capture_goal before any observation, the robot going silent mid-motion) each
give a clear error, move nothing, and leave the graph working. Every trajectory sent is
checked against the Franka limits (conftest's `trajectories`).
"""

import time

import pytest

from tvf_perception import ros_interfaces
from tvf_perception.pick_place_messages import tip_pose
from tvf_perception.workspace import Pose2D
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.models.shipped import default_gctn_path, default_vf_path

pytestmark = pytest.mark.ros

SEED = episode_seed('test', 0)
# A full pick-and-place takes about 5 s of motion; planning and fresh maps add a little.
RUN_TIMEOUT_S = 90.0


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
    assert status == 'finished: goal reached'
    # Three blocks, three steps; two more are allowed for a command the executor fails
    # (and the planner then repeats from a fresh observation).
    assert 3 <= graph.planner.loop.steps <= 5
    assert len(trajectories) > 0


def test_tvf_with_the_shipped_models_makes_progress_on_an_unseen_task(graph, trajectories):
    for path in (default_gctn_path(), default_vf_path()):
        assert path.is_file(), f'shipped checkpoint {path} is missing: train the models first'
    status = run_planner(graph, 'plane-t', SEED, policy='tvf-large', max_steps=4)
    score = graph.evaluate()
    assert not status.startswith('error'), status
    assert score['progress'] > 0.0, (status, score)
    assert 1 <= graph.planner.loop.steps <= 4


def test_faults_give_clear_errors_move_nothing_and_leave_the_graph_working(
        graph, trajectories):
    graph.new_scene('row', SEED)

    # capture_goal before any observation: a planner listening to a topic nobody publishes.
    graph.start_planner(policy='oracle', heightmap_color_topic='/tvf/test/no_color',
                        heightmap_height_topic='/tvf/test/no_height')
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
