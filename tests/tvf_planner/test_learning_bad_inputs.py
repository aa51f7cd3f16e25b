"""Bad inputs to the planner package's readers and doors (issue 14's table): each is a
single-line error naming the input, the CLI exits 2 without a traceback, the node stays up
and sends nothing."""

import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from tests.tvf_planner.conftest import make_episode
from tvf_planner.learning import train
from tvf_planner.learning.dataset import DatasetError, read_episode, write_episode
from tvf_planner.models import GCTN, GCTNConfig
from tvf_planner.models.checkpoint import (CheckpointError, contents_digest, load_model,
                                           read_checkpoint, save_checkpoint)
from tvf_planner.models.shipped import models_dir

pytestmark = pytest.mark.usefixtures('one_torch_thread')


def one_line_naming(error, name) -> str:
    text = str(error)
    assert '\n' not in text and str(name) in text, text
    return text


# --- episodes ------------------------------------------------------------------------------
@pytest.fixture
def episode_file(tmp_path, workspace):
    episode = make_episode(workspace, np.random.default_rng(3), 4, 'train', 'synthetic-tower')
    return write_episode(tmp_path / 'data', episode)


def rewrite_episode(path, metadata=None, **arrays):
    """Rewrite an episode file with changed metadata (a function of the parsed JSON) or
    arrays, as a buggy or hostile writer would (bypassing write_episode's checks)."""
    with np.load(path, allow_pickle=False) as archive:
        contents = {name: archive[name] for name in archive.files}
    if metadata is not None:
        parsed = json.loads(str(contents['metadata']))
        parsed = metadata(parsed)
        contents['metadata'] = np.array(json.dumps(parsed))
    contents.update(arrays)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **contents)
    path.write_bytes(buffer.getvalue())


def _set(path, value):
    """A metadata function setting the field at `path` (a list of keys and indices)."""
    def change(metadata):
        target = metadata
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        return metadata
    return change


def _heights(value):
    def change(path):
        with np.load(path) as archive:
            heights = archive['heights_m'].copy()
        heights[1, 10, 10] = value
        return heights
    return change


BAD_HEIGHTS = {'nan': np.nan, 'inf': np.inf, 'negative': -0.5, 'huge': 1e30}


@pytest.mark.parametrize('case', sorted(BAD_HEIGHTS))
def test_heights_outside_the_workspace_are_refused(episode_file, case):
    rewrite_episode(episode_file, heights_m=_heights(BAD_HEIGHTS[case])(episode_file))
    with pytest.raises(DatasetError, match='heights_m') as error:
        read_episode(episode_file)
    one_line_naming(error.value, episode_file)


BAD_METADATA = {
    'pixel outside the grid': (['steps', 0, 'pick_pixel'], [500, -3], 'pick_pixel'),
    'pixel disagrees with the pose': (['steps', 0, 'place_pixel'], [2, 2], 'disagrees'),
    'NaN pick pose': (['steps', 0, 'pick_world', 0], float('nan'), 'pick_world'),
    'pose outside the workspace': (['steps', 1, 'place_world', 1], 3.0, 'outside'),
    'is_random a string': (['steps', 0, 'is_random'], 'false', 'is_random'),
    'task of another folder': (['task'], 'tower', 'belong in'),
    'seed of another file': (['seed'], 6, 'belong in'),
    'split of another folder': (['split'], 'test', 'belong in'),
    'seed a float': (['seed'], 4.0, 'seed'),
    'seed a bool': (['seed'], True, 'seed'),
    'zero steps': (['steps'], [], 'non-empty'),
    'workspace a list': (['workspace'], [1, 2], 'workspace'),
    'pixel size NaN': (['workspace', 'pixel_size_m'], float('nan'), 'pixel_size_m'),
    'info a list': (['info'], [1], 'info'),
    'step a string': (['steps', 0], 'pick', 'steps\\[0\\]'),
}


@pytest.mark.parametrize('case', sorted(BAD_METADATA))
def test_bad_metadata_is_refused_naming_file_and_field(episode_file, case):
    path, value, field = BAD_METADATA[case]
    rewrite_episode(episode_file, _set(path, value))
    with pytest.raises(DatasetError, match=field) as error:
        read_episode(episode_file)
    one_line_naming(error.value, episode_file)


@pytest.mark.parametrize('value', [[1, 2], None, 'x', 3])
def test_metadata_that_is_not_an_object_is_refused(episode_file, value):
    rewrite_episode(episode_file, lambda metadata: value)
    with pytest.raises(DatasetError, match='metadata: must be a JSON object') as error:
        read_episode(episode_file)
    one_line_naming(error.value, episode_file)


def test_colours_of_another_dtype_are_refused(episode_file):
    with np.load(episode_file) as archive:
        colors = archive['colors'].astype(np.int16)
    rewrite_episode(episode_file, colors=colors)
    with pytest.raises(DatasetError, match='colors.*uint8'):
        read_episode(episode_file)


def test_a_good_episode_still_reads(episode_file, workspace):
    episode = read_episode(episode_file, workspace)
    assert episode.num_steps == 3 and episode.task == 'synthetic-tower' and episode.seed == 4


def _train(data_dir, output, *extra):
    return train.main(['--model', 'gctn', '--data', str(data_dir), '--output', str(output),
                       '--no-progress', '--demos-per-task', '2', '--batch-size', '2',
                       '--threads', '1', '--steps', '1', '--val-every', '1', *extra])


def test_tvf_train_stops_before_training_naming_the_bad_file(data_dir, tmp_path, capsys):
    bad = data_dir / 'train' / 'synthetic-tower' / 'episode_000002.npz'
    rewrite_episode(bad, heights_m=_heights(np.nan)(bad))
    output = tmp_path / 'gctn.pt'
    assert _train(data_dir, output) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'Traceback' not in err
    assert str(bad) in err and 'heights_m' in err
    assert not output.exists()
    # Asked to, it leaves the file out with a warning and trains on the rest.
    assert _train(data_dir, output, '--skip-bad-episodes') == 0
    assert f'warning: skipping {bad}' in capsys.readouterr().err
    assert str(bad.relative_to(data_dir)) not in read_checkpoint(output).metadata['episodes']


def test_tvf_train_removes_the_temp_file_of_a_killed_run(data_dir, tmp_path, capsys):
    leftover = tmp_path / '.gctn.pt.0a1b2c3d4e5f.tmp'
    leftover.write_bytes(b'half a checkpoint')
    os.utime(leftover, (1_000_000, 1_000_000))
    assert _train(data_dir, tmp_path / 'gctn.pt') == 0
    assert not leftover.exists() and f'removed {leftover}' in capsys.readouterr().err
    assert read_checkpoint(tmp_path / 'gctn.pt').model == 'gctn'


def test_tvf_train_checks_its_output_before_loading_anything(data_dir, tmp_path, capsys):
    folder = tmp_path / 'a-folder'
    folder.mkdir()
    blocker = tmp_path / 'a-file'
    blocker.write_text('x')
    for output, problem in ((folder, 'is an existing directory'),
                            (blocker / 'gctn.pt', 'is a file')):
        assert _train(data_dir, output) == 2
        err = capsys.readouterr().err.strip()
        assert problem in err and err.count('\n') == 0 and 'Traceback' not in err


# --- checkpoints ---------------------------------------------------------------------------
@pytest.fixture(scope='module')
def small_gctn(tmp_path_factory):
    torch.manual_seed(0)
    model = GCTN(GCTNConfig(attention_width=6, transport_width=6, dilations=(1, 2),
                            crop_size=9))
    return save_checkpoint(tmp_path_factory.mktemp('ckpt') / 'gctn.pt', model, {}), model


@pytest.mark.parametrize('size', [2, 100_000])
def test_random_bytes_are_a_checkpoint_error(tmp_path, size):
    path = tmp_path / 'random.pt'
    path.write_bytes(np.random.default_rng(size).bytes(size))
    with pytest.raises(CheckpointError, match='corrupt') as error:
        load_model(path)
    one_line_naming(error.value, path)


def test_a_non_finite_weight_is_refused_at_load(small_gctn, tmp_path):
    source, _ = small_gctn
    contents = torch.load(source, weights_only=True)
    name = sorted(contents['state_dict'])[3]
    weight = contents['state_dict'][name].contiguous()
    weight.view(-1)[0] = float('nan')
    contents['state_dict'][name] = weight
    # Signed again, so the finiteness check itself is what refuses it.
    contents['contents_sha256'] = contents_digest(contents)
    path = tmp_path / 'nan.pt'
    torch.save(contents, path)
    with pytest.raises(CheckpointError, match=f'weight {name} holds non-finite') as error:
        load_model(path)
    one_line_naming(error.value, path)


def test_bit_flipped_copies_of_the_shipped_gctn_are_caught(tmp_path):
    """30 copies of models/gctn.pt with one bit flipped in its tensor records: each is
    refused (by the digest) or, where the flip hit a byte the loader ignores, loads with
    weights bit-identical to the original; none loads changed weights."""
    source = models_dir() / 'gctn.pt'
    data = source.read_bytes()
    original = load_model(source, expected_model='gctn').state_dict()
    # The pickle and the zip directory are small; tensor records fill the rest of the file.
    rng = np.random.default_rng(5)
    refused = 0
    for trial in range(30):
        flipped = bytearray(data)
        offset = int(rng.integers(len(data) // 20, len(data) - 2000))
        flipped[offset] ^= 1 << int(rng.integers(0, 8))
        path = tmp_path / f'flip{trial}.pt'
        path.write_bytes(bytes(flipped))
        try:
            loaded = load_model(path)
        except CheckpointError as error:
            one_line_naming(error, path)
            refused += 1
            continue
        for name, value in loaded.state_dict().items():
            assert torch.equal(value, original[name]), f'flip at {offset} changed {name}'
        path.unlink()
    assert refused >= 25


def test_train_state_of_the_wrong_type_names_the_file(small_gctn, tmp_path):
    contents = torch.load(small_gctn[0], weights_only=True)
    contents['train_state'] = 'steps 5'
    path = tmp_path / 'state.pt'
    torch.save(contents, path)
    with pytest.raises(CheckpointError, match='train_state must be a dict') as error:
        read_checkpoint(path)
    one_line_naming(error.value, path)


def test_tvf_train_resume_from_garbage_exits_2(data_dir, tmp_path, capsys):
    garbage = tmp_path / 'garbage.pt'
    garbage.write_bytes(b'\x80\x02')
    assert _train(data_dir, tmp_path / 'out.pt', '--resume', str(garbage)) == 2
    err = capsys.readouterr().err.strip()
    assert str(garbage) in err and err.count('\n') == 0 and 'Traceback' not in err


def test_shipped_checkpoints_carry_a_valid_digest():
    for name in ('gctn', 'vf', 'latent'):
        checkpoint = read_checkpoint(models_dir() / f'{name}.pt', expected_model=name)
        assert checkpoint.model == name


def test_planner_node_prints_its_fatal_line_on_a_bad_checkpoint(tmp_path, repo_root):
    garbage = tmp_path / 'gctn.pt'
    garbage.write_bytes(np.random.default_rng(0).bytes(100_000))
    result = subprocess.run(
        [sys.executable, '-m', 'tvf_planner.nodes.planner_node', '--ros-args', '-p',
         'policy:=gctn', '-p', f'gctn_checkpoint:={garbage}'],
        capture_output=True, text=True, timeout=120, cwd=repo_root)
    output = result.stdout + result.stderr
    assert result.returncode == 1, output
    assert 'Traceback' not in output
    fatal = [line for line in output.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1 and str(garbage) in fatal[0] and 'corrupt' in fatal[0], output
