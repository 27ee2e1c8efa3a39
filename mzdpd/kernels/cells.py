"""Cell lists for periodic orthorhombic boxes (numba kernels: arrays in, arrays out).

A box of edges ``L`` is split into ``n_cells[d] = floor(L[d] / r_min)`` cells per dimension, so a
particle's neighbours within ``r_min`` lie in its own cell or one of the 26 adjacent ones.
Positions may be unwrapped (any image): the cell of a particle is that of its wrapped image.
Every kernel here is deterministic: the same input gives the same output order whatever the
number of threads.

The pair kernels (DPD forces, the Shardlow sweep, the mapping's atom pair forces) share the
*layered half stencil* of :func:`layered_cell_runs` and its race-free phases
(:func:`layer_phases`, :func:`layer_of_task`), described in :mod:`mzdpd.kernels.pair_forces`,
and the gathers into cell order below; they live here so that a pair kernel need not import
another.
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
def cell_index(x: float, edge: float, n: int) -> int:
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
        # gather_wrapped) can round to opposite faces: a particle at x = −1e−17 would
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
        cx = cell_index(positions[i, 0], box[0], nx)
        cy = cell_index(positions[i, 1], box[1], ny)
        cz = cell_index(positions[i, 2], box[2], nz)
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


@nb.njit(cache=True)
def layered_cell_runs(n_cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, bool]:
    """The layered half stencil of every cell as runs of consecutive cell indices.

    Returns ``runs`` (n_total, 18, 2) of [first cell, last cell + 1), ``n_runs`` (n_total,),
    ``shifts`` (n_total, 18, 3): the periodic image of each run's cells, in box edges, as seen
    from the cell; whether the shifts are unique (three or more cells along every edge: then a
    wrapped position plus its run's shift is the nearest image and the pair loop needs no
    minimum-image rounding); and whether layers of one parity may be processed in parallel
    (n_x ≥ 3). Run 0 of cell c starts at c itself (the kernels start it after the
    particle at hand). With fewer than three cells along y or z the periodic images coincide and
    each neighbour cell is listed once; with n_x = 2 only layer 0 owns the pairs between the two
    layers.
    """
    nx, ny, nz = n_cells[0], n_cells[1], n_cells[2]
    n_total = nx * ny * nz
    runs = np.zeros((n_total, 18, 2), dtype=np.int64)
    shifts = np.zeros((n_total, 18, 3))
    n_runs = np.zeros(n_total, dtype=np.int64)
    cand = np.empty(18, dtype=np.int64)
    cand_shift = np.empty((18, 3))
    group_of = np.empty(18, dtype=np.int64)
    for cx in range(nx):
        for cy in range(ny):
            for cz in range(nz):
                c = (cx * ny + cy) * nz + cz
                n_cand = 0
                with_next = nx > 2 or (nx == 2 and cx == 0)
                for group in range(2):
                    if group == 1 and not with_next:
                        continue
                    for dy in range(-1, 2):
                        for dz in range(-1, 2):
                            oy = (cy + dy) % ny
                            oz = (cz + dz) % nz
                            ox = cx if group == 0 else (cx + 1) % nx
                            other = (ox * ny + oy) * nz + oz
                            if group == 0 and other < c:
                                continue
                            seen = False
                            for m in range(n_cand):
                                if cand[m] == other and group_of[m] == group:
                                    seen = True
                            if seen:
                                continue
                            cand[n_cand] = other
                            group_of[n_cand] = group
                            cand_shift[n_cand, 0] = 1.0 if group == 1 and cx + 1 >= nx else 0.0
                            cand_shift[n_cand, 1] = (
                                -1.0 if cy + dy < 0 else (1.0 if cy + dy >= ny else 0.0)
                            )
                            cand_shift[n_cand, 2] = (
                                -1.0 if cz + dz < 0 else (1.0 if cz + dz >= nz else 0.0)
                            )
                            n_cand += 1
                k = 0
                for group in range(2):
                    idx = np.empty(0, dtype=np.int64)
                    members = np.array([m for m in range(n_cand) if group_of[m] == group])
                    if members.shape[0] == 0:
                        continue
                    idx = members[np.argsort(cand[members], kind="mergesort")]
                    first_of_group = k
                    for q in range(idx.shape[0]):
                        m = idx[q]
                        other = cand[m]
                        same_shift = (
                            k > first_of_group
                            and shifts[c, k - 1, 0] == cand_shift[m, 0]
                            and shifts[c, k - 1, 1] == cand_shift[m, 1]
                            and shifts[c, k - 1, 2] == cand_shift[m, 2]
                        )
                        if same_shift and runs[c, k - 1, 1] == other:
                            runs[c, k - 1, 1] = other + 1
                        else:
                            runs[c, k, 0] = other
                            runs[c, k, 1] = other + 1
                            shifts[c, k, 0] = cand_shift[m, 0]
                            shifts[c, k, 1] = cand_shift[m, 1]
                            shifts[c, k, 2] = cand_shift[m, 2]
                            k += 1
                n_runs[c] = k
    unique_images = nx >= 3 and ny >= 3 and nz >= 3
    return runs, n_runs, shifts, unique_images, nx >= 3


@nb.njit(cache=True, inline="always", error_model="numpy")
def wrapped(x: float, edge: float) -> float:
    """``x`` wrapped into [0, edge), as :func:`assign_cells` bins it."""
    x -= edge * np.floor(x / edge)
    if x >= edge:  # x/L rounds up for a tiny negative x
        x -= edge
    return x


@nb.njit(cache=True, parallel=True, error_model="numpy")
def gather_wrapped(source: np.ndarray, order: np.ndarray, box: np.ndarray, out: np.ndarray) -> None:
    """out[p] = source[order[p]] wrapped into the box [0, L) (positions in cell order)."""
    for p in nb.prange(order.shape[0]):
        i = order[p]
        for d in range(3):
            out[p, d] = wrapped(source[i, d], box[d])


@nb.njit(cache=True, parallel=True, error_model="numpy")
def gather_rows(source: np.ndarray, order: np.ndarray, out: np.ndarray) -> None:
    """out[p] = source[order[p]] for (N, 3) arrays."""
    for p in nb.prange(order.shape[0]):
        i = order[p]
        out[p, 0] = source[i, 0]
        out[p, 1] = source[i, 1]
        out[p, 2] = source[i, 2]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def scatter_rows(source: np.ndarray, order: np.ndarray, out: np.ndarray) -> None:
    """out[order[p]] = source[p] for (N, 3) arrays (the inverse of :func:`gather_rows`)."""
    for p in nb.prange(order.shape[0]):
        i = order[p]
        out[i, 0] = source[p, 0]
        out[i, 1] = source[p, 1]
        out[i, 2] = source[p, 2]


@nb.njit(cache=True, inline="always", error_model="numpy")
def layer_of_task(phase: int, task: int, n_layers: int, parallel_layers: bool) -> int:
    """The layer task ``task`` of phase ``phase`` processes, or −1 for none (see
    :func:`layer_phases`). Layers of one phase write to disjoint particles."""
    # prange indices may be unsigned: mixing them with signed ints would promote to float
    t = np.int64(task)
    ph = np.int64(phase)
    if not parallel_layers:
        return ph
    if n_layers % 2 == 0 or ph < 2:
        return ph + np.int64(2) * t
    return np.int64(n_layers - 1) if t == 0 else np.int64(-1)


@nb.njit(cache=True, inline="always", error_model="numpy")
def layer_phases(n_layers: int, parallel_layers: bool) -> tuple[int, int]:
    """(number of phases, tasks per phase). ``parallel_layers`` (n_x ≥ 3, every layer owns its
    pairs with the next): an even n in two parities of n/2 layers; an odd n in the two parities
    of the first n − 1 layers and then the last layer alone (it writes to layer 0). Otherwise
    one layer per phase, in order. Never two tasks of one phase on the same particles: a
    layer writes to itself and the next."""
    if not parallel_layers:
        return n_layers, 1
    if n_layers % 2 == 0:
        return 2, n_layers // 2
    return 3, (n_layers - 1) // 2
