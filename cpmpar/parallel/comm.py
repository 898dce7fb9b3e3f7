"""Collective helpers over an mpi4py communicator.  Nothing here knows about physics."""
import numpy as np
from mpi4py import MPI


def exscan(comm, n):
    """Exclusive prefix sum of an integer over ranks (0 on rank 0)."""
    off = comm.exscan(int(n))
    return 0 if off is None else int(off)


def allsum(comm, v):
    return comm.allreduce(v, op=MPI.SUM)


def allmax(comm, v):
    return comm.allreduce(v, op=MPI.MAX)


def allmin(comm, v):
    return comm.allreduce(v, op=MPI.MIN)


def all_true(comm, flag):
    return comm.allreduce(bool(flag), op=MPI.LAND)


def any_true(comm, flag):
    return comm.allreduce(bool(flag), op=MPI.LOR)


def allreduce_array(comm, a, op="sum"):
    a = np.ascontiguousarray(a)
    out = np.empty_like(a)
    comm.Allreduce(a, out, op={"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}[op])
    return out


def allsum_inplace(comm, a):
    """Sum a contiguous array over the ranks in place (every rank gets the sum); for integer
    arrays the sum is exact, so every rank count gives the same bits."""
    if comm.size > 1:
        comm.Allreduce(MPI.IN_PLACE, a, op=MPI.SUM)
    return a


def root_decides(comm, fn, *args, **kw):
    """Run ``fn`` on rank 0 and broadcast its result; an exception raised there is
    re-raised on every rank, so no rank is left waiting."""
    res, err = None, None
    if comm.rank == 0:
        try:
            res = fn(*args, **kw)
        except Exception as exc:  # re-raised everywhere below
            err = exc
    res, err = comm.bcast((res, err), root=0)
    if err is not None:
        raise err
    return res


def gather_all_arrays(comm, arrays):
    """Concatenate dict-of-arrays from all ranks on every rank (small data only: tests,
    diagnostics)."""
    parts = comm.allgather(arrays)
    return {k: np.concatenate([p[k] for p in parts]) for k in arrays}
