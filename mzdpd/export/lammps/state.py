"""The state a LAMMPS deck starts from: a given engine State, a frame of a CG H5MD file, or a
random ideal-gas start; and the molecules (bond-graph components) the data file numbers."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.export.errors import ExportError
from mzdpd.model.cgmodel import CGModel

__all__ = ["molecules", "starting_state", "state_from_h5md"]


def molecules(n: int, bonds: np.ndarray) -> np.ndarray:
    """Molecule id (1-based) of each particle: the connected components of the bond graph."""
    parent = np.arange(n)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in bonds:
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n)])
    _, mol = np.unique(roots, return_inverse=True)
    return mol + 1


def state_from_h5md(path: str | Path, model: CGModel, *, frame: int = -1, group: str | None = None):
    """An engine :class:`~mzdpd.dpd.engine.State` from one frame of a CG H5MD file (positions,
    velocities, box, species). Species are matched to the model's bead types by name when the
    file names them, else taken as type indices. Bonds come from the file's H5MD
    ``connectivity/<bond type>`` datasets (the engine's trajectories write them). ``group``
    None takes the file's first particle group (``all`` in the mapped MD files,
    ``trajectory`` in the engine's)."""
    from mzdpd.dpd.engine import State
    from mzdpd.io.h5md import read_bonds, read_h5md

    traj = read_h5md(path, group=group, frames=[frame])
    pos = traj.position[0]
    n = pos.shape[0]
    vel = traj.velocity[0] if traj.velocity is not None else np.zeros((n, 3))
    species = np.zeros(n, dtype=np.int64) if traj.species is None else traj.species
    types = np.asarray(species, dtype=np.int64)
    if traj.species_names:
        try:
            lookup = np.array([model.type_index(s) for s in traj.species_names])
        except Exception as exc:
            raise ExportError(f"{path}: {exc}") from None
        types = lookup[types]
    if types.min() < 0 or types.max() >= len(model.bead_types):
        raise ExportError(
            f"{path}: species {int(types.max())} is not a bead type of the model {model.bead_types}"
        )
    bonds, bond_types = read_bonds(path, [b.name for b in model.bond_types], n)
    return State(
        pos,
        vel,
        traj.box[0],
        types,
        bonds=bonds,
        bond_types=bond_types,
    )


def random_state(
    model: CGModel,
    n_beads: int | Sequence[int],
    density: float,
    kT: float,
    seed: int,
):
    from mzdpd.dpd.engine import State

    if model.bond_types:
        raise ExportError(
            "the model has bond types: a random configuration has no molecules; pass a state "
            "(an engine State or an H5MD frame with the bonds set) to export it"
        )
    if isinstance(n_beads, int | np.integer):
        n_types = len(model.bead_types)
        counts = [
            int(n_beads) // n_types + (1 if t < int(n_beads) % n_types else 0)
            for t in range(n_types)
        ]
    else:
        counts = [int(c) for c in n_beads]
    total = sum(counts)
    if not (math.isfinite(density) and density > 0.0) or total < 1:
        raise ExportError(
            f"random configuration: need n_beads >= 1 and density > 0 (nm^-3), got "
            f"{counts} and {density}"
        )
    edge = (total / density) ** (1.0 / 3.0)
    return State.random(model, counts, edge, kT, seed)


def starting_state(
    model: CGModel,
    state: Any,
    *,
    n_beads: int | Sequence[int] | None,
    density: float | None,
    kT: float,
    seed: int,
):
    """The engine State to export and a one-line description of where it came from.

    ``state``: an engine State, or the path of a CG H5MD file (its last frame; no bonds), or
    None for ``n_beads`` at ``density`` (nm⁻³) placed at random with velocities at ``kT``."""
    if state is None:
        if n_beads is None or density is None:
            raise ExportError(
                "no state given: pass a state (an engine State or a CG H5MD file; CLI --state) "
                "or n_beads and density for a random configuration (CLI --n-beads, --density)"
            )
        state = random_state(model, n_beads, float(density), kT, seed)
        source = (
            f"random ideal-gas configuration of {state.n_particles} beads at number density "
            f"{density:g} nm^-3, Maxwell-Boltzmann velocities at kT = {kT:g} kJ/mol "
            f"(seed {seed})"
        )
    elif isinstance(state, str | os.PathLike):
        path = Path(state)
        state = state_from_h5md(path, model)
        if model.bond_types:
            raise ExportError(
                f"{path}: an H5MD frame has no bonds but the model has bond types; pass an "
                "engine State with the bonds"
            )
        source = f"last frame of {path}"
    else:
        source = f"given state at step {state.step} (t = {state.time:g} ps)"
    return state, source
