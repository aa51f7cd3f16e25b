"""Bad inputs to the simulator's loaders, tools and node (issue 14's table): single-line
errors naming the input, CLIs exit 2 without a traceback, nothing is echoed from a file the
task parameter points at, the node keeps its task."""

import json
import os

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from tests.ros_fixtures import RosHarness
from tests.tvf_planner.conftest import make_episode
from tvf_perception import ros_interfaces
from tvf_perception.workspace import load_workspace
from tvf_planner.learning.dataset import episode_path, write_episode
from tvf_sim_bridge.sim_bridge_node import SimBridgeNode
from tvf_sim_bridge.tasks import load_task, load_task_spec, max_scatter_blocks
from tvf_sim_bridge.tools import evaluate, generate_demos


def write_spec(folder, name, text):
    path = folder / f'{name}.yaml'
    path.write_text(text)
    return path


def _spec_text(name, targets, stand='1', split='train'):
    rows = ''.join(f'  - [{x}, {y}, {layer}]\n' for x, y, layer in targets)
    return f'name: {name}\nsplit: {split}\nstand: "{stand}"\ntargets:\n{rows}'


def test_a_tower_above_the_workspace_is_refused(tmp_path):
    path = write_spec(tmp_path, 'tall', _spec_text('tall', [(0, 0, k) for k in range(7)]))
    with pytest.raises(ValueError, match=r'reaches 0.285 m .*above the workspace height 0.280 m'
                                         r' \(at most 6 layers\)') as error:
        load_task_spec(path)
    assert str(path) in str(error.value) and '\n' not in str(error.value)
    # Six layers fit.
    fits = write_spec(tmp_path, 'six', _spec_text('six', [(0, 0, k) for k in range(6)]))
    assert load_task_spec(fits).num_blocks == 6


@pytest.mark.parametrize('blocks', [100, 2000])
def test_more_blocks_than_the_scatter_area_takes_are_refused_saying_the_limit(
        tmp_path, blocks):
    limit = max_scatter_blocks(load_workspace())
    assert limit == 19
    path = write_spec(tmp_path, 'crowd', _spec_text('crowd', [(0, 0, k) for k in range(blocks)]))
    with pytest.raises(ValueError, match=f'{blocks} blocks do not fit .*at most {limit}'):
        load_task_spec(path)


def test_a_duplicate_key_is_refused(tmp_path):
    path = write_spec(tmp_path, 'twice', 'name: twice\nsplit: train\nsplit: unseen\n'
                                         'stand: "1"\ntargets: [[0, 0, 0]]\n')
    with pytest.raises(ValueError, match=r"duplicate key 'split' \(line 3") as error:
        load_task_spec(path)
    assert str(path) in str(error.value) and '\n' not in str(error.value)


def test_yaml_errors_quote_nothing_of_the_file(tmp_path):
    secret = 'hunter2-secret-line'
    path = tmp_path / 'notes.yaml'
    path.write_text(f'user: alice\npassword: [{secret}\n')
    with pytest.raises(ValueError, match='not valid YAML at line') as error:
        load_task_spec(path)
    assert secret not in str(error.value)
    path.write_text(f'{secret}: 1\nother: 2\n')
    with pytest.raises(ValueError, match='missing fields') as error:
        load_task_spec(path)
    assert secret not in str(error.value)


# --- tools ---------------------------------------------------------------------------------
def _cli_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'Traceback' not in err, err
    return err


def test_tvf_evaluate_checks_its_output_before_running(tmp_path, capsys):
    blocker = tmp_path / 'results'
    blocker.write_text('a file')
    assert evaluate.main(['--policy', 'oracle', '--tasks', 'tower', '--episodes', '1',
                          '--output', str(blocker)]) == 2
    assert f'--output {blocker} is an existing file' in _cli_error(capsys)
    folder = tmp_path / 'out'
    (folder / 'results.json').mkdir(parents=True)
    assert evaluate.main(['--policy', 'oracle', '--tasks', 'tower', '--episodes', '1',
                          '--output', str(folder)]) == 2
    assert 'results.json is an existing directory' in _cli_error(capsys)


@pytest.mark.parametrize('content', [b'\x00' * 100, np.random.default_rng(1).bytes(100_000)])
def test_tvf_evaluate_refuses_a_garbage_checkpoint(tmp_path, capsys, content):
    garbage = tmp_path / 'gctn.pt'
    garbage.write_bytes(content)
    assert evaluate.main(['--policy', 'gctn', '--gctn', str(garbage), '--tasks', 'tower',
                          '--episodes', '1', '--output', str(tmp_path / 'out')]) == 2
    err = _cli_error(capsys)
    assert str(garbage) in err and 'corrupt' in err
    assert not (tmp_path / 'out' / 'results.json').exists()


def test_tvf_evaluate_refuses_a_crowded_task_file(tmp_path, capsys):
    path = write_spec(tmp_path, 'crowd', _spec_text('crowd', [(0, 0, k) for k in range(100)]))
    assert evaluate.main(['--policy', 'oracle', '--tasks', str(path), '--episodes', '1',
                          '--output', str(tmp_path / 'out')]) == 2
    assert 'at most 19' in _cli_error(capsys)


def test_tvf_generate_demos_output_that_is_a_file(tmp_path, capsys):
    blocker = tmp_path / 'demos'
    blocker.write_text('x')
    assert generate_demos.main(['--tasks', 'tower', '--output', str(blocker)]) == 2
    assert 'is an existing file' in _cli_error(capsys)


def test_tvf_generate_demos_refuses_a_tower_above_the_workspace(tmp_path, capsys):
    path = write_spec(tmp_path, 'tall', _spec_text('tall', [(0, 0, k) for k in range(7)]))
    assert generate_demos.main(['--tasks', str(path), '--output', str(tmp_path / 'd')]) == 2
    assert 'above the workspace height' in _cli_error(capsys)
    assert not (tmp_path / 'd').exists()


def test_tvf_generate_demos_regenerates_bad_episodes_and_survives_bad_leftovers(tmp_path,
                                                                                capsys):
    """A NaN episode on disk is not kept as existing; a malformed rejected.json is set
    aside; the temporary files of a killed run are removed."""
    workspace = load_workspace()
    # The first test seed of 'tower' holds a NaN-height episode (bypassing the writer).
    bad = make_episode(workspace, np.random.default_rng(0), 1, 'test', 'tower')
    path = write_episode(tmp_path, bad)
    with np.load(path) as archive:
        contents = {name: archive[name] for name in archive.files}
    contents['heights_m'][0, 0, 0] = np.nan
    np.savez_compressed(path.with_suffix(''), **contents)
    assert path == episode_path(tmp_path, 'tower', 'test', 1)
    rejected = tmp_path / 'test' / 'tower' / 'rejected.json'
    rejected.write_text('[1, 2')
    leftover = tmp_path / 'test' / 'tower' / '.episode_000003.npz.0a1b2c.tmp'
    leftover.write_bytes(b'partial')
    old = 1_000_000_000
    os.utime(leftover, (old, old))
    assert generate_demos.main(['--tasks', 'tower', '--episodes', '1', '--split', 'test',
                                '--output', str(tmp_path)]) == 0
    summary = json.loads((tmp_path / 'test' / 'summary.json').read_text())
    assert summary['tasks']['tower'] == {'accepted': 1, 'existing': 0, 'rejected_now': 0,
                                         'rejected_before': 0}
    err = capsys.readouterr().err
    assert 'Traceback' not in err and f'removed {leftover}' in err
    assert not leftover.exists()
    assert (tmp_path / 'test' / 'tower' / 'rejected.json.bad').read_text() == '[1, 2'
    assert 'unreadable list of rejected seeds' in err


# --- the node ------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def ros():
    with RosHarness() as harness:
        yield harness


@pytest.mark.ros
def test_task_parameter_takes_names_only_and_never_echoes_a_file(ros, tmp_path):
    bridge = ros.add_node(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter('camera_rate_hz', value=0.0)]))
    secret = tmp_path / 'secret.txt'
    secret.write_text('root:x:0:0:SECRET-CONTENT:/root:/bin/bash\n')
    secret_yaml = tmp_path / 'config.yaml'
    secret_yaml.write_text('api_token: SECRET-CONTENT\n')
    for value in (str(secret), str(secret_yaml), '../../../etc/passwd'):
        results = ros.set_parameters('/sim_bridge', {'task': value})
        assert not results[0].successful
        assert 'unknown task' in results[0].reason and 'SECRET' not in results[0].reason
        assert 'task_file' in results[0].reason
    for value in (str(secret), str(secret_yaml)):
        results = ros.set_parameters('/sim_bridge', {'task_file': value})
        assert not results[0].successful and 'SECRET' not in results[0].reason
    # The scene is unchanged and the node serves; a real spec file goes through task_file.
    assert bridge.world.spec.name == 'tower'
    spec = tmp_path / 'pair.yaml'
    spec.write_text('name: pair\nsplit: unseen\nstand: "2"\ntargets: [[0, 0, 0], [0, 0.05, 0]]\n')
    assert ros.set_parameters('/sim_bridge', {'task_file': str(spec)})[0].successful
    response = ros.call(Trigger, ros_interfaces.SIM_RESET_SERVICE, Trigger.Request())
    assert response.success and "'pair'" in response.message
    assert bridge.world.spec.num_blocks == 2
    assert ros.set_parameters('/sim_bridge', {'task_file': ''})[0].successful
    assert ros.call(Trigger, ros_interfaces.SIM_RESET_SERVICE, Trigger.Request()).success
    assert bridge.world.spec.name == load_task('tower').name
