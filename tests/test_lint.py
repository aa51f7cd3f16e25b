"""One style everywhere: the flake8 configuration that ament_flake8 applies (.flake8)."""

import subprocess
import sys


def test_flake8_clean(repo_root):
    targets = ['tvf_perception', 'tvf_sim_bridge', 'tvf_executor', 'tvf_planner', 'tests',
               'bench']
    result = subprocess.run([sys.executable, '-m', 'flake8', *targets], cwd=repo_root,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
