"""bench/bench_graph.py: step phases from arrival records, aggregation and the report, on
synthetic timestamps (the graph run itself is the bench's, not a test's)."""

import json
import runpy

import pytest

from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.tools.demo import ExecutorFinal, StampedArrival

S = 1_000_000_000


def ns(seconds: float) -> int:
    return int(round(seconds * S))


@pytest.fixture(scope='module')
def bench(repo_root):
    return runpy.run_path(str(repo_root / 'bench' / 'bench_graph.py'))


def maps(*pairs):
    return [StampedArrival(ns(stamp), ns(arrival)) for stamp, arrival in pairs]


def test_each_step_takes_the_first_map_after_the_previous_completion(bench):
    # Start at 100 s. A map captured before the start is not the first step's; neither is
    # one captured during step 1's motion (before its completion at 105 s).
    heightmaps = maps((99.9, 100.05), (100.2, 100.35), (100.7, 100.85), (104.5, 104.65),
                      (105.2, 105.3), (105.7, 105.8))
    commands = [StampedArrival(ns(100.40), ns(100.41)), StampedArrival(ns(105.45), ns(105.5))]
    finals = {ns(100.40): ExecutorFinal('succeeded', ns(105.0), ns(105.02)),
              ns(105.45): ExecutorFinal('failed', None, ns(107.5))}
    steps = bench['step_timings'](heightmaps, commands, finals, ns(100.0))
    assert len(steps) == 2
    assert steps[0].perception_s == pytest.approx(0.15)
    assert steps[0].planning_s == pytest.approx(0.06)
    assert steps[0].execution_s == pytest.approx(4.61)
    assert steps[0].executor_state == 'succeeded'
    assert steps[1].perception_s == pytest.approx(0.1)
    assert steps[1].planning_s == pytest.approx(0.2)
    assert steps[1].execution_s == pytest.approx(2.0)
    assert steps[1].executor_state == 'failed'


def test_missing_messages_leave_that_phase_empty(bench):
    # The only fresh map arrives after the command (it cannot be the one planned from), and
    # the executor never concluded the command. Without a completion time the next step
    # waits for a map after the command's stamp.
    heightmaps = maps((100.2, 100.6), (101.0, 101.1))
    commands = [StampedArrival(ns(100.4), ns(100.5)), StampedArrival(ns(101.3), ns(101.4))]
    finals = {ns(100.4): ExecutorFinal('rejected', None, ns(100.55))}
    first, second = bench['step_timings'](heightmaps, commands, finals, ns(100.0))
    assert first.perception_s is None and first.planning_s is None
    assert first.execution_s == pytest.approx(0.05)
    assert second.perception_s == pytest.approx(0.1)
    assert second.planning_s == pytest.approx(0.3)
    assert second.execution_s is None and second.executor_state is None
    assert bench['step_timings'](heightmaps, [], finals, ns(100.0)) == []


def test_phase_summaries_skip_missing_phases(bench):
    steps = [{'perception_s': 0.1, 'planning_s': 1.0, 'execution_s': 5.0},
             {'perception_s': 0.3, 'planning_s': None, 'execution_s': 7.0},
             {'perception_s': 0.2, 'planning_s': 3.0, 'execution_s': None}]
    summary = bench['phase_summaries'](steps)
    assert summary['perception_time_s']['steps'] == 3
    assert summary['perception_time_s']['median_s'] == pytest.approx(0.2)
    assert summary['planning_time_s']['steps'] == 2
    assert summary['planning_time_s']['median_s'] == pytest.approx(2.0)
    assert summary['execution_time_s']['p90_s'] == pytest.approx(6.8)
    empty = bench['phase_summaries']([])
    assert empty['planning_time_s'] == {'steps': 0, 'median_s': None, 'p10_s': None,
                                        'p90_s': None, 'mean_s': None}


def graph_episode(bench, seed, success, progress, planning, wall):
    steps = [bench['StepTiming'](0.2, t, 5.0, 'succeeded') for t in planning]
    score = {'success': success, 'progress': progress, 'matched': 1, 'blocks': 3}
    return bench['graph_episode'](None, steps, wall, seed, score, 'finished: step limit',
                                  maps=maps((1.0, 1.5), (2.0, 2.25), (3.0, 4.0)))


def evaluated_results(tasks):
    """The shape of evaluate_policy's results for (name, split, successes, progresses)."""
    rows = {}
    for name, split, successes, progresses in tasks:
        rows[name] = {'split': split, 'num_blocks': 3, 'episodes': len(successes),
                      'success_rate': sum(successes) / len(successes),
                      'mean_progress': sum(progresses) / len(progresses),
                      'episodes_detail': [{'seed': 2 * i + 1, 'success': s, 'progress': p,
                                           'num_steps': 1,
                                           'steps': [{'planning_time_s': 0.05}]}
                                          for i, (s, p) in enumerate(zip(successes,
                                                                         progresses))]}
    return {'policy': 'tvf-small', 'episodes_per_task': 2, 'base_seed': 0, 'tasks': rows,
            'averages': {}, 'planning_time_s': {'steps': 0}}


def test_results_and_markdown_put_graph_and_evaluate_side_by_side(bench, tmp_path):
    stair, plane = load_task('stair-2'), load_task('plane-t')
    tasks = {
        'stair-2': bench['graph_task_results'](stair, [
            graph_episode(bench, 1, True, 1.0, [0.5, 1.5], 30.0),
            graph_episode(bench, 3, False, 0.5, [1.0], 50.0)]),
        'plane-t': bench['graph_task_results'](plane, [
            graph_episode(bench, 1, False, 0.0, [2.0, 2.0, 2.0], 70.0),
            graph_episode(bench, 3, False, 0.25, [], 10.0)]),
    }
    first = tasks['stair-2']['episodes_detail'][0]
    assert first['heightmap_latency_s']['steps'] == 3
    assert first['heightmap_latency_s']['median_s'] == pytest.approx(0.5)
    assert [step['planning_s'] for step in first['steps']] == [0.5, 1.5]
    assert tasks['stair-2']['success_rate'] == pytest.approx(0.5)
    assert tasks['stair-2']['mean_progress'] == pytest.approx(0.75)
    assert tasks['stair-2']['planning_time_s']['median_s'] == pytest.approx(1.0)
    assert tasks['stair-2']['episode_wall_time_s']['median_s'] == pytest.approx(40.0)
    graph = bench['graph_results']('tvf-small', 2, 0, tasks)
    assert graph['averages']['unseen']['success_rate'] == pytest.approx(0.25)
    assert graph['averages']['unseen']['mean_progress'] == pytest.approx(0.4375)
    assert graph['planning_time_s']['steps'] == 6
    assert graph['planning_time_s']['median_s'] == pytest.approx(1.75)
    assert graph['execution_time_s']['median_s'] == pytest.approx(5.0)
    assert graph['episode_wall_time_s']['median_s'] == pytest.approx(40.0)

    evaluated = evaluated_results([('stair-2', 'unseen', [True, True], [1.0, 1.0]),
                                   ('plane-t', 'unseen', [False, True], [0.5, 1.0]),
                                   ('building', 'unseen', [False, False], [0.0, 0.0])])
    markdown = bench['bench_markdown'](graph, evaluated)
    lines = markdown.splitlines()
    assert '| unseen | stair-2 | 50.0 | 75.0 | 100.0 | 100.0 |' in lines
    assert '| unseen | plane-t | 0.0 | 12.5 | 50.0 | 75.0 |' in lines
    # The evaluate average covers only the tasks the graph ran (building did not).
    assert '| unseen | **average** | **25.0** | **43.8** | **75.0** | **87.5** |' in lines
    assert not any('building' in line for line in lines)
    assert '| stair-2 | 3 | 0.200 / 0.200 | 1.000 / 1.400 | 5.000 / 5.000 | 40.0 / 48.0 |' \
        in lines
    assert any(line.startswith('| **all** | 6 | 0.200 / 0.200 | 1.750 / 2.000 |')
               for line in lines)

    output = tmp_path / 'bench' / 'graph.json'
    payload = {'graph': graph, 'tvf-evaluate': evaluated, 'complete': True}
    markdown_path = bench['write_bench'](output, payload)
    assert markdown_path == tmp_path / 'bench' / 'graph.md'
    assert json.loads(output.read_text())['graph']['tasks']['plane-t']['episodes'] == 2
    assert markdown_path.read_text() == markdown
    assert sorted(p.name for p in output.parent.iterdir()) == ['graph.json', 'graph.md']


def test_graph_task_results_need_episodes(bench):
    with pytest.raises(ValueError, match='stair-2'):
        bench['graph_task_results'](load_task('stair-2'), [])


@pytest.mark.parametrize('arguments, message', [
    (['--gctn', 'MISSING/gctn.pt'], 'missing checkpoint'),
    (['--episodes', '0'], '--episodes must be >= 1'),
    (['--output', 'results.txt'], 'must name a .json file'),
    (['--tasks', 'no-such-task'], 'no-such-task'),
])
def test_bad_arguments_stop_with_a_clear_message_before_anything_runs(
        bench, tmp_path, capsys, arguments, message):
    arguments = [a.replace('MISSING', str(tmp_path)) for a in arguments]
    assert bench['main'](arguments) == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_each_step_records_the_executor_phase_message_and_check(bench):
    heightmaps = maps((100.2, 100.3), (104.2, 104.3))
    commands = [StampedArrival(ns(100.4), ns(100.41)), StampedArrival(ns(104.4), ns(104.41))]
    lost = ('failed: suction service did not answer within 3.00 s (switching it on after '
            'descend_to_pick)')
    finals = {ns(100.4): ExecutorFinal('failed', ns(104.0), ns(104.02), lost,
                                       'descend_to_pick'),
              ns(104.4): ExecutorFinal('succeeded', ns(109.0), ns(109.02), 'succeeded',
                                       'home')}
    first, second = bench['step_timings'](heightmaps, commands, finals, ns(100.0))
    assert (first.executor_phase, first.executor_message, first.failure_check) == \
        ('descend_to_pick', lost, 'suction service timeout')
    assert second.failure_check is None and second.executor_phase == 'home'
    check = bench['failure_check']
    assert check('failed', 'failed: no grasp: the grasp sensor reported no grip') == \
        'grasp miss'
    # A pick whose suction request went unanswered is named by the timeout, not the miss.
    assert check('failed', 'failed: no grasp: the suction service did not answer within '
                           '6.00 s (switching it on after descend_to_pick)') == \
        'suction service timeout'
    assert check('failed', 'failed: robot stopped answering: no joint_states for 2.1 s') == \
        'stale joint states'
    assert check('failed', 'failed: lift: final point not reached within 8.00 s') == \
        'motion timeout'
    assert check('rejected', 'rejected: pick position (0.9, 0.0) m lies outside the '
                             'workspace') == 'outside the workspace'
    assert check('failed', 'failed: something new') == 'other'
    assert check('succeeded', 'succeeded') is None


def test_each_step_records_its_command_in_the_base_frame_and_in_pixels(bench):
    from tvf_perception.pick_place_messages import pick_place_message
    from builtin_interfaces.msg import Time
    from tvf_perception.workspace import PickPlace, Pose2D
    workspace = bench['_WORKSPACE']
    pick_px, place_px = (10, 20), (40, 50)
    pick_xy, place_xy = workspace.pixel_to_world(*pick_px), workspace.pixel_to_world(*place_px)
    message = pick_place_message(PickPlace(Pose2D(*pick_xy, 0.0), Pose2D(*place_xy, 0.5)),
                                 0.04, 0.085, 'fer_link0', Time())
    record = bench['command_record'](message, workspace)
    assert record['pick_px'] == [10, 20] and record['place_px'] == [40, 50]
    assert record['pick'][:2] == pytest.approx(list(pick_xy))
    assert record['place'][2] == pytest.approx(0.5)
    assert (record['pick_z'], record['place_z']) == pytest.approx((0.04, 0.085))
    steps = bench['step_timings'](maps((100.2, 100.3)), [StampedArrival(ns(100.4), ns(100.41))],
                                  {}, ns(100.0))
    episode = bench['graph_episode'](None, steps, 10.0, 1, {}, 'finished', commands=[record])
    assert episode['steps'][0]['command'] == record
    assert episode['steps'][0]['perception_s'] == pytest.approx(0.1)


def reference_file(tmp_path, **changes):
    results = {'policy': 'tvf-small', 'base_seed': 0, 'episodes_per_task': 5,
               'execution': 'arm', 'tasks': {'stair-2': {'episodes_detail': []}}}
    results.update(changes)
    path = tmp_path / 'results.json'
    path.write_text(json.dumps(results))
    return path


def test_a_reference_run_is_taken_only_when_it_matches_the_arguments(bench, tmp_path):
    args = bench['build_parser']().parse_args(['--tasks', 'stair-2'])
    specs = [load_task('stair-2')]
    loaded = bench['load_reference'](reference_file(tmp_path), args, specs)
    assert loaded['policy'] == 'tvf-small' and 'stair-2' in loaded['tasks']
    for changes, message in (({'base_seed': 3}, 'base_seed is 3'),
                             ({'episodes_per_task': 20}, 'episodes_per_task is 20'),
                             ({'execution': 'carry'}, "execution is 'carry'"),
                             ({'tasks': {'plane-t': {}}}, 'no results for task'),
                             ({'policy': 'tvf-large'}, "policy is 'tvf-large'"),
                             ({'sensor_model': 'd435'}, "sensor_model is 'd435'")):
        with pytest.raises(ValueError, match=message):
            bench['load_reference'](reference_file(tmp_path, **changes), args, specs)
    graph_file = tmp_path / 'graph.json'
    graph_file.write_text(json.dumps({'tvf-evaluate': json.loads(reference_file(tmp_path)
                                                                 .read_text())}))
    assert bench['load_reference'](graph_file, args, specs)['tasks'] == loaded['tasks']
    # A run with the sensor model wants a reference taken with the same one and seed.
    noisy = bench['build_parser']().parse_args(['--tasks', 'stair-2', '--sensor-model',
                                                'd4xx_combined'])
    with pytest.raises(ValueError, match="sensor_model is 'off'"):
        bench['load_reference'](reference_file(tmp_path), noisy, specs)
    matching = reference_file(tmp_path, sensor_model='d4xx_combined', sensor_seed=None)
    assert bench['load_reference'](matching, noisy, specs)['tasks'] == loaded['tasks']
    noisy.sensor_seed = 5
    with pytest.raises(ValueError, match='sensor_seed is None'):
        bench['load_reference'](matching, noisy, specs)
    (tmp_path / 'broken.json').write_text('{')
    with pytest.raises(ValueError, match='cannot read it'):
        bench['load_reference'](tmp_path / 'broken.json', args, specs)
