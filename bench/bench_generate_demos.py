"""Wall time of generating the 60 training demos (10 per training task) from scratch.

    .venv/bin/python bench/bench_generate_demos.py [--output bench/results/generate_demos.json]

Runs tvf-generate-demos into a fresh temporary folder (or --data, which must be empty)
and records its summary (accepted and rejected demos per task) and wall time.
"""

import argparse
import json
from pathlib import Path
import sys
import tempfile
import time

from tvf_perception.atomic_io import atomic_write_json
from tvf_sim_bridge.tools import generate_demos


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--episodes', type=int, default=10)
    parser.add_argument('--data', type=Path, default=None)
    parser.add_argument('--output', type=Path, default=Path('bench/results/generate_demos.json'))
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:
        data = args.data or Path(scratch)
        if data.exists() and any(data.iterdir()):
            parser.error(f'{data} is not empty: the benchmark times generation from scratch')
        started = time.monotonic()
        generate_demos.main(['--tasks', 'train', '--episodes', str(args.episodes),
                             '--split', 'train', '--output', str(data)])
        wall = time.monotonic() - started
        summary = json.loads((data / 'train' / 'summary.json').read_text())
    report = {'wall_time_s': wall, 'demos': args.episodes * len(summary['tasks']),
              'summary': summary}
    atomic_write_json(args.output, report)
    print(f'{report["demos"]} demos in {wall:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
