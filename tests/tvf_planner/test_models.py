import math

import numpy as np
import pytest
import torch

from tvf_planner.learning.training_data import ForesightSampler, GCTNSampler, load_episode_arrays
from tvf_planner.models import (ForesightConfig, GCTN, GCTNConfig, LatentDynamics,
                                LatentDynamicsConfig, MODEL_CLASSES, VisualForesight)
from tvf_planner.models.foresight import action_images
from tvf_planner.models.gctn import bin_angle, rotation_bin
from tvf_planner.models.latent_dynamics import action_features
from tvf_planner.models.layers import correlate, rotated_patches
from tvf_planner.models.normalization import (BACKGROUND, normalize_arrays, observation_to_tensor,
                                              tensor_to_observation)

pytestmark = pytest.mark.usefixtures('one_torch_thread')

# Small models for fast tests; the architecture is the same as the defaults'.
SMALL_GCTN = dict(attention_width=12, transport_width=8, feature_channels=4,
                  dilations=(1, 2, 4), crop_size=15)
SMALL_VF = dict(width=12, dilations=(1, 2, 4))
TINY_RF_GCTN = dict(attention_width=6, transport_width=6, feature_channels=3, dilations=(1, 2),
                    crop_size=11)


def _shift(tensor, rows, cols):
    """Whole-pixel shift of (B, C, H, W) images whose content is away from the borders."""
    return torch.roll(tensor, shifts=(rows, cols), dims=(-2, -1))


@pytest.fixture(scope='module')
def arrays(synthetic_episodes, workspace, tmp_path_factory):
    from tvf_planner.learning.dataset import write_episode
    root = tmp_path_factory.mktemp('episodes')
    paths = [write_episode(root, episode) for episode in synthetic_episodes]
    return load_episode_arrays(paths, workspace)


def test_normalisation_round_trip_and_constants(synthetic_episodes):
    observation = synthetic_episodes[0].observation(0)
    tensor = observation_to_tensor(observation)
    assert tensor.shape == (4, 80, 80) and tensor.dtype == torch.float32
    back = tensor_to_observation(tensor)
    np.testing.assert_array_equal(back.color, observation.color)
    np.testing.assert_allclose(back.height_m, observation.height_m, atol=1e-6)
    # The empty table (colour 0, height 0) in the authors' units.
    assert BACKGROUND[0] == pytest.approx(-0.18877631 / 0.07276466)
    assert BACKGROUND[3] == pytest.approx(-0.00509261 / 0.00903967)
    with pytest.raises(ValueError, match='uint8'):
        normalize_arrays(observation.color.astype(np.float32), observation.height_m)


@pytest.mark.parametrize('cls, field, value', [
    (GCTNConfig, 'crop_size', 20), (GCTNConfig, 'num_rotations', 0),
    (GCTNConfig, 'dilations', ()), (ForesightConfig, 'mask_size', 22),
    (ForesightConfig, 'height_loss_weight', -1.0), (LatentDynamicsConfig, 'image_shape', (81, 80)),
    (GCTNConfig, 'pixel_size_m', 0.0)])
def test_configs_reject_bad_values_naming_them(cls, field, value):
    with pytest.raises(ValueError, match=field):
        cls(**{field: value})


def test_config_dict_round_trip_and_unknown_field():
    config = GCTNConfig(**SMALL_GCTN)
    assert GCTNConfig.from_dict(config.to_dict()) == config
    assert isinstance(config.to_dict()['dilations'], list)
    with pytest.raises(ValueError, match='colour'):
        GCTNConfig.from_dict({'colour': 3})
    assert set(MODEL_CLASSES) == {'gctn', 'vf', 'latent'}


def test_rotation_bins_round_trip():
    for delta in (0.0, math.radians(10), math.radians(-10), math.radians(184), 7.0):
        back = bin_angle(rotation_bin(delta, 36), 36)
        assert abs(math.remainder(back - delta, 2 * math.pi)) <= math.radians(5) + 1e-9
    assert rotation_bin(math.radians(-10), 36) == 35


def test_rotated_patches_turn_counter_clockwise_and_correlate_like_a_conv():
    image = torch.arange(2 * 3 * 20 * 20, dtype=torch.float32).view(2, 3, 20, 20)
    centres = torch.tensor([[9, 9], [6, 12]])
    angles = torch.tensor([0.0, math.pi / 2])
    patches = rotated_patches(image, centres, angles, 5)  # (2, 2, 3, 5, 5)
    for b, (row, col) in enumerate(centres.tolist()):
        crop = image[b, :, row - 2:row + 3, col - 2:col + 3]
        torch.testing.assert_close(patches[b, 0], crop)
        # np.rot90 turns counter-clockwise as displayed (row 0 at the top).
        torch.testing.assert_close(patches[b, 1], torch.rot90(crop, 1, dims=(1, 2)),
                                   atol=1e-3, rtol=0)
    kernels = torch.randn(2, 4, 3, 5, 5)
    reference = torch.stack([torch.nn.functional.conv2d(image[b:b + 1], kernels[b],
                                                        padding=2)[0] for b in range(2)])
    torch.testing.assert_close(correlate(image, kernels), reference, rtol=1e-4, atol=0.5)


def test_place_crop_is_turned_and_pasted(workspace):
    obs = torch.tensor(BACKGROUND).view(1, 4, 1, 1).repeat(1, 1, 80, 80)
    pattern = torch.arange(25, dtype=torch.float32).view(5, 5)
    obs[0, 0, 20:25, 30:35] = pattern  # centred on (22, 32)
    images = action_images(obs, torch.tensor([[22, 32]]), torch.tensor([[50, 45]]),
                           torch.tensor([math.pi / 2]), mask_size=7)
    assert images[0, 0].sum() == 49 and images[0, 0, 22, 32] == 1
    torch.testing.assert_close(images[0, 1, 48:53, 43:48], torch.rot90(pattern, 1))
    assert torch.all(images[0, 1, :40] == BACKGROUND[0])


def test_gctn_batched_predict_matches_one_by_one(arrays):
    torch.manual_seed(0)
    model = GCTN(GCTNConfig(**SMALL_GCTN)).eval()
    obs = torch.from_numpy(np.stack([a.frames[i] for a in arrays for i in range(2)]))
    goal = torch.from_numpy(np.stack([a.frames[-1] for a in arrays for _ in range(2)]))
    batched = model.predict(obs, goal)
    assert batched.pick_logits.shape == (4, 80, 80)
    assert batched.place_logits.shape == (4, 80, 80, 36)
    for i in range(4):
        single = model.predict(obs[i:i + 1], goal[i:i + 1])
        torch.testing.assert_close(single.place_logits[0], batched.place_logits[i],
                                   rtol=1e-4, atol=1e-4)
        assert torch.equal(single.pick_pixels[0], batched.pick_pixels[i])
    probabilities = batched.place_probabilities()
    torch.testing.assert_close(probabilities.sum(dim=(1, 2, 3)), torch.ones(4), atol=1e-4,
                               rtol=0)


def test_gctn_select_action_maps_the_argmax_to_world_poses(synthetic_episodes, workspace):
    torch.manual_seed(5)
    model = GCTN(GCTNConfig(**TINY_RF_GCTN)).eval()
    episode = synthetic_episodes[0]
    action = model.select_action(episode.observation(0), episode.goal, workspace)
    prediction = model.predict(observation_to_tensor(episode.observation(0))[None],
                               observation_to_tensor(episode.goal)[None])
    place, rotation = prediction.best_places()
    assert workspace.pose_to_pixel(action.pick) == tuple(prediction.pick_pixels[0].tolist())
    assert workspace.pose_to_pixel(action.place) == tuple(place[0].tolist())
    assert action.pick.yaw == 0.0
    assert action.place.yaw == pytest.approx(bin_angle(int(rotation[0]), 36))
    with pytest.raises(ValueError, match='does not match'):
        model.select_action(episode.observation(0), episode.goal, workspace.scaled(2))


def test_gctn_maps_are_translation_equivariant(arrays):
    torch.manual_seed(1)
    model = GCTN(GCTNConfig(**TINY_RF_GCTN)).eval()
    obs = torch.from_numpy(arrays[0].frames[:1])
    goal = torch.from_numpy(arrays[0].frames[-1:])
    pick = torch.tensor([[40, 40]])
    shifted_obs, shifted_goal = _shift(obs, 3, -2), _shift(goal, 3, -2)
    with torch.no_grad():
        pick_logits = model.pick_logits(obs, goal)
        shifted_pick = model.pick_logits(shifted_obs, shifted_goal)
        place = model.place_logits(obs, goal, pick)
        shifted_place = model.place_logits(shifted_obs, shifted_goal, pick + torch.tensor([3, -2]))
    # Away from the borders (receptive field 15 px, crop 11 px) the maps shift exactly.
    inner = slice(16, 60)
    torch.testing.assert_close(shifted_pick[:, 19:63, 14:58], pick_logits[:, inner, inner],
                               rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(shifted_place[:, 19:63, 14:58], place[:, inner, inner],
                               rtol=1e-3, atol=1e-3)


def test_vf_output_is_translation_equivariant_and_batched(arrays):
    torch.manual_seed(2)
    model = VisualForesight(ForesightConfig(width=8, dilations=(1, 2), mask_size=11))
    torch.nn.init.normal_(model.fcn.head.weight, std=0.1)  # not the zero start
    obs = torch.from_numpy(arrays[0].frames[:2])
    pick, place = torch.tensor([[30, 35], [40, 40]]), torch.tensor([[45, 44], [38, 30]])
    dtheta = torch.tensor([0.7, -1.2])
    out = model.predict(obs, pick, place, dtheta)
    offset = torch.tensor([-3, 4])
    shifted = model.predict(_shift(obs, -3, 4), pick + offset, place + offset, dtheta)
    torch.testing.assert_close(shifted[:, :, 13:57, 20:64], out[:, :, 16:60, 16:60],
                               rtol=1e-4, atol=1e-4)
    for i in range(2):
        torch.testing.assert_close(model.predict(obs[i:i + 1], pick[i:i + 1], place[i:i + 1],
                                                 dtheta[i:i + 1])[0], out[i],
                                   rtol=1e-4, atol=1e-4)
    assert not torch.allclose(out, obs)
    # Nothing changes outside the pick and place squares (11 px).
    outside = torch.ones(2, 1, 80, 80, dtype=torch.bool)
    for i, (p, q) in enumerate(zip(pick.tolist(), place.tolist())):
        outside[i, :, p[0] - 5:p[0] + 6, p[1] - 5:p[1] + 6] = False
        outside[i, :, q[0] - 5:q[0] + 6, q[1] - 5:q[1] + 6] = False
    changed = (out != obs).any(1, keepdim=True)
    assert changed.any() and not (changed & outside).any()


def test_untrained_vf_predicts_no_change(arrays):
    model = VisualForesight(ForesightConfig(**SMALL_VF))
    obs = torch.from_numpy(arrays[0].frames[:1])
    out = model.predict(obs, torch.tensor([[30, 30]]), torch.tensor([[50, 50]]),
                        torch.tensor([0.3]))
    assert torch.equal(out, obs)


def test_gctn_overfits_and_its_argmax_is_equivariant(arrays):
    torch.manual_seed(3)
    model = GCTN(GCTNConfig(**SMALL_GCTN))
    sampler = GCTNSampler(arrays, np.random.default_rng(0), 36, augment_examples=False)
    batch = next(sampler.all_examples(16))  # the four oracle steps
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(model(batch)[0].detach())
    losses = []
    for _ in range(100):
        loss, _ = model(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    # Adam at this rate spikes now and then on the way down (where, depends on the CPU's
    # floating-point kernels), so the last steps together, not one, must have overfitted.
    assert float(np.median(losses[-10:])) < first / 10
    model.eval()
    prediction = model.predict(batch['obs'], batch['goal'])
    assert (prediction.pick_pixels - batch['pick']).abs().max() <= 1
    teacher = model.place_logits(batch['obs'], batch['goal'], batch['pick'])
    flat = teacher.reshape(len(teacher), -1).argmax(-1)
    places = torch.stack([flat // 36 // 80, flat // 36 % 80], -1)
    assert (places - batch['place']).abs().max() <= 1
    assert torch.equal(flat % 36, batch['rotation'])
    shifted = model.predict(_shift(batch['obs'], 3, 3), _shift(batch['goal'], 3, 3))
    assert (shifted.pick_pixels - prediction.pick_pixels - 3).abs().max() <= 1
    place, rotation = prediction.best_places()
    shifted_place, shifted_rotation = shifted.best_places()
    assert (shifted_place - place - 3).abs().max() <= 1
    assert torch.equal(shifted_rotation, rotation)


@pytest.mark.parametrize('cls, config', [
    (VisualForesight, ForesightConfig(**SMALL_VF)),
    (LatentDynamics, LatentDynamicsConfig(latent_channels=16, width=8, encoder_blocks=1,
                                          decoder_blocks=1))])
def test_foresight_models_overfit(arrays, cls, config):
    torch.manual_seed(4)
    model = cls(config)
    sampler = ForesightSampler(arrays, np.random.default_rng(0), augment_examples=False)
    batch = next(sampler.all_examples(16))  # the six transitions
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    first, _ = model(batch)
    for _ in range(150):
        loss, terms = model(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert float(loss.detach()) < float(first.detach()) / 3
    assert set(terms) == {'l1_color', 'l1_height'}


def test_latent_action_features_are_scaled():
    features = action_features(torch.tensor([[0, 79]]), torch.tensor([[79, 0]]),
                               torch.tensor([math.pi / 2]), (80, 80))
    torch.testing.assert_close(features, torch.tensor([[-1.0, 1.0, 1.0, -1.0, 1.0, 0.0]]),
                               atol=1e-6, rtol=0)


def test_models_reject_bad_shapes():
    model = VisualForesight(ForesightConfig(**SMALL_VF))
    with pytest.raises(ValueError, match='obs must be'):
        model.predict(torch.zeros(1, 4, 40, 40), torch.zeros(1, 2), torch.zeros(1, 2),
                      torch.zeros(1))
    with pytest.raises(ValueError, match='dtheta'):
        model.predict(torch.zeros(2, 4, 80, 80), torch.zeros(2, 2), torch.zeros(2, 2),
                      torch.zeros(1))
    with pytest.raises(ValueError, match='GCTNConfig'):
        GCTN(ForesightConfig())
