"""Fuzz dataset.read_episode: mutated metadata, arrays and bytes of a valid episode file.
Property: DatasetError (one line, naming the file) or an Episode that meets the format."""

import io
import json

import numpy as np

from tests.fuzz.conftest import hostile_value, mutate_bytes, mutate_tree, read_or_refused
from tests.tvf_planner.conftest import make_episode
from tvf_planner.learning.dataset import DatasetError, read_episode, write_episode


def _valid_episode_contents(path):
    with np.load(path, allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


def _mutated_arrays(contents, rng):
    contents = dict(contents)
    name = ('colors', 'heights_m', 'metadata')[int(rng.integers(3))]
    array = contents[name]
    action = rng.integers(6)
    if name == 'metadata':
        choices = [np.array(b'{}'), np.array([str(array)]), np.zeros(3), np.array(7),
                   np.array(json.dumps(hostile_value(rng)))]
        contents[name] = choices[int(rng.integers(len(choices)))]
    elif action == 0:
        contents[name] = array.astype((np.float64, np.float16, np.int16, np.uint8,
                                       np.int64)[int(rng.integers(5))])
    elif action == 1:
        contents[name] = array[:int(rng.integers(array.shape[0]))]
    elif action == 2:
        contents[name] = np.swapaxes(array, 0, 1).copy()
    elif action == 3:
        del contents[name]
    elif action == 4:
        contents['extra'] = np.zeros(2)
    else:
        changed = array.copy().reshape(-1)
        value = hostile_value(rng)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            with np.errstate(all='ignore'):
                changed[int(rng.integers(changed.size))] = np.clip(value, -1e38, 1e38) \
                    if changed.dtype == np.float32 else int(np.clip(value, 0, 255))
        contents[name] = changed.reshape(array.shape)
    return contents


def _check_episode(episode, path, workspace):
    """The format's promises, checked independently of the reader."""
    assert episode.num_steps >= 1
    frames = (episode.num_steps + 1, *workspace.shape)
    assert episode.colors.dtype == np.uint8 and episode.colors.shape == (*frames, 3)
    assert episode.heights_m.dtype == np.float32 and episode.heights_m.shape == frames
    assert np.isfinite(episode.heights_m).all()
    assert episode.heights_m.min() >= -1e-6
    assert episode.heights_m.max() <= workspace.z_max - workspace.z_min + 1e-6
    assert (path.parent.parent.name, path.parent.name, path.name) == (
        episode.split, episode.task, f'episode_{episode.seed:06d}.npz')
    assert type(episode.seed) is int and type(episode.info) is dict
    for step in episode.steps:
        assert type(step.is_random) is bool
        for pose, pixel in ((step.action.pick, step.pick_pixel),
                            (step.action.place, step.place_pixel)):
            assert all(np.isfinite([pose.x, pose.y, pose.yaw]))
            assert workspace.contains(pose.x, pose.y) and workspace.pixel_in_grid(*pixel)
            expected = workspace.pose_to_pixel(pose)
            assert max(abs(pixel[0] - expected[0]), abs(pixel[1] - expected[1])) <= 1


def test_read_episode_fuzz(tmp_path, workspace, run_cases):
    episode = make_episode(workspace, np.random.default_rng(0), 4, 'train', 'synthetic-tower',
                           with_random=False)
    path = write_episode(tmp_path, episode)
    original = _valid_episode_contents(path)
    metadata = json.loads(str(original['metadata']))
    # Uncompressed, so that byte mutations reach the arrays and the JSON.
    buffer = io.BytesIO()
    np.savez(buffer, **original)
    plain_bytes = buffer.getvalue()
    outcomes = {'refused': 0, 'read': 0}

    def case(rng, index):
        kind = rng.random()
        if kind < 0.55:
            changed = metadata
            for _ in range(int(rng.integers(1, 4))):
                changed = mutate_tree(changed, rng)
            contents = dict(original, metadata=np.array(json.dumps(changed)))
            buffer = io.BytesIO()
            np.savez(buffer, **contents)
            data = buffer.getvalue()
        elif kind < 0.8:
            buffer = io.BytesIO()
            np.savez(buffer, **_mutated_arrays(original, rng))
            data = buffer.getvalue()
        else:
            data = mutate_bytes(plain_bytes, rng)
        path.write_bytes(data)
        loaded = read_or_refused(read_episode, path, DatasetError, outcomes)
        if loaded is None:
            return
        _check_episode(loaded, path, workspace)
        outcomes['read'] += 1

    seconds = run_cases(14, case)
    assert outcomes['refused'] > 250 and outcomes['read'] > 5, outcomes
    print(f'read_episode fuzz: {outcomes} in {seconds:.1f} s')
