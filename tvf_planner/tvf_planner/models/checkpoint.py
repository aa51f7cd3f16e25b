"""Model checkpoints: one torch file per model, written atomically, read with
torch.load(weights_only=True).

A checkpoint is a dict of plain containers and tensors only (so the safe loader reads it):
    format_version  int (2: with contents_sha256)
    model           'gctn' | 'vf' | 'latent' (a key of models.MODEL_CLASSES)
    config          the model config as a dict of str / int / float / bool / lists
    state_dict      the weights (CPU tensors)
    metadata        dict: data folder, demos per task, episode list hash, steps done, seed,
                    git commit, wall time, validation metrics, ... (plain values)
    optimizer       optimizer.state_dict() or None
    train_state     dict: steps_done and the sampler's numpy generator state (for resume)
    contents_sha256 hex digest of everything above (`contents_digest`), verified at load: a
                    flipped bit in a weight, the config, the optimizer state or the
                    metadata is refused

Reading refuses, as CheckpointError naming the file, anything else: bytes the safe loader
cannot read, another structure, a digest that does not match, non-finite weights.
`python -m tvf_planner.models.checkpoint FILE...` re-saves format-1 files with the digest
(weights unchanged, bit for bit).
"""

import argparse
from dataclasses import dataclass, fields
import hashlib
from pathlib import Path
import sys
from typing import Any, Dict, Mapping, Optional, Sequence, Union

import torch
from torch import nn

from tvf_perception.atomic_io import atomic_writer
from tvf_perception.command_line import refuse
from tvf_perception.workspace import Workspace
from tvf_planner.models import MODEL_CLASSES
from tvf_planner.models.config import ModelConfig

CHECKPOINT_FORMAT_VERSION = 2
_DIGEST_KEY = 'contents_sha256'
_KEYS = ('format_version', 'model', 'config', 'state_dict', 'metadata', 'optimizer',
         'train_state', _DIGEST_KEY)
# Format 1 is format 2 without the digest; `upgrade_checkpoint` adds it.
_UNDIGESTED_FORMAT_VERSION = 1
_PLAIN_SCALARS = (str, int, float, bool, type(None))


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, truncated, of another model kind, or whose
    config does not fit its weights, the workspace grid or the expected config. The message
    is one line, starting with the file's path."""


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
    contents[_DIGEST_KEY] = contents_digest(contents)
    path = Path(path)
    with atomic_writer(path) as stream:
        torch.save(contents, stream)
    return path


def contents_digest(contents: Mapping[str, Any]) -> str:
    """sha256 over every entry of a checkpoint but the digest itself: keys in sorted order,
    each value walked depth-first (dict keys sorted; tensors as dtype, shape and raw bytes;
    plain values by type and repr, which round-trips floats exactly)."""
    digest = hashlib.sha256()

    def walk(value: Any) -> None:
        if isinstance(value, torch.Tensor):
            tensor = value.detach().cpu().contiguous()
            digest.update(f'T{tensor.dtype}{list(tensor.shape)}:'.encode())
            digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(value, dict):
            digest.update(f'D{len(value)}:'.encode())
            for key in sorted(value, key=lambda k: (type(k).__name__, repr(k))):
                digest.update(f'{type(key).__name__}:{key!r}='.encode())
                walk(value[key])
        elif isinstance(value, (list, tuple)):
            digest.update(f'L{len(value)}:'.encode())
            for item in value:
                walk(item)
        else:
            digest.update(f'{type(value).__name__}:{value!r};'.encode())

    walk({key: value for key, value in contents.items() if key != _DIGEST_KEY})
    return digest.hexdigest()


def _one_line(error: BaseException) -> str:
    return ' '.join(str(error).split())[:200]


def _load_contents(path: Path, map_location) -> Dict[str, Any]:
    try:
        contents = torch.load(path, map_location=map_location, weights_only=True)
    except MemoryError as error:
        raise CheckpointError(f'{path}: corrupt checkpoint (it asks for more memory than '
                              f'there is)') from error
    except Exception as error:  # the unpickler raises any type on hostile bytes
        raise CheckpointError(f'{path}: corrupt or truncated checkpoint '
                              f'({type(error).__name__}: {_one_line(error)})') from error
    if not isinstance(contents, dict):
        raise CheckpointError(f'{path}: not a TVF model checkpoint (holds a '
                              f'{type(contents).__name__}, expected a dict)')
    return contents


def _check_state_dict(path: Path, state_dict) -> None:
    if not isinstance(state_dict, dict) or not all(
            type(name) is str and isinstance(value, torch.Tensor)
            for name, value in state_dict.items()):
        raise CheckpointError(f'{path}: state_dict must map names to tensors')
    for name, value in state_dict.items():
        if (value.is_floating_point() or value.is_complex()) and \
                not bool(torch.isfinite(value).all()):
            raise CheckpointError(f'{path}: weight {name} holds non-finite values')


def read_checkpoint(path: Union[str, Path], expected_model: Optional[str] = None,
                    map_location: Union[str, torch.device] = 'cpu') -> Checkpoint:
    """Load and validate a checkpoint file's structure, kind and config."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'{path}: no such checkpoint file')
    contents = _load_contents(path, map_location)
    if 'format_version' not in contents or 'state_dict' not in contents:
        raise CheckpointError(f'{path}: not a TVF model checkpoint (expected keys '
                              f'{list(_KEYS)}, found {sorted(map(str, contents))[:10]})')
    version = contents['format_version']
    if version == _UNDIGESTED_FORMAT_VERSION:
        raise CheckpointError(f'{path}: checkpoint format 1 carries no contents digest; '
                              f'add it with `python -m tvf_planner.models.checkpoint {path}`')
    if type(version) is not int or version != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(f'{path}: checkpoint format {str(version)[:40]!r}, this code '
                              f'reads {CHECKPOINT_FORMAT_VERSION}')
    missing = [key for key in _KEYS if key not in contents]
    if missing:
        raise CheckpointError(f'{path}: not a TVF model checkpoint (missing keys {missing})')
    kind = contents['model']
    if type(kind) is not str or kind not in MODEL_CLASSES:
        raise CheckpointError(f'{path}: unknown model kind {str(kind)[:40]!r}, expected one '
                              f'of {sorted(MODEL_CLASSES)}')
    if expected_model is not None and kind != expected_model:
        raise CheckpointError(f'{path}: holds a {kind!r} model, expected {expected_model!r}')
    for name, types in (('config', (dict,)), ('metadata', (dict,)),
                        ('optimizer', (dict, type(None))), ('train_state', (dict, type(None))),
                        (_DIGEST_KEY, (str,))):
        if not isinstance(contents[name], types):
            raise CheckpointError(f'{path}: {name} must be a '
                                  f'{" or ".join(t.__name__ for t in types)}, got '
                                  f'{type(contents[name]).__name__}')
    _check_state_dict(path, contents['state_dict'])
    if contents_digest(contents) != contents[_DIGEST_KEY]:
        raise CheckpointError(f'{path}: contents digest mismatch (the file was changed or '
                              f'damaged after it was written)')
    try:
        config = MODEL_CLASSES[kind].config_class.from_dict(contents['config'])
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(f'{path}: bad {kind} config: {_one_line(error)}') from error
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
    # Built first without memory (meta tensors), so that a config asking for a huge model
    # is refused by its shapes instead of being allocated.
    try:
        with torch.device('meta'):
            skeleton = MODEL_CLASSES[kind](config)
    except Exception as error:  # a config that passed its checks but builds no model
        raise CheckpointError(f'{path}: cannot build a {kind} model from its config '
                              f'({type(error).__name__}: {_one_line(error)})') from error
    expected = {name: tuple(value.shape) for name, value in skeleton.state_dict().items()}
    stored = {name: tuple(value.shape) for name, value in checkpoint.state_dict.items()}
    if expected != stored:
        differences = sorted(name for name in set(expected) | set(stored)
                             if expected.get(name) != stored.get(name))
        listed = ', '.join(f'{name} {stored.get(name)} (config: {expected.get(name)})'
                           for name in differences[:3])
        raise CheckpointError(f'{path}: weights do not match its {kind} config: {listed}'
                              + (f' and {len(differences) - 3} more'
                                 if len(differences) > 3 else ''))
    model = MODEL_CLASSES[kind](config)
    try:
        model.load_state_dict(checkpoint.state_dict, strict=True)
    except (RuntimeError, KeyError, TypeError) as error:
        raise CheckpointError(f'{path}: weights do not match its {kind} config '
                              f'({_one_line(error)})') \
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


def upgrade_checkpoint(path: Union[str, Path]) -> bool:
    """Re-save a format-1 checkpoint as format 2 (adds the digest; every tensor and value
    kept as it is). Returns False when the file already is format 2."""
    path = Path(path)
    contents = _load_contents(path, 'cpu')
    if contents.get('format_version') == CHECKPOINT_FORMAT_VERSION:
        read_checkpoint(path)
        return False
    if contents.get('format_version') != _UNDIGESTED_FORMAT_VERSION or \
            _DIGEST_KEY in contents or \
            any(key not in contents for key in _KEYS if key != _DIGEST_KEY):
        raise CheckpointError(f'{path}: not a format-1 TVF checkpoint')
    _check_state_dict(path, contents['state_dict'])
    upgraded = dict(contents, format_version=CHECKPOINT_FORMAT_VERSION)
    upgraded[_DIGEST_KEY] = contents_digest(upgraded)
    with atomic_writer(path) as stream:
        torch.save(upgraded, stream)
    read_checkpoint(path)
    return True


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog='python -m tvf_planner.models.checkpoint',
        description='Add the contents digest to format-1 checkpoints (contents unchanged).')
    parser.add_argument('paths', nargs='+', type=Path)
    args = parser.parse_args(argv)
    for path in args.paths:
        try:
            changed = upgrade_checkpoint(path)
        except CheckpointError as error:
            return refuse(error)
        print(f'{path}: {"digest added" if changed else "already has its digest"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
