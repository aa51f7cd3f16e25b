"""The whole ROS graph against tvf-evaluate's loop on the same test episodes, step times split.

    .venv/bin/python bench/bench_graph.py [--policy tvf-small] [--tasks unseen] [--episodes 5]
        [--seed 0] [--output bench/results/graph_vs_evaluate.json] [--log-dir runs/...]
        [--execution arm] [--reference runs/ref/results.json] [--sensor-model d4xx_combined]

First `evaluate_policy` (tvf-evaluate's ROS-free loop, by default with `--execution arm`:
the executor's own motions on the simulated arm, so that only ROS, perception and timing
differ) runs the policy on `--episodes` test seeds of every task; the seeds it used (it
skips those whose oracle fails) are then run through the graph that tvf-demo starts
(sim_bridge_node, perception_node, executor_node, planner_node as subprocesses, one set for
all episodes; the planner is restarted only when the step limit, the task's number of
blocks as in the paper, changes), with the same policy and checkpoints (by default the
shipped ones). `--reference` takes that ROS-free run from a file instead (tvf-evaluate's
results.json, or an earlier bench_graph JSON), so that it can run beside the graph in another
process; its policy, base seed, episodes per task, execution and sensor model must match
the arguments. `--sensor-model PROFILE` (tvf_sim_bridge.sensor_model) gives the ROS-free
loop's SimWorld and the graph's sim bridge the same simulated real camera.

Per step of a graph episode, on the driver's ROS clock:
- perception: from the capture stamp of the camera frames (the heightmap's stamp) to the
  heightmap's arrival at the driver;
- planning: from the arrival of the observation the planner used (the first heightmap
  stamped after the previous command's completion, or after the start) to the command's
  arrival;
- execution: from the command's arrival to the executor's final status (succeeded, failed
  or rejected) of it;
- the command itself (pick and place x, y, yaw and tip z in the base frame, and their
  heightmap pixels), to set beside the ROS-free loop's step of the same episode.

Writes OUTPUT (JSON: both results, per task and per episode, every step's times) and the
same name with .md (success and progress side by side with the split averages, then the
median / p90 of each phase and the wall time per episode), both atomically, after each task
so that an interrupted run keeps what it measured ('complete' says whether it ended).
"""

import argparse
from dataclasses import asdict, dataclass
import json
from pathlib import Path
import signal
import sys
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import numpy as np
from tqdm import tqdm

from tvf_perception import ros_interfaces
from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json
from tvf_perception.frame_sync import NS_PER_S
from tvf_perception.pick_place_messages import action_of
from tvf_perception.workspace import load_workspace, Workspace
from tvf_planner.learning.train import git_commit
from tvf_planner.models.shipped import default_gctn_path, default_vf_path
from tvf_planner.nodes.planner_node import STATUS_WAITING
from tvf_planner.search.policies import POLICY_NAMES, TVF_VARIANTS
from tvf_sim_bridge.oracle_policy import load_sim_policy
from tvf_sim_bridge.sensor_model import add_sensor_model_arguments, sensor_model_from_arguments
from tvf_sim_bridge.tasks import TaskSpec
from tvf_sim_bridge.tools.cli import refuse
from tvf_sim_bridge.tools.demo import (_child_specs, DemoDriver, DemoError, EpisodeRun,
                                       ExecutorFinal, planner_spec, protocol_limits, PROTOCOLS,
                                       raise_on_sigterm,
                                       restart_child, ros_environment, run_episode, running_graph,
                                       sim_bridge_sensor_parameters, StampedArrival,
                                       STARTUP_TIMEOUT_S, wait_for_graph)
from tvf_sim_bridge.tools.evaluate import (evaluate_policy, EXECUTIONS, results_markdown,
                                           split_averages, timing_summary)
from tvf_sim_bridge.tools.generate_demos import resolve_tasks
from tvf_sim_bridge.world import SIM_ROBOT, SimWorld

DEFAULT_OUTPUT = Path('bench/results/graph_vs_evaluate.json')
DEFAULT_LOG_DIR = Path('runs/bench_graph/logs')
PHASES = ('perception', 'planning', 'execution')
GRAPH, EVALUATE = 'graph', 'tvf-evaluate'
# Where each protocol's graph results go in the JSON ('graph': the paper's, as before).
PROTOCOL_KEYS = {'paper': GRAPH, 'product': 'graph_product'}
# The planner may take this long per episode: a fixed allowance plus one per block (a
# pick-and-place is about 5 s of motion; on a loaded machine fresh maps and IK add more).
EPISODE_TIMEOUT_BASE_S = 60.0
EPISODE_TIMEOUT_PER_BLOCK_S = 40.0
# The simulated cell's workspace (sim_bridge.yaml's robot), for the commands' pixels.
_WORKSPACE = load_workspace(robot=SIM_ROBOT)


# --- step times from arrival records ------------------------------------------------------
@dataclass(frozen=True)
class StepTiming:
    """One command's phases in seconds (module docstring); None where a message is missing
    (no heightmap fits, or the executor never concluded the command)."""

    perception_s: Optional[float]
    planning_s: Optional[float]
    execution_s: Optional[float]
    executor_state: Optional[str]
    executor_phase: Optional[str] = None
    executor_message: Optional[str] = None
    failure_check: Optional[str] = None
    # Of perception_s: from the capture stamp to the capture's camera_info at the driver
    # (the sim bridge rendering its cameras); the rest is images to the map.
    rendered_s: Optional[float] = None


# The executor's reasons (tvf_executor.execution) by the check that produced them, in the
# order they are tried: the first whose text occurs in the reason names it.
FAILURE_CHECKS = (
    ('suction service timeout', 'suction service did not answer'),
    ('grasp miss', 'no grasp'),
    ('suction service unavailable', 'suction service not available'),
    ('suction refused release', 'refused to release'),
    ('stale joint states', 'stopped answering'),
    ('no joint states', 'no joint_states'),
    ('motion timeout', 'final point not reached'),
    ('limits', 'refused to send'),
    ('busy', 'busy executing'),
    ('robot not answering', 'robot not answering'),
    ('outside the workspace', 'outside the workspace'),
    ('limits', 'limit'),
    ('unreachable', 'from its target'),
    ('unreachable', 'rejected while planning'),
    ('internal error', 'internal error'),
)


def failure_check(state: Optional[str], message: str) -> Optional[str]:
    """Which executor check a failed or rejected command's message comes from ('other' when
    none is known); None for a command that succeeded or never concluded."""
    if state not in ('failed', 'rejected'):
        return None
    return next((name for name, text in FAILURE_CHECKS if text in message), 'other')


def step_timings(maps: Sequence[StampedArrival], commands: Sequence[StampedArrival],
                 finals: Mapping[int, ExecutorFinal], started_ns: int,
                 rendered: Mapping[int, int] = {}) -> List[StepTiming]:
    """The phases of each command of one episode, from when its messages reached the driver.

    maps: every heightmap of the episode (stamp = capture stamp), in arrival order;
    commands: the planner's commands in order (stamp = when it was sent); finals: the first
    final executor status of each command, by command stamp; started_ns: when the run was
    started; rendered: when each capture's camera_info reached the driver, by stamp. The
    observation of a step is the first map stamped after the previous command's completion
    (after `started_ns` for the first), as the planning loop waits for it, that arrived no
    later than the command.
    """
    steps = []
    fresh_after_ns = int(started_ns)
    for command in commands:
        used = next((m for m in maps if m.stamp_ns > fresh_after_ns
                     and m.arrival_ns <= command.arrival_ns), None)
        final = finals.get(command.stamp_ns)
        steps.append(StepTiming(
            perception_s=None if used is None else (used.arrival_ns - used.stamp_ns) / NS_PER_S,
            planning_s=None if used is None else (command.arrival_ns - used.arrival_ns)
            / NS_PER_S,
            execution_s=None if final is None else (final.arrival_ns - command.arrival_ns)
            / NS_PER_S,
            executor_state=None if final is None else final.state,
            executor_phase=None if final is None else final.phase,
            executor_message=None if final is None else final.message,
            failure_check=None if final is None
            else failure_check(final.state, final.message),
            rendered_s=None if used is None or used.stamp_ns not in rendered
            else (rendered[used.stamp_ns] - used.stamp_ns) / NS_PER_S))
        if final is not None and final.completion_ns is not None:
            fresh_after_ns = max(fresh_after_ns, final.completion_ns)
        else:
            fresh_after_ns = max(fresh_after_ns, command.stamp_ns)
    return steps


def command_record(message, workspace: Workspace) -> Dict[str, Any]:
    """A [pick, place] PoseArray as the JSON of a step: pick and place [x, y, yaw], their
    tip z, and their heightmap pixels [row, col] (as tvf-evaluate's pick_px / place_px)."""
    action, pick_z, place_z = action_of(message)
    record: Dict[str, Any] = {'pick_z': pick_z, 'place_z': place_z}
    for name, pose in (('pick', action.pick), ('place', action.place)):
        record[name] = [float(pose.x), float(pose.y), float(pose.yaw)]
        record[f'{name}_px'] = [int(v) for v in workspace.world_to_pixel(pose.x, pose.y)]
    return record


def phase_summaries(steps: Sequence[Mapping[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """`timing_summary` of each phase over steps (dicts of StepTiming's fields); a step
    missing a phase counts only in the others."""
    return {f'{phase}_time_s': timing_summary([s[f'{phase}_s'] for s in steps
                                               if s[f'{phase}_s'] is not None])
            for phase in PHASES}


# --- aggregation ----------------------------------------------------------------------------
def graph_episode(run: Optional[EpisodeRun], steps: Sequence[StepTiming], wall_time_s: float,
                  seed: int, score: Mapping[str, Any], planner_status: str, error: str = '',
                  maps: Sequence[StampedArrival] = (),
                  commands: Sequence[Mapping[str, Any]] = ()) -> Dict[str, Any]:
    """The JSON details of one graph episode; `maps` (every heightmap of it) gives the
    capture-to-driver latency of all maps, beside that of the maps planned from;
    `commands` (command_record of each step's command, in order) joins each step."""
    records = [asdict(step) for step in steps]
    for record, command in zip(records, commands):
        record['command'] = dict(command)
    latencies = [(m.arrival_ns - m.stamp_ns) / NS_PER_S for m in maps]
    return {'seed': int(seed), 'success': bool(score.get('success', False)),
            'progress': float(score.get('progress', 0.0)),
            'matched': score.get('matched'), 'blocks': score.get('blocks'),
            'planner_status': planner_status, 'num_steps': len(steps),
            'steps': records, 'wall_time_s': float(wall_time_s),
            'setup_s': None if run is None else run.setup_s,
            'run_s': None if run is None else run.run_s, 'error': error,
            'heightmap_latency_s': timing_summary(latencies)}


def graph_task_results(spec: TaskSpec, episodes: Sequence[Mapping[str, Any]]
                       ) -> Dict[str, Any]:
    """One task's graph results, with the keys of an evaluate_policy task entry (split,
    success_rate, mean_progress, planning_time_s, ...) plus the other phases and wall
    times."""
    if not episodes:
        raise ValueError(f'{spec.name}: no graph episodes to summarise')
    steps = [step for episode in episodes for step in episode['steps']]
    return {'split': spec.split, 'num_blocks': spec.num_blocks, 'episodes': len(episodes),
            'success_rate': float(np.mean([e['success'] for e in episodes])),
            'mean_progress': float(np.mean([e['progress'] for e in episodes])),
            **phase_summaries(steps),
            'episode_wall_time_s': timing_summary([e['wall_time_s'] for e in episodes]),
            'errors': sum(1 for e in episodes if e['error']),
            'episodes_detail': list(episodes)}


def graph_results(policy: str, episodes_per_task: int, base_seed: int,
                  tasks: Mapping[str, Mapping[str, Any]]) -> Dict[str, Any]:
    """The graph's results shaped like evaluate_policy's (so results_markdown takes them):
    per task, split averages, and the phases and episode wall times over all tasks."""
    episodes = [e for row in tasks.values() for e in row['episodes_detail']]
    steps = [step for episode in episodes for step in episode['steps']]
    return {'policy': policy, 'episodes_per_task': int(episodes_per_task),
            'base_seed': int(base_seed), 'tasks': dict(tasks),
            'averages': split_averages(tasks), **phase_summaries(steps),
            'episode_wall_time_s': timing_summary([e['wall_time_s'] for e in episodes])}


def _cell(summary: Mapping[str, Any], digits: int = 3) -> str:
    if not summary.get('steps'):
        return '-'
    return f'{summary["median_s"]:.{digits}f} / {summary["p90_s"]:.{digits}f}'


def bench_markdown(graph: Mapping[str, Any], evaluated: Mapping[str, Any]) -> str:
    """Success and progress of the graph and of tvf-evaluate side by side (results_markdown,
    restricted to the tasks the graph ran), then a table of the step phases per task."""
    done = {name: row for name, row in evaluated['tasks'].items() if name in graph['tasks']}
    evaluated_times = [step['planning_time_s'] for row in done.values()
                       for episode in row['episodes_detail'] for step in episode['steps']]
    protocol = graph.get('protocol', 'paper')
    sensor = evaluated.get('sensor_model', 'off')
    lines = [f'# {graph["policy"]}, {protocol} protocol: the ROS graph against tvf-evaluate, '
             f'same test seeds, sensor model {sensor}', '',
             results_markdown({GRAPH: graph, EVALUATE: dict(
                 evaluated, tasks=done, averages=split_averages(done),
                 planning_time_s=timing_summary(evaluated_times))}).rstrip('\n'), '',
             'Graph step phases, median / p90 s (perception: capture to heightmap at the '
             'driver; planning: that heightmap to the command; execution: the command to '
             "the executor's final status), and the wall time per episode (new scene, goal "
             'shown and captured, reset, run, score).', '',
             '| task | steps | perception | planning | execution | episode wall |',
             '|---|---:|---:|---:|---:|---:|']
    rows = [(name, row, [row]) for name, row in graph['tasks'].items()]
    rows.append(('**all**', graph, list(graph['tasks'].values())))
    for name, row, tasks in rows:
        wall = row['episode_wall_time_s']
        steps = sum(e['num_steps'] for task in tasks for e in task['episodes_detail'])
        lines.append(f'| {name} | {steps} | '
                     + ' | '.join(_cell(row[f'{phase}_time_s']) for phase in PHASES)
                     + f' | {_cell(wall, digits=1)} |')
    steps = [step for row in graph['tasks'].values() for episode in row['episodes_detail']
             for step in episode['steps']]
    split = [(step['rendered_s'], step['perception_s']) for step in steps
             if step.get('rendered_s') is not None and step.get('perception_s') is not None]
    if split:
        rendered = float(np.median([r for r, _ in split]))
        rest = float(np.median([p - r for r, p in split]))
        lines += ['', f'Perception split over {len(split)} steps, median: capture stamp to '
                      f'the capture rendered (its camera_info at the driver) {rendered:.3f} s; '
                      f'from there to the map at the driver {rest:.3f} s.']
    lines += ['', *failure_lines(graph)]
    return '\n'.join(lines) + '\n'


def failure_lines(graph: Mapping[str, Any]) -> List[str]:
    """Markdown lines: the graph's executor failures and rejections, each with its task,
    seed, step, phase, check and message."""
    steps, failures = 0, []
    for name, row in graph['tasks'].items():
        for episode in row['episodes_detail']:
            for index, step in enumerate(episode['steps'], 1):
                steps += 1
                if step.get('executor_state') in ('failed', 'rejected'):
                    failures.append((name, episode['seed'], index, step))
    lines = [f'Executor failures and rejections: {len(failures)} in {steps} steps'
             + (':' if failures else '.')]
    if failures:
        lines += ['', '| task | seed | step | phase | check | message |',
                  '|---|---:|---:|---|---|---|']
        lines += [f'| {name} | {seed} | {index} | {step.get("executor_phase") or "-"} | '
                  f'{step.get("failure_check") or "-"} | {step.get("executor_message") or "-"} |'
                  for name, seed, index, step in failures]
    return lines


def write_bench(output: Path, payload: Mapping[str, Any]) -> Path:
    """OUTPUT (JSON) and OUTPUT with .md, atomically; returns the .md path."""
    markdown_path = output.with_suffix('.md')
    atomic_write_json(output, payload)
    sections = [bench_markdown(payload[key], payload[EVALUATE])
                for key in PROTOCOL_KEYS.values() if key in payload]
    atomic_write_bytes(markdown_path, '\n'.join(sections).encode())
    return markdown_path


# --- running the graph ----------------------------------------------------------------------
def _planner_ready(driver: DemoDriver) -> None:
    driver.planner_status = ''
    driver.spin_until(lambda: driver.planner_status == STATUS_WAITING, STARTUP_TIMEOUT_S,
                      'the restarted planner')


def _graph_episode(driver: DemoDriver, spec: TaskSpec, seed: int,
                   timeout_s: float) -> Dict[str, Any]:
    """One episode through the graph; a timeout or a refused service (not a dead child)
    is recorded as the episode's error after stopping the planner."""
    began = time.monotonic()
    run, error = None, ''
    try:
        run = run_episode(driver, spec.name, seed, timeout_s)
    except DemoError as failure:
        driver.check_children()  # a child that died ends the bench
        error = str(failure)
        driver.say(f'episode failed: {error}')
    if run is not None:
        score, status = run.score, run.planner_status
    else:
        try:
            driver.trigger(ros_interfaces.STOP_SERVICE)
            # A command already sent runs to its end: let it, before the next scene.
            driver.spin_until(lambda: all(c.stamp_ns in driver.executor_finals
                                          for c in driver.command_arrivals),
                              EPISODE_TIMEOUT_PER_BLOCK_S, 'the last command to end')
            score = json.loads(driver.trigger(ros_interfaces.SIM_EVALUATE_SERVICE))
        except DemoError:
            driver.check_children()
            score = {}
        status = driver.planner_status
    started_ns = driver.run_started_ns
    if started_ns is None:  # the episode failed before the run began: no steps
        return graph_episode(run, [], time.monotonic() - began, seed, score, status, error,
                             driver.maps.arrivals)
    sent = [(arrival, message) for arrival, message
            in zip(driver.command_arrivals, driver.commands) if len(message.poses) == 2]
    steps = step_timings(driver.maps.arrivals, [arrival for arrival, _ in sent],
                         driver.executor_finals, started_ns, driver.rendered_ns)
    return graph_episode(run, steps, time.monotonic() - began, seed, score, status, error,
                         driver.maps.arrivals,
                         [command_record(message, _WORKSPACE) for _, message in sent])


def _print_episode(task: str, graph: Mapping[str, Any],
                   reference: Optional[Mapping[str, Any]]) -> None:
    times = phase_summaries(graph['steps'])
    phases = ', '.join(f'{phase} {_cell(times[f"{phase}_time_s"])} s' for phase in PHASES)
    versus = '' if reference is None else (
        f'; tvf-evaluate success {reference["success"]}, progress '
        f'{reference["progress"]:.2f} ({reference["num_steps"]} steps)')
    print(f'== {task} seed {graph["seed"]}: graph success {graph["success"]}, progress '
          f'{graph["progress"]:.2f} ({graph["num_steps"]} steps, {graph["wall_time_s"]:.1f} s'
          f'{", error: " + graph["error"] if graph["error"] else ""}){versus}\n'
          f'   step median / p90: {phases}', flush=True)


def run_graph(args, specs: Sequence[TaskSpec], evaluated: Mapping[str, Any],
              on_task: Callable[[str, Dict[str, Dict[str, Any]]], None]
              ) -> Dict[str, Dict[str, Dict[str, Any]]]:
    """Every (task, seed) that `evaluated` (evaluate_policy's results) ran, through one
    graph, task by task under each of `args.protocols` in turn (the planner restarted
    whenever its step limits change), so that an interrupted run has both protocols on the
    same tasks; `on_task(protocol, results so far)` after each task. Returns the results
    by protocol, then task."""
    references = {name: {e['seed']: e for e in row['episodes_detail']}
                  for name, row in evaluated['tasks'].items()}
    seeds = {spec.name: list(references[spec.name]) for spec in specs}
    order = sorted(specs, key=lambda spec: spec.num_blocks)  # fewest planner restarts
    first = order[0]
    demo_args = argparse.Namespace(policy=args.policy, gctn=args.gctn, vf=args.vf,
                                   task=first.name, seed=seeds[first.name][0],
                                   sensor_model=args.sensor_model,
                                   sensor_seed=args.sensor_seed)
    limits = protocol_limits(args.protocols[0], first.num_blocks)
    specs_of_graph = _child_specs(demo_args, limits)
    domain_id, env = ros_environment(None)
    log_dir = args.log_dir
    print(f'graph: ROS_DOMAIN_ID={domain_id}; logs in {log_dir}', flush=True)
    results: Dict[str, Dict[str, Dict[str, Any]]] = {}
    with running_graph(specs_of_graph, env, log_dir) as driver:
        children = driver.children  # restart_child replaces the planner in this list
        driver.say(f'graph up in {wait_for_graph(driver):.1f} s')
        planner_name = 'planner'
        for spec in order:
            for protocol in args.protocols:
                done = results.setdefault(protocol, {})
                wanted = protocol_limits(protocol, spec.num_blocks)
                if wanted != limits:
                    new = planner_spec(specs_of_graph, wanted)
                    restart_child(children, planner_name, new, env, log_dir)
                    planner_name, limits = new.name, wanted
                    _planner_ready(driver)
                    driver.say(f'planner restarted ({protocol}): {limits.describe()}')
                timeout_s = EPISODE_TIMEOUT_BASE_S \
                    + EPISODE_TIMEOUT_PER_BLOCK_S * limits.max_steps
                episodes = []
                for seed in seeds[spec.name]:
                    episodes.append(_graph_episode(driver, spec, seed, timeout_s))
                    _print_episode(f'{spec.name} ({protocol})', episodes[-1],
                                   references[spec.name].get(seed))
                done[spec.name] = graph_task_results(spec, episodes)
                on_task(protocol, {s.name: done[s.name] for s in specs if s.name in done})
    return {protocol: {spec.name: rows[spec.name] for spec in specs}
            for protocol, rows in results.items()}


# --- command line ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--policy', default='tvf-small',
                        choices=[name for name in POLICY_NAMES if name != 'tvf'])
    parser.add_argument('--tasks', nargs='+', default=['unseen'],
                        help="task names, spec files, or 'train' / 'unseen' / 'all'")
    parser.add_argument('--episodes', type=int, default=5, help='test episodes per task')
    parser.add_argument('--seed', type=int, default=0, help='base seed of the test seeds')
    parser.add_argument('--gctn', type=Path, default=default_gctn_path())
    parser.add_argument('--vf', type=Path, default=default_vf_path())
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT,
                        help='results JSON; the table goes beside it with .md')
    parser.add_argument('--log-dir', type=Path, default=DEFAULT_LOG_DIR,
                        help="the graph's node logs")
    parser.add_argument('--protocols', nargs='+', choices=PROTOCOLS, default=['paper'],
                        help="'paper': at most one step per block; 'product': up to twice the "
                             'blocks, finishing when the next step would move nothing '
                             '(tvf_sim_bridge.tools.demo.protocol_limits)')
    parser.add_argument('--execution', choices=EXECUTIONS, default='arm',
                        help="how tvf-evaluate's reference run executes actions ('arm': the "
                             "executor's motions on the simulated Panda, as the graph does)")
    parser.add_argument('--reference', type=Path, default=None,
                        help="tvf-evaluate's results.json (or a bench_graph JSON) to use as "
                             'the ROS-free run instead of running it here')
    add_sensor_model_arguments(parser)
    return parser


def load_reference(path: Path, args, specs: Sequence[TaskSpec]) -> Dict[str, Any]:
    """The ROS-free results in `path` (tvf-evaluate's results.json, or the 'tvf-evaluate'
    entry of a bench_graph JSON) for `args.policy` (ValueError when unreadable or when
    its policy, base seed, episodes per task or execution differ from `args`, or a task of
    `specs` is missing)."""
    try:
        document = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f'--reference {path}: cannot read it ({error})') from None
    results = None
    if isinstance(document, dict):  # tvf-evaluate's results, or a bench_graph file's
        results = document.get(EVALUATE, document.get(args.policy, document))
    if not isinstance(results, dict) or not isinstance(results.get('tasks'), dict):
        raise ValueError(f'--reference {path}: no {args.policy} results in it')
    wanted = {'policy': args.policy, 'base_seed': args.seed,
              'episodes_per_task': args.episodes, 'execution': args.execution,
              'sensor_model': args.sensor_model, 'sensor_seed': args.sensor_seed}
    defaults = {'sensor_model': 'off', 'sensor_seed': None}  # files from before the option
    for key, value in wanted.items():
        found = results.get(key, defaults.get(key))
        if found != value:
            raise ValueError(f'--reference {path}: {key} is {found!r}, the '
                             f'arguments want {value!r}')
    missing = [spec.name for spec in specs if spec.name not in results['tasks']]
    if missing:
        raise ValueError(f'--reference {path}: no results for task(s) {missing}')
    return results


def _checked(args) -> List[TaskSpec]:
    """The task specs; ValueError for a bad argument or a missing checkpoint."""
    if args.episodes < 1 or args.seed < 0:
        raise ValueError(f'--episodes must be >= 1 and --seed >= 0, got {args.episodes} and '
                         f'{args.seed}')
    if args.output.suffix != '.json':
        raise ValueError(f'--output must name a .json file, got {args.output}')
    needed = {'oracle': (), 'gctn': (args.gctn,)}.get(args.policy, (args.gctn, args.vf))
    missing = [str(path) for path in needed if not path.is_file()]
    if missing:
        raise ValueError(f'missing checkpoint(s) {missing}: train the models first, or pass '
                         f'--gctn / --vf')
    sim_bridge_sensor_parameters(args)
    return resolve_tasks(args.tasks)


def run_reference(args, specs: Sequence[TaskSpec]) -> Dict[str, Any]:
    """tvf-evaluate's loop on the test seeds of `specs`, as `args` say."""
    with SimWorld(with_robot=args.execution == 'arm',
                  sensor_model=sensor_model_from_arguments(args)) as world:
        policy = load_sim_policy(args.policy, world, gctn_path=args.gctn, vf_path=args.vf)
        with tqdm(total=len(specs) * args.episodes, unit='episode', desc=EVALUATE,
                  file=sys.stderr) as progress:
            results = evaluate_policy(policy, specs, args.episodes, world,
                                      base_seed=args.seed, progress=progress,
                                      execution=args.execution)
    return dict(results, sensor_model=args.sensor_model, sensor_seed=args.sensor_seed)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        specs = _checked(args)
        reference = None if args.reference is None else \
            load_reference(args.reference, args, specs)
    except ValueError as error:
        return refuse(error)
    started = time.monotonic()
    code_commit = git_commit()  # the code this run starts, whatever lands meanwhile
    variant = TVF_VARIANTS.get(args.policy)
    print(f'bench_graph: policy {args.policy}{f" (K, depth = {variant})" if variant else ""}, '
          f'{len(specs)} task(s) x {args.episodes} episode(s), base seed {args.seed}, '
          f'sensor model {args.sensor_model}', flush=True)
    evaluated = reference if reference is not None else run_reference(args, specs)
    payload: Dict[str, Any] = {
        'policy': args.policy, 'tasks': [spec.name for spec in specs],
        'episodes_per_task': args.episodes, 'base_seed': args.seed, 'code_commit': code_commit,
        'tvf_evaluate_execution': args.execution, 'sensor_model': args.sensor_model,
        'sensor_seed': args.sensor_seed,
        'tvf_evaluate_from': 'this run' if args.reference is None else str(args.reference),
        'checkpoints': {'gctn': str(args.gctn.resolve()), 'vf': str(args.vf.resolve())},
        'phases': {'perception': 'camera capture stamp to the heightmap at the driver',
                   'planning': 'that heightmap at the driver to the command at the driver',
                   'execution': "the command to the executor's final status at the driver"},
        EVALUATE: evaluated, 'complete': False}

    def on_task(protocol: str, done: Dict[str, Dict[str, Any]]) -> None:
        payload[PROTOCOL_KEYS[protocol]] = dict(
            graph_results(args.policy, args.episodes, args.seed, done), protocol=protocol)
        payload['wall_time_s'] = time.monotonic() - started
        write_bench(args.output, payload)

    previous_handler = signal.signal(signal.SIGTERM, raise_on_sigterm)
    try:
        for protocol, done in run_graph(args, specs, evaluated, on_task).items():
            on_task(protocol, done)
    except DemoError as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous_handler)
    payload['complete'] = True
    markdown_path = write_bench(args.output, payload)
    print(markdown_path.read_text(), end='')
    print(f'wrote {args.output} and {markdown_path} in {time.monotonic() - started:.0f} s',
          file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
