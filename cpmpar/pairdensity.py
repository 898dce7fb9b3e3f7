"""Pair densities rho_ij for the two-phase CPM operators (seed Eqs. 4-5).

Across a water/air interface the pressure is continuous while grad p jumps by the density
ratio.  The seed divides each pair term of the gradient and Laplacian by a pair density,

    (grad p / rho)_i       = sum_j C_{grad,ij} (p_j - p_i) / rho_ij            (seed Eq. 4)
    div(grad p / rho)_i    = sum_j C_{lap,ij}  (p_j - p_i) / rho_ij            (seed Eq. 5)

Two forms are provided:

``arithmetic``  rho_ij = (rho_i + rho_j) / 2, the seed's form.

``segment``     rho_ij = the density averaged along the segment from x_i to x_j.  In a
                hydrostatic field p_j - p_i = rho_ij g.(x_j - x_i) holds exactly with this
                mean, so grad p / rho = g is reproduced exactly when the crossing point is
                exact (method-notes section 2).  The crossing is found from a local
                interface line for each particle i whose stencil holds another phase: the
                midpoints of all cross-phase pairs closer than ``pair_dist`` within i's
                stencil are fitted by a line (weighted principal axis; normal pointing to
                the denser phase).  For a cross-phase neighbour j with signed distances
                d_i > 0 > d_j (or the reverse) to that line, the crossing is at the
                fraction t = d_i / (d_i - d_j) of the segment from i, and
                rho_ij = t rho_i + (1 - t) rho_j.  Where the line is ill-defined or the
                signs disagree, the arithmetic mean is used.

``hybrid``      (the default) nearest cross-phase pairs, closer than ``pair_dist``, cross
                the interface at their midpoint (rho_ij = (rho_i + rho_j)/2, exact on a
                lattice, since the interface lies half-way between neighbouring rows), and
                farther pairs at the local interface line as in ``segment``.  The crossing of
                a nearest pair then moves with the two particles: with ``segment`` it follows
                a line fitted through the midpoints of the whole stencil, so when neighbouring
                columns of the interface move up and down in turn (the grid-scale mode) the
                line stays put while the particles move, the pair densities change with the
                displacement, and that feedback makes the interface statically unstable: the
                linearised step of two-layer still water (docs/two_phase.md) has a real
                eigenvalue growing at 9.0 /s (pair-form gradient) or 3.6 /s (same-phase
                gradient) at l0 = 0.01 m; with ``hybrid`` 1.1 /s and 0.35 /s, as with pair
                densities frozen at their equilibrium values.

Same-phase pairs always use the arithmetic mean (exact when the densities are equal), so a
particle whose stencil lies in one phase gets exactly the single-phase operator.

No MPI, no files.  2D kernels (the 3D plane fit is not written yet).
"""
import numpy as np
from numba import njit

FORMS = ("arithmetic", "segment", "hybrid")


@njit(cache=True)
def _arithmetic(start, end, indices, qidx, rho, out):
    for q in range(qidx.shape[0]):
        i = qidx[q]
        for t in range(start[q], end[q]):
            out[t] = 0.5 * (rho[i] + rho[indices[t]])


@njit(cache=True)
def _segment(start, end, indices, qidx, x, rho, phase, pair_dist2, out, nfit, near_mid):
    d = x.shape[1]
    maxn = 0
    for q in range(qidx.shape[0]):
        maxn = max(maxn, end[q] - start[q])
    mem = np.empty(maxn + 1, np.int64)
    for q in range(qidx.shape[0]):
        i = qidx[q]
        b, e = start[q], end[q]
        mixed = False
        for t in range(b, e):
            j = indices[t]
            out[t] = 0.5 * (rho[i] + rho[j])
            if phase[j] != phase[i]:
                mixed = True
        nfit[q] = 0
        if not mixed:
            continue
        # members of the stencil: i and its neighbours
        nm = e - b + 1
        mem[0] = i
        for t in range(b, e):
            mem[t - b + 1] = indices[t]
        # weighted midpoints of close cross-phase pairs
        sw = 0.0
        cx = 0.0
        cy = 0.0
        ox = 0.0  # orientation: sum of (x_heavy - x_light)
        oy = 0.0
        npts = 0
        for a in range(nm):
            pa = mem[a]
            for c in range(a + 1, nm):
                pc = mem[c]
                if phase[pa] == phase[pc]:
                    continue
                dx = x[pc, 0] - x[pa, 0]
                dy = x[pc, 1] - x[pa, 1]
                if dx * dx + dy * dy >= pair_dist2:
                    continue
                mx = 0.5 * (x[pa, 0] + x[pc, 0])
                my = 0.5 * (x[pa, 1] + x[pc, 1])
                cx += mx
                cy += my
                sw += 1.0
                npts += 1
                if rho[pc] > rho[pa]:
                    ox += dx
                    oy += dy
                else:
                    ox -= dx
                    oy -= dy
        if npts == 0:
            continue
        cx /= sw
        cy /= sw
        sxx = 0.0
        syy = 0.0
        sxy = 0.0
        for a in range(nm):
            pa = mem[a]
            for c in range(a + 1, nm):
                pc = mem[c]
                if phase[pa] == phase[pc]:
                    continue
                dx = x[pc, 0] - x[pa, 0]
                dy = x[pc, 1] - x[pa, 1]
                if dx * dx + dy * dy >= pair_dist2:
                    continue
                mx = 0.5 * (x[pa, 0] + x[pc, 0]) - cx
                my = 0.5 * (x[pa, 1] + x[pc, 1]) - cy
                sxx += mx * mx
                syy += my * my
                sxy += mx * my
        on = np.sqrt(ox * ox + oy * oy)
        if on == 0.0:
            continue
        ox /= on
        oy /= on
        # smallest principal axis of the midpoint scatter = interface normal
        tr = sxx + syy
        det = sxx * syy - sxy * sxy
        disc = np.sqrt(max(0.25 * tr * tr - det, 0.0))
        lmax = 0.5 * tr + disc
        lmin = 0.5 * tr - disc
        nx, ny = ox, oy
        if npts >= 2 and lmax > 0.0 and lmin < 0.25 * lmax:
            # eigenvector of lmin
            if abs(sxy) > 1e-14 * tr:
                vx, vy = sxy, lmin - sxx
            else:
                vx, vy = (1.0, 0.0) if sxx <= syy else (0.0, 1.0)
            vn = np.sqrt(vx * vx + vy * vy)
            if vn > 0.0:
                vx /= vn
                vy /= vn
                if vx * ox + vy * oy < 0.0:
                    vx, vy = -vx, -vy
                nx, ny = vx, vy
        nfit[q] = npts
        di = (x[i, 0] - cx) * nx + (x[i, 1] - cy) * ny
        for t in range(b, e):
            j = indices[t]
            if phase[j] == phase[i]:
                continue
            if near_mid:
                rr = 0.0
                for k in range(d):
                    rr += (x[j, k] - x[i, k]) ** 2
                if rr < pair_dist2:
                    continue   # nearest pair: crossing at the midpoint (Lagrangian)
            dj = (x[j, 0] - cx) * nx + (x[j, 1] - cy) * ny
            # consistent sides: heavier particle on the positive side
            heavy_i = rho[i] > rho[j]
            if (heavy_i and di > 0.0 and dj < 0.0) or ((not heavy_i) and di < 0.0 and dj > 0.0):
                f = di / (di - dj)
                out[t] = f * rho[i] + (1.0 - f) * rho[j]


def pair_density(stencils, rho, form="arithmetic", x=None, phase=None, pair_dist=None):
    """Pair densities aligned with ``stencils.indices``/``coef`` positions.

    Parameters
    ----------
    stencils : cpmpar.operators.Stencils
    rho : (N,) densities, kg/m^3
    form : "arithmetic" (seed Eq. 4), "segment" or "hybrid" (see the module docstring)
    x, phase : positions (N, dim) and phase ids (N,), needed by "segment" and "hybrid"
    pair_dist : cross-phase pairs closer than this give interface midpoints (m), and with
                "hybrid" are the pairs that cross at their midpoint; 1.5 l0 is a good value.

    Returns
    -------
    rho_pair : array of the stencil arrays' capacity (unused slots undefined)
    nfit : (M,) number of midpoints of each row's interface fit (0 = one-phase row);
           only with "segment" and "hybrid", else None
    """
    st = stencils
    out = np.empty(len(st.indices))
    rho = np.ascontiguousarray(rho, np.float64)
    if form == "arithmetic":
        _arithmetic(st.start, st.end, st.indices, st.qidx, rho, out)
        return out, None
    if form in ("segment", "hybrid"):
        if x is None or phase is None or pair_dist is None:
            raise ValueError(f"pair density {form!r} needs x, phase and pair_dist")
        if x.shape[1] != 2:
            raise NotImplementedError(f"{form} pair density is written for 2D")
        nfit = np.zeros(len(st.qidx), np.int64)
        _segment(st.start, st.end, st.indices, st.qidx, np.ascontiguousarray(x, np.float64),
                 rho, np.ascontiguousarray(phase), float(pair_dist) ** 2, out, nfit,
                 form == "hybrid")
        return out, nfit
    raise ValueError(f"pair density form {form!r}: valid are {FORMS}")
