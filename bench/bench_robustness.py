"""The shipped models under a real camera's faults: success and progress per sensor model row.

    .venv/bin/python bench/bench_robustness.py [--policies tvf-small tvf-large]
        [--rows clean d4xx_combined] [--tasks unseen] [--episodes 10] [--seed 0]
        [--[no-]align-to-goal] [--output bench/results/robustness.json]

Each row is a sensor model profile of tvf_sim_bridge/config/sensor_model.yaml ('clean' =
exact images); the perception is what SimWorld.observe() runs (the robust fusion of
tvf_perception/config/perception.yaml, or the exact max-height fusion with --exact-fusion,
recorded in the row), with perception.yaml's temporal filter on a perturbed row
(--temporal-frames to choose; the frames are recorded and named in the row's key). Every
row of a policy runs tvf-evaluate's loop (`evaluate_policy`) on
the same test seeds, so a perturbed row and the clean row differ only by the sensor. The
goal observation of each episode is made through the same cameras, as on a real cell.

Results accumulate in the output JSON (keyed by policy, then row), written atomically after
every row, so separate processes (one policy each, say with OMP_NUM_THREADS=1) can fill one
file; a Markdown table beside it shows each row next to the clean row. One row can also be
split over processes by task (`--tasks`, each into its own `--output`) and joined with
`--merge PART.json ... --output FILE` (the parts of a row must hold disjoint tasks, run with
the same seeds and episodes).
"""

import argparse
import contextlib
from dataclasses import replace
import fcntl
import json
from pathlib import Path
import sys
import time

from tqdm import tqdm

from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json
from tvf_perception.temporal_filter import load_temporal_filter
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.learning.train import git_commit
from tvf_planner.search.goal_alignment import ALIGN_TO_GOAL
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.sensor_model import load_sensor_model_config, sensor_model_profiles
from tvf_sim_bridge.tools.cli import read_json, refuse
from tvf_sim_bridge.tools.evaluate import DEFAULT_GCTN, DEFAULT_VF, evaluate_policy
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SimWorld

DEFAULT_OUTPUT = Path(__file__).resolve().parent / 'results' / 'robustness.json'
POLICIES = ('gctn', 'tvf-small', 'tvf-large')
CLEAN = 'clean'


def _row_summary(results: dict, row: str, exact: bool, sensor, commit: str) -> dict:
    tasks = results['tasks']
    return {
        'row': row, 'fusion': 'exact' if exact else 'robust', 'commit': commit,
        'sensor_model': None if sensor is None else repr(sensor),
        'success_rate': sum(t['success_rate'] for t in tasks.values()) / len(tasks),
        'mean_progress': sum(t['mean_progress'] for t in tasks.values()) / len(tasks),
        'episodes_per_task': results['episodes_per_task'], 'base_seed': results['base_seed'],
        'tasks': {name: {'success_rate': t['success_rate'], 'mean_progress': t['mean_progress'],
                         'episodes': t['episodes'], 'skipped_seeds': t['skipped_seeds'],
                         'seeds': [e['seed'] for e in t['episodes_detail']],
                         'successes': [e['success'] for e in t['episodes_detail']]}
                  for name, t in tasks.items()},
        'planning_time_s': results['planning_time_s'], 'wall_time_s': results['wall_time_s'],
    }


def markdown(payload: dict) -> str:
    lines = ['# Robustness of the shipped models to a real camera', '',
             'Success and progress averaged over the tasks of each row; delta against the '
             'clean row of the same policy, tasks and seeds (bench/bench_robustness.py).', '',
             '| policy | row | fusion | success | delta | progress | delta | episodes |',
             '|---|---|---|---:|---:|---:|---:|---:|']
    for policy, rows in payload.get('results', {}).items():
        clean = rows.get(CLEAN)
        for name, row in rows.items():
            delta_s = delta_p = ''
            if clean is not None and name != CLEAN and clean['base_seed'] == row['base_seed'] \
                    and clean['episodes_per_task'] == row['episodes_per_task'] \
                    and set(clean['tasks']) == set(row['tasks']):
                delta_s = f'{100 * (row["success_rate"] - clean["success_rate"]):+.1f}'
                delta_p = f'{100 * (row["mean_progress"] - clean["mean_progress"]):+.1f}'
            episodes = sum(t['episodes'] for t in row['tasks'].values())
            lines.append(f'| {policy} | {name} | {row["fusion"]} | '
                         f'{100 * row["success_rate"]:.1f} % | {delta_s} | '
                         f'{100 * row["mean_progress"]:.1f} % | {delta_p} | {episodes} |')
    return '\n'.join(lines) + '\n'


@contextlib.contextmanager
def _locked(path: Path):
    """Hold an exclusive lock file beside `path` (for processes sharing the results)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lock_path = path.with_name(f'.{path.name}.lock')
    with open(lock_path, 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def store(path: Path, policy: str, row_key: str, summary: dict, command: str) -> None:
    """Add one row to the results file (re-read under a lock, so processes can share it)."""
    with _locked(path):
        payload = json.loads(path.read_text()) if path.is_file() else {}
        payload.setdefault('results', {}).setdefault(policy, {})[row_key] = summary
        payload.setdefault('commands', [])
        if command not in payload['commands']:
            payload['commands'].append(command)
        atomic_write_json(path, payload)
        atomic_write_bytes(path.with_suffix('.md'), markdown(payload).encode())


def merge_rows(first: dict, second: dict) -> dict:
    """One row from two parts run on disjoint tasks with the same seeds and episodes."""
    for key in ('row', 'fusion', 'sensor_model', 'episodes_per_task', 'base_seed'):
        if first[key] != second[key]:
            raise ValueError(f'cannot merge rows that differ in {key}: {first[key]!r} and '
                             f'{second[key]!r}')
    shared = sorted(set(first['tasks']) & set(second['tasks']))
    if shared:
        raise ValueError(f'cannot merge rows that both hold tasks {shared}')
    tasks = {**first['tasks'], **second['tasks']}
    merged = dict(first, tasks=dict(sorted(tasks.items())))
    merged['success_rate'] = sum(t['success_rate'] for t in tasks.values()) / len(tasks)
    merged['mean_progress'] = sum(t['mean_progress'] for t in tasks.values()) / len(tasks)
    merged['wall_time_s'] = first['wall_time_s'] + second['wall_time_s']
    merged['commit'] = first.get('commit') if first.get('commit') == second.get('commit') \
        else f'{first.get("commit")} and {second.get("commit")}'
    merged['planning_time_s'] = {'parts': [first['planning_time_s'],
                                           second['planning_time_s']]}
    return merged


def merge(paths, output: Path) -> int:
    """Join part files (and `output` itself, if it exists) row by row into `output`."""
    payload = json.loads(output.read_text()) if output.is_file() else {}
    for path in paths:
        try:
            part = read_json(path)
        except ValueError as error:
            return refuse(error)
        for policy, rows in part.get('results', {}).items():
            target = payload.setdefault('results', {}).setdefault(policy, {})
            for key, row in rows.items():
                try:
                    target[key] = merge_rows(target[key], row) if key in target else row
                except ValueError as error:
                    return refuse(f'{path}: {policy} {key}: {error}')
        for command in part.get('commands', []):
            payload.setdefault('commands', []).append(command)
    with _locked(output):
        atomic_write_json(output, payload)
        atomic_write_bytes(output.with_suffix('.md'), markdown(payload).encode())
    print(markdown(payload), end='')
    return 0


def _refine(world: SimWorld, spec, base_seed: int) -> list:
    """Refine the world's calibration on the first test scene of `spec` (blocks in view of
    every camera); the self-check's messages, which say what was changed."""
    world.reset(spec, scene_rng(spec.name, episode_seed('test', 0, base_seed)))
    checks = world.refine_calibration()
    for check in checks:
        print(f'calibration: {check.message}', file=sys.stderr)
    return [{'camera': check.camera, 'level': check.level, 'message': check.message}
            for check in checks]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--policies', nargs='+', default=['tvf-small', 'tvf-large'],
                        choices=POLICIES)
    parser.add_argument('--rows', nargs='+', default=[CLEAN, 'd4xx_combined'],
                        help=f"sensor model profiles, '{CLEAN}' for exact images")
    parser.add_argument('--tasks', nargs='+', default=['unseen'])
    parser.add_argument('--episodes', type=int, default=10, help='test episodes per task')
    parser.add_argument('--seed', type=int, default=0, help='base seed of the test seeds')
    parser.add_argument('--sensor-seed', type=int, default=None,
                        help="sensor model seed (default: each profile's)")
    parser.add_argument('--temporal-frames', type=int, default=None,
                        help='frames of the temporal filter per observation of a perturbed '
                             "row (default: perception.yaml's); rows with more than one are "
                             "keyed 'ROW (N frames)'")
    parser.add_argument('--refine-calibration', action='store_true',
                        help='refine the calibration first, as an operator does at bring-up: '
                             "the self-check and refinement on the first task's first scene "
                             "(SimWorld.refine_calibration); rows keyed 'ROW (refined)'")
    parser.add_argument('--exact-fusion', action='store_true',
                        help='fuse with the exact max-height fusion instead of the robust one')
    parser.add_argument('--align-to-goal', action=argparse.BooleanOptionalAction,
                        default=ALIGN_TO_GOAL,
                        help="align each action to the maps' blocks (search.goal_alignment, "
                             "the default); rows without it keyed 'ROW (not aligned)'")
    parser.add_argument('--gctn', type=Path, default=DEFAULT_GCTN)
    parser.add_argument('--vf', type=Path, default=DEFAULT_VF)
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument('--merge', type=Path, nargs='+', default=None,
                        help='join these part files into --output instead of running')
    args = parser.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.output)
    try:
        specs = resolve_tasks(args.tasks)
        known = set(sensor_model_profiles())
        unknown = sorted(set(args.rows) - known - {CLEAN})
        if unknown:
            raise ValueError(f'unknown rows {unknown}; known: {sorted(known)} and {CLEAN}')
        if args.episodes < 1:
            raise ValueError(f'--episodes must be >= 1, got {args.episodes}')
        temporal = load_temporal_filter()
        if args.temporal_frames is not None:
            temporal = replace(temporal, frames=args.temporal_frames)
        sensors = {row: None if row == CLEAN else
                   load_sensor_model_config(row, seed=args.sensor_seed) for row in args.rows}
    except ValueError as error:
        return refuse(error)
    commit = git_commit()
    command = 'bench/bench_robustness.py ' + ' '.join(sys.argv[1:] if argv is None else argv)
    with tqdm(total=len(args.policies) * len(args.rows) * len(specs) * args.episodes,
              unit='episode', file=sys.stderr) as progress:
        for policy_name in args.policies:
            for row in args.rows:
                started = time.monotonic()
                robust = None if args.exact_fusion else 'config'
                with SimWorld(sensor_model=sensors[row], robust=robust) as world:
                    world.temporal = temporal
                    policy = load_sim_policy(policy_name, world, gctn_path=args.gctn,
                                             vf_path=args.vf, align_to_goal=args.align_to_goal)
                    refinement = _refine(world, specs[0], args.seed) \
                        if args.refine_calibration else None
                    progress.set_description(f'{policy_name} {row}')
                    results = evaluate_policy(policy, specs, args.episodes, world,
                                              base_seed=args.seed, progress=progress)
                summary = _row_summary(results, row, args.exact_fusion, sensors[row], commit)
                frames = 1 if sensors[row] is None else temporal.frames
                summary['temporal_frames'] = frames
                if refinement is not None:
                    summary['calibration_refinement'] = refinement
                key = row + (f' ({frames} frames)' if frames > 1 else '') \
                    + (' (refined)' if args.refine_calibration else '') \
                    + (' (exact fusion)' if args.exact_fusion else '') \
                    + ('' if args.align_to_goal else ' (not aligned)')
                store(args.output, policy_name, key, summary, command)
                print(f'{policy_name} {key}: success {100 * summary["success_rate"]:.1f} %, '
                      f'progress {100 * summary["mean_progress"]:.1f} % '
                      f'({time.monotonic() - started:.0f} s)', file=sys.stderr)
    print(markdown(json.loads(args.output.read_text())), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
