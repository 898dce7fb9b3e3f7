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
Constants alpha = ``ASYM`` = 0.13, beta = ``BETA`` = 0.8.  Water under simulated air is never a free surface: the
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

from ..operators import COND_TOL, Stencils
from ..particles import FLUID
from ..polygon import nearest_boundary_point
from . import density as dens

ASYM = 0.13   # alpha: neighbour asymmetry above which a row is surface
BETA = 0.8    # beta: linear-weight number density below beta n0 is surface
POCKET_REACH = 2.0   # water closer than this many r_e to compressible air is not surface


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


def surface_pressure(rho, normal, gravity, l0, offset=True, signed=False):
    """Gauge pressure of free-surface rows, Pa (see the module docstring).  ``gravity`` is
    the effective body force g - a_tank, m/s^2: one vector, or one per row (a moving tank).
    ``signed``: without the clip at 0 (a row under a surface that faces down, as the
    underside of water over an air pocket, lies l0/2 above its surface)."""
    if not offset:
        return np.zeros(len(rho))
    head = -np.sum(normal * np.asarray(gravity, float), axis=-1)
    p = rho * 0.5 * l0 * head
    return p if signed else np.maximum(0.0, p)


class FreeSurface:
    """The free-surface model: which fluid rows are Dirichlet rows, and their pressure.

    Runs in the ``density`` phase of the step, only in scenes where a free surface can exist
    (the fluid does not fill the tank).
    Reads: the stencils and positions at x*, the tank frame and wall polygon (normals near
    walls), the compressible flags.
    Writes: ``surface`` (the criterion above), ``normal_out``, ``dirichlet`` = surface rows,
    plus splash rows (no well-posed quadratic fit within r_e; a Laplacian diagonal share at
    or below ``numerics.surface_diagonal``, which would answer a compression with a suction),
    never a compressible row nor water within ``POCKET_REACH`` r_e of compressible air (a
    p = 0 row inside a pressurised pocket would be a pressure sink); ``near_surface`` (rows
    with a Dirichlet row in their stencil), ``backed``; and ``p_surf`` (:meth:`pressure`).
    """

    name = "free_surface"
    phase = "density"

    def __init__(self, l0, r_e, r_max, weight, polygon, diagonal, offset, pockets, dim=2):
        self.l0, self.r_e, self.r_max, self.weight = l0, r_e, r_max, weight
        self.r_n = dens.RADIUS * l0
        self.n0, _ = dens.reference("linear", dens.RADIUS, dim)
        self.polygon = polygon
        self.diagonal = diagonal
        self.offset = offset
        self.pockets = pockets

    def describe(self):
        parts = [f"asymmetry > {ASYM:g} or n < {BETA:g} n0", "splash rows (no quadratic fit within r_e)"]
        if self.diagonal > -1:
            parts.append(f"Laplacian diagonal share <= {self.diagonal:g}")
        parts.append("p_s = -(l0/2) n.grad p^n within [0, rho (l0/2) (g - a).(-n)] on backed rows"
                     if self.offset else "p_s = 0")
        if self.pockets:
            parts.append(f"none within {POCKET_REACH:g} r_e of compressible air")
        return "; ".join(parts)

    def detect(self, s):
        ps, st, F = s.ps, s.st, s.F
        x = ps["x"]
        nl, asym, cvec = dens.number_density(st, x, self.r_n, "linear")
        surface = detect(nl, asym, self.n0, BETA, ASYM)
        # candidates: a loose version of the criterion, whose normal is taken off the walls
        cand = surface | (asym > ASYM / 3) | (nl < self.n0 * (1 + BETA) / 2)
        sf = np.flatnonzero(cand)
        if len(sf):
            xt = s.to_tank(x[F[sf]])
            foot, dist = nearest_boundary_point(xt, self.polygon)
            nw = (xt - foot) / np.maximum(dist, 1e-300)[:, None]
            cvec[sf] = project_off_walls(cvec[sf], dist, s.rotate(nw), self.r_e)
        s.normal_out = outward_normal(cvec)
        splash = (st.level >= 2) | st.enlarged
        if self.diagonal > -1:
            splash |= st.laplacian_sum_share() <= self.diagonal
        s.surface = surface
        dirichlet = (surface | splash) & ~s.comp_F
        cand = np.flatnonzero(dirichlet)
        if self.pockets and len(cand) and np.any(ps["comp"] == 1):
            ip, _ = s.grid.query(x[F[cand]], POCKET_REACH * self.r_e, self_idx=F[cand],
                                 active=(ps["kind"] == FLUID) & (ps["comp"] == 1))
            dirichlet[cand[np.diff(ip) > 0]] = False
        s.dirichlet = dirichlet
        # rows next to the surface (a Dirichlet row in the stencil) and Dirichlet rows backed
        # by interior fluid (a non-Dirichlet fluid row in the stencil); the marks of halo rows
        # come from their owners (a halo refresh, on every rank)
        mark = np.zeros(len(x), np.int8)
        mark[F] = np.where(dirichlet, 1, 2)
        ps.data["surface_mark"] = mark
        s.halo_update(("surface_mark",))
        mark = ps["surface_mark"]
        s.near_surface = st.has_kind_neighbour(mark, 1) & ~dirichlet
        s.backed = st.has_kind_neighbour(mark, 2)

    def pressure(self, s, g):
        """p_surf of every fluid row (used at the Dirichlet rows): the pressure l0/2 under the
        surface, -(l0/2) n.grad p^n from the last pressure field (linear fit at x*), kept
        between 0 and the hydrostatic head rho (l0/2) (g - a).(-n).  That is the hydrostatic
        head in still water, and about 0 on a surface in free fall, where the hydrostatic
        head would push the fluid down and do work on it.  A Dirichlet row with no interior
        row in its stencil (a splash, a thin sheet) is not under a resting surface: p = 0,
        so a particle with no usable stencil moves ballistically.  The first step of a run
        (no pressure field yet) takes the hydrostatic head."""
        ps, st, F = s.ps, s.st, s.F
        g_eff = g
        if s.frame is not None and len(F):
            # in an accelerating tank the surface row's half-cell head is rho (g - a).n l0/2
            g_eff = g - s.tank_acceleration(ps["x"][F])
        # the signed head, kept for the rows that bound an air pocket (physics.pockets: the
        # underside of water over a pocket lies l0/2 above its surface); p_surf clips it at 0
        s.surf_head = surface_pressure(s.rho_F, s.normal_out, g_eff, self.l0, self.offset, signed=True)
        p_surf = np.maximum(0.0, s.surf_head)
        if self.offset:
            if s.have_pressure:
                s.halo_update(("p",))
                rows = np.flatnonzero(s.dirichlet & (st.level < 2))
                lag = np.zeros(len(F))
                if len(rows):
                    st1 = Stencils(ps["x"], F[rows], s.grid, self.r_e, self.r_max, self.weight, COND_TOL,
                                   key=ps["gid"], order=1, active=ps["active"])
                    lag[rows] = -0.5 * self.l0 * np.sum(s.normal_out[rows] * st1.grad(ps["p"]), axis=1)
                p_surf = np.clip(lag, 0.0, p_surf)
            p_surf = np.where(s.backed, p_surf, 0.0)
        s.p_surf = p_surf
