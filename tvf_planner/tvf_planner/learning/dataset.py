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

from dataclasses import dataclass, field, replace
import io
import json
import math
from pathlib import Path
import re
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
        check_task_name(self.task)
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


# Task names are folder names: letters, digits, '_', '-' and '.', at most this long (far
# below every file system's 255-byte limit on one path component).
MAX_TASK_NAME_LENGTH = 100
_TASK_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.-]*$')
_ARRAYS = ('colors', 'heights_m', 'metadata')
_METADATA_FIELDS = ('format_version', 'task', 'split', 'seed', 'source', 'workspace', 'steps')
_STEP_FIELDS = ('pick_world', 'place_world', 'pick_pixel', 'place_pixel', 'is_random')
# Heights may exceed the workspace height by float rounding only.
_HEIGHT_SLACK_M = 1e-6
# A stored pixel may differ from the pixel of the stored world pose by this much (a pose on
# a cell border rounds either way).
_PIXEL_SLACK = 1


def check_task_name(task) -> str:
    """`task` if it can name an episode folder, else ValueError saying why."""
    if not isinstance(task, str) or not _TASK_NAME.match(task):
        raise ValueError(f'task must be a folder name of letters, digits, "_", "-" and ".", '
                         f'starting with a letter or digit, got {_short(task)}')
    if len(task) > MAX_TASK_NAME_LENGTH:
        raise ValueError(f'task name has {len(task)} characters, at most '
                         f'{MAX_TASK_NAME_LENGTH}')
    return task


def _short(value, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} characters)'


def _one_line(error: BaseException) -> str:
    return ' '.join(str(error).split())


class _Fields:
    """Type-exact readers of metadata fields; DatasetError names the file and the field."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, problem: str) -> DatasetError:
        return DatasetError(f'{self.path}: {where}: {problem}')

    def integer(self, value, where: str, minimum: Optional[int] = None) -> int:
        if type(value) is not int:
            raise self.fail(where, f'must be an integer, got {_short(value)}')
        if minimum is not None and value < minimum:
            raise self.fail(where, f'must be >= {minimum}, got {value}')
        return value

    def number(self, value, where: str) -> float:
        if type(value) not in (int, float) or not math.isfinite(value):
            raise self.fail(where, f'must be a finite number, got {_short(value)}')
        return float(value)

    def text(self, value, where: str) -> str:
        if type(value) is not str:
            raise self.fail(where, f'must be a string, got {_short(value)}')
        return value

    def mapping(self, value, where: str, required: Sequence[str],
                optional: Sequence[str] = ()) -> Dict:
        if type(value) is not dict:
            raise self.fail(where, f'must be a JSON object, got {type(value).__name__}')
        missing = [name for name in required if name not in value]
        unknown = sorted(str(name) for name in value if name not in (*required, *optional))
        if missing or unknown:
            raise self.fail(where, f'missing fields {missing}, unknown fields '
                                   f'{[_short(n, 30) for n in unknown[:5]]}')
        return value

    def pose(self, value, where: str) -> Pose2D:
        if type(value) is not list or len(value) != 3:
            raise self.fail(where, f'must be [x, y, yaw], got {_short(value)}')
        return Pose2D(*(self.number(v, f'{where}[{i}]') for i, v in enumerate(value)))

    def pixel(self, value, where: str) -> Tuple[int, int]:
        if type(value) is not list or len(value) != 2:
            raise self.fail(where, f'must be [row, col], got {_short(value)}')
        return tuple(self.integer(v, f'{where}[{i}]') for i, v in enumerate(value))


def _read_workspace(fields: _Fields, value) -> Workspace:
    data = fields.mapping(value, 'metadata.workspace', _WORKSPACE_FIELDS)
    values = {name: (fields.text(data[name], f'metadata.workspace.{name}') if name == 'frame_id'
                     else fields.number(data[name], f'metadata.workspace.{name}'))
              for name in _WORKSPACE_FIELDS}
    try:
        return Workspace(**values)
    except ValueError as error:
        raise fields.fail('metadata.workspace', _one_line(error)) from error


def _read_step(fields: _Fields, value, index: int, workspace: Workspace) -> EpisodeStep:
    where = f'metadata.steps[{index}]'
    data = fields.mapping(value, where, _STEP_FIELDS)
    if type(data['is_random']) is not bool:
        raise fields.fail(f'{where}.is_random', f'must be true or false, got '
                                                f'{_short(data["is_random"])}')
    poses, pixels = {}, {}
    for end in ('pick', 'place'):
        pose = fields.pose(data[f'{end}_world'], f'{where}.{end}_world')
        pixel = fields.pixel(data[f'{end}_pixel'], f'{where}.{end}_pixel')
        if not workspace.contains(pose.x, pose.y):
            raise fields.fail(f'{where}.{end}_world', f'({pose.x:g}, {pose.y:g}) lies outside '
                                                      f'the workspace')
        if not workspace.pixel_in_grid(*pixel):
            raise fields.fail(f'{where}.{end}_pixel', f'{pixel} lies outside the '
                                                      f'{workspace.shape} grid')
        expected = workspace.pose_to_pixel(pose)
        if max(abs(pixel[0] - expected[0]), abs(pixel[1] - expected[1])) > _PIXEL_SLACK:
            raise fields.fail(f'{where}.{end}_pixel', f'{pixel} disagrees with '
                                                      f'{end}_world, which is pixel {expected}')
        poses[end], pixels[end] = pose, pixel
    return EpisodeStep(PickPlace(poses['pick'], poses['place']), pixels['pick'],
                       pixels['place'], data['is_random'])


def _check_arrays(fields: _Fields, colors: np.ndarray, heights_m: np.ndarray,
                  workspace: Workspace, num_steps: int) -> None:
    frames = (num_steps + 1, *workspace.shape)
    if colors.dtype != np.uint8 or colors.shape != (*frames, 3):
        raise fields.fail('colors', f'must be {(*frames, 3)} uint8 for {num_steps} steps, got '
                                    f'{colors.shape} {colors.dtype}')
    if heights_m.dtype != np.float32 or heights_m.shape != frames:
        raise fields.fail('heights_m', f'must be {frames} float32 for {num_steps} steps, got '
                                       f'{heights_m.shape} {heights_m.dtype}')
    finite = np.isfinite(heights_m)
    if not finite.all():
        frame = int(np.argwhere(~finite)[0][0])
        raise fields.fail('heights_m', f'non-finite heights in frame {frame}')
    top = workspace.z_max - workspace.z_min
    low, high = float(heights_m.min()), float(heights_m.max())
    if low < -_HEIGHT_SLACK_M or high > top + _HEIGHT_SLACK_M:
        raise fields.fail('heights_m', f'heights span [{low:g}, {high:g}] m, outside the '
                                       f'workspace height range [0, {top:g}] m')


def read_episode(path: Union[str, Path], workspace: Optional[Workspace] = None) -> Episode:
    """Load and validate one episode file; with `workspace`, the file must share its
    geometry. Every field is checked as the format says (types exactly, values finite and
    in range, pixels against world poses, task / split / seed against the file's path):
    DatasetError names the file and the field."""
    path = Path(path)
    fields = _Fields(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            names = sorted(archive.files)
            if names != sorted(_ARRAYS):
                raise DatasetError(f'{path}: holds arrays {names[:8]}, expected '
                                   f'{sorted(_ARRAYS)}')
            colors = archive['colors']
            heights_m = archive['heights_m']
            raw_metadata = archive['metadata']
    except FileNotFoundError as error:
        raise DatasetError(f'{path}: no such episode file') from error
    except DatasetError:
        raise
    # What a damaged archive raises: zipfile's NotImplementedError for an unknown
    # compression method, MemoryError for an array header that declares a huge shape.
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error,
            NotImplementedError, RuntimeError, MemoryError) as error:
        raise DatasetError(f'{path}: corrupt or truncated episode file '
                           f'({_one_line(error)[:200]})') from error
    if raw_metadata.shape != () or raw_metadata.dtype.kind != 'U':
        raise fields.fail('metadata', f'must be a 0-d unicode array, got {raw_metadata.shape} '
                                      f'{raw_metadata.dtype}')
    try:
        metadata = json.loads(str(raw_metadata))
    except (ValueError, RecursionError) as error:
        raise fields.fail('metadata', f'not valid JSON ({_one_line(error)[:120]})') from error
    metadata = fields.mapping(metadata, 'metadata', _METADATA_FIELDS, ('info',))
    version = metadata['format_version']
    if type(version) is not int or version != EPISODE_FORMAT_VERSION:
        raise fields.fail('metadata.format_version', f'{_short(version)} is not '
                                                     f'{EPISODE_FORMAT_VERSION}')
    task = fields.text(metadata['task'], 'metadata.task')
    try:
        check_task_name(task)
    except ValueError as error:
        raise fields.fail('metadata.task', str(error)) from error
    split = fields.text(metadata['split'], 'metadata.split')
    if split not in SPLITS:
        raise fields.fail('metadata.split', f'must be one of {SPLITS}, got {_short(split)}')
    seed = fields.integer(metadata['seed'], 'metadata.seed', minimum=0)
    source = fields.text(metadata['source'], 'metadata.source')
    info = metadata.get('info', {})
    if type(info) is not dict:
        raise fields.fail('metadata.info', f'must be a JSON object, got {type(info).__name__}')
    expected_path = episode_path(path.parent.parent.parent, task, split, seed)
    if (path.name, path.parent.name, path.parent.parent.name) != (
            expected_path.name, task, split):
        raise fields.fail('metadata.task / split / seed', f'{task!r} / {split!r} / {seed} '
                                                          f'belong in {split}/{task}/'
                                                          f'{expected_path.name}')
    stored = _read_workspace(fields, metadata['workspace'])
    # The geometry must match; the base frame's name follows the arm the episode was
    # recorded with (fr3_link0, fer_link0: the same table in each), so it may differ.
    if workspace is not None and replace(stored, frame_id=workspace.frame_id) != workspace:
        raise DatasetError(f'{path}: recorded on workspace {stored}, expected {workspace}')
    steps_data = metadata['steps']
    if type(steps_data) is not list or not steps_data:
        raise fields.fail('metadata.steps', f'must be a non-empty list of steps, got '
                                            f'{_short(steps_data)}')
    steps = tuple(_read_step(fields, step, index, stored) for index, step in enumerate(steps_data))
    _check_arrays(fields, colors, heights_m, stored, len(steps))
    return Episode(task=task, split=split, seed=seed, source=source, workspace=stored,
                   colors=colors, heights_m=heights_m, steps=steps, info=info)
