"""TVF block-building tasks as data: the block and stand geometry and the task spec files.

Every task is one YAML file in `config/tasks/<name>.yaml`; adding a structure needs a file,
never code. A spec file holds exactly these fields:

    name: pyramid          # must equal the file name without '.yaml'
    split: train           # 'train' or 'unseen'
    stand: '3'             # a key of STAND_TILES (quote the digits)
    targets:               # the primary build order, stand frame: [x_m, y_m, layer]
      - [0.0, 0.0, 0]
    alternative_orders:    # optional: other valid build orders, as target indices
      - [0, 1, 3, 2, 4, 5]

Frames. The stand frame has its origin at the centre of the stand's (0, 0) tile on the
table (z = 0 is the table top) and its own yaw; a block of layer k has its centre
`TILE_SIZE_M[2] + BLOCK_SIZE_M / 2 + k * BLOCK_SIZE_M` above the table. Every target of a
task has the stand's yaw (blocks are square, so that is the only yaw that looks right).

Support. A layer-0 block rests on the stand tiles its footprint overlaps, a layer-k block on
the layer-(k-1) blocks its footprint overlaps (a "bridge" block at y = 0.025 rests on the
blocks at y = 0 and y = 0.05). A spec is rejected unless each block's centre lies over the
convex hull of what supports it, so that the structure stands under gravity, and unless
every build order places each block after its supports.
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
import re
from typing import Dict, FrozenSet, Optional, Sequence, Tuple, Union

import numpy as np

from tvf_perception.config_files import load_yaml_strict, package_config_dir, package_config_path
from tvf_perception.workspace import (BLOCK_SIZE_M, load_workspace, Pose2D, TILE_PITCH_M,
                                      Workspace, wrap_angle)

BLOCK_MASS_KG = 0.01
BLOCK_FRICTION = 1.0
TILE_SIZE_M = (TILE_PITCH_M, TILE_PITCH_M, 0.005)

# Tile centres (x, y) in the stand frame, in metres; tiles are TILE_SIZE_M boxes lying on the
# table, 5 cm apart, so neighbouring blocks on them have a 1 cm gap.
STAND_TILES: Dict[str, Tuple[Tuple[float, float], ...]] = {
    '1': ((0.0, 0.0),),
    '2': ((0.0, 0.0), (0.0, 0.05)),
    '3': ((0.0, 0.0), (0.0, 0.05), (0.0, 0.10)),
    'square': ((0.0, 0.0), (0.0, 0.05), (0.05, 0.0), (0.05, 0.05)),
    't': ((0.0, 0.0), (0.0, 0.05), (0.05, 0.025)),
}

SPLITS = ('train', 'unseen')

# Where a scene scatters the blocks (tvf_sim_bridge.scene): footprints at least this far
# inside the workspace bounds, and at least this far from one another.
SCENE_MARGIN_M = 0.05
SCENE_CLEARANCE_M = 0.01
# At most this share of the scatter area is covered by blocks grown by the clearance. On the
# 0.4 m x 0.4 m scatter area of the shipped workspace that is 19 blocks; rejection sampling
# placed 24 blocks (and a stand) in 20 of 20 scenes and 28 in only 3 of 20.
MAX_SCATTER_FILL = 0.3

_REQUIRED_FIELDS = ('name', 'split', 'stand', 'targets')
_OPTIONAL_FIELDS = ('alternative_orders',)
_NAME_PATTERN = re.compile(r'^[a-z0-9][a-z0-9_-]*$')
# Slack for comparing spec coordinates, which are written to the millimetre.
_EPS_M = 1e-6


@dataclass(frozen=True)
class BlockTarget:
    """Where one block goes: (x, y) in the stand frame in metres and its layer (0 = on the
    stand)."""

    x: float
    y: float
    layer: int

    @property
    def z_m(self) -> float:
        """Height of the block centre above the table."""
        return TILE_SIZE_M[2] + 0.5 * BLOCK_SIZE_M + BLOCK_SIZE_M * self.layer


def _squares_overlap(a: Tuple[float, float], b: Tuple[float, float], size_a: float,
                     size_b: float) -> bool:
    """Whether two axis-aligned squares (same frame) overlap with positive area."""
    reach = 0.5 * (size_a + size_b) - _EPS_M
    return abs(a[0] - b[0]) < reach and abs(a[1] - b[1]) < reach


def _square_corners(centres: Sequence[Tuple[float, float]], size: float) -> np.ndarray:
    half = 0.5 * size
    offsets = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return (np.asarray(centres, dtype=np.float64)[:, None, :] + offsets[None]).reshape(-1, 2)


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (monotone chain) of 2-D points, without repeats."""
    ordered = sorted(set(map(tuple, np.round(points, 9))))
    if len(ordered) < 3:
        return np.array(ordered)

    def half_hull(sequence):
        chain = []
        for point in sequence:
            while len(chain) >= 2:
                (ax, ay), (bx, by) = chain[-2], chain[-1]
                if (bx - ax) * (point[1] - ay) - (by - ay) * (point[0] - ax) > 0:
                    break
                chain.pop()
            chain.append(point)
        return chain

    lower = half_hull(ordered)
    upper = half_hull(reversed(ordered))
    return np.array(lower[:-1] + upper[:-1])


def _inside_hull(point: Tuple[float, float], hull: np.ndarray) -> bool:
    """Whether `point` lies in (or on the border of) a counter-clockwise convex polygon."""
    edges = np.roll(hull, -1, axis=0) - hull
    to_point = np.asarray(point) - hull
    cross = edges[:, 0] * to_point[:, 1] - edges[:, 1] * to_point[:, 0]
    return bool(np.all(cross >= -_EPS_M * BLOCK_SIZE_M))


@dataclass(frozen=True)
class TaskSpec:
    """One block-building task: the stand, the block targets and their valid build orders.

    Constructing a TaskSpec checks it (ValueError naming `source` and the problem), so every
    instance describes a structure that can be built in every order it lists.
    """

    name: str
    split: str
    stand: str
    targets: Tuple[BlockTarget, ...]
    alternative_orders: Tuple[Tuple[int, ...], ...]
    source: str
    _supports: Tuple[FrozenSet[int], ...] = field(
        init=False, repr=False, compare=False, default=())

    def __post_init__(self):
        where = self.source or '<task spec>'
        if not isinstance(self.name, str) or not _NAME_PATTERN.match(self.name):
            raise ValueError(f'{where}: task name must match {_NAME_PATTERN.pattern}, '
                             f'got {self.name!r}')
        if self.split not in SPLITS:
            raise ValueError(f'{where}: unknown split {self.split!r}, expected one of '
                             f'{list(SPLITS)}')
        if not isinstance(self.stand, str) or self.stand not in STAND_TILES:
            raise ValueError(f'{where}: unknown stand type {self.stand!r}, expected one of '
                             f'{sorted(STAND_TILES)} (quote digits in YAML)')
        if not self.targets:
            raise ValueError(f'{where}: a task needs at least one target')
        for index, target in enumerate(self.targets):
            if not isinstance(target, BlockTarget):
                raise ValueError(f'{where}: target {index} is not a BlockTarget: {target!r}')
        self._check_overlaps(where)
        object.__setattr__(self, '_supports', self._find_supports(where))
        self._check_order(tuple(range(self.num_blocks)), 'the targets list (primary order)',
                          where)
        seen = {tuple(range(self.num_blocks))}
        for number, order in enumerate(self.alternative_orders):
            label = f'alternative order {number} {list(order)}'
            if (not isinstance(order, tuple) or not all(type(i) is int for i in order)
                    or sorted(order) != list(range(self.num_blocks))):
                raise ValueError(f'{where}: {label} is not a permutation of the target '
                                 f'indices 0..{self.num_blocks - 1}')
            if order in seen:
                raise ValueError(f'{where}: {label} repeats the primary or another order')
            seen.add(order)
            self._check_order(order, label, where)

    # --- checks -----------------------------------------------------------------------
    def _check_overlaps(self, where: str):
        for i, first in enumerate(self.targets):
            for j in range(i + 1, self.num_blocks):
                second = self.targets[j]
                if first.layer == second.layer and _squares_overlap(
                        (first.x, first.y), (second.x, second.y), BLOCK_SIZE_M, BLOCK_SIZE_M):
                    raise ValueError(
                        f'{where}: targets {i} {_describe(first)} and {j} {_describe(second)} '
                        f'overlap (4 cm footprints on the same layer)')

    def _find_supports(self, where: str) -> Tuple[FrozenSet[int], ...]:
        supports = []
        for index, target in enumerate(self.targets):
            centre = (target.x, target.y)
            if target.layer == 0:
                below = [tile for tile in self.stand_tiles()
                         if _squares_overlap(centre, tile, BLOCK_SIZE_M, TILE_SIZE_M[0])]
                found = frozenset()
                corners = _square_corners(below, TILE_SIZE_M[0]) if below else None
                what = f'the tiles of stand {self.stand!r}'
            else:
                found = frozenset(
                    other for other, candidate in enumerate(self.targets)
                    if candidate.layer == target.layer - 1 and _squares_overlap(
                        centre, (candidate.x, candidate.y), BLOCK_SIZE_M, BLOCK_SIZE_M))
                corners = _square_corners(
                    [(self.targets[i].x, self.targets[i].y) for i in sorted(found)],
                    BLOCK_SIZE_M) if found else None
                what = f'the layer-{target.layer - 1} blocks'
            if corners is None or not _inside_hull(centre, _convex_hull(corners)):
                raise ValueError(f'{where}: target {index} {_describe(target)} has no support: '
                                 f'its centre is not above {what}')
            supports.append(found)
        return tuple(supports)

    def _check_order(self, order: Tuple[int, ...], label: str, where: str):
        placed = set()
        for index in order:
            missing = self._supports[index] - placed
            if missing:
                raise ValueError(f'{where}: {label} places target {index} before its '
                                 f'supports {sorted(missing)}')
            placed.add(index)

    # --- queries ----------------------------------------------------------------------
    @property
    def num_blocks(self) -> int:
        return len(self.targets)

    @property
    def build_orders(self) -> Tuple[Tuple[int, ...], ...]:
        """The primary order (0, 1, ..., N-1) followed by the alternative orders."""
        return (tuple(range(self.num_blocks)),) + self.alternative_orders

    def supports_of(self, index: int) -> FrozenSet[int]:
        """Indices of the targets directly below target `index` (empty for layer 0, which
        rests on the stand)."""
        if type(index) is not int or not 0 <= index < self.num_blocks:
            raise ValueError(f'task {self.name!r}: target index must be in '
                             f'0..{self.num_blocks - 1}, got {index!r}')
        return self._supports[index]

    def stand_tiles(self) -> Tuple[Tuple[float, float], ...]:
        """Tile centres (x, y) of this task's stand, in the stand frame."""
        return STAND_TILES[self.stand]


def _describe(target: BlockTarget) -> str:
    return f'({target.x:g}, {target.y:g}, layer {target.layer})'


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _parse_target(entry, index: int, where: str) -> BlockTarget:
    if (not isinstance(entry, (list, tuple)) or len(entry) != 3
            or not all(_is_number(v) for v in entry)):
        raise ValueError(f'{where}: target {index} must be [x_m, y_m, layer], got {entry!r}')
    x, y, layer = entry
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f'{where}: target {index} has a non-finite position {entry!r}')
    if not isinstance(layer, int) or layer < 0:
        raise ValueError(f'{where}: target {index} layer must be an integer >= 0, '
                         f'got {layer!r}')
    return BlockTarget(float(x), float(y), layer)


def _parse_order(entry, number: int, where: str) -> Tuple[int, ...]:
    if (not isinstance(entry, list)
            or not all(isinstance(i, int) and not isinstance(i, bool) for i in entry)):
        raise ValueError(f'{where}: alternative order {number} must be a list of target '
                         f'indices, got {entry!r}')
    return tuple(entry)


def max_scatter_blocks(workspace: Workspace, margin_m: float = SCENE_MARGIN_M,
                       clearance_m: float = SCENE_CLEARANCE_M) -> int:
    """How many blocks a scene may scatter over `workspace` (MAX_SCATTER_FILL of the area
    `margin_m` inside the bounds, per block its footprint grown by `clearance_m`)."""
    area = (max(0.0, workspace.x_max - workspace.x_min - 2 * margin_m)
            * max(0.0, workspace.y_max - workspace.y_min - 2 * margin_m))
    return int(MAX_SCATTER_FILL * area / (BLOCK_SIZE_M + clearance_m) ** 2)


def check_fits_workspace(targets: Sequence[BlockTarget], workspace: Workspace,
                         where: str) -> None:
    """ValueError unless the built structure stays below the workspace's height and its
    blocks fit the scatter area (max_scatter_blocks)."""
    limit = max_scatter_blocks(workspace)
    if len(targets) > limit:
        raise ValueError(f'{where}: {len(targets)} blocks do not fit the scatter area of the '
                         f'workspace: at most {limit}')
    top_layer = max(target.layer for target in targets)
    top_m = TILE_SIZE_M[2] + (top_layer + 1) * BLOCK_SIZE_M
    height_m = workspace.z_max - workspace.z_min
    if top_m > height_m + _EPS_M:
        raise ValueError(f'{where}: the structure reaches {top_m:.3f} m (layer {top_layer}), '
                         f'above the workspace height {height_m:.3f} m (at most '
                         f'{int((height_m - TILE_SIZE_M[2] + _EPS_M) / BLOCK_SIZE_M)} layers)')


def load_task_spec(path: Union[str, Path], workspace: Optional[Workspace] = None) -> TaskSpec:
    """Read and check one task spec file (also against `workspace`, default the shipped
    one: check_fits_workspace); ValueError names the file and the problem. Duplicate keys
    are refused. Until the file has the shape of a task spec (a mapping with every
    required field), messages quote nothing of it: the path may be any file."""
    path = Path(path)
    where = str(path)
    try:
        data = load_yaml_strict(path.read_text())
    except (OSError, UnicodeDecodeError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else \
            type(error).__name__
        raise ValueError(f'{where}: cannot read task spec: {reason}') from error
    except ValueError as error:
        raise ValueError(f'{where}: cannot read task spec: {error}') from error
    if not isinstance(data, dict):
        raise ValueError(f'{where}: a task spec must be a mapping of fields, got '
                         f'{type(data).__name__}')
    unknown = sorted(str(key) for key in data if key not in _REQUIRED_FIELDS + _OPTIONAL_FIELDS)
    missing = [key for key in _REQUIRED_FIELDS if key not in data]
    if missing:
        raise ValueError(f'{where}: missing fields {missing}'
                         + (f' and {len(unknown)} unknown fields' if unknown else ''))
    if unknown:
        raise ValueError(f'{where}: unknown fields {[name[:40] for name in unknown[:5]]}; '
                         f'allowed: {list(_REQUIRED_FIELDS + _OPTIONAL_FIELDS)}')
    if data['name'] != path.stem:
        raise ValueError(f'{where}: name {data["name"]!r} does not match the file name '
                         f'{path.stem!r}')
    targets = data['targets']
    if not isinstance(targets, list) or not targets:
        raise ValueError(f'{where}: targets must be a non-empty list of [x_m, y_m, layer]')
    orders = data.get('alternative_orders')
    if orders is None:
        orders = []
    if not isinstance(orders, list):
        raise ValueError(f'{where}: alternative_orders must be a list of index lists, '
                         f'got {orders!r}')
    parsed = tuple(_parse_target(entry, i, where) for i, entry in enumerate(targets))
    check_fits_workspace(parsed, workspace if workspace is not None else load_workspace(), where)
    return TaskSpec(
        name=data['name'],
        split=data['split'],
        stand=data['stand'],
        targets=parsed,
        alternative_orders=tuple(_parse_order(entry, i, where) for i, entry in enumerate(orders)),
        source=where)


def _tasks_dir() -> Path:
    return package_config_dir('tvf_sim_bridge', 'tasks')


def task_names(split: Optional[str] = None) -> list:
    """Sorted names of the packaged tasks, all of them or those of one split."""
    if split is not None and split not in SPLITS:
        raise ValueError(f'unknown split {split!r}, expected one of {list(SPLITS)} or None')
    paths = sorted(_tasks_dir().glob('*.yaml'))
    if split is None:
        return [path.stem for path in paths]
    return [path.stem for path in paths if load_task_spec(path).split == split]


def load_task(name_or_path: str) -> TaskSpec:
    """A packaged task by name (config/tasks/<name>.yaml) or a spec file by path."""
    text = str(name_or_path)
    if text.endswith(('.yaml', '.yml')) or '/' in text or Path(text).is_file():
        return load_task_spec(text)
    return load_packaged_task(text)


def load_packaged_task(name: str) -> TaskSpec:
    """A packaged task by name only (config/tasks/<name>.yaml); anything else, a path
    included, is refused without opening a file."""
    text = str(name)
    known = task_names()
    if text not in known:
        raise ValueError(f'unknown task {text[:60]!r}; known tasks: {known}')
    try:
        path = package_config_path('tvf_sim_bridge', f'tasks/{text}.yaml')
    except OSError as error:  # also the ament index's error when AMENT_PREFIX_PATH is unset
        raise ValueError(f'task {text!r}: spec file not found: {error}') from error
    return load_task_spec(path)


def _stand_to_world(xy: np.ndarray, stand_pose: Pose2D) -> np.ndarray:
    cos, sin = math.cos(stand_pose.yaw), math.sin(stand_pose.yaw)
    rotation = np.array([[cos, -sin], [sin, cos]])
    return xy @ rotation.T + np.array([stand_pose.x, stand_pose.y])


def targets_in_world(spec: TaskSpec, stand_pose: Pose2D) -> np.ndarray:
    """(N, 4) block-centre poses x, y, z, yaw in the base frame, in the primary order."""
    xy = np.array([[target.x, target.y] for target in spec.targets], dtype=np.float64)
    poses = np.empty((spec.num_blocks, 4), dtype=np.float64)
    poses[:, :2] = _stand_to_world(xy, stand_pose)
    poses[:, 2] = [target.z_m for target in spec.targets]
    poses[:, 3] = wrap_angle(stand_pose.yaw)
    return poses


def stand_tiles_in_world(spec: TaskSpec, stand_pose: Pose2D) -> np.ndarray:
    """(M, 4) tile-centre poses x, y, z, yaw in the base frame (z is the tile's mid-height)."""
    xy = np.array(spec.stand_tiles(), dtype=np.float64)
    poses = np.empty((len(xy), 4), dtype=np.float64)
    poses[:, :2] = _stand_to_world(xy, stand_pose)
    poses[:, 2] = 0.5 * TILE_SIZE_M[2]
    poses[:, 3] = wrap_angle(stand_pose.yaw)
    return poses
