"""The foresight tree search against fake GCTN and foresight models."""

import math

import numpy as np
import pytest
import torch

from tvf_planner.search.proposals import ProposedAction
from tvf_planner.search.tree_search import (action_log_prior, node_value, observation_l1, search,
                                            search_unbatched, SearchConfig)

SIZE = 24
ROTATIONS = 8
BLOCK_HALF = 1  # fake blocks are 3 x 3 pixels
BACKGROUND = -1.0


def gaussian(centre, sigma=1.0):
    rows, cols = torch.meshgrid(torch.arange(SIZE), torch.arange(SIZE), indexing='ij')
    return torch.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) / (2 * sigma ** 2))


class GaussianGctn:
    """Ignores its input: Q_pick peaks at `pick`, Q_place has one Gaussian per (pixel,
    rotation bin, weight) mode. Records the batch size of every call."""

    def __init__(self, pick, modes):
        self.q_pick = gaussian(pick) / gaussian(pick).sum()
        q_place = torch.zeros(SIZE, SIZE, ROTATIONS)
        for pixel, rotation, weight in modes:
            q_place[..., rotation] += weight * gaussian(pixel)
        self.q_place = q_place / q_place.sum()
        self.batches = []

    def predict(self, obs, goal):
        assert obs.shape == goal.shape and obs.shape[1:] == (4, SIZE, SIZE)
        self.batches.append(obs.shape[0])
        batch = obs.shape[0]
        return (self.q_pick.expand(batch, -1, -1),
                self.q_place.expand(batch, -1, -1, -1))


class BlockMover:
    """Foresight that moves the 3 x 3 patch at the pick onto the place pixel."""

    def __init__(self):
        self.batches = []

    def predict(self, obs, pick_px, place_px, dtheta):
        assert pick_px.dtype == torch.long and place_px.dtype == torch.long
        assert dtheta.shape == (obs.shape[0],)
        self.batches.append(obs.shape[0])
        out = obs.clone()
        for b in range(obs.shape[0]):
            (pr, pc), (qr, qc) = pick_px[b].tolist(), place_px[b].tolist()
            patch = obs[b, :, pr - BLOCK_HALF:pr + BLOCK_HALF + 1,
                        pc - BLOCK_HALF:pc + BLOCK_HALF + 1].clone()
            out[b, :, pr - BLOCK_HALF:pr + BLOCK_HALF + 1,
                pc - BLOCK_HALF:pc + BLOCK_HALF + 1] = BACKGROUND
            out[b, :, qr - BLOCK_HALF:qr + BLOCK_HALF + 1,
                qc - BLOCK_HALF:qc + BLOCK_HALF + 1] = patch
        return out


def scene_with_blocks(*pixels):
    obs = torch.full((4, SIZE, SIZE), BACKGROUND)
    for row, col in pixels:
        obs[:, row - BLOCK_HALF:row + BLOCK_HALF + 1, col - BLOCK_HALF:col + BLOCK_HALF + 1] = 2.0
    return obs


class RandomGctn:
    """A fixed random per-pixel linear map of obs and goal, softmaxed: multi-modal maps that
    change with the node's observation. Per-item arithmetic only, so batching cannot change
    any value."""

    def __init__(self, seed):
        generator = torch.Generator().manual_seed(seed)
        self.pick_weights = torch.randn(8, generator=generator)
        self.place_weights = torch.randn(4, ROTATIONS, generator=generator)
        self.batches = []

    def predict(self, obs, goal):
        self.batches.append(obs.shape[0])
        batch = obs.shape[0]
        pick_logits = sum(self.pick_weights[c] * obs[:, c] for c in range(4)) + sum(
            self.pick_weights[4 + c] * goal[:, c] for c in range(4))
        place_logits = sum(obs[:, c, :, :, None] * self.place_weights[c] for c in range(4))
        return (torch.softmax(pick_logits.reshape(batch, -1), -1).view(batch, SIZE, SIZE),
                torch.softmax(place_logits.reshape(batch, -1), -1).view(place_logits.shape))


class RandomForesight:
    """Copies a 3 x 3 patch from pick to place, turned by dtheta in quarter turns, and
    shifts the height channel by sin(dtheta): deterministic per item."""

    def __init__(self):
        self.batches = []

    def predict(self, obs, pick_px, place_px, dtheta):
        self.batches.append(obs.shape[0])
        out = obs.clone()
        padded = torch.nn.functional.pad(obs, (1, 1, 1, 1), value=BACKGROUND)
        for b in range(obs.shape[0]):
            (pr, pc), (qr, qc) = pick_px[b].tolist(), place_px[b].tolist()
            patch = padded[b, :, pr:pr + 3, pc:pc + 3]
            turned = torch.rot90(patch, int(round(float(dtheta[b]) / (math.pi / 2))), (1, 2))
            rows = slice(max(qr - 1, 0), min(qr + 2, SIZE))
            cols = slice(max(qc - 1, 0), min(qc + 2, SIZE))
            out[b, :, rows, cols] = turned[:, rows.start - qr + 1:rows.stop - qr + 1,
                                           cols.start - qc + 1:cols.stop - qc + 1]
            out[b, 3] += 0.1 * math.sin(float(dtheta[b]))
        return out


@pytest.mark.parametrize('k, depth, gctn_calls, vf_calls', [
    (3, 3, 13, 39), (2, 1, 1, 2), (2, 3, 7, 14), (1, 4, 4, 4), (4, 2, 5, 20)])
def test_tree_has_the_node_counts_k_and_depth_imply(k, depth, gctn_calls, vf_calls):
    modes = [((4, 4), 0, 1.0), ((4, 19), 1, 0.9), ((19, 4), 2, 0.8), ((19, 19), 3, 0.7)]
    gctn, foresight = GaussianGctn((12, 12), modes), BlockMover()
    config = SearchConfig(k=k, depth=depth)
    result = search(gctn, foresight, scene_with_blocks((12, 12)), scene_with_blocks((4, 4)),
                    config)
    assert config.full_tree_counts() == (gctn_calls, vf_calls)
    assert (result.gctn_evaluations, result.vf_evaluations) == (gctn_calls, vf_calls)
    assert result.nodes_expanded == gctn_calls
    # Batched: one GCTN call per depth for its K^(d-1) nodes, one VF call for their children.
    assert gctn.batches == [k ** d for d in range(depth)]
    assert foresight.batches == [k ** d for d in range(1, depth + 1)]
    assert len(result.root_proposals) == len(result.root_values) == k
    assert len(result.plan) == result.best_depth


def test_max_batch_splits_the_calls_but_not_the_counts():
    modes = [((4, 4), 0, 1.0), ((4, 19), 1, 0.9), ((19, 4), 2, 0.8)]
    gctn, foresight = GaussianGctn((12, 12), modes), BlockMover()
    result = search(gctn, foresight, scene_with_blocks((12, 12)), scene_with_blocks((4, 4)),
                    SearchConfig(k=3, depth=3, max_batch=4))
    assert (result.gctn_evaluations, result.vf_evaluations) == (13, 39)
    assert max(gctn.batches + foresight.batches) <= 4
    assert sum(foresight.batches) == 39 and sum(gctn.batches) == 13


@pytest.mark.parametrize('k, depth', [(2, 1), (3, 3)])
def test_search_prefers_the_foresight_closest_to_the_goal_over_the_gctn_favourite(k, depth):
    block, gctn_favourite, right_place = (12, 12), (5, 18), (18, 5)
    gctn = GaussianGctn(block, [(gctn_favourite, 0, 1.0), (right_place, 2, 0.6)])
    goal = scene_with_blocks(right_place)
    result = search(gctn, BlockMover(), scene_with_blocks(block), goal,
                    SearchConfig(k=k, depth=depth))
    # GCTN alone ranks the wrong place first ...
    assert result.root_proposals[0].place_px == gctn_favourite
    # ... the search takes the place whose imagined result is the goal.
    assert result.pick_px == block and result.place_px == right_place
    assert result.rotation_index == 2
    assert result.best_depth == 1 and result.value == pytest.approx(1.0)
    assert torch.equal(result.imagined_next, goal)
    ranks = [p.place_px for p in result.root_proposals]
    assert result.root_values[ranks.index(right_place)] > result.root_values[0]


def near_tie_case():
    """GCTN rates the place at `favourite` 4x the one at `slightly_better`; the goal block
    sits between the two, one pixel nearer `slightly_better`, so foresight sees that one as
    a little closer to the goal."""
    block, favourite, slightly_better = (12, 12), (4, 8), (4, 11)
    gctn = GaussianGctn(block, [(favourite, 0, 1.0), (slightly_better, 1, 0.25)])
    goal = scene_with_blocks((4, 10))
    return gctn, scene_with_blocks(block), goal, favourite, slightly_better


def test_gctn_prior_keeps_the_favourite_when_foresight_sees_only_a_small_gain():
    gctn, obs, goal, favourite, slightly_better = near_tie_case()
    plain = search(gctn, BlockMover(), obs, goal, SearchConfig(k=2, depth=1))
    assert plain.place_px == slightly_better  # the paper's value: the L1 alone
    gain = plain.root_values[1] - plain.root_values[0]
    assert 0 < gain
    log_ratio = math.log(plain.root_proposals[1].value / plain.root_proposals[0].value)
    assert log_ratio < -1.0
    # A prior weight above gain / |log ratio| outweighs the small foresight gain ...
    kept = search(gctn, BlockMover(), obs, goal,
                  SearchConfig(k=2, depth=1, prior_weight=2 * gain / -log_ratio))
    assert kept.place_px == favourite
    assert kept.root_values[0] == pytest.approx(plain.root_values[0])  # argmax: no penalty
    assert kept.root_values[1] == pytest.approx(plain.root_values[1]
                                                + 2 * gain / -log_ratio * log_ratio)
    # ... and one below it does not.
    switched = search(gctn, BlockMover(), obs, goal,
                      SearchConfig(k=2, depth=1, prior_weight=0.5 * gain / -log_ratio))
    assert switched.place_px == slightly_better


def test_gctn_prior_does_not_stop_a_clear_foresight_win():
    block, gctn_favourite, right_place = (12, 12), (5, 18), (18, 5)
    gctn = GaussianGctn(block, [(gctn_favourite, 0, 1.0), (right_place, 2, 0.6)])
    result = search(gctn, BlockMover(), scene_with_blocks(block), scene_with_blocks(right_place),
                    SearchConfig(k=2, depth=1, prior_weight=0.001))
    assert result.place_px == right_place


def test_action_log_prior_is_the_log_ratio_to_the_best_proposal():
    best = ProposedAction((1, 1), (2, 2), 0, 0.5)
    other = ProposedAction((1, 1), (9, 9), 3, 0.05)
    assert action_log_prior(best, best) == 0.0
    assert action_log_prior(other, best) == pytest.approx(math.log(0.1))
    with pytest.raises(ValueError, match='positive'):
        action_log_prior(ProposedAction((1, 1), (9, 9), 3, 0.0), best)


def test_search_config_rejects_a_bad_prior_weight():
    assert SearchConfig().prior_weight == 0.0  # the paper's value
    for bad in (-0.1, float('nan'), float('inf'), 'some'):
        with pytest.raises(ValueError, match='prior_weight'):
            SearchConfig(prior_weight=bad)


def test_discount_prefers_reaching_the_goal_sooner():
    config = SearchConfig(gamma=0.9, value_constant=1.0)
    l1 = torch.tensor([0.2, 0.2])
    assert node_value(l1, 1, config).tolist() == pytest.approx([0.8, 0.8])
    assert node_value(l1, 3, config).tolist() == pytest.approx([0.8 * 0.81] * 2)


def test_l1_is_the_mean_absolute_difference_over_all_channels_and_pixels():
    goal = torch.zeros(4, 5, 6)
    obs = torch.zeros(2, 4, 5, 6)
    obs[0, 3, 0, 0] = 12.0  # one height pixel
    obs[1] = -0.5
    assert observation_l1(obs, goal).tolist() == pytest.approx([12.0 / 120, 0.5])


def test_weighted_l1_counts_height_as_the_foresight_loss_does():
    goal = torch.zeros(4, 5, 6)
    obs = torch.zeros(2, 4, 5, 6)
    obs[0, 3, 0, 0] = 30.0  # one height pixel: height L1 1.0
    obs[1, 0, 0, 0] = 30.0  # one pixel of one colour channel: colour L1 1/3
    assert observation_l1(obs, goal, height_weight=5.0).tolist() == pytest.approx(
        [5.0 / 8, 1.0 / 8])
    # Equal plain L1s, and only the weighting tells a height error from a colour one.
    obs[1, 0, 0, 0], obs[1, 1, 0, 0], obs[1, 2, 0, 0] = 10.0, 10.0, 10.0
    plain = observation_l1(obs, goal).tolist()
    assert plain[0] == pytest.approx(plain[1])
    weighted = observation_l1(obs, goal, height_weight=5.0).tolist()
    assert weighted[0] > weighted[1]


def test_search_config_uses_the_height_weight_and_rejects_a_bad_one():
    assert SearchConfig().height_weight == 1.0  # the paper's plain mean
    for bad in (-1.0, float('nan'), float('inf'), 'five'):
        with pytest.raises(ValueError, match='height_weight'):
            SearchConfig(height_weight=bad)


RANDOM_CASES = [(0, 2, 1), (1, 3, 2), (2, 3, 3), (3, 2, 3), (4, 4, 2)]


def random_pair(seed):
    generator = torch.Generator().manual_seed(100 + seed)
    return (torch.randn(4, SIZE, SIZE, generator=generator),
            torch.randn(4, SIZE, SIZE, generator=generator))


@pytest.mark.parametrize('prior_weight', [0.0, 0.05])
@pytest.mark.parametrize('seed, k, depth', RANDOM_CASES)
def test_batched_and_one_by_one_search_agree(seed, k, depth, prior_weight):
    obs, goal = random_pair(seed)
    config = SearchConfig(k=k, depth=depth, prior_weight=prior_weight)
    batched = search(RandomGctn(seed), RandomForesight(), obs, goal, config)
    naive_gctn, naive_foresight = RandomGctn(seed), RandomForesight()
    naive = search_unbatched(naive_gctn, naive_foresight, obs, goal, config)
    assert set(naive_gctn.batches) == {1} and set(naive_foresight.batches) == {1}
    assert batched.action == naive.action
    assert batched.plan == naive.plan
    assert batched.value == pytest.approx(naive.value, abs=1e-9)
    assert batched.root_proposals == naive.root_proposals
    assert np.allclose(batched.root_values, naive.root_values, atol=1e-9)
    assert torch.equal(batched.imagined_next, naive.imagined_next)
    assert (batched.gctn_evaluations, batched.vf_evaluations) == (
        naive.gctn_evaluations, naive.vf_evaluations) == config.full_tree_counts()
    chunked = search(RandomGctn(seed), RandomForesight(), obs, goal,
                     SearchConfig(k=k, depth=depth, prior_weight=prior_weight, max_batch=3))
    assert chunked.plan == batched.plan


def test_random_cases_exercise_deep_plans_and_negative_values():
    """The agreement test means something only if its trees are not trivial: best nodes at
    several depths, and values below zero (L1 > C), where the paper's v_max = 0 start would
    choose nothing."""
    depths = set()
    for seed, k, depth in RANDOM_CASES:
        obs, goal = random_pair(seed)
        result = search(RandomGctn(seed), RandomForesight(), obs, goal, SearchConfig(k, depth))
        assert result.value < 0
        assert len({p.place_px for p in result.root_proposals}) == k
        depths.add(result.best_depth)
    assert depths == {1, 2, 3}
    # And the prior-weight variant of the agreement test walks other paths.
    changed = sum(search(RandomGctn(seed), RandomForesight(), *random_pair(seed),
                         SearchConfig(k, depth, prior_weight=0.05)).plan
                  != search(RandomGctn(seed), RandomForesight(), *random_pair(seed),
                            SearchConfig(k, depth)).plan
                  for seed, k, depth in RANDOM_CASES)
    assert changed >= 3


@pytest.mark.parametrize('kwargs', [dict(depth=0), dict(gamma=0.0), dict(gamma=1.5),
                                    dict(value_constant=0.0), dict(max_batch=0), dict(k=0)])
def test_bad_search_configs_are_rejected(kwargs):
    with pytest.raises(ValueError):
        SearchConfig(**kwargs)


def test_bad_inputs_are_rejected():
    gctn = GaussianGctn((12, 12), [((4, 4), 0, 1.0)])
    obs = scene_with_blocks((12, 12))
    with pytest.raises(ValueError):
        search(gctn, BlockMover(), obs[None], obs)
    with pytest.raises(ValueError):
        search(gctn, BlockMover(), obs, obs[:, :-1])
    with pytest.raises(ValueError):
        search(gctn, BlockMover(), obs, torch.full_like(obs, float('nan')))


def test_a_beam_expands_only_the_best_nodes_of_each_depth():
    modes = [((4, 4), 0, 1.0), ((4, 19), 1, 0.9), ((19, 4), 2, 0.8), ((19, 19), 3, 0.7)]
    gctn, foresight = GaussianGctn((12, 12), modes), BlockMover()
    result = search(gctn, foresight, scene_with_blocks((12, 12)), scene_with_blocks((4, 4)),
                    SearchConfig(k=3, depth=3, beam_width=3))
    assert gctn.batches == [1, 3, 3] and foresight.batches == [3, 9, 9]
    assert (result.gctn_evaluations, result.vf_evaluations) == (7, 21)


@pytest.mark.parametrize('seed, k, depth', [(2, 3, 3), (3, 2, 3), (5, 3, 2)])
def test_a_beam_as_wide_as_the_tree_is_the_full_search(seed, k, depth):
    obs, goal = random_pair(seed)
    full = search(RandomGctn(seed), RandomForesight(), obs, goal,
                  SearchConfig(k=k, depth=depth, prior_weight=0.05))
    wide = search(RandomGctn(seed), RandomForesight(), obs, goal,
                  SearchConfig(k=k, depth=depth, prior_weight=0.05,
                               beam_width=k ** (depth - 1)))
    assert wide.plan == full.plan and wide.value == full.value
    assert (wide.gctn_evaluations, wide.vf_evaluations) == SearchConfig(
        k=k, depth=depth).full_tree_counts()


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_a_beam_of_one_keeps_the_best_first_action(seed):
    # Every deeper node descends from the best depth-1 node, so that node's action is chosen.
    obs, goal = random_pair(seed)
    greedy = search(RandomGctn(seed), RandomForesight(), obs, goal, SearchConfig(k=3, depth=1))
    narrow = search(RandomGctn(seed), RandomForesight(), obs, goal,
                    SearchConfig(k=3, depth=3, beam_width=1))
    assert narrow.action == greedy.action
    assert (narrow.gctn_evaluations, narrow.vf_evaluations) == (3, 9)


@pytest.mark.parametrize('width', [0, -1, 1.5, True])
def test_a_beam_width_must_be_a_positive_integer(width):
    with pytest.raises(ValueError, match='beam_width'):
        SearchConfig(beam_width=width)


def test_the_one_by_one_reference_refuses_a_beam():
    obs, goal = random_pair(0)
    with pytest.raises(ValueError, match='full tree'):
        search_unbatched(RandomGctn(0), RandomForesight(), obs, goal,
                         SearchConfig(k=2, depth=2, beam_width=1))


def normalised_heights(height_m):
    """A normalised (4, H, W) map with these heights (metres) and black colour."""
    from tvf_planner.models.normalization import normalize_arrays
    height_m = np.asarray(height_m, dtype=np.float32)
    color = np.zeros(height_m.shape + (3,), dtype=np.uint8)
    return torch.from_numpy(normalize_arrays(color, height_m))


def test_overshoot_measures_the_top_of_the_placed_block_against_the_goal():
    from tvf_planner.search.tree_search import place_overshoot_m
    normalised = normalised_heights
    block = np.zeros((10, 10))
    block[2:6, 2:6] = 0.04  # a block top at 4 cm under the place
    parent = normalised(block)[None]
    two_high = np.zeros((10, 10))
    two_high[2:6, 2:6] = 0.08  # two blocks high in the goal
    over = place_overshoot_m(parent, normalised(two_high), [(4, 4)], pixel_size_m=0.02)
    assert over.item() == pytest.approx(0.0, abs=1e-5)
    # One block high in the goal: the second would stand 4 cm over.
    over = place_overshoot_m(parent, normalised(block), [(4, 4)], pixel_size_m=0.02)
    assert over.item() == pytest.approx(0.04, abs=1e-5)


def test_the_overshoot_penalty_turns_the_search_from_a_place_the_goal_has_nothing_at():
    # GCTN prefers a place where the goal is empty; a heavy prior makes the plain search
    # follow it; the penalty turns it to the place that builds the goal.
    gctn = GaussianGctn(pick=(5, 5), modes=[((15, 15), 0, 1.0), ((15, 5), 0, 0.6)])
    observation, goal = scene_with_blocks((5, 5)), scene_with_blocks((15, 5))
    plain = SearchConfig(k=2, depth=1, prior_weight=1.0)
    assert search(gctn, BlockMover(), observation, goal, plain).place_px == (15, 15)
    careful = SearchConfig(k=2, depth=1, prior_weight=1.0, overshoot_penalty=1.0)
    result = search(gctn, BlockMover(), observation, goal, careful, pixel_size_m=0.02)
    assert result.place_px == (15, 5)
    with pytest.raises(ValueError, match='pixel size'):
        search(gctn, BlockMover(), observation, goal, careful)
    with pytest.raises(ValueError, match='overshoot_penalty'):
        SearchConfig(overshoot_penalty=-1.0)


def test_goal_place_is_the_centre_of_the_square_the_goal_lacks_a_block_at():
    from tvf_planner.search.tree_search import goal_place_pixels
    tower = np.zeros((12, 12))
    tower[3:6, 6:9] = 0.12  # a tower of three blocks of 3 x 3 pixels
    four_high = tower.copy()
    four_high[3:6, 6:9] = 0.16  # the goal: a fourth block on it, taller than any other
    beside = tower.copy()
    beside[8:11, 1:4] = 0.04  # the goal: a block on the table beside it
    observations = torch.stack([normalised_heights(tower)] * 3)
    goals = [normalised_heights(four_high), normalised_heights(beside),
             normalised_heights(tower)]
    found = [goal_place_pixels(observations[i:i + 1], goal, pixel_size_m=0.02)[0]
             for i, goal in enumerate(goals)]
    assert found == [(4, 7), (9, 2), None]  # nothing is missing from the last goal


def test_a_goal_place_lets_the_search_build_where_gctn_proposes_nothing():
    # GCTN proposes only a place the goal has nothing at; the goal place is the only way
    # to build the goal, and the foresight shows it.
    gctn = GaussianGctn(pick=(5, 5), modes=[((15, 15), 0, 1.0)])
    observation, goal = scene_with_blocks((5, 5)), scene_with_blocks((15, 5))
    plain = SearchConfig(k=1, depth=1, prior_weight=0.005)
    assert search(gctn, BlockMover(), observation, goal, plain).place_px == (15, 15)
    with_goal = SearchConfig(k=1, depth=1, prior_weight=0.005, goal_places=True)
    foresight = BlockMover()
    result = search(gctn, foresight, observation, goal, with_goal, pixel_size_m=0.02)
    assert result.place_px == (15, 5) and result.action.pick_px == (5, 5)
    assert foresight.batches == [2] and len(result.root_proposals) == 2
    with pytest.raises(ValueError, match='pixel size'):
        search(gctn, BlockMover(), observation, goal, with_goal)


def test_no_goal_place_where_a_gctn_proposal_builds_the_goal():
    gctn = GaussianGctn(pick=(5, 5), modes=[((15, 15), 0, 1.0), ((15, 5), 0, 0.5)])
    observation, goal = scene_with_blocks((5, 5)), scene_with_blocks((15, 5))
    foresight = BlockMover()
    config = SearchConfig(k=2, depth=1, goal_places=True)
    result = search(gctn, foresight, observation, goal, config, pixel_size_m=0.02)
    assert result.place_px == (15, 5) and foresight.batches == [2]


def test_goal_places_must_be_a_bool_and_the_reference_refuses_them():
    with pytest.raises(ValueError, match='goal_places'):
        SearchConfig(goal_places=1)
    obs, goal = random_pair(0)
    with pytest.raises(ValueError, match='goal_places'):
        search_unbatched(RandomGctn(0), RandomForesight(), obs, goal,
                         SearchConfig(k=2, depth=2, goal_places=True))
