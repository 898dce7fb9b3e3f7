"""Particle generation from a scene: fluid regions by phase, tank walls with wall and dummy
layers, mirror points, global ids.

All particles lie on one square lattice of spacing l0 anchored half a spacing inside the
tank polygon's lower-left bounding-box corner, so fluid and boundary particles continue one
arrangement across the wall (full stencils, n = n0 next to walls).

* Fluid: lattice points inside the tank polygon and inside a [[fluid]] region; where regions
  overlap, the later region wins.
* Boundary: lattice points outside the tank polygon within ``layers * l0`` of it; the first
  layer (distance < l0) is WALL, deeper ones DUMMY.  ``layers`` is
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
from .polygon import gap_width, nearest_boundary_point, points_in_polygon


def default_layers(scene):
    """Boundary layers: enough for the stencil (r_e) and number-density (r_n) reach of a
    fluid particle half a spacing from the wall."""
    from .physics.density import RADIUS
    r = max(scene.numerics.radius, RADIUS)
    return max(1, math.ceil(r - 0.5 - 1e-9))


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


def is_gas_region(scene, fr):
    """True for a [[fluid]] region of air: its phase is named "air", or it is compressible
    (by its own behaviour or its phase's)."""
    ph = scene.phases[scene.phase_index(fr.phase)]
    return fr.phase == "air" or (fr.behaviour or ph.behaviour) == "compressible"


def gas_regions(scene):
    """Indices of the [[fluid]] regions of air (:func:`is_gas_region`)."""
    return [k for k, fr in enumerate(scene.fluids) if is_gas_region(scene, fr)]


def air_particles(scene):
    """True when the air regions are generated as particles: ``physics.air`` is "particles",
    or "auto" (which means particles whenever the scene gives an air region).  With "pockets"
    or "none" an air region is left empty (it becomes a pocket, or atmosphere)."""
    return scene.physics.air in ("auto", "particles")


def _paint(scene, pts, inside):
    """The fluid regions painted in order onto the lattice points inside the tank (a later
    region wins): phase id (-1: no fluid), compressible flag, velocity, jitter and region
    index (-1: none) of each point.  Without air particles (:func:`air_particles`) an air
    region paints no fluid (phase -1) but still records its region index."""
    phase = np.full(len(pts), -1, np.int16)
    comp = np.zeros(len(pts), np.int8)
    vel = np.zeros((len(pts), scene.dim))
    jit = np.zeros(len(pts))
    region = np.full(len(pts), -1, np.int32)
    empty_gas = not air_particles(scene)
    for k, fr in enumerate(scene.fluids):
        m = _region_mask(pts, fr) & inside
        pid = scene.phase_index(fr.phase)
        ph = scene.phases[pid]
        beh = fr.behaviour or ph.behaviour
        if empty_gas and is_gas_region(scene, fr):
            pid = -1
            beh = "incompressible"
        phase[m] = pid
        comp[m] = 1 if beh == "compressible" else 0
        vel[m] = fr.velocity if pid >= 0 else 0.0
        jit[m] = fr.jitter if pid >= 0 else 0.0
        region[m] = k
    return phase, comp, vel, jit, region


def overlaps(scene):
    """[(k, j, n)]: fluid region k shares n lattice points inside the tank with the earlier
    region j (painting order: k is painted over j)."""
    pts = lattice(scene, 0)
    pts = pts[points_in_polygon(pts, scene.walls[0].polygon)]
    masks = [_region_mask(pts, fr) for fr in scene.fluids]
    out = []
    for k in range(len(masks)):
        for j in range(k):
            n = int(np.count_nonzero(masks[k] & masks[j]))
            if n:
                out.append((k, j, n))
    return out


def narrow_passage(scene, min_width):
    """A passage of the tank narrower than ``min_width`` (m) that connects wider parts, as
    (width, (x, y)), or None.  The lattice points inside the tank whose gap width
    (:func:`cpmpar.polygon.gap_width`) is at least ``min_width`` are grouped into connected
    parts; where there is more than one, the narrow points between them form a passage (a
    sharp corner, which is narrow only at its tip, connects nothing)."""
    from scipy import ndimage
    l0 = scene.l0
    poly = scene.walls[0].polygon
    pts = lattice(scene, 0)
    lo = np.asarray(poly).min(axis=0)
    ij = np.rint((pts - lo) / l0 - 0.5).astype(int)
    inside = points_in_polygon(pts, poly)
    w = np.full(len(pts), np.inf)
    w[inside] = gap_width(pts[inside], poly)
    shape = (ij[:, 1].max() + 1, ij[:, 0].max() + 1)
    wide = np.zeros(shape, bool)
    wide[ij[inside, 1], ij[inside, 0]] = w[inside] >= min_width
    lab, n = ndimage.label(wide)
    if n <= 1:
        return None
    narrow = np.flatnonzero(inside & (w < min_width))
    # most narrow points lie in the passage itself, whose gap width they all measure
    c = narrow[np.argmin(np.abs(w[narrow] - np.median(w[narrow])))]
    return float(w[c]), tuple(float(v) for v in pts[c])


def survey(scene):
    """What the scene's particles will hold, without generating them: a dict with
    ``regions`` (per [[fluid]] region: phase, behaviour, fluid particles), ``phases``
    (phase id -> fluid particles), ``compressible`` (compressible fluid particles),
    ``compressible_phases`` (their phase ids),
    ``empty`` (lattice cells inside the tank that no region fills: 0 for a full tank) and
    ``voids`` (:func:`voids`)."""
    pts = lattice(scene, 0)
    inside = points_in_polygon(pts, scene.walls[0].polygon)
    phase, comp, _, _, region = _paint(scene, pts, inside)
    fluid = inside & (phase >= 0)
    regions = []
    for k, fr in enumerate(scene.fluids):
        m = fluid & (region == k)
        beh = fr.behaviour or scene.phases[scene.phase_index(fr.phase)].behaviour
        regions.append({"phase": fr.phase, "behaviour": beh, "particles": int(m.sum())})
    phases = {int(p): int(np.count_nonzero(fluid & (phase == p))) for p in np.unique(phase[fluid])}
    return {"regions": regions, "phases": phases,
            "compressible": int(np.count_nonzero(fluid & (comp == 1))),
            "compressible_phases": sorted(int(p) for p in np.unique(phase[fluid & (comp == 1)])),
            "empty": int(np.count_nonzero(inside & (phase < 0))),
            "voids": _voids(scene, pts, inside, phase, region)[0]}


def voids(scene):
    """The voids of the lattice at set-up: the 4-connected groups of lattice points inside
    the tank that hold no fluid particle (air regions count as voids unless they are
    particles).  A list, largest first, of dicts: ``cells`` (lattice points), ``area``
    (cells l0^2, m^2), ``regions`` (indices of the air regions that lie in it), ``empty``
    (points of it outside every air region), ``at`` (one of its points, m), ``border`` (a
    point of it next to a compressible air particle, or None), ``vented`` (it holds a point
    of ``physics.vents``) and ``open`` (it is the atmosphere: the vented voids, or without
    vents the largest void that holds no air region)."""
    pts = lattice(scene, 0)
    inside = points_in_polygon(pts, scene.walls[0].polygon)
    phase, _, _, _, region = _paint(scene, pts, inside)
    return _voids(scene, pts, inside, phase, region)[0]


def void_of(scene, points):
    """For each point (m), the index in :func:`voids` of the void that holds the lattice
    point nearest to it, or -1 (fluid, or outside the tank)."""
    pts = lattice(scene, 0)
    inside = points_in_polygon(pts, scene.walls[0].polygon)
    phase, _, _, _, region = _paint(scene, pts, inside)
    vs, lab, ij = _voids(scene, pts, inside, phase, region)
    index = {v["_label"]: i for i, v in enumerate(vs)}
    out = []
    for p in points:
        k = int(np.argmin(np.abs(pts - np.asarray(p, float)).max(axis=1)))
        c = int(lab[ij[k, 1], ij[k, 0]]) if inside[k] else 0
        out.append(index.get(c, -1))
    return out


def _grid_of(scene, pts):
    l0 = scene.l0
    lo = np.asarray(scene.walls[0].polygon).min(axis=0)
    ij = np.rint((pts - lo) / l0 - 0.5).astype(int)
    ij -= ij.min(axis=0)
    return ij, (ij[:, 1].max() + 1, ij[:, 0].max() + 1)


def _voids(scene, pts, inside, phase, region):
    from scipy import ndimage
    ij, shape = _grid_of(scene, pts)
    void = np.zeros(shape, bool)
    sel = inside & (phase < 0)
    void[ij[sel, 1], ij[sel, 0]] = True
    lab, n = ndimage.label(void)
    if n == 0:
        return [], lab, ij
    reg = np.full(shape, -1, np.int32)
    reg[ij[:, 1], ij[:, 0]] = region
    # a compressible fluid point next to a void point (4-neighbours)
    comp_air = np.zeros(shape, bool)
    cp = inside & (phase >= 0)
    if air_particles(scene):
        for k in gas_regions(scene):
            fr = scene.fluids[k]
            ph = scene.phases[scene.phase_index(fr.phase)]
            if (fr.behaviour or ph.behaviour) == "compressible":
                m = cp & (region == k)
                comp_air[ij[m, 1], ij[m, 0]] = True
    nb = np.zeros(shape, bool)
    nb[1:, :] |= comp_air[:-1, :]
    nb[:-1, :] |= comp_air[1:, :]
    nb[:, 1:] |= comp_air[:, :-1]
    nb[:, :-1] |= comp_air[:, 1:]
    lo = np.asarray(scene.walls[0].polygon).min(axis=0)
    vent_cells = []
    for p in (scene.physics.vents or ()):
        k = int(np.argmin(np.abs(pts - np.asarray(p, float)).max(axis=1)))
        vent_cells.append((ij[k, 1], ij[k, 0]))
    out = []
    gas = set(gas_regions(scene))
    for c in range(1, n + 1):
        m = lab == c
        js, is_ = np.nonzero(m)
        regs = sorted(int(r) for r in np.unique(reg[m]) if r >= 0 and int(r) in gas)
        empty = int(np.count_nonzero(m & ~np.isin(reg, list(gas)))) if gas else int(m.sum())
        b = np.flatnonzero((m & nb).ravel())
        border = None
        if len(b):
            bj, bi = np.unravel_index(b[0], shape)
            border = tuple(float(v) for v in lo + (np.array([bi, bj]) + 0.5) * scene.l0)
        at = tuple(float(v) for v in lo + (np.array([is_[0], js[0]]) + 0.5) * scene.l0)
        vented = bool(vent_cells) and any(m[j, i] for j, i in vent_cells)
        out.append({"cells": int(m.sum()), "area": float(m.sum() * scene.l0 ** 2),
                    "regions": regs, "empty": empty, "at": at, "border": border,
                    "vented": vented, "_label": c})
    out.sort(key=lambda v: (-v["cells"], v["at"][1], v["at"][0]))
    # the atmosphere: the vented voids, or else the largest void without an air region
    if scene.physics.vents:
        for v in out:
            v["open"] = v["vented"]
    else:
        first = True
        for v in out:
            v["open"] = first and not v["regions"]
            first = first and bool(v["regions"])
    return out, lab, ij


def generate(scene):
    """All particles of the scene in the tank frame, as a dict of persistent field arrays.

    Returns arrays ordered by global id (fluid and boundary interleaved in lattice order).
    Positions are in the tank frame; :mod:`cpmpar.physics.motion` places them at t = 0.
    """
    l0 = scene.l0
    layers = default_layers(scene)
    poly = scene.walls[0].polygon
    pts = lattice(scene, layers)
    inside = points_in_polygon(pts, poly)
    foot, dist = nearest_boundary_point(pts, poly)

    phase, comp, vel, jit, _ = _paint(scene, pts, inside)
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
