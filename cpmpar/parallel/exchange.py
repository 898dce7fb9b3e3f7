"""Particle migration and halo exchange over MPI (mpi4py Alltoallv of packed records).

* :meth:`Exchange.migrate` sends every owned particle that left this rank's subdomain to its
  new owner, with all its persistent fields (global ids kept).
* :meth:`Exchange.build_halo` copies every owned particle within ``radius`` of a neighbouring
  subdomain box to that rank, appending the copies after the owned particles there, and
  returns a :class:`HaloPlan`.
* :meth:`Exchange.update` refreshes named fields of the halo copies with the same plan (for
  example the pressure after the solve).

The receive order is by source rank, then by the source's local order, so it is fully
deterministic.  Only this layer (and the solver in cpmpar.linear) talks to MPI; it knows
nothing about what the fields mean.
"""
import numpy as np
from mpi4py import MPI

from ..particles import FIELDS, pack, record_dtype


class HaloPlan:
    """Which owned particles go to which rank, and how many come back from each."""

    def __init__(self, send_idx, send_counts, recv_counts):
        self.send_idx = send_idx          # owned indices, grouped by destination rank
        self.send_counts = send_counts    # (P,) int
        self.recv_counts = recv_counts    # (P,) int

    @property
    def n_recv(self):
        return int(self.recv_counts.sum())


def _alltoallv_records(comm, rec, send_counts, dtype):
    """Exchange structured records: ``rec`` grouped by destination with ``send_counts``."""
    P = comm.size
    send_counts = np.ascontiguousarray(send_counts, dtype=np.int64)
    recv_counts = np.empty(P, np.int64)
    comm.Alltoall(send_counts, recv_counts)
    item = dtype.itemsize
    sdispl = np.concatenate([[0], np.cumsum(send_counts)[:-1]]) * item
    rdispl = np.concatenate([[0], np.cumsum(recv_counts)[:-1]]) * item
    out = np.empty(int(recv_counts.sum()), dtype=dtype)
    sbuf = rec.view(np.uint8) if len(rec) else np.zeros(1, np.uint8)
    rbuf = out.view(np.uint8) if len(out) else np.zeros(1, np.uint8)
    comm.Alltoallv([sbuf, ((send_counts * item).astype(np.int32), sdispl.astype(np.int32)), MPI.BYTE],
                   [rbuf, ((recv_counts * item).astype(np.int32), rdispl.astype(np.int32)), MPI.BYTE])
    return out, recv_counts


class Exchange:
    """Migration and halo exchange for one communicator."""

    def __init__(self, comm, dim):
        self.comm = comm
        self.dim = dim

    def migrate(self, ps, decomp):
        """Move owned particles to the ranks owning their positions (collective).

        The halo must have been dropped.  Kept particles stay first, in order; arrivals
        follow by source rank.  Returns the number of particles this rank sent."""
        if ps.n_halo:
            raise RuntimeError("migrate() with a halo present; call drop_halo() first")
        if self.comm.size == 1:
            return 0
        names = list(FIELDS)
        dest = decomp.owner(ps["x"][: ps.n_own])
        me = self.comm.rank
        leave = dest != me
        order = np.argsort(dest[leave], kind="stable")
        idx = np.flatnonzero(leave)[order]
        counts = np.bincount(dest[leave], minlength=self.comm.size)
        rec = pack(ps.data, names, idx, self.dim)
        got, _ = _alltoallv_records(self.comm, rec, counts, record_dtype(names, self.dim))
        if not leave.any() and len(got["gid"]) == 0:
            return 0   # nothing moved: the owned arrays stay as they are (no copy)
        keep = ~leave
        arrays = {k: np.concatenate([ps[k][: ps.n_own][keep], got[k]]) for k in names}
        ps.set_owned(arrays)
        return int(leave.sum())

    def halo_targets(self, x, decomp, radius):
        """(indices, destination ranks) of the owned points within ``radius`` of a
        neighbouring box, grouped by destination rank."""
        idx_parts, dst_parts = [], []
        for r in decomp.neighbours(radius):
            m = np.flatnonzero(decomp.box_distance(x, r) < radius)
            idx_parts.append(m)
            dst_parts.append(np.full(len(m), r, np.int64))
        if not idx_parts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(idx_parts), np.concatenate(dst_parts)

    def build_halo(self, ps, decomp, radius, names):
        """Append halo copies (fields ``names``) of the neighbours' particles within
        ``radius`` of this rank's box (collective).  Returns the :class:`HaloPlan`.

        ``gid`` always travels (it is added to ``names`` when missing): the particle set
        counts its particles by the gid array, so a halo without it would be lost."""
        P = self.comm.size
        if ps.n_halo:
            raise RuntimeError("build_halo() with a halo present")
        if P == 1:
            return HaloPlan(np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64))
        x = ps["x"][: ps.n_own]
        idx, dst = self.halo_targets(x, decomp, radius)
        counts = np.bincount(dst, minlength=P)
        names = list(names)
        if "gid" not in names:
            names.insert(0, "gid")
        dtype = self._dtype(ps, names)
        rec = self._pack(ps, names, idx, dtype)
        got, recv_counts = _alltoallv_records(self.comm, rec, counts, dtype)
        ps.append_halo({k: got[k] for k in names})
        return HaloPlan(idx, counts, recv_counts)

    def update(self, ps, plan, names):
        """Refresh fields ``names`` of the halo copies, using ``plan`` (collective)."""
        if self.comm.size == 1:
            return
        names = list(names)
        dtype = self._dtype(ps, names)
        rec = self._pack(ps, names, plan.send_idx, dtype)
        got, recv_counts = _alltoallv_records(self.comm, rec, plan.send_counts, dtype)
        if not np.array_equal(recv_counts, plan.recv_counts):
            raise RuntimeError("halo update: received counts differ from the plan")
        n0 = ps.n_own
        for k in names:
            ps.data[k][n0:] = got[k]

    # any field (persistent or work) can travel: build the record type from the arrays
    def _dtype(self, ps, names):
        return np.dtype([(k, ps.data[k].dtype, ps.data[k].shape[1:]) for k in names])

    @staticmethod
    def _pack(ps, names, idx, dtype):
        rec = np.empty(len(idx), dtype=dtype)
        for k in names:
            rec[k] = ps.data[k][idx]
        return rec
