"""One pair traversal for every DPD pair kernel (numba kernels), docs/design.md §6.

The candidates of the layered half stencil (:func:`mzdpd.kernels.cells.layered_cell_runs`)
are enumerated once, here, in :func:`traverse_layer`: for each slot p of a layer (cell order),
for each run of its stencil, for each slot s of the run, the separation r_ps (the run's
periodic image shift, or minimum-image rounding when images are not unique), the register-only
cutoff test, and the type-pair row t. Each pair within its cutoff is handed to the evaluator
``kind`` selects (as HOOMD-blue pairs one neighbour loop with per-potential evaluators):

* ``FORCES``: F^C + F^D + F^R (:func:`~mzdpd.kernels.pair_forces.pair_force`); the force on p
  is summed in registers, the reaction written to s; pair energy and virial r ⊗ F on steps that
  observe them.
* ``SWEEP``: the exact Shardlow update of the pair's relative velocity
  (:func:`~mzdpd.kernels.integrate.shardlow_pair_update`), in place, in sweep order; the virial
  r ⊗ (μ Δu)/Δt.
* ``CONSERVATIVE``: −∇U and ∇²U per particle, for the configurational temperature, and the
  conservative pair virial Σ r_ij·F^C_ij of the pairs each slot owns (for the conservative
  pressure), when ``out6`` has a seventh column.
* ``PAIR_COUNT`` and ``PAIR_ROWS``: the pairs each slot owns, counted, then written one row
  each (force, distance, original indices) at the slot's offset.
* ``PAIR_KEYS``: after ``PAIR_COUNT``, the key i·N + j (original indices, i < j) of each pair
  at the slot's offset: the pair list of the pairwise memory (:mod:`mzdpd.kernels.memory`).
* ``MEMORY``: the exact coupling flow of the pair's relative velocity and auxiliary variables
  (:func:`~mzdpd.kernels.memory_pair.couple_pair`) on the rows of the ``PAIR_KEYS`` list
  built on the same cell sort (row ``offsets[p] + m`` for the m-th pair p owns), then, if the
  ``memory`` tuple asks for it, the exact OU step of the pair's ζ; in place, in sweep order.

``kind`` is a constant at every call site and the traversal is inlined there, so the compiler
folds the dispatch away: each kernel is the loop with its evaluator and nothing else. To add a
pair evaluator: give it a kind constant, its per-pair function
in its own module, and a branch in the pair body below; its per-particle outputs go through the
``out3``/``out1``/``out6`` arrays or new arguments.

The phase driver :func:`sweep_layers` runs the layers of the race-free phases of
:func:`~mzdpd.kernels.cells.layer_phases` (layers of one phase in parallel), so every kernel is
free of races and its result does not depend on the thread count. Arrays are in cell order;
``ids[p]`` is the original index of slot p (the noise is keyed by it). Absent friction tables
are passed as any (1, 1) array with their flag off (one compiled version for every model).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .cells import layer_of_task, layer_phases
from .integrate import shardlow_pair_update
from .memory_pair import couple_pair, fill_normals, idle_memory, ou_update
from .pair_forces import conservative_observables, pair_force, table_energy

FORCES = 0
SWEEP = 1
CONSERVATIVE = 2
PAIR_COUNT = 3
PAIR_ROWS = 4
PAIR_KEYS = 5
MEMORY = 6


@nb.njit(cache=True, inline="always", error_model="numpy")
def traverse_layer(
    kind: int,
    layer: int,
    cells_per_layer: int,
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    ids: np.ndarray,
    masses: np.ndarray,
    box: np.ndarray,
    geometry: tuple,
    pair_tables: tuple,
    friction_tables: tuple,
    friction_flags: tuple,
    parameters: tuple,
    observe: bool,
    outputs: tuple,
    memory: tuple,
) -> None:
    """Visit every pair that the slots of ``layer`` own and apply the evaluator ``kind``.

    ``geometry`` = (cell_start, runs, n_runs, image shifts, unique images) of the cells (see
    :func:`~mzdpd.kernels.cells.layered_cell_runs`); ``pair_tables`` = (pair_table_index,
    cutoff², 1/Δr, force table, energy table); ``parameters`` = (noise key of the step,
    √(2 k_BT/Δt), k_BT, Δt); ``outputs`` = (out3, out1, out6, offsets, pair_ids).
    ``friction_tables`` = (γ∥, γ⊥, √γ∥, √γ⊥, a∥, a⊥, μ per type pair as a (1, n_pairs) row);
    ``friction_flags`` = (has friction forces, has γ⊥, has noise). Outputs by kind:
    FORCES: ``out3`` force (added), ``out1`` pair energy and ``out6`` virial of the pairs p owns
    (set, when ``observe``); SWEEP: ``velocities`` updated, ``out6`` virial (set, when
    ``observe``); CONSERVATIVE: ``out3`` −∇U and ``out1`` ∇²U (added), and ``out6[p, 6]`` the
    conservative virial Σ r_ps·F^C_ps = Σ f(r) r of the pairs p owns (set, when ``out6`` has
    seven columns; kJ/mol); PAIR_COUNT: ``offsets[p]``
    the number of pairs p owns; PAIR_ROWS: rows ``offsets[p]``… of ``pair_ids`` (original
    indices), ``out3`` (force on the first from the second) and ``out1`` (distance);
    PAIR_KEYS: ``pair_ids[offsets[p] + m, 0]`` the key min·N + max of the original indices of
    the m-th pair p owns (N = len(positions)); MEMORY: ``velocities`` and ζ (``memory``, see
    :mod:`mzdpd.kernels.memory_pair`) of row ``offsets[p] + m`` updated (pairs oriented from the
    lower original index; the relax noise keyed by the two original indices).
    """
    cell_start, runs, n_runs, image_shifts, unique_images = geometry
    pair_table_index, cutoff2, inv_dr, force_table, energy_table = pair_tables
    noise_key, noise_scale, kT, dt = parameters
    out3, out1, out6, offsets, pair_ids = outputs
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    max_cutoff2 = cutoff2.max()
    inv_dt = 1.0 / dt
    first_cell = layer * cells_per_layer
    # the OU normals of one pair (one buffer per layer: layers may run on different threads)
    normals = np.empty(3 * memory[0].shape[1] if kind == MEMORY else 0)
    c = first_cell
    for p in range(cell_start[first_cell], cell_start[first_cell + cells_per_layer]):
        # the cell of slot p: slots run through the layer's cells in order
        while cell_start[c + 1] <= p:
            c += 1
        ti = types[p]
        idi = ids[p]
        xi, yi, zi = positions[p, 0], positions[p, 1], positions[p, 2]
        vxi, vyi, vzi = velocities[p, 0], velocities[p, 1], velocities[p, 2]
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        ei = 0.0
        wxx = 0.0
        wyy = 0.0
        wzz = 0.0
        wxy = 0.0
        wxz = 0.0
        wyz = 0.0
        w_conservative = 0.0
        row = 0
        if kind == PAIR_ROWS or kind == PAIR_KEYS or kind == MEMORY:
            row = offsets[p]
        for q in range(n_runs[c]):
            first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
            if unique_images:
                # the run's periodic image, once per run: no rounding per candidate
                xq = xi - bx * image_shifts[c, q, 0]
                yq = yi - by * image_shifts[c, q, 1]
                zq = zi - bz * image_shifts[c, q, 2]
            else:
                xq, yq, zq = xi, yi, zi
            for s in range(first, cell_start[runs[c, q, 1]]):
                dx = xq - positions[s, 0]
                dy = yq - positions[s, 1]
                dz = zq - positions[s, 2]
                if not unique_images:
                    dx -= bx * np.rint(dx * ibx)
                    dy -= by * np.rint(dy * iby)
                    dz -= bz * np.rint(dz * ibz)
                r2 = dx * dx + dy * dy + dz * dz
                # most candidates fail this register-only test: no table loads for them
                if r2 >= max_cutoff2 or r2 == 0.0:
                    continue
                t = pair_table_index[ti, types[s]]
                if r2 >= cutoff2[t]:
                    continue
                if kind == PAIR_COUNT:
                    row += 1
                elif kind == PAIR_KEYS:
                    ids_s = ids[s]
                    if idi < ids_s:
                        pair_ids[row, 0] = idi * positions.shape[0] + ids_s
                    else:
                        pair_ids[row, 0] = ids_s * positions.shape[0] + idi
                    row += 1
                elif kind == MEMORY:
                    ids_s = ids[s]
                    if idi < ids_s:
                        couple_pair(row, p, s, dx, dy, dz, r2, t, velocities, masses, memory)
                    else:
                        couple_pair(row, s, p, -dx, -dy, -dz, r2, t, velocities, masses, memory)
                    if memory[6]:
                        fill_normals(memory[7], idi, ids_s, normals)
                        ou_update(memory[0], row, memory[8], memory[9], normals)
                    row += 1
                elif kind == FORCES or kind == PAIR_ROWS:
                    fx, fy, fz, sg, r = pair_force(
                        dx,
                        dy,
                        dz,
                        r2,
                        t,
                        inv_dr,
                        force_table,
                        vxi - velocities[s, 0],
                        vyi - velocities[s, 1],
                        vzi - velocities[s, 2],
                        idi,
                        ids[s],
                        friction_tables,
                        friction_flags,
                        noise_key,
                        noise_scale,
                    )
                    if kind == PAIR_ROWS:
                        pair_ids[row, 0] = idi
                        pair_ids[row, 1] = ids[s]
                        out3[row, 0] = fx
                        out3[row, 1] = fy
                        out3[row, 2] = fz
                        out1[row] = r
                        row += 1
                    else:
                        if observe:
                            ei += table_energy(force_table, energy_table, t, sg, 1.0 / inv_dr[t])
                        fxi += fx
                        fyi += fy
                        fzi += fz
                        out3[s, 0] -= fx
                        out3[s, 1] -= fy
                        out3[s, 2] -= fz
                        if observe:
                            wxx += dx * fx
                            wyy += dy * fy
                            wzz += dz * fz
                            wxy += dx * fy
                            wxz += dx * fz
                            wyz += dy * fz
                elif kind == SWEEP:
                    jx, jy, jz = shardlow_pair_update(
                        p,
                        s,
                        dx,
                        dy,
                        dz,
                        r2,
                        t,
                        inv_dr,
                        velocities,
                        masses,
                        idi,
                        ids[s],
                        friction_tables,
                        friction_flags,
                        noise_key,
                        kT,
                    )
                    if observe:
                        wxx += dx * jx * inv_dt
                        wyy += dy * jy * inv_dt
                        wzz += dz * jz * inv_dt
                        wxy += dx * jy * inv_dt
                        wxz += dx * jz * inv_dt
                        wyz += dy * jz * inv_dt
                elif kind == CONSERVATIVE:
                    scale, lap = conservative_observables(r2, t, inv_dr, force_table)
                    # r·F^C = (f/r) r² of the pair: the conservative part of the virial
                    w_conservative += scale * r2
                    out3[p, 0] += scale * dx
                    out3[p, 1] += scale * dy
                    out3[p, 2] += scale * dz
                    out3[s, 0] -= scale * dx
                    out3[s, 1] -= scale * dy
                    out3[s, 2] -= scale * dz
                    out1[p] += lap
                    out1[s] += lap
        if kind == PAIR_COUNT:
            offsets[p] = row
        elif kind == CONSERVATIVE and out6.shape[1] > 6:
            out6[p, 6] = w_conservative
        elif kind == FORCES:
            out3[p, 0] += fxi
            out3[p, 1] += fyi
            out3[p, 2] += fzi
        if observe and (kind == FORCES or kind == SWEEP):
            if kind == FORCES:
                out1[p] = ei
            out6[p, 0] = wxx
            out6[p, 1] = wyy
            out6[p, 2] = wzz
            out6[p, 3] = wxy
            out6[p, 4] = wxz
            out6[p, 5] = wyz


@nb.njit(cache=True, inline="always", error_model="numpy")
def sweep_layers(
    kind: int,
    n_layers: int,
    cells_per_layer: int,
    parallel_layers: bool,
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    ids: np.ndarray,
    masses: np.ndarray,
    box: np.ndarray,
    geometry: tuple,
    pair_tables: tuple,
    friction_tables: tuple,
    friction_flags: tuple,
    parameters: tuple,
    observe: bool,
    outputs: tuple,
    memory: tuple,
) -> None:
    """:func:`traverse_layer` over every layer, phase by phase (the layers of one phase in
    parallel when compiled with ``parallel=True``, else in order)."""
    n_phases, n_tasks = layer_phases(n_layers, parallel_layers)
    for phase in range(n_phases):
        for task in nb.prange(n_tasks):
            layer = layer_of_task(phase, task, n_layers, parallel_layers)
            if layer < 0:
                continue
            traverse_layer(
                kind,
                layer,
                cells_per_layer,
                positions,
                velocities,
                types,
                ids,
                masses,
                box,
                geometry,
                pair_tables,
                friction_tables,
                friction_flags,
                parameters,
                observe,
                outputs,
                memory,
            )


@nb.njit(cache=True, parallel=True, error_model="numpy")
def pair_kernel(
    kind: int,
    n_layers: int,
    cells_per_layer: int,
    parallel_layers: bool,
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    ids: np.ndarray,
    masses: np.ndarray,
    box: np.ndarray,
    geometry: tuple,
    pair_tables: tuple,
    friction_tables: tuple,
    friction_flags: tuple,
    parameters: tuple,
    observe: bool,
    outputs: tuple,
) -> None:
    """:func:`sweep_layers` as a kernel of its own, for one evaluation from Python (the force
    of one state, the pair rows of a Green–Kubo sample). ``out3``, ``out1`` are zeroed first
    for the kinds that add to them (FORCES, CONSERVATIVE); see :func:`traverse_layer`."""
    out3, out1 = outputs[0], outputs[1]
    if kind == FORCES or kind == CONSERVATIVE:
        for p in nb.prange(out3.shape[0]):
            out3[p, 0] = 0.0
            out3[p, 1] = 0.0
            out3[p, 2] = 0.0
            if kind == CONSERVATIVE:
                out1[p] = 0.0
    sweep_layers(
        kind,
        n_layers,
        cells_per_layer,
        parallel_layers,
        positions,
        velocities,
        types,
        ids,
        masses,
        box,
        geometry,
        pair_tables,
        friction_tables,
        friction_flags,
        parameters,
        observe,
        outputs,
        idle_memory(),
    )
