"""The policy interface every planner shares, and its implementations.

    policy.reset()                                   # before each episode
    step = policy.select_action(observation, goal)   # Observation, Observation -> PlanStep

`PlanStep.action` is a world-frame `PickPlace` (pick yaw 0; the place yaw is the block's
turn), `imagined_next` the predicted next observation (TVF only) and `info` plain,
JSON-ready details (pixels, values, model-call counts).

- `OraclePolicy(world)`: the scripted oracle, reading the simulated world's true poses.
- `GctnPolicy(gctn)`: GCTN alone, the argmax pick and place.
- `TvfPolicy(gctn, foresight, k, depth)`: TVF, the foresight tree search (search.py).

`make_policy(name, ...)` builds one by name: 'oracle', 'gctn', 'tvf-small' (K 2, depth 1),
'tvf-large' (K 3, depth 3) or 'tvf' (any K and depth). Pixels become world poses only in
`pixel_action_to_pick_place` (pixel centres, through the workspace).
"""

import abc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union

import torch

from tvf_perception.observation import Observation
from tvf_perception.workspace import load_workspace, PickPlace, Pose2D, Workspace
from tvf_planner.models.checkpoint import load_model
from tvf_planner.models.foresight import VisualForesight
from tvf_planner.models.gctn import GCTN
from tvf_planner.normalization import observation_to_tensor, tensor_to_observation
from tvf_planner.proposals import argmax_action, ProposedAction, rotation_bin_to_radians
from tvf_planner.search import ActionValueModel, ForesightModel, search, SearchConfig
from tvf_planner.shipped_models import missing_model_message
from tvf_sim_bridge.oracle import oracle_action
from tvf_sim_bridge.world import SimWorld

POLICY_NAMES = ('oracle', 'gctn', 'tvf-small', 'tvf-large', 'tvf')
# The paper's two TVF variants: (K, depth).
TVF_VARIANTS: Dict[str, Tuple[int, int]] = {'tvf-small': (2, 1), 'tvf-large': (3, 3)}
# Search options of the variants that differ from SearchConfig's (the paper's) defaults.
# Both add GCTN's log prior to the node value (SearchConfig.prior_weight). Imagined outcomes
# are often a near tie in L1, and foresight error then decided: at the paper's value
# TVF-Small left GCTN's argmax on 40% of steps and did worse than GCTN alone on validation
# seeds (base 1000, 20 per unseen task: 68.8% against 70.0%). The weights were chosen on
# those seeds only (bench/results/validation_prior.md), the best unseen success, ties to
# the smaller weight: TVF-Small 0.01 (77.5%; 0 gave 68.8%, 0.002 75.6%, 0.005 76.9%, 0.02
# 74.4%, 0.05 73.8%), TVF-Large 0.005 (80.0%; 0 gave 74.4%, 0.002 78.8%, 0.01 80.0%).
# The threshold stays the paper's 0.01: 1e-4 was worse on validation seeds for both
# (validation_alpha.md).
TVF_VARIANT_OPTIONS: Dict[str, Dict[str, Any]] = {'tvf-small': {'prior_weight': 0.01},
                                                  'tvf-large': {'prior_weight': 0.005}}


class NoActionError(RuntimeError):
    """The policy has no action to offer (the oracle, when nothing is left to build)."""


@dataclass(frozen=True)
class PlanStep:
    """One planning decision: the action, the imagined next observation (or None), info."""

    action: PickPlace
    imagined_next: Optional[Observation] = None
    info: Dict[str, Any] = field(default_factory=dict)


class Policy(abc.ABC):
    """Chooses the next pick-and-place from the current and the goal observation."""

    name = 'policy'

    def reset(self) -> None:
        """Forget anything kept from the previous episode (these policies keep nothing)."""

    @abc.abstractmethod
    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        """The next action towards `goal`."""


def pixel_action_to_pick_place(action: ProposedAction, num_rotations: int,
                               workspace: Workspace) -> PickPlace:
    """A pixel action as a world PickPlace: the pick and place pixel centres, pick yaw 0,
    place yaw the rotation of bin `action.rotation_index` out of `num_rotations`."""
    for name, (row, col) in (('pick', action.pick_px), ('place', action.place_px)):
        if not workspace.pixel_in_grid(row, col):
            raise ValueError(f'{name} pixel {(row, col)} lies outside the {workspace.shape} grid')
    pick_x, pick_y = workspace.pixel_to_world(*action.pick_px)
    place_x, place_y = workspace.pixel_to_world(*action.place_px)
    yaw = rotation_bin_to_radians(action.rotation_index, num_rotations)
    return PickPlace(pick=Pose2D(pick_x, pick_y, 0.0), place=Pose2D(place_x, place_y, yaw))


def _action_info(action: ProposedAction) -> Dict[str, Any]:
    return {'pick_px': list(action.pick_px), 'place_px': list(action.place_px),
            'rotation_index': action.rotation_index, 'q_value': action.value}


class GctnProbabilities:
    """Thin adapter: the project's GCTN (whose predict returns logits) as the interface the
    search consumes, predict(obs, goal) -> softmax (q_pick (B, H, W), q_place (B, H, W, R))."""

    def __init__(self, model: GCTN):
        if not isinstance(model, GCTN):
            raise ValueError(f'GctnProbabilities wraps a GCTN, got {type(model).__name__}')
        self.model = model.eval()
        self.config = model.config
        self.num_rotations = model.config.num_rotations

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def predict(self, obs: torch.Tensor,
                goal: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        prediction = self.model.predict(obs, goal)
        return prediction.pick_probabilities(), prediction.place_probabilities()


def as_action_value_model(gctn: Any) -> ActionValueModel:
    """A GCTN module wrapped in `GctnProbabilities`; anything else with a predict(obs, goal)
    returning probability maps (a fake in the tests) as it is."""
    if isinstance(gctn, GCTN):
        return GctnProbabilities(gctn)
    if not callable(getattr(gctn, 'predict', None)):
        raise ValueError(f'gctn must have a predict(obs, goal) method, got '
                         f'{type(gctn).__name__}')
    return gctn


def as_foresight_model(foresight: Any) -> ForesightModel:
    """The project's VisualForesight already has the search's predict signature; it only
    goes into eval mode. Anything else must have predict(obs, pick_px, place_px, dtheta)."""
    if isinstance(foresight, VisualForesight):
        return foresight.eval()
    if not callable(getattr(foresight, 'predict', None)):
        raise ValueError(f'foresight must have a predict(obs, pick_px, place_px, dtheta) '
                         f'method, got {type(foresight).__name__}')
    return foresight


def _model_device(model: Any) -> torch.device:
    """Where a model's weights live (CPU for models without parameters)."""
    device = getattr(model, 'device', None)
    if isinstance(device, torch.device):
        return device
    if isinstance(model, torch.nn.Module):
        for parameter in model.parameters():
            return parameter.device
    return torch.device('cpu')


def _check_grid(model: Any, workspace: Workspace, what: str) -> None:
    """A model with a ModelConfig runs only on the grid it was built for."""
    config = getattr(model, 'config', None)
    if config is not None and not config.matches_workspace(workspace):
        raise ValueError(f'the {what} model was built for a {config.image_shape} grid at '
                         f'{config.pixel_size_m} m/pixel, but the workspace is '
                         f'{workspace.shape} at {workspace.pixel_size_m} m/pixel')


class OraclePolicy(Policy):
    """The scripted oracle (simulation only): reads the true block and target poses of the
    world the episode runs in, ignoring the observations."""

    name = 'oracle'

    def __init__(self, world: SimWorld):
        if not isinstance(world, SimWorld):
            raise ValueError(f'OraclePolicy needs the SimWorld it acts in, got '
                             f'{type(world).__name__}')
        self.world = world

    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        if self.world.spec is None:
            raise ValueError('OraclePolicy: the world has no scene; reset it first')
        action = oracle_action(self.world.block_poses(), self.world.target_poses(),
                               self.world.spec)
        if action is None:
            raise NoActionError('the oracle finds no free block or no fillable target')
        return PlanStep(action=action, imagined_next=None, info={})


class _LearnedPolicy(Policy):
    """Shared input handling: observations on the workspace grid, normalised tensors."""

    def __init__(self, gctn: Any, workspace: Optional[Workspace]):
        self.gctn = as_action_value_model(gctn)
        self.workspace = workspace if workspace is not None else load_workspace()
        _check_grid(self.gctn, self.workspace, 'GCTN')
        self.device = _model_device(self.gctn)

    def _tensors(self, observation: Observation,
                 goal: Observation) -> Tuple[torch.Tensor, torch.Tensor]:
        for name, value in (('observation', observation), ('goal', goal)):
            if not isinstance(value, Observation):
                raise ValueError(f'{name} must be an Observation, got {type(value).__name__}')
            if tuple(value.shape) != tuple(self.workspace.shape):
                raise ValueError(f'{name} is {value.shape}, but the workspace grid is '
                                 f'{self.workspace.shape}')
        return (observation_to_tensor(observation).to(self.device),
                observation_to_tensor(goal).to(self.device))


class GctnPolicy(_LearnedPolicy):
    """GCTN alone: the argmax of Q_pick, then the argmax of Q_place over pixels and
    rotations (what the paper compares TVF against)."""

    name = 'gctn'

    def __init__(self, gctn: ActionValueModel, workspace: Optional[Workspace] = None):
        super().__init__(gctn, workspace)

    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        obs, goal_tensor = self._tensors(observation, goal)
        with torch.inference_mode():
            q_pick, q_place = self.gctn.predict(obs[None], goal_tensor[None])
        q_pick = q_pick[0].detach().cpu().numpy()  # (H, W)
        q_place = q_place[0].detach().cpu().numpy()  # (H, W, R)
        action = argmax_action(q_pick, q_place)
        return PlanStep(
            action=pixel_action_to_pick_place(action, q_place.shape[-1], self.workspace),
            imagined_next=None,
            info={**_action_info(action), 'gctn_evaluations': 1, 'vf_evaluations': 0})


class TvfPolicy(_LearnedPolicy):
    """Transporters with Visual Foresight: the first action of the best node of a
    K-proposal foresight tree of the given depth, replanned at every step."""

    name = 'tvf'

    def __init__(self, gctn: ActionValueModel, foresight: ForesightModel, k: int, depth: int,
                 workspace: Optional[Workspace] = None, name: Optional[str] = None,
                 **search_options):
        super().__init__(gctn, workspace)
        self.foresight = as_foresight_model(foresight)
        _check_grid(self.foresight, self.workspace, 'foresight')
        self.config = SearchConfig(k=k, depth=depth, **search_options)
        self.name = name or f'tvf-k{k}-d{depth}'

    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        obs, goal_tensor = self._tensors(observation, goal)
        result = search(self.gctn, self.foresight, obs, goal_tensor, self.config)
        info = {**_action_info(result.action), 'value': result.value,
                'best_depth': result.best_depth,
                'plan': [_action_info(a) for a in result.plan],
                'root_values': list(result.root_values),
                'nodes_expanded': result.nodes_expanded,
                'gctn_evaluations': result.gctn_evaluations,
                'vf_evaluations': result.vf_evaluations}
        return PlanStep(
            action=pixel_action_to_pick_place(result.action, result.num_rotations,
                                              self.workspace),
            imagined_next=tensor_to_observation(result.imagined_next), info=info)


def make_policy(name: str, gctn: Any = None, foresight: Any = None,
                world: Optional[SimWorld] = None, k: Optional[int] = None,
                depth: Optional[int] = None, workspace: Optional[Workspace] = None) -> Policy:
    """A policy by name (POLICY_NAMES) from models already in memory.

    'oracle' needs `world`; 'gctn' needs `gctn`; 'tvf-small' / 'tvf-large' need both models
    and take K and depth from TVF_VARIANTS (other search options from TVF_VARIANT_OPTIONS);
    'tvf' needs both models and `k` and `depth`.
    """
    if name not in POLICY_NAMES:
        raise ValueError(f'unknown policy {name!r}; expected one of {list(POLICY_NAMES)}')
    if name != 'tvf' and (k is not None or depth is not None):
        raise ValueError(f"policy {name!r} takes no k or depth (only 'tvf' does)")
    if name == 'oracle':
        if world is None:
            raise ValueError("policy 'oracle' needs the SimWorld it acts in")
        return OraclePolicy(world)
    if gctn is None:
        raise ValueError(f'policy {name!r} needs a GCTN model')
    if name == 'gctn':
        return GctnPolicy(gctn, workspace)
    if foresight is None:
        raise ValueError(f'policy {name!r} needs a foresight model')
    if name in TVF_VARIANTS:
        k, depth = TVF_VARIANTS[name]
        return TvfPolicy(gctn, foresight, k, depth, workspace, name=name,
                         **TVF_VARIANT_OPTIONS.get(name, {}))
    if k is None or depth is None:
        raise ValueError("policy 'tvf' needs both k and depth")
    return TvfPolicy(gctn, foresight, k, depth, workspace)


def load_policy(name: str, gctn_path: Optional[Union[str, Path]] = None,
                vf_path: Optional[Union[str, Path]] = None, world: Optional[SimWorld] = None,
                k: Optional[int] = None, depth: Optional[int] = None,
                workspace: Optional[Workspace] = None) -> Policy:
    """`make_policy` with the models it needs loaded from checkpoint files (CPU).

    FileNotFoundError names a missing checkpoint; ValueError (models.checkpoint's
    CheckpointError) a corrupt one, or one of the wrong model kind or grid.
    """
    if name not in POLICY_NAMES:
        raise ValueError(f'unknown policy {name!r}; expected one of {list(POLICY_NAMES)}')
    needs = {'oracle': (), 'gctn': ('gctn',)}.get(name, ('gctn', 'vf'))
    paths = {'gctn': gctn_path, 'vf': vf_path}
    for kind in needs:
        if paths[kind] is None or not Path(paths[kind]).is_file():
            raise FileNotFoundError(f'policy {name!r} needs a {kind} checkpoint: '
                                    + missing_model_message(kind, paths[kind]))
    if workspace is None:
        workspace = world.workspace if world is not None else load_workspace()
    models = {kind: load_model(paths[kind], expected_model=kind, workspace=workspace)
              for kind in needs}
    return make_policy(name, gctn=models.get('gctn'), foresight=models.get('vf'), world=world,
                       k=k, depth=depth, workspace=workspace)
