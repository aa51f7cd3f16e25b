"""Training and validation examples for the three models, drawn from episodes held in memory.

- GCTN learns from the oracle's steps only (random actions are not what the goal asks
  for): (o_t, o_g = the episode's last observation) -> demonstrated pick, place, rotation.
- VF and Latent Dynamics learn from every step (o_t, a_t) -> o_{t+1}, and a fraction of
  identity transitions (pick = place, no turn, o_{t+1} = o_t).
Training draws are augmented with one random rigid transform per example (augmentation.py).
Episodes are small (80 x 80 x 4 per frame) and are loaded once, normalised.
"""

from dataclasses import dataclass
import hashlib
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import torch

from tvf_perception.workspace import Workspace, wrap_angle
from tvf_planner.learning.augmentation import augment
from tvf_planner.learning.dataset import list_episodes, read_episode
from tvf_planner.models.gctn import rotation_bin
from tvf_planner.models.normalization import BACKGROUND, normalize_arrays

IDENTITY_FRACTION = 1.0 / 8.0


@dataclass(frozen=True)
class EpisodeArrays:
    """One episode, normalised. frames (T+1, 4, H, W) float32; picks, places (T, 2) int64
    pixels (row, col); dthetas (T,) place yaw - pick yaw (radians); is_random (T,) bool;
    where the episode's info records them (generated demos do), the true block poses
    (T+1, N, 4) and target poses (N, 4) as (x, y, z, yaw), else None."""

    path: str
    task: str
    frames: np.ndarray
    picks: np.ndarray
    places: np.ndarray
    dthetas: np.ndarray
    is_random: np.ndarray
    block_poses: Optional[np.ndarray] = None
    target_poses: Optional[np.ndarray] = None

    @property
    def num_steps(self) -> int:
        return len(self.picks)


def load_episode_arrays(paths: Sequence[Path], workspace: Workspace) -> List[EpisodeArrays]:
    """Read and normalise episodes (dataset.read_episode checks each file and its grid)."""
    loaded = []
    for path in paths:
        episode = read_episode(path, workspace)
        steps = episode.steps
        loaded.append(EpisodeArrays(
            path=str(path), task=episode.task,
            frames=normalize_arrays(episode.colors, episode.heights_m),
            picks=np.array([s.pick_pixel for s in steps], dtype=np.int64).reshape(-1, 2),
            places=np.array([s.place_pixel for s in steps], dtype=np.int64).reshape(-1, 2),
            dthetas=np.array([wrap_angle(s.action.place.yaw - s.action.pick.yaw)
                              for s in steps], dtype=np.float64),
            is_random=np.array([s.is_random for s in steps], dtype=bool),
            **_recorded_poses(episode.info, len(steps))))
    return loaded


def _recorded_poses(info: Dict, num_steps: int) -> Dict[str, Optional[np.ndarray]]:
    """info['block_poses'] (one (N, 4) list per frame) and info['target_poses'] ((N, 4)),
    when both are there and well formed."""
    try:
        blocks = np.asarray(info['block_poses'], dtype=np.float64)
        targets = np.asarray(info['target_poses'], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        return {}
    if blocks.ndim != 3 or blocks.shape[0] != num_steps + 1 or blocks.shape[2] != 4 \
            or targets.ndim != 2 or targets.shape[1] != 4:
        return {}
    return {'block_poses': blocks, 'target_poses': targets}


def first_episodes_per_task(root: Path, split: str, per_task: int,
                            tasks: Optional[Sequence[str]] = None) -> List[Path]:
    """The first `per_task` episode files (by seed) of every task of a split."""
    if per_task < 1:
        raise ValueError(f'episodes per task must be >= 1, got {per_task}')
    by_task: Dict[str, List[Path]] = {}
    for path in list_episodes(root, split, tasks):
        by_task.setdefault(path.parent.name, []).append(path)
    return [path for task in sorted(by_task) for path in by_task[task][:per_task]]


def episode_list_hash(paths: Sequence[Path], root: Path) -> str:
    """sha256 over the files' paths relative to `root` and their bytes."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(str(Path(path).relative_to(root)).encode() + b'\0')
        digest.update(hashlib.sha256(Path(path).read_bytes()).digest())
    return digest.hexdigest()


def _collate(examples: Iterable[Dict[str, np.ndarray]]) -> Dict[str, torch.Tensor]:
    """One batch of `examples` (dicts with the same keys): each key's arrays stacked into
    one tensor, float64 as float32."""
    batch: Dict[str, list] = {}
    for example in examples:
        for name, value in example.items():
            batch.setdefault(name, []).append(value)
    out = {}
    for name, values in batch.items():
        array = np.stack(values)
        if array.dtype == np.float64:
            array = array.astype(np.float32)
        out[name] = torch.from_numpy(np.ascontiguousarray(array))
    return out


class GCTNSampler:
    """Random augmented GCTN examples from the oracle steps of `episodes`."""

    def __init__(self, episodes: Sequence[EpisodeArrays], rng: np.random.Generator,
                 num_rotations: int, augment_examples: bool = True):
        self.episodes = list(episodes)
        self.items = [(e, t) for e, ep in enumerate(self.episodes)
                      for t in range(ep.num_steps) if not ep.is_random[t]]
        if not self.items:
            raise ValueError('no oracle steps to train GCTN on: every step is random or '
                             'there are no episodes')
        self.rng = rng
        self.num_rotations = num_rotations
        self.augment_examples = augment_examples

    def example(self, episode_index: int, step: int, augmented: bool) -> Dict[str, np.ndarray]:
        episode = self.episodes[episode_index]
        obs, goal = episode.frames[step], episode.frames[-1]
        pick, place = tuple(episode.picks[step]), tuple(episode.places[step])
        if augmented:
            (obs, goal), (pick, place), _ = augment(self.rng, [obs, goal], BACKGROUND,
                                                    [pick, place])
        return {'obs': obs, 'goal': goal, 'pick': np.array(pick), 'place': np.array(place),
                'rotation': np.array(rotation_bin(episode.dthetas[step], self.num_rotations))}

    def sample(self, batch_size: int) -> Dict[str, torch.Tensor]:
        """obs, goal (B, 4, H, W); pick, place (B, 2) long; rotation (B,) long."""
        indices = self.rng.integers(len(self.items), size=batch_size)
        return _collate(self.example(*self.items[index], self.augment_examples)
                        for index in indices)

    def all_examples(self, batch_size: int) -> Iterator[Dict[str, torch.Tensor]]:
        """Every oracle step once, in order, not augmented (for validation)."""
        for start in range(0, len(self.items), batch_size):
            yield _collate(self.example(*item, augmented=False)
                           for item in self.items[start:start + batch_size])


class ForesightSampler:
    """Random augmented (o_t, a_t, o_{t+1}) examples from every step of `episodes`, with
    `identity_fraction` of them identity transitions."""

    def __init__(self, episodes: Sequence[EpisodeArrays], rng: np.random.Generator,
                 identity_fraction: float = IDENTITY_FRACTION, augment_examples: bool = True):
        if not 0.0 <= identity_fraction < 1.0:
            raise ValueError(f'identity_fraction must be in [0, 1), got {identity_fraction}')
        self.episodes = list(episodes)
        self.items = [(e, t) for e, ep in enumerate(self.episodes) for t in range(ep.num_steps)]
        if not self.items:
            raise ValueError('no steps to train a foresight model on')
        self.rng = rng
        self.identity_fraction = identity_fraction
        self.augment_examples = augment_examples

    def example(self, episode_index: int, step: int, identity: bool,
                augmented: bool) -> Dict[str, np.ndarray]:
        episode = self.episodes[episode_index]
        obs = episode.frames[step]
        pick = tuple(episode.picks[step])
        if identity:
            next_obs, place, dtheta = obs, pick, 0.0
        else:
            next_obs = episode.frames[step + 1]
            place, dtheta = tuple(episode.places[step]), float(episode.dthetas[step])
        if augmented:
            (obs, next_obs), (pick, place), _ = augment(self.rng, [obs, next_obs], BACKGROUND,
                                                        [pick, place])
        return {'obs': obs, 'next_obs': next_obs, 'pick': np.array(pick),
                'place': np.array(place), 'dtheta': np.array(dtheta, dtype=np.float32)}

    def sample(self, batch_size: int) -> Dict[str, torch.Tensor]:
        """obs, next_obs (B, 4, H, W); pick, place (B, 2) long; dtheta (B,) float."""
        indices = self.rng.integers(len(self.items), size=batch_size)
        identities = self.rng.random(batch_size) < self.identity_fraction
        return _collate(self.example(*self.items[index], bool(identity), self.augment_examples)
                        for index, identity in zip(indices, identities))

    def all_examples(self, batch_size: int) -> Iterator[Dict[str, torch.Tensor]]:
        """Every real step once, in order, not augmented (for validation)."""
        for start in range(0, len(self.items), batch_size):
            yield _collate(self.example(*item, identity=False, augmented=False)
                           for item in self.items[start:start + batch_size])


def batch_to(batch: Dict[str, torch.Tensor], device: torch.device) -> Dict[str, torch.Tensor]:
    return {name: value.to(device) for name, value in batch.items()}


def step_counts(episodes: Sequence[EpisodeArrays]) -> Tuple[int, int]:
    """(all steps, oracle steps) of `episodes`."""
    total = sum(e.num_steps for e in episodes)
    return total, total - sum(int(e.is_random.sum()) for e in episodes)
