"""Viscosity per phase across the water/air interface (cpmpar.physics.viscosity).

Steady two-layer Couette flow, water (mu = 1e-3 Pa s) under air (1.983e-5 Pa s) on a
lattice, interface at y = 0 midway between rows: the shear stress tau = mu du/dy is the same
in both layers, so u_x = tau y / mu is piecewise linear with slopes in the ratio of the
viscosities (50), and the viscous acceleration (1/rho) div(mu grad u) is zero everywhere.
"""
import numpy as np

from conftest import report
from cpmpar.neighbours import CellGrid
from cpmpar.operators import Stencils
from cpmpar.physics import viscosity

L0 = 0.01
TAU = 1e-3   # Pa


def test_two_layer_couette_flow_is_steady():
    """Away from the interface the residual acceleration is round-off.  In the two rows next
    to it the pairwise harmonic mean mu_ij = 2 mu_i mu_j / (mu_i + mu_j) of the viscous term
    leaves 1.2 % of tau / (rho l0) (the size of one row's stress jump), in water and in air;
    the arithmetic mean (mu_i + mu_j) / 2 would leave 12 times that scale."""
    nx, ny = 40, 24
    I, J = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    row = J.ravel() - ny // 2
    x = np.stack([(I.ravel() + 0.5) * L0, (row + 0.5) * L0], axis=1)
    air = row >= 0
    mu = np.where(air, 1.983e-5, 1e-3)
    rho = np.where(air, 1.204, 1000.0)
    u = np.zeros_like(x)
    u[:, 0] = TAU * x[:, 1] / mu
    m = 3.2 * L0
    lo, hi = x.min(axis=0) + m, x.max(axis=0) - m
    inner = np.flatnonzero(np.all((x > lo) & (x < hi), axis=1))
    st = Stencils(x, inner, CellGrid(x, 3.1 * L0), 2.1 * L0, 3.1 * L0)
    a = viscosity.acceleration(st, u, mu, rho)
    scale = TAU / (rho[inner] * L0)
    rel = np.abs(a[:, 0]) / scale
    r = row[inner]
    near = (r == -1) | (r == 0)
    far = np.abs(r + 0.5) > 2
    # the arithmetic mean, for comparison
    rows, pos = st.row_of()
    i, j = st.qidx[rows], st.indices[pos]
    lap = st.coef[pos, 2:4].sum(axis=1)
    arith = np.bincount(rows, weights=lap * 0.5 * (mu[i] + mu[j]) * (u[j, 0] - u[i, 0]) / rho[i],
                        minlength=len(inner))
    rel_ar = np.abs(arith) / scale
    report(f"two-layer Couette flow: residual viscous acceleration / (tau / (rho l0)) next to the "
           f"interface {rel[near].max():.3g} (harmonic), {rel_ar[near].max():.3g} (arithmetic); "
           f"away from it {rel[far].max():.1e}")
    assert rel[far].max() < 1e-10
    assert rel[near].max() < 0.02
    assert rel_ar[near].min() > 5.0
    assert np.abs(a[:, 1]).max() / scale.max() < 1e-12
