"""Synthetic episodes for the learning tests: a flat renderer of red 4 cm blocks and grey
5 mm stand tiles on the empty (background-filtered) table, and tiny demos built with it.

Each demo: a one-tile stand and two blocks at random poses; the oracle steps put block 0 on
the stand and block 1 on top of block 0, with a random action in between when asked.
"""

import math
from typing import List, Sequence, Tuple

import numpy as np
import pytest
import torch

from tvf_perception.observation import Observation
from tvf_perception.workspace import load_workspace, PickPlace, Pose2D, Workspace
from tvf_planner.learning.dataset import Episode, EpisodeStep, write_episode

BLOCK_M = 0.04
TILE_M = 0.05
TILE_HEIGHT_M = 0.005
BLOCK_RGB = (190, 21, 21)
TILE_RGB = (107, 111, 119)


def render(workspace: Workspace, boxes: Sequence[Tuple[float, float, float, float, float,
                                                       Tuple[int, int, int]]]) -> Observation:
    """Top-down map of boxes (x, y, yaw, side_m, top_z_m, rgb): a pixel shows the highest
    box whose footprint holds the pixel centre."""
    rows, cols = np.meshgrid(np.arange(workspace.rows), np.arange(workspace.cols),
                             indexing='ij')
    x, y = workspace.pixel_to_world(rows, cols)
    color = np.zeros((*workspace.shape, 3), np.uint8)
    height = np.zeros(workspace.shape, np.float32)
    for bx, by, yaw, side, top, rgb in boxes:
        cos, sin = math.cos(yaw), math.sin(yaw)
        u = cos * (x - bx) + sin * (y - by)
        v = -sin * (x - bx) + cos * (y - by)
        inside = (np.abs(u) <= side / 2) & (np.abs(v) <= side / 2) & (top > height)
        color[inside] = rgb
        height[inside] = top
    return Observation(color, height)


def block_box(pose: Tuple[float, float, float, float]):
    x, y, z, yaw = pose
    return (x, y, yaw, BLOCK_M, z + BLOCK_M / 2, BLOCK_RGB)


def make_episode(workspace: Workspace, rng: np.random.Generator, seed: int, split: str,
                 task: str = 'synthetic-tower', with_random: bool = True) -> Episode:
    """Two blocks onto a one-tile stand (block 1 on block 0), poses drawn from `rng`."""
    def free_xy(taken: List[Tuple[float, float]]) -> Tuple[float, float]:
        while True:
            x = rng.uniform(workspace.x_min + 0.08, workspace.x_max - 0.08)
            y = rng.uniform(workspace.y_min + 0.08, workspace.y_max - 0.08)
            if all(math.hypot(x - a, y - b) > 0.09 for a, b in taken):
                taken.append((x, y))
                return x, y

    taken: List[Tuple[float, float]] = []
    stand_x, stand_y = free_xy(taken)
    stand = (stand_x, stand_y, 0.0, TILE_M, TILE_HEIGHT_M, TILE_RGB)
    blocks = []
    for _ in range(2):
        x, y = free_xy(taken)
        # Yaws on the 10-degree bins, so the rotation labels are exact.
        blocks.append([x, y, 0.0, math.radians(10 * rng.integers(0, 9))])
    targets = [(stand_x, stand_y, TILE_HEIGHT_M, 0.0),
               (stand_x, stand_y, TILE_HEIGHT_M + BLOCK_M, 0.0)]
    plan = [(0, targets[0], False), (1, targets[1], False)]
    if with_random:
        x, y = free_xy(taken)
        plan.insert(1, (1, (x, y, 0.0, math.radians(10 * rng.integers(0, 9))), True))
    observations, steps = [], []
    for index, target, is_random in plan:
        observations.append(render(workspace, [stand] + [block_box(b) for b in blocks]))
        block = blocks[index]
        turn = target[3] - block[3]
        action = PickPlace(Pose2D(block[0], block[1], 0.0), Pose2D(target[0], target[1], turn))
        steps.append(EpisodeStep.from_action(action, workspace, is_random))
        blocks[index] = list(target)
    observations.append(render(workspace, [stand] + [block_box(b) for b in blocks]))
    return Episode.from_observations(task, split, seed, 'synthetic', workspace, observations,
                                     steps)


@pytest.fixture(scope='module')
def one_torch_thread():
    """One torch thread for these tests (on the shared 2-core machine two processes with
    two spinning OpenMP threads each run up to 10x slower than with one thread each), and
    denormal floats flushed to zero, as tvf-train does (overfitted softmaxes underflow)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    yield
    torch.set_num_threads(previous)
    torch.set_flush_denormal(False)


@pytest.fixture(scope='session')
def workspace() -> Workspace:
    return load_workspace()


@pytest.fixture(scope='session')
def synthetic_episodes(workspace) -> List[Episode]:
    """Two training demos (each: oracle, random, oracle step)."""
    rng = np.random.default_rng(7)
    return [make_episode(workspace, rng, seed, 'train') for seed in (0, 2)]


@pytest.fixture
def data_dir(tmp_path, workspace):
    """<tmp>/data with train/ (two tasks x two demos) and test/ (one demo per task)."""
    root = tmp_path / 'data'
    rng = np.random.default_rng(11)
    for task in ('synthetic-tower', 'synthetic-other'):
        for seed in (0, 2):
            write_episode(root, make_episode(workspace, rng, seed, 'train', task))
        write_episode(root, make_episode(workspace, rng, 1, 'test', task, with_random=False))
    return root
