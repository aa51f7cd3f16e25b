"""The project's own new structures (bench/structures): valid task specs, none of them a
packaged task, among them one taller than any training task and one that leaves a stand tile
free, which no packaged task does."""

from pathlib import Path

import pytest

from tvf_sim_bridge.tasks import load_packaged_task, load_task_spec, STAND_TILES, task_names

STRUCTURES_DIR = Path(__file__).resolve().parents[2] / 'bench' / 'structures'


def own_structures():
    return [load_task_spec(path) for path in sorted(STRUCTURES_DIR.glob('*.yaml'))]


def occupied_tiles(spec):
    """Indices of the stand tiles under a layer-0 block."""
    tiles = STAND_TILES[spec.stand]
    return {min(range(len(tiles)), key=lambda i: (tiles[i][0] - t.x) ** 2
                + (tiles[i][1] - t.y) ** 2)
            for t in spec.targets if t.layer == 0}


def target_set(spec):
    return spec.stand, frozenset((round(t.x, 3), round(t.y, 3), t.layer)
                                 for t in spec.targets)


def test_there_are_at_least_five_and_each_is_a_valid_unseen_spec():
    specs = own_structures()
    assert len(specs) >= 5
    for spec in specs:
        assert spec.split == 'unseen'
        assert spec.name not in task_names()


def test_none_repeats_a_packaged_task():
    packaged = {target_set(load_packaged_task(name)) for name in task_names()}
    for spec in own_structures():
        assert target_set(spec) not in packaged, spec.name


def test_one_is_taller_than_every_training_task():
    tallest_training = max(max(t.layer for t in load_packaged_task(name).targets)
                           for name in task_names('train'))
    assert max(max(t.layer for t in spec.targets) for spec in own_structures()) > \
        tallest_training


@pytest.mark.parametrize('specs, expected', [('packaged', False), ('own', True)])
def test_only_the_own_set_leaves_a_stand_tile_free(specs, expected):
    chosen = own_structures() if specs == 'own' else \
        [load_packaged_task(name) for name in task_names()]
    assert any(len(occupied_tiles(spec)) < len(STAND_TILES[spec.stand])
               for spec in chosen) is expected


VALIDATION_DIR = STRUCTURES_DIR.parent / 'validation_structures'


def test_validation_structures_are_valid_taller_than_training_and_none_is_an_own_one():
    specs = [load_task_spec(path) for path in sorted(VALIDATION_DIR.glob('*.yaml'))]
    assert specs
    own = {target_set(spec) for spec in own_structures()}
    packaged = {target_set(load_packaged_task(name)) for name in task_names()}
    tallest_training = max(max(t.layer for t in load_packaged_task(name).targets)
                           for name in task_names('train'))
    for spec in specs:
        assert target_set(spec) not in own | packaged, spec.name
        assert max(t.layer for t in spec.targets) > tallest_training, spec.name
