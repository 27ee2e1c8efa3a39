"""Units of a trajectory file, and their conversion to OpenMM units (nm, ps, kJ/mol, amu).

A trajectory written by another engine stores numbers in that engine's units; a LAMMPS dump
does not even say which. :class:`TrajectoryUnits` holds the factor that turns one file unit of
each quantity into OpenMM units:

=========  ===============  ====================  ====================  ======================
units      length (nm)      time (ps)             velocity (nm/ps)      force (kJ/(mol nm))
=========  ===============  ====================  ====================  ======================
``nm``     1                1                     1                     1
``real``   Å = 0.1          fs = 0.001            Å/fs = 100            kcal/(mol Å) = 41.84
``metal``  Å = 0.1          ps = 1                Å/ps = 0.1            eV/Å = 964.853...
``lj``     σ                τ = σ √(m/ε)          σ/τ                   ε/σ
=========  ===============  ====================  ====================  ======================

Energies: nm 1, real 4.184 (kcal/mol), metal 96.485... (eV, CODATA 2018 N_A e), lj ε; masses:
amu (g/mol) except lj, m. For ``lj`` the user gives σ (nm), ε (kJ/mol) and m (amu) of the
reduced units; τ = σ √(m/ε) is then in ps, since 1 kJ/mol = 1 amu nm²/ps².
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mzdpd.mapping.scheme import MappingError

__all__ = ["UNIT_STYLES", "TrajectoryUnits", "trajectory_units"]

#: The unit styles a trajectory may be in.
UNIT_STYLES = ("lj", "real", "metal", "nm")

_KCAL = 4.184  # kJ per kcal (thermochemical)
_EV_PER_MOL = 96.48533212331002  # kJ/mol per eV: e N_A / 1000 (exact SI 2019)


@dataclass(frozen=True)
class TrajectoryUnits:
    """Conversion factors from a trajectory's units to OpenMM units.

    ``style`` is one of :data:`UNIT_STYLES`; ``length`` nm, ``time`` ps, ``energy`` kJ/mol and
    ``mass`` amu per file unit. Velocity and force follow: ``velocity`` = length/time nm/ps,
    ``force`` = energy/length kJ/(mol nm).
    """

    style: str
    length: float
    time: float
    energy: float
    mass: float

    @property
    def velocity(self) -> float:
        """nm/ps per file velocity unit."""
        return self.length / self.time

    @property
    def force(self) -> float:
        """kJ/(mol nm) per file force unit."""
        return self.energy / self.length

    def describe(self) -> str:
        """One line: the style and its length and time units in OpenMM units."""
        if self.style == "nm":
            return "nm (nm, ps, kJ/mol, amu)"
        return f"{self.style} (length {self.length:g} nm, time {self.time:g} ps)"


def trajectory_units(
    style: str,
    *,
    sigma: float | None = None,
    epsilon: float | None = None,
    mass: float | None = None,
    prefix: str = "trajectory.",
) -> TrajectoryUnits:
    """The :class:`TrajectoryUnits` of ``style``; ``lj`` needs ``sigma`` (nm), ``epsilon``
    (kJ/mol) and ``mass`` (amu), the other styles take none of them.

    ``prefix`` goes before the key names in error messages (``"trajectory."`` gives
    ``trajectory.sigma``, ``"--"`` the command-line flag ``--sigma``).

    Raises
    ------
    MappingError
        An unknown style, a missing or non-positive lj scale, or one given to another style.
    """
    if style not in UNIT_STYLES:
        raise MappingError(
            f"{prefix}units = {style!r}: must be one of {', '.join(UNIT_STYLES)} (lj also needs "
            "sigma, epsilon and mass)"
        )
    scales = {"sigma": sigma, "epsilon": epsilon, "mass": mass}
    if style != "lj":
        given = [k for k, v in scales.items() if v is not None]
        if given:
            raise MappingError(
                f'{prefix}{given[0]} is only for units = "lj" (the scale of the reduced '
                f"units); units = {style!r} fixes its own scales, remove it"
            )
        if style == "nm":
            return TrajectoryUnits("nm", 1.0, 1.0, 1.0, 1.0)
        if style == "real":
            return TrajectoryUnits("real", 0.1, 1e-3, _KCAL, 1.0)
        return TrajectoryUnits("metal", 0.1, 1.0, _EV_PER_MOL, 1.0)
    what = {"sigma": "the length unit in nm", "epsilon": "the energy unit in kJ/mol",
            "mass": "the mass unit in amu"}  # fmt: skip
    for key, value in scales.items():
        if value is None:
            raise MappingError(
                f'{prefix}{key} is required with units = "lj": {what[key]} (e.g. sigma = 1.0, '
                "epsilon = 1.0, mass = 1.0 for sigma = 1 nm, epsilon = 1 kJ/mol, m = 1 amu)"
            )
        if not (math.isfinite(value) and value > 0):
            raise MappingError(f"{prefix}{key} = {value!r}: must be > 0 ({what[key]})")
    tau = sigma * math.sqrt(mass / epsilon)  # ps, as 1 kJ/mol = 1 amu nm^2 / ps^2
    return TrajectoryUnits("lj", float(sigma), tau, float(epsilon), float(mass))
