"""bench/diagnose_goal_blocks.py: how the goal's blocks were read, summarised per task (the
runs themselves are the bench's)."""

import runpy

import pytest


@pytest.fixture(scope='module')
def bench(repo_root):
    return runpy.run_path(str(repo_root / 'bench' / 'diagnose_goal_blocks.py'))


def test_the_summary_counts_each_way_a_target_was_read_and_groups_the_reasons(bench):
    found = [{'how': 'single', 'error_m': 0.001, 'reason': ''},
             {'how': 'grid', 'error_m': 0.003, 'reason': ''},
             {'how': 'grid', 'error_m': 0.002, 'reason': ''},
             {'how': None, 'error_m': None, 'reason': 'the patch spans 71 mm, not a row'},
             {'how': None, 'error_m': None, 'reason': 'the patch spans 68 mm, not a row'}]
    summary = bench['summary'](found)
    assert (summary['targets'], summary['single'], summary['grid'], summary['none']) == \
        (5, 1, 2, 2)
    assert summary['median_mm'] == pytest.approx(2.0)
    assert summary['max_mm'] == pytest.approx(3.0)
    assert summary['reasons'] == {'the patch spans mm, not a row': 2}
    table = bench['markdown']({'rows': {'clean': {'pallet': summary}}})
    assert '| clean | pallet | 5 | 1 | 2 | 2 | 2.0 |' in table
    # nothing read: no distances, the row still printed
    empty = bench['summary']([{'how': None, 'error_m': None, 'reason': 'no edges'}])
    assert 'median_mm' not in empty and empty['none'] == 1
    assert '| clean | t | 1 | 0 | 0 | 1 |  |  |  |' in bench['markdown'](
        {'rows': {'clean': {'t': empty}}})
