"""The planner's faster paths decide exactly as the plain ones: the goal encoded once
(GCTN.encode_goal / predict_encoded, GctnProbabilities.conditioned_on), the matrix-DFT
correlation (layers.correlate_inference), the ONNX Runtime trunks (models.runtime) and
the foresight model's output on the pick and place squares only (ResidualFCN.windows,
VisualForesight.windowed_inference).

Two kinds of reference: the plain path run live next to the fast one (GCTN.predict with
the goal repeated per node, torch's kernels), and the decisions the shipped models made on
real simulator states before these paths existed (data/shipped_model_decisions.json).
"""

import copy
import dataclasses
import json
import math
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch

from tvf_perception.observation import Observation
from tvf_planner.models.checkpoint import load_model
from tvf_planner.models.gctn import GCTN, GCTNConfig
from tvf_planner.models.layers import (correlate, correlate_inference, crop_windows,
                                       inside_windows, ResidualFCN, TailPlan)
from tvf_planner.models.normalization import observation_to_tensor
from tvf_planner.models.runtime import onnxruntime_available, use_onnxruntime
from tvf_planner.search.policies import GctnProbabilities, load_policy, make_policy

DATA = Path(__file__).parent / 'data'
MODELS = Path(__file__).resolve().parents[2] / 'models'
VALUE_TOLERANCE = 1e-5


def shipped_states():
    arrays = np.load(DATA / 'shipped_model_states.npz', allow_pickle=False)
    return [(Observation(arrays['obs_color'][i], arrays['obs_height_m'][i]),
             Observation(arrays['goal_color'][i], arrays['goal_height_m'][i]))
            for i in range(len(arrays['obs_color']))]


class PlainGctn:
    """The plain path: only predict(obs, goal), so the search repeats the goal per node."""

    def __init__(self, model: GCTN):
        self.adapter = GctnProbabilities(model)
        self.config = model.config

    def predict(self, obs, goal):
        return self.adapter.predict(obs, goal)


def decision(step):
    info = step.info
    plan = [(tuple(a['pick_px']), tuple(a['place_px']), a['rotation_index'])
            for a in info.get('plan', [])]
    return (tuple(info['pick_px']), tuple(info['place_px']), info['rotation_index'],
            info.get('best_depth'), plan)


def assert_same_step(fast, plain):
    assert decision(fast) == decision(plain)
    for key in ('q_value', 'value'):
        if key in plain.info:
            assert fast.info[key] == pytest.approx(plain.info[key], abs=VALUE_TOLERANCE)
    if 'root_values' in plain.info:
        assert len(fast.info['root_values']) == len(plain.info['root_values'])
        assert np.allclose(fast.info['root_values'], plain.info['root_values'], rtol=0,
                           atol=VALUE_TOLERANCE)


def test_matrix_dft_correlation_matches_the_fft_one():
    generator = torch.Generator().manual_seed(3)
    for batch, channels, height, width, size in ((3, 4, 40, 40, 21), (2, 2, 24, 31, 7)):
        features = torch.randn(batch, channels, height, width, generator=generator)
        kernels = torch.randn(batch, 5, channels, size, size, generator=generator)
        expected = correlate(features, kernels)
        torch.testing.assert_close(correlate_inference(features, kernels), expected,
                                   rtol=0, atol=1e-5 * float(expected.abs().max()))
    with pytest.raises(ValueError, match='kernels'):
        correlate_inference(features, kernels[..., :-1])
    with pytest.raises(ValueError, match='float32'):
        correlate_inference(features.double(), kernels.double())


def tiny_gctn():
    with torch.random.fork_rng():
        torch.manual_seed(1)
        model = GCTN(GCTNConfig(image_shape=(24, 24), pixel_size_m=0.00625,
                                attention_width=6, transport_width=6, feature_channels=3,
                                dilations=(1, 2), crop_size=7, num_rotations=8))
        for parameter in model.parameters():  # the zero-initialised convs too
            parameter.data.normal_(0.0, 0.3)
    return model.eval()


def test_the_encoded_goal_gives_predicts_maps():
    model = tiny_gctn()
    generator = torch.Generator().manual_seed(4)
    obs = torch.rand(3, 4, 24, 24, generator=generator)
    goal = torch.rand(4, 24, 24, generator=generator)
    plain = model.predict(obs, goal[None].expand(3, -1, -1, -1))
    fast = model.predict_encoded(obs, model.encode_goal(goal))
    assert torch.equal(fast.pick_pixels, plain.pick_pixels)
    for name in ('pick_logits', 'place_logits'):  # to float precision of the largest logit
        expected = getattr(plain, name)
        torch.testing.assert_close(getattr(fast, name), expected, rtol=0,
                                   atol=1e-5 * float(expected.abs().max()))
    with pytest.raises(ValueError, match='goal'):
        model.encode_goal(goal[None])


def test_the_conditioned_adapter_keeps_one_goal_and_follows_a_new_one():
    adapter = GctnProbabilities(tiny_gctn())
    generator = torch.Generator().manual_seed(5)
    obs = torch.rand(2, 4, 24, 24, generator=generator)
    goals = torch.rand(2, 4, 24, 24, generator=generator)
    first = adapter.conditioned_on(goals[0])
    kept = adapter._encoding
    assert adapter.conditioned_on(goals[0].clone()) is not None and adapter._encoding is kept
    for goal in (goals[1], goals[0]):  # a new goal, then the first again
        q_pick, q_place = adapter.conditioned_on(goal)(obs)
        plain_pick, plain_place = adapter.predict(obs, goal[None].expand(2, -1, -1, -1))
        torch.testing.assert_close(q_pick, plain_pick, rtol=1e-4, atol=1e-7)
        torch.testing.assert_close(q_place, plain_place, rtol=1e-4, atol=1e-8)
    # A predictor made earlier stays bound to its own goal.
    torch.testing.assert_close(first(obs)[0], adapter.predict(obs, goals[0][None].expand(
        2, -1, -1, -1))[0], rtol=1e-4, atol=1e-7)
    adapter.reset()
    assert adapter._encoding is None


needs_onnxruntime = pytest.mark.skipif(not onnxruntime_available(),
                                       reason='onnxruntime is not installed')


@needs_onnxruntime
def test_onnxruntime_trunks_match_torch_and_leave_training_to_torch():
    model = tiny_gctn()
    x = torch.rand(2, 8, 24, 24)
    with torch.no_grad():
        expected = model.attention(x)
    assert use_onnxruntime(model) is model
    assert all(m.runtime is not None for m in model.modules() if isinstance(m, ResidualFCN))
    with torch.no_grad():
        torch.testing.assert_close(model.attention(x), expected, rtol=0, atol=1e-5)
    # With autograd on, the call is torch's: it has a gradient to follow.
    out = model.attention(x.requires_grad_())
    assert out.grad_fn is not None
    out.sum().backward()
    assert x.grad is not None


def test_load_policy_rejects_an_unknown_runtime():
    with pytest.raises(ValueError, match='runtime'):
        load_policy('gctn', gctn_path=MODELS / 'gctn.pt', runtime='tensorrt')


@pytest.fixture(scope='module')
def shipped_policies(one_torch_thread, workspace):
    """Each policy twice from the shipped checkpoints: the fast path as load_policy builds
    it, and the plain path (torch kernels, GCTN.predict per node)."""
    fast = {name: load_policy(name, MODELS / 'gctn.pt', MODELS / 'vf.pt',
                              workspace=workspace)
            for name in ('gctn', 'tvf-small', 'tvf-large')}
    gctn = load_model(MODELS / 'gctn.pt', expected_model='gctn', workspace=workspace)
    foresight = load_model(MODELS / 'vf.pt', expected_model='vf', workspace=workspace)
    plain = {'gctn': make_policy('gctn', gctn=PlainGctn(gctn), workspace=workspace)}
    for name in ('tvf-small', 'tvf-large'):
        plain[name] = make_policy(name, gctn=PlainGctn(gctn), foresight=foresight,
                                  workspace=workspace)
    return fast, plain


def test_fast_and_plain_planning_decide_alike_on_synthetic_episodes(shipped_policies,
                                                                    synthetic_episodes):
    fast, plain = shipped_policies
    for episode in synthetic_episodes:
        goal = episode.observation(episode.num_steps)
        observation = episode.observation(0)
        for name in fast:
            assert_same_step(fast[name].select_action(observation, goal),
                             plain[name].select_action(observation, goal))


def test_planning_repeats_the_recorded_decisions_on_real_states(shipped_policies):
    fast, _ = shipped_policies
    recorded = json.loads((DATA / 'shipped_model_decisions.json').read_text())['decisions']
    # The decisions were recorded with every node expanded, the paper's value and GCTN's
    # proposals only; TVF-Large's beam, overshoot penalty and goal places have their own
    # tests (test_search.py).
    full_tree = copy.copy(fast['tvf-large'])
    full_tree.config = dataclasses.replace(full_tree.config, beam_width=None,
                                           overshoot_penalty=0.0, goal_places=False)
    for name, policy in {**fast, 'tvf-large': full_tree}.items():
        policy.reset()
        for (observation, goal), expected in zip(shipped_states(), recorded[name], strict=True):
            step = policy.select_action(observation, goal)
            info = step.info
            assert (info['pick_px'], info['place_px'], info['rotation_index']) == \
                (expected['pick_px'], expected['place_px'], expected['rotation_index'])
            assert info['q_value'] == pytest.approx(expected['q_value'], rel=1e-4)
            if 'plan' in expected:
                assert info['plan'] == [dict(a, q_value=pytest.approx(a['q_value'], rel=1e-4))
                                        for a in expected['plan']]
                assert info['best_depth'] == expected['best_depth']
                assert info['value'] == pytest.approx(expected['value'], abs=VALUE_TOLERANCE)
                assert np.allclose(info['root_values'], expected['root_values'], rtol=0,
                                   atol=VALUE_TOLERANCE)


def random_fcn(in_channels=3, width=8, out_channels=2, dilations=(1, 2, 4, 2, 1)):
    with torch.random.fork_rng():
        torch.manual_seed(2)
        fcn = ResidualFCN(in_channels, width, out_channels, dilations)
        for parameter in fcn.parameters():  # the zero-initialised convs too
            parameter.data.normal_(0.0, 0.3)
    return fcn.eval()


def test_a_tail_plan_windows_what_pays_and_nothing_when_nothing_does():
    # The shipped foresight model: blocks from the dilation-8 one on, two 21 px squares.
    assert TailPlan.choose((1, 2, 4, 8, 2, 1), 21, (80, 80), 2.0) == \
        TailPlan(3, 1, (89, 81, 65, 33, 25, 21), (1, 2, 4, 8, 2, 1))
    assert TailPlan.choose((1, 2, 4, 8, 2, 1), 75, (80, 80), 2.0) is None
    with pytest.raises(ValueError, match='odd'):
        TailPlan.choose((1, 2), 4, (80, 80), 1.0)


def test_windowed_trunk_matches_the_whole_image_one():
    fcn = random_fcn()
    generator = torch.Generator().manual_seed(6)
    x = torch.rand(3, 3, 40, 36, generator=generator)
    # Windows inside, across the borders and corners, overlapping, several per image.
    centres = torch.tensor([[0, 20, 18], [0, 0, 0], [1, 39, 35], [1, 37, 2], [2, 5, 30],
                            [2, 7, 28], [0, 20, 35]])
    with torch.no_grad():
        full = fcn(x)
        for side in (5, 9, 13):
            inside = inside_windows(centres, side, (40, 36))
            expected = crop_windows(full, centres, side) * inside
            chosen = TailPlan.choose(fcn.dilations, side, (40, 36), len(centres) / len(x))
            assert chosen is not None
            # The chosen start, and every other one (windows larger than the image too).
            for start_block in range(len(fcn.blocks)):
                for start_conv in (1, 2):
                    plan = TailPlan(start_block, start_conv, chosen.sides, chosen.dilations)
                    with mock.patch.object(TailPlan, 'choose', return_value=plan):
                        got = fcn.windows(x, centres, side) * inside
                    torch.testing.assert_close(got, expected, rtol=0,
                                               atol=1e-5 * float(expected.abs().max()))
            torch.testing.assert_close(fcn.windows(x, centres, side) * inside, expected,
                                       rtol=0, atol=1e-5 * float(expected.abs().max()))
    with pytest.raises(ValueError, match='inference'):
        fcn.windows(x, centres, 5)


@needs_onnxruntime
def test_the_windowed_foresight_model_predicts_the_whole_image_models_images(workspace):
    whole = use_onnxruntime(load_model(MODELS / 'vf.pt', expected_model='vf',
                                       workspace=workspace))
    windowed = use_onnxruntime(load_model(MODELS / 'vf.pt', expected_model='vf',
                                          workspace=workspace))
    windowed.windowed_inference = True
    torch_windowed = load_model(MODELS / 'vf.pt', expected_model='vf', workspace=workspace)
    torch_windowed.windowed_inference = True
    observations = torch.stack([observation_to_tensor(obs) for obs, _ in shipped_states()])
    generator = np.random.default_rng(3)
    edges = [0, 1, 9, 10, 40, 69, 70, 78, 79]
    with torch.inference_mode():
        for batch in (1, 2, 5):
            obs = observations[generator.integers(0, len(observations), batch)]
            pick = torch.tensor(generator.choice(edges, (batch, 2)))
            place = (pick + torch.tensor(generator.integers(-12, 13, (batch, 2)))).clamp(0, 79)
            dtheta = torch.tensor(generator.uniform(-math.pi, math.pi, batch),
                                  dtype=torch.float32)
            expected = whole.predict(obs, pick, place, dtheta)
            # The same arithmetic, but ONNX Runtime may pick another kernel (blocking,
            # vector width) for the window's shape than for the whole image's, which rounds
            # float32 sums differently in the last bits on some CPUs; a wrong window would be
            # off by far more (the decision tests above hold the planner to its choices).
            torch.testing.assert_close(windowed.predict(obs, pick, place, dtheta), expected,
                                       rtol=0, atol=1e-5)
            torch.testing.assert_close(torch_windowed.predict(obs, pick, place, dtheta),
                                       expected, rtol=0, atol=1e-4)
