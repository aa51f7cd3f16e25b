from pathlib import Path

import numpy as np
import pytest
import torch

from tvf_planner.learning import train
from tvf_planner.learning.dataset import list_episodes
from tvf_planner.learning.training_data import (episode_list_hash, first_episodes_per_task,
                                                ForesightSampler, GCTNSampler, load_episode_arrays)
from tvf_planner.models.checkpoint import load_model, read_checkpoint

pytestmark = pytest.mark.usefixtures('one_torch_thread')


def _run(data_dir, output, *extra):
    return train.main(['--data', str(data_dir), '--output', str(output), '--no-progress',
                       '--demos-per-task', '2', '--batch-size', '2', '--threads', '1', *extra])


def test_gctn_cli_writes_a_loadable_checkpoint_and_resumes(data_dir, tmp_path, workspace):
    output = tmp_path / 'gctn.pt'
    assert _run(data_dir, output, '--model', 'gctn', '--steps', '3', '--val-every', '2') == 0
    model = load_model(output, expected_model='gctn', workspace=workspace)
    checkpoint = read_checkpoint(output)
    metadata = checkpoint.metadata
    assert metadata['steps_done'] == 3 and checkpoint.train_state['steps_done'] == 3
    assert metadata['demos_per_task'] == 2 and len(metadata['episodes']) == 4
    assert metadata['val_episodes'] == ['test/synthetic-other/episode_000001.npz',
                                        'test/synthetic-tower/episode_000001.npz']
    paths = [data_dir / p for p in metadata['episodes']]
    assert metadata['episode_list_hash'] == episode_list_hash(paths, data_dir)
    assert len(metadata['git_commit'].rstrip('+')) == 40 or metadata['git_commit'] == 'unknown'
    assert [v['step'] for v in metadata['validation_history']] == [2, 3]
    assert 0.0 <= metadata['validation']['pick_accuracy'] <= 1.0
    assert metadata['wall_time_s'] > 0
    assert model.config.image_shape == (80, 80)

    assert _run(data_dir, output, '--model', 'gctn', '--steps', '5', '--val-every', '100',
                '--resume', str(output)) == 0
    resumed = read_checkpoint(output)
    assert resumed.metadata['steps_done'] == 5
    assert [v['step'] for v in resumed.metadata['validation_history']] == [2, 3, 5]
    assert resumed.metadata['wall_time_s'] > metadata['wall_time_s']
    state = resumed.optimizer['state']
    assert int(next(iter(state.values()))['step']) == 5


@pytest.mark.parametrize('kind', ['vf', 'latent'])
def test_foresight_cli_runs(data_dir, tmp_path, kind):
    output = tmp_path / f'{kind}.pt'
    assert _run(data_dir, output, '--model', kind, '--steps', '2', '--val-episodes', '1') == 0
    metadata = read_checkpoint(output, expected_model=kind).metadata
    assert set(metadata['validation']) == {'step', 'l1_color', 'l1_height'}


def test_cli_rejects_bad_arguments(data_dir, tmp_path, capsys):
    with pytest.raises(SystemExit):
        train.main(['--model', 'vf', '--data', str(data_dir), '--output', 'x.pt',
                    '--steps', '0'])
    assert '--steps must be >= 1' in capsys.readouterr().err
    assert _run(tmp_path / 'nowhere', tmp_path / 'x.pt', '--model', 'vf', '--steps', '1') == 2
    assert 'holds no episodes' in capsys.readouterr().err
    wrong = tmp_path / 'vf.pt'
    assert _run(data_dir, wrong, '--model', 'vf', '--steps', '1', '--val-episodes', '0') == 0
    assert _run(data_dir, tmp_path / 'g.pt', '--model', 'gctn', '--steps', '2',
                '--resume', str(wrong)) == 2
    assert "holds a 'vf' model, expected 'gctn'" in capsys.readouterr().err
    assert not (tmp_path / 'g.pt').exists()


def test_learning_rate_warms_up_then_decays():
    peak = 1e-3
    rates = [train.learning_rate(step, 2000, peak) for step in range(2000)]
    assert rates[0] < rates[train.WARMUP_STEPS - 1] == pytest.approx(peak)
    assert all(a >= b for a, b in zip(rates[train.WARMUP_STEPS:], rates[train.WARMUP_STEPS + 1:]))
    assert rates[-1] == pytest.approx(peak * train.FINAL_LR_FRACTION, rel=0.01)


def test_console_script_is_registered():
    setup = (Path(train.__file__).parents[3] / 'tvf_sim_bridge' / 'setup.py').read_text()
    assert "'tvf-train = tvf_sim_bridge.tools.train:main'" in setup


def test_samplers_use_the_right_steps(data_dir, workspace):
    paths = first_episodes_per_task(data_dir, 'train', 1)
    assert [p.parent.name for p in paths] == ['synthetic-other', 'synthetic-tower']
    assert len(first_episodes_per_task(data_dir, 'train', 5)) == 4
    episodes = load_episode_arrays(paths, workspace)
    assert episodes[0].is_random.tolist() == [False, True, False]
    gctn = GCTNSampler(episodes, np.random.default_rng(0), 36)
    assert [t for _, t in gctn.items] == [0, 2, 0, 2]
    batch = gctn.sample(5)
    assert batch['obs'].shape == (5, 4, 80, 80) and batch['rotation'].dtype == torch.int64
    # The goal is the episode's last frame; without augmentation it is passed through.
    example = gctn.example(0, 0, augmented=False)
    assert np.array_equal(example['goal'], episodes[0].frames[-1])
    foresight = ForesightSampler(episodes, np.random.default_rng(0), identity_fraction=0.5)
    assert len(foresight.items) == 6
    batch = foresight.sample(400)
    identity = (batch['pick'] == batch['place']).all(1) & (batch['dtheta'] == 0)
    same = (batch['obs'] == batch['next_obs']).flatten(1).all(1)
    assert torch.equal(identity, same)
    assert 0.4 < float(identity.float().mean()) < 0.6
    with pytest.raises(ValueError, match='identity_fraction'):
        ForesightSampler(episodes, np.random.default_rng(0), identity_fraction=1.0)
    assert len(list_episodes(data_dir, 'test')) == 2
