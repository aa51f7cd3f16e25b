import math

import numpy as np
import pytest
import torch

from tvf_planner.models import (ForesightConfig, GCTN, GCTNConfig, LatentDynamics,
                                LatentDynamicsConfig, VisualForesight)
from tvf_planner.models.checkpoint import (CheckpointError, contents_digest, load_model,
                                           read_checkpoint, save_checkpoint)

pytestmark = pytest.mark.usefixtures('one_torch_thread')

SMALL = {
    'gctn': lambda: GCTN(GCTNConfig(attention_width=6, transport_width=6, dilations=(1, 2),
                                    crop_size=9)),
    'vf': lambda: VisualForesight(ForesightConfig(width=6, dilations=(1, 2))),
    'latent': lambda: LatentDynamics(LatentDynamicsConfig(latent_channels=8, width=6,
                                                          encoder_blocks=1, decoder_blocks=1)),
}


def _outputs(model, kind):
    generator = torch.Generator().manual_seed(0)
    obs = torch.randn(2, 4, 80, 80, generator=generator)
    if kind == 'gctn':
        prediction = model.predict(obs, torch.randn(2, 4, 80, 80, generator=generator))
        return prediction.pick_logits, prediction.place_logits
    pick, place = torch.tensor([[20, 30], [40, 50]]), torch.tensor([[60, 20], [35, 35]])
    return (model.predict(obs, pick, place, torch.tensor([0.4, -2.0])),)


def _perturbed(model):
    # Non-zero everywhere, so the round trip checks every weight (some start at zero).
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(0.01 * torch.randn_like(parameter))
    return model.eval()


@pytest.mark.parametrize('kind', sorted(SMALL))
def test_round_trip_gives_identical_outputs(tmp_path, kind):
    torch.manual_seed(1)
    model = _perturbed(SMALL[kind]())
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    path = save_checkpoint(tmp_path / f'{kind}.pt', model, {'steps_done': 7, 'note': 'x'},
                           optimizer, {'steps_done': 7})
    loaded = load_model(path, expected_model=kind)
    assert type(loaded) is type(model) and loaded.config == model.config
    assert not loaded.training
    for got, want in zip(_outputs(loaded, kind), _outputs(model, kind)):
        assert torch.equal(got, want)
    # Plain containers only: the safe loader reads the whole file.
    contents = torch.load(path, map_location='cpu', weights_only=True)
    assert contents['model'] == kind and contents['metadata']['steps_done'] == 7
    assert read_checkpoint(path).optimizer['param_groups'][0]['lr'] == 1e-3


def test_missing_truncated_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match='no such checkpoint file') as error:
        load_model(tmp_path / 'absent.pt')
    assert 'absent.pt' in str(error.value)
    path = save_checkpoint(tmp_path / 'vf.pt', SMALL['vf'](), {})
    data = path.read_bytes()
    truncated = tmp_path / 'truncated.pt'
    truncated.write_bytes(data[:len(data) // 2])
    with pytest.raises(CheckpointError, match='truncated.pt: corrupt or truncated'):
        load_model(truncated)
    garbage = tmp_path / 'garbage.pt'
    garbage.write_bytes(np.random.default_rng(0).bytes(4000))
    with pytest.raises(CheckpointError, match='corrupt'):
        load_model(garbage)
    other = tmp_path / 'other.pt'
    torch.save({'weights': torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match='not a TVF model checkpoint'):
        load_model(other)


def test_wrong_model_kind_is_named(tmp_path):
    path = save_checkpoint(tmp_path / 'gctn.pt', SMALL['gctn'](), {})
    with pytest.raises(CheckpointError, match="holds a 'gctn' model, expected 'vf'"):
        load_model(path, expected_model='vf')


def _rewrite(path, **changes):
    """Change the contents and re-sign them (a valid digest), to reach the checks behind the
    digest's."""
    contents = torch.load(path, map_location='cpu', weights_only=True)
    for key, value in changes.items():
        contents[key] = value
    if 'contents_sha256' not in changes:
        contents['contents_sha256'] = contents_digest(contents)
    torch.save(contents, path)


def test_config_that_does_not_fit_the_weights(tmp_path):
    path = save_checkpoint(tmp_path / 'vf.pt', SMALL['vf'](), {})
    config = read_checkpoint(path).config.to_dict()
    _rewrite(path, config={**config, 'width': 16})
    with pytest.raises(CheckpointError, match='weights do not match'):
        load_model(path)
    _rewrite(path, config={**config, 'mask_size': 8})
    with pytest.raises(CheckpointError, match='mask_size must be odd.*8'):
        load_model(path)
    _rewrite(path, config={**config, 'colour_weight': 1.0})
    with pytest.raises(CheckpointError, match='colour_weight'):
        load_model(path)
    _rewrite(path, model='transformer', config=config)
    with pytest.raises(CheckpointError, match="unknown model kind 'transformer'"):
        load_model(path)


def test_workspace_grid_and_expected_config(tmp_path, workspace):
    model = SMALL['gctn']()
    path = save_checkpoint(tmp_path / 'gctn.pt', model, {})
    assert load_model(path, workspace=workspace, expected_config=model.config) is not None
    with pytest.raises(CheckpointError, match=r'\(40, 40\) at 0.0125'):
        load_model(path, workspace=workspace.scaled(2))
    expected = GCTNConfig(attention_width=6, transport_width=6, dilations=(1, 2), crop_size=11)
    with pytest.raises(CheckpointError, match=r'crop_size 9 \(expected 11\)'):
        load_model(path, expected_config=expected)
    with pytest.raises(CheckpointError, match='expected a ForesightConfig'):
        load_model(path, expected_config=ForesightConfig())


def test_metadata_must_be_plain_and_nothing_is_written(tmp_path):
    path = tmp_path / 'vf.pt'
    with pytest.raises(ValueError, match=r"metadata\['loss'\]\[1\] holds a float64"):
        save_checkpoint(path, SMALL['vf'](), {'loss': [1.0, np.float64(math.pi)]})
    assert not path.exists() and not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match='cannot checkpoint'):
        save_checkpoint(path, torch.nn.Linear(2, 2), {})
