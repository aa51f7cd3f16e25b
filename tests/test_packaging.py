"""The colcon workspace builds, and what `ros2 run` would execute is there and runs."""

import os
from pathlib import Path
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import pytest

PACKAGES = ('tvf_perception', 'tvf_sim_bridge', 'tvf_executor', 'tvf_planner')


@pytest.mark.parametrize('package', PACKAGES)
def test_package_is_ament_python(repo_root, package):
    root = repo_root / package
    manifest = ElementTree.parse(root / 'package.xml').getroot()
    assert manifest.get('format') == '3'
    assert manifest.findtext('name') == package
    assert manifest.find('export/build_type').text == 'ament_python'
    assert (root / 'resource' / package).is_file()
    assert (root / package / '__init__.py').is_file()
    assert f'$base/lib/{package}' in (root / 'setup.cfg').read_text()
    link = repo_root / 'ros2_ws' / 'src' / package
    assert link.is_symlink() and link.resolve() == root.resolve()


def test_colcon_builds_workspace_and_installs_executables(repo_root, tmp_path):
    colcon = Path(sys.executable).parent / 'colcon'
    assert colcon.is_file(), 'colcon is part of the pinned venv'
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}{os.pathsep}{os.environ["PATH"]}')
    result = subprocess.run(
        [str(colcon), '--log-base', str(tmp_path / 'log'), 'build', '--symlink-install',
         '--base-paths', str(repo_root / 'ros2_ws' / 'src'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install')],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert '4 packages finished' in result.stdout
    for package in PACKAGES:
        assert (tmp_path / 'install' / package / 'share' / package / 'package.xml').is_file()
    executable = tmp_path / 'install' / 'tvf_sim_bridge' / 'lib' / 'tvf_sim_bridge'
    executable = executable / 'tvf-generate-demos'
    assert os.access(executable, os.X_OK)
    shown = subprocess.run([str(executable), '--help'], env=env, capture_output=True, text=True,
                           timeout=120)
    assert shown.returncode == 0, shown.stderr
    assert '--episodes' in shown.stdout
    # colcon --symlink-install may leave egg-info next to the sources; those are ignored.
    shutil.rmtree(tmp_path / 'build', ignore_errors=True)
