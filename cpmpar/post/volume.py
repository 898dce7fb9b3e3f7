"""Fluid volume and mechanical energy of a particle state (serial, no MPI).

A particle method with fixed particle masses conserves mass exactly, but not volume: the
pressure equation keeps the particles at the reference spacing only as well as its source
term does.  :func:`interior_cell_area` measures that spacing: the mean Voronoi cell area of
the particles whose cell is closed and compact (the interior; a free-surface particle's cell
reaches far out), relative to l0^2.  A lattice at spacing l0 gives exactly 1, and so does any
disordered arrangement of the same number density, since the cells tile the fluid.
"""
import numpy as np


def interior_cell_area(x, l0, reach=1.0):
    """Mean Voronoi cell area of the interior particles of a 2-D state, in units of l0^2.

    x : (N, 2) positions, m.  A cell counts as interior when it is closed and all its vertices
    lie within ``reach`` * l0 of its particle (a square lattice cell's lie at 0.71 l0).
    Returns ``(mean area / l0^2, number of interior cells)``; ``(nan, 0)`` without any.
    """
    from scipy.spatial import Voronoi
    x = np.asarray(x, float)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"interior_cell_area: needs 2-D positions (N, 2), got shape {x.shape}")
    if len(x) < 4:
        return float("nan"), 0
    vor = Voronoi(x)
    areas = []
    for i, r in enumerate(vor.point_region):
        reg = vor.regions[r]
        if not reg or -1 in reg:
            continue
        P = vor.vertices[reg]
        if np.max(np.hypot(P[:, 0] - x[i, 0], P[:, 1] - x[i, 1])) > reach * l0:
            continue
        areas.append(0.5 * abs(np.dot(P[:, 0], np.roll(P[:, 1], 1))
                               - np.dot(P[:, 1], np.roll(P[:, 0], 1))))
    if not areas:
        return float("nan"), 0
    return float(np.mean(areas) / l0 ** 2), len(areas)


def mechanical_energy(x, u, gravity, mass=1.0):
    """Kinetic plus potential energy, sum_i m (|u_i|^2 / 2 - g . x_i), J (per unit width in
    2-D when ``mass`` is per unit width).  ``gravity`` is the vector g, m/s^2."""
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    return float(mass * (0.5 * np.sum(u * u) - np.sum(x @ np.asarray(gravity, float))))
