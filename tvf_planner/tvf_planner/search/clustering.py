"""K-means of the proposals' place pixels (`proposals.propose_actions`).

`kmeans_labels(points, k, seed)` gives the labels that scikit-learn's
`KMeans(n_clusters=k, n_init=10, random_state=seed).fit_predict(points)` gives (version
1.9, one thread): k-means++ seeding with 2 + log(k) local trials, Lloyd iterations until
the labels stop changing or the centres move less than 1e-4 of the points' variance, the
run of least inertia kept, in the same floating-point operations in the same order (the
Lloyd distances through the same BLAS call, sums accumulated point by point), so the
planner's decisions do not change. On the at most 100 points of one call, scikit-learn
spends about 10 ms on input checks and dispatch around about a millisecond of arithmetic;
TVF-Large clusters 5 times a step. `tests/tvf_planner/test_clustering.py` compares the two
on random and on symmetric point sets.
"""

import math
from typing import Optional

import numpy as np
from scipy.linalg.blas import dgemm

N_INIT = 10
MAX_ITER = 300
RELATIVE_TOLERANCE = 1e-4


def kmeans_labels(points, n_clusters: int, seed: int = 0, n_init: int = N_INIT) -> np.ndarray:
    """(N,) int32 cluster labels of the (N, D) `points` in `n_clusters` clusters (module
    docstring); ValueError for fewer points than clusters or non-finite points."""
    data = np.array(points, dtype=np.float64, order='C')
    if data.ndim != 2 or data.shape[0] == 0:
        raise ValueError(f'points must be a non-empty (N, D) array, got shape {data.shape}')
    if not (isinstance(n_clusters, int) and 1 <= n_clusters <= data.shape[0]):
        raise ValueError(f'n_clusters must be an int in [1, {data.shape[0]}], got '
                         f'{n_clusters!r}')
    if not np.all(np.isfinite(data)):
        raise ValueError('points hold non-finite values')
    tolerance = float(np.mean(np.var(data, axis=0))) * RELATIVE_TOLERANCE
    data -= data.mean(axis=0)
    squared_norms = np.einsum('ij,ij->i', data, data)
    data_t = data.T
    weights = np.ones(data.shape[0], dtype=np.float64)
    rng = np.random.RandomState(seed)
    best_labels: Optional[np.ndarray] = None
    best_inertia = math.inf
    for _ in range(n_init):
        centres = _kmeans_plusplus(data, n_clusters, squared_norms, weights, rng)
        labels, inertia = _lloyd(data, data_t, centres, tolerance)
        if best_labels is None or (inertia < best_inertia
                                   and not _same_clustering(labels, best_labels, n_clusters)):
            best_labels, best_inertia = labels, inertia
    return best_labels


def _squared_distances(a: np.ndarray, data: np.ndarray, data_norms: np.ndarray) -> np.ndarray:
    """(len(a), N) squared distances as -2 a.data^T + |a|^2 + |data|^2, clipped at 0."""
    distances = -2 * (a @ data.T)
    distances += np.einsum('ij,ij->i', a, a)[:, None]
    distances += data_norms.reshape(1, -1)
    np.maximum(distances, 0, out=distances)
    return distances


def _kmeans_plusplus(data, n_clusters, squared_norms, weights, rng) -> np.ndarray:
    n_points, n_features = data.shape
    centres = np.empty((n_clusters, n_features), dtype=np.float64)
    trials = 2 + int(np.log(n_clusters))
    first = rng.choice(n_points, p=weights / weights.sum())
    centres[0] = data[first]
    closest = _squared_distances(centres[0, np.newaxis], data, squared_norms)
    potential = closest @ weights
    for index in range(1, n_clusters):
        draws = rng.uniform(size=trials) * potential
        candidates = np.searchsorted(np.cumsum(weights * closest), draws)
        np.clip(candidates, None, closest.size - 1, out=candidates)
        distances = _squared_distances(data[candidates], data, squared_norms)
        np.minimum(closest, distances, out=distances)
        potentials = distances @ weights.reshape(-1, 1)
        best = np.argmin(potentials)
        potential = potentials[best]
        closest = distances[best]
        centres[index] = data[candidates[best]]
    return centres


def _assign(data_t: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Each point's nearest centre, the first on a tie, from |c|^2 - 2 x.c computed by
    the BLAS call scikit-learn makes (a row-major gemm with alpha -2 and beta 1);
    `data_t` is the (D, N) transpose of the points."""
    centre_norms = np.einsum('ij,ij->i', centres, centres)
    partial = np.empty((len(centres), data_t.shape[1]), dtype=np.float64, order='F')
    partial[...] = centre_norms[:, None]
    partial = dgemm(-2.0, centres.T, data_t, beta=1.0, c=partial, trans_a=1, overwrite_c=1)
    return partial.argmin(axis=0)


def _update_centres(data: np.ndarray, labels: np.ndarray, centres_old: np.ndarray
                    ) -> np.ndarray:
    """The means of the clusters (sums accumulated point by point, then scaled by the
    reciprocal of the count), an empty cluster given the point farthest from its centre,
    as scikit-learn does for unit weights."""
    n_clusters, n_features = centres_old.shape
    sums = np.empty((n_clusters, n_features), dtype=np.float64)
    for k in range(n_features):
        sums[:, k] = np.bincount(labels, weights=data[:, k], minlength=n_clusters)
    counts = np.bincount(labels, minlength=n_clusters).astype(np.float64)
    if counts.all():
        sums *= (1.0 / counts)[:, None]
        return sums
    empty = np.flatnonzero(counts == 0)
    distances = ((data - centres_old[labels]) ** 2).sum(axis=1)
    if np.max(distances) != 0:
        farthest = np.argpartition(distances, -len(empty))[:-len(empty) - 1:-1]
        for cluster, point in zip(empty, farthest):
            old = labels[point]
            sums[old] -= data[point]
            sums[cluster] = data[point]
            counts[cluster] = 1.0
            counts[old] -= 1.0
    heaviest = int(np.argmax(counts))
    for cluster in range(n_clusters):
        if counts[cluster] > 0:
            sums[cluster] *= 1.0 / counts[cluster]
        else:
            sums[cluster] = sums[heaviest]
    return sums


def _squared_norms_in_order(difference: np.ndarray) -> np.ndarray:
    """Row-wise sums of squares accumulated feature by feature, left to right."""
    total = difference[:, 0] * difference[:, 0]
    for k in range(1, difference.shape[1]):
        total += difference[:, k] * difference[:, k]
    return total


def _lloyd(data: np.ndarray, data_t: np.ndarray, centres: np.ndarray, tolerance: float):
    labels_old = None
    converged = False
    for _ in range(MAX_ITER):
        labels = _assign(data_t, centres)
        centres_new = _update_centres(data, labels, centres)
        shift_squared = _squared_norms_in_order(centres_new - centres)
        centres = centres_new
        if labels_old is not None and np.array_equal(labels, labels_old):
            converged = True
            break
        if (np.sqrt(shift_squared) ** 2).sum() <= tolerance:
            break
        labels_old = labels
    if not converged:
        labels = _assign(data_t, centres)
    inertia = np.cumsum(_squared_norms_in_order(data - centres[labels]))[-1]
    return labels, float(inertia)


def _same_clustering(labels: np.ndarray, other: np.ndarray, n_clusters: int) -> bool:
    """Whether two labellings are the same up to a renaming of the labels."""
    mapping = [-1] * n_clusters
    for a, b in zip(labels.tolist(), other.tolist()):
        if mapping[a] == -1:
            mapping[a] = b
        elif mapping[a] != b:
            return False
    return True
