"""I/O benchmark: one field snapshot and one checkpoint of 1e5 particles (2D).

Run::

    python bench/bench_io.py                                   # serial
    mpirun -n 2 python -m mpi4py bench/bench_io.py             # 2 ranks

Times (s, the slowest rank, best of ``repeat``) a snapshot write (fields.h5 + XDMF), a
checkpoint write (tmp file, rename, .prev rotation, fsync) and a checkpoint read with
validation.  ``run(comm)`` returns the numbers as a dict (for ``make bench``); the script
prints a table and appends the dict as one JSON line to ``bench/tmp/bench_io.jsonl``.
"""
import os
import shutil
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

from benchlib import save  # noqa: E402

import cpmpar.env  # noqa: E402,F401
from cpmpar.io import FieldWriter, read_checkpoint, write_checkpoint  # noqa: E402
from cpmpar.io.fields import even_slice, have_mpio  # noqa: E402
from cpmpar.particles import FIELDS  # noqa: E402

N_PARTICLES = 100_000
DIM = 2
SCENE = '[scene]\nname = "bench_io"\nspacing = 0.001\n'


def _particles(comm, n_total, dim=DIM):
    start, n = even_slice(n_total, comm.size, comm.rank)
    rng = np.random.default_rng(comm.rank)
    out = {}
    for k, (dt, vec) in FIELDS.items():
        shape = (n, dim) if vec else (n,)
        out[k] = (rng.integers(0, 3, size=shape) if np.issubdtype(dt, np.integer)
                  else rng.random(shape)).astype(dt)
    out["gid"] = np.arange(start, start + n, dtype=np.int64)
    return out


def _timed(comm, fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        comm.Barrier()
        t0 = time.perf_counter()
        fn()
        dt = comm.allreduce(time.perf_counter() - t0, op=_max())
        best = min(best, dt)
    return best


def _max():
    from mpi4py import MPI
    return MPI.MAX


def run(comm, n_particles=N_PARTICLES, out_dir=None, repeat=3):
    """Collective: time the I/O of ``n_particles``; returns a dict of seconds and MB/s."""
    out_dir = out_dir or os.path.join(HERE, "tmp", f"io_np{comm.size}")
    if comm.rank == 0:
        shutil.rmtree(out_dir, ignore_errors=True)
        os.makedirs(out_dir)
    comm.Barrier()
    arrays = _particles(comm, n_particles)
    fw = FieldWriter(comm, out_dir, SCENE, DIM)
    step = [0]

    def snapshot():
        step[0] += 1
        fw.write(0.01 * step[0], step[0], 1e-3, arrays)

    ck = os.path.join(out_dir, "checkpoint.h5")
    meta = {"step": 1, "time": 0.01, "dt": 1e-3, "scene": SCENE}
    t_snap = _timed(comm, snapshot, repeat)
    t_ck = _timed(comm, lambda: write_checkpoint(comm, ck, arrays, meta), repeat)
    t_rd = _timed(comm, lambda: read_checkpoint(comm, ck), repeat)
    mb_snap = os.path.getsize(os.path.join(out_dir, "fields.h5")) / step[0] / 1e6
    mb_ck = os.path.getsize(ck) / 1e6
    res = {"bench": "io", "ranks": comm.size, "particles": int(n_particles),
           "mpio": have_mpio(), "snapshot_write_s": t_snap, "checkpoint_write_s": t_ck,
           "checkpoint_read_s": t_rd, "snapshot_MB": mb_snap, "checkpoint_MB": mb_ck,
           "snapshot_MBps": mb_snap / t_snap, "checkpoint_write_MBps": mb_ck / t_ck,
           "checkpoint_read_MBps": mb_ck / t_rd, "repeat": repeat}
    comm.Barrier()
    if comm.rank == 0:
        shutil.rmtree(out_dir, ignore_errors=True)
    return res


def table(res):
    rows = [("snapshot write", res["snapshot_write_s"], res["snapshot_MB"]),
            ("checkpoint write", res["checkpoint_write_s"], res["checkpoint_MB"]),
            ("checkpoint read", res["checkpoint_read_s"], res["checkpoint_MB"])]
    lines = [f"I/O benchmark: {res['particles']} particles, {res['ranks']} rank(s), "
             f"mpio={res['mpio']} (best of {res['repeat']}, slowest rank)",
             f"{'operation':<18}{'time, s':>10}{'MB':>9}{'MB/s':>10}"]
    lines += [f"{n:<18}{t:>10.4f}{mb:>9.2f}{mb / t:>10.1f}" for n, t, mb in rows]
    return "\n".join(lines)


def main(argv=None):
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=float, default=N_PARTICLES, help="global count")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", help="also write the result dict (JSON) to this file")
    args = ap.parse_args(argv)
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    res = run(comm, int(args.particles), repeat=args.repeat)
    if comm.rank == 0:
        print(table(res))
        save(res, "bench_io", args.out)
    return res


if __name__ == "__main__":
    main()
