"""Accuracy and speed of the simulated perception: `SimWorld.observe()` against ground truth.

For each task and seed: a random scene, partly built by the oracle (a random number of its
steps, so stacks appear), then one observation. Ground truth is the physics state: the
height at a block's centre cell is the top of the highest block over that cell. Cells that
straddle a block edge have no single true height and are counted, not scored; so are
blocks that are not upright. Writes bench/results/heightmap_accuracy.json (or --output)
atomically.

    .venv/bin/python bench/bench_heightmap_accuracy.py [--seeds 3] [--tasks row tower ...]
"""

import argparse
import math
import os
from pathlib import Path
import platform
import time

import numpy as np
import pybullet as p

from tvf_perception.atomic_io import atomic_write_json
from tvf_sim_bridge.oracle import oracle_action
from tvf_sim_bridge.scene import block_tops_in_cell
from tvf_sim_bridge.tasks import load_task, task_names
from tvf_sim_bridge.world import SimWorld

DEFAULT_OUTPUT = Path(__file__).resolve().parent / 'results' / 'heightmap_accuracy.json'
# A block tilted more than this is not scored (its top is not the flat face assumed).
MAX_TILT_RAD = math.radians(2.0)
# Seeds of this benchmark, far from the training and test seeds of the experiments.
SEED_BASE = 900_000


def _tilt(world: SimWorld, block: int) -> float:
    _, orientation = p.getBasePositionAndOrientation(block, physicsClientId=world.client_id)
    z_axis = np.reshape(p.getMatrixFromQuaternion(orientation), (3, 3))[:, 2]
    return float(math.acos(min(1.0, abs(z_axis[2]))))


def _stats(values) -> dict:
    values = np.asarray(values, dtype=np.float64)
    return {'mean': float(values.mean()), 'median': float(np.median(values)),
            'max': float(values.max()), 'count': int(len(values))}


def run(task_list, seeds: int) -> dict:
    errors, straddling, tilted = [], 0, 0
    valid_fractions, observe_s, pick_place_s, reset_s = [], [], [], []
    per_task = {}
    with SimWorld() as world:
        world.reset(load_task(task_list[0]), np.random.default_rng(SEED_BASE))
        world.observe()  # warm the fusion's per-camera ray cache
        for name in task_list:
            spec = load_task(name)
            task_errors = []
            for seed in range(seeds):
                rng = np.random.default_rng(SEED_BASE + 1000 * seed + task_list.index(name))
                start = time.perf_counter()
                world.reset(spec, rng)
                reset_s.append(time.perf_counter() - start)
                for _ in range(int(rng.integers(0, spec.num_blocks + 1))):
                    action = oracle_action(world.block_poses(), world.target_poses(), spec)
                    if action is None:
                        break
                    start = time.perf_counter()
                    world.pick_and_place(action)
                    pick_place_s.append(time.perf_counter() - start)
                start = time.perf_counter()
                fused = world.observe()
                observe_s.append(time.perf_counter() - start)
                valid_fractions.append(float(fused.valid.mean()))
                poses = world.block_poses()
                for block, (x, y, _, _) in zip(world.block_ids, poses):
                    if _tilt(world, block) > MAX_TILT_RAD:
                        tilted += 1
                        continue
                    row, col = world.workspace.world_to_pixel(x, y)
                    low, high = block_tops_in_cell(poses, world.workspace, row, col)
                    if low != high:
                        straddling += 1
                        continue
                    error = abs(float(fused.observation.height_m[row, col]) - high)
                    errors.append(error)
                    task_errors.append(error)
            per_task[name] = {'max_abs_error_m': float(max(task_errors, default=0.0)),
                              'scored_blocks': len(task_errors)}
    return {
        'block_centre_height_abs_error_m': _stats(errors),
        'blocks_skipped_straddling_an_edge': straddling,
        'blocks_skipped_tilted': tilted,
        'valid_fraction': {'min': float(min(valid_fractions)),
                           'mean': float(np.mean(valid_fractions))},
        'observe_s': _stats(observe_s),
        'pick_and_place_s': _stats(pick_place_s),
        'reset_s': _stats(reset_s),
        'per_task': per_task,
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=3, help='scenes per task')
    parser.add_argument('--tasks', nargs='+', default=None, help='task names (default: all)')
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f'--seeds must be >= 1, got {args.seeds}')
    tasks = args.tasks or task_names()
    unknown = sorted(set(tasks) - set(task_names()))
    if unknown:
        parser.error(f'unknown tasks {unknown}; known: {task_names()}')
    started = time.perf_counter()
    result = run(tasks, args.seeds)
    result.update({
        'tasks': tasks, 'seeds_per_task': args.seeds,
        'wall_s': time.perf_counter() - started,
        'machine': {'platform': platform.platform(), 'processor': platform.processor(),
                    'cpu_count': os.cpu_count()},
        'command': 'bench/bench_heightmap_accuracy.py --seeds %d' % args.seeds,
    })
    atomic_write_json(args.output, result)
    error = result['block_centre_height_abs_error_m']
    print(f'{len(tasks)} tasks x {args.seeds} seeds: block-centre height error mean '
          f'{error["mean"] * 1e3:.2f} mm, max {error["max"] * 1e3:.2f} mm over '
          f'{error["count"]} blocks; valid >= {result["valid_fraction"]["min"]:.4f}; '
          f'observe {result["observe_s"]["mean"]:.3f} s mean, '
          f'{result["observe_s"]["max"]:.3f} s max -> {args.output}')
    return result


if __name__ == '__main__':
    main()
