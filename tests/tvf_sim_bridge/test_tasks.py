"""Task spec files: loading, validation, supports and stand-frame to world poses."""

import math
from pathlib import Path
import shutil

import numpy as np
import pytest

from tvf_perception.config_files import package_config_path
from tvf_perception.workspace import Pose2D
from tvf_sim_bridge import tasks
from tvf_sim_bridge.tasks import (BlockTarget, load_task, load_task_spec, stand_tiles_in_world,
                                  targets_in_world, task_names, TaskSpec)

EXPECTED = {  # name: (split, stand, blocks), REFERENCE section 3
    'row': ('train', '3', 3), 'square': ('train', '2', 4), 'inverse-t': ('train', '2', 4),
    'tower': ('train', '1', 3), 'pyramid': ('train', '3', 6), 'palace': ('train', '3', 7),
    'plane-square': ('unseen', 'square', 4), 'plane-t': ('unseen', 't', 3),
    'stair-2': ('unseen', '2', 3), 'twin-tower': ('unseen', '2', 6),
    'stair-3': ('unseen', '3', 6), 'building': ('unseen', '2', 5),
    'pallet': ('unseen', 'square', 8), 'rectangle': ('unseen', '3', 6),
}

GOOD_SPEC = '''\
name: {name}
split: unseen
stand: square
targets:
  - [0.0, 0.0, 0]
  - [0.05, 0.0, 0]
  - [0.025, 0.0, 1]
alternative_orders:
  - [1, 0, 2]
'''


def write_spec(folder: Path, name: str, text: str) -> Path:
    path = folder / f'{name}.yaml'
    path.write_text(text)
    return path


def test_all_fourteen_tasks_load_with_their_split_stand_and_block_count():
    assert set(task_names()) == set(EXPECTED)
    assert task_names() == sorted(EXPECTED)
    assert len(task_names('train')) == 6 and len(task_names('unseen')) == 8
    for name, (split, stand, blocks) in EXPECTED.items():
        spec = load_task(name)
        assert (spec.name, spec.split, spec.stand, spec.num_blocks) == (name, split, stand, blocks)
        assert name in task_names(split)
        assert Path(spec.source).name == f'{name}.yaml'
        assert spec.stand_tiles() == tasks.STAND_TILES[stand]


def test_targets_match_the_reference_table():
    def layers(name):
        return [(t.x, t.y, t.layer) for t in load_task(name).targets]

    assert layers('pyramid') == [(0, 0, 0), (0, .05, 0), (0, .10, 0), (0, .025, 1),
                                 (0, .075, 1), (0, .05, 2)]
    assert layers('building')[-1] == (0, .025, 2)
    assert sorted(layers('pallet')) == sorted(
        (x, y, k) for x in (0, .05) for y in (0, .05) for k in (0, 1))
    assert sorted(layers('twin-tower')) == sorted((0, y, k) for y in (0, .05) for k in range(3))
    assert load_task('stair-2').alternative_orders == ((0, 2, 1),)
    assert (0, 2, 1, 3) in load_task('square').alternative_orders
    for name in ('square', 'pyramid', 'palace', 'stair-2'):
        spec = load_task(name)
        assert spec.alternative_orders and spec.build_orders[0] == tuple(range(spec.num_blocks))


def test_stand_tiles_are_five_cm_apart_and_touch():
    assert tasks.STAND_TILES['t'] == ((0.0, 0.0), (0.0, 0.05), (0.05, 0.025))
    assert tasks.STAND_TILES['square'] == ((0.0, 0.0), (0.0, 0.05), (0.05, 0.0), (0.05, 0.05))
    assert [len(tasks.STAND_TILES[k]) for k in ('1', '2', '3')] == [1, 2, 3]
    assert tasks.TILE_SIZE_M == (0.05, 0.05, 0.005)


def test_supports():
    inverse_t = load_task('inverse-t')
    assert inverse_t.supports_of(0) == frozenset() == inverse_t.supports_of(1)
    assert inverse_t.supports_of(2) == frozenset({0, 1})  # the bridge block
    assert inverse_t.supports_of(3) == frozenset({2})
    pyramid = load_task('pyramid')
    assert [pyramid.supports_of(i) for i in range(6)] == [
        frozenset(), frozenset(), frozenset(), {0, 1}, {1, 2}, {3, 4}]
    tower = load_task('tower')
    assert [tower.supports_of(i) for i in range(3)] == [frozenset(), {0}, {1}]
    pallet = load_task('pallet')
    assert [pallet.supports_of(i) for i in range(4, 8)] == [{0}, {1}, {2}, {3}]
    with pytest.raises(ValueError, match='target index'):
        tower.supports_of(3)


def test_block_heights():
    assert BlockTarget(0.0, 0.0, 0).z_m == pytest.approx(0.025)
    assert BlockTarget(0.0, 0.0, 2).z_m == pytest.approx(0.105)


def test_target_world_poses_for_a_rotated_stand():
    spec = load_task('pyramid')
    poses = targets_in_world(spec, Pose2D(0.5, 0.1, math.pi / 2))
    assert poses.shape == (6, 4)
    # Stand-frame +y is world -x after a quarter turn.
    np.testing.assert_allclose(poses[1], [0.45, 0.1, 0.025, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(poses[5], [0.45, 0.1, 0.105, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(poses[3, :2], [0.475, 0.1], atol=1e-12)
    tiles = stand_tiles_in_world(spec, Pose2D(0.5, 0.1, math.pi / 2))
    np.testing.assert_allclose(tiles[:, :2], [[0.5, 0.1], [0.45, 0.1], [0.4, 0.1]], atol=1e-12)
    np.testing.assert_allclose(tiles[:, 2:], [[0.0025, math.pi / 2]] * 3)

    rng = np.random.default_rng(3)
    spec = load_task('plane-t')
    for _ in range(10):
        x, y, yaw = rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2), rng.uniform(-4, 4)
        poses = targets_in_world(spec, Pose2D(x, y, yaw))
        for target, pose in zip(spec.targets, poses):
            expected = (x + math.cos(yaw) * target.x - math.sin(yaw) * target.y,
                        y + math.sin(yaw) * target.x + math.cos(yaw) * target.y)
            np.testing.assert_allclose(pose[:2], expected, atol=1e-12)
            assert -math.pi <= pose[3] < math.pi
            assert math.cos(pose[3] - yaw) == pytest.approx(1.0)


def test_a_new_spec_file_is_a_new_task(tmp_path, monkeypatch):
    path = write_spec(tmp_path, 'arch', GOOD_SPEC.format(name='arch'))
    spec = load_task(str(path))
    assert (spec.name, spec.num_blocks, spec.supports_of(2)) == ('arch', 3, {0, 1})
    assert spec == load_task_spec(path)
    # task_names lists whatever files the tasks folder holds.
    for name in task_names():
        shutil.copy(package_config_path('tvf_sim_bridge', f'tasks/{name}.yaml'), tmp_path)
    monkeypatch.setattr(tasks, '_tasks_dir', lambda: tmp_path)
    assert task_names() == sorted(list(EXPECTED) + ['arch'])
    assert 'arch' in task_names('unseen') and 'arch' not in task_names('train')


def test_unknown_task_name_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown task 'bridge'.*pyramid"):
        load_task('bridge')
    with pytest.raises(ValueError, match='unknown split'):
        task_names('test')


BAD_SPECS = {
    'unknown field': ('name: {n}\nsplit: train\nstand: "1"\ncolour: red\n'
                      'targets: [[0, 0, 0]]\n', 'unknown fields'),
    'missing field': ('name: {n}\nsplit: train\ntargets: [[0, 0, 0]]\n',
                      r"missing fields \['stand"),
    'unknown stand': ('name: {n}\nsplit: train\nstand: "4"\ntargets: [[0, 0, 0]]\n',
                      'unknown stand type'),
    'unquoted stand': ('name: {n}\nsplit: train\nstand: 2\ntargets: [[0, 0, 0]]\n',
                       'unknown stand type 2'),
    'unknown split': ('name: {n}\nsplit: test\nstand: "1"\ntargets: [[0, 0, 0]]\n',
                      "unknown split 'test'"),
    'overlap': ('name: {n}\nsplit: train\nstand: "2"\ntargets: [[0, 0, 0], [0, 0.03, 0]]\n',
                'overlap'),
    'off the stand': ('name: {n}\nsplit: train\nstand: "3"\ntargets: [[0.2, 0, 0]]\n',
                      'no support'),
    'over the tile edge': ('name: {n}\nsplit: train\nstand: "1"\ntargets: [[0, 0.03, 0]]\n',
                           'no support'),
    'floating': ('name: {n}\nsplit: train\nstand: "2"\ntargets: [[0, 0, 0], [0, 0.05, 1]]\n',
                 'target 1 .* no support'),
    'overhanging': ('name: {n}\nsplit: train\nstand: "2"\n'
                    'targets: [[0, 0, 0], [0, 0.05, 0], [0, 0.075, 1]]\n', 'no support'),
    'primary order': ('name: {n}\nsplit: train\nstand: "1"\ntargets: [[0, 0, 1], [0, 0, 0]]\n',
                      'primary order.* before its supports'),
    'not a permutation': ('name: {n}\nsplit: train\nstand: "2"\n'
                          'targets: [[0, 0, 0], [0, 0.05, 0]]\nalternative_orders: [[0, 0]]\n',
                          'not a permutation'),
    'short order': ('name: {n}\nsplit: train\nstand: "2"\n'
                    'targets: [[0, 0, 0], [0, 0.05, 0]]\nalternative_orders: [[1]]\n',
                    'not a permutation'),
    'order breaks supports': ('name: {n}\nsplit: train\nstand: "1"\n'
                              'targets: [[0, 0, 0], [0, 0, 1]]\nalternative_orders: [[1, 0]]\n',
                              'alternative order 0 .* before its supports'),
    'repeated order': ('name: {n}\nsplit: train\nstand: "2"\n'
                       'targets: [[0, 0, 0], [0, 0.05, 0]]\nalternative_orders: [[0, 1]]\n',
                       'repeats'),
    'name mismatch': ('name: other\nsplit: train\nstand: "1"\ntargets: [[0, 0, 0]]\n',
                      'does not match the file name'),
    'short target': ('name: {n}\nsplit: train\nstand: "1"\ntargets: [[0, 0]]\n',
                     r'target 0 must be \[x_m, y_m, layer\]'),
    'fractional layer': ('name: {n}\nsplit: train\nstand: "1"\ntargets: [[0, 0, 0.5]]\n',
                         'layer must be an integer'),
    'negative layer': ('name: {n}\nsplit: train\nstand: "1"\ntargets: [[0, 0, -1]]\n',
                       'layer must be an integer'),
    'no targets': ('name: {n}\nsplit: train\nstand: "1"\ntargets: []\n', 'non-empty list'),
    'not a mapping': ('- name\n- split\n', 'must be a mapping'),
    'bad yaml': ('name: [unclosed\n', 'cannot read task spec'),
}


@pytest.mark.parametrize('case', sorted(BAD_SPECS))
def test_bad_specs_are_rejected_naming_file_and_problem(tmp_path, case):
    text, problem = BAD_SPECS[case]
    name = 'bad-' + case.replace(' ', '-')
    path = write_spec(tmp_path, name, text.format(n=name))
    with pytest.raises(ValueError, match=problem) as error:
        load_task_spec(path)
    assert str(path) in str(error.value)
    with pytest.raises(ValueError, match=problem):
        load_task(str(path))


def test_missing_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match='cannot read'):
        load_task_spec(tmp_path / 'absent.yaml')


def test_constructed_specs_are_checked_too():
    good = dict(name='pair', split='train', stand='2',
                targets=(BlockTarget(0.0, 0.0, 0), BlockTarget(0.0, 0.05, 0)),
                alternative_orders=((1, 0),), source='made-in-test')
    assert TaskSpec(**good).build_orders == ((0, 1), (1, 0))
    with pytest.raises(ValueError, match='made-in-test: .*overlap'):
        TaskSpec(**{**good, 'targets': (BlockTarget(0.0, 0.0, 0), BlockTarget(0.0, 0.0, 0))})
    with pytest.raises(ValueError, match='not a permutation'):
        TaskSpec(**{**good, 'alternative_orders': ((0, 2),)})
