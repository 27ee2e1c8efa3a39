"""Atom-to-bead mapping kernels (numba): centres of mass, summed forces, bead-pair forces.

Arrays in, arrays out; no configuration, no I/O. Units are those of the inputs (nm, nm/ps,
kJ/(mol nm), amu). DESIGN §4.

Beads are given in CSR form: the atoms of bead ``I`` are
``bead_atoms[bead_start[I]:bead_start[I + 1]]`` (in increasing atom index); the first of them
is the bead's *reference atom*.

Each bead's results are accumulated by one thread in a fixed order, so the output is
bit-identical for any number of numba threads. The O(N) per-bead sums are serial (memory-bound
and a few microseconds for thousands of atoms: a parallel launch would cost more); the pair
kernels are parallel over beads:

* :func:`bead_centres`: each atom is unwrapped onto the minimum image of its bead's reference
  atom, R_I = r_ref + Σ_i w_i (r_i − r_ref)_mi with w_i = m_i / M_I, then wrapped into [0, L).
  Correct while every atom of a bead lies within half a box edge of the reference atom.
* :func:`bead_weighted_sums`: Σ_{i∈I} w_i x_i (w = m/M for velocities, 1 for forces).
* :func:`bead_pairs_within`: the bead pairs I < J with |R_IJ| < r_c, from a cell list over bead
  centres; rows sorted by J, so the list does not depend on the cell order.
* :func:`stencil_runs`: the full (periodic) cell stencil as runs of consecutive cells.
* :func:`bead_pair_forces`: F_IJ = Σ_{i∈I, j∈J} f_ij of Lennard-Jones (or WCA) atom pairs, from
  a cell list over atoms (atoms gathered into cell order). Bead I's thread loops over its atoms
  i (in order), over the runs of i's cell stencil (in order) and the atoms j of each run (in
  cell order), keeps the pairs with bead(j) > I, and adds f_ij to the slot of (I, bead(j)) in
  I's row of the bead-pair list (a binary search; atom pairs whose bead pair is not in the list
  are dropped). Each atom pair is thus evaluated once, only bead I's thread writes row I, and
  every slot is summed in the same order whatever the number of threads.
"""

from __future__ import annotations

import numba as nb
import numpy as np

#: 2^(1/3): the squared WCA cutoff is 2^(1/3) σ².
_WCA_R2 = 2.0 ** (1.0 / 3.0)


@nb.njit(cache=True, error_model="numpy")
def bead_centres(
    positions: np.ndarray,
    box: np.ndarray,
    bead_start: np.ndarray,
    bead_atoms: np.ndarray,
    weights: np.ndarray,
) -> np.ndarray:
    """Mass-weighted centres (B, 3) of whole beads, wrapped into the box [0, L).

    ``positions`` (N, 3) may be wrapped per atom or unwrapped; ``weights`` (N,) are m_i / M_I.
    """
    n_beads = bead_start.shape[0] - 1
    out = np.empty((n_beads, 3), dtype=np.float64)
    for b in range(n_beads):
        s = bead_start[b]
        e = bead_start[b + 1]
        ref = bead_atoms[s]
        for d in range(3):
            edge = box[d]
            inv = 1.0 / edge
            x0 = positions[ref, d]
            acc = 0.0
            for k in range(s, e):
                i = bead_atoms[k]
                dx = positions[i, d] - x0
                dx -= edge * np.rint(dx * inv)
                acc += weights[i] * dx
            c = x0 + acc
            c -= edge * np.floor(c * inv)
            if c >= edge:  # c/L rounds up for a tiny negative c
                c -= edge
            elif c < 0.0:
                c = 0.0
            out[b, d] = c
    return out


@nb.njit(cache=True, error_model="numpy")
def bead_weighted_sums(
    values: np.ndarray, bead_start: np.ndarray, bead_atoms: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """Σ_{i∈I} w_i x_i per bead, (B, 3), for ``values`` (N, 3) and ``weights`` (N,)."""
    n_beads = bead_start.shape[0] - 1
    out = np.empty((n_beads, 3), dtype=np.float64)
    for b in range(n_beads):
        ax = 0.0
        ay = 0.0
        az = 0.0
        for k in range(bead_start[b], bead_start[b + 1]):
            i = bead_atoms[k]
            w = weights[i]
            ax += w * values[i, 0]
            ay += w * values[i, 1]
            az += w * values[i, 2]
        out[b, 0] = ax
        out[b, 1] = ay
        out[b, 2] = az
    return out


@nb.njit(cache=True, parallel=True, error_model="numpy")
def bead_pairs_within(
    centres: np.ndarray,
    box: np.ndarray,
    cutoff: float,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    cell_members: np.ndarray,
    neighbors: np.ndarray,
    n_neighbors: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bead pairs I < J closer than ``cutoff`` (minimum image), from a cell list of cell edge
    ≥ ``cutoff`` (``cutoff`` below half the smallest box edge).

    Returns ``pair_start`` (B + 1,), ``pair_j`` (P,) and ``distance`` (P,): the partners of I
    are ``pair_j[pair_start[I]:pair_start[I + 1]]``, in increasing order.
    """
    n_beads = centres.shape[0]
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    rc2 = cutoff * cutoff
    counts = np.zeros(n_beads + 1, dtype=np.int64)
    for b in nb.prange(n_beads):
        bead = np.int64(b)
        c = cell_of[bead]
        n = 0
        for k in range(n_neighbors[c]):
            o = neighbors[c, k]
            for m in range(cell_start[o], cell_start[o + 1]):
                other = cell_members[m]
                if other <= bead:
                    continue
                dx = centres[bead, 0] - centres[other, 0]
                dy = centres[bead, 1] - centres[other, 1]
                dz = centres[bead, 2] - centres[other, 2]
                dx -= bx * np.rint(dx * ibx)
                dy -= by * np.rint(dy * iby)
                dz -= bz * np.rint(dz * ibz)
                if dx * dx + dy * dy + dz * dz < rc2:
                    n += 1
        counts[bead + 1] = n
    for b in range(n_beads):
        counts[b + 1] += counts[b]
    n_pairs = counts[n_beads]
    pair_j = np.empty(n_pairs, dtype=np.int64)
    distance = np.empty(n_pairs, dtype=np.float64)
    for b in nb.prange(n_beads):
        bead = np.int64(b)
        c = cell_of[bead]
        s = counts[bead]
        p = s
        for k in range(n_neighbors[c]):
            o = neighbors[c, k]
            for m in range(cell_start[o], cell_start[o + 1]):
                other = cell_members[m]
                if other <= bead:
                    continue
                dx = centres[bead, 0] - centres[other, 0]
                dy = centres[bead, 1] - centres[other, 1]
                dz = centres[bead, 2] - centres[other, 2]
                dx -= bx * np.rint(dx * ibx)
                dy -= by * np.rint(dy * iby)
                dz -= bz * np.rint(dz * ibz)
                r2 = dx * dx + dy * dy + dz * dz
                if r2 < rc2:
                    # insertion into the row, kept sorted by partner index
                    q = p
                    while q > s and pair_j[q - 1] > other:
                        pair_j[q] = pair_j[q - 1]
                        distance[q] = distance[q - 1]
                        q -= 1
                    pair_j[q] = other
                    distance[q] = np.sqrt(r2)
                    p += 1
    return counts, pair_j, distance


@nb.njit(cache=True)
def stencil_runs(n_cells: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:
    """The full stencil of every cell (all cells within ``reach`` cells, itself included,
    periodic) as runs of consecutive cell indices.

    Cells are numbered ``(cx * ny + cy) * nz + cz``, so the cells of one (cx, cy) column within
    ``reach`` along z are one run, or two where the column wraps. Returns ``runs``
    (n_total, 2 (2 reach + 1)², 2) of [first cell, last cell + 1) and ``n_runs`` (n_total,).
    With fewer than 2 reach + 1 cells along a dimension each neighbour cell is listed once.
    With particles sorted by cell, a run is one contiguous range of particles.
    """
    nx, ny, nz = n_cells[0], n_cells[1], n_cells[2]
    n_total = nx * ny * nz
    width = 2 * reach + 1
    runs = np.zeros((n_total, 2 * width * width, 2), dtype=np.int64)
    n_runs = np.zeros(n_total, dtype=np.int64)
    columns = np.empty(width * width, dtype=np.int64)
    for cx in range(nx):
        for cy in range(ny):
            n_col = 0
            for dx in range(-reach, reach + 1):
                for dy in range(-reach, reach + 1):
                    col = ((cx + dx) % nx) * ny + (cy + dy) % ny
                    seen = False
                    for m in range(n_col):
                        if columns[m] == col:
                            seen = True
                    if not seen:
                        columns[n_col] = col
                        n_col += 1
            for cz in range(nz):
                c = (cx * ny + cy) * nz + cz
                k = 0
                for m in range(n_col):
                    base = columns[m] * nz
                    lo = cz - reach
                    hi = cz + reach + 1
                    if nz <= width:
                        runs[c, k, 0] = base
                        runs[c, k, 1] = base + nz
                        k += 1
                    elif lo < 0:
                        runs[c, k, 0] = base + nz + lo
                        runs[c, k, 1] = base + nz
                        runs[c, k + 1, 0] = base
                        runs[c, k + 1, 1] = base + hi
                        k += 2
                    elif hi > nz:
                        runs[c, k, 0] = base + lo
                        runs[c, k, 1] = base + nz
                        runs[c, k + 1, 0] = base
                        runs[c, k + 1, 1] = base + hi - nz
                        k += 2
                    else:
                        runs[c, k, 0] = base + lo
                        runs[c, k, 1] = base + hi
                        k += 1
                n_runs[c] = k
    return runs, n_runs


@nb.njit(cache=True, inline="always")
def _find_slot(pair_j: np.ndarray, lo: int, hi: int, other: int) -> int:
    """Index of ``other`` in the sorted ``pair_j[lo:hi]``, or -1."""
    while lo < hi:
        mid = (lo + hi) >> 1
        v = pair_j[mid]
        if v < other:
            lo = mid + 1
        elif v > other:
            hi = mid
        else:
            return mid
    return -1


@nb.njit(cache=True, parallel=True, error_model="numpy")
def bead_pair_forces(
    positions: np.ndarray,
    box: np.ndarray,
    bead_start: np.ndarray,
    bead_atoms: np.ndarray,
    bead_of_atom: np.ndarray,
    half_sigma: np.ndarray,
    sqrt_epsilon: np.ndarray,
    cutoff: float,
    wca: bool,
    excl_start: np.ndarray,
    excl_atoms: np.ndarray,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    cell_members: np.ndarray,
    runs: np.ndarray,
    n_runs: np.ndarray,
    pair_start: np.ndarray,
    pair_j: np.ndarray,
) -> np.ndarray:
    """Bead-pair forces F_IJ (P, 3), force on I from J, of Lennard-Jones atom pairs.

    Lorentz–Berthelot mixing: σ_ij = ``half_sigma[i] + half_sigma[j]``, ε_ij =
    ``sqrt_epsilon[i] * sqrt_epsilon[j]``; f_ij = 24 ε_ij [2 (σ_ij/r)¹² − (σ_ij/r)⁶] r_ij / r² for
    r < ``cutoff`` (and r < 2^(1/6) σ_ij if ``wca``). Atom pairs listed in the exclusion CSR
    (``excl_atoms[excl_start[i]:excl_start[i + 1]]``) and pairs within one bead are skipped.

    The atom cell list (``cell_of``, ``cell_start``, ``cell_members`` of
    :func:`mzdpd.kernels.cells.assign_cells`) and its stencil (``runs``, ``n_runs`` of
    :func:`stencil_runs`) must cover ``cutoff``: cells of edge ≥ ``cutoff`` / reach with runs of
    that reach. The bead-pair list (``pair_start``, ``pair_j``) is that of
    :func:`bead_pairs_within`. The atoms' data are first gathered into cell order, so each run
    of cells is one contiguous range of candidates.
    """
    n_atoms = positions.shape[0]
    n_beads = bead_start.shape[0] - 1
    n_pairs = pair_j.shape[0]
    # gather into cell order: p is an atom's place, cell_members[p] its index
    xs = np.empty((n_atoms, 3), dtype=np.float64)
    bead_s = np.empty(n_atoms, dtype=np.int64)
    hs_s = np.empty(n_atoms, dtype=np.float64)
    se_s = np.empty(n_atoms, dtype=np.float64)
    place = np.empty(n_atoms, dtype=np.int64)
    for p in range(n_atoms):
        i = cell_members[p]
        xs[p, 0] = positions[i, 0]
        xs[p, 1] = positions[i, 1]
        xs[p, 2] = positions[i, 2]
        bead_s[p] = bead_of_atom[i]
        hs_s[p] = half_sigma[i]
        se_s[p] = sqrt_epsilon[i]
        place[i] = p
    out = np.zeros((n_pairs, 3), dtype=np.float64)
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    rc2 = cutoff * cutoff
    for b in nb.prange(n_beads):
        bead = np.int64(b)
        lo = pair_start[bead]
        hi = pair_start[bead + 1]
        if lo == hi:
            continue
        last_bead = np.int64(-1)
        last_slot = np.int64(-1)
        for k in range(bead_start[bead], bead_start[bead + 1]):
            i = bead_atoms[k]
            sei = sqrt_epsilon[i]
            if sei == 0.0:
                continue
            pi = place[i]
            xi = xs[pi, 0]
            yi = xs[pi, 1]
            zi = xs[pi, 2]
            hsi = hs_s[pi]
            e_lo = excl_start[i]
            e_hi = excl_start[i + 1]
            c = cell_of[i]
            for q in range(n_runs[c]):
                for pj in range(cell_start[runs[c, q, 0]], cell_start[runs[c, q, 1]]):
                    other = bead_s[pj]
                    if other <= bead:
                        continue
                    dx = xi - xs[pj, 0]
                    dy = yi - xs[pj, 1]
                    dz = zi - xs[pj, 2]
                    dx -= bx * np.rint(dx * ibx)
                    dy -= by * np.rint(dy * iby)
                    dz -= bz * np.rint(dz * ibz)
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 >= rc2:
                        continue
                    eps = sei * se_s[pj]
                    if eps == 0.0:
                        continue
                    sig = hsi + hs_s[pj]
                    sig2 = sig * sig
                    if wca and r2 >= _WCA_R2 * sig2:
                        continue
                    if e_hi > e_lo:
                        j = cell_members[pj]
                        excluded = False
                        for e in range(e_lo, e_hi):
                            if excl_atoms[e] == j:
                                excluded = True
                                break
                        if excluded:
                            continue
                    if other != last_bead:
                        last_bead = other
                        last_slot = _find_slot(pair_j, lo, hi, other)
                    if last_slot < 0:
                        continue
                    s6 = sig2 / r2
                    s6 = s6 * s6 * s6
                    f = 24.0 * eps * (2.0 * s6 * s6 - s6) / r2
                    out[last_slot, 0] += f * dx
                    out[last_slot, 1] += f * dy
                    out[last_slot, 2] += f * dz
    return out
