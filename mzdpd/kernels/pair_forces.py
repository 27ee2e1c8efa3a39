"""The DPD pair force evaluators (numba kernels), docs/design.md §6.

The functions here evaluate one pair; the pair loop that calls them is the one traversal of
:mod:`mzdpd.kernels.traversal` (its ``FORCES``, ``CONSERVATIVE`` and ``PAIR_ROWS`` kinds).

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
in cell order. A term the model lacks is switched off by its flag (one compiled version for
every model). F^R = √(2 k_BT/Δt) √γ ξ takes √γ from tables of the square roots of the friction
tables' grid values: for the Groot–Warren weight √γ(r) ∝ 1 − r/r_c is exact under linear
interpolation, and no square root is taken per pair.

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
    friction_tables: tuple,
    friction_flags: tuple,
    noise_key: np.uint64,
    noise_scale: float,
) -> tuple[float, float, float, float]:
    """F^D + F^R of one pair at grid coordinate ``sg`` of type-pair row ``t``:

        F^D = −γ∥ (e·v_ij) e − γ⊥ (1 − ee)·v_ij
        F^R = noise_scale [√γ∥ ee + √γ⊥ (1 − ee)]·ξ_ij,   noise_scale = √(2 k_BT/Δt)

    ``friction_tables`` = (γ∥, γ⊥, √γ∥, √γ⊥, …) and ``friction_flags`` = (…, has γ⊥, has
    noise) as in :func:`mzdpd.kernels.traversal.traverse_layer`. Returns (the radial magnitude
    along e, and the x, y, z of the transverse part). With no transverse friction the noise is
    the scalar ξ of the pair key itself.
    """
    friction_parallel = friction_tables[0]
    e_dot_v = ex * dvx + ey * dvy + ez * dvz
    f_radial = -table_lookup(friction_parallel, t, sg) * e_dot_v
    fx = 0.0
    fy = 0.0
    fz = 0.0
    if not friction_flags[1]:
        if friction_flags[2]:
            root_par = table_lookup(friction_tables[2], t, sg)
            f_radial += noise_scale * root_par * unit_uniform(pair_key(noise_key, i, j))
    else:
        gamma_perp = table_lookup(friction_tables[1], t, sg)
        fx = -gamma_perp * (dvx - e_dot_v * ex)
        fy = -gamma_perp * (dvy - e_dot_v * ey)
        fz = -gamma_perp * (dvz - e_dot_v * ez)
        if friction_flags[2]:
            xx, xy, xz = antisymmetric_vector_noise(noise_key, i, j)
            e_dot_xi = ex * xx + ey * xy + ez * xz
            root_par = table_lookup(friction_tables[2], t, sg)
            amp_perp = noise_scale * table_lookup(friction_tables[3], t, sg)
            f_radial += noise_scale * root_par * e_dot_xi
            fx += amp_perp * (xx - e_dot_xi * ex)
            fy += amp_perp * (xy - e_dot_xi * ey)
            fz += amp_perp * (xz - e_dot_xi * ez)
    return f_radial, fx, fy, fz


@nb.njit(cache=True, inline="always", error_model="numpy")
def pair_force(
    dx: float,
    dy: float,
    dz: float,
    r2: float,
    t: int,
    inv_dr: np.ndarray,
    force_table: np.ndarray,
    dvx: float,
    dvy: float,
    dvz: float,
    i: int,
    j: int,
    friction_tables: tuple,
    friction_flags: tuple,
    noise_key: np.uint64,
    noise_scale: float,
) -> tuple[float, float, float, float, float]:
    """The total DPD force F^C + F^D + F^R on i from j (kJ mol⁻¹ nm⁻¹) at separation
    (dx, dy, dz) = r_i − r_j, r² = ``r2`` > 0, relative velocity (dvx, dvy, dvz) = v_i − v_j,
    with the noise of the original indices i, j. Returns (Fx, Fy, Fz, the grid coordinate
    r/Δr, r). The friction part only when ``friction_flags[0]``."""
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
    if friction_flags[0]:
        f_dr, fx, fy, fz = dissipative_random_force(
            ex,
            ey,
            ez,
            dvx,
            dvy,
            dvz,
            t,
            sg,
            i,
            j,
            friction_tables,
            friction_flags,
            noise_key,
            noise_scale,
        )
        f_radial += f_dr
    fx += f_radial * ex
    fy += f_radial * ey
    fz += f_radial * ez
    return fx, fy, fz, sg, r


@nb.njit(cache=True, inline="always", error_model="numpy")
def conservative_observables(
    r2: float, t: int, inv_dr: np.ndarray, force_table: np.ndarray
) -> tuple[float, float]:
    """(f(r)/r, ∇²u) of one pair, for F^C = (f/r) r_ij and the configurational temperature
    k_BT_conf = Σ|∇U|² / Σ∇²U: ∇_i² u = ∇_j² u = u'' + 2u'/r with u' = −f and u'' = −f' (the
    slope of the table segment)."""
    r = math.sqrt(r2)
    sg = r * inv_dr[t]
    b = int(sg)
    f_radial = table_lookup(force_table, t, sg)
    slope = (force_table[t, b + 1] - force_table[t, b]) * inv_dr[t]
    lap = -slope - 2.0 * f_radial / r
    return f_radial / r, lap
