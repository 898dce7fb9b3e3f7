"""The energy ledger: what each sub-operation of a step does to the fluid's energy.

Each step books the change of the kinetic energy sum_i m_i |u_i|^2 / 2 or of the potential
energy -sum_i m_i g.x_i (J per unit width; m_i = rho_0 l0^2, as in :mod:`cpmpar.post.energy`)
that each sub-operation makes:

==========================  ================================================================
gravity                     u^n -> u* = u^n + dt g (kinetic)
viscosity                   the viscous term (kinetic; <= 0)
pressure_surface            the pressure correction at Dirichlet rows (kinetic)
pressure_interior           the pressure correction at the PPE rows (kinetic)
stabilisation               dynamic stabilisation (kinetic; <= 0)
advection                   x^n -> x^n + dt u^{n+1} (potential)
position                    the position correction of the density source (potential)
shifting, collision         their displacements (potential)
wall_clearance              positions and velocities put back inside the walls (both)
==========================  ================================================================

Their sum is the change of the fluid's kinetic plus potential energy over the run (the gas
energy of compressible air is the budget's third part, :mod:`cpmpar.post.energy`).  In a
moving tank the ledger also holds ``wall_work``, an estimate of the work the walls' pressure
does on the fluid, sum over the wall layer of p n.v_w l0 dt (already part of the pressure
entries: it is not added to the sum), for the bound E <= E_0 + W_walls.  The sums are per
rank; the stepper adds them over the ranks.

No MPI, no files.
"""
from collections import defaultdict

import numpy as np
from numba import njit


@njit(cache=True)
def _kinetic_change(m, u0, u1, rows, use_rows):
    """sum_i m_i (|u1_i|^2 - |u0_i|^2) / 2 over all i, or over the i where rows[i]; one pass
    (numpy's row sums over a short axis cost several times more at 1e5 rows)."""
    tot = 0.0
    d = u0.shape[1]
    for i in range(u0.shape[0]):
        if use_rows and not rows[i]:
            continue
        e = 0.0
        for k in range(d):
            e += u1[i, k] * u1[i, k] - u0[i, k] * u0[i, k]
        tot += 0.5 * m[i] * e
    return tot


class EnergyLedger:
    """Per-rank sums (J per unit width) of each sub-operation's energy change."""

    def __init__(self, g):
        self.g = np.asarray(g, float)
        self.sums = defaultdict(float)
        self.m = None

    def masses(self, m):
        """The mass of each fluid row for this step."""
        self.m = m

    def kinetic(self, name, u0, u1, rows=None):
        """Book sum_i m_i (|u1_i|^2 - |u0_i|^2) / 2 (over the rows where ``rows``, a bool mask)."""
        use = rows is not None
        self.sums[name] += float(_kinetic_change(
            np.ascontiguousarray(np.broadcast_to(self.m, (len(u0),)), np.float64),
            np.ascontiguousarray(u0, np.float64), np.ascontiguousarray(u1, np.float64),
            np.ascontiguousarray(rows, np.bool_) if use else np.ones(1, np.bool_), use))

    def potential(self, name, x0, x1):
        self.sums[name] += float(-np.sum(self.m * ((x1 - x0) @ self.g)))
