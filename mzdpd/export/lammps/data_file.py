"""The LAMMPS data file ``data.mzdpd``: box, masses, atoms (wrapped positions with image
flags, molecule ids when the model has bonds), velocities and bonds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mzdpd import __version__
from mzdpd.export.lammps.state import molecules
from mzdpd.export.lammps.units import LammpsUnits, fmt
from mzdpd.io.atomic import atomic_write_text
from mzdpd.model.cgmodel import CGModel

__all__ = ["data_file_lines", "write_data_file"]


def data_file_lines(model: CGModel, state, units: LammpsUnits, source: str) -> list[str]:
    """The data file's lines for ``state`` (an engine State) in ``units``; ``source`` says
    where the state came from (the title line)."""
    u = units
    box = np.asarray(state.box, dtype=np.float64)
    n = state.n_particles
    n_types = len(model.bead_types)
    molecular = bool(model.bond_types)
    image = np.floor(state.positions / box).astype(np.int64)
    wrapped = state.positions - image * box
    over = wrapped >= box
    wrapped[over] -= np.broadcast_to(box, wrapped.shape)[over]
    image[over] += 1
    wrapped = np.clip(wrapped, 0.0, None)
    mol = molecules(n, state.bonds) if molecular else None
    lines = [
        f"LAMMPS data file: mzdpd {__version__} export, {u.name} units ({source})",
        "",
        f"{n} atoms",
        f"{n_types} atom types",
    ]
    if molecular:
        lines += [f"{state.bonds.shape[0]} bonds", f"{len(model.bond_types)} bond types"]
    lines.append("")
    for axis, edge in zip("xyz", box, strict=True):
        lines.append(f"0 {fmt(edge * u.length)} {axis}lo {axis}hi")
    lines += ["", "Masses", ""]
    lines += [
        f"{t + 1} {fmt(m * u.mass)} # {name}"
        for t, (name, m) in enumerate(zip(model.bead_types, model.masses, strict=True))
    ]
    lines += ["", f"Atoms # {'bond' if molecular else 'atomic'}", ""]
    x_l = wrapped * u.length
    for i in range(n):
        head = (
            f"{i + 1} {mol[i]} {state.types[i] + 1}"
            if molecular
            else f"{i + 1} {state.types[i] + 1}"
        )
        lines.append(
            f"{head} {fmt(x_l[i, 0])} {fmt(x_l[i, 1])} {fmt(x_l[i, 2])} "
            f"{image[i, 0]} {image[i, 1]} {image[i, 2]}"
        )
    lines += ["", "Velocities", ""]
    v_l = state.velocities * u.velocity
    lines += [f"{i + 1} {fmt(v_l[i, 0])} {fmt(v_l[i, 1])} {fmt(v_l[i, 2])}" for i in range(n)]
    if molecular and state.bonds.shape[0]:
        lines += ["", "Bonds", ""]
        lines += [
            f"{k + 1} {int(bt) + 1} {int(a) + 1} {int(b) + 1}"
            for k, ((a, b), bt) in enumerate(zip(state.bonds, state.bond_types, strict=True))
        ]
    return lines


def write_data_file(path: Path, model: CGModel, state, units: LammpsUnits, source: str) -> Path:
    """Write :func:`data_file_lines` to ``path`` (atomically)."""
    atomic_write_text(path, "\n".join(data_file_lines(model, state, units, source)) + "\n")
    return path
