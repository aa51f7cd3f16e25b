"""How well the goal alignment reads the goal's blocks off the goal maps, against the truth.

    .venv/bin/python bench/diagnose_goal_blocks.py [--tasks unseen] [--scenes 3]
        [--seed 1000] [--rows clean d4xx_combined] [--output bench/results/goal_blocks.json]

For each task and scene (test seeds from `--seed`, a validation base disjoint from the test
seeds 0..) the oracle builds the goal and SimWorld.observe() maps it, exactly (`clean`) or
through a sensor model profile with its temporal frames. At every target block's centre
pixel the alignment reads the goal's block as `align_to_goal` does
(`goal_alignment.goal_block_pose`: a single block top, else the patch of merged tops read as
a block grid). Per task and row: how many targets each way found,
the distance of what was found from the target's centre (median, p90, max, mm), and the
reasons of the targets found neither way.

Writes JSON and a Markdown table beside it.
"""

import argparse
from collections import Counter
import math
from pathlib import Path
import sys

import numpy as np

from tvf_perception.atomic_io import atomic_write_results
from tvf_perception.temporal_filter import load_temporal_filter
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.learning.train import git_commit
from tvf_planner.search.goal_alignment import goal_block_pose
from tvf_sim_bridge.sensor_model import load_sensor_model_config
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.tools.evaluate import oracle_goal
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SimWorld

DEFAULT_OUTPUT = Path(__file__).resolve().parent / 'results' / 'goal_blocks.json'
CLEAN = 'clean'


def read_targets(world: SimWorld, goal) -> list:
    """Per target of the built goal: how its block was read ('single', 'grid' or None),
    the distance from the target's centre (m) and the reasons when not read."""
    found = []
    workspace = world.workspace
    for target in world.target_poses():
        row, col = workspace.world_to_pixel(target[0], target[1])
        pose, how, reason = goal_block_pose(goal.height_m, workspace, row, col)
        error = None if pose is None else math.hypot(pose.x - target[0], pose.y - target[1])
        found.append({'how': how or None, 'error_m': error, 'reason': reason})
    return found


def summary(found: list) -> dict:
    errors = np.array([f['error_m'] for f in found if f['error_m'] is not None])
    counts = Counter(f['how'] or 'none' for f in found)
    stats = {} if errors.size == 0 else {
        'median_mm': float(1000 * np.median(errors)),
        'p90_mm': float(1000 * np.percentile(errors, 90)),
        'max_mm': float(1000 * errors.max())}
    # A reason's numbers differ per target: count its words.
    reasons = Counter(' '.join(w for w in f['reason'].split() if not w[0].isdigit())
                      for f in found if f['how'] is None)
    return {'targets': len(found), 'single': counts['single'], 'grid': counts['grid'],
            'none': counts['none'], **stats, 'reasons': dict(reasons)}


def markdown(payload: dict) -> str:
    lines = ["# The goal's blocks as the alignment reads them", '',
             'Per task and camera row: targets read as a single block top, as a block of a '
             'merged patch read as a grid, and not read; the distance of what was read from '
             'the target (bench/diagnose_goal_blocks.py).', '',
             '| row | task | targets | single | grid | none | median mm | p90 mm | max mm |',
             '|---|---|---:|---:|---:|---:|---:|---:|---:|']
    for row, tasks in payload['rows'].items():
        for task, s in tasks.items():
            numbers = ' | '.join(f'{s[k]:.1f}' if k in s else '' for k in
                                 ('median_mm', 'p90_mm', 'max_mm'))
            lines.append(f'| {row} | {task} | {s["targets"]} | {s["single"]} | {s["grid"]} | '
                         f'{s["none"]} | {numbers} |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--tasks', nargs='+', default=['unseen'])
    parser.add_argument('--scenes', type=int, default=3, help='scenes per task')
    parser.add_argument('--seed', type=int, default=1000, help='base seed of the scenes')
    parser.add_argument('--rows', nargs='+', default=[CLEAN, 'd4xx_combined'],
                        help=f"sensor model profiles, '{CLEAN}' for exact images")
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args(argv)
    try:
        if args.scenes < 1:
            raise ValueError(f'--scenes must be >= 1, got {args.scenes}')
        specs = resolve_tasks(args.tasks)
        sensors = {row: None if row == CLEAN else load_sensor_model_config(row)
                   for row in args.rows}
    except ValueError as error:
        return refuse(error)
    payload = {'commit': git_commit(), 'seed': args.seed, 'scenes': args.scenes,
               'command': 'bench/diagnose_goal_blocks.py ' + ' '.join(
                   sys.argv[1:] if argv is None else argv), 'rows': {}}
    for row, sensor in sensors.items():
        with SimWorld(sensor_model=sensor, robust='config') as world:
            world.temporal = load_temporal_filter()
            for spec in specs:
                found = []
                for scene in range(args.scenes):
                    goal, _ = oracle_goal(world, spec, episode_seed('test', scene, args.seed))
                    if goal is not None:
                        found += read_targets(world, goal)
                payload['rows'].setdefault(row, {})[spec.name] = summary(found)
                print(f'{row} {spec.name}: {summary(found)}', file=sys.stderr)
    atomic_write_results(args.output, payload, markdown(payload))
    print(markdown(payload), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
