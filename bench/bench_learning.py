"""The learning-core figures of the model card, measured on held-out test episodes.

    .venv/bin/python bench/bench_learning.py [--data data/demos] [--episodes-per-task 20]
        [--gctn models/gctn.pt] [--vf models/vf.pt] [--latent models/latent.pt]
        [--output bench/results/learning.json]

- Next-step L1 (normalised units, whole 0.5 m x 0.5 m image) of the foresight model and of
  the Latent Dynamics baseline on every step of the test episodes (expert actions), for
  the training tasks and, separately, the unseen tasks.
- GCTN one-step accuracy on the oracle steps of the same episodes: the pick lands on a
  block the oracle could move and the place is within 1 cm and 15 degrees of a valid
  target (`valid_action_rate`), plus the pick-only rate and the agreement with the
  demonstrated action.
Also copies each checkpoint's training wall time and steps from its metadata.
"""

import argparse
from pathlib import Path
import sys

import numpy as np
import torch

from tvf_perception.atomic_io import atomic_write_json
from tvf_perception.workspace import load_workspace
from tvf_planner.learning.train import make_sampler, validate
from tvf_planner.learning.training_data import first_episodes_per_task, load_episode_arrays
from tvf_planner.models.checkpoint import load_model, read_checkpoint
from tvf_sim_bridge.tasks import task_names

# REFERENCE section 5 (10 demos per task).
PAPER_L1 = {'vf': {'train': (0.0242, 0.0136), 'unseen': (0.0691, 0.0380)},
            'latent': {'train': (0.0875, 0.0873), 'unseen': (0.1441, 0.1505)}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=Path('data/demos'))
    parser.add_argument('--episodes-per-task', type=int, default=20)
    parser.add_argument('--gctn', type=Path, default=Path('models/gctn.pt'))
    parser.add_argument('--vf', type=Path, default=Path('models/vf.pt'))
    parser.add_argument('--latent', type=Path, default=Path('models/latent.pt'))
    parser.add_argument('--output', type=Path, default=Path('bench/results/learning.json'))
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    workspace = load_workspace()
    device = torch.device('cpu')
    report = {'episodes_per_task': args.episodes_per_task, 'models': {}, 'metrics': {}}
    models = {kind: path for kind, path in (('gctn', args.gctn), ('vf', args.vf),
                                            ('latent', args.latent)) if path.is_file()}
    if not models:
        parser.error('no checkpoint found')
    for kind, path in models.items():
        metadata = read_checkpoint(path, kind).metadata
        report['models'][kind] = {
            'checkpoint': str(path), 'steps_done': metadata.get('steps_done'),
            'wall_time_s': metadata.get('wall_time_s'),
            'size_mb': round(path.stat().st_size / 2 ** 20, 2)}
    for split in ('train', 'unseen'):
        paths = first_episodes_per_task(args.data, 'test', args.episodes_per_task,
                                        task_names(split))
        episodes = load_episode_arrays(paths, workspace)
        report['metrics'][split] = {'episodes': len(paths)}
        for kind, path in models.items():
            model = load_model(path, kind, workspace).to(device)
            sampler = make_sampler(kind, model, episodes, np.random.default_rng(0), False)
            with torch.no_grad():
                report['metrics'][split][kind] = validate(kind, model, sampler, device,
                                                          workspace)
    atomic_write_json(args.output, report)
    print('| model | tasks | L1 colour | L1 height | paper colour | paper height |')
    print('|---|---|---|---|---|---|')
    for kind in ('vf', 'latent'):
        for split in ('train', 'unseen'):
            if kind in report['metrics'][split]:
                m = report['metrics'][split][kind]
                paper = PAPER_L1[kind][split]
                print(f'| {kind} | {split} | {m["l1_color"]:.4f} | {m["l1_height"]:.4f} | '
                      f'{paper[0]} | {paper[1]} |')
    if 'gctn' in models:
        for split in ('train', 'unseen'):
            m = report['metrics'][split]['gctn']
            print(f'GCTN {split}: valid action {m.get("valid_action_rate", float("nan")):.3f}, '
                  f'valid pick {m.get("valid_pick_rate", float("nan")):.3f}, '
                  f'matches demo {m["place_accuracy"]:.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
