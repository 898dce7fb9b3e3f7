"""The predictor-corrector time step (method-notes section 3) as a parallel loop of models.

:meth:`Stepper.step` runs the phases of docs/architecture.md in order, on a
:class:`cpmpar.step_state.StepState` that carries the step's predicted positions, stencils,
halo plan and tank frame from phase to phase:

 1. migrate      particles to their owners (rebalance), owned in global-id order
 2. predict      u* = u^n + dt g, x* = x^n + dt u*; the boundary moved with the tank
 3. halo         global row numbers, halo copies within the interaction radius
 4. neighbours   cell list, the boundary's mirror rows and velocities, the CPM stencils;
                 then the per-phase wall ghosts (model)
 5. viscous      the viscosity model: u* += dt (1/rho) div(mu grad u^n)
 6. density      the free-surface, PPE-source and gas-law models
 7. assemble     pair densities (seed Eqs. 4-5) and the rows of seed Eqs. 3/5
 8. solve        KSP + BoomerAMG for p^{n+1}, water and air in one matrix
 9. correct      the pressure-gradient model, u^{n+1} and x^{n+1}; then the shifting,
                 collision and wall-clearance models; the gas law's density
10. probes       sampled on the x* configuration with p^{n+1}

The models are chosen once, from the scene, by :func:`cpmpar.models.choose`: a model that
is off is None and costs nothing.  Each phase and each model is timed into ``timers.s``
(summary.json's ``phase_s``) under its name.  The stepper owns the particles, the
decomposition, the exchange and the solver: the models know nothing of MPI (a halo refresh
they need goes through the step state).
"""
import time
from collections import defaultdict

import numpy as np

from . import geometry
from .errors import InstabilityError, SolverError
from .ledger import EnergyLedger
from .linear import PressureSolver
from .models import choose
from .neighbours import CellGrid
from .operators import COND_TOL, Stencils
from .pairdensity import pair_density
from .parallel.comm import allmax, allmin, allreduce_array, allsum, allsum_inplace, any_true, exscan
from .parallel.decomposition import Decomposition
from .parallel.exchange import Exchange
from .particles import FLUID, WALL, ParticleSet
from .physics import ppe, walls
from .physics.probes import elevation, sample_pressure
from .physics.wall_ghosts import WallGhosts
from .step_state import StepState

HALO_FIELDS = ("gid", "x", "u", "rho", "phase", "kind", "comp", "row")
# the decomposition's weight of a wall or dummy particle against a fluid particle's 1: the
# fluid rows carry the stencils, the PPE rows and the solve; 0.15-0.25 gave the fastest 2-rank
# dam break at 1e5 (docs/performance.md, (k))
BOUNDARY_WORK = 0.2
MAX_EXTRAPOLATION = 2.0   # sum |weights| beyond which a mirror point is outside the fluid
MAX_PHASE_EXTRAPOLATION = 6.0   # largest one-sided phase fit kept at an interface (walls)
POSITION_RTOL = 1e-4   # relative tolerance of the position correction's solve (a small shift)


class Timers:
    """Wall seconds per phase of the step (summed over steps)."""

    def __init__(self):
        self.s = defaultdict(float)
        self._t = None

    def start(self):
        self._t = time.perf_counter()

    def lap(self, name):
        t = time.perf_counter()
        self.s[name] += t - self._t
        self._t = t


class Stepper:
    """Owns one rank's particles and advances them by predictor-corrector steps.

    Parameters
    ----------
    scene : cpmpar.scene.Scene
    comm : mpi4py communicator (the physics never asks its size)
    arrays : optional dict of persistent particle fields to start from (a restart); by
             default the scene's particles are generated.
    models : optional :class:`cpmpar.models.Models` (default: chosen from the scene)
    pockets_state : optional state of the pocket model (:meth:`AirPockets.state`, a restart);
             by default the pockets are found on the starting particles
    """

    def __init__(self, scene, comm, arrays=None, t0=0.0, decomposition_state=None, models=None,
                 pockets_state=None):
        self.scene = sc = scene
        self.comm = comm
        self.dim = sc.dim
        self.l0 = sc.l0
        num = sc.numerics
        self.r_e = num.radius * self.l0
        self.r_max = num.radius_max * self.l0
        self.g = np.asarray(sc.physics.gravity, float)
        self.models = models or choose(sc)
        self.phases = self.models.phases
        self.motion = self.models.motion
        # one phase: every pair is a same-phase pair, whose pair density is the mean
        self.pair_form = ("arithmetic" if sc.seed.pair_density or not self.phases.two_phase
                          else num.pair_density)
        self.decomp = Decomposition(comm, sc.dim, sc.parallel.decomposition, sc.parallel.rebalance)
        self.exchange = Exchange(comm, sc.dim)
        self.solver = PressureSolver(comm, sc.solver)
        self.timers = Timers()
        self.stats = defaultdict(float)
        self.ps = ParticleSet(sc.dim)
        self._plan = None
        self._distribute(arrays, t0, decomposition_state)
        self.last = {}
        self.probe_values = None
        self.a_max = float(np.linalg.norm(self.g))   # largest acceleration of the last step
        self.cfl_max = sc.time.cfl_max
        self.ledger = EnergyLedger(self.g)
        # every rank makes the position solve's collective decision (a rank may own no fluid)
        self._position = self.models.source is not None and self.models.source.position
        self.pocket_events = []      # pocket events not yet logged (set-up, then each step's)
        if self.models.pockets is not None:
            if pockets_state is not None:
                self.models.pockets.set_state(pockets_state)
            else:
                self._pockets_start(t0, fresh=arrays is None)

    # ------------------------------------------------------------------------------------
    def _distribute(self, arrays, t0, decomposition_state):
        comm = self.comm
        if arrays is None:
            arrays = geometry.generate(self.scene)
            if self.motion.moving:   # place everything at t0
                bnd = arrays["kind"] != FLUID
                fr = self.motion.frame(t0)
                arrays["x"] = fr.to_inertial(arrays["xt"])
                v, _ = fr.kinematics(arrays["x"])
                arrays["u"][bnd] = v[bnd]
            share = slice(comm.rank, None, comm.size)   # disjoint shares for the cut search
            self.decomp.build(arrays["x"][share], weight=self._work(arrays["kind"][share]))
            keep = self.decomp.owner(arrays["x"]) == comm.rank
            arrays = {k: a[keep] for k, a in arrays.items()}
            self.ps.set_owned(arrays)
        else:
            self.ps.set_owned(arrays)   # a slice of a checkpoint: migrate to the owners
            if decomposition_state is not None and int(decomposition_state["nranks"]) == comm.size:
                self.decomp.set_state(decomposition_state)
            else:
                self.decomp.build(self.ps["x"], weight=self._work(self.ps["kind"]))
            self.exchange.migrate(self.ps, self.decomp)
        self._order()
        mirror = self.ps["mt"][self.ps["kind"] != FLUID] - self.ps["xt"][self.ps["kind"] != FLUID]
        md = np.linalg.norm(mirror, axis=1).max() if len(mirror) else 0.0
        md = allmax(comm, float(md))
        self.halo_radius = (md + self.r_max) * (1 + 1e-9)
        if self.models.wall_ghosts is not None:
            # the halo walls' own mirror fits must be local too
            self.halo_radius += self.r_e

    def _order(self):
        """Owned particles in global-id order: a deterministic local order, so a restart on
        the same ranks reproduces the uninterrupted run bit for bit."""
        gid = self.ps["gid"][: self.ps.n_own]
        if np.any(gid[1:] < gid[:-1]):
            self.ps.permute_owned(np.argsort(gid, kind="stable"))

    def _pockets_grid(self, xt, timed=True):
        """The water grid of the owned fluid at tank-frame positions ``xt``, summed over the
        ranks (an exact integer sum: the same grid on every rank, on any rank count).  On more
        than one rank the sum is timed apart, as ``pockets_sum``: it is the first collective
        after the neighbour and free-surface phases, so it also waits for the slowest rank."""
        pk = self.models.pockets
        grid = pk.deposit(xt)
        if self.comm.size > 1:
            if timed:
                self.timers.lap("pockets")
            # only the box that holds every rank's deposit is summed (the rest is zero); one
            # collective finds it, the upper ends negated so that a min gives both ends
            j0, j1, i0, i1 = pk.dirty_box()
            b = allreduce_array(self.comm, np.array([j0, -j1, i0, -i1], np.int64), op="min")
            j0, j1, i0, i1 = int(b[0]), -int(b[1]), int(b[2]), -int(b[3])
            if j1 > j0 and i1 > i0:
                block = np.ascontiguousarray(grid[j0:j1, i0:i1])
                allsum_inplace(self.comm, block)
                grid[j0:j1, i0:i1] = block
                pk.include((j0, j1, i0, i1))
            if timed:
                self.timers.lap("pockets_sum")
        return grid

    def _pockets_window(self, xt, lo, h, nx, ny):
        """The water of the owned fluid at ``xt`` on a finer window grid (the closing check of
        a new pocket), summed over the ranks (collective: every rank asks for the same window)."""
        grid = self.models.pockets.deposit_window(xt, lo, h, nx, ny)
        if self.comm.size > 1:
            allsum_inplace(self.comm, grid)
        return grid

    def _pockets_start(self, t0, fresh=True):
        """The pockets of the starting particles (collective).  A fresh start's fluid still
        holds its generated tank-frame positions in ``xt``."""
        ps = self.ps
        n = ps.n_own
        fl = ps["kind"][:n] == FLUID
        if fresh:
            x = ps["xt"][:n][fl]
        else:
            x = ps["x"][:n][fl]
            if self.motion.moving:
                x = self.motion.frame(t0).to_tank(x)
        self.pocket_events = list(self.models.pockets.start(self._pockets_grid(x, timed=False), t0))

    def counts(self):
        """Global particle counts per phase (fluid) and kind."""
        names = [p.name for p in self.scene.phases]
        loc = self.ps.counts(names)
        tot = {k: allsum(self.comm, v) for k, v in loc.items()}
        return {k: v for k, v in tot.items() if v or k in ("wall", "dummy")}

    def decomposition_state(self):
        st = dict(self.decomp.state())
        st["nranks"] = np.array(self.comm.size)
        return st

    # ------------------------------------------------------------------------------------
    def save(self):
        """The state a step starts from (owned particles, decomposition, statistics), for
        :meth:`restore` when the step fails."""
        n = self.ps.n_own
        return {"arrays": {k: a[:n].copy() for k, a in self.ps.persistent().items()},
                "decomp": {k: np.array(v, copy=True) for k, v in self.decomp.state().items()},
                "stats": dict(self.stats), "a_max": self.a_max, "probe_values": self.probe_values,
                "ledger": dict(self.ledger.sums),
                "pockets": (self.models.pockets.snapshot() if self.models.pockets is not None else None)}

    def restore(self, saved):
        """Go back to a state of :meth:`save` (collective: every rank restores together, and
        the next solve builds a fresh preconditioner)."""
        self.ps.set_owned({k: a.copy() for k, a in saved["arrays"].items()})
        self.decomp.set_state(saved["decomp"])
        self.stats.clear()
        self.stats.update(saved["stats"])
        self.a_max = saved["a_max"]
        self.probe_values = saved["probe_values"]
        self.ledger.sums.clear()
        self.ledger.sums.update(saved["ledger"])
        if saved.get("pockets") is not None:
            self.models.pockets.restore(saved["pockets"])
        self.solver.forget_preconditioner()

    def energy(self):
        """The energy budget of the current state (cpmpar.post.energy, summed over the ranks)
        and the ledger of the steps so far, J per unit width (collective)."""
        from .post.energy import budget
        ps, n = self.ps, self.ps.n_own
        b = budget(ps["x"][:n], ps["u"][:n], ps["p"][:n], ps["rho"][:n], ps["phase"][:n],
                   ps["kind"][:n], ps["comp"][:n], self.scene)
        parts = self.comm.allgather((b, dict(self.ledger.sums)))
        out = {}
        for bb, _ in parts:
            for ph, d in bb.items():
                acc = out.setdefault(ph, {k: 0.0 for k in d})
                for k, v in d.items():
                    acc[k] += v
        led = {}
        for _, ll in parts:
            for k, v in ll.items():
                led[k] = led.get(k, 0.0) + v
        if self.models.pockets is not None:
            # the pockets' gas (no particle holds it): in "all" as stored gas energy
            e = self.models.pockets.energy()
            out["pockets"] = {"kinetic": 0.0, "potential": 0.0, "gas": e, "total": e}
            if "all" in out:
                out["all"]["gas"] += e
                out["all"]["total"] += e
        return out, led

    def locate(self, values, idx=None):
        """(gid, position, value) of the particle where ``values`` (per owned particle, or
        per entry of the owned indices ``idx``) is largest over all ranks (collective);
        gid -1 when no rank has a value."""
        ps = self.ps
        idx = np.arange(len(values)) if idx is None else np.asarray(idx)
        v = np.asarray(values, float)
        if len(v):
            v = np.where(np.isfinite(v), v, np.inf)
            k = int(np.argmax(v))
            mine = (float(v[k]), int(ps["gid"][idx[k]]), tuple(float(c) for c in ps["x"][idx[k]]))
        else:
            mine = (-np.inf, -1, ())
        best = max(self.comm.allgather(mine), key=lambda r: (r[0], -r[1]))
        return best[1], best[2], best[0]

    # ------------------------------------------------------------------------------------
    def max_speed(self):
        """Global max |u| of the fluid particles, m/s (collective)."""
        ps = self.ps
        fl = ps["kind"][: ps.n_own] == FLUID
        u = ps["u"][: ps.n_own][fl]
        v = float(np.sqrt((u * u).sum(axis=1)).max()) if len(u) else 0.0
        return allmax(self.comm, v)

    def step(self, t, dt, want_probes=True):
        """Advance from t to t + dt (the phases of docs/architecture.md).  Returns a dict of
        step statistics."""
        T = self.timers
        T.start()
        frame = self.motion.frame(t + dt) if self.motion.moving else None
        s = StepState(t, dt, self.ps, frame, self._halo_update,
                      have_pressure=self.stats.get("steps", 0) > 0)
        m = self.models
        self._migrate(s)
        T.lap("migrate")
        self._predict(s)
        T.lap("predict")
        self._halo(s)
        T.lap("halo")
        self._stencils(s)
        T.lap("neighbours")
        if m.wall_ghosts is not None:
            m.wall_ghosts.build(s, self.stats)
            T.lap("wall_ghosts")
        if m.viscosity is not None:
            u0 = s.u_star
            m.viscosity.apply(s)
            self.ledger.kinetic("viscosity", u0, s.u_star)
            T.lap("viscosity")
        self._sources(s)
        self._assemble(s)
        T.lap("ppe_assembly")
        self._solve(s)
        T.lap("halo")
        self._correct(s)
        if want_probes and (self.scene.probes or self.models.pockets is not None):
            self.probe_values = self.sample_probes(s.tn1, s.grid, frame)
        T.lap("probes")
        return self._commit(s)

    # ------------------------------------------------------------------------------------
    def _halo_update(self, fields):
        self.exchange.update(self.ps, self._plan, fields)

    @staticmethod
    def _work(kind):
        """The decomposition's weight of each particle: 1 for a fluid particle (a row of
        every phase of the step), BOUNDARY_WORK for a wall or dummy particle."""
        return np.where(kind == FLUID, 1.0, BOUNDARY_WORK)

    def _migrate(self, s):
        """Particles to their owners; rebalance past the imbalance threshold; gid order."""
        ps, comm = self.ps, self.comm
        ps.drop_halo()
        if comm.size > 1:
            self.exchange.migrate(ps, self.decomp)
            w = self._work(ps["kind"][: ps.n_own])
            if self.decomp.imbalance(w.sum()) > self.decomp.threshold:
                self.decomp.build(ps["x"][: ps.n_own], weight=w)
                self.exchange.migrate(ps, self.decomp)
                self.stats["rebalances"] += 1
            self._order()

    def _predict(self, s):
        """u* = u^n + dt g, x* = x^n + dt u* (fluid); the boundary moved rigidly to t + dt and
        offset by the fluid's free fall dt^2 (g - a_w), which the wall condition
        dp/dn = rho (g - a_w).n cancels: the predicted fluid/wall geometry (stencils,
        densities, the phase of wall particles at an interface) is that of a fluid at rest
        against its walls.  The halo margin is the step's largest displacement."""
        ps, dt = self.ps, s.dt
        kind = ps["kind"]
        s.F = F = np.flatnonzero(kind == FLUID)
        s.B = B = np.flatnonzero(kind != FLUID)
        s.x_n = ps["x"][F].copy()
        s.u_star = ps["u"][F] + dt * self.g
        s.ledger = self.ledger
        self.ledger.masses(self.phases.rho_ref[ps["phase"][F], ps["comp"][F]] * self.l0 ** 2)
        self.ledger.kinetic("gravity", ps["u"][F], s.u_star)
        ps["x"][F] = s.x_n + dt * s.u_star
        if len(B):
            if s.frame is None:
                ps["x"][B] = ps["xt"][B]
                s.v_wall = s.a_wall = np.zeros((len(B), self.dim))
            else:
                ps["x"][B] = s.frame.to_inertial(ps["xt"][B])
                s.v_wall, s.a_wall = s.frame.kinematics(ps["x"][B])
            ps["u"][B] = s.v_wall
            s.wall_shift = dt * dt * (self.g - s.a_wall)
            ps["x"][B] += s.wall_shift
        else:
            s.v_wall = s.a_wall = s.wall_shift = np.zeros((0, self.dim))
        disp = np.sqrt(((dt * s.u_star) ** 2).sum(axis=1)) if len(F) else np.zeros(1)
        s.margin = allmax(self.comm, float(disp.max()) if len(disp) else 0.0)
        if s.frame is not None:
            vw = s.v_wall
            s.margin += allmax(self.comm, float(np.sqrt((vw ** 2).sum(axis=1)).max() * dt) if len(vw) else 0.0)

    def _halo(self, s):
        """Global row numbers, then halo copies within the interaction radius + margin."""
        ps = self.ps
        n = ps.n_own
        ps["row"] = exscan(self.comm, n) + np.arange(n, dtype=np.int64)
        fields = HALO_FIELDS + (WallGhosts.halo_fields if self.models.wall_ghosts is not None else ())
        s.plan = self._plan = self.exchange.build_halo(ps, self.decomp, self.halo_radius + s.margin, fields)

    def _stencils(self, s):
        """Cell list at x*; the boundary's mirror rows, wetness, phase, density and mirrored
        velocities (no-slip or free-slip in "u" for the viscous term; the reflected predicted
        velocity in "us" for the divergence source); the halo refreshed; the CPM stencils of
        the owned fluid."""
        ps, dt, B = self.ps, s.dt, s.B
        x = ps["x"]
        fluid_all = ps["kind"] == FLUID
        s.grid = grid = CellGrid(x, self.r_e)
        s.mirror_x = (s.to_inertial(ps["mt"][B]) + s.wall_shift) if len(B) else np.zeros((0, self.dim))
        s.mir = mir = walls.MirrorRows(x, s.mirror_x, B, grid, fluid_all, ps["phase"], self.r_max,
                                       COND_TOL, max_abs=np.inf, wet_abs=MAX_EXTRAPOLATION,
                                       keep_abs=MAX_PHASE_EXTRAPOLATION)
        wet = mir.set_wetness(MAX_EXTRAPOLATION)
        ps.data["active"] = fluid_all.copy()
        ps.data["us"] = ps["u"] + dt * self.g
        if len(B):
            ps["active"][B] = wet
            near = mir.nearest
            has = near >= 0
            ps["phase"][B[has]] = ps["phase"][near[has]]
            ps["rho"][B[has]] = ps["rho"][near[has]]
            ps["phase"][B[~has]] = 0
            ps["rho"][B[~has]] = self.phases.rho[0]
            normal = s.rotate(ps["nt"][B])
            u_m = mir.interpolate(ps["u"])
            vw = s.v_wall
            ub = walls.boundary_velocity(u_m, vw, normal, np.full(len(B), self.scene.walls[0].slip))
            ub[mir.dry] = vw[mir.dry]
            ps["u"][B] = ub
            # the divergence source sees the fluid's velocity reflected through the wall
            # (normal part relative to the wall velocity at t^n reversed, so any penetration
            # shows) plus the gravity increment, whose wall-normal part the pressure
            # boundary condition removes (dp/dn = rho (g - a_w).n)
            vw_n = vw - dt * s.a_wall
            refl = walls.boundary_velocity(u_m, vw_n, normal, np.ones(len(B), bool))
            ps["us"][B] = np.where(mir.dry[:, None], vw_n, refl) + dt * self.g
        self._halo_update(("phase", "rho", "u", "us", "active"))
        s.st = Stencils(x, s.F, grid, self.r_e, self.r_max, self.scene.numerics.weight, COND_TOL,
                        key=ps["gid"], active=ps["active"])
        s.phase_F = ps["phase"][s.F]
        s.comp_F = ps["comp"][s.F] == 1
        s.rho_F = ps["rho"][s.F]
        s.init_rows()

    def _sources(self, s):
        """Free-surface rows, the divergence, the PPE sources and the gas-law terms."""
        m, T = self.models, self.timers
        if m.free_surface is not None:
            m.free_surface.detect(s)
            T.lap("free_surface")
        if m.pockets is not None:
            # the predicted positions less the free fall dt^2 g of the prediction (the walls
            # were offset by it too): a fluid at rest measures the volume it has
            xt = s.to_tank(self.ps["x"][s.F] - s.dt * s.dt * self.g)
            s.pocket_events = m.pockets.update(
                self._pockets_grid(xt), s.tn1, fine=lambda *win: self._pockets_window(xt, *win))
            T.lap("pockets")
        if any(mod is not None and mod.needs_divergence and np.any(sel)
               for mod, sel in ((m.source, ~s.comp_F), (m.gas, s.comp_F))):
            s.divu = s.st.divergence(self.ps["us"])
            if m.wall_ghosts is not None:
                m.wall_ghosts.divergence(s, s.divu)
        if m.source is not None:
            m.source.apply(s)
            T.lap("ppe_source")
        if m.gas is not None:
            m.gas.terms(s)
            T.lap("gas_law")
        if m.free_surface is not None:
            m.free_surface.pressure(s, self.g)
            T.lap("free_surface")
        if m.pockets is not None:
            m.pockets.apply(s)
            T.lap("pockets")

    def _assemble(self, s):
        """Pair densities (seed Eqs. 4-5) and the local CSR rows of the PPE (seed Eqs. 3,
        5).  An enclosed incompressible fluid (no Dirichlet row, no compressible particle
        anywhere) fixes the pressure only up to a constant: its sources are made to sum to
        zero (the volume is fixed) and the fluid particle of lowest global id is pinned to
        its previous pressure (the same particle on any rank count)."""
        ps, comm, st, F, B = self.ps, self.comm, s.st, s.F, s.B
        x = ps["x"]
        n = ps.n_own
        s.rp, _ = pair_density(st, ps["rho"], self.pair_form, x=x, phase=ps["phase"],
                               pair_dist=1.5 * self.l0)
        if self.models.wall_ghosts is not None:
            WallGhosts.pair_densities(s, s.rp)
        s.surface_rows = s.dirichlet
        dirichlet, p_surf, fl_b = s.dirichlet, s.p_surf, s.fl_b
        n_fixed = allsum(comm, int(np.count_nonzero(dirichlet)) + int(np.count_nonzero(s.comp_F)))
        s.enclosed = n_fixed == 0
        if s.enclosed:
            tot = allsum(comm, float(fl_b.sum()))
            cnt = allsum(comm, len(F))
            fl_b = fl_b - tot / max(cnt, 1)
            if self._position:
                totq = allsum(comm, float(s.fl_bq.sum()) if s.fl_bq is not None else 0.0)
                if s.fl_bq is not None:
                    s.fl_bq = s.fl_bq - totq / max(cnt, 1)
            gmin = allmin(comm, int(ps["gid"][F].min()) if len(F) else np.iinfo(np.int64).max)
            here = np.flatnonzero(ps["gid"][F] == gmin)
            if len(here):
                dirichlet = dirichlet.copy()
                dirichlet[here] = True
                p_surf = p_surf.copy()
                p_surf[here] = ps["p"][F[here]]
        s.dirichlet = dirichlet
        s.fl_type = fl_type = np.where(dirichlet, ppe.DIRICHLET, ppe.INTERIOR).astype(np.int8)
        s.fl_scale = fl_scale = -s.rho_F * self.l0 ** 2   # positive diagonal: M-matrix-like for AMG
        fluid_rows = np.full(n, -1, np.int64)
        fluid_rows[F] = np.arange(len(F))
        bnd_rows = np.full(n, -1, np.int64)
        bnd_rows[B] = np.arange(len(B))
        if len(B):
            bnd_rhs = ps["rho"][B] * np.sum((self.g - s.a_wall) * (x[B] - s.mirror_x), axis=1)
        else:
            bnd_rhs = np.zeros(0)
        csr = ppe.assemble(n, ps["row"], fluid_rows, st, s.rp, fl_type, fl_b, s.fl_K, fl_scale,
                           p_surf, bnd_rows, s.mir, bnd_rhs)
        if self.models.wall_ghosts is not None:
            csr = WallGhosts.assemble(s, *csr, n, fl_type, fl_scale)
        s.csr = csr

    def _solve(self, s):
        """KSP + BoomerAMG for p^{n+1}, water and air in one matrix; the halo refreshed.  A
        solve that fails names the particle of the largest residual."""
        ps = self.ps
        n = ps.n_own
        indptr, cols, vals, rhs = s.csr
        try:
            s.p_new = self.solver.solve(n, indptr, cols, vals, rhs, ps["p"][:n], row_ids=ps["gid"][:n])
        except SolverError as exc:
            res = self.solver.last.get("residual")
            gid, x, r = self.locate(np.abs(res) if res is not None else np.zeros(0))
            exc.cause = "pressure solve"
            exc.where = _where(gid, x, f"residual {r:.3g} Pa")
            raise
        info = s.solve_info = self.solver.last
        self.timers.s["amg_setup"] += info["setup_s"]
        self.timers.s["ksp_solve"] += info["solve_s"]
        self.timers.s["ppe_assembly"] += info["assemble_s"]
        s.q = None
        if s.fl_bq is not None or self._position:
            self._position_solve(s)
        if s.frame is not None and len(s.B):
            # the moving walls' pressure work on the fluid (an estimate for the energy budget,
            # not a sub-operation of the ledger): sum over the wall layer of p n.v_w l0 dt
            wl = ps["kind"][s.B] == WALL
            nrm = s.rotate(ps["nt"][s.B[wl]])
            self.ledger.sums["wall_work"] += float(
                np.sum(s.p_new[s.B[wl]] * np.sum(nrm * s.v_wall[wl], axis=1)) * self.l0 * s.dt)
        self.timers.start()
        ps["p"][:n] = s.p_new
        self._halo_update(("p",))
        if s.q is not None:
            ps.data["q"] = np.zeros(len(ps["x"]))
            ps["q"][:n] = s.q
            self._halo_update(("q",))

    def _position_solve(self, s):
        """The position correction of the density source (``numerics.source_position``): the
        last matrix and preconditioner with the density term as the source of the interior
        rows and q = 0 at every Dirichlet and boundary row (collective)."""
        n = self.ps.n_own
        rhs = np.zeros(n)
        if s.fl_bq is not None:
            rhs[s.F] = np.where(s.fl_type == ppe.INTERIOR, s.fl_scale * s.fl_bq, 0.0)
        if allsum(self.comm, float(np.abs(rhs).sum())) > 0:
            s.q = self.solver.resolve(rhs, np.zeros(n), rtol=POSITION_RTOL)
            self.timers.s["ksp_solve"] += self.solver.last["solve2_s"]
            self.stats["position_its"] += self.solver.last["its2"]

    def _correct(self, s):
        """u^{n+1} = u* - dt (grad p / rho); the stabilisation; x^{n+1} = x^n + dt u^{n+1}, and
        the density source's position correction -dt^2 grad q / rho; then shifting, the
        collision push and the wall clearance; compressible air takes the gas law's density.
        Each one's energy change is booked in the ledger."""
        m, T, led = self.models, self.timers, self.ledger
        m.gradient.apply(s)
        s.u_new = s.u_star - s.dt * s.grad
        s.acc = float(np.sqrt((s.grad * s.grad).sum(axis=1)).max()) if len(s.F) else 0.0
        led.kinetic("pressure_surface", s.u_star, s.u_new, s.surface_rows)
        led.kinetic("pressure_interior", s.u_star, s.u_new, ~s.surface_rows)
        T.lap("correct")
        if m.stabilisation is not None:
            u0 = s.u_new
            m.stabilisation.apply(s, self.stats)
            led.kinetic("stabilisation", u0, s.u_new)
            T.lap("stabilisation")
        s.x_new = s.x_n + s.dt * s.u_new
        led.potential("advection", s.x_n, s.x_new)
        if s.q is not None and len(s.F):
            # the incompressible particles only: compressible air takes its volume from the
            # gas law
            dxq = -s.dt * s.dt * s.st.grad(self.ps["q"], s.rp)
            dxq[s.comp_F] = 0.0
            led.potential("position", s.x_new, s.x_new + dxq)
            s.x_new = s.x_new + dxq
        T.lap("correct")
        for model in (m.shifting, m.collision, m.clearance):
            if model is not None:
                x0, u0 = s.x_new, s.u_new
                if model is m.clearance:      # it changes x and u in place
                    x0, u0 = x0.copy(), u0.copy()
                if model is m.shifting:
                    model.apply(s)
                else:
                    model.apply(s, self.stats)
                led.potential(model.name, x0, s.x_new)
                if model is m.clearance:
                    led.kinetic(model.name, u0, s.u_new)
                T.lap(model.name)
        if m.gas is not None:
            m.gas.update_density(s, s.p_new)
            T.lap("gas_law")

    def _commit(self, s):
        """Commit the owned state, stop on a non-finite value, drop the halo, statistics."""
        ps, comm, F = self.ps, self.comm, s.F
        bad = ~(np.isfinite(s.u_new).all(axis=1) & np.isfinite(s.p_new[F]))
        if any_true(comm, bool(bad.any()) or not np.all(np.isfinite(s.p_new))):
            gid, x, _ = self.locate(bad.astype(float), F)
            raise InstabilityError(f"non-finite velocity or pressure at t = {s.tn1:.6g} s",
                                   cause="non-finite", where=_where(gid, x, "u or p not finite"))
        speed = np.sqrt((s.u_new * s.u_new).sum(axis=1)) if len(F) else np.zeros(0)
        if allmax(comm, float(speed.max()) if len(speed) else 0.0) * s.dt > self.cfl_max * self.l0:
            gid, x, v = self.locate(speed, F)
            raise InstabilityError(
                f"a particle moved more than time.cfl_max = {self.cfl_max:g} spacings in one step "
                f"at t = {s.tn1:.6g} s", cause="CFL",
                where=_where(gid, x, f"|u| = {v:.3g} m/s, |u| dt = {v * s.dt / self.l0:.2f} l0"))
        ps["u"][F] = s.u_new
        ps["x"][F] = s.x_new
        ps.drop_halo()
        info = s.solve_info
        nsurf = allsum(comm, int(np.count_nonzero(s.dirichlet)))
        nfall = allsum(comm, int(np.count_nonzero(s.st.level > 0)))
        self.a_max = allmax(comm, s.acc) + float(np.linalg.norm(self.g))
        self.last = {"its": info["its"], "reused_pc": info["reused"], "n_surface": nsurf,
                     "n_fallback": nfall, "margin": s.margin, "a_max": self.a_max}
        if self.models.pockets is not None:
            self.pocket_events += s.pocket_events
            self.last["pockets"] = len(self.models.pockets.pockets)
        self.stats["steps"] += 1
        self.stats["its_sum"] += info["its"]
        self.stats["its_max"] = max(self.stats["its_max"], info["its"])
        self.stats["pc_reused"] += bool(info["reused"])
        if info.get("retried_its") or info.get("fallback"):
            self.stats["retries"] += 1
        if info.get("fallback"):
            self.stats["fallback_" + info["fallback"]] += 1
        return self.last

    # ------------------------------------------------------------------------------------
    def probe_names(self):
        """The probe columns: the scene's probes, then the pocket slots' volume and pressure
        (:meth:`cpmpar.physics.pockets.AirPockets.slot_names`) with the pocket model."""
        names = [p.name for p in self.scene.probes]
        if self.models.pockets is not None:
            names += self.models.pockets.slot_names()
        return names

    def probe_units(self):
        units = {p.name: ("Pa" if p.kind == "pressure" else "m") for p in self.scene.probes}
        if self.models.pockets is not None:
            units.update(self.models.pockets.slot_units())
        return units

    def pop_pocket_events(self):
        """The pocket events since the last call (set-up, then each committed step)."""
        ev, self.pocket_events = self.pocket_events, []
        return ev

    def sample_probes(self, t, grid, frame=None):
        """Probe values (list in :meth:`probe_names` order) on the current (halo-complete)
        configuration (``frame``: the tank frame at t, None for a fixed tank).  Each probe is
        evaluated by the rank owning its point and summed (collective).  With the pocket
        model, a pressure probe with no fluid near it reads the pressure of the pocket it
        lies in (0 in the atmosphere), and the pocket slots follow the scene's probes."""
        sc = self.scene
        ps = self.ps
        probes = sc.probes
        vals = np.zeros(len(probes))
        pr_idx = [i for i, p in enumerate(probes) if p.kind == "pressure"]
        if pr_idx:
            pts_t = np.array([probes[i].at for i in pr_idx])
            pts = pts_t if frame is None else frame.to_inertial(pts_t)
            mine = self.decomp.owner(pts) == self.comm.rank
            wet = np.zeros(len(pr_idx))
            if np.any(mine):
                fluid = ps["kind"] == FLUID
                carrier = ps["active"]
                v, has = sample_pressure(ps["x"], ps["p"], pts[mine], grid, fluid, carrier,
                                         ps["phase"], self.r_e)
                vals[np.array(pr_idx)[mine]] = v
                wet[mine] = has
        vals = self.comm.allreduce(vals)
        pk = self.models.pockets
        if pr_idx and pk is not None:
            # dry pressure probes read the pocket they lie in (every rank has the grid)
            wet = allreduce_array(self.comm, wet, "sum") if self.comm.size > 1 else wet
            dry = wet == 0
            if np.any(dry):
                pv = pk.pressure_at(pts_t[dry])
                idx = np.array(pr_idx)[dry]
                vals[idx] = np.where(np.isfinite(pv), pv, vals[idx])
        el_idx = [i for i, p in enumerate(probes) if p.kind == "elevation"]
        if el_idx:
            n = ps.n_own
            m = (ps["kind"][:n] == FLUID) & (ps["phase"][:n] == self.phases.heavy)
            xt = ps["x"][:n][m]
            if frame is not None:
                xt = frame.to_tank(xt)
            e = elevation(xt, [probes[i].at[0] for i in el_idx], [probes[i].at[1] for i in el_idx], self.l0)
            # a buffer reduction: the pickled allreduce with MAX compares whole arrays (a
            # ValueError with two or more gauges on more than one rank)
            e = allreduce_array(self.comm, np.asarray(e, float), "max")
            vals[np.array(el_idx)] = np.where(np.isfinite(e), e, 0.0)
        if pk is not None:
            vals = np.concatenate([vals, pk.slot_values()])
        return vals

    def destroy(self):
        self.solver.destroy()


def _where(gid, x, quantity):
    """'particle GID at (x, y) m: QUANTITY' for a failure message."""
    if gid < 0:
        return quantity
    pos = ", ".join(f"{c:.4g}" for c in x)
    return f"particle {gid} at ({pos}) m: {quantity}"
