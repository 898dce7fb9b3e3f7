"""Domain decomposition (cpmpar.parallel.decomposition): ownership, boxes, cut planes,
distances and load balance.

The serial tests build multi-rank trees with :class:`OneProcessComm`, a stand-in
communicator of ``size`` ranks whose reductions see only this process's points (as if the
other ranks owned nothing), so the tree logic is checked without MPI.  The MPI tests run with
``mpirun -n 2 python -m mpi4py -m pytest --with-mpi -m mpi tests/test_parallel_decomposition.py``
(and ``-n 3 -m "mpi and uneven"``).
"""
import numpy as np
import pytest

from conftest import assert_all, report

DIM = 2


class OneProcessComm:
    """``size`` ranks, all data on this process (rank ``rank``): reductions are copies."""

    def __init__(self, size, rank=0):
        self.size, self.rank = size, rank

    def Allreduce(self, send, recv, op=None):
        recv[...] = send

    def allgather(self, v):
        return [v] + [0] * (self.size - 1)


def random_cloud(n, seed, clustered=False):
    rng = np.random.default_rng(seed)
    if not clustered:
        return rng.uniform(0, 1, (n, DIM)) * [2.0, 1.0]
    # a non-uniform cloud: a dense Gaussian blob on a sparse background
    a = rng.normal([0.3, 0.7], 0.08, (n // 2, DIM))
    b = rng.uniform(0, 1, (n - n // 2, DIM)) * [2.0, 1.0]
    return np.concatenate([a, b])


def leaf_faces(dec):
    """(axis, cut, node box lo, node box hi) of every inner node (walking the tree)."""
    out = []
    stack = [(0, np.full(DIM, -np.inf), np.full(DIM, np.inf))]
    while stack:
        node, lo, hi = stack.pop()
        ax = dec.axis[node]
        if ax < 0:
            continue
        c = dec.cut[node]
        out.append((ax, c, lo.copy(), hi.copy()))
        lhi, rlo = hi.copy(), lo.copy()
        lhi[ax], rlo[ax] = c, c
        stack.append((dec.left[node], lo, lhi))
        stack.append((dec.right[node], rlo, hi))
    return out


def clip_distance(x, lo, hi):
    """Independent reference for Decomposition.box_distance."""
    return np.linalg.norm(x - np.clip(x, lo, hi), axis=1)


# ---------------------------------------------------------------------------------------
# serial
def test_one_rank_owns_everything():
    from mpi4py import MPI
    from cpmpar.parallel.decomposition import Decomposition
    for method in ("rcb", "slabs"):
        dec = Decomposition(MPI.COMM_SELF, DIM, method)
        x = random_cloud(500, 1)
        dec.build(x)
        far = np.array([[1e30, -1e30], [-5.0, 7.0], [np.nextafter(0, 1), 0.0]])
        assert np.all(dec.owner(np.concatenate([x, far])) == 0)
        lo, hi = dec.box(0)
        assert np.all(np.isneginf(lo)) and np.all(np.isposinf(hi))
        assert np.all(dec.box_distance(far, 0) == 0.0)
        assert len(dec.neighbours(1.0)) == 0
        assert dec.imbalance(len(x)) == 0.0


@pytest.mark.parametrize("method", ["rcb", "slabs"])
@pytest.mark.parametrize("P", [2, 3, 5, 8])
def test_tree_partitions_space_and_balances(method, P):
    """P-leaf trees (one process): every point lies in its owner's box and in no other
    box's interior, the counts are balanced, slabs only cut axis 0."""
    from cpmpar.parallel.decomposition import Decomposition
    x = random_cloud(4000, 2, clustered=True)
    dec = Decomposition(OneProcessComm(P), DIM, method)
    dec.build(x)
    own = dec.owner(x)
    counts = np.bincount(own, minlength=P)
    imb = counts.max() / counts.mean() - 1
    assert imb <= 0.01, counts
    assert sorted(set(dec.leaf_rank[dec.leaf_rank >= 0].tolist())) == list(range(P))
    for r in range(P):
        lo, hi = dec.box(r)
        inside = np.all((x >= lo) & (x <= hi), axis=1)
        assert np.all(inside[own == r]), f"rank {r}: owned point outside its box"
        strict = np.all((x > lo) & (x < hi), axis=1)
        assert not np.any(strict[own != r]), f"rank {r}: a foreign point inside its box"
        assert np.all(dec.box_distance(x[own == r], r) == 0.0)
    if method == "slabs":
        assert np.all(dec.axis[dec.axis >= 0] == 0)
    else:  # the first cut of rcb is along the longest extent (x spans 2, y spans 1)
        assert dec.axis[0] == 0


@pytest.mark.parametrize("method", ["rcb", "slabs"])
@pytest.mark.parametrize("case", ["two-points", "one-point", "none", "duplicates", "far-cluster"])
def test_boxes_are_the_owned_regions_with_few_points(method, case):
    """With fewer points than ranks, no points, or all points equal, some tree nodes are
    empty when cut.  The boxes must still be exactly the regions owner() gives: every query
    point lies in its owner's box (distance 0) and strictly inside no other box."""
    from cpmpar.parallel.decomposition import Decomposition
    pts = {"two-points": [[0.5, 0.5], [0.7, 0.2]], "one-point": [[0.5, 0.5]],
           "none": np.zeros((0, DIM)), "duplicates": [[0.2, 0.3]] * 7,
           "far-cluster": np.full((9, DIM), -1.5)}[case]
    q = np.random.default_rng(13).uniform(-2, 7, (20000, DIM))
    for P in (3, 4, 5):
        dec = Decomposition(OneProcessComm(P), DIM, method)
        dec.build(np.array(pts, float).reshape(-1, DIM))
        own = dec.owner(q)
        for r in range(P):
            lo, hi = dec.box(r)
            d = dec.box_distance(q[own == r], r)
            assert np.all(d == 0.0), f"P={P} rank {r}: owned point at distance {d.max():.3g}"
            strict = np.all((q > lo) & (q < hi), axis=1)
            assert not np.any(strict & (own != r)), f"P={P}: box of rank {r} overlaps others"
            assert np.all(dec.lo[r] <= dec.hi[r]), f"P={P}: inverted box of rank {r}"


@pytest.mark.parametrize("method", ["rcb", "slabs"])
def test_owner_on_cut_planes_is_consistent(method):
    """A point exactly on a cut goes to the upper side (x >= cut) and lies on the faces of
    both neighbouring boxes (distance 0 to each); corners where cuts meet get one owner;
    single and batched queries agree; points just below a cut go to the lower side."""
    from cpmpar.parallel.decomposition import Decomposition
    P = 5
    x = random_cloud(3000, 3)
    dec = Decomposition(OneProcessComm(P), DIM, method)
    dec.build(x)
    faces = leaf_faces(dec)
    assert len(faces) == P - 1
    rng = np.random.default_rng(4)
    pts, lower, axes = [], [], []
    for ax, c, lo, hi in faces:
        other = 1 - ax
        a = max(lo[other], x[:, other].min()) if np.isfinite(lo[other]) else x[:, other].min()
        b = min(hi[other], x[:, other].max()) if np.isfinite(hi[other]) else x[:, other].max()
        t = rng.uniform(a, b, 20)
        p = np.empty((20, DIM))
        p[:, ax], p[:, other] = c, t
        pts.append(p)
        q = p.copy()
        q[:, ax] = np.nextafter(c, -np.inf)
        lower.append(q)
        axes += [ax] * 20
    pts, lower, axes = np.concatenate(pts), np.concatenate(lower), np.array(axes)
    own = dec.owner(pts)
    own_lo = dec.owner(lower)
    single = np.array([dec.owner(p[None])[0] for p in pts])
    assert np.array_equal(own, single)
    for i, (p, r, rl) in enumerate(zip(pts, own, own_lo)):
        lo, hi = dec.box(r)
        ax = axes[i]
        assert np.all(p >= lo) and np.all(p <= hi)
        assert lo[ax] == p[ax], "a point on a cut must belong to the upper side"
        assert r != rl, "a point just below a cut must belong to the lower side"
        assert dec.box(rl)[1][ax] == p[ax]
        assert dec.box_distance(p[None], rl)[0] == 0.0
    # corners: every pair of cut values combined
    cx = [c for ax, c, _, _ in faces if ax == 0]
    cy = [c for ax, c, _, _ in faces if ax == 1] or [0.5]
    corners = np.array([[a, b] for a in cx for b in cy])
    oc = dec.owner(corners)
    for p, r in zip(corners, oc):
        lo, hi = dec.box(r)
        assert np.all(p >= lo) and np.all(p <= hi) and dec.box_distance(p[None], r)[0] == 0


def test_box_distance_and_neighbours():
    """box_distance against hand values and a clip-based reference, with infinite faces;
    neighbours() lists the boxes closer than the radius."""
    from cpmpar.parallel.decomposition import Decomposition
    dec = Decomposition(OneProcessComm(3), DIM)
    inf = np.inf
    st = dec.state()
    st = {k: np.array(v) for k, v in st.items()}
    # three boxes: [0,1]x[0,1], [2,inf)x(-inf,inf), (-inf,0)x[3,4]
    st["lo"] = np.array([[0.0, 0.0], [2.0, -inf], [-inf, 3.0]])
    st["hi"] = np.array([[1.0, 1.0], [inf, inf], [0.0, 4.0]])
    dec.set_state(st)
    pts = np.array([[0.5, 0.5], [2.0, 0.5], [2.0, 3.0], [-1.0, -1.0], [1.0, 1.0], [5.0, -9.0],
                    [0.5, 2.0]])
    want0 = [0.0, 1.0, np.hypot(1, 2), np.hypot(1, 1), 0.0, np.hypot(4, 9), 1.0]
    want1 = [1.5, 0.0, 0.0, 3.0, 1.0, 0.0, 1.5]
    assert np.allclose(dec.box_distance(pts, 0), want0, rtol=0, atol=1e-15)
    assert np.allclose(dec.box_distance(pts, 1), want1, rtol=0, atol=1e-15)
    rng = np.random.default_rng(5)
    q = rng.uniform(-10, 10, (2000, DIM))
    for r in range(3):
        assert np.allclose(dec.box_distance(q, r), clip_distance(q, st["lo"][r], st["hi"][r]),
                           rtol=1e-14, atol=1e-14)
    # gaps: box0-box1 1.0, box0-box2 hypot(0, 2) = 2.0, box1-box2 2.0
    assert list(dec.neighbours(1.01)) == [1]
    assert list(dec.neighbours(0.99)) == []
    assert list(dec.neighbours(2.01)) == [1, 2]


def test_state_roundtrip():
    from cpmpar.parallel.decomposition import Decomposition
    x = random_cloud(2000, 6, clustered=True)
    a = Decomposition(OneProcessComm(3), DIM, "rcb")
    a.build(x)
    b = Decomposition(OneProcessComm(3), DIM, "rcb")
    b.set_state({k: np.array(v).copy() for k, v in a.state().items()})
    q = np.random.default_rng(7).uniform(-1, 3, (5000, DIM))
    assert np.array_equal(a.owner(q), b.owner(q))
    assert np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)


# ---------------------------------------------------------------------------------------
# MPI
@pytest.mark.mpi(min_size=2)
@pytest.mark.uneven
@pytest.mark.parametrize("method", ["rcb", "slabs"])
@pytest.mark.parametrize("clustered", [False, True], ids=["uniform", "clustered"])
def test_rebalance_meets_threshold(comm, method, clustered):
    """A random (non-lattice) cloud, first distributed by a decomposition of a different
    cloud (so the counts are far from even), is rebalanced: afterwards max/mean - 1 <= 0.1,
    the tree is identical on every rank and owner() of any point agrees across ranks."""
    from cpmpar.parallel.decomposition import Decomposition
    from cpmpar.parallel.exchange import Exchange
    from cpmpar.particles import ParticleSet
    P, me = comm.size, comm.rank
    N = 6000
    x = random_cloud(N, 8, clustered=clustered)
    gid = np.arange(N, dtype=np.int64)
    mine = gid % P == me
    ps = ParticleSet(DIM, {"gid": gid[mine], "x": x[mine]})
    dec = Decomposition(comm, DIM, method, threshold=0.1)
    skew = np.random.default_rng(9).uniform(0, 1, (3000, DIM)) * [0.6, 0.4]   # a corner
    dec.build(skew[me::P])
    ex = Exchange(comm, DIM)
    ex.migrate(ps, dec)
    before = dec.imbalance(ps.n_own)
    dec.build(ps["x"])
    ex.migrate(ps, dec)
    after = dec.imbalance(ps.n_own)
    counts = comm.allgather(ps.n_own)
    if me == 0:
        report(f"{method} {'clustered' if clustered else 'uniform'} {P} ranks: imbalance "
               f"{before:.3f} -> {after:.4f}, counts {counts}")
    assert_all(comm, before > dec.threshold, f"the skewed start is balanced ({before:.3f})")
    assert_all(comm, after <= dec.threshold, f"imbalance {after:.3f} after rebalance")
    assert_all(comm, sum(counts) == N, f"counts {counts}")
    assert_all(comm, np.all(dec.owner(ps["x"]) == me), "owned particle outside")
    # same tree everywhere
    st = dec.state()
    ref = comm.bcast({k: np.array(v) for k, v in st.items()}, root=0)
    same = all(np.array_equal(ref[k], st[k]) for k in st)
    assert_all(comm, same, "the decomposition differs between ranks")
    q = np.random.default_rng(10).uniform(-0.5, 2.5, (3000, DIM))
    o = dec.owner(q)
    o0 = comm.bcast(o, root=0)
    assert_all(comm, np.array_equal(o, o0), "owner() differs between ranks")
    assert_all(comm, set(np.unique(o).tolist()) == set(range(P)), "a rank owns no region")


@pytest.mark.mpi(min_size=2)
@pytest.mark.uneven
def test_build_with_empty_ranks_and_lattice(comm):
    """build() when every point is on rank 0 gives the same tree as a scattered start; on
    an unperturbed lattice (whole rows and columns of equal coordinates, as at t = 0) the
    counts still meet the threshold, for rcb and slabs."""
    from cpmpar.parallel.decomposition import Decomposition
    P, me = comm.size, comm.rank
    i, j = np.meshgrid(np.arange(90), np.arange(60), indexing="ij")
    x = np.stack([(i.ravel() + 0.5) / 60, (j.ravel() + 0.5) / 60], axis=1)
    msgs = []
    for method in ("rcb", "slabs"):
        a = Decomposition(comm, DIM, method)
        a.build(x if me == 0 else np.zeros((0, DIM)))
        b = Decomposition(comm, DIM, method)
        b.build(x[me::P])
        same = all(np.array_equal(a.state()[k], b.state()[k]) for k in a.state())
        assert_all(comm, same, f"{method}: tree depends on where the points start")
        counts = np.bincount(a.owner(x), minlength=P)
        imb = counts.max() / counts.mean() - 1
        msgs.append(f"{method}: lattice counts {counts.tolist()}, imbalance {imb:.4f}")
        assert_all(comm, imb <= 0.1, msgs[-1])
    if me == 0:
        report(*msgs)


@pytest.mark.mpi(min_size=2)
@pytest.mark.uneven
def test_stepper_balances_the_fluid_rows(comm):
    """The stepper weighs a wall or dummy particle at BOUNDARY_WORK (0.2) of a fluid
    particle's work in the cuts.  On the dam break at l0 = 2 mm (the column at one end of a
    long tank, so the floor's boundary particles lie mostly on the far ranks) the cuts at
    equal counts leave the owned fluid particles 36 % (2 ranks) and 50 % (3 ranks) apart;
    the stepper's are within 10 %, at most a third of that, and the weighted work is
    balanced to the lattice's granularity (a column of 100 particles: within 3 %)."""
    import os
    from conftest import SCENES
    from cpmpar import geometry, scene
    from cpmpar.parallel.decomposition import Decomposition
    from cpmpar.particles import FLUID
    from cpmpar.stepper import BOUNDARY_WORK, Stepper
    sc = scene.load(os.path.join(SCENES, "dambreak.toml"), overrides=["scene.spacing=0.002"])
    st = Stepper(sc, comm)
    try:
        kind = st.ps["kind"][: st.ps.n_own]
        nf = comm.allgather(int(np.sum(kind == FLUID)))
        work = comm.allgather(float(np.sum(np.where(kind == FLUID, 1.0, BOUNDARY_WORK))))
    finally:
        st.destroy()
    a = geometry.generate(sc)
    share = slice(comm.rank, None, comm.size)
    dec = Decomposition(comm, 2)
    dec.build(a["x"][share])
    nf1 = comm.allgather(int(np.sum((dec.owner(a["x"]) == comm.rank) & (a["kind"] == FLUID))))
    imb = lambda v: max(v) / np.mean(v) - 1.0
    report(f"dam break, {comm.size} ranks: fluid per rank {nf} (imbalance {imb(nf):.3f}; "
           f"{nf1}, {imb(nf1):.3f}, at equal counts), work imbalance {imb(work):.4f}")
    assert_all(comm, imb(nf) < 0.10 and imb(nf) <= imb(nf1) / 3 and imb(work) < 0.03,
               f"fluid {nf} (equal counts {nf1}), work {work}")
