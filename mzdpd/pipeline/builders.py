"""From a validated scene to the engine's inputs: the CG model and the initial state."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mzdpd.config.errors import ConfigError
from mzdpd.dpd import State
from mzdpd.dpd.initial_state import read_frame
from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction


def build_model(scene) -> CGModel:
    """The :class:`CGModel` a scene describes: ``[model].file`` or its ``[model.pairs]``."""
    system, model_table = scene.system, scene.model
    bead_types = system.bead_types
    masses = tuple(float(system.beads[name].mass) for name in bead_types)
    if model_table.file is not None:
        model = CGModel.load(_resolve(scene, model_table.file))
        if tuple(model.bead_types) != tuple(bead_types):
            raise ConfigError(
                f"{scene.source}: model.file = {model_table.file!r}: its bead types "
                f"{model.bead_types} differ from system.beads {bead_types}; make them agree"
            )
        return model
    pairs = []
    for (a, b), spec in model_table.pairs.items():
        conservative = (
            GrootWarrenForce(float(spec.a)) if spec.conservative == "groot_warren" else None
        )
        parallel = perpendicular = None
        if spec.friction == "groot_warren":
            if spec.friction_parallel:
                parallel = WeightFriction(float(spec.friction_parallel))
            if spec.friction_perpendicular:
                perpendicular = WeightFriction(float(spec.friction_perpendicular))
        pairs.append(
            PairInteraction(a, b, float(spec.cutoff), conservative, parallel, perpendicular)
        )
    provenance = {"scene": scene.scene.name, "model": scene.slice("model")}
    return CGModel(bead_types, masses, tuple(pairs), (), provenance)


def build_state(scene, model: CGModel) -> State:
    """The initial state: ``system.initial_state`` (last frame of an H5MD file) or an ideal-gas
    start with Maxwell–Boltzmann velocities from the scene seed.

    The file's bonds are its H5MD ``connectivity/<name>`` datasets, each name a bond type of
    the model (``model.file``, whose bond types the scene schema cannot declare inline)."""
    system = scene.system
    counts = [system.particle_counts[name] for name in model.bead_types]
    if system.initial_state is None:
        return State.random(model, counts, system.box, system.kT, scene.scene.seed)
    path = _resolve(scene, system.initial_state)
    # its first particle group; species as type indices (the scene's bead order)
    frame = read_frame(path, bond_types=[b.name for b in model.bond_types])
    key = f"{scene.source}: system.initial_state = {str(system.initial_state)!r}"
    if frame.n_particles != sum(counts):
        raise ConfigError(
            f"{key}: the file has {frame.n_particles} particles, system.beads gives "
            f"{sum(counts)}; make the counts agree"
        )
    if not np.allclose(frame.box, system.box, rtol=1e-6):
        raise ConfigError(
            f"{key}: the file's box {tuple(frame.box)} differs from system.box "
            f"{tuple(system.box)}; make them agree"
        )
    # what the file does not store: Maxwell–Boltzmann velocities from the scene seed, and the
    # species in the scene's order
    velocities = None
    if frame.velocities is None:
        velocities = State.random(model, counts, system.box, system.kT, scene.scene.seed).velocities
    types = np.repeat(np.arange(len(counts)), counts)
    return frame.state(velocities=velocities, types=types, box=system.box)


def _resolve(scene, path) -> Path:
    """A path from the scene: as given if absolute or present, else next to the scene file."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return Path(scene.source).parent / p
