"""DPD pair forces straight from cell lists (numba kernels), DESIGN §6.

Particles are sorted by cell every step (:func:`mzdpd.kernels.cells.assign_cells`) and their
positions and velocities gathered into cell order, so the candidates of a particle, the members
of its neighbour cells, lie in a few contiguous runs of memory. No Verlet list is kept: at DPD
time steps a list would be rebuilt nearly every step anyway.

Each pair is visited once (Newton's third law), with a *layered* half stencil: cells are
ordered with x slowest, so an x-layer of cells is a contiguous range; a cell owns its pairs with
the cells of its own layer of index ≥ its own (and, in its own cell, with the later members),
and all its pairs with the next layer (k + 1 mod n_x). Processing a layer therefore writes only
to that layer and the next. With an even number of layers ≥ 4, all even layers are processed
at once (they touch disjoint particles), then all odd layers; with an odd number ≥ 3, the even
and the odd layers below the last in two phases and the last layer (which writes to layer 0)
in a third: the work is parallel, free of races, and its order does not depend on the thread
count. With one or two layers they are processed one after another in the same order.

For each pair within its cutoff r_c (e = r_ij / r_ij, v_ij = v_i − v_j):

    F^C = f(r) e
    F^D = −γ∥(r) (e·v_ij) e − γ⊥(r) (1 − ee)·v_ij
    F^R = [√(2 k_BT γ∥(r)) ee + √(2 k_BT γ⊥(r)) (1 − ee)]·ξ_ij / √Δt

The random numbers are keyed by the particles' original indices ``ids``, never by their place
in cell order. Pass ``None`` for a term the model lacks and numba compiles it out.

Tables: f (kJ mol⁻¹ nm⁻¹), γ∥ and γ⊥ (amu ps⁻¹) are tabulated per type pair on a uniform grid
r_k = k Δr, k = 0 … n − 1, Δr = r_c / (n − 1), and interpolated linearly; the pair energy is the
exact integral of that piecewise-linear force, so energy and force are consistent.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .rng import pair_key, uniform_unit_variance, unit_uniform

_C1 = np.uint64(1)
_C2 = np.uint64(2)
_C3 = np.uint64(3)


@nb.njit(cache=True, inline="always", error_model="numpy")
def table_lookup(table: np.ndarray, t: int, s: float) -> float:
    """Linear interpolation of row ``t`` at grid coordinate ``s = r / Δr`` (0 ≤ s < n − 1)."""
    b = int(s)
    frac = s - b
    return table[t, b] + (table[t, b + 1] - table[t, b]) * frac


@nb.njit(cache=True, inline="always", error_model="numpy")
def table_energy(
    force_table: np.ndarray, energy_table: np.ndarray, t: int, s: float, dr: float
) -> float:
    """U(r) = ∫_r^{r_c} f ds of the piecewise-linear force: exact on each grid segment.

    With f = f_b + (f_{b+1} − f_b) σ on r = (b + σ) Δr,
    U(r) = U_{b+1} + Δr (1 − σ) [f_b + (f_{b+1} − f_b)(1 + σ)/2].
    """
    b = int(s)
    frac = s - b
    fb = force_table[t, b]
    df = force_table[t, b + 1] - fb
    return energy_table[t, b + 1] + dr * (1.0 - frac) * (fb + 0.5 * df * (1.0 + frac))


@nb.njit(cache=True, inline="always", error_model="numpy")
def antisymmetric_vector_noise(noise_key: np.uint64, i: int, j: int) -> tuple[float, float, float]:
    """The vector noise ξ_ij of pair (i, j) (original indices): three uniform unit-variance
    components of the symmetric pair key, negated when i > j so that ξ_ji = −ξ_ij."""
    key = pair_key(noise_key, i, j)
    xx = uniform_unit_variance(key, _C1)
    xy = uniform_unit_variance(key, _C2)
    xz = uniform_unit_variance(key, _C3)
    if i > j:
        return -xx, -xy, -xz
    return xx, xy, xz


@nb.njit(cache=True, inline="always", error_model="numpy")
def dissipative_random_force(
    ex: float,
    ey: float,
    ez: float,
    dvx: float,
    dvy: float,
    dvz: float,
    t: int,
    sg: float,
    i: int,
    j: int,
    friction_parallel: np.ndarray,
    friction_perpendicular,
    root_friction_parallel: np.ndarray,
    root_friction_perpendicular,
    noise_key,
    noise_scale: float,
) -> tuple[float, float, float, float]:
    """F^D + F^R of one pair at grid coordinate ``sg`` of type-pair row ``t``:

        F^D = −γ∥ (e·v_ij) e − γ⊥ (1 − ee)·v_ij
        F^R = noise_scale [√γ∥ ee + √γ⊥ (1 − ee)]·ξ_ij,   noise_scale = √(2 k_BT/Δt)

    Returns (the radial magnitude along e, and the x, y, z of the transverse part). With no
    transverse friction the noise is the scalar ξ of the pair key itself; ``None`` terms are
    compiled out. The one definition the force and pair-list kernels share.
    """
    e_dot_v = ex * dvx + ey * dvy + ez * dvz
    f_radial = -table_lookup(friction_parallel, t, sg) * e_dot_v
    fx = 0.0
    fy = 0.0
    fz = 0.0
    if friction_perpendicular is None:
        if noise_key is not None:
            root_par = table_lookup(root_friction_parallel, t, sg)
            f_radial += noise_scale * root_par * unit_uniform(pair_key(noise_key, i, j))
    else:
        gamma_perp = table_lookup(friction_perpendicular, t, sg)
        fx = -gamma_perp * (dvx - e_dot_v * ex)
        fy = -gamma_perp * (dvy - e_dot_v * ey)
        fz = -gamma_perp * (dvz - e_dot_v * ez)
        if noise_key is not None:
            xx, xy, xz = antisymmetric_vector_noise(noise_key, i, j)
            e_dot_xi = ex * xx + ey * xy + ez * xz
            root_par = table_lookup(root_friction_parallel, t, sg)
            amp_perp = noise_scale * table_lookup(root_friction_perpendicular, t, sg)
            f_radial += noise_scale * root_par * e_dot_xi
            fx += amp_perp * (xx - e_dot_xi * ex)
            fy += amp_perp * (xy - e_dot_xi * ey)
            fz += amp_perp * (xz - e_dot_xi * ez)
    return f_radial, fx, fy, fz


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
    """``x`` wrapped into [0, edge), as :func:`mzdpd.kernels.cells.assign_cells` bins it."""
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


@nb.njit(cache=True, parallel=True, error_model="numpy")
def cell_pair_forces(
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    ids: np.ndarray,
    box: np.ndarray,
    n_layers: int,
    cells_per_layer: int,
    parallel_layers: bool,
    cell_start: np.ndarray,
    runs: np.ndarray,
    n_runs: np.ndarray,
    image_shifts,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    force_table: np.ndarray,
    energy_table: np.ndarray,
    friction_parallel,
    friction_perpendicular,
    root_friction_parallel,
    root_friction_perpendicular,
    noise_key,
    noise_scale: float,
    force: np.ndarray,
    energy,
    virial,
) -> None:
    """Total DPD pair force on every particle (kJ mol⁻¹ nm⁻¹), all arrays in cell order.

    ``runs``/``n_runs``/``parallel_layers`` from :func:`layered_cell_runs`. ``noise_scale`` =
    √(2 k_BT / Δt), so F^R = noise_scale √γ ξ, with √γ from the ``root_friction_*`` tables
    (the square roots of the friction tables' grid values: for the Groot–Warren weight
    √γ(r) ∝ 1 − r/r_c is exact under linear interpolation, and no square root is taken per
    pair). ``energy[p]`` gets the conservative energy of
    the pairs p owns (kJ/mol), ``virial[p]`` their r_ij ⊗ F_ij (xx, yy, zz, xy, xz, yz;
    kJ/mol), so sums over particles count every pair once; pass ``None`` for either on steps
    that do not record them (compiled out). A pair at r = 0 exerts no force.
    """
    n = positions.shape[0]
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    max_cutoff2 = cutoff2.max()
    for p in nb.prange(n):
        force[p, 0] = 0.0
        force[p, 1] = 0.0
        force[p, 2] = 0.0
    n_phases, n_tasks = layer_phases(n_layers, parallel_layers)
    for phase in range(n_phases):
        for task in nb.prange(n_tasks):
            layer = layer_of_task(phase, task, n_layers, parallel_layers)
            if layer < 0:
                continue
            first_cell = layer * cells_per_layer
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
                for q in range(n_runs[c]):
                    first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
                    if image_shifts is not None:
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
                        if image_shifts is None:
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
                        r = math.sqrt(r2)
                        inv_r = 1.0 / r
                        ex = dx * inv_r
                        ey = dy * inv_r
                        ez = dz * inv_r
                        sg = r * inv_dr[t]
                        f_radial = table_lookup(force_table, t, sg)
                        if energy is not None:
                            ei += table_energy(force_table, energy_table, t, sg, 1.0 / inv_dr[t])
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
                        fxi += fx
                        fyi += fy
                        fzi += fz
                        force[s, 0] -= fx
                        force[s, 1] -= fy
                        force[s, 2] -= fz
                        if virial is not None:
                            wxx += dx * fx
                            wyy += dy * fy
                            wzz += dz * fz
                            wxy += dx * fy
                            wxz += dx * fz
                            wyz += dy * fz
                force[p, 0] += fxi
                force[p, 1] += fyi
                force[p, 2] += fzi
                if energy is not None:
                    energy[p] = ei
                if virial is not None:
                    virial[p, 0] = wxx
                    virial[p, 1] = wyy
                    virial[p, 2] = wzz
                    virial[p, 3] = wxy
                    virial[p, 4] = wxz
                    virial[p, 5] = wyz


@nb.njit(cache=True, parallel=True, error_model="numpy")
def cell_conservative_observables(
    positions: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    n_layers: int,
    cells_per_layer: int,
    parallel_layers: bool,
    cell_start: np.ndarray,
    runs: np.ndarray,
    n_runs: np.ndarray,
    image_shifts,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    force_table: np.ndarray,
    force: np.ndarray,
    laplacian: np.ndarray,
) -> None:
    """Conservative force F^C_p = −∇_p U and ∇_p² U per particle (cell order), for the
    configurational temperature k_BT_conf = Σ|∇U|² / Σ∇²U. Per pair ∇_i² u = ∇_j² u =
    u'' + 2u'/r with u' = −f and u'' = −f' (the slope of the table segment)."""
    n = positions.shape[0]
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    max_cutoff2 = cutoff2.max()
    for p in nb.prange(n):
        force[p, 0] = 0.0
        force[p, 1] = 0.0
        force[p, 2] = 0.0
        laplacian[p] = 0.0
    n_phases, n_tasks = layer_phases(n_layers, parallel_layers)
    for phase in range(n_phases):
        for task in nb.prange(n_tasks):
            layer = layer_of_task(phase, task, n_layers, parallel_layers)
            if layer < 0:
                continue
            first_cell = layer * cells_per_layer
            c = first_cell
            for p in range(cell_start[first_cell], cell_start[first_cell + cells_per_layer]):
                while cell_start[c + 1] <= p:
                    c += 1
                ti = types[p]
                xi, yi, zi = positions[p, 0], positions[p, 1], positions[p, 2]
                for q in range(n_runs[c]):
                    first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
                    if image_shifts is not None:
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
                        if image_shifts is None:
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
                        r = math.sqrt(r2)
                        sg = r * inv_dr[t]
                        b = int(sg)
                        f_radial = table_lookup(force_table, t, sg)
                        slope = (force_table[t, b + 1] - force_table[t, b]) * inv_dr[t]
                        lap = -slope - 2.0 * f_radial / r
                        scale = f_radial / r
                        force[p, 0] += scale * dx
                        force[p, 1] += scale * dy
                        force[p, 2] += scale * dz
                        force[s, 0] -= scale * dx
                        force[s, 1] -= scale * dy
                        force[s, 2] -= scale * dz
                        laplacian[p] += lap
                        laplacian[s] += lap
