"""The shipped models with GCTN, TVF-Small and TVF-Large on the test episodes of all tasks.

    .venv/bin/python bench/bench_evaluate.py [--gctn models/gctn.pt --vf models/vf.pt]
        [--policies gctn tvf-small tvf-large] [--tasks all] [--episodes 20] [--seed 0]
        [--output-dir bench/results] [--stem evaluation] [--execution carry]
        [--beam-width N] [--gamma G] [--overshoot-penalty P] [--[no-]goal-places]
        [--[no-]align-to-goal]
    .venv/bin/python bench/bench_evaluate.py --merge runs/a/evaluation.json runs/b/evaluation.json

Runs tvf-evaluate's loop (`evaluate_policy`) once per policy on the same test seeds and
writes bench/results/evaluation.json (results keyed by policy) and evaluation.md (one
table, a success % and a progress % column per policy, like the paper's). The policies
can run as separate processes (say `OMP_NUM_THREADS=1` for each, two on two cores), and so
can one policy's tasks (`--tasks train` beside `--tasks unseen`); `--merge` then joins
their result files into one evaluation.json and table.
"""

import argparse
import dataclasses
from pathlib import Path
import sys
import time

from tqdm import tqdm

from tvf_planner.learning.train import git_commit
from tvf_planner.search.goal_alignment import ALIGN_TO_GOAL
from tvf_planner.search.policies import POLICY_NAMES, TvfPolicy
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.tools.cli import read_json, refuse
from tvf_sim_bridge.tools.evaluate import (combine_task_results, DEFAULT_GCTN, DEFAULT_VF,
                                           evaluate_policy, EXECUTIONS, results_markdown,
                                           write_results)
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SimWorld

POLICIES = ('gctn', 'tvf-small', 'tvf-large')


# SearchConfig fields a validation run may change, each an option --field-name.
SEARCH_OPTIONS = {
    'alpha': (float, "the proposals' threshold"),
    'height_weight': (float, "weight of height in the value's L1"),
    'prior_weight': (float, "weight of GCTN's log prior in the value"),
    'min_separation_px': (float, 'proposals closer than this to a better one are dropped'),
    'beam_width': (int, 'expand only this many best nodes per depth'),
    'gamma': (float, "the value's discount per depth, gamma^(d - 1)"),
    'overshoot_penalty': (float, 'penalty of a place whose block would stand above the goal'),
    'goal_places': (bool, 'also propose the place the goal lacks a block at'),
}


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
    parser.add_argument('--stem', default='evaluation', help='name of the results files')
    for field_name, (kind, what) in SEARCH_OPTIONS.items():
        how = {'action': argparse.BooleanOptionalAction} if kind is bool else {'type': kind}
        parser.add_argument('--' + field_name.replace('_', '-'), default=None, **how,
                            help=f"TVF search: {what} (default: the variant's)")
    parser.add_argument('--align-to-goal', action=argparse.BooleanOptionalAction,
                        default=ALIGN_TO_GOAL,
                        help="align each action to the maps' blocks (search.goal_alignment; "
                             'on by default)')
    parser.add_argument('--execution', choices=EXECUTIONS, default='carry',
                        help="how actions run (tvf-evaluate --execution): 'carry' or 'arm'")
    parser.add_argument('--merge', type=Path, nargs='+', default=None,
                        help='join these results files (of separate runs) instead of running')
    args = parser.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.output_dir, args.stem)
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
        return refuse(error)
    started = time.monotonic()
    code_commit = git_commit()  # the code this process runs, whatever lands meanwhile
    results = {}
    with SimWorld(with_robot=args.execution == 'arm') as world, tqdm(
            total=len(args.policies) * len(specs) * args.episodes, unit='episode',
            file=sys.stderr) as progress:
        for name in args.policies:
            policy = load_sim_policy(name, world, gctn_path=args.gctn, vf_path=args.vf,
                                     align_to_goal=args.align_to_goal)
            changes = {key: getattr(args, key) for key in SEARCH_OPTIONS
                       if getattr(args, key) is not None}
            if changes and isinstance(policy, TvfPolicy):
                policy.config = dataclasses.replace(policy.config, **changes)
            progress.set_description(name)
            results[name] = evaluate_policy(policy, specs, args.episodes, world,
                                            base_seed=args.seed, progress=progress,
                                            execution=args.execution)
            results[name]['checkpoints'] = {'gctn': str(args.gctn), 'vf': str(args.vf)}
            results[name]['code_commit'] = code_commit
            results[name]['align_to_goal'] = args.align_to_goal
            if isinstance(policy, TvfPolicy):
                results[name]['search_config'] = dataclasses.asdict(policy.config)
            elif hasattr(policy, 'refine_rotation'):
                results[name]['refine_rotation'] = policy.refine_rotation
    json_path, md_path = write_results(args.output_dir, results, stem=args.stem)
    print(results_markdown(results), end='')
    print(f'wrote {json_path} and {md_path} in {time.monotonic() - started:.0f} s',
          file=sys.stderr)
    return 0


def merge(paths, output_dir: Path, stem: str) -> int:
    """Join result files written by this script (keyed by policy, or one policy's results
    as evaluate_policy returns them) into one. A policy in two files must have been run on
    disjoint tasks with the same settings; its tasks are then combined
    (`combine_task_results`)."""
    results = {}
    for path in paths:
        try:
            loaded = read_json(path, 'results file')
        except ValueError as error:
            return refuse(error)
        by_policy = {loaded['policy']: loaded} if 'policy' in loaded else loaded
        for name, value in by_policy.items():
            if name in results:
                try:
                    value = combine_task_results(results[name], value)
                except ValueError as error:
                    return refuse(f'policy {name} in {path}: {error}')
            results[name] = value
    json_path, md_path = write_results(output_dir, results, stem=stem)
    print(results_markdown(results), end='')
    print(f'wrote {json_path} and {md_path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
