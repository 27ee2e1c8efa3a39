"""The pairwise memory of one pair (numba kernels, inlined into the pair loops), docs/design.md §11.

The per-pair parts of :mod:`mzdpd.kernels.memory`: the counter-based normals of a pair, the
exact Ornstein–Uhlenbeck update of its auxiliary slots, and the exact coupling rotation of its
relative velocity and slots (:func:`couple_pair`; equations in :mod:`mzdpd.kernels.memory`).
They live in a module of their own so that the one pair traversal
(:mod:`mzdpd.kernels.traversal`, kind ``MEMORY``) and the pair-list sweep of
:mod:`mzdpd.kernels.memory` share them without importing each other.

The memory arguments of the traversal are one tuple, ``memory`` = (ζ (P, S, 3) √(kJ/mol),
b∥ (n_type_pairs, S, n + 1) √(amu) ps⁻¹, b⊥ (same shape), has b⊥, 1/Δr (n_type_pairs,) nm⁻¹,
h ps, relax, relax noise key, ou (S, 4), partner (S,)): the slots of pair row p, their
couplings on the r grid, the duration of the coupling flow, and whether (and with which key)
each pair's ζ then takes its exact OU step ``ou`` (see :func:`ou_update`).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .rng import mix64, pair_key

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_S32 = np.uint64(32)
_LOW32 = np.uint64(0xFFFFFFFF)
_TWO_M31 = 1.0 / 2147483648.0  # 2**-31: a 32-bit word onto [0, 2)


@nb.njit(cache=True, inline="always")
def normal_pair(key: np.uint64, draw: np.int64) -> tuple[float, float]:
    """Two independent standard normal deviates: Marsaglia's polar method on the two 32-bit
    halves of one hash per attempt (accepted with probability π/4; the attempt counter keeps the
    result a pure function of ``key`` and ``draw``). Tails reach about 9σ."""
    attempt = np.uint64(0)
    while True:
        h = mix64(key + (np.uint64(draw) * np.uint64(64) + attempt) * _GOLDEN)
        u = np.float64(h >> _S32) * _TWO_M31 - 1.0
        v = np.float64(h & _LOW32) * _TWO_M31 - 1.0
        s = u * u + v * v
        if 0.0 < s < 1.0:
            factor = math.sqrt(-2.0 * math.log(s) / s)
            return u * factor, v * factor
        attempt += np.uint64(1)


@nb.njit(cache=True, inline="always")
def fill_normals(noise_key: np.uint64, i: np.int64, j: np.int64, out: np.ndarray) -> None:
    """``out[:]`` ← standard normals of pair {i, j} under ``noise_key`` (out[3k + α] is mode k,
    component α); the same numbers whatever order the pairs are visited in."""
    key = pair_key(noise_key, i, j)
    n = out.shape[0]
    for g in range(0, n, 2):
        z0, z1 = normal_pair(key, g // 2)
        out[g] = z0
        if g + 1 < n:
            out[g + 1] = z1


@nb.njit(cache=True, inline="always")
def draw_equilibrium(
    zeta: np.ndarray, row: int, noise_key: np.uint64, i: np.int64, j: np.int64, root_kT: float
) -> None:
    """ζ of pair row ``row`` drawn from N(0, k_BT): √(k_BT) times the normals of
    :func:`fill_normals` for pair {i, j} (slot k, component α from normal 3k + α)."""
    key = pair_key(noise_key, i, j)
    n = 3 * zeta.shape[1]
    for g in range(0, n, 2):
        z0, z1 = normal_pair(key, g // 2)
        zeta[row, g // 3, g % 3] = root_kT * z0
        if g + 1 < n:
            zeta[row, (g + 1) // 3, (g + 1) % 3] = root_kT * z1


@nb.njit(cache=True, inline="always")
def cos_sin(angle: float) -> tuple[float, float]:
    """(cos θ, sin θ) from one tangent, t = tan(θ/2): cos θ = (1 − t²)/(1 + t²),
    sin θ = 2t/(1 + t²); cos² + sin² = 1 to round-off, also where t overflows to ±inf."""
    t = math.tan(0.5 * angle)
    if not abs(t) < 1e150:
        return -1.0, 0.0
    inv = 1.0 / (1.0 + t * t)
    return (1.0 - t * t) * inv, 2.0 * t * inv


@nb.njit(cache=True, inline="always", error_model="numpy")
def mode_lookup(table: np.ndarray, t: int, k: int, s: float) -> float:
    """Linear interpolation of ``table[t, k, :]`` at grid coordinate ``s = r/Δr``."""
    b = int(s)
    frac = s - b
    return table[t, k, b] + (table[t, k, b + 1] - table[t, k, b]) * frac


@nb.njit(cache=True, inline="always")
def ou_update(
    zeta: np.ndarray, p: int, ou: np.ndarray, partner: np.ndarray, normals: np.ndarray
) -> None:
    """The exact OU step of every slot of pair row ``p``: ζ_k ← ou[k, 0] ζ_k + ou[k, 2] ξ_k for
    an exponential slot (partner[k] = k); for a block (k, q = partner[k]), k < q,
    ζ_k ← M_kk ζ_k + M_kq ζ_q + L_kk ξ_k + L_kq ξ_q and likewise ζ_q, from the old values."""
    for k in range(zeta.shape[1]):
        q = partner[k]
        if q == k:
            for a in range(3):
                zeta[p, k, a] = ou[k, 0] * zeta[p, k, a] + ou[k, 2] * normals[3 * k + a]
        elif q > k:
            for a in range(3):
                z0 = zeta[p, k, a]
                z1 = zeta[p, q, a]
                x0 = normals[3 * k + a]
                x1 = normals[3 * q + a]
                zeta[p, k, a] = ou[k, 0] * z0 + ou[k, 1] * z1 + ou[k, 2] * x0 + ou[k, 3] * x1
                zeta[p, q, a] = ou[q, 1] * z0 + ou[q, 0] * z1 + ou[q, 3] * x0 + ou[q, 2] * x1


@nb.njit(cache=True, inline="always", error_model="numpy")
def couple_pair(
    row: int,
    a: int,
    b: int,
    dx: float,
    dy: float,
    dz: float,
    r2: float,
    t: int,
    velocities: np.ndarray,
    masses: np.ndarray,
    memory: tuple,
) -> None:
    """The exact coupling flow over h of pair row ``row`` (slots ζ[row]) between particles
    ``a`` (the lower original index) and ``b`` of ``velocities``/``masses``, r_ab = (dx, dy, dz)
    (nm), 0 < r² = ``r2`` < r_c², type-pair row ``t``: the rotation of (√μ v_ab·e, ζ_k·e) by
    Ω∥h and of the two directions across e by Ω⊥h (:mod:`mzdpd.kernels.memory`), the impulse
    μΔu on a and −μΔu on b. ``memory`` as in the module doc."""
    zeta, root_par, root_perp, has_perp, inv_dr, h = memory[:6]
    n_modes = zeta.shape[1]
    if n_modes == 0:
        return
    r = math.sqrt(r2)
    ex = dx / r
    ey = dy / r
    ez = dz / r
    sg = r * inv_dr[t]
    mi = masses[a]
    mj = masses[b]
    mu = mi * mj / (mi + mj)
    root_mu = math.sqrt(mu)
    inv_root_mu = 1.0 / root_mu
    ux = velocities[a, 0] - velocities[b, 0]
    uy = velocities[a, 1] - velocities[b, 1]
    uz = velocities[a, 2] - velocities[b, 2]
    u_par = ex * ux + ey * uy + ez * uz
    # along e: rotate (x, s) by Ω∥h (the couplings are looked up again for the update of ζ
    # rather than kept in a scratch array)
    omega2 = 0.0
    s_par = 0.0
    for k in range(n_modes):
        w = mode_lookup(root_par, t, k, sg) * inv_root_mu
        omega2 += w * w
        s_par += w * (ex * zeta[row, k, 0] + ey * zeta[row, k, 1] + ez * zeta[row, k, 2])
    du_x = 0.0
    du_y = 0.0
    du_z = 0.0
    if omega2 > 0.0:
        omega = math.sqrt(omega2)
        s_par /= omega
        x_par = root_mu * u_par
        cs, sn = cos_sin(omega * h)
        x_new = x_par * cs + s_par * sn
        ds = ((s_par * cs - x_par * sn) - s_par) / omega
        for k in range(n_modes):
            g = ds * (mode_lookup(root_par, t, k, sg) * inv_root_mu)
            zeta[row, k, 0] += g * ex
            zeta[row, k, 1] += g * ey
            zeta[row, k, 2] += g * ez
        du_par = (x_new - x_par) / root_mu
        du_x = du_par * ex
        du_y = du_par * ey
        du_z = du_par * ez
    if has_perp:
        # across e: the same rotation, by Ω⊥h, of vectors orthogonal to e
        omega2 = 0.0
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for k in range(n_modes):
            w = mode_lookup(root_perp, t, k, sg) * inv_root_mu
            omega2 += w * w
            c_par = ex * zeta[row, k, 0] + ey * zeta[row, k, 1] + ez * zeta[row, k, 2]
            sx += w * (zeta[row, k, 0] - c_par * ex)
            sy += w * (zeta[row, k, 1] - c_par * ey)
            sz += w * (zeta[row, k, 2] - c_par * ez)
        if omega2 > 0.0:
            omega = math.sqrt(omega2)
            sx /= omega
            sy /= omega
            sz /= omega
            xx = root_mu * (ux - u_par * ex)
            xy = root_mu * (uy - u_par * ey)
            xz = root_mu * (uz - u_par * ez)
            cs, sn = cos_sin(omega * h)
            dsx = (sx * cs - xx * sn) - sx
            dsy = (sy * cs - xy * sn) - sy
            dsz = (sz * cs - xz * sn) - sz
            for k in range(n_modes):
                g = mode_lookup(root_perp, t, k, sg) * inv_root_mu / omega
                zeta[row, k, 0] += g * dsx
                zeta[row, k, 1] += g * dsy
                zeta[row, k, 2] += g * dsz
            du_x += (xx * cs + sx * sn - xx) / root_mu
            du_y += (xy * cs + sy * sn - xy) / root_mu
            du_z += (xz * cs + sz * sn - xz) / root_mu
    # the impulse μΔu on a, −μΔu on b: momentum is exact pair by pair
    jx = mu * du_x
    jy = mu * du_y
    jz = mu * du_z
    velocities[a, 0] += jx / mi
    velocities[a, 1] += jy / mi
    velocities[a, 2] += jz / mi
    velocities[b, 0] -= jx / mj
    velocities[b, 1] -= jy / mj
    velocities[b, 2] -= jz / mj


@nb.njit(cache=True, inline="always")
def idle_memory() -> tuple:
    """A ``memory`` tuple for the traversal's other kinds (no pairs, no slots): the types of a
    real one, so that every call site compiles the same pair body."""
    return (
        np.zeros((0, 0, 3)),
        np.zeros((1, 0, 2)),
        np.zeros((1, 0, 2)),
        False,
        np.ones(1),
        0.0,
        False,
        np.uint64(0),
        np.zeros((0, 4)),
        np.zeros(0, dtype=np.int64),
    )
