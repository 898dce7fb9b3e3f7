"""Parallel backbone benchmark: migration, halo exchange, PPE assembly and the AMG solve.

Run::

    python bench/bench_parallel.py                                  # serial
    mpirun -n 2 python -m mpi4py bench/bench_parallel.py            # 2 ranks
    python bench/bench_parallel.py -ppe_ksp_type bcgs               # PETSc options pass through
    python bench/bench_parallel.py --reuse                          # AMG hierarchy re-use
    python bench/bench_parallel.py --amg-sweep --sizes 1e5          # BoomerAMG option sets

The problem is the manufactured Poisson problem of tests/test_parallel_solve.py: a lattice
of spacing l0 on [0, 1]^2 perturbed by +-0.2 l0, u = sin(pi x) sin(pi y) + x^2, CPM Laplacian
rows (r_e = 2.1 l0, r_max = 3.1 l0) at least 3 l0 from the boundary and Dirichlet rows
elsewhere, Laplacian rows scaled by -l0^2 as the stepper scales them (positive diagonal).  Each of ``repeat`` steps moves
every particle by up to 0.1 l0 from its lattice position (a function of gid and step) and
times, on the slowest rank:

* migrate   drop_halo + Exchange.migrate + the imbalance check (as the stepper's step 1)
* halo      Exchange.build_halo of gid, x, row within r_max (the row numbers travel)
* stencils  CellGrid + Stencils over the owned particles (reported, not part of the PPE)
* assembly  the local CSR from the stencils (cpmpar.physics.ppe.assemble, the stepper's kernel)
* mat       PETSc MPIAIJ creation from the CSR (solver.last["assemble_s"])
* setup     KSPSetUp: the BoomerAMG hierarchy (solver.last["setup_s"])
* solve     KSPSolve to rtol 1e-8 (solver.last["solve_s"]), and the iterations
* update    Exchange.update of p after the solve

"us/p" is slowest-rank seconds x ranks / particles: core-microseconds per particle, so
perfect scaling keeps it constant.  The best of ``repeat`` steps is reported.
``run(comm)`` returns the numbers as a dict; the script prints a table and appends the dict
as one JSON line to ``bench/tmp/bench_parallel.jsonl``.
"""
import os
import platform
import sys
import time
from types import SimpleNamespace

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

from benchlib import save  # noqa: E402

import cpmpar.env as cenv  # noqa: E402

SIZES = (1e4, 1e5, 4e5)
RTOL = 1e-8
HALO_NAMES = ("gid", "x", "row")
PHASES = ("migrate", "halo", "stencils", "assembly", "mat", "setup", "solve", "update")


# ---------------------------------------------------------------------------------------
# the problem
def exact(x):
    return np.sin(np.pi * x[:, 0]) * np.sin(np.pi * x[:, 1]) + x[:, 0] ** 2


def lap_exact(x):
    return -2.0 * np.pi ** 2 * np.sin(np.pi * x[:, 0]) * np.sin(np.pi * x[:, 1]) + 2.0


def lattice_slice(n_side, start, stop, seed=7, jitter=0.2):
    """Perturbed lattice points with gid in [start, stop) (gid = i n_side + j)."""
    l0 = 1.0 / n_side
    g = np.arange(start, stop, dtype=np.int64)
    x = np.stack([(g // n_side + 0.5) * l0, (g % n_side + 0.5) * l0], axis=1)
    x += _noise(seed, g, n_side * n_side) * jitter * l0
    return g, x


def _noise(seed, gid, n_total):
    """Uniform(-1, 1)^2 per gid, the same whatever the rank count (generated in blocks)."""
    out = np.empty((len(gid), 2))
    if not len(gid):
        return out
    block = 1 << 16
    b0, b1 = int(gid.min()) // block, int(gid.max()) // block
    for b in range(b0, b1 + 1):
        m = (gid >= b * block) & (gid < (b + 1) * block)
        if np.any(m):
            vals = np.random.default_rng([seed, b]).uniform(-1, 1, (block, 2))
            out[m] = vals[gid[m] - b * block]
    return out


def setup(comm, n_side, method="rcb"):
    """Owned particles of this rank after decomposition and migration."""
    from cpmpar.parallel.decomposition import Decomposition
    from cpmpar.parallel.exchange import Exchange
    from cpmpar.particles import ParticleSet
    N = n_side * n_side
    P, me = comm.size, comm.rank
    start, stop = N * me // P, N * (me + 1) // P
    g, x = lattice_slice(n_side, start, stop)
    ps = ParticleSet(2, {"gid": g, "x": x, "xt": x.copy()})   # xt: the unmoved position
    dec = Decomposition(comm, 2, method, threshold=0.1)
    dec.build(ps["x"])
    ex = Exchange(comm, 2)
    ex.migrate(ps, dec)
    return ps, dec, ex


def move(ps, step, l0, amp=0.1):
    """x = lattice position + up to amp*l0 (a function of gid and step), in [0, 1]^2."""
    n = ps.n_own
    d = _noise(1000 + step, ps["gid"][:n], 0) * (amp * l0 / np.sqrt(2))
    ps["x"][:n] = np.clip(ps["xt"][:n] + d, 0.0, 1.0)


def order_owned(ps):
    gid = ps["gid"][: ps.n_own]
    if np.any(gid[1:] < gid[:-1]):
        ps.permute_owned(np.argsort(gid, kind="stable"))


def stencils(ps, l0):
    from cpmpar.neighbours import CellGrid
    from cpmpar.operators import Stencils
    n = ps.n_own
    X = ps["x"]
    r_e, r_max = 2.1 * l0, 3.1 * l0
    grid = CellGrid(X, r_e)
    return Stencils(X, np.arange(n, dtype=np.int64), grid, r_e, r_max, key=ps["gid"])


def assemble(ps, st, l0):
    """Local CSR + rhs with cpmpar.physics.ppe.assemble: interior rows -l0^2 sum L (u_j -
    u_i) = -l0^2 f (the stepper's sign: positive diagonal), Dirichlet rows (within 3 l0 of
    the boundary) u = exact."""
    from cpmpar.physics import ppe
    n = ps.n_own
    xo = ps["x"][:n]
    dist = np.minimum(np.minimum(xo[:, 0], 1 - xo[:, 0]), np.minimum(xo[:, 1], 1 - xo[:, 1]))
    fl_type = np.where(dist < 3 * l0, ppe.DIRICHLET, ppe.INTERIOR).astype(np.int8)
    mirror = SimpleNamespace(indptr=np.zeros(1, np.int64), indices=np.zeros(0, np.int64),
                             weight=np.zeros(0), dry=np.zeros(0, np.bool_))
    rho_pair = np.ones(len(st.indices))
    indptr, cols, vals, rhs = ppe.assemble(
        n, ps["row"], np.arange(n, dtype=np.int64), st, rho_pair, fl_type, lap_exact(xo),
        np.zeros(n), np.full(n, -l0 ** 2), exact(xo), np.full(n, -1, np.int64), mirror,
        np.zeros(0))
    return indptr, cols, vals, rhs


def solver_cfg(ksp_type="fgmres", reuse_pc=0, rtol=RTOL):
    from cpmpar.scene import SolverCfg
    return SolverCfg(rtol=rtol, atol=1e-50, max_it=500, ksp_type=ksp_type, pc_type="hypre",
                     reuse_pc=reuse_pc)


# ---------------------------------------------------------------------------------------
def _tmax(comm, t):
    from mpi4py import MPI
    return comm.allreduce(t, op=MPI.MAX)


def one_case(comm, n_side, repeat=3, ksp_type="fgmres", method="rcb"):
    """Time ``repeat`` steps on an n_side^2 problem; returns the best time of each phase."""
    from mpi4py import MPI
    from cpmpar.linear import PressureSolver
    from cpmpar.parallel.comm import exscan
    l0 = 1.0 / n_side
    N = n_side * n_side
    P = comm.size
    ps, dec, ex = setup(comm, n_side, method)
    solver = PressureSolver(comm, solver_cfg(ksp_type))
    times = {k: [] for k in PHASES}
    its, err, halo, sent = [], 0.0, [], []
    try:
        for step in range(repeat):
            ps.drop_halo()
            move(ps, step, l0)
            comm.Barrier()
            t0 = time.perf_counter()
            s = ex.migrate(ps, dec)
            if dec.imbalance(ps.n_own) > dec.threshold:
                dec.build(ps["x"][: ps.n_own])
                s += ex.migrate(ps, dec)
            t1 = time.perf_counter()
            order_owned(ps)
            sent.append(comm.allreduce(s))
            n = ps.n_own
            comm.Barrier()
            t2 = time.perf_counter()
            ps["row"] = exscan(comm, n) + np.arange(n, dtype=np.int64)
            plan = ex.build_halo(ps, dec, 3.1 * l0, HALO_NAMES)
            t3 = time.perf_counter()
            halo.append(comm.allreduce(ps.n_halo))
            comm.Barrier()
            t4 = time.perf_counter()
            st = stencils(ps, l0)
            t5 = time.perf_counter()
            indptr, cols, vals, rhs = assemble(ps, st, l0)
            t6 = time.perf_counter()
            comm.Barrier()
            u = solver.solve(n, indptr, cols, vals, rhs, np.zeros(n))
            last = solver.last
            ps["p"][:n] = u
            comm.Barrier()
            t7 = time.perf_counter()
            ex.update(ps, plan, ("p",))
            t8 = time.perf_counter()
            loc = {"migrate": t1 - t0, "halo": t3 - t2, "stencils": t5 - t4,
                   "assembly": t6 - t5, "mat": last["assemble_s"], "setup": last["setup_s"],
                   "solve": last["solve_s"], "update": t8 - t7}
            for k in PHASES:
                times[k].append(_tmax(comm, loc[k]))
            its.append(last["its"])
            e = float(np.abs(u - exact(ps["x"][:n])).max()) if n else 0.0
            err = max(err, comm.allreduce(e, op=MPI.MAX))
        ksp = solver.ksp_type
    finally:
        solver.destroy()
    best = {k: min(v) for k, v in times.items()}
    counts = comm.allgather(ps.n_own)
    res = {"n_side": n_side, "particles": N, "ranks": P, "ksp": ksp, "its": its,
           "max_error": err, "halo_particles": int(np.mean(halo)), "migrated": sent,
           "imbalance": max(counts) / (sum(counts) / P) - 1.0, "best_s": best,
           "all_s": times,
           "us_per_particle": {k: v * P / N * 1e6 for k, v in best.items()}}
    res["ppe_s"] = best["assembly"] + best["mat"] + best["setup"] + best["solve"]
    return res


def reuse_case(comm, n_side, steps=6, reuse_pc=5, amp=0.02, ksp_type="fgmres"):
    """``steps`` steps of small motion (amp l0 per step, cumulative): setup + solve time and
    iterations without ("fresh") and with re-use of the AMG hierarchy, the latter keyed by
    the row counts only ("reuse") or also by the rows' gids ("reuse+ids", solve(row_ids=))."""
    from cpmpar.linear import PressureSolver
    from cpmpar.parallel.comm import exscan
    l0 = 1.0 / n_side
    out = {}
    for name, reuse, with_ids in (("fresh", 0, False), ("reuse", reuse_pc, False),
                                  ("reuse+ids", reuse_pc, True)):
        ps, dec, ex = setup(comm, n_side)
        solver = PressureSolver(comm, solver_cfg(ksp_type, reuse_pc=reuse))
        rec = []
        try:
            u_prev = None
            for step in range(steps):
                ps.drop_halo()
                n = ps.n_own
                ps["xt"][:n] += _noise(2000 + step, ps["gid"][:n], 0) * (amp * l0 / np.sqrt(2))
                ps["xt"][:n] = np.clip(ps["xt"][:n], 0.0, 1.0)
                ps["x"][:n] = ps["xt"][:n]
                sent = comm.allreduce(ex.migrate(ps, dec))
                order_owned(ps)
                n = ps.n_own
                ps["row"] = exscan(comm, n) + np.arange(n, dtype=np.int64)
                ex.build_halo(ps, dec, 3.1 * l0, HALO_NAMES)
                st = stencils(ps, l0)
                indptr, cols, vals, rhs = assemble(ps, st, l0)
                x0 = ps["p"][:n] if u_prev is not None else np.zeros(n)
                u = solver.solve(n, indptr, cols, vals, rhs, x0,
                                 row_ids=ps["gid"][:n] if with_ids else None)
                ps["p"][:n] = u
                u_prev = u
                last = solver.last
                rec.append({"its": last["its"], "migrated": sent, "reused": bool(comm.allreduce(int(last["reused"])) == comm.size),
                            "setup_s": _tmax(comm, last["setup_s"]),
                            "solve_s": _tmax(comm, last["solve_s"])})
        finally:
            solver.destroy()
        out[name] = rec
    return {"n_side": n_side, "particles": n_side * n_side, "ranks": comm.size, "steps": steps,
            "amp_l0": amp, "reuse_pc": reuse_pc, **out}


AMG_SETS = {
    "default": {},
    "theta=0.5": {"pc_hypre_boomeramg_strong_threshold": "0.5"},
    "theta=0.7": {"pc_hypre_boomeramg_strong_threshold": "0.7"},
    "PMIS": {"pc_hypre_boomeramg_coarsen_type": "PMIS"},
    "Falgout+classical": {"pc_hypre_boomeramg_coarsen_type": "Falgout",
                          "pc_hypre_boomeramg_interp_type": "classical"},
    "agg_nl=1": {"pc_hypre_boomeramg_agg_nl": "1"},
    "relax=l1-GS": {"pc_hypre_boomeramg_relax_type_all": "l1scaled-SOR/Jacobi"},
    "relax=Jacobi": {"pc_hypre_boomeramg_relax_type_all": "Jacobi"},
    "bcgs": {"ksp_type": "bcgs"},
    "gmres": {"ksp_type": "gmres"},
}


def amg_sweep(comm, n_side, sets=None, repeat=3):
    """One solve per BoomerAMG option set (options under the ppe_ prefix, removed after)."""
    from cpmpar.linear import PressureSolver
    from cpmpar.parallel.comm import exscan
    PETSc = cenv.petsc()
    opts = PETSc.Options()
    l0 = 1.0 / n_side
    ps, dec, ex = setup(comm, n_side)
    move(ps, 0, l0)
    ex.migrate(ps, dec)
    order_owned(ps)
    n = ps.n_own
    ps["row"] = exscan(comm, n) + np.arange(n, dtype=np.int64)
    ex.build_halo(ps, dec, 3.1 * l0, HALO_NAMES)
    st = stencils(ps, l0)
    indptr, cols, vals, rhs = assemble(ps, st, l0)
    out = {}
    for name, o in (sets or AMG_SETS).items():
        for k, v in o.items():
            opts["ppe_" + k] = v
        solver = PressureSolver(comm, solver_cfg())
        best = None
        try:
            for _ in range(repeat):
                solver.solve(n, indptr, cols, vals, rhs, np.zeros(n))
                last = solver.last
                t = (_tmax(comm, last["setup_s"]), _tmax(comm, last["solve_s"]), last["its"])
                if best is None or t[0] + t[1] < best[0] + best[1]:
                    best = t
            out[name] = {"setup_s": best[0], "solve_s": best[1], "its": best[2],
                         "ksp": solver.ksp_type}
        except Exception as exc:   # a diverging option set is a result, not a crash
            out[name] = {"error": str(exc).splitlines()[0][:120]}
        finally:
            solver.destroy()
            for k in o:
                opts.delValue("ppe_" + k)
    return {"n_side": n_side, "particles": n_side * n_side, "ranks": comm.size, "sets": out}


def machine():
    model, cores = platform.processor() or "?", os.cpu_count()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {cores} cores"


def run(comm, sizes=SIZES, repeat=3, ksp_type="fgmres", method="rcb", reuse=False,
        sweep=False):
    """Collective: the benchmark; returns a dict (cases, optional reuse/sweep results)."""
    cenv.petsc()
    res = {"bench": "parallel", "ranks": comm.size, "machine": machine(), "rtol": RTOL,
           "method": method, "cases": [], "loadavg_start": os.getloadavg()[0]}
    for N in sizes:
        n_side = int(round(np.sqrt(float(N))))
        res["cases"].append(one_case(comm, n_side, repeat, ksp_type, method))
    if reuse:
        res["reuse"] = reuse_case(comm, int(round(np.sqrt(1e5))), ksp_type=ksp_type)
    if sweep:
        res["sweep"] = [amg_sweep(comm, int(round(np.sqrt(float(N))))) for N in sizes]
    res["loadavg_end"] = os.getloadavg()[0]
    return res


def table(res):
    lines = [f"Parallel backbone benchmark: {res['ranks']} rank(s), {res['machine']}, "
             f"rtol {res['rtol']:g}, {res['method']}, best of the steps, slowest rank, "
             f"load average {res['loadavg_start']:.2f} -> {res['loadavg_end']:.2f}",
             f"{'N':>8} {'ksp':>6} {'its':>9} " + " ".join(f"{k:>9}" for k in PHASES)
             + f" {'PPE s':>8} {'halo':>7} {'err':>8}"]
    for c in res["cases"]:
        us = c["us_per_particle"]
        lines.append(f"{c['particles']:>8} {c['ksp']:>6} {','.join(map(str, c['its'])):>9} "
                     + " ".join(f"{us[k]:>9.3f}" for k in PHASES)
                     + f" {c['ppe_s']:>8.3f} {c['halo_particles']:>7} {c['max_error']:>8.1e}")
    lines.append("(phase columns: core-us per particle = slowest-rank s x ranks / N; "
                 "PPE s = assembly + mat + setup + solve, seconds)")
    if "reuse" in res:
        r = res["reuse"]
        lines.append(f"AMG re-use, N={r['particles']}, {r['steps']} steps of {r['amp_l0']} l0:")
        for name in ("fresh", "reuse", "reuse+ids"):
            rec = r[name]
            lines.append(f"  {name:>9}: its {[x['its'] for x in rec]}, reused "
                         f"{sum(x['reused'] for x in rec)}/{len(rec)}, setup "
                         f"{sum(x['setup_s'] for x in rec):.3f} s, solve "
                         f"{sum(x['solve_s'] for x in rec):.3f} s, migrated "
                         f"{[x['migrated'] for x in rec]}")
    for sw in res.get("sweep", []):
        lines.append(f"BoomerAMG/KSP options, N={sw['particles']}:")
        for name, v in sw["sets"].items():
            if "error" in v:
                lines.append(f"  {name:<20} {v['error']}")
            else:
                lines.append(f"  {name:<20} its {v['its']:>3}  setup {v['setup_s']:.4f} s  "
                             f"solve {v['solve_s']:.4f} s  total "
                             f"{v['setup_s'] + v['solve_s']:.4f} s")
    return "\n".join(lines)


def main(argv=None):
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=",".join(f"{s:g}" for s in SIZES),
                    help="comma-separated particle counts (default %(default)s)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", default="rcb", choices=("rcb", "slabs"))
    ap.add_argument("--reuse", action="store_true", help="also time AMG hierarchy re-use")
    ap.add_argument("--amg-sweep", action="store_true", help="also try BoomerAMG option sets")
    ap.add_argument("--no-save", action="store_true")
    ap.add_argument("--out", help="also write the result dict (JSON) to this file")
    args, petsc_args = ap.parse_known_args(argv)
    cenv.set_petsc_argv(petsc_args)      # e.g. -ppe_ksp_type bcgs
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    sizes = [float(s) for s in args.sizes.split(",") if s]
    res = run(comm, sizes, args.repeat, method=args.method, reuse=args.reuse,
              sweep=args.amg_sweep)
    res["petsc_options"] = petsc_args
    if comm.rank == 0:
        print(table(res))
        save(res, "bench_parallel", args.out, jsonl=not args.no_save)
    return res


if __name__ == "__main__":
    main()
