"""The source of the incompressible rows of the pressure Poisson equation.

Per unit density, 1/s^2 (the row reads sum_j L_ij (p_j - p_i)/rho_ij = b_i; seed Eq. 3):

* ``seed`` (seed.source = true): the number-density source of seed Eq. 3,
  b_i = (1 - n*_i/n0) / (kappa dt^2), with the MPS-weight number density n* at x* and the
  lattice normalisation kappa of :mod:`cpmpar.physics.density`;
* ``divergence``: b_i = div u*_i / dt;
* ``mixed`` (the default): the divergence plus ``MIX`` times the density term, which feeds
  back on the positions.  The feedback acts on compression in every row; on expansion only
  in "full" rows (water alone in the stencil, with no free-surface row, no compressible
  particle and no enlarged fit: ``numerics.source_expansion``), because next to a surface
  or a pocket a deficit of neighbours is geometry, not expansion.  Feedback on compression
  alone is a ratchet: the volume grows and the pushes add energy (docs/validation.md).
  With ``numerics.source_position`` (the default) the density term corrects the positions
  only (after Hu & Adams 2007): the velocity is projected with the divergence term alone,
  and a second solve with the same matrix and preconditioner, source the density term and
  q = 0 at every Dirichlet and boundary row, moves the particles by -dt^2 grad q / rho.  The
  velocity stays divergence-free, so the volume feedback does no work on the flow.
  Without it (scenes with compressible air) the density term enters the velocity source,
  and there its weight per step is dt / tau, with the relaxation time
  tau = ``RELAX`` sqrt(l0 / |g|), instead of ``MIX``: the feedback then corrects a density
  error at a rate that does not depend on the time step.  With MIX per step the correction
  rate was MIX / dt, its velocity kick MIX eps l0 / dt for a density error eps, so a smaller
  step pushed harder: the main job at the seed's resolution stopped at t = 2.63 s with
  dt = 0.5 ms and at t = 1.21 s with dt = 0.25 ms (docs/free_surface.md).  RELAX = 0.626
  gives the weight 0.05 at the main job's default l0 = 0.01 m, dt = 1 ms; without gravity
  the weight is MIX.  In this form the rows with a compressible neighbour take no density
  term: there a surplus of neighbours is the gas's compression, and feeding it back tied the
  water's volume correction to the gas spring, so that the piston's frequency moved away as
  the step shrank (scenes/piston.toml at L/40, three periods: 2.0055 / 2.0085 / 2.0144 Hz
  at dt = 1 / 0.5 / 0.25 ms with that term, 1.9986 / 1.9978 / 1.9988 Hz without;
  docs/two_phase.md).

No MPI, no files (the halo refresh of the surface flags goes through the step state).
"""
import numpy as np

from . import density as dens

MIX = 0.05   # weight of the number-density term in the mixed source
RELAX = 0.626   # tau / sqrt(l0 / g) of the density term in the velocity source


class IncompressibleSource:
    """The PPE source model, run in the ``density`` phase.

    Reads: the stencils, x*, the divergence of the predicted velocity (``divu``), the
    Dirichlet rows and the compressible flags (the full rows of the expansion feedback).
    Writes: ``fl_b`` of the incompressible rows, and with the position correction ``fl_bq``,
    the source of its second solve (None when off).
    """

    name = "ppe_source"
    phase = "density"

    def __init__(self, form, expansion, l0, phases, dim=2, position=False, gravity=0.0):
        self.form = form            # "seed", "divergence" or "mixed"
        # relaxation time of the density term in the velocity source, s (None: MIX per step)
        self.tau = RELAX * np.sqrt(l0 / gravity) if gravity > 0 else None
        self.expansion = expansion  # the mixed source also corrects expansion in full rows
        self.position = position    # the density term corrects the positions only
        self.phases = phases
        self.r_n = dens.RADIUS * l0
        self.n0, self.kappa = dens.reference("mps", dens.RADIUS, dim)
        self.needs_divergence = form != "seed"

    def describe(self):
        if self.form == "seed":
            return "number density (seed Eq. 3)"
        if self.form == "divergence":
            return "velocity divergence"
        rate = (f"{MIX:g} x" if self.position or self.tau is None
                else f"dt / ({self.tau:.3g} s) x")
        return (f"velocity divergence + {rate} number-density feedback, on compression"
                + (" and on expansion in full water rows" if self.expansion else " only")
                + ("; the feedback corrects positions (second solve)" if self.position
                   else "; none in rows next to compressible air"))

    def _full_rows(self, s):
        """Rows among the heavy-phase rows whose stencil holds no free-surface row, no
        compressible particle and no enlarged fit (the surface flags of halo rows come from
        their owners: a halo refresh, on every rank)."""
        ps, st, F = s.ps, s.st, s.F
        mark = (ps["comp"] == 1).astype(np.int8)
        mark[F[s.dirichlet]] = 1
        ps.data["surface_mark"] = mark
        s.halo_update(("surface_mark",))
        mark = ps["surface_mark"]
        return (self.phases.heavy_rows(s) & (mark[F] == 0) & (st.level == 0)
                & ~st.has_kind_neighbour(mark, 1))

    def apply(self, s):
        inc = ~s.comp_F
        full = self._full_rows(s) if (self.form == "mixed" and self.expansion) else None
        if not np.any(inc):
            return
        dt = s.dt
        if self.form != "divergence":
            nds, _, _ = dens.number_density(s.st, s.ps["x"], self.r_n, "mps")
            src_d = (1.0 - nds[inc] / self.n0) / self.kappa / (dt * dt)
        if self.form != "seed":
            src_v = s.divu[inc] / dt
        if self.form == "seed":
            s.fl_b[inc] = src_d
        elif self.form == "divergence":
            s.fl_b[inc] = src_v
        else:
            src_m = np.minimum(src_d, 0.0)
            if full is not None:
                src_m = np.where(full[inc], src_d, src_m)
            if self.position:
                s.fl_b[inc] = src_v
                s.fl_bq = np.zeros(len(s.F))
                s.fl_bq[inc] = MIX * src_m
            else:
                if np.any(s.ps["comp"] == 1):
                    # next to compressible air a surplus of neighbours is the gas's
                    # compression, not the water's: no feedback in those rows
                    near = s.st.has_kind_neighbour(s.ps["comp"], 1)
                    src_m = np.where(near[inc], 0.0, src_m)
                w = MIX if self.tau is None else dt / self.tau
                s.fl_b[inc] = src_v + w * src_m
