"""Cell-linked-list neighbour search returning CSR neighbour lists.

Particles (owned and halo alike) are binned into square (cubic) cells of side >= the search
radius; a query scans the 3^dim surrounding cells.  Time and memory are O(N) for a bounded
number of particles per cell.  Rows can be sorted by a key (the global id), which makes every
per-particle sum independent of the local particle order, hence of the rank count.

No MPI and no physics here.
"""
import numpy as np
from numba import njit

_MAX_CELLS_PER_POINT = 8


@njit(cache=True)
def _bin(x, lo, h, dims):
    n, d = x.shape
    ncell = 1
    for k in range(d):
        ncell *= dims[k]
    cell = np.empty(n, np.int64)
    for i in range(n):
        c = 0
        stride = 1
        for k in range(d):
            ck = int(np.floor((x[i, k] - lo[k]) / h))
            if ck < 0:
                ck = 0
            elif ck >= dims[k]:
                ck = dims[k] - 1
            c += ck * stride
            stride *= dims[k]
        cell[i] = c
    count = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        count[cell[i] + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    order = np.empty(n, np.int64)
    fill = count[:-1].copy()
    for i in range(n):
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1
    return order, count


@njit(cache=True)
def _offsets(d, rings):
    w = 2 * rings + 1
    m = w ** d
    off = np.empty((m, d), np.int64)
    for a in range(m):
        t = a
        for k in range(d):
            off[a, k] = t % w - rings
            t //= w
    return off


@njit(cache=True, inline="always")
def _sort_by_key(indices, b, e, key):
    """Insertion sort of indices[b:e] by key[indices] (short rows, mostly nearly sorted)."""
    for s in range(b + 1, e):
        v = indices[s]
        kv = key[v]
        t = s - 1
        while t >= b and key[indices[t]] > kv:
            indices[t + 1] = indices[t]
            t -= 1
        indices[t + 1] = v


@njit(cache=True)
def _query(x, order, start, lo, h, dims, q, r2, self_idx, key, sort_rows, active, use_active):
    n, d = x.shape
    m = q.shape[0]
    rings = int(np.ceil(np.sqrt(r2) / h - 1e-12))
    off = _offsets(d, max(rings, 1))
    nof = off.shape[0]
    indptr = np.zeros(m + 1, np.int64)
    cq = np.empty(d, np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            for i in range(m):
                indptr[i + 1] += indptr[i]
            indices = np.empty(indptr[m], np.int64)
        else:
            indices = np.empty(0, np.int64)
        for i in range(m):
            for k in range(d):
                cq[k] = int(np.floor((q[i, k] - lo[k]) / h))
            cnt = 0
            pos = indptr[i]
            for a in range(nof):
                c = 0
                stride = 1
                ok = True
                for k in range(d):
                    ck = cq[k] + off[a, k]
                    if ck < 0 or ck >= dims[k]:
                        ok = False
                        break
                    c += ck * stride
                    stride *= dims[k]
                if not ok:
                    continue
                for s in range(start[c], start[c + 1]):
                    j = order[s]
                    if j == self_idx[i] or (use_active and not active[j]):
                        continue
                    dd = 0.0
                    for k in range(d):
                        t = x[j, k] - q[i, k]
                        dd += t * t
                    if dd < r2:
                        if pass_ == 0:
                            cnt += 1
                        else:
                            indices[pos + cnt] = j
                            cnt += 1
            if pass_ == 0:
                indptr[i + 1] = cnt
            elif sort_rows:
                _sort_by_key(indices, indptr[i], indptr[i + 1], key)
    return indptr, indices


@njit(cache=True)
def _query_2d(xs, order, start, lo, h, dims, q, r2, self_idx, key, sort_rows, acts, use_active):
    """:func:`_query` in 2D, in one pass (a buffer that doubles when full instead of a
    counting pass): the same rows, in the same order.

    ``xs`` and ``acts`` are the positions and the active mask in cell order (``x[order]``,
    ``active[order]``), so that a row of cells is one contiguous range read in sequence.  Every
    candidate is written to the buffer and the end advances only on a hit: no branch on the
    distance, which a cell list of side r_e takes in about a third of the candidates."""
    m = q.shape[0]
    rings = int(np.ceil(np.sqrt(r2) / h - 1e-12))
    rings = max(rings, 1)
    nx = dims[0]
    ny = dims[1]
    indptr = np.zeros(m + 1, np.int64)
    cap = max(16 * m, 64)
    buf = np.empty(cap, np.int64)
    pos = 0
    for i in range(m):
        qx = q[i, 0]
        qy = q[i, 1]
        cx = int(np.floor((qx - lo[0]) / h))
        cy = int(np.floor((qy - lo[1]) / h))
        b = pos
        si = self_idx[i]
        x0 = max(cx - rings, 0)
        x1 = min(cx + rings, nx - 1)
        for oy in range(-rings, rings + 1):
            ky = cy + oy
            if ky < 0 or ky >= ny or x0 > x1:
                continue
            s0 = start[x0 + ky * nx]
            s1 = start[x1 + ky * nx + 1]
            if pos + (s1 - s0) > cap:
                while pos + (s1 - s0) > cap:
                    cap *= 2
                nb_ = np.empty(cap, np.int64)
                nb_[:pos] = buf[:pos]
                buf = nb_
            for s in range(s0, s1):
                j = order[s]
                t0 = xs[s, 0] - qx
                t1 = xs[s, 1] - qy
                hit = (t0 * t0 + t1 * t1 < r2) & (j != si)
                if use_active:
                    hit = hit & acts[s]
                buf[pos] = j
                pos += hit
        if sort_rows:
            _sort_by_key(buf, b, pos, key)
        indptr[i + 1] = pos
    return indptr, buf[:pos].copy()


class CellGrid:
    """Cell list over points ``x`` (shape (N, dim)) with cell side ``radius``.

    The cell side is enlarged if the bounding box would need more than 8 cells per point
    (a few stray particles far away must not cost memory).  Queries of a larger radius scan
    more rings of cells.
    """

    def __init__(self, x, radius):
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 2:
            raise ValueError("positions must have shape (N, dim)")
        self.x = x
        self.radius = float(radius)
        n, d = x.shape
        if n:
            lo = x.min(axis=0)
            hi = x.max(axis=0)
        else:
            lo = np.zeros(d)
            hi = np.zeros(d)
        h = self.radius
        ext = np.maximum(hi - lo, h)
        limit = max(_MAX_CELLS_PER_POINT * n, 64)
        while np.prod(np.floor(ext / h) + 1) > limit:
            h *= 1.5
        self.lo = lo
        self.h = h
        self.dims = (np.floor(ext / h) + 1).astype(np.int64)
        self.order, self.start = _bin(x, lo, h, self.dims)
        self._xs = x[self.order] if d == 2 else None   # cell order, for _query_2d

    def query(self, q, radius=None, self_idx=None, key=None, active=None):
        """Neighbours of query points ``q`` (M, dim) strictly within ``radius``.

        ``self_idx[i]`` (or -1) is a point index excluded from row i.  With ``key`` given,
        each row is sorted by ``key[j]``.  With ``active`` (bool per point) only active
        points are neighbours.  Returns CSR ``(indptr, indices)`` (int64).
        """
        r = self.radius if radius is None else float(radius)
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, self.x.shape[1])
        if self_idx is None:
            self_idx = np.full(len(q), -1, np.int64)
        sort_rows = key is not None
        if key is None:
            key = np.zeros(1, np.int64)
        act = np.ones(1, np.bool_) if active is None else np.ascontiguousarray(active, np.bool_)
        two_d = self.x.shape[1] == 2
        if two_d and active is not None:
            act = act[self.order]
        kernel = _query_2d if two_d else _query
        return kernel(self._xs if two_d else self.x, self.order, self.start, self.lo, self.h,
                      self.dims, q, r * r, np.ascontiguousarray(self_idx, dtype=np.int64),
                      np.ascontiguousarray(key, dtype=np.int64), sort_rows, act,
                      active is not None)


def neighbours(x, radius, query_idx=None, key=None):
    """CSR lists of the particles within ``radius`` of particles ``query_idx`` (self excluded).

    Convenience wrapper over :class:`CellGrid`; ``query_idx`` defaults to all particles.
    """
    grid = CellGrid(x, radius)
    if query_idx is None:
        query_idx = np.arange(len(x))
    query_idx = np.asarray(query_idx, dtype=np.int64)
    return grid.query(grid.x[query_idx], radius, self_idx=query_idx, key=key)
