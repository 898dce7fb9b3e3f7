"""Cell-list neighbour search against brute force: the same set of pairs, exactly.

Covers random clouds in 2D and 3D, query points outside the cloud, query radii larger than
the cell side, self exclusion, clustered clouds with far strays (enlarged cells), pairs at
exactly the radius (the search is strict), empty inputs and rows sorted by a key.
"""
import numpy as np
import pytest

from cpmpar.neighbours import CellGrid, neighbours


def brute(x, q, radius, self_idx=None):
    """Reference: list of sorted neighbour-index arrays, strict d^2 < r^2 (same arithmetic)."""
    d2 = ((q[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)
    rows = []
    for i in range(len(q)):
        m = d2[i] < radius * radius
        if self_idx is not None and self_idx[i] >= 0:
            m[self_idx[i]] = False
        rows.append(np.flatnonzero(m))
    return rows


def csr_rows(indptr, indices):
    return [indices[indptr[i]:indptr[i + 1]] for i in range(len(indptr) - 1)]


def assert_same_pairs(indptr, indices, ref):
    assert len(indptr) == len(ref) + 1
    assert indptr[0] == 0 and np.all(np.diff(indptr) >= 0)
    assert indptr[-1] == len(indices)
    rows = csr_rows(indptr, indices)
    got = {(i, int(j)) for i, r in enumerate(rows) for j in r}
    want = {(i, int(j)) for i, r in enumerate(ref) for j in r}
    assert got == want, f"{len(got - want)} extra pairs, {len(want - got)} missing pairs"
    # no duplicate within a row
    assert sum(len(r) for r in rows) == len(got)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_cloud_matches_brute_force(dim, seed):
    rng = np.random.default_rng(seed)
    n = 600 if dim == 2 else 900
    x = rng.uniform(0.0, 1.0, (n, dim)) * np.array([1.0, 0.6, 0.8][:dim])
    radius = 0.07 if dim == 2 else 0.12
    grid = CellGrid(x, radius)
    idx = np.arange(n)
    ip, ind = grid.query(x, radius, self_idx=idx)
    ref = brute(x, x, radius, idx)
    assert_same_pairs(ip, ind, ref)
    assert sum(len(r) for r in ref) > 5 * n  # the test is not vacuous
    # symmetric: j in N(i) <=> i in N(j)
    pairs = {(i, int(j)) for i, r in enumerate(csr_rows(ip, ind)) for j in r}
    assert all((j, i) in pairs for i, j in pairs)


@pytest.mark.parametrize("dim", [2, 3])
def test_query_points_outside_cloud_and_larger_radius(dim):
    rng = np.random.default_rng(10 + dim)
    x = rng.uniform(0.0, 1.0, (500, dim))
    grid = CellGrid(x, 0.1)
    # query points inside, near the bounding box (outside it) and far away
    q = np.concatenate([rng.uniform(-0.3, 1.3, (300, dim)),
                        np.full((3, dim), 50.0), np.full((3, dim), -50.0)])
    for r in (0.05, 0.1, 0.23, 0.41):   # smaller than, equal to and several times the cell
        ip, ind = grid.query(q, r)
        ref = brute(x, q, r)
        assert_same_pairs(ip, ind, ref)
        assert all(ip[i + 1] == ip[i] for i in range(300, 306))   # far points: empty rows
    outside = np.any((q[:300] < 0) | (q[:300] > 1), axis=1)
    ip, ind = grid.query(q[:300], 0.23)
    assert np.sum(np.diff(ip)[outside] > 0) > 20   # some outside points do have neighbours


def test_rows_sorted_by_key():
    rng = np.random.default_rng(5)
    n = 700
    x = rng.uniform(0.0, 1.0, (n, 2))
    key = rng.permutation(n).astype(np.int64) * 3 + 7     # arbitrary distinct keys
    grid = CellGrid(x, 0.08)
    idx = np.arange(n)
    ip, ind = grid.query(x, 0.08, self_idx=idx, key=key)
    assert_same_pairs(ip, ind, brute(x, x, 0.08, idx))
    for r in csr_rows(ip, ind):
        assert np.all(np.diff(key[r]) > 0)
    # the convenience wrapper: a subset of query particles, sorted by key
    sub = rng.choice(n, 100, replace=False)
    ip2, ind2 = neighbours(x, 0.08, query_idx=sub, key=key)
    assert_same_pairs(ip2, ind2, brute(x, x[sub], 0.08, sub))
    for r in csr_rows(ip2, ind2):
        assert np.all(np.diff(key[r]) > 0)


def test_rank_order_independence_of_sorted_rows():
    """Rows sorted by a global id list the same ids whatever the local particle order."""
    rng = np.random.default_rng(8)
    n = 400
    x = rng.uniform(0.0, 1.0, (n, 2))
    gid = np.arange(n, dtype=np.int64)
    ip, ind = neighbours(x, 0.09, key=gid)
    perm = rng.permutation(n)
    ipp, indp = neighbours(x[perm], 0.09, key=gid[perm])
    rows = csr_rows(ip, ind)
    rowsp = csr_rows(ipp, indp)
    for a in range(n):
        assert np.array_equal(gid[perm][rowsp[a]], rows[perm[a]])


def test_strict_radius_on_integer_lattice():
    """Distances equal to the radius are excluded (d^2 is exact on an integer lattice)."""
    I, J = np.meshgrid(np.arange(12), np.arange(9), indexing="xy")
    x = np.stack([I.ravel(), J.ravel()], axis=1).astype(float)
    idx = np.arange(len(x))
    for r in (1.0, 2.0, np.sqrt(5.0), 3.0):
        ip, ind = CellGrid(x, r).query(x, r, self_idx=idx)
        assert_same_pairs(ip, ind, brute(x, x, r, idx))
    # interior counts: radius 1 -> none (all at exactly 1), radius 2 -> 8 (1, sqrt 2 away)
    centre = 5 * 12 + 5
    ip, ind = CellGrid(x, 1.0).query(x[[centre]], 1.0, self_idx=[centre])
    assert ip[-1] == 0
    ip, ind = CellGrid(x, 2.0).query(x[[centre]], 2.0, self_idx=[centre])
    assert ip[-1] == 8


def test_clustered_cloud_with_far_strays():
    """A few particles far away enlarge the cells; the result must not change."""
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(0.0, 0.1, (800, 2)), [[1e3, 1e3], [-2e3, 5e2], [1e3, 1e3 + 0.001]]])
    grid = CellGrid(x, 0.004)
    assert grid.h > 0.004           # the cells were enlarged
    assert np.prod(grid.dims) <= max(8 * len(x), 64)
    idx = np.arange(len(x))
    ip, ind = grid.query(x, 0.004, self_idx=idx)
    assert_same_pairs(ip, ind, brute(x, x, 0.004, idx))
    rows = csr_rows(ip, ind)
    assert list(rows[800]) == [802] and list(rows[802]) == [800] and len(rows[801]) == 0


def test_duplicates_and_empty_inputs():
    x = np.array([[0.0, 0.0], [0.0, 0.0], [0.5, 0.0], [3.0, 3.0]])
    ip, ind = CellGrid(x, 1.0).query(x, 1.0, self_idx=np.arange(4))
    assert_same_pairs(ip, ind, brute(x, x, 1.0, np.arange(4)))
    assert sorted(csr_rows(ip, ind)[0]) == [1, 2]      # the coincident particle counts
    # empty query, empty cloud
    ip, ind = CellGrid(x, 1.0).query(np.zeros((0, 2)), 1.0)
    assert list(ip) == [0] and len(ind) == 0
    ip, ind = CellGrid(np.zeros((0, 2)), 1.0).query(x, 1.0)
    assert list(ip) == [0] * 5 and len(ind) == 0
    with pytest.raises(ValueError):
        CellGrid(np.zeros(5), 1.0)


@pytest.mark.parametrize("keyed", [False, True])
@pytest.mark.parametrize("radius_cells", [1.0, 1.7])
def test_2d_kernel_matches_generic_kernel_bitwise(keyed, radius_cells):
    """The 2D query (cell loops written out, one pass) returns the generic kernel's rows in
    the same order, with and without a key and an active mask, for radii spanning 1 and 2
    rings of cells, and a few thousand points so that its buffer has to grow."""
    from cpmpar.neighbours import _query, _query_2d
    rng = np.random.default_rng(5)
    n = 4000
    x = rng.uniform(0.0, 1.0, (n, 2)) * np.array([1.0, 0.5])
    x[:300] = 0.02 * rng.uniform(size=(300, 2))          # a dense cluster: long rows
    grid = CellGrid(x, 0.03)
    q = np.concatenate([x, rng.uniform(-0.1, 1.1, (50, 2))])
    self_idx = np.concatenate([np.arange(n), np.full(50, -1)]).astype(np.int64)
    key = rng.permutation(n).astype(np.int64) if keyed else np.zeros(1, np.int64)
    active = rng.uniform(size=n) < 0.8
    for act, use in ((np.ones(1, np.bool_), False), (active, True)):
        args = (grid.x, grid.order, grid.start, grid.lo, grid.h, grid.dims, q,
                (radius_cells * 0.03) ** 2, self_idx, key, keyed, act, use)
        ip0, ind0 = _query(*args)
        act2 = act[grid.order] if use else act     # the 2D kernel reads both in cell order
        ip1, ind1 = _query_2d(grid.x[grid.order], *args[1:11], act2, use)
        assert np.array_equal(ip0, ip1) and np.array_equal(ind0, ind1)
        assert ip1[-1] > 16 * len(q)   # the one-pass buffer (16 per row at first) grew
