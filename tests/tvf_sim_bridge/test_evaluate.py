"""tvf-evaluate: the evaluation loop in the simulated world, its reports and the benches."""

import json
import runpy
import subprocess

import cv2
import numpy as np
import pytest
import torch

from tvf_perception.observation import Observation
from tvf_planner.learning.train import git_commit
from tvf_planner.search.policies import GctnPolicy, PlanStep, Policy
from tvf_sim_bridge.oracle_policy import OraclePolicy
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.tools.evaluate import (combine_task_results, evaluate_policy, main,
                                           oracle_goal, results_markdown, split_averages,
                                           timing_summary, write_results)
from tvf_sim_bridge.world import SimWorld


# A picture panel: an 18-pixel label, colour above height, each map drawn 3 x larger.
PANEL_ROWS = 18 + 2 * 80 * 3
PANEL_COLS = 80 * 3


@pytest.fixture(scope='module')
def world():
    with SimWorld(with_robot=False) as sim:
        yield sim


class CornerGctn:
    """Always picks the empty corner pixel (0, 0): every pick finds no block."""

    def predict(self, obs, goal):
        batch, _, height, width = obs.shape
        q_pick = torch.zeros(batch, height, width)
        q_pick[:, 0, 0] = 1.0
        q_place = torch.full((batch, height, width, 4), 1.0 / (height * width * 4))
        return q_pick, q_place


def test_oracle_policy_solves_tower(world, tmp_path):
    tower = load_task('tower')
    results = evaluate_policy(OraclePolicy(world), [tower], 2, world,
                              pictures_dir=tmp_path / 'pictures')
    task = results['tasks']['tower']
    assert task['success_rate'] == 1.0 and task['mean_progress'] == 1.0
    assert task['episodes'] == 2 and len(task['episodes_detail']) == 2
    seeds = [episode['seed'] for episode in task['episodes_detail']]
    assert len(set(seeds)) == 2 and all(seed % 2 == 1 for seed in seeds)  # test seeds
    for episode in task['episodes_detail']:
        assert episode['success'] and episode['stop_reason'] == 'success'
        assert 1 <= episode['num_steps'] <= tower.num_blocks
        assert all(step['picked'] for step in episode['steps'])
        assert [s['progress'] for s in episode['steps']][-1] == 1.0
    assert task['planning_time_s']['steps'] == sum(e['num_steps']
                                                   for e in task['episodes_detail'])
    assert results['averages'] == {'train': {'tasks': 1, 'success_rate': 1.0,
                                             'mean_progress': 1.0}}
    pictures = sorted((tmp_path / 'pictures').glob('*.png'))
    assert [p.name for p in pictures] == sorted(f'tower_seed{s:06d}.png' for s in seeds)
    image = cv2.imread(str(pictures[0]))
    # One row (no imagined observations): goal, then each observation up to the final one.
    steps = task['episodes_detail'][0]['num_steps']
    assert image.shape == (PANEL_ROWS, (steps + 2) * PANEL_COLS, 3)
    json.dumps(results)  # everything is JSON-ready


def test_arm_execution_builds_twin_towers_without_knocking_one_over():
    """Seed 5 of twin-tower: with a 3 cm suction tip the hand swept the first finished tower
    over while it put the next block on the table beside it; the arm needs the 10 cm
    extension of config/robot.yaml and the transfer height."""
    twin_tower = load_task('twin-tower')
    with SimWorld() as sim:
        results = evaluate_policy(OraclePolicy(sim), [twin_tower], 1, sim, base_seed=2,
                                  execution='arm')
    assert results['execution'] == 'arm'
    episode = results['tasks']['twin-tower']['episodes_detail'][0]
    assert episode['seed'] == 5
    assert all(step['picked'] and step['message'] == '' for step in episode['steps'])
    # Each step adds one matched block: nothing built before is knocked down.
    assert [s['progress'] for s in episode['steps']] == pytest.approx(
        [(i + 1) / twin_tower.num_blocks for i in range(twin_tower.num_blocks)])
    assert episode['success']


def test_arm_execution_needs_a_world_with_the_arm(world):
    with pytest.raises(ValueError, match='with_robot=True'):
        evaluate_policy(OraclePolicy(world), [load_task('tower')], 1, world, execution='arm')
    with pytest.raises(ValueError, match='execution must be one of'):
        evaluate_policy(OraclePolicy(world), [load_task('tower')], 1, world, execution='teleport')


def test_failing_policy_is_scored_and_stopped_at_num_blocks_steps(world):
    policy = GctnPolicy(CornerGctn(), world.workspace)
    results = evaluate_policy(policy, [load_task('tower')], 1, world)
    episode = results['tasks']['tower']['episodes_detail'][0]
    assert results['tasks']['tower']['success_rate'] == 0.0
    assert episode['num_steps'] == 3 and episode['stop_reason'] == 'step budget used'
    assert not any(step['picked'] for step in episode['steps'])
    assert 'no block under the pick point' in episode['steps'][0]['message']
    assert episode['steps'][0]['pick_px'] == [0, 0]


class RecordingPolicy(Policy):
    """Plays the oracle and checks what the loop hands it."""

    name = 'recording'

    def __init__(self, world):
        self.oracle = OraclePolicy(world)
        self.resets = 0
        self.goals = []

    def reset(self):
        self.resets += 1

    def select_action(self, observation, goal):
        assert isinstance(observation, Observation) and observation.shape == goal.shape
        self.goals.append(goal)
        step = self.oracle.select_action(observation, goal)
        return PlanStep(step.action, imagined_next=observation, info={'note': 'seen'})


def test_goal_is_the_oracle_result_and_each_episode_resets_the_policy(world, tmp_path):
    policy = RecordingPolicy(world)
    results = evaluate_policy(policy, [load_task('row')], 2, world, base_seed=3,
                              pictures_dir=tmp_path)
    assert policy.resets == 2
    detail = results['tasks']['row']['episodes_detail']
    assert [e['seed'] for e in detail][0] == 2 * 3 + 1
    assert detail[0]['steps'][0]['info'] == {'note': 'seen'}
    # The goal shows the built row: far more block height than the scattered start.
    goal = policy.goals[0]
    assert goal.height_m.max() > 0.03
    # With imagined observations the picture has a second row of panels.
    picture = cv2.imread(str(sorted(tmp_path.glob('row_*.png'))[0]))
    assert picture.shape[0] == 2 * PANEL_ROWS


def fake_results(policy, rates):
    tasks = {name: {'split': split, 'success_rate': rate, 'mean_progress': rate / 2 + 0.5}
             for (name, split), rate in zip([('row', 'train'), ('tower', 'train'),
                                             ('stair-2', 'unseen')], rates)}
    return {'policy': policy, 'episodes_per_task': 20, 'base_seed': 0, 'tasks': tasks,
            'averages': split_averages(tasks),
            'planning_time_s': timing_summary([0.1, 0.2, 0.3])}


def test_a_goal_is_the_same_whatever_ran_before_it_in_the_process(world):
    # The oracle's build settles blocks on blocks; with the broadphase's pairs unsorted, the
    # bodies of earlier scenes changed the contact order and the goal by about 1e-5 m.
    pallet, building = load_task('pallet'), load_task('building')
    first, _ = oracle_goal(world, pallet, 1)
    oracle_goal(world, building, 0)
    again, _ = oracle_goal(world, pallet, 1)
    assert np.array_equal(first.height_m, again.height_m)
    assert np.array_equal(first.color, again.color)


def test_markdown_table_groups_tasks_by_split_with_averages(tmp_path):
    results = {'gctn': fake_results('gctn', [1.0, 0.5, 0.25]),
               'tvf-large': fake_results('tvf-large', [1.0, 1.0, 0.75])}
    table = results_markdown(results)
    lines = table.splitlines()
    assert lines[0].startswith('| split | task | gctn success % | gctn progress % | '
                               'tvf-large success %')
    rows = [line for line in lines if line.startswith('| train') or line.startswith('| unseen')]
    assert [row.split('|')[2].strip() for row in rows] == [
        'row', 'tower', '**average**', 'stair-2', '**average**']
    assert rows[2].split('|')[3].strip() == '**75.0**'  # gctn train average success
    assert rows[4].split('|')[5].strip() == '**75.0**'  # tvf-large unseen success
    json_path, md_path = write_results(tmp_path, results, stem='evaluation')
    assert set(json.loads(json_path.read_text())) == {'gctn', 'tvf-large'}
    assert md_path.read_text() == table


def task_run(tasks, successes, step_times, wall_time_s, base_seed=0):
    """A results dict of one policy in the form evaluate_policy returns."""
    rows = {}
    for (name, split), success, times in zip(tasks, successes, step_times):
        details = [{'seed': 1, 'success': success, 'progress': float(success),
                    'steps': [{'planning_time_s': t} for t in times]}]
        rows[name] = {'split': split, 'episodes': 1, 'success_rate': float(success),
                      'mean_progress': float(success), 'planning_time_s': timing_summary(times),
                      'episodes_detail': details}
    return {'policy': 'tvf-small', 'base_seed': base_seed, 'episodes_per_task': 1,
            'execution': 'carry', 'search_config': {'k': 2, 'prior_weight': 0.01},
            'tasks': rows, 'averages': split_averages(rows),
            'planning_time_s': timing_summary([t for ts in step_times for t in ts]),
            'wall_time_s': wall_time_s}


def test_runs_over_disjoint_tasks_combine_into_one():
    train = task_run([('row', 'train'), ('tower', 'train')], [True, False],
                     [[0.1, 0.2], [0.3]], 10.0)
    unseen = task_run([('stair-2', 'unseen'), ('building', 'unseen')], [True, True],
                      [[0.4], [0.5, 0.6, 0.7]], 5.0)
    combined = combine_task_results(train, unseen)
    assert list(combined['tasks']) == ['row', 'tower', 'stair-2', 'building']
    assert combined['averages']['train']['success_rate'] == pytest.approx(0.5)
    assert combined['averages']['unseen']['success_rate'] == pytest.approx(1.0)
    assert combined['planning_time_s']['steps'] == 7
    assert combined['planning_time_s']['median_s'] == pytest.approx(0.4)
    assert combined['wall_time_s'] == pytest.approx(15.0)
    assert combined['search_config'] == train['search_config']
    assert 'unseen' not in train['averages']  # the inputs are left as they were


def test_runs_that_differ_or_overlap_are_not_combined():
    train = task_run([('row', 'train')], [True], [[0.1]], 1.0)
    with pytest.raises(ValueError, match='both hold tasks'):
        combine_task_results(train, task_run([('row', 'train')], [False], [[0.2]], 1.0))
    with pytest.raises(ValueError, match='base_seed'):
        combine_task_results(train, task_run([('tower', 'train')], [True], [[0.2]], 1.0,
                                             base_seed=1000))
    other_search = task_run([('tower', 'train')], [True], [[0.2]], 1.0)
    other_search['search_config'] = {'k': 2, 'prior_weight': 0.0}
    with pytest.raises(ValueError, match='search_config'):
        combine_task_results(train, other_search)


def test_timing_summary_reports_median_and_spread():
    summary = timing_summary(np.arange(1, 22) / 10.0)
    assert summary['steps'] == 21
    assert summary['median_s'] == pytest.approx(1.1)
    assert summary['p10_s'] == pytest.approx(0.3) and summary['p90_s'] == pytest.approx(1.9)
    assert timing_summary([])['median_s'] is None


def test_cli_writes_results_for_the_oracle(tmp_path, capsys):
    assert main(['--policy', 'oracle', '--tasks', 'tower', '--episodes', '1',
                 '--output', str(tmp_path), '--pictures']) == 0
    results = json.loads((tmp_path / 'results.json').read_text())
    assert results['policy'] == 'oracle' and results['tasks']['tower']['success_rate'] == 1.0
    assert '| train | tower | 100.0 | 100.0 |' in (tmp_path / 'results.md').read_text()
    assert len(list((tmp_path / 'pictures').glob('tower_*.png'))) == 1
    assert 'tower' in capsys.readouterr().out


@pytest.mark.parametrize('argv, message', [
    (['--policy', 'gctn', '--gctn', 'no/such.pt'], 'no/such.pt'),
    (['--policy', 'tvf', '--k', '3'], '--k and --depth'),
    (['--policy', 'tvf-small', '--depth', '2'], 'only with --policy tvf'),
    (['--policy', 'oracle', '--tasks', 'no-such-task'], 'no-such-task'),
    (['--policy', 'oracle', '--episodes', '0'], '--episodes'),
])
def test_cli_rejects_bad_arguments(tmp_path, capsys, argv, message):
    assert main(argv + ['--output', str(tmp_path)]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / 'results.json').exists()


@pytest.mark.parametrize('script', ['bench_evaluate.py', 'bench_planning_latency.py'])
def test_benches_stop_with_a_clear_message_without_checkpoints(repo_root, tmp_path, capsys,
                                                               script):
    bench = runpy.run_path(str(repo_root / 'bench' / script))
    assert bench['main'](['--gctn', str(tmp_path / 'gctn.pt'),
                          '--vf', str(tmp_path / 'vf.pt')]) == 2
    err = capsys.readouterr().err
    assert 'missing checkpoint' in err and 'gctn.pt' in err


def test_the_evaluation_bench_takes_a_search_switch_as_a_flag(repo_root, tmp_path, capsys):
    bench = runpy.run_path(str(repo_root / 'bench' / 'bench_evaluate.py'))
    missing = ['--gctn', str(tmp_path / 'gctn.pt'), '--vf', str(tmp_path / 'vf.pt')]
    for flag in ('--goal-places', '--no-goal-places'):
        assert bench['main'](missing + [flag]) == 2  # parsed; stopped at the checkpoints
    with pytest.raises(SystemExit):
        bench['main'](missing + ['--goal-places', 'maybe'])
    assert 'unrecognized arguments: maybe' in capsys.readouterr().err


def test_latency_bench_times_every_policy_on_the_same_states(repo_root, world):
    bench = runpy.run_path(str(repo_root / 'bench' / 'bench_planning_latency.py'))
    states = bench['collect_states'](world, ['tower'], 1)
    assert len(states) == 3 and all(task == 'tower' for task, _, _ in states)
    policies = {'gctn': GctnPolicy(CornerGctn(), world.workspace),
                'oracle-like': RecordingPolicy(world)}
    # The oracle-like policy reads the true poses: give it a scene with work left to do.
    world.reset(load_task('tower'), np.random.default_rng(0))
    timings = bench['measure_planning_latency'](policies, states)
    assert set(timings) == {'gctn', 'oracle-like'}
    assert all(row['steps'] == 3 and row['p10_s'] <= row['median_s'] <= row['p90_s']
               for row in timings.values())
    assert timings['gctn']['model_evaluations_last_step'] == {'gctn_evaluations': 1,
                                                              'vf_evaluations': 0}


def test_the_record_names_the_commit_it_ran_on(repo_root):
    head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=repo_root, capture_output=True,
                          text=True)
    commit = git_commit()
    if head.returncode != 0:
        assert commit == 'unknown'
    else:
        assert commit.rstrip('+') == head.stdout.strip()
