"""Fuzz models.checkpoint.load_model: mutated bytes and mutated contents of a valid
checkpoint (half of the content mutations signed again with a valid digest, to reach the
checks behind it). Property: CheckpointError (one line, naming the file) or a model whose
weights are finite and, unless the case re-signed them, bit-identical to the saved ones."""

import io

import numpy as np
import torch

from tests.fuzz.conftest import hostile_value, mutate_bytes, read_or_refused
from tvf_planner.models import ForesightConfig, VisualForesight
from tvf_planner.models.checkpoint import (CheckpointError, contents_digest, load_model,
                                           save_checkpoint)


def _mutated_contents(contents, rng):
    contents = {key: value for key, value in contents.items()}
    contents['state_dict'] = dict(contents['state_dict'])
    contents['config'] = dict(contents['config'])
    action = rng.integers(7)
    names = sorted(contents['state_dict'])
    name = names[int(rng.integers(len(names)))]
    tensor = contents['state_dict'][name].clone().contiguous()
    if action == 0:
        if tensor.is_floating_point() and tensor.numel():
            tensor.view(-1)[int(rng.integers(tensor.numel()))] = float(
                (np.nan, np.inf, -np.inf, 1e30)[int(rng.integers(4))])
        contents['state_dict'][name] = tensor
    elif action == 1:
        contents['state_dict'][name] = tensor.to((torch.float64, torch.float16, torch.int32,
                                                  torch.bool)[int(rng.integers(4))])
    elif action == 2:
        contents['state_dict'][name] = tensor.reshape(-1)[:max(0, tensor.numel() - 1)]
    elif action == 3:
        if rng.random() < 0.5:
            del contents['state_dict'][name]
        else:
            contents['state_dict'][name] = hostile_value(rng)
    elif action == 4:
        keys = sorted(contents['config'])
        contents['config'][keys[int(rng.integers(len(keys)))]] = hostile_value(rng)
    elif action == 5:
        keys = sorted(contents)
        contents[keys[int(rng.integers(len(keys)))]] = hostile_value(rng)
    else:
        del contents[sorted(contents)[int(rng.integers(len(contents)))]]
    return contents


def test_load_model_fuzz(tmp_path, run_cases):
    torch.manual_seed(0)
    model = VisualForesight(ForesightConfig(width=4, dilations=(1,)))
    source = save_checkpoint(tmp_path / 'source.pt', model, {'note': 'fuzz'},
                             train_state={'steps_done': 3})
    original = torch.load(source, weights_only=True)
    data = source.read_bytes()
    reference = {name: value.clone() for name, value in model.state_dict().items()}
    path = tmp_path / 'vf.pt'
    outcomes = {'refused': 0, 'loaded': 0}

    def case(rng, index):
        resigned = False
        if rng.random() < 0.45:
            path.write_bytes(mutate_bytes(data, rng))
        else:
            contents = _mutated_contents(original, rng)
            if rng.random() < 0.5:
                contents['contents_sha256'] = contents_digest(contents)
                resigned = True
            buffer = io.BytesIO()
            torch.save(contents, buffer)
            path.write_bytes(buffer.getvalue())
        loaded = read_or_refused(load_model, path, CheckpointError, outcomes)
        if loaded is None:
            return
        outcomes['loaded'] += 1
        for name, value in loaded.state_dict().items():
            if value.is_floating_point():
                assert torch.isfinite(value).all(), name
            if not resigned:
                assert torch.equal(value, reference[name]), f'{name} changed without a refusal'

    seconds = run_cases(21, case)
    assert outcomes['refused'] > 300 and outcomes['loaded'] > 5, outcomes
    print(f'load_model fuzz: {outcomes} in {seconds:.1f} s')
