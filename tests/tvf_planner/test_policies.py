"""The policy interface: GCTN and TVF policies on fake and tiny untrained models."""

import math

import numpy as np
import pytest
import torch

from tvf_perception.observation import Observation
from tvf_perception.workspace import PickPlace, Workspace
from tvf_planner.models.checkpoint import save_checkpoint
from tvf_planner.models.foresight import ForesightConfig, VisualForesight
from tvf_planner.models.gctn import GCTN, GCTNConfig
from tvf_planner.models.normalization import observation_to_tensor
from tvf_planner.search.policies import (GctnPolicy, GctnProbabilities, load_policy, make_policy,
                                         pixel_action_to_pick_place, PlanStep, TvfPolicy)
from tvf_planner.search.proposals import ProposedAction

GRID = 32
ROTATIONS = 8
WORKSPACE = Workspace(frame_id='panda_link0', x_min=0.25, x_max=0.75, y_min=-0.25,
                      y_max=0.25, z_min=0.0, z_max=0.28, pixel_size_m=0.5 / GRID)
BLOCK_COLOR = (230, 25, 25)


def scene(*blocks):
    """An Observation of 3 x 3-pixel red blocks 4 cm high on an empty (filtered) table."""
    color = np.zeros((GRID, GRID, 3), dtype=np.uint8)
    height = np.zeros((GRID, GRID), dtype=np.float32)
    for row, col in blocks:
        color[row - 1:row + 2, col - 1:col + 2] = BLOCK_COLOR
        height[row - 1:row + 2, col - 1:col + 2] = 0.04
    return Observation(color, height)


def gaussian(centre, sigma=1.0):
    rows, cols = torch.meshgrid(torch.arange(GRID), torch.arange(GRID), indexing='ij')
    return torch.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) / (2 * sigma ** 2))


class TwoModeGctn:
    """Q_pick at `pick`; Q_place with a strong mode (rotation 0) and a weaker one
    (rotation 2 of 8, a quarter turn); the same for every input."""

    def __init__(self, pick, strong, weak):
        self.q_pick = gaussian(pick) / gaussian(pick).sum()
        q_place = torch.zeros(GRID, GRID, ROTATIONS)
        q_place[..., 0] += gaussian(strong)
        q_place[..., 2] += 0.6 * gaussian(weak)
        self.q_place = q_place / q_place.sum()

    def predict(self, obs, goal):
        batch = obs.shape[0]
        return self.q_pick.expand(batch, -1, -1), self.q_place.expand(batch, -1, -1, -1)


class PatchMover:
    """Foresight in normalised units: the 3 x 3 patch at the pick moves to the place, the
    pick becomes empty table."""

    def predict(self, obs, pick_px, place_px, dtheta):
        out = obs.clone()
        empty = observation_to_tensor(scene())[:, :3, :3]
        for b in range(obs.shape[0]):
            (pr, pc), (qr, qc) = pick_px[b].tolist(), place_px[b].tolist()
            patch = obs[b, :, pr - 1:pr + 2, pc - 1:pc + 2].clone()
            out[b, :, pr - 1:pr + 2, pc - 1:pc + 2] = empty
            out[b, :, qr - 1:qr + 2, qc - 1:qc + 2] = patch
        return out


BLOCK, FAVOURITE, RIGHT = (16, 16), (8, 24), (24, 8)


def test_pixel_actions_become_pixel_centres_and_bin_rotations():
    action = ProposedAction(pick_px=(0, 0), place_px=(31, 16), rotation_index=2, value=0.5)
    pick_place = pixel_action_to_pick_place(action, ROTATIONS, WORKSPACE)
    half = 0.5 * WORKSPACE.pixel_size_m
    assert pick_place.pick.x == pytest.approx(0.75 - half)
    assert pick_place.pick.y == pytest.approx(0.25 - half)
    assert pick_place.pick.yaw == 0.0
    assert (pick_place.place.x, pick_place.place.y) == pytest.approx((0.25 + half, -half))
    assert pick_place.place.yaw == pytest.approx(math.pi / 2)
    assert WORKSPACE.pose_to_pixel(pick_place.place) == (31, 16)
    with pytest.raises(ValueError):
        pixel_action_to_pick_place(ProposedAction((0, 0), (32, 0), 0, 1.0), ROTATIONS,
                                   WORKSPACE)


def test_gctn_policy_takes_the_gctn_favourite():
    policy = GctnPolicy(TwoModeGctn(BLOCK, FAVOURITE, RIGHT), WORKSPACE)
    step = policy.select_action(scene(BLOCK), scene(RIGHT))
    assert isinstance(step, PlanStep) and isinstance(step.action, PickPlace)
    assert WORKSPACE.pose_to_pixel(step.action.pick) == BLOCK
    assert WORKSPACE.pose_to_pixel(step.action.place) == FAVOURITE
    assert step.action.place.yaw == 0.0
    assert step.imagined_next is None
    assert step.info['place_px'] == list(FAVOURITE)
    assert (step.info['gctn_evaluations'], step.info['vf_evaluations']) == (1, 0)
    assert step.proposals == (step.action,)


@pytest.mark.parametrize('name', ['tvf-small', 'tvf-large'])
def test_tvf_policy_takes_the_action_whose_foresight_matches_the_goal(name):
    policy = make_policy(name, gctn=TwoModeGctn(BLOCK, FAVOURITE, RIGHT),
                         foresight=PatchMover(), workspace=WORKSPACE)
    goal = scene(RIGHT)
    step = policy.select_action(scene(BLOCK), goal)
    assert WORKSPACE.pose_to_pixel(step.action.pick) == BLOCK
    assert WORKSPACE.pose_to_pixel(step.action.place) == RIGHT
    assert step.action.place.yaw == pytest.approx(math.pi / 2)
    assert isinstance(step.imagined_next, Observation)
    assert np.array_equal(step.imagined_next.color, goal.color)
    assert np.allclose(step.imagined_next.height_m, goal.height_m, atol=1e-6)
    # C - L1 = 1 at the goal, less the GCTN prior on the weaker mode (0.6 of the strong
    # one's peak): a clear foresight win still beats the prior.
    prior = {'tvf-small': 0.01, 'tvf-large': 0.005}[name] * math.log(0.6)
    assert step.info['value'] == pytest.approx(1.0 + prior, abs=1e-4)
    # TVF-Large: K = 3, depth 3, the 2 best nodes of each depth expanded: 1 + 2 + 2 GCTN
    # and 3 + 6 + 6 VF evaluations.
    expected = {'tvf-small': (1, 2), 'tvf-large': (5, 15)}[name]
    assert (step.info['gctn_evaluations'], step.info['vf_evaluations']) == expected
    # The depth-1 proposals it compared (K of them), GCTN's favourite first, the chosen one
    # among them.
    places = [WORKSPACE.pose_to_pixel(p.place) for p in step.proposals]
    assert len(places) == policy.config.k and places[0] == FAVOURITE and RIGHT in places
    assert step.action in step.proposals


def test_make_policy_builds_the_named_variants():
    gctn, foresight = TwoModeGctn(BLOCK, FAVOURITE, RIGHT), PatchMover()
    small = make_policy('tvf-small', gctn=gctn, foresight=foresight, workspace=WORKSPACE)
    large = make_policy('tvf-large', gctn=gctn, foresight=foresight, workspace=WORKSPACE)
    custom = make_policy('tvf', gctn=gctn, foresight=foresight, k=4, depth=2,
                         workspace=WORKSPACE)
    assert (small.config.k, small.config.depth, small.name) == (2, 1, 'tvf-small')
    assert (large.config.k, large.config.depth, large.name) == (3, 3, 'tvf-large')
    assert (custom.config.k, custom.config.depth) == (4, 2)
    assert (large.config.gamma, large.config.value_constant) == (0.99, 1.0)
    # The paper's threshold for every variant (chosen over 1e-4 on validation seeds).
    assert (small.config.alpha, large.config.alpha, custom.config.alpha) == (0.01, 0.01, 0.01)
    assert (small.config.top_n, large.config.top_n) == (100, 100)
    # GCTN's prior in both variants' value (chosen on validation seeds); the paper's plain
    # value for any other K and depth.
    assert (small.config.prior_weight, large.config.prior_weight,
            custom.config.prior_weight) == (0.01, 0.005, 0.0)
    assert isinstance(make_policy('gctn', gctn=gctn, workspace=WORKSPACE), GctnPolicy)


@pytest.mark.parametrize('name, kwargs', [
    ('nope', {}),
    ('gctn', {}),  # no model
    ('tvf-small', {'gctn': 'G'}),  # no foresight
    ('tvf', {'gctn': 'G', 'foresight': 'F', 'k': 3}),  # no depth
    ('tvf-large', {'gctn': 'G', 'foresight': 'F', 'k': 2}),  # fixed variant
    ('oracle', {}),  # no world
])
def test_make_policy_rejects_incomplete_requests(name, kwargs):
    models = {'G': TwoModeGctn(BLOCK, FAVOURITE, RIGHT), 'F': PatchMover()}
    kwargs = {key: models.get(value, value) if isinstance(value, str) else value
              for key, value in kwargs.items()}
    with pytest.raises(ValueError):
        make_policy(name, workspace=WORKSPACE, **kwargs)


def test_policies_reject_bad_inputs():
    policy = GctnPolicy(TwoModeGctn(BLOCK, FAVOURITE, RIGHT), WORKSPACE)
    small = Observation(np.zeros((16, 16, 3), np.uint8), np.zeros((16, 16), np.float32))
    with pytest.raises(ValueError):
        policy.select_action(small, small)
    with pytest.raises(ValueError):
        policy.select_action(scene(BLOCK), 'goal')
    with pytest.raises(ValueError):
        GctnPolicy(object(), WORKSPACE)
    with pytest.raises(ValueError):
        TvfPolicy(TwoModeGctn(BLOCK, FAVOURITE, RIGHT), object(), 2, 1, WORKSPACE)
    with pytest.raises(ValueError, match='simulator'):
        make_policy('oracle')


def test_load_policy_names_a_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match='gctn.pt'):
        load_policy('gctn', gctn_path=tmp_path / 'gctn.pt')
    with pytest.raises(FileNotFoundError, match='vf.pt'):
        load_policy('tvf-small', gctn_path=__file__, vf_path=tmp_path / 'vf.pt')


def tiny_models():
    with torch.random.fork_rng():
        torch.manual_seed(0)
        gctn = GCTN(GCTNConfig(image_shape=(GRID, GRID), pixel_size_m=WORKSPACE.pixel_size_m,
                               attention_width=4, transport_width=4, feature_channels=2,
                               dilations=(1,), crop_size=7, num_rotations=ROTATIONS))
        foresight = VisualForesight(ForesightConfig(
            image_shape=(GRID, GRID), pixel_size_m=WORKSPACE.pixel_size_m, mask_size=7,
            width=4, dilations=(1,)))
    return gctn, foresight


def test_the_project_gctn_is_adapted_to_probability_maps():
    gctn, _ = tiny_models()
    adapter = GctnProbabilities(gctn)
    obs = observation_to_tensor(scene(BLOCK))[None].expand(2, -1, -1, -1)
    q_pick, q_place = adapter.predict(obs, obs)
    assert q_pick.shape == (2, GRID, GRID) and q_place.shape == (2, GRID, GRID, ROTATIONS)
    assert torch.allclose(q_pick.sum((1, 2)), torch.ones(2))
    assert torch.allclose(q_place.sum((1, 2, 3)), torch.ones(2))
    assert adapter.num_rotations == ROTATIONS


def test_tvf_large_runs_on_the_project_models():
    gctn, foresight = tiny_models()
    policy = make_policy('tvf-large', gctn=gctn, foresight=foresight, workspace=WORKSPACE)
    step = policy.select_action(scene(BLOCK), scene(RIGHT))
    # 5 nodes, 3 proposals each, and a goal place at each node where the untrained GCTN's
    # proposals all stand above the goal.
    assert step.info['gctn_evaluations'] == 5 and 15 <= step.info['vf_evaluations'] <= 20
    assert WORKSPACE.contains(step.action.place.x, step.action.place.y)
    assert step.imagined_next.shape == (GRID, GRID)


def test_models_for_another_grid_are_rejected():
    gctn, foresight = tiny_models()
    coarse = WORKSPACE.scaled(2)
    with pytest.raises(ValueError, match='grid'):
        GctnPolicy(gctn, coarse)
    with pytest.raises(ValueError, match='grid'):
        TvfPolicy(TwoModeGctn(BLOCK, FAVOURITE, RIGHT), foresight, 2, 1, coarse)


def test_load_policy_reads_checkpoints_and_checks_their_kind(tmp_path):
    gctn, foresight = tiny_models()
    gctn_path = save_checkpoint(tmp_path / 'gctn.pt', gctn, metadata={})
    vf_path = save_checkpoint(tmp_path / 'vf.pt', foresight, metadata={})
    policy = load_policy('tvf-small', gctn_path=gctn_path, vf_path=vf_path, workspace=WORKSPACE)
    assert isinstance(policy, TvfPolicy) and policy.config.k == 2
    expected = make_policy('tvf-small', gctn=gctn, foresight=foresight, workspace=WORKSPACE)
    obs, goal = scene(BLOCK), scene(RIGHT)
    assert policy.select_action(obs, goal).action == expected.select_action(obs, goal).action
    with pytest.raises(ValueError, match="expected 'vf'"):
        load_policy('tvf-small', gctn_path=gctn_path, vf_path=gctn_path, workspace=WORKSPACE)
    with pytest.raises(ValueError, match='grid'):
        load_policy('gctn', gctn_path=gctn_path)  # the default 80 x 80 workspace
