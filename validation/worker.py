"""One validation run: a scene through :class:`cpmpar.simulation.Simulation`, with per-step
measurements that the run outputs do not hold.

    [mpirun -n N] python [-m mpi4py] validation/worker.py SPEC.json

SPEC.json: ``{"scene": path, "overrides": [...], "out": dir, "measure": [...],
"every": s}``.  ``measure`` may hold

* ``"umax"``      max |u| of the fluid after every step (and per phase when two-phase),
* ``"front"``     the dam-break front (:func:`cpmpar.post.dambreak.front`: the largest x
                  of a fluid particle with >= 3 fluid neighbours within 1.5 l0) every
                  ``every`` seconds of simulated time,
* ``"energy"``    the energy budget (kinetic + potential + stored gas, all phases, J per
                  unit width; :meth:`cpmpar.stepper.Stepper.energy`) at t = 0 and every
                  ``every`` seconds of simulated time,
* ``"final"``     the fluid state (gid, x, u, p, phase) at the end of the run.

The run's own outputs (probes.h5/probes.csv, summary.json, fields.h5, log.txt) are in
``out``.  ``OUT/worker.json`` says how the run ended (status, error, time reached, wall
time) and ``OUT/worker.npz`` holds the measured arrays.  A run that fails (solver
divergence, instability, any exception) still writes both, with the history up to the
failure: the caller reports it, nothing is hidden.
"""
import json
import os
import sys
import time
import traceback

import numpy as np


def gather_fluid(st, keys=("gid", "x", "u", "p", "phase")):
    """Fluid arrays of all ranks on every rank, sorted by gid (collective)."""
    from cpmpar.particles import FLUID
    ps = st.ps
    n = ps.n_own
    f = ps["kind"][:n] == FLUID
    parts = st.comm.allgather({k: ps[k][:n][f] for k in keys})
    out = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    o = np.argsort(out["gid"], kind="stable")
    return {k: v[o] for k, v in out.items()}


def phase_speeds(st, n_phases):
    """Max |u| per phase of the fluid (collective)."""
    from mpi4py import MPI
    from cpmpar.particles import FLUID
    ps = st.ps
    n = ps.n_own
    f = ps["kind"][:n] == FLUID
    u = ps["u"][:n][f]
    ph = ps["phase"][:n][f]
    sp = np.sqrt((u * u).sum(axis=1)) if len(u) else np.zeros(0)
    loc = np.array([sp[ph == k].max() if np.any(ph == k) else 0.0 for k in range(n_phases)], float)
    out = np.empty_like(loc)
    st.comm.Allreduce(loc, out, op=MPI.MAX)
    return out


def main(spec_path):
    from cpmpar import env   # the PETSc/h5py environment first
    from mpi4py import MPI
    from cpmpar import scene as scene_mod
    from cpmpar.errors import CpmparError
    from cpmpar.post.dambreak import front
    from cpmpar.simulation import Simulation

    comm = MPI.COMM_WORLD
    with open(spec_path) as fh:
        spec = json.load(fh)
    out = spec["out"]
    measure = set(spec.get("measure", ()))
    every = float(spec.get("every", 0.0) or 0.0)
    t_wall0 = time.perf_counter()
    rec = {"t": [], "umax": [], "uphase": [], "t_front": [], "front": [], "step_wall": [],
           "t_energy": [], "energy": []}
    res = {"status": "starting", "error": None, "t_reached": 0.0, "steps": 0,
           "ranks": comm.size, "spec": spec}
    final = None
    sim = None
    try:
        env.petsc()
        sc = scene_mod.load(spec["scene"], overrides=spec.get("overrides", []))
        if sc.time.dt and not spec.get("tiny_last_step", False):
            # Simulation ends a fixed-dt run whose t falls short of the end time by round-off
            # (2020 steps of 1e-3 s give 2.0199999999999 < 2.02) with one more step of
            # dt ~ 1e-13 s, whose pressure solve (sources ~ 1/dt) throws the particles about
            # (two_layer.toml: max|u| 1.6e-4 -> 7.4e4 m/s in that step).  End the run a
            # millionth of a step early instead, so it stops after the last whole step.
            n = sc.time.end / sc.time.dt
            if abs(n - round(n)) < 1e-6:
                end = (round(n) - 1e-6) * sc.time.dt
                sc = scene_mod.load(spec["scene"], overrides=list(spec.get("overrides", []))
                                    + [f"time.end={end!r}"])
                res["end_adjusted"] = end
        res["l0"] = sc.l0
        res["end"] = sc.time.end
        n_ph = len(sc.phases)
        # SIGTERM (the caller's time limit) ends the run after the step in progress, with
        # exit code 75 and the records written (the checkpoint itself is skipped, below)
        sim = Simulation(sc, comm, out_dir=out, quiet=True, handle_signals=True)
        if not spec.get("checkpoints", False):
            # the validation never restarts: skip the checkpoint writes (their I/O time
            # would count in the runs' wall times)
            sim.write_checkpoint = lambda: None
        res["counts"] = {k: int(v) for k, v in sim.counts.items()}
        st = sim.stepper
        raw_step = st.step
        nxt = [0.0]

        def step(t, dt, want_probes=True):
            w0 = time.perf_counter()
            info = raw_step(t, dt, want_probes)
            rec["step_wall"].append(time.perf_counter() - w0)
            tn = t + dt
            res["t_reached"] = tn
            res["steps"] += 1
            if "umax" in measure:
                rec["t"].append(tn)
                sp = phase_speeds(st, n_ph)
                rec["umax"].append(float(sp.max()))
                rec["uphase"].append(sp.tolist())
            if measure & {"front", "energy"} and tn >= nxt[0] - 1e-12:
                if "front" in measure:
                    x = gather_fluid(st, ("gid", "x"))["x"]
                    if comm.rank == 0:
                        rec["t_front"].append(tn)
                        rec["front"].append(front(x, sc.l0))
                if "energy" in measure:
                    rec["t_energy"].append(tn)
                    rec["energy"].append(st.energy()[0]["all"]["total"])
                nxt[0] = tn + every
            return info

        if "energy" in measure:
            rec["t_energy"].append(0.0)
            rec["energy"].append(st.energy()[0]["all"]["total"])
        st.step = step
        code = sim.run()
        res["status"] = ("completed" if code == 0 else
                         "stopped by SIGTERM (time limit)" if code == 75 else f"exit {code}")
        if "final" in measure:
            final = gather_fluid(st)
    except Exception as exc:   # noqa: BLE001 - every failure is recorded and reported
        res["status"] = "failed"
        res["error"] = f"{type(exc).__name__}: {exc}"
        res["traceback"] = traceback.format_exc()[-3000:]
        if comm.size > 1 and not isinstance(exc, CpmparError):
            # possibly raised on this rank only: no more collectives; record and abort all
            res["wall_s"] = time.perf_counter() - t_wall0
            res["error"] += f" (rank {comm.rank})"
            sys.stderr.write(res["traceback"])
            _write(out, res, rec, None, name="worker.json" if comm.rank == 0 else f"worker.rank{comm.rank}.json")
            sys.stderr.flush()
            comm.Abort(1)
        if "final" in measure and sim is not None:
            try:
                final = gather_fluid(sim.stepper)
            except Exception:   # noqa: BLE001
                final = None
    res["wall_s"] = time.perf_counter() - t_wall0
    try:
        with open(os.path.join(out, "summary.json")) as fh:
            summ = json.load(fh)
        res["sim_wall_s"] = summ.get("wall_s")
        res["ksp_its_mean"] = summ.get("ksp", {}).get("its_mean")
    except (OSError, ValueError):
        pass
    if comm.rank == 0:
        _write(out, res, rec, final)
    return 0


def _write(out, res, rec, final, name="worker.json"):
    os.makedirs(out, exist_ok=True)
    if name == "worker.json":
        arrays = {k: np.array(v, float) for k, v in rec.items()}
        if final is not None:
            arrays.update({f"final_{k}": v for k, v in final.items()})
        np.savez_compressed(os.path.join(out, "worker.npz"), **arrays)
    with open(os.path.join(out, name), "w") as fh:
        json.dump(res, fh, indent=1)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
