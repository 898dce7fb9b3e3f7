"""The pocket air model (cpmpar/physics/pockets.py, physics.air = "pockets").

* The flood fill on synthetic grids: the fused run kernel equals a plain breadth-first fill
  and scipy's labelling; water touching diagonally closes a void; a void less than 3 cells
  (1.5 l0) across or smaller than 10 l0^2 is no pocket.
* Volume continuity: particles moved continuously into a void change its volume by exactly
  the area they sweep (to the fixed-point quantum), also as cells turn from void to water.
* The gas law and the bookkeeping: compression, merge (masses add), split (shared by
  volume, the pieces keep the pressure), venting, a pocket cut off from the atmosphere (at
  p_atm), collapse; the state survives a JSON round trip exactly.
* The scene's contradictions are one-line errors before any work.
* A short run: every step, the pocket's pressure is the gas law of its measured volume, the
  probe in the pocket reads it, and the volume moves continuously; at rest the pocket rings
  near the potential-flow frequency of the geometry.
* The closing: a film whose squares leave a sliver of 0.1 l0 closes the void on the grid
  (cells 90 % full) but not on the closing check's finer grid, so it stays atmosphere until
  the sliver shuts; in the inverted cup the pocket forms within one step of the water's
  squares closing the way out (resolved at l0/64, finer than the model's check).
* Checkpoint and restart carry the pockets bit for bit; 2 ranks build the same grid and the
  same pockets as 1 (MPI).
"""
import json
import math
import os

import numpy as np
import pytest

from conftest import SCENES, assert_all, report
from cpmpar import geometry, scene
from cpmpar.errors import SceneError
from cpmpar.physics import pockets as P

L0 = 0.01
BOX = f"""
[scene]
name = "box"
spacing = {L0}
[time]
end = 0.01
dt = 1e-3
[[wall]]
polygon = [[0.0, 0.0], [0.2, 0.0], [0.2, 0.2], [0.0, 0.2]]
[[fluid]]
phase = "water"
box = [[0.0, 0.0], [0.2, 0.15]]
"""


def _box(extra=()):
    return scene.loads(BOX, overrides=list(extra))


def _model(sc=None):
    sc = sc or _box()
    return P.AirPockets(sc, geometry.voids(sc))


def _water(mask):
    """A grid whose cells are full of water where ``mask`` is False, empty where True."""
    return np.where(mask, 0, P.FULL).astype(np.int32)


# the synthetic layout on the 40 x 40 cell grid of the box (h = 5 mm, l0^2 = 4 cells)
def _layout():
    v = np.zeros((40, 40), bool)
    v[30:, :] = True            # the atmosphere: 400 cells
    v[5:10, 5:15] = True        # pocket A: 50 cells = 12.5 l0^2
    v[5:10, 20:30] = True       # pocket B: 50 cells
    v[15:17, 5:8] = True        # a gap: 6 cells < 10 l0^2
    v[20:22, :] = True          # a slit two cells high, 80 cells = 20 l0^2: no 3 x 3 block
    return v


# ------------------------------------------------------------------------------------------
def test_flood_fill_matches_plain_and_scipy_labels():
    from scipy import ndimage
    rng = np.random.default_rng(3)
    inside = np.ones((60, 70), bool)
    inside[:, 65:] = False
    for trial in range(20):
        void = rng.random((60, 70)) < (0.3 + 0.02 * trial)
        water = _water(void)
        comp, n, vol, cells, core = P.analyse(water, inside)
        ref, nref = P.label(void & inside)
        lab, nlab = ndimage.label(void & inside)
        assert n == nref == nlab
        assert np.array_equal(np.where(comp > 0, comp, 0), ref)
        # scipy numbers the same components in the same (scan) order
        assert np.array_equal(ref, lab)
        v2, c2, k2 = P.measure(ref, nref, water, inside)
        assert np.array_equal(cells, c2) and np.array_equal(core, k2)
        assert np.allclose(vol / P.FULL, v2)       # full or empty cells: no band area
    # diagonal contact closes a void (4-connected voids)
    v = np.zeros((6, 6), bool)
    v[1:3, 1:3] = True
    v[3:5, 3:5] = True
    comp, n = P.label(v)
    assert n == 2


def test_synthetic_voids_atmosphere_and_size_rules():
    pk = _model()
    assert (pk.nx, pk.ny) == (40, 40) and pk.h == pytest.approx(0.005)
    ev = pk.start(_water(_layout()), 0.0)
    h2 = pk.h ** 2
    assert [e["event"] for e in ev] == ["set-up", "set-up"]
    vols = sorted(P_["V"] for P_ in pk.pockets.values())
    assert vols == pytest.approx([50 * h2, 50 * h2], rel=1e-12)
    assert all(P_["p"] == pytest.approx(pk.p_atm, rel=1e-14) for P_ in pk.pockets.values())
    own = pk.owner
    assert np.all(own[30:, :] == P.OPEN)                 # the largest void is the atmosphere
    assert np.all(own[15:17, 5:8] == P.SMALL)            # too small
    assert np.all(own[20:22, :] == P.SMALL)              # less than 1.5 l0 across
    assert sorted(P_["slot"] for P_ in pk.pockets.values()) == [1, 2]


def test_gas_law_merge_split_vent_form_collapse():
    pk = _model()
    v = _layout()
    pk.start(_water(v), 0.0)
    h2, pa, gam, rho = pk.h ** 2, pk.p_atm, pk.trapped.gamma, pk.trapped.rho_a
    a, b = sorted(pk.pockets)
    # compression: A loses its top row (40 of 50 cells)
    v[9, 5:15] = False
    pk.update(_water(v), 0.001)
    assert pk.pockets[a]["V"] == pytest.approx(40 * h2, rel=1e-12)
    assert pk.pockets[a]["p"] == pytest.approx(pa * (50 / 40) ** gam, rel=1e-12)
    assert pk.pockets[b]["p"] == pytest.approx(pa, rel=1e-12)
    m_a, m_b = pk.pockets[a]["mass"], pk.pockets[b]["mass"]
    assert m_a == pytest.approx(rho * 50 * h2, rel=1e-12)
    # merge: a channel joins A and B; the heavier keeps its id (here the first), masses add
    v[5:9, 15:20] = True
    ev = pk.update(_water(v), 0.002)
    assert list(pk.pockets) == [a]
    P_ = pk.pockets[a]
    assert P_["mass"] == pytest.approx(m_a + m_b, rel=1e-12)
    assert P_["V"] == pytest.approx((40 + 20 + 50) * h2, rel=1e-12)
    assert P_["p"] == pytest.approx(pa * ((m_a + m_b) / (rho * P_["V"])) ** gam, rel=1e-12)
    assert [(e["event"], e["pocket"]) for e in ev] == [("merged", b)]
    p_merged = P_["p"]
    # split: a water wall through the middle; the mass is shared by volume
    v[5:9, 17] = False
    ev = pk.update(_water(v), 0.003)
    assert len(pk.pockets) == 2 and [e["event"] for e in ev] == ["split"]
    ps = [Q["p"] for Q in pk.pockets.values()]
    assert ps[0] == pytest.approx(ps[1], rel=1e-12)
    assert sum(Q["mass"] for Q in pk.pockets.values()) == pytest.approx(m_a + m_b, rel=1e-12)
    assert ps[0] == pytest.approx(pa * ((m_a + m_b) / (rho * (110 - 4) * h2)) ** gam, rel=1e-12)
    assert ps[0] > p_merged                      # the wall took 4 cells
    # the larger piece (B's side, 58 cells) keeps the id, the other (48) is new
    c = max(pk.pockets)
    assert pk.pockets[a]["V"] == pytest.approx(58 * h2, rel=1e-12)
    assert pk.pockets[c]["V"] == pytest.approx(48 * h2, rel=1e-12)
    assert pk.pockets[c]["slot"] == 2            # the new piece takes the free slot
    # vent: B's side reaches the atmosphere through a shaft
    v[9:30, 25] = True
    ev = pk.update(_water(v), 0.004)
    assert [(e["event"], e["pocket"]) for e in ev] == [("vented", a)]
    assert list(pk.pockets) == [c] and np.all(pk.owner[5:9, 20:30] == P.OPEN)
    # formed: the shaft closes again, cutting B's side off the atmosphere, and a water row
    # cuts the atmosphere's lower part off (160 of 400 cells); the larger part stays the
    # atmosphere, the others are pockets at p_atm (no free slot is left for the second)
    v[9:30, 25] = False
    v[34, :] = False
    ev = pk.update(_water(v), 0.005)
    assert [e["event"] for e in ev] == ["formed", "formed"]
    e, d = sorted(pk.pockets)[1:]
    assert pk.pockets[e]["V"] == pytest.approx(57 * h2, rel=1e-12)     # the shaft took a cell
    assert pk.pockets[d]["V"] == pytest.approx(160 * h2, rel=1e-12)
    assert pk.pockets[d]["p"] == pytest.approx(pa, rel=1e-12)
    assert pk.pockets[e]["p"] == pytest.approx(pa, rel=1e-12)
    assert np.all(pk.owner[35:, :] == P.OPEN)
    assert (pk.pockets[e]["slot"], pk.pockets[d]["slot"]) == (1, None)
    assert list(pk.slot_values()[2:]) == pytest.approx([48 * h2, pk.pockets[c]["p"] - pa])
    # collapse: A's side shrinks to 8 cells (2 l0^2 < 4 l0^2)
    v[5:9, 5:17] = False
    v[5:7, 5:9] = True
    ev = pk.update(_water(v), 0.006)
    assert [(x["event"], x["pocket"]) for x in ev] == [("collapsed", c)]
    assert list(pk.pockets) == [e, d]
    # state round trip (JSON): the next update is identical
    st = json.loads(json.dumps(pk.state()))
    pk2 = _model()
    pk2.set_state(st)
    v[31:34, 0:3] = False
    snap = pk.snapshot()
    e1 = pk.update(_water(v), 0.007)
    e2 = pk2.update(_water(v), 0.007)
    assert e1 == e2 and pk.state() == pk2.state()
    # a step retry: back to the snapshot, the same update again
    after = pk.state()
    pk.restore(snap)
    assert pk.update(_water(v), 0.007) == e1 and pk.state() == after


@pytest.mark.parametrize("gamma", [1.4, 1.0])
def test_pocket_energy_is_the_work_done_on_its_gas(gamma):
    """Gas.energy (the pockets' share of the energy budget): zero at p_atm, and its change
    along a compression from V_a to V_a/3 and back out to 2 V_a is the work of the gauge
    pressure, -integral (p - p_atm) dV (scipy quad, to 1e-9 relative)."""
    from scipy.integrate import quad
    p_atm, rho_a, m = 101325.0, 1.204, 0.03
    gas = P.Gas("air", gamma, rho_a)
    Va = m / rho_a
    assert gas.energy(m, Va, p_atm) == pytest.approx(0.0, abs=1e-9 * p_atm * Va)
    for V in (Va / 3, 2 * Va):
        work, _ = quad(lambda v: -(gas.pressure(m, v, p_atm) - p_atm), Va, V, epsabs=0, epsrel=1e-12)
        assert gas.energy(m, V, p_atm) == pytest.approx(work, rel=1e-9)
    assert gas.energy(m, Va / 3, p_atm) > 0 and gas.energy(m, 2 * Va, p_atm) > 0


def test_volume_is_continuous_as_water_moves_in():
    """A lattice of particles (squares l0 x l0) fills the box but for a 6 l0 x 4 l0 hole and
    the atmosphere above 0.15 m; the row under the hole rises by d into it: the hole's
    volume is (24 - 6 d / l0) l0^2, continuous through d = 0.25 l0, where its lowest cells turn
    from void to water, to within the fixed-point quantum."""
    sc = _box()
    pk = _model(sc)
    xs = (np.arange(20) + 0.5) * L0
    ys = (np.arange(15) + 0.5) * L0
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    hole = (pts[:, 0] > 0.07) & (pts[:, 0] < 0.13) & (pts[:, 1] > 0.05) & (pts[:, 1] < 0.09)
    below = (pts[:, 0] > 0.07) & (pts[:, 0] < 0.13) & (np.abs(pts[:, 1] - 0.045) < 1e-9)
    base = pts[~hole]
    rows = below[~hole]
    pk.start(pk.deposit(base).copy(), 0.0)
    (pid,) = pk.pockets
    assert pk.pockets[pid]["V"] == pytest.approx(24 * L0 ** 2, rel=1e-12)
    ds = np.linspace(0.0, 0.6, 61) * L0
    V = []
    for k, d in enumerate(ds):
        x = base.copy()
        x[rows, 1] += d
        pk.update(pk.deposit(x).copy(), 0.001 * (k + 1))
        V.append(pk.pockets[pid]["V"])
    V = np.array(V)
    exact = (24 - 6 * ds / L0) * L0 ** 2
    quantum = 6 * L0 * pk.h / P.QUANT          # one quantum of the rising edge, 6 l0 long
    assert np.abs(V - exact).max() <= quantum * 1.01, np.abs(V - exact).max() / quantum
    assert np.all(np.diff(V) < 0)
    # the cells under the hole turned to water at d = 0.25 l0, and the volume did not jump
    jumps = np.abs(np.diff(V) - np.diff(exact))
    assert jumps.max() <= 2 * quantum


def test_row_codes_sample_along_the_normal_then_nearby():
    pk = _model()
    v = _layout()
    pk.start(_water(v), 0.0)
    a = min(pk.pockets)
    h = pk.h
    # a row just below pocket A's floor (y = 5 h), normal up: pocket A
    xt = np.array([[10 * h, 4.5 * h], [10 * h, 4.5 * h], [10 * h, 29.0 * h], [36 * h, 12 * h]])
    nt = np.array([[0.0, 1.0], [0.0, -1.0], [0.0, 1.0], [1.0, 0.0]])
    codes = pk.row_codes(xt, nt)
    assert codes[0] == a + 1            # along the normal
    assert codes[1] == a + 1            # normal into the water: the nearest void cell
    assert codes[2] == P.OPEN
    assert codes[3] == P.WATER          # nothing within 1.5 l0
    assert pk.pressure_at(np.array([[10 * h, 7 * h], [3 * h, 35 * h], [36 * h, 12 * h]]))[:2] == \
        pytest.approx([0.0, 0.0])


# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, overrides, match", [
    # compressible air particles bordering the open air (a gap above them)
    (open(os.path.join(SCENES, "two_layer.toml")).read(),
     ["fluid.1.box=[[0.0, 0.1], [0.1, 0.18]]", "phase.air.behaviour=compressible"],
     r"fluid\[1\]\.box = .*compressible air particles border the open, unsimulated air"),
    # a pocket region open to the atmosphere
    (open(os.path.join(SCENES, "two_layer.toml")).read(),
     ["fluid.1.box=[[0.0, 0.1], [0.1, 0.18]]", "phase.air.behaviour=compressible",
      "physics.air=pockets"],
     r"fluid\[1\]\.box = .*not closed by water and walls"),
    # an incompressible pocket region
    (open(os.path.join(SCENES, "two_layer.toml")).read(), ["physics.air=pockets"],
     r"fluid\[1\]\.box = .*follows the gas law, but phase 'air' is incompressible"),
    # a pocket region smaller than a pocket
    (BOX + '[[fluid]]\nphase = "air"\nbox = [[0.05, 0.05], [0.07, 0.07]]\nbehaviour = "compressible"\n'
     'overlay = true\n', ["physics.air=pockets"],
     r"fluid\[1\]\.box = .*holds 4 lattice points, less than the smallest pocket \(10 l0\^2\)"),
    (BOX, ["physics.air=bubbles"], r"physics\.air = 'bubbles': must be one of"),
    (BOX, ["output.pocket_slots=-1"], r"output\.pocket_slots = -1: must be in \[0, 50\]"),
    (BOX + '\n[[probe]]\nname = "pocket2_p"\nat = [0.1, 0.1]\n', [],
     r"probe\[0\]\.name = 'pocket2_p': is the name of a pocket probe column"),
])
def test_bad_air_inputs_are_one_line_scene_errors(text, overrides, match):
    with pytest.raises(SceneError, match=match) as exc:
        scene.loads(text, overrides=overrides)
    assert "\n" not in str(exc.value)


def test_the_scene_chooses_the_air_model():
    from cpmpar.models import choose
    sc = scene.load(os.path.join(SCENES, "slosh_connected.toml"))
    m = choose(sc)
    assert m.air == "particles" and m.pockets is None and m.gas is not None
    sc = scene.load(os.path.join(SCENES, "slosh_connected.toml"), overrides=["physics.air=pockets"])
    sv = geometry.survey(sc)
    m = choose(sc, sv)
    # no air particle: one phase, no gas law, no wall ghosts; the pocket at set-up is listed
    assert m.air == "pockets" and m.gas is None and m.wall_ghosts is None
    assert sv["phases"] == {0: 1953} and sv["compressible"] == 0
    assert "1 pocket at set-up: fluid[1] V0 = 0.0234 m^2 at 101325 Pa" in m.details["air pockets"]
    # no compressible particle: the source is that of a single-phase scene (expansion
    # feedback and position correction on)
    assert m.source.expansion and m.source.position
    # none: the air region is left empty, at p_atm
    m = choose(scene.load(os.path.join(SCENES, "slosh_connected.toml"), overrides=["physics.air=none"]))
    assert m.pockets is None and m.gas is None and "left empty" in m.reasons["air pockets"]
    # a tank the fluid fills has nothing to detect
    m = choose(scene.load(os.path.join(SCENES, "two_layer.toml"), overrides=["physics.air=none"]))
    assert m.pockets is None


# ------------------------------------------------------------------------------------------
def _connected(extra=(), dp=500.0):
    path = os.path.join(SCENES, "slosh_connected.toml")
    p_atm = scene.load(path).physics.p_atm
    return scene.load(path, overrides=["motion.type=none", "physics.air=pockets",
                                       f"phase.air.p0={p_atm + dp}"] + list(extra))


def _history(st, sc, n):
    names = st.probe_names()
    rows = []
    t = 0.0
    for k in range(n):
        st.step(t, sc.time.dt)
        t += sc.time.dt
        rows.append([t] + list(st.probe_values))
    return names, np.array(rows)


@pytest.mark.timeout(300)
def test_short_pocket_run_follows_the_gas_law():
    """60 steps of the connected tank at rest with its pocket given 500 Pa above p_atm:
    (p_atm + p) V^gamma stays at its set-up value to round-off, P_A1 (a wall sensor in the
    pocket) reads the pocket's pressure, and the volume moves smoothly: less than 0.05 l0^2
    a step (the pocket's surface moves at up to 5 cm/s), and from one step to the next the
    change changes by less than 30 % of its largest value (no jumps)."""
    from mpi4py import MPI
    from cpmpar.stepper import Stepper
    sc = _connected()
    st = Stepper(sc, MPI.COMM_SELF)
    try:
        ev = st.pop_pocket_events()
        assert [e["event"] for e in ev] == ["set-up"] and ev[0]["p_gauge_pa"] == pytest.approx(500.0)
        V0 = ev[0]["volume_m2"]
        assert V0 == pytest.approx(0.06 * 0.39, rel=1e-12)
        names, h = _history(st, sc, 60)
        assert "pockets" in st.timers.s and "gas_law" not in st.timers.s
    finally:
        st.destroy()
    V, p = h[:, 1 + names.index("pocket1_V")], h[:, 1 + names.index("pocket1_p")]
    assert np.all(h[:, 1 + names.index("pocket2_V")] == 0.0)       # a free slot
    gam, pa = sc.phases[1].gamma, sc.physics.p_atm
    inv = (pa + p) * V ** gam
    assert np.abs(inv / ((pa + 500.0) * V0 ** gam) - 1).max() < 1e-12
    assert np.array_equal(h[:, 1 + names.index("P_A1")], p)
    dV = np.diff(V)
    jerk = np.abs(np.diff(dV)).max() / np.abs(dV).max()
    report(f"pocket run: V {V[0]:.6g} -> {V[-1]:.6g} m^2, p {p[0]:.1f} -> {p[-1]:.1f} Pa; "
           f"max |dV| {np.abs(dV).max():.3g} m^2 a step, its largest change {jerk:.3f} of it")
    assert np.abs(dV).max() < 0.05 * sc.l0 ** 2
    assert jerk < 0.3              # no jump: the volume moves with the water
    assert p[-1] < 400.0           # the pocket expands, pushing the water down the right tank


@pytest.mark.timeout(600)
def test_pocket_at_rest_rings_near_the_potential_flow_frequency():
    """The connected tank at rest, its pocket 500 Pa above p_atm, with the pocket model (no
    air particles): P_A1 rings as a damped sinusoid within 5 % of the potential-flow
    frequency with the hydrostatic spring (6.55 Hz) and within 2 % of the particle model's
    6.396 Hz at this spacing (test_two_phase.py); measured 6.431 Hz.  The damping is
    reported, not asserted: like the particle model's (-0.45 /s) it is negative with the
    expansion feedback on (measured -0.40 /s; docs/robustness.md)."""
    from mpi4py import MPI
    from cpmpar.post.spectrum import ringing_fit
    from cpmpar.stepper import Stepper
    sc = _connected()
    st = Stepper(sc, MPI.COMM_SELF)
    try:
        names, h = _history(st, sc, 400)
        share = st.timers.s["pockets"] / sum(st.timers.s.values())
    finally:
        st.destroy()
    fit = ringing_fit(h[:, 0], h[:, 1 + names.index("P_A1")], 6.3, 500.0)
    report(f"pocket model at rest: f = {fit['f_hz']:.4f} Hz, damping {fit['damping']:.3f} /s, "
           f"mean {fit['mean']:.2f} Pa, residual {fit['residual']:.2f} Pa; pockets {100 * share:.1f} % of the step")
    assert abs(fit["f_hz"] / 6.55 - 1) < 0.05
    assert abs(fit["f_hz"] / 6.396 - 1) < 0.02
    assert fit["residual"] < 0.03 * 500.0


@pytest.mark.timeout(300)
def test_pockets_survive_checkpoint_and_restart(tmp_path):
    """20 steps in one run and 10 + a restart of 10 more give the same probe files (the
    pocket columns included) bit for bit, and the checkpoint carries the pocket state."""
    from mpi4py import MPI
    from cpmpar.io.checkpoint import read_checkpoint
    from cpmpar.simulation import Simulation
    from run_helpers import probes_h5
    comm = MPI.COMM_WORLD
    if comm.size > 1:
        pytest.skip("serial")
    path = os.path.join(SCENES, "slosh_connected.toml")
    # bit for bit needs a fresh AMG hierarchy every step (a restart starts with one)
    base = ["physics.air=pockets", "output.fields_every=0", "output.checkpoint_wall=0",
            "solver.reuse_pc=0"]

    def run(out, end, restart=None):
        sc = scene.load(path, overrides=base + [f"time.end={end}"])
        return Simulation(sc, comm, out_dir=str(out), restart=restart, quiet=True,
                          handle_signals=False).run()

    assert run(tmp_path / "a", 0.02) == 0
    assert run(tmp_path / "b", 0.01) == 0
    _, meta = read_checkpoint(comm, str(tmp_path / "b" / "checkpoint.h5"))
    assert meta["pockets"]["pockets"][0][0] == 1 and meta["pocket_slots"] == 2
    assert run(tmp_path / "b", 0.02, restart=str(tmp_path / "b" / "checkpoint.h5")) == 0
    ta, ca = probes_h5(tmp_path / "a")
    tb, cb = probes_h5(tmp_path / "b")
    assert np.array_equal(ta, tb) and set(ca) == set(cb)
    for k in ca:
        assert np.array_equal(ca[k], cb[k]), k
    summ = json.load(open(tmp_path / "b" / "summary.json"))
    assert summ["pockets"]["events"] == {"set-up": 1} and len(summ["pockets"]["live"]) == 1
    log = open(tmp_path / "a" / "log.txt").read()
    assert "pocket 1 set-up at t = 0 s: V = 0.0234 m^2, p = 0 Pa gauge, slot 1 (fluid[1])" in log


# ------------------------------------------------------------------------------------------
@pytest.mark.mpi(min_size=2)
@pytest.mark.timeout(300)
def test_pockets_rank_independence(comm):
    """On 2 ranks the summed grid equals the serial deposit of all the particles bit for
    bit (also after the water moved), every rank holds the same pockets after every step,
    and 30 steps (solver.rtol 1e-12) give the serial run's pocket volumes and pressures."""
    from mpi4py import MPI
    from cpmpar.parallel.comm import gather_all_arrays
    from cpmpar.particles import FLUID
    from cpmpar.stepper import Stepper
    sc = _connected(["solver.rtol=1e-12"])
    st = Stepper(sc, comm)
    pk = st.models.pockets
    try:
        n = st.ps.n_own
        xt = st.ps["x"][:n][st.ps["kind"][:n] == FLUID]
        mine = st._pockets_grid(xt, timed=False).copy()
        allx = gather_all_arrays(comm, {"x": xt})["x"]
        ok = np.array_equal(mine, pk.deposit(allx))
        assert_all(comm, ok, "the summed grid differs from the serial deposit")
        # the water moved, and one rank lost half of its: only the box of the last deposit
        # is zeroed and only the box of every rank's deposit is summed, and no trace is left
        xt2 = xt + np.array([0.05, 0.02]) if comm.rank == 0 else xt[: len(xt) // 2]
        mine2 = st._pockets_grid(xt2, timed=False).copy()
        allx2 = gather_all_arrays(comm, {"x": xt2})["x"]
        ok = np.array_equal(mine2, pk.deposit(allx2, out=pk.new_grid())) and mine2.any()
        assert_all(comm, ok, "the summed grid of moved water differs from the serial deposit")
        # the closing check's finer window grid, summed the same way
        win = ((0.1, 0.05), pk.h / P.REFINE, 200, 160)
        ok = np.array_equal(st._pockets_window(xt, *win), pk.deposit_window(allx, *win))
        assert_all(comm, ok, "the summed window grid differs from the serial deposit")
        same = True
        names = st.probe_names()
        hist = []
        t = 0.0
        for k in range(30):
            st.step(t, sc.time.dt)
            t += sc.time.dt
            s = json.dumps(pk.state(), sort_keys=True)
            same &= len(set(comm.allgather(s))) == 1
            hist.append(np.array(st.probe_values))
        assert_all(comm, same, "ranks hold different pockets")
    finally:
        st.destroy()
    par = np.array(hist)
    ser = None
    if comm.rank == 0:
        st1 = Stepper(sc, MPI.COMM_SELF)
        try:
            _, h1 = _history(st1, sc, 30)
        finally:
            st1.destroy()
        ser = h1[:, 1:]
    ser = comm.bcast(ser, root=0)
    iv, ip = names.index("pocket1_V"), names.index("pocket1_p")
    dv = np.abs(par[:, iv] - ser[:, iv]).max()
    dp = np.abs(par[:, ip] - ser[:, ip]).max()
    assert_all(comm, dv < 1e-9 * 0.0234 and dp < 1e-3, f"dV {dv:.3e} m^2, dp {dp:.3e} Pa")


def test_vents_name_the_atmosphere():
    """With physics.vents every void that holds a vent is atmosphere, whatever its size: a
    void cut off the atmosphere away from the vents is a pocket even when it is the larger
    part; two separate vented voids are both atmosphere."""
    sc = _box(["physics.vents=[[0.1, 0.19]]"])
    pk = _model(sc)
    assert pk.vents.tolist() == [[38, 20]]
    v = _layout()
    pk.vents = np.array([[38, 20], [7, 10]])        # the top, and pocket A's void
    pk.start(_water(v), 0.0)
    assert len(pk.pockets) == 1 and np.all(pk.owner[5:10, 5:15] == P.OPEN)
    # a water row at 37 leaves the vent in the top part (2 rows, 80 cells): the lower part
    # (7 rows, 280 cells) is cut off
    v[37, :] = False
    ev = pk.update(_water(v), 0.001)
    assert [e["event"] for e in ev] == ["formed"]
    new = max(pk.pockets)
    assert pk.pockets[new]["V"] == pytest.approx(280 * pk.h ** 2, rel=1e-12)
    assert np.all(pk.owner[38:, :] == P.OPEN) and np.all(pk.owner[5:10, 5:15] == P.OPEN)
    # the vent at y = 0.19 m in a scene: the void there is the atmosphere at set-up
    from cpmpar.models import choose
    m = choose(sc)
    assert "atmosphere: the voids at the 1 vent point (1 at set-up)" in m.details["air pockets"]
    with pytest.raises(SceneError, match=r"physics\.vents\[0\] = \[0\.1, 0\.1\]: lies in the fluid"):
        _box(["physics.vents=[[0.1, 0.1]]"])


def test_a_porous_film_does_not_seal_a_pocket():
    """A void cut off the atmosphere by a row of cells 70 % full (water at 1/2 closes it, but
    it is spray or a porous film: less than SEAL_FRACTION = 0.75) stays atmosphere; when the
    row fills to 95 % the void is a pocket at p_atm."""
    pk = _model()
    v = np.zeros((40, 40), bool)
    v[30:, :] = True
    pk.start(_water(v), 0.0)
    w = _water(v)
    w[34, :] = int(0.7 * P.FULL)
    assert pk.update(w, 0.001) == [] and not pk.pockets
    assert np.all(pk.owner[30:34, :] == P.OPEN)
    w[34, :] = int(0.95 * P.FULL)
    ev = pk.update(w, 0.002)
    assert [(e["event"], e["detail"]) for e in ev] == [("formed", "cut off from the atmosphere")]
    (P_,) = pk.pockets.values()
    assert P_["p"] == pytest.approx(pk.p_atm, rel=1e-12)
    # its 160 cells and the uncovered 5 % of the film above it (the band goes to the first void)
    assert P_["V"] == pytest.approx((160 + 0.05 * 40) * pk.h ** 2, rel=1e-6)


def _film(gap):
    """Water to y = 0.10 m in the box, a void 2 l0 tall above it, then a film one particle
    thick (centres at y = 0.125 m) whose two halves leave a sliver ``gap`` (m) at x = 0.1 m;
    above it the atmosphere.  Fluid positions (n, 2)."""
    c = (np.arange(20) + 0.5) * L0
    X, Y = np.meshgrid(c, c[:10])
    bulk = np.stack([X.ravel(), Y.ravel()], axis=1)
    fx = c + np.where(c < 0.1, -0.5, 0.5) * gap
    film = np.stack([fx, np.full(20, 0.125)], axis=1)
    return np.concatenate([bulk, film])


def test_a_void_closes_when_the_water_squares_meet():
    """A film that the grid's half-full cells close (the sliver of 0.1 l0 leaves its cells 90 %
    full: above SEAL_FRACTION too) but whose squares do not meet: the closing check's finer
    grid (l0/32) still joins the void to the atmosphere, so it is no pocket; without the
    check the grid alone would have made it one.  When the sliver shuts, the void is a
    pocket at p_atm, cut off from the atmosphere."""
    pk = _model()
    pk.start(pk.deposit(_film(0.0)[:200]).copy(), 0.0)   # no film yet: the void is atmosphere
    assert not pk.pockets
    x = _film(0.1 * L0)
    w = pk.deposit(x).copy()
    assert np.allclose(w[24, 19:21] / P.FULL, 0.9, atol=1e-3)   # the sliver's two cells
    fine = lambda *win: pk.deposit_window(x, *win)
    snap = pk.snapshot()
    assert pk.update(w, 0.001, fine=fine) == [] and not pk.pockets
    assert np.all(pk.owner[20:24, :] == P.OPEN)
    pk.restore(snap)
    ev = pk.update(w, 0.001)                         # the grid alone closes it
    assert [e["event"] for e in ev] == ["formed"]
    pk.restore(snap)
    pk.update(w, 0.001, fine=fine)
    x = _film(0.0)
    ev = pk.update(pk.deposit(x).copy(), 0.002, fine=lambda *win: pk.deposit_window(x, *win))
    assert [(e["event"], e["detail"]) for e in ev] == [("formed", "cut off from the atmosphere")]
    (P_,) = pk.pockets.values()
    assert P_["p"] == pytest.approx(pk.p_atm, rel=1e-12)
    assert P_["V"] == pytest.approx(2 * L0 * 0.2, rel=1e-6)   # the 2 l0 x 0.2 m void


def _cup_way_out_closed(x, l0):
    """Whether the union of the water particles' squares (side l0), resolved at l0/64,
    separates the cup's air (0.40, 0.39) from the open column's (0.20, 0.39) in
    scenes/cup_filling.toml (the model's own outline of the water, finer than its check)."""
    from scipy import ndimage
    from cpmpar.polygon import points_in_polygon
    sc = _cup_scene()
    lo, hi, h = np.array([0.15, 0.20]), np.array([0.50, 0.40]), l0 / 64
    nx, ny = int(round((hi[0] - lo[0]) / h)), int(round((hi[1] - lo[1]) / h))
    g = np.zeros((ny, nx), np.int32)
    P._deposit(np.ascontiguousarray(x), lo[0], lo[1], 1.0 / h, 64 * P.QUANT, nx, ny, g)
    if not hasattr(_cup_way_out_closed, "inside"):
        I, J = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
        c = np.stack([lo[0] + (I.ravel() + 0.5) * h, lo[1] + (J.ravel() + 0.5) * h], axis=1)
        _cup_way_out_closed.inside = points_in_polygon(c, sc.walls[0].polygon).reshape(ny, nx)
    lab, _ = ndimage.label(_cup_way_out_closed.inside & (g < P.FULL // 2))
    a = lab[int((0.39 - lo[1]) / h), int((0.40 - lo[0]) / h)]
    b = lab[int((0.39 - lo[1]) / h), int((0.20 - lo[0]) / h)]
    return a == 0 or a != b


def _cup_scene():
    return scene.load(os.path.join(SCENES, "cup_filling.toml"))


def test_the_cup_pocket_forms_within_a_step_of_its_closing():
    """scenes/cup_filling.toml, 1 rank: the cup's air becomes a pocket ("formed", cut off from
    the atmosphere) within one step of the first step at which the water's squares close
    its way out under the lip (at l0/64).  The grid alone (h = l0/2) closed it 14-15 steps
    before that, at t = 0.199 s (docs/two_phase.md)."""
    from mpi4py import MPI
    from cpmpar.particles import FLUID
    from cpmpar.stepper import Stepper
    sc = _cup_scene()
    st = Stepper(sc, MPI.COMM_SELF)
    try:
        st.pop_pocket_events()
        t, dt = 0.0, sc.time.dt
        k_formed = k_closed = None
        for k in range(1, 261):
            st.step(t, dt)
            t += dt
            ev = [e for e in st.pop_pocket_events() if e["event"] == "formed"]
            if ev and k_formed is None:
                k_formed = k
            if k >= 180 and k_closed is None:
                n = st.ps.n_own
                if _cup_way_out_closed(st.ps["x"][:n][st.ps["kind"][:n] == FLUID], sc.l0):
                    k_closed = k
            if k_formed is not None and k_closed is not None:
                break
    finally:
        st.destroy()
    report(f"cup: the pocket formed at step {k_formed}, the water's squares closed its way out "
           f"at step {k_closed} (dt = {dt:g} s)")
    assert k_formed is not None and k_closed is not None, (k_formed, k_closed)
    assert abs(k_formed - k_closed) <= 1, (k_formed, k_closed)
