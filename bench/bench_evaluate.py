"""The shipped models with GCTN, TVF-Small and TVF-Large on the test episodes of all tasks.

    .venv/bin/python bench/bench_evaluate.py [--gctn models/gctn.pt --vf models/vf.pt]
        [--policies gctn tvf-small tvf-large] [--tasks all] [--episodes 20] [--seed 0]
        [--output-dir bench/results]

Runs tvf-evaluate's loop (`evaluate_policy`) once per policy on the same test seeds and
writes bench/results/evaluation.json (results keyed by policy) and evaluation.md (one
table, a success % and a progress % column per policy, like the paper's).
"""

import argparse
from pathlib import Path
import sys
import time

from tqdm import tqdm

from tvf_planner.evaluate import (DEFAULT_GCTN, DEFAULT_VF, evaluate_policy, results_markdown,
                                  write_results)
from tvf_planner.generate_demos import resolve_tasks
from tvf_planner.policies import load_policy, POLICY_NAMES
from tvf_sim_bridge.world import SimWorld

POLICIES = ('gctn', 'tvf-small', 'tvf-large')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--gctn', type=Path, default=DEFAULT_GCTN)
    parser.add_argument('--vf', type=Path, default=DEFAULT_VF)
    parser.add_argument('--policies', nargs='+', default=list(POLICIES),
                        choices=[name for name in POLICY_NAMES if name != 'tvf'])
    parser.add_argument('--tasks', nargs='+', default=['all'])
    parser.add_argument('--episodes', type=int, default=20)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--output-dir', type=Path, default=Path('bench/results'))
    args = parser.parse_args(argv)
    needed = set()
    for name in args.policies:
        needed |= {'oracle': set(), 'gctn': {args.gctn}}.get(name, {args.gctn, args.vf})
    missing = sorted(str(path) for path in needed if not path.is_file())
    if missing:
        print(f'error: missing checkpoint(s) {missing}: train GCTN and the foresight model '
              f'first (tvf-train), or pass --gctn / --vf', file=sys.stderr)
        return 2
    try:
        specs = resolve_tasks(args.tasks)
    except ValueError as error:
        print(f'error: {error}', file=sys.stderr)
        return 2
    started = time.monotonic()
    results = {}
    with SimWorld(with_robot=False) as world, tqdm(
            total=len(args.policies) * len(specs) * args.episodes, unit='episode',
            file=sys.stderr) as progress:
        for name in args.policies:
            policy = load_policy(name, gctn_path=args.gctn, vf_path=args.vf, world=world)
            progress.set_description(name)
            results[name] = evaluate_policy(policy, specs, args.episodes, world,
                                            base_seed=args.seed, progress=progress)
            results[name]['checkpoints'] = {'gctn': str(args.gctn), 'vf': str(args.vf)}
    json_path, md_path = write_results(args.output_dir, results, stem='evaluation')
    print(results_markdown(results), end='')
    print(f'wrote {json_path} and {md_path} in {time.monotonic() - started:.0f} s',
          file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
