"""The DPD force of every pair within its cutoff, pair by pair (numba kernels), docs/design.md §6.

The engine sums the pair forces onto particles; these kernels write them out one row per pair
instead, for Green–Kubo friction estimates from a DPD run (a closed loop: the friction the
engine was given must come back). They are the one pair traversal of
:mod:`mzdpd.kernels.traversal` with its ``PAIR_COUNT`` and ``PAIR_ROWS`` evaluators: the pair
enumeration, the table lookups, the noise keys and the force
(:func:`~mzdpd.kernels.pair_forces.pair_force`) are those of the engine's force kernel, so the
rows sum to the forces the engine applies. A pair at r = 0 exerts no force and is not listed.

Two passes: :func:`cell_pair_counts` counts the pairs each slot owns, then
:func:`cell_pair_list` writes them at the slot's offset (the prefix sum of the counts). Each
slot writes only its own rows, so the output is the same for any number of threads.

Arrays are in cell order (slot p holds particle ``ids[p]``). Units: nm, nm/ps,
kJ mol⁻¹ nm⁻¹.
"""

from __future__ import annotations

import numpy as np

from .traversal import PAIR_COUNT, PAIR_ROWS, pair_kernel


def cell_pair_counts(
    positions: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    n_cells: np.ndarray,
    parallel_layers: bool,
    cell_start: np.ndarray,
    cell_geometry: tuple,
    tables: tuple,
) -> np.ndarray:
    """Number of pairs within their cutoff that each slot owns (half stencil), (N,) int64.

    ``cell_geometry`` = (runs, n_runs, image shifts, unique images) of
    :func:`~mzdpd.kernels.cells.layered_cell_runs`; ``tables`` = (pair_table_index, cutoff2,
    inv_dr, force table, energy table)."""
    n = positions.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    runs, n_runs, shifts, unique = cell_geometry
    none = np.zeros((1, 1))
    pair_kernel(
        PAIR_COUNT,
        n_cells[0],
        n_cells[1] * n_cells[2],
        parallel_layers,
        positions,
        np.zeros((n, 3)),
        types,
        np.arange(n, dtype=np.int64),
        np.ones(n),
        box,
        (cell_start, runs, n_runs, shifts, unique),
        tables,
        (none,) * 7,
        (False, False, False),
        (np.uint64(0), 0.0, 0.0, 1.0),
        False,
        (np.zeros((1, 3)), np.zeros(1), np.zeros((1, 6)), counts, np.zeros((1, 2), np.int64)),
    )
    return counts


def cell_pair_list(
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    ids: np.ndarray,
    box: np.ndarray,
    n_cells: np.ndarray,
    parallel_layers: bool,
    cell_start: np.ndarray,
    cell_geometry: tuple,
    tables: tuple,
    friction_tables: tuple,
    friction_flags: tuple,
    noise_key: np.uint64,
    noise_scale: float,
    offsets: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pair within its cutoff: ``pair_ids[k] = (ids[p], ids[s])``, ``pair_force[k]`` the
    total DPD force on ``ids[p]`` from ``ids[s]`` (kJ mol⁻¹ nm⁻¹), ``pair_distance[k]`` = r (nm).

    Slot p writes rows ``offsets[p]:offsets[p + 1]`` (``offsets`` the prefix sum of
    :func:`cell_pair_counts`, length N + 1). Friction tables and flags as in
    :func:`~mzdpd.kernels.traversal.traverse_layer`.
    """
    n_pairs = int(offsets[-1])
    pair_ids = np.empty((n_pairs, 2), dtype=np.int64)
    pair_force = np.empty((n_pairs, 3))
    pair_distance = np.empty(n_pairs)
    runs, n_runs, shifts, unique = cell_geometry
    pair_kernel(
        PAIR_ROWS,
        n_cells[0],
        n_cells[1] * n_cells[2],
        parallel_layers,
        positions,
        velocities,
        types,
        ids,
        np.ones(positions.shape[0]),
        box,
        (cell_start, runs, n_runs, shifts, unique),
        tables,
        friction_tables,
        friction_flags,
        (noise_key, noise_scale, 0.0, 1.0),
        False,
        (pair_force, pair_distance, np.zeros((1, 6)), offsets, pair_ids),
    )
    return pair_ids, pair_force, pair_distance
