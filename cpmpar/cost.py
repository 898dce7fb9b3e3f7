"""The cost forecast of `cpmpar check`: wall seconds per simulated second of a scene on 1, 2
and P ranks, before any work.

    whole run           s0 + steps T(N, P)
    wall per step       T(N, P) = c0 + c0p [P > 1]
                                  + (c1 + c2 ((r_e / 2.1 l0)^2 - 1) + c3 [air]) N / (P E(P)),
                        E(P) = E2^log2(P)
    steps               end / time.dt; or the steps of dt(t) = min(dt_max, cfl l0 / u(t)),
                        u(t) = min(U, ACCEL g t), U = max(2 sqrt(g h), wall speed of the motion)

N is the number of particles of every kind (water, air, wall, dummy), r_e the stencil
radius (the pairs per particle grow as r_e^2) and [air] 1 in a scene with air particles
(two phases: their wall ghosts, gas-law rows and interface stencils make every particle of
the step dearer; the pocket air model has none).  s0 (start-up, s), c0 (s per step), c0p (the
collectives' share of a step on more than one rank, s), c1, c2 and c3 (s per particle-step) are
fitted to the accuracy-cost study's runs, with E2 the 2-rank parallel efficiency of `make
bench`'s step (validation/accuracy_cost.py writes them, with the forecast's error on the
study's own runs, into cost_model.json beside this module).  h is the height of the heavy
fluid above its level at rest (the level that holds its area at the bottom of the tank):
2 sqrt(g h) is the front speed of a dam break of that height.  A sloshing or still tank has h of a few millimetres and steps at dt_max.  A flow
released from rest reaches that speed only gradually: u(t) <= ACCEL g t, with ACCEL = 2 set
from the study's dam-break runs (their step counts: 897 and 1445 at a/20 and a/40 to T = 3,
forecast 982 and 1658 with ACCEL = 2, 856 and 1102 with ACCEL = 1).

Knows nothing of MPI, of files other than its own table, or of the solver.
"""
import json
import math
import os

import numpy as np

ACCEL = 2.0      # u(t) <= ACCEL g t after a release from rest (see above)
RADIUS_REF = 2.1  # the default stencil radius r_e / l0 of the c1 term
MAX_CELLS = 2_000_000   # the rest level's grid is coarsened beyond this
MODEL_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "cost_model.json")


def load_model(path=None):
    """The calibrated coefficients (dict: s0, c0, c1, e2, error, bands), from ``path`` or
    MODEL_FILE; None when the study has not written them."""
    try:
        with open(path or MODEL_FILE) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def step_wall(model, n, ranks, radius=RADIUS_REF, air=False):
    """Predicted wall seconds of one step of n particles on ``ranks`` ranks, stencil radius
    ``radius`` (r_e / l0); ``air``: the scene has air particles."""
    eff = model["e2"] ** math.log2(ranks) if ranks > 1 else 1.0
    c1 = (model["c1"] + model.get("c2", 0.0) * ((radius / RADIUS_REF) ** 2 - 1.0)
          + (model.get("c3", 0.0) if air else 0.0))
    return model["c0"] + (model.get("c0p", 0.0) if ranks > 1 else 0.0) + c1 * n / (ranks * eff)


def rest_level(poly, l0, n_heavy, bottom):
    """The level (m) below which ``n_heavy`` cells of l0 x l0 fill the tank polygon ``poly``
    from its lowest point: the free surface of the heavy fluid at rest."""
    from .polygon import points_in_polygon
    poly = np.asarray(poly, float)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    # at most MAX_CELLS cells: a coarser grid of cells of k^2 l0^2 holds n_heavy / k^2 of them
    k = max(1.0, math.sqrt((hi[0] - lo[0]) * (hi[1] - max(lo[1], bottom)) / l0 ** 2 / MAX_CELLS))
    l0, n_heavy = l0 * k, int(round(n_heavy / k ** 2))
    xs = np.arange(lo[0] + l0 / 2, hi[0], l0)
    ys = np.arange(max(lo[1], bottom) + l0 / 2, hi[1], l0)
    g = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    inside = g[points_in_polygon(g, poly)]
    if len(inside) <= n_heavy or n_heavy <= 0:
        return float(hi[1])
    return float(np.sort(inside[:, 1])[n_heavy - 1] + l0 / 2)


def _gravity(scene):
    """|g|, m/s^2."""
    return math.sqrt(sum(v * v for v in scene.physics.gravity))


def speed_scale(scene, heavy_y, wall_poly):
    """U (m/s): max of the dam-break speed 2 sqrt(g h) of the heavy fluid's height above its
    rest level, and the wall speed of the prescribed motion."""
    g = _gravity(scene)
    u = 0.0
    if g > 0 and len(heavy_y):
        lvl = rest_level(wall_poly, scene.l0, len(heavy_y), float(np.min(heavy_y)) - scene.l0 / 2)
        h = max(0.0, float(np.max(heavy_y)) + scene.l0 / 2 - lvl)
        u = 2.0 * math.sqrt(g * h)
    if scene.motion.type != "none":
        from .physics.motion import TankMotion
        motion = TankMotion(scene.motion, scene.dim)
        r = float(np.max(np.linalg.norm(np.asarray(wall_poly, float) - motion.pivot, axis=1)))
        for t in np.linspace(0.0, scene.time.end, 401):
            st = motion.state(t)
            u = max(u, abs(st["omega"]) * r + float(np.linalg.norm(st["v"])))
    return u


def steps(scene, u):
    """(number of steps, smallest step in s) of the run: end / time.dt, or the clock of
    dt(t) = min(dt_max, cfl l0 / u(t)) with u(t) = min(u, ACCEL g t)."""
    from .scene import default_dt_max
    tc = scene.time
    if tc.dt is not None:
        return math.ceil(tc.end / tc.dt - 1e-9), float(tc.dt)
    dt_max = tc.dt_max or default_dt_max(scene)
    g = _gravity(scene)
    t, n, dt_min = 0.0, 0, dt_max
    while t < tc.end * (1 - 1e-12):
        ut = min(u, ACCEL * g * t) if g > 0 else u
        dt = min(dt_max, tc.cfl * scene.l0 / ut) if ut > 0 else dt_max
        dt_min = min(dt_min, dt)
        t += dt
        n += 1
    return n, float(dt_min)


def forecast(model, n, n_steps, end, ranks=(1, 2), radius=RADIUS_REF, air=False):
    """{P: (wall s per simulated s, wall s of the whole run)} for each rank count P: the
    steps' cost over the simulated time, and with the start-up s0."""
    out = {}
    for p in ranks:
        per_step = step_wall(model, n, p, radius, air)
        out[p] = (per_step * n_steps / end, model.get("s0", 0.0) + per_step * n_steps)
    return out


def scene_forecast(scene, arrays, model, ranks):
    """What `cpmpar check` reports of a scene's cost, from its generated particles ``arrays``
    (cpmpar.geometry.generate): dict of the speed scale U, the step count and the smallest
    step, and the forecast on each of ``ranks`` (None without a model)."""
    from .particles import FLUID
    heavy = int(np.argmax([ph.density for ph in scene.phases]))
    hy = arrays["xt"][(arrays["kind"] == FLUID) & (arrays["phase"] == heavy), 1]
    u = speed_scale(scene, hy, scene.walls[0].polygon)
    n_steps, dt = steps(scene, u)
    fluid = arrays["kind"] == FLUID
    air = len(np.unique(arrays["phase"][fluid])) > 1
    fc = (forecast(model, len(arrays["gid"]), n_steps, scene.time.end, ranks, scene.numerics.radius, air)
          if model else None)
    return {"speed_scale": u, "steps": n_steps, "dt": dt, "forecast": fc}


def error_band(model, scene):
    """The accuracy-cost study's error for the scene's case class at the study's spacing
    nearest to the scene's (a line of text), or None when the study does not cover it."""
    band = (model.get("bands") or {}).get(scene.scene.name)
    if not band or not band.get("points"):
        return None
    q = min(band["points"], key=lambda q: abs(math.log(q["l0"] / scene.l0)))
    return (f"{band['quantity']}: {100 * q['err']:.2g} % at l0 = {q['l0']:g} m in the study "
            f"(against {band['reference']}; this scene: l0 = {scene.l0:g} m)")
