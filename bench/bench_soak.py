"""Soak: the graph runs many episodes in a row without restarting any node.

    .venv/bin/python bench/bench_soak.py [--episodes 100] [--policy gctn]
        [--tasks stair-2 plane-t] [--protocol product] [--seed 0]
        [--sensor-model d4xx_combined [--sensor-seed N]]
        [--output bench/results/soak.json] [--log-dir runs/bench_soak/logs]

Starts the graph once, as tvf-demo does (sim_bridge_node, perception_node, executor_node,
planner_node as subprocesses on a private ROS domain), then runs `--episodes` episodes
through it, the tasks taken in turn with test seeds --seed, --seed + 1, ... (the sim
bridge's reset / show_goal / evaluate services between episodes; nothing is restarted).
The planner's step limits are those of `--protocol` for the task with the most blocks
(tasks of one size keep the protocol exact). `--sensor-model` gives the sim bridge's cameras
a real camera's faults, as tvf-demo's option does.

Recorded per episode: success, progress, the planner's final status, every step's phases
(perception, planning, execution as bench_graph measures them) and executor outcome, the
episode's error (a service refused, a timeout), the ERROR and FATAL lines each node logged
during it (those of the start-up apart), and each node's resident memory (VmRSS of
/proc/<pid>/status) after it; the resident memory also before the first episode. A node
restarted when its process is no longer the one started (it exited: the soak stops there).
A step is stuck when no final executor status came for its command, or a phase took longer
than STUCK_PHASE_S; an episode is stuck when the planner gave no final status within the
episode timeout. The memory floor counts from the end of the first (warm-up) episode.

OUTPUT (JSON: the summary, then every episode) and OUTPUT with .md (the summary with the
floors: EPISODES_FLOOR episodes run, whatever --episodes says, no node restarted, no stuck
step or episode, each node's memory growth at most RSS_GROWTH_LIMIT_MB) are rewritten
atomically after every episode, so an interrupted soak keeps what it measured.
"""

import argparse
from dataclasses import asdict
import os
from pathlib import Path
import re
import signal
import sys
import time
from typing import Any, Dict, List, Mapping, Optional, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_graph import (EPISODE_TIMEOUT_BASE_S, EPISODE_TIMEOUT_PER_BLOCK_S,  # noqa: E402
                         failure_check, phase_summaries, step_timings)

from tvf_perception import ros_interfaces  # noqa: E402
from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json  # noqa: E402
from tvf_planner.learning.dataset import episode_seed  # noqa: E402
from tvf_planner.models.shipped import default_gctn_path, default_vf_path  # noqa: E402
from tvf_planner.search.policies import POLICY_NAMES  # noqa: E402
from tvf_sim_bridge.sensor_model import add_sensor_model_arguments  # noqa: E402
from tvf_sim_bridge.tasks import load_task  # noqa: E402
from tvf_sim_bridge.tools.demo import (_child_specs, DemoDriver, DemoError,  # noqa: E402
                                       protocol_limits, PROTOCOLS, raise_on_sigterm,
                                       ros_environment, run_episode, running_graph,
                                       sim_bridge_sensor_parameters, wait_for_graph)

DEFAULT_OUTPUT = Path('bench/results/soak.json')
DEFAULT_LOG_DIR = Path('runs/bench_soak/logs')
RSS_GROWTH_LIMIT_MB = 50.0
# The floor: this many episodes in a row (a shorter --episodes run reports it unmet).
EPISODES_FLOOR = 100
# A step phase (perception, planning or execution) longer than this counts as stuck.
STUCK_PHASE_S = 60.0
_ERROR_LINE = re.compile(r'^\[(ERROR|FATAL)\]')


# --- measurements --------------------------------------------------------------------------
def resident_mb(pid: int) -> Optional[float]:
    """VmRSS of process `pid` in MB (10^6 bytes), None when it is gone."""
    try:
        with open(f'/proc/{pid}/status') as status:
            for line in status:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) * 1024 / 1e6
    except OSError:
        return None
    return None


class LogWatcher:
    """The lines a node's log gained since the last call, ERROR and FATAL ones only."""

    def __init__(self, path: Path):
        self._path = path
        self._offset = 0

    def new_errors(self) -> List[str]:
        try:
            with open(self._path, 'rb') as log:
                log.seek(self._offset)
                text = log.read()
        except OSError:
            return []
        # Only whole lines; a partial last line is read next time.
        end = text.rfind(b'\n') + 1
        self._offset += end
        return [line for line in text[:end].decode(errors='replace').splitlines()
                if _ERROR_LINE.match(line)]


# --- summary -------------------------------------------------------------------------------
def stuck_steps(steps: Sequence[Mapping[str, Any]], bound_s: float = STUCK_PHASE_S
                ) -> List[int]:
    """1-based indices of the steps with no final executor status or a phase over bound_s."""
    stuck = []
    for index, step in enumerate(steps, 1):
        phases = [step.get(f'{phase}_s') for phase in ('perception', 'planning', 'execution')]
        if step.get('executor_state') is None or \
                any(value is not None and value > bound_s for value in phases):
            stuck.append(index)
    return stuck


def soak_summary(episodes: Sequence[Mapping[str, Any]], rss_start: Mapping[str, float],
                 restarted: Sequence[str], episodes_floor: int = EPISODES_FLOOR,
                 rss_limit_mb: float = RSS_GROWTH_LIMIT_MB) -> Dict[str, Any]:
    """The soak's summary and floors from its episode records (each with success,
    stuck_steps, stuck, error, errors_logged {node: [lines]}, rss_mb {node: MB}),
    the memory before the first episode and the nodes that restarted.

    The memory floor is on the growth from the end of the first episode to the end of the
    last: the first episode is the warm-up (the planner's first inferences allocate the
    networks' working memory once, about 50 MB); the growth from before it is reported
    beside it."""
    nodes = list(rss_start)
    rss = {}
    for node in nodes:
        samples = [e['rss_mb'][node] for e in episodes if e['rss_mb'].get(node) is not None]
        end = samples[-1] if samples else None
        # After the first episode: what the node keeps growing once warmed up.
        after_first = samples[0] if samples else None
        rss[node] = {'start_mb': rss_start[node], 'end_mb': end,
                     'max_mb': max([rss_start[node], *samples]),
                     'growth_mb': None if end is None else end - rss_start[node],
                     'growth_after_first_episode_mb':
                         None if end is None else end - after_first}
    steps = [step for e in episodes for step in e['steps']]
    failures = [{'episode': e['episode'], 'step': index, 'state': step['executor_state'],
                 'check': failure_check(step['executor_state'], step['executor_message'] or ''),
                 'message': step['executor_message']}
                for e in episodes for index, step in enumerate(e['steps'], 1)
                if step['executor_state'] in ('failed', 'rejected')]
    stuck = [{'episode': e['episode'], 'steps': e['stuck_steps'], 'episode_stuck': e['stuck']}
             for e in episodes if e['stuck_steps'] or e['stuck']]
    logged = {node: sum(len(e['errors_logged'].get(node, [])) for e in episodes)
              for node in nodes}
    growth_ok = all(row['growth_after_first_episode_mb'] is not None
                    and row['growth_after_first_episode_mb'] <= rss_limit_mb
                    for row in rss.values())
    floors = {
        'episodes': {'wanted': episodes_floor, 'run': len(episodes),
                     'ok': len(episodes) >= episodes_floor},
        'no_node_restarted': {'restarted': list(restarted), 'ok': not restarted},
        'no_stuck_state': {'stuck': len(stuck), 'ok': not stuck},
        'rss_growth': {'limit_mb': rss_limit_mb, 'ok': growth_ok},
    }
    return {
        'episodes': len(episodes),
        'successes': sum(1 for e in episodes if e['success']),
        'success_rate': (sum(1 for e in episodes if e['success']) / len(episodes))
        if episodes else None,
        'episode_errors': [{'episode': e['episode'], 'error': e['error']}
                           for e in episodes if e['error']],
        'executor_failures': failures, 'steps': len(steps), **phase_summaries(steps),
        'stuck': stuck, 'errors_logged': logged, 'rss': rss, 'floors': floors,
        'floors_met': all(floor['ok'] for floor in floors.values()),
    }


def _mb(value: Optional[float]) -> str:
    return '-' if value is None else f'{value:.1f}'


def soak_markdown(summary: Mapping[str, Any], settings: Mapping[str, Any]) -> str:
    floors = summary['floors']
    yes = {True: 'yes', False: '**no**'}
    sensor = settings.get('sensor_model', 'off')
    camera = '' if sensor in (None, 'off') else f', sensor model {sensor}'
    lines = [
        '# Soak: the graph, many episodes without restarting a node', '',
        f'Policy {settings["policy"]}, tasks {", ".join(settings["tasks"])}, protocol '
        f'{settings["protocol"]}{camera}, test seeds from {settings["seed"]}; load average '
        f'{settings["load_average_start"]:.1f} at start, {settings["load_average_end"]:.1f} '
        f'at the last episode; {settings["wall_time_s"] / 60:.1f} min.', '',
        '| floor | measured | met |', '|---|---|---|',
        f'| {floors["episodes"]["wanted"]} episodes | {floors["episodes"]["run"]} | '
        f'{yes[floors["episodes"]["ok"]]} |',
        f'| no node restarted | '
        f'{", ".join(floors["no_node_restarted"]["restarted"]) or "none"} | '
        f'{yes[floors["no_node_restarted"]["ok"]]} |',
        f'| no stuck state | {floors["no_stuck_state"]["stuck"]} episode(s) with a stuck step '
        f'or run | {yes[floors["no_stuck_state"]["ok"]]} |',
        f'| resident memory growth <= {floors["rss_growth"]["limit_mb"]:.0f} MB per node, after '
        f'the first (warm-up) episode | ' + ', '.join(
            f'{node} {_mb(row["growth_after_first_episode_mb"])} MB'
            for node, row in summary['rss'].items())
        + f' | {yes[floors["rss_growth"]["ok"]]} |', '',
        f'Success: {summary["successes"]} of {summary["episodes"]} episodes; '
        f'{summary["steps"]} steps, {len(summary["executor_failures"])} executor failures or '
        f'rejections; {len(summary["episode_errors"])} episode errors.', '',
        '| node | RSS start MB | end MB | max MB | growth MB | growth after the first '
        'episode MB | ERROR lines logged |', '|---|---:|---:|---:|---:|---:|---:|']
    for node, row in summary['rss'].items():
        lines.append(f'| {node} | {_mb(row["start_mb"])} | {_mb(row["end_mb"])} | '
                     f'{_mb(row["max_mb"])} | {_mb(row["growth_mb"])} | '
                     f'{_mb(row["growth_after_first_episode_mb"])} | '
                     f'{summary["errors_logged"][node]} |')
    phases = [(name, summary[f'{name}_time_s']) for name in
              ('perception', 'planning', 'execution')]
    startup = sum(len(found) for found in settings.get('startup_errors_logged', {}).values())
    lines += ['', f'ERROR lines logged while the graph started (before the first episode): '
              f'{startup}.']
    lines += ['', 'Step phases, median / p90 s: ' + ', '.join(
        f'{name} {_mb_s(row)}' for name, row in phases) + '.']
    if summary['executor_failures']:
        lines += ['', '| episode | step | state | check | message |', '|---:|---:|---|---|---|']
        lines += [f'| {f["episode"]} | {f["step"]} | {f["state"]} | {f["check"]} | '
                  f'{f["message"]} |' for f in summary['executor_failures']]
    if summary['episode_errors']:
        lines += ['', 'Episode errors:', '']
        lines += [f'- episode {e["episode"]}: {e["error"]}' for e in summary['episode_errors']]
    return '\n'.join(lines) + '\n'


def _mb_s(row: Mapping[str, Any]) -> str:
    if not row.get('steps'):
        return '-'
    return f'{row["median_s"]:.3f} / {row["p90_s"]:.3f}'


# --- the run -------------------------------------------------------------------------------
def soak_episode(driver: DemoDriver, index: int, task: str, seed: int, timeout_s: float,
                 watchers: Mapping[str, LogWatcher], pids: Mapping[str, int]
                 ) -> Dict[str, Any]:
    began = time.monotonic()
    run, error = None, ''
    try:
        run = run_episode(driver, task, seed, timeout_s)
    except DemoError as failure:
        driver.check_children()  # a node that exited ends the soak
        error = str(failure)
        driver.say(f'episode {index} failed: {error}')
        try:
            driver.trigger(ros_interfaces.STOP_SERVICE)
            driver.spin_until(lambda: all(c.stamp_ns in driver.executor_finals
                                          for c in driver.command_arrivals),
                              EPISODE_TIMEOUT_PER_BLOCK_S, 'the last command to end')
        except DemoError as again:
            driver.check_children()
            error += f'; then: {again}'
    steps = []
    if driver.run_started_ns is not None:
        commands = [arrival for arrival, message in
                    zip(driver.command_arrivals, driver.commands) if len(message.poses) == 2]
        steps = [asdict(step) for step in step_timings(
            driver.maps.arrivals, commands, driver.executor_finals, driver.run_started_ns,
            driver.rendered_ns)]
    return {'episode': index, 'task': task, 'seed': seed,
            'success': bool(run is not None and run.score.get('success', False)),
            'progress': None if run is None else float(run.score.get('progress', 0.0)),
            'planner_status': driver.planner_status, 'error': error,
            'stuck': 'waiting for the planner to finish' in error,
            'steps': steps, 'stuck_steps': stuck_steps(steps),
            'wall_time_s': time.monotonic() - began,
            'errors_logged': {node: watcher.new_errors() for node, watcher in watchers.items()},
            'rss_mb': {node: resident_mb(pid) for node, pid in pids.items()}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--episodes', type=int, default=100)
    parser.add_argument('--policy', default='gctn', choices=POLICY_NAMES)
    parser.add_argument('--tasks', nargs='+', default=['stair-2', 'plane-t'])
    parser.add_argument('--protocol', choices=PROTOCOLS, default='product')
    parser.add_argument('--seed', type=int, default=0, help='first test seed index')
    parser.add_argument('--gctn', type=Path, default=default_gctn_path())
    parser.add_argument('--vf', type=Path, default=default_vf_path())
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument('--log-dir', type=Path, default=DEFAULT_LOG_DIR)
    add_sensor_model_arguments(parser)
    args = parser.parse_args(argv)
    try:
        if args.episodes < 1 or args.seed < 0:
            raise ValueError('--episodes must be >= 1 and --seed >= 0')
        specs = [load_task(name) for name in args.tasks]
        sim_bridge_sensor_parameters(args)
    except (ValueError, FileNotFoundError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, raise_on_sigterm)
    largest = max(specs, key=lambda spec: spec.num_blocks)
    limits = protocol_limits(args.protocol, largest.num_blocks)
    timeout_s = EPISODE_TIMEOUT_BASE_S + EPISODE_TIMEOUT_PER_BLOCK_S * limits.max_steps
    demo_args = argparse.Namespace(policy=args.policy, gctn=args.gctn, vf=args.vf,
                                   task=specs[0].name, seed=episode_seed('test', args.seed),
                                   sensor_model=args.sensor_model,
                                   sensor_seed=args.sensor_seed)
    domain_id, env = ros_environment(None)
    settings = {'policy': args.policy, 'tasks': [spec.name for spec in specs],
                'protocol': args.protocol, 'seed': args.seed, **limits.planner_parameters(),
                'sensor_model': args.sensor_model, 'sensor_seed': args.sensor_seed,
                'episode_timeout_s': timeout_s,
                'load_average_start': os.getloadavg()[0]}
    print(f'bench_soak: {args.episodes} episodes of {settings["tasks"]}, policy '
          f'{args.policy}, ROS_DOMAIN_ID={domain_id}; logs in {args.log_dir}', flush=True)
    began = time.monotonic()
    episodes: List[Dict[str, Any]] = []
    restarted: List[str] = []
    with running_graph(_child_specs(demo_args, limits), env, args.log_dir) as driver:
        driver.say(f'graph up in {wait_for_graph(driver):.1f} s')
        pids = {child.name: child.process.pid for child in driver.children}
        watchers = {child.name: LogWatcher(child.log_path) for child in driver.children}
        settings['startup_errors_logged'] = {node: watcher.new_errors()
                                             for node, watcher in watchers.items()}
        rss_start = {node: resident_mb(pid) for node, pid in pids.items()}
        for index in range(args.episodes):
            spec = specs[index % len(specs)]
            seed = episode_seed('test', args.seed + index // len(specs))
            try:
                episodes.append(soak_episode(driver, index + 1, spec.name, seed, timeout_s,
                                             watchers, pids))
            except DemoError as exited:  # a node exited: it would have to be restarted
                restarted = [child.name for child in driver.children
                             if child.process.poll() is not None]
                driver.say(f'soak stopped: {exited}')
            last = episodes[-1] if episodes else None
            if last is not None:
                driver.say(f'episode {last["episode"]} ({spec.name} seed {seed}): success '
                           f'{last["success"]}, rss ' + ', '.join(
                               f'{node} {_mb(mb)} MB' for node, mb in last['rss_mb'].items()))
            settings.update(wall_time_s=time.monotonic() - began,
                            load_average_end=os.getloadavg()[0])
            summary = soak_summary(episodes, rss_start, restarted)
            atomic_write_json(args.output, {'settings': settings, 'summary': summary,
                                            'complete': len(episodes) == args.episodes,
                                            'episodes': episodes})
            atomic_write_bytes(args.output.with_suffix('.md'),
                               soak_markdown(summary, settings).encode())
            if restarted:
                break
    print(soak_markdown(summary, settings), flush=True)
    return 0 if summary['floors_met'] else 1


if __name__ == '__main__':
    sys.exit(main())
