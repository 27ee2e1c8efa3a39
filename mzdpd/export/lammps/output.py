"""Reading what an exported LAMMPS run wrote back into mzdpd units (nm, ps, amu, kJ/mol), so
the same estimators measure both engines: ``thermo.dat``, ``traj.lammpstrj`` and ``rdf.dat``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mzdpd.export.errors import ExportError
from mzdpd.export.lammps.units import LAMMPS_UNITS, LammpsUnits

__all__ = [
    "LammpsDump",
    "LammpsRDF",
    "LammpsThermo",
    "read_lammps_dump",
    "read_lammps_rdf",
    "read_lammps_thermo",
]


@dataclass(frozen=True)
class LammpsThermo:
    """``thermo.dat`` in mzdpd units: step, kT (kJ/mol; LAMMPS temperature with 3N − 3 degrees
    of freedom, as the engine's kT_kinetic), pressure (kJ mol⁻¹ nm⁻³) and potential energy
    (kJ/mol)."""

    step: np.ndarray
    kT: np.ndarray
    pressure: np.ndarray
    potential_energy: np.ndarray


def read_lammps_thermo(path: str | Path, units: str | LammpsUnits = "lj") -> LammpsThermo:
    """Read the ``fix ave/time`` thermo file of an export back into mzdpd units."""
    u = LAMMPS_UNITS[units] if isinstance(units, str) else units
    data = np.loadtxt(path, comments="#", ndmin=2)
    if data.shape[1] < 4:
        raise ExportError(f"{path}: expected 4 columns (step temp press pe), got {data.shape}")
    return LammpsThermo(
        step=data[:, 0].astype(np.int64),
        kT=data[:, 1] * u.boltzmann / u.energy,
        pressure=data[:, 2] / u.pressure,
        potential_energy=data[:, 3] / u.energy,
    )


@dataclass(frozen=True)
class LammpsDump:
    """``traj.lammpstrj`` in mzdpd units: step (T,), box (T, 3) nm, unwrapped positions
    (T, N, 3) nm and velocities (T, N, 3) nm/ps sorted by atom id, types (N,) 0-based."""

    step: np.ndarray
    box: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    types: np.ndarray


def read_lammps_dump(path: str | Path, units: str | LammpsUnits = "lj") -> LammpsDump:
    """Read the export's custom dump (``id type xu yu zu vx vy vz``, sorted by id)."""
    u = LAMMPS_UNITS[units] if isinstance(units, str) else units
    with open(path) as fh:
        lines = fh.read().splitlines()
    if len(lines) < 9 or not lines[0].startswith("ITEM: TIMESTEP"):
        raise ExportError(f"{path}: not a LAMMPS dump file")
    n = int(lines[3])
    per = 9 + n
    n_frames = len(lines) // per
    if lines[8].split()[2:] != ["id", "type", "xu", "yu", "zu", "vx", "vy", "vz"]:
        raise ExportError(f"{path}: unexpected columns {lines[8]}")
    steps = np.array([int(lines[k * per + 1]) for k in range(n_frames)], dtype=np.int64)
    box = np.empty((n_frames, 3))
    atoms = []
    for k in range(n_frames):
        base = k * per
        for a in range(3):
            lo, hi = (float(x) for x in lines[base + 5 + a].split()[:2])
            box[k, a] = hi - lo
        atoms.append(" ".join(lines[base + 9 : base + per]))
    table = np.array(" ".join(atoms).split(), dtype=np.float64).reshape(n_frames, n, 8)
    return LammpsDump(
        step=steps,
        box=box / u.length,
        positions=table[:, :, 2:5] / u.length,
        velocities=table[:, :, 5:8] / u.velocity,
        types=table[0, :, 1].astype(np.int64) - 1,
    )


@dataclass(frozen=True)
class LammpsRDF:
    """``rdf.dat`` (LAMMPS ``compute rdf``, averaged over the run): bin centres r (nm) and
    g (n_type_pairs, n_bins) in the order of the export's ``compute rdf`` (1-1, 1-2, …, 2-2)."""

    r: np.ndarray
    g: np.ndarray


def read_lammps_rdf(path: str | Path, units: str | LammpsUnits = "lj") -> LammpsRDF:
    """Read the last block of the export's ``rdf.dat`` (columns: row, r, then g and the
    coordination number for each type pair)."""
    u = LAMMPS_UNITS[units] if isinstance(units, str) else units
    lines = [ln for ln in Path(path).read_text().splitlines() if ln and not ln.startswith("#")]
    n_bins = int(lines[0].split()[1])
    blocks = len(lines) // (n_bins + 1)
    last = lines[(blocks - 1) * (n_bins + 1) + 1 : blocks * (n_bins + 1)]
    table = np.array([ln.split() for ln in last], dtype=np.float64)
    return LammpsRDF(r=table[:, 1] / u.length, g=table[:, 2::2].T.copy())
