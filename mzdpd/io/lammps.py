"""Export a CG model to LAMMPS and read back what LAMMPS wrote (issue 7; DESIGN §2, §6).

:func:`export_lammps` writes one directory that LAMMPS runs as it stands::

    in.mzdpd        input script: units, pair/bond styles with every coefficient, integrator,
                    thermo and the output below
    data.mzdpd      data file: box, masses, atoms (wrapped positions with image flags, molecule
                    ids), velocities, bonds
    pair.table      ``pair_style table`` sections, one per pair with a conservative force
    bond.table      ``bond_style table`` sections, one per tabulated bond type (if any)
    export.json     what was exported: units, conversion factors, friction fits, table grids

and the run writes ``thermo.dat`` (step, temperature, pressure, potential energy every
``thermo_interval`` steps), ``rdf.dat`` and ``msd.dat`` (LAMMPS ``compute rdf`` / ``compute
msd``, averaged over the run) and ``traj.lammpstrj`` (unwrapped positions and velocities every
``sample_interval`` steps), which :func:`read_lammps_thermo` and :func:`read_lammps_dump` read
back in mzdpd units so the same estimators measure both engines.

Units
-----
mzdpd works in nm, ps, amu, kJ/mol (DESIGN §1); LAMMPS has no such unit set, so every number is
converted explicitly by a :class:`LammpsUnits` (factor = LAMMPS units per mzdpd unit):

* ``"lj"`` (default): LAMMPS reduced units with σ = 1 nm, ε = 1 kJ/mol, m = 1 amu, hence
  τ = σ √(m/ε) = 1 ps and k_B = 1. Lengths, times, masses, energies, forces, frictions and
  pressures keep their mzdpd values (factor 1); the temperature is T* = k_BT / ε, i.e. kT in
  kJ/mol. This is the cleanest choice: nothing but the temperature changes.
* ``"real"``: Å, fs, g/mol, kcal/mol, K, atm. Length × 10, time × 1000, energy / 4.184,
  force / 41.84, velocity × 0.01, friction × 2.39006 (kcal mol⁻¹ fs Å⁻²), pressure × 16.388
  (atm, with LAMMPS's own kcal mol⁻¹ Å⁻³ → atm factor 68568.415), temperature
  T = (kT / 4.184) / 0.0019872067 K (LAMMPS's own k_B, so that LAMMPS's k_BT equals the model's
  kT exactly).

Pair forces
-----------
``pair_style table linear N`` interpolates f and U linearly in r² between N points; a table
section is written with ``N n RSQ r_in r_c``, n = N points uniform in r² from the inner cutoff
r_in to the pair cutoff r_c, so that LAMMPS uses the written values without splining them
(``match``). At every grid point the force is the built-in engine's own tabulated force
(:meth:`CGModel.tabulate`, linear in r between its points) and the energy is its exact integral
U(r) = ∫_r^{r_c} f(s) ds, so U(r_c) = 0 and U = ∫f to rounding. One exception: LAMMPS
interpolates f/r (not f) linearly in r², and on the first interval [r_in, r_1] of a soft core
f/r ∝ 1/r changes by r_1/r_in ≈ 100×, so the chord would overshoot the force up to ~50 f(0); the
first point is written as f(r_1) r_in/r_1, which makes f = f(r_1) r/r_1 there (bounded, no
spike; r_1 = r_c/√(N − 1)). The remaining difference is the interpolation (f/r linear in r²
against f linear in r), reported per pair at the r² midpoints of the intervals as
``table_interpolation_error`` = ∫|f_LAMMPS − f_mzdpd| r² dr / ∫|f_mzdpd| r² dr (weighted like
the pairs of a uniform fluid, as the virial and the forces feel it) and
``table_interpolation_max_error`` = max |f_LAMMPS − f_mzdpd| / max |f|. Near r → 0 of a soft
core f/r ∝ 1/r makes the chord a few % off in the first intervals whatever N (the error of the
k-th interval is scale free, ~1/(32 k²) of f(0)), so the maximum stays at a few % while the
region it affects, r ≲ 3 r_1, shrinks as N^(-1/2).

Inner cutoff r_in: LAMMPS stops ("Pair distance < table inner cutoff") if a pair comes closer.
It is the largest r below which β U(r) ≥ ``inner_barrier`` (default 40: a Boltzmann factor
e⁻⁴⁰ ≈ 4·10⁻¹⁸, never sampled), and at least ``inner_fraction`` · r_c (default 10⁻⁴) for soft
potentials (Groot–Warren) whose U(0) is finite and that do reach r → 0.

Friction
--------
mzdpd's pair friction (DESIGN §6) is F^D = −γ∥(r)(e·v)e − γ⊥(r)(1 − ee)·v with random force
variance 2k_BTγ/Δt. LAMMPS ``pair_style dpd/ext/tstat`` (DPD-BASIC package) computes, with
w = 1 − r/r_c and per-pair ``gamma``, ``gamma_perp``, ``s``, ``s_perp``:

    F^D = −γ w^{2s} (e·v) e − γ⊥ w^{2s⊥} (1 − ee)·v
    F^R = σ w^s ξ e + σ⊥ w^{s⊥} (1 − ee)·ξ⃗,  σ² = 2k_BTγ, σ⊥² = 2k_BTγ⊥, ξ ~ N(0, 1)/√Δt

(the weight exponent s enters the friction as w^{2s}, the noise as w^s), so it is exactly
mzdpd's equations for the weight form γ(r) = γ₀ (1 − r/r_c)^x with γ = γ₀ and **s = x/2**.
``pair_style dpd/tstat`` is the case γ⊥ = 0, x = 2 (F^D = −γ w² (e·v) e). LAMMPS cannot take a
tabulated γ(r): each pair's γ∥(r) and γ⊥(r), as the engine tabulates them, are fitted to the
weight form on that pair's cutoff (:func:`mzdpd.model.friction_fit.fit_model_friction`); the fit
parameters go into the script and the fit errors into the result and ``export.json``.
``dpd/tstat`` is written when no pair has γ⊥ and every fitted exponent is 2 (to 10⁻⁶),
``dpd/ext/tstat`` otherwise; ``comm_modify vel yes`` gives the ghost atoms their velocities.

Integrator: ``fix nve`` (velocity Verlet; the pair friction sees the half-step velocities), which
is mzdpd's ``vv`` integrator with λ = ½. Bonded pairs keep their pair forces
(``special_bonds lj/coul 1 1 1``), as in the built-in engine.

Bonds
-----
``harmonic`` U = ½ k (r − r0)² → LAMMPS ``harmonic`` K = k/2 (LAMMPS has no ½);
``fene`` U = −½ k R0² ln(1 − (r/R0)²) → LAMMPS ``fene`` K = k, R0, ε = 0, σ = 0 (no WCA part);
``table`` → ``bond_style table linear N`` on the engine's own grid of N points from 0 to the
table's end (:meth:`CGModel.tabulate_bonds`), beyond which both engines stop (a broken bond).
Mixed kinds give ``bond_style hybrid``.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

import mzdpd.errors
from mzdpd import __version__
from mzdpd.io.atomic import atomic_output
from mzdpd.model.cgmodel import CGModel, ModelTables
from mzdpd.model.friction_fit import PairFrictionFit, fit_model_friction

__all__ = [
    "LAMMPS_UNITS",
    "ExportError",
    "LammpsExport",
    "LammpsRun",
    "LammpsUnits",
    "export_lammps",
    "lammps_executable",
    "open_lammps_library",
    "read_lammps_dump",
    "read_lammps_rdf",
    "read_lammps_thermo",
    "run_lammps",
]


class ExportError(mzdpd.errors.ExportError):
    """A model (or state) cannot be exported: the message names what and why."""


# --------------------------------------------------------------------------------------------
# Units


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


# --------------------------------------------------------------------------------------------
# Result


@dataclass(frozen=True)
class PairExport:
    """How one model pair was written: LAMMPS types (1-based), cutoff and table grid in LAMMPS
    units, and the friction coefficients in LAMMPS units."""

    pair: str
    lammps_types: tuple[int, int]
    cutoff: float  # LAMMPS length
    table_keyword: str | None
    table_inner_cutoff: float | None  # LAMMPS length
    table_interpolation_error: float | None  # ∫|f_L − f| r² dr / ∫|f| r² dr (interval midpoints)
    table_interpolation_max_error: float | None  # max |f_L − f| / max |f| (near r_in)
    gamma: float  # LAMMPS friction units
    gamma_perp: float
    s: float  # LAMMPS weight exponent, = mzdpd exponent / 2
    s_perp: float


@dataclass(frozen=True)
class LammpsExport:
    """What :func:`export_lammps` wrote (paths) and how (units, styles, friction fits)."""

    directory: Path
    input_script: Path
    data_file: Path
    pair_table_file: Path | None
    bond_table_file: Path | None
    summary_file: Path
    thermo_file: Path  # written by the LAMMPS run
    rdf_file: Path
    msd_file: Path
    dump_file: Path
    units: LammpsUnits
    pair_style: str
    friction_style: str | None  # "dpd/tstat", "dpd/ext/tstat" or None
    friction_fits: tuple[PairFrictionFit, ...]
    pairs: tuple[PairExport, ...]
    n_atoms: int
    n_bonds: int
    box: tuple[float, float, float]  # nm
    kT: float  # kJ/mol
    dt: float  # ps
    steps: int
    thermo_interval: int
    sample_interval: int
    seed: int  # the LAMMPS seed in [1, 9e8]
    state_source: str

    def fit_errors(self) -> dict[str, dict[str, dict[str, float]]]:
        """Per pair, per friction (parallel, perpendicular): γ₀ (amu/ps), exponent, RMS error
        (amu/ps) and relative L1 error of the weight-form fit."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for f in self.friction_fits:
            row = {}
            for name, fit in (("parallel", f.parallel), ("perpendicular", f.perpendicular)):
                if fit is not None:
                    row[name] = asdict(fit)
            if row:
                out[f.pair] = row
        return out

    def command(self, n_ranks: int = 1) -> list[str]:
        """The command line that runs this export (from its directory)."""
        exe = lammps_executable()
        lmp = str(exe) if exe is not None else "lmp"
        cmd = [lmp, "-in", self.input_script.name, "-log", "log.lammps", "-screen", "none"]
        if n_ranks > 1:
            cmd = [_mpirun() or "mpirun", "-np", str(n_ranks), *cmd]
        return cmd

    def shell_command(self, n_ranks: int = 1) -> str:
        """:meth:`command` as one shell line, run from anywhere: the wheel's binary needs the
        ``mpich`` wheel's ``libmpi`` on ``LD_LIBRARY_PATH``."""
        import shlex

        lib = Path(sys.prefix) / "lib"
        cmd = " ".join(shlex.quote(c) for c in self.command(n_ranks))
        return f"cd {shlex.quote(str(self.directory))} && LD_LIBRARY_PATH={lib} {cmd}"


# --------------------------------------------------------------------------------------------
# State


def _molecules(n: int, bonds: np.ndarray) -> np.ndarray:
    """Molecule id (1-based) of each particle: the connected components of the bond graph."""
    parent = np.arange(n)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in bonds:
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n)])
    _, mol = np.unique(roots, return_inverse=True)
    return mol + 1


def state_from_h5md(path: str | Path, model: CGModel, *, frame: int = -1, group: str | None = None):
    """An engine :class:`~mzdpd.dpd.engine.State` from one frame of a CG H5MD file (positions,
    velocities, box, species). Species are matched to the model's bead types by name when the
    file names them, else taken as type indices. Bonds come from the file's H5MD
    ``connectivity/<bond type>`` datasets (the engine's trajectories write them). ``group``
    None takes the file's first particle group (``all`` in the mapped MD files,
    ``trajectory`` in the engine's)."""
    from mzdpd.dpd.engine import State
    from mzdpd.io.h5md import read_bonds, read_h5md

    traj = read_h5md(path, group=group, frames=[frame])
    pos = traj.position[0]
    n = pos.shape[0]
    vel = traj.velocity[0] if traj.velocity is not None else np.zeros((n, 3))
    species = np.zeros(n, dtype=np.int64) if traj.species is None else traj.species
    types = np.asarray(species, dtype=np.int64)
    if traj.species_names:
        try:
            lookup = np.array([model.type_index(s) for s in traj.species_names])
        except Exception as exc:
            raise ExportError(f"{path}: {exc}") from None
        types = lookup[types]
    if types.min() < 0 or types.max() >= len(model.bead_types):
        raise ExportError(
            f"{path}: species {int(types.max())} is not a bead type of the model {model.bead_types}"
        )
    bonds, bond_types = read_bonds(path, [b.name for b in model.bond_types], n)
    return State(
        pos,
        vel,
        traj.box[0],
        types,
        bonds=bonds,
        bond_types=bond_types,
    )


def _random_state(
    model: CGModel,
    n_beads: int | Sequence[int],
    density: float,
    kT: float,
    seed: int,
):
    from mzdpd.dpd.engine import State

    if model.bond_types:
        raise ExportError(
            "the model has bond types: a random configuration has no molecules; pass a state "
            "(an engine State or an H5MD frame with the bonds set) to export it"
        )
    if isinstance(n_beads, int | np.integer):
        n_types = len(model.bead_types)
        counts = [
            int(n_beads) // n_types + (1 if t < int(n_beads) % n_types else 0)
            for t in range(n_types)
        ]
    else:
        counts = [int(c) for c in n_beads]
    total = sum(counts)
    if not (math.isfinite(density) and density > 0.0) or total < 1:
        raise ExportError(
            f"random configuration: need n_beads >= 1 and density > 0 (nm^-3), got "
            f"{counts} and {density}"
        )
    edge = (total / density) ** (1.0 / 3.0)
    return State.random(model, counts, edge, kT, seed)


# --------------------------------------------------------------------------------------------
# Tables


def _engine_force(tables: ModelTables, row: int, r: np.ndarray) -> np.ndarray:
    """The engine's tabulated force (linear in r between its grid points) at r < r_c."""
    n = tables.n_points
    s = np.clip(r * tables.inv_dr[row], 0.0, n - 1)
    q = np.minimum(s.astype(np.int64), n - 2)
    frac = s - q
    fb = tables.force[row, q]
    return fb + (tables.force[row, q + 1] - fb) * frac


def _engine_energy(tables: ModelTables, row: int, r: np.ndarray) -> np.ndarray:
    """U(r) = ∫_r^{r_c} f, the exact integral of the engine's linear force table."""
    n = tables.n_points
    s = np.clip(r * tables.inv_dr[row], 0.0, n - 1)
    q = np.minimum(s.astype(np.int64), n - 2)
    frac = s - q
    fb = tables.force[row, q]
    df = tables.force[row, q + 1] - fb
    dr = 1.0 / tables.inv_dr[row]
    return tables.energy[row, q + 1] + dr * (1.0 - frac) * (fb + 0.5 * df * (1.0 + frac))


def _inner_cutoff(
    tables: ModelTables, row: int, kT: float, inner_barrier: float, inner_fraction: float
) -> float:
    rc = float(tables.cutoff[row])
    floor = inner_fraction * rc
    if kT <= 0.0:
        return floor
    n = tables.n_points
    r = np.linspace(0.0, rc, n)
    high = tables.energy[row, :n] >= inner_barrier * kT
    if not high[0]:
        return floor
    last = int(np.argmin(high)) - 1 if not high.all() else n - 1
    return max(floor, float(r[last]))


def _rsq_grid(r_in: float, rc: float, n: int) -> np.ndarray:
    # exactly as LAMMPS computes the radii of an RSQ table (pair_table.cpp read_table)
    i = np.arange(n, dtype=np.float64)
    return np.sqrt(r_in * r_in + (rc * rc - r_in * r_in) * i / (n - 1))


def _keyword(prefix: str, name: str) -> str:
    """A table section keyword: ``prefix`` and the name with non-word characters as ``_``."""
    return prefix + re.sub(r"[^A-Za-z0-9_]", "_", name)


def _fmt(x: float) -> str:
    return f"{x:.16g}"


# --------------------------------------------------------------------------------------------
# Export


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

    Raises :class:`ExportError` for what LAMMPS cannot run (unknown units, friction without a
    temperature, a bonded model without a state, a cutoff beyond half the box...).
    """
    if units not in LAMMPS_UNITS:
        raise ExportError(f"units {units!r}: must be one of {sorted(LAMMPS_UNITS)}")
    u = LAMMPS_UNITS[units]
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
    if lammps_table_points < 2 or table_points < 3:
        raise ExportError("table_points >= 3 and lammps_table_points >= 2 are needed")

    # ---- the state ---------------------------------------------------------------------
    if state is None:
        if n_beads is None or density is None:
            raise ExportError(
                "no state given: pass a state (an engine State or a CG H5MD file; CLI --state) "
                "or n_beads and density for a random configuration (CLI --n-beads, --density)"
            )
        state = _random_state(model, n_beads, float(density), kT, seed)
        state_source = (
            f"random ideal-gas configuration of {state.n_particles} beads at number density "
            f"{density:g} nm^-3, Maxwell-Boltzmann velocities at kT = {kT:g} kJ/mol "
            f"(seed {seed})"
        )
    elif isinstance(state, str | os.PathLike):
        path = Path(state)
        state = state_from_h5md(path, model)
        if model.bond_types:
            raise ExportError(
                f"{path}: an H5MD frame has no bonds but the model has bond types; pass an "
                "engine State with the bonds"
            )
        state_source = f"last frame of {path}"
    else:
        state_source = f"given state at step {state.step} (t = {state.time:g} ps)"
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
    has_conservative = [bool(np.any(tables.force[row] != 0.0)) for row in range(len(model.pairs))]
    has_friction = any(f.parallel is not None or f.perpendicular is not None for f in fits)
    has_perp = any(f.perpendicular is not None for f in fits)
    friction_style = None
    if has_friction:
        all_two = all(abs(f.parallel.exponent - 2.0) < 1e-6 for f in fits if f.parallel is not None)
        friction_style = "dpd/tstat" if (not has_perp and all_two) else "dpd/ext/tstat"

    # ---- pair table file ----------------------------------------------------------------
    pair_rows: list[PairExport] = []
    table_lines = [
        f"# mzdpd {__version__} pair tables, {u.name} units: r, U(r) = int_r^rc f, f(r)",
        "# the built-in engine's force table (linear in r) sampled on a grid uniform in r^2",
        "",
    ]
    for row, p in enumerate(model.pairs):
        ta, tb = model.type_index(p.type_a) + 1, model.type_index(p.type_b) + 1
        lt = (min(ta, tb), max(ta, tb))
        rc = p.cutoff
        keyword = None
        r_in_l = None
        interp_err = interp_max = None
        if has_conservative[row]:
            keyword = _keyword("PAIR_", p.name)
            r_in = _inner_cutoff(tables, row, kT, inner_barrier, inner_fraction)
            # the grid in LAMMPS units, as LAMMPS recomputes it from r_in and r_c
            r_in_l, rc_l = float(_fmt(r_in * u.length)), float(_fmt(rc * u.length))
            r_l = _rsq_grid(r_in_l, rc_l, lammps_table_points)
            r_nm = np.minimum(r_l / u.length, np.nextafter(rc, 0.0))
            f_nm = _engine_force(tables, row, r_nm)
            e_nm = _engine_energy(tables, row, r_nm)
            e_nm[-1] = 0.0
            # LAMMPS interpolates f/r linearly in r². In the first interval [r_in, r_1] of a
            # soft core, f/r ~ 1/r varies by r_1/r_in (~100×) and its chord would overshoot the
            # force by up to ~0.4 (r_1/r_in) f(0): the first force is written as
            # f(r_1) r_in/r_1 instead, so that f = f(r_1) r/r_1 on [r_in, r_1] (a bounded linear
            # core, no spike). Every other point is the engine's value.
            f_nm[0] = f_nm[1] * r_nm[0] / r_nm[1]
            f_l, e_l = f_nm * u.force, e_nm * u.energy
            # LAMMPS's interpolant against the engine at the midpoints (in r²) of intervals 2…
            rsq = (r_l / u.length) ** 2
            rsq_mid = 0.5 * (rsq[:-1] + rsq[1:])
            f_over_r = f_nm / (r_l / u.length)
            f_lmp_mid = 0.5 * (f_over_r[:-1] + f_over_r[1:]) * np.sqrt(rsq_mid)
            f_eng_mid = _engine_force(tables, row, np.sqrt(rsq_mid))
            err = np.abs(f_lmp_mid - f_eng_mid)
            scale = float(np.max(np.abs(f_nm))) or 1.0
            interp_max = float(np.max(err)) / scale
            # weighted by the ideal pair density ∝ r² (the virial's and the force's weight)
            w = rsq_mid * np.diff(r_l / u.length)
            norm = float(w @ np.abs(f_eng_mid))
            interp_err = float(w @ err) / norm if norm > 0.0 else 0.0
            table_lines += [
                keyword,
                f"N {lammps_table_points} RSQ {_fmt(r_in_l)} {_fmt(rc_l)}",
                "",
            ]
            table_lines += [
                f"{i + 1} {_fmt(r_l[i])} {_fmt(e_l[i])} {_fmt(f_l[i])}"
                for i in range(lammps_table_points)
            ]
            table_lines.append("")
        fit = fit_by_pair[p.name]
        g = gp = 0.0
        s = sp = 1.0
        if fit.parallel is not None:
            g, s = fit.parallel.gamma * u.friction, 0.5 * fit.parallel.exponent
        if fit.perpendicular is not None:
            gp, sp = fit.perpendicular.gamma * u.friction, 0.5 * fit.perpendicular.exponent
        pair_rows.append(
            PairExport(
                pair=p.name,
                lammps_types=lt,
                cutoff=rc * u.length,
                table_keyword=keyword,
                table_inner_cutoff=r_in_l,
                table_interpolation_error=interp_err,
                table_interpolation_max_error=interp_max,
                gamma=g,
                gamma_perp=gp,
                s=s,
                s_perp=sp,
            )
        )
    pair_table = out / "pair.table" if any(has_conservative) else None
    if pair_table is not None:
        _write_text(pair_table, "\n".join(table_lines) + "\n")

    # ---- bond table file ----------------------------------------------------------------
    bond_table = None
    bond_kinds = sorted({b.kind for b in model.bond_types})
    if "table" in bond_kinds:
        bt = model.tabulate_bonds(table_points)
        lines = [f"# mzdpd {__version__} bond tables, {u.name} units: r, U(r), f(r)", ""]
        for i, b in enumerate(model.bond_types):
            if b.kind != "table":
                continue
            r_max, trow = bt.params[i]
            r = np.linspace(0.0, r_max, table_points) * u.length
            e = bt.energy[int(trow), :table_points] * u.energy
            f = bt.force[int(trow), :table_points] * u.force
            lines += [_keyword("BOND_", b.name), f"N {table_points}", ""]
            lines += [
                f"{k + 1} {_fmt(r[k])} {_fmt(e[k])} {_fmt(f[k])}" for k in range(table_points)
            ]
            lines.append("")
        bond_table = out / "bond.table"
        _write_text(bond_table, "\n".join(lines) + "\n")

    # ---- data file ----------------------------------------------------------------------
    n = state.n_particles
    molecular = bool(model.bond_types)
    image = np.floor(state.positions / box).astype(np.int64)
    wrapped = state.positions - image * box
    over = wrapped >= box
    wrapped[over] -= np.broadcast_to(box, wrapped.shape)[over]
    image[over] += 1
    wrapped = np.clip(wrapped, 0.0, None)
    mol = _molecules(n, state.bonds) if molecular else None
    lines = [
        f"LAMMPS data file: mzdpd {__version__} export, {u.name} units ({state_source})",
        "",
        f"{n} atoms",
        f"{n_types} atom types",
    ]
    if molecular:
        lines += [f"{state.bonds.shape[0]} bonds", f"{len(model.bond_types)} bond types"]
    lines.append("")
    for axis, edge in zip("xyz", box, strict=True):
        lines.append(f"0 {_fmt(edge * u.length)} {axis}lo {axis}hi")
    lines += ["", "Masses", ""]
    lines += [
        f"{t + 1} {_fmt(m * u.mass)} # {name}"
        for t, (name, m) in enumerate(zip(model.bead_types, model.masses, strict=True))
    ]
    lines += ["", f"Atoms # {'bond' if molecular else 'atomic'}", ""]
    x_l = wrapped * u.length
    for i in range(n):
        head = (
            f"{i + 1} {mol[i]} {state.types[i] + 1}"
            if molecular
            else (f"{i + 1} {state.types[i] + 1}")
        )
        lines.append(
            f"{head} {_fmt(x_l[i, 0])} {_fmt(x_l[i, 1])} {_fmt(x_l[i, 2])} "
            f"{image[i, 0]} {image[i, 1]} {image[i, 2]}"
        )
    lines += ["", "Velocities", ""]
    v_l = state.velocities * u.velocity
    lines += [f"{i + 1} {_fmt(v_l[i, 0])} {_fmt(v_l[i, 1])} {_fmt(v_l[i, 2])}" for i in range(n)]
    if molecular and state.bonds.shape[0]:
        lines += ["", "Bonds", ""]
        lines += [
            f"{k + 1} {int(bt_) + 1} {int(a) + 1} {int(b) + 1}"
            for k, ((a, b), bt_) in enumerate(zip(state.bonds, state.bond_types, strict=True))
        ]
    data_file = out / "data.mzdpd"
    _write_text(data_file, "\n".join(lines) + "\n")

    # ---- input script -------------------------------------------------------------------
    lseed = int(seed) % 899_999_999 + 1
    T_l = u.temperature(kT)
    rc_max_l = model.max_cutoff * u.length
    # skin 0.3 r_c: checked every step, a list misses a pair only if an atom moves > 0.15 r_c
    # in one step
    skin = (0.3 * model.max_cutoff if neighbor_skin is None else neighbor_skin) * u.length
    styles = []
    if any(has_conservative):
        styles.append(f"table linear {lammps_table_points}")
    if friction_style is not None:
        styles.append(f"{friction_style} {_fmt(T_l)} {_fmt(T_l)} {_fmt(rc_max_l)} {lseed}")
    # a pair with no term at all needs hybrid's "none" unless nothing interacts (pair_style zero)
    empty_pair = any(
        not has_conservative[row]
        and fit_by_pair[p.name].parallel is None
        and fit_by_pair[p.name].perpendicular is None
        for row, p in enumerate(model.pairs)
    )
    hybrid = len(styles) > 1 or (bool(styles) and empty_pair)
    if not styles:
        pair_style = f"zero {_fmt(rc_max_l)}"
    else:
        pair_style = ("hybrid/overlay " if hybrid else "") + " ".join(styles)
    coeffs = []
    for pe in pair_rows:
        i, j = pe.lammps_types
        fit = fit_by_pair[pe.pair]
        written = False
        if pe.table_keyword is not None:
            sub = "table " if hybrid else ""
            coeffs.append(f"pair_coeff {i} {j} {sub}pair.table {pe.table_keyword}")
            written = True
        if fit.parallel is not None or fit.perpendicular is not None:
            sub = f"{friction_style} " if hybrid else ""
            if friction_style == "dpd/tstat":
                coeffs.append(f"pair_coeff {i} {j} {sub}{_fmt(pe.gamma)} {_fmt(pe.cutoff)}")
            else:
                coeffs.append(
                    f"pair_coeff {i} {j} {sub}{_fmt(pe.gamma)} {_fmt(pe.gamma_perp)} "
                    f"{_fmt(pe.s)} {_fmt(pe.s_perp)} {_fmt(pe.cutoff)}"
                )
            written = True
        if not written:
            coeffs.append(f"pair_coeff {i} {j} none" if hybrid else f"pair_coeff {i} {j}")
        if fit.parallel is not None or fit.perpendicular is not None:
            par, perp = fit.parallel, fit.perpendicular
            note = []
            if par is not None:
                note.append(
                    f"gamma_par(r) = {par.gamma:.6g} (1-r/rc)^{par.exponent:.6g} amu/ps, "
                    f"rms {par.rms_error:.3g} amu/ps, rel {par.relative_error:.3g}"
                )
            if perp is not None:
                note.append(
                    f"gamma_perp(r) = {perp.gamma:.6g} (1-r/rc)^{perp.exponent:.6g} amu/ps, "
                    f"rms {perp.rms_error:.3g} amu/ps, rel {perp.relative_error:.3g}"
                )
            coeffs.append(f"# {pe.pair} friction fit: " + "; ".join(note))

    bond_lines: list[str] = []
    if molecular:
        multi = len(bond_kinds) > 1
        names = {"harmonic": "harmonic", "fene": "fene", "table": f"table linear {table_points}"}
        if multi:
            bond_lines.append("bond_style hybrid " + " ".join(names[k] for k in bond_kinds))
        else:
            bond_lines.append(f"bond_style {names[bond_kinds[0]]}")
        for i, b in enumerate(model.bond_types):
            sub = f"{b.kind} " if multi else ""
            if b.kind == "harmonic":
                args = f"{_fmt(0.5 * b.k * u.bond_stiffness)} {_fmt(b.r0 * u.length)}"
            elif b.kind == "fene":
                args = f"{_fmt(b.k * u.bond_stiffness)} {_fmt(b.r0 * u.length)} 0.0 0.0"
            else:
                args = f"bond.table {_keyword('BOND_', b.name)}"
            bond_lines.append(f"bond_coeff {i + 1} {sub}{args}  # {b.name}: {b.kind}")
        bond_lines.append("special_bonds lj/coul 1.0 1.0 1.0  # bonded pairs keep pair forces")

    type_pairs = " ".join(f"{a} {b}" for a in range(1, n_types + 1) for b in range(a, n_types + 1))
    n_samples = max(1, int(steps) // int(sample_interval))
    rdf_freq = n_samples * int(sample_interval)
    script = [
        f"# mzdpd {__version__}: CG model exported to LAMMPS",
        f"# {u.description}",
        f"# state: {state_source}",
        f"# kT = {kT:.10g} kJ/mol -> T = {T_l:.10g}; dt = {dt:.10g} ps -> {dt * u.time:.10g}",
        f"# model provenance: {json.dumps(model.provenance, sort_keys=True, default=str)[:300]}",
        f"units {u.name}",
        f"atom_style {'bond' if molecular else 'atomic'}",
        "boundary p p p",
        "newton on",
        "comm_modify vel yes  # the DPD thermostat needs ghost-atom velocities",
        "read_data data.mzdpd",
        *bond_lines,
        f"pair_style {pair_style}",
        *coeffs,
        f"neighbor {_fmt(skin)} bin",
        "neigh_modify every 1 delay 0 check yes",
        f"timestep {_fmt(dt * u.time)}",
        "fix integrate all nve  # velocity Verlet: mzdpd integrator 'vv' with lambda = 1/2",
        "thermo_style custom step time temp press pe ke etotal",
        f"thermo {int(thermo_interval)}",
        "thermo_modify norm no flush yes",
        f"fix thermo_out all ave/time {int(thermo_interval)} 1 {int(thermo_interval)} "
        "c_thermo_temp c_thermo_press c_thermo_pe file thermo.dat",
        f"compute rdf all rdf {int(rdf_bins)} {type_pairs}",
        f"fix rdf_out all ave/time {int(sample_interval)} {n_samples} {rdf_freq} c_rdf[*] "
        "file rdf.dat mode vector",
        "compute msd all msd",
        f"fix msd_out all ave/time {int(sample_interval)} 1 {int(sample_interval)} c_msd[4] "
        "file msd.dat",
        f"dump traj all custom {int(sample_interval)} traj.lammpstrj id type xu yu zu vx vy vz",
        "dump_modify traj sort id format float %.10g",
        f"run {int(steps)}",
    ]
    input_script = out / "in.mzdpd"
    _write_text(input_script, "\n".join(script) + "\n")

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
        friction_style=friction_style,
        friction_fits=fits,
        pairs=tuple(pair_rows),
        n_atoms=n,
        n_bonds=int(state.bonds.shape[0]),
        box=(float(box[0]), float(box[1]), float(box[2])),
        kT=float(kT),
        dt=float(dt),
        steps=int(steps),
        thermo_interval=int(thermo_interval),
        sample_interval=int(sample_interval),
        seed=lseed,
        state_source=state_source,
    )
    summary = {
        "mzdpd_version": __version__,
        "units": asdict(u),
        "pair_style": pair_style,
        "friction_style": friction_style,
        "pairs": [asdict(p) for p in pair_rows],
        "friction_fit": result.fit_errors(),
        "n_atoms": n,
        "n_bonds": result.n_bonds,
        "box_nm": list(result.box),
        "kT_kJ_per_mol": kT,
        "dt_ps": dt,
        "steps": int(steps),
        "seed_lammps": lseed,
        "state": state_source,
        "model_provenance": model.provenance,
    }
    _write_text(result.summary_file, json.dumps(summary, indent=2, default=str) + "\n")
    return result


def _write_text(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text)


# --------------------------------------------------------------------------------------------
# Running LAMMPS (the PyPI ``lammps`` wheel)


def _lammps_package_dir() -> Path | None:
    import importlib.util

    spec = importlib.util.find_spec("lammps")
    if spec is None or spec.origin is None:
        return None
    return Path(spec.origin).parent


def lammps_executable() -> Path | None:
    """The ``lmp`` binary of the installed ``lammps`` wheel, else ``lmp`` on PATH, else None."""
    pkg = _lammps_package_dir()
    if pkg is not None and (pkg / "lmp").is_file():
        return pkg / "lmp"
    found = shutil.which("lmp")
    return Path(found) if found else None


def _mpirun() -> str | None:
    local = Path(sys.prefix) / "bin" / "mpirun"
    if local.is_file():
        return str(local)
    return shutil.which("mpirun")


def _lammps_env() -> dict[str, str]:
    """Environment for the wheel's binary: the MPI library of the ``mpich`` wheel (installed
    with ``lammps[mpi]`` into ``<prefix>/lib``) on the loader path, one OpenMP thread."""
    env = dict(os.environ)
    lib = str(Path(sys.prefix) / "lib")
    env["LD_LIBRARY_PATH"] = lib + (
        os.pathsep + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else ""
    )
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def open_lammps_library(cmdargs: Sequence[str] = ("-log", "none", "-screen", "none")):
    """A ``lammps.lammps`` instance of the wheel in this process (one MPI rank).

    The wheel's ``liblammps.so`` links ``libmpi.so.12``, which the ``mpich`` wheel puts into
    ``<prefix>/lib``, off the loader path: it is loaded first (RTLD_GLOBAL) so that LAMMPS
    finds it. Raises ``OSError`` if LAMMPS cannot be loaded.
    """
    for name in ("libmpi.so.12", "libmpi.so"):
        lib = Path(sys.prefix) / "lib" / name
        if lib.is_file():
            ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
            break
    from lammps import lammps

    return lammps(cmdargs=list(cmdargs))


@dataclass(frozen=True)
class LammpsRun:
    """A finished LAMMPS run: command, ranks, wall time (s) and its log."""

    command: tuple[str, ...]
    n_ranks: int
    wall_time: float
    log_file: Path


def run_lammps(
    export: LammpsExport, *, n_ranks: int = 1, timeout: float | None = None
) -> LammpsRun:
    """Run an export with the wheel's ``lmp`` binary (under ``mpirun -np n_ranks`` if > 1) in
    its directory. Raises :class:`ExportError` with the end of the log if LAMMPS fails."""
    if lammps_executable() is None:
        raise ExportError("no LAMMPS binary: pip install 'lammps[mpi]' (or put lmp on PATH)")
    if n_ranks > 1 and _mpirun() is None:
        raise ExportError(f"n_ranks = {n_ranks} needs mpirun, which is not installed")
    cmd = export.command(n_ranks)
    log = export.directory / "log.lammps"
    started = time.perf_counter()
    proc = subprocess.run(
        cmd,
        cwd=export.directory,
        env=_lammps_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        tail = ""
        if log.is_file():
            tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
        raise ExportError(
            f"LAMMPS failed (exit {proc.returncode}) in {export.directory}: "
            f"{(proc.stderr or proc.stdout)[-2000:]}\n{tail}"
        )
    return LammpsRun(command=tuple(cmd), n_ranks=n_ranks, wall_time=wall, log_file=log)


# --------------------------------------------------------------------------------------------
# Reading LAMMPS output back (in mzdpd units)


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
