"""Where the policies lose their episodes, and whether more steps would win them back.

    .venv/bin/python bench/diagnose_lost_episodes.py [--policy tvf-small] [--tasks unseen]
        [--episodes 5] [--seed 1000] [--extra-steps-per-block 1] [--[no-]refine-rotation]
        [--[no-]align-to-goal]
        [--output bench/results/lost_episodes_tvf-small.json]

Runs the policy ROS-free (carry execution, as tvf-evaluate does by default) on `--episodes`
seeds per task from base `--seed` (by default a validation base, disjoint from the test
seeds of base 0; `--seed 0` reads the tables' own episodes), for the paper's budget of one
step per block and then `--extra-steps-per-block` more per block, never stopping early
(the simulator's score is read after every step, never acted on). Per step it records
which block moved and how far it landed from its nearest target: distance in the plane
(mm), height (mm) and yaw modulo the cube's 90 degrees (deg), against the success
tolerances (1 cm, 5 mm, 15 degrees), so that a lost episode names the step and the
tolerance that lost it.

Summary: success with the paper's budget, success at the end of the extra steps, success
at any step (what a perfect goal test would stop on), structures built and then broken by
the extra steps, success where the product protocol's planner would have stopped (before
the first step that moves nothing, planning_loop.moves_nothing; recorded per step, never
acted on), and the lost episodes by the first tolerance a placed block missed.
Writes JSON and the same name with .md, atomically.
"""

import argparse
import math
from pathlib import Path
import sys
from typing import Any, Dict, List

import numpy as np
from tqdm import tqdm

from tvf_perception.atomic_io import atomic_write_results
from tvf_perception.workspace import XY_TOLERANCE_M, YAW_TOLERANCE_RAD, Z_TOLERANCE_M
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.models.shipped import default_gctn_path, default_vf_path
from tvf_planner.runtime.planning_loop import moves_nothing, tip_heights
from tvf_planner.search.goal_alignment import ALIGN_TO_GOAL
from tvf_planner.search.policies import NoActionError, POLICY_NAMES
from tvf_planner.search.proposals import REFINE_ROTATION
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.tools.evaluate import oracle_goal
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SimWorld

DEFAULT_OUTPUT = Path('bench/results/lost_episodes.json')
_QUARTER_TURN = math.pi / 2


def placement_error(block, targets: np.ndarray) -> Dict[str, float]:
    """How far a block pose (x, y, z, yaw) lies from its nearest target (in the plane, with
    height differences weighted as 10 times a plane distance so that a block is compared
    with the target of its own layer): xy_mm, z_mm and yaw_deg (signed, modulo 90 degrees,
    in [-45, 45))."""
    block = np.asarray(block, dtype=np.float64)
    distance = np.hypot(targets[:, 0] - block[0], targets[:, 1] - block[1]) \
        + 10.0 * np.abs(targets[:, 2] - block[2])
    target = targets[int(np.argmin(distance))]
    yaw = (block[3] - target[3] + _QUARTER_TURN / 2) % _QUARTER_TURN - _QUARTER_TURN / 2
    return {'xy_mm': 1000.0 * float(math.hypot(block[0] - target[0], block[1] - target[1])),
            'z_mm': 1000.0 * float(block[2] - target[2]), 'yaw_deg': math.degrees(yaw)}


def missed_tolerance(error: Dict[str, float]) -> str:
    """The first success tolerance a placement error misses ('' when within all)."""
    if error['xy_mm'] > 1000.0 * XY_TOLERANCE_M:
        return 'xy'
    if abs(error['z_mm']) > 1000.0 * Z_TOLERANCE_M:
        return 'z'
    if abs(error['yaw_deg']) > math.degrees(YAW_TOLERANCE_RAD):
        return 'yaw'
    return ''


def run_episode(policy, world: SimWorld, spec, seed: int, goal, steps: int) -> Dict[str, Any]:
    world.reset(spec, scene_rng(spec.name, seed))
    policy.reset()
    targets = world.target_poses()
    records: List[Dict[str, Any]] = []
    for step in range(steps):
        before = world.block_poses()
        try:
            observation = world.observe().observation
            plan = policy.select_action(observation, goal)
        except NoActionError as error:
            records.append({'step': step, 'no_action': str(error)})
            break
        pick_top = tip_heights(observation.height_m, plan.action, world.workspace).pick_m
        no_op = moves_nothing(plan.action, pick_top, picked_at_centre=plan.info.get(
            'alignment', {}).get('pick') == 'aligned')
        world.pick_and_place(plan.action)
        after = world.block_poses()
        moved = int(np.argmax(np.linalg.norm(after[:, :3] - before[:, :3], axis=1)))
        error = placement_error(after[moved], targets)
        score = world.score()
        records.append({'step': step, 'block': moved, **error,
                        'missed': missed_tolerance(error),
                        'rotation_deg': math.degrees(plan.action.place.yaw
                                                     - plan.action.pick.yaw),
                        'success': bool(score.success), 'progress': float(score.progress),
                        'moves_nothing': no_op})
    successes = [r.get('success', False) for r in records]
    first = next((i + 1 for i, s in enumerate(successes) if s), None)
    # The product protocol's planner would not send the first step that moves nothing:
    # its outcome is the state before that step.
    stop = next((i for i, r in enumerate(records) if r.get('moves_nothing')), len(records))
    return {'seed': seed, 'num_blocks': spec.num_blocks, 'steps': records,
            'first_success_step': first,
            'paper_success': first is not None and first <= spec.num_blocks,
            'final_success': bool(successes[-1]) if successes else False,
            'broken_after_built': first is not None and not all(successes[first - 1:]),
            'no_op_stop_step': stop if stop < len(records) else None,
            'no_op_stop_success': bool(successes[stop - 1]) if stop > 0 else False}


def summary(episodes: List[Dict[str, Any]]) -> Dict[str, Any]:
    lost = [e for e in episodes if not e['paper_success']]
    causes: Dict[str, int] = {}
    for episode in lost:
        within_budget = episode['steps'][:episode['num_blocks']]
        cause = next((r['missed'] for r in within_budget if r.get('missed')), 'none missed')
        causes[cause] = causes.get(cause, 0) + 1
    placed = [r for e in episodes for r in e['steps'][:e['num_blocks']] if 'yaw_deg' in r]
    yaw = np.array([r['yaw_deg'] for r in placed]) if placed else np.zeros(0)
    return {'episodes': len(episodes),
            'paper_success_rate': float(np.mean([e['paper_success'] for e in episodes])),
            'final_success_rate': float(np.mean([e['final_success'] for e in episodes])),
            'no_op_stop_success_rate': float(np.mean([e['no_op_stop_success']
                                                      for e in episodes])),
            'no_op_stops': sum(e['no_op_stop_step'] is not None for e in episodes),
            'any_step_success_rate': float(np.mean([e['first_success_step'] is not None
                                                    for e in episodes])),
            'broken_after_built': sum(e['broken_after_built'] for e in episodes),
            'lost_by_first_missed_tolerance': causes,
            'yaw_error_deg': {'placements': int(yaw.size),
                              'mean': float(yaw.mean()) if yaw.size else None,
                              'median_abs': float(np.median(np.abs(yaw))) if yaw.size else None,
                              'p90_abs': float(np.percentile(np.abs(yaw), 90))
                              if yaw.size else None}}


def seeds_kind(base_seed: int) -> str:
    """What the seeds from `base_seed` are for: base 0 gives the test seeds of the
    results tables (docs/results.md), any other base is a validation set."""
    return "the results tables' test seeds" if base_seed == 0 else 'validation'


def markdown(payload: Dict[str, Any]) -> str:
    refined = ', rotation refined' if payload.get('refine_rotation') else ''
    lines = [f'# Lost episodes of {payload["policy"]}{refined}: paper budget and '
             f'{payload["extra_steps_per_block"]} extra step(s) per block',
             '', f'{payload["episodes_per_task"]} seeds per task from base {payload["seed"]} '
             f'({seeds_kind(payload["seed"])}), carry execution; never stopped early.', '',
             '| task | paper % | after extra steps % | at any step % | built then broken | '
             'stopped on a no-op % (stops) | lost by (first missed tolerance) |',
             '|---|---:|---:|---:|---:|---:|---|']
    for name, row in list(payload['tasks'].items()) + [('**all**', payload['all'])]:
        lost_by = sorted(row['lost_by_first_missed_tolerance'].items())
        causes = ', '.join(f'{cause} {count}' for cause, count in lost_by) or '-'
        lines.append(f'| {name} | {100 * row["paper_success_rate"]:.1f} | '
                     f'{100 * row["final_success_rate"]:.1f} | '
                     f'{100 * row["any_step_success_rate"]:.1f} | {row["broken_after_built"]} '
                     f'| {100 * row["no_op_stop_success_rate"]:.1f} ({row["no_op_stops"]}) '
                     f'| {causes} |')
    yaw = payload['all']['yaw_error_deg']
    if yaw['placements']:
        lines += ['', f'Yaw of each placed block against its target (modulo 90 deg), '
                      f'{yaw["placements"]} placements within the paper budget: mean '
                      f'{yaw["mean"]:+.1f} deg, median |error| {yaw["median_abs"]:.1f} deg, '
                      f'p90 {yaw["p90_abs"]:.1f} deg (tolerance 15 deg; the rotation bins '
                      f'are 10 deg apart).']
    return '\n'.join(lines) + '\n'


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--policy', default='tvf-small',
                        choices=[name for name in POLICY_NAMES if name not in ('tvf', 'oracle')])
    parser.add_argument('--tasks', nargs='+', default=['unseen'])
    parser.add_argument('--episodes', type=int, default=5)
    parser.add_argument('--seed', type=int, default=1000, help='base seed (validation)')
    parser.add_argument('--extra-steps-per-block', type=int, default=1)
    parser.add_argument('--refine-rotation', action=argparse.BooleanOptionalAction,
                        default=REFINE_ROTATION,
                        help="place at the sub-bin peak of GCTN's rotation values (default)")
    parser.add_argument('--align-to-goal', action=argparse.BooleanOptionalAction,
                        default=ALIGN_TO_GOAL,
                        help="align each action to the maps' blocks (search.goal_alignment)")
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes < 1 or args.seed < 0 or args.extra_steps_per_block < 0:
        return refuse(ValueError('--episodes must be >= 1, --seed and '
                                 '--extra-steps-per-block >= 0'))
    if args.output.suffix != '.json':
        return refuse(ValueError(f'--output must name a .json file, got {args.output}'))
    try:
        specs = resolve_tasks(args.tasks)
    except ValueError as error:
        return refuse(error)
    tasks: Dict[str, Any] = {}
    everything: List[Dict[str, Any]] = []
    with SimWorld(with_robot=False) as world, \
            tqdm(total=len(specs) * args.episodes, unit='episode', file=sys.stderr) as bar:
        policy = load_sim_policy(args.policy, world, gctn_path=default_gctn_path(),
                                 vf_path=default_vf_path(),
                                 refine_rotation=args.refine_rotation,
                                 align_to_goal=args.align_to_goal)
        for spec in specs:
            episodes, index = [], 0
            while len(episodes) < args.episodes:
                seed = episode_seed('test', index, args.seed)
                index += 1
                goal, _ = oracle_goal(world, spec, seed)
                if goal is None:
                    continue
                steps = spec.num_blocks * (1 + args.extra_steps_per_block)
                episodes.append(run_episode(policy, world, spec, seed, goal, steps))
                bar.update(1)
            tasks[spec.name] = dict(summary(episodes), episodes_detail=episodes)
            everything += episodes
    payload = {'policy': args.policy, 'episodes_per_task': args.episodes, 'seed': args.seed,
               'extra_steps_per_block': args.extra_steps_per_block, 'execution': 'carry',
               'align_to_goal': bool(args.align_to_goal),
               'refine_rotation': args.refine_rotation,
               'tasks': tasks, 'all': summary(everything)}
    text = markdown(payload)
    markdown_path = atomic_write_results(args.output, payload, text)
    print(text, end='')
    print(f'wrote {args.output} and {markdown_path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
