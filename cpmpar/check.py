"""`cpmpar check`: validate a scene and report what a run would hold, before any work.

Reports the particle counts per phase and kind, their distribution over the ranks of the
decomposition, a checksum of the global ids (equal on any rank count), a memory estimate
the physics models the run would use (:func:`cpmpar.models.choose`), each with its
reason, and the forecast wall time per simulated second on 1, 2 and the given number of
ranks (:mod:`cpmpar.cost`, calibrated by the accuracy-cost study).
"""
import numpy as np
from mpi4py import MPI

from . import cost, geometry
from .models import choose
from .parallel.decomposition import Decomposition
from .physics.motion import TankMotion

# bytes per particle, measured on the dam break (see docs/performance.md): persistent
# fields, step work arrays, stencils, the PETSc matrix and the AMG hierarchy
BYTES_PER_PARTICLE = 3600   # peak RSS 3.4-3.8 kB per particle at 1e5 (bench_step.py, 1 and 2 ranks)
BASE_BYTES_PER_RANK = 205 * 2 ** 20   # a 2e3-particle run


def check(scene, comm):
    """Collective.  Returns a dict (same on every rank)."""
    arrays = geometry.generate(scene)
    motion = TankMotion(scene.motion, scene.dim)
    x = motion.to_inertial(arrays["xt"], 0.0)
    dec = Decomposition(comm, scene.dim, scene.parallel.decomposition, scene.parallel.rebalance)
    dec.build(x[comm.rank::comm.size])
    mine = dec.owner(x) == comm.rank
    gid = arrays["gid"][mine]
    n_local = int(mine.sum())
    per_rank = comm.allgather(n_local)
    gsum = comm.allreduce(int(gid.sum()), op=MPI.SUM)
    gx = comm.allreduce(int(np.bitwise_xor.reduce(gid * 2654435761 % (2 ** 61))) if len(gid) else 0,
                        op=MPI.BXOR)
    counts = geometry.counts({k: a[mine] for k, a in arrays.items()}, scene)
    counts = {k: comm.allreduce(v, op=MPI.SUM) for k, v in counts.items()}
    counts = {k: v for k, v in counts.items() if v or k in ("wall", "dummy")}
    total = sum(counts.values())
    mem = total * BYTES_PER_PARTICLE + comm.size * BASE_BYTES_PER_RANK
    models = choose(scene)
    model = cost.load_model()
    fc = cost.scene_forecast(scene, arrays, model, sorted({1, 2, comm.size}))
    return {**fc, "automatic_dt": scene.time.dt is None,
            "forecast_error": model.get("error") if model else None,
            "error_band": cost.error_band(model, scene) if model else None,
            "scene": scene.scene.name, "l0": scene.l0, "counts": counts, "total": total,
            "physics": models.report(), "physics_lines": models.lines(),
            "ranks": comm.size, "per_rank": per_rank, "gid_sum": gsum, "gid_xor": gx,
            "memory_bytes": mem, "memory_per_rank_bytes": max(per_rank) * BYTES_PER_PARTICLE
            + BASE_BYTES_PER_RANK, "layers": geometry.default_layers(scene)}


def format_report(r):
    lines = [f"scene {r['scene']!r}: valid; l0 = {r['l0']:g} m, {r['layers']} boundary layers"]
    lines.append("particles: " + ", ".join(f"{k} {v}" for k, v in r["counts"].items())
                 + f"; total {r['total']}")
    lines.append(f"ranks {r['ranks']}: " + " ".join(str(c) for c in r["per_rank"])
                 + f" (global id checksum {r['gid_sum']}:{r['gid_xor']})")
    lines.append(f"memory estimate: {r['memory_bytes'] / 2**20:.0f} MiB in all, "
                 f"{r['memory_per_rank_bytes'] / 2**20:.0f} MiB on the largest rank")
    lines.append(f"time step: {'automatic, down to ' if r['automatic_dt'] else ''}{r['dt']:.3g} s, "
                 f"{r['steps']} steps (speed scale {r['speed_scale']:.3g} m/s)")
    if r["forecast"]:
        fe = r["forecast_error"] or {}
        lines.append("forecast (wall s per simulated s, whole run): " + "; ".join(
            f"{p} rank{'s' if p > 1 else ''} {a:.3g} s/s, {b / 60:.3g} min" for p, (a, b) in r["forecast"].items())
            + f" (cost model error on the accuracy-cost study's runs: median {100 * fe.get('median', 0):.0f} %,"
            f" max {100 * fe.get('max', 0):.0f} %)")
        if r.get("error_band"):
            lines.append("expected error: " + r["error_band"])
    else:
        lines.append("forecast: no cost model (run drivers/accuracy_cost.py to calibrate cpmpar/cost_model.json)")
    lines.append("physics:")
    lines += r["physics_lines"]
    return "\n".join(lines)
