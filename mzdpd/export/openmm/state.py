"""The state an OpenMM export starts from (a given engine State, the last frame of a CG H5MD
file, or a random ideal-gas start), its checks, and its serialized openmm.State."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.dpd import State
from mzdpd.dpd.initial_state import random_start, split_counts, state_from_h5md
from mzdpd.export.errors import OpenMMExportError
from mzdpd.model.cgmodel import CGModel

__all__ = ["check_state", "initial_state", "openmm_state"]


def initial_state(model: CGModel, state, n_beads, density, box, kT: float, seed: int):
    """The engine State to export and whether it is a random start (to be minimised): ``state``
    (a State or a CG H5MD file, its last frame), else ``n_beads`` at ``density`` or in ``box``."""
    if isinstance(state, str | Path):
        # a CG H5MD trajectory: its last frame (positions, velocities, box, species, bonds)
        return state_from_h5md(state, model), False
    if state is not None:
        if not isinstance(state, State):
            raise OpenMMExportError(
                f"state must be an mzdpd.dpd.engine.State or a CG H5MD file, got {type(state)}"
            )
        return state, False
    if n_beads is None:
        raise OpenMMExportError(
            "export --to openmm needs an initial state: give state=, or n_beads with density "
            "(nm^-3) or box (nm)"
        )
    n_types = len(model.bead_types)
    counts = split_counts(n_beads, n_types)
    if len(counts) != n_types:
        raise OpenMMExportError(
            f"n_beads gives {len(counts)} counts for {n_types} bead types {model.bead_types}"
        )
    total = sum(counts)
    if total < 2 or min(counts) < 0:
        raise OpenMMExportError(f"n_beads = {n_beads}: need at least 2 beads, none negative")
    if (density is None) == (box is None):
        raise OpenMMExportError("give exactly one of density (beads/nm^3) and box (nm)")
    if density is not None and not (math.isfinite(density) and density > 0.0):
        raise OpenMMExportError(f"density = {density} beads/nm^3 must be > 0")
    return random_start(model, counts, kT=kT, seed=seed, density=density, box=box), True


def check_state(model: CGModel, state, kT: float, dt: float, table_points: int) -> None:
    """Refuse what OpenMM cannot run: kT or dt not > 0, too few table points, unknown types,
    a cutoff beyond half the box, a bonded model without bonds, an overstretched bond."""
    if not (math.isfinite(kT) and kT > 0.0):
        raise OpenMMExportError(f"kT = {kT} kJ/mol: DPDIntegrator needs a temperature > 0")
    if not (math.isfinite(dt) and dt > 0.0):
        raise OpenMMExportError(f"dt = {dt} ps must be finite and > 0")
    if table_points < 100:
        raise OpenMMExportError(f"table_points = {table_points}: use at least 100")
    if state.types.max() >= len(model.bead_types):
        raise OpenMMExportError(
            f"state has bead type index {state.types.max()}, the model only "
            f"{len(model.bead_types)} types {model.bead_types}"
        )
    if model.max_cutoff >= 0.5 * float(state.box.min()):
        raise OpenMMExportError(
            f"the largest pair cutoff {model.max_cutoff:g} nm must be below half the smallest "
            f"box edge ({0.5 * state.box.min():g} nm): OpenMM's periodic cutoff (and the "
            "engine) need it; use more beads or a larger box"
        )
    if model.bond_types and state.bonds.shape[0] == 0:
        names = [b.name for b in model.bond_types]
        raise OpenMMExportError(
            f"the model has bond types {names} but the state has no bonds: give state= an "
            "engine State with the molecules' bonds (a random start is a fluid of free beads, "
            "and an H5MD frame carries no bonds)"
        )
    if state.bonds.shape[0]:
        if state.bond_types.max() >= len(model.bond_types):
            raise OpenMMExportError(
                f"state bond type index {state.bond_types.max()} is not defined: the model has "
                f"{len(model.bond_types)} bond types"
            )
        d = state.positions[state.bonds[:, 0]] - state.positions[state.bonds[:, 1]]
        d -= state.box * np.round(d / state.box)
        r = np.sqrt((d * d).sum(1))
        for kind_index, b in enumerate(model.bond_types):
            limit = b.r0 if b.kind == "fene" else (b.r[-1] if b.kind == "table" else np.inf)
            bad = (state.bond_types == kind_index) & (r >= limit)
            if np.any(bad):
                k = int(np.flatnonzero(bad)[0])
                i, j = state.bonds[k]
                raise OpenMMExportError(
                    f"bond {k} ({i}-{j}) of type {b.name} is {r[k]:.4g} nm long, at or beyond its "
                    f"maximum extension {limit:.4g} nm: the exported energy would be undefined"
                )


def openmm_state(openmm: Any, system: Any, state: Any, dt: float):
    """The engine state as an openmm.State (positions, velocities, box, time), through a
    throw-away Reference context (serialize needs a Context)."""
    ctx = openmm.Context(
        system, openmm.VerletIntegrator(dt), openmm.Platform.getPlatformByName("Reference")
    )
    ctx.setPeriodicBoxVectors(*system.getDefaultPeriodicBoxVectors())
    ctx.setPositions(state.positions)
    ctx.setVelocities(state.velocities)
    ctx.setTime(state.time)
    return ctx.getState(getPositions=True, getVelocities=True)
