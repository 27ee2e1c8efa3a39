"""Thermodynamic observables of a DPD run: one :class:`ThermoRecord` per recorded step, stacked
into a :class:`ThermoSeries` (docs/design.md §6). Units: kJ/mol, kJ mol⁻¹ nm⁻³, amu nm/ps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


class ThermoRecord(NamedTuple):
    """The observables of one step (see :class:`ThermoSeries` for their definitions)."""

    step: int
    time: float  # ps
    kT_kinetic: float  # kJ/mol
    kT_configurational: float  # kJ/mol
    pressure: float  # kJ mol⁻¹ nm⁻³
    pressure_tensor: np.ndarray  # (6,): xx, yy, zz, xy, xz, yz
    potential_energy: float  # kJ/mol
    kinetic_energy: float  # kJ/mol
    momentum: np.ndarray  # (3,) amu nm/ps
    pressure_conservative: float  # kJ mol⁻¹ nm⁻³


@dataclass(frozen=True, eq=False)
class ThermoSeries:
    """Thermodynamic observables every ``thermo_interval`` steps.

    kT_kinetic = Σ m v² / (3N − 3) (kJ/mol; centre-of-mass degrees of freedom removed; NaN for
    N = 1, which has no internal degree of freedom),
    kT_configurational = Σ|∇U|² / Σ∇²U over pairs and bonds (kJ/mol; NaN without conservative
    forces),
    pressure = (Σ m v² + Σ_pairs r_ij·F_ij) / (3V) with all force parts (kJ mol⁻¹ nm⁻³),
    potential and kinetic energy (kJ/mol), total momentum (amu nm/ps),
    pressure_conservative = (Σ m v² + Σ_pairs r_ij·F^C_ij + Σ_bonds r_ij·F^b_ij) / (3V), the
    virial of the conservative pair and bond forces only (kJ mol⁻¹ nm⁻³): the pressure of the
    model's Hamiltonian, the one to compare with the MD's. The dissipative and random parts of
    ``pressure`` (or Shardlow's sweep impulses) average to zero only as Δt → 0; their mean is a
    time-step artefact. (The memory force enters neither.) Both pressures (and the tensor's
    diagonal) include the model's volume term Π₀ = −dU₀/dV (``CGModel.volume_pressure``, 0
    unless a pressure correction set it).
    """

    step: np.ndarray
    time: np.ndarray
    kT_kinetic: np.ndarray
    kT_configurational: np.ndarray
    pressure: np.ndarray
    pressure_tensor: np.ndarray  # (T, 6): xx, yy, zz, xy, xz, yz
    potential_energy: np.ndarray
    kinetic_energy: np.ndarray
    momentum: np.ndarray  # (T, 3)
    pressure_conservative: np.ndarray

    @property
    def total_energy(self) -> np.ndarray:
        return self.potential_energy + self.kinetic_energy

    def as_dict(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def stack_records(records: list[ThermoRecord]) -> ThermoSeries:
    """The series of a list of records, in their order."""
    return ThermoSeries(
        step=np.array([r.step for r in records], dtype=np.int64),
        time=np.array([r.time for r in records]),
        kT_kinetic=np.array([r.kT_kinetic for r in records]),
        kT_configurational=np.array([r.kT_configurational for r in records]),
        pressure=np.array([r.pressure for r in records]),
        pressure_tensor=np.array([r.pressure_tensor for r in records]).reshape(-1, 6),
        potential_energy=np.array([r.potential_energy for r in records]),
        kinetic_energy=np.array([r.kinetic_energy for r in records]),
        momentum=np.array([r.momentum for r in records]).reshape(-1, 3),
        pressure_conservative=np.array([r.pressure_conservative for r in records]),
    )
