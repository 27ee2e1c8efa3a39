"""The state a LAMMPS deck starts from: a given engine State, a frame of a CG H5MD file, or a
random ideal-gas start; and the molecules (bond-graph components) the data file numbers."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.dpd.initial_state import random_start, split_counts, state_from_h5md
from mzdpd.export.errors import ExportError
from mzdpd.model.cgmodel import CGModel

__all__ = ["molecules", "random_state", "starting_state"]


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


def random_state(
    model: CGModel,
    n_beads: int | Sequence[int],
    density: float,
    kT: float,
    seed: int,
):
    """An ideal-gas start of ``n_beads`` (:func:`~mzdpd.dpd.initial_state.random_start`); a
    model with bond types has no molecules in it and is refused."""
    if model.bond_types:
        raise ExportError(
            "the model has bond types: a random configuration has no molecules; pass a state "
            "(an engine State or an H5MD frame with the bonds set) to export it"
        )
    counts = split_counts(n_beads, len(model.bead_types))
    total = sum(counts)
    if not (math.isfinite(density) and density > 0.0) or total < 1:
        raise ExportError(
            f"random configuration: need n_beads >= 1 and density > 0 (nm^-3), got "
            f"{counts} and {density}"
        )
    return random_start(model, counts, kT=kT, seed=seed, density=density)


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
