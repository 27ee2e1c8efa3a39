"""The DPD force of every pair within its cutoff, pair by pair (numba kernels), DESIGN §6.

:func:`mzdpd.kernels.pair_forces.cell_pair_forces` sums the pair forces onto particles; these
kernels write them out one row per pair instead, for Green–Kubo friction estimates from a DPD
run (a closed loop: the friction the engine was given must come back). The pair enumeration
(cell order, layered half stencil of :func:`~mzdpd.kernels.pair_forces.layered_cell_runs`,
per-run image shifts or minimum-image rounding), the table lookups and the noise keys are those
of ``cell_pair_forces``, and the dissipative–random force is the same function,
:func:`~mzdpd.kernels.pair_forces.dissipative_random_force`, so the rows sum to the forces
the engine applies. A pair at r = 0 exerts no force and is not listed.

Two passes: :func:`cell_pair_counts` counts the pairs each slot owns, then
:func:`cell_pair_list` writes them at the slot's offset (the prefix sum of the counts). Each
slot writes only its own rows, so both passes run in parallel over slots without races, and the
output is the same for any number of threads.

Arrays are in cell order (slot p holds particle ``ids[p]``); ``cell_of_slot[p]`` is the cell of
slot p. Units: nm, nm/ps, kJ mol⁻¹ nm⁻¹.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .pair_forces import dissipative_random_force, table_lookup


@nb.njit(cache=True, parallel=True, error_model="numpy")
def cell_pair_counts(
    positions: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    cell_of_slot: np.ndarray,
    cell_start: np.ndarray,
    runs: np.ndarray,
    n_runs: np.ndarray,
    image_shifts,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
) -> np.ndarray:
    """Number of pairs within their cutoff that each slot owns (half stencil), (N,) int64."""
    n = positions.shape[0]
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    max_cutoff2 = cutoff2.max()
    counts = np.zeros(n, dtype=np.int64)
    for p in nb.prange(n):
        c = cell_of_slot[p]
        ti = types[p]
        xi, yi, zi = positions[p, 0], positions[p, 1], positions[p, 2]
        k = 0
        for q in range(n_runs[c]):
            first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
            if image_shifts is not None:
                xq = xi - bx * image_shifts[c, q, 0]
                yq = yi - by * image_shifts[c, q, 1]
                zq = zi - bz * image_shifts[c, q, 2]
            else:
                xq, yq, zq = xi, yi, zi
            for s in range(first, cell_start[runs[c, q, 1]]):
                dx = xq - positions[s, 0]
                dy = yq - positions[s, 1]
                dz = zq - positions[s, 2]
                if image_shifts is None:
                    dx -= bx * np.rint(dx * ibx)
                    dy -= by * np.rint(dy * iby)
                    dz -= bz * np.rint(dz * ibz)
                r2 = dx * dx + dy * dy + dz * dz
                if r2 >= max_cutoff2 or r2 == 0.0:
                    continue
                if r2 >= cutoff2[pair_table_index[ti, types[s]]]:
                    continue
                k += 1
        counts[p] = k
    return counts


@nb.njit(cache=True, parallel=True, error_model="numpy")
def cell_pair_list(
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    ids: np.ndarray,
    box: np.ndarray,
    cell_of_slot: np.ndarray,
    cell_start: np.ndarray,
    runs: np.ndarray,
    n_runs: np.ndarray,
    image_shifts,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    force_table: np.ndarray,
    friction_parallel,
    friction_perpendicular,
    root_friction_parallel,
    root_friction_perpendicular,
    noise_key,
    noise_scale: float,
    offsets: np.ndarray,
    pair_ids: np.ndarray,
    pair_force: np.ndarray,
    pair_distance: np.ndarray,
) -> None:
    """Every pair within its cutoff: ``pair_ids[k] = (ids[p], ids[s])``, ``pair_force[k]`` the
    total DPD force on ``ids[p]`` from ``ids[s]`` (kJ mol⁻¹ nm⁻¹), ``pair_distance[k]`` = r (nm).

    Slot p writes rows ``offsets[p]:offsets[p + 1]`` (``offsets`` the prefix sum of
    :func:`cell_pair_counts`, length N + 1). The other arguments are those of
    :func:`~mzdpd.kernels.pair_forces.cell_pair_forces`, with ``None`` for absent terms.
    """
    n = positions.shape[0]
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    max_cutoff2 = cutoff2.max()
    for p in nb.prange(n):
        c = cell_of_slot[p]
        ti = types[p]
        idi = ids[p]
        xi, yi, zi = positions[p, 0], positions[p, 1], positions[p, 2]
        vxi, vyi, vzi = velocities[p, 0], velocities[p, 1], velocities[p, 2]
        row = offsets[p]
        for q in range(n_runs[c]):
            first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
            if image_shifts is not None:
                xq = xi - bx * image_shifts[c, q, 0]
                yq = yi - by * image_shifts[c, q, 1]
                zq = zi - bz * image_shifts[c, q, 2]
            else:
                xq, yq, zq = xi, yi, zi
            for s in range(first, cell_start[runs[c, q, 1]]):
                dx = xq - positions[s, 0]
                dy = yq - positions[s, 1]
                dz = zq - positions[s, 2]
                if image_shifts is None:
                    dx -= bx * np.rint(dx * ibx)
                    dy -= by * np.rint(dy * iby)
                    dz -= bz * np.rint(dz * ibz)
                r2 = dx * dx + dy * dy + dz * dz
                if r2 >= max_cutoff2 or r2 == 0.0:
                    continue
                t = pair_table_index[ti, types[s]]
                if r2 >= cutoff2[t]:
                    continue
                r = math.sqrt(r2)
                inv_r = 1.0 / r
                ex = dx * inv_r
                ey = dy * inv_r
                ez = dz * inv_r
                sg = r * inv_dr[t]
                f_radial = table_lookup(force_table, t, sg)
                fx = 0.0
                fy = 0.0
                fz = 0.0
                if friction_parallel is not None:
                    f_dr, fx, fy, fz = dissipative_random_force(
                        ex,
                        ey,
                        ez,
                        vxi - velocities[s, 0],
                        vyi - velocities[s, 1],
                        vzi - velocities[s, 2],
                        t,
                        sg,
                        idi,
                        ids[s],
                        friction_parallel,
                        friction_perpendicular,
                        root_friction_parallel,
                        root_friction_perpendicular,
                        noise_key,
                        noise_scale,
                    )
                    f_radial += f_dr
                fx += f_radial * ex
                fy += f_radial * ey
                fz += f_radial * ez
                pair_ids[row, 0] = idi
                pair_ids[row, 1] = ids[s]
                pair_force[row, 0] = fx
                pair_force[row, 1] = fy
                pair_force[row, 2] = fz
                pair_distance[row] = r
                row += 1
