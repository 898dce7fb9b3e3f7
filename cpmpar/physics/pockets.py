"""Air pockets without air particles: the voids that water and walls enclose, each a gas with
its own mass whose pressure follows the polytropic law from its measured volume.

The grid.  A cell grid of spacing h = ``CELL`` l0 = l0/2 covers the tank polygon's bounding
box in the tank frame; a cell belongs to the tank when its centre lies inside the polygon
(cell area h^2: exact for a tank whose edges lie on cell edges, as every shipped scene's).
Every fluid particle stands for the square of side l0 centred on it (its share of the
water, the same square the lattice starts from), and deposits the exact area of that square
on each cell it overlaps.  The deposit is fixed point: the square's edges are rounded to
1/``QUANT`` = 1/2048 of a cell, so a cell's water is an integer number of h^2 / QUANT^2 and the sum
over particles (and over MPI ranks) is exact: the grid, and everything below, is the same
bit for bit on any rank count.  A cell's water fraction f = water / h^2 moves continuously
with the particles.

Voids.  A tank cell with f < ``VOID_FRACTION`` = 1/2 is void; voids are the 4-connected
groups of void cells (so water touching diagonally closes a void).  The volume of a void
(m^2 per unit width, the scene is 2D) is the uncovered area h^2 max(0, 1 - f) summed over
its cells and over the water cells next to it (8-neighbours; a water cell next to several
voids counts for the first in scan order).  Counting that band makes the volume
continuous as a cell turns from void to water at the surface: a cell leaves the sum only
when it is a full cell away from the void.

Which void is the atmosphere.  At set-up, a void that holds an air region of the scene is
that region's pocket (at the phase's p0).  With ``physics.vents`` given, every void that
holds a vent point (in the tank frame) is atmosphere, at set-up and at every step.  Without
vents, the largest void at set-up that holds no air region is the atmosphere (a closed
tank polygon whose air space is not air particles is vented by convention), and in the run
the atmosphere is the void that overlaps the last step's atmosphere most.  Any other void
at set-up above the size below is a pocket at p_atm.

Pockets.  A closed void is a pocket when its volume is at least ``FORM_AREA`` l0^2 (10 l0^2)
and it contains a ``CORE`` x ``CORE`` block of void cells (3 x 3: 1.5 l0 across), so a gap
between particles is not a pocket.  A new pocket must also be sealed by dense water: the
voids of the looser threshold ``SEAL_FRACTION`` = 0.75 (cells less than 75 % full) must not
connect it to the atmosphere, so spray and porous films, whose gaps are smaller than a
cell, do not close a pocket (disordered bulk water after the connected tank's impact has
14-18 % of its cells below 0.75, far from a connected path, and 38-44 % below 0.9).  With
6 l0^2, a 2 x 2 block and no seal, the connected tank's spray at the top of its left tank
made pockets of 6-9 l0^2 that lived a few ms and swung by -12 to +30 kPa, and the plunging
dam break's spray made dozens that collapsed its time step.  A new pocket must be
closed at a finer resolution too: the grid's half-full threshold rounds the water's
outline by up to half a cell (l0/4), so at h = l0/2 alone a void closes several steps before
the water's squares meet (14-15 steps early in scenes/cup_filling.toml).  Each candidate is
checked on a finer grid, ``REFINE`` x ``REFINE`` cells per cell (h_f = l0/32; fewer, down
to 2, where the window would exceed ``FINE_CELLS``), over the box of its cells and the
atmosphere's (and ``MARGIN`` cells beyond), with the same deposit and threshold: while a fine void joins it to the
atmosphere's cells, it is atmosphere.  The fine grid rounds the outline by at most l0/64, less than one step's advance
of the water in the shipped scenes.  Once formed, a pocket vents
only when its void (at 1/2) reaches the atmosphere, and lives on down to ``KEEP_AREA``
l0^2 (4 l0^2); below that it has collapsed and its gas is dropped.  Each pocket holds a gas
mass m (kg per m of width) of one phase (gamma, and rho_a, its density at p_atm), and

    p = p_atm (m / (rho_a V))^gamma        (Pa absolute; = p0 (V0/V)^gamma for m = rho0 V0)

Tracking, from one step to the next by the overlap of the void cells with the last step's
cells of each pocket and of the atmosphere:

* each last-step pocket shares its mass among the pockets (and the atmosphere) it overlaps,
  in proportion to the part of their volume it overlaps (a split shares by volume, so the
  pieces keep the pressure);
* a pocket's mass is the sum of the shares it receives (a merge adds the masses), plus
  rho_a times the part of its volume that was atmosphere (a pocket cut off from the
  atmosphere starts at p_atm, the pressure of the void it split from); a void that was
  neither (water before) starts at p_atm too;
* a pocket keeps its id in the piece that takes most of its mass; a piece with no heir gets
  a new id ("split"); a pocket whose mass goes to another's heir has "merged"; one whose
  mass goes to the atmosphere has "vented"; one with no piece left has "collapsed".

Each event is reported with its time, the pocket's volume and pressure
(:attr:`AirPockets.events`).

The pressure acts through the free-surface rows: every Dirichlet row of the free-surface
model whose outward normal points into a pocket (the first pocket or atmosphere cell at
0.5, 1 and 1.5 l0 along it; else the nearest such cell within ``REACH`` l0) gets the
pocket's gauge pressure plus the half-spacing head rho (l0/2) (g - a).(-n) of the
free-surface model, here not clipped at 0: a row on the underside of water over a pocket
lies l0/2 above the surface, at p_pocket - rho g l0/2.  The atmosphere's surface stays at p_atm.  The
pressure is uniform in a pocket (the air's own hydrostatic head, rho_a g H, is left out:
4.6 Pa over the connected tank's 0.39 m).

The voids are found, measured and remembered as runs of void cells along the grid's rows
(union-find over overlapping runs of neighbouring rows), each run with its owner code, so
the work beyond one pass over the grid grows with the number of runs, not of cells.

No MPI, no files: the stepper deposits each rank's particles (:meth:`AirPockets.deposit`),
sums the grids over the ranks (only the box that holds every rank's deposit, since the rest
is zero: :meth:`AirPockets.dirty_box`, :meth:`AirPockets.include`), and hands every rank the
same grid.
"""
import math

import numpy as np
from numba import njit

CELL = 0.5            # grid spacing h / l0
QUANT = 2048          # a cell edge in fixed-point quanta; a full cell holds QUANT^2 = 2^22
                      # (int32 grid: room for 500 cells of water piled in one)
FULL = QUANT * QUANT
VOID_FRACTION = 0.5   # a cell whose water fraction is below this is void
SEAL_FRACTION = 0.75  # a new pocket is sealed off the atmosphere by cells at least this full
FORM_AREA = 10.0      # smallest new pocket, l0^2
KEEP_AREA = 4.0       # a tracked pocket smaller than this has collapsed, l0^2
CORE = 3              # a new pocket holds a CORE x CORE block of its cells (1.5 l0 across)
REFINE = 16           # fine cells per cell edge in a new pocket's closing check (h_f = l0/32)
FINE_CELLS = 1 << 22  # most fine cells in one check's window (REFINE halves until it fits)
MARGIN = 2            # cells beyond those boxes in the window (a fine void dips into water cells)
SAMPLE = (0.5, 1.0, 1.5)   # l0 along a surface row's outward normal
REACH = 1.5           # l0: else the nearest pocket or atmosphere cell within this

# owner codes of the cells (the tracking's memory): pocket id k (>= 1) is code k + 1
WATER, SMALL, OPEN = -1, 0, 1

_NB8 = np.array([[-1, 0], [1, 0], [0, -1], [0, 1], [-1, -1], [-1, 1], [1, -1], [1, 1]], np.int64)


# ---------------------------------------------------------------------------------------
# kernels
@njit(cache=True)
def _finite_bounds(xt):
    """(min, max) over the rows of ``xt`` (n, 2) with finite coordinates, and their count."""
    lo = np.full(2, np.inf)
    hi = np.full(2, -np.inf)
    n = 0
    for p in range(xt.shape[0]):
        a = xt[p, 0]
        b = xt[p, 1]
        if np.isfinite(a) and np.isfinite(b):
            lo[0] = min(lo[0], a)
            lo[1] = min(lo[1], b)
            hi[0] = max(hi[0], a)
            hi[1] = max(hi[1], b)
            n += 1
    return lo, hi, n


@njit(cache=True)
def _deposit(xt, lo0, lo1, inv_h, width_q, nx, ny, out):
    """Add each particle's square (side width_q quanta, centred on it) to ``out``
    (ny, nx), int32 quanta^2."""
    Q = QUANT
    half = width_q // 2
    for p in range(xt.shape[0]):
        fx = (xt[p, 0] - lo0) * inv_h
        fy = (xt[p, 1] - lo1) * inv_h
        if not (np.isfinite(fx) and np.isfinite(fy)):
            continue
        if fx < -2.0 or fy < -2.0 or fx > nx + 2.0 or fy > ny + 2.0:
            continue
        X0 = int(np.floor(fx * Q + 0.5)) - half
        Y0 = int(np.floor(fy * Q + 0.5)) - half
        X1 = X0 + width_q
        Y1 = Y0 + width_q
        i0 = max(X0 // Q, 0)
        i1 = min((X1 - 1) // Q, nx - 1)
        j0 = max(Y0 // Q, 0)
        j1 = min((Y1 - 1) // Q, ny - 1)
        for j in range(j0, j1 + 1):
            oy = min(Y1, (j + 1) * Q) - max(Y0, j * Q)
            if oy <= 0:
                continue
            for i in range(i0, i1 + 1):
                ox = min(X1, (i + 1) * Q) - max(X0, i * Q)
                if ox > 0:
                    out[j, i] += ox * oy


@njit(cache=True)
def _label(void):
    """4-connected components of ``void`` (ny, nx), numbered 1.. in scan order."""
    ny, nx = void.shape
    comp = np.zeros((ny, nx), np.int32)
    stack = np.empty(ny * nx, np.int64)
    n = 0
    for j in range(ny):
        for i in range(nx):
            if void[j, i] and comp[j, i] == 0:
                n += 1
                comp[j, i] = n
                stack[0] = j * nx + i
                top = 1
                while top > 0:
                    top -= 1
                    c = stack[top]
                    cj = c // nx
                    ci = c - cj * nx
                    if cj > 0 and void[cj - 1, ci] and comp[cj - 1, ci] == 0:
                        comp[cj - 1, ci] = n
                        stack[top] = c - nx
                        top += 1
                    if cj < ny - 1 and void[cj + 1, ci] and comp[cj + 1, ci] == 0:
                        comp[cj + 1, ci] = n
                        stack[top] = c + nx
                        top += 1
                    if ci > 0 and void[cj, ci - 1] and comp[cj, ci - 1] == 0:
                        comp[cj, ci - 1] = n
                        stack[top] = c - 1
                        top += 1
                    if ci < nx - 1 and void[cj, ci + 1] and comp[cj, ci + 1] == 0:
                        comp[cj, ci + 1] = n
                        stack[top] = c + 1
                        top += 1
    return comp, n


@njit(cache=True)
def _measure(comp, n, water, inside, nb):
    """Per component 1..n: uncovered area in quanta^2 (its cells and the water band next to
    it), cell count, and whether it holds a 3 x 3 block of its cells (the plain reference of
    :func:`_analyse`)."""
    ny, nx = comp.shape
    vol = np.zeros(n + 1, np.int64)
    cells = np.zeros(n + 1, np.int64)
    core = np.zeros(n + 1, np.bool_)
    for j in range(ny):
        for i in range(nx):
            if not inside[j, i]:
                continue
            w = water[j, i]
            free = FULL - w if w < FULL else 0
            k = comp[j, i]
            if k > 0:
                vol[k] += free
                cells[k] += 1
                if not core[k] and j + 2 < ny and i + 2 < nx:
                    full = True
                    for dj in range(3):
                        for di in range(3):
                            if comp[j + dj, i + di] != k:
                                full = False
                    if full:
                        core[k] = True
            elif free > 0:
                for t in range(nb.shape[0]):
                    jj = j + nb[t, 0]
                    ii = i + nb[t, 1]
                    if 0 <= jj < ny and 0 <= ii < nx and comp[jj, ii] > 0:
                        vol[comp[jj, ii]] += free
                        break
    return vol, cells, core


@njit(cache=True)
def _run_code(row_first, r0, r1, code, j, i):
    """The code of cell (j, i) in a coded run set (the runs of row j are
    row_first[j]:row_first[j + 1], sorted): the code of the run that holds it, else WATER."""
    for r in range(row_first[j], row_first[j + 1]):
        if i < r0[r]:
            break
        if i < r1[r]:
            return code[r]
    return WATER


@njit(cache=True)
def _sample(pts, base, row_first, r0, r1, code, ny, nx, lo0, lo1, inv_h, reach):
    """Owner code seen by each row: the first pocket or atmosphere cell (code >= OPEN) at the
    sample points ``pts`` (m, S, 2) along its normal, else the nearest such cell centre
    within ``reach`` (m) of ``base`` (m, 2); WATER when none.  The cells' codes are the
    coded runs (row_first, r0, r1, code)."""
    m = pts.shape[0]
    out = np.full(m, WATER, np.int32)
    h = 1.0 / inv_h
    rc = int(np.ceil(reach * inv_h))
    for r in range(m):
        found = WATER
        for s in range(pts.shape[1]):
            fi = (pts[r, s, 0] - lo0) * inv_h
            fj = (pts[r, s, 1] - lo1) * inv_h
            if not (np.isfinite(fi) and np.isfinite(fj)):
                continue
            i = int(np.floor(fi))
            j = int(np.floor(fj))
            if 0 <= i < nx and 0 <= j < ny:
                o = _run_code(row_first, r0, r1, code, j, i)
                if o >= OPEN:
                    found = o
                    break
        if found == WATER:
            fi = (base[r, 0] - lo0) * inv_h
            fj = (base[r, 1] - lo1) * inv_h
            if np.isfinite(fi) and np.isfinite(fj):
                i0 = int(np.floor(fi))
                j0 = int(np.floor(fj))
                best = reach * reach
                for j in range(max(j0 - rc, 0), min(j0 + rc + 1, ny)):
                    for i in range(max(i0 - rc, 0), min(i0 + rc + 1, nx)):
                        o = _run_code(row_first, r0, r1, code, j, i)
                        if o >= OPEN:
                            dx = lo0 + (i + 0.5) * h - base[r, 0]
                            dy = lo1 + (j + 0.5) * h - base[r, 1]
                            d2 = dx * dx + dy * dy
                            if d2 <= best:
                                if d2 < best or found == WATER or o < found:
                                    found = o
                                best = d2
        out[r] = found
    return out


@njit(cache=True)
def _find(parent, a):
    r = a
    while parent[r] != r:
        r = parent[r]
    while parent[a] != r:
        nxt = parent[a]
        parent[a] = r
        a = nxt
    return r


@njit(cache=True)
def _runs(water, inside, half, rj, r0, r1, row_first):
    """The runs [r0, r1) of void cells (inside, water < ``half``) of each row, in scan order,
    written into the buffers rj, r0, r1 (capacity ny (nx // 2 + 1)) and row_first (ny + 2;
    the runs of row j are row_first[j]:row_first[j + 1]), and their 4-connected components
    numbered 1..n in scan order.  Returns (number of runs, label per run, n)."""
    ny, nx = water.shape
    nr = 0
    for j in range(ny):
        row_first[j] = nr
        prev_void = False
        for i in range(nx):
            v = inside[j, i] and water[j, i] < half
            if v and not prev_void:
                rj[nr] = j
                r0[nr] = i
                nr += 1
            elif prev_void and not v:
                r1[nr - 1] = i
            prev_void = v
        if prev_void:
            r1[nr - 1] = nx
    row_first[ny] = nr
    row_first[ny + 1] = nr
    parent = np.arange(nr)
    for j in range(1, ny):
        a, ae = row_first[j - 1], row_first[j]
        b, be = row_first[j], row_first[j + 1]
        while a < ae and b < be:
            if r0[a] < r1[b] and r0[b] < r1[a]:
                ra = _find(parent, a)
                rb = _find(parent, b)
                if ra != rb:
                    if ra < rb:
                        parent[rb] = ra
                    else:
                        parent[ra] = rb
            if r1[a] < r1[b]:
                a += 1
            else:
                b += 1
    lab = np.zeros(nr, np.int32)
    rootlab = np.zeros(nr, np.int32)
    n = 0
    for r in range(nr):
        q = _find(parent, r)
        if rootlab[q] == 0:
            n += 1
            rootlab[q] = n
        lab[r] = rootlab[q]
    return nr, lab, n


@njit(cache=True)
def _codes_at(row_first, r0, r1, code, cells):
    """The code of each cell (j, i) of ``cells`` in a coded run set, 0 where it is WATER."""
    out = np.zeros(cells.shape[0], np.int32)
    for q in range(cells.shape[0]):
        c = _run_code(row_first, r0, r1, code, cells[q, 0], cells[q, 1])
        out[q] = c if c > 0 else 0
    return out


@njit(cache=True)
def _labels_at(water, inside, half, cells, rj, r0, r1, row_first):
    """The component (as :func:`_runs` numbers them) of each cell (j, i) in ``cells``; 0
    where the cell is not void."""
    nr, lab, n = _runs(water, inside, half, rj, r0, r1, row_first)
    return _codes_at(row_first, r0, r1, lab, cells)


@njit(cache=True)
def _analyse(water, inside, half, p_row_first, p_r0, p_r1, p_code, M, band, rj, r0, r1, row_first):
    """One pass over the grid by runs of void cells (the step's kernel; :func:`_label` and
    :func:`_measure` are its plain reference): the void cells (inside, water < ``half``)
    as runs (:func:`_runs`, into the buffers), their components, and per component the
    uncovered area in quanta^2 (its cells and the water band next to it), cell count,
    CORE x CORE core flag, the table of the cells it shares with the previous step's coded
    runs (p_row_first, p_r0, p_r1, p_code) by code (>= OPEN, < M), and its first cell (j, i)
    in scan order.  ``band`` (ny, nx) is a work array.  Returns (nr, lab, n, vol, cells,
    core, table, first)."""
    ny, nx = water.shape
    nr, lab, n = _runs(water, inside, half, rj, r0, r1, row_first)
    first = np.full((n + 1, 2), -1, np.int64)
    for r in range(nr - 1, -1, -1):
        first[lab[r], 0] = rj[r]
        first[lab[r], 1] = r0[r]
    band[:, :] = False
    vol = np.zeros(n + 1, np.int64)
    cells = np.zeros(n + 1, np.int64)
    core = np.zeros(n + 1, np.bool_)
    table = np.zeros((n + 1, M), np.int64)
    for r in range(nr):
        k = lab[r]
        # the slice's sum vectorises (an element loop here took half of the analysis)
        w = water[rj[r], r0[r]:r1[r]].sum()
        vol[k] += FULL * (r1[r] - r0[r]) - w
        cells[k] += r1[r] - r0[r]
    # the cells shared with the previous step's runs, row by row
    for j in range(ny):
        a, ae = row_first[j], row_first[j + 1]
        b, be = p_row_first[j], p_row_first[j + 1]
        while a < ae and b < be:
            ov = min(r1[a], p_r1[b]) - max(r0[a], p_r0[b])
            if ov > 0:
                o = p_code[b]
                if o >= OPEN and o < M:
                    table[lab[a], o] += ov
            if r1[a] < p_r1[b]:
                a += 1
            else:
                b += 1
    # a CORE x CORE block (CORE = 3): runs of one component in rows j, j + 1, j + 2 whose
    # column ranges share CORE columns
    for j in range(ny - 2):
        for a in range(row_first[j], row_first[j + 1]):
            if core[lab[a]] or r1[a] - r0[a] < CORE:
                continue
            for b in range(row_first[j + 1], row_first[j + 2]):
                lo1 = max(r0[a], r0[b])
                hi1 = min(r1[a], r1[b])
                if hi1 - lo1 < CORE:
                    continue
                for c in range(row_first[j + 2], row_first[j + 3]):
                    if min(hi1, r1[c]) - max(lo1, r0[c]) >= CORE:
                        core[lab[a]] = True
                        break
                if core[lab[a]]:
                    break
    # the water band: inside, non-void cells next to a void (8-neighbours), each counted
    # once, for the void of the first run (scan order) that reaches it: the gaps between
    # the runs of rows j - 1, j, j + 1 within [r0 - 1, r1 + 1)
    for r in range(nr):
        k = lab[r]
        j = rj[r]
        lo_i = max(r0[r] - 1, 0)
        hi_i = min(r1[r] + 1, nx)
        for jj in range(max(j - 1, 0), min(j + 2, ny)):
            c = lo_i
            q = row_first[jj]
            qe = row_first[jj + 1]
            while c < hi_i:
                while q < qe and r1[q] <= c:
                    q += 1
                if q < qe and r0[q] <= c:
                    c = r1[q]
                    continue
                stop = hi_i if q >= qe else min(hi_i, r0[q])
                for ii in range(c, stop):
                    if inside[jj, ii] and not band[jj, ii]:
                        band[jj, ii] = True
                        w = water[jj, ii]
                        if w < FULL:
                            vol[k] += FULL - w
                c = stop
    return nr, lab, n, vol, cells, core, table, first


@njit(cache=True)
def _fill(rj, r0, r1, value, out):
    """``out`` (zeroed first) with value[r] on the cells of each run r."""
    out[:, :] = 0
    for r in range(len(rj)):
        for i in range(r0[r], r1[r]):
            out[rj[r], i] = value[r]


@njit(cache=True)
def _coded_runs(owner):
    """The runs of equal code >= OPEN of an owner grid: (row_first, r0, r1, code)."""
    ny, nx = owner.shape
    nr = 0
    for j in range(ny):
        for i in range(nx):
            o = owner[j, i]
            if o >= OPEN and (i == 0 or owner[j, i - 1] != o):
                nr += 1
    row_first = np.zeros(ny + 2, np.int64)
    r0 = np.empty(nr, np.int64)
    r1 = np.empty(nr, np.int64)
    code = np.empty(nr, np.int32)
    nr = 0
    for j in range(ny):
        row_first[j] = nr
        for i in range(nx):
            o = owner[j, i]
            if o >= OPEN and (i == 0 or owner[j, i - 1] != o):
                r0[nr] = i
                code[nr] = o
                nr += 1
            if o >= OPEN and (i == nx - 1 or owner[j, i + 1] != o):
                r1[nr - 1] = i + 1
    row_first[ny] = nr
    row_first[ny + 1] = nr
    return row_first, r0, r1, code


# ---------------------------------------------------------------------------------------
def void_grid(water, inside):
    """Void cells: inside the tank with water fraction below VOID_FRACTION."""
    return inside & (water < int(VOID_FRACTION * FULL))


def label(void):
    """(components (ny, nx) int32, count) of the 4-connected voids."""
    return _label(np.ascontiguousarray(void, np.bool_))


def measure(comp, n, water, inside):
    """(volume in h^2 units as float, cells, 3 x 3 core flag) per component 0..n (0 unused)."""
    vol, cells, core = _measure(comp, n, water, np.ascontiguousarray(inside, np.bool_), _NB8)
    return vol / FULL, cells, core


def analyse(water, inside, threshold=VOID_FRACTION):
    """The voids of a grid ``water`` (int32 quanta^2) with their components as a grid
    (ny, nx) of 1..n (0 elsewhere), and per component 0..n the uncovered area in quanta^2,
    the cells and the core flag (:func:`_analyse`, for tests and post-processing)."""
    ny, nx = water.shape
    cap = ny * (nx // 2 + 1)
    rj, r0, r1 = (np.empty(cap, np.int64) for _ in range(3))
    row_first = np.zeros(ny + 2, np.int64)
    none = np.zeros(ny + 2, np.int64)
    nr, lab, n, vol, cells, core, table, first = _analyse(
        np.ascontiguousarray(water, np.int32), np.ascontiguousarray(inside, np.bool_),
        int(threshold * FULL), none, np.zeros(0, np.int64), np.zeros(0, np.int64),
        np.zeros(0, np.int32), 2, np.zeros((ny, nx), np.bool_), rj, r0, r1, row_first)
    comp = np.zeros((ny, nx), np.int32)
    _fill(rj[:nr], r0[:nr], r1[:nr], lab, comp)
    return comp, n, vol, cells, core


def rle_encode(a):
    """Run-length code of a 1-D int array: [[value, count], ...] (JSON-able)."""
    a = np.asarray(a).ravel()
    if a.size == 0:
        return []
    cut = np.flatnonzero(np.diff(a)) + 1
    starts = np.concatenate([[0], cut])
    lens = np.diff(np.concatenate([starts, [a.size]]))
    return [[int(a[s]), int(n)] for s, n in zip(starts, lens)]


def rle_decode(runs, size, dtype=np.int32):
    out = np.empty(size, dtype)
    pos = 0
    for v, n in runs:
        out[pos: pos + n] = v
        pos += n
    if pos != size:
        raise ValueError(f"run-length code covers {pos} cells, expected {size}")
    return out


class Gas:
    """The gas of a pocket: phase name, gamma and rho_a (kg/m^3 at p_atm)."""

    def __init__(self, name, gamma, rho_a):
        self.name, self.gamma, self.rho_a = name, float(gamma), float(rho_a)

    def pressure(self, mass, volume, p_atm):
        """Absolute pressure, Pa, of ``mass`` (kg/m) in ``volume`` (m^2)."""
        return p_atm * (mass / (self.rho_a * volume)) ** self.gamma

    def mass(self, p_abs, volume, p_atm):
        """Mass (kg/m) of ``volume`` (m^2) at ``p_abs`` (Pa)."""
        return self.rho_a * volume * (p_abs / p_atm) ** (1.0 / self.gamma)

    def energy(self, mass, volume, p_atm):
        """Stored energy, J/m, of ``mass`` (kg/m) in ``volume`` (m^2) against its state at
        p_atm (volume V_a = m / rho_a): the internal energy (p V - p_atm V_a) / (gamma - 1)
        (p_atm V_a ln(V_a / V) when gamma = 1) plus the atmosphere's work p_atm (V - V_a), as
        the compressible particles' share in cpmpar.post.energy.budget."""
        Va = mass / self.rho_a
        if abs(self.gamma - 1.0) < 1e-12:
            e = p_atm * Va * math.log(Va / volume)
        else:
            e = (self.pressure(mass, volume, p_atm) * volume - p_atm * Va) / (self.gamma - 1.0)
        return e + p_atm * (volume - Va)


class AirPockets:
    """The pocket air model (physics.air = "pockets"): see the module docstring.

    Runs in the ``density`` phase: :meth:`update` after the free-surface detection (on the
    grid of the predicted positions x*, summed over the ranks by the stepper), :meth:`apply`
    after the free-surface pressure.
    Reads: the fluid positions x* (tank frame), the Dirichlet rows, their outward normals.
    Writes: ``p_surf`` of the Dirichlet rows that bound a pocket (+ the pocket's gauge
    pressure); its own state (the pockets, the cells' owners), which persists across steps
    and in checkpoints (:meth:`state`, :meth:`set_state`).

    Parameters
    ----------
    scene : cpmpar.scene.Scene
    setup_voids : the lattice voids of :func:`cpmpar.geometry.voids` (for the report)
    """

    name = "pockets"
    phase = "density"

    def __init__(self, scene, setup_voids=()):
        from .. import geometry
        from ..polygon import points_in_polygon
        sc = scene
        self.l0 = l0 = sc.l0
        self.h = h = CELL * l0
        self.p_atm = sc.physics.p_atm
        poly = np.asarray(sc.walls[0].polygon)
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        self.lo = lo
        self.nx = int(math.ceil((hi[0] - lo[0]) / h - 1e-9))
        self.ny = int(math.ceil((hi[1] - lo[1]) / h - 1e-9))
        I, J = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="xy")
        centres = np.stack([lo[0] + (I.ravel() + 0.5) * h, lo[1] + (J.ravel() + 0.5) * h], axis=1)
        self.polygon = sc.walls[0].polygon
        self.inside = np.ascontiguousarray(
            points_in_polygon(centres, sc.walls[0].polygon).reshape(self.ny, self.nx), np.bool_)
        self.width_q = int(round(l0 / h * QUANT))
        # the air regions' cells (later regions paint over earlier ones)
        reg = np.full(len(centres), -1, np.int32)
        for k, fr in enumerate(sc.fluids):
            reg[geometry._region_mask(centres, fr)] = k
        gas_k = geometry.gas_regions(sc)
        self.region = np.where(np.isin(reg, gas_k), reg, -1).reshape(self.ny, self.nx)
        self.region[~self.inside] = -1
        self.region_gas = {}
        for k in gas_k:
            fr = sc.fluids[k]
            ph = sc.phases[sc.phase_index(fr.phase)]
            p0 = ph.p0 if ph.p0 is not None else self.p_atm
            self.region_gas[k] = (Gas(ph.name, ph.gamma, ph.density), p0)
        air = sc.phases[sc.phase_index("air")]
        self.trapped = Gas(air.name, air.gamma, air.density)
        self.slots = sc.output.pocket_slots
        # the vents: the cells of the tank-frame points of physics.vents (None: not given)
        self.vents = None
        if sc.physics.vents:
            v = np.asarray(sc.physics.vents, float)
            ij = np.floor((v - lo) / h).astype(np.int64)
            self.vents = np.stack([np.clip(ij[:, 1], 0, self.ny - 1), np.clip(ij[:, 0], 0, self.nx - 1)], axis=1)
        self.setup_voids = list(setup_voids)
        self.pockets = {}          # id -> dict(mass, gas, V, p, slot)
        self.next_id = 1
        # the last update's cells as coded runs (row_first, r0, r1, code): the void cells of
        # each row in runs, each with its owner code (pocket id + 1, OPEN, SMALL); work
        # arrays are reused every step (a fresh large array each step costs page faults)
        self.runs = None
        self._water = np.zeros((self.ny, self.nx), np.int32)
        self._dirty = (0, self.ny, 0, self.nx)   # the work grid's cells that may be nonzero
        self._band = np.zeros((self.ny, self.nx), np.bool_)
        cap = self.ny * (self.nx // 2 + 1)
        self._bufs = (np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64),
                      np.zeros(self.ny + 2, np.int64))
        self._first = np.zeros((1, 2), np.int64)
        self._lab = None
        self._fine_cache = None    # (box, fine tank cells) of the last closing check
        self.events = []           # the events of the last update
        self.t = None
        self.n_voids = 0

    # -----------------------------------------------------------------------------------
    def describe(self):
        """One line for the physics report: the law, the grid, the pockets at set-up."""
        g = self.trapped
        parts = [f"p = p0 (V0/V)^gamma per void closed by water and walls >= {FORM_AREA:g} l0^2 "
                 f"(grid l0/2, {self.nx} x {self.ny}); trapped air: {g.name} gamma {g.gamma:g}"]
        regs = [v for v in self.setup_voids if v["regions"]]
        opens = [v for v in self.setup_voids if v["open"]]
        closed = [v for v in self.setup_voids if not v["regions"] and not v["open"]
                  and v["area"] >= FORM_AREA * self.l0 ** 2 * (1 - 1e-9)]
        n = len(regs) + len(closed)
        if n == 0:
            parts.append("no pocket at set-up")
        else:
            items = []
            for v in regs:
                gas, p0 = self.region_gas[v["regions"][0]]
                items.append(f"fluid[{', '.join(str(r) for r in v['regions'])}] "
                             f"V0 = {v['area']:.4g} m^2 at {p0:g} Pa ({gas.name} gamma {gas.gamma:g})")
            for v in closed:
                items.append(f"void at ({v['at'][0]:.3g}, {v['at'][1]:.3g}) m V0 = {v['area']:.4g} m^2 "
                             f"at {self.p_atm:g} Pa")
            parts.append(f"{n} pocket{'s' if n > 1 else ''} at set-up: " + "; ".join(items))
        if self.vents is not None:
            parts.append(f"atmosphere: the voids at the {len(self.vents)} vent point"
                         f"{'s' if len(self.vents) > 1 else ''} ({len(opens)} at set-up)")
        else:
            parts.append("atmosphere: " + ("the largest void without an air region" if opens
                                           else "none (no other void)"))
        return "; ".join(parts)

    def setup_list(self):
        """The pockets at set-up as dicts (for the summary)."""
        return [{"id": k, "volume_m2": v["V"], "p_gauge_pa": v["p"] - self.p_atm,
                 "gas": v["gas"].name, "slot": v["slot"]} for k, v in sorted(self.pockets.items())]

    # -----------------------------------------------------------------------------------
    def new_grid(self):
        return np.zeros((self.ny, self.nx), np.int32)

    def deposit(self, xt, out=None):
        """Water of the particles at tank-frame positions ``xt`` (m, (n, 2)) on the grid, in
        quanta^2 (int32, (ny, nx)); summed into ``out`` when given, else into the model's
        own work grid (zeroed first, and overwritten by the next call).  The work grid is
        zeroed only in :meth:`dirty_box`, which then becomes the box of this deposit."""
        xt = np.ascontiguousarray(xt, float)
        if out is None:
            out = self._water
            j0, j1, i0, i1 = self._dirty
            out[j0:j1, i0:i1] = 0
            self._dirty = self.box_of(xt)
        if len(xt):
            _deposit(xt, float(self.lo[0]), float(self.lo[1]), 1.0 / self.h, self.width_q,
                     self.nx, self.ny, out)
        return out

    def box_of(self, xt):
        """The cells (j0, j1, i0, i1), as slices of the grid, that the deposit of the particles
        at ``xt`` can reach: their bounding box widened by half a particle and a cell; an
        empty box (ny, 0, nx, 0) without any finite position."""
        lo, hi, n = _finite_bounds(np.ascontiguousarray(xt, float).reshape(-1, 2))
        if n == 0:
            return (self.ny, 0, self.nx, 0)
        reach = self.width_q / (2.0 * QUANT) + 2.0
        f0 = (lo - self.lo) / self.h - reach
        f1 = (hi - self.lo) / self.h + reach
        i0, j0 = (int(min(max(math.floor(v), 0), m)) for v, m in zip(f0, (self.nx, self.ny)))
        i1, j1 = (int(min(max(math.ceil(v), 0), m)) for v, m in zip(f1, (self.nx, self.ny)))
        return (j0, j1, i0, i1)

    def dirty_box(self):
        """The box (j0, j1, i0, i1) outside which the work grid is zero."""
        return self._dirty

    def include(self, box):
        """Make ``box`` the :meth:`dirty_box`: the cells a sum over the ranks wrote, a box that
        holds every rank's deposit, this rank's among them."""
        self._dirty = tuple(box)

    def deposit_window(self, xt, lo, h, nx, ny):
        """Water of the particles at ``xt`` on a window grid (origin ``lo``, spacing ``h``,
        (ny, nx) cells), int32 quanta^2 with QUANT quanta per cell edge (as :meth:`deposit`)."""
        out = np.zeros((ny, nx), np.int32)
        xt = np.ascontiguousarray(xt, float)
        if len(xt):
            _deposit(xt, float(lo[0]), float(lo[1]), 1.0 / h, int(round(self.l0 / h * QUANT)),
                     nx, ny, out)
        return out

    def _open_at_fine(self, cand, opens, fine):
        """Of the candidate new pockets ``cand``, those that a void of the fine grid joins to
        the atmosphere's cells (see the module docstring).  ``fine(lo, h, nx, ny)`` returns the
        water of every rank's particles on that window (:meth:`deposit_window`, summed over
        the ranks: the same on every rank)."""
        if len(cand) == 0 or not opens or fine is None:
            return np.zeros(0, np.int64)
        comp = self.comp_grid()
        atm = np.isin(comp, np.array(sorted(opens), np.int32))
        out = []
        for j in cand:
            jj, ii = np.nonzero((comp == j) | atm)
            j0, j1 = max(int(jj.min()) - MARGIN, 0), min(int(jj.max()) + 1 + MARGIN, self.ny)
            i0, i1 = max(int(ii.min()) - MARGIN, 0), min(int(ii.max()) + 1 + MARGIN, self.nx)
            R = REFINE
            while R > 2 and (j1 - j0) * (i1 - i0) * R * R > FINE_CELLS:
                R //= 2
            h = self.h / R
            lo = (float(self.lo[0]) + i0 * self.h, float(self.lo[1]) + j0 * self.h)
            water = fine(lo, h, (i1 - i0) * R, (j1 - j0) * R)
            void = self._fine_inside(j0, j1, i0, i1, R) & (water < int(VOID_FRACTION * FULL))
            lab, n = _label(np.ascontiguousarray(void))
            # the fine labels in the candidate's cells and in the atmosphere's
            blocks = lab.reshape(j1 - j0, R, i1 - i0, R).transpose(0, 2, 1, 3)
            mine = np.zeros(n + 1, np.bool_)
            mine[blocks[comp[j0:j1, i0:i1] == j].ravel()] = True
            theirs = np.zeros(n + 1, np.bool_)
            theirs[blocks[atm[j0:j1, i0:i1]].ravel()] = True
            if np.any((mine & theirs)[1:]):
                out.append(int(j))
        return np.array(out, np.int64)

    def _fine_inside(self, j0, j1, i0, i1, R):
        """Tank cells of the fine grid (R x R per cell) over cells [j0:j1, i0:i1]: a fine
        cell inherits its cell's flag, except in the cells next to a change of it (where
        the polygon may cut the cell), whose fine centres are tested."""
        from ..polygon import points_in_polygon
        key = (j0, j1, i0, i1, R)
        if self._fine_cache is not None and self._fine_cache[0] == key:
            return self._fine_cache[1]   # a candidate is checked on the same box step after step
        ins = self.inside[j0:j1, i0:i1]
        out = np.repeat(np.repeat(ins, R, axis=0), R, axis=1)
        pad = np.pad(self.inside, 1, mode="edge")[j0:j1 + 2, i0:i1 + 2]
        edge = np.zeros_like(ins)
        for dj in (0, 1, 2):
            for di in (0, 1, 2):
                edge |= pad[dj:dj + j1 - j0, di:di + i1 - i0] != ins
        cj, ci = np.nonzero(edge)
        if len(cj):
            f = (np.arange(R) + 0.5) / R
            px = (self.lo[0] + (i0 + ci[:, None, None] + f[None, None, :]) * self.h)
            py = (self.lo[1] + (j0 + cj[:, None, None] + f[None, :, None]) * self.h)
            pts = np.stack(np.broadcast_arrays(px, py), axis=-1).reshape(-1, 2)
            flag = points_in_polygon(pts, self.polygon).reshape(len(cj), R, R)
            blocks = out.reshape(j1 - j0, R, i1 - i0, R).transpose(0, 2, 1, 3)
            blocks[cj, ci] = flag
        self._fine_cache = (key, out)
        return out

    def _components(self, water, prev=None, M=2):
        """Analyse the grid ``water`` against the coded runs ``prev``: (count, volume m^2,
        cells, core flag, overlap table) per component; the runs and their labels are kept
        (``_cur``) for the commit."""
        if prev is None:
            prev = (np.zeros(self.ny + 2, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                    np.zeros(0, np.int32))
        rj, r0, r1, row_first = self._bufs
        nr, lab, n, vol, cells, core, table, first = _analyse(
            np.ascontiguousarray(water, np.int32), self.inside, int(VOID_FRACTION * FULL),
            prev[0], prev[1], prev[2], prev[3], M, self._band, rj, r0, r1, row_first)
        self._first = first
        # compact copies: the buffers serve the next analysis (and the seal test)
        self._cur = (row_first.copy(), rj[:nr].copy(), r0[:nr].copy(), r1[:nr].copy(), lab)
        return n, vol * (self.h * self.h / FULL), cells, core, table

    def comp_grid(self):
        """The last analysis's components as a grid (ny, nx): 1..n on void cells, else 0."""
        row_first, rj, r0, r1, lab = self._cur
        out = np.zeros((self.ny, self.nx), np.int32)
        _fill(rj, r0, r1, lab, out)
        return out

    def start(self, water, t):
        """The pockets at set-up from the grid of the starting positions (see the module
        docstring).  Returns the events ("set-up" per pocket)."""
        n, V, cells, core, _ = self._components(water)
        comp = self.comp_grid()
        self.pockets, self.next_id, self.events = {}, 1, []
        codes = np.full(n + 1, SMALL, np.int32)
        reg_of = {}
        if n:
            sel = (comp > 0) & (self.region >= 0)
            if np.any(sel):
                keys, cnt = np.unique(comp[sel].astype(np.int64) * 100000 + self.region[sel],
                                      return_counts=True)
                for key, c in zip(keys, cnt):
                    j, k = int(key // 100000), int(key % 100000)
                    if j not in reg_of or c > reg_of[j][1]:
                        reg_of[j] = (k, c)
        others = [j for j in range(1, n + 1) if j not in reg_of]
        if self.vents is not None:
            opens = set(self._vented()) - set(reg_of)
        else:
            opens = {max(others, key=lambda j: (V[j], -j))} if others else set()
        for j in opens:
            codes[j] = OPEN
        for j in range(1, n + 1):
            if j in opens:
                continue
            if j in reg_of:
                gas, p0 = self.region_gas[reg_of[j][0]]
                origin = f"fluid[{reg_of[j][0]}]"
            elif V[j] >= FORM_AREA * self.l0 ** 2 and core[j]:
                gas, p0 = self.trapped, self.p_atm
                origin = "enclosed void"
            else:
                continue
            pid = self._new(gas, gas.mass(p0, V[j], self.p_atm), V[j])
            codes[j] = pid + 1
            self._event(t, "set-up", pid, origin)
        self._commit(codes)
        self.t = t
        self.n_voids = n
        return self.events

    def update(self, water, t, fine=None):
        """Track the pockets to the grid ``water`` of time ``t`` (see the module docstring).
        ``fine(lo, h, nx, ny)``: the water on a finer window grid, for the closing check of
        new pockets (:meth:`_open_at_fine`; None: no check, the grid alone decides).
        Returns the events of this update."""
        self.events = []
        M = max(self.next_id + 2, 2)
        n, V, cells, core, table = self._components(water, self.runs, M)
        js, os_ = np.nonzero(table)
        cnt = table[js, os_]
        o_all = np.bincount(js, weights=cnt, minlength=n + 1)
        o_open = np.bincount(js[os_ == OPEN], weights=cnt[os_ == OPEN], minlength=n + 1)
        # the atmosphere: the voids that hold a vent, or else the void that overlaps the
        # last step's atmosphere most
        if self.vents is not None:
            opens = set(self._vented())
        else:
            opens = {int(np.argmax(o_open))} if np.any(o_open > 0) else set()
        # which components are pockets
        inherits = np.zeros(n + 1, bool)
        pk = os_ > OPEN
        inherits[js[pk]] = True
        l2 = self.l0 ** 2
        is_pocket = np.where(inherits, V >= KEEP_AREA * l2, (V >= FORM_AREA * l2) & core)
        is_pocket[0] = False
        for j in opens:
            is_pocket[j] = False
        # a new pocket must be sealed by dense water: not connected to the atmosphere
        # through cells of water fraction below SEAL_FRACTION (spray, porous films)
        porous = self._porous(water, np.flatnonzero(is_pocket & ~inherits), opens)
        is_pocket[porous] = False
        # ... and closed at the finer resolution (the grid rounds the outline by l0/4)
        ajar = self._open_at_fine(np.flatnonzero(is_pocket & ~inherits), opens, fine)
        is_pocket[ajar] = False
        porous = np.concatenate([porous, ajar])
        # weights w[P][j]: the part of j's volume that was pocket P
        share = {}
        for j, o, c in zip(js[pk], os_[pk], cnt[pk]):
            j, pid = int(j), int(o) - 1
            if pid not in self.pockets:
                continue
            if is_pocket[j] or j in opens:
                share.setdefault(pid, {})[j] = V[j] * c / o_all[j]
        mass = np.zeros(n + 1)
        gas_of = {}
        heir = {}
        for pid, P in sorted(self.pockets.items()):
            ws = share.get(pid, {})
            W = sum(ws.values())
            if W <= 0:
                continue
            for j, w in ws.items():
                if j in opens:
                    continue
                mass[j] += P["mass"] * w / W
                if j not in gas_of or P["mass"] * w / W > gas_of[j][1]:
                    gas_of[j] = (P["gas"], P["mass"] * w / W)
            pieces = {j: w for j, w in ws.items() if j not in opens}
            if pieces:
                heir[pid] = max(pieces, key=lambda j: (pieces[j], -j))
        # atmospheric air cut off with a pocket, and voids that were water before
        rho_a = self.trapped.rho_a
        cut = is_pocket & (o_open > 0)
        mass[cut] += rho_a * V[cut] * o_open[cut] / o_all[cut]
        fresh = is_pocket & (o_all == 0)
        mass[fresh] += rho_a * V[fresh]
        # identities: a pocket continues in its heir unless a heavier one claims it
        old = self.pockets
        claimed = {}
        for pid in sorted(heir):
            j = heir[pid]
            if j not in claimed or old[pid]["mass"] > old[claimed[j]]["mass"]:
                claimed[j] = pid
        codes = np.full(n + 1, SMALL, np.int32)
        for j in opens:
            codes[j] = OPEN
        codes[porous] = OPEN
        self.pockets = {}
        born = []
        for j in np.flatnonzero(is_pocket & (mass > 0)):
            j = int(j)
            gas = gas_of[j][0] if j in gas_of else self.trapped
            P = {"mass": float(mass[j]), "gas": gas, "V": float(V[j]), "slot": None,
                 "p": gas.pressure(mass[j], V[j], self.p_atm)}
            if j in claimed:
                pid = claimed[j]
                P["slot"] = old[pid]["slot"]
            else:
                pid = self.next_id
                self.next_id += 1
                born.append((pid, j))
            self.pockets[pid] = P
            codes[j] = pid + 1
        # events: the ended pockets first, then the new ones (which take the free slots)
        for pid, P in sorted(old.items()):
            if pid in self.pockets:
                if opens & set(share.get(pid, {})):
                    self._event(t, "vented", pid, "in part: a piece of it reached the atmosphere")
                continue
            if pid in heir:
                into = int(codes[heir[pid]]) - 1
                Q = self.pockets[into]
                self._event(t, "merged", pid, f"into pocket {into}, now V = {Q['V']:.4g} m^2, "
                            f"p = {Q['p'] - self.p_atm:.4g} Pa", P)
            elif opens & set(share.get(pid, {})):
                self._event(t, "vented", pid, "reached the atmosphere", P)
            else:
                self._event(t, "collapsed", pid, f"below {KEEP_AREA:g} l0^2: its gas is dropped", P)
        for pid, j in born:
            P = self.pockets[pid]
            P["slot"] = self._free_slot()
            parents = sorted(q for q in share if j in share[q])
            if parents:
                self._event(t, "split", pid, "from " + ", ".join(f"pocket {q}" for q in parents))
            elif o_open[j] > 0:
                self._event(t, "formed", pid, "cut off from the atmosphere")
            else:
                self._event(t, "formed", pid, "a new void")
        self._commit(codes)
        self.t = t
        self.n_voids = n
        return self.events

    # -----------------------------------------------------------------------------------
    def _new(self, gas, mass, V):
        pid = self.next_id
        self.next_id += 1
        self.pockets[pid] = {"mass": float(mass), "gas": gas, "V": float(V), "slot": None,
                             "p": gas.pressure(mass, V, self.p_atm)}
        self.pockets[pid]["slot"] = self._free_slot()
        return pid

    def _free_slot(self):
        used = {P["slot"] for P in self.pockets.values() if P["slot"] is not None}
        for s in range(1, self.slots + 1):
            if s not in used:
                return s
        return None

    def _porous(self, water, cand, opens):
        """Of the candidate new pockets ``cand``, those that the voids of the looser
        threshold SEAL_FRACTION connect to the atmosphere (an int array of components)."""
        if len(cand) == 0 or not (opens or self.vents is not None):
            return np.zeros(0, np.int64)
        cells = [self._first[j] for j in cand] + [self._first[j] for j in sorted(opens)]
        if self.vents is not None:
            cells += [v for v in self.vents]
        rj, r0, r1, row_first = self._bufs
        labs = _labels_at(np.ascontiguousarray(water, np.int32), self.inside,
                          int(SEAL_FRACTION * FULL), np.array(cells, np.int64).reshape(-1, 2),
                          rj, r0, r1, row_first)
        atm = set(int(v) for v in labs[len(cand):]) - {0}
        return np.array([j for j, lj in zip(cand, labs[:len(cand)]) if int(lj) in atm], np.int64)

    def _vented(self):
        """The components of the last analysis that hold a vent cell."""
        row_first, rj, r0, r1, lab = self._cur
        labs = _codes_at(row_first, r0, r1, lab, np.ascontiguousarray(self.vents, np.int64))
        return sorted({int(v) for v in labs if v > 0})

    def _event(self, t, kind, pid, detail, P=None):
        P = P if P is not None else self.pockets[pid]
        self.events.append({"t": float(t), "event": kind, "pocket": int(pid), "volume_m2": P["V"],
                            "p_gauge_pa": P["p"] - self.p_atm, "slot": P["slot"], "detail": detail})

    def _commit(self, codes):
        """The last analysis's runs, coded, are the memory of the next update."""
        row_first, rj, r0, r1, lab = self._cur
        self.runs = (row_first, r0, r1, codes[lab].astype(np.int32))
        self._rj = rj

    @property
    def owner(self):
        """The owner code of every cell (ny, nx): pocket id + 1, OPEN, SMALL, or WATER."""
        if self.runs is None:
            return None
        row_first, r0, r1, code = self.runs
        rj = np.repeat(np.arange(self.ny), np.diff(row_first[: self.ny + 1]))
        out = np.zeros((self.ny, self.nx), np.int32)
        _fill(rj, r0, r1, code - WATER, out)
        return out + WATER

    # -----------------------------------------------------------------------------------
    def gauge(self, code):
        """Gauge pressure, Pa, of an owner code (0 for the atmosphere and small voids)."""
        if code > OPEN:
            P = self.pockets.get(int(code) - 1)
            if P is not None:
                return P["p"] - self.p_atm
        return 0.0

    def row_codes(self, xt, nt):
        """Owner code seen by rows at tank-frame positions ``xt`` with tank-frame outward
        normals ``nt`` (both (m, 2))."""
        if len(xt) == 0:
            return np.zeros(0, np.int32)
        d = np.asarray(SAMPLE) * self.l0
        pts = xt[:, None, :] + d[None, :, None] * nt[:, None, :]
        row_first, r0, r1, code = self.runs
        return _sample(np.ascontiguousarray(pts), np.ascontiguousarray(xt, float), row_first, r0, r1,
                       code, self.ny, self.nx, float(self.lo[0]), float(self.lo[1]), 1.0 / self.h,
                       REACH * self.l0)

    def apply(self, s):
        """Add the pockets' gauge pressures to p_surf of the Dirichlet rows that bound them."""
        if not self.pockets:
            return
        rows = np.flatnonzero(s.dirichlet)
        if len(rows) == 0:
            return
        x = s.ps["x"][s.F[rows]]
        n = s.normal_out[rows]
        xt = s.to_tank(x)
        nt = s.to_tank(x + n) - xt
        codes = self.row_codes(xt, nt)
        table = np.zeros(self.next_id + 2)
        for pid, P in self.pockets.items():
            table[pid + 1] = P["p"] - self.p_atm
        inp = codes > OPEN
        # a pocket row: the pocket's gauge pressure plus the signed half-spacing head (the
        # underside of water over a pocket lies l0/2 above its surface: no clip at 0)
        r = rows[inp]
        s.p_surf = s.p_surf.copy()
        s.p_surf[r] = table[codes[inp]] + s.surf_head[r]

    def pressure_at(self, xt):
        """Gauge pressure at tank-frame points in a pocket (0 in the atmosphere), NaN where
        the point's cell and its 8 neighbours hold no void of either."""
        xt = np.ascontiguousarray(xt, float)
        row_first, r0, r1, code = self.runs
        codes = _sample(xt[:, None, :], xt, row_first, r0, r1, code, self.ny, self.nx,
                        float(self.lo[0]), float(self.lo[1]), 1.0 / self.h, 1.5 * self.h)
        return np.array([self.gauge(c) if c >= OPEN else np.nan for c in codes])

    # -----------------------------------------------------------------------------------
    def slot_names(self):
        """Probe columns: pocket<k>_V (m^2), pocket<k>_p (Pa), k = 1..slots."""
        out = []
        for k in range(1, self.slots + 1):
            out += [f"pocket{k}_V", f"pocket{k}_p"]
        return out

    def slot_units(self):
        return {n: ("m^2" if n.endswith("_V") else "Pa") for n in self.slot_names()}

    def slot_values(self):
        """Volume and gauge pressure of the pocket in each slot (0 and 0 when free: a
        pocket's volume is never 0)."""
        vals = np.zeros(2 * self.slots)
        for P in self.pockets.values():
            if P["slot"] is not None:
                vals[2 * (P["slot"] - 1)] = P["V"]
                vals[2 * (P["slot"] - 1) + 1] = P["p"] - self.p_atm
        return vals

    def energy(self):
        """The pockets' stored gas energy, J/m (:meth:`Gas.energy`; the same on every rank)."""
        return math.fsum(P["gas"].energy(P["mass"], P["V"], self.p_atm) for P in self.pockets.values())

    def live(self):
        """The current pockets as dicts (for the summary)."""
        return [{"id": k, "volume_m2": P["V"], "p_gauge_pa": P["p"] - self.p_atm,
                 "mass_kg_per_m": P["mass"], "gas": P["gas"].name, "slot": P["slot"]}
                for k, P in sorted(self.pockets.items())]

    # -----------------------------------------------------------------------------------
    def state(self):
        """JSON-able state that persists across steps (checkpoints, step retries)."""
        return {"next_id": self.next_id, "t": self.t,
                "pockets": [[k, P["mass"], P["gas"].name, P["gas"].gamma, P["gas"].rho_a, P["V"],
                             P["p"], P["slot"]] for k, P in sorted(self.pockets.items())],
                "owner": rle_encode(self.owner) if self.runs is not None else None,
                "shape": [self.ny, self.nx]}

    def snapshot(self):
        """A cheap copy of the state for a step retry (:meth:`restore`)."""
        return {"next_id": self.next_id, "t": self.t,
                "pockets": {k: dict(P) for k, P in self.pockets.items()}, "runs": self.runs}

    def restore(self, snap):
        """Go back to a :meth:`snapshot` (the snapshot stays usable)."""
        self.next_id, self.t = snap["next_id"], snap["t"]
        self.pockets = {k: dict(P) for k, P in snap["pockets"].items()}
        self.runs = snap["runs"]          # never written in place: shared safely
        self.events = []

    def set_state(self, st):
        """Go back to a :meth:`state` (a copy is taken)."""
        if list(st["shape"]) != [self.ny, self.nx]:
            raise ValueError(f"pocket grid {st['shape']} differs from this scene's {[self.ny, self.nx]}")
        self.next_id = int(st["next_id"])
        self.t = st["t"]
        self.pockets = {}
        for k, mass, name, gamma, rho_a, V, p, slot in st["pockets"]:
            self.pockets[int(k)] = {"mass": float(mass), "gas": Gas(name, gamma, rho_a), "V": float(V),
                                    "p": float(p), "slot": None if slot is None else int(slot)}
        if st["owner"] is None:
            self.runs = None
        else:
            own = rle_decode(st["owner"], self.ny * self.nx).reshape(self.ny, self.nx)
            # the runs of equal code (SMALL counts as water: only codes >= OPEN matter)
            self.runs = _coded_runs(own)
        self.events = []
