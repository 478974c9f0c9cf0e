"""The reference K-nearest-neighbour search: exact, ties by index, clear errors."""

import numpy as np
import pytest

from biosteer.neighbours import communication_groups, knn, spatial_clusters


def brute_force(p, k):
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    out = []
    for i in range(len(p)):
        cand = sorted((d2[i, j], j) for j in range(len(p)) if j != i)
        out.append([j for _, j in cand[:k]])
    return np.array(out)


@pytest.mark.parametrize("k", [1, 2, 3, 4, 7, 8, 15])
def test_lattice_with_many_ties(k):
    g = np.stack(np.meshgrid(np.arange(6.0), np.arange(6.0)), -1).reshape(-1, 2)
    np.testing.assert_array_equal(knn(g, k)[0], brute_force(g, k))


@pytest.mark.parametrize("d", [2, 3])
def test_random_and_collinear(d, rng):
    p = rng.normal(size=(300, d))
    np.testing.assert_array_equal(knn(p, 7)[0], brute_force(p, 7))
    line = np.zeros((40, d))
    line[:, 0] = np.arange(40.0)
    np.testing.assert_array_equal(knn(line, 3)[0], brute_force(line, 3))


def test_collocated_agents_never_list_themselves():
    p = np.zeros((5, 2))
    idx, dist = knn(p, 4)
    assert all(i not in row for i, row in enumerate(idx))
    np.testing.assert_array_equal(idx[0], [1, 2, 3, 4])
    assert np.all(dist == 0)


@pytest.mark.parametrize(
    ("n", "k", "message"),
    [(5, 5, "between 1 and n_agents - 1 = 4"), (5, 0, "between 1"), (1, 1, "at least 2")],
)
def test_bad_k_and_n_are_errors(n, k, message):
    with pytest.raises(ValueError, match=message):
        knn(np.zeros((n, 2)) + np.arange(n)[:, None], k)


def test_groups_are_canonical():
    nb = np.array([[3], [2], [1], [0], [-1]])
    np.testing.assert_array_equal(communication_groups(nb), [0, 1, 1, 0, 2])
    pos = np.array([[0.0, 0], [0.1, 0], [5, 5], [5.1, 5]])
    np.testing.assert_array_equal(spatial_clusters(pos, 0.2), [0, 0, 1, 1])


@pytest.mark.parametrize("n", [5, 64, 65, 500])
def test_small_and_large_graph_searches_agree(n, rng):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nb = rng.integers(-1, n, size=(n, 1))
    groups = communication_groups(nb)
    keep = nb.ravel() >= 0
    graph = coo_matrix((np.ones(keep.sum()), (np.arange(n)[keep], nb.ravel()[keep])), (n, n))
    count, labels = connected_components(graph, directed=True, connection="weak")
    assert groups.max() + 1 == count
    # same partition, and labels numbered by each group's lowest agent index
    for g in range(count):
        members = np.nonzero(groups == g)[0]
        assert len(set(labels[members])) == 1
        assert (labels == labels[members[0]]).sum() == len(members)
    firsts = [np.nonzero(groups == g)[0][0] for g in range(count)]
    assert firsts == sorted(firsts)
