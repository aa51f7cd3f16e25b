"""The episode format: one compressed .npz file per demonstration, and its one reader.

Every producer (tvf-generate-demos, the teleop node) writes with `write_episode` and every
consumer (training, evaluation, benchmarks) reads with `read_episode`.

File layout: `<root>/<split>/<task>/episode_<seed>.npz` holding
    colors      (T + 1, H, W, 3) uint8   top-down colour maps, before each step and after the last
    heights_m   (T + 1, H, W)    float32 height above the table (metres)
    metadata    0-d unicode array with JSON: format_version, task, split, seed, source,
                workspace geometry, per step the pick and place as world SE(2) poses
                (x, y, yaw) and as (row, col) pixels, and whether it was a random action,
                plus free-form `info` (e.g. the final success and progress).
The final observation is the goal image. Arrays load with allow_pickle=False.
"""

from dataclasses import dataclass, field
import io
import json
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union
import zipfile
import zlib

import numpy as np

from tvf_perception.atomic_io import atomic_write_bytes
from tvf_perception.observation import Observation
from tvf_perception.workspace import PickPlace, Pose2D, Workspace

EPISODE_FORMAT_VERSION = 1
SPLITS = ('train', 'test')
_WORKSPACE_FIELDS = ('frame_id', 'x_min', 'x_max', 'y_min', 'y_max', 'z_min', 'z_max',
                     'pixel_size_m')


class DatasetError(ValueError):
    """An episode file that is missing, corrupt, truncated or of another geometry."""


@dataclass(frozen=True)
class EpisodeStep:
    action: PickPlace
    pick_pixel: Tuple[int, int]
    place_pixel: Tuple[int, int]
    is_random: bool = False

    @classmethod
    def from_action(cls, action: PickPlace, workspace: Workspace,
                    is_random: bool = False) -> 'EpisodeStep':
        return cls(action, workspace.pose_to_pixel(action.pick),
                   workspace.pose_to_pixel(action.place), bool(is_random))


@dataclass(frozen=True)
class Episode:
    task: str
    split: str
    seed: int
    source: str
    workspace: Workspace
    colors: np.ndarray
    heights_m: np.ndarray
    steps: Tuple[EpisodeStep, ...]
    info: Dict = field(default_factory=dict)

    def __post_init__(self):
        if self.split not in SPLITS:
            raise ValueError(f'split must be one of {SPLITS}, got {self.split!r}')
        frames = len(self.steps) + 1
        expected = (frames, *self.workspace.shape)
        if self.colors.shape != (*expected, 3) or self.colors.dtype != np.uint8:
            raise ValueError(f'colors must be {(*expected, 3)} uint8, got '
                             f'{self.colors.shape} {self.colors.dtype}')
        if self.heights_m.shape != expected or self.heights_m.dtype != np.float32:
            raise ValueError(f'heights_m must be {expected} float32, got '
                             f'{self.heights_m.shape} {self.heights_m.dtype}')

    @property
    def num_steps(self) -> int:
        return len(self.steps)

    def observation(self, index: int) -> Observation:
        return Observation(self.colors[index], self.heights_m[index])

    @property
    def goal(self) -> Observation:
        return self.observation(len(self.steps))

    @classmethod
    def from_observations(cls, task: str, split: str, seed: int, source: str,
                          workspace: Workspace, observations: Sequence[Observation],
                          steps: Sequence[EpisodeStep], info: Optional[Dict] = None) -> 'Episode':
        return cls(task=task, split=split, seed=int(seed), source=source, workspace=workspace,
                   colors=np.stack([o.color for o in observations]),
                   heights_m=np.stack([o.height_m for o in observations]).astype(np.float32),
                   steps=tuple(steps), info=dict(info or {}))


def episode_seed(split: str, index: int, base_seed: int = 0) -> int:
    """The seed of the `index`-th episode of a split: even for train, odd for test, so the
    two splits never share a scene whatever base seeds are used."""
    if split not in SPLITS:
        raise ValueError(f'split must be one of {SPLITS}, got {split!r}')
    if index < 0 or base_seed < 0:
        raise ValueError(f'index and base seed must be >= 0, got {index}, {base_seed}')
    return 2 * (base_seed + index) + (1 if split == 'test' else 0)


def episode_path(root: Union[str, Path], task: str, split: str, seed: int) -> Path:
    return Path(root) / split / task / f'episode_{int(seed):06d}.npz'


def list_episodes(root: Union[str, Path], split: str,
                  tasks: Optional[Sequence[str]] = None) -> List[Path]:
    """Episode files of a split, sorted by task then seed; `tasks` restricts the tasks."""
    split_dir = Path(root) / split
    task_dirs = sorted(p for p in split_dir.iterdir() if p.is_dir()) if split_dir.is_dir() else []
    if tasks is not None:
        task_dirs = [d for d in task_dirs if d.name in set(tasks)]
    return [path for d in task_dirs for path in sorted(d.glob('episode_*.npz'))]


def _pose_to_list(pose: Pose2D) -> List[float]:
    return [float(pose.x), float(pose.y), float(pose.yaw)]


def write_episode(root: Union[str, Path], episode: Episode) -> Path:
    """Write `episode` atomically under `root`; returns its path."""
    metadata = {
        'format_version': EPISODE_FORMAT_VERSION,
        'task': episode.task, 'split': episode.split, 'seed': episode.seed,
        'source': episode.source,
        'workspace': {name: getattr(episode.workspace, name) for name in _WORKSPACE_FIELDS},
        'steps': [{
            'pick_world': _pose_to_list(step.action.pick),
            'place_world': _pose_to_list(step.action.place),
            'pick_pixel': [int(v) for v in step.pick_pixel],
            'place_pixel': [int(v) for v in step.place_pixel],
            'is_random': bool(step.is_random),
        } for step in episode.steps],
        'info': episode.info,
    }
    buffer = io.BytesIO()
    np.savez_compressed(buffer, colors=episode.colors, heights_m=episode.heights_m,
                        metadata=np.array(json.dumps(metadata)))
    path = episode_path(root, episode.task, episode.split, episode.seed)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def read_episode(path: Union[str, Path], workspace: Optional[Workspace] = None) -> Episode:
    """Load and validate one episode file. With `workspace`, the file must share its geometry."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            colors = archive['colors']
            heights_m = archive['heights_m']
            metadata = json.loads(str(archive['metadata']))
    except FileNotFoundError as error:
        raise DatasetError(f'{path}: no such episode file') from error
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as error:
        raise DatasetError(f'{path}: corrupt or truncated episode file ({error})') from error
    try:
        if metadata.get('format_version') != EPISODE_FORMAT_VERSION:
            raise DatasetError(f'{path}: episode format version {metadata.get("format_version")}'
                               f' is not {EPISODE_FORMAT_VERSION}')
        stored = Workspace(**metadata['workspace'])
        steps = tuple(EpisodeStep(
            action=PickPlace(Pose2D.from_array(s['pick_world']),
                             Pose2D.from_array(s['place_world'])),
            pick_pixel=tuple(int(v) for v in s['pick_pixel']),
            place_pixel=tuple(int(v) for v in s['place_pixel']),
            is_random=bool(s['is_random'])) for s in metadata['steps'])
        episode = Episode(task=str(metadata['task']), split=str(metadata['split']),
                          seed=int(metadata['seed']), source=str(metadata['source']),
                          workspace=stored, colors=colors, heights_m=heights_m, steps=steps,
                          info=dict(metadata.get('info', {})))
    except DatasetError:
        raise
    except (KeyError, TypeError, ValueError) as error:
        raise DatasetError(f'{path}: bad episode metadata ({error})') from error
    if workspace is not None and stored != workspace:
        raise DatasetError(f'{path}: recorded on workspace {stored}, expected {workspace}')
    return episode
