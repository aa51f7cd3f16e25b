"""The colcon workspace builds (with --symlink-install, and without it into a plain install
that ships the models), and what `ros2 run` would execute is there and runs."""

import os
from pathlib import Path
import random
import shutil
import signal
import subprocess
import sys
import time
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


def _source_tree_files(repo_root: Path) -> set:
    """Untracked and ignored files under the packages, models/ and ros2_ws/ (Python caches,
    which any test run writes, left out): what a build may leave in the source tree."""
    listing = subprocess.run(
        ['git', 'status', '--porcelain', '--ignored', '--untracked-files=all', '--',
         *PACKAGES, 'models', 'ros2_ws'], cwd=repo_root, capture_output=True, text=True,
        timeout=60, check=True).stdout.splitlines()
    return {line for line in listing if '__pycache__' not in line}


def _install_environment(install: Path) -> dict:
    """The environment `source install/setup.bash` gives (for these ament_python packages):
    each package's site-packages first on PYTHONPATH, each package prefix on
    AMENT_PREFIX_PATH; the venv (rclpy) stays on the interpreter's own path."""
    sites = sorted(str(path) for path in install.glob('*/lib/python*/site-packages'))
    prefixes = [str(install / package) for package in PACKAGES]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sites), PYTHONUNBUFFERED='1',
               AMENT_PREFIX_PATH=os.pathsep.join(
                   prefixes + [os.environ.get('AMENT_PREFIX_PATH', sys.prefix)]),
               ROS_DOMAIN_ID=str(random.randint(102, 200)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.pop('TVF_MODELS_DIR', None)
    return env


def test_a_plain_colcon_build_gives_a_planner_that_loads_the_shipped_models(repo_root, tmp_path):
    """`colcon build` without --symlink-install copies everything into the install: the
    planner started from it (what `ros2 run tvf_planner planner_node` runs) imports the
    installed packages and loads gctn.pt and vf.pt from install/tvf_planner/share, and the
    build leaves nothing in the source tree."""
    colcon = Path(sys.executable).parent / 'colcon'
    before = _source_tree_files(repo_root)
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}{os.pathsep}{os.environ["PATH"]}')
    result = subprocess.run(
        [str(colcon), '--log-base', str(tmp_path / 'log'), 'build',
         '--base-paths', str(repo_root / 'ros2_ws' / 'src'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install')],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert '4 packages finished' in result.stdout
    assert _source_tree_files(repo_root) == before, 'the build left files in the source tree'
    install = tmp_path / 'install'
    share = install / 'tvf_planner' / 'share' / 'tvf_planner' / 'models'
    for name in ('gctn.pt', 'vf.pt'):
        installed = share / name
        assert not installed.is_symlink()
        assert installed.read_bytes() == (repo_root / 'models' / name).read_bytes()
    executable = install / 'tvf_planner' / 'lib' / 'tvf_planner' / 'planner_node'
    assert os.access(executable, os.X_OK)
    # Started from a folder outside the repository, with the install's environment only.
    run_env = _install_environment(install)
    module = subprocess.run(
        [sys.executable, '-c', 'import tvf_planner, tvf_perception; '
         'print(tvf_planner.__file__); print(tvf_perception.__file__)'],
        cwd=tmp_path, env=run_env, capture_output=True, text=True, timeout=120)
    assert module.returncode == 0, module.stderr
    assert all(Path(path).is_relative_to(install) for path in module.stdout.split())
    planner = subprocess.Popen([str(executable), '--ros-args', '-p', 'policy:=tvf-large'],
                               cwd=tmp_path, env=run_env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        deadline = time.monotonic() + 180.0  # importing torch and loading on a loaded machine
        while time.monotonic() < deadline:
            line = planner.stdout.readline()
            if not line:
                break
            lines.append(line)
            if 'planner up' in line:
                break
        up = next((line for line in lines if 'planner up' in line), None)
        assert up is not None, ''.join(lines)
        assert f'gctn {share / "gctn.pt"}' in up and f'vf {share / "vf.pt"}' in up, up
    finally:
        planner.send_signal(signal.SIGINT)
        try:
            code = planner.wait(timeout=30)
        except subprocess.TimeoutExpired:
            planner.kill()
            planner.wait()
            code = None
    assert code == 0, ''.join(lines) + planner.stdout.read()


def test_a_missing_model_names_the_file_and_how_to_get_it(tmp_path):
    from tvf_planner.search.policies import load_policy
    missing = tmp_path / 'gctn.pt'
    with pytest.raises(FileNotFoundError) as error:
        load_policy('gctn', gctn_path=missing)
    message = str(error.value)
    assert str(missing) in message
    assert 'share/tvf_planner/models' in message and 'tvf-train --model gctn' in message
