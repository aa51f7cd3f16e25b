"""tvf-generate-demos: scripted-oracle demonstrations in the simulated world.

One episode file per accepted demo (tvf_planner.learning.dataset format). A rerun resumes: episodes
already on disk are kept when they pass read_episode's checks (a bad one is generated again),
seeds rejected before are skipped (they are listed in `<output>/<split>/<task>/rejected.json`;
an unreadable list is set aside with a warning and its seeds are tried again), so nothing is
generated twice. Temporary files that a killed run left under <output> are removed first.
"""

import argparse
import json
from pathlib import Path
import sys
import time
from typing import Dict, List, Sequence

from tqdm import tqdm

from tvf_perception.atomic_io import (atomic_write_json, check_output_dir, check_output_file,
                                      remove_stale_temp_files)
from tvf_planner.learning.dataset import (DatasetError, Episode, episode_path, episode_seed,
                                          EpisodeStep, read_episode, SPLITS, write_episode)
from tvf_sim_bridge.oracle_rollout import RANDOM_ACTIONS_PER_TRAINING_DEMO, run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.sensor_model import add_sensor_model_arguments, sensor_model_from_arguments
from tvf_sim_bridge.tasks import load_task, task_names, TaskSpec
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.world import SimWorld

# A task whose oracle fails this many seeds in a row is broken, not unlucky.
MAX_CONSECUTIVE_REJECTIONS = 50


def resolve_tasks(selectors: Sequence[str]) -> List[TaskSpec]:
    """Task names, spec file paths, or the groups 'train', 'unseen' and 'all'."""
    specs: List[TaskSpec] = []
    for selector in selectors:
        if selector in ('train', 'unseen'):
            specs.extend(load_task(name) for name in task_names(selector))
        elif selector == 'all':
            specs.extend(load_task(name) for name in task_names())
        else:
            specs.append(load_task(selector))
    names = [spec.name for spec in specs]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise ValueError(f'tasks given twice: {duplicates}')
    return specs


def _rejected_path(output: Path, split: str, task: str) -> Path:
    return output / split / task / 'rejected.json'


def _load_rejected(path: Path, warn=None) -> Dict[str, str]:
    """The seeds rejected before ({seed: reason}). An unreadable or malformed list is
    renamed to `rejected.json.bad` with a warning and counts as empty: its seeds are tried
    again (the oracle rejects them again; nothing is lost but time)."""
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
        if type(data) is not dict or not all(
                key.isdigit() and type(value) is str for key, value in data.items()):
            raise ValueError('expected a JSON object of seed: reason strings')
        return dict(data)
    except (OSError, ValueError, UnicodeDecodeError) as error:
        problem = ' '.join(str(error).split())[:120]
        aside = path.with_name(path.name + '.bad')
        try:
            path.replace(aside)
        except OSError as rename_error:
            raise ValueError(f'{path}: unreadable list of rejected seeds ({problem}), and it '
                             f'cannot be set aside ({rename_error.strerror})') from error
        message = (f'warning: {path}: unreadable list of rejected seeds ({problem}); moved '
                   f'to {aside.name}, its seeds will be tried again')
        if warn is None:
            print(message, file=sys.stderr)
        else:
            warn(message)
        return {}


def generate_task_demos(world: SimWorld, spec: TaskSpec, episodes: int, split: str,
                        base_seed: int, output: Path, progress: tqdm) -> Dict[str, int]:
    """Make sure `episodes` accepted demos of `spec` exist; returns counts for the summary."""
    random_actions = RANDOM_ACTIONS_PER_TRAINING_DEMO if split == 'train' else 0
    rejected_file = _rejected_path(output, split, spec.name)
    rejected = _load_rejected(rejected_file,
                              lambda text: progress.write(text, file=sys.stderr))
    counts = {'accepted': 0, 'existing': 0, 'rejected_now': 0, 'rejected_before': 0}
    index = 0
    consecutive_rejections = 0
    while counts['accepted'] + counts['existing'] < episodes:
        seed = episode_seed(split, index, base_seed)
        index += 1
        path = episode_path(output, spec.name, split, seed)
        if str(seed) in rejected:
            counts['rejected_before'] += 1
            continue
        if path.is_file():
            try:
                read_episode(path, world.workspace)
                counts['existing'] += 1
                progress.update(1)
                continue
            except DatasetError as error:
                progress.write(f'regenerating {error}')
        rollout = run_oracle_episode(world, spec, scene_rng(spec.name, seed), random_actions)
        if not rollout.score.success:
            rejected[str(seed)] = rollout.failure or (
                f'oracle reached progress {rollout.score.progress:.2f}')
            atomic_write_json(rejected_file, rejected)
            counts['rejected_now'] += 1
            consecutive_rejections += 1
            if consecutive_rejections >= MAX_CONSECUTIVE_REJECTIONS:
                raise RuntimeError(f'{spec.name}: {consecutive_rejections} seeds in a row failed; '
                                   f'last: {rejected[str(seed)]}')
            continue
        consecutive_rejections = 0
        steps = [EpisodeStep.from_action(action, world.workspace, is_random)
                 for action, is_random in zip(rollout.actions, rollout.is_random)]
        episode = Episode.from_observations(
            task=spec.name, split=split, seed=seed, source='oracle', workspace=world.workspace,
            observations=rollout.observations, steps=steps,
            info={'success': True, 'progress': float(rollout.score.progress),
                  'task_split': spec.split,
                  'block_poses': [p.tolist() for p in rollout.block_poses],
                  'target_poses': rollout.target_poses.tolist()})
        write_episode(output, episode)
        counts['accepted'] += 1
        progress.update(1)
    return counts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tvf-generate-demos', description=__doc__.split('\n')[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--tasks', nargs='+', default=['train'],
                        help="task names, spec files, or 'train' / 'unseen' / 'all'")
    parser.add_argument('--episodes', type=int, default=10, help='accepted demos per task')
    parser.add_argument('--split', choices=SPLITS, default='train',
                        help='train demos carry two random actions; test demos none')
    parser.add_argument('--seed', type=int, default=0, help='base seed (>= 0)')
    parser.add_argument('--output', type=Path, required=True, help='dataset root folder')
    add_sensor_model_arguments(parser)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        return refuse('--episodes must be >= 1 and --seed >= 0')
    try:
        specs = resolve_tasks(args.tasks)
        check_output_dir(args.output, '--output')
        check_output_file(args.output / args.split / 'summary.json', '--output summary')
        sensor_model = sensor_model_from_arguments(args)
    except ValueError as error:
        return refuse(error)
    for path in remove_stale_temp_files(args.output, recursive=True):
        print(f'removed {path}, left by a run that was killed', file=sys.stderr)
    started = time.monotonic()
    summary = {'split': args.split, 'base_seed': args.seed, 'episodes_per_task': args.episodes,
               'tasks': {}}
    with SimWorld(sensor_model=sensor_model) as world, tqdm(
            total=args.episodes * len(specs), unit='demo', desc='demos',
            file=sys.stderr) as progress:
        for spec in specs:
            progress.set_postfix_str(spec.name)
            try:
                summary['tasks'][spec.name] = generate_task_demos(
                    world, spec, args.episodes, args.split, args.seed, args.output, progress)
            except ValueError as error:
                return refuse(error)
    summary['wall_time_s'] = round(time.monotonic() - started, 2)
    summary['rejected_total'] = sum(t['rejected_now'] + t['rejected_before']
                                    for t in summary['tasks'].values())
    atomic_write_json(args.output / args.split / 'summary.json', summary)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
