"""Multi-modal action proposal (the paper's Algorithm 1) from GCTN's action-value maps.

GCTN gives one pick map Q_pick (H, W) and, for the argmax pick, one place map
Q_place (H, W, R) over R rotation bins. GCTN itself executes the single argmax of each.
TVF instead proposes K place actions, one per mode of Q_place:

1. Q~(u, v) = max over rotations of Q_place, and theta~(u, v) its argmax bin;
2. keep the pixels with Q~ > alpha * max(Q_place);
3. keep the top N of those by Q~;
4. K-means (on the pixel coordinates; `clustering.kmeans_labels`) splits them into K
   clusters;
5. each cluster's best pixel under Q~, with its best rotation theta~, is one place
   proposal, paired with the single argmax pick.

6. optionally (`min_separation_px` > 0, not in the paper), a proposal closer than that to
   a better one is dropped: it is the same mode of Q_place that K-means cut in two, and
   its best pixel is only the mode's flank, a worse version of the better proposal.

When fewer than K pixels survive steps 2-3, every surviving pixel is its own cluster and
fewer than K proposals come back (a sharply peaked Q_place has a single mode, and
inventing others would only add noise). The proposals are distinct place pixels, sorted
by Q~ from best to worst, so the first is always GCTN's own argmax action.

Rotation bin r of R means the block turns by 2 pi r / R between pick and place
(`rotation_bin_to_radians`, the one place that conversion is written).
"""

from dataclasses import dataclass
import math
from typing import List, Tuple

import numpy as np

from tvf_perception.validation import (require_bool, require_nonnegative_float,
                                       require_positive_int)
from tvf_perception.workspace import wrap_angle
from tvf_planner.search.clustering import kmeans_labels

# The executed place yaw adds the sub-bin peak of GCTN's rotation values (rotation_offset):
# the default of every policy, chosen on validation seeds (docs/results.md).
REFINE_ROTATION = True


@dataclass(frozen=True)
class ProposalConfig:
    """Parameters of the multi-modal proposal, with the paper's defaults.

    k: number of clusters, i.e. place proposals per node (K; TVF-Small 2, TVF-Large 3).
    alpha: keep place pixels whose value exceeds alpha * the map's maximum, in (0, 1).
    top_n: at most this many of the kept pixels (the best ones) are clustered (N).
    rng_seed: the K-means seed (clustering.kmeans_labels), so that proposals are
        deterministic.
    min_separation_px: a cluster's place pixel closer than this (Euclidean, pixels) to a
        better proposal's is dropped (step 6); 0, the default, keeps every cluster.
    refine_rotation: each proposal carries the sub-bin peak of its rotation
        (`rotation_offset`), which its world place yaw adds (REFINE_ROTATION, the default:
        on); False is the paper's bin centre.
    """

    k: int = 3
    alpha: float = 0.01
    top_n: int = 100
    rng_seed: int = 0
    min_separation_px: float = 0.0
    refine_rotation: bool = REFINE_ROTATION

    def __post_init__(self):
        require_positive_int('k', self.k)
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f'alpha must lie in (0, 1), got {self.alpha!r}')
        require_positive_int('top_n', self.top_n)
        if self.top_n < self.k:
            raise ValueError(f'top_n ({self.top_n}) must be >= k ({self.k}): fewer clustered '
                             f'pixels than clusters')
        require_positive_int('rng_seed', self.rng_seed, minimum=0)
        require_nonnegative_float('min_separation_px', self.min_separation_px)
        require_bool('refine_rotation', self.refine_rotation)


@dataclass(frozen=True)
class ProposedAction:
    """One proposed pick-and-place in pixels: pick and place (row, col), the place rotation
    bin, and `value` = Q_place at (place pixel, rotation bin)."""

    pick_px: Tuple[int, int]
    place_px: Tuple[int, int]
    rotation_index: int
    value: float
    # The peak of Q_place between the bins around rotation_index, in bins within
    # [-0.5, 0.5] (`rotation_offset`); 0 unless the proposal was asked to refine it.
    rotation_offset: float = 0.0


def rotation_bin_to_radians(rotation_index: int, num_rotations: int,
                            offset_bins: float = 0.0) -> float:
    """The place rotation of bin `rotation_index` out of `num_rotations`, moved by
    `offset_bins` (a ProposedAction's rotation_offset), in [-pi, pi)."""
    if num_rotations < 1 or not 0 <= rotation_index < num_rotations:
        raise ValueError(f'rotation bin {rotation_index} is not in 0..{num_rotations - 1}')
    return float(wrap_angle(2.0 * math.pi * (rotation_index + offset_bins) / num_rotations))


def rotation_offset(place_values: np.ndarray, rotation_index: int) -> float:
    """Where Q_place peaks between the rotation bins around `rotation_index`, in bins:
    the vertex of the parabola through the log-values of bins rotation_index - 1,
    rotation_index and rotation_index + 1 (a full turn wraps), in [-0.5, 0.5]; 0 unless
    rotation_index is a peak of the three (the argmax at a pixel always is) and they bend
    down. place_values: (R,) the non-negative Q_place of one pixel.

    The bins are 10 degrees apart and a block counts as placed within 15 degrees, so the
    argmax alone leaves up to 5 degrees of error before GCTN's own; the neighbours' values,
    already computed, say on which side of the bin the place is best."""
    values = np.asarray(place_values, dtype=np.float64)
    rotations = values.shape[0]
    if rotations < 3:
        return 0.0
    tiny = np.finfo(np.float64).tiny
    left, centre, right = np.log(np.maximum(
        values[[(rotation_index - 1) % rotations, rotation_index,
                (rotation_index + 1) % rotations]], tiny))
    bend = left - 2.0 * centre + right
    if not (bend < 0.0 and centre >= left and centre >= right):
        return 0.0
    return float(np.clip(0.5 * (left - right) / bend, -0.5, 0.5))


def _as_float(values) -> np.ndarray:
    """values as a float32 or float64 array: float32 maps (GCTN's) stay float32, since
    converting them to float64 is exact and keeps their order, so their maxima, argmaxima
    and comparisons are those of the float64 copy, for the cost of none."""
    array = np.asarray(values)
    return array if array.dtype in (np.float32, np.float64) else array.astype(np.float64)


def _check_maps(q_pick: np.ndarray, q_place: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    q_pick = _as_float(q_pick)
    q_place = _as_float(q_place)
    if q_pick.ndim != 2 or q_pick.size == 0:
        raise ValueError(f'q_pick must be a non-empty (H, W) map, got shape {q_pick.shape}')
    if q_place.ndim != 3 or q_place.shape[:2] != q_pick.shape or q_place.shape[2] < 1:
        raise ValueError(f'q_place must be (H, W, R) with (H, W) = {q_pick.shape}, got '
                         f'shape {q_place.shape}')
    for name, values in (('q_pick', q_pick), ('q_place', q_place)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f'{name} holds non-finite values')
        if values.min() < 0.0:
            raise ValueError(f'{name} must be non-negative (probabilities), got minimum '
                             f'{float(values.min())}')
    if q_place.max() <= 0.0:
        raise ValueError('q_place is zero everywhere: no place action has any value')
    return q_pick, q_place


def _argmax_pixel(values: np.ndarray) -> Tuple[int, int]:
    row, col = np.unravel_index(int(np.argmax(values)), values.shape)
    return int(row), int(col)


def propose_actions(q_pick: np.ndarray, q_place: np.ndarray, k: int, alpha: float = 0.01,
                    top_n: int = 100, rng_seed: int = 0, min_separation_px: float = 0.0,
                    refine_rotation: bool = REFINE_ROTATION) -> List[ProposedAction]:
    """At most `k` distinct pick-and-place proposals from GCTN's maps (module docstring);
    with `refine_rotation` each carries its `rotation_offset`.

    q_pick: (H, W) non-negative; q_place: (H, W, R) non-negative, evaluated at the argmax
    pick. Returns the proposals sorted by value, best first; fewer than `k` when fewer
    than `k` place pixels pass the alpha threshold.
    """
    config = ProposalConfig(k=k, alpha=alpha, top_n=top_n, rng_seed=rng_seed,
                            min_separation_px=min_separation_px,
                            refine_rotation=refine_rotation)
    q_pick, q_place = _check_maps(q_pick, q_place)
    pick_px = _argmax_pixel(q_pick)
    best_value = q_place.max(axis=2).astype(np.float64)  # (H, W): Q~
    best_rotation = q_place.argmax(axis=2)  # (H, W): theta~
    flat_values = best_value.ravel()
    kept = np.flatnonzero(flat_values > config.alpha * float(q_place.max()))
    # Best first; ties go to the lower flat index (stable sort), so the order is fixed.
    kept = kept[np.argsort(-flat_values[kept], kind='stable')][:config.top_n]
    if len(kept) <= config.k:
        chosen = kept
    else:
        rows, cols = np.unravel_index(kept, best_value.shape)
        points = np.stack([rows, cols], axis=1).astype(np.float64)  # (N, 2)
        # Ten k-means++ restarts from a fixed seed, so one input gives one answer.
        labels = kmeans_labels(points, config.k, seed=config.rng_seed)
        # `kept` is sorted best first, so a cluster's first member is its best pixel.
        _, first_members = np.unique(labels, return_index=True)
        chosen = kept[np.sort(first_members)]
    if config.min_separation_px > 0 and len(chosen) > 1:
        chosen = _separated(chosen, best_value.shape, config.min_separation_px)
    proposals = []
    for flat in chosen:
        row, col = np.unravel_index(int(flat), best_value.shape)
        rotation = int(best_rotation[row, col])
        proposals.append(ProposedAction(
            pick_px=pick_px, place_px=(int(row), int(col)), rotation_index=rotation,
            value=float(best_value[row, col]),
            rotation_offset=rotation_offset(q_place[row, col], rotation)
            if refine_rotation else 0.0))
    return proposals


def _separated(chosen: np.ndarray, shape: Tuple[int, int], min_separation_px: float
               ) -> np.ndarray:
    """The flat pixels of `chosen` (best first) less those closer than
    `min_separation_px` to a better one that is kept."""
    pixels = np.stack(np.unravel_index(chosen, shape), axis=1).astype(np.float64)
    keep: List[int] = []
    for index, pixel in enumerate(pixels):
        if all(np.hypot(*(pixel - pixels[other])) >= min_separation_px for other in keep):
            keep.append(index)
    return chosen[keep]


def propose_with_config(q_pick: np.ndarray, q_place: np.ndarray,
                        config: ProposalConfig) -> List[ProposedAction]:
    """`propose_actions` with the parameters of `config`."""
    return propose_actions(q_pick, q_place, config.k, alpha=config.alpha, top_n=config.top_n,
                           rng_seed=config.rng_seed,
                           min_separation_px=config.min_separation_px,
                           refine_rotation=config.refine_rotation)


def argmax_action(q_pick: np.ndarray, q_place: np.ndarray,
                  refine_rotation: bool = REFINE_ROTATION) -> ProposedAction:
    """GCTN's own single action: the argmax pick and the argmax (place pixel, rotation).
    Ties go to the first in (row, col, rotation) order; this is also the first proposal
    of `propose_actions` (with the same `refine_rotation`)."""
    q_pick, q_place = _check_maps(q_pick, q_place)
    row, col, rotation = np.unravel_index(int(np.argmax(q_place)), q_place.shape)
    return ProposedAction(pick_px=_argmax_pixel(q_pick), place_px=(int(row), int(col)),
                          rotation_index=int(rotation),
                          value=float(q_place[row, col, rotation]),
                          rotation_offset=rotation_offset(q_place[row, col], int(rotation))
                          if refine_rotation else 0.0)
