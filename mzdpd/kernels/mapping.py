"""Atom-to-bead mapping kernels (numba): centres of mass, summed forces, bead-pair forces.

Arrays in, arrays out; no configuration, no I/O. Units are those of the inputs (nm, nm/ps,
kJ/(mol nm), amu). docs/design.md §4.

Beads are given in CSR form: the atoms of bead ``I`` are
``bead_atoms[bead_start[I]:bead_start[I + 1]]`` (in increasing atom index); the first of them
is the bead's *reference atom*.

Every kernel is serial, so the output is the same whatever the number of numba threads. They
run in the MD reporter beside OpenMM's threads, where a second numba thread only competes with
them, and a parallel launch costs more than the O(N) per-bead sums and the bead-pair search
(40 us of 60 for 100 beads). They release the GIL (``nogil``), so that the Python thread
that drives OpenMM runs on while a mapper thread is in a kernel:

* :func:`bead_centres`: each atom is unwrapped onto the minimum image of its bead's reference
  atom, R_I = r_ref + Σ_i w_i (r_i − r_ref)_mi with w_i = m_i / M_I, then wrapped into [0, L).
  Correct while every atom of a bead lies within half a box edge of the reference atom.
* :func:`bead_weighted_sums`: Σ_{i∈I} w_i x_i (w = m/M for velocities, 1 for forces).
* :func:`bead_pairs_within`: the bead pairs I < J with |R_IJ| < r_c, from a cell list over bead
  centres; rows sorted by J, so the list does not depend on the cell order.
* :func:`bead_pair_forces`: F_IJ = Σ_{i∈I, j∈J} f_ij of atom pairs, f_ij from one of the pair
  evaluators (:data:`EVALUATOR_LJ`, :data:`EVALUATOR_WCA`, :data:`EVALUATOR_TABLE`) inside one
  traversal, from a cell list over atoms (atoms gathered into cell order) and the DPD
  engine's layered half stencil (:func:`mzdpd.kernels.cells.layered_cell_runs`): each atom
  pair is visited once, its force added with the sign of its bead order to the slot of
  (min(I, J), max(I, J)) in the bead-pair list (a binary search; atom pairs whose bead pair
  is not in the list are dropped).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .cells import wrapped

#: 2^(1/3): the squared WCA cutoff is 2^(1/3) σ².
_WCA_R2 = 2.0 ** (1.0 / 3.0)

#: Pair evaluators of :func:`bead_pair_forces`: Lennard-Jones cut at the cutoff, the same cut at
#: 2^(1/6) σ_ij (WCA), and a force table per atom-type pair.
EVALUATOR_LJ = 0
EVALUATOR_WCA = 1
EVALUATOR_TABLE = 2


@nb.njit(cache=True, nogil=True, error_model="numpy")
def bead_centres(
    positions: np.ndarray,
    box: np.ndarray,
    bead_start: np.ndarray,
    bead_atoms: np.ndarray,
    weights: np.ndarray,
) -> np.ndarray:
    """Mass-weighted centres (B, 3) of whole beads, wrapped into the box [0, L).

    ``positions`` (N, 3) may be wrapped per atom or unwrapped; ``weights`` (N,) are m_i / M_I.
    """
    n_beads = bead_start.shape[0] - 1
    out = np.empty((n_beads, 3), dtype=np.float64)
    for b in range(n_beads):
        s = bead_start[b]
        e = bead_start[b + 1]
        ref = bead_atoms[s]
        for d in range(3):
            edge = box[d]
            inv = 1.0 / edge
            x0 = positions[ref, d]
            acc = 0.0
            for k in range(s, e):
                i = bead_atoms[k]
                dx = positions[i, d] - x0
                dx -= edge * np.rint(dx * inv)
                acc += weights[i] * dx
            c = x0 + acc
            c -= edge * np.floor(c * inv)
            if c >= edge:  # c/L rounds up for a tiny negative c
                c -= edge
            elif c < 0.0:
                c = 0.0
            out[b, d] = c
    return out


@nb.njit(cache=True, nogil=True, error_model="numpy")
def bead_weighted_sums(
    values: np.ndarray, bead_start: np.ndarray, bead_atoms: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """Σ_{i∈I} w_i x_i per bead, (B, 3), for ``values`` (N, 3) and ``weights`` (N,)."""
    n_beads = bead_start.shape[0] - 1
    out = np.empty((n_beads, 3), dtype=np.float64)
    for b in range(n_beads):
        ax = 0.0
        ay = 0.0
        az = 0.0
        for k in range(bead_start[b], bead_start[b + 1]):
            i = bead_atoms[k]
            w = weights[i]
            ax += w * values[i, 0]
            ay += w * values[i, 1]
            az += w * values[i, 2]
        out[b, 0] = ax
        out[b, 1] = ay
        out[b, 2] = az
    return out


@nb.njit(cache=True, nogil=True, error_model="numpy")
def bead_pairs_within(
    centres: np.ndarray,
    box: np.ndarray,
    cutoff: float,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    cell_members: np.ndarray,
    neighbors: np.ndarray,
    n_neighbors: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bead pairs I < J closer than ``cutoff`` (minimum image), from a cell list of cell edge
    ≥ ``cutoff`` (``cutoff`` below half the smallest box edge).

    Returns ``pair_start`` (B + 1,), ``pair_j`` (P,) and ``distance`` (P,): the partners of I
    are ``pair_j[pair_start[I]:pair_start[I + 1]]``, in increasing order.
    """
    n_beads = centres.shape[0]
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    rc2 = cutoff * cutoff
    counts = np.zeros(n_beads + 1, dtype=np.int64)
    for b in range(n_beads):
        bead = np.int64(b)
        c = cell_of[bead]
        n = 0
        for k in range(n_neighbors[c]):
            o = neighbors[c, k]
            for m in range(cell_start[o], cell_start[o + 1]):
                other = cell_members[m]
                if other <= bead:
                    continue
                dx = centres[bead, 0] - centres[other, 0]
                dy = centres[bead, 1] - centres[other, 1]
                dz = centres[bead, 2] - centres[other, 2]
                dx -= bx * np.rint(dx * ibx)
                dy -= by * np.rint(dy * iby)
                dz -= bz * np.rint(dz * ibz)
                if dx * dx + dy * dy + dz * dz < rc2:
                    n += 1
        counts[bead + 1] = n
    for b in range(n_beads):
        counts[b + 1] += counts[b]
    n_pairs = counts[n_beads]
    pair_j = np.empty(n_pairs, dtype=np.int64)
    distance = np.empty(n_pairs, dtype=np.float64)
    for b in range(n_beads):
        bead = np.int64(b)
        c = cell_of[bead]
        s = counts[bead]
        p = s
        for k in range(n_neighbors[c]):
            o = neighbors[c, k]
            for m in range(cell_start[o], cell_start[o + 1]):
                other = cell_members[m]
                if other <= bead:
                    continue
                dx = centres[bead, 0] - centres[other, 0]
                dy = centres[bead, 1] - centres[other, 1]
                dz = centres[bead, 2] - centres[other, 2]
                dx -= bx * np.rint(dx * ibx)
                dy -= by * np.rint(dy * iby)
                dz -= bz * np.rint(dz * ibz)
                r2 = dx * dx + dy * dy + dz * dz
                if r2 < rc2:
                    # insertion into the row, kept sorted by partner index
                    q = p
                    while q > s and pair_j[q - 1] > other:
                        pair_j[q] = pair_j[q - 1]
                        distance[q] = distance[q - 1]
                        q -= 1
                    pair_j[q] = other
                    distance[q] = np.sqrt(r2)
                    p += 1
    return counts, pair_j, distance


@nb.njit(cache=True, inline="always")
def _find_slot(pair_j: np.ndarray, lo: int, hi: int, other: int) -> int:
    """Index of ``other`` in the sorted ``pair_j[lo:hi]``, or -1."""
    while lo < hi:
        mid = (lo + hi) >> 1
        v = pair_j[mid]
        if v < other:
            lo = mid + 1
        elif v > other:
            hi = mid
        else:
            return mid
    return -1


@nb.njit(cache=True, nogil=True, error_model="numpy")
def bead_pair_forces(
    positions: np.ndarray,
    box: np.ndarray,
    bead_of_atom: np.ndarray,
    half_sigma: np.ndarray,
    sqrt_epsilon: np.ndarray,
    cutoff: float,
    evaluator: int,
    atom_type: np.ndarray,
    table_of_types: np.ndarray,
    table_r0: np.ndarray,
    table_inv_dr: np.ndarray,
    table_r_end: np.ndarray,
    table_force: np.ndarray,
    excl_start: np.ndarray,
    excl_atoms: np.ndarray,
    cell_of: np.ndarray,
    cell_start: np.ndarray,
    cell_members: np.ndarray,
    runs: np.ndarray,
    n_runs: np.ndarray,
    image_shifts: np.ndarray,
    unique_images: bool,
    pair_start: np.ndarray,
    pair_j: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Bead-pair forces F_IJ (P, 3), force on I from J, and the closest distance met below the
    start of each force table (K,).

    The pair force f_ij = F(r) r_ij / r (r < ``cutoff``) comes from the ``evaluator``:

    * :data:`EVALUATOR_LJ`, :data:`EVALUATOR_WCA`: Lennard-Jones with Lorentz–Berthelot mixing,
      σ_ij = ``half_sigma[i] + half_sigma[j]``, ε_ij = ``sqrt_epsilon[i] * sqrt_epsilon[j]``,
      F(r) = 24 ε_ij [2 (σ_ij/r)¹² − (σ_ij/r)⁶] / r, and for WCA only r < 2^(1/6) σ_ij. An
      atom with ``sqrt_epsilon`` 0 does not interact.
    * :data:`EVALUATOR_TABLE`: the table k = ``table_of_types[atom_type[i], atom_type[j]]``
      (−1: no interaction) of F on the uniform grid r_m = ``table_r0[k]`` + m / ``table_inv_dr[k]``
      (``table_force[k, m]``, kJ/(mol nm)), interpolated linearly in r; zero from its last point
      ``table_r_end[k]`` on. A pair closer than ``table_r0[k]`` adds nothing; the smallest such
      r is returned in the second array (``inf`` where none), for the caller to refuse the table.
      The per-atom σ, ε arrays are then unused (any values but zero ``sqrt_epsilon``).

    LJ callers pass empty table arrays (``atom_type`` (0,), ``table_of_types`` (0, 0), ...).
    Atom pairs listed in the exclusion CSR (``excl_atoms[excl_start[i]:excl_start[i + 1]]``)
    and pairs within one bead are skipped.

    The atom cell list (``cell_of``, ``cell_start``, ``cell_members`` of
    :func:`mzdpd.kernels.cells.assign_cells`, cells of edge ≥ ``cutoff``) and its layered half
    stencil (``runs``, ``n_runs``, ``image_shifts``, ``unique_images`` of
    :func:`mzdpd.kernels.cells.layered_cell_runs`) visit every atom pair once, whatever the
    evaluator (one traversal; the evaluator is a branch on a constant). The
    bead-pair list (``pair_start``, ``pair_j``) is that of :func:`bead_pairs_within`; an atom
    pair i ∈ I, j ∈ J adds ±f_ij to the slot of (min(I, J), max(I, J)), found by binary search
    in that bead's row, and is dropped when the bead pair is not listed.

    Serial on purpose: the kernel runs beside OpenMM's threads in the MD reporter, where a
    second numba thread competes with them and is slower, not faster; and one thread sums
    every slot in one fixed order (atoms in cell order, then runs, then candidates), so the
    result does not depend on the thread count.
    """
    n_atoms = positions.shape[0]
    n_pairs = pair_j.shape[0]
    # gather into cell order (positions wrapped, as the cells were assigned): the candidates
    # of an atom are then a few contiguous runs of memory
    xs = np.empty((n_atoms, 3), dtype=np.float64)
    bead_s = np.empty(n_atoms, dtype=np.int64)
    hs_s = np.empty(n_atoms, dtype=np.float64)
    se_s = np.empty(n_atoms, dtype=np.float64)
    cell_s = np.empty(n_atoms, dtype=np.int64)
    tabulated = evaluator == EVALUATOR_TABLE
    type_s = np.zeros(n_atoms if tabulated else 0, dtype=np.int64)
    for p in range(n_atoms):
        i = cell_members[p]
        for d in range(3):
            xs[p, d] = wrapped(positions[i, d], box[d])
        bead_s[p] = bead_of_atom[i]
        hs_s[p] = half_sigma[i]
        se_s[p] = sqrt_epsilon[i]
        cell_s[p] = cell_of[i]
        if tabulated:
            type_s[p] = atom_type[i]
    out = np.zeros((n_pairs, 3), dtype=np.float64)
    n_tables = table_r0.shape[0]
    closest_short = np.full(n_tables, np.inf)
    wca = evaluator == EVALUATOR_WCA
    bx, by, bz = box[0], box[1], box[2]
    ibx, iby, ibz = 1.0 / bx, 1.0 / by, 1.0 / bz
    rc2 = cutoff * cutoff
    has_exclusions = excl_atoms.shape[0] > 0
    for p in range(n_atoms):
        sei = se_s[p]
        if sei == 0.0:
            continue
        bi = bead_s[p]
        hsi = hs_s[p]
        c = cell_s[p]
        for q in range(n_runs[c]):
            first = p + 1 if q == 0 else cell_start[runs[c, q, 0]]
            # the run's periodic image, once per run: no rounding per candidate
            xq = xs[p, 0] - bx * image_shifts[c, q, 0]
            yq = xs[p, 1] - by * image_shifts[c, q, 1]
            zq = xs[p, 2] - bz * image_shifts[c, q, 2]
            for s in range(first, cell_start[runs[c, q, 1]]):
                dx = xq - xs[s, 0]
                dy = yq - xs[s, 1]
                dz = zq - xs[s, 2]
                if not unique_images:
                    dx -= bx * np.rint(dx * ibx)
                    dy -= by * np.rint(dy * iby)
                    dz -= bz * np.rint(dz * ibz)
                r2 = dx * dx + dy * dy + dz * dz
                bj = bead_s[s]
                # one well-predicted branch for the many candidates that are out of range or
                # in the same bead (in a star melt three in four of the pairs in range)
                if not ((r2 < rc2) & (bj != bi)):
                    continue
                k = -1
                sig2 = 0.0
                eps = 0.0
                if tabulated:
                    k = table_of_types[type_s[p], type_s[s]]
                    if k < 0 or r2 >= table_r_end[k] * table_r_end[k]:
                        continue
                else:
                    sig = hsi + hs_s[s]
                    sig2 = sig * sig
                    if wca and r2 >= _WCA_R2 * sig2:
                        continue
                    eps = sei * se_s[s]
                    if eps == 0.0:
                        continue
                if has_exclusions:
                    i = cell_members[p]
                    j = cell_members[s]
                    excluded = False
                    for e in range(excl_start[i], excl_start[i + 1]):
                        if excl_atoms[e] == j:
                            excluded = True
                            break
                    if excluded:
                        continue
                if tabulated:
                    r = np.sqrt(r2)
                    x = (r - table_r0[k]) * table_inv_dr[k]
                    if x < 0.0:  # below the table: the caller names the pair and r
                        if r < closest_short[k]:
                            closest_short[k] = r
                        continue
                    m = min(int(x), table_force.shape[1] - 2)
                    frac = x - m
                    f_r = table_force[k, m] + frac * (table_force[k, m + 1] - table_force[k, m])
                    eps = f_r / r  # F(r)/r, so that f_ij = eps * r_ij below
                if bi < bj:
                    slot = _find_slot(pair_j, pair_start[bi], pair_start[bi + 1], bj)
                    sign = 1.0
                else:
                    slot = _find_slot(pair_j, pair_start[bj], pair_start[bj + 1], bi)
                    sign = -1.0
                if slot < 0:
                    continue
                if tabulated:
                    f = sign * eps
                else:
                    s6 = sig2 / r2
                    s6 = s6 * s6 * s6
                    f = sign * 24.0 * eps * (2.0 * s6 * s6 - s6) / r2
                out[slot, 0] += f * dx
                out[slot, 1] += f * dy
                out[slot, 2] += f * dz
    return out, closest_short
