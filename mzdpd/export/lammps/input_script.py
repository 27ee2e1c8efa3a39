"""The LAMMPS input script ``in.mzdpd``: units, pair and bond styles with every coefficient,
the integrator (``fix nve``, mzdpd's ``vv`` with λ = ½), thermo and the run's output files
(``thermo.dat``, ``rdf.dat``, ``msd.dat``, ``traj.lammpstrj``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from mzdpd import __version__
from mzdpd.export.lammps.friction import friction_comment
from mzdpd.export.lammps.result import PairExport
from mzdpd.export.lammps.units import LammpsUnits, fmt, table_keyword
from mzdpd.io.atomic import atomic_write_text
from mzdpd.model.cgmodel import CGModel
from mzdpd.model.friction_fit import PairFrictionFit

__all__ = [
    "RunSettings",
    "bond_style_lines",
    "input_script_lines",
    "lammps_seed",
    "pair_style_lines",
    "write_input_script",
]


@dataclass(frozen=True)
class RunSettings:
    """The run a deck performs, mzdpd units: k_BT (kJ/mol), Δt (ps), steps, the intervals (in
    steps) of thermo records and of dump/RDF/MSD samples, RDF bins, Verlet skin (nm) and the
    LAMMPS seed (in [1, 9·10⁸])."""

    kT: float
    dt: float
    steps: int
    thermo_interval: int
    sample_interval: int
    rdf_bins: int
    neighbor_skin: float
    seed: int


def lammps_seed(seed: int) -> int:
    """LAMMPS's DPD seeds are 1 … 9·10⁸ (plus the MPI rank): (seed mod 899999999) + 1."""
    return int(seed) % 899_999_999 + 1


def pair_style_lines(
    model: CGModel,
    pairs: list[PairExport],
    fits: dict[str, PairFrictionFit],
    friction_style: str | None,
    units: LammpsUnits,
    run: RunSettings,
    lammps_table_points: int,
) -> tuple[str, list[str]]:
    """The ``pair_style`` arguments and the ``pair_coeff`` lines (with fit comments)."""
    has_table = [pe.table_keyword is not None for pe in pairs]
    T_l = units.temperature(run.kT)
    rc_max_l = model.max_cutoff * units.length
    styles = []
    if any(has_table):
        styles.append(f"table linear {lammps_table_points}")
    if friction_style is not None:
        styles.append(f"{friction_style} {fmt(T_l)} {fmt(T_l)} {fmt(rc_max_l)} {run.seed}")
    # a pair with no term at all needs hybrid's "none" unless nothing interacts (pair_style zero)
    empty_pair = any(
        not has_table[row]
        and fits[pe.pair].parallel is None
        and fits[pe.pair].perpendicular is None
        for row, pe in enumerate(pairs)
    )
    hybrid = len(styles) > 1 or (bool(styles) and empty_pair)
    if not styles:
        pair_style = f"zero {fmt(rc_max_l)}"
    else:
        pair_style = ("hybrid/overlay " if hybrid else "") + " ".join(styles)
    coeffs = []
    for pe in pairs:
        i, j = pe.lammps_types
        fit = fits[pe.pair]
        written = False
        if pe.table_keyword is not None:
            sub = "table " if hybrid else ""
            coeffs.append(f"pair_coeff {i} {j} {sub}pair.table {pe.table_keyword}")
            written = True
        if fit.parallel is not None or fit.perpendicular is not None:
            sub = f"{friction_style} " if hybrid else ""
            if friction_style == "dpd/tstat":
                coeffs.append(f"pair_coeff {i} {j} {sub}{fmt(pe.gamma)} {fmt(pe.cutoff)}")
            else:
                coeffs.append(
                    f"pair_coeff {i} {j} {sub}{fmt(pe.gamma)} {fmt(pe.gamma_perp)} "
                    f"{fmt(pe.s)} {fmt(pe.s_perp)} {fmt(pe.cutoff)}"
                )
            written = True
        if not written:
            coeffs.append(f"pair_coeff {i} {j} none" if hybrid else f"pair_coeff {i} {j}")
        comment = friction_comment(fit)
        if comment is not None:
            coeffs.append(comment)
    return pair_style, coeffs


def bond_style_lines(model: CGModel, units: LammpsUnits, table_points: int) -> list[str]:
    """``bond_style`` and ``bond_coeff`` lines (harmonic K = k/2, FENE K = k with ε = σ = 0, or
    a table section), and ``special_bonds`` keeping the pair forces of bonded pairs; none for
    a model without bond types."""
    if not model.bond_types:
        return []
    u = units
    bond_kinds = sorted({b.kind for b in model.bond_types})
    multi = len(bond_kinds) > 1
    names = {"harmonic": "harmonic", "fene": "fene", "table": f"table linear {table_points}"}
    lines = []
    if multi:
        lines.append("bond_style hybrid " + " ".join(names[k] for k in bond_kinds))
    else:
        lines.append(f"bond_style {names[bond_kinds[0]]}")
    for i, b in enumerate(model.bond_types):
        sub = f"{b.kind} " if multi else ""
        if b.kind == "harmonic":
            args = f"{fmt(0.5 * b.k * u.bond_stiffness)} {fmt(b.r0 * u.length)}"
        elif b.kind == "fene":
            args = f"{fmt(b.k * u.bond_stiffness)} {fmt(b.r0 * u.length)} 0.0 0.0"
        else:
            args = f"bond.table {table_keyword('BOND_', b.name)}"
        lines.append(f"bond_coeff {i + 1} {sub}{args}  # {b.name}: {b.kind}")
    lines.append("special_bonds lj/coul 1.0 1.0 1.0  # bonded pairs keep pair forces")
    return lines


def input_script_lines(
    model: CGModel,
    units: LammpsUnits,
    run: RunSettings,
    *,
    pair_style: str,
    pair_coeffs: list[str],
    bond_lines: list[str],
    state_source: str,
) -> list[str]:
    """The whole script, from its header comments to ``run``."""
    u = units
    n_types = len(model.bead_types)
    molecular = bool(model.bond_types)
    type_pairs = " ".join(f"{a} {b}" for a in range(1, n_types + 1) for b in range(a, n_types + 1))
    n_samples = max(1, int(run.steps) // int(run.sample_interval))
    rdf_freq = n_samples * int(run.sample_interval)
    thermo, sample = int(run.thermo_interval), int(run.sample_interval)
    return [
        f"# mzdpd {__version__}: CG model exported to LAMMPS",
        f"# {u.description}",
        f"# state: {state_source}",
        f"# kT = {run.kT:.10g} kJ/mol -> T = {u.temperature(run.kT):.10g}; "
        f"dt = {run.dt:.10g} ps -> {run.dt * u.time:.10g}",
        f"# model provenance: {json.dumps(model.provenance, sort_keys=True, default=str)[:300]}",
        f"units {u.name}",
        f"atom_style {'bond' if molecular else 'atomic'}",
        "boundary p p p",
        "newton on",
        "comm_modify vel yes  # the DPD thermostat needs ghost-atom velocities",
        "read_data data.mzdpd",
        *bond_lines,
        f"pair_style {pair_style}",
        *pair_coeffs,
        f"neighbor {fmt(run.neighbor_skin * u.length)} bin",
        "neigh_modify every 1 delay 0 check yes",
        f"timestep {fmt(run.dt * u.time)}",
        "fix integrate all nve  # velocity Verlet: mzdpd integrator 'vv' with lambda = 1/2",
        "thermo_style custom step time temp press pe ke etotal",
        f"thermo {thermo}",
        "thermo_modify norm no flush yes",
        f"fix thermo_out all ave/time {thermo} 1 {thermo} "
        "c_thermo_temp c_thermo_press c_thermo_pe file thermo.dat",
        f"compute rdf all rdf {int(run.rdf_bins)} {type_pairs}",
        f"fix rdf_out all ave/time {sample} {n_samples} {rdf_freq} c_rdf[*] "
        "file rdf.dat mode vector",
        "compute msd all msd",
        f"fix msd_out all ave/time {sample} 1 {sample} c_msd[4] file msd.dat",
        f"dump traj all custom {sample} traj.lammpstrj id type xu yu zu vx vy vz",
        "dump_modify traj sort id format float %.10g",
        f"run {int(run.steps)}",
    ]


def write_input_script(path: Path, lines: list[str]) -> Path:
    """Write the script's lines to ``path`` (atomically)."""
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
