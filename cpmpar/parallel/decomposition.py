"""Domain decomposition by recursive coordinate bisection (RCB) or slabs, weighted by count.

The decomposition is a binary tree of axis-aligned cuts.  Each leaf is one rank's subdomain,
an axis-aligned box (outer faces at +-inf), so ownership of a point is a tree walk and the
halo test is a point-to-box distance.  Any rank count works: a node of k ranks is split
k//2 : k - k//2, with the cut placed so the particle counts follow that ratio.  Cuts come
from a distributed bisection on the coordinate (one small allreduce per iteration, all nodes
of a tree level together), so no rank ever gathers particles.  Ranks may own no particles.

This module knows nothing of physics: it sees points and a communicator.
"""
import numpy as np
from mpi4py import MPI


class Decomposition:
    """RCB / slab decomposition over ``comm`` in ``dim`` dimensions.

    Parameters
    ----------
    method : "rcb" (cut the longest extent of each node) or "slabs" (always cut axis 0)
    threshold : rebalance when max(n)/mean(n) - 1 exceeds this
    """

    def __init__(self, comm, dim, method="rcb", threshold=0.1):
        if method not in ("rcb", "slabs"):
            raise ValueError(f"decomposition method {method!r}: valid are 'rcb', 'slabs'")
        self.comm = comm
        self.dim = dim
        self.method = method
        self.threshold = float(threshold)
        # tree: arrays indexed by node; leaves have axis -1 and rank >= 0
        self.axis = np.array([-1])
        self.cut = np.array([0.0])
        self.left = np.array([-1])
        self.right = np.array([-1])
        self.leaf_rank = np.array([0])
        self.lo = np.full((comm.size, dim), -np.inf)
        self.hi = np.full((comm.size, dim), np.inf)
        self._neigh_cache = {}  # until built, everything belongs to rank 0

    # ------------------------------------------------------------------------------------
    def build(self, x, weight=None):
        """Compute the cuts from the owned points ``x`` (n, dim) of every rank (collective).

        The tree is built level by level; at each level the cuts of all nodes are found
        together by bisection on the coordinate (one small allreduce per iteration), so the
        left share of each node's weight is as close as possible to its rank share."""
        comm = self.comm
        P = comm.size
        x = np.asarray(x, float).reshape(-1, self.dim)
        w = np.ones(len(x)) if weight is None else np.asarray(weight, float)
        axis, cut, left, right, leaf = [-1], [0.0], [-1], [-1], [-1]
        lo = np.full((P, self.dim), -np.inf)
        hi = np.full((P, self.dim), np.inf)
        member = np.zeros(len(x), np.int64)   # current tree node of each particle
        frontier = [(0, 0, P, np.full(self.dim, -np.inf), np.full(self.dim, np.inf))]
        while frontier:
            splits = []
            for f in frontier:
                node, r0, r1, blo, bhi = f
                if r1 - r0 == 1:
                    leaf[node] = r0
                    lo[r0], hi[r0] = blo, bhi
                else:
                    splits.append(f)
            if not splits:
                break
            k = len(splits)
            sidx = np.full(len(x), -1, np.int64)
            for i, f in enumerate(splits):
                sidx[member == f[0]] = i
            bmin = np.full((k, self.dim), np.inf)
            bmax = np.full((k, self.dim), -np.inf)
            wsum = np.zeros(k)
            for i in range(k):
                m = sidx == i
                if np.any(m):
                    bmin[i] = x[m].min(axis=0)
                    bmax[i] = x[m].max(axis=0)
                    wsum[i] = w[m].sum()
            gmin, gmax, gw = np.empty_like(bmin), np.empty_like(bmax), np.empty_like(wsum)
            comm.Allreduce(bmin, gmin, op=MPI.MIN)
            comm.Allreduce(bmax, gmax, op=MPI.MAX)
            comm.Allreduce(wsum, gw, op=MPI.SUM)
            ax = np.zeros(k, np.int64)
            empty = ~np.isfinite(gmin[:, 0])
            if self.method == "rcb":
                ext = np.where(empty[:, None], 0.0, gmax - gmin)
                ax = np.argmax(ext, axis=1)
            target = np.array([((f[2] - f[1]) // 2) / (f[2] - f[1]) for f in splits]) * gw
            ar = np.arange(k)
            a = np.where(empty, 0.0, gmin[ar, ax])
            b = np.where(empty, 0.0, gmax[ar, ax])
            b = b + 1e-12 * np.maximum(1.0, np.abs(b))
            mine = sidx >= 0
            xs = x[mine, ax[sidx[mine]]] if np.any(mine) else np.zeros(0)
            si = sidx[mine]
            ws = w[mine]

            def below(c):
                loc = np.bincount(si, weights=ws * (xs < c[si]), minlength=k) if len(si) else np.zeros(k)
                out = np.empty(k)
                comm.Allreduce(np.ascontiguousarray(loc, float), out, op=MPI.SUM)
                return out

            for _ in range(60):
                mid = 0.5 * (a + b)
                cb = below(mid)
                go_up = cb < target
                a = np.where(go_up, mid, a)
                b = np.where(go_up, b, mid)
                if np.all(b - a <= 1e-14 * np.maximum(1.0, np.abs(b))):
                    break
            ca, cb = below(a), below(b)
            cuts = np.where(np.abs(ca - target) <= np.abs(cb - target), a, b)
            # keep each cut inside its node's box: this never changes which side a point of
            # the node goes to, but an empty node (cut near 0) or a cut a hair above the
            # node's largest coordinate would otherwise give children boxes that overlap
            # other ranks' regions (or are inverted)
            blo_ax = np.array([f[3][ax[i]] for i, f in enumerate(splits)])
            bhi_ax = np.array([f[4][ax[i]] for i, f in enumerate(splits)])
            cuts = np.minimum(np.maximum(cuts, blo_ax), bhi_ax)
            new_frontier = []
            for i, (node, r0, r1, blo, bhi) in enumerate(splits):
                nl = (r1 - r0) // 2
                axis[node], cut[node] = int(ax[i]), float(cuts[i])
                L = len(axis)
                R = L + 1
                for _n in range(2):
                    axis.append(-1), cut.append(0.0), left.append(-1), right.append(-1), leaf.append(-1)
                left[node], right[node] = L, R
                lhi, rlo = bhi.copy(), blo.copy()
                lhi[ax[i]] = cuts[i]
                rlo[ax[i]] = cuts[i]
                idx = np.flatnonzero(member == node)
                gl = x[idx, ax[i]] < cuts[i]
                member[idx[gl]] = L
                member[idx[~gl]] = R
                new_frontier.append((L, r0, r0 + nl, blo.copy(), lhi))
                new_frontier.append((R, r0 + nl, r1, rlo, bhi.copy()))
            frontier = new_frontier
        self.axis = np.array(axis, np.int64)
        self.cut = np.array(cut, float)
        self.left = np.array(left, np.int64)
        self.right = np.array(right, np.int64)
        self.leaf_rank = np.array(leaf, np.int64)
        self.lo, self.hi = lo, hi
        self._neigh_cache = {}

    # ------------------------------------------------------------------------------------
    def owner(self, x):
        """Rank owning each point of ``x`` (n, dim)."""
        x = np.asarray(x, float).reshape(-1, self.dim)
        node = np.zeros(len(x), np.int64)
        while True:
            ax = self.axis[node]
            inner = ax >= 0
            if not np.any(inner):
                break
            ii = np.flatnonzero(inner)
            goes_left = x[ii, ax[ii]] < self.cut[node[ii]]
            node[ii] = np.where(goes_left, self.left[node[ii]], self.right[node[ii]])
        return self.leaf_rank[node]

    def box(self, rank=None):
        r = self.comm.rank if rank is None else rank
        return self.lo[r], self.hi[r]

    def box_distance(self, x, rank):
        """Euclidean distance from points ``x`` to the box of ``rank`` (0 inside)."""
        lo, hi = self.lo[rank], self.hi[rank]
        d = np.maximum(np.maximum(lo - x, 0.0), np.maximum(x - hi, 0.0))
        d = np.where(np.isfinite(d), d, 0.0)
        return np.sqrt(np.sum(d * d, axis=1))

    def neighbours(self, radius):
        """Ranks whose boxes lie within ``radius`` of this rank's box (excluding self)."""
        key = float(radius)
        if key not in self._neigh_cache:
            me = self.comm.rank
            out = []
            for r in range(self.comm.size):
                if r == me:
                    continue
                gap = np.maximum(np.maximum(self.lo[r] - self.hi[me], self.lo[me] - self.hi[r]), 0.0)
                gap = np.where(np.isfinite(gap), gap, 0.0)
                if np.sqrt(np.sum(gap * gap)) < radius:
                    out.append(r)
            self._neigh_cache[key] = np.array(out, np.int64)
        return self._neigh_cache[key]

    def imbalance(self, n_own):
        """max(n)/mean(n) - 1 over ranks of the owned count or weight ``n_own`` (collective);
        0 when there are none."""
        counts = self.comm.allgather(float(n_own))
        mean = sum(counts) / len(counts)
        return 0.0 if mean == 0 else max(counts) / mean - 1.0

    def state(self):
        """Arrays that reproduce this decomposition (stored in checkpoints)."""
        return {"axis": self.axis, "cut": self.cut, "left": self.left, "right": self.right,
                "leaf_rank": self.leaf_rank, "lo": self.lo, "hi": self.hi}

    def set_state(self, st):
        for k in ("axis", "cut", "left", "right", "leaf_rank", "lo", "hi"):
            setattr(self, k, np.array(st[k]))
        self._neigh_cache = {}
