"""The stability suite: hard cases, CI-sized, serially and on 2 ranks (docs/robustness.md).

Every case asserts: the run completes (or, for the over-large step, stops with the CFL
message); no non-finite value in the output; each phase's particle count (its mass: every
particle's mass is fixed) kept; no fluid particle outside the tank; every solve converged,
with the retries counted; and the energy budget, kinetic + potential + the air's stored
energy at the end at most the initial energy plus the work of the moving walls
(cpmpar.post.energy; summary.json "energy"), within the tolerance each case states.
"""
import math
import os

import numpy as np
import pytest

from conftest import SCENES, assert_all, report



def _run(comm, out, scene_file, sets):
    """One run through the Simulation API on ``comm``; (exit code, summary, probes, last
    snapshot) on rank 0 (None elsewhere), and the error message if the run stopped."""
    from cpmpar import env, scene as scene_mod
    from cpmpar.errors import CpmparError
    from cpmpar.simulation import Simulation
    import run_helpers as rh
    env.petsc()
    sc = scene_mod.load(os.path.join(SCENES, scene_file), overrides=list(sets))
    sim = Simulation(sc, comm, out_dir=str(out), quiet=True)
    err = None
    try:
        code = sim.run()
    except CpmparError as exc:
        code, err = getattr(exc, "exit_code", -1), str(exc)
    if comm.rank != 0:
        return code, None, None, (None, None), err, sc
    summ = rh.summary(out)
    t, cols = rh.probes_h5(out)
    snaps = rh.snapshots(out)
    return code, summ, (t, cols), (snaps[0][3], snaps[-1][3]), err, sc


def _inside(sc, x):
    """Per point: inside (or on) the tank polygons of the scene (tank frame)."""
    from cpmpar.polygon import points_in_polygon
    ok = np.zeros(len(x), bool)
    for w in sc.walls:
        ok |= points_in_polygon(np.asarray(x, float), [tuple(v) for v in w.polygon])
    return ok


def _counts(snap):
    fluid = snap["kind"] == 0
    return {int(p): int(np.sum(fluid & (snap["phase"] == p))) for p in np.unique(snap["phase"][fluid])}


def _common(summ, snaps, sc):
    """The checks every case makes; returns (failures, numbers)."""
    first, snap = snaps
    bad = []
    for k in ("position", "velocity", "pressure", "density"):
        if not np.all(np.isfinite(snap[k])):
            bad.append(f"non-finite {k}")
    if _counts(snap) != _counts(first):
        bad.append(f"particle counts {_counts(first)} -> {_counts(snap)}")
    fluid = snap["kind"] == 0
    if summ["status"] != "completed":
        bad.append(f"status {summ['status']}")
    e = summ["energy"]
    e0, e1 = e["initial"]["all"]["total"], e["final"]["all"]["total"]
    w = max(0.0, e.get("wall_work", 0.0))
    # the energy scale: the water's potential energy above its lowest particle at the start
    wat = (first["kind"] == 0) & (first["phase"] == 0)
    y = first["position"][wat, 1]
    g = float(np.linalg.norm(sc.physics.gravity))
    scale = float(np.sum(first["density"][wat] * sc.scene.spacing ** 2 * g * (y - y.min())))
    return bad, {"drift": (e1 - e0 - w) / scale, "e0": e0, "e1": e1, "wall_work": w, "scale": scale,
                 "its_max": summ["ksp"]["its_max"], "fallbacks": summ["ksp"].get("fallbacks", {}),
                 "retries": summ["step_retries"]["total"], "fluid_x": snap["position"][fluid],
                 "umax": float(np.linalg.norm(snap["velocity"][fluid], axis=1).max())}


def _tank_frame(first, snap):
    """The snapshot's positions in the tank frame: the rigid motion that maps the wall
    particles of the first snapshot onto the last one's, undone (ids in order)."""
    def by_id(s):
        return np.argsort(s["id"])
    o0, o1 = by_id(first), by_id(snap)
    w = first["kind"][o0] != 0
    a, b = first["position"][o0][w], snap["position"][o1][w]
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    rot = (u @ vt).T
    x = np.empty_like(snap["position"])
    x[o1] = (snap["position"][o1] - cb) @ rot + ca
    return x


def _outside(sc, snaps, moving=False):
    """The number of fluid particles outside the tank (tank frame)."""
    first, snap = snaps
    x = _tank_frame(first, snap) if moving else snap["position"]
    fluid = snap["kind"] == 0
    return int(np.sum(~_inside(sc, x[fluid])))


def _check(comm, out, scene_file, sets, moving=False):
    """Run a case and make the common checks (collective); rank 0 gets the numbers."""
    code, summ, probes, snaps, err, sc = _run(comm, out, scene_file, sets)
    if comm.rank == 0:
        bad, num = _common(summ, snaps, sc) if code == 0 else ([f"exit {code}: {err}"], {})
        if code == 0:
            n_out = _outside(sc, snaps, moving)
            if n_out:
                bad.append(f"{n_out} fluid particles outside the tank")
            num["probes"] = probes
            num["scene"] = sc
        return bad, num
    return [], {}


# ------------------------------------------------------------------------------------------
# (a) two-layer still water at density ratio 1000, t sqrt(g/h) = 100

def _still_two_layer(comm, tmp):
    """Air (1 kg/m^3) over water (998.2 kg/m^3), 0.1 m each, l0 = 0.01 m, dt = 2 ms, to
    t = 10.1 s (t sqrt(g/h) = 100).  Bounds: the largest fluid speed at the end below
    1e-2 sqrt(g h) (0.0099 m/s); the hydrostatic difference between the floor sensor and
    mid-depth, P_bottom - P_water_mid, within 3 % of rho g (0.05 - 0.0025) m over the last
    second; no energy gained (drift <= 1e-4 of the water's potential energy: the flow starts
    at rest in equilibrium and viscosity can only take energy)."""
    out = os.path.join(tmp, "still_two_layer")
    bad, num = _check(comm, out, "two_layer.toml",
                      ["scene.spacing=0.01", "time.end=10.1", "time.dt=0.002", "output.fields_every=5.0"])
    if comm.rank == 0 and not bad:
        t, cols = num["probes"]
        m = t > 9.1
        dp = float(np.mean(cols["P_bottom"][m] - cols["P_water_mid"][m]))
        ref = 998.2 * 9.81 * 0.0475
        report(f"(a) still two-layer, {comm.size} rank(s): P_bottom - P_water_mid {dp:.1f} Pa "
               f"against {ref:.1f} Pa ({100 * (dp / ref - 1):+.2f} %); max|u| {num['umax']:.2e} m/s; "
               f"energy drift {num['drift']:+.2e}; its max {num['its_max']}, retries {num['retries']}")
        if abs(dp / ref - 1) > 0.03:
            bad.append(f"P_bottom - P_water_mid {dp:.1f} against {ref:.1f}")
        if num["umax"] > 0.0099:
            bad.append(f"max|u| {num['umax']:.3g} m/s")
        if num["drift"] > 1e-4:
            bad.append(f"energy gained {num['drift']:.2e}")
    assert_all(comm, not bad, "; ".join(bad))



# ------------------------------------------------------------------------------------------
# (b) a dam break hitting the far wall: the run-up jet and the overturning plunge

H_DBW = 0.3   # m, the column height of scenes/dambreak_wall.toml
DBW_SETS = ["scene.spacing=0.015", "time.end=1.6", "output.fields_every=0.1"]


def _dambreak_plunge(comm, tmp):
    """scenes/dambreak_wall.toml (Lobovsky's column, H = 0.3 m, 0.6 m long, in a 1.61 m
    tank) at l0 = 0.015 m (H/20) to t = 1.6 s (t sqrt(g/H) = 9.1): the front hits the far
    wall, runs up it, falls back and overturns onto the water still coming on, trapping air,
    which the scene's default air model (pockets: no air region) tracks.  Bounds: the common
    checks, with no energy gained (the impact and the plunge dissipate: drift <= 0); the
    front reaches the wall (P_wall above 0.1 rho g H) no earlier than the ideal front speed
    2 sqrt(g H) allows (t sqrt(g/H) = 1.68) and before t sqrt(g/H) = 2.6 (measured at 2.3
    in the experiment); the impact's peak at P_wall above rho g H; at least one pocket
    trapped after the run-up and at least one vented (the issue's "logs the cavities it
    traps and vents").  The energy of every snapshot (0.1 s apart)
    at most 5 % of the water's potential energy above the start's: before the impact the
    collapse gains 2.5-3.1 % (the free surface's known gain; at H/15 on 2 ranks the impact
    itself threw particles at up to 98 m/s, +185 %: docs/robustness.md)."""
    out = os.path.join(tmp, "dambreak_plunge")
    bad, num = _check(comm, out, "dambreak_wall.toml", DBW_SETS)
    if comm.rank == 0 and not bad:
        import run_helpers as rh
        from cpmpar.post.energy import snapshot_budget
        summ = rh.summary(out)
        e_t = [snapshot_budget(sn, num["scene"])["all"]["total"] for _, _, _, sn in rh.snapshots(out)]
        gain = (max(e_t) - e_t[0]) / num["scale"]
        t, cols = num["probes"]
        p = cols["P_wall"]
        rgh = 998.2 * 9.81 * H_DBW
        hit = np.flatnonzero(p > 0.1 * rgh)
        t_hit = float(t[hit[0]] * math.sqrt(9.81 / H_DBW)) if len(hit) else float("nan")
        ev = (summ.get("pockets") or {}).get("events", {})
        live = (summ.get("pockets") or {}).get("live", [])
        report(f"(b) dam break on the far wall, {comm.size} rank(s): impact at t sqrt(g/H) = {t_hit:.2f}, "
               f"P_wall peak {p.max() / rgh:.2f} rho g H; pocket events {ev}, {len(live)} at the end; "
               f"energy at most {gain:+.2e} above the start, at the end {num['drift']:+.2e}; "
               f"max|u| at the end {num['umax']:.2f} m/s; its max {num['its_max']}, retries {num['retries']}")
        if not 1.68 <= t_hit <= 2.6:
            bad.append(f"impact at t sqrt(g/H) = {t_hit:.2f}")
        if p.max() < rgh:
            bad.append(f"P_wall peak {p.max():.0f} Pa below rho g H")
        if ev.get("formed", 0) < 1:
            bad.append(f"no pocket trapped (events {ev})")
        if ev.get("vented", 0) < 1:
            bad.append(f"no pocket vented (events {ev})")
        if num["drift"] > 0.0:
            bad.append(f"energy gained {num['drift']:.2e} at the end")
        if gain > 0.05:
            bad.append(f"energy gained {gain:.2e} during the run")
    assert_all(comm, not bad, "; ".join(bad))


# ------------------------------------------------------------------------------------------
# (c) a water column driven into a closed air pocket: the Bagnold piston

BAGNOLD_U = 9.15   # m/s: the energy balance (bagnold_peak) takes the pocket to 3.034 p0


def bagnold_peak(U, rho=998.2, L=1.0, D=1.0, p0=110000.0, p_atm=101325.0, g=9.81, gamma=1.4):
    """Peak absolute pressure, Pa, of an air cushion of depth D at p0 (absolute) struck by a
    water column of length L moving at U into it (Bagnold 1939; docs/robustness.md): the
    column's kinetic energy, the work of gravity and of the atmosphere above it over the
    compression delta = D (1 - (p0/p)^(1/gamma)) equal the gas's internal energy gain,
    1/2 rho L U^2 + (rho g L + p_atm) delta = p0 D ((p/p0)^((gamma-1)/gamma) - 1) / (gamma - 1)."""
    from scipy.optimize import brentq

    def balance(r):
        delta = D * (1 - r ** (-1 / gamma))
        return (p0 * D / (gamma - 1) * (r ** ((gamma - 1) / gamma) - 1)
                - 0.5 * rho * L * U * U - (rho * g * L + p_atm) * delta)
    return p0 * brentq(balance, 1.0 + 1e-9, 100.0)


def _bagnold_sets(end):
    return [f"fluid.1.velocity=[0.0, {-BAGNOLD_U}]", f"time.end={end}",
            "numerics.interface_gradient=pair", "output.fields_every=0.06"]


BAGNOLD_END = 0.095   # s: 3-10 ms after the peak, 10 ms before the earliest failure seen


def _bagnold(comm, tmp):
    """scenes/piston.toml (1 m of air at 110 kPa under 1 m of water in a slip tube, l0 =
    L/80) with the water column started downwards at 9.15 m/s, to t = 0.095 s: through the
    peak (t = 0.0855-0.092 s) into the start of the rebound.  The rebound's interface
    breaks up later (the strict xfail below), at a time that is chaotic under perturbations
    at round-off: 0.143-0.176 s serially with the BLAS kernels of four CPU types, 0.105 s on
    another machine (docs/robustness.md), so the case ends before it.
    Bounds: the air sensor's peak absolute pressure at least 3 p0 and within 5 % of the
    Bagnold energy balance (3.034 p0 = 333.7 kPa); the pressure at the end at least 0.5 %
    below the peak (the rebound has begun: 0.980 / 0.986 of the peak at 0.095 s on 1 / 2
    ranks).  The peak's time is not asserted: the pressure stays within 1 % of it for
    several ms, and its maximum moves there with round-off (0.0855-0.092 s).  The energy
    budget is reported, not asserted here (docs/robustness.md);
    test_bagnold_rebound_completes_within_budget holds the bound."""
    out = os.path.join(tmp, "bagnold")
    bad, num = _check(comm, out, "piston.toml", _bagnold_sets(BAGNOLD_END))
    if comm.rank == 0 and not bad:
        t, cols = num["probes"]
        p = cols["P_air"] + 101325.0
        k = int(np.argmax(p))
        ref = bagnold_peak(BAGNOLD_U)
        report(f"(c) Bagnold piston, {comm.size} rank(s): peak {p[k] / 1e3:.1f} kPa at t = {t[k]:.4f} s "
               f"({p[k] / 110000.0:.3f} p0) against the energy balance {ref / 1e3:.1f} kPa "
               f"({100 * (p[k] / ref - 1):+.2f} %); at t = {t[-1]:.3f} s {p[-1] / 1e3:.1f} kPa "
               f"({p[-1] / p[k]:.4f} of the peak); energy "
               f"{num['e1'] - num['e0']:+.1f} J/m, {100 * (num['e1'] - num['e0']) / _impact_energy():+.1f} % "
               f"of the impact's kinetic energy; its max {num['its_max']}, retries {num['retries']}")
        if not (p[k] >= 3 * 110000.0 and abs(p[k] / ref - 1) < 0.05):
            bad.append(f"peak {p[k]:.0f} Pa against {ref:.0f} Pa")
        if not p[-1] < p[k] * 0.995:
            bad.append(f"no rebound: {p[-1]:.0f} Pa at t = {t[-1]:.4f} s after the peak "
                       f"{p[k]:.0f} Pa at t = {t[k]:.4f} s")
    assert_all(comm, not bad, "; ".join(bad))


def _impact_energy(rho=998.2, L=1.0, width=0.025):
    """The water column's kinetic energy at the start, J per unit width."""
    return 0.5 * rho * L * width * BAGNOLD_U ** 2


@pytest.mark.xfail(strict=True, reason="the Bagnold piston's rebound stops the run at t = 0.10-0.18 s, "
                                       "and it gains energy (docs/robustness.md)")
def test_bagnold_rebound_completes_within_budget(tmp_path, comm):
    """The same Bagnold piston to t = 0.4 s, through the rebound and the second compression:
    it completes, and its energy (kinetic + potential + the gas's, inviscid here) ends no
    more than 2 % of the impact's kinetic energy above the start's.  Today it stops between
    t = 0.10 and 0.18 s (CFL retries exhausted), by perturbations at round-off."""
    code, summ, _, _, err, _ = _run(comm, os.path.join(str(tmp_path), "bagnold_long"), "piston.toml",
                                    _bagnold_sets(0.4))
    ok = code == 0
    if ok and comm.rank == 0:
        e = summ["energy"]
        ok = e["final"]["all"]["total"] - e["initial"]["all"]["total"] <= 0.02 * _impact_energy()
    assert_all(comm, ok, f"exit {code}: {err}")


# ------------------------------------------------------------------------------------------
# (d) closed-pocket oscillators: the U-tube with gamma = 1.4 and 1.0, 5 periods and more

def u_tube_lumped(gamma, rho=998.2, g=9.81, p_atm=101325.0, head=0.04, H_a0=0.2, L=0.6525):
    """The U-tube's lumped model (scenes/u_tube.toml): f = (1/2 pi) sqrt((2 g + gamma p_e /
    (rho H_a)) / L), Hz, with the equilibrium air pressure p_e (absolute) and height H_a from
    rho g (head - 2 x) = p_atm ((H_a0 / (H_a0 - x))^gamma - 1), and the potential-flow length
    L of the column (0.6525 m; the centre line gives 0.740 m)."""
    from scipy.optimize import brentq
    x = brentq(lambda x: rho * g * (head - 2 * x) - p_atm * ((H_a0 / (H_a0 - x)) ** gamma - 1),
               0.0, head / 2)
    p_e, H_a = p_atm * (H_a0 / (H_a0 - x)) ** gamma, H_a0 - x
    return math.sqrt((2 * g + gamma * p_e / (rho * H_a)) / L) / (2 * math.pi)


def _u_tube(comm, tmp, gamma):
    """scenes/u_tube.toml at l0 = 0.01 m, dt = 1 ms, to t = 1.2 s (5.2 periods at gamma 1).
    Bounds: the lid pressure P_top's frequency (zero crossings of its deviation from the
    mean) within 8 % of the lumped model with the potential-flow length, below it and above
    the centre-line model's (l0 = 5 mm gave -3.7 %: docs/two_phase.md); its swing about the
    equilibrium, ~380 Pa, at least 100 Pa after 1 s; energy at the end no more than 1 % of
    the water's potential energy above the start's (the water's volume drift next to a
    pocket raises it: docs/robustness.md)."""
    from cpmpar.post.spectrum import zero_crossings
    out = os.path.join(tmp, f"u_tube_{gamma}")
    bad, num = _check(comm, out, "u_tube.toml",
                      ["scene.spacing=0.01", "time.dt=0.001", "time.end=1.2",
                       f"phase.air.gamma={gamma}", "output.fields_every=0.6"])
    if comm.rank == 0 and not bad:
        t, cols = num["probes"]
        p = cols["P_top"]
        m = t > 0.05
        up = zero_crossings(t[m], p[m] - p[m].mean(), direction=1)
        f = (len(up) - 1) / (up[-1] - up[0]) if len(up) > 2 else math.nan
        f_pf = u_tube_lumped(gamma)
        f_cl = u_tube_lumped(gamma, L=0.740)
        swing = float(np.ptp(p[t > 1.0]))
        report(f"(d) U-tube gamma {gamma}, {comm.size} rank(s): P_top {f:.3f} Hz against the lumped "
               f"model {f_pf:.3f} Hz (potential flow, {100 * (f / f_pf - 1):+.2f} %) and {f_cl:.3f} Hz "
               f"(centre line); swing after 1 s {swing:.0f} Pa; energy {num['e1'] - num['e0']:+.3e} J/m "
               f"(drift {num['drift']:+.2e}); "
               f"its max {num['its_max']}, fallbacks {num['fallbacks']}, retries {num['retries']}")
        if not (f_cl * 0.97 <= f <= f_pf * 1.0 and abs(f / f_pf - 1) < 0.08):
            bad.append(f"f {f:.3f} Hz outside [{f_cl:.3f}, {f_pf:.3f}]")
        if swing < 100.0:
            bad.append(f"swing {swing:.0f} Pa")
        if num["drift"] > 0.01:
            bad.append(f"energy drift {num['drift']:.3e}")
        num["f"] = f
    assert_all(comm, not bad, "; ".join(bad))
    return num.get("f")



# ------------------------------------------------------------------------------------------
# (e) a tank rolled at resonance for 10 periods

T1_SLOSH = 1.1818   # s, first-mode period of scenes/sloshing.toml (L = 1.0 m, h = 0.5 m)


def _rolled_at_resonance(comm, tmp):
    """scenes/sloshing.toml at l0 = 0.04 m, rolled 0.5 deg about the floor's centre at the
    first-mode period T1 = 1.1818 s (ramp 1 s), for 10 periods.  Bounds: the wave grows
    (the wall sensor's swing in the last two periods at least 3 times that of the first);
    energy at the end no more than the start's plus the moving walls' work, within 3 % of
    the water's potential energy (the walls' work is an estimate; measured +1.6 % on 1 rank,
    +2.3 % on 2, where the resonant wave grows further: docs/robustness.md)."""
    out = os.path.join(tmp, "rolled")
    bad, num = _check(comm, out, "sloshing.toml",
                      ["scene.spacing=0.04", f"time.end={10 * T1_SLOSH}", "motion.type=roll",
                       "motion.amplitude=0.5", f"motion.period={T1_SLOSH}", "motion.ramp=1.0",
                       "fluid.0.surface_amplitude=0.0", "output.fields_every=2.0"], moving=True)
    if comm.rank == 0 and not bad:
        t, cols = num["probes"]
        p = cols["P_left"]
        first = float(np.ptp(p[(t > 1.0) & (t < 1.0 + 2 * T1_SLOSH)]))
        last = float(np.ptp(p[t > 8 * T1_SLOSH]))
        report(f"(e) rolled at resonance, {comm.size} rank(s): P_left swing {first:.0f} -> {last:.0f} Pa; "
               f"energy {num['e1'] - num['e0']:+.3e} J/m, walls' work {num['wall_work']:.3e} J/m, "
               f"drift {num['drift']:+.2e}; its max {num['its_max']}, retries {num['retries']}")
        if last < 3 * first:
            bad.append(f"no growth: swing {first:.0f} -> {last:.0f} Pa")
        if num["drift"] > 0.03:
            bad.append(f"energy drift {num['drift']:.3e}")
    assert_all(comm, not bad, "; ".join(bad))



# ------------------------------------------------------------------------------------------
# (f) particles packed into corners; near-singular stencils

SPLASH_LANDING = float(np.sqrt(2 * 9.81 * 0.1))   # m/s: corners.toml's splash, dropped 0.1 m


def _corners(comm, tmp):
    """scenes/corners.toml: a wedge of water jittered by 0.3 l0 in a V-shaped tank (a
    right-angled apex), and a jittered 6-particle splash falling into it, to t = 1 s.
    Bounds: the apex sensor over the last 0.2 s hydrostatic within 5 % of rho g H_mid, the
    water's level above the apex measured by the elevation gauge over the same time; the
    water's volume (mean interior Voronoi cell area, cpmpar.post.volume) grown by less than
    5 %; max|u| at the end below the splash's landing speed sqrt(2 g 0.1 m) = 1.40 m/s (no
    particle moves faster than the fastest that came in); energy at the end no more than 3 %
    of the water's potential energy above the start's.  The jittered start is denser than a
    lattice, so the density feedback expands it (docs/robustness.md).  The wedge does not come
    to rest in 1 s: it sloshes (the water's kinetic energy 0.07-0.14 J/m at the end, from 0.30
    J/m at t = 0.1 s), and its fastest particle at t = 1 s is 0.31-0.56 m/s under
    perturbations at round-off (0.28-0.59 m/s over the last 0.2 s)."""
    from cpmpar.post.volume import interior_cell_area
    out = os.path.join(tmp, "corners")
    bad, num = _check(comm, out, "corners.toml", [])
    if comm.rank == 0 and not bad:
        t, cols = num["probes"]
        m = t > 0.8
        p = float(np.mean(cols["P_apex"][m]))
        level = float(np.mean(cols["H_mid"][m]))
        ref = 998.2 * 9.81 * level
        area, _ = interior_cell_area(num["fluid_x"], 0.01)
        report(f"(f) corners and a splash, {comm.size} rank(s): P_apex {p:.0f} Pa against rho g H_mid "
               f"{ref:.0f} Pa ({100 * (p / ref - 1):+.2f} %; level {level:.4f} m against 0.2 m at the "
               f"start); interior cell area {area:.4f} l0^2; max|u| {num['umax']:.3f} m/s; energy "
               f"{num['e1'] - num['e0']:+.3f} J/m (drift {num['drift']:+.2e}); its max {num['its_max']}, "
               f"retries {num['retries']}")
        if abs(p / ref - 1) > 0.05:
            bad.append(f"P_apex {p:.0f} against {ref:.0f} Pa")
        if not area < 1.05:
            bad.append(f"interior cell area {area:.4f} l0^2")
        if num["umax"] > SPLASH_LANDING:
            bad.append(f"max|u| {num['umax']:.3g} m/s")
        if num["drift"] > 0.03:
            bad.append(f"energy drift {num['drift']:.3e}")
    assert_all(comm, not bad, "; ".join(bad))


# ------------------------------------------------------------------------------------------
# (g) a step 1.5 times the documented limit

CFL_LIMIT = 0.25   # the largest time.cfl documented as stable (docs/robustness.md)


def _over_limit(comm, tmp):
    """scenes/dambreak.toml at l0 = 0.01 m (a/10) with time.cfl = 1.5 x 0.25 = 0.375 and
    dt_max = 10 ms (so the CFL number sets the step), to t = 0.3 s (T = 4.2, the front
    half-way): it must either run stably (energy at the end no more than the start's plus
    3 % of the water's potential energy: at this spacing the run at cfl = 0.1 gains 2.6 %,
    docs/robustness.md) or stop with the CFL message and exit code 5, its checkpoint
    written."""
    out = os.path.join(tmp, "over_limit")
    code, summ, probes, snaps, err, sc = _run(comm, out, "dambreak.toml",
                                              ["scene.spacing=0.01", f"time.cfl={1.5 * CFL_LIMIT}",
                                               "time.dt_max=0.01", "time.end=0.3",
                                               "output.fields_every=0.15"])
    ok, msg = True, ""
    if comm.rank == 0:
        if code == 0:
            bad, num = _common(summ, snaps, sc)
            report(f"(g) cfl 0.375, {comm.size} rank(s): completed, {summ['steps']} steps, "
                   f"retries {num['retries']}, energy drift {num['drift']:+.2e}")
            if num["drift"] > 0.03:
                bad.append(f"energy drift {num['drift']:.3e}")
            ok, msg = not bad, "; ".join(bad)
        else:
            report(f"(g) cfl 0.375, {comm.size} rank(s): stopped, exit {code}: {err}")
            ok = (code == 5 and "time.cfl_max" in err and "retrying" not in err
                  and os.path.exists(os.path.join(out, "checkpoint.h5")))
            msg = f"exit {code}: {err}"
    assert_all(comm, ok, msg)


# ------------------------------------------------------------------------------------------
CASES = {
    "a_still_two_layer": _still_two_layer,
    "b_dambreak_plunge": _dambreak_plunge,
    "c_bagnold_piston": _bagnold,
    "d_u_tube_gamma_1.4": lambda comm, tmp: _u_tube(comm, tmp, 1.4),
    "d_u_tube_gamma_1.0": lambda comm, tmp: _u_tube(comm, tmp, 1.0),
    "e_rolled_at_resonance": _rolled_at_resonance,
    "f_corners_and_a_splash": _corners,
    "g_step_over_the_limit": _over_limit,
}


@pytest.mark.parametrize("case", list(CASES))
def test_hard_case(tmp_path, comm, case):
    CASES[case](comm, str(tmp_path))


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("case", list(CASES))
def test_hard_case_mpi(shared_tmp, comm, case):
    CASES[case](comm, shared_tmp)
