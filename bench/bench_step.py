"""Time-step benchmark: full predictor-corrector steps of the dam break.

Run::

    python bench/bench_step.py                                  # serial, 2e4 and 1e5
    mpirun -n 2 python -m mpi4py bench/bench_step.py            # 2 ranks
    python bench/bench_step.py --sizes 2e4 --steps 5            # fewer steps
    python bench/bench_step.py --set solver.reuse_pc=0          # any scene override
    python bench/bench_step.py --kernels                        # + neighbour/coefficient kernels
    python bench/bench_step.py --scene scenes/slosh_connected.toml --spacing 0.005 --dt 5e-4

The scene is scenes/dambreak.toml (Martin & Moyce column a x 2a, a = 0.1 m, in a 1.0 x 0.3 m
tank) at the spacing of each size in :data:`SIZES` (particle count = water + wall + dummy),
with a fixed time step (``time.dt``, default 2.5e-4 s) and no output: the steps are those
of :class:`cpmpar.simulation.Simulation` without the writers.  The first ``warmup`` steps
(numba cache loading, first PETSc set-up) are run but not timed; the next ``steps`` are.

Reported per case (slowest rank, timed steps only):

* ``us_per_particle_step``       wall seconds / (particles x steps) x 1e6
* ``us_per_particle_step_core``  the same x ranks: core-microseconds, constant under perfect
                                 scaling (the target: <= 3 at 1e5)
* ``us_per_particle_step_core_median``  from the median step instead of the total (less
                                 sensitive to other processes on a shared machine)
* ``phases_us_core``             the split by phase and model of the step
                                 (Stepper.timers.s: migrate, predict, halo, neighbours,
                                 viscosity, free_surface, ppe_source, ppe_assembly,
                                 amg_setup, ksp_solve, correct, shifting, collision,
                                 wall_clearance, probes, and in two-phase scenes
                                 wall_ghosts and gas_law), core-us per particle-step, each
                                 the largest over the ranks
* ``its``, ``reused``            KSP iterations and AMG re-use of each timed step
* ``peak_rss_MiB``               peak resident memory of each rank

``--kernels`` (serial only) also times, on the last configuration, the cell-list build, the
neighbour query and the CPM coefficient fit of the fluid rows (us per fluid particle).
``run(comm)`` returns the numbers as a dict; the script prints a table and appends the
dict as one JSON line to ``bench/tmp/bench_step.jsonl`` (``--out FILE``: also to FILE).
"""
import os
import resource
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

from benchlib import save  # noqa: E402

import cpmpar.env as cenv  # noqa: E402

SCENE = os.path.join(ROOT, "scenes", "dambreak.toml")
# target particle count -> spacing (checked with `python -m cpmpar check --set scene.spacing=`)
SIZES = {2e4: 0.00113, 1e5: 0.000475}
PHASES = ("migrate", "predict", "halo", "neighbours", "viscosity", "free_surface", "ppe_source",
          "ppe_assembly", "amg_setup", "ksp_solve", "correct", "shifting", "collision",
          "wall_clearance", "probes")
DT = 2.5e-4
STEPS = 8
WARMUP = 2


def spacing_for(n):
    """Spacing of a target particle count: the table, else scaled from its nearest entry
    (the count goes as 1 / spacing^2)."""
    n = float(n)
    if n in SIZES:
        return SIZES[n]
    ref = min(SIZES, key=lambda k: abs(np.log(k / n)))
    return SIZES[ref] * np.sqrt(ref / n)


def _max(comm, v):
    from mpi4py import MPI
    return comm.allreduce(v, op=MPI.MAX)


def auto_dt(st, t):
    """The automatic step of Simulation.choose_dt (cfl l0 / max|u| capped by dt_max)."""
    from types import SimpleNamespace
    from cpmpar.simulation import Simulation
    ns = SimpleNamespace(scene=st.scene, stepper=st, t=t, dt_cap=float("inf"))
    ns.default_dt_max = lambda: Simulation.default_dt_max(ns)
    return Simulation.choose_dt(ns)


def one_case(comm, spacing, steps=STEPS, warmup=WARMUP, dt=DT, overrides=(), kernels=False,
             ppe_sign=False, advance=0.0):
    """Collective: build the dam break at ``spacing``, run untimed to t = ``advance`` (with
    the scene's automatic step), then ``warmup`` untimed and ``steps`` timed steps of ``dt``
    (None: the automatic step); returns a dict."""
    from cpmpar import scene as scn
    from cpmpar.stepper import Stepper
    P = comm.size
    ov = [f"scene.spacing={spacing!r}"] + ([f"time.dt={dt!r}"] if dt else []) + list(overrides)
    sc = scn.load(SCENE, overrides=ov)
    comm.Barrier()
    t0 = time.perf_counter()
    st = Stepper(sc, comm)
    setup_s = _max(comm, time.perf_counter() - t0)
    counts = st.counts()
    N = int(sum(counts.values()))
    t = 0.0
    rec = []
    fixed = dt
    try:
        if advance > 0:
            sc_auto = scn.load(SCENE, overrides=[f"scene.spacing={spacing!r}"] + list(overrides))
            st.scene, sc_run = sc_auto, st.scene
            while t < advance:
                h = auto_dt(st, t)
                st.step(t, h, want_probes=False)
                t += h
            st.scene = sc_run
        for _ in range(warmup):
            h = fixed or auto_dt(st, t)
            st.step(t, h)
            t += h
        before = dict(st.timers.s)
        comm.Barrier()
        t0 = time.perf_counter()
        step_s = []
        for _ in range(steps):
            h = fixed or auto_dt(st, t)
            ts = time.perf_counter()
            info = st.step(t, h)
            step_s.append(time.perf_counter() - ts)
            t += h
            rec.append({"its": int(info["its"]), "reused": bool(info["reused_pc"]),
                        "n_surface": int(info["n_surface"]), "dt": h})
        wall = _max(comm, time.perf_counter() - t0)
        loc = {k: st.timers.s.get(k, 0.0) - before.get(k, 0.0) for k in PHASES}
        extra = sorted(set(st.timers.s) - set(PHASES))
        for k in extra:   # a phase added to the stepper later still shows up
            loc[k] = st.timers.s[k] - before.get(k, 0.0)
        names = list(PHASES) + extra
        allp = comm.allgather(loc)
        n_own = comm.allgather(int(st.ps.n_own))
        step_s = [_max(comm, s) for s in step_s]
        rss = comm.allgather(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
        kern = kernel_times(st) if kernels and P == 1 else None
        sign = ppe_sign_test(st, t, fixed or auto_dt(st, t)) if ppe_sign else None
    finally:
        st.destroy()
    ph_max = {k: max(p[k] for p in allp) for k in names}
    ph_mean = {k: sum(p[k] for p in allp) / P for k in names}
    scale = 1e6 / (N * steps)
    res = {"spacing": spacing, "particles": N, "counts": counts, "ranks": P,
           "dt": fixed if fixed else float(np.mean([r["dt"] for r in rec])),
           "dt_auto": not fixed, "advance": advance, "t_end": t,
           "steps": steps, "warmup": warmup, "overrides": list(overrides), "setup_s": setup_s,
           "wall_s": wall, "step_s": step_s, "us_per_particle_step": wall * scale,
           "us_per_particle_step_core": wall * scale * P,
           "us_per_particle_step_core_median": float(np.median(step_s)) * 1e6 / N * P,
           "phases_max_s": ph_max,
           "phases_mean_s": ph_mean,
           "phases_us_core": {k: v * scale * P for k, v in ph_max.items()},
           "unaccounted_us_core": (wall - sum(ph_mean.values())) * scale * P,
           "its": [r["its"] for r in rec], "reused": [r["reused"] for r in rec],
           "n_surface": rec[-1]["n_surface"] if rec else None,
           "n_own": n_own, "imbalance": max(n_own) / (sum(n_own) / P) - 1.0,
           "peak_rss_MiB": rss}
    if kern is not None:
        res["kernels"] = kern
    if sign is not None:
        res["ppe_sign"] = sign
    res["biggest_phase"] = max(ph_max, key=ph_max.get)
    return res


def kernel_times(st, repeat=3):
    """Serial: best-of-``repeat`` seconds and us per fluid particle of the cell list, the
    neighbour query (r_e) and the CPM coefficients (Stencils minus its query) on the
    stepper's current configuration."""
    from cpmpar.neighbours import CellGrid
    from cpmpar.operators import COND_TOL, Stencils
    from cpmpar.particles import FLUID
    ps = st.ps
    x = np.ascontiguousarray(ps["x"])
    gid = ps["gid"]
    F = np.flatnonzero(ps["kind"] == FLUID)
    active = ps.data.get("active")
    active = ps["kind"] == FLUID if active is None or len(active) != len(x) else active
    num = st.scene.numerics
    best = {"grid": np.inf, "query": np.inf, "stencils": np.inf}
    for _ in range(repeat):
        t0 = time.perf_counter()
        grid = CellGrid(x, st.r_e)
        t1 = time.perf_counter()
        ip, ind = grid.query(x[F], st.r_e, self_idx=F, key=gid, active=active)
        t2 = time.perf_counter()
        Stencils(x, F, grid, st.r_e, st.r_max, num.weight, COND_TOL, key=gid, active=active)
        t3 = time.perf_counter()
        for k, v in (("grid", t1 - t0), ("query", t2 - t1), ("stencils", t3 - t2)):
            best[k] = min(best[k], v)
    best["coefficients"] = max(best["stencils"] - best["query"], 0.0)
    nF = len(F)
    return {"fluid": nF, "pairs_per_row": len(ind) / max(nF, 1), "best_s": best,
            "us_per_particle": {k: v / max(nF, 1) * 1e6 for k, v in best.items()}}


def ppe_sign_test(st, t, dt, max_it=200):
    """Collective: one more (untimed) step whose PPE system is captured, then solved again
    by a fresh solver (no AMG re-use) as assembled (fluid rows scaled by -rho l0^2: positive
    diagonal) and with the interior fluid rows negated (scaled by +rho l0^2: the negative
    diagonal the stepper had before), up to ``max_it`` iterations.  Returns both."""
    from dataclasses import replace
    from cpmpar.errors import SolverError
    from cpmpar.linear import PressureSolver
    from cpmpar.particles import FLUID
    comm = st.comm
    cap = {}
    orig = st.solver.solve

    def grab(n, indptr, cols, vals, rhs, x0, row_ids=None):
        cap.update(n=n, indptr=indptr.copy(), cols=cols.copy(), vals=vals.copy(),
                   rhs=rhs.copy(), kind=st.ps["kind"][:n].copy())
        return orig(n, indptr, cols, vals, rhs, x0, row_ids=row_ids)
    st.solver.solve = grab
    try:
        st.step(t, dt)
    finally:
        st.solver.solve = orig
    n, ip = cap["n"], cap["indptr"]
    interior = (cap["kind"] == FLUID) & (np.diff(ip) > 1)
    flip = np.repeat(np.where(interior, -1.0, 1.0), np.diff(ip))
    out = {"interior_rows": int(comm.allreduce(int(interior.sum()))), "max_it": max_it}
    for name, vals, rhs in (("positive_diagonal", cap["vals"], cap["rhs"]),
                            ("negative_diagonal", cap["vals"] * flip,
                             cap["rhs"] * np.where(interior, -1.0, 1.0))):
        cfg = replace(st.scene.solver, reuse_pc=0, max_it=max_it)
        solver = PressureSolver(comm, cfg)
        try:
            solver.solve(n, ip, cap["cols"], vals, rhs, np.zeros(n))
            rec = {"converged": True}
        except SolverError as exc:
            rec = {"converged": False, "error": str(exc).split(";")[0][:160]}
        last = solver.last
        solver.destroy()
        rec.update(its=last.get("its"), reason=last.get("reason"),
                   setup_s=_max(comm, last.get("setup_s", 0.0)),
                   solve_s=_max(comm, last.get("solve_s", 0.0)))
        out[name] = rec
    return out


def run(comm, sizes=tuple(SIZES), steps=STEPS, warmup=WARMUP, dt=DT, overrides=(),
        kernels=False, ppe_sign=False, advance=0.0, spacings=()):
    """Collective: one case per size (target particle count) and per explicit spacing;
    returns a dict."""
    cenv.petsc()
    res = {"bench": "step", "ranks": comm.size, "scene": os.path.relpath(SCENE, ROOT),
           "loadavg_start": os.getloadavg(), "cases": []}
    for h in [spacing_for(n) for n in sizes] + list(spacings):
        res["cases"].append(one_case(comm, h, steps, warmup, dt, overrides, kernels,
                                     ppe_sign, advance))
    res["loadavg_end"] = os.getloadavg()
    return res


def table(res):
    short = {"migrate": "migr", "predict": "pred", "halo": "halo", "neighbours": "neigh",
             "viscosity": "visc", "free_surface": "surf", "ppe_source": "src",
             "ppe_assembly": "assem", "amg_setup": "amg", "ksp_solve": "ksp", "correct": "corr",
             "shifting": "shift", "collision": "coll", "wall_clearance": "clear", "probes": "prob"}
    names = [k for k in PHASES]
    la0, la1 = res["loadavg_start"][0], res["loadavg_end"][0]
    c0 = res["cases"][0] if res["cases"] else {}
    when = (f", from t = {c0['advance']:g} s" if c0.get("advance") else "") + \
        (f", dt {'auto, mean ' if c0.get('dt_auto') else ''}{c0['dt']:.3g} s" if c0 else "")
    lines = [f"Step benchmark: {res['scene']}, {res['ranks']} rank(s){when}, load average "
             f"{la0:.2f} -> {la1:.2f}",
             f"{'N':>7} {'steps':>5} {'us/ps':>7} {'core':>7} {'median':>7} " +
             " ".join(f"{short[k]:>6}" for k in names) + f" {'its':>12} {'RSS MiB':>8}"]
    for c in res["cases"]:
        us = c["phases_us_core"]
        its = ",".join(map(str, c["its"]))
        lines.append(f"{c['particles']:>7} {c['steps']:>5} {c['us_per_particle_step']:>7.2f} "
                     f"{c['us_per_particle_step_core']:>7.2f} "
                     f"{c['us_per_particle_step_core_median']:>7.2f} "
                     + " ".join(f"{us.get(k, 0.0):>6.2f}" for k in names)
                     + f" {its:>12} {max(c['peak_rss_MiB']):>8.0f}")
        if "kernels" in c:
            k = c["kernels"]["us_per_particle"]
            lines.append(f"        kernels (us per fluid particle): cell list {k['grid']:.3f}, "
                         f"neighbour query {k['query']:.3f}, coefficients "
                         f"{k['coefficients']:.3f}, Stencils {k['stencils']:.3f}")
        if "ppe_sign" in c:
            g = c["ppe_sign"]
            for nm in ("positive_diagonal", "negative_diagonal"):
                r = g[nm]
                lines.append(f"        PPE {nm.replace('_', ' ')}: its {r['its']} "
                             f"({r['reason']}), setup {r['setup_s']:.3f} s, solve "
                             f"{r['solve_s']:.3f} s")
    lines.append("(us/ps: wall us per particle-step; core, median (of the steps) and phases: "
                 "x ranks, core-us per particle-step, phases the largest over the ranks)")
    return "\n".join(lines)


def main(argv=None):
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=None,
                    help="comma-separated target particle counts (default "
                         + ",".join(f"{s:g}" for s in SIZES) + ", none with --spacing)")
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--warmup", type=int, default=WARMUP)
    ap.add_argument("--spacing", default="",
                    help="comma-separated spacings (m), instead of / besides --sizes")
    ap.add_argument("--dt", default=repr(DT),
                    help="fixed step, s, or 'auto' (the scene's cfl rule; default %(default)s)")
    ap.add_argument("--advance", type=float, default=0.0,
                    help="first run untimed to this time, s, with the automatic step "
                         "(times a developed flow)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scene override, e.g. solver.reuse_pc=0 (repeatable)")
    ap.add_argument("--kernels", action="store_true",
                    help="also time the neighbour/coefficient kernels (serial)")
    ap.add_argument("--ppe-sign", action="store_true",
                    help="also solve one step's PPE with the fluid rows' sign flipped")
    ap.add_argument("--scene", default=None,
                    help="scene file relative to the repository (default scenes/dambreak.toml)")
    ap.add_argument("--out", help="also write the result dict (JSON) to this file")
    args, petsc_args = ap.parse_known_args(argv)
    global SCENE
    if args.scene:
        SCENE = os.path.join(ROOT, args.scene)
    cenv.set_petsc_argv(petsc_args)
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    spacings = [float(s) for s in args.spacing.split(",") if s]
    if args.sizes is None:
        sizes = [] if spacings else list(SIZES)
    else:
        sizes = [float(s) for s in args.sizes.split(",") if s]
    dt = None if args.dt == "auto" else float(args.dt)
    res = run(comm, sizes, args.steps, args.warmup, dt, args.set, args.kernels,
              args.ppe_sign, args.advance, spacings)
    res["petsc_options"] = petsc_args
    if comm.rank == 0:
        print(table(res))
        save(res, "bench_step", args.out)
    return res


if __name__ == "__main__":
    main()
