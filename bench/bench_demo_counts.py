"""The paper's demo-count columns: GCTN and the foresight model trained on 1, 10 and 100
demonstrations per training task, each pair evaluated on the unseen tasks.

    .venv/bin/python bench/bench_demo_counts.py [--data data/demos] [--counts 1 100]
        [--shipped-count 10] [--episodes 20] [--seed 0] [--work-dir runs/demo_counts]
        [--output-dir bench/results] [--stem demo_counts]
    .venv/bin/python bench/bench_demo_counts.py --summarize   # the table from what is there

`--data` needs 100 training demos per task for the 100 column:
`tvf-generate-demos --tasks train --episodes 100 --split train --output data/demos` (the
first 10 of each task are the shipped models' demos, the first one the 1 column's).

Each count trains with the shipped models' recipe (models/README.md: `tvf-train --model
gctn --steps 3000`, `tvf-train --model vf`, seed 0), one torch thread per model and the two
models side by side, without held-out validation (it only reports); then
`bench_evaluate.py` runs GCTN and TVF-Small in one process beside TVF-Large in another
(`OMP_NUM_THREADS=1`) on the unseen tasks, paper protocol, and merges them. A stage whose
output exists is not run again, so an interrupted run goes on where it stopped; two runs
with different `--counts` can share a work folder (the table holds every count evaluated
there). The column
of `--shipped-count` is the shipped models and `bench/results/evaluation.json` (the same
recipe and seeds), not retrained.

Writes <output-dir>/<stem>.json (per count and policy: the unseen average and per-task
success, training wall times) and <stem>.md (the table with the paper's row under each
policy, REFERENCE section 5).
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys
import time
from typing import Any, Dict, List, Mapping, Sequence

from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json
from tvf_planner.learning.train import git_commit
from tvf_planner.models.checkpoint import read_checkpoint
from tvf_sim_bridge.tools.cli import read_json, refuse

BENCH = Path(__file__).resolve().parent
POLICIES = ('gctn', 'tvf-small', 'tvf-large')
# Unseen-task average success (%) against demos per training task (REFERENCE section 5).
PAPER_UNSEEN = {'gctn': {1: 1.3, 10: 55.4, 100: 49.0, 1000: 54.2},
                'tvf-small': {1: 1.7, 10: 71.5, 100: 62.3, 1000: 72.5},
                'tvf-large': {1: 2.9, 10: 78.5, 100: 71.7, 1000: 85.6}}
# The shipped models' recipe (models/README.md); steps, batch and rate are tvf-train's.
TRAIN_ARGUMENTS = {'gctn': ['--steps', '3000'], 'vf': []}
EVALUATION_GROUPS = (('gctn', 'tvf-small'), ('tvf-large',))


def _run_together(commands: Sequence[Sequence[str]], logs: Sequence[Path]) -> None:
    """Run the commands side by side (one torch thread each); RuntimeError naming the
    first that failed, with its log."""
    environment = dict(os.environ, OMP_NUM_THREADS='1')
    processes = []
    for command, log in zip(commands, logs):
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, 'w') as out:
            processes.append(subprocess.Popen(list(command), stdout=out,
                                              stderr=subprocess.STDOUT, env=environment))
    codes = [process.wait() for process in processes]
    for code, command, log in zip(codes, commands, logs):
        if code != 0:
            raise RuntimeError(f'{" ".join(command[:4])} ... exited {code}; see {log}')


def training_done(path: Path) -> bool:
    """Whether `path` holds a finished training (tvf-train also writes the checkpoint
    at every validation step on the way)."""
    if not path.is_file():
        return False
    metadata = read_checkpoint(path).metadata
    return metadata.get('steps_done', 0) >= metadata.get('steps_target', float('inf'))


def train_count(args, count: int) -> Dict[str, Path]:
    """The count's two checkpoints, trained unless done (an unfinished one resumed)."""
    folder = args.work_dir / str(count)
    paths = {model: folder / f'{model}.pt' for model in TRAIN_ARGUMENTS}
    wanted = [model for model, path in paths.items() if not training_done(path)]
    commands = [[sys.executable, '-m', 'tvf_planner.learning.train', '--model', model,
                 '--data', str(args.data), '--demos-per-task', str(count), '--seed', '0',
                 '--threads', '1', '--val-episodes', '0', '--no-progress',
                 '--output', str(paths[model]), *TRAIN_ARGUMENTS[model],
                 *(['--resume', str(paths[model])] if paths[model].is_file() else [])]
                for model in wanted]
    if commands:
        print(f'{count} demos per task: training {", ".join(wanted)}', file=sys.stderr)
        _run_together(commands, [folder / f'train_{model}.log' for model in wanted])
    return paths


def evaluate_count(args, count: int, checkpoints: Mapping[str, Path]) -> Path:
    """The count's merged evaluation on the unseen tasks, run unless it exists."""
    folder = args.work_dir / str(count)
    merged = folder / 'evaluation.json'
    if merged.is_file():
        return merged
    stems = [f'evaluation_{"_".join(group)}' for group in EVALUATION_GROUPS]
    commands = [[sys.executable, str(BENCH / 'bench_evaluate.py'), '--gctn',
                 str(checkpoints['gctn']), '--vf', str(checkpoints['vf']), '--policies', *group,
                 '--tasks', 'unseen', '--episodes', str(args.episodes), '--seed', str(args.seed),
                 '--output-dir', str(folder), '--stem', stem]
                for group, stem in zip(EVALUATION_GROUPS, stems)
                if not (folder / f'{stem}.json').is_file()]
    if commands:
        print(f'{count} demos per task: evaluating', file=sys.stderr)
        _run_together(commands, [folder / f'{stem}.log' for stem in stems][-len(commands):])
    _run_together([[sys.executable, str(BENCH / 'bench_evaluate.py'), '--merge',
                    *[str(folder / f'{stem}.json') for stem in stems],
                    '--output-dir', str(folder), '--stem', 'evaluation']],
                  [folder / 'merge.log'])
    return merged


def evaluated_counts(work_dir: Path) -> set:
    """The demo counts whose merged evaluation is in the work folder."""
    if not work_dir.is_dir():
        return set()
    return {int(folder.name) for folder in work_dir.iterdir()
            if folder.name.isdigit() and (folder / 'evaluation.json').is_file()}


def count_row(count: int, evaluation: Mapping[str, Any], checkpoints: Mapping[str, Path],
              shipped: bool) -> Dict[str, Any]:
    """One column of the table: per policy the unseen average and per-task success."""
    training = {}
    for model, path in checkpoints.items():
        metadata = read_checkpoint(path).metadata
        if metadata.get('demos_per_task') != count:
            raise ValueError(f'{path} was trained on {metadata.get("demos_per_task")} demos '
                             f'per task, not {count}')
        training[model] = {'wall_time_s': metadata.get('wall_time_s'),
                           'steps': metadata.get('steps_done'), 'path': str(path)}
    policies = {}
    for name in POLICIES:
        result = evaluation[name]
        unseen = {task: row['success_rate'] for task, row in result['tasks'].items()
                  if row['split'] == 'unseen'}
        policies[name] = {'unseen_success_rate': result['averages']['unseen']['success_rate'],
                          'unseen_progress': result['averages']['unseen']['mean_progress'],
                          'tasks': unseen, 'episodes_per_task': result['episodes_per_task'],
                          'base_seed': result['base_seed'],
                          'paper_unseen_success_rate': PAPER_UNSEEN[name][count] / 100.0
                          if count in PAPER_UNSEEN[name] else None}
    return {'demos_per_task': count, 'shipped_models': shipped, 'training': training,
            'policies': policies}


def demo_counts_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The table: a column per demo count, two rows per policy (ours, the paper's)."""
    counts = [row['demos_per_task'] for row in rows]
    lines = ['| policy | ' + ' | '.join(f'{count} demos' for count in counts) + ' |',
             '|---|' + '---:|' * len(counts)]
    for name in POLICIES:
        ours = [f'{100.0 * row["policies"][name]["unseen_success_rate"]:.1f}' for row in rows]
        paper = [f'{PAPER_UNSEEN[name][count]:.1f}' if count in PAPER_UNSEEN[name] else '-'
                 for count in counts]
        lines.append(f'| {name} | ' + ' | '.join(ours) + ' |')
        lines.append(f'| {name} (paper) | ' + ' | '.join(paper) + ' |')
    first = rows[0]['policies']['gctn']
    training = '; '.join(
        f'{row["demos_per_task"]}: ' + ', '.join(
            f'{model} {value["wall_time_s"] / 60.0:.0f} min'
            for model, value in row['training'].items() if value['wall_time_s'])
        for row in rows)
    lines += ['', f'Unseen-task average success %, paper protocol, {first["episodes_per_task"]} '
              f'test episodes per task from base seed {first["base_seed"]}; the paper\'s row '
              f'from REFERENCE section 5. Shipped models: '
              + ', '.join(str(row['demos_per_task']) for row in rows if row['shipped_models'])
              + f'. Training wall time: {training}.']
    return '\n'.join(lines) + '\n'


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=Path('data/demos'))
    parser.add_argument('--counts', type=int, nargs='+', default=[1, 100],
                        help='demos per training task to train and evaluate')
    parser.add_argument('--shipped-count', type=int, default=10,
                        help='the column of the shipped models and evaluation.json (0: none)')
    parser.add_argument('--shipped-evaluation', type=Path,
                        default=BENCH / 'results' / 'evaluation.json')
    parser.add_argument('--models', type=Path, default=BENCH.parent / 'models')
    parser.add_argument('--episodes', type=int, default=20)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--work-dir', type=Path, default=Path('runs/demo_counts'))
    parser.add_argument('--output-dir', type=Path, default=BENCH / 'results')
    parser.add_argument('--stem', default='demo_counts')
    parser.add_argument('--summarize', action='store_true',
                        help='only write the table of the counts already evaluated')
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if any(count < 1 for count in args.counts) or args.episodes < 1:
        return refuse(f'--counts and --episodes must be >= 1, got {args.counts} and '
                      f'{args.episodes}')
    started = time.monotonic()
    rows: List[Dict[str, Any]] = []
    try:
        if not args.summarize:
            for count in sorted(set(args.counts) - {args.shipped_count}):
                evaluate_count(args, count, train_count(args, count))
        # The table holds every count evaluated in the work folder (another run of this
        # script may have done some), and the shipped column.
        for count in sorted(evaluated_counts(args.work_dir) | ({args.shipped_count} - {0})):
            if count == args.shipped_count:
                evaluation = read_json(args.shipped_evaluation, 'shipped evaluation')
                checkpoints = {model: args.models / f'{model}.pt' for model in TRAIN_ARGUMENTS}
            else:
                folder = args.work_dir / str(count)
                evaluation = read_json(folder / 'evaluation.json', 'evaluation')
                checkpoints = {model: folder / f'{model}.pt' for model in TRAIN_ARGUMENTS}
            rows.append(count_row(count, evaluation, checkpoints,
                                  shipped=count == args.shipped_count))
    except (RuntimeError, ValueError, KeyError) as error:
        return refuse(error)
    if not rows:
        return refuse('no demo count evaluated yet')
    args.output_dir.mkdir(parents=True, exist_ok=True)
    json_path = args.output_dir / f'{args.stem}.json'
    atomic_write_json(json_path, {'code_commit': git_commit(), 'data': str(args.data),
                                  'wall_time_s': time.monotonic() - started, 'counts': rows})
    table = demo_counts_markdown(rows)
    atomic_write_bytes(args.output_dir / f'{args.stem}.md',
                       ('# Success against demos per training task\n\n' + table).encode())
    print(table, end='')
    print(f'wrote {json_path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
