"""Integrator pieces (numba kernels): kicks, drifts and the Shardlow pair sweep.

Velocity-Verlet (Groot & Warren 1997, with λ):
    v ← v + ½Δt F/m;   x ← x + Δt v;   ṽ = v + (λ − ½) Δt F/m;
    F ← F(x, ṽ);       v ← v + ½Δt F/m.
Shardlow splitting (Shardlow 2003; exact pair update as in Lowe 1999 / De Fabritiis 2006): the
dissipative–random part is integrated pair by pair, exactly, for one full Δt; then velocity
Verlet advances the conservative part. The pair sweep runs over the layered cell stencil of
:mod:`mzdpd.kernels.pair_forces` (arrays in cell order).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .pair_forces import antisymmetric_vector_noise, layer_of_task, layer_phases, table_lookup
from .rng import pair_key, unit_uniform


@nb.njit(cache=True, parallel=True)
def kick(velocities: np.ndarray, force: np.ndarray, inv_mass: np.ndarray, half_dt: float) -> None:
    """v ← v + (Δt/2) F / m, in place (nm/ps)."""
    for i in nb.prange(velocities.shape[0]):
        a = half_dt * inv_mass[i]
        velocities[i, 0] += a * force[i, 0]
        velocities[i, 1] += a * force[i, 1]
        velocities[i, 2] += a * force[i, 2]


@nb.njit(cache=True, parallel=True)
def kick_drift(
    positions: np.ndarray,
    velocities: np.ndarray,
    force: np.ndarray,
    inv_mass: np.ndarray,
    half_dt: float,
    dt: float,
) -> float:
    """v ← v + (Δt/2) F/m, then x ← x + Δt v, in place. Returns the largest squared step
    |Δx|² (nm²); NaN, if any coordinate became non-finite."""
    n = positions.shape[0]
    step2 = np.empty(n)
    for i in nb.prange(n):
        a = half_dt * inv_mass[i]
        vx = velocities[i, 0] + a * force[i, 0]
        vy = velocities[i, 1] + a * force[i, 1]
        vz = velocities[i, 2] + a * force[i, 2]
        velocities[i, 0] = vx
        velocities[i, 1] = vy
        velocities[i, 2] = vz
        positions[i, 0] += dt * vx
        positions[i, 1] += dt * vy
        positions[i, 2] += dt * vz
        step2[i] = dt * dt * (vx * vx + vy * vy + vz * vz)
    largest = 0.0
    for i in range(n):
        s = step2[i]
        if not (s < 1e300):
            return math.nan
        if s > largest:
            largest = s
    return largest


@nb.njit(cache=True, parallel=True)
def predict_velocity(
    velocities: np.ndarray,
    force: np.ndarray,
    inv_mass: np.ndarray,
    shift_dt: float,
    out: np.ndarray,
) -> None:
    """ṽ = v + (λ − ½) Δt F/m (``shift_dt`` = (λ − ½) Δt), the velocity the dissipative force
    of Groot–Warren velocity Verlet sees."""
    for i in nb.prange(velocities.shape[0]):
        a = shift_dt * inv_mass[i]
        out[i, 0] = velocities[i, 0] + a * force[i, 0]
        out[i, 1] = velocities[i, 1] + a * force[i, 1]
        out[i, 2] = velocities[i, 2] + a * force[i, 2]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def cell_shardlow_sweep(
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    ids: np.ndarray,
    masses: np.ndarray,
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
    decay_parallel: np.ndarray,
    decay_perpendicular,
    reduced_mass: np.ndarray,
    noise_key,
    kT: float,
    dt: float,
    virial,
) -> None:
    """Exact dissipative–random update of every pair over Δt, swept in a fixed order (arrays
    in cell order; layers of one parity in parallel, see the module docstring).

    For a pair with reduced mass μ, the relative velocity along e is an Ornstein–Uhlenbeck
    process du∥ = −(γ∥/μ) u∥ dt + (√(2 k_BT γ∥)/μ) dW, advanced exactly:
        u∥' = a u∥ + √(k_BT/μ (1 − a²)) ξ,   a = exp(−γ∥ Δt/μ),
    likewise across e with γ⊥. The decay factors a∥(r), a⊥(r) are tabulated per type pair for
    this Δt (``decay_parallel``, ``decay_perpendicular``, same grid as the force tables, with the
    pair's reduced mass ``reduced_mass[t]``); the noise amplitude is computed from the
    interpolated a, so every pair update keeps k_BT/μ as its stationary variance exactly.
    The change Δu is shared as Δv_i = (μ/m_i) Δu, Δv_j = −(μ/m_j) Δu,
    conserving momentum pair by pair; stable for any γΔt/m. ``virial[p]`` gets
    r_ij ⊗ (μ Δu)/Δt of the pairs p owns (the dissipative–random virial over the step), unless
    it is ``None``.
    """
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    max_cutoff2 = cutoff2.max()
    inv_dt = 1.0 / dt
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
                mi = masses[p]
                idi = ids[p]
                if virial is not None:
                    for w in range(6):
                        virial[p, w] = 0.0
                for q in range(n_runs[c]):
                    first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
                    if image_shifts is not None:
                        xq = positions[p, 0] - bx * image_shifts[c, q, 0]
                        yq = positions[p, 1] - by * image_shifts[c, q, 1]
                        zq = positions[p, 2] - bz * image_shifts[c, q, 2]
                    else:
                        xq, yq, zq = positions[p, 0], positions[p, 1], positions[p, 2]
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
                        ex = dx / r
                        ey = dy / r
                        ez = dz / r
                        sg = r * inv_dr[t]
                        mj = masses[s]
                        mu = reduced_mass[t]
                        ux = velocities[p, 0] - velocities[s, 0]
                        uy = velocities[p, 1] - velocities[s, 1]
                        uz = velocities[p, 2] - velocities[s, 2]
                        u_par = ex * ux + ey * uy + ez * uz
                        decay_par = table_lookup(decay_parallel, t, sg)
                        du_par = (decay_par - 1.0) * u_par
                        dux = 0.0
                        duy = 0.0
                        duz = 0.0
                        if decay_perpendicular is None:
                            if noise_key is not None:
                                key = pair_key(noise_key, idi, ids[s])
                                amp = math.sqrt(kT / mu * (1.0 - decay_par * decay_par))
                                du_par += amp * unit_uniform(key)
                        else:
                            decay_perp = table_lookup(decay_perpendicular, t, sg)
                            dux = (decay_perp - 1.0) * (ux - u_par * ex)
                            duy = (decay_perp - 1.0) * (uy - u_par * ey)
                            duz = (decay_perp - 1.0) * (uz - u_par * ez)
                            if noise_key is not None:
                                xx, xy, xz = antisymmetric_vector_noise(noise_key, idi, ids[s])
                                e_dot_xi = ex * xx + ey * xy + ez * xz
                                amp_par = math.sqrt(kT / mu * (1.0 - decay_par * decay_par))
                                du_par += amp_par * e_dot_xi
                                amp_perp = math.sqrt(kT / mu * (1.0 - decay_perp * decay_perp))
                                dux += amp_perp * (xx - e_dot_xi * ex)
                                duy += amp_perp * (xy - e_dot_xi * ey)
                                duz += amp_perp * (xz - e_dot_xi * ez)
                        dux += du_par * ex
                        duy += du_par * ey
                        duz += du_par * ez
                        jx = mu * dux
                        jy = mu * duy
                        jz = mu * duz
                        velocities[p, 0] += jx / mi
                        velocities[p, 1] += jy / mi
                        velocities[p, 2] += jz / mi
                        velocities[s, 0] -= jx / mj
                        velocities[s, 1] -= jy / mj
                        velocities[s, 2] -= jz / mj
                        if virial is not None:
                            virial[p, 0] += dx * jx * inv_dt
                            virial[p, 1] += dy * jy * inv_dt
                            virial[p, 2] += dz * jz * inv_dt
                            virial[p, 3] += dx * jy * inv_dt
                            virial[p, 4] += dx * jz * inv_dt
                            virial[p, 5] += dy * jz * inv_dt
