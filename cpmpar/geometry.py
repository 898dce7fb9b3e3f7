"""Particle generation from a scene: fluid regions by phase, tank walls with wall and dummy
layers, mirror points, global ids.

All particles lie on one square lattice of spacing l0 anchored half a spacing inside the
tank polygon's lower-left bounding-box corner, so fluid and boundary particles continue one
arrangement across the wall (full stencils, n = n0 next to walls).

* Fluid: lattice points inside the tank polygon and inside a [[fluid]] region; where regions
  overlap, the later region wins.
* Boundary: lattice points outside the tank polygon within ``layers * l0`` of it; the first
  layer (distance < l0) is WALL, deeper ones DUMMY.  ``layers`` defaults to
  ceil(max(r_e, r_n)/l0 - 1/2), the depth a fluid stencil half a spacing from the wall reaches.
* Each boundary particle stores, in the tank frame, its position ``xt``, its mirror point
  ``mt`` = 2 x_w - x_b through the nearest boundary point x_w (edge foot or vertex), and the
  inward normal ``nt``.
* Global ids follow the lattice order (row by row), so they are the same whatever the rank
  count: every rank generates the same list and keeps its own share.

Pure numpy, no MPI.
"""
import math

import numpy as np

from .particles import DUMMY, FLUID, WALL


def default_layers(scene):
    n = scene.numerics
    r = max(n.radius, n.density_radius)
    return n.dummy_layers or max(1, math.ceil(r - 0.5 - 1e-9))


def points_in_polygon(pts, poly):
    """Vectorised even-odd test, (N,) bool."""
    x = pts[:, 0]
    y = pts[:, 1]
    inside = np.zeros(len(pts), bool)
    n = len(poly)
    for a in range(n):
        x1, y1 = poly[a]
        x2, y2 = poly[(a + 1) % n]
        if y1 == y2:
            continue
        cond = (y1 > y) != (y2 > y)
        xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= cond & (xc > x)
    return inside


def nearest_boundary_point(pts, poly):
    """Nearest point on the polygon boundary and its distance, for each point."""
    best = np.full(len(pts), np.inf)
    foot = np.zeros_like(pts)
    n = len(poly)
    for a in range(n):
        p1 = np.asarray(poly[a], float)
        p2 = np.asarray(poly[(a + 1) % n], float)
        d = p2 - p1
        L2 = float(d @ d)
        t = np.clip(((pts - p1) @ d) / L2, 0.0, 1.0)
        f = p1 + t[:, None] * d
        dist = np.linalg.norm(pts - f, axis=1)
        upd = dist < best - 1e-14
        best[upd] = dist[upd]
        foot[upd] = f[upd]
    return foot, best


def lattice(scene, layers):
    """Lattice points covering the tank's bounding box plus ``layers`` rings (row order)."""
    l0 = scene.l0
    poly = np.asarray(scene.walls[0].polygon)
    lo = poly.min(axis=0)
    hi = poly.max(axis=0)
    nx0 = -layers
    nx1 = int(math.ceil((hi[0] - lo[0]) / l0 - 1e-9)) + layers
    ny0 = -layers
    ny1 = int(math.ceil((hi[1] - lo[1]) / l0 - 1e-9)) + layers
    I, J = np.meshgrid(np.arange(nx0, nx1), np.arange(ny0, ny1), indexing="xy")
    pts = np.stack([lo[0] + (I.ravel() + 0.5) * l0, lo[1] + (J.ravel() + 0.5) * l0], axis=1)
    return pts


def _region_mask(pts, fr):
    if fr.box is not None:
        (x0, y0), (x1, y1) = fr.box
        return (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    return points_in_polygon(pts, fr.polygon)


def _stretch_columns(pts, fr):
    """Map the flat box onto the perturbed one: each column is stretched so that its top
    follows y1 + A cos(mode pi (x - x0)/(x1 - x0)).  A perturbation smaller than l0 is then
    still represented (the lattice alone would round it away)."""
    (x0, y0), (x1, y1) = fr.box
    eta = fr.surface_amplitude * np.cos(fr.surface_mode * np.pi * (pts[:, 0] - x0) / (x1 - x0))
    out = pts.copy()
    out[:, 1] = y0 + (pts[:, 1] - y0) * (y1 - y0 + eta) / (y1 - y0)
    return out


def generate(scene):
    """All particles of the scene in the tank frame, as a dict of persistent field arrays.

    Returns arrays ordered by global id (fluid and boundary interleaved in lattice order).
    Positions are in the tank frame; :mod:`cpmpar.physics.motion` places them at t = 0.
    """
    l0 = scene.l0
    dim = scene.dim
    layers = default_layers(scene)
    poly = scene.walls[0].polygon
    pts = lattice(scene, layers)
    inside = points_in_polygon(pts, poly)
    foot, dist = nearest_boundary_point(pts, poly)

    phase = np.full(len(pts), -1, np.int16)
    comp = np.zeros(len(pts), np.int8)
    vel = np.zeros((len(pts), dim))
    jit = np.zeros(len(pts))
    for fr in scene.fluids:
        m = _region_mask(pts, fr) & inside
        pid = scene.phase_index(fr.phase)
        ph = scene.phases[pid]
        beh = fr.behaviour or ph.behaviour
        phase[m] = pid
        comp[m] = 1 if beh == "compressible" else 0
        vel[m] = fr.velocity
        jit[m] = fr.jitter
    fluid = inside & (phase >= 0)
    stretched = pts.copy()
    for fr in scene.fluids:
        if fr.box is not None and fr.surface_amplitude:
            m = fluid & _region_mask(pts, fr)
            stretched[m] = _stretch_columns(pts[m], fr)
    bnd = (~inside) & (dist < layers * l0 - 1e-9 * l0)
    keep = fluid | bnd
    pts, foot, dist, phase, comp, vel, fluid, jit, stretched = (
        a[keep] for a in (pts, foot, dist, phase, comp, vel, fluid, jit, stretched))
    n = len(pts)
    pts = np.where(fluid[:, None], stretched, pts)
    if np.any(jit > 0):  # reproducible: depends on the lattice only, not on the rank count
        rng = np.random.default_rng(12345)
        pts = pts + (jit * l0)[:, None] * rng.uniform(-1.0, 1.0, pts.shape)
    kind = np.where(fluid, FLUID, np.where(dist < l0 - 1e-9 * l0, WALL, DUMMY)).astype(np.int8)
    bmask = kind != FLUID
    mt = np.zeros_like(pts)
    nt = np.zeros_like(pts)
    mt[bmask] = 2 * foot[bmask] - pts[bmask]
    dvec = mt[bmask] - pts[bmask]
    dn = np.linalg.norm(dvec, axis=1)
    nt[bmask] = dvec / np.where(dn > 0, dn, 1.0)[:, None]
    phase = np.where(fluid, phase, 0).astype(np.int8)

    # densities and initial gauge pressure
    rho = np.zeros(n)
    p = np.zeros(n)
    p_atm = scene.physics.p_atm
    for pid, ph in enumerate(scene.phases):
        m = (phase == pid) & fluid
        rho[m] = ph.density
        mc = m & (comp == 1)
        if np.any(mc):
            p0 = ph.p0 if ph.p0 is not None else p_atm
            rho[mc] = ph.density * (p0 / p_atm) ** (1.0 / ph.gamma)
            p[mc] = p0 - p_atm
    rho[bmask] = scene.phases[0].density
    wall = np.where(bmask, 0, -1).astype(np.int16)
    return {
        "gid": np.arange(n, dtype=np.int64),
        "x": pts.copy(), "u": vel, "p": p, "rho": rho, "phase": phase, "kind": kind,
        "comp": comp, "wall": wall, "xt": pts.copy(), "mt": mt, "nt": nt,
    }


def counts(arrays, scene):
    """{'<phase>': n fluid particles (every phase), 'wall': n, 'dummy': n}."""
    out = {}
    k = arrays["kind"]
    for pid, ph in enumerate(scene.phases):
        out[ph.name] = int(np.count_nonzero((k == FLUID) & (arrays["phase"] == pid)))
    out["wall"] = int(np.count_nonzero(k == WALL))
    out["dummy"] = int(np.count_nonzero(k == DUMMY))
    return out
