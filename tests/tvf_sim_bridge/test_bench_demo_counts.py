"""bench/bench_demo_counts.py: a column from checkpoints and an evaluation, the table with
the paper's row, and its refusals (the training and evaluation are the bench's)."""

import json
import runpy

import pytest

from tvf_planner.models.checkpoint import save_checkpoint
from tvf_planner.models.foresight import ForesightConfig, VisualForesight
from tvf_planner.models.gctn import GCTN, GCTNConfig


@pytest.fixture(scope='module')
def bench(repo_root):
    return runpy.run_path(str(repo_root / 'bench' / 'bench_demo_counts.py'))


def checkpoints(folder, demos_per_task):
    folder.mkdir(parents=True, exist_ok=True)
    models = {'gctn': GCTN(GCTNConfig()), 'vf': VisualForesight(ForesightConfig())}
    return {name: save_checkpoint(folder / f'{name}.pt', model,
                                  {'demos_per_task': demos_per_task, 'wall_time_s': 600.0,
                                   'steps_done': 10})
            for name, model in models.items()}


def evaluation(successes):
    """bench_evaluate's merged results: per policy, two unseen tasks and a training task."""
    results = {}
    for name, (first, second) in successes.items():
        tasks = {'stair-2': {'split': 'unseen', 'success_rate': first},
                 'pallet': {'split': 'unseen', 'success_rate': second},
                 'row': {'split': 'train', 'success_rate': 1.0}}
        results[name] = {'tasks': tasks, 'episodes_per_task': 20, 'base_seed': 0,
                         'averages': {'unseen': {'success_rate': (first + second) / 2,
                                                 'mean_progress': 0.5}}}
    return results


SUCCESSES = {'gctn': (0.5, 0.0), 'tvf-small': (1.0, 0.5), 'tvf-large': (1.0, 1.0)}


def test_a_column_holds_each_policys_unseen_tasks_and_the_papers_figure(bench, tmp_path):
    row = bench['count_row'](1, evaluation(SUCCESSES), checkpoints(tmp_path, 1), shipped=False)
    large = row['policies']['tvf-large']
    assert large['unseen_success_rate'] == 1.0 and set(large['tasks']) == {'stair-2', 'pallet'}
    assert large['paper_unseen_success_rate'] == pytest.approx(0.029)
    assert row['training']['gctn']['wall_time_s'] == 600.0
    table = bench['demo_counts_markdown']([row])
    assert '| gctn | 25.0 |' in table and '| tvf-large (paper) | 2.9 |' in table
    assert 'gctn 10 min' in table


def test_checkpoints_of_another_demo_count_are_refused(bench, tmp_path):
    with pytest.raises(ValueError, match='trained on 10 demos per task, not 100'):
        bench['count_row'](100, evaluation(SUCCESSES), checkpoints(tmp_path, 10), shipped=False)


def test_summarize_tables_what_is_evaluated_and_refuses_when_nothing_is(
        bench, tmp_path, capsys):
    work = tmp_path / 'runs'
    checkpoints(work / '1', 1)
    (work / '1' / 'evaluation.json').write_text(json.dumps(evaluation(SUCCESSES)))
    out = tmp_path / 'results'
    arguments = ['--summarize', '--counts', '1', '100', '--shipped-count', '0',
                 '--work-dir', str(work), '--output-dir', str(out)]
    assert bench['main'](arguments) == 0
    written = json.loads((out / 'demo_counts.json').read_text())
    assert [row['demos_per_task'] for row in written['counts']] == [1]
    assert '| tvf-small | 75.0 |' in (out / 'demo_counts.md').read_text()
    # Counts evaluated by another run in the same folder are in the table too.
    assert bench['main'](['--summarize', '--counts', '100', '--shipped-count', '0',
                          '--work-dir', str(work), '--output-dir', str(out)]) == 0
    assert '| 1 demos |' in (out / 'demo_counts.md').read_text()
    assert bench['main'](['--summarize', '--counts', '100', '--shipped-count', '0',
                          '--work-dir', str(tmp_path / 'empty'), '--output-dir', str(out)]) == 2
    assert 'no demo count evaluated yet' in capsys.readouterr().err


def test_a_checkpoint_written_on_the_way_is_not_a_finished_training(bench, tmp_path):
    model = GCTN(GCTNConfig())
    on_the_way = save_checkpoint(tmp_path / 'a.pt', model, {'steps_done': 500,
                                                            'steps_target': 3000})
    finished = save_checkpoint(tmp_path / 'b.pt', model, {'steps_done': 3000,
                                                          'steps_target': 3000})
    assert not bench['training_done'](on_the_way) and bench['training_done'](finished)
    assert not bench['training_done'](tmp_path / 'missing.pt')
