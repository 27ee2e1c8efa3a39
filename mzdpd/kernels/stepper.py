"""Many DPD steps per compiled call (numba kernels), docs/design.md §6.

:func:`advance_parallel` and :func:`advance_serial` run ``n_steps`` whole steps: the Shardlow
sweep, the kicks and drift, the cell sort, the pair forces (one traversal,
:mod:`mzdpd.kernels.traversal`), the bond forces, the thermo record of every
``thermo_interval``-th step, the blow-up checks and the MSD/VACF sampling (every
``sample_interval``-th step, into the multiple-tau correlators' state arrays, by their own push
kernel :mod:`mzdpd.kernels.correlators`) and the RDF's pair histograms (into a buffer of
frames), and return to Python only when the steps are done, a blow-up stops them, the buffer
of histograms is full, or (``stop_at_thermo``) after a recorded step. Both are the
same function, compiled twice: with ``parallel=True`` (the layers of one phase, and the particle
loops, on the numba threads) and without (no thread scheduling at all, for small systems where
it costs more than it gives). Their arithmetic is the same, so a trajectory is bit-identical
whichever runs it, whatever the number of threads and however the steps are split into calls.

Step s (λ: Groot–Warren; h = Δt/n_sub; F the total force, m the masses):
    shardlow (sweep at the start): the pair sweep over Δt (exact Ornstein–Uhlenbeck update,
        key of step s);
    n_sub times: v ← v + ½h F/m; x ← x + h v; sort into cells;
                 vv: F ← F(x, v + (λ − ½) Δt F/m), else F ← F(x); v ← v + ½h F/m.
    shardlow with the sweep in the middle (n_sub = 1, B A O A B): v ← v + ½Δt F/m;
        x ← x + ½Δt v; sort; the pair sweep over Δt; x ← x + ½Δt v; sort; F ← F(x);
        v ← v + ½Δt F/m. Its thermo record takes the kinetic part (k_BT_kin, K, the kinetic
        pressure) from the velocities the sweep left, v − ½Δt F/m.
Sums over particles (pressure, energies, the configurational temperature) are numpy's own
orders (pairwise for a sum over a 1-D array, row by row over an (N, k) array), so the thermo
matches numpy's evaluation of the same formulas bit for bit.

Status codes returned: ``OK``, ``JUMP`` (a particle moved more than a cell in one step, or a
coordinate became non-finite: the value is the largest squared step, nm²), ``BOND_BROKEN``
(the index is the first broken bond), ``NON_FINITE`` (kinetic energy or pressure not finite),
``TOO_HOT`` (the kinetic temperature, kJ/mol, above its limit).
"""

from __future__ import annotations

import math
import types

import numba as nb
import numpy as np

from .bonds import bond_forces
from .cells import assign_cells, cell_index, wrapped
from .correlators import multiple_tau_push_parallel, multiple_tau_push_serial
from .memory import memory_couple_serial, memory_pair_rows_serial
from .memory_pair import idle_memory
from .rdf import _pair_histogram_sorted, _symmetrize
from .rng import step_key
from .traversal import CONSERVATIVE, FORCES, SWEEP, sweep_layers

OK = 0
JUMP = 1
BOND_BROKEN = 2
NON_FINITE = 3
TOO_HOT = 4

# columns of a thermo record row
# time, kT_kin, kT_conf, pressure, tensor (6), U, K, momentum (3), conservative pressure
RECORD_COLUMNS = 16


@nb.njit(cache=True, error_model="numpy")
def block_sum(a: np.ndarray, first: int, n: int) -> float:
    """Σ a[first:first + n] for n ≤ 128 in numpy's order: eight partial sums over blocks of
    eight (sequential below eight terms), then the rest."""
    if n < 8:
        res = 0.0
        for i in range(first, first + n):
            res += a[i]
        return res
    r0 = a[first]
    r1 = a[first + 1]
    r2 = a[first + 2]
    r3 = a[first + 3]
    r4 = a[first + 4]
    r5 = a[first + 5]
    r6 = a[first + 6]
    r7 = a[first + 7]
    i = 8
    while i < n - (n % 8):
        k = first + i
        r0 += a[k]
        r1 += a[k + 1]
        r2 += a[k + 2]
        r3 += a[k + 3]
        r4 += a[k + 4]
        r5 += a[k + 5]
        r6 += a[k + 6]
        r7 += a[k + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[first + i]
        i += 1
    return res


@nb.njit(cache=True, error_model="numpy")
def pairwise_sum(a: np.ndarray, first: int, n: int) -> float:
    """Σ a[first:first + n] in numpy's pairwise order, so that it equals
    ``a[first:first + n].sum()`` bit for bit: above 128 terms the range splits at
    h = ⌊n/2⌋ − ⌊n/2⌋ mod 8 into Σ[0, h) + Σ[h, n), recursively; blocks of ≤ 128 by
    :func:`block_sum`. The recursion runs on an explicit stack (numba does not cache
    recursive functions safely)."""
    lo = np.empty(64, dtype=np.int64)
    size = np.empty(64, dtype=np.int64)
    left_done = np.zeros(64, dtype=np.bool_)
    left_sum = np.empty(64)
    top = 0
    lo[0] = first
    size[0] = n
    left_done[0] = False
    while True:
        if size[top] > 128:
            # descend into the left half first
            half = size[top] // 2
            half -= half % 8
            lo[top + 1] = lo[top]
            size[top + 1] = half
            left_done[top + 1] = False
            top += 1
            continue
        value = block_sum(a, lo[top], size[top])
        # hand the value up: a left half waits for its right half, a right half completes
        while True:
            if top == 0:
                return value
            top -= 1
            half = size[top] // 2
            half -= half % 8
            if not left_done[top]:
                left_done[top] = True
                left_sum[top] = value
                lo[top + 1] = lo[top] + half
                size[top + 1] = size[top] - half
                left_done[top + 1] = False
                top += 1
                break
            value = left_sum[top] + value


@nb.njit(cache=True, inline="always", error_model="numpy")
def largest_step2(step2: np.ndarray) -> float:
    """The largest squared step, NaN if any is not finite (or beyond 1e300)."""
    largest = 0.0
    for i in range(step2.shape[0]):
        s2 = step2[i]
        if not (s2 < 1e300):
            return math.nan
        if s2 > largest:
            largest = s2
    return largest


@nb.njit(cache=True, inline="always", error_model="numpy")
def sort_into_cells(
    positions: np.ndarray,
    types: np.ndarray,
    masses: np.ndarray,
    box: np.ndarray,
    n_cells: np.ndarray,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    fill: np.ndarray,
    order: np.ndarray,
    sorted_pos: np.ndarray,
    sorted_types: np.ndarray,
    sorted_masses: np.ndarray,
) -> None:
    """Counting sort into cells (as :func:`mzdpd.kernels.cells.assign_cells`, into given
    buffers), then positions wrapped into the box, types and masses gathered in cell order."""
    n = positions.shape[0]
    nx, ny, nz = n_cells[0], n_cells[1], n_cells[2]
    n_total = nx * ny * nz
    for c in range(n_total + 1):
        cell_start[c] = 0
    for i in range(n):
        cx = cell_index(positions[i, 0], box[0], nx)
        cy = cell_index(positions[i, 1], box[1], ny)
        cz = cell_index(positions[i, 2], box[2], nz)
        cell = (cx * ny + cy) * nz + cz
        cell_of[i] = cell
        cell_start[cell + 1] += 1
    for c in range(n_total):
        cell_start[c + 1] += cell_start[c]
    for c in range(n_total):
        fill[c] = cell_start[c]
    for i in range(n):
        c = cell_of[i]
        order[fill[c]] = i
        fill[c] += 1
    for p in nb.prange(n):
        i = order[p]
        for d in range(3):
            sorted_pos[p, d] = wrapped(positions[i, d], box[d])
        sorted_types[p] = types[i]
        sorted_masses[p] = masses[i]


@nb.njit(cache=True, inline="always", error_model="numpy")
def thermo_into(
    record: np.ndarray,
    time: float,
    velocities: np.ndarray,
    particle_masses: np.ndarray,
    box: np.ndarray,
    energy: np.ndarray,
    virial: np.ndarray,
    with_bonds: bool,
    bond_energy: np.ndarray,
    bond_virial: np.ndarray,
    with_sweep: bool,
    sweep_virial: np.ndarray,
    conservative_force: np.ndarray,
    laplacian: np.ndarray,
    with_conservative: bool,
) -> None:
    """One thermo record (see :class:`mzdpd.dpd.thermo.ThermoSeries`) into ``record``.
    ``conservative_force`` and ``laplacian`` hold −∇U and ∇²U of the pairs (any order),
    used when ``with_conservative``; k_BT_conf is NaN otherwise. Column 15, the conservative
    pressure (Σ m v² + Σ_pairs r·F^C + Σ_bonds r·F_b)/(3V), reads the pair part from
    ``virial[:, 6]`` (the CONSERVATIVE pass's; zero without conservative pair forces)."""
    n = velocities.shape[0]
    mv2x = 0.0
    mv2y = 0.0
    mv2z = 0.0
    px = 0.0
    py = 0.0
    pz = 0.0
    for i in range(n):
        m = particle_masses[i]
        vx, vy, vz = velocities[i, 0], velocities[i, 1], velocities[i, 2]
        mv2x += m * vx * vx
        mv2y += m * vy * vy
        mv2z += m * vz * vz
        px += m * vx
        py += m * vy
        pz += m * vz
    mv2 = mv2x + mv2y + mv2z
    dof = 3 * n - 3
    w = np.zeros(6)
    for i in range(n):
        for k in range(6):
            w[k] += virial[i, k]
    potential = pairwise_sum(energy, 0, n)
    w_conservative = 0.0
    if virial.shape[1] > 6:
        for i in range(n):
            w_conservative += virial[i, 6]
    if with_bonds:
        wb = np.zeros(6)
        for i in range(n):
            for k in range(6):
                wb[k] += bond_virial[i, k]
        for k in range(6):
            w[k] = w[k] + wb[k]
        w_conservative += wb[0] + wb[1] + wb[2]
        potential += pairwise_sum(bond_energy, 0, n)
    if with_sweep:
        ws = np.zeros(6)
        for i in range(n):
            for k in range(6):
                ws[k] += sweep_virial[i, k]
        for k in range(6):
            w[k] = w[k] + ws[k]
    w[0] += mv2x
    w[1] += mv2y
    w[2] += mv2z
    volume = box[0] * box[1] * box[2]
    for k in range(6):
        w[k] /= volume
    kT_conf = math.nan
    if with_conservative:
        denominator = pairwise_sum(laplacian, 0, n)
        if denominator != 0.0:
            squares = np.empty(3 * n)
            for i in range(n):
                for d in range(3):
                    squares[3 * i + d] = conservative_force[i, d] * conservative_force[i, d]
            kT_conf = pairwise_sum(squares, 0, 3 * n) / denominator
    record[0] = time
    record[1] = mv2 / dof if dof > 0 else math.nan
    record[2] = kT_conf
    record[3] = (w[0] + w[1] + w[2]) / 3.0
    for k in range(6):
        record[4 + k] = w[k]
    record[10] = potential
    record[11] = 0.5 * mv2
    record[12] = px
    record[13] = py
    record[14] = pz
    record[15] = (mv2 + w_conservative) / (3.0 * volume)


def _renamed(function, name: str, namespace: dict):
    """``function`` under the name ``name`` (each compiled variant gets its own numba cache
    entry) with the globals ``namespace`` (which kernels of the right kind it calls)."""
    code = function.__code__.replace(co_name=name, co_qualname=name)
    renamed = types.FunctionType(code, namespace, name, function.__defaults__)
    renamed.__qualname__ = name
    renamed.__doc__ = function.__doc__
    return renamed


#: the pair histogram of :mod:`mzdpd.kernels.rdf` compiled without threads, for the serial
#: loop (the threaded one's start and join cost more than the pairs of a small system)
pair_histogram_serial = nb.njit(cache=True)(
    _renamed(
        _pair_histogram_sorted.py_func,
        "pair_histogram_serial",
        _pair_histogram_sorted.py_func.__globals__,
    )
)
#: the kernel :func:`_rdf_histogram_into` calls (the threaded build calls the threaded one)
pair_histogram = pair_histogram_serial


def _rdf_histogram_into(
    out: np.ndarray,
    positions: np.ndarray,
    box: np.ndarray,
    types: np.ndarray,
    geometry: tuple,
) -> None:
    """The pair-distance histogram of :func:`mzdpd.kernels.rdf.pair_distance_histogram` into
    ``out`` (n_types, n_types, n_bins), with its cells, stencil and chunks precomputed:
    ``geometry`` = (n_cells, neighbors, n_neighbors, n_chunks, n_types, r_max, n_bins,
    molecule); ``molecule`` all different ids when no pair is excluded (the same counts)."""
    n_cells, neighbors, n_neighbors, n_chunks, n_types, r_max, n_bins, molecule = geometry
    _, cell_start, members = assign_cells(positions, box, n_cells)
    hist = pair_histogram(
        positions[members],
        box,
        types[members],
        molecule[members],
        cell_start,
        neighbors,
        n_neighbors,
        n_types,
        r_max,
        n_bins,
        n_chunks,
    )
    out[:] = _symmetrize(hist)


def _histogram_variant(name: str, parallel: bool):
    histogram = _pair_histogram_sorted if parallel else pair_histogram_serial
    namespace = dict(_rdf_histogram_into.__globals__, pair_histogram=histogram)
    return nb.njit(cache=True, error_model="numpy")(_renamed(_rdf_histogram_into, name, namespace))


rdf_histogram_into_serial = _histogram_variant("rdf_histogram_into_serial", False)
rdf_histogram_into_parallel = _histogram_variant("rdf_histogram_into_parallel", True)
#: the histogram :func:`_advance` takes (the threaded build takes the threaded one)
rdf_histogram_into = rdf_histogram_into_serial


#: the push kernel of the correlators :func:`_advance` samples into; the threaded build of the
#: loop calls the threaded one instead (see :func:`_compiled`)
correlator_push = multiple_tau_push_serial
#: the memory sub-steps :func:`_advance` calls: the serial builds in both loops (their threaded
#: builds measured 4–10× slower at N = 10⁴ on the loaded 2-core machine, for reasons not found
#: yet; the bits are the same either way)
pair_rows = memory_pair_rows_serial
couple = memory_couple_serial


def _advance(
    n_steps: int,
    first_step: int,
    time: float,
    thermo_interval: int,
    stop_at_thermo: bool,
    integrator_flags: tuple,
    n_sub: int,
    dt: float,
    lambda_: float,
    seed: np.uint64,
    kT: float,
    noise_scale: float,
    max_step2: float,
    kT_limit: float,
    positions: np.ndarray,
    velocities: np.ndarray,
    force: np.ndarray,
    inv_mass: np.ndarray,
    particle_masses: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    n_cells: np.ndarray,
    cell_geometry: tuple,
    cell_buffers: tuple,
    sorted_pos: np.ndarray,
    sorted_vel: np.ndarray,
    sorted_force: np.ndarray,
    sorted_types: np.ndarray,
    sorted_masses: np.ndarray,
    energy: np.ndarray,
    virial: np.ndarray,
    sweep_virial: np.ndarray,
    conservative_force: np.ndarray,
    laplacian: np.ndarray,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    force_table: np.ndarray,
    energy_table: np.ndarray,
    friction_tables: tuple,
    friction_flags: tuple,
    bonds: np.ndarray,
    bond_types: np.ndarray,
    bond_tables: tuple,
    bond_energy: np.ndarray,
    bond_virial: np.ndarray,
    record_steps: np.ndarray,
    records: np.ndarray,
    sample_interval: int,
    correlators: tuple,
    rdf_sampling: tuple,
    memory: tuple,
) -> tuple:
    """Advance by up to ``n_steps`` steps from step ``first_step`` at ``time`` (ps), in place.

    ``integrator_flags`` = (vv friction in the forces, Shardlow sweep, has conservative
    forces, sweep in the middle of the drift); ``friction_flags`` = (vv friction, has γ⊥, has
    noise) for the force and sweep evaluators. ``cell_geometry`` = (runs, n_runs, image
    shifts, unique images, parallel layers); ``cell_buffers`` = (cell_of, cell_start, fill,
    order). Records go to rows of
    ``records`` (``RECORD_COLUMNS`` each), their steps to ``record_steps``.

    ``correlators`` = ((on, squared, state), (on, squared, state)): the positions (MSD) and
    the velocities (VACF) are pushed into the multiple-tau correlator whose kernel arrays are
    ``state`` (the arguments of :func:`mzdpd.kernels.correlators.multiple_tau_push_serial`
    after the frame and ``squared``), if ``on``, after every ``sample_interval``-th step (by
    the absolute step counter), exactly as a sampler called from Python with the state would.
    ``rdf_sampling`` = (on, interval, geometry, frames, fill): the pair-distance histogram of
    the positions (:func:`_rdf_histogram_into`) after every ``interval``-th step into
    ``frames[fill[0]]``, ``fill[0]`` counting them; the call returns after the step that fills
    the last frame, for Python to take them.

    ``memory`` = (on, noise stream, k_BT, (b∥, b⊥, has b⊥, 1/Δr), ou, partner, keys, ζ,
    start, count): the pairwise memory of :mod:`mzdpd.kernels.memory` (docs/design.md §11),
    if ``on``. Its pair list (keys, ζ, and the rows each original index owns, start/count) is
    that of the current cell sort in traversal order (:func:`~mzdpd.kernels.memory.
    memory_pair_rows`). Step s is then C(Δt/2); [the step above]; the pair list of the new
    cell sort, ζ carried over (fresh pairs drawn from N(0, k_BT) under step_key(stream, 2s + 1));
    C(Δt/2) fused with each pair's exact OU step over Δt (noise under step_key(stream, 2s)),
    C the exact coupling flow, the traversal's kind ``MEMORY``, in sweep order. The thermo
    record of a step is taken before its last C(Δt/2), the samples after it.

    Returns (steps done, records written, time, status, bad index, bad value, (keys, ζ, start,
    count)); after a blow-up, the steps done before the step that blew up.
    """
    forces_friction, sweep, has_conservative, sweep_mid = integrator_flags
    sweep_first = sweep and not sweep_mid
    runs, n_runs, image_shifts, unique_images, parallel_layers = cell_geometry
    cell_of, cell_start, fill, order = cell_buffers
    bond_kind, bond_params, bond_force_table, bond_energy_table = bond_tables
    n = positions.shape[0]
    n_layers = n_cells[0]
    cells_per_layer = n_cells[1] * n_cells[2]
    has_bonds = bonds.shape[0] > 0
    h = dt / n_sub
    half_h = 0.5 * h
    shift_dt = (lambda_ - 0.5) * dt
    no_rows = np.zeros((1, 2), dtype=np.int64)
    no_offsets = np.zeros(1, dtype=np.int64)
    step2 = np.empty(n)
    # with the sweep in the middle, the thermo's velocities are those the sweep left (see below)
    sweep_velocities = np.empty((n if sweep_mid else 0, 3))
    pair_tables = (pair_table_index, cutoff2, inv_dr, force_table, energy_table)
    n_records = 0
    msd_on, msd_squared, msd_state = correlators[0]
    vacf_on, vacf_squared, vacf_state = correlators[1]
    sampling = msd_on or vacf_on
    rdf_on, rdf_interval, rdf_geometry, rdf_frames, rdf_fill = rdf_sampling
    mem_on, mem_stream, mem_kT, mem_tables, mem_ou, mem_partner = memory[:6]
    mem_keys, mem_zeta, mem_start, mem_count = memory[6:]
    root_par, root_perp, has_perp, mem_inv_dr = mem_tables
    idle = idle_memory()
    geometry = (cell_start, runs, n_runs, image_shifts, unique_images)
    half_dt = 0.5 * dt
    # the arguments of the memory sub-steps' pair traversal (the cell-sorted state)
    traversal = (
        n_layers,
        cells_per_layer,
        parallel_layers,
        sorted_pos,
        sorted_vel,
        sorted_types,
        order,
        sorted_masses,
        box,
        geometry,
        pair_tables,
    )
    # the rows of the pairs each slot owns, for the cell sort the pair list was built on
    mem_offsets = np.empty(n if mem_on else 0, dtype=np.int64)
    if mem_on:
        for p in nb.prange(n):
            mem_offsets[p] = mem_start[order[p]]
    for k in range(n_steps):
        step = first_step + k + 1
        observe = step % thermo_interval == 0
        noise_key = step_key(seed, np.int64(step))
        if sweep_first or mem_on:
            for p in nb.prange(n):
                i = order[p]
                sorted_vel[p, 0] = velocities[i, 0]
                sorted_vel[p, 1] = velocities[i, 1]
                sorted_vel[p, 2] = velocities[i, 2]
        if mem_on:
            # C(Δt/2) on the pair list of the last cell sort (the positions have not moved)
            couple(
                *traversal,
                mem_offsets,
                (
                    mem_zeta,
                    root_par,
                    root_perp,
                    has_perp,
                    mem_inv_dr,
                    half_dt,
                    False,
                    np.uint64(0),
                    mem_ou,
                    mem_partner,
                ),
            )
        if sweep_first:
            sweep_layers(
                SWEEP,
                n_layers,
                cells_per_layer,
                parallel_layers,
                sorted_pos,
                sorted_vel,
                sorted_types,
                order,
                sorted_masses,
                box,
                (cell_start, runs, n_runs, image_shifts, unique_images),
                pair_tables,
                friction_tables,
                friction_flags,
                (noise_key, noise_scale, kT, dt),
                observe,
                (sorted_force, energy, sweep_virial, no_offsets, no_rows),
                idle,
            )
        if sweep_first or mem_on:
            for p in nb.prange(n):
                i = order[p]
                velocities[i, 0] = sorted_vel[p, 0]
                velocities[i, 1] = sorted_vel[p, 1]
                velocities[i, 2] = sorted_vel[p, 2]
        for sub in range(n_sub):
            # kick and drift (half the drift before a sweep in the middle of the step); the
            # largest squared step of the whole drift tells a jump (or a NaN) apart
            drift = half_h if sweep_mid else h
            for i in nb.prange(n):
                a = half_h * inv_mass[i]
                vx = velocities[i, 0] + a * force[i, 0]
                vy = velocities[i, 1] + a * force[i, 1]
                vz = velocities[i, 2] + a * force[i, 2]
                velocities[i, 0] = vx
                velocities[i, 1] = vy
                velocities[i, 2] = vz
                positions[i, 0] += drift * vx
                positions[i, 1] += drift * vy
                positions[i, 2] += drift * vz
                step2[i] = h * h * (vx * vx + vy * vy + vz * vz)
            largest = largest_step2(step2)
            if not largest < max_step2:
                return (
                    k,
                    n_records,
                    time,
                    JUMP,
                    -1,
                    largest,
                    (mem_keys, mem_zeta, mem_start, mem_count),
                )
            if sweep_mid:
                # the pair sweep at the midpoint of the drift (the 'O' of B A O A B)
                sort_into_cells(
                    positions,
                    types,
                    particle_masses,
                    box,
                    n_cells,
                    cell_of,
                    cell_start,
                    fill,
                    order,
                    sorted_pos,
                    sorted_types,
                    sorted_masses,
                )
                for p in nb.prange(n):
                    i = order[p]
                    sorted_vel[p, 0] = velocities[i, 0]
                    sorted_vel[p, 1] = velocities[i, 1]
                    sorted_vel[p, 2] = velocities[i, 2]
                sweep_layers(
                    SWEEP,
                    n_layers,
                    cells_per_layer,
                    parallel_layers,
                    sorted_pos,
                    sorted_vel,
                    sorted_types,
                    order,
                    sorted_masses,
                    box,
                    (cell_start, runs, n_runs, image_shifts, unique_images),
                    pair_tables,
                    friction_tables,
                    friction_flags,
                    (noise_key, noise_scale, kT, dt),
                    observe,
                    (sorted_force, energy, sweep_virial, no_offsets, no_rows),
                    idle,
                )
                for p in nb.prange(n):
                    i = order[p]
                    vx = sorted_vel[p, 0]
                    vy = sorted_vel[p, 1]
                    vz = sorted_vel[p, 2]
                    velocities[i, 0] = vx
                    velocities[i, 1] = vy
                    velocities[i, 2] = vz
                    positions[i, 0] += half_h * vx
                    positions[i, 1] += half_h * vy
                    positions[i, 2] += half_h * vz
                    step2[i] = h * h * (vx * vx + vy * vy + vz * vz)
                largest = largest_step2(step2)
                if not largest < max_step2:
                    return (
                        k,
                        n_records,
                        time,
                        JUMP,
                        -1,
                        largest,
                        (mem_keys, mem_zeta, mem_start, mem_count),
                    )
            sort_into_cells(
                positions,
                types,
                particle_masses,
                box,
                n_cells,
                cell_of,
                cell_start,
                fill,
                order,
                sorted_pos,
                sorted_types,
                sorted_masses,
            )
            if has_bonds:
                bond_energy[:] = 0.0
                bond_virial[:] = 0.0
            if forces_friction:
                # the velocity the Groot–Warren friction sees: ṽ = v + (λ − ½) Δt F/m
                for p in nb.prange(n):
                    i = order[p]
                    a = shift_dt * inv_mass[i]
                    sorted_vel[p, 0] = velocities[i, 0] + a * force[i, 0]
                    sorted_vel[p, 1] = velocities[i, 1] + a * force[i, 1]
                    sorted_vel[p, 2] = velocities[i, 2] + a * force[i, 2]
            observe_forces = observe and sub == n_sub - 1
            for p in nb.prange(n):
                sorted_force[p, 0] = 0.0
                sorted_force[p, 1] = 0.0
                sorted_force[p, 2] = 0.0
            sweep_layers(
                FORCES,
                n_layers,
                cells_per_layer,
                parallel_layers,
                sorted_pos,
                sorted_vel,
                sorted_types,
                order,
                sorted_masses,
                box,
                (cell_start, runs, n_runs, image_shifts, unique_images),
                pair_tables,
                friction_tables,
                friction_flags,
                (noise_key, noise_scale, kT, dt),
                observe_forces,
                (sorted_force, energy, virial, no_offsets, no_rows),
                idle,
            )
            for p in nb.prange(n):
                i = order[p]
                force[i, 0] = sorted_force[p, 0]
                force[i, 1] = sorted_force[p, 1]
                force[i, 2] = sorted_force[p, 2]
            if has_bonds:
                broken = bond_forces(
                    positions,
                    box,
                    bonds,
                    bond_types,
                    bond_kind,
                    bond_params,
                    bond_force_table,
                    bond_energy_table,
                    force,
                    bond_energy,
                    bond_virial,
                )
                if broken >= 0:
                    return (
                        k,
                        n_records,
                        time,
                        BOND_BROKEN,
                        broken,
                        0.0,
                        (mem_keys, mem_zeta, mem_start, mem_count),
                    )
            for i in nb.prange(n):
                a = half_h * inv_mass[i]
                velocities[i, 0] += a * force[i, 0]
                velocities[i, 1] += a * force[i, 1]
                velocities[i, 2] += a * force[i, 2]
        time += dt
        if observe:
            if has_conservative:
                for p in nb.prange(n):
                    conservative_force[p, 0] = 0.0
                    conservative_force[p, 1] = 0.0
                    conservative_force[p, 2] = 0.0
                    laplacian[p] = 0.0
                sweep_layers(
                    CONSERVATIVE,
                    n_layers,
                    cells_per_layer,
                    parallel_layers,
                    sorted_pos,
                    sorted_vel,
                    sorted_types,
                    order,
                    sorted_masses,
                    box,
                    (cell_start, runs, n_runs, image_shifts, unique_images),
                    pair_tables,
                    friction_tables,
                    friction_flags,
                    (noise_key, noise_scale, kT, dt),
                    False,
                    (conservative_force, laplacian, virial, no_offsets, no_rows),
                    idle,
                )
            record = records[n_records]
            thermo_velocities = velocities
            if sweep_mid:
                # the kinetic part of the record is measured where the thermostat acts: the
                # velocities just after the sweep, v − ½Δt F/m (a half-step velocity, as for a
                # leapfrog or B A O A B scheme); the synchronous v is cooler by O(Δt²)
                for i in nb.prange(n):
                    a = half_h * inv_mass[i]
                    sweep_velocities[i, 0] = velocities[i, 0] - a * force[i, 0]
                    sweep_velocities[i, 1] = velocities[i, 1] - a * force[i, 1]
                    sweep_velocities[i, 2] = velocities[i, 2] - a * force[i, 2]
                thermo_velocities = sweep_velocities
            thermo_into(
                record,
                time,
                thermo_velocities,
                particle_masses,
                box,
                energy,
                virial,
                has_bonds,
                bond_energy,
                bond_virial,
                sweep,
                sweep_virial,
                conservative_force,
                laplacian,
                has_conservative,
            )
            if not (math.isfinite(record[11]) and math.isfinite(record[3])):
                return (
                    k,
                    n_records,
                    time,
                    NON_FINITE,
                    -1,
                    record[11],
                    (mem_keys, mem_zeta, mem_start, mem_count),
                )
            if record[1] > kT_limit:
                return (
                    k,
                    n_records,
                    time,
                    TOO_HOT,
                    -1,
                    record[1],
                    (mem_keys, mem_zeta, mem_start, mem_count),
                )
            record_steps[n_records] = step
            n_records += 1
        if mem_on:
            # the pair list of the new cell sort, ζ carried over; then C(Δt/2) with the OU step
            mem_keys, mem_zeta, mem_start, mem_count, mem_offsets = pair_rows(
                *traversal,
                mem_keys,
                mem_zeta,
                mem_start,
                mem_count,
                step_key(mem_stream, np.int64(2 * step + 1)),
                mem_kT,
            )
            for p in nb.prange(n):
                i = order[p]
                sorted_vel[p, 0] = velocities[i, 0]
                sorted_vel[p, 1] = velocities[i, 1]
                sorted_vel[p, 2] = velocities[i, 2]
            couple(
                *traversal,
                mem_offsets,
                (
                    mem_zeta,
                    root_par,
                    root_perp,
                    has_perp,
                    mem_inv_dr,
                    half_dt,
                    True,
                    step_key(mem_stream, np.int64(2 * step)),
                    mem_ou,
                    mem_partner,
                ),
            )
            for p in nb.prange(n):
                i = order[p]
                velocities[i, 0] = sorted_vel[p, 0]
                velocities[i, 1] = sorted_vel[p, 1]
                velocities[i, 2] = sorted_vel[p, 2]
        if sampling and step % sample_interval == 0:
            # the correlators' own push kernel (the serial or the threaded one, as this loop)
            if msd_on and not correlator_push(positions, msd_squared, *msd_state):
                return (
                    k,
                    n_records,
                    time,
                    NON_FINITE,
                    -2,
                    math.nan,
                    (mem_keys, mem_zeta, mem_start, mem_count),
                )
            if vacf_on and not correlator_push(velocities, vacf_squared, *vacf_state):
                return (
                    k,
                    n_records,
                    time,
                    NON_FINITE,
                    -2,
                    math.nan,
                    (mem_keys, mem_zeta, mem_start, mem_count),
                )
        frames_full = False
        if rdf_on and step % rdf_interval == 0:
            rdf_histogram_into(rdf_frames[rdf_fill[0]], positions, box, types, rdf_geometry)
            rdf_fill[0] += 1
            frames_full = rdf_fill[0] == rdf_frames.shape[0]
        if (observe and stop_at_thermo) or frames_full:
            return (k + 1, n_records, time, OK, -1, 0.0, (mem_keys, mem_zeta, mem_start, mem_count))
    return (n_steps, n_records, time, OK, -1, 0.0, (mem_keys, mem_zeta, mem_start, mem_count))


def _compiled(name: str, parallel: bool):
    """``_advance`` compiled under its own name (so that each variant has its own cache),
    calling the correlator push kernel and the pair histogram of the same kind (threaded or
    serial)."""
    namespace = dict(
        _advance.__globals__,
        correlator_push=multiple_tau_push_parallel if parallel else multiple_tau_push_serial,
        rdf_histogram_into=rdf_histogram_into_parallel if parallel else rdf_histogram_into_serial,
    )
    function = _renamed(_advance, name, namespace)
    return nb.njit(cache=True, parallel=parallel, error_model="numpy")(function)


advance_parallel = _compiled("advance_parallel", True)
advance_serial = _compiled("advance_serial", False)


@nb.njit(cache=True, error_model="numpy")
def thermo_record(
    record: np.ndarray,
    time: float,
    velocities: np.ndarray,
    particle_masses: np.ndarray,
    box: np.ndarray,
    energy: np.ndarray,
    virial: np.ndarray,
    with_bonds: bool,
    bond_energy: np.ndarray,
    bond_virial: np.ndarray,
    with_sweep: bool,
    sweep_virial: np.ndarray,
    conservative_force: np.ndarray,
    laplacian: np.ndarray,
    with_conservative: bool,
) -> None:
    """:func:`thermo_into` as a kernel of its own (the record of a run's first step)."""
    thermo_into(
        record,
        time,
        velocities,
        particle_masses,
        box,
        energy,
        virial,
        with_bonds,
        bond_energy,
        bond_virial,
        with_sweep,
        sweep_virial,
        conservative_force,
        laplacian,
        with_conservative,
    )


@nb.njit(cache=True, parallel=True, error_model="numpy")
def sort_cells(
    positions: np.ndarray,
    types: np.ndarray,
    masses: np.ndarray,
    box: np.ndarray,
    n_cells: np.ndarray,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    fill: np.ndarray,
    order: np.ndarray,
    sorted_pos: np.ndarray,
    sorted_types: np.ndarray,
    sorted_masses: np.ndarray,
) -> None:
    """:func:`sort_into_cells` as a kernel of its own (the sort of a run's first state)."""
    sort_into_cells(
        positions,
        types,
        masses,
        box,
        n_cells,
        cell_of,
        cell_start,
        fill,
        order,
        sorted_pos,
        sorted_types,
        sorted_masses,
    )
