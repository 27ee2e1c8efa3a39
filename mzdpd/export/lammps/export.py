"""``export_lammps``: a CG model and a starting state as one LAMMPS deck directory, composed of
the writers of :mod:`~mzdpd.export.lammps.tables`, :mod:`~mzdpd.export.lammps.data_file` and
:mod:`~mzdpd.export.lammps.input_script` (what is written and why: :mod:`mzdpd.export.lammps`)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd import __version__
from mzdpd.export.errors import ExportError
from mzdpd.export.lammps.data_file import write_data_file
from mzdpd.export.lammps.friction import friction_style, lammps_friction
from mzdpd.export.lammps.input_script import (
    RunSettings,
    bond_style_lines,
    input_script_lines,
    lammps_seed,
    pair_style_lines,
    write_input_script,
)
from mzdpd.export.lammps.result import LammpsExport, PairExport
from mzdpd.export.lammps.state import starting_state
from mzdpd.export.lammps.tables import pair_table_section, write_bond_tables, write_pair_tables
from mzdpd.export.lammps.units import LAMMPS_UNITS, fmt
from mzdpd.export.memory import without_memory
from mzdpd.export.volume_term import volume_term_note
from mzdpd.io.atomic import atomic_write_text
from mzdpd.model.cgmodel import CGModel
from mzdpd.model.friction_fit import fit_model_friction

__all__ = ["export_lammps"]


def export_lammps(
    model: CGModel,
    out_dir: str | Path,
    *,
    kT: float,
    dt: float,
    steps: int,
    seed: int,
    state: Any = None,
    n_beads: int | Sequence[int] | None = None,
    density: float | None = None,
    units: str = "lj",
    table_points: int = 2001,
    lammps_table_points: int = 5001,
    thermo_interval: int = 10,
    sample_interval: int = 10,
    rdf_bins: int = 100,
    inner_barrier: float = 40.0,
    inner_fraction: float = 1e-4,
    neighbor_skin: float | None = None,
    exponent_parallel: float | None = None,
    exponent_perpendicular: float | None = None,
    markovian_diffusion_error: float | None = None,
    memory_diffusion_error: float | None = None,
) -> LammpsExport:
    """Write ``model`` as a LAMMPS input deck into ``out_dir`` (see the module docstring).

    Parameters (mzdpd units)
    ------------------------
    kT : thermostat k_BT, kJ/mol (> 0 when the model has friction).
    dt : time step, ps. steps : number of steps of the run.
    seed : any integer; LAMMPS gets (seed mod 899999999) + 1 (its DPD seeds are 1 … 9·10⁸,
        plus the MPI rank).
    state : an engine ``State`` (positions, velocities, box, types, bonds) or the path of a CG
        H5MD file (its last frame; no bonds). Without a state, ``n_beads`` (a total split evenly
        over the bead types, or one count per type) at ``density`` (nm⁻³) are placed
        uniformly at random with Maxwell–Boltzmann velocities at kT (an ideal-gas start, fine for
        soft DPD potentials; give an equilibrated state for a model with a hard core).
    units : ``"lj"`` or ``"real"`` (:data:`LAMMPS_UNITS`).
    table_points : the engine's table resolution (:meth:`CGModel.tabulate`), the grid whose
        values are written; lammps_table_points : N of ``pair_style table linear N``.
    thermo_interval, sample_interval : steps between thermo records and between dump frames
        (and RDF/MSD samples).
    rdf_bins : bins of ``compute rdf`` over [0, largest cutoff).
    inner_barrier, inner_fraction : the pair tables' inner cutoff (module docstring).
    neighbor_skin : Verlet skin, nm (default 0.3 × the largest cutoff; lists checked every step).
    exponent_parallel, exponent_perpendicular : fix the weight exponent of the friction fits
        (e.g. 2 to force ``dpd/tstat``); None fits it.
    markovian_diffusion_error, memory_diffusion_error : for a model with memory, which LAMMPS
        cannot integrate and which is exported as its Markovian limit γ = Σ a τ
        (:mod:`mzdpd.export.memory`): the |D_CG/D_MD − 1| of the Markovian and the memory model
        in the run's validation, quoted in the notes (``LammpsExport.notes``, the input
        script's header and ``export.json``).

    Raises :class:`ExportError` for what LAMMPS cannot run (unknown units, friction without a
    temperature, a bonded model without a state, a cutoff beyond half the box...).
    """
    u = _checked_units(units)
    model, notes = without_memory(
        model, "LAMMPS", markovian_diffusion_error, memory_diffusion_error
    )
    _check_run(model, kT, dt, steps, thermo_interval, sample_interval)
    if lammps_table_points < 2 or table_points < 3:
        raise ExportError("table_points >= 3 and lammps_table_points >= 2 are needed")
    state, state_source = starting_state(
        model, state, n_beads=n_beads, density=density, kT=kT, seed=seed
    )
    _check_state(model, state)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    tables = model.tabulate(table_points)
    fits = fit_model_friction(
        model,
        n_points=table_points,
        exponent_parallel=exponent_parallel,
        exponent_perpendicular=exponent_perpendicular,
    )
    fit_by_pair = {f.pair: f for f in fits}
    sections = {
        row: pair_table_section(
            model,
            tables,
            row,
            u,
            kT=kT,
            n_points=lammps_table_points,
            inner_barrier=inner_barrier,
            inner_fraction=inner_fraction,
        )
        for row in range(len(model.pairs))
        if np.any(tables.force[row] != 0.0)
    }
    pairs = [
        _pair_export(model, row, sections.get(row), lammps_friction(fit_by_pair[p.name], u), u)
        for row, p in enumerate(model.pairs)
    ]
    pair_table = out / "pair.table" if sections else None
    if pair_table is not None:
        write_pair_tables(pair_table, list(sections.values()), u)
    bond_table = write_bond_tables(out / "bond.table", model, u, table_points)
    data_file = write_data_file(out / "data.mzdpd", model, state, u, state_source)

    run = RunSettings(
        kT=float(kT),
        dt=float(dt),
        steps=int(steps),
        thermo_interval=int(thermo_interval),
        sample_interval=int(sample_interval),
        rdf_bins=int(rdf_bins),
        # skin 0.3 r_c: checked every step, a list misses a pair only if an atom moves > 0.15 r_c
        # in one step
        neighbor_skin=0.3 * model.max_cutoff if neighbor_skin is None else neighbor_skin,
        seed=lammps_seed(seed),
    )
    style = friction_style(fits)
    pair_style, coeffs = pair_style_lines(
        model, pairs, fit_by_pair, style, u, run, lammps_table_points
    )
    script = input_script_lines(
        model,
        u,
        run,
        pair_style=pair_style,
        pair_coeffs=coeffs,
        bond_lines=bond_style_lines(model, u, table_points),
        state_source=state_source,
    )
    volume_note = volume_term_note(model, "LAMMPS", "the thermo column v_p_model")
    if volume_note is not None:
        notes = (*notes, volume_note)
        at = script.index("thermo_style custom step time temp press pe ke etotal")
        script[at : at + 1] = [
            f"variable p_model equal press+{fmt(model.volume_pressure * u.pressure)}",
            "thermo_style custom step time temp press v_p_model pe ke etotal",
        ]
    script[1:1] = [f"# NOTE: {n}" for n in notes]
    input_script = write_input_script(out / "in.mzdpd", script)
    box = np.asarray(state.box, dtype=np.float64)
    result = LammpsExport(
        directory=out,
        input_script=input_script,
        data_file=data_file,
        pair_table_file=pair_table,
        bond_table_file=bond_table,
        summary_file=out / "export.json",
        thermo_file=out / "thermo.dat",
        rdf_file=out / "rdf.dat",
        msd_file=out / "msd.dat",
        dump_file=out / "traj.lammpstrj",
        units=u,
        pair_style=pair_style,
        friction_style=style,
        friction_fits=fits,
        pairs=tuple(pairs),
        n_atoms=state.n_particles,
        n_bonds=int(state.bonds.shape[0]),
        box=(float(box[0]), float(box[1]), float(box[2])),
        kT=float(kT),
        dt=float(dt),
        steps=int(steps),
        thermo_interval=int(thermo_interval),
        sample_interval=int(sample_interval),
        seed=run.seed,
        state_source=state_source,
        notes=notes,
    )
    _write_summary(result, model)
    return result


def _checked_units(units: str):
    if units not in LAMMPS_UNITS:
        raise ExportError(f"units {units!r}: must be one of {sorted(LAMMPS_UNITS)}")
    return LAMMPS_UNITS[units]


def _check_run(
    model: CGModel, kT: float, dt: float, steps: int, thermo_interval: int, sample_interval: int
) -> None:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ExportError(f"dt = {dt} ps: must be finite and > 0")
    if not (math.isfinite(kT) and kT >= 0.0):
        raise ExportError(f"kT = {kT} kJ/mol: must be finite and >= 0")
    if int(steps) < 0 or int(thermo_interval) < 1 or int(sample_interval) < 1:
        raise ExportError(
            f"steps = {steps}, thermo_interval = {thermo_interval}, sample_interval = "
            f"{sample_interval}: need steps >= 0 and intervals >= 1"
        )
    if model.has_friction and kT <= 0.0:
        raise ExportError(
            "the model has friction but kT = 0: LAMMPS's dpd thermostats need a temperature > 0"
        )


def _check_state(model: CGModel, state: Any) -> None:
    box = np.asarray(state.box, dtype=np.float64)
    if model.max_cutoff >= 0.5 * box.min():
        raise ExportError(
            f"the largest pair cutoff {model.max_cutoff:g} nm must be below half the smallest "
            f"box edge {box.min():g} nm"
        )
    n_types = len(model.bead_types)
    if state.types.max() >= n_types:
        raise ExportError(f"state has bead type {int(state.types.max())}; model has {n_types}")
    if state.bonds.shape[0] and state.bond_types.max() >= len(model.bond_types):
        raise ExportError("state has bonds of a bond type the model does not define")


def _pair_export(model: CGModel, row: int, section, friction, u) -> PairExport:
    p = model.pairs[row]
    ta, tb = model.type_index(p.type_a) + 1, model.type_index(p.type_b) + 1
    return PairExport(
        pair=p.name,
        lammps_types=(min(ta, tb), max(ta, tb)),
        cutoff=p.cutoff * u.length,
        table_keyword=None if section is None else section.keyword,
        table_inner_cutoff=None if section is None else section.inner_cutoff,
        table_interpolation_error=None if section is None else section.interpolation_error,
        table_interpolation_max_error=None if section is None else section.interpolation_max_error,
        gamma=friction.gamma,
        gamma_perp=friction.gamma_perp,
        s=friction.s,
        s_perp=friction.s_perp,
        table_energy_adjusted_points=None if section is None else section.energy_adjusted_points,
        table_energy_max_adjustment=None if section is None else section.energy_max_adjustment,
    )


def _write_summary(result: LammpsExport, model: CGModel) -> None:
    """``export.json``: what was exported (units, styles, per-pair rows, friction fits)."""
    summary = {
        "mzdpd_version": __version__,
        "units": asdict(result.units),
        "pair_style": result.pair_style,
        "friction_style": result.friction_style,
        "pairs": [asdict(p) for p in result.pairs],
        "friction_fit": result.fit_errors(),
        "n_atoms": result.n_atoms,
        "n_bonds": result.n_bonds,
        "box_nm": list(result.box),
        "kT_kJ_per_mol": result.kT,
        "dt_ps": result.dt,
        "steps": result.steps,
        "seed_lammps": result.seed,
        "state": result.state_source,
        "notes": list(result.notes),
        "model_provenance": model.provenance,
    }
    atomic_write_text(result.summary_file, json.dumps(summary, indent=2, default=str) + "\n")
