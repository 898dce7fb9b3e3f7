"""Free-surface detection and the free-surface pressure (method-notes section 6).

Criterion (documented, tested on still water): a fluid particle is on the free surface if

    asym_i > alpha            (one-sided neighbourhood), or
    n_i < beta n0             (sparse neighbourhood: splashes, thin films),

with n the number density over every particle (fluid of any phase, wall, dummy) with the
non-singular linear weight 1 - r/r_n, and asym = |sum_j w_ij (x_j - x_i)| / (r_n sum_j w_ij)
in [0, 1), zero for a symmetric neighbourhood.  Measured on lattices perturbed by up to
+-0.2 l0 (r_n = 2.1 l0): surface particles have asym >= 0.17, interior ones <= 0.09, while
the number density of the two overlaps (0.50-0.92 n0 against 0.89-1.22 n0 with the MPS
weight), so asymmetry decides and the density test only catches sparse clusters.
Defaults alpha = 0.13, beta = 0.8.  Water under simulated air is never a free surface: the
air particles fill its neighbourhood.

Pressure: Dirichlet p_s = 0 (gauge), or, with the half-spacing offset (default), the
hydrostatic pressure of the half particle spacing between the particle and the surface,
p_s = max(0, rho (l0/2) (-g . n_out)), n_out = -sum_j w_ij (x_j - x_i) normalised, with the
component normal to a wall removed within r_e of the wall (see project_off_walls).  A particle
represents the fluid within l0/2 of it, so the surface lies l0/2 beyond the outermost
particles; without the offset the whole column is short by l0/2 of pressure head.

No MPI, no files.
"""
import numpy as np
from numba import njit


@njit(cache=True)
def _umbrella(start, end, indices, qidx, x, normal, cand, h):
    """Marrone et al. (2010) scan: a candidate is on the free surface when no neighbour
    lies in the 'umbrella' along its outward normal n: the cone of half-angle 45 deg within
    sqrt(2) h, or the disc of radius h centred at x_i + h n beyond it."""
    m = qidx.shape[0]
    d = x.shape[1]
    out = np.zeros(m, np.bool_)
    c45 = np.cos(np.pi / 4)
    r2h = np.sqrt(2.0) * h
    for q in range(m):
        if not cand[q]:
            continue
        nn = 0.0
        for k in range(d):
            nn += normal[q, k] * normal[q, k]
        if nn == 0.0:
            out[q] = True
            continue
        i = qidx[q]
        found = False
        for t in range(start[q], end[q]):
            j = indices[t]
            rr = 0.0
            dot = 0.0
            tt = 0.0
            for k in range(d):
                dk = x[j, k] - x[i, k]
                rr += dk * dk
                dot += dk * normal[q, k]
                e = dk - h * normal[q, k]
                tt += e * e
            r = np.sqrt(rr)
            if r < r2h:
                if dot > c45 * r:
                    found = True
                    break
            elif tt < h * h:
                found = True
                break
        out[q] = not found
    return out


def scan(stencils, x, normal, candidates, h):
    """Umbrella scan of the candidate rows (see _umbrella); ``normal`` is the unit outward
    normal per row, ``h`` the scan length (l0)."""
    st = stencils
    return _umbrella(st.start, st.end, st.indices, st.qidx, np.ascontiguousarray(x, float),
                     np.ascontiguousarray(normal, float), np.ascontiguousarray(candidates, np.bool_),
                     float(h))


def detect(n, asym, n0, beta, alpha):
    """Boolean free-surface flag per row (n: linear-weight number density)."""
    return (asym > alpha) | (n < beta * n0)


def outward_normal(centroid_vec):
    """Unit outward normal from sum_j w_ij (x_j - x_i) (which points into the fluid)."""
    nrm = np.linalg.norm(centroid_vec, axis=1, keepdims=True)
    return np.where(nrm > 0, -centroid_vec / np.where(nrm > 0, nrm, 1.0), 0.0)


def project_off_walls(vec, dist, wall_normal, radius):
    """Remove the wall-normal component of ``vec`` for rows within ``radius`` of a wall.

    Boundary particles continue the fluid through the wall (and stand dry above the
    waterline), so next to a wall the neighbour centroid tilts towards or away from it.
    The free surface meets a slip wall at right angles, and a film running up a wall has its
    normal along the wall: in both cases the wall-normal part of the estimate is spurious.
    """
    near = dist < radius
    out = vec.copy()
    if np.any(near):
        nw = wall_normal[near]
        out[near] = vec[near] - np.sum(vec[near] * nw, axis=1, keepdims=True) * nw
    return out


def surface_pressure(rho, normal, gravity, l0, offset=True):
    """Gauge pressure of free-surface rows, Pa (see the module docstring).  ``gravity`` is
    the effective body force g - a_tank, m/s^2: one vector, or one per row (a moving tank)."""
    if not offset:
        return np.zeros(len(rho))
    head = -np.sum(normal * np.asarray(gravity, float), axis=-1)
    return np.maximum(0.0, rho * 0.5 * l0 * head)
