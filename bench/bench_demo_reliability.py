"""How often `make demo` builds the structure: tvf-demo run again and again, as is and with
another CPU-bound process running.

    .venv/bin/python bench/bench_demo_reliability.py [--runs 10] [--loaded-runs 5]
        [--output bench/results/demo_reliability.json] [-- extra tvf-demo arguments]

Runs tvf-demo (its defaults: TVF-Large, stair-2, test seed 1, the product protocol)
`--runs` times in a row on the machine as it is, then `--loaded-runs` times while one more
process spins a core at 100 % (`python -c 'while True: pass'` at the default nice level,
started before the run and stopped after it; it runs at the bench's nice level, as the
demo does). Each run's exit code (0 only when the
bridge scores the structure built), wall time, planner status, score, executor outcomes
per step and the end of its error output are recorded; OUTPUT (JSON) and OUTPUT with .md
are rewritten atomically after every run. Every run writes its own tvf-demo output
folder under --work-dir.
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

DEFAULT_OUTPUT = Path('bench/results/demo_reliability.json')
DEFAULT_WORK_DIR = Path('runs/demo_reliability')
RUN_TIMEOUT_S = 900.0


def _demo_command() -> List[str]:
    script = Path(sys.executable).parent / 'tvf-demo'
    return [str(script)] if script.is_file() else \
        [sys.executable, '-m', 'tvf_sim_bridge.tools.demo']


def _executor_outcomes(log_text: str) -> List[str]:
    return [line.split('executor: ', 1)[1] for line in log_text.splitlines()
            if '] executor: ' in line]


def run_once(index: int, condition: str, work_dir: Path, extra: List[str]) -> Dict[str, Any]:
    output = work_dir / f'{condition}_{index:02d}'
    hog: Optional[subprocess.Popen] = None
    if condition == 'loaded':
        hog = subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                               stdin=subprocess.DEVNULL)
    began = time.monotonic()
    try:
        done = subprocess.run(_demo_command() + ['--output', str(output)] + extra,
                              capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                              env=dict(os.environ, PYTHONUNBUFFERED='1'))
        code, stdout, stderr = done.returncode, done.stdout, done.stderr
    except subprocess.TimeoutExpired as expired:
        code = None
        stdout = expired.stdout.decode(errors='replace') if expired.stdout else ''
        stderr = f'timed out after {RUN_TIMEOUT_S:.0f} s'
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    wall_s = time.monotonic() - began
    summary_path = output / 'summary.json'
    summary = json.loads(summary_path.read_text()) if code is not None and \
        summary_path.is_file() else {}
    return {'run': index, 'condition': condition, 'exit_code': code,
            'built': bool(summary.get('evaluation', {}).get('success', False)),
            'wall_time_s': wall_s, 'planner_status': summary.get('planner_status'),
            'evaluation': summary.get('evaluation'), 'steps': len(summary.get('steps', [])),
            'executor_outcomes': _executor_outcomes(stdout),
            'errors': [line for line in stderr.splitlines() if line.startswith('error')][-3:],
            'output': str(output)}


def summarise(runs: List[Dict[str, Any]]) -> Dict[str, Any]:
    table = {}
    for condition in ('as_is', 'loaded'):
        rows = [r for r in runs if r['condition'] == condition]
        table[condition] = {'runs': len(rows), 'built': sum(r['built'] for r in rows),
                            'exit_0': sum(r['exit_code'] == 0 for r in rows),
                            'exit_0_and_not_built': sum(r['exit_code'] == 0 and not r['built']
                                                        for r in rows)}
    return table


def markdown(payload: Dict[str, Any]) -> str:
    lines = ['# `make demo` reliability (tvf-demo defaults: ' + payload['demo'] + ')', '',
             '| condition | runs | built | exit 0 | exit 0 but not built |',
             '|---|---:|---:|---:|---:|']
    for condition, row in payload['summary'].items():
        lines.append(f'| {condition} | {row["runs"]} | {row["built"]} | {row["exit_0"]} | '
                     f'{row["exit_0_and_not_built"]} |')
    lines += ['', '| condition | run | exit | built | steps | planner | wall s | executor '
              'outcomes |', '|---|---:|---:|---|---:|---|---:|---|']
    for r in payload['runs']:
        lines.append(f'| {r["condition"]} | {r["run"]} | {r["exit_code"]} | {r["built"]} | '
                     f'{r["steps"]} | {r["planner_status"]} | {r["wall_time_s"]:.0f} | '
                     f'{"; ".join(r["executor_outcomes"]) or "-"} |')
    lines += ['', "'loaded': one more process spinning a core at 100 % (python -c 'while True: "
              "pass', at the bench's own nice level, as the demo) during the run.",
              f'Nice level of the bench, the demo and the spinner: {payload.get("nice")}; '
              f'{payload["cpu_count"]} CPUs; load average (1, 5, 15 min) at the start: '
              f'{payload["load_average_at_start"]}.']
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=10)
    parser.add_argument('--loaded-runs', type=int, default=5)
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument('--work-dir', type=Path, default=DEFAULT_WORK_DIR)
    parser.add_argument('demo_args', nargs='*', help='passed on to tvf-demo (after --)')
    parser.add_argument('--from-json', type=Path, default=None,
                        help='rewrite the Markdown of an earlier OUTPUT, running nothing')
    args = parser.parse_args(argv)
    if args.from_json is not None:
        payload = json.loads(args.from_json.read_text())
        atomic_write_bytes(args.output.with_suffix('.md'), markdown(payload).encode())
        return 0
    if args.runs < 0 or args.loaded_runs < 0 or args.output.suffix != '.json':
        print('error: --runs and --loaded-runs must be >= 0, --output a .json file',
              file=sys.stderr)
        return 2
    payload: Dict[str, Any] = {
        'demo': ' '.join(['tvf-demo'] + args.demo_args) + ' (TVF-Large, stair-2, seed 1, '
                'product protocol unless overridden)',
        'load_average_at_start': [round(v, 2) for v in os.getloadavg()],
        'cpu_count': os.cpu_count(), 'nice': os.nice(0), 'runs': [], 'complete': False}
    plan = [('as_is', i) for i in range(1, args.runs + 1)] + \
        [('loaded', i) for i in range(1, args.loaded_runs + 1)]
    for condition, index in plan:
        payload['runs'].append(run_once(index, condition, args.work_dir, args.demo_args))
        last = payload['runs'][-1]
        print(f'{condition} {index}: exit {last["exit_code"]}, built {last["built"]}, '
              f'{last["planner_status"]}, {last["wall_time_s"]:.0f} s '
              f'{last["errors"] or ""}', flush=True)
        payload['summary'] = summarise(payload['runs'])
        payload['complete'] = len(payload['runs']) == len(plan)
        atomic_write_json(args.output, payload)
        atomic_write_bytes(args.output.with_suffix('.md'), markdown(payload).encode())
    print(markdown(payload), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
