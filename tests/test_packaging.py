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


def test_a_plain_install_ships_the_models_and_finds_them_in_share(repo_root, tmp_path):
    # A copy of the package beside a copy of models/, as in the repository, so that the build
    # leaves nothing in the source tree; installed non-editable (what colcon build without
    # --symlink-install does: setup.py's data_files into <prefix>/share).
    shutil.copytree(repo_root / 'tvf_planner', tmp_path / 'src' / 'tvf_planner',
                    ignore=shutil.ignore_patterns('*.egg-info', '__pycache__', 'build'))
    shutil.copytree(repo_root / 'models', tmp_path / 'src' / 'models')
    prefix = tmp_path / 'install'
    result = subprocess.run(
        [sys.executable, '-m', 'pip', 'install', '--quiet', '--no-deps', '--no-build-isolation',
         # --ignore-installed: leave the venv's editable tvf_planner alone.
         '--ignore-installed', '--disable-pip-version-check', '--prefix', str(prefix),
         str(tmp_path / 'src' / 'tvf_planner')],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    share = prefix / 'share' / 'tvf_planner' / 'models'
    for name in ('gctn.pt', 'vf.pt'):
        assert (share / name).read_bytes() == (repo_root / 'models' / name).read_bytes()
    site = next(prefix.glob('lib/python*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(prefix))
    env.pop('TVF_MODELS_DIR', None)
    probe = ('import tvf_planner, tvf_planner.models.shipped as m; '
             'print(tvf_planner.__file__); print(m.default_gctn_path()); '
             'print(m.default_vf_path())')
    shown = subprocess.run([sys.executable, '-c', probe], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=120)
    assert shown.returncode == 0, shown.stderr
    module, gctn, vf = shown.stdout.split()
    assert Path(module).is_relative_to(site)  # the installed copy, not the source tree
    assert Path(gctn) == share / 'gctn.pt' and Path(vf) == share / 'vf.pt'


def test_a_missing_model_names_the_file_and_how_to_get_it(tmp_path):
    from tvf_planner.search.policies import load_policy
    missing = tmp_path / 'gctn.pt'
    with pytest.raises(FileNotFoundError) as error:
        load_policy('gctn', gctn_path=missing)
    message = str(error.value)
    assert str(missing) in message
    assert 'share/tvf_planner/models' in message and 'tvf-train --model gctn' in message
