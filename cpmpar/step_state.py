"""What one time step computes, handed from phase to phase and from model to model.

The stepper creates a :class:`StepState` at the start of each step and fills it in the order
of docs/architecture.md ("One time step"); the physics models read and write its
attributes.  Index arrays are local particle indices; arrays "per fluid row" run over the
stencil rows, i.e. over ``F``.

No MPI, no files: the halo refresh a model may ask for goes through ``halo_update``, a
callable the stepper provides.
"""
import numpy as np


class StepState:
    """State of one step t -> t + dt (SI units).

    Set by the stepper, in order:

    ============  ==========================================================================
    t, dt, tn1    start time, step and end time, s
    have_pressure whether p^n is a solved pressure field (False on a run's first step)
    frame         the tank frame at tn1 (:class:`cpmpar.physics.motion.Frame`), or None for
                  a fixed tank (then no frame transform is made)
    ps            the rank's :class:`cpmpar.particles.ParticleSet` (owned + halo)
    F, B          owned fluid and owned boundary indices
    x_n, u_star   fluid positions at t^n and predicted velocities u* (per fluid row)
    v_wall, a_wall, wall_shift   owned boundary velocity, acceleration at tn1 and the
                  predicted free-fall offset dt^2 (g - a_w)
    margin        the halo's displacement margin, m
    plan          the halo plan (:class:`cpmpar.parallel.exchange.HaloPlan`)
    grid          cell list at x* (:class:`cpmpar.neighbours.CellGrid`)
    mirror_x, mir mirror points of the owned boundary and their fits (``MirrorRows``)
    st            CPM stencils of the owned fluid (:class:`cpmpar.operators.Stencils`)
    phase_F, comp_F, rho_F   phase, compressible flag and density per fluid row
    ============  ==========================================================================

    Set by the models (defaults when a model is off):

    ============  ==========================================================================
    ghosts, ghost_pairs   per-phase wall ghosts and the stencil pairs that use them (None)
    surface       free-surface rows (all False)
    normal_out    unit outward surface normal per fluid row (zeros)
    dirichlet     rows with a Dirichlet pressure (surface and splash rows; all False)
    near_surface  rows with a Dirichlet row in their stencil (all False)
    backed        rows with an interior fluid row in their stencil (all False)
    p_surf        their gauge pressure, Pa (zeros)
    surf_head     the signed half-spacing head rho (l0/2) (g - a).(-n) per row, Pa (p_surf
                  is it clipped at 0; the pocket model uses it unclipped)
    divu          div u* per fluid row, 1/s (computed once when a source needs it)
    fl_b, fl_K    PPE right-hand side per unit density, 1/s^2, and compressible diagonal
    fl_bq         source of the position correction (None without it)
    q             its solution, per local particle (None without it)
    rp            pair densities per stencil pair, kg/m^3
    grad          (grad p / rho) per fluid row, m/s^2
    u_new, x_new  the corrected velocity and position per fluid row
    ============  ==========================================================================
    """

    def __init__(self, t, dt, ps, frame, halo_update, have_pressure=True):
        self.t, self.dt, self.tn1 = t, dt, t + dt
        self.have_pressure = have_pressure
        self.ps = ps
        self.frame = frame
        self.halo_update = halo_update
        self.ghosts = self.ghost_pairs = None
        self.divu = None
        self._heavy_rows = None

    def init_rows(self):
        """Per-row defaults once the stencils exist."""
        n = len(self.F)
        d = self.ps.dim
        self.surface = np.zeros(n, bool)
        self.dirichlet = np.zeros(n, bool)
        self.near_surface = np.zeros(n, bool)
        self.backed = np.zeros(n, bool)
        self.fl_bq = None
        self.normal_out = np.zeros((n, d))
        self.p_surf = np.zeros(n)
        self.surf_head = np.zeros(n)
        self.fl_b = np.zeros(n)
        self.fl_K = np.zeros(n)

    def to_tank(self, x):
        """Inertial points to the tank frame (identity for a fixed tank)."""
        return x if self.frame is None else self.frame.to_tank(x)

    def to_inertial(self, X):
        """Tank-frame points to the inertial frame (identity for a fixed tank)."""
        return X if self.frame is None else self.frame.to_inertial(X)

    def rotate(self, v):
        """Tank-frame vectors to the inertial frame (identity for a fixed tank)."""
        return v if self.frame is None else self.frame.rotate(v)

    def tank_velocity(self, x):
        """Velocity of the tank's material points at the inertial positions ``x``, m/s."""
        if self.frame is None:
            return np.zeros_like(x)
        return self.frame.kinematics(x)[0]

    def tank_acceleration(self, x):
        """Acceleration of the tank's material points at ``x``, m/s^2."""
        if self.frame is None:
            return np.zeros_like(x)
        return self.frame.kinematics(x)[1]
