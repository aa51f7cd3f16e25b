"""Model checkpoints: one torch file per model, written atomically, read with
torch.load(weights_only=True).

A checkpoint is a dict of plain containers and tensors only (so the safe loader reads it):
    format_version  int
    model           'gctn' | 'vf' | 'latent' (a key of models.MODEL_CLASSES)
    config          the model config as a dict of str / int / float / bool / lists
    state_dict      the weights (CPU tensors)
    metadata        dict: data folder, demos per task, episode list hash, steps done, seed,
                    git commit, wall time, validation metrics, ... (plain values)
    optimizer       optimizer.state_dict() or None
    train_state     dict: steps_done and the sampler's numpy generator state (for resume)
"""

from dataclasses import dataclass, fields
from pathlib import Path
import pickle
from typing import Any, Dict, Optional, Union
import zipfile

import torch
from torch import nn

from tvf_perception.atomic_io import atomic_writer
from tvf_perception.workspace import Workspace
from tvf_planner.models import MODEL_CLASSES
from tvf_planner.models.config import ModelConfig

CHECKPOINT_FORMAT_VERSION = 1
_KEYS = ('format_version', 'model', 'config', 'state_dict', 'metadata', 'optimizer',
         'train_state')
_PLAIN_SCALARS = (str, int, float, bool, type(None))


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, truncated, of another model kind, or whose
    config does not fit its weights, the workspace grid or the expected config."""


@dataclass(frozen=True)
class Checkpoint:
    """The validated contents of a checkpoint file."""

    path: str
    model: str
    config: ModelConfig
    state_dict: Dict[str, torch.Tensor]
    metadata: Dict[str, Any]
    optimizer: Optional[Dict[str, Any]]
    train_state: Dict[str, Any]


def _check_plain(value: Any, where: str) -> None:
    """Reject anything the weights_only loader would refuse (numpy, dataclasses, ...)."""
    # Exact types: numpy's float64 is a float subclass the safe loader still refuses.
    if type(value) in _PLAIN_SCALARS or isinstance(value, torch.Tensor):
        return
    if isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _check_plain(item, f'{where}[{index}]')
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if type(key) not in (str, int):
                raise ValueError(f'{where} has a key {key!r} of type {type(key).__name__}')
            _check_plain(item, f'{where}[{key!r}]')
        return
    raise ValueError(f'{where} holds a {type(value).__name__} ({value!r}); checkpoints take '
                     f'plain str / int / float / bool / list / dict values and tensors only')


def save_checkpoint(path: Union[str, Path], model: nn.Module, metadata: Dict[str, Any],
                    optimizer: Optional[torch.optim.Optimizer] = None,
                    train_state: Optional[Dict[str, Any]] = None) -> Path:
    """Write `model` (one of MODEL_CLASSES) with its config and `metadata` atomically."""
    kind = getattr(model, 'kind', None)
    if kind not in MODEL_CLASSES or not isinstance(model, MODEL_CLASSES[kind]):
        raise ValueError(f'cannot checkpoint a {type(model).__name__}: not one of '
                         f'{sorted(MODEL_CLASSES)}')
    contents = {
        'format_version': CHECKPOINT_FORMAT_VERSION,
        'model': kind,
        'config': model.config.to_dict(),
        'state_dict': {name: value.detach().cpu() for name, value in model.state_dict().items()},
        'metadata': dict(metadata),
        'optimizer': optimizer.state_dict() if optimizer is not None else None,
        'train_state': dict(train_state or {}),
    }
    for name in ('config', 'metadata', 'optimizer', 'train_state'):
        _check_plain(contents[name], name)
    path = Path(path)
    with atomic_writer(path) as stream:
        torch.save(contents, stream)
    return path


def read_checkpoint(path: Union[str, Path], expected_model: Optional[str] = None,
                    map_location: Union[str, torch.device] = 'cpu') -> Checkpoint:
    """Load and validate a checkpoint file's structure, kind and config."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'{path}: no such checkpoint file')
    try:
        contents = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, OSError, EOFError, ValueError, KeyError, AttributeError, TypeError,
            pickle.UnpicklingError, zipfile.BadZipFile) as error:
        raise CheckpointError(f'{path}: corrupt or truncated checkpoint ({error})') from error
    if not isinstance(contents, dict) or any(key not in contents for key in _KEYS):
        found = sorted(contents) if isinstance(contents, dict) else type(contents).__name__
        raise CheckpointError(f'{path}: not a TVF model checkpoint (expected keys '
                              f'{list(_KEYS)}, found {found})')
    if contents['format_version'] != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(f'{path}: checkpoint format {contents["format_version"]!r}, '
                              f'this code reads {CHECKPOINT_FORMAT_VERSION}')
    kind = contents['model']
    if kind not in MODEL_CLASSES:
        raise CheckpointError(f'{path}: unknown model kind {kind!r}, expected one of '
                              f'{sorted(MODEL_CLASSES)}')
    if expected_model is not None and kind != expected_model:
        raise CheckpointError(f'{path}: holds a {kind!r} model, expected {expected_model!r}')
    try:
        config = MODEL_CLASSES[kind].config_class.from_dict(contents['config'])
    except (TypeError, ValueError) as error:
        raise CheckpointError(f'{path}: bad {kind} config: {error}') from error
    if not isinstance(contents['state_dict'], dict) or not isinstance(contents['metadata'], dict):
        raise CheckpointError(f'{path}: state_dict and metadata must be dicts')
    return Checkpoint(path=str(path), model=kind, config=config,
                      state_dict=contents['state_dict'], metadata=contents['metadata'],
                      optimizer=contents['optimizer'],
                      train_state=dict(contents['train_state'] or {}))


def _config_differences(config: ModelConfig, expected: ModelConfig) -> Dict[str, Any]:
    return {f.name: (getattr(config, f.name), getattr(expected, f.name))
            for f in fields(config) if getattr(config, f.name) != getattr(expected, f.name)}


def build_model(checkpoint: Checkpoint, workspace: Optional[Workspace] = None,
                expected_config: Optional[ModelConfig] = None) -> nn.Module:
    """The checkpoint's model with its weights, in eval mode, on the CPU."""
    path, kind, config = checkpoint.path, checkpoint.model, checkpoint.config
    if workspace is not None and not config.matches_workspace(workspace):
        raise CheckpointError(
            f'{path}: {kind} model built for a {config.image_shape} grid at '
            f'{config.pixel_size_m} m/pixel, the workspace is {workspace.shape} at '
            f'{workspace.pixel_size_m} m/pixel')
    if expected_config is not None:
        if type(expected_config) is not type(config):
            raise CheckpointError(f'{path}: holds a {type(config).__name__}, expected a '
                                  f'{type(expected_config).__name__}')
        differences = _config_differences(config, expected_config)
        if differences:
            listed = ', '.join(f'{name} {got!r} (expected {want!r})'
                               for name, (got, want) in differences.items())
            raise CheckpointError(f'{path}: {kind} config differs: {listed}')
    model = MODEL_CLASSES[kind](config)
    try:
        model.load_state_dict(checkpoint.state_dict, strict=True)
    except (RuntimeError, KeyError, TypeError) as error:
        raise CheckpointError(f'{path}: weights do not match its {kind} config ({error})') \
            from error
    return model.eval()


def load_model(path: Union[str, Path], expected_model: Optional[str] = None,
               workspace: Optional[Workspace] = None,
               expected_config: Optional[ModelConfig] = None,
               map_location: Union[str, torch.device] = 'cpu') -> nn.Module:
    """Read a checkpoint and build its model (eval mode); CheckpointError names the file
    and the problem when anything is off."""
    checkpoint = read_checkpoint(path, expected_model, map_location)
    model = build_model(checkpoint, workspace, expected_config)
    return model.to(map_location)
