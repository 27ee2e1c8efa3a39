"""Force-matching (MS-CG) normal equations of one frame (numba kernels: arrays in, arrays out).

The model force on bead I is F̂_I = Σ_J f_p(r_IJ) e_IJ with r_IJ = R_I − R_J (minimum image),
e_IJ = r_IJ / r_IJ and f_p, for the type pair p of (I, J), a B-spline expansion
f_p(r) = Σ_k c_{p,k} B_k(r) on one knot vector. F̂ is linear in the coefficients: the design row
of component α of bead I is A_{Iα,(p,k)} = Σ_{J: p(IJ) = p} B_k(r_IJ) e_IJ,α. Per frame the
kernel returns AᵀA, Aᵀb and bᵀb (b: the 3N mapped force components) and sampling statistics.

The pair loop runs over a cell list with cells of edge at least r_c (:mod:`mzdpd.kernels.cells`);
each bead gathers all its neighbours (both orders), builds its three design rows densely over the
basis functions it touches, and adds their outer products. The cells are split into a fixed
number of contiguous chunks, independent of the number of threads; each chunk sums into its own
partial arrays, and the partials are added in chunk order, so the result is bit-identical for any
number of numba threads. :func:`fm_frame_normal_equations_serial` runs the same chunks in one
thread (the same sums to the bit); frames of fewer than :data:`SERIAL_BELOW` beads take it.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from mzdpd.kernels.neighbors import separation
from mzdpd.kernels.variants import renamed

#: Upper bound on the number of per-chunk partial sums (memory: chunks × (n_pairs n_basis)²).
MAX_CHUNKS = 16
#: Frames of fewer beads take :func:`fm_frame_normal_equations_serial`: at 32 beads (about 500
#: pairs) the threaded loop's start-up costs more per frame than the pair work, and compiling
#: it several seconds on a cold numba cache.
SERIAL_BELOW = 1000


@nb.njit(cache=True)
def bspline_basis(x: float, knots: np.ndarray, degree: int, values: np.ndarray) -> int:
    """The ``degree + 1`` B-spline basis functions that are non-zero at ``x``.

    ``knots`` is a clamped, non-decreasing knot vector of length ``n_basis + degree + 1``;
    ``x`` is clamped into ``[knots[degree], knots[n_basis]]``. Writes
    ``values[q] = B_{s − degree + q}(x)`` for ``q = 0 … degree`` (Cox–de Boor recursion, The
    NURBS Book A2.2; the values sum to 1) and returns the span ``s`` (``knots[s] <= x <
    knots[s + 1]``, ``degree <= s <= n_basis − 1``).
    """
    n_basis = knots.shape[0] - degree - 1
    lo = knots[degree]
    hi = knots[n_basis]
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    # binary search for the span; x = hi belongs to the last span
    if x >= knots[n_basis]:
        s = n_basis - 1
    else:
        a = degree
        b = n_basis
        while b - a > 1:
            m = (a + b) // 2
            if x < knots[m]:
                b = m
            else:
                a = m
        s = a
    left = np.empty(degree + 1)
    right = np.empty(degree + 1)
    values[0] = 1.0
    for j in range(1, degree + 1):
        left[j] = x - knots[s + 1 - j]
        right[j] = knots[s + j] - x
        saved = 0.0
        for r in range(j):
            den = right[r + 1] + left[j - r]
            temp = values[r] / den if den > 0.0 else 0.0
            values[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        values[j] = saved
    return s


@nb.njit(cache=True)
def _partial_sums(
    n_chunks: int, m_total: int, n_type_pairs: int, n_hist: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed per-chunk partial sums (AᵀA, Aᵀb, bᵀb, histogram, r range, pairs below r_min)."""
    return (
        np.zeros((n_chunks, m_total, m_total)),
        np.zeros((n_chunks, m_total)),
        np.zeros(n_chunks),
        np.zeros((n_chunks, n_type_pairs, n_hist), dtype=np.int64),
        np.full((n_chunks, n_type_pairs), np.inf),
        np.full((n_chunks, n_type_pairs), -np.inf),
        np.zeros(n_chunks, dtype=np.int64),
    )


@nb.njit(cache=True)
def _chunk_normal_equations(
    chunk: int,
    positions: np.ndarray,
    forces: np.ndarray,
    types: np.ndarray,
    molecule: np.ndarray | None,
    box: np.ndarray,
    cell_start: np.ndarray,
    neighbors: np.ndarray,
    n_neighbors: np.ndarray,
    pair_index: np.ndarray,
    knots: np.ndarray,
    degree: int,
    cutoff: float,
    hist_lo: float,
    n_hist: int,
    n_chunks: int,
    ata_p: np.ndarray,
    atb_p: np.ndarray,
    btb_p: np.ndarray,
    hist_p: np.ndarray,
    rlo_p: np.ndarray,
    rhi_p: np.ndarray,
    below_p: np.ndarray,
) -> None:
    """Add the beads of cell chunk ``chunk`` into its partial sums (the one pair loop of both
    :func:`fm_frame_normal_equations` and :func:`fm_frame_normal_equations_serial`)."""
    n_basis = knots.shape[0] - degree - 1
    m_total = ata_p.shape[1]
    n_cells_total = cell_start.shape[0] - 1
    edges = (box[0], box[1], box[2], 1.0 / box[0], 1.0 / box[1], 1.0 / box[2])
    rc2 = cutoff * cutoff
    r_first = knots[degree]
    inv_dh = n_hist / (cutoff - hist_lo)
    row = np.zeros((3, m_total))
    touched = np.zeros(m_total, dtype=np.bool_)
    idx = np.empty(m_total, dtype=np.int64)
    values = np.empty(degree + 1)
    c_lo = chunk * n_cells_total // n_chunks
    c_hi = (chunk + 1) * n_cells_total // n_chunks
    for c in range(c_lo, c_hi):
        for i in range(cell_start[c], cell_start[c + 1]):
            xi = positions[i, 0]
            yi = positions[i, 1]
            zi = positions[i, 2]
            ti = types[i]
            n_idx = 0
            for k in range(n_neighbors[c]):
                c2 = neighbors[c, k]
                for j in range(cell_start[c2], cell_start[c2 + 1]):
                    if j == i:
                        continue
                    if molecule is not None:
                        if molecule[i] == molecule[j]:
                            continue
                    dx, dy, dz, r2 = separation(xi, yi, zi, positions, j, edges)
                    if r2 >= rc2 or r2 == 0.0:
                        continue
                    r = np.sqrt(r2)
                    p = pair_index[ti, types[j]]
                    if j > i:  # statistics of each unordered pair once
                        h = np.int64((r - hist_lo) * inv_dh)
                        if h < 0:
                            h = 0
                        elif h >= n_hist:
                            h = n_hist - 1
                        hist_p[chunk, p, h] += 1
                        if r < rlo_p[chunk, p]:
                            rlo_p[chunk, p] = r
                        if r > rhi_p[chunk, p]:
                            rhi_p[chunk, p] = r
                        if r < r_first:
                            below_p[chunk] += 1
                    s = bspline_basis(r, knots, degree, values)
                    inv_r = 1.0 / r
                    ex = dx * inv_r
                    ey = dy * inv_r
                    ez = dz * inv_r
                    base = p * n_basis + s - degree
                    for q in range(degree + 1):
                        m = base + q
                        if not touched[m]:
                            touched[m] = True
                            idx[n_idx] = m
                            n_idx += 1
                        v = values[q]
                        row[0, m] += v * ex
                        row[1, m] += v * ey
                        row[2, m] += v * ez
            fx = forces[i, 0]
            fy = forces[i, 1]
            fz = forces[i, 2]
            btb_p[chunk] += fx * fx + fy * fy + fz * fz
            for a in range(n_idx):
                ma = idx[a]
                ra0 = row[0, ma]
                ra1 = row[1, ma]
                ra2 = row[2, ma]
                atb_p[chunk, ma] += ra0 * fx + ra1 * fy + ra2 * fz
                for b in range(n_idx):
                    mb = idx[b]
                    ata_p[chunk, ma, mb] += ra0 * row[0, mb] + ra1 * row[1, mb] + ra2 * row[2, mb]
            for a in range(n_idx):
                ma = idx[a]
                row[0, ma] = 0.0
                row[1, ma] = 0.0
                row[2, ma] = 0.0
                touched[ma] = False


@nb.njit(cache=True)
def _reduce_chunks(
    ata_p: np.ndarray,
    atb_p: np.ndarray,
    btb_p: np.ndarray,
    hist_p: np.ndarray,
    rlo_p: np.ndarray,
    rhi_p: np.ndarray,
    below_p: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray, int]:
    """The partial sums added in chunk order (the same for any number of threads)."""
    n_chunks, m_total = atb_p.shape
    n_type_pairs, n_hist = hist_p.shape[1], hist_p.shape[2]
    ata = np.zeros((m_total, m_total))
    atb = np.zeros(m_total)
    btb = 0.0
    hist = np.zeros((n_type_pairs, n_hist), dtype=np.int64)
    r_lo = np.full(n_type_pairs, np.inf)
    r_hi = np.full(n_type_pairs, -np.inf)
    n_below = 0
    for chunk in range(n_chunks):
        ata += ata_p[chunk]
        atb += atb_p[chunk]
        btb += btb_p[chunk]
        hist += hist_p[chunk]
        n_below += below_p[chunk]
        for p in range(n_type_pairs):
            r_lo[p] = min(r_lo[p], rlo_p[chunk, p])
            r_hi[p] = max(r_hi[p], rhi_p[chunk, p])
    return ata, atb, btb, hist, r_lo, r_hi, n_below


def _frame_normal_equations(
    positions: np.ndarray,
    forces: np.ndarray,
    types: np.ndarray,
    molecule: np.ndarray | None,
    box: np.ndarray,
    cell_start: np.ndarray,
    neighbors: np.ndarray,
    n_neighbors: np.ndarray,
    pair_index: np.ndarray,
    n_type_pairs: int,
    knots: np.ndarray,
    degree: int,
    cutoff: float,
    hist_lo: float,
    n_hist: int,
    n_chunks: int,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray, int]:
    """Normal-equation sums of one frame (compiled as :func:`fm_frame_normal_equations`,
    threaded, and :func:`fm_frame_normal_equations_serial`: the same chunks summed in the same
    order, so the same sums to the bit).

    Parameters
    ----------
    positions, forces : (N, 3) float64, sorted by cell (nm; kJ mol⁻¹ nm⁻¹).
    types : (N,) int64 bead types, sorted like ``positions``.
    molecule : (N,) int64 molecule ids (sorted), or ``None``; pairs of one molecule are skipped.
    box : (3,) orthorhombic box edges, nm; ``cutoff < min(box) / 2``.
    cell_start, neighbors, n_neighbors : the cell list (:func:`mzdpd.kernels.cells.assign_cells`,
        :func:`mzdpd.kernels.cells.cell_neighbor_table`) with cell edges >= ``cutoff``.
    pair_index : (n_types, n_types) int64, symmetric: the type-pair block of (t_I, t_J).
    n_type_pairs : number of type-pair blocks.
    knots : clamped knot vector on ``[r_min, cutoff]``; ``n_basis = len(knots) − degree − 1``
        functions per block. Distances below ``r_min`` are evaluated at ``r_min``.
    cutoff : pair cutoff r_c, nm; pairs with ``0 < r < r_c`` count.
    hist_lo, n_hist : histogram of pair distances on ``[hist_lo, cutoff)`` in ``n_hist`` bins.
    n_chunks : number of cell chunks (fixed, independent of the thread count).

    Returns
    -------
    ata : (M, M) AᵀA, M = n_type_pairs · n_basis, (kJ mol⁻¹ nm⁻¹)⁰ (basis values are unitless).
    atb : (M,) Aᵀb, kJ mol⁻¹ nm⁻¹.
    btb : bᵀb = Σ_I |F_I|², (kJ mol⁻¹ nm⁻¹)².
    hist : (n_type_pairs, n_hist) int64 unordered pair counts by distance (below ``hist_lo``
        into bin 0).
    r_lo, r_hi : (n_type_pairs,) smallest and largest pair distance seen (inf / −inf if none).
    n_below : number of unordered pairs closer than ``knots[degree]`` (evaluated there).
    """
    n_basis = knots.shape[0] - degree - 1
    ata_p, atb_p, btb_p, hist_p, rlo_p, rhi_p, below_p = _partial_sums(
        n_chunks, n_type_pairs * n_basis, n_type_pairs, n_hist
    )
    for chunk in nb.prange(n_chunks):
        _chunk_normal_equations(
            chunk,
            positions,
            forces,
            types,
            molecule,
            box,
            cell_start,
            neighbors,
            n_neighbors,
            pair_index,
            knots,
            degree,
            cutoff,
            hist_lo,
            n_hist,
            n_chunks,
            ata_p,
            atb_p,
            btb_p,
            hist_p,
            rlo_p,
            rhi_p,
            below_p,
        )
    return _reduce_chunks(ata_p, atb_p, btb_p, hist_p, rlo_p, rhi_p, below_p)


#: the normal equations of a frame with the chunks on the numba threads
fm_frame_normal_equations = nb.njit(cache=True, parallel=True)(
    renamed(_frame_normal_equations, "fm_frame_normal_equations")
)
#: the same in one thread, for small frames (tens to a few hundred beads), where the threaded
#: loop's start-up costs more than the pair work and its compilation several seconds more
fm_frame_normal_equations_serial = nb.njit(cache=True)(
    renamed(_frame_normal_equations, "fm_frame_normal_equations_serial")
)
