"""The policy interface every planner shares, and its implementations.

    policy.reset()                                   # before each episode
    step = policy.select_action(observation, goal)   # Observation, Observation -> PlanStep

`PlanStep.action` is a world-frame `PickPlace` (pick yaw 0; the place yaw is the block's
turn), `imagined_next` the predicted next observation (TVF only), `proposals` the actions
the policy compared for this step (world frame, at pixel centres, the chosen one among
them before its alignment; TVF: the depth-1 proposals of the search, GCTN: its one action)
and `info` plain, JSON-ready details (pixels, values, model-call counts, what the
alignment moved).

- `GctnPolicy(gctn)`: GCTN alone, the argmax pick and place.
- `TvfPolicy(gctn, foresight, k, depth)`: TVF, the foresight tree search (`tree_search.py`).

`make_policy(name, ...)` builds one by name: 'gctn', 'tvf-small' (K 2, depth 1),
'tvf-large' (K 3, depth 3) or 'tvf' (any K and depth). The scripted oracle reads the
simulator's true poses, so it lives on the simulator side (`tvf_sim_bridge.oracle_policy`);
the planner node reaches it through the sim bridge's oracle topic. Pixels become world poses
only in `pixel_action_to_pick_place` (pixel centres, through the workspace); the chosen one
is then aligned to the blocks the maps show (`goal_alignment`; `align_to_goal`, on by
default in make_policy and load_policy, off for a policy built directly without an
`alignment`).
"""

import abc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Tuple, Union

import torch

from tvf_perception.observation import Observation
from tvf_perception.workspace import load_workspace, PickPlace, Pose2D, Workspace
from tvf_planner.models.checkpoint import load_model
from tvf_planner.models.foresight import VisualForesight
from tvf_planner.models.gctn import GCTN, GoalEncoding
from tvf_planner.models.normalization import observation_to_tensor, tensor_to_observation
from tvf_planner.models.runtime import use_onnxruntime
from tvf_planner.models.shipped import missing_model_message
from tvf_planner.runtime.planning_loop import place_support_m
from tvf_planner.search.goal_alignment import ALIGN_TO_GOAL, align_to_goal, AlignmentConfig
from tvf_planner.search.proposals import (argmax_action, ProposedAction, REFINE_ROTATION,
                                          rotation_bin_to_radians)
from tvf_planner.search.tree_search import (ActionValueModel, ForesightModel, goal_conditioned,
                                            search, SearchConfig)

POLICY_NAMES = ('oracle', 'gctn', 'tvf-small', 'tvf-large', 'tvf')
# The paper's two TVF variants: (K, depth).
TVF_VARIANTS: Dict[str, Tuple[int, int]] = {'tvf-small': (2, 1), 'tvf-large': (3, 3)}
# Search options of the variants that differ from SearchConfig's (the paper's) defaults:
# GCTN's log prior in the node value, so that a near tie in imagined L1 does not let
# foresight error override GCTN's best action; TVF-Large expands only the 2 best nodes of
# each depth (5 GCTN and 15 VF evaluations a step instead of 13 and 39) and penalises a
# path that stands a block above the goal (the building's bridge put on the wrong layer);
# where every GCTN proposal would stand above the goal, it also tries the place the goal
# lacks a block at (a structure taller than any GCTN was trained on). Chosen on validation
# seeds (docs/results.md, "Validation sweeps", "Planning latency", "Attempt 8" and
# "Attempt 9").
TVF_VARIANT_OPTIONS: Dict[str, Dict[str, Any]] = {
    'tvf-small': {'prior_weight': 0.01},
    'tvf-large': {'prior_weight': 0.005, 'beam_width': 2, 'overshoot_penalty': 1.0,
                  'goal_places': True}}


class NoActionError(RuntimeError):
    """The policy has no action to offer (the oracle, when nothing is left to build)."""


@dataclass(frozen=True)
class PlanStep:
    """One planning decision: the action, the imagined next observation (or None), info."""

    action: PickPlace
    imagined_next: Optional[Observation] = None
    info: Dict[str, Any] = field(default_factory=dict)
    proposals: Tuple[PickPlace, ...] = ()


class Policy(abc.ABC):
    """Chooses the next pick-and-place from the current and the goal observation."""

    name = 'policy'

    def reset(self) -> None:
        """Forget anything kept from the previous episode (no decision depends on it: the
        learned policies keep only the goal's GCTN features, recomputed for a new goal)."""

    @abc.abstractmethod
    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        """The next action towards `goal`."""


def pixel_action_to_pick_place(action: ProposedAction, num_rotations: int,
                               workspace: Workspace) -> PickPlace:
    """A pixel action as a world PickPlace: the pick and place pixel centres, pick yaw 0,
    place yaw the rotation of bin `action.rotation_index` out of `num_rotations` plus its
    `rotation_offset` (bins)."""
    for name, (row, col) in (('pick', action.pick_px), ('place', action.place_px)):
        if not workspace.pixel_in_grid(row, col):
            raise ValueError(f'{name} pixel {(row, col)} lies outside the {workspace.shape} grid')
    pick_x, pick_y = workspace.pixel_to_world(*action.pick_px)
    place_x, place_y = workspace.pixel_to_world(*action.place_px)
    yaw = rotation_bin_to_radians(action.rotation_index, num_rotations, action.rotation_offset)
    return PickPlace(pick=Pose2D(pick_x, pick_y, 0.0), place=Pose2D(place_x, place_y, yaw))


def _action_info(action: ProposedAction) -> Dict[str, Any]:
    return {'pick_px': list(action.pick_px), 'place_px': list(action.place_px),
            'rotation_index': action.rotation_index, 'q_value': action.value}


class GctnProbabilities:
    """Thin adapter: the project's GCTN (whose predict returns logits) as the interface the
    search consumes, predict(obs, goal) -> softmax (q_pick (B, H, W), q_place (B, H, W, R)).

    `conditioned_on(goal)` is the same for many observations against one goal: the goal's
    features (GCTN.encode_goal) are computed once and kept until a different goal comes,
    so an episode computes them once, not once per tree node and step."""

    def __init__(self, model: GCTN):
        if not isinstance(model, GCTN):
            raise ValueError(f'GctnProbabilities wraps a GCTN, got {type(model).__name__}')
        self.model = model.eval()
        self.config = model.config
        self.num_rotations = model.config.num_rotations
        self._encoding: Optional[GoalEncoding] = None

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def predict(self, obs: torch.Tensor,
                goal: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        prediction = self.model.predict(obs, goal)
        return prediction.pick_probabilities(), prediction.place_probabilities()

    def conditioned_on(self, goal: torch.Tensor
                       ) -> Callable[[torch.Tensor], Tuple[torch.Tensor, torch.Tensor]]:
        """predict(obs, goal) as a function of obs (B, 4, H, W) alone, for goal (4, H, W)."""
        encoding = self._encoding
        if encoding is None or encoding.goal.shape != goal.shape \
                or not torch.equal(encoding.goal, goal):
            encoding = self._encoding = self.model.encode_goal(goal.clone())

        def predict(obs: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
            prediction = self.model.predict_encoded(obs, encoding)
            return prediction.pick_probabilities(), prediction.place_probabilities()
        return predict

    def reset(self) -> None:
        """Forget the kept goal features."""
        self._encoding = None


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


class _LearnedPolicy(Policy):
    """Shared input handling: observations on the workspace grid, normalised tensors."""

    def __init__(self, gctn: Any, workspace: Optional[Workspace],
                 alignment: Optional[AlignmentConfig] = None):
        self.gctn = as_action_value_model(gctn)
        self.workspace = workspace if workspace is not None else load_workspace()
        _check_grid(self.gctn, self.workspace, 'GCTN')
        self.device = _model_device(self.gctn)
        self.alignment = alignment

    def _aligned(self, chosen: PickPlace, observation: Observation, goal: Observation,
                 info: Dict[str, Any]) -> PickPlace:
        """`chosen` aligned to the maps' blocks (goal_alignment) when `alignment` is set,
        what changed recorded in info['alignment']."""
        if self.alignment is None:
            return chosen
        surface = place_support_m(observation.height_m, chosen, self.workspace)
        aligned, report = align_to_goal(chosen, observation, goal, self.workspace, surface,
                                        self.alignment)
        info['alignment'] = report.as_info()
        return aligned

    def reset(self) -> None:
        reset = getattr(self.gctn, 'reset', None)
        if callable(reset):
            reset()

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

    def __init__(self, gctn: ActionValueModel, workspace: Optional[Workspace] = None,
                 refine_rotation: bool = REFINE_ROTATION,
                 alignment: Optional[AlignmentConfig] = None):
        super().__init__(gctn, workspace, alignment)
        self.refine_rotation = bool(refine_rotation)

    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        obs, goal_tensor = self._tensors(observation, goal)
        with torch.inference_mode():
            q_pick, q_place = goal_conditioned(self.gctn, goal_tensor)(obs[None])
        q_pick = q_pick[0].detach().cpu().numpy()  # (H, W)
        q_place = q_place[0].detach().cpu().numpy()  # (H, W, R)
        action = argmax_action(q_pick, q_place, refine_rotation=self.refine_rotation)
        chosen = pixel_action_to_pick_place(action, q_place.shape[-1], self.workspace)
        info = {**_action_info(action), 'gctn_evaluations': 1, 'vf_evaluations': 0}
        return PlanStep(action=self._aligned(chosen, observation, goal, info),
                        imagined_next=None, info=info, proposals=(chosen,))


class TvfPolicy(_LearnedPolicy):
    """Transporters with Visual Foresight: the first action of the best node of a
    K-proposal foresight tree of the given depth, replanned at every step."""

    name = 'tvf'

    def __init__(self, gctn: ActionValueModel, foresight: ForesightModel, k: int, depth: int,
                 workspace: Optional[Workspace] = None, name: Optional[str] = None,
                 alignment: Optional[AlignmentConfig] = None, **search_options):
        super().__init__(gctn, workspace, alignment)
        self.foresight = as_foresight_model(foresight)
        _check_grid(self.foresight, self.workspace, 'foresight')
        self.config = SearchConfig(k=k, depth=depth, **search_options)
        self.name = name or f'tvf-k{k}-d{depth}'

    def select_action(self, observation: Observation, goal: Observation) -> PlanStep:
        obs, goal_tensor = self._tensors(observation, goal)
        result = search(self.gctn, self.foresight, obs, goal_tensor, self.config,
                        pixel_size_m=self.workspace.pixel_size_m)
        info = {**_action_info(result.action), 'value': result.value,
                'best_depth': result.best_depth,
                'plan': [_action_info(a) for a in result.plan],
                'root_values': list(result.root_values),
                'nodes_expanded': result.nodes_expanded,
                'gctn_evaluations': result.gctn_evaluations,
                'vf_evaluations': result.vf_evaluations}
        chosen = pixel_action_to_pick_place(result.action, result.num_rotations,
                                            self.workspace)
        return PlanStep(
            action=self._aligned(chosen, observation, goal, info),
            imagined_next=tensor_to_observation(result.imagined_next), info=info,
            proposals=tuple(pixel_action_to_pick_place(a, result.num_rotations, self.workspace)
                            for a in result.root_proposals))


def make_policy(name: str, gctn: Any = None, foresight: Any = None, k: Optional[int] = None,
                depth: Optional[int] = None, workspace: Optional[Workspace] = None,
                refine_rotation: bool = REFINE_ROTATION,
                align_to_goal: bool = ALIGN_TO_GOAL) -> Policy:
    """A policy by name (POLICY_NAMES) from models already in memory.

    'gctn' needs `gctn`; 'tvf-small' / 'tvf-large' need both models
    and take K and depth from TVF_VARIANTS (other search options from TVF_VARIANT_OPTIONS);
    'tvf' needs both models and `k` and `depth`. `refine_rotation`: the executed place yaw
    adds the sub-bin peak of GCTN's rotation values (proposals.rotation_offset);
    `align_to_goal`: the chosen action is aligned to the blocks the maps show
    (goal_alignment).
    """
    if name not in POLICY_NAMES:
        raise ValueError(f'unknown policy {name!r}; expected one of {list(POLICY_NAMES)}')
    if name != 'tvf' and (k is not None or depth is not None):
        raise ValueError(f"policy {name!r} takes no k or depth (only 'tvf' does)")
    if name == 'oracle':
        raise ValueError('policy oracle reads the true poses of the simulator: build it with '
                         'tvf_sim_bridge.oracle_policy (the planner node reads the oracle '
                         'topic of the sim bridge instead)')
    if gctn is None:
        raise ValueError(f'policy {name!r} needs a GCTN model')
    alignment = AlignmentConfig() if align_to_goal else None
    if name == 'gctn':
        return GctnPolicy(gctn, workspace, refine_rotation=refine_rotation, alignment=alignment)
    if foresight is None:
        raise ValueError(f'policy {name!r} needs a foresight model')
    if name in TVF_VARIANTS:
        k, depth = TVF_VARIANTS[name]
        return TvfPolicy(gctn, foresight, k, depth, workspace, name=name, alignment=alignment,
                         refine_rotation=refine_rotation, **TVF_VARIANT_OPTIONS.get(name, {}))
    if k is None or depth is None:
        raise ValueError("policy 'tvf' needs both k and depth")
    return TvfPolicy(gctn, foresight, k, depth, workspace, alignment=alignment,
                     refine_rotation=refine_rotation)


RUNTIMES = ('onnxruntime', 'torch')


def models_needed(name: str) -> Tuple[str, ...]:
    """The checkpoints ('gctn', 'vf') that policy `name` loads."""
    return {'oracle': (), 'gctn': ('gctn',)}.get(name, ('gctn', 'vf'))


def load_policy(name: str, gctn_path: Optional[Union[str, Path]] = None,
                vf_path: Optional[Union[str, Path]] = None, k: Optional[int] = None,
                depth: Optional[int] = None, workspace: Optional[Workspace] = None,
                runtime: str = 'onnxruntime', refine_rotation: bool = REFINE_ROTATION,
                align_to_goal: bool = ALIGN_TO_GOAL) -> Policy:
    """`make_policy` with the models it needs loaded from checkpoint files (CPU).

    runtime: 'onnxruntime' (the default, chosen by measurement: models.runtime) runs the
    models' trunks through ONNX Runtime, falling back to torch where it is not installed;
    'torch' keeps torch's kernels. 'onnxruntime' also computes the foresight model's
    output on the pick and place squares only (VisualForesight.windowed_inference). The
    decisions are the same either way.
    FileNotFoundError names a missing checkpoint; ValueError (models.checkpoint's
    CheckpointError) a corrupt one, or one of the wrong model kind or grid.
    """
    if name not in POLICY_NAMES:
        raise ValueError(f'unknown policy {name!r}; expected one of {list(POLICY_NAMES)}')
    if runtime not in RUNTIMES:
        raise ValueError(f'unknown runtime {runtime!r}; expected one of {list(RUNTIMES)}')
    needs = models_needed(name)
    paths = {'gctn': gctn_path, 'vf': vf_path}
    for kind in needs:
        if paths[kind] is None or not Path(paths[kind]).is_file():
            raise FileNotFoundError(f'policy {name!r} needs a {kind} checkpoint: '
                                    + missing_model_message(kind, paths[kind]))
    if name == 'oracle':
        return make_policy(name)
    if workspace is None:
        workspace = load_workspace()
    models = {kind: load_model(paths[kind], expected_model=kind, workspace=workspace)
              for kind in needs}
    if runtime == 'onnxruntime':
        for model in models.values():
            use_onnxruntime(model)
            if isinstance(model, VisualForesight):
                model.windowed_inference = True
    return make_policy(name, gctn=models.get('gctn'), foresight=models.get('vf'), k=k,
                       depth=depth, workspace=workspace, refine_rotation=refine_rotation,
                       align_to_goal=align_to_goal)
