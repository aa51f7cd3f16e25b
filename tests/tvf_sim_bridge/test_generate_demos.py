"""tvf-generate-demos: accepted demos only, two random actions per training demo, resume."""

import json

import numpy as np
import pytest

from tvf_planner.learning.dataset import list_episodes, read_episode
from tvf_sim_bridge import oracle_rollout
from tvf_sim_bridge.metrics import score_placement
from tvf_sim_bridge.tools import generate_demos


def run(tmp_path, *extra):
    assert generate_demos.main(['--tasks', 'tower', '--output', str(tmp_path), *extra]) == 0
    return json.loads((tmp_path / extra[extra.index('--split') + 1] / 'summary.json').read_text())


def test_train_demos_hold_two_random_actions_and_reach_the_goal(tmp_path, workspace):
    summary = run(tmp_path, '--episodes', '2', '--split', 'train')
    assert summary['tasks']['tower']['accepted'] == 2
    paths = list_episodes(tmp_path, 'train', ['tower'])
    assert len(paths) == 2
    for path in paths:
        episode = read_episode(path, workspace)
        flags = [step.is_random for step in episode.steps]
        assert episode.num_steps == 3 + 2 and sum(flags) == 2
        assert not flags[-1]
        assert not any(a and b for a, b in zip(flags, flags[1:]))
        assert episode.seed % 2 == 0
        final_poses = np.array(episode.info['block_poses'][-1])
        assert score_placement(final_poses, np.array(episode.info['target_poses'])).success
        # The goal image shows the built tower: its top block is 3 blocks high.
        assert episode.goal.height_m.max() == pytest.approx(0.005 + 3 * 0.04, abs=0.004)


def test_test_demos_have_no_random_actions_and_odd_seeds(tmp_path, workspace):
    run(tmp_path, '--episodes', '1', '--split', 'test')
    (path,) = list_episodes(tmp_path, 'test')
    episode = read_episode(path, workspace)
    assert episode.seed % 2 == 1
    assert not any(step.is_random for step in episode.steps)


def test_rerun_resumes_without_duplicating(tmp_path):
    run(tmp_path, '--episodes', '1', '--split', 'test')
    (path,) = list_episodes(tmp_path, 'test')
    written = path.stat().st_mtime_ns
    summary = run(tmp_path, '--episodes', '2', '--split', 'test')
    assert summary['tasks']['tower'] == {'accepted': 1, 'existing': 1, 'rejected_now': 0,
                                         'rejected_before': 0}
    assert path.stat().st_mtime_ns == written
    assert len(list_episodes(tmp_path, 'test')) == 2


def test_failed_demos_are_rejected_counted_and_skipped_later(tmp_path, monkeypatch):
    real_rollout = oracle_rollout.run_oracle_episode
    calls = []

    def failing_first(world, spec, rng, random_actions=0, observe=True):
        rollout = real_rollout(world, spec, rng, random_actions, observe)
        calls.append(rollout)
        if len(calls) == 1:
            # A demo whose oracle did not finish: its blocks are not where the goal wants them.
            return oracle_rollout.OracleRollout(
                rollout.observations, rollout.actions, rollout.is_random, rollout.block_poses,
                rollout.target_poses, score_placement(rollout.block_poses[0],
                                                      rollout.target_poses),
                failure='dropped a block')
        return rollout

    monkeypatch.setattr(generate_demos, 'run_oracle_episode', failing_first)
    summary = run(tmp_path, '--episodes', '1', '--split', 'test')
    assert summary['tasks']['tower']['rejected_now'] == 1
    assert summary['rejected_total'] == 1
    rejected = json.loads((tmp_path / 'test' / 'tower' / 'rejected.json').read_text())
    assert list(rejected.values()) == ['dropped a block']
    assert len(list_episodes(tmp_path, 'test')) == 1
    summary = run(tmp_path, '--episodes', '1', '--split', 'test')
    assert summary['tasks']['tower']['rejected_before'] == 1
    assert summary['tasks']['tower']['existing'] == 1


def test_unknown_task_is_an_error(tmp_path, capsys):
    assert generate_demos.main(['--tasks', 'no-such-task', '--output', str(tmp_path)]) == 2
    assert 'unknown task' in capsys.readouterr().err
