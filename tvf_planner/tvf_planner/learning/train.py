"""tvf-train: train GCTN, the visual foresight model or the Latent Dynamics baseline.

    tvf-train --model gctn --data data/demos --demos-per-task 10 --output models/gctn.pt
    tvf-train --model vf --data data/demos --demos-per-task 10 --output models/vf.pt

The procedure, as in the paper: the first N episodes of each training task (<data>/train);
GCTN learns from the oracle steps, VF and Latent Dynamics from every step plus 1/8
identity transitions; every example is augmented with one random rigid transform; Adam on
the cross-entropy (GCTN) or the height-weighted L1 (VF, latent). Every --val-every steps
the model is scored on held-out episodes of the same tasks from <data>/test and the
checkpoint is written (atomically); --resume continues a checkpoint's run to --steps.
The defaults fit the CPU budget of this project (see DEFAULTS).
"""

import argparse
from dataclasses import dataclass
import math
from pathlib import Path
import subprocess
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from tqdm import tqdm

from tvf_perception.atomic_io import check_output_file, remove_stale_temp_files
from tvf_perception.command_line import refuse
from tvf_perception.workspace import (load_workspace, PickPlace, Pose2D, Workspace, XY_TOLERANCE_M,
                                      yaw_error, YAW_TOLERANCE_RAD)
from tvf_planner.learning.dataset import DatasetError
from tvf_planner.learning.training_data import (batch_to, episode_list_hash,
                                                first_episodes_per_task, ForesightSampler,
                                                GCTNSampler, IDENTITY_FRACTION,
                                                load_episode_arrays, step_counts)
from tvf_planner.models import MODEL_CLASSES
from tvf_planner.models.checkpoint import (build_model, CheckpointError, read_checkpoint,
                                           save_checkpoint)
from tvf_planner.models.gctn import bin_angle, flat_argmax_pixels, GCTN, GCTNPrediction

WARMUP_STEPS = 200
FINAL_LR_FRACTION = 0.05
VALIDATION_BATCH = 16

# Judges one held-out GCTN action: (episode, step index, action) -> (pick valid, action
# valid), or None when it cannot tell. Judging needs the true poses and the task's rules, so
# the simulator supplies it (tvf_sim_bridge.action_validity); `tvf-train` is run through it.
StepValidity = Callable[[object, int, PickPlace], Optional[Tuple[bool, bool]]]


@dataclass(frozen=True)
class TrainDefaults:
    """Per-model defaults for 60 demos on this project's two CPU cores: steps, batch size,
    peak Adam learning rate, validation period.

    Measured with --threads 2 (while other jobs shared the machine): GCTN about 0.5 s per
    step of 6, so 4000 steps in about 33 min; VF about 0.3 s per step of 8, 2500 steps in
    about 13 min, and it meets the paper's next-step L1 after a few hundred steps. The
    published 40k / 60k steps of batch 1 do not fit; a larger batch and learning rate
    with warm-up and cosine decay do.
    """

    steps: int
    batch_size: int
    lr: float
    val_every: int


DEFAULTS = {
    'gctn': TrainDefaults(steps=4000, batch_size=6, lr=5e-4, val_every=500),
    'vf': TrainDefaults(steps=2500, batch_size=8, lr=1e-3, val_every=500),
    'latent': TrainDefaults(steps=2500, batch_size=8, lr=1e-3, val_every=500),
}


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='tvf-train', description=__doc__.split('\n')[0])
    parser.add_argument('--model', required=True, choices=sorted(MODEL_CLASSES))
    parser.add_argument('--data', required=True, type=Path,
                        help='folder with train/ and test/ episode splits')
    parser.add_argument('--demos-per-task', type=int, default=10,
                        help='train on the first N episodes of each task of <data>/train')
    parser.add_argument('--tasks', nargs='+', default=None,
                        help='restrict to these tasks (default: every task in <data>/train)')
    parser.add_argument('--steps', type=int, default=None, help='total optimizer steps')
    parser.add_argument('--batch-size', type=int, default=None)
    parser.add_argument('--lr', type=float, default=None, help='peak Adam learning rate')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--device', choices=('cpu', 'cuda', 'auto'), default='cpu')
    parser.add_argument('--threads', type=int, default=2, help='torch CPU threads')
    parser.add_argument('--output', required=True, type=Path, help='checkpoint file (.pt)')
    parser.add_argument('--val-every', type=int, default=None,
                        help='validate and checkpoint every K steps')
    parser.add_argument('--val-episodes', type=int, default=2,
                        help='held-out <data>/test episodes per task for validation (0: none)')
    parser.add_argument('--resume', type=Path, default=None,
                        help='continue this checkpoint (its config, weights, optimizer, steps)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--skip-bad-episodes', action='store_true',
                        help='leave out (with a warning) episode files that fail validation, '
                             'instead of stopping before training')
    args = parser.parse_args(argv)
    defaults = DEFAULTS[args.model]
    for name in ('steps', 'batch_size', 'lr', 'val_every'):
        if getattr(args, name) is None:
            setattr(args, name, getattr(defaults, name))
    for name, minimum in (('steps', 1), ('batch_size', 1), ('val_every', 1),
                          ('demos_per_task', 1), ('val_episodes', 0), ('threads', 1),
                          ('seed', 0)):
        if getattr(args, name) < minimum:
            parser.error(f'--{name.replace("_", "-")} must be >= {minimum}, '
                         f'got {getattr(args, name)}')
    if not (math.isfinite(args.lr) and args.lr > 0):
        parser.error(f'--lr must be a positive number, got {args.lr}')
    return args


def resolve_device(name: str) -> torch.device:
    if name == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if name == 'cuda' and not torch.cuda.is_available():
        raise ValueError('--device cuda: no CUDA device is available')
    return torch.device(name)


def git_commit() -> str:
    """The commit of this source tree, '+' appended when tracked files differ from it, or
    'unknown' (installed copy, no git). The record of every training run and bench."""
    def git(*args):
        return subprocess.run(['git', *args], cwd=Path(__file__).parent, capture_output=True,
                              text=True, timeout=10, check=False)
    try:
        result, status = git('rev-parse', 'HEAD'), git('status', '--porcelain',
                                                       '--untracked-files=no')
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    commit = result.stdout.strip()
    if result.returncode != 0 or not commit:
        return 'unknown'
    return commit + ('+' if status.returncode == 0 and status.stdout.strip() else '')


def learning_rate(step: int, total_steps: int, peak: float) -> float:
    """Linear warm-up (no batch norm to tame the first steps), then cosine decay."""
    if step < WARMUP_STEPS:
        return peak * (step + 1) / WARMUP_STEPS
    progress = min(1.0, (step - WARMUP_STEPS) / max(1, total_steps - WARMUP_STEPS))
    return peak * (FINAL_LR_FRACTION
                   + (1 - FINAL_LR_FRACTION) * 0.5 * (1 + math.cos(math.pi * progress)))


def make_sampler(kind: str, model: torch.nn.Module, episodes, rng: np.random.Generator,
                 augment_examples: bool):
    if kind == 'gctn':
        return GCTNSampler(episodes, rng, model.config.num_rotations, augment_examples)
    return ForesightSampler(episodes, rng, IDENTITY_FRACTION, augment_examples)


@torch.no_grad()
def validate(kind: str, model: torch.nn.Module, sampler, device: torch.device,
             workspace: Workspace, step_validity: Optional[StepValidity] = None
             ) -> Dict[str, float]:
    """Mean loss terms over every held-out step; for GCTN also the accuracies of
    `_gctn_accuracies` and the valid-action rates that `step_validity` judges.
    """
    model.eval()
    sums: Dict[str, float] = {}
    count = 0
    actions: List[PickPlace] = []
    for batch in sampler.all_examples(VALIDATION_BATCH):
        batch = batch_to(batch, device)
        size = batch['obs'].shape[0]
        _, terms = model(batch)
        if kind == 'gctn':
            terms.update(_gctn_accuracies(model, batch))
            actions.extend(_predicted_actions(model, batch, workspace))
        for name, value in terms.items():
            sums[name] = sums.get(name, 0.0) + value * size
        count += size
    model.train()
    metrics = {name: total / count for name, total in sums.items()}
    if kind == 'gctn':
        metrics.update(_validity_rates(sampler, actions, step_validity))
    return metrics


def _gctn_accuracies(model: GCTN, batch: Dict[str, torch.Tensor]) -> Dict[str, float]:
    """Against the demonstration: argmax pick within 1 cm of the demonstrated pick; for the
    demonstrated pick, argmax place within 1 cm and its rotation within 15 degrees
    (modulo the block's symmetry) of the demonstrated place."""
    obs, goal = batch['obs'], batch['goal']
    tolerance_px = XY_TOLERANCE_M / model.config.pixel_size_m
    pick_pixels = flat_argmax_pixels(model.pick_logits(obs, goal))
    pick_ok = (pick_pixels - batch['pick']).float().norm(dim=1) <= tolerance_px
    prediction = GCTNPrediction(pick_logits=torch.empty(0), pick_pixels=batch['pick'],
                                place_logits=model.place_logits(obs, goal, batch['pick']))
    place_pixels, rotation = prediction.best_places()
    place_ok = (place_pixels - batch['place']).float().norm(dim=1) <= tolerance_px
    rotations = model.config.num_rotations
    turn_error = yaw_error(bin_angle(rotation.cpu().numpy(), rotations),
                           bin_angle(batch['rotation'].cpu().numpy(), rotations))
    turn_ok = torch.from_numpy(np.asarray(turn_error) <= YAW_TOLERANCE_RAD).to(place_ok.device)
    return {'pick_accuracy': float(pick_ok.float().mean()),
            'place_accuracy': float((place_ok & turn_ok).float().mean()),
            'place_pixel_accuracy': float(place_ok.float().mean()),
            'rotation_accuracy': float(turn_ok.float().mean())}


def _predicted_actions(model: GCTN, batch: Dict[str, torch.Tensor],
                       workspace: Workspace) -> List[PickPlace]:
    prediction = model.predict(batch['obs'], batch['goal'])
    places, rotations = prediction.best_places()
    actions = []
    for pick, place, rotation in zip(prediction.pick_pixels.tolist(), places.tolist(),
                                     rotations.tolist()):
        yaw = float(bin_angle(rotation, model.config.num_rotations))
        actions.append(PickPlace(Pose2D(*workspace.pixel_to_world(*pick), 0.0),
                                 Pose2D(*workspace.pixel_to_world(*place), yaw)))
    return actions


def _validity_rates(sampler: GCTNSampler, actions: Sequence[PickPlace],
                    step_validity: Optional[StepValidity]) -> Dict[str, float]:
    """Share of valid picks and valid actions over the held-out steps that `step_validity`
    can judge; {} without a judge or when it judges none."""
    if step_validity is None:
        return {}
    picks, wholes = [], []
    for (episode_index, step), action in zip(sampler.items, actions):
        verdict = step_validity(sampler.episodes[episode_index], step, action)
        if verdict is None:
            continue
        picks.append(verdict[0])
        wholes.append(verdict[1])
    if not picks:
        return {}
    return {'valid_pick_rate': float(np.mean(picks)), 'valid_action_rate': float(np.mean(wholes))}


def _rng_state(rng: np.random.Generator) -> Dict:
    state = rng.bit_generator.state
    return {'bit_generator': state['bit_generator'],
            'state': {k: int(v) for k, v in state['state'].items()},
            'has_uint32': int(state['has_uint32']), 'uinteger': int(state['uinteger'])}


@dataclass(frozen=True)
class TrainingData:
    """The episodes of one run: training files and arrays, held-out ones, the tasks."""

    train_paths: List[Path]
    train: List
    val_paths: List[Path]
    val: List
    tasks: List[str]


def load_data(args: argparse.Namespace, workspace: Workspace) -> TrainingData:
    """The first --demos-per-task episodes of each task in <data>/train, and the first
    --val-episodes of the same tasks in <data>/test."""
    train_paths = first_episodes_per_task(args.data, 'train', args.demos_per_task, args.tasks)
    if not train_paths:
        raise ValueError(f'{args.data}/train holds no episodes'
                         + (f' of tasks {args.tasks}' if args.tasks else ''))
    tasks = sorted({path.parent.name for path in train_paths})
    val_paths: List[Path] = []
    if args.val_episodes > 0 and (args.data / 'test').is_dir():
        val_paths = first_episodes_per_task(args.data, 'test', args.val_episodes, tasks)
    train_paths, train_episodes = _read_all(train_paths, workspace, args.skip_bad_episodes)
    if not train_episodes:
        raise ValueError(f'{args.data}/train: every episode file failed validation')
    val_paths, val_episodes = _read_all(val_paths, workspace, args.skip_bad_episodes)
    return TrainingData(train_paths, train_episodes, val_paths, val_episodes, tasks)


def _read_all(paths: Sequence[Path], workspace: Workspace, skip_bad: bool):
    """Every episode validated before training starts: the first bad file stops the run
    (DatasetError naming it), or with `skip_bad` is left out with a warning."""
    if not skip_bad:
        return list(paths), load_episode_arrays(paths, workspace)
    kept_paths, kept = [], []
    for path in paths:
        try:
            kept.extend(load_episode_arrays([path], workspace))
        except DatasetError as error:
            print(f'tvf-train: warning: skipping {error}', file=sys.stderr)
            continue
        kept_paths.append(path)
    return kept_paths, kept


@dataclass
class RunState:
    """What a run carries from step to step and into its checkpoints."""

    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    rng: np.random.Generator
    steps_done: int = 0
    wall_before_s: float = 0.0
    history: Optional[List[Dict]] = None


def start_run(args: argparse.Namespace, workspace: Workspace, device: torch.device) -> RunState:
    """A fresh model (seeded), or the --resume checkpoint's model, optimizer and counters."""
    rng = np.random.default_rng(args.seed)
    if args.resume is None:
        torch.manual_seed(args.seed)
        model_class = MODEL_CLASSES[args.model]
        model = model_class(model_class.config_class.for_workspace(workspace)).to(device)
        return RunState(model, torch.optim.Adam(model.parameters(), lr=args.lr), rng,
                        history=[])
    checkpoint = read_checkpoint(args.resume, expected_model=args.model)
    model = build_model(checkpoint, workspace).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=args.lr)
    train_state, metadata = checkpoint.train_state, checkpoint.metadata
    try:
        if checkpoint.optimizer is not None:
            optimizer.load_state_dict(checkpoint.optimizer)
        if 'rng' in train_state:
            rng.bit_generator.state = train_state['rng']
        steps_done = train_state.get('steps_done', 0)
        wall_before_s = metadata.get('wall_time_s', 0.0)
        history = metadata.get('validation_history', [])
        if type(steps_done) is not int or steps_done < 0:
            raise ValueError(f'train_state steps_done must be an integer >= 0, got '
                             f'{str(steps_done)[:40]!r}')
        if type(wall_before_s) not in (int, float) or not math.isfinite(wall_before_s):
            raise ValueError(f'metadata wall_time_s must be a finite number, got '
                             f'{str(wall_before_s)[:40]!r}')
        if not isinstance(history, list):
            raise ValueError('metadata validation_history must be a list')
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(f'{args.resume}: cannot resume from it: '
                              f'{" ".join(str(error).split())[:200]}') from error
    return RunState(model, optimizer, rng, steps_done=steps_done,
                    wall_before_s=float(wall_before_s), history=list(history))


def run_metadata(args: argparse.Namespace, data: TrainingData, workspace: Workspace,
                 device: torch.device) -> Dict:
    total_steps, oracle_steps = step_counts(data.train)
    return {
        'model': args.model, 'data_dir': str(args.data.resolve()), 'tasks': data.tasks,
        'demos_per_task': args.demos_per_task,
        'episodes': [str(p.relative_to(args.data)) for p in data.train_paths],
        'episode_list_hash': episode_list_hash(data.train_paths, args.data),
        'train_steps_in_data': total_steps, 'oracle_steps_in_data': oracle_steps,
        'val_episodes': [str(p.relative_to(args.data)) for p in data.val_paths],
        'seed': args.seed, 'batch_size': args.batch_size, 'lr': args.lr,
        'steps_target': args.steps, 'git_commit': git_commit(),
        'torch_version': str(torch.__version__), 'device': str(device),
        'workspace': {'shape': list(workspace.shape), 'pixel_size_m': workspace.pixel_size_m},
        'resumed_from': str(args.resume) if args.resume else None,
    }


def train_step(state: RunState, batch: Dict[str, torch.Tensor], lr: float) -> Dict[str, float]:
    for group in state.optimizer.param_groups:
        group['lr'] = lr
    loss, terms = state.model(batch)
    state.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    state.optimizer.step()
    state.steps_done += 1
    value = float(loss.detach())
    if not math.isfinite(value):
        raise RuntimeError(f'loss became {value} at step {state.steps_done}; try a lower --lr')
    return {'loss': value, **terms}


def train(args: argparse.Namespace, step_validity: Optional[StepValidity] = None) -> Path:
    """Run (or continue) one training run; returns the checkpoint path. `step_validity`
    judges GCTN's held-out actions (see StepValidity); without it only losses and pixel
    accuracies are validated."""
    torch.set_num_threads(args.threads)
    # A confident GCTN's softmax underflows into denormal floats, which made its backward
    # pass several times slower on this CPU; flushing them to zero changes nothing else.
    torch.set_flush_denormal(True)
    device = resolve_device(args.device)
    workspace = load_workspace()
    check_output_file(args.output, '--output')
    for path in remove_stale_temp_files(args.output.parent, target_name=args.output.name):
        print(f'tvf-train: removed {path}, left by a run that was killed', file=sys.stderr)
    if args.resume is not None:
        read_checkpoint(args.resume, expected_model=args.model)
    data = load_data(args, workspace)
    state = start_run(args, workspace, device)
    state.model.train()
    sampler = make_sampler(args.model, state.model, data.train, state.rng, True)
    has_val = data.val and step_counts(data.val)[1 if args.model == 'gctn' else 0] > 0
    val_sampler = make_sampler(args.model, state.model, data.val, state.rng, False) \
        if has_val else None
    metadata = run_metadata(args, data, workspace, device)
    started = time.monotonic()

    def validate_and_save(log) -> None:
        if val_sampler is not None:
            validation = validate(args.model, state.model, val_sampler, device, workspace,
                                  step_validity)
            log(f'step {state.steps_done}: '
                + ', '.join(f'{k} {v:.4f}' for k, v in validation.items()))
            state.history.append({'step': state.steps_done, **validation})
        metadata.update(steps_done=state.steps_done,
                        wall_time_s=state.wall_before_s + time.monotonic() - started,
                        validation=state.history[-1] if state.history else None,
                        validation_history=state.history)
        save_checkpoint(args.output, state.model, metadata, state.optimizer,
                        {'steps_done': state.steps_done, 'rng': _rng_state(state.rng)})

    progress = tqdm(total=args.steps, initial=min(state.steps_done, args.steps), unit='step',
                    disable=args.no_progress, dynamic_ncols=True)
    running = None
    while state.steps_done < args.steps:
        batch = batch_to(sampler.sample(args.batch_size), device)
        terms = train_step(state, batch, learning_rate(state.steps_done, args.steps, args.lr))
        running = terms['loss'] if running is None else 0.98 * running + 0.02 * terms['loss']
        progress.update(1)
        progress.set_postfix(loss=f'{running:.4f}')
        if state.steps_done % args.val_every == 0 and state.steps_done < args.steps:
            validate_and_save(progress.write)
    progress.close()
    validate_and_save(print)
    return args.output


def main(argv: Optional[Sequence[str]] = None,
         step_validity: Optional[StepValidity] = None) -> int:
    args = parse_args(argv)
    try:
        path = train(args, step_validity)
    except (CheckpointError, DatasetError, ValueError, OSError) as error:
        return refuse(error, prog='tvf-train')
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
