"""Verlet neighbour lists built from cell lists (numba kernels).

A half list holds each pair {i, j} with r_ij < r_list = r_c + skin once, owned by the lower
index i (``start[i]:start[i + 1]`` of ``partner``); the reverse list gives, for each particle j,
the pair slots k in which it is the partner. Forces computed per pair slot and gathered through
both lists are summed in a fixed order, so results are bit-identical for any thread count.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def minimum_image(d: float, edge: float, inv_edge: float) -> float:
    """Minimum-image component of a separation along one periodic edge."""
    return d - edge * np.rint(d * inv_edge)


@nb.njit(cache=True, parallel=True)
def build_half_list(
    positions: np.ndarray,
    box: np.ndarray,
    r_list: float,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    cell_members: np.ndarray,
    cell_neighbors: np.ndarray,
    n_cell_neighbors: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Half neighbour list of pairs (i < j) closer than ``r_list`` (nm), minimum image.

    Returns ``start`` (N + 1,) and ``partner`` (M,). The cell edge must be at least ``r_list``.
    """
    n = positions.shape[0]
    r_list2 = r_list * r_list
    inv_box = 1.0 / box
    counts = np.zeros(n + 1, dtype=np.int64)
    for i in nb.prange(n):
        c = cell_of[i]
        xi, yi, zi = positions[i, 0], positions[i, 1], positions[i, 2]
        m = 0
        for q in range(n_cell_neighbors[c]):
            other = cell_neighbors[c, q]
            for s in range(cell_start[other], cell_start[other + 1]):
                j = cell_members[s]
                if j <= i:
                    continue
                dx = minimum_image(xi - positions[j, 0], box[0], inv_box[0])
                dy = minimum_image(yi - positions[j, 1], box[1], inv_box[1])
                dz = minimum_image(zi - positions[j, 2], box[2], inv_box[2])
                if dx * dx + dy * dy + dz * dz < r_list2:
                    m += 1
        counts[i + 1] = m
    start = np.cumsum(counts)
    partner = np.empty(start[n], dtype=np.int64)
    for i in nb.prange(n):
        c = cell_of[i]
        xi, yi, zi = positions[i, 0], positions[i, 1], positions[i, 2]
        m = start[i]
        for q in range(n_cell_neighbors[c]):
            other = cell_neighbors[c, q]
            for s in range(cell_start[other], cell_start[other + 1]):
                j = cell_members[s]
                if j <= i:
                    continue
                dx = minimum_image(xi - positions[j, 0], box[0], inv_box[0])
                dy = minimum_image(yi - positions[j, 1], box[1], inv_box[1])
                dz = minimum_image(zi - positions[j, 2], box[2], inv_box[2])
                if dx * dx + dy * dy + dz * dz < r_list2:
                    partner[m] = j
                    m += 1
    return start, partner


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
