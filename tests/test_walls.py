"""Mirror rows of wall particles beside a water/air interface (cpmpar.physics.walls).

A wall particle takes the pressure of its mirror point from a linear fit to the fluid of
the phase nearest that point.  Beside an interface that phase lies on one side only, so the
fit extrapolates; whether the wall particle is wet must still be judged on all the fluid
around the mirror point, or a wall particle inside the flow is declared dry (p = 0, taken
out of the stencils) and the pressure level of an enclosed two-phase box is left free (a
singular matrix: this stopped a swaying two-layer box at t = 0.41 s).
"""
import numpy as np

from conftest import report
from cpmpar.neighbours import CellGrid
from cpmpar.physics.walls import MirrorRows

L0 = 0.01
H = 0.1


def _cases(n_trials=40, seed=1):
    """Jittered (+-0.2 l0) two-phase lattices beside a vertical wall at x = 0, with a tilted
    interface, and mirror points 0.5 l0 inside the wall along the interface region."""
    xs = (np.arange(10) + 0.5) * L0
    ys = (np.arange(20) + 0.5) * L0
    X, Y = np.meshgrid(xs, ys)
    x0 = np.c_[X.ravel(), Y.ravel()]
    rng = np.random.default_rng(seed)
    for _ in range(n_trials):
        x = x0 + rng.uniform(-0.2, 0.2, x0.shape) * L0
        x[:, 0] = np.clip(x[:, 0], 0.3 * L0, None)
        slope = rng.uniform(-0.3, 0.3)
        phase = (x[:, 1] > H + slope * (x[:, 0] - 0.05)).astype(np.int64)
        ym = H + np.linspace(-3, 3, 25) * L0
        xm = np.c_[np.full(len(ym), 0.5 * L0), ym]
        xb = np.c_[-xm[:, 0], ym]
        xa = np.r_[x, xb]
        fluid = np.r_[np.ones(len(x), bool), np.zeros(len(xb), bool)]
        pha = np.r_[phase, np.zeros(len(xb), np.int64)]
        yield xa, xm, np.arange(len(x), len(xa)), fluid, pha


def _mirror(xa, xm, bidx, fluid, pha, **kw):
    grid = CellGrid(xa, 2.1 * L0)
    m = MirrorRows(xa, xm, bidx, grid, fluid, pha, 3.1 * L0, 1e-3, max_abs=np.inf, **kw)
    return m, m.set_wetness(2.0)


def test_walls_beside_an_interface_stay_wet_and_keep_the_phase_fit():
    """1000 mirror points inside the fluid, beside a disordered, tilted interface: none is
    dry, and each reproduces a pressure that is linear within each phase (different slopes
    and levels, as hydrostatics at a density ratio of 1000) to round-off, so the one-sided
    fit of the nearest phase is used for the value.  Judged on the phase cloud alone
    (wet_abs = inf, the earlier rule) some of them are declared dry."""
    coef = {0: (981.0, np.array([3.0, -9810.0])), 1: (0.98, np.array([0.1, -9.81]))}
    dry_new = dry_old = 0
    err = 0.0
    n = 0
    for xa, xm, bidx, fluid, pha in _cases():
        c = np.array([coef[int(q)][0] for q in pha])
        gvec = np.array([coef[int(q)][1] for q in pha])
        p = c + np.sum(gvec * xa, axis=1)
        m, wet = _mirror(xa, xm, bidx, fluid, pha, wet_abs=2.0, keep_abs=6.0)
        dry_new += int(np.count_nonzero(~wet))
        q = pha[m.nearest]
        exact = np.array([coef[int(k)][0] for k in q]) + np.sum(
            np.array([coef[int(k)][1] for k in q]) * xm, axis=1)
        assert np.all(m.mode == 0)
        err = max(err, float(np.max(np.abs(m.interpolate(p) - exact))))
        _, wet_old = _mirror(xa, xm, bidx, fluid, pha)
        dry_old += int(np.count_nonzero(~wet_old))
        n += len(xm)
    report(f"mirror points beside a jittered interface: {n}; dry: {dry_new} "
           f"(phase cloud alone: {dry_old}); max error of the phase-linear field "
           f"{err:.2e} Pa (rho_w g l0 = 98 Pa)")
    assert dry_new == 0
    assert dry_old > 0, "the case no longer exercises one-sided phase clouds"
    assert err < 1e-8 * 1000 * 9.81 * L0
