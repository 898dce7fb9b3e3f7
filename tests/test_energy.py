"""The energy budget of a particle state (cpmpar/post/energy.py) against exact values.

* kinetic and potential energy of a lattice block moving and lifted (closed forms);
* the stored energy of a compressible particle compressed along its polytropic law equals the
  work done on it, -int (p - p_atm) dV, integrated numerically, for gamma = 1.4 and 1.0.
"""
import math
import os

import numpy as np
import pytest
from scipy.integrate import quad

from conftest import SCENES
from cpmpar import scene
from cpmpar.particles import FLUID
from cpmpar.post.energy import budget


def _piston():
    return scene.load(os.path.join(SCENES, "piston.toml"))


def test_kinetic_and_potential_of_a_block():
    sc = scene.load(os.path.join(SCENES, "dambreak.toml"))
    l0 = sc.l0
    n = 40
    x = np.c_[np.arange(n) * l0, np.full(n, 0.3)]
    u = np.tile([1.5, -2.0], (n, 1))
    zeros = np.zeros(n)
    b = budget(x, u, zeros, np.full(n, 1000.0), np.zeros(n, int), np.full(n, FLUID), zeros.astype(int), sc)
    m = 1000.0 * l0 * l0
    assert b["water"]["kinetic"] == pytest.approx(n * m * 0.5 * 6.25, rel=1e-14)
    assert b["water"]["potential"] == pytest.approx(n * m * 9.81 * 0.3, rel=1e-14)
    assert b["water"]["gas"] == 0.0 and b["all"]["total"] == pytest.approx(n * m * (3.125 + 9.81 * 0.3))
    # boundary particles carry no energy
    b2 = budget(x, u, zeros, np.full(n, 1000.0), np.zeros(n, int), np.full(n, 1), zeros.astype(int), sc)
    assert b2["all"]["total"] == 0.0


@pytest.mark.parametrize("gamma", [1.4, 1.0])
def test_gas_energy_is_the_compression_work(gamma):
    sc = _piston()
    sc = scene.with_overrides(sc, phases=tuple(
        p if p.name != "air" else type(p)(**{**p.__dict__, "gamma": gamma}) for p in sc.phases))
    air = [p for p in sc.phases if p.name == "air"][0]
    p_atm = sc.physics.p_atm
    l0 = sc.l0
    V0 = l0 * l0
    rho0 = air.density * (air.p0 / p_atm) ** (1 / gamma)
    m = rho0 * V0
    for ratio in (0.5, 0.8, 1.3):
        V = ratio * V0
        p_abs = air.p0 * (V0 / V) ** gamma
        rho = m / V
        b = budget(np.zeros((1, 2)), np.zeros((1, 2)), np.array([p_abs - p_atm]), np.array([rho]),
                   np.array([1]), np.array([FLUID]), np.array([1]), sc)
        work, _ = quad(lambda v: -(air.p0 * (V0 / v) ** gamma - p_atm), V0, V, epsabs=0, epsrel=1e-12)
        assert b["air"]["gas"] == pytest.approx(work, rel=1e-9), (gamma, ratio)
        assert math.isclose(b["air"]["kinetic"], 0.0) and b["air"]["potential"] == 0.0


@pytest.mark.parametrize("case, end", [("dambreak.toml", 0.2), ("slosh_connected.toml", 0.04)])
def test_the_ledger_closes_the_budget(tmp_path, case, end):
    """The energy ledger books every sub-operation's change of the fluid's kinetic and
    potential energy, so its entries sum to the change of the fluid's kinetic + potential
    energy between the first and the last state, to round-off: the dam break (single phase,
    200 steps at l0 = 0.02 m) and the rolled connected tank (water and air particles)."""
    import json
    from mpi4py import MPI
    from cpmpar import env
    from cpmpar.simulation import Simulation
    env.petsc()
    ov = [f"time.end={end!r}", "output.fields_every=0.0"]
    if case == "dambreak.toml":
        ov += ["scene.spacing=0.02", "time.dt=1e-3"]
    sc = scene.load(os.path.join(SCENES, case), overrides=ov)
    assert Simulation(sc, MPI.COMM_SELF, out_dir=str(tmp_path), quiet=True).run() == 0
    e = json.load(open(tmp_path / "summary.json"))["energy"]
    booked = sum(e["ledger"].values())
    change = sum(e["final"]["all"][k] - e["initial"]["all"][k] for k in ("kinetic", "potential"))
    assert abs(change) > 1e-5 * e["initial"]["all"]["total"]      # something happened
    assert booked == pytest.approx(change, abs=1e-12 * e["initial"]["all"]["total"])
