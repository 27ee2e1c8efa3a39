"""The CG model: bead types, pair forces, friction and bonds (docs/design.md §6)."""

from mzdpd.model.cgmodel import (
    BondType,
    CGModel,
    GrootWarrenForce,
    ModelError,
    ModelFileError,
    ModelTables,
    PairInteraction,
    TabulatedForce,
    TabulatedFriction,
    WeightFriction,
)
from mzdpd.model.memory_modes import MemoryModes, PairMemoryModes

__all__ = [
    "BondType",
    "CGModel",
    "GrootWarrenForce",
    "MemoryModes",
    "ModelError",
    "ModelFileError",
    "ModelTables",
    "PairInteraction",
    "PairMemoryModes",
    "TabulatedForce",
    "TabulatedFriction",
    "WeightFriction",
]
