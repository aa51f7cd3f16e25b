"""The proposals' K-means gives scikit-learn's KMeans labels, on the point sets it sees."""

import warnings

import numpy as np
import pytest
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from tvf_planner.search.clustering import kmeans_labels


def sklearn_labels(points, k, seed):
    with warnings.catch_warnings(), threadpool_limits(limits=1):
        warnings.simplefilter('ignore')  # ConvergenceWarning on duplicate points
        return KMeans(n_clusters=k, n_init=10, random_state=seed).fit_predict(points)


def point_sets(rng, count):
    """Pixel clouds like the proposals' (scattered, in blobs), symmetric grids whose
    points tie between centres, and lines with duplicates that leave clusters empty."""
    for index in range(count):
        n, k = int(rng.integers(3, 101)), int(rng.integers(2, 4))
        kind = index % 4
        if kind == 0:
            points = rng.integers(0, 160, size=(n, 2))
        elif kind == 1:
            centres = rng.integers(0, 160, size=(k + 1, 2))
            points = centres[rng.integers(0, k + 1, n)] + rng.integers(-4, 5, size=(n, 2))
        elif kind == 2:
            side = int(rng.integers(2, 8))
            grid = np.array([(i, j) for i in range(side) for j in range(side)])
            points = grid[:max(k, min(len(grid), n))]
        else:
            points = np.stack([rng.integers(0, 6, n), np.zeros(n, dtype=int)], axis=1)
        yield points.astype(np.float64), k, int(rng.integers(0, 3))


def test_labels_are_scikit_learns_on_random_symmetric_and_duplicate_points():
    differing = [(len(points), k, seed)
                 for points, k, seed in point_sets(np.random.default_rng(7), 400)
                 if not np.array_equal(kmeans_labels(points, k, seed=seed),
                                       sklearn_labels(points, k, seed))]
    assert differing == []


def test_the_seed_decides_and_repeats():
    points = np.random.default_rng(3).integers(0, 50, size=(60, 2)).astype(np.float64)
    first = kmeans_labels(points, 3, seed=0)
    assert np.array_equal(first, kmeans_labels(points, 3, seed=0))
    assert len(set(first.tolist())) == 3


@pytest.mark.parametrize('points, k, message', [
    (np.zeros((0, 2)), 2, 'non-empty'),
    (np.zeros(5), 2, 'non-empty'),
    (np.zeros((2, 2)), 3, 'n_clusters'),
    (np.zeros((4, 2)), 0, 'n_clusters'),
    (np.array([[0.0, 1.0], [np.nan, 2.0], [3.0, 4.0]]), 2, 'non-finite'),
])
def test_bad_inputs_are_refused(points, k, message):
    with pytest.raises(ValueError, match=message):
        kmeans_labels(points, k)
