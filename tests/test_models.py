"""The physics models of a scene (cpmpar/models.py): chosen once, reported, and not run when off.

* A water-only scene builds no two-phase model (wall ghosts, gas law, same-phase gradient),
  and a run of it books no time to one: its ``phase_s`` holds no two-phase timer.
* A fixed tank makes no frame transform in a whole run; a rolled tank makes them.
* A tank the fluid fills (the two-layer box) has no free-surface model; the scenes that
  have a free surface have it, with the share of the tank the fluid fills as its reason.
* The connected tank (two phases, a compressible pocket, roll, per-phase ghosts) builds
  every model.
* The report lists every model once, in step order, and the run's summary.json and log.txt
  carry it.
"""
import json
import os

import numpy as np
import pytest

from conftest import SCENES, assert_all
from cpmpar import geometry, scene
from cpmpar.models import Models, choose
from cpmpar.stepper import Stepper

TWO_PHASE_TIMERS = {"wall_ghosts", "gas_law"}   # a water-only scene pays the pocket detection only


def _load(name, extra=()):
    return scene.load(os.path.join(SCENES, name), overrides=list(extra))


def _active(models):
    return {r["model"] for r in models.report() if r["active"]}


def test_water_only_dambreak_models():
    sc = _load("dambreak.toml")
    sv = geometry.survey(sc)
    assert sv["phases"] == {0: 800} and sv["compressible"] == 0
    m = choose(sc, sv)
    assert not m.phases.two_phase
    assert m.wall_ghosts is None and m.gas is None and not m.gradient.same_phase
    assert _active(m) == {"phases", "tank motion", "viscosity", "free surface", "PPE source",
                          "air pockets", "pressure gradient", "stabilisation", "shifting", "collision",
                          "wall clearance"}
    # a free-surface scene with no air region detects pockets, and holds none at set-up
    assert m.air == "pockets" and m.pockets is not None and "no pocket at set-up" in m.details["air pockets"]
    # the fluid fills 800 of the 12 000 lattice cells of the 1.0 m x 0.3 m tank at l0 = 5 mm
    assert sv["empty"] == 12000 - 800
    assert m.reasons["free surface"] == "the fluid fills 7 % of the tank"
    assert [r["model"] for r in m.report()] == list(Models.ORDER)


def test_water_only_run_books_no_two_phase_time_and_no_frame_transform(comm):
    sc = _load("dambreak.toml", ["scene.spacing=0.02", "time.dt=1e-3"])
    st = Stepper(sc, comm)
    try:
        for k in range(5):
            st.step(k * 1e-3, 1e-3)
        timers = set(st.timers.s)
        transforms = st.motion.transforms
    finally:
        st.destroy()
    assert not (timers & TWO_PHASE_TIMERS), timers
    assert {"viscosity", "free_surface", "ppe_source", "stabilisation", "shifting", "collision",
            "wall_clearance", "pockets"} <= timers
    assert transforms == 0


def test_rolled_tank_transforms_frames(comm):
    sc = _load("spheric10.toml", ["scene.spacing=0.02", "time.dt=1e-3"])
    st = Stepper(sc, comm)
    try:
        n0 = st.motion.transforms          # placing the particles at t = 0
        for k in range(3):
            st.step(k * 1e-3, 1e-3)
        n = st.motion.transforms - n0
    finally:
        st.destroy()
    assert n0 == 2                         # positions and velocities of the start
    assert n >= 3 * 5, n                   # walls, mirror points, normals, surface, clearance


def test_full_tank_has_no_free_surface():
    sc = _load("two_layer.toml")
    sv = geometry.survey(sc)
    m = choose(sc, sv)
    assert sv["empty"] == 0 and sv["phases"] == {0: 400, 1: 400}
    assert m.free_surface is None and m.reasons["free surface"] == "the fluid fills the tank"
    assert m.phases.two_phase and m.gas is None
    # a tank with a gap above the air has a free surface again
    sc2 = _load("two_layer.toml", ["fluid.1.box=[[0.0, 0.1], [0.1, 0.18]]"])
    sv2 = geometry.survey(sc2)
    assert sv2["empty"] == 20 * 4 and choose(sc2, sv2).free_surface is not None


def test_connected_tank_builds_every_model():
    sc = _load("slosh_connected.toml")
    m = choose(sc)
    # air particles: the pocket model is off (the scene gives its air region as particles)
    assert _active(m) == set(Models.ORDER) - {"air pockets"}
    assert m.air == "particles" and m.pockets is None
    assert m.phases.compressible == 234 and m.phases.compressible_phases == [1]
    assert m.details["tank motion"].startswith("roll 3 deg at 3.6493 rad/s")
    assert "air gamma 1.4, p0 101325 Pa" in m.details["gas law"]
    assert "water gamma" not in m.details["gas law"]


def test_switched_off_models_are_not_built():
    sc = _load("dambreak.toml", ["physics.viscosity=false", "numerics.shifting=false",
                                 "numerics.collision=false", "numerics.wall_clearance=0",
                                 "numerics.stabilisation=false"])
    m = choose(sc)
    assert m.viscosity is None and m.shifting is None and m.collision is None and m.clearance is None
    assert m.stabilisation is None
    rep = {r["model"]: r for r in m.report()}
    assert rep["viscosity"]["detail"] == "off" and rep["viscosity"]["reason"] == "physics.viscosity = false"
    assert rep["wall clearance"]["reason"] == "numerics.wall_clearance = 0"


def test_summary_and_log_report_the_models(tmp_path, comm):
    from run_helpers import run_api
    if comm.size > 1:
        pytest.skip("serial")
    code, _ = run_api(comm, tmp_path, 0.005)
    assert code == 0
    summ = json.load(open(tmp_path / "summary.json"))
    rep = {r["model"]: r for r in summ["physics"]}
    assert set(rep) == set(Models.ORDER)
    assert rep["gas law"]["active"] is False and rep["free surface"]["active"] is True
    log = open(tmp_path / "log.txt").read()
    lines = [ln.split() for ln in log.splitlines() if ln.strip().startswith(("wall ghosts", "gas law"))]
    assert "physics:" in log and len(lines) == 2 and all(ln[2] == "off" for ln in lines), lines
    assert not (set(summ["phase_s"]) & TWO_PHASE_TIMERS)
    assert summ["phase_s"]["ppe_source"] > 0.0


@pytest.mark.mpi(min_size=2)
def test_models_are_the_same_on_every_rank(comm):
    m = choose(_load("slosh_connected.toml"))
    rep = json.dumps(m.report())
    assert_all(comm, len(set(comm.allgather(rep))) == 1, "model reports differ between ranks")
    sc = _load("dambreak.toml", ["scene.spacing=0.02", "time.dt=1e-3"])
    st = Stepper(sc, comm)
    try:
        for k in range(3):
            st.step(k * 1e-3, 1e-3)
        ok = st.motion.transforms == 0 and not (set(st.timers.s) & TWO_PHASE_TIMERS)
    finally:
        st.destroy()
    assert_all(comm, ok, "a water-only fixed tank ran two-phase code or transformed frames")
    assert_all(comm, np.isfinite(st.max_speed()))


def test_position_correction_only_without_compressible_air():
    """numerics.source_position (default true) builds the position correction in a water-only
    scene and in the two-layer box (incompressible air), not in a scene with a compressible
    pocket, and the report says why (docs/free_surface.md, "Compressible pockets")."""
    for name, want in (("dambreak.toml", True), ("two_layer.toml", True),
                       ("slosh_connected.toml", False), ("piston.toml", False)):
        m = choose(_load(name))
        rep = {r["model"]: r for r in m.report()}
        assert m.source.position is want, name
        assert ("not applied with compressible air" in rep["PPE source"]["reason"]) is (not want), name
        assert ("corrects positions" in rep["PPE source"]["detail"]) is want, name
