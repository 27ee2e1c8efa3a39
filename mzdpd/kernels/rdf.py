"""Pair-distance histograms for radial distribution functions (numba kernels).

Arrays in, arrays out; no configuration, no I/O. Units follow the positions (nm).

The pair loop runs over a cell list with cells of edge at least ``r_max``
(:mod:`mzdpd.kernels.cells`). Particles are sorted by cell, so each unordered pair ``i < j`` (in
the sorted order) is visited exactly once: from the cell of ``i``, over the distinct neighbour
cells, taking only ``j > i``. The cells are split into a fixed number of contiguous chunks,
independent of the number of threads; each chunk histograms into its own partial histogram and
the partials are summed in chunk order. The counts are integers, so the result is exact and
identical for any number of numba threads. Small systems whose cell grid has at most 3 cells
per edge (every pair is then visited anyway) take a serial loop over all pairs instead
(:data:`ALL_PAIRS_BELOW`): the same pairs within ``r_max``, so the same counts.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from mzdpd.kernels.cells import assign_cells, cell_grid, cell_neighbor_table
from mzdpd.kernels.neighbors import separation

#: Upper bound on the number of per-chunk partial histograms (memory: chunks x n_types² x n_bins).
MAX_CHUNKS = 64
#: Below this many particles, with at most 3 cells per edge (every cell then neighbours every
#: other, so the cell list visits all pairs anyway), a serial loop over all pairs replaces the
#: cell list and the threaded kernel: at 32-100 particles their set-up cost tens of μs per frame
#: against a few μs of pair work (the engine sweep histograms thousands of frames).
ALL_PAIRS_BELOW = 2000


@nb.njit(cache=True, inline="always")
def _distance_bin(
    xi: float,
    yi: float,
    zi: float,
    positions: np.ndarray,
    j: int,
    edges: tuple[float, float, float, float, float, float],
    r_max2: float,
    inv_dr: float,
    n_bins: int,
) -> int:
    """The bin ``floor(r_ij / Δr)`` of the minimum-image distance of particle ``j`` from
    ``(xi, yi, zi)``, or -1 beyond ``r_max`` (``r_max2 = r_max²``, ``inv_dr = 1 / Δr``);
    ``edges`` = (L_x, L_y, L_z, 1/L_x, 1/L_y, 1/L_z). The one pair evaluation of both loops
    (inlined into them by numba)."""
    r2 = separation(xi, yi, zi, positions, j, edges)[3]
    if r2 < r_max2:
        b = np.int64(np.sqrt(r2) * inv_dr)
        if b < n_bins:
            return b
    return -1


@nb.njit(cache=True)
def _pair_histogram_all_pairs(
    positions: np.ndarray,
    box: np.ndarray,
    types: np.ndarray,
    molecule: np.ndarray | None,
    n_types: int,
    r_max: float,
    n_bins: int,
) -> np.ndarray:
    """Ordered-type histogram ``h[t_i, t_j, bin]`` of all unordered pairs ``i < j`` (serial)."""
    n = positions.shape[0]
    hist = np.zeros((n_types, n_types, n_bins), dtype=np.int64)
    edges = (box[0], box[1], box[2], 1.0 / box[0], 1.0 / box[1], 1.0 / box[2])
    r_max2 = r_max * r_max
    inv_dr = n_bins / r_max
    for i in range(n):
        xi = positions[i, 0]
        yi = positions[i, 1]
        zi = positions[i, 2]
        ti = types[i]
        for j in range(i + 1, n):
            if molecule is not None:
                if molecule[i] == molecule[j]:
                    continue
            b = _distance_bin(xi, yi, zi, positions, j, edges, r_max2, inv_dr, n_bins)
            if b >= 0:
                hist[ti, types[j], b] += 1
    return hist


@nb.njit(cache=True, parallel=True)
def _pair_histogram_sorted(
    positions: np.ndarray,
    box: np.ndarray,
    types: np.ndarray,
    molecule: np.ndarray | None,
    cell_start: np.ndarray,
    neighbors: np.ndarray,
    n_neighbors: np.ndarray,
    n_types: int,
    r_max: float,
    n_bins: int,
    n_chunks: int,
) -> np.ndarray:
    """Ordered-type histogram ``h[t_i, t_j, bin]`` of the unordered pairs ``i < j``.

    ``positions``, ``types`` and ``molecule`` are sorted by cell: the particles of cell ``c`` are
    ``cell_start[c]:cell_start[c + 1]``. ``molecule is None`` is resolved at compile time (numba
    prunes the dead branch), so the no-exclusion specialisation carries no molecule test.
    """
    n_total = cell_start.shape[0] - 1
    partial = np.zeros((n_chunks, n_types, n_types, n_bins), dtype=np.int64)
    edges = (box[0], box[1], box[2], 1.0 / box[0], 1.0 / box[1], 1.0 / box[2])
    r_max2 = r_max * r_max
    inv_dr = n_bins / r_max
    for chunk in nb.prange(n_chunks):
        c_lo = chunk * n_total // n_chunks
        c_hi = (chunk + 1) * n_total // n_chunks
        for c in range(c_lo, c_hi):
            for i in range(cell_start[c], cell_start[c + 1]):
                xi = positions[i, 0]
                yi = positions[i, 1]
                zi = positions[i, 2]
                ti = types[i]
                for k in range(n_neighbors[c]):
                    c2 = neighbors[c, k]
                    for j in range(max(cell_start[c2], i + 1), cell_start[c2 + 1]):
                        if molecule is not None:
                            if molecule[i] == molecule[j]:
                                continue
                        b = _distance_bin(xi, yi, zi, positions, j, edges, r_max2, inv_dr, n_bins)
                        if b >= 0:
                            partial[chunk, ti, types[j], b] += 1
    hist = np.zeros((n_types, n_types, n_bins), dtype=np.int64)
    for chunk in range(n_chunks):
        hist += partial[chunk]
    return hist


@nb.njit(cache=True)
def _symmetrize(hist: np.ndarray) -> np.ndarray:
    """``counts[a, b] = h[a, b] + h[b, a]`` for ``a != b`` and ``counts[a, a] = h[a, a]``."""
    n_types = hist.shape[0]
    counts = np.empty_like(hist)
    for a in range(n_types):
        counts[a, a] = hist[a, a]
        for b in range(a + 1, n_types):
            counts[a, b] = hist[a, b] + hist[b, a]
            counts[b, a] = counts[a, b]
    return counts


def pair_distance_histogram(
    positions: np.ndarray,
    box: np.ndarray,
    types: np.ndarray,
    n_types: int,
    r_max: float,
    n_bins: int,
    molecule: np.ndarray | None = None,
) -> np.ndarray:
    """Histogram of minimum-image pair distances by type pair, each unordered pair once.

    Parameters
    ----------
    positions : (N, 3) float64, nm. Any periodic image (unwrapped positions are fine).
    box : (3,) float64, orthorhombic box edges, nm.
    types : (N,) int64 in ``[0, n_types)``.
    n_types : number of particle types.
    r_max : histogram range ``[0, r_max)``, nm; must satisfy ``r_max < min(box) / 2``.
    n_bins : number of equal-width bins, ``Δr = r_max / n_bins``; pair ``(i, j)`` goes to bin
        ``floor(r_ij / Δr)``, with ``r_ij = |r_i − r_j|`` under the minimum image
        ``dx −= L rint(dx / L)``.
    molecule : (N,) int64 molecule ids, or ``None``. When given, pairs with
        ``molecule[i] == molecule[j]`` are excluded.

    Returns
    -------
    counts : (n_types, n_types, n_bins) int64, symmetric in the type indices. For ``a != b``,
        ``counts[a, b, k] = counts[b, a, k]`` is the number of unordered ``a``–``b`` pairs in bin
        ``k``; ``counts[a, a, k]`` is the number of unordered ``a``–``a`` pairs. Hence
        ``counts.sum()`` over ``a <= b`` is the total number of pairs counted.

    The result is exact and independent of the number of numba threads.
    """
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    box = np.ascontiguousarray(box, dtype=np.float64)
    types = np.ascontiguousarray(types, dtype=np.int64)
    n_types = int(n_types)
    n_bins = int(n_bins)
    r_max = float(r_max)
    n = positions.shape[0]
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {positions.shape}")
    if box.shape != (3,) or not np.all(np.isfinite(box)) or np.any(box <= 0.0):
        raise ValueError(f"box must be 3 positive finite edges, got {box}")
    if types.shape != (n,):
        raise ValueError(f"types must have shape ({n},), got {types.shape}")
    if n_types < 1 or n_bins < 1:
        raise ValueError(f"n_types and n_bins must be >= 1, got {n_types}, {n_bins}")
    if n and (types.min() < 0 or types.max() >= n_types):
        raise ValueError(f"types must lie in [0, {n_types}), got [{types.min()}, {types.max()}]")
    if not 0.0 < r_max < 0.5 * box.min():
        raise ValueError(
            f"r_max = {r_max} nm must be positive and below half the smallest box edge "
            f"({0.5 * box.min()} nm) for the minimum image to be unique"
        )
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions contain NaN or inf")
    if molecule is not None:
        molecule = np.ascontiguousarray(molecule, dtype=np.int64)
        if molecule.shape != (n,):
            raise ValueError(f"molecule must have shape ({n},), got {molecule.shape}")

    n_cells = cell_grid(box, r_max)
    if n < ALL_PAIRS_BELOW and np.all(n_cells <= 3):
        # the same pairs as the cell list; integer counts, so the same histogram exactly
        return _symmetrize(
            _pair_histogram_all_pairs(positions, box, types, molecule, n_types, r_max, n_bins)
        )
    _, cell_start, members = assign_cells(positions, box, n_cells)
    neighbors, n_neighbors = cell_neighbor_table(n_cells)
    n_chunks = int(min(cell_start.shape[0] - 1, MAX_CHUNKS))
    hist = _pair_histogram_sorted(
        positions[members],
        box,
        types[members],
        None if molecule is None else molecule[members],
        cell_start,
        neighbors,
        n_neighbors,
        n_types,
        r_max,
        n_bins,
        n_chunks,
    )
    return _symmetrize(hist)
