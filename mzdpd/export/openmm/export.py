"""``export_openmm``: a CG model and a starting state as an OpenMM System, DPDIntegrator,
State, virial System, metadata and run script (what is written and why:
:mod:`mzdpd.export.openmm`), composed of the writers of its modules."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd import __version__
from mzdpd.export.errors import OpenMMExportError
from mzdpd.export.memory import without_memory
from mzdpd.export.openmm.integrator import (
    PairFrictionExport,
    UnexportedFriction,
    dpd_integrator,
    frictions,
    openmm_seed,
)
from mzdpd.export.openmm.runner import write_run_script
from mzdpd.export.openmm.state import check_state, initial_state, openmm_state
from mzdpd.export.openmm.system import build_system, import_openmm, pair_tables
from mzdpd.export.volume_term import volume_term_note
from mzdpd.io.atomic import atomic_write_text
from mzdpd.model.cgmodel import CGModel
from mzdpd.units import kT_to_kelvin

__all__ = ["OpenMMExport", "export_openmm"]


@dataclass(frozen=True)
class OpenMMExport:
    """What :func:`export_openmm` wrote and how faithful the export is (units: module docstring).

    ``force_table_error[p]``: max |F_spline − F_engine| of pair p in [0, r_c) (kJ mol⁻¹ nm⁻¹);
    ``energy_table_error[p]``: max |U_spline − U_engine| there (kJ/mol).
    """

    system: Path
    integrator: Path
    virial_system: Path
    state: Path
    metadata: Path
    script: Path
    n_particles: int
    n_bonds: int
    box: tuple[float, float, float]
    temperature: float  # K
    kT: float  # kJ/mol
    dt: float  # ps
    seed: int
    table_points: int
    table_spacing: float  # nm
    friction: tuple[PairFrictionExport, ...]
    unexported_perpendicular: tuple[UnexportedFriction, ...]
    force_table_error: dict[str, float]
    energy_table_error: dict[str, float]
    #: what the export changed (a memory model written as its Markovian limit)
    notes: tuple[str, ...] = ()

    @property
    def max_friction_error(self) -> float:
        """The largest relative L1 error of the friction fits (0 without friction)."""
        return max((f.relative_error for f in self.friction), default=0.0)

    def as_dict(self) -> dict[str, Any]:
        return {
            "system": str(self.system),
            "integrator": str(self.integrator),
            "virial_system": str(self.virial_system),
            "state": str(self.state),
            "metadata": str(self.metadata),
            "script": str(self.script),
            "n_particles": self.n_particles,
            "n_bonds": self.n_bonds,
            "box": list(self.box),
            "temperature": self.temperature,
            "kT": self.kT,
            "dt": self.dt,
            "seed": self.seed,
            "table_points": self.table_points,
            "table_spacing": self.table_spacing,
            "friction": [f.__dict__.copy() for f in self.friction],
            "unexported_perpendicular": [u.__dict__.copy() for u in self.unexported_perpendicular],
            "force_table_error": dict(self.force_table_error),
            "energy_table_error": dict(self.energy_table_error),
            "notes": list(self.notes),
        }


def export_openmm(
    model: CGModel,
    path: str | Path,
    *,
    kT: float,
    dt: float,
    seed: int = 0,
    state: Any = None,
    n_beads: int | Sequence[int] | None = None,
    density: float | None = None,
    box: float | Sequence[float] | None = None,
    table_points: int = 2001,
    engine_table_points: int = 2001,
    strict: bool = False,
    max_friction_error: float | None = None,
    script_name: str = "run_openmm.py",
    markovian_diffusion_error: float | None = None,
    memory_diffusion_error: float | None = None,
) -> OpenMMExport:
    """Write ``model`` as an OpenMM System + DPDIntegrator + initial State + run script.

    ``path`` is the System file (``FILE.xml``); the other files go next to it (module
    docstring). ``kT`` (kJ/mol) sets the DPDIntegrator's temperature kT/k_B (K), ``dt`` (ps) its
    step, ``seed`` its random seed (mapped to [1, 2³¹ − 1)) and the random start's.
    ``table_points``: nodes of the OpenMM tables over [0, largest cutoff];
    ``engine_table_points``: the engine's table resolution that is reproduced.
    ``strict``: a γ⊥ that cannot be exported is an error, not a warning.
    ``max_friction_error``: raise when a pair's γ∥ fit has a larger relative L1 error.
    A model with memory, which OpenMM cannot integrate, is exported as its Markovian limit
    γ = Σ a τ (:mod:`mzdpd.export.memory`), said in ``notes``, the metadata and the run script;
    ``markovian_diffusion_error``, ``memory_diffusion_error`` (|D_CG/D_MD − 1| of the Markovian
    and the memory model in the run's validation) are quoted there when given.
    Raises :class:`OpenMMExportError` naming what cannot be exported.
    """
    openmm = import_openmm()
    model, notes = without_memory(
        model, "OpenMM", markovian_diffusion_error, memory_diffusion_error
    )
    path = Path(path)
    if path.suffix != ".xml":
        raise OpenMMExportError(f"{path}: the OpenMM System file must end in .xml")
    state, random_start = initial_state(model, state, n_beads, density, box, kT, seed)
    check_state(model, state, kT, dt, int(table_points))
    friction, lost = frictions(model, engine_table_points, strict)
    if max_friction_error is not None:
        for f in friction:
            if f.relative_error > max_friction_error:
                raise OpenMMExportError(
                    f"pair {f.pair}: friction_parallel(r) is {100 * f.relative_error:.3g} % (L1) "
                    f"away from OpenMM's form gamma0 (1 - r/rc)^2, above max_friction_error = "
                    f"{max_friction_error:g}; the OpenMM friction would be wrong"
                )
    volume_note = volume_term_note(model, "OpenMM", "the run script's pressure")
    if volume_note is not None:
        notes = (*notes, volume_note)
    tables = pair_tables(model, int(table_points), int(engine_table_points))
    temperature = kT_to_kelvin(kT)
    system = build_system(openmm, model, state, tables, engine_table_points, virial=False)
    virial_system = build_system(openmm, model, state, tables, engine_table_points, virial=True)
    integrator = dpd_integrator(
        openmm, model, state.types, friction, temperature=temperature, dt=dt, seed=seed
    )
    omm_state = openmm_state(openmm, system, state, dt)

    stem = path.with_suffix("")
    files = {
        "system": path,
        "integrator": Path(f"{stem}.integrator.xml"),
        "virial_system": Path(f"{stem}.virial.xml"),
        "state": Path(f"{stem}.state.xml"),
        "metadata": Path(f"{stem}.json"),
        "script": path.parent / script_name,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    ser = openmm.XmlSerializer
    atomic_write_text(files["system"], ser.serialize(system))
    atomic_write_text(files["integrator"], ser.serialize(integrator))
    atomic_write_text(files["virial_system"], ser.serialize(virial_system))
    atomic_write_text(files["state"], ser.serialize(omm_state))

    result = OpenMMExport(
        **files,
        n_particles=state.n_particles,
        n_bonds=int(state.bonds.shape[0]),
        box=tuple(float(b) for b in state.box),
        temperature=temperature,
        kT=float(kT),
        dt=float(dt),
        seed=int(seed),
        table_points=int(table_points),
        table_spacing=tables.h,
        friction=friction,
        unexported_perpendicular=lost,
        force_table_error=tables.force_error,
        energy_table_error=tables.energy_error,
        notes=notes,
    )
    metadata = export_metadata(openmm, model, state, result, files, random_start)
    atomic_write_text(files["metadata"], json.dumps(metadata, indent=2, default=str) + "\n")
    write_run_script(files["script"], path.name, notes)
    return result


def export_metadata(
    openmm: Any,
    model: CGModel,
    state: Any,
    result: OpenMMExport,
    files: dict[str, Path],
    random_start: bool,
) -> dict[str, Any]:
    """``FILE.json``: bead types, masses, pairs, counts, kT, seed, friction model, units, the
    export's result and the model's provenance (read by the run script)."""
    return {
        "format": "mzdpd-openmm-export",
        "format_version": 1,
        "mzdpd_version": __version__,
        "openmm_version": openmm.__version__,
        "files": {k: v.name for k, v in files.items()},
        "bead_types": list(model.bead_types),
        "masses": list(model.masses),
        "pairs": [
            {"name": p.name, "type_a": p.type_a, "type_b": p.type_b, "cutoff": p.cutoff}
            for p in model.pairs
        ],
        "counts": np.bincount(state.types, minlength=len(model.bead_types)).tolist(),
        "kT": result.kT,
        "temperature": result.temperature,
        "dt": result.dt,
        "seed": result.seed,
        "openmm_seed": openmm_seed(result.seed),
        "minimize": bool(random_start),
        "max_cutoff": model.max_cutoff,
        # Pi0 = -dU0/dV of the model's volume term (kJ mol-1 nm-3): the run script adds it
        "volume_pressure": float(model.volume_pressure),
        "friction_model": "openmm.DPDIntegrator: friction_parallel(r) = 2 mu f (1 - r/rc)^2 per "
        "type pair, f in ps-1, mu the reduced mass; no friction_perpendicular",
        "units": {
            "length": "nm",
            "time": "ps",
            "mass": "amu",
            "energy": "kJ/mol",
            "pressure": "kJ mol-1 nm-3",
            "friction": "amu ps-1 (openmm: ps-1)",
        },
        "notes": list(result.notes),
        "export": result.as_dict(),
        "model_provenance": model.provenance,
    }
