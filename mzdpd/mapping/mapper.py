"""Atomistic frames mapped onto beads: centres, velocities, forces, pair forces (docs/design.md §4).

Configure a :class:`Mapper` once (scheme, non-bonded parameters, CG cutoff), then call
:meth:`Mapper.map_frame` per frame; it returns a frozen :class:`CGFrame`. The OpenMM reporter
(on the fly) and :func:`mzdpd.mapping.offline.map_trajectory` (any trajectory MDAnalysis reads)
both use it, so both run the same numba kernels (:mod:`mzdpd.kernels.mapping`).

Per frame, with r_ij = r_i − r_j (minimum image):

* R_I = Σ m_i r_i / M_I with bead I made whole first (each atom on the minimum image of the
  bead's first atom: right while a bead is smaller than half the box), wrapped into the box;
* V_I = Σ m_i v_i / M_I; F_I = Σ_{i∈I} f_i;
* the bead pairs I < J with |R_IJ| < ``cg_cutoff`` (cell list over bead centres), sorted by
  (I, J), with their distances;
* F_IJ = Σ_{i∈I, j∈J} f_ij of the non-bonded (LJ or WCA, Lorentz–Berthelot) interactions
  between atoms of different beads, excluded pairs left out, for those bead pairs only
  (force on I from J). Bonded terms are never included. For multi-bead molecules the
  non-bonded pairs between beads of one molecule are included, unless excluded.

Pair-force algorithm: a cell list over atoms (cell edge ≥ the atomic cutoff), atoms gathered
into cell order, and the layered half stencil of the DPD engine, so that each atom pair is
visited once and the candidates of an atom are a few contiguous runs of memory. An atom pair
i ∈ I, j ∈ J of different beads within the cutoff adds ±f_ij to the slot of (min(I, J),
max(I, J)), found by binary search in that bead's sorted row of the bead-pair list; atom pairs
of bead pairs beyond ``cg_cutoff`` are dropped. The kernel is serial (it runs beside OpenMM's
threads in the MD reporter, where a second thread only competes with them), so every slot is
summed in one fixed order and the result is bit-identical for any number of numba threads;
Σ_J F_IJ − Σ_J F_JI = Σ_{i∈I} f_i^{non-bonded} when ``cg_cutoff`` covers every interacting
bead pair (≥ atomic cutoff + twice the largest bead radius).

(A Verlet list with a skin was tried and is slower here: at the default CG interval the
fastest atoms of the melt move 0.2 σ a frame, so a list with a 0.45 σ skin lasts under two
frames, and its build at the longer cutoff costs twice the direct search.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mzdpd.kernels.cells import assign_cells, cell_grid, cell_neighbor_table, layered_cell_runs
from mzdpd.kernels.mapping import (
    EVALUATOR_LJ,
    EVALUATOR_TABLE,
    EVALUATOR_WCA,
    bead_centres,
    bead_pair_forces,
    bead_pairs_within,
    bead_weighted_sums,
)
from mzdpd.mapping.scheme import MappingError, MappingScheme

__all__ = ["CGFrame", "Mapper"]


@dataclass(frozen=True, eq=False)
class CGFrame:
    """One mapped frame.

    Attributes
    ----------
    positions
        (B, 3) bead centres of mass in nm, wrapped into [0, L).
    velocities
        (B, 3) centre-of-mass velocities in nm/ps, or None.
    forces
        (B, 3) summed atomic forces in kJ/(mol nm), or None.
    pair_index
        (P, 2) int64 bead pairs I < J with |R_IJ| < cg_cutoff, sorted by (I, J).
    pair_force
        (P, 3) non-bonded force on I from J in kJ/(mol nm), or None (no non-bonded parameters).
    pair_distance
        (P,) |R_IJ| in nm (minimum image).
    box
        (3,) box edges in nm.
    """

    positions: np.ndarray
    velocities: np.ndarray | None
    forces: np.ndarray | None
    pair_index: np.ndarray
    pair_force: np.ndarray | None
    pair_distance: np.ndarray
    box: np.ndarray

    @property
    def n_beads(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_pairs(self) -> int:
        return int(self.pair_index.shape[0])

    def pair_force_sum(self) -> np.ndarray:
        """Σ_J F_IJ per bead (B, 3), using F_JI = −F_IJ for the stored pairs I < J."""
        if self.pair_force is None:
            raise ValueError("this frame has no pair forces (no non-bonded parameters given)")
        out = np.zeros((self.n_beads, 3))
        np.add.at(out, self.pair_index[:, 0], self.pair_force)
        np.add.at(out, self.pair_index[:, 1], -self.pair_force)
        return out


def _box3(box: Any) -> np.ndarray:
    """Orthorhombic edges (3,) from (3,) edges or a (3, 3) matrix of box vectors (rows)."""
    if isinstance(box, np.ndarray) and box.shape == (3,) and box.dtype == np.float64:
        # the reporter's case, every frame: plain float checks (numpy's cost microseconds)
        edges = box.tolist()
        if all(math.isfinite(e) and e > 0 for e in edges):
            return box
    if hasattr(box, "value_in_unit"):  # an OpenMM Quantity
        from openmm import unit

        box = box.value_in_unit(unit.nanometer)
    b = np.asarray(box, dtype=np.float64)
    if b.shape == (3, 3):
        off = b - np.diag(np.diag(b))
        if np.any(np.abs(off) > 1e-12 * np.abs(b).max()):
            raise MappingError("the box is triclinic; the mapper supports orthorhombic boxes only")
        b = np.diag(b).copy()
    if b.shape != (3,):
        raise MappingError(f"box must be 3 edge lengths (nm) or a 3x3 matrix, got shape {b.shape}")
    if not (np.all(np.isfinite(b)) and np.all(b > 0)):
        raise MappingError(f"box edges must be positive and finite (nm), got {b.tolist()}")
    return b


def _array(name: str, value: Any, n: int) -> np.ndarray:
    """``value`` as a C-contiguous float64 (n, 3) array in mzdpd units (finiteness is checked
    on the mapped beads, see :func:`_check_finite`)."""
    if hasattr(value, "value_in_unit"):  # an OpenMM Quantity: strip it in mzdpd units
        from openmm import unit

        units = {
            "positions": unit.nanometer,
            "velocities": unit.nanometer / unit.picosecond,
            "forces": unit.kilojoule_per_mole / unit.nanometer,
        }
        value = value.value_in_unit(units[name])
    a = np.ascontiguousarray(value, dtype=np.float64)
    if a.shape != (n, 3):
        raise MappingError(f"{name} must have shape ({n}, 3), got {a.shape}")
    return a


def _check_finite(name: str, atoms: np.ndarray, beads: np.ndarray) -> None:
    """Refuse a frame whose ``atoms`` array holds NaN or infinities.

    Every atom belongs to a bead and a NaN or an infinity in any atom's value makes its bead's
    mass-weighted sum non-finite (inf − inf and 0 · inf are NaN), so the small ``beads`` result
    is checked: a full pass over the atoms (about 0.1 ms a frame in the MD reporter) only when
    the frame is broken, to count the atoms."""
    if np.isfinite(beads).all():
        return
    bad = int(np.count_nonzero(~np.isfinite(atoms).all(axis=1)))
    raise MappingError(
        f"{name} holds NaN or infinite values for {bad} atoms; the input frame is broken "
        "(e.g. a blown-up simulation)"
    )


class Mapper:
    """Maps atomistic frames onto the beads of ``scheme``.

    Parameters
    ----------
    scheme
        The :class:`MappingScheme`.
    nonbonded
        Non-bonded parameters of the atoms (:class:`mzdpd.mapping.nonbonded.NonbondedParameters`
        or the equal class of :mod:`mzdpd.md.systems`), or None: then no pair forces.
    cg_cutoff
        Bead pairs closer than this (nm) are listed, with their pair forces.
    """

    def __init__(self, scheme: MappingScheme, nonbonded: Any | None, cg_cutoff: float) -> None:
        if not isinstance(scheme, MappingScheme):
            raise TypeError(f"scheme must be a MappingScheme, got {type(scheme).__name__}")
        cg_cutoff = float(cg_cutoff)
        if not (np.isfinite(cg_cutoff) and cg_cutoff > 0):
            raise MappingError(f"cg_cutoff must be a positive length in nm, got {cg_cutoff}")
        self.scheme = scheme
        self.nonbonded = nonbonded
        self.cg_cutoff = cg_cutoff
        n = scheme.n_atoms
        self._bead_start = np.ascontiguousarray(scheme.bead_start)
        self._bead_atoms = np.ascontiguousarray(scheme.bead_atoms)
        self._bead_of_atom = np.ascontiguousarray(scheme.bead_of_atom)
        self._weights = np.ascontiguousarray(scheme.mass_weights)
        self._ones = np.ones(n)
        self._tables: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._runs: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray, np.ndarray, bool]] = {}
        if nonbonded is not None:
            for field in ("kind", "sigma", "epsilon", "cutoff", "exclusions"):
                if not hasattr(nonbonded, field):
                    raise TypeError(f"nonbonded has no field {field!r}; pass NonbondedParameters")
            sigma = np.asarray(nonbonded.sigma, dtype=np.float64)
            if sigma.shape != (n,):
                raise MappingError(
                    f"the non-bonded parameters are for {sigma.shape[0]} atoms but the mapping "
                    f"scheme has {n}; use the System of this trajectory"
                )
            kinds = {"lj": EVALUATOR_LJ, "wca": EVALUATOR_WCA, "table": EVALUATOR_TABLE}
            if nonbonded.kind not in kinds:
                raise MappingError(
                    f"non-bonded kind must be 'lj', 'wca' or 'table', got {nonbonded.kind!r}"
                )
            self._evaluator = kinds[nonbonded.kind]
            tables = getattr(nonbonded, "tables", None)
            if self._evaluator == EVALUATOR_TABLE:
                # every atom interacts through its type pair's table; sigma, epsilon unused
                self._half_sigma = np.zeros(n)
                self._sqrt_eps = np.ones(n)
                self._table_labels = tables.labels
                self._table_args = (
                    tables.atom_type,
                    tables.table_of_types,
                    tables.r0,
                    1.0 / tables.dr,
                    tables.r_end,
                    tables.force,
                )
            else:
                self._half_sigma = 0.5 * sigma
                self._sqrt_eps = np.sqrt(np.asarray(nonbonded.epsilon, dtype=np.float64))
                self._table_labels = ()
                none = np.zeros(0)
                self._table_args = (
                    np.zeros(0, dtype=np.int64),
                    np.zeros((0, 0), dtype=np.int64),
                    none,
                    none,
                    none,
                    np.zeros((0, 2)),
                )
            self._cutoff = float(nonbonded.cutoff)
            self._excl_start, self._excl_atoms = self._exclusion_csr(
                np.asarray(nonbonded.exclusions, dtype=np.int64).reshape(-1, 2)
            )

    def _exclusion_csr(self, excl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exclusions between different beads, both directions, as CSR per atom."""
        n = self.scheme.n_atoms
        bead = self._bead_of_atom
        excl = excl[bead[excl[:, 0]] != bead[excl[:, 1]]]
        both = np.concatenate([excl, excl[:, ::-1]])
        both = np.unique(both, axis=0) if both.size else both.reshape(0, 2)
        start = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(both[:, 0], minlength=n), out=start[1:])
        return start, np.ascontiguousarray(both[:, 1], dtype=np.int64)

    def _neighbors(self, n_cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = tuple(int(c) for c in n_cells)
        if key not in self._tables:
            if len(self._tables) > 16:  # a changing box (NPT): keep the cache small
                self._tables.clear()
            self._tables[key] = cell_neighbor_table(n_cells, 1)
        return self._tables[key]

    def _stencil(self, n_cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """The layered half stencil of an atom cell grid, cached per grid."""
        key = tuple(int(c) for c in n_cells)
        if key not in self._runs:
            if len(self._runs) > 16:  # a changing box (NPT): keep the cache small
                self._runs.clear()
            runs, n_runs, shifts, unique, _ = layered_cell_runs(n_cells)
            # compact copies (int32 cells, int8 image shifts, no padding columns): 0.6 MB
            # instead of 3.5 MB for the 6100-bead melt's grid, read by the kernel every frame
            width = max(int(n_runs.max()), 1)
            self._runs[key] = (
                np.ascontiguousarray(runs[:, :width], dtype=np.int32),
                n_runs.astype(np.int32),
                np.ascontiguousarray(shifts[:, :width], dtype=np.int8),
                bool(unique),
            )
        return self._runs[key]

    def map_frame(
        self,
        positions: np.ndarray,
        box: np.ndarray,
        velocities: np.ndarray | None = None,
        forces: np.ndarray | None = None,
    ) -> CGFrame:
        """Map one frame: atom ``positions`` (N, 3) nm (wrapped or not), ``box`` (3,) edges
        or (3, 3) box vectors in nm, optional ``velocities`` (nm/ps) and ``forces``
        (kJ/(mol nm)). Arrays of any float type; OpenMM Quantities are converted.

        Raises
        ------
        MappingError
            Wrong shapes, NaN input, a triclinic box, or a cutoff (CG or atomic) that is not
            below half the smallest box edge.
        """
        n = self.scheme.n_atoms
        b = _box3(box)
        half = 0.5 * float(b.min())
        if self.cg_cutoff >= half:
            raise MappingError(
                f"cg_cutoff {self.cg_cutoff:g} nm is not below half the smallest box edge "
                f"({half:g} nm); use a smaller cutoff or a larger system"
            )
        x = _array("positions", positions, n)
        start, atoms = self._bead_start, self._bead_atoms
        centres = bead_centres(x, b, start, atoms, self._weights)
        _check_finite("positions", x, centres)
        vel = None
        if velocities is not None:
            v = _array("velocities", velocities, n)
            vel = bead_weighted_sums(v, start, atoms, self._weights)
            _check_finite("velocities", v, vel)
        frc = None
        if forces is not None:
            f = _array("forces", forces, n)
            frc = bead_weighted_sums(f, start, atoms, self._ones)
            _check_finite("forces", f, frc)

        grid = cell_grid(b, self.cg_cutoff)
        cell_of, cell_start, members = assign_cells(centres, b, grid)
        neigh, n_neigh = self._neighbors(grid)
        pair_start, pair_j, distance = bead_pairs_within(
            centres, b, self.cg_cutoff, cell_of, cell_start, members, neigh, n_neigh
        )
        pair_i = np.repeat(np.arange(self.scheme.n_beads, dtype=np.int64), np.diff(pair_start))
        pair_index = np.stack([pair_i, pair_j], axis=1)

        pair_force = None
        if self.nonbonded is not None:
            if self._cutoff >= half:
                raise MappingError(
                    f"the non-bonded cutoff {self._cutoff:g} nm is not below half the smallest "
                    f"box edge ({half:g} nm); the box is too small for the atomistic system"
                )
            agrid = cell_grid(b, self._cutoff)
            a_cell_of, a_start, a_members = assign_cells(x, b, agrid)
            a_runs, a_n_runs, a_shifts, a_unique = self._stencil(agrid)
            pair_force, closest_short = bead_pair_forces(
                x,
                b,
                self._bead_of_atom,
                self._half_sigma,
                self._sqrt_eps,
                self._cutoff,
                self._evaluator,
                *self._table_args,
                self._excl_start,
                self._excl_atoms,
                a_cell_of,
                a_start,
                a_members,
                a_runs,
                a_n_runs,
                a_shifts,
                a_unique,
                pair_start,
                pair_j,
            )
            short = np.flatnonzero(np.isfinite(closest_short))
            if short.size:
                k = int(short[np.argmin(closest_short[short])])
                raise MappingError(
                    f"the pair force table {self._table_labels[k]} starts at "
                    f"{self._table_args[2][k]:g} nm but two atoms of that pair are "
                    f"{closest_short[k]:g} nm apart; give a table that starts below the "
                    "closest distance of the trajectory"
                )
        return CGFrame(
            positions=centres,
            velocities=vel,
            forces=frc,
            pair_index=pair_index,
            pair_force=pair_force,
            pair_distance=distance,
            box=b,
        )
