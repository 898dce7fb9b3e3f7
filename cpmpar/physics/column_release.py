"""Potential-flow acceleration of a liquid column released from rest (the dam break at
t = 0+), a reference for the pressure equation of a violent free-surface flow.

At release the velocity is zero, so the pressure solves Laplace's equation in the column
(the incompressible PPE with no source), with p = 0 on the free top and face, dp/dx = 0 on
the back wall and dp/dy = -rho g on the floor.  The acceleration is a = -grad p / rho + g.
Near the toe (the foot of the face) it is singular, a_x ~ (2 g / pi) ln(1/y) for a tall
column, so the front starts ever faster as the resolution near the floor grows.

:func:`column_release_acceleration` solves this by 5-point finite differences on square cells
(nx = 100 across the width reproduces nx = 400 to 0.2 % at the toe particle of l0 = a/20).
"""
import numpy as np


def column_release_acceleration(a, H, nx=100, rho=1000.0, g=9.81):
    """Reference acceleration of a column of width ``a`` and height ``H`` (m; back wall at
    x = 0, floor at y = 0) at release.

    Returns a function ``acc(points)`` giving the acceleration at (N, 2) points inside the
    column in units of g: (a_x, a_y) / g.  The gradient is central over one cell, one-sided
    at the column's edges.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl
    from scipy.interpolate import RegularGridInterpolator
    if not (a > 0 and H > 0 and nx >= 4):
        raise ValueError(f"column_release_acceleration: need a > 0, H > 0, nx >= 4 "
                         f"(got a={a}, H={H}, nx={nx})")
    h = a / nx
    ny = int(round(H / h))
    I, J = np.meshgrid(np.arange(nx), np.arange(ny))
    I, J = I.ravel(), J.ravel()
    k = J * nx + I
    rows, cols, vals = [], [], []
    diag = np.zeros(len(k))
    b = np.zeros(len(k))
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        ii, jj = I + di, J + dj
        inside = (ii >= 0) & (jj >= 0) & (ii < nx) & (jj < ny)
        rows.append(k[inside])
        cols.append((jj * nx + ii)[inside])
        vals.append(np.ones(int(inside.sum())))
        diag[inside] -= 1.0
        diag[(ii >= nx) | (jj >= ny)] -= 2.0      # p = 0 half a cell beyond the free surfaces
        b[jj < 0] -= rho * g * h                  # floor: the ghost is p + rho g h
        # (ii < 0: the back wall's ghost equals the cell, no term)
    A = sp.csr_matrix((np.concatenate(vals + [diag]), (np.concatenate(rows + [k]),
                                                       np.concatenate(cols + [k]))),
                      shape=(len(k), len(k)))
    p = spl.spsolve(A.tocsc(), b).reshape(ny, nx)
    P = RegularGridInterpolator(((np.arange(ny) + 0.5) * h, (np.arange(nx) + 0.5) * h), p,
                                bounds_error=False, fill_value=None)

    def acc(points):
        xy = np.atleast_2d(np.asarray(points, float))
        e = 0.5 * h
        x0, x1 = np.maximum(xy[:, 0] - e, 0.0), np.minimum(xy[:, 0] + e, a)
        y0, y1 = np.maximum(xy[:, 1] - e, 0.0), np.minimum(xy[:, 1] + e, H)
        px = (P(np.c_[xy[:, 1], x1]) - P(np.c_[xy[:, 1], x0])) / (x1 - x0)
        py = (P(np.c_[y1, xy[:, 0]]) - P(np.c_[y0, xy[:, 0]])) / (y1 - y0)
        return np.c_[-px / (rho * g), -py / (rho * g) - 1.0]
    return acc
