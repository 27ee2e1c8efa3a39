"""Integrator pieces (numba kernels): the Shardlow pair update.

Velocity-Verlet (Groot & Warren 1997, with λ):
    v ← v + ½Δt F/m;   x ← x + Δt v;   ṽ = v + (λ − ½) Δt F/m;
    F ← F(x, ṽ);       v ← v + ½Δt F/m.
Shardlow splitting (Shardlow 2003; exact pair update as in Lowe 1999 / De Fabritiis 2006): the
dissipative–random part is integrated pair by pair, exactly, for one full Δt; then velocity
Verlet advances the conservative part. The pair update below is the ``SWEEP`` evaluator of the
one pair traversal (:mod:`mzdpd.kernels.traversal`); the kicks, drifts and the step loop are
:mod:`mzdpd.kernels.stepper`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .pair_forces import antisymmetric_vector_noise, table_lookup
from .rng import pair_key, unit_uniform


@nb.njit(cache=True, inline="always", error_model="numpy")
def shardlow_pair_update(
    p: int,
    s: int,
    dx: float,
    dy: float,
    dz: float,
    r2: float,
    t: int,
    inv_dr: np.ndarray,
    velocities: np.ndarray,
    masses: np.ndarray,
    i: int,
    j: int,
    friction_tables: tuple,
    friction_flags: tuple,
    noise_key: np.uint64,
    kT: float,
) -> tuple[float, float, float]:
    """Exact dissipative–random update of the pair of slots p, s over Δt, in place in
    ``velocities``; returns the impulse μ Δu on p (amu nm/ps).

    For a pair with reduced mass μ, the relative velocity along e is an Ornstein–Uhlenbeck
    process du∥ = −(γ∥/μ) u∥ dt + (√(2 k_BT γ∥)/μ) dW, advanced exactly:
        u∥' = a u∥ + √(k_BT/μ (1 − a²)) ξ,   a = exp(−γ∥ Δt/μ),
    likewise across e with γ⊥. The decay factors a∥(r), a⊥(r) are tabulated per type pair for
    this Δt (``friction_tables[4]``, ``[5]``, same grid as the force tables, with the pair's
    reduced mass ``friction_tables[6][0, t]``); the noise amplitude is computed from the
    interpolated a, so every pair update keeps k_BT/μ as its stationary variance exactly.
    The change Δu is shared as Δv_i = (μ/m_i) Δu, Δv_j = −(μ/m_j) Δu, conserving momentum pair
    by pair; stable for any γΔt/m. The noise is that of the original indices i, j.
    """
    decay_parallel = friction_tables[4]
    r = math.sqrt(r2)
    ex = dx / r
    ey = dy / r
    ez = dz / r
    sg = r * inv_dr[t]
    mi = masses[p]
    mj = masses[s]
    mu = friction_tables[6][0, t]
    ux = velocities[p, 0] - velocities[s, 0]
    uy = velocities[p, 1] - velocities[s, 1]
    uz = velocities[p, 2] - velocities[s, 2]
    u_par = ex * ux + ey * uy + ez * uz
    decay_par = table_lookup(decay_parallel, t, sg)
    du_par = (decay_par - 1.0) * u_par
    dux = 0.0
    duy = 0.0
    duz = 0.0
    if not friction_flags[1]:
        if friction_flags[2]:
            key = pair_key(noise_key, i, j)
            amp = math.sqrt(kT / mu * (1.0 - decay_par * decay_par))
            du_par += amp * unit_uniform(key)
    else:
        decay_perp = table_lookup(friction_tables[5], t, sg)
        dux = (decay_perp - 1.0) * (ux - u_par * ex)
        duy = (decay_perp - 1.0) * (uy - u_par * ey)
        duz = (decay_perp - 1.0) * (uz - u_par * ez)
        if friction_flags[2]:
            xx, xy, xz = antisymmetric_vector_noise(noise_key, i, j)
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
    return jx, jy, jz
