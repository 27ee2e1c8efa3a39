"""LAMMPS unit styles and the number formats of the written files.

mzdpd works in nm, ps, amu, kJ/mol (docs/design.md §1); LAMMPS has no such unit set, so every number
is converted explicitly by a :class:`LammpsUnits` (factor = LAMMPS units per mzdpd unit); the
styles ``"lj"`` and ``"real"`` are described in :mod:`mzdpd.export.lammps`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class LammpsUnits:
    """A LAMMPS unit style and its conversion factors: LAMMPS units per mzdpd unit (nm, ps,
    amu, kJ/mol), and LAMMPS's Boltzmann constant in its energy per its temperature unit."""

    name: str
    length: float  # per nm
    time: float  # per ps
    mass: float  # per amu
    energy: float  # per kJ/mol
    boltzmann: float  # LAMMPS k_B (force->boltz): energy unit / temperature unit
    pressure: float  # per kJ mol-1 nm-3
    description: str

    @property
    def force(self) -> float:
        return self.energy / self.length

    @property
    def velocity(self) -> float:
        return self.length / self.time

    @property
    def friction(self) -> float:
        """γ has units of force/velocity = energy·time/length² (amu/ps in mzdpd)."""
        return self.energy * self.time / self.length**2

    @property
    def bond_stiffness(self) -> float:
        return self.energy / self.length**2

    def temperature(self, kT: float) -> float:
        """The LAMMPS temperature whose k_BT (LAMMPS's k_B) is ``kT`` kJ/mol."""
        return kT * self.energy / self.boltzmann


_KCAL = 4.184  # kJ per kcal (thermochemical), as LAMMPS uses
LAMMPS_UNITS = {
    "lj": LammpsUnits(
        name="lj",
        length=1.0,
        time=1.0,
        mass=1.0,
        energy=1.0,
        boltzmann=1.0,
        pressure=1.0,
        description=(
            "units lj with sigma = 1 nm, epsilon = 1 kJ/mol, m = 1 amu (tau = 1 ps, k_B = 1): "
            "lengths nm, times ps, masses amu, energies kJ/mol, forces kJ/mol/nm, frictions "
            "amu/ps, pressures kJ/mol/nm^3; temperature T* = k_B T / (1 kJ/mol)"
        ),
    ),
    "real": LammpsUnits(
        name="real",
        length=10.0,
        time=1000.0,
        mass=1.0,
        energy=1.0 / _KCAL,
        boltzmann=0.0019872067,
        pressure=68568.415 / (_KCAL * 1000.0),
        description=(
            "units real: Angstrom, fs, g/mol, kcal/mol, K, atm (converted from nm, ps, amu, "
            "kJ/mol; temperature with LAMMPS's k_B = 0.0019872067 kcal/mol/K)"
        ),
    ),
}


def table_keyword(prefix: str, name: str) -> str:
    """A table section keyword: ``prefix`` and the name with non-word characters as ``_``."""
    return prefix + re.sub(r"[^A-Za-z0-9_]", "_", name)


def fmt(x: float) -> str:
    """A number as LAMMPS reads it back to the last bit (17 significant digits)."""
    return f"{x:.16g}"
