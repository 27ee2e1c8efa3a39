"""Pairwise memory by auxiliary variables (numba kernels: arrays in, arrays out).

A pair (i, j), i < j, at distance r (r_ij = r_i − r_j, e = r_ij/r, v_ij = v_i − v_j, reduced
mass μ = m_i m_j/(m_i + m_j)) carries S lab-frame 3-vectors ζ_k (units √(kJ/mol)), the
auxiliary *slots*. With B_k(r) = b∥k(r) ee + b⊥k(r) (1 − ee) (b_Xk in √(amu) ps⁻¹):

    dp_i = F^C_i dt + Σ_j Σ_k B_k ζ_k,ij dt,        dp_j gets −B_k ζ_k,ij
    dζ = −B v_ij dt + A ζ dt + noise,     A block diagonal, stationary law N(0, k_BT 1)

An exponential mode is one slot, A = −1/τ, b = √a: dζ_k = −B_k v dt − ζ_k/τ dt +
√(2 k_BT/τ) dW_k and the kernel a e^{−t/τ}. An oscillatory mode is two slots (y, z) with
A = [[0, Ω], [−Ω, −2/τ]] acting on them per spatial component, noise √(4 k_BT/τ) dW on z only,
and couplings b = (b_y, b_z); its kernel is bᵀe^{At}b = e^{−t/τ}[a cos ωt + c sin ωt/(ωτ)]
(:mod:`mzdpd.model.memory_modes` derives it). exp(−β(H + Σ|ζ|²/2)) is stationary, momentum is
conserved pair by pair, and eliminating ζ gives the memory kernel with noise correlation
k_BT K.

Sub-steps at fixed positions, each exact:

* Ornstein–Uhlenbeck, ζ ← M ζ + L ξ per block, M = e^{Ah}, L Lᵀ = k_BT(1 − M Mᵀ) (for an
  exponential slot f = e^{−h/τ}, σ = √(k_BT (1 − f²))), passed per slot as
  ``ou[k] = (M_kk, M_kq, L_kk, L_kq)`` with ``partner[k] = q`` the other slot of its block
  (q = k for an exponential slot); ξ a standard normal 3-vector keyed by (step, i, j, slot,
  component) (counter based, see :mod:`mzdpd.kernels.rng`).
* Coupling, one pair at a time (a sequential sweep, like Shardlow's). Along e, with
  x = √μ (v_ij·e), c_k = ζ_k·e and ω_k = b∥k/√μ (ps⁻¹):  dx/dt = Σ_k ω_k c_k, dc_k/dt = −ω_k x.
  The generator e₀wᵀ − weᵀ₀, w = (0, ω_1 … ω_K), is antisymmetric of rank 2 and its square is
  −Ω² times the projector on span(e₀, ŵ), Ω = |w|; so the flow over h rotates (x, s = ŵ·c) by
  the angle Ωh and leaves the part of c orthogonal to ŵ alone:
      x' = x cos Ωh + s sin Ωh,   s' = s cos Ωh − x sin Ωh,   c_k' = c_k + (s' − s) ω_k/Ω.
  Each of the two directions across e rotates the same way with ω⊥k = b⊥k/√μ (done as vectors
  orthogonal to e). The change of v_ij, Δu = (x' − x)/√μ, is shared as Δv_i = (μ/m_i)Δu,
  Δv_j = −(μ/m_j)Δu: momentum is exact and x² + Σ_k c_k² (the pair's relative kinetic energy
  plus its ½Σ|ζ|², times 2) is kept to round-off for any h.

A pair list is kept as int64 keys i·N + j (i < j, original particle indices). The engine keeps
it in the order of its one pair traversal (:func:`memory_pair_rows`, the coupling its
``MEMORY`` evaluator, :func:`memory_couple`); a list from Python (:func:`sorted_pair_keys`,
:class:`~mzdpd.dpd.memory.PairMemory`) is sorted, and its sweep :func:`memory_sweep` takes it as
the arrays ``first`` = i and ``second`` = j of those keys, in key order. The per-pair parts
(normals, the OU update, the coupling rotation) are in :mod:`mzdpd.kernels.memory_pair`. b_Xk are
tabulated per type-pair row t as ``root_amplitude[t, k, :]`` on the grid r_n = n Δr of the model
tables (Δr = r_c/(n − 1), one padding column), linearly interpolated: the kernel a pair sees is
(interpolated b)², non-negative by construction. A pair at r ≥ r_c(t) has B = 0 (ζ still
relaxes); a pair at r = 0 has no direction and is not coupled. Every kernel here is
deterministic; the parallel ones give the same bits for any number of threads.
"""

from __future__ import annotations

import math
import types

import numba as nb
import numpy as np

from .cells import assign_cells, cell_grid, gather_wrapped, layered_cell_runs
from .memory_pair import (
    couple_pair,
    draw_equilibrium,
    fill_normals,
    idle_memory,
    mode_lookup,
    ou_update,
)
from .traversal import MEMORY, PAIR_COUNT, PAIR_KEYS, sweep_layers


@nb.njit(cache=True, parallel=True)
def relax_auxiliary(
    zeta: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    ou: np.ndarray,
    partner: np.ndarray,
    noise_key: np.uint64,
) -> None:
    """Exact OU update of every pair and slot over one sub-step h, in place (:func:`ou_update`;
    for an exponential slot ζ_k ← e^{−h/τ_k} ζ_k + √(k_BT(1 − e^{−2h/τ_k})) ξ, √(kJ/mol)).
    Pairs are independent: parallel, and the same bits for any thread count."""
    n_modes = zeta.shape[1]
    for p in nb.prange(first.shape[0]):
        i = first[p]
        j = second[p]
        normals = np.empty(3 * n_modes)
        fill_normals(noise_key, i, j, normals)
        ou_update(zeta, p, ou, partner, normals)


@nb.njit(cache=True, error_model="numpy")
def memory_sweep(
    positions: np.ndarray,
    velocities: np.ndarray,
    masses: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    zeta: np.ndarray,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    root_amplitude_parallel: np.ndarray,
    root_amplitude_perpendicular: np.ndarray,
    has_perpendicular: bool,
    h: float,
    reverse: bool,
    ou: np.ndarray,
    partner: np.ndarray,
    relax: bool,
    noise_key: np.uint64,
) -> None:
    """Exact coupling flow (:func:`~mzdpd.kernels.memory_pair.couple_pair`) of each listed
    pair over ``h`` (ps), pair after pair, in place on ``velocities`` (nm/ps, original order)
    and ``zeta`` (one row per pair), serially in pair order, or in reverse pair order with
    ``reverse`` (the mirror image of the forward sweep). The engine sweeps its pairs in the
    order of its pair traversal instead (kind ``MEMORY``); this sweep over a given pair list
    serves :class:`~mzdpd.dpd.memory.PairMemory`.

    With ``relax`` each pair's ζ also gets the OU update of :func:`relax_auxiliary`
    (``ou``, ``partner`` for its sub-step, noise under ``noise_key``): before its coupling in
    a forward sweep, after it in a reverse one. The OU update of pair p touches only ζ_p, so it
    commutes with the coupling of every other pair: fused or in a separate pass, the result is
    the same. ``has_perpendicular`` False leaves the transverse coupling out. Positions may be
    unwrapped; r_ij is the minimum image.
    """
    n_pairs = first.shape[0]
    n_modes = zeta.shape[1]
    if n_modes == 0:
        return
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    normals = np.empty(3 * n_modes)
    memory = (
        zeta,
        root_amplitude_parallel,
        root_amplitude_perpendicular,
        has_perpendicular,
        inv_dr,
        h,
    )
    for q in range(n_pairs):
        p = n_pairs - 1 - q if reverse else q
        i = first[p]
        j = second[p]
        if relax and not reverse:
            fill_normals(noise_key, i, j, normals)
            ou_update(zeta, p, ou, partner, normals)
        dx = positions[i, 0] - positions[j, 0]
        dy = positions[i, 1] - positions[j, 1]
        dz = positions[i, 2] - positions[j, 2]
        dx -= bx * np.rint(dx * ibx)
        dy -= by * np.rint(dy * iby)
        dz -= bz * np.rint(dz * ibz)
        r2 = dx * dx + dy * dy + dz * dz
        t = pair_table_index[types[i], types[j]]
        if r2 < cutoff2[t] and r2 > 0.0:
            couple_pair(p, i, j, dx, dy, dz, r2, t, velocities, masses, memory)
        if relax and reverse:
            fill_normals(noise_key, i, j, normals)
            ou_update(zeta, p, ou, partner, normals)


@nb.njit(cache=True)
def carry_over(
    old_keys: np.ndarray,
    old_zeta: np.ndarray,
    new_keys: np.ndarray,
    n_particles: int,
    noise_key: np.uint64,
    kT: float,
) -> tuple[np.ndarray, int]:
    """ζ for the pair list ``new_keys``: a pair also in ``old_keys`` keeps its ζ, a new pair
    draws ζ fresh from N(0, k_BT) per component (counter based under ``noise_key``). A serial
    two-pointer merge of the two sorted key lists. Returns (ζ of shape (len(new_keys), K, 3),
    the number of pairs kept), or (empty, −1) if either key list is not strictly increasing."""
    n_modes = old_zeta.shape[1]
    n_new = new_keys.shape[0]
    for a in range(1, n_new):
        if new_keys[a] <= new_keys[a - 1]:
            return np.empty((0, n_modes, 3)), -1
    for a in range(1, old_keys.shape[0]):
        if old_keys[a] <= old_keys[a - 1]:
            return np.empty((0, n_modes, 3)), -1
    zeta = np.empty((n_new, n_modes, 3))
    root_kT = math.sqrt(kT)
    a = 0
    n_old = old_keys.shape[0]
    kept = 0
    for b in range(n_new):
        key = new_keys[b]
        while a < n_old and old_keys[a] < key:
            a += 1  # a pair that left the list: its ζ is dropped
        if a < n_old and old_keys[a] == key:
            for k in range(n_modes):
                for c in range(3):
                    zeta[b, k, c] = old_zeta[a, k, c]
            a += 1
            kept += 1
        else:
            i = key // n_particles
            draw_equilibrium(zeta, b, noise_key, i, key - i * n_particles, root_kT)
    return zeta, kept


@nb.njit(cache=True, error_model="numpy")
def memory_pair_forces(
    positions: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    zeta: np.ndarray,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    root_amplitude_parallel: np.ndarray,
    root_amplitude_perpendicular: np.ndarray,
    has_perpendicular: bool,
) -> np.ndarray:
    """The memory force on i of each pair, F_ij = Σ_k B_k(r) ζ_k over the slots k
    (kJ mol⁻¹ nm⁻¹), (P, 3);
    j gets −F_ij. Zero for pairs at r ≥ r_c or r = 0. Serial: a diagnostic, O(P)."""
    n_pairs = first.shape[0]
    n_modes = zeta.shape[1]
    out = np.zeros((n_pairs, 3))
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    for p in range(n_pairs):
        i = first[p]
        j = second[p]
        dx = positions[i, 0] - positions[j, 0]
        dy = positions[i, 1] - positions[j, 1]
        dz = positions[i, 2] - positions[j, 2]
        dx -= bx * np.rint(dx * ibx)
        dy -= by * np.rint(dy * iby)
        dz -= bz * np.rint(dz * ibz)
        r2 = dx * dx + dy * dy + dz * dz
        t = pair_table_index[types[i], types[j]]
        if r2 >= cutoff2[t] or r2 == 0.0:
            continue
        r = math.sqrt(r2)
        ex = dx / r
        ey = dy / r
        ez = dz / r
        sg = r * inv_dr[t]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        for k in range(n_modes):
            c_par = ex * zeta[p, k, 0] + ey * zeta[p, k, 1] + ez * zeta[p, k, 2]
            b_par = mode_lookup(root_amplitude_parallel, t, k, sg)
            if not has_perpendicular:
                fx += b_par * c_par * ex
                fy += b_par * c_par * ey
                fz += b_par * c_par * ez
            else:
                b_perp = mode_lookup(root_amplitude_perpendicular, t, k, sg)
                fx += b_par * c_par * ex + b_perp * (zeta[p, k, 0] - c_par * ex)
                fy += b_par * c_par * ey + b_perp * (zeta[p, k, 1] - c_par * ey)
                fz += b_par * c_par * ez + b_perp * (zeta[p, k, 2] - c_par * ez)
        out[p, 0] = fx
        out[p, 1] = fy
        out[p, 2] = fz
    return out


@nb.njit(cache=True)
def auxiliary_second_moments(zeta: np.ndarray) -> np.ndarray:
    """⟨ζ_k,α²⟩ over pairs and the three components, per slot k (kJ/mol); k_BT in
    equilibrium. Summed serially in pair order: the same bits every time."""
    n_pairs = zeta.shape[0]
    n_modes = zeta.shape[1]
    out = np.zeros(n_modes)
    if n_pairs == 0:
        return out
    for p in range(n_pairs):
        for k in range(n_modes):
            out[k] += zeta[p, k, 0] ** 2 + zeta[p, k, 1] ** 2 + zeta[p, k, 2] ** 2
    return out / (3.0 * n_pairs)


# ---- the engine's memory sub-steps over its one pair traversal ------------------------------
#
# The engine keeps its pair list in the order of its pair traversal over the current cell sort
# (the rows of kind PAIR_KEYS: slot p's pairs at offsets[p], …), so that the coupling, an
# evaluator of that traversal (kind MEMORY), finds the ζ of the m-th pair slot p owns at row
# offsets[p] + m without a search. ``start``/``count`` (N,), by original index, say where the
# rows of the pairs each particle owned lie, for the carry-over to the next list.

_NO_FRICTION = (np.zeros((1, 1)),) * 7


def _memory_pair_rows(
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
    old_keys: np.ndarray,
    old_zeta: np.ndarray,
    old_start: np.ndarray,
    old_count: np.ndarray,
    fresh_key: np.uint64,
    kT: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pair list of the cell-sorted state (arrays in cell order, ``ids[p]`` the original
    index of slot p; ``geometry`` and ``pair_tables`` those of the engine's force pass) with
    its auxiliary variables carried over from the old list.

    Two passes of the one traversal (``PAIR_COUNT``, then ``PAIR_KEYS`` at the prefix sums)
    give the keys i·N + j (i < j) in traversal order. A pair of the old list (``old_keys``,
    ``old_zeta``, its rows by owner ``old_start``/``old_count``) keeps its ζ, found among the
    rows of i or of j; a new pair draws ζ from N(0, k_BT) under ``fresh_key`` (keyed by i, j).
    Each slot writes only its own rows, so the result is the same for any number of threads,
    and it depends on the old list only through the map key → ζ (not on its order).

    Returns (keys (P,), ζ (P, S, 3), start (N,), count (N,) by original index, offsets (N,)
    by slot). Compiled twice: :func:`memory_pair_rows` (threads) and
    :func:`memory_pair_rows_serial`.
    """
    n = positions.shape[0]
    n_slots = old_zeta.shape[1]
    counts = np.zeros(n, dtype=np.int64)
    none3 = np.zeros((1, 3))
    none1 = np.zeros(1)
    none6 = np.zeros((1, 6))
    no_rows = np.zeros((1, 1), dtype=np.int64)
    parameters = (np.uint64(0), 0.0, 0.0, 1.0)
    friction_flags = (False, False, False)
    idle = idle_memory()
    sweep_layers(
        PAIR_COUNT,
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
        _NO_FRICTION,
        friction_flags,
        parameters,
        False,
        (none3, none1, none6, counts, no_rows),
        idle,
    )
    offsets = np.empty(n, dtype=np.int64)
    total = 0
    for p in range(n):
        offsets[p] = total
        total += counts[p]
    owned = np.empty((total, 1), dtype=np.int64)
    sweep_layers(
        PAIR_KEYS,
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
        _NO_FRICTION,
        friction_flags,
        parameters,
        False,
        (none3, none1, none6, offsets, owned),
        idle,
    )
    keys = owned.reshape(total)
    start = np.empty(n, dtype=np.int64)
    count = np.empty(n, dtype=np.int64)
    zeta = np.empty((total, n_slots, 3))
    root_kT = math.sqrt(kT)
    for p in nb.prange(n):
        start[ids[p]] = offsets[p]
        count[ids[p]] = counts[p]
        for row in range(offsets[p], offsets[p] + counts[p]):
            key = keys[row]
            i = key // n
            j = key - i * n
            found = -1
            for old in range(old_start[i], old_start[i] + old_count[i]):
                if old_keys[old] == key:
                    found = old
                    break
            if found < 0:
                for old in range(old_start[j], old_start[j] + old_count[j]):
                    if old_keys[old] == key:
                        found = old
                        break
            if found >= 0:
                for k in range(n_slots):
                    for c in range(3):
                        zeta[row, k, c] = old_zeta[found, k, c]
            else:
                draw_equilibrium(zeta, row, fresh_key, i, j, root_kT)
    return keys, zeta, start, count, offsets


def _memory_couple(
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
    offsets: np.ndarray,
    memory: tuple,
) -> None:
    """The coupling flow of every pair of the list (rows at ``offsets``, by slot, of the
    current cell sort), then each pair's OU step if ``memory`` asks for it: the traversal's
    ``MEMORY`` kind, in place on ``velocities`` (cell order) and ζ. Race-free phases of
    layers, so the same bits for any number of threads. Compiled twice:
    :func:`memory_couple` (threads) and :func:`memory_couple_serial`."""
    sweep_layers(
        MEMORY,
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
        _NO_FRICTION,
        (False, False, False),
        (np.uint64(0), 0.0, 0.0, 1.0),
        False,
        (np.zeros((1, 3)), np.zeros(1), np.zeros((1, 6)), offsets, np.zeros((1, 1), np.int64)),
        memory,
    )


def _compiled(function, name: str, parallel: bool):
    """``function`` compiled under its own name (each variant has its own cache)."""
    code = function.__code__.replace(co_name=name, co_qualname=name)
    renamed = types.FunctionType(code, function.__globals__, name, function.__defaults__)
    renamed.__qualname__ = name
    renamed.__doc__ = function.__doc__
    return nb.njit(cache=True, parallel=parallel, error_model="numpy")(renamed)


memory_pair_rows = _compiled(_memory_pair_rows, "memory_pair_rows", True)
memory_pair_rows_serial = _compiled(_memory_pair_rows, "memory_pair_rows_serial", False)
memory_couple = _compiled(_memory_couple, "memory_couple", True)
memory_couple_serial = _compiled(_memory_couple, "memory_couple_serial", False)


def sorted_pair_keys(positions: np.ndarray, box: np.ndarray, cutoff: float) -> np.ndarray:
    """Keys i·N + j (i < j) of every pair closer than ``cutoff`` (nm, minimum image, below half
    the smallest box edge, r > 0), strictly increasing: the pair list of
    :func:`memory_pair_rows_serial` (the one pair traversal over cells of edge ≥ ``cutoff``),
    sorted. For a pair list from Python (:class:`~mzdpd.dpd.memory.PairMemory` drivers)."""
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    box = np.ascontiguousarray(box, dtype=np.float64)
    n = positions.shape[0]
    n_cells = cell_grid(box, cutoff)
    runs, n_runs, shifts, unique_images, parallel_layers = layered_cell_runs(n_cells)
    _, cell_start, members = assign_cells(positions, box, n_cells)
    sorted_pos = np.empty((n, 3))
    gather_wrapped(positions, members, box, sorted_pos)
    no_state = np.zeros(n, dtype=np.int64)
    keys = memory_pair_rows_serial(
        n_cells[0],
        n_cells[1] * n_cells[2],
        bool(parallel_layers),
        sorted_pos,
        np.zeros((n, 3)),
        np.zeros(n, dtype=np.int64),
        members,
        np.ones(n),
        box,
        (cell_start, runs, n_runs, shifts, bool(unique_images)),
        (
            np.zeros((1, 1), dtype=np.int64),
            np.array([float(cutoff) ** 2]),
            np.ones(1),
            np.zeros((1, 2)),
            np.zeros((1, 2)),
        ),
        np.zeros(0, dtype=np.int64),
        np.zeros((0, 0, 3)),
        no_state,
        no_state,
        np.uint64(0),
        0.0,
    )[0]
    return np.sort(keys)
