"""Per-step planning time of GCTN, TVF-Small and TVF-Large, measured in one run.

    .venv/bin/python bench/bench_planning_latency.py [--gctn models/gctn.pt --vf models/vf.pt]
        [--tasks tower row stair-3 pyramid] [--episodes 2] [--min-steps 20]
        [--output bench/results/planning_latency.json]

The states are the observations of oracle rollouts of the test seeds, each with its
episode's goal, so every policy plans from exactly the same inputs. The policies take
turns on each state (one untimed warm-up call each first), so a change of machine load
hits all of them alike. Reports the median and p10 / p90 of select_action's wall time.
"""

import argparse
from pathlib import Path
import platform
import sys
import time
from typing import Dict, List, Mapping, Sequence, Tuple

import torch
from tqdm import tqdm

from tvf_perception.atomic_io import atomic_write_json
from tvf_perception.observation import Observation
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.search.policies import Policy
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.oracle_rollout import run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.tools.evaluate import DEFAULT_GCTN, DEFAULT_VF, timing_summary
from tvf_sim_bridge.world import SimWorld

POLICIES = ('gctn', 'tvf-small', 'tvf-large')
DEFAULT_TASKS = ('tower', 'row', 'stair-3', 'pyramid')

State = Tuple[str, Observation, Observation]  # (task, observation, goal)


def collect_states(world: SimWorld, task_names: Sequence[str], episodes: int,
                   base_seed: int = 0) -> List[State]:
    """Every pre-step observation of successful oracle rollouts, paired with their goal."""
    states: List[State] = []
    for name in task_names:
        spec = load_task(name)
        for index in range(episodes):
            rollout = run_oracle_episode(world, spec, scene_rng(
                name, episode_seed('test', index, base_seed)))
            if rollout.score.success:
                goal = rollout.observations[-1]
                states.extend((name, obs, goal) for obs in rollout.observations[:-1])
    return states


def measure_planning_latency(policies: Mapping[str, Policy],
                             states: Sequence[State]) -> Dict[str, Dict]:
    """Wall time of select_action per policy over `states` (see the module docstring)."""
    if not states:
        raise ValueError('need at least one state to time the policies on')
    times: Dict[str, List[float]] = {name: [] for name in policies}
    info: Dict[str, Dict] = {}
    _, first_obs, first_goal = states[0]
    for policy in policies.values():
        policy.reset()
        policy.select_action(first_obs, first_goal)
    for _, obs, goal in tqdm(states, desc='states', file=sys.stderr):
        for name, policy in policies.items():
            started = time.perf_counter()
            step = policy.select_action(obs, goal)
            times[name].append(time.perf_counter() - started)
            info[name] = {key: step.info[key] for key in ('gctn_evaluations', 'vf_evaluations')
                          if key in step.info}
    return {name: {**timing_summary(values), 'model_evaluations_last_step': info[name]}
            for name, values in times.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--gctn', type=Path, default=DEFAULT_GCTN)
    parser.add_argument('--vf', type=Path, default=DEFAULT_VF)
    parser.add_argument('--tasks', nargs='+', default=list(DEFAULT_TASKS))
    parser.add_argument('--episodes', type=int, default=2, help='oracle rollouts per task')
    parser.add_argument('--min-steps', type=int, default=20, help='fewest states to time on')
    parser.add_argument('--output', type=Path,
                        default=Path('bench/results/planning_latency.json'))
    args = parser.parse_args(argv)
    missing = [str(path) for path in (args.gctn, args.vf) if not path.is_file()]
    if missing:
        print(f'error: missing checkpoint(s) {missing}: train GCTN and the foresight model '
              f'first (tvf-train), or pass --gctn / --vf', file=sys.stderr)
        return 2
    started = time.monotonic()
    with SimWorld(with_robot=False) as world:
        policies = {name: load_sim_policy(name, world, gctn_path=args.gctn, vf_path=args.vf)
                    for name in POLICIES}
        states = collect_states(world, args.tasks, args.episodes)
    if len(states) < args.min_steps:
        print(f'error: only {len(states)} states from {args.tasks} x {args.episodes} '
              f'episodes; need {args.min_steps} (add tasks or episodes)', file=sys.stderr)
        return 2
    results = measure_planning_latency(policies, states)
    report = {'policies': results, 'states': len(states), 'tasks': list(args.tasks),
              'episodes_per_task': args.episodes,
              'checkpoints': {'gctn': str(args.gctn), 'vf': str(args.vf)},
              'machine': {'processor': platform.processor() or platform.machine(),
                          'torch_threads': torch.get_num_threads(),
                          'device': 'cpu'},
              'wall_time_s': time.monotonic() - started}
    atomic_write_json(args.output, report)
    print('| policy | median s | p10 s | p90 s | GCTN / VF calls |\n|---|---:|---:|---:|---|')
    for name, row in results.items():
        calls = row['model_evaluations_last_step']
        print(f'| {name} | {row["median_s"]:.3f} | {row["p10_s"]:.3f} | {row["p90_s"]:.3f} | '
              f'{calls.get("gctn_evaluations", "-")} / {calls.get("vf_evaluations", "-")} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
