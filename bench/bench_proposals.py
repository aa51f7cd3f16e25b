"""How often GCTN's multi-modal proposals contain a valid action, per task and threshold.

    .venv/bin/python bench/bench_proposals.py [--gctn models/gctn.pt] [--data data/demos]
        [--episodes-per-task 20] [--k 2 3] [--alpha 0.01 0.001]
        [--output bench/results/proposals.json]

The search can only choose among the K proposals, so the first thing to know when TVF
fails is whether a valid action was among them. On every oracle step of the test
episodes (whose info records the true block and target poses) this runs GCTN once and,
for each (alpha, K), the proposal step of the search (`propose_actions`) and a depth-1
search with the foresight model; it reports the share of steps whose argmax action is
valid, whose proposals hold at least one valid action and whose depth-1 choice is valid
(`action_validity.one_step_validity`: a movable block to within 1 cm and 15 degrees of a fillable
target), the number of pixels that pass the alpha threshold and the mean distance
between the proposals in pixels. No simulation: minutes on the CPU.
"""

import argparse
import itertools
from pathlib import Path
import sys
from typing import Dict, List

import numpy as np
import torch
from tqdm import tqdm

from tvf_perception.atomic_io import atomic_write_json
from tvf_perception.workspace import load_workspace
from tvf_planner.learning.training_data import first_episodes_per_task, load_episode_arrays
from tvf_planner.models.checkpoint import load_model
from tvf_planner.search.policies import (as_action_value_model, as_foresight_model,
                                         pixel_action_to_pick_place)
from tvf_planner.search.proposals import argmax_action, propose_actions
from tvf_planner.search.tree_search import search, SearchConfig
from tvf_sim_bridge.action_validity import one_step_validity
from tvf_sim_bridge.tasks import load_task, task_names
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.tools.evaluate import DEFAULT_GCTN, DEFAULT_VF


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--gctn', type=Path, default=DEFAULT_GCTN)
    parser.add_argument('--vf', type=Path, default=DEFAULT_VF)
    parser.add_argument('--data', type=Path, default=Path('data/demos'))
    parser.add_argument('--episodes-per-task', type=int, default=20)
    parser.add_argument('--k', type=int, nargs='+', default=[2, 3])
    parser.add_argument('--alpha', type=float, nargs='+', default=[0.01, 0.001])
    parser.add_argument('--top-n', type=int, default=100)
    parser.add_argument('--output', type=Path, default=Path('bench/results/proposals.json'))
    args = parser.parse_args(argv)
    workspace = load_workspace()
    try:
        model = load_model(args.gctn, expected_model='gctn', workspace=workspace)
        foresight = as_foresight_model(load_model(args.vf, expected_model='vf',
                                                  workspace=workspace))
        paths = first_episodes_per_task(args.data, 'test', args.episodes_per_task)
    except (OSError, ValueError) as error:
        return refuse(error)
    gctn = as_action_value_model(model)
    episodes = [e for e in load_episode_arrays(paths, workspace) if e.block_poses is not None]
    settings = list(itertools.product(args.alpha, args.k))
    counts: Dict[str, Dict[str, List[float]]] = {}
    for episode in tqdm(episodes, unit='episode', file=sys.stderr):
        spec = load_task(episode.task)
        goal = torch.from_numpy(episode.frames[-1])[None]
        rows = counts.setdefault(episode.task, {})
        for step in range(episode.num_steps):
            if episode.is_random[step]:
                continue
            observation = torch.from_numpy(episode.frames[step])
            with torch.inference_mode():
                q_pick, q_place = gctn.predict(observation[None], goal)
            q_pick, q_place = q_pick[0].numpy(), q_place[0].numpy()
            rotations = q_place.shape[-1]

            def valid(proposal) -> bool:
                action = pixel_action_to_pick_place(proposal, rotations, workspace)
                return one_step_validity(action, episode.block_poses[step],
                                         episode.target_poses, spec)[1]
            rows.setdefault('argmax_valid', []).append(valid(argmax_action(q_pick, q_place)))
            peak = q_place.max()
            for alpha, k in settings:
                key = f'alpha {alpha:g}, K {k}'
                proposals = propose_actions(q_pick, q_place, k, alpha=alpha, top_n=args.top_n)
                rows.setdefault(f'{key}: any valid', []).append(
                    any(valid(p) for p in proposals))
                chosen = search(gctn, foresight, observation, goal[0],
                                SearchConfig(k=k, depth=1, alpha=alpha, top_n=args.top_n))
                rows.setdefault(f'{key}: depth-1 choice valid', []).append(valid(chosen.action))
                places = np.array([p.place_px for p in proposals], dtype=np.float64)
                spread = np.mean([np.hypot(*(a - b)) for a, b in
                                  itertools.combinations(places, 2)]) if len(places) > 1 else 0
                rows.setdefault(f'{key}: mean spread px', []).append(float(spread))
                rows.setdefault(f'alpha {alpha:g}: pixels kept', []).append(
                    float(np.count_nonzero(q_place.max(axis=2) > alpha * peak)))
    splits = {name: load_task(name).split for name in task_names()}
    results = {'checkpoint': str(args.gctn), 'top_n': args.top_n, 'tasks': {}}
    for task, rows in sorted(counts.items()):
        results['tasks'][task] = {'split': splits.get(task), 'steps': len(rows['argmax_valid']),
                                  **{key: float(np.mean(v)) for key, v in rows.items()}}
    for split in ('train', 'unseen'):
        tasks = [r for r in results['tasks'].values() if r['split'] == split]
        if tasks:
            results[f'{split}_average'] = {key: float(np.mean([r[key] for r in tasks]))
                                           for key in tasks[0] if key not in ('split', 'steps')}
    atomic_write_json(args.output, results)
    keys = [key for key in next(iter(results['tasks'].values())) if 'valid' in key]
    print('| task | ' + ' | '.join(keys) + ' |')
    print('|---|' + '---:|' * len(keys))
    for task, row in list(results['tasks'].items()) + [
            (f'**{s} average**', results.get(f'{s}_average')) for s in ('train', 'unseen')]:
        if row:
            print(f'| {task} | ' + ' | '.join(f'{100 * row[key]:.1f}' for key in keys) + ' |')
    print(f'wrote {args.output}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
