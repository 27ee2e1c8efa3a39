"""The state of a DPD system (docs/design.md §6): positions, velocities, box, bead types and bonds.

Units: nm, ps, amu; velocities in nm/ps, forces in kJ mol⁻¹ nm⁻¹.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from mzdpd.errors import EngineError
from mzdpd.model.cgmodel import CGModel


@dataclass
class State:
    """Positions (N, 3) nm, unwrapped (any periodic image); velocities (N, 3) nm/ps; box edges
    (3,) nm; bead type index per particle; bonds (M, 2) with their bond type index (M,); the step
    counter and time (ps). ``forces`` (N, 3), when present, are the total forces of this state,
    carried over so that a continued run is the same as an uninterrupted one. With a model
    with memory, ``memory_pairs`` (P,) int64 keys i·N + j (i < j) and ``memory_auxiliary``
    (P, S, 3) √(kJ/mol) are the auxiliary variables ζ of those pairs (:mod:`mzdpd.dpd.memory`;
    S slots: one per exponential memory mode, two per oscillatory one),
    carried over the same way (None: drawn fresh from N(0, k_BT) at the start of a run)."""

    positions: np.ndarray
    velocities: np.ndarray
    box: np.ndarray
    types: np.ndarray
    bonds: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    bond_types: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    step: int = 0
    time: float = 0.0
    forces: np.ndarray | None = None
    memory_pairs: np.ndarray | None = None
    memory_auxiliary: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        self.velocities = np.ascontiguousarray(self.velocities, dtype=np.float64)
        self.box = np.ascontiguousarray(np.broadcast_to(self.box, (3,)), dtype=np.float64)
        self.types = np.ascontiguousarray(self.types, dtype=np.int64)
        self.bonds = np.ascontiguousarray(self.bonds, dtype=np.int64).reshape(-1, 2)
        self.bond_types = np.ascontiguousarray(self.bond_types, dtype=np.int64).reshape(-1)
        n = self.positions.shape[0]
        if self.positions.shape != (n, 3) or n == 0:
            raise EngineError(
                f"positions must have shape (N, 3) with N >= 1, got {self.positions.shape}"
            )
        if self.velocities.shape != (n, 3):
            raise EngineError(f"velocities must have shape ({n}, 3), got {self.velocities.shape}")
        if self.types.shape != (n,):
            raise EngineError(f"types must have shape ({n},), got {self.types.shape}")
        if not (np.all(np.isfinite(self.box)) and np.all(self.box > 0.0)):
            raise EngineError(f"box edges must be finite and > 0 nm, got {self.box}")
        if not (np.all(np.isfinite(self.positions)) and np.all(np.isfinite(self.velocities))):
            raise EngineError("positions and velocities must be finite")
        if self.bond_types.shape[0] != self.bonds.shape[0]:
            raise EngineError(
                f"{self.bonds.shape[0]} bonds but {self.bond_types.shape[0]} bond types: one each"
            )
        if self.bonds.size and (self.bonds.min() < 0 or self.bonds.max() >= n):
            raise EngineError(f"bond atom indices must lie in [0, {n})")

    @property
    def n_particles(self) -> int:
        return int(self.positions.shape[0])

    @property
    def volume(self) -> float:
        return float(np.prod(self.box))

    def copy(self) -> State:
        return replace(
            self,
            positions=self.positions.copy(),
            velocities=self.velocities.copy(),
            box=self.box.copy(),
            types=self.types.copy(),
            bonds=self.bonds.copy(),
            bond_types=self.bond_types.copy(),
            forces=None if self.forces is None else self.forces.copy(),
            memory_pairs=None if self.memory_pairs is None else self.memory_pairs.copy(),
            memory_auxiliary=(
                None if self.memory_auxiliary is None else self.memory_auxiliary.copy()
            ),
        )

    @classmethod
    def random(
        cls,
        model: CGModel,
        counts: Sequence[int],
        box: Sequence[float] | float,
        kT: float,
        seed: int,
    ) -> State:
        """Ideal-gas start: uniform positions, Maxwell–Boltzmann velocities at ``kT`` (kJ/mol)
        with the centre-of-mass velocity removed; ``counts[t]`` particles of bead type t."""
        counts = [int(c) for c in counts]
        if len(counts) != len(model.bead_types) or min(counts) < 0 or sum(counts) == 0:
            raise EngineError(
                f"counts {counts}: need one non-negative count per bead type "
                f"{model.bead_types}, not all zero"
            )
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x5EED])))
        box_arr = np.broadcast_to(np.asarray(box, dtype=np.float64), (3,)).copy()
        types = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
        n = types.size
        positions = rng.random((n, 3)) * box_arr
        masses = np.asarray(model.masses)[types]
        velocities = rng.standard_normal((n, 3)) * np.sqrt(max(kT, 0.0) / masses)[:, None]
        if n > 1:
            velocities -= (masses[:, None] * velocities).sum(0) / masses.sum()
        return cls(positions, velocities, box_arr, types)
