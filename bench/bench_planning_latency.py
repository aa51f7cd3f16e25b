"""Per-step planning time of GCTN, TVF-Small and TVF-Large, measured in one run.

    .venv/bin/python bench/bench_planning_latency.py [--gctn models/gctn.pt --vf models/vf.pt]
        [--tasks tower row stair-3 pyramid] [--episodes 2] [--min-steps 20]
        [--max-states N] [--threads 1 2] [--beam-widths 3] [--without-overshoot]
        [--without-goal-places] [--without-alignment]
        [--output bench/results/planning_latency.json]

The states are the observations of oracle rollouts of the test seeds, each with its
episode's goal, so every policy plans from exactly the same inputs. The policies take
turns on each state (one untimed warm-up call each first), and with several --threads
settings (torch's intra-op threads) every setting takes its turn on each state too, so a
change of machine load hits all of them alike. Reports the median and p10 / p90 of
select_action's wall time, and of its process CPU time (all threads together), which a
loaded machine distorts less than the wall time; the load average before and after goes
into the JSON, since on a shared machine it decides the wall times.

--plain adds each learned policy's plain twin ('<name>-plain'): the same models through
torch's kernels, with GCTN run through predict(obs, goal), the goal repeated for every
node (the planner's path before the goal encoding, the matrix-DFT correlation and ONNX
Runtime; only the thread-pool lookup of the proposals is the new, cheaper one). The twins
take their turns on the same states in the same process, so they give a before/after
comparison under the same load, and the JSON counts the states on which each twin chose
the same action and plan as its policy.
"""

import argparse
import dataclasses
import os
from pathlib import Path
import platform
import sys
import time
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import torch
from tqdm import tqdm

from tvf_perception.atomic_io import atomic_write_json
from tvf_perception.observation import Observation
from tvf_planner.learning.dataset import episode_seed
from tvf_planner.search.policies import load_policy, Policy
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.oracle_rollout import run_oracle_episode
from tvf_sim_bridge.scene import scene_rng
from tvf_sim_bridge.tasks import load_task
from tvf_sim_bridge.tools.cli import refuse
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


class GoalPerNode:
    """A GCTN adapter reduced to predict(obs, goal): the search then repeats the goal for
    every node and runs GCTN.predict (the plain path of --plain)."""

    def __init__(self, adapter):
        self._adapter = adapter
        self.config = adapter.config

    def predict(self, obs, goal):
        return self._adapter.predict(obs, goal)


def plain_twin(name: str, gctn_path: Path, vf_path: Path) -> Policy:
    """Policy `name` on the plain path (module docstring)."""
    policy = load_policy(name, gctn_path=gctn_path, vf_path=vf_path, runtime='torch')
    policy.gctn = GoalPerNode(policy.gctn)
    return policy


def decision(step) -> Tuple:
    """The action and plan of a PlanStep, in pixels."""
    plan = tuple((tuple(a['pick_px']), tuple(a['place_px']), a['rotation_index'])
                 for a in step.info.get('plan', ()))
    return (tuple(step.info['pick_px']), tuple(step.info['place_px']),
            step.info['rotation_index'], plan)


def measure_planning_latency(policies: Mapping[str, Policy], states: Sequence[State],
                             thread_counts: Optional[Sequence[int]] = None) -> Dict[str, Dict]:
    """Wall and CPU time of select_action per policy over `states` (see the module
    docstring). thread_counts None: torch's current threads, results by policy name;
    otherwise results by thread count (as a string), then by policy name."""
    if not states:
        raise ValueError('need at least one state to time the policies on')
    settings = [None] if thread_counts is None else list(thread_counts)
    previous = torch.get_num_threads()
    times = {(threads, name): ([], []) for threads in settings for name in policies}
    info: Dict[str, Dict] = {}
    decisions: Dict[str, List] = {name: [] for name in policies}
    _, first_obs, first_goal = states[0]
    try:
        for threads in settings:
            if threads is not None:
                torch.set_num_threads(threads)
            for policy in policies.values():
                policy.reset()
                policy.select_action(first_obs, first_goal)
        for _, obs, goal in tqdm(states, desc='states', file=sys.stderr):
            for threads in settings:
                if threads is not None:
                    torch.set_num_threads(threads)
                for name, policy in policies.items():
                    wall, cpu = times[(threads, name)]
                    started, started_cpu = time.perf_counter(), time.process_time()
                    step = policy.select_action(obs, goal)
                    wall.append(time.perf_counter() - started)
                    cpu.append(time.process_time() - started_cpu)
                    info[name] = {key: step.info[key]
                                  for key in ('gctn_evaluations', 'vf_evaluations')
                                  if key in step.info}
                    if 'pick_px' in step.info:
                        decisions[name].append(decision(step))
    finally:
        torch.set_num_threads(previous)

    def row(threads, name):
        wall, cpu = times[(threads, name)]
        cpu_summary = timing_summary(cpu)
        result = {**timing_summary(wall),
                  'cpu': {key: cpu_summary[key] for key in ('median_s', 'p10_s', 'p90_s')},
                  'model_evaluations_last_step': info[name]}
        twin = name[:-len('-plain')] if name.endswith('-plain') else None
        if twin in decisions and decisions[twin] and len(decisions[twin]) == len(decisions[name]):
            result['same_decision_as'] = {
                'policy': twin, 'calls': len(decisions[name]),
                'identical': sum(a == b for a, b in zip(decisions[name], decisions[twin]))}
        return result
    if thread_counts is None:
        return {name: row(None, name) for name in policies}
    return {str(threads): {name: row(threads, name) for name in policies}
            for threads in settings}


def _print_table(results: Mapping[str, Dict], threads: int) -> None:
    print(f'\ntorch threads {threads}\n| policy | median s | p10 s | p90 s | CPU median s | '
          f'GCTN / VF calls |\n|---|---:|---:|---:|---:|---|')
    for name, row in results.items():
        calls = row['model_evaluations_last_step']
        same = row.get('same_decision_as')
        same = f' (same decision as {same["policy"]}: {same["identical"]}/{same["calls"]})' \
            if same else ''
        print(f'| {name}{same} | {row["median_s"]:.3f} | {row["p10_s"]:.3f} | '
              f'{row["p90_s"]:.3f} | {row["cpu"]["median_s"]:.3f} | '
              f'{calls.get("gctn_evaluations", "-")} / {calls.get("vf_evaluations", "-")} |')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--gctn', type=Path, default=DEFAULT_GCTN)
    parser.add_argument('--vf', type=Path, default=DEFAULT_VF)
    parser.add_argument('--tasks', nargs='+', default=list(DEFAULT_TASKS))
    parser.add_argument('--episodes', type=int, default=2, help='oracle rollouts per task')
    parser.add_argument('--min-steps', type=int, default=20, help='fewest states to time on')
    parser.add_argument('--max-states', type=int, default=None,
                        help='time on at most this many of the states, evenly spaced')
    parser.add_argument('--threads', type=int, nargs='+', default=[torch.get_num_threads()],
                        help="torch intra-op thread counts to compare (default: torch's own, "
                             'one per core)')
    parser.add_argument('--plain', action='store_true',
                        help="also time each learned policy's plain twin (module docstring)")
    parser.add_argument('--beam-widths', type=int, nargs='+', default=[],
                        help='also time TVF-Large with each of these beam widths '
                             "('tvf-large-beam<N>', SearchConfig.beam_width; 0: the full "
                             "tree, 'tvf-large-full')")
    parser.add_argument('--without-overshoot', action='store_true',
                        help='also time TVF-Large without its overshoot penalty '
                             "('tvf-large-no-overshoot', SearchConfig.overshoot_penalty 0)")
    parser.add_argument('--without-goal-places', action='store_true',
                        help='also time TVF-Large without its goal places '
                             "('tvf-large-no-goal-places', SearchConfig.goal_places False)")
    parser.add_argument('--without-alignment', action='store_true',
                        help='also time each learned policy without the alignment of its '
                             "action to the maps ('<name>-no-alignment', align_to_goal False)")
    parser.add_argument('--output', type=Path,
                        default=Path('bench/results/planning_latency.json'))
    args = parser.parse_args(argv)
    missing = [str(path) for path in (args.gctn, args.vf) if not path.is_file()]
    if missing:
        return refuse(f'missing checkpoint(s) {missing}: train GCTN and the foresight model '
                      f'first (tvf-train), or pass --gctn / --vf')
    if any(width < 0 for width in args.beam_widths):
        return refuse(f'--beam-widths must be >= 0 (0: the full tree), got {args.beam_widths}')
    started = time.monotonic()
    with SimWorld(with_robot=False) as world:
        policies = {name: load_sim_policy(name, world, gctn_path=args.gctn, vf_path=args.vf)
                    for name in POLICIES}
        if args.plain:
            policies.update({f'{name}-plain': plain_twin(name, args.gctn, args.vf)
                             for name in POLICIES})

        def tvf_large_with(**search_changes):
            """TVF-Large with its SearchConfig changed as given."""
            twin = load_sim_policy('tvf-large', world, gctn_path=args.gctn, vf_path=args.vf)
            twin.config = dataclasses.replace(twin.config, **search_changes)
            return twin

        for width in args.beam_widths:
            policies[f'tvf-large-beam{width}' if width else 'tvf-large-full'] = \
                tvf_large_with(beam_width=width or None)
        if args.without_overshoot:
            policies['tvf-large-no-overshoot'] = tvf_large_with(overshoot_penalty=0.0)
        if args.without_goal_places:
            policies['tvf-large-no-goal-places'] = tvf_large_with(goal_places=False)
        if args.without_alignment:
            policies.update({f'{name}-no-alignment': load_sim_policy(
                name, world, gctn_path=args.gctn, vf_path=args.vf, align_to_goal=False)
                for name in POLICIES})
        states = collect_states(world, args.tasks, args.episodes)
    if args.max_states is not None and len(states) > args.max_states > 0:
        stride = len(states) / args.max_states
        states = [states[int(i * stride)] for i in range(args.max_states)]
    if len(states) < args.min_steps:
        return refuse(f'only {len(states)} states from {args.tasks} x {args.episodes} '
                      f'episodes; need {args.min_steps} (add tasks or episodes)')
    if any(threads < 1 for threads in args.threads):
        return refuse(f'--threads must be >= 1, got {args.threads}')
    load_before = os.getloadavg()
    by_threads = measure_planning_latency(policies, states, args.threads)
    load_after = os.getloadavg()
    report = {'policies': by_threads[str(args.threads[0])],
              'by_threads': by_threads, 'states': len(states), 'tasks': list(args.tasks),
              'episodes_per_task': args.episodes,
              'checkpoints': {'gctn': str(args.gctn), 'vf': str(args.vf)},
              'machine': {'processor': platform.processor() or platform.machine(),
                          'cpu_count': os.cpu_count(),
                          'torch_threads': args.threads[0],
                          'load_average_1_5_15_before': list(load_before),
                          'load_average_1_5_15_after': list(load_after),
                          'device': 'cpu'},
              'wall_time_s': time.monotonic() - started}
    atomic_write_json(args.output, report)
    print(f'load average before {load_before[0]:.1f}, after {load_after[0]:.1f} '
          f'on {os.cpu_count()} cores')
    for threads in args.threads:
        _print_table(by_threads[str(threads)], threads)
    return 0


if __name__ == '__main__':
    sys.exit(main())
