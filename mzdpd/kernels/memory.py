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

A pair list is kept as sorted int64 keys i·N + j (i < j, original particle indices); the sweeps
take it as the arrays ``first`` = i and ``second`` = j of those keys, in key order. b_Xk are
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

from .cells import assign_cells, cell_neighbor_table
from .rng import mix64, pair_key
from .traversal import PAIR_COUNT, PAIR_KEYS, sweep_layers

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
    root_amplitude_perpendicular,
    h: float,
    reverse: bool,
    ou: np.ndarray,
    partner: np.ndarray,
    noise_key,
) -> None:
    """Exact coupling flow of each pair over ``h`` (ps), pair after pair, in place on
    ``velocities`` (nm/ps, original order) and ``zeta`` (one row per pair), serially in pair order,
    or in reverse pair order with ``reverse`` (the mirror image of the forward sweep).

    With a ``noise_key`` each pair's ζ also gets the OU update of :func:`relax_auxiliary`
    (``ou``, ``partner`` for its sub-step): before its coupling in a forward sweep, after it
    in a reverse one. The OU update of pair p touches only ζ_p, so it commutes with the coupling
    of every other pair: fused or in a separate pass, the result is the same.
    ``root_amplitude_perpendicular`` ``None`` compiles the transverse coupling out. Positions may
    be unwrapped; r_ij is the minimum image.
    """
    n_pairs = first.shape[0]
    n_modes = zeta.shape[1]
    if n_modes == 0:
        return
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    normals = np.empty(3 * n_modes)
    w_par = np.empty(n_modes)
    w_perp = np.empty(n_modes)
    for q in range(n_pairs):
        p = n_pairs - 1 - q if reverse else q
        i = first[p]
        j = second[p]
        if noise_key is not None:
            if not reverse:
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
            r = math.sqrt(r2)
            ex = dx / r
            ey = dy / r
            ez = dz / r
            sg = r * inv_dr[t]
            mi = masses[i]
            mj = masses[j]
            mu = mi * mj / (mi + mj)
            root_mu = math.sqrt(mu)
            ux = velocities[i, 0] - velocities[j, 0]
            uy = velocities[i, 1] - velocities[j, 1]
            uz = velocities[i, 2] - velocities[j, 2]
            u_par = ex * ux + ey * uy + ez * uz
            # along e: rotate (x, s) by Ω∥h
            omega2 = 0.0
            s_par = 0.0
            for k in range(n_modes):
                w = mode_lookup(root_amplitude_parallel, t, k, sg) / root_mu
                w_par[k] = w
                omega2 += w * w
                s_par += w * (ex * zeta[p, k, 0] + ey * zeta[p, k, 1] + ez * zeta[p, k, 2])
            du_x = 0.0
            du_y = 0.0
            du_z = 0.0
            if omega2 > 0.0:
                omega = math.sqrt(omega2)
                s_par /= omega
                x_par = root_mu * u_par
                cs, sn = cos_sin(omega * h)
                x_new = x_par * cs + s_par * sn
                ds = (s_par * cs - x_par * sn) - s_par
                for k in range(n_modes):
                    g = ds * w_par[k] / omega
                    zeta[p, k, 0] += g * ex
                    zeta[p, k, 1] += g * ey
                    zeta[p, k, 2] += g * ez
                du_par = (x_new - x_par) / root_mu
                du_x = du_par * ex
                du_y = du_par * ey
                du_z = du_par * ez
            if root_amplitude_perpendicular is not None:
                # across e: the same rotation, by Ω⊥h, of vectors orthogonal to e
                omega2 = 0.0
                sx = 0.0
                sy = 0.0
                sz = 0.0
                for k in range(n_modes):
                    w = mode_lookup(root_amplitude_perpendicular, t, k, sg) / root_mu
                    w_perp[k] = w
                    omega2 += w * w
                    c_par = ex * zeta[p, k, 0] + ey * zeta[p, k, 1] + ez * zeta[p, k, 2]
                    sx += w * (zeta[p, k, 0] - c_par * ex)
                    sy += w * (zeta[p, k, 1] - c_par * ey)
                    sz += w * (zeta[p, k, 2] - c_par * ez)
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
                        g = w_perp[k] / omega
                        zeta[p, k, 0] += g * dsx
                        zeta[p, k, 1] += g * dsy
                        zeta[p, k, 2] += g * dsz
                    du_x += (xx * cs + sx * sn - xx) / root_mu
                    du_y += (xy * cs + sy * sn - xy) / root_mu
                    du_z += (xz * cs + sz * sn - xz) / root_mu
            # the impulse μΔu on i, −μΔu on j: momentum is exact pair by pair
            jx = mu * du_x
            jy = mu * du_y
            jz = mu * du_z
            velocities[i, 0] += jx / mi
            velocities[i, 1] += jy / mi
            velocities[i, 2] += jz / mi
            velocities[j, 0] -= jx / mj
            velocities[j, 1] -= jy / mj
            velocities[j, 2] -= jz / mj
        if noise_key is not None:
            if reverse:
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
    normals = np.empty(3 * n_modes)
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
            fill_normals(noise_key, i, key - i * n_particles, normals)
            for k in range(n_modes):
                for c in range(3):
                    zeta[b, k, c] = root_kT * normals[3 * k + c]
    return zeta, kept


@nb.njit(cache=True)
def neighbor_cells(n_cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 27 cells around each cell (itself included), periodic: the table of
    :func:`~mzdpd.kernels.cells.cell_neighbor_table`, built directly when every dimension has
    three or more cells (then the 27 are distinct and need no duplicate search)."""
    nx, ny, nz = n_cells[0], n_cells[1], n_cells[2]
    if nx < 3 or ny < 3 or nz < 3:
        return cell_neighbor_table(n_cells, 1)
    n_total = nx * ny * nz
    neighbors = np.empty((n_total, 27), dtype=np.int64)
    n_neighbors = np.full(n_total, 27, dtype=np.int64)
    for cx in range(nx):
        for cy in range(ny):
            for cz in range(nz):
                c = (cx * ny + cy) * nz + cz
                k = 0
                for dx in range(-1, 2):
                    for dy in range(-1, 2):
                        for dz in range(-1, 2):
                            ox = (cx + dx) % nx
                            oy = (cy + dy) % ny
                            oz = (cz + dz) % nz
                            neighbors[c, k] = (ox * ny + oy) * nz + oz
                            k += 1
    return neighbors, n_neighbors


@nb.njit(cache=True, parallel=True)
def sorted_pair_keys(positions: np.ndarray, box: np.ndarray, cutoff: float) -> np.ndarray:
    """Keys i·N + j (i < j) of every pair closer than ``cutoff`` (nm, minimum image, below half
    the smallest box edge), strictly increasing. Cell lists; two passes (count, then fill each
    particle's own segment and sort it), parallel over particles and the same for any number of
    threads."""
    n = positions.shape[0]
    n_cells = np.maximum(1, np.floor(box / cutoff)).astype(np.int64)
    cell_of, cell_start, members = assign_cells(positions, box, n_cells)
    neighbors, n_neighbors = neighbor_cells(n_cells)
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    cut2 = cutoff * cutoff
    counts = np.zeros(n + 1, dtype=np.int64)
    for i in nb.prange(n):
        c = cell_of[i]
        m = 0
        for q in range(n_neighbors[c]):
            other = neighbors[c, q]
            for s in range(cell_start[other], cell_start[other + 1]):
                j = members[s]
                if j <= i:
                    continue
                dx = positions[i, 0] - positions[j, 0]
                dy = positions[i, 1] - positions[j, 1]
                dz = positions[i, 2] - positions[j, 2]
                dx -= bx * np.rint(dx * ibx)
                dy -= by * np.rint(dy * iby)
                dz -= bz * np.rint(dz * ibz)
                if dx * dx + dy * dy + dz * dz < cut2:
                    m += 1
        counts[i + 1] = m
    for i in range(n):
        counts[i + 1] += counts[i]
    keys = np.empty(counts[n], dtype=np.int64)
    for i in nb.prange(n):
        c = cell_of[i]
        w = counts[i]
        for q in range(n_neighbors[c]):
            other = neighbors[c, q]
            for s in range(cell_start[other], cell_start[other + 1]):
                j = members[s]
                if j <= i:
                    continue
                dx = positions[i, 0] - positions[j, 0]
                dy = positions[i, 1] - positions[j, 1]
                dz = positions[i, 2] - positions[j, 2]
                dx -= bx * np.rint(dx * ibx)
                dy -= by * np.rint(dy * iby)
                dz -= bz * np.rint(dz * ibz)
                if dx * dx + dy * dy + dz * dz < cut2:
                    keys[w] = i * n + j
                    w += 1
        # insertion sort of this particle's few keys: the whole list is then sorted
        for a in range(counts[i] + 1, counts[i + 1]):
            v = keys[a]
            b = a - 1
            while b >= counts[i] and keys[b] > v:
                keys[b + 1] = keys[b]
                b -= 1
            keys[b + 1] = v
    return keys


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
    root_amplitude_perpendicular,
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
            if root_amplitude_perpendicular is None:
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


def _traversal_pair_keys(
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
) -> np.ndarray:
    """The strictly increasing keys i·N + j (i < j, original indices) of every pair within its
    cutoff, from the engine's own pair traversal (:func:`~mzdpd.kernels.traversal.sweep_layers`
    with ``PAIR_COUNT``, then ``PAIR_KEYS``) over the cell-sorted state: arrays in cell order,
    ``ids[p]`` the original index of slot p; the arguments are those of the engine's force pass.

    The keys come out grouped by the slot that owns the pair; a counting sort by i (serial,
    O(P)) and an insertion sort of each i's few keys (parallel over i) put them in key order,
    the same bits for any number of threads. Compiled twice, like the engine's step loop:
    :func:`traversal_pair_keys` (threads) and :func:`traversal_pair_keys_serial`.
    """
    n = positions.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    rows = np.zeros((1, 1), dtype=np.int64)
    none3 = np.zeros((1, 3))
    none1 = np.zeros(1)
    none6 = np.zeros((1, 6))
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
        friction_tables,
        friction_flags,
        parameters,
        False,
        (none3, none1, none6, counts, rows),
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
        friction_tables,
        friction_flags,
        parameters,
        False,
        (none3, none1, none6, offsets, owned),
    )
    # counting sort by the first index i = key // N
    start = np.zeros(n + 1, dtype=np.int64)
    for a in range(total):
        start[owned[a, 0] // n + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    keys = np.empty(total, dtype=np.int64)
    for a in range(total):
        key = owned[a, 0]
        i = key // n
        keys[fill[i]] = key
        fill[i] += 1
    for i in nb.prange(n):
        for a in range(start[i] + 1, start[i + 1]):
            v = keys[a]
            b = a - 1
            while b >= start[i] and keys[b] > v:
                keys[b + 1] = keys[b]
                b -= 1
            keys[b + 1] = v
    return keys


def _compiled(name: str, parallel: bool):
    """``_traversal_pair_keys`` compiled under its own name (each variant has its own cache)."""
    source = _traversal_pair_keys
    code = source.__code__.replace(co_name=name, co_qualname=name)
    function = types.FunctionType(code, source.__globals__, name, source.__defaults__)
    function.__qualname__ = name
    function.__doc__ = source.__doc__
    return nb.njit(cache=True, parallel=parallel, error_model="numpy")(function)


traversal_pair_keys = _compiled("traversal_pair_keys", True)
traversal_pair_keys_serial = _compiled("traversal_pair_keys_serial", False)
