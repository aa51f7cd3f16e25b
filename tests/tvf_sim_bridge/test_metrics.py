"""Success and progress: tolerances, yaw symmetry and the one-to-one matching."""

import itertools
import math

import numpy as np
import pytest

from tvf_sim_bridge.metrics import (block_on_target, PlacementScore, score_placement,
                                    XY_TOLERANCE_M, YAW_TOLERANCE_RAD, Z_TOLERANCE_M)

TARGET = np.array([0.5, 0.0, 0.025, 0.3])
TARGETS = np.array([[0.5, 0.0, 0.025, 0.3], [0.5, 0.05, 0.025, 0.3], [0.5, 0.025, 0.065, 0.3]])


def shifted(dx=0.0, dy=0.0, dz=0.0, dyaw_deg=0.0):
    return TARGET + np.array([dx, dy, dz, math.radians(dyaw_deg)])


def test_tolerance_constants():
    assert (XY_TOLERANCE_M, Z_TOLERANCE_M) == (0.01, 0.005)
    assert YAW_TOLERANCE_RAD == pytest.approx(math.radians(15))


@pytest.mark.parametrize('offset, on_target', [
    (dict(), True),
    (dict(dx=0.009), True), (dict(dx=-0.011), False), (dict(dy=0.011), False),
    (dict(dx=0.0078, dy=0.0078), False),  # 1.1 cm along the diagonal
    (dict(dz=0.004), True), (dict(dz=0.006), False), (dict(dz=-0.006), False),
    (dict(dyaw_deg=14), True), (dict(dyaw_deg=16), False), (dict(dyaw_deg=-16), False),
    (dict(dyaw_deg=90), True), (dict(dyaw_deg=-90), True), (dict(dyaw_deg=180), True),
    (dict(dyaw_deg=270 + 14), True), (dict(dyaw_deg=45), False),
    (dict(dyaw_deg=74), False), (dict(dyaw_deg=76), True),  # -16 and -14 modulo 90
])
def test_block_on_target_tolerances(offset, on_target):
    assert block_on_target(shifted(**offset), TARGET) is on_target
    blocks = shifted(**offset)[None]
    score = score_placement(blocks, TARGET[None])
    assert score.success is on_target
    assert score.progress == (1.0 if on_target else 0.0)


def test_full_structure_in_any_block_order():
    blocks = TARGETS[[2, 0, 1]] + [0.003, -0.002, 0.001, math.pi / 2]
    score = score_placement(blocks, TARGETS)
    assert score == PlacementScore(True, 1.0, ((0, 2), (1, 0), (2, 1)))
    assert score.matched_blocks() == {0, 1, 2} == score.matched_targets()


def test_two_blocks_near_one_target_count_once():
    blocks = np.array([TARGETS[0] + [0.002, 0, 0, 0], TARGETS[0] - [0.002, 0, 0, 0]])
    score = score_placement(blocks, TARGETS)
    assert not score.success
    assert score.progress == pytest.approx(1 / 3)
    assert len(score.matches) == 1 and score.matches[0][1] == 0


def test_matching_is_maximum_where_greedy_is_not():
    # Two targets 1.6 cm apart; block 0 is near both, block 1 only near target 0. Taking
    # target 0 for block 0 first leaves one match; the maximum matching has two.
    targets = np.array([[0.5, 0.0, 0.025, 0.0], [0.5, 0.016, 0.025, 0.0]])
    blocks = np.array([[0.5, 0.008, 0.025, 0.0], [0.5, -0.005, 0.025, 0.0]])
    score = score_placement(blocks, targets)
    assert score.matches == ((0, 1), (1, 0)) and score.success


def test_matching_against_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(300):
        num_blocks, num_targets = int(rng.integers(0, 5)), int(rng.integers(1, 5))
        # Crowded targets and blocks so that many pairs compete.
        targets = np.column_stack([0.5 + rng.uniform(0, 0.02, (num_targets, 2)),
                                   np.full(num_targets, 0.025), rng.uniform(0, 0.3, num_targets)])
        blocks = np.column_stack([0.5 + rng.uniform(0, 0.02, (num_blocks, 2)),
                                  0.025 + rng.uniform(-0.006, 0.006, num_blocks),
                                  rng.uniform(0, 0.3, num_blocks)])
        ok = [[block_on_target(b, t) for t in targets] for b in blocks]
        best = 0
        for chosen in itertools.permutations(range(num_targets), min(num_blocks, num_targets)):
            for blocks_used in itertools.combinations(range(num_blocks), len(chosen)):
                best = max(best, sum(ok[b][t] for b, t in zip(blocks_used, chosen)))
        score = score_placement(blocks, targets)
        assert len(score.matches) == best
        assert score.progress == pytest.approx(best / num_targets)
        assert len({b for b, _ in score.matches}) == len({t for _, t in score.matches}) == best
        assert all(ok[b][t] for b, t in score.matches)


def test_no_blocks_means_no_progress():
    score = score_placement(np.zeros((0, 4)), TARGETS)
    assert score == PlacementScore(False, 0.0, ())


@pytest.mark.parametrize('blocks, targets, message', [
    (np.zeros((3, 3)), TARGETS, r'block poses must have shape \(N, 4\)'),
    (np.zeros(4), TARGETS, 'block poses must have shape'),
    (TARGETS, np.zeros((2, 5)), 'target poses must have shape'),
    (TARGETS, np.zeros((0, 4)), 'at least one target'),
    (np.full((1, 4), np.nan), TARGETS, 'non-finite'),
])
def test_bad_shapes_are_rejected(blocks, targets, message):
    with pytest.raises(ValueError, match=message):
        score_placement(blocks, targets)


def test_block_on_target_rejects_bad_poses():
    with pytest.raises(ValueError, match='shape'):
        block_on_target(np.zeros(3), TARGET)
