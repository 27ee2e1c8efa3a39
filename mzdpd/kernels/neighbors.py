"""Verlet neighbour lists built from cell lists (numba kernels).

A half list holds each pair {i, j} with r_ij < r_list = r_c + skin once, owned by the one of
the two that comes first in cell order (``start[i]:start[i + 1]`` of ``partner``); the reverse
list gives, for each particle j, the pair slots k in which it is the partner. Forces computed
per pair slot and gathered through both lists are summed in a fixed order, so results are
bit-identical for any thread count.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def minimum_image(d: float, edge: float, inv_edge: float) -> float:
    """Minimum-image component of a separation along one periodic edge."""
    return d - edge * np.rint(d * inv_edge)


@nb.njit(cache=True)
def forward_cell_ranges(
    cell_neighbors: np.ndarray, n_cell_neighbors: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each cell c, its neighbour cells of index ≥ c merged into runs of consecutive cell
    indices. Particles sorted by cell occupy consecutive slots per run, so a candidate loop over
    a run streams through memory with no per-cell overhead.

    Returns ``runs`` (n_total, R, 2) of [first cell, last cell + 1) and ``n_runs`` (n_total,).
    The first run of cell c starts at c itself.
    """
    n_total, width = cell_neighbors.shape
    runs = np.zeros((n_total, width, 2), dtype=np.int64)
    n_runs = np.zeros(n_total, dtype=np.int64)
    for c in range(n_total):
        forward = np.sort(cell_neighbors[c, : n_cell_neighbors[c]])
        k = 0
        for q in range(forward.shape[0]):
            other = forward[q]
            if other < c:
                continue
            if k > 0 and runs[c, k - 1, 1] == other:
                runs[c, k - 1, 1] = other + 1
            else:
                runs[c, k, 0] = other
                runs[c, k, 1] = other + 1
                k += 1
        n_runs[c] = k
    return runs, n_runs


@nb.njit(cache=True, parallel=True)
def build_half_list(
    positions: np.ndarray,
    box: np.ndarray,
    r_list: float,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    cell_members: np.ndarray,
    runs: np.ndarray,
    n_runs: np.ndarray,
    capacity: int,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Half neighbour list of the pairs closer than ``r_list`` (nm), minimum image.

    Each pair is listed once, owned by the particle that comes first in cell order (the order
    of ``cell_members``): only neighbour cells of index ≥ c are scanned (``runs`` of
    :func:`forward_cell_ranges`), and in the own cell only later members. The cells must be
    wide enough for the stencil the runs were made from to hold every pair within ``r_list``.

    One pass over the candidates writes at most ``capacity`` partners per particle into a
    scratch buffer, which is then compacted. Returns ``start`` (N + 1,), ``partner`` (M,) and
    the largest partner count; if that exceeds ``capacity`` the list is incomplete and the
    caller must call again with a larger capacity. The partners of i are
    ``partner[start[i]:start[i + 1]]``, in run then cell-member order (deterministic).
    """
    n = positions.shape[0]
    r_list2 = r_list * r_list
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    # positions in cell order: the candidate loop then streams through memory
    sorted_pos = np.empty((n, 3))
    for p in nb.prange(n):
        i = cell_members[p]
        sorted_pos[p, 0] = positions[i, 0]
        sorted_pos[p, 1] = positions[i, 1]
        sorted_pos[p, 2] = positions[i, 2]
    scratch = np.empty((n, capacity), dtype=np.int32)
    counts = np.zeros(n + 1, dtype=np.int64)
    for p in nb.prange(n):
        i = cell_members[p]
        c = cell_of[i]
        xi, yi, zi = sorted_pos[p, 0], sorted_pos[p, 1], sorted_pos[p, 2]
        m = 0
        for q in range(n_runs[c]):
            first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
            last = cell_start[runs[c, q, 1]]
            for s in range(first, last):
                dx = xi - sorted_pos[s, 0]
                dy = yi - sorted_pos[s, 1]
                dz = zi - sorted_pos[s, 2]
                dx -= bx * np.rint(dx * ibx)
                dy -= by * np.rint(dy * iby)
                dz -= bz * np.rint(dz * ibz)
                if dx * dx + dy * dy + dz * dz < r_list2:
                    if m < capacity:
                        scratch[p, m] = s
                    m += 1
        counts[i + 1] = m
    largest = 0
    for i in range(n):
        if counts[i + 1] > largest:
            largest = counts[i + 1]
    if largest > capacity:
        return counts, np.empty(0, dtype=np.int64), largest
    start = np.cumsum(counts)
    partner = np.empty(start[n], dtype=np.int64)
    for p in nb.prange(n):
        i = cell_members[p]
        base = start[i]
        for m in range(start[i + 1] - base):
            partner[base + m] = cell_members[scratch[p, m]]
    return start, partner, largest


@nb.njit(cache=True)
def build_reverse_list(
    n_particles: int, start: np.ndarray, partner: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each particle j, the pair slots k with ``partner[k] == j``, in increasing k.

    Returns ``reverse_start`` (N + 1,) and ``reverse_slot`` (M,).
    """
    m = partner.shape[0]
    counts = np.zeros(n_particles + 1, dtype=np.int64)
    for k in range(m):
        counts[partner[k] + 1] += 1
    for j in range(n_particles):
        counts[j + 1] += counts[j]
    reverse_start = counts.copy()
    fill = counts[:-1].copy()
    reverse_slot = np.empty(m, dtype=np.int64)
    for k in range(m):
        j = partner[k]
        reverse_slot[fill[j]] = k
        fill[j] += 1
    return reverse_start, reverse_slot


@nb.njit(cache=True, parallel=True)
def max_displacement2(positions: np.ndarray, reference: np.ndarray) -> tuple[float, int]:
    """Largest squared displacement (nm²) since ``reference`` and the number of non-finite
    coordinates (a NaN or inf never compares below a threshold, so it is counted apart)."""
    n = positions.shape[0]
    d2 = np.empty(n)
    bad = 0
    for i in nb.prange(n):
        dx = positions[i, 0] - reference[i, 0]
        dy = positions[i, 1] - reference[i, 1]
        dz = positions[i, 2] - reference[i, 2]
        s = dx * dx + dy * dy + dz * dz
        d2[i] = s
        if not (s < 1e300):
            bad += 1
    largest = 0.0
    for i in range(n):
        if d2[i] > largest:
            largest = d2[i]
    return largest, bad
