"""bench/bench_soak.py: the summary and floors from episode records, stuck steps, the log
and memory readers (the soak itself is the bench's, not a test's)."""

import os
import runpy

import pytest


@pytest.fixture(scope='module')
def soak(repo_root):
    return runpy.run_path(str(repo_root / 'bench' / 'bench_soak.py'))


def step(state='succeeded', message='', perception=0.2, planning=1.0, execution=5.0):
    return {'perception_s': perception, 'planning_s': planning, 'execution_s': execution,
            'executor_state': state, 'executor_phase': 'home', 'executor_message': message,
            'failure_check': None, 'rendered_s': 0.1}


def episode(soak, index, steps, rss, success=True, error='', errors_logged=None):
    return {'episode': index, 'task': 'stair-2', 'seed': index, 'success': success,
            'progress': 1.0 if success else 0.0, 'planner_status': 'finished', 'error': error,
            'stuck': 'waiting for the planner to finish' in error, 'steps': steps,
            'stuck_steps': soak['stuck_steps'](steps), 'wall_time_s': 30.0,
            'errors_logged': errors_logged or {}, 'rss_mb': rss}


def test_a_clean_soak_meets_every_floor(soak):
    start = {'sim_bridge': 300.0, 'executor': 200.0}
    episodes = [episode(soak, i + 1, [step(), step()],
                        {'sim_bridge': 310.0 + i, 'executor': 205.0}) for i in range(3)]
    summary = soak['soak_summary'](episodes, start, [], 3)
    assert summary['floors_met'] and summary['successes'] == 3 and summary['steps'] == 6
    assert summary['rss']['sim_bridge']['growth_mb'] == pytest.approx(12.0)
    assert summary['rss']['sim_bridge']['growth_after_first_episode_mb'] == pytest.approx(2.0)
    assert summary['rss']['sim_bridge']['max_mb'] == pytest.approx(312.0)
    assert summary['execution_time_s']['median_s'] == pytest.approx(5.0)
    markdown = soak['soak_markdown'](summary, {
        'policy': 'gctn', 'tasks': ['stair-2'], 'protocol': 'product', 'seed': 0,
        'load_average_start': 1.0, 'load_average_end': 2.0, 'wall_time_s': 90.0})
    assert '**no**' not in markdown and '| 3 episodes | 3 | yes |' in markdown


def test_each_floor_fails_on_its_own_evidence(soak):
    start = {'sim_bridge': 300.0, 'executor': 200.0}
    lost = 'failed: suction service did not answer within 3.00 s (switching it on after ' \
        'descend_to_pick)'
    episodes = [
        episode(soak, 1, [step('failed', lost), step()], {'sim_bridge': 320.0,
                                                          'executor': 210.0}),
        # A command that never got a final status, and a planning phase past the bound.
        episode(soak, 2, [step(None, None, execution=None), step(planning=500.0)],
                {'sim_bridge': 380.0, 'executor': 211.0}, success=False,
                errors_logged={'executor': ['[ERROR] [1.0] [executor_node]: x']}),
    ]
    summary = soak['soak_summary'](episodes, start, ['planner'], 5)
    floors = summary['floors']
    assert not floors['episodes']['ok'] and floors['episodes']['run'] == 2
    assert not floors['no_node_restarted']['ok']
    assert not floors['no_stuck_state']['ok']
    assert summary['stuck'] == [{'episode': 2, 'steps': [1, 2], 'episode_stuck': False}]
    assert not floors['rss_growth']['ok']  # the bridge grew by 60 MB after the first episode
    assert summary['rss']['executor']['growth_mb'] == pytest.approx(11.0)
    assert not summary['floors_met']
    assert summary['executor_failures'] == [{'episode': 1, 'step': 1, 'state': 'failed',
                                             'check': 'suction service timeout',
                                             'message': lost}]
    assert summary['errors_logged'] == {'sim_bridge': 0, 'executor': 1}


def test_the_memory_floor_is_on_the_growth_after_the_warm_up_episode(soak):
    start = {'planner': 500.0}
    warm = [episode(soak, i + 1, [step()], {'planner': mb})
            for i, mb in enumerate((560.0, 555.0, 561.0))]
    summary = soak['soak_summary'](warm, start, [], 3)
    assert summary['rss']['planner']['growth_mb'] == pytest.approx(61.0)
    assert summary['rss']['planner']['growth_after_first_episode_mb'] == pytest.approx(1.0)
    assert summary['floors']['rss_growth']['ok']
    leaking = warm + [episode(soak, 4, [step()], {'planner': 611.0})]
    assert not soak['soak_summary'](leaking, start, [], 4)['floors']['rss_growth']['ok']


def test_a_planner_timeout_is_a_stuck_episode(soak):
    start = {'planner': 500.0}
    episodes = [episode(soak, 1, [step()], {'planner': 501.0}, success=False,
                        error='timed out after 180 s waiting for the planner to finish')]
    summary = soak['soak_summary'](episodes, start, [], 1)
    assert summary['stuck'] == [{'episode': 1, 'steps': [], 'episode_stuck': True}]
    assert not summary['floors']['no_stuck_state']['ok']
    assert summary['episode_errors'][0]['episode'] == 1


def test_the_log_watcher_returns_new_error_lines_once(soak, tmp_path):
    log = tmp_path / 'executor.log'
    log.write_text('[INFO] [1.0] [x]: fine\n[ERROR] [2.0] [x]: bad\n[WARN] [3.0] [x]: hm\n')
    watcher = soak['LogWatcher'](log)
    assert watcher.new_errors() == ['[ERROR] [2.0] [x]: bad']
    assert watcher.new_errors() == []
    with open(log, 'a') as out:
        out.write('[FATAL] [4.0] [x]: dead\n[ERROR] [5.0] [x]: partial')
    assert watcher.new_errors() == ['[FATAL] [4.0] [x]: dead']
    with open(log, 'a') as out:
        out.write(' line\n')
    assert watcher.new_errors() == ['[ERROR] [5.0] [x]: partial line']


def test_resident_memory_of_a_live_and_a_gone_process(soak):
    assert soak['resident_mb'](os.getpid()) > 1.0
    assert soak['resident_mb'](2 ** 22 + 12345) is None


def test_an_unknown_sensor_model_is_refused_before_the_graph_starts(soak, capsys, tmp_path):
    code = soak['main'](['--episodes', '1', '--sensor-model', 'no-such-camera',
                         '--output', str(tmp_path / 'soak.json')])
    assert code == 2
    assert "unknown sensor model profile 'no-such-camera'" in capsys.readouterr().err
    assert not (tmp_path / 'soak.json').exists()


def test_the_summary_names_the_sensor_model(soak):
    episodes = [episode(soak, 1, [step()], {'executor': 200.0})]
    summary = soak['soak_summary'](episodes, {'executor': 200.0}, [], 1)
    settings = {'policy': 'tvf-large', 'tasks': ['stair-2'], 'protocol': 'product', 'seed': 0,
                'load_average_start': 1.0, 'load_average_end': 2.0, 'wall_time_s': 60.0}
    assert 'sensor model' not in soak['soak_markdown'](summary, settings)
    settings.update(sensor_model='d4xx_combined')
    assert 'protocol product, sensor model d4xx_combined, test seeds' in \
        soak['soak_markdown'](summary, settings)
