"""Integrator pieces (numba kernels): kicks, drifts and the Shardlow pair sweep.

Velocity-Verlet (Groot & Warren 1997, with λ):
    v ← v + ½Δt F/m;   x ← x + Δt v;   ṽ = v + (λ − ½) Δt F/m;
    F ← F(x, ṽ);       v ← v + ½Δt F/m.
Shardlow splitting (Shardlow 2003; exact pair update as in Lowe 1999 / De Fabritiis 2006): the
dissipative–random part is integrated pair by pair, exactly, for one full Δt; then velocity
Verlet advances the conservative part.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .neighbors import minimum_image
from .pair_forces import table_lookup
from .rng import pair_key, uniform_unit_variance

_C0 = np.uint64(0)
_C1 = np.uint64(1)
_C2 = np.uint64(2)
_C3 = np.uint64(3)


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


@nb.njit(cache=True)
def shardlow_sweep(
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    masses: np.ndarray,
    box: np.ndarray,
    start: np.ndarray,
    partner: np.ndarray,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    friction_parallel: np.ndarray,
    friction_perpendicular,
    noise_key,
    kT: float,
    dt: float,
    virial: np.ndarray,
) -> None:
    """Exact dissipative–random update of every pair over Δt, swept in list order.

    For a pair with reduced mass μ = m_i m_j/(m_i + m_j), the relative velocity along e obeys
    du∥ = −(γ∥/μ) u∥ dt + (√(2 k_BT γ∥)/μ) dW: an Ornstein–Uhlenbeck process, advanced exactly,
        u∥' = a u∥ + √(k_BT/μ (1 − a²)) ξ,   a = exp(−γ∥ Δt/μ),
    and likewise the two components across e with γ⊥. The change Δu is shared as
    Δv_i = (μ/m_i) Δu, Δv_j = −(μ/m_j) Δu: momentum is conserved pair by pair and the update is
    stable for any γΔt/m. The sweep is sequential (pairs share particles), in fixed list order.
    ``virial[i]`` gets r_ij ⊗ (μ Δu)/Δt of the pairs i owns (the D+R virial over the step).
    """
    n = positions.shape[0]
    inv_box = 1.0 / box
    inv_dt = 1.0 / dt
    for i in range(n):
        ti = types[i]
        mi = masses[i]
        for k in range(start[i], start[i + 1]):
            j = partner[k]
            t = pair_table_index[ti, types[j]]
            dx = minimum_image(positions[i, 0] - positions[j, 0], box[0], inv_box[0])
            dy = minimum_image(positions[i, 1] - positions[j, 1], box[1], inv_box[1])
            dz = minimum_image(positions[i, 2] - positions[j, 2], box[2], inv_box[2])
            r2 = dx * dx + dy * dy + dz * dz
            if r2 >= cutoff2[t] or r2 == 0.0:
                continue
            r = math.sqrt(r2)
            ex = dx / r
            ey = dy / r
            ez = dz / r
            s = r * inv_dr[t]
            mj = masses[j]
            mu = mi * mj / (mi + mj)
            ux = velocities[i, 0] - velocities[j, 0]
            uy = velocities[i, 1] - velocities[j, 1]
            uz = velocities[i, 2] - velocities[j, 2]
            u_par = ex * ux + ey * uy + ez * uz
            decay_par = math.exp(-table_lookup(friction_parallel, t, s) * dt / mu)
            du_par = (decay_par - 1.0) * u_par
            dux = 0.0
            duy = 0.0
            duz = 0.0
            if friction_perpendicular is None:
                if noise_key is not None:
                    key = pair_key(noise_key, i, j)
                    amp = math.sqrt(kT / mu * (1.0 - decay_par * decay_par))
                    du_par += amp * uniform_unit_variance(key, _C0)
            else:
                decay_perp = math.exp(-table_lookup(friction_perpendicular, t, s) * dt / mu)
                px = ux - u_par * ex
                py = uy - u_par * ey
                pz = uz - u_par * ez
                dux = (decay_perp - 1.0) * px
                duy = (decay_perp - 1.0) * py
                duz = (decay_perp - 1.0) * pz
                if noise_key is not None:
                    key = pair_key(noise_key, i, j)
                    xx = uniform_unit_variance(key, _C1)
                    xy = uniform_unit_variance(key, _C2)
                    xz = uniform_unit_variance(key, _C3)
                    # ξ_ji = −ξ_ij: antisymmetric vector noise, whichever particle owns the pair
                    if i > j:
                        xx = -xx
                        xy = -xy
                        xz = -xz
                    e_dot_xi = ex * xx + ey * xy + ez * xz
                    du_par += math.sqrt(kT / mu * (1.0 - decay_par * decay_par)) * e_dot_xi
                    amp_perp = math.sqrt(kT / mu * (1.0 - decay_perp * decay_perp))
                    dux += amp_perp * (xx - e_dot_xi * ex)
                    duy += amp_perp * (xy - e_dot_xi * ey)
                    duz += amp_perp * (xz - e_dot_xi * ez)
            dux += du_par * ex
            duy += du_par * ey
            duz += du_par * ez
            # impulse on i; −impulse on j
            jx = mu * dux
            jy = mu * duy
            jz = mu * duz
            velocities[i, 0] += jx / mi
            velocities[i, 1] += jy / mi
            velocities[i, 2] += jz / mi
            velocities[j, 0] -= jx / mj
            velocities[j, 1] -= jy / mj
            velocities[j, 2] -= jz / mj
            virial[i, 0] += dx * jx * inv_dt
            virial[i, 1] += dy * jy * inv_dt
            virial[i, 2] += dz * jz * inv_dt
            virial[i, 3] += dx * jy * inv_dt
            virial[i, 4] += dx * jz * inv_dt
            virial[i, 5] += dy * jz * inv_dt
