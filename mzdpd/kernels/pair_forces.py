"""DPD pair forces (numba kernels), DESIGN §6.

For each pair within its cutoff r_c (e = r_ij / r_ij, v_ij = v_i − v_j):

    F^C = f(r) e
    F^D = −γ∥(r) (e·v_ij) e − γ⊥(r) (1 − ee)·v_ij
    F^R = [√(2 k_BT γ∥(r)) ee + √(2 k_BT γ⊥(r)) (1 − ee)]·ξ_ij / √Δt

f (kJ mol⁻¹ nm⁻¹), γ∥ and γ⊥ (amu ps⁻¹) are tabulated per type pair on a uniform grid
r_k = k Δr, k = 0 … n − 1, Δr = r_c / (n − 1), and interpolated linearly. The pair energy
is the exact integral of that piecewise-linear force, so energy and force are consistent.

Terms a model lacks are compiled out: pass ``None`` for ``friction_parallel``,
``friction_perpendicular`` or ``noise_key`` and numba prunes the branch at compile time
(no runtime test in the pair loop, one specialisation per combination).

Thread safety and determinism: each pair slot k is written by its owner i only; a second
loop gathers −F_ij onto each partner j through the reverse list in a fixed order.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .neighbors import minimum_image
from .rng import pair_key, uniform_unit_variance

_C0 = np.uint64(0)
_C1 = np.uint64(1)
_C2 = np.uint64(2)
_C3 = np.uint64(3)


@nb.njit(cache=True, inline="always")
def table_lookup(table: np.ndarray, t: int, s: float) -> float:
    """Linear interpolation of row ``t`` at grid coordinate ``s = r / Δr`` (0 ≤ s < n − 1)."""
    b = int(s)
    frac = s - b
    return table[t, b] + (table[t, b + 1] - table[t, b]) * frac


@nb.njit(cache=True, inline="always")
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


@nb.njit(cache=True, parallel=True)
def dpd_pair_forces(
    positions: np.ndarray,
    velocities: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    start: np.ndarray,
    partner: np.ndarray,
    reverse_start: np.ndarray,
    reverse_slot: np.ndarray,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    force_table: np.ndarray,
    energy_table: np.ndarray,
    friction_parallel,
    friction_perpendicular,
    noise_key,
    noise_scale: float,
    pair_force: np.ndarray,
    force: np.ndarray,
    energy: np.ndarray,
    virial: np.ndarray,
) -> None:
    """Total DPD pair force on every particle (kJ mol⁻¹ nm⁻¹), written into ``force``.

    ``noise_scale`` = √(2 k_BT / Δt) so that F^R = noise_scale √γ ξ. ``energy[i]`` gets the
    conservative energy of the pairs i owns (kJ/mol), ``virial[i]`` the six components
    (xx, yy, zz, xy, xz, yz) of Σ_owned r_ij ⊗ F_ij (kJ/mol) of all three forces.
    ``pair_force`` (M, 3) is scratch for the slot forces. A pair at r = 0 exerts no force
    (its direction is undefined): no division by zero.
    """
    n = positions.shape[0]
    inv_box = 1.0 / box
    for i in nb.prange(n):
        ti = types[i]
        xi, yi, zi = positions[i, 0], positions[i, 1], positions[i, 2]
        vxi, vyi, vzi = velocities[i, 0], velocities[i, 1], velocities[i, 2]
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
        for k in range(start[i], start[i + 1]):
            j = partner[k]
            t = pair_table_index[ti, types[j]]
            dx = minimum_image(xi - positions[j, 0], box[0], inv_box[0])
            dy = minimum_image(yi - positions[j, 1], box[1], inv_box[1])
            dz = minimum_image(zi - positions[j, 2], box[2], inv_box[2])
            r2 = dx * dx + dy * dy + dz * dz
            if r2 >= cutoff2[t] or r2 == 0.0:
                pair_force[k, 0] = 0.0
                pair_force[k, 1] = 0.0
                pair_force[k, 2] = 0.0
                continue
            r = math.sqrt(r2)
            inv_r = 1.0 / r
            ex = dx * inv_r
            ey = dy * inv_r
            ez = dz * inv_r
            s = r * inv_dr[t]
            f_radial = table_lookup(force_table, t, s)
            ei += table_energy(force_table, energy_table, t, s, 1.0 / inv_dr[t])
            fx = 0.0
            fy = 0.0
            fz = 0.0
            if friction_parallel is not None:
                dvx = vxi - velocities[j, 0]
                dvy = vyi - velocities[j, 1]
                dvz = vzi - velocities[j, 2]
                e_dot_v = ex * dvx + ey * dvy + ez * dvz
                gamma_par = table_lookup(friction_parallel, t, s)
                f_radial -= gamma_par * e_dot_v
                if friction_perpendicular is None:
                    if noise_key is not None:
                        key = pair_key(noise_key, i, j)
                        f_radial += (
                            noise_scale * math.sqrt(gamma_par) * uniform_unit_variance(key, _C0)
                        )
                else:
                    gamma_perp = table_lookup(friction_perpendicular, t, s)
                    # (1 − ee)·v_ij
                    px = dvx - e_dot_v * ex
                    py = dvy - e_dot_v * ey
                    pz = dvz - e_dot_v * ez
                    fx -= gamma_perp * px
                    fy -= gamma_perp * py
                    fz -= gamma_perp * pz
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
                        f_radial += noise_scale * math.sqrt(gamma_par) * e_dot_xi
                        amp_perp = noise_scale * math.sqrt(gamma_perp)
                        fx += amp_perp * (xx - e_dot_xi * ex)
                        fy += amp_perp * (xy - e_dot_xi * ey)
                        fz += amp_perp * (xz - e_dot_xi * ez)
            fx += f_radial * ex
            fy += f_radial * ey
            fz += f_radial * ez
            pair_force[k, 0] = fx
            pair_force[k, 1] = fy
            pair_force[k, 2] = fz
            fxi += fx
            fyi += fy
            fzi += fz
            wxx += dx * fx
            wyy += dy * fy
            wzz += dz * fz
            wxy += dx * fy
            wxz += dx * fz
            wyz += dy * fz
        force[i, 0] = fxi
        force[i, 1] = fyi
        force[i, 2] = fzi
        energy[i] = ei
        virial[i, 0] = wxx
        virial[i, 1] = wyy
        virial[i, 2] = wzz
        virial[i, 3] = wxy
        virial[i, 4] = wxz
        virial[i, 5] = wyz
    gather_partner_forces(reverse_start, reverse_slot, pair_force, force)


@nb.njit(cache=True, parallel=True)
def gather_partner_forces(
    reverse_start: np.ndarray, reverse_slot: np.ndarray, pair_force: np.ndarray, force: np.ndarray
) -> None:
    """force[j] −= Σ_k pair_force[k] over the slots where j is the partner (Newton's third law)."""
    n = force.shape[0]
    for j in nb.prange(n):
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for q in range(reverse_start[j], reverse_start[j + 1]):
            k = reverse_slot[q]
            gx += pair_force[k, 0]
            gy += pair_force[k, 1]
            gz += pair_force[k, 2]
        force[j, 0] -= gx
        force[j, 1] -= gy
        force[j, 2] -= gz


@nb.njit(cache=True, parallel=True)
def conservative_observables(
    positions: np.ndarray,
    types: np.ndarray,
    box: np.ndarray,
    start: np.ndarray,
    partner: np.ndarray,
    reverse_start: np.ndarray,
    reverse_slot: np.ndarray,
    pair_table_index: np.ndarray,
    cutoff2: np.ndarray,
    inv_dr: np.ndarray,
    force_table: np.ndarray,
    pair_force: np.ndarray,
    force: np.ndarray,
    laplacian: np.ndarray,
) -> None:
    """Conservative force F^C_i and the Laplacian of the pair energy, for the configurational
    temperature k_BT_conf = Σ_i |∇_i U|² / Σ_i ∇_i² U.

    Per pair, ∇_i² u(r) = u''(r) + 2 u'(r) / r with u' = −f and u'' = −f' (slope of the table
    segment); both partners get the same value, so ``laplacian[i]`` holds twice the owned sum.
    """
    n = positions.shape[0]
    inv_box = 1.0 / box
    for i in nb.prange(n):
        ti = types[i]
        xi, yi, zi = positions[i, 0], positions[i, 1], positions[i, 2]
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        lap = 0.0
        for k in range(start[i], start[i + 1]):
            j = partner[k]
            t = pair_table_index[ti, types[j]]
            dx = minimum_image(xi - positions[j, 0], box[0], inv_box[0])
            dy = minimum_image(yi - positions[j, 1], box[1], inv_box[1])
            dz = minimum_image(zi - positions[j, 2], box[2], inv_box[2])
            r2 = dx * dx + dy * dy + dz * dz
            if r2 >= cutoff2[t] or r2 == 0.0:
                pair_force[k, 0] = 0.0
                pair_force[k, 1] = 0.0
                pair_force[k, 2] = 0.0
                continue
            r = math.sqrt(r2)
            s = r * inv_dr[t]
            b = int(s)
            f_radial = table_lookup(force_table, t, s)
            slope = (force_table[t, b + 1] - force_table[t, b]) * inv_dr[t]
            lap += 2.0 * (-slope - 2.0 * f_radial / r)
            scale = f_radial / r
            pair_force[k, 0] = scale * dx
            pair_force[k, 1] = scale * dy
            pair_force[k, 2] = scale * dz
            fxi += scale * dx
            fyi += scale * dy
            fzi += scale * dz
        force[i, 0] = fxi
        force[i, 1] = fyi
        force[i, 2] = fzi
        laplacian[i] = lap
    gather_partner_forces(reverse_start, reverse_slot, pair_force, force)
