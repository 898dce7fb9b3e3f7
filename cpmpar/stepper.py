"""The predictor-corrector time step (method-notes section 3) as a parallel loop.

One step, t -> t + dt, on owned particles (fluid and boundary):

 1. migrate   particles at x^n go to the rank owning them; rebalance when the imbalance
              passes the threshold; owned particles are ordered by global id.
 2. predict   u* = u^n + dt g;  x* = x^n + dt u*  (fluid).  Boundary particles move rigidly
              with the tank to t + dt.
 3. halo      global row numbers, then copies of the neighbours' particles within the
              interaction radius (stencils, mirror points, probes) plus the step's
              displacement margin.
 4. stencils  cell list at x*, CPM coefficients of the owned fluid (adaptive), mirror
              interpolation of the owned boundary particles; boundary particles take the
              phase nearest their mirror and the mirrored velocity (halo refreshed).
 5. viscous   u* += dt (1/rho) div(mu grad u^n)                (when enabled)
 6. density   number density at x*, free-surface detection, rho*, PPE source
 7. assemble  pair densities (seed Eqs. 4-5) and the rows of seed Eqs. 3/5 -> PETSc
 8. solve     KSP + BoomerAMG for p^{n+1} (water and air in one matrix); halo refreshed
 9. correct   u^{n+1} = u* - dt (grad p / rho)_pair;  x^{n+1} = x^n + dt u^{n+1};
              optional shifting; compressible air density from the gas law
10. probes    sampled on the x* configuration with p^{n+1}

The stepper holds the particles, the decomposition and the solver; it calls the physics
kernels (which know nothing of MPI), the parallel layer and cpmpar.linear in that order.
"""
import time
from collections import defaultdict

import numpy as np

from . import geometry
from .errors import InstabilityError
from .linear import PressureSolver
from .neighbours import CellGrid
from .operators import Stencils
from .pairdensity import pair_density
from .parallel.comm import allmax, allmin, allsum, any_true, exscan
from .parallel.decomposition import Decomposition
from .parallel.exchange import Exchange
from .particles import FLUID, ParticleSet
from .physics import density as dens
from .physics import collision, free_surface, gas, ppe, shifting, viscosity, walls
from .physics.motion import TankMotion
from .physics.probes import elevation, sample_pressure

HALO_FIELDS = ("gid", "x", "u", "rho", "phase", "kind", "comp", "row")
MAX_EXTRAPOLATION = 2.0   # sum |weights| beyond which a mirror point is outside the fluid
MAX_PHASE_EXTRAPOLATION = 6.0   # largest one-sided phase fit kept at an interface (walls)
POCKET_REACH = 2.0   # water closer than this many r_e to compressible air is not free surface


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
    """

    def __init__(self, scene, comm, arrays=None, t0=0.0, decomposition_state=None):
        self.scene = sc = scene
        self.comm = comm
        self.dim = sc.dim
        self.l0 = sc.l0
        num = sc.numerics
        if num.density_radius > num.radius:
            raise ValueError("numerics.density_radius must not exceed numerics.radius")
        self.r_e = num.radius * self.l0
        self.r_max = num.radius_max * self.l0
        self.r_n = num.density_radius * self.l0
        self.g = np.asarray(sc.physics.gravity, float)
        self.motion = TankMotion(sc.motion, sc.dim)
        ph = sc.phases
        self.ph_rho = np.array([p.density for p in ph])
        self.ph_mu = np.array([p.viscosity for p in ph])
        self.ph_gamma = np.array([p.gamma for p in ph])
        p_atm = sc.physics.p_atm
        self.ph_p0 = np.array([p.p0 if p.p0 is not None else p_atm for p in ph])
        self.ph_rho0 = self.ph_rho * (self.ph_p0 / p_atm) ** (1.0 / self.ph_gamma)
        self.n0_w, self.kappa_w = dens.reference("mps", num.density_radius, sc.dim)
        # expansion feedback of the mixed source: validated on water alone; in two-phase
        # scenes it shifts the piston frequency (+1.8 -> +2.2 % at gamma 1) and unsettles a
        # jittered two-layer box, so "auto" keeps it to single-phase scenes
        self.expansion_feedback = (num.source_expansion == "on"
                                   or (num.source_expansion == "auto"
                                       and len({f.phase for f in sc.fluids}) == 1))
        self.heavy = int(np.argmax(self.ph_rho))   # the heaviest phase (water)
        self.n0_a, self.kappa_a = dens.reference("linear", num.density_radius, sc.dim)
        self.decomp = Decomposition(comm, sc.dim, sc.parallel.decomposition, sc.parallel.rebalance)
        self.exchange = Exchange(comm, sc.dim)
        self.solver = PressureSolver(comm, sc.solver)
        self.timers = Timers()
        self.stats = defaultdict(float)
        self.ps = ParticleSet(sc.dim)
        self._distribute(arrays, t0, decomposition_state)
        self.last = {}
        self.probe_values = None
        self.a_max = float(np.linalg.norm(self.g))   # largest acceleration of the last step

    # ------------------------------------------------------------------------------------
    def _distribute(self, arrays, t0, decomposition_state):
        comm = self.comm
        if arrays is None:
            arrays = geometry.generate(self.scene)
            bnd = arrays["kind"] != FLUID
            # place everything at t0
            st = self.motion.state(t0)
            arrays["x"] = self.motion.to_inertial(arrays["xt"], t0, st)
            v, _ = self.motion.kinematics(arrays["x"], t0, st)
            arrays["u"][bnd] = v[bnd]
            share = slice(comm.rank, None, comm.size)   # disjoint shares for the cut search
            self.decomp.build(arrays["x"][share])
            keep = self.decomp.owner(arrays["x"]) == comm.rank
            arrays = {k: a[keep] for k, a in arrays.items()}
            self.ps.set_owned(arrays)
        else:
            self.ps.set_owned(arrays)   # a slice of a checkpoint: migrate to the owners
            if decomposition_state is not None and int(decomposition_state["nranks"]) == comm.size:
                self.decomp.set_state(decomposition_state)
            else:
                self.decomp.build(self.ps["x"])
            self.exchange.migrate(self.ps, self.decomp)
        self._order()
        mirror = self.ps["mt"][self.ps["kind"] != FLUID] - self.ps["xt"][self.ps["kind"] != FLUID]
        md = np.linalg.norm(mirror, axis=1).max() if len(mirror) else 0.0
        md = allmax(comm, float(md))
        self.halo_radius = (md + self.r_max) * (1 + 1e-9)
        # per-phase wall ghosts: the halo walls' own mirror fits must be local too
        self.ghosts = (self.scene.numerics.wall_ghosts == "per_phase" and len(self.ph_rho) == 2)
        if self.ghosts:
            self.halo_radius += self.r_e

    def _order(self):
        """Owned particles in global-id order: a deterministic local order, so a restart on
        the same ranks reproduces the uninterrupted run bit for bit."""
        gid = self.ps["gid"][: self.ps.n_own]
        if np.any(gid[1:] < gid[:-1]):
            self.ps.permute_owned(np.argsort(gid, kind="stable"))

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
    def max_speed(self):
        """Global max |u| of the fluid particles, m/s (collective)."""
        ps = self.ps
        fl = ps["kind"][: ps.n_own] == FLUID
        u = ps["u"][: ps.n_own][fl]
        v = float(np.sqrt((u * u).sum(axis=1)).max()) if len(u) else 0.0
        return allmax(self.comm, v)

    def _full_density_rows(self, ps, plan, st, F, dirichlet, heavy_rows):
        """Rows (of ``F``) among ``heavy_rows`` (the heaviest phase, alone in the stencil) whose
        stencil holds no free-surface row, no compressible particle and no enlarged fit: their
        number density counts every neighbour a full lattice would (the surface flags of halo
        rows come from their owners).  Collective."""
        mark = (ps["comp"] == 1).astype(np.int8)
        mark[F[dirichlet]] = 1
        ps.data["surface_mark"] = mark
        self.exchange.update(ps, plan, ("surface_mark",))
        mark = ps["surface_mark"]
        return heavy_rows & (mark[F] == 0) & (st.level == 0) & ~st.has_kind_neighbour(mark, 1)

    def step(self, t, dt, want_probes=True):
        """Advance from t to t + dt.  Returns a dict of step statistics."""
        sc = self.scene
        comm = self.comm
        ps = self.ps
        T = self.timers
        T.start()
        tn1 = t + dt
        num = sc.numerics

        # 1. migrate / rebalance ---------------------------------------------------------
        ps.drop_halo()
        if comm.size > 1:
            self.exchange.migrate(ps, self.decomp)
            if self.decomp.imbalance(ps.n_own) > self.decomp.threshold:
                self.decomp.build(ps["x"][: ps.n_own])
                self.exchange.migrate(ps, self.decomp)
                self.stats["rebalances"] += 1
            self._order()
        T.lap("migrate")

        # 2. predict ---------------------------------------------------------------------
        n = ps.n_own
        kind = ps["kind"]
        F = np.flatnonzero(kind == FLUID)
        B = np.flatnonzero(kind != FLUID)
        x_n = ps["x"][F].copy()
        u_star = ps["u"][F] + dt * self.g
        ps["x"][F] = x_n + dt * u_star
        mst = self.motion.state(tn1)
        if len(B):
            ps["x"][B] = self.motion.to_inertial(ps["xt"][B], tn1, mst)
            vw, aw = self.motion.kinematics(ps["x"][B], tn1, mst)
            ps["u"][B] = vw
            # The fluid's prediction x* = x^n + dt u* carries the free fall dt^2 g, which the
            # wall condition dp/dn = rho (g - a_w).n cancels.  The boundary particles are placed
            # at the same predicted offset dt^2 (g - a_w), so the fluid/wall geometry of the
            # predicted configuration (stencils, densities, the phase of wall particles at a
            # water/air interface) is that of a fluid at rest against its walls.
            wall_shift = dt * dt * (self.g - aw)
            ps["x"][B] += wall_shift
        else:
            vw = aw = wall_shift = np.zeros((0, self.dim))
        disp = np.zeros(1)
        if len(F):
            disp = np.sqrt(((dt * u_star) ** 2).sum(axis=1))
        margin = allmax(comm, float(disp.max()) if len(disp) else 0.0)
        if self.motion.moving:
            margin += allmax(comm, float(np.sqrt((vw ** 2).sum(axis=1)).max() * dt) if len(vw) else 0.0)
        T.lap("predict")

        # 3. halo ------------------------------------------------------------------------
        offset = exscan(comm, n)
        ps["row"] = offset + np.arange(n, dtype=np.int64)
        fields = HALO_FIELDS + (("mt", "nt") if self.ghosts else ())
        plan = self.exchange.build_halo(ps, self.decomp, self.halo_radius + margin, fields)
        T.lap("halo")

        # 4. stencils --------------------------------------------------------------------
        x = ps["x"]
        kind = ps["kind"]
        gid = ps["gid"]
        fluid_all = kind == FLUID
        grid = CellGrid(x, self.r_e)
        mirror_x = (self.motion.to_inertial(ps["mt"][B], tn1, mst) + wall_shift) if len(B) \
            else np.zeros((0, self.dim))
        mir = walls.MirrorRows(x, mirror_x, B, grid, fluid_all, ps["phase"], self.r_max,
                               num.cond_tol, max_abs=np.inf, wet_abs=MAX_EXTRAPOLATION,
                               keep_abs=MAX_PHASE_EXTRAPOLATION)
        wet = mir.set_wetness(MAX_EXTRAPOLATION)
        # boundary particles: wet or dry; phase and density of the fluid nearest the mirror
        # point; the mirrored velocity (viscous term) in "u"; the reflected predicted
        # velocity (divergence source) in "us"
        ps.data["active"] = fluid_all.copy()
        ps.data["us"] = ps["u"] + dt * self.g
        if len(B):
            ps["active"][B] = wet
            near = mir.nearest
            has = near >= 0
            ps["phase"][B[has]] = ps["phase"][near[has]]
            ps["rho"][B[has]] = ps["rho"][near[has]]
            ps["phase"][B[~has]] = 0
            ps["rho"][B[~has]] = self.ph_rho[0]
            normal = self.motion.rotate(ps["nt"][B], tn1, mst)
            u_m = mir.interpolate(ps["u"])
            slip = np.array([sc.walls[0].slip] * len(B))
            ub = walls.boundary_velocity(u_m, vw, normal, slip)
            ub[mir.dry] = vw[mir.dry]
            ps["u"][B] = ub
            # divergence source: the fluid's velocity reflected through the wall (normal part
            # relative to the wall velocity at t^n reversed, so the divergence sees any
            # penetration), plus the gravity increment, whose wall-normal part the pressure
            # boundary condition removes (dp/dn = rho (g - a_w).n)
            vw_n = vw - dt * aw
            refl = walls.boundary_velocity(u_m, vw_n, normal, np.ones(len(B), bool))
            ps["us"][B] = np.where(mir.dry[:, None], vw_n, refl) + dt * self.g
        self.exchange.update(ps, plan, ("phase", "rho", "u", "us", "active"))
        active = ps["active"]
        st = Stencils(x, F, grid, self.r_e, self.r_max, num.weight, num.cond_tol, key=gid,
                      active=active)
        gh = gp = None
        if self.ghosts and len(F):
            # second ghosts of the contact-line walls, for every local wall (owned and halo)
            Bl = np.flatnonzero(kind != FLUID)
            if len(Bl):
                vl, al = self.motion.kinematics(x[Bl], tn1, mst)
                xml = self.motion.to_inertial(ps["mt"][Bl], tn1, mst) + dt * dt * (self.g - al)
                gh = walls.PhaseGhosts(x, Bl, xml, self.motion.rotate(ps["nt"][Bl], tn1, mst),
                                       vl - dt * al, al, grid, fluid_all & active,
                                       ps["phase"], self.ph_rho, self.g, self.r_max,
                                       num.cond_tol, dt)
                gp = gh.pairs(st, ps["phase"][F])
                if len(gp[0]) == 0:
                    gh = gp = None
                else:
                    self.stats["ghost_pairs"] += len(gp[0])
        T.lap("neighbours")

        # 5. viscous ---------------------------------------------------------------------
        if sc.physics.viscosity and len(F):
            mu = self.ph_mu[ps["phase"]]
            u_star = u_star + dt * viscosity.acceleration(st, ps["u"], mu, ps["rho"])
        T.lap("viscous")

        # 6. density, free surface, source -----------------------------------------------
        phase_F = ps["phase"][F]
        comp_F = ps["comp"][F] == 1
        nl, asym, cvec = dens.number_density(st, x, self.r_n, "linear")
        surface = free_surface.detect(nl, asym, self.n0_a, num.surface_beta, num.surface_asym)
        # candidates: a loose version of the criterion; their normal (wall-projected) and
        # the umbrella scan decide
        cand = surface | (asym > num.surface_asym / 3) | (nl < self.n0_a * (1 + num.surface_beta) / 2)
        sf = np.flatnonzero(cand)
        if len(sf):
            xt = self.motion.to_tank(x[F[sf]], tn1, mst)
            foot, dist = geometry.nearest_boundary_point(xt, sc.walls[0].polygon)
            nw = (xt - foot) / np.maximum(dist, 1e-300)[:, None]
            cvec[sf] = free_surface.project_off_walls(cvec[sf], dist, self.motion.rotate(nw, tn1, mst),
                                                      self.r_e)
        normal_out = free_surface.outward_normal(cvec)
        if num.surface_scan:
            surface = free_surface.scan(st, x, normal_out, cand, self.l0)
        # a particle whose quadratic fit is not well posed within r_e sits in a sparse or
        # one-sided neighbourhood (a splash, a thin film): treat it as free surface
        splash = (st.level >= 2) | (st.enlarged if num.surface_enlarged else False)
        # a Laplacian row far from the maximum principle (one-sided, next to the surface)
        # can produce pressure spikes; below numerics.surface_positivity treat it as surface
        if num.surface_positivity > 0:
            splash |= st.laplacian_positivity() < num.surface_positivity
        # a Laplacian row whose diagonal has the wrong sign (a splash particle pressed against
        # a few badly placed neighbours) answers a compression with a suction: -94 kPa and
        # 18 m/s in one step of spheric10; such a row is surface
        if num.surface_diagonal > -1:
            splash |= st.laplacian_sum_share() <= num.surface_diagonal
        # compressible air is never a Dirichlet row: its rows keep the gas-law diagonal, so a
        # sparse or one-sided stencil (air pulled away from the water, a corner) is still a
        # well-posed row, while p = 0 inside a pressurised pocket would be a pressure sink
        # (it stopped the connected tank at 1.9 s).  For the same reason water within
        # POCKET_REACH of compressible air (next to it, or beside a gap the air has opened)
        # is never a surface row.
        dirichlet = (surface | splash) & ~comp_F
        cand = np.flatnonzero(dirichlet)
        if len(cand) and np.any(ps["comp"] == 1):
            ip, _ = grid.query(x[F[cand]], POCKET_REACH * self.r_e, self_idx=F[cand],
                               active=fluid_all & (ps["comp"] == 1))
            dirichlet[cand[np.diff(ip) > 0]] = False

        rho_F = ps["rho"][F]
        inc = ~comp_F
        divu = None
        if (np.any(inc) and num.source != "density") or \
                (np.any(comp_F) and num.air_density != "number_density"):
            divu = st.divergence(ps["us"])
        if gh is not None and divu is not None:
            # pairs with a per-phase wall ghost difference against the ghost's velocity
            r_, t_, j_, k_ = gp
            du = gh.velocity(ps["u"])[k_] - ps["us"][j_]
            np.add.at(divu, r_, np.sum(st.coef[t_, :self.dim] * du, axis=1))
        fl_b = np.zeros(len(F))
        fl_K = np.zeros(len(F))
        # rows of the heaviest phase with no other phase in their stencil: the expansion
        # feedback and the minimum-pressure gradient act on these only
        full = heavy_rows = None
        expansion = num.source == "mixed" and self.expansion_feedback
        if expansion or num.gradient_min:
            heavy_rows = (phase_F == self.heavy) & ~st.has_kind_neighbour(ps["phase"], self.heavy,
                                                                          invert=True)
        if expansion:
            # collective (a halo update): on every rank, with fluid or not
            full = self._full_density_rows(ps, plan, st, F, dirichlet, heavy_rows)
        # (the walls already carry the predicted free-fall offset of step 2, so the number
        # densities of the predicted configuration do not count it again)
        if np.any(inc):
            if num.source != "divergence":
                nds, _, _ = dens.number_density(st, x, self.r_n, "mps")
                src_d = (1.0 - nds[inc] / self.n0_w) / self.kappa_w / (dt * dt)
            if num.source != "density":
                src_v = divu[inc] / dt
            if num.source == "density":
                fl_b[inc] = src_d
            elif num.source == "divergence":
                fl_b[inc] = src_v
            else:
                # positional feedback on compression; on expansion only where the row's
                # number-density stencil is full: next to a free surface (or compressible
                # air) a deficit of neighbours is geometry, not expansion.  Feedback on
                # compression alone is a ratchet: the volume grows (+10 % by T = 4 in the
                # a/20 dam break) and the pushes add energy.
                src_m = np.minimum(src_d, 0.0)
                if full is not None:
                    src_m = np.where(full[inc], src_d, src_m)
                fl_b[inc] = src_v + num.source_mix * src_m
        if np.any(comp_F):
            pidx = phase_F[comp_F]
            if num.air_density == "number_density":
                # seed: rho* from the number density of the predicted positions
                na, _, _ = dens.number_density(st, x, self.r_n, "linear")
                rho_star = dens.intermediate_density(self.ph_rho0[pidx], na[comp_F], self.n0_a, self.kappa_a)
            else:
                # Lagrangian continuity over the predictor: rho* = rho^n (1 - dt div u*)
                rho_star = rho_F[comp_F] * (1.0 - dt * divu[comp_F])
            if num.linearisation == "initial":
                rho_r, p_r = self.ph_rho0[pidx], self.ph_p0[pidx]
            else:
                rho_r = rho_F[comp_F]
                p_r = ps["p"][F][comp_F] + sc.physics.p_atm
            K, b = ppe.compressible_terms(rho_star, rho_r, p_r, self.ph_gamma[pidx], dt, sc.physics.p_atm)
            fl_K[comp_F] = K
            fl_b[comp_F] = b
        g_eff = self.g
        if self.motion.moving and len(F):
            # in an accelerating tank the surface row's half-cell head is rho (g - a).n l0/2
            g_eff = self.g - self.motion.kinematics(x[F], tn1, mst)[1]
        p_surf = free_surface.surface_pressure(rho_F, normal_out, g_eff, self.l0, num.surface_offset)
        T.lap("density")

        # 7. assemble --------------------------------------------------------------------
        rp, _ = pair_density(st, ps["rho"], num.pair_density, x=x, phase=ps["phase"],
                             pair_dist=1.5 * self.l0)
        if gh is not None:
            rp[gp[1]] = gh.rho[gp[3]]   # the ghost is of the row's own phase
        # an enclosed incompressible fluid (no free surface, no dry wall, no compressible
        # air) fixes the pressure only up to a constant: pin the fluid particle of lowest
        # global id to its previous pressure (deterministic on any rank count)
        surface_rows = dirichlet
        # (dry boundary rows are decoupled from the fluid and fix nothing)
        n_fixed = allsum(comm, int(np.count_nonzero(dirichlet)) + int(np.count_nonzero(comp_F)))
        if n_fixed == 0:
            # compatibility: the sources of an enclosed incompressible fluid must sum to
            # zero (the volume is fixed); remove their mean so the pinned row does not
            # become a point source
            tot = allsum(comm, float(fl_b.sum()))
            cnt = allsum(comm, len(F))
            fl_b = fl_b - tot / max(cnt, 1)
            gmin = allmin(comm, int(ps["gid"][F].min()) if len(F) else np.iinfo(np.int64).max)
            here = np.flatnonzero(ps["gid"][F] == gmin)
            if len(here):
                dirichlet = dirichlet.copy()
                dirichlet[here] = True
                p_surf = p_surf.copy()
                p_surf[here] = ps["p"][F[here]]
        fl_type = np.where(dirichlet, ppe.DIRICHLET, ppe.INTERIOR).astype(np.int8)
        fl_scale = -rho_F * self.l0 ** 2   # positive diagonal: an M-matrix-like operator for AMG
        fluid_rows = np.full(n, -1, np.int64)
        fluid_rows[F] = np.arange(len(F))
        bnd_rows = np.full(n, -1, np.int64)
        bnd_rows[B] = np.arange(len(B))
        if len(B):
            rho_b = ps["rho"][B]
            bnd_rhs = rho_b * np.sum((self.g - aw) * (x[B] - mirror_x), axis=1)
        else:
            bnd_rhs = np.zeros(0)
        indptr, cols, vals, rhs = ppe.assemble(n, ps["row"], fluid_rows, st, rp, fl_type, fl_b,
                                               fl_K, fl_scale, p_surf, bnd_rows, mir, bnd_rhs)
        if gh is not None:
            indptr, cols, vals, rhs = self._eliminate_ghosts(indptr, cols, vals, rhs, n, F, st,
                                                             rp, fl_type, fl_scale, gh, gp)
        T.lap("ppe_assembly")

        # 8. solve -----------------------------------------------------------------------
        p_new = self.solver.solve(n, indptr, cols, vals, rhs, ps["p"][:n], row_ids=ps["gid"][:n])
        info = self.solver.last
        self.timers.s["amg_setup"] += info["setup_s"]
        self.timers.s["ksp_solve"] += info["solve_s"]
        self.timers.s["ppe_assembly"] += info["assemble_s"]
        T.start()
        ps["p"][:n] = p_new
        self.exchange.update(ps, plan, ("p",))
        T.lap("halo")

        # 9. correct ---------------------------------------------------------------------
        p_grad = ps["p"]
        if num.tension_floor is not None:
            # tension clipping (MPS practice) in the momentum correction only
            p_grad = np.maximum(ps["p"], num.tension_floor)
        use_min = False
        if num.gradient_min:
            # the repulsion is a water stabiliser: only rows of the heaviest phase whose
            # stencil holds that phase alone (across a density jump the shifted differences
            # divided by unequal pair densities would be a spurious force)
            use_min = heavy_rows
        grad = st.grad(p_grad, rp, minimum=use_min, x=x, gravity=self.g, rho=ps["rho"])
        if gh is not None:
            # the rows' differences against a wall particle of the other phase are taken
            # against its ghost of the row's phase instead
            r_, t_, j_, k_ = gp
            dp = (gh.pressure(p_grad)[k_] - p_grad[j_]) / gh.rho[k_]
            np.add.at(grad, r_, st.coef[t_, :self.dim] * dp[:, None])
        if num.surface_gradient == "linear":
            sfr = np.flatnonzero(surface_rows & (st.level < 2))
            if len(sfr):
                st1 = Stencils(x, F[sfr], grid, self.r_e, self.r_max, num.weight, num.cond_tol,
                               key=gid, order=1, active=active)
                rp1, _ = pair_density(st1, ps["rho"], "arithmetic")
                grad[sfr] = st1.grad(p_grad, rp1)
        if num.interface_gradient == "same_phase" and len(F) and len(self.ph_rho) > 1:
            # Optional: rows next to another phase take grad p / rho from their own phase's
            # particles only (quadratic fit, own density); the PPE still couples the phases
            # through the pair densities.  This one-sided fit does not resolve the grid-scale
            # interface mode (used by scenes/piston.toml, whose heavy-over-light column would
            # otherwise break up), but it is unstable on disordered interfaces, so the default
            # is the pair form of seed Eq. 4 above (docs/two_phase.md).
            for q_ph in np.unique(phase_F):
                rows = np.flatnonzero((phase_F == q_ph)
                                      & st.has_kind_neighbour(ps["phase"], q_ph, invert=True))
                if len(rows) == 0:
                    continue
                st1 = Stencils(x, F[rows], grid, self.r_e, self.r_max, num.weight, num.cond_tol,
                               key=gid, active=active & (ps["phase"] == q_ph))
                grad[rows] = st1.grad(p_grad) / ps["rho"][F[rows]][:, None]
        u_new = u_star - dt * grad
        acc = float(np.sqrt((grad * grad).sum(axis=1)).max()) if len(F) else 0.0
        x_new = x_n + dt * u_new
        if num.shifting and len(F):
            # the distance travelled relative to the tank (Galilean invariant)
            u_rel = u_new
            if self.motion.moving:
                u_rel = u_new - self.motion.kinematics(x_new, tn1, mst)[0]
            speed = np.sqrt((u_rel * u_rel).sum(axis=1))
            dx = shifting.displacement(st, x, self.r_n, self.n0_w, self.l0, num.shift_coef,
                                       speed, dt, surface, normal_out, floor=num.shift_floor)
            x_new = x_new + dx
        if num.collision and len(F):
            dx, npairs = collision.separation(st, x, fluid_all, num.collision_distance * self.l0)
            if npairs:
                x_new = x_new + dx
                self.stats["close_pairs"] += npairs
        if num.wall_clearance > 0 and len(F):
            # inelastic particle-wall collision for fluid the flow carries onto a wall.  Every
            # fluid particle is checked: a splash particle flying at a dry wall (above the
            # free surface) has no wall particle in its stencil, and it left the rolling
            # spheric10 tank through its top corner at 4 m/s before this was done
            clear = num.wall_clearance * self.l0
            xt = self.motion.to_tank(x_new, tn1, mst)
            near = np.flatnonzero(walls.signed_distance(xt, sc.walls[0].polygon) < clear)
            if len(near):
                tn = xt[near]
                vwn, _ = self.motion.kinematics(x_new[near], tn1, mst)
                ur = self.motion.rotate_back(u_new[near] - vwn, tn1, mst)
                tn, ur, moved = walls.enforce_clearance(tn, ur, sc.walls[0].polygon, clear)
                if np.any(moved):
                    x_new[near] = self.motion.to_inertial(tn, tn1, mst)
                    u_new[near] = self.motion.rotate(ur, tn1, mst) + vwn
                    self.stats["wall_collisions"] += int(moved.sum())
        if np.any(comp_F):
            pidx = phase_F[comp_F]
            p_abs = p_new[F][comp_F] + sc.physics.p_atm
            ps["rho"][F[comp_F]] = gas.density(p_abs, self.ph_rho0[pidx], self.ph_p0[pidx],
                                              self.ph_gamma[pidx])
        T.lap("correct")

        # 10. probes on the x* configuration ----------------------------------------------
        if want_probes and sc.probes:
            self.probe_values = self.sample_probes(tn1, grid, mst)
        T.lap("probes")

        # commit the owned state, drop the halo
        ps["u"][F] = u_new
        ps["x"][F] = x_new
        if not (np.all(np.isfinite(u_new)) and np.all(np.isfinite(p_new))):
            bad = True
        else:
            bad = False
        if any_true(comm, bad):
            raise InstabilityError(f"non-finite velocity or pressure at t = {tn1:.6g} s; "
                                   "reduce time.dt or time.cfl")
        ps.drop_halo()
        nsurf = allsum(comm, int(np.count_nonzero(dirichlet)))
        nfall = allsum(comm, int(np.count_nonzero(st.level > 0)))
        self.a_max = allmax(comm, acc) + float(np.linalg.norm(self.g))
        self.last = {"its": info["its"], "reused_pc": info["reused"], "n_surface": nsurf,
                     "n_fallback": nfall, "margin": margin, "a_max": self.a_max}
        self.stats["steps"] += 1
        self.stats["its_sum"] += info["its"]
        self.stats["its_max"] = max(self.stats["its_max"], info["its"])
        if info.get("retried_its"):
            self.stats["retries"] += 1
        return self.last

    def _eliminate_ghosts(self, indptr, cols, vals, rhs, n, F, st, rp, fl_type, fl_scale, gh, gp):
        """Fluid rows that use a per-phase wall ghost: the ghost's column is replaced by its
        fit (sum_k w_k p_k, global columns) and its offset moves to the right-hand side."""
        import scipy.sparse as sps
        r_, t_, j_, k_ = gp
        keep = fl_type[r_] == ppe.INTERIOR
        r_, t_, j_, k_ = r_[keep], t_[keep], j_[keep], k_[keep]
        row = self.ps["row"]
        v = fl_scale[r_] * st.coef[t_, self.dim:2 * self.dim].sum(axis=1) / rp[t_]
        nk = np.diff(gh.ptr)[k_]
        # positions of every ghost's fit entries, ghost after ghost
        fit = np.repeat(gh.ptr[k_], nk) + np.arange(nk.sum()) - np.repeat(np.cumsum(nk) - nk, nk)
        li = F[r_]
        dr = np.concatenate([li, np.repeat(li, nk)])
        dc = np.concatenate([row[j_], row[gh.idx[fit]]])
        dv = np.concatenate([-v, np.repeat(v, nk) * gh.w[fit]])
        rhs = rhs.copy()
        np.add.at(rhs, li, -v * gh.r[k_])
        ncol = int(max(cols.max(initial=0), dc.max(initial=0))) + 1
        A = sps.csr_matrix((vals, cols, indptr), shape=(n, ncol))
        A = (A + sps.csr_matrix((dv, (dr, dc)), shape=(n, ncol))).tocsr()
        A.sum_duplicates()
        A.sort_indices()
        return A.indptr.astype(np.int64), A.indices.astype(np.int64), A.data, rhs

    # ------------------------------------------------------------------------------------
    def sample_probes(self, t, grid, mst):
        """Probe values (list in scene order) on the current (halo-complete) configuration.
        Each probe is evaluated by the rank owning its point and summed (collective)."""
        sc = self.scene
        ps = self.ps
        probes = sc.probes
        vals = np.zeros(len(probes))
        pr_idx = [i for i, p in enumerate(probes) if p.kind == "pressure"]
        if pr_idx:
            pts_t = np.array([probes[i].at for i in pr_idx])
            pts = self.motion.to_inertial(pts_t, t, mst)
            mine = self.decomp.owner(pts) == self.comm.rank
            if np.any(mine):
                fluid = ps["kind"] == FLUID
                carrier = ps["active"]
                v, _ = sample_pressure(ps["x"], ps["p"], pts[mine], grid, fluid, carrier,
                                       ps["phase"], self.r_e)
                vals[np.array(pr_idx)[mine]] = v
        vals = self.comm.allreduce(vals)
        el_idx = [i for i, p in enumerate(probes) if p.kind == "elevation"]
        if el_idx:
            n = ps.n_own
            m = (ps["kind"][:n] == FLUID) & (ps["phase"][:n] == self.heavy)
            xt = self.motion.to_tank(ps["x"][:n][m], t, mst)
            e = elevation(xt, [probes[i].at[0] for i in el_idx], [probes[i].at[1] for i in el_idx], self.l0)
            from mpi4py import MPI
            e = self.comm.allreduce(e, op=MPI.MAX)
            vals[np.array(el_idx)] = np.where(np.isfinite(e), e, 0.0)
        return vals

    def destroy(self):
        self.solver.destroy()
