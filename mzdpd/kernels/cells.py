"""Cell lists for periodic orthorhombic boxes (numba kernels: arrays in, arrays out).

A box of edges ``L`` is split into ``n_cells[d] = floor(L[d] / r_min)`` cells per dimension, so a
particle's neighbours within ``r_min`` lie in its own cell or one of the 26 adjacent ones.
Positions may be unwrapped (any image): the cell of a particle is that of its wrapped image.
Every kernel here is deterministic: the same input gives the same output order whatever the
number of threads.
"""

from __future__ import annotations

import numba as nb
import numpy as np


def cell_grid(box: np.ndarray, r_min: float) -> np.ndarray:
    """Number of cells per dimension so that each cell edge is at least ``r_min`` (nm).

    Returns an int64 array of shape (3,), each entry at least 1.
    """
    box = np.asarray(box, dtype=np.float64)
    return np.maximum(1, np.floor(box / r_min)).astype(np.int64)


@nb.njit(cache=True)
def cell_neighbor_table(n_cells: np.ndarray, reach: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The distinct cells within ``reach`` cells of each cell (itself included), periodic.

    Returns ``neighbors`` of shape (n_total, (2 reach + 1)³), padded with -1, and
    ``n_neighbors`` (n_total,). With fewer than 2 reach + 1 cells along a dimension the periodic
    images coincide; each neighbour cell is then listed once, so no pair is counted twice. With
    cells of edge ≥ r/reach, every particle closer than r lies in the stencil.
    """
    nx, ny, nz = n_cells[0], n_cells[1], n_cells[2]
    n_total = nx * ny * nz
    width = 2 * reach + 1
    neighbors = -np.ones((n_total, width * width * width), dtype=np.int64)
    n_neighbors = np.zeros(n_total, dtype=np.int64)
    for cx in range(nx):
        for cy in range(ny):
            for cz in range(nz):
                c = (cx * ny + cy) * nz + cz
                k = 0
                for dx in range(-reach, reach + 1):
                    for dy in range(-reach, reach + 1):
                        for dz in range(-reach, reach + 1):
                            ox = (cx + dx) % nx
                            oy = (cy + dy) % ny
                            oz = (cz + dz) % nz
                            other = (ox * ny + oy) * nz + oz
                            seen = False
                            for m in range(k):
                                if neighbors[c, m] == other:
                                    seen = True
                                    break
                            if not seen:
                                neighbors[c, k] = other
                                k += 1
                n_neighbors[c] = k
    return neighbors, n_neighbors


@nb.njit(cache=True, inline="always")
def _cell_index(x: float, edge: float, n: int) -> int:
    """Cell index of coordinate ``x`` along an edge of length ``edge`` split into ``n`` cells."""
    q = x / edge
    s = q - np.floor(q)
    c = np.int64(s * n)
    # s can round to exactly 1.0 for tiny negative x; NaN is clamped here and caught by the engine
    if c >= n:
        c = n - 1
    elif c < 0:
        c = 0
    tol = 4.5e-16 * (1.0 + abs(q))  # a few rounding errors of q
    if n > 1 and (s < tol or s > 1.0 - tol):
        # Within an ulp of a box face, x/L and x − L floor(x/L) (the wrapped coordinate of
        # pair_forces.gather_wrapped) can round to opposite faces: a particle at x = −1e−17 would
        # sit in the last cell at the wrapped x = 0. Follow the wrapped coordinate, so that a
        # particle's cell and position agree (the kernels' per-run image shifts rely on it).
        w = x - edge * np.floor(q)
        if w >= edge:
            w -= edge
        if c == n - 1 and w < 0.5 * edge:
            c = 0
        elif c == 0 and w > 0.5 * edge:
            c = n - 1
    return c


@nb.njit(cache=True, nogil=True)
def assign_cells(
    positions: np.ndarray, box: np.ndarray, n_cells: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counting sort of particles into cells.

    Returns ``cell_of`` (N,), ``cell_start`` (n_total + 1,) and ``cell_members`` (N,): the
    particles of cell ``c`` are ``cell_members[cell_start[c]:cell_start[c + 1]]`` in increasing
    index order.
    """
    n = positions.shape[0]
    nx, ny, nz = n_cells[0], n_cells[1], n_cells[2]
    n_total = nx * ny * nz
    cell_of = np.empty(n, dtype=np.int64)
    counts = np.zeros(n_total + 1, dtype=np.int64)
    for i in range(n):
        cx = _cell_index(positions[i, 0], box[0], nx)
        cy = _cell_index(positions[i, 1], box[1], ny)
        cz = _cell_index(positions[i, 2], box[2], nz)
        cell = (cx * ny + cy) * nz + cz
        cell_of[i] = cell
        counts[cell + 1] += 1
    for c in range(n_total):
        counts[c + 1] += counts[c]
    cell_start = counts.copy()
    fill = counts[:-1].copy()
    cell_members = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cell_of[i]
        cell_members[fill[c]] = i
        fill[c] += 1
    return cell_of, cell_start, cell_members
