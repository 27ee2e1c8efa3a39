"""The engine's starting state: one frame of a CG H5MD particle group, or a random start.

Every consumer of a starting configuration (the ``dpd`` scene's ``system.initial_state``, the
stages that continue from the last mapped frame, the LAMMPS and OpenMM exporters) builds it
here:

* :func:`read_frame` reads frame ``frame`` of particle group ``group`` of an H5MD file:
  positions (nm), velocities (nm/ps) if stored, box edges (nm), species and bonds. With
  ``type_names`` the file's species names (if it stores them) are mapped to indices into
  ``type_names`` (a CGModel's bead types); without, the species are taken as type indices.
  With ``bond_types`` the bonds are the file's H5MD ``connectivity/<name>`` datasets, each name
  one of ``bond_types``; without, no bonds are read.
* :meth:`H5MDFrame.state` makes the engine :class:`~mzdpd.dpd.State` of a frame, with the
  caller's fill-ins for what the file does not store (velocities, species).
* :func:`random_start` places beads uniformly at random with Maxwell–Boltzmann velocities at
  k_BT (:meth:`State.random`), a total split evenly over the bead types or one count per type,
  at a number density (nm⁻³) or in a box (nm).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mzdpd.dpd import EngineError, State
from mzdpd.io.h5md import read_bonds, read_h5md
from mzdpd.model.cgmodel import CGModel

__all__ = [
    "H5MDFrame",
    "InitialStateError",
    "random_start",
    "read_frame",
    "split_counts",
    "state_from_h5md",
]


class InitialStateError(EngineError):
    """A starting state cannot be built (a species the model lacks, bad counts); the message
    names the file or the numbers."""


@dataclass(frozen=True)
class H5MDFrame:
    """One frame of an H5MD particle group: positions (N, 3) nm as stored (any image),
    velocities (N, 3) nm/ps or None, box edges (3,) nm, type indices (N,) or None (the file
    stores no species), bonds (M, 2) and their bond-type indices (M,)."""

    path: Path
    positions: np.ndarray
    velocities: np.ndarray | None
    box: np.ndarray
    types: np.ndarray | None
    bonds: np.ndarray
    bond_types: np.ndarray

    @property
    def n_particles(self) -> int:
        return int(self.positions.shape[0])

    def state(
        self,
        *,
        velocities: np.ndarray | None = None,
        types: np.ndarray | None = None,
        box: np.ndarray | Sequence[float] | None = None,
        wrap: bool = False,
    ) -> State:
        """The engine State of this frame (step 0, t = 0). ``velocities`` and ``types`` fill in
        what the file does not store (default: at rest, all of type 0); ``box`` (nm) replaces
        the file's box (a caller that checked they agree); ``wrap`` maps the positions into the
        box, x mod L."""
        n = self.n_particles
        if self.velocities is not None:
            v = self.velocities
        else:
            v = np.zeros((n, 3)) if velocities is None else velocities
        if self.types is not None:
            t = self.types
        else:
            t = np.zeros(n, dtype=np.int64) if types is None else types
        edges = self.box if box is None else box
        x = np.mod(self.positions, edges) if wrap else self.positions
        return State(
            x,
            v,
            edges,
            np.asarray(t, dtype=np.int64),
            bonds=self.bonds,
            bond_types=self.bond_types,
        )


def read_frame(
    path: str | Path,
    *,
    type_names: Sequence[str] | None = None,
    bond_types: Sequence[str] | None = None,
    frame: int = -1,
    group: str | None = None,
) -> H5MDFrame:
    """Read frame ``frame`` of particle group ``group`` (None: the file's first group, ``all``
    in mapped MD files, ``trajectory`` in the engine's and the mapping's CG files).

    Raises :class:`~mzdpd.io.errors.H5MDError` for a missing or malformed file and
    :class:`InitialStateError` for a species that is not one of ``type_names``."""
    path = Path(path)
    traj = read_h5md(path, group=group, frames=[frame])
    positions = traj.position[0]
    n = positions.shape[0]
    velocities = traj.velocity[0] if traj.velocity is not None else None
    types = None if traj.species is None else np.asarray(traj.species, dtype=np.int64)
    if type_names is not None:
        names = list(type_names)
        if types is not None and traj.species_names:
            unknown = [s for s in traj.species_names if s not in names]
            if unknown:
                raise InitialStateError(
                    f"{path}: species {unknown[0]!r} is not a bead type of the model {names}"
                )
            types = np.array([names.index(s) for s in traj.species_names])[types]
        if types is not None and (types.min() < 0 or types.max() >= len(names)):
            raise InitialStateError(
                f"{path}: species {int(types.max())} is not a bead type of the model {names}"
            )
    if bond_types is None:
        bonds, kinds = np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    else:
        bonds, kinds = read_bonds(path, list(bond_types), n)
    return H5MDFrame(path, positions, velocities, traj.box[0], types, bonds, kinds)


def state_from_h5md(
    path: str | Path,
    model: CGModel | None = None,
    *,
    frame: int = -1,
    group: str | None = None,
    wrap: bool = False,
) -> State:
    """The engine State of one frame of a CG H5MD file (:func:`read_frame`; at rest and of type
    0 where the file stores no velocities or species). With ``model`` the species are matched
    to its bead types by name and the bonds read as its bond types; without, species are type
    indices and no bonds are read."""
    if model is None:
        f = read_frame(path, frame=frame, group=group)
    else:
        f = read_frame(
            path,
            type_names=model.bead_types,
            bond_types=[b.name for b in model.bond_types],
            frame=frame,
            group=group,
        )
    return f.state(wrap=wrap)


def split_counts(n_beads: int | Sequence[int], n_types: int) -> list[int]:
    """One count per bead type: a total split evenly (the first types get one more), or the
    given counts."""
    if isinstance(n_beads, int | np.integer):
        n = int(n_beads)
        return [n // n_types + (1 if t < n % n_types else 0) for t in range(n_types)]
    return [int(c) for c in n_beads]


def random_start(
    model: CGModel,
    counts: Sequence[int],
    *,
    kT: float,
    seed: int,
    density: float | None = None,
    box: float | Sequence[float] | None = None,
) -> State:
    """``counts[t]`` beads of each type placed uniformly at random in a cube of number density
    ``density`` (nm⁻³; edge (N/ρ)^(1/3)) or in ``box`` (nm), Maxwell–Boltzmann velocities at
    ``kT`` (kJ/mol) from ``seed`` (:meth:`State.random`)."""
    if (density is None) == (box is None):
        raise InitialStateError("give exactly one of density (beads/nm^3) and box (nm)")
    if density is not None:
        if not (math.isfinite(density) and density > 0.0):
            raise InitialStateError(f"density = {density} beads/nm^3 must be > 0")
        box = (sum(int(c) for c in counts) / float(density)) ** (1.0 / 3.0)
    return State.random(model, counts, box, kT, seed)
