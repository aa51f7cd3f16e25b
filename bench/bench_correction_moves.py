"""Validation: would moves beyond one per block rebuild more structures? (ROS-free)

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_correction_moves.py [--policy tvf-large]
        [--tasks unseen] [--episodes 5] [--seed 1000]
        [--output bench/results/validation_correction.json]

Each episode runs the paper's protocol (one step per block, carry execution), then goes on
while the map is still far from the goal: up to twice the blocks in all, stopping once the
tolerant goal test (1 cm match radius, at most 6 differing pixels: the test that says
"reached" for 277 of 280 rebuilt structures, docs/graph_results.md) finds the map near the
goal, or the strict one finds it reached. Success is scored on the final scene, as the
graph scores it. Validation seeds (base 1000) only: the product protocol is chosen on them.
Writes the JSON (every episode's per-step map difference and progress) and a Markdown
table beside it.
"""

import argparse
from pathlib import Path
import sys
from typing import Any, Dict, List

import numpy as np

from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.learning.train import git_commit
from tvf_planner.runtime.planning_loop import goal_difference, goal_reached, GoalTest
from tvf_planner.search.policies import NoActionError
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.tools.evaluate import (DEFAULT_GCTN, DEFAULT_VF, execute_by_carry,
                                           oracle_goal)
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SimWorld

NEAR_TOLERANCE_M = 0.01
NEAR_MAX_PIXELS = 6


def run_episode(policy, world: SimWorld, spec, seed: int, goal, near: GoalTest
                ) -> Dict[str, Any]:
    """One episode: the paper's steps, then correction moves while far from the goal."""
    world.reset(spec, scene_rng(spec.name, seed))
    policy.reset()
    blocks = spec.num_blocks
    record: Dict[str, Any] = {'task': spec.name, 'seed': seed, 'steps': [], 'stop': 'limit'}
    for step in range(2 * blocks):
        observation = world.observe().observation
        differing = int(np.count_nonzero(goal_difference(observation, goal, near)))
        score = world.score()
        if step == blocks:
            record['paper_success'] = bool(score.success)
        if step >= blocks and (goal_reached(observation, goal) or
                               differing <= near.max_pixels):
            record['stop'] = 'near the goal'
            break
        record['steps'].append({'differing_pixels': differing,
                                'progress_before': float(score.progress)})
        try:
            plan = policy.select_action(observation, goal)
        except NoActionError as error:
            record['stop'] = f'no action: {error}'
            break
        execute_by_carry(world, observation, plan.action)
    score = world.score()
    record.setdefault('paper_success', bool(score.success))
    record.update(success=bool(score.success), progress=float(score.progress))
    return record


def correction_markdown(episodes: List[Dict[str, Any]], settings: Dict[str, Any]) -> str:
    tasks = sorted({episode['task'] for episode in episodes})
    lines = ['| task | episodes | paper protocol built | with correction moves built | '
             'episodes with correction moves |', '|---|---:|---:|---:|---:|']
    for task in tasks + ['all']:
        rows = [e for e in episodes if task in ('all', e['task'])]
        extra = sum(len(e['steps']) > e['blocks'] for e in rows)
        name = '**all**' if task == 'all' else task
        lines.append(f'| {name} | {len(rows)} | {sum(e["paper_success"] for e in rows)} | '
                     f'{sum(e["success"] for e in rows)} | {extra} |')
    lines += ['', f'Policy {settings["policy"]}, {settings["episodes"]} validation episodes '
              f'per task from base seed {settings["seed"]}, carry execution; code '
              f'{settings["code_commit"]}.']
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--policy', default='tvf-large')
    parser.add_argument('--tasks', nargs='+', default=['unseen'])
    parser.add_argument('--episodes', type=int, default=5)
    parser.add_argument('--seed', type=int, default=1000)
    parser.add_argument('--output', type=Path,
                        default=Path('bench/results/validation_correction.json'))
    args = parser.parse_args(argv)
    episodes = []
    with SimWorld() as world:
        policy = load_sim_policy(args.policy, world, gctn_path=DEFAULT_GCTN, vf_path=DEFAULT_VF)
        near = GoalTest.for_workspace(world.workspace, NEAR_TOLERANCE_M,
                                      max_pixels=NEAR_MAX_PIXELS)
        for spec in resolve_tasks(args.tasks):
            for index in range(args.episodes):
                seed = episode_seed('test', index, args.seed)
                goal, why = oracle_goal(world, spec, seed)
                if goal is None:
                    print(f'{spec.name} seed {seed} skipped: {why}', file=sys.stderr)
                    continue
                record = dict(run_episode(policy, world, spec, seed, goal, near),
                              blocks=spec.num_blocks)
                episodes.append(record)
                print(f'{spec.name} seed {seed}: paper {record["paper_success"]}, with '
                      f'corrections {record["success"]} ({len(record["steps"])} steps, '
                      f'{record["stop"]})', file=sys.stderr)
    settings = {'policy': args.policy, 'episodes': args.episodes, 'seed': args.seed,
                'code_commit': git_commit()}
    atomic_write_json(args.output, {**settings, 'episodes': episodes})
    table = correction_markdown(episodes, settings)
    atomic_write_bytes(args.output.with_suffix('.md'), table.encode())
    print(table, end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
