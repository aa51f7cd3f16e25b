"""Multi-modal action proposal (Algorithm 1) on synthetic GCTN maps."""

import math

import numpy as np
import pytest

from tvf_planner.search.proposals import (argmax_action, ProposalConfig, propose_actions,
                                          propose_with_config, REFINE_ROTATION,
                                          rotation_bin_to_radians, rotation_offset)

SHAPE = (32, 40)
ROTATIONS = 8


def gaussian(shape, centre, sigma):
    rows, cols = np.mgrid[:shape[0], :shape[1]]
    return np.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) / (2 * sigma ** 2))


def multimodal_place(modes, shape=SHAPE, rotations=ROTATIONS, sigma=1.5):
    """q_place (H, W, R): a Gaussian per (pixel, rotation bin, weight), normalised."""
    q_place = np.zeros((*shape, rotations))
    for pixel, rotation, weight in modes:
        q_place[..., rotation] += weight * gaussian(shape, pixel, sigma)
    return q_place / q_place.sum()


def pick_map(pixel=(5, 6), shape=SHAPE):
    q_pick = gaussian(shape, pixel, 2.0)
    return q_pick / q_pick.sum()


def test_proposals_find_the_modes_of_a_multimodal_place_map():
    modes = [((6, 30), 2, 1.0), ((25, 8), 5, 0.7), ((20, 33), 0, 0.4)]
    proposals = propose_actions(pick_map((5, 6)), multimodal_place(modes), k=3)
    assert [p.place_px for p in proposals] == [m[0] for m in modes]  # best first
    assert [p.rotation_index for p in proposals] == [m[1] for m in modes]
    assert all(p.pick_px == (5, 6) for p in proposals)
    values = [p.value for p in proposals]
    assert values == sorted(values, reverse=True)


def test_first_proposal_is_the_gctn_argmax_action():
    rng = np.random.default_rng(3)
    q_place = rng.random((*SHAPE, ROTATIONS)) ** 8
    q_pick = rng.random(SHAPE)
    best = argmax_action(q_pick, q_place)
    assert propose_actions(q_pick, q_place, k=4)[0] == best
    assert best.value == pytest.approx(q_place.max())
    assert q_place[best.place_px][best.rotation_index] == q_place.max()


@pytest.mark.parametrize('k', [1, 2, 3, 5, 8])
def test_random_maps_give_k_distinct_proposals_inside_the_grid(k):
    rng = np.random.default_rng(k)
    q_place = rng.random((*SHAPE, ROTATIONS)) ** 4
    proposals = propose_actions(rng.random(SHAPE), q_place, k=k)
    assert len(proposals) == k
    places = [p.place_px for p in proposals]
    assert len(set(places)) == k
    for row, col in places + [proposals[0].pick_px]:
        assert 0 <= row < SHAPE[0] and 0 <= col < SHAPE[1]
    assert all(0 <= p.rotation_index < ROTATIONS for p in proposals)


def test_proposals_are_deterministic():
    rng = np.random.default_rng(11)
    q_pick, q_place = rng.random(SHAPE), rng.random((*SHAPE, ROTATIONS)) ** 6
    first = propose_actions(q_pick, q_place, k=3, rng_seed=4)
    assert propose_actions(q_pick, q_place, k=3, rng_seed=4) == first


def test_fewer_pixels_than_clusters_give_fewer_proposals():
    q_place = np.zeros((*SHAPE, ROTATIONS))
    q_place[10, 12, 3] = 1.0
    q_place[20, 30, 1] = 0.5
    proposals = propose_actions(pick_map(), q_place, k=3)
    assert [(p.place_px, p.rotation_index) for p in proposals] == [((10, 12), 3), ((20, 30), 1)]


def test_pixels_below_alpha_times_the_maximum_are_never_proposed():
    modes = [((6, 30), 2, 1.0), ((25, 8), 5, 0.8), ((16, 20), 1, 0.004)]
    q_place = multimodal_place(modes, sigma=1.0)
    proposals = propose_actions(pick_map(), q_place, k=3, alpha=0.01)
    assert len(proposals) == 3
    threshold = 0.01 * q_place.max()
    assert all(p.value > threshold for p in proposals)
    assert all(math.dist(p.place_px, (16, 20)) > 3 for p in proposals)
    # With a lower threshold the weak mode is a cluster of its own.
    lower = propose_actions(pick_map(), q_place, k=3, alpha=0.001)
    assert (16, 20) in [p.place_px for p in lower]


def test_only_the_top_n_pixels_are_clustered():
    modes = [((6, 30), 2, 1.0), ((25, 8), 5, 0.5)]
    q_place = multimodal_place(modes, sigma=2.0)
    # The 5 best pixels all belong to the stronger mode.
    proposals = propose_actions(pick_map(), q_place, k=2, top_n=5)
    assert all(math.dist(p.place_px, (6, 30)) <= 2 for p in proposals)
    both = propose_actions(pick_map(), q_place, k=2, top_n=100)
    assert [p.place_px for p in both] == [(6, 30), (25, 8)]


def test_config_defaults_are_the_papers_and_drive_the_same_proposals():
    config = ProposalConfig()
    assert (config.k, config.alpha, config.top_n) == (3, 0.01, 100)
    rng = np.random.default_rng(5)
    q_pick, q_place = rng.random(SHAPE), rng.random((*SHAPE, ROTATIONS)) ** 6
    assert propose_with_config(q_pick, q_place, config) == propose_actions(q_pick, q_place, 3)


@pytest.mark.parametrize('kwargs', [dict(k=0), dict(k=2.0), dict(alpha=0.0), dict(alpha=1.0),
                                    dict(top_n=0), dict(k=5, top_n=4), dict(rng_seed=-1)])
def test_bad_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError):
        ProposalConfig(**kwargs)


def test_bad_maps_are_rejected():
    q_pick, q_place = pick_map(), multimodal_place([((6, 30), 2, 1.0)])
    bad_cases = [
        (q_pick[:-1], q_place),  # shape mismatch
        (q_pick, q_place[..., 0]),  # no rotation axis
        (-q_pick, q_place),  # negative
        (q_pick, np.where(q_place > q_place.max() / 2, np.nan, q_place)),
        (q_pick, np.zeros_like(q_place)),
    ]
    for bad_pick, bad_place in bad_cases:
        with pytest.raises(ValueError):
            propose_actions(bad_pick, bad_place, k=2)


def test_rotation_bins_turn_counter_clockwise_by_two_pi_r_over_r():
    assert rotation_bin_to_radians(0, 36) == 0.0
    assert rotation_bin_to_radians(9, 36) == pytest.approx(math.pi / 2)
    assert rotation_bin_to_radians(27, 36) == pytest.approx(-math.pi / 2)
    assert rotation_bin_to_radians(18, 36) == pytest.approx(-math.pi)
    with pytest.raises(ValueError):
        rotation_bin_to_radians(36, 36)


def test_min_separation_drops_the_flank_of_a_mode_that_k_means_cut_in_two():
    # One broad mode: K-means halves it, and the second half's best pixel is its flank.
    q_place = multimodal_place([((16, 20), 3, 1.0)], sigma=3.0)
    split = propose_actions(pick_map(), q_place, k=2, alpha=0.2)
    assert len(split) == 2
    gap = math.dist(split[0].place_px, split[1].place_px)
    assert 0 < gap < 4
    merged = propose_actions(pick_map(), q_place, k=2, alpha=0.2, min_separation_px=4)
    assert merged == split[:1]  # GCTN's argmax alone


def test_min_separation_keeps_distinct_modes():
    modes = [((6, 30), 2, 1.0), ((25, 8), 5, 0.7), ((20, 33), 0, 0.4)]
    plain = propose_actions(pick_map(), multimodal_place(modes), k=3)
    separated = propose_actions(pick_map(), multimodal_place(modes), k=3,
                                min_separation_px=10)
    assert separated == plain
    # Modes nearer each other than the separation: the better of the two stays.
    near = propose_actions(pick_map(), multimodal_place(modes), k=3, min_separation_px=16)
    assert [p.place_px for p in near] == [(6, 30), (25, 8)]


@pytest.mark.parametrize('bad', [-1.0, float('nan'), float('inf'), True, 'wide'])
def test_bad_min_separation_is_rejected(bad):
    with pytest.raises(ValueError, match='min_separation_px'):
        ProposalConfig(k=2, min_separation_px=bad)


def log_parabola_over_bins(rotations, peak):
    """(R,) values whose logs are a parabola over the bins peaking at `peak` (wrapping)."""
    bins = np.arange(rotations)
    distance = (bins - peak + rotations / 2) % rotations - rotations / 2
    return np.exp(-0.5 * distance ** 2)


@pytest.mark.parametrize('peak, chosen', [(5.3, 5), (4.8, 5), (0.2, 0), (35.6, 0), (7.0, 7)])
def test_the_rotation_offset_finds_the_peak_between_the_bins(peak, chosen):
    values = log_parabola_over_bins(36, peak)
    offset = rotation_offset(values, chosen)
    expected = (peak - chosen + 18) % 36 - 18
    assert offset == pytest.approx(expected, abs=1e-9)


def test_the_rotation_offset_is_zero_without_a_peak():
    # A bin that is not a peak of its neighbours, a flat or a rising run give nothing.
    assert rotation_offset(log_parabola_over_bins(36, 7.0), 5) == 0.0
    assert abs(rotation_offset(log_parabola_over_bins(36, 5.5), 5)) <= 0.5
    assert rotation_offset(np.ones(36), 3) == 0.0
    assert rotation_offset(np.arange(1.0, 37.0), 3) == 0.0
    assert rotation_offset(np.array([0.2, 0.5]), 1) == 0.0
    # Zero probabilities do not make it non-finite.
    values = np.zeros(36)
    values[4] = 1.0
    assert rotation_offset(values, 4) == 0.0


def test_proposals_carry_the_rotation_offset_unless_told_not_to():
    q_place = multimodal_place([((10, 12), 3, 1.0), ((24, 30), 6, 0.5)])
    # Raise the bin after each mode, so that both peaks lie past their bin centres.
    q_place[..., 4] += 0.6 * q_place[..., 3]
    q_place[..., 7] += 0.6 * q_place[..., 6]
    plain = propose_actions(pick_map(), q_place, k=2, refine_rotation=False)
    refined = propose_actions(pick_map(), q_place, k=2)
    assert REFINE_ROTATION and ProposalConfig().refine_rotation
    assert all(p.rotation_offset == 0.0 for p in plain)
    assert [(p.place_px, p.rotation_index) for p in refined] == \
        [(p.place_px, p.rotation_index) for p in plain]
    assert all(0.0 < p.rotation_offset <= 0.5 for p in refined)
    best = argmax_action(pick_map(), q_place)
    assert best == refined[0]
    with pytest.raises(ValueError, match='refine_rotation'):
        ProposalConfig(refine_rotation='yes')


def test_the_world_place_yaw_adds_the_rotation_offset():
    from tvf_perception.workspace import load_workspace
    from tvf_planner.search.policies import pixel_action_to_pick_place
    from tvf_planner.search.proposals import ProposedAction
    workspace = load_workspace()
    centred = ProposedAction((10, 10), (40, 40), rotation_index=3, value=0.5)
    refined = ProposedAction((10, 10), (40, 40), rotation_index=3, value=0.5,
                             rotation_offset=-0.4)
    yaw = pixel_action_to_pick_place(centred, 36, workspace).place.yaw
    assert yaw == pytest.approx(math.radians(30.0))
    assert pixel_action_to_pick_place(refined, 36, workspace).place.yaw == \
        pytest.approx(math.radians(26.0))
    # Past a half turn the yaw wraps like the bins do.
    wrapped = ProposedAction((10, 10), (40, 40), rotation_index=18, value=0.5,
                             rotation_offset=-0.5)
    assert pixel_action_to_pick_place(wrapped, 36, workspace).place.yaw == \
        pytest.approx(math.radians(175.0))


def test_float32_maps_propose_as_their_float64_copies():
    """GCTN's float32 maps are read without a float64 copy: the same proposals."""
    generator = np.random.default_rng(7)
    for _ in range(5):
        q_place = generator.random((*SHAPE, ROTATIONS)).astype(np.float32) ** 8
        q_pick = generator.random(SHAPE).astype(np.float32)
        for k in (2, 3):
            assert propose_actions(q_pick, q_place, k=k) == \
                propose_actions(q_pick.astype(np.float64), q_place.astype(np.float64), k=k)
        assert argmax_action(q_pick, q_place) == \
            argmax_action(q_pick.astype(np.float64), q_place.astype(np.float64))
