"""TVF's foresight tree search (the paper's Algorithms 2 and 3), batched per depth.

From the root observation, every node is expanded by the multi-modal proposal
(`proposals.py`: one GCTN evaluation, up to K actions) and each proposed action by the
foresight model (one VF evaluation, the imagined next observation), down to depth
d_max. Every node n at depth d >= 1 gets the value

    V(n) = gamma^(d - 1) * (C - L1(o_n, o_goal)) + lambda * sum_path log(Q(a) / Q(a*))

(`node_value` and `observation_l1`; the L1 weights the height channel `height_weight`
times each colour channel, see SearchConfig). The last term is not the paper's: GCTN's
prior on the actions along the path, each against its node's argmax a*
(`action_log_prior`); lambda = `prior_weight` = 0 is the paper's value. The search
returns the first action on the path to the best node, with that action's imagined next
observation (the depth-1 node on the path). A full tree with K proposals everywhere
costs sum_{d=0..D-1} K^d GCTN and sum_{d=1..D} K^d VF evaluations (K = 3, D = 3: 13 and
39). With a beam (`beam_width` B) only the B best nodes of each depth are expanded (every
node still competes for the best): K = 3, D = 3, B = 2 costs 5 and 15. With `goal_places`
a node whose proposals all stand above the goal gets one more, read off the goal map
(`goal_place_pixels`), and one more VF evaluation.

`search` sends all nodes of one depth through GCTN as one batch and all their children
through the foresight model as one batch (optionally split into chunks of `max_batch`).
`search_unbatched` is the naive reference, one node and one model call at a time, always
through gctn.predict(obs, goal); `search` asks the model for its goal-conditioned form
(`goal_conditioned`), which computes the goal's features once. The two return the same
action (tests/tvf_planner/test_planning_equivalence.py).

Two choices the paper leaves open. Ties between node values go to the node met first in
breadth-first order (depth, then proposal rank along the path), like the paper's strict
`>` comparison. The paper starts from v_max = 0, so with every value <= 0 (L1 >= C) it
would choose nothing; here the best node is chosen whatever its sign.

Observations are (4, H, W) float tensors in the models' normalised units
(tvf_planner.models.normalization). The model interfaces:
    gctn.predict(obs (B, 4, H, W), goal (B, 4, H, W)) -> (q_pick (B, H, W),
                                                           q_place (B, H, W, R))
    foresight.predict(obs (B, 4, H, W), pick_px (B, 2) long, place_px (B, 2) long,
                      dtheta (B,) radians) -> (B, 4, H, W)
"""

from dataclasses import dataclass
import math
from typing import Callable, List, Optional, Protocol, Sequence, Tuple

import torch

from tvf_perception.validation import (require_bool, require_nonnegative_float, require_number,
                                       require_positive_float, require_positive_int)
from tvf_perception.workspace import BLOCK_SIZE_M
from tvf_planner.models.normalization import tensor_heights_m
from tvf_planner.search.proposals import (ProposalConfig, propose_with_config, ProposedAction,
                                          REFINE_ROTATION, rotation_bin_to_radians,
                                          rotation_offset)


class ActionValueModel(Protocol):
    """predict(obs, goal) as in the module docstring. A model may also offer
    conditioned_on(goal (4, H, W)) -> a function of obs (B, 4, H, W) alone returning the
    same maps, which computes the goal's features once (policies.GctnProbabilities);
    `goal_conditioned` uses it when it is there."""

    def predict(self, obs: torch.Tensor,
                goal: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        ...


class ForesightModel(Protocol):
    def predict(self, obs: torch.Tensor, pick_px: torch.Tensor, place_px: torch.Tensor,
                dtheta: torch.Tensor) -> torch.Tensor:
        ...


@dataclass(frozen=True)
class SearchConfig:
    """Tree-search parameters (paper defaults; TVF-Large is k=3, depth=3).

    k: place proposals per node (K-means clusters).
    depth: maximum tree depth d_max >= 1 (depth 1 = one foresight step per proposal).
    gamma: discount in (0, 1] applied as gamma^(d - 1), favouring short paths.
    value_constant: C in V = gamma^(d - 1) * (C - L1).
    height_weight: weight of the height channel against each colour channel in the L1 of
        the value; 1.0, the default, is the paper's plain mean of the four channels (a
        larger weight did not help in closed loop: docs/results.md).
    prior_weight: lambda >= 0 of the GCTN prior added to every node's value,
        lambda * sum over the path of log(Q(a) / Q(argmax)) (`action_log_prior`), so that an
        action GCTN rates far below its best must look that much closer to the goal in
        foresight before it is chosen; 0, the default, is the paper's value.
    min_separation_px: proposals closer than this to a better one of the same node are
        dropped (ProposalConfig); 0, the default, is the paper's proposal.
    max_batch: largest batch sent to a model at once; None sends each depth as one batch.
    refine_rotation: the proposals carry their sub-bin rotation peak (ProposalConfig), which
        the chosen action's world place yaw adds; the search itself uses the bins.
    beam_width: expand only this many nodes of each depth, those of highest value (every
        node still counts for the best); None, the default, expands all (the paper's tree).
    overshoot_penalty: subtracted from the value of a node whose action would put the
        block's top more than `overshoot_tolerance_m` above the goal's height at its place
        (`place_overshoot_m`, measured on the parent's map, imagined below the root), and
        from every node below it: a block placed too high stays wrong, since each block
        moves once. 0, the default, is the paper's value.
    goal_places: a node whose proposals would all put their block's top more than
        `overshoot_tolerance_m` above the goal (GCTN offers nothing that builds it, as on a
        structure taller than it was trained on) also proposes the place the goal most
        visibly lacks a block at (`goal_place_pixels`), with GCTN's pick and its best
        rotation there, its log prior no lower than log(alpha), the least GCTN's own
        proposals keep; False, the default, is the paper's proposal.
    """

    k: int = 3
    depth: int = 3
    gamma: float = 0.99
    value_constant: float = 1.0
    height_weight: float = 1.0
    alpha: float = 0.01
    top_n: int = 100
    rng_seed: int = 0
    prior_weight: float = 0.0
    min_separation_px: float = 0.0
    max_batch: Optional[int] = None
    refine_rotation: bool = REFINE_ROTATION
    beam_width: Optional[int] = None
    overshoot_penalty: float = 0.0
    overshoot_tolerance_m: float = 0.5 * BLOCK_SIZE_M
    goal_places: bool = False

    def __post_init__(self):
        require_positive_int('depth', self.depth)
        require_bool('goal_places', self.goal_places)
        if self.beam_width is not None:
            require_positive_int('beam_width', self.beam_width)
        require_number('gamma', self.gamma, low=0.0, high=1.0, low_open=True)
        require_positive_float('value_constant', self.value_constant)
        for name in ('height_weight', 'prior_weight', 'overshoot_penalty',
                     'overshoot_tolerance_m'):
            require_nonnegative_float(name, getattr(self, name))
        if self.max_batch is not None:
            require_positive_int('max_batch', self.max_batch)
        self.proposal  # validates k, alpha, top_n and rng_seed

    @property
    def proposal(self) -> ProposalConfig:
        return ProposalConfig(k=self.k, alpha=self.alpha, top_n=self.top_n,
                              rng_seed=self.rng_seed,
                              min_separation_px=self.min_separation_px,
                              refine_rotation=self.refine_rotation)

    def full_tree_counts(self) -> Tuple[int, int]:
        """(GCTN, VF) evaluations of a tree where every node gets all k proposals."""
        return (sum(self.k ** d for d in range(self.depth)),
                sum(self.k ** d for d in range(1, self.depth + 1)))


@dataclass(frozen=True)
class SearchResult:
    """The outcome of one search.

    action: the first action on the path to the best node; imagined_next: its imagined
    next observation (4, H, W); value and best_depth: the best node's value and depth;
    plan: the actions from the root to the best node; num_rotations: GCTN's R, the
    number of rotation bins the actions' rotation_index counts in. root_proposals and root_values:
    the depth-1 actions and the best value found below each. nodes_expanded counts the
    nodes whose children were proposed (each took one GCTN evaluation, so it equals
    gctn_evaluations here); vf_evaluations counts the nodes created (all were scored).
    """

    action: ProposedAction
    imagined_next: torch.Tensor
    value: float
    best_depth: int
    plan: Tuple[ProposedAction, ...]
    num_rotations: int
    root_proposals: Tuple[ProposedAction, ...]
    root_values: Tuple[float, ...]
    nodes_expanded: int
    gctn_evaluations: int
    vf_evaluations: int

    @property
    def pick_px(self) -> Tuple[int, int]:
        return self.action.pick_px

    @property
    def place_px(self) -> Tuple[int, int]:
        return self.action.place_px

    @property
    def rotation_index(self) -> int:
        return self.action.rotation_index


def observation_l1(observations: torch.Tensor, goal: torch.Tensor,
                   height_weight: float = 1.0) -> torch.Tensor:
    """L1 of the node value: mean absolute difference over the whole image (normalised
    units, background included, as in the paper), the height channel weighted
    `height_weight` times each colour channel: (3 * L1_colour + w * L1_height) / (3 + w),
    the form of the foresight model's loss. height_weight 1 is the plain mean of the four.

    observations (..., 4, H, W), goal (4, H, W) -> (...) float64.
    """
    difference = (observations.double() - goal.double()).abs()  # (..., 4, H, W)
    per_channel = difference.mean(dim=(-2, -1))  # (..., 4)
    return (per_channel[..., :3].sum(dim=-1) + height_weight * per_channel[..., 3]) \
        / (3.0 + height_weight)


def node_value(l1: torch.Tensor, depth: int, config: SearchConfig) -> torch.Tensor:
    """V = gamma^(depth - 1) * (C - L1) for nodes at `depth` >= 1."""
    return config.gamma ** (depth - 1) * (config.value_constant - l1)


def action_log_prior(action: ProposedAction, best: ProposedAction) -> float:
    """log(Q(action) / Q(best)) <= 0: how much less GCTN rates `action` than the best
    proposal of the same node (`best`, GCTN's argmax, the first proposal)."""
    if not best.value > 0.0 or not action.value > 0.0:
        raise ValueError(f'proposal values must be positive, got {action.value} and '
                         f'{best.value}')
    return min(0.0, math.log(action.value / best.value))


def block_half_px(pixel_size_m: float) -> int:
    """Half a block's side in pixels of `pixel_size_m` (at least 1): the footprint square
    about a place pixel is 2 * half + 1 pixels wide."""
    return max(1, int(round(0.5 * BLOCK_SIZE_M / pixel_size_m)))


def place_overshoot_m(parents: torch.Tensor, goal: torch.Tensor,
                      place_px: Sequence[Tuple[int, int]], pixel_size_m: float) -> torch.Tensor:
    """How far above the goal each placed block's top would be, in metres (M,), for
    placing a block at place_px[i] on parents[i] (M, 4, H, W) towards goal (4, H, W), all
    normalised. The block rests on the upper quartile of the parent's heights under its
    footprint (a square of the block's side about the place pixel, so that a neighbour's
    edge does not lift it, a block it half covers does); the goal's height there is the
    median of the 3 x 3 pixels at the place."""
    height, goal_height = tensor_heights_m(parents), tensor_heights_m(goal)
    half = block_half_px(pixel_size_m)
    # Pixels beyond the grid are NaN and left out of the quantile and the median.
    padded = torch.nn.functional.pad(height, (half, half, half, half), value=math.nan)
    padded_goal = torch.nn.functional.pad(goal_height, (1, 1, 1, 1), value=math.nan)
    side = 2 * half + 1
    footprints = torch.stack([padded[index, row:row + side, col:col + side].reshape(-1)
                              for index, (row, col) in enumerate(place_px)])
    targets = torch.stack([padded_goal[row:row + 3, col:col + 3].reshape(-1)
                           for row, col in place_px])
    support = torch.nanquantile(footprints, 0.75, dim=1)
    return support + BLOCK_SIZE_M - torch.nanmedian(targets, dim=1).values


# A goal place needs at least this share of its block-sized footprint lacking a block.
GOAL_PLACE_MIN_COVER = 0.75


def goal_place_pixels(observations: torch.Tensor, goal: torch.Tensor, pixel_size_m: float,
                      min_cover: float = GOAL_PLACE_MIN_COVER
                      ) -> List[Optional[Tuple[int, int]]]:
    """For each of observations (B, 4, H, W) towards goal (4, H, W), both normalised, the
    centre (row, col) of the block-sized square whose pixels most often stand at least half
    a block below the goal (ties to the larger mean shortfall, then the first pixel), or
    None where under `min_cover` of the best square's pixels do: where a block is missing.

    GCTN only proposes places like those it was trained on; this one is read off the goal,
    so it exists on structures of any height (a fourth block on a tower of three)."""
    shortfall = tensor_heights_m(goal)[None] - tensor_heights_m(observations)  # (B, H, W)
    half = block_half_px(pixel_size_m)
    pooled = torch.nn.functional.avg_pool2d(
        torch.stack([(shortfall > 0.5 * BLOCK_SIZE_M).double(),
                     shortfall.clamp(0.0, BLOCK_SIZE_M) / BLOCK_SIZE_M], dim=1),
        2 * half + 1, stride=1, padding=half, count_include_pad=True)  # (B, 2, H, W)
    cover = pooled[:, 0]
    score = (cover + 1e-3 * pooled[:, 1]).flatten(1)
    best = score.argmax(dim=1).tolist()
    width = observations.shape[-1]
    return [(flat // width, flat % width) if float(cover[b].flatten()[flat]) >= min_cover
            else None for b, flat in enumerate(best)]


def goal_place_action(q_place: Sequence, place_px: Tuple[int, int],
                      best: ProposedAction, refine_rotation: bool) -> ProposedAction:
    """The goal place as a proposal: the pick of `best` (GCTN's), GCTN's best rotation at
    `place_px` from q_place (H, W, R)."""
    values = q_place[place_px[0], place_px[1]]
    rotation = int(values.argmax())
    return ProposedAction(pick_px=best.pick_px, place_px=tuple(place_px),
                          rotation_index=rotation, value=float(values[rotation]),
                          rotation_offset=rotation_offset(values, rotation)
                          if refine_rotation else 0.0)


def _all_overshoot(parent: torch.Tensor, goal: torch.Tensor,
                   proposed: Sequence[ProposedAction], config: 'SearchConfig',
                   pixel_size_m: float) -> bool:
    """Whether every proposal would put its block's top more than the overshoot tolerance
    above the goal (place_overshoot_m): GCTN offers no place that builds the goal."""
    overshoot = place_overshoot_m(parent[None].expand(len(proposed), -1, -1, -1), goal,
                                  [a.place_px for a in proposed], pixel_size_m)
    return bool((overshoot > config.overshoot_tolerance_m).all())


def _check_pair(observation: torch.Tensor, goal: torch.Tensor) -> None:
    for name, tensor in (('observation', observation), ('goal', goal)):
        if not isinstance(tensor, torch.Tensor) or tensor.ndim != 3 or tensor.shape[0] != 4:
            shape = tuple(tensor.shape) if isinstance(tensor, torch.Tensor) else type(tensor)
            raise ValueError(f'{name} must be a (4, H, W) tensor, got {shape}')
        if not torch.isfinite(tensor).all():
            raise ValueError(f'{name} holds non-finite values')
    if observation.shape != goal.shape:
        raise ValueError(f'observation {tuple(observation.shape)} and goal '
                         f'{tuple(goal.shape)} differ in shape')


def goal_conditioned(gctn: ActionValueModel, goal: torch.Tensor
                     ) -> Callable[[torch.Tensor], Tuple[torch.Tensor, torch.Tensor]]:
    """gctn.predict(obs, goal) as a function of obs (B, 4, H, W) for one goal (4, H, W):
    the model's own conditioned_on(goal) where it has one, else predict with the goal
    repeated over the batch."""
    conditioned_on = getattr(gctn, 'conditioned_on', None)
    if callable(conditioned_on):
        return conditioned_on(goal)
    return lambda obs: gctn.predict(obs, goal[None].expand(len(obs), -1, -1, -1))


def _gctn_maps(predict: Callable[[torch.Tensor], Tuple[torch.Tensor, torch.Tensor]],
               obs: torch.Tensor):
    """GCTN (`predict`, see goal_conditioned) on a batch, with its outputs checked;
    returns numpy (B, H, W), (B, H, W, R)."""
    batch, _, height, width = obs.shape
    q_pick, q_place = predict(obs)
    if tuple(q_pick.shape) != (batch, height, width) or q_place.ndim != 4 \
            or tuple(q_place.shape[:3]) != (batch, height, width):
        raise ValueError(f'GCTN returned q_pick {tuple(q_pick.shape)} and q_place '
                         f'{tuple(q_place.shape)} for a batch of {batch} ({height} x {width}) '
                         f'observations; expected (B, H, W) and (B, H, W, R)')
    return q_pick.detach().cpu().numpy(), q_place.detach().cpu().numpy()


def _foresight(foresight: ForesightModel, obs: torch.Tensor,
               actions: Sequence[ProposedAction], num_rotations: int) -> torch.Tensor:
    """Imagined next observations (B, 4, H, W) of applying actions[i] to obs[i]."""
    device = obs.device
    pick = torch.tensor([a.pick_px for a in actions], dtype=torch.long, device=device)
    place = torch.tensor([a.place_px for a in actions], dtype=torch.long, device=device)
    dtheta = torch.tensor([rotation_bin_to_radians(a.rotation_index, num_rotations)
                           for a in actions], dtype=obs.dtype, device=device)
    imagined = foresight.predict(obs, pick, place, dtheta)
    if tuple(imagined.shape) != tuple(obs.shape):
        raise ValueError(f'the foresight model returned {tuple(imagined.shape)} for a batch '
                         f'of {tuple(obs.shape)}')
    return imagined


def _in_chunks(function: Callable, count: int, max_batch: Optional[int]) -> List:
    """function(start, stop) over [0, count) in chunks of at most max_batch (None: one)."""
    step = count if max_batch is None else max_batch
    return [function(start, min(start + step, count)) for start in range(0, count, step)]


@dataclass
class _Best:
    value: float
    depth: int
    path: Tuple[ProposedAction, ...]
    root_index: int


def _result(best: _Best, num_rotations: int, root_proposals, root_values, first_children,
            expanded: int, vf: int) -> SearchResult:
    return SearchResult(action=best.path[0], imagined_next=first_children[best.root_index],
                        value=best.value, best_depth=best.depth, plan=best.path,
                        num_rotations=num_rotations,
                        root_proposals=tuple(root_proposals), root_values=tuple(root_values),
                        nodes_expanded=expanded, gctn_evaluations=expanded, vf_evaluations=vf)


def _beam(values: List[float], width: Optional[int]) -> Optional[List[int]]:
    """Indices of the `width` highest values in breadth-first order (ties to the first);
    None when every node is kept."""
    if width is None or width >= len(values):
        return None
    ranked = sorted(range(len(values)), key=lambda i: (-values[i], i))
    return sorted(ranked[:width])


def search(gctn: ActionValueModel, foresight: ForesightModel, observation: torch.Tensor,
           goal: torch.Tensor, config: SearchConfig = SearchConfig(),
           pixel_size_m: Optional[float] = None) -> SearchResult:
    """Batched tree search from `observation` (4, H, W) towards `goal` (4, H, W);
    `pixel_size_m`, the grid's, is needed when `config.overshoot_penalty` or
    `config.goal_places` is on."""
    if (config.overshoot_penalty > 0 or config.goal_places) \
            and not (pixel_size_m and pixel_size_m > 0):
        raise ValueError('an overshoot_penalty or goal_places needs the pixel size of the grid')
    _check_pair(observation, goal)
    proposal_config = config.proposal
    frontier = observation[None]  # (B, 4, H, W), B = nodes of the current depth
    frontier_paths: List[Tuple[ProposedAction, ...]] = [()]
    frontier_roots: List[int] = [0]
    frontier_priors: List[float] = [0.0]  # sum of the log priors along each path
    frontier_penalties: List[float] = [0.0]  # overshoot penalties along each path
    best: Optional[_Best] = None
    root_proposals: List[ProposedAction] = []
    root_values: List[float] = []
    first_children = None
    expanded = vf_evaluations = 0
    with torch.inference_mode():
        predict = goal_conditioned(gctn, goal)
        for depth in range(1, config.depth + 1):
            maps = _in_chunks(lambda a, b: _gctn_maps(predict, frontier[a:b]),
                              len(frontier), config.max_batch)
            expanded += len(frontier)
            parents: List[int] = []
            actions: List[ProposedAction] = []
            priors: List[float] = []
            num_rotations = maps[0][1].shape[-1]
            goal_pixels = goal_place_pixels(frontier, goal, pixel_size_m) \
                if config.goal_places else [None] * len(frontier)
            node = 0
            for q_pick, q_place in maps:
                for b in range(len(q_pick)):
                    proposed = propose_with_config(q_pick[b], q_place[b], proposal_config)
                    log_priors = [action_log_prior(a, proposed[0]) for a in proposed]
                    extra = None if goal_pixels[node] is None \
                        or not _all_overshoot(frontier[node], goal, proposed, config,
                                              pixel_size_m) \
                        else goal_place_action(q_place[b], goal_pixels[node], proposed[0],
                                               config.refine_rotation)
                    if extra is not None:
                        proposed = proposed + [extra]
                        log_priors.append(max(math.log(config.alpha),
                                              action_log_prior(extra, proposed[0])))
                    actions.extend(proposed)
                    parents.extend([node] * len(proposed))
                    priors.extend(frontier_priors[node] + log_prior for log_prior in log_priors)
                    node += 1
            parent_index = torch.tensor(parents, dtype=torch.long, device=frontier.device)
            children = torch.cat(_in_chunks(
                lambda a, b: _foresight(foresight, frontier[parent_index[a:b]], actions[a:b],
                                        num_rotations),
                len(actions), config.max_batch))  # (M, 4, H, W)
            vf_evaluations += len(actions)
            penalties = [frontier_penalties[p] for p in parents]
            if config.overshoot_penalty > 0:
                overshoot = place_overshoot_m(frontier[parent_index], goal,
                                              [a.place_px for a in actions], pixel_size_m)
                penalties = [penalty + config.overshoot_penalty
                             * float(over > config.overshoot_tolerance_m)
                             for penalty, over in zip(penalties, overshoot.tolist())]
            values = (node_value(observation_l1(children, goal, config.height_weight), depth,
                                 config)
                      + config.prior_weight * torch.tensor(priors, dtype=torch.float64)
                      - torch.tensor(penalties, dtype=torch.float64)).tolist()
            paths = [frontier_paths[p] + (a,) for p, a in zip(parents, actions)]
            roots = list(range(len(actions))) if depth == 1 else \
                [frontier_roots[p] for p in parents]
            if depth == 1:
                root_proposals, root_values = list(actions), list(values)
                first_children = children
            for value, path, root in zip(values, paths, roots):
                root_values[root] = max(root_values[root], value)
                if best is None or value > best.value:
                    best = _Best(value, depth, path, root)
            keep = _beam(values, config.beam_width)
            frontier = children if keep is None else children[keep]
            frontier_paths, frontier_roots, frontier_priors, frontier_penalties = (
                (paths, roots, priors, penalties) if keep is None else
                ([paths[i] for i in keep], [roots[i] for i in keep], [priors[i] for i in keep],
                 [penalties[i] for i in keep]))
    return _result(best, num_rotations, root_proposals, root_values, first_children, expanded,
                   vf_evaluations)


def search_unbatched(gctn: ActionValueModel, foresight: ForesightModel,
                     observation: torch.Tensor, goal: torch.Tensor,
                     config: SearchConfig = SearchConfig()) -> SearchResult:
    """The naive reference of `search`: depth-first, one node per model call.

    Every node is collected with its depth and the proposal ranks along its path; the
    best is the highest value, ties going to the lowest (depth, ranks), which is the
    breadth-first order `search` visits nodes in. It searches the full tree with the
    paper's value and the prior only: a `beam_width` or an `overshoot_penalty` is refused
    (ValueError).
    """
    if config.beam_width is not None:
        raise ValueError('search_unbatched searches the full tree; beam_width must be None, '
                         f'got {config.beam_width}')
    if config.overshoot_penalty or config.goal_places:
        raise ValueError('search_unbatched has neither the overshoot penalty nor goal places; '
                         f'overshoot_penalty must be 0 and goal_places False, got '
                         f'{config.overshoot_penalty} and {config.goal_places}')
    _check_pair(observation, goal)
    proposal_config = config.proposal
    nodes = []  # (value, depth, ranks, path, imagined observation)
    counts = {'gctn': 0, 'vf': 0, 'rotations': 0}

    def expand(obs: torch.Tensor, depth: int, ranks: Tuple[int, ...],
               path: Tuple[ProposedAction, ...], path_prior: float) -> None:
        q_pick, q_place = _gctn_maps(
            lambda batch: gctn.predict(batch, goal[None].expand(len(batch), -1, -1, -1)),
            obs[None])
        counts['gctn'] += 1
        counts['rotations'] = q_place.shape[-1]
        proposed = propose_with_config(q_pick[0], q_place[0], proposal_config)
        for rank, action in enumerate(proposed):
            child = _foresight(foresight, obs[None], [action], q_place.shape[-1])[0]
            counts['vf'] += 1
            l1 = observation_l1(child[None], goal, config.height_weight)
            prior = path_prior + action_log_prior(action, proposed[0])
            value = float(node_value(l1, depth, config)[0]) + config.prior_weight * prior
            nodes.append((value, depth, ranks + (rank,), path + (action,), child))
            if depth < config.depth:
                expand(child, depth + 1, ranks + (rank,), path + (action,), prior)

    with torch.inference_mode():
        expand(observation, 1, (), (), 0.0)
    value, depth, ranks, path, _ = min(nodes, key=lambda n: (-n[0], n[1], n[2]))
    first = [n for n in nodes if n[1] == 1]
    root_values = [max(n[0] for n in nodes if n[2][0] == root[2][0]) for root in first]
    best = _Best(value, depth, path, ranks[0])
    return _result(best, counts['rotations'], [n[3][0] for n in first], root_values,
                   [n[4] for n in first], counts['gctn'], counts['vf'])
