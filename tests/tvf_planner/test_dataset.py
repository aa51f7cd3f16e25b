"""The episode format: round trip, validation, atomic writes, seeds."""

from dataclasses import replace

import numpy as np
import pytest

from tvf_perception.atomic_io import atomic_writer
from tvf_perception.observation import Observation
from tvf_perception.workspace import load_workspace, PickPlace, Pose2D
from tvf_planner.learning.dataset import (DatasetError, Episode, episode_path, episode_seed,
                                          EpisodeStep, list_episodes, read_episode, write_episode)
from tvf_sim_bridge.scene import scene_rng


def make_episode(workspace, steps=2, seed=4, task='tower', split='train'):
    rng = np.random.default_rng(seed)
    observations = [Observation(rng.integers(0, 255, (*workspace.shape, 3), dtype=np.uint8),
                                rng.uniform(0, 0.1, workspace.shape).astype(np.float32))
                    for _ in range(steps + 1)]
    actions = [PickPlace(Pose2D(0.3 + 0.05 * i, -0.1, 0.0), Pose2D(0.6, 0.1 * i, 0.25 * i))
               for i in range(steps)]
    return Episode.from_observations(
        task=task, split=split, seed=seed, source='oracle', workspace=workspace,
        observations=observations,
        steps=[EpisodeStep.from_action(a, workspace, is_random=(i == 0))
               for i, a in enumerate(actions)],
        info={'success': True})


def test_round_trip_keeps_everything(tmp_path, workspace):
    episode = make_episode(workspace)
    path = write_episode(tmp_path, episode)
    assert path == episode_path(tmp_path, 'tower', 'train', 4)
    loaded = read_episode(path, workspace)
    np.testing.assert_array_equal(loaded.colors, episode.colors)
    np.testing.assert_array_equal(loaded.heights_m, episode.heights_m)
    assert loaded.steps == episode.steps
    assert loaded.steps[0].is_random and not loaded.steps[1].is_random
    assert loaded.info == {'success': True}
    np.testing.assert_array_equal(loaded.goal.color, episode.colors[-1])
    assert loaded.steps[1].place_pixel == workspace.world_to_pixel(0.6, 0.1)


def test_pixels_follow_the_workspace_mapping(workspace):
    step = EpisodeStep.from_action(PickPlace(Pose2D(0.75 - 1e-4, 0.25 - 1e-4),
                                             Pose2D(0.25 + 1e-4, -0.25 + 1e-4)), workspace)
    assert step.pick_pixel == (0, 0)
    assert step.place_pixel == (workspace.rows - 1, workspace.cols - 1)


def test_truncated_file_error_names_the_file(tmp_path, workspace):
    path = write_episode(tmp_path, make_episode(workspace))
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(DatasetError, match=str(path)):
        read_episode(path)


def test_garbage_and_missing_files_are_named(tmp_path):
    garbage = tmp_path / 'episode_000001.npz'
    garbage.write_bytes(b'not an archive')
    with pytest.raises(DatasetError, match='episode_000001.npz'):
        read_episode(garbage)
    with pytest.raises(DatasetError, match='no such episode file'):
        read_episode(tmp_path / 'missing.npz')


def test_other_geometry_is_rejected(tmp_path, workspace):
    path = write_episode(tmp_path, make_episode(workspace))
    with pytest.raises(DatasetError, match='expected'):
        read_episode(path, replace(workspace, x_max=0.8, x_min=0.3))


def test_an_episode_of_either_arm_reads_on_the_others_workspace(tmp_path):
    """Recorded in the simulator (the Panda, fer_link0) and read for training on the FR3's
    workspace (fr3_link0), or the other way round: the same table, so the same episode."""
    panda, fr3 = load_workspace(robot='panda'), load_workspace(robot='fr3')
    episode = read_episode(write_episode(tmp_path, make_episode(panda)), fr3)
    assert episode.workspace.frame_id == 'fer_link0'  # as recorded
    assert read_episode(write_episode(tmp_path / 'fr3', make_episode(fr3)), panda).num_steps == 2
    with pytest.raises(DatasetError, match='expected'):
        read_episode(write_episode(tmp_path / 'coarse', make_episode(panda)),
                     fr3.scaled(2))


def test_mismatched_arrays_are_rejected(workspace):
    episode = make_episode(workspace)
    with pytest.raises(ValueError, match='colors'):
        replace(episode, colors=episode.colors[:-1])


def test_failed_write_leaves_no_file(tmp_path, workspace):
    target = tmp_path / 'out.npz'
    with pytest.raises(RuntimeError):
        with atomic_writer(target) as stream:
            stream.write(b'partial')
            raise RuntimeError('killed mid-write')
    assert list(tmp_path.iterdir()) == []


def test_train_and_test_seeds_never_overlap():
    train = {episode_seed('train', i, base) for base in range(0, 40, 7) for i in range(200)}
    test = {episode_seed('test', i, base) for base in range(0, 40, 3) for i in range(200)}
    assert train and test and not train & test
    with pytest.raises(ValueError):
        episode_seed('validation', 0)


def test_scene_rng_depends_on_task_and_seed():
    a = scene_rng('tower', 3).random()
    assert a == scene_rng('tower', 3).random()
    assert a != scene_rng('row', 3).random()
    assert a != scene_rng('tower', 5).random()


def test_list_episodes_filters_split_and_task(tmp_path, workspace):
    write_episode(tmp_path, make_episode(workspace, task='tower', seed=2))
    write_episode(tmp_path, make_episode(workspace, task='row', seed=0))
    write_episode(tmp_path, make_episode(workspace, task='row', seed=1, split='test'))
    assert [p.parent.name for p in list_episodes(tmp_path, 'train')] == ['row', 'tower']
    assert len(list_episodes(tmp_path, 'train', tasks=['tower'])) == 1
    assert len(list_episodes(tmp_path, 'test')) == 1
