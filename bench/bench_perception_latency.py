"""Perception latency through the graph: from the camera capture to the map, stage by stage.

    .venv/bin/python bench/bench_perception_latency.py [--duration 60] [--conditions as-is
        loaded] [--output bench/results/perception_latency.json]

Starts the sim bridge and the perception node as tvf-demo does (one private ROS domain, the
same parameters) and a driver node that records, for every capture, when the capture's
camera_info reached it (the bridge publishes it as soon as the capture's last camera is
rendered, just before its images) and when the fused map stamped with that capture arrived.
Per capture (ROS clock, ns; the stamp is when the scene was captured):
- rendered: capture stamp to its camera_info at the driver (rendering the cameras);
- to_map: from there to the map at the driver (images to perception, frame sync, fusion,
  the map to its subscriber); a planner subscribes the map the same way;
- total: capture stamp to the map.
Each condition runs `--duration` seconds on a fresh graph after it is up: `as-is` on the
machine as it is (its load average says how quiet), `loaded` with one more process
spinning a core at 100 %
(`python -c 'while True: pass'` at this process's nice level). The load average at start
and end is recorded. Captures whose map never came are counted as lost. OUTPUT (JSON) and
OUTPUT with .md are written atomically after each condition.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import time
from typing import Any, Dict, List, Optional

from tvf_perception.atomic_io import atomic_write_bytes, atomic_write_json
from tvf_perception.frame_sync import NS_PER_S
from tvf_sim_bridge.tools.demo import (_child_specs, DEFAULT_SEED, DEFAULT_TASK, DemoDriver,
                                       ProtocolLimits, ros_environment, running_graph)
from tvf_sim_bridge.tools.evaluate import timing_summary

DEFAULT_OUTPUT = Path('bench/results/perception_latency.json')
DEFAULT_LOG_DIR = Path('runs/bench_perception_latency/logs')
CONDITIONS = ('as-is', 'loaded')
STAGES = ('rendered', 'to_map', 'total')
TRANSPORTS = ('large-shm', 'default')


def capture_stages(rendered_ns: Dict[int, int], map_arrivals: List[Any]) -> Dict[str, Any]:
    """Per-stage timing summaries (timing_summary) of the captures with a map and a
    camera_info; `rendered_ns`: camera_info arrival by stamp, `map_arrivals`:
    StampedArrival of each map (first arrival of a stamp counts)."""
    first_map: Dict[int, int] = {}
    for arrival in map_arrivals:
        first_map.setdefault(arrival.stamp_ns, arrival.arrival_ns)
    times: Dict[str, List[float]] = {stage: [] for stage in STAGES}
    for stamp, map_ns in first_map.items():
        times['total'].append((map_ns - stamp) / NS_PER_S)
        if stamp in rendered_ns:
            times['rendered'].append((rendered_ns[stamp] - stamp) / NS_PER_S)
            times['to_map'].append((map_ns - rendered_ns[stamp]) / NS_PER_S)
    result = {stage: timing_summary(values) for stage, values in times.items()}
    result['captures'] = len(rendered_ns)
    result['maps'] = len(first_map)
    result['lost'] = len(set(rendered_ns) - set(first_map))
    return result


def run_condition(condition: str, duration_s: float, log_dir: Path,
                  large_images: bool) -> Dict[str, Any]:
    args = argparse.Namespace(policy='oracle', task=DEFAULT_TASK, seed=DEFAULT_SEED)
    specs = [spec for spec in _child_specs(args, ProtocolLimits(max_steps=1))
             if spec.name in ('sim_bridge', 'perception')]
    _, env = ros_environment(None, large_images)
    hog: Optional[subprocess.Popen] = None
    load_start = os.getloadavg()[0]
    try:
        with running_graph(specs, env, log_dir / condition) as driver:
            driver.say(f'{condition}: graph up in '
                       f'{wait_for_graph_without_planner(driver):.1f} s')
            if condition == 'loaded':
                hog = subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                                       stdin=subprocess.DEVNULL)
            driver.rendered_ns.clear()
            driver.maps.arrivals.clear()
            end = time.monotonic() + duration_s
            driver.spin_until(lambda: time.monotonic() > end, duration_s + 5.0,
                              'the end of the run')
            # Maps of the last captures may still be on their way.
            rendered = {stamp: ns for stamp, ns in driver.rendered_ns.items()
                        if ns <= driver.now_ns() - 2 * NS_PER_S}
            stages = capture_stages(rendered, list(driver.maps.arrivals))
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    stages.update(condition=condition, duration_s=duration_s, load_average_start=load_start,
                  load_average_end=os.getloadavg()[0],
                  transport='large-shm' if large_images else 'default')
    return stages


def wait_for_graph_without_planner(driver: DemoDriver) -> float:
    """wait_for_graph minus the planner: until the first map has come."""
    began = time.monotonic()
    driver.spin_until(lambda: driver.maps.latest is not None, 90.0, 'the first heightmap')
    return time.monotonic() - began


def _cell(summary: Dict[str, Any]) -> str:
    if summary['median_s'] is None:
        return '-'
    return f'{summary["median_s"]:.3f} / {summary["p90_s"]:.3f}'


def latency_markdown(results: List[Dict[str, Any]]) -> str:
    lines = ['# Perception latency: camera capture to the map, per stage', '',
             'Median / p90 s over the captures of each condition (bench_perception_latency.py;'
             ' the driver subscribes the map as the planner does).', '',
             '| transport | condition | load avg (start-end) | captures | maps | lost | '
             'capture to rendered | rendered to map | capture to map |',
             '|---|---|---|---:|---:|---:|---:|---:|---:|']
    for row in results:
        lines.append(f'| {row["transport"]} | {row["condition"]} | '
                     f'{row["load_average_start"]:.1f}-'
                     f'{row["load_average_end"]:.1f} | {row["captures"]} | {row["maps"]} | '
                     f'{row["lost"]} | ' + ' | '.join(_cell(row[stage]) for stage in STAGES)
                     + ' |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=60.0,
                        help='seconds recorded per condition')
    parser.add_argument('--conditions', nargs='+', choices=CONDITIONS, default=list(CONDITIONS))
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument('--log-dir', type=Path, default=DEFAULT_LOG_DIR)
    parser.add_argument('--transport', choices=TRANSPORTS, default=TRANSPORTS[0],
                        help='large-shm: tvf_perception fastdds_large_images.xml (as '
                        'tvf-demo); default: Fast DDS as installed (one per process: run twice '
                        'to compare)')
    parser.add_argument('--append', action='store_true',
                        help='keep the conditions already in OUTPUT (another transport)')
    args = parser.parse_args(argv)
    if not args.duration > 0:
        print('error: --duration must be > 0', file=sys.stderr)
        return 2
    results = json.loads(args.output.read_text())['conditions'] \
        if args.append and args.output.is_file() else []
    for condition in args.conditions:
        results.append(run_condition(condition, args.duration, args.log_dir / args.transport,
                                     args.transport == TRANSPORTS[0]))
        atomic_write_json(args.output, {'conditions': results})
        atomic_write_bytes(args.output.with_suffix('.md'), latency_markdown(results).encode())
        print(latency_markdown(results), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
