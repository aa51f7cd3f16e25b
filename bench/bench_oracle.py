"""Oracle success and progress over the test seeds of every task.

    .venv/bin/python bench/bench_oracle.py [--episodes 20] [--output bench/results/oracle.json]

Uses the seeds tvf-evaluate uses (dataset.episode_seed('test', i)), no random actions, one
action per block. Observations are not rendered: the oracle reads the true block poses.
"""

import argparse
from pathlib import Path
import sys
import time

from tqdm import tqdm

from tvf_perception.atomic_io import atomic_write_json
from tvf_planner.learning.dataset import episode_seed
from tvf_sim_bridge.oracle_rollout import run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.tasks import load_task, task_names
from tvf_sim_bridge.world import SimWorld


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--episodes', type=int, default=20)
    parser.add_argument('--tasks', nargs='+', default=None)
    parser.add_argument('--output', type=Path, default=Path('bench/results/oracle.json'))
    args = parser.parse_args(argv)
    names = args.tasks or task_names()
    results = {}
    started = time.monotonic()
    with SimWorld(with_robot=False) as world:
        for name in tqdm(names, desc='tasks', file=sys.stderr):
            spec = load_task(name)
            successes, progress, failures = 0, 0.0, []
            for index in range(args.episodes):
                seed = episode_seed('test', index)
                rollout = run_oracle_episode(world, spec, scene_rng(name, seed), observe=False)
                successes += rollout.score.success
                progress += rollout.score.progress
                if not rollout.score.success:
                    failures.append({'seed': seed, 'progress': rollout.score.progress,
                                     'why': rollout.failure})
            results[name] = {'split': spec.split, 'episodes': args.episodes,
                             'success_rate': successes / args.episodes,
                             'mean_progress': progress / args.episodes, 'failures': failures}
    report = {'episodes_per_task': args.episodes, 'wall_time_s': time.monotonic() - started,
              'tasks': results,
              'min_success_rate': min(r['success_rate'] for r in results.values())}
    atomic_write_json(args.output, report)
    print('| task | split | success % | progress % |\n|---|---|---|---|')
    for name, r in results.items():
        print(f'| {name} | {r["split"]} | {100 * r["success_rate"]:.0f} | '
              f'{100 * r["mean_progress"]:.0f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
