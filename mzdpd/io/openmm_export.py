"""Export a :class:`~mzdpd.model.cgmodel.CGModel` to OpenMM (issue #7, DESIGN §2, §6).

:func:`export_openmm` writes, next to each other (``FILE.xml`` is the path given)::

    FILE.xml             the serialized System (openmm.XmlSerializer): masses, box,
                         conservative pair forces, bonds
    FILE.integrator.xml  the serialized openmm.DPDIntegrator: temperature, Δt, seed,
                         particle types, friction and cutoff of every type pair
    FILE.virial.xml      a second System whose potential "energy" is the virial
                         W = Σ_pairs r f(r) + Σ_bonds r f_b(r) (kJ/mol), for the pressure
    FILE.state.xml       the initial openmm.State: positions, velocities (nm, nm/ps), box
    FILE.json            metadata: bead types, masses, pairs, kT, friction fits, provenance
    run_openmm.py        a script that loads these, runs them with DPDIntegrator and writes
                         thermo (kT, pressure), RDF and MSD to an npz (needs only openmm, numpy)

Conservative pair forces
------------------------
The built-in engine takes per pair a linear force table f_k on r_k = k Δ (Δ = r_c/(n − 1)) and the
energy U(r) = ∫_r^{r_c} f(s) ds, exact for the linear force (:meth:`CGModel.tabulate`). The
export is one ``CustomNonbondedForce`` (periodic cutoff = the largest pair cutoff, no switch, no
long-range correction, no exclusions: the engine has none either) with the energy

    E = Σ_{i<j} [1 − step(r − r_c(t_i, t_j))] · U(r, p(t_i, t_j))

where ``t`` is the per-particle parameter ``type`` (the bead type index), ``p(a, b)`` a
``Discrete2DFunction`` giving the pair row and ``r_c(a, b)`` one giving the pair's own cutoff,
so every pair keeps its cutoff however asymmetric. ``U(r, p)`` is a ``Continuous2DFunction``
over (r, p) whose row p holds U_p on a uniform grid x_j = −m h + j h, h = r_max/(table_points − 1),
reaching m = 20 nodes beyond 0 and the largest cutoff, with U continued past [0, r_c] by the
engine's first and last force segment (linear f, quadratic U). On an integer p the bicubic
surface is exactly the natural cubic spline of row p, and OpenMM differentiates that spline, so
the force is −dU/dr of a C² interpolant of the engine's energy: the padding keeps the natural
end conditions 20 nodes away (their error decays by 2 − √3 per node), and the step cuts the
force to zero at r_c exactly, as the engine does. A model with one pair uses a
``Continuous1DFunction`` U(r). :attr:`OpenMMExport.force_table_error` is the largest
|−dU_spline/dr − f_engine| over a fine grid in [0, r_c) of each pair (kJ mol⁻¹ nm⁻¹), from the
same natural spline (scipy), so the export checks itself.

Bonds
-----
``CustomBondForce`` terms with periodic minimum images (as the engine's bonds):
harmonic U = ½ k (r − r0)², FENE U = −½ k R0² ln(1 − (r/R0)²), and for a tabulated bond type a
two-particle ``CustomCompoundBondForce`` (CustomBondForce takes no tables) with a
``Continuous1DFunction`` of the engine's energy table on [0, r_max] (padded as above; the engine
stops at r ≥ r_max, OpenMM's table continues the last segment for 20 nodes and is zero beyond).

Friction (openmm.DPDIntegrator)
-------------------------------
OpenMM's DPD (theory guide; ReferenceDPDDynamics / common dpd.cc) updates, for each pair within
its type-pair cutoff r_c after a half drift, the relative velocity along e exactly:

    (e·v_ij)' = α (e·v_ij) + sqrt(k_BT/μ (1 − α²)) ξ,   α = exp(−2 f ω(r)² Δt),  ω = 1 − r/r_c

with μ = m_i m_j/(m_i + m_j) and f the type pair's "friction" (ps⁻¹). The engine's exact pair
update (``shardlow``) decays the same relative velocity by exp(−γ∥(r) Δt/μ), so OpenMM is the
radial friction γ∥(r) = 2 μ f (1 − r/r_c)² (amu/ps), a fixed weight exponent s = 2 and no
transverse friction. The model's γ∥(r) on the engine's grid is fitted to γ₀ (1 − r/r_c)² by
:func:`mzdpd.model.friction_fit.fit_weight_form` (``exponent=2``) and exported as
f = γ₀/(2μ); the fit errors (RMS, amu/ps, and relative L1) are returned per pair.

γ⊥(r) **cannot be exported**: DPDIntegrator has no transverse friction. A model with a nonzero
γ⊥ is exported without it, with an :class:`OpenMMExportWarning` naming the pairs and their γ⊥
(weight-form fit, for the size), and :attr:`OpenMMExport.unexported_perpendicular` lists them; it
changes the dynamics (less friction: larger diffusion, lower viscosity) but not the structure or
the pressure. ``strict=True`` makes it an error instead.

Initial state
-------------
``state`` (an engine :class:`~mzdpd.dpd.engine.State`, with bonds if the model has bond types,
or the path of a CG H5MD file whose last frame is taken: H5MD carries no bonds),
or an ideal-gas start :meth:`State.random` of ``n_beads`` beads at ``density`` (nm⁻³) or in
``box`` (nm) with velocities at ``kT``; a random start is energy-minimised by the script before
the run (``minimize`` in the metadata) because tabulated cores can overlap.

Units are OpenMM's, as mzdpd's (DESIGN §1): nm, ps, amu, kJ/mol, K = kT/k_B.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd import __version__
from mzdpd.errors import ExportError
from mzdpd.io.atomic import atomic_write_text
from mzdpd.model.cgmodel import CGModel
from mzdpd.model.friction_fit import fit_weight_form
from mzdpd.units import kT_to_kelvin

__all__ = [
    "OPENMM_FRICTION_EXPONENT",
    "OpenMMExport",
    "OpenMMExportError",
    "OpenMMExportWarning",
    "PairFrictionExport",
    "UnexportedFriction",
    "export_openmm",
]

#: the exponent s of OpenMM DPDIntegrator's friction weight ω(r)^s, ω = 1 − r/r_c (fixed)
OPENMM_FRICTION_EXPONENT = 2.0
#: table nodes added beyond each end of a table, so the spline's natural end conditions act far
#: from the range the engine uses (their error falls by 2 − √3 ≈ 0.27 per node)
TABLE_PADDING = 20
#: force group of the conservative pair force and of the bonds in the System
PAIR_GROUP, BOND_GROUP = 0, 1


class OpenMMExportError(ExportError):
    """The model (or state) cannot be exported to OpenMM; the message names what and why."""


class OpenMMExportWarning(UserWarning):
    """Part of the model is not exported (e.g. the transverse friction γ⊥)."""


@dataclass(frozen=True)
class PairFrictionExport:
    """The radial friction of one type pair as DPDIntegrator takes it.

    γ_fit(r) = ``gamma0`` (1 − r/r_c)² (amu/ps) fitted to the model's γ∥(r);
    ``openmm_friction`` f = γ₀/(2μ) (ps⁻¹) with μ the pair's reduced mass (amu);
    ``rms_error`` (amu/ps) and ``relative_error`` (∫|γ_fit − γ| dr / ∫|γ| dr) of the fit.
    """

    pair: str
    type_a: int
    type_b: int
    cutoff: float
    reduced_mass: float
    gamma0: float
    openmm_friction: float
    rms_error: float
    relative_error: float
    exponent: float = OPENMM_FRICTION_EXPONENT


@dataclass(frozen=True)
class UnexportedFriction:
    """A transverse friction γ⊥(r) left out of the export: its weight-form fit (free exponent)
    γ⊥ ≈ ``gamma0`` (1 − r/r_c)^``exponent`` (amu/ps) and its mean over [0, r_c] (amu/ps)."""

    pair: str
    gamma0: float
    exponent: float
    mean: float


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
        }


# --------------------------------------------------------------------------------------------
# Tables


def _segment_energy(r: np.ndarray, f: np.ndarray, u: np.ndarray, spacing: float) -> np.ndarray:
    """U(r) of a linear force table f_k on r_k = k Δ with U_k = u_k, continued beyond both ends
    by the first and last segment: U = u_k − (f_k s + (f_{k+1} − f_k) s²/(2Δ)), s = r − r_k."""
    n = f.shape[0]
    k = np.clip(np.floor(r / spacing).astype(np.int64), 0, n - 2)
    s = r - k * spacing
    return u[k] - (f[k] * s + (f[k + 1] - f[k]) * s * s / (2.0 * spacing))


def _segment_force(r: np.ndarray, f: np.ndarray, spacing: float) -> np.ndarray:
    n = f.shape[0]
    k = np.clip(np.floor(r / spacing).astype(np.int64), 0, n - 2)
    s = r - k * spacing
    return f[k] + (f[k + 1] - f[k]) * s / spacing


@dataclass(frozen=True)
class _PairTables:
    x0: float  # first node, nm (negative: padding)
    h: float  # node spacing, nm
    energy: np.ndarray  # (n_pairs, n_nodes) kJ/mol
    virial: np.ndarray  # (n_pairs, n_nodes) r f(r), kJ/mol
    force_error: dict[str, float]
    energy_error: dict[str, float]


def _pair_tables(model: CGModel, table_points: int, engine_points: int) -> _PairTables:
    from scipy.interpolate import CubicSpline

    t = model.tabulate(engine_points)
    h = model.max_cutoff / (table_points - 1)
    x = (np.arange(table_points + 2 * TABLE_PADDING) - TABLE_PADDING) * h
    energy = np.zeros((len(model.pairs), x.size))
    virial = np.zeros_like(energy)
    force_error: dict[str, float] = {}
    energy_error: dict[str, float] = {}
    for row, p in enumerate(model.pairs):
        f = t.force[row, :engine_points]
        u = t.energy[row, :engine_points]
        spacing = p.cutoff / (engine_points - 1)
        if not np.any(f != 0.0):
            force_error[p.name] = 0.0
            energy_error[p.name] = 0.0
            continue
        energy[row] = _segment_energy(x, f, u, spacing)
        virial[row] = x * _segment_force(x, f, spacing)
        # the natural spline OpenMM builds from these nodes, checked against the engine's f, U
        spline = CubicSpline(x, energy[row], bc_type="natural")
        r = np.linspace(0.0, p.cutoff, 8 * engine_points, endpoint=False)
        force_error[p.name] = float(np.max(np.abs(-spline(r, 1) - _segment_force(r, f, spacing))))
        energy_error[p.name] = float(np.max(np.abs(spline(r) - _segment_energy(r, f, u, spacing))))
    return _PairTables(float(x[0]), h, energy, virial, force_error, energy_error)


# --------------------------------------------------------------------------------------------
# OpenMM objects


def _import_openmm() -> Any:
    try:
        import openmm
    except ImportError as exc:  # pragma: no cover - openmm is a dependency of the dev install
        raise OpenMMExportError(
            f"export --to openmm needs the openmm package ({exc}); install openmm >= 8.2"
        ) from None
    if not hasattr(openmm, "DPDIntegrator"):
        raise OpenMMExportError(
            f"openmm {openmm.__version__} has no DPDIntegrator: install openmm >= 8.2"
        )
    return openmm


def _pair_force(openmm: Any, model: CGModel, tables: _PairTables, values: np.ndarray, name: str):
    """CustomNonbondedForce E = Σ (1 − step(r − r_c(a,b))) T(r, p(a,b)) for a table T."""
    n_types = len(model.bead_types)
    n_nodes = values.shape[1]
    x_max = tables.x0 + (n_nodes - 1) * tables.h
    if len(model.pairs) == 1:
        rc = model.pairs[0].cutoff
        expression = f"(1 - step(r - {rc!r})) * {name}(r)"
        function = openmm.Continuous1DFunction(values[0].tolist(), tables.x0, x_max)
    else:
        expression = (
            f"(1 - step(r - rc)) * {name}(r, pid); "
            "pid = pair_row(type1, type2); rc = pair_cutoff(type1, type2)"
        )
        function = openmm.Continuous2DFunction(
            n_nodes,
            len(model.pairs),
            values.ravel().tolist(),  # row-major (p, x): index = x + n_nodes * p
            tables.x0,
            x_max,
            0.0,
            float(len(model.pairs) - 1),
        )
    force = openmm.CustomNonbondedForce(expression)
    force.addTabulatedFunction(name, function)
    if len(model.pairs) > 1:
        row = np.empty((n_types, n_types))
        cut = np.empty((n_types, n_types))
        for k, p in enumerate(model.pairs):
            a, b = model.type_index(p.type_a), model.type_index(p.type_b)
            row[a, b] = row[b, a] = k
            cut[a, b] = cut[b, a] = p.cutoff
        # Discrete2DFunction index = a + n_types * b (symmetric anyway)
        force.addTabulatedFunction(
            "pair_row", openmm.Discrete2DFunction(n_types, n_types, row.T.ravel().tolist())
        )
        force.addTabulatedFunction(
            "pair_cutoff", openmm.Discrete2DFunction(n_types, n_types, cut.T.ravel().tolist())
        )
    force.addPerParticleParameter("type")
    force.setNonbondedMethod(openmm.CustomNonbondedForce.CutoffPeriodic)
    force.setCutoffDistance(model.max_cutoff)
    force.setUseSwitchingFunction(False)
    force.setUseLongRangeCorrection(False)
    force.setName(f"mzdpd pair {name}")
    return force


_BOND_ENERGY = {
    "harmonic": "0.5*k*(r-r0)^2",
    "fene": "-0.5*k*r0^2*log(1-(r/r0)^2)",
}
# r f(r) with f = −dU/dr: the bond's share of the virial W
_BOND_VIRIAL = {
    "harmonic": "-k*(r-r0)*r",
    "fene": "-k*r^2/(1-(r/r0)^2)",
}


def _bond_forces(openmm: Any, model: CGModel, state: Any, engine_points: int, virial: bool):
    """CustomBondForce terms of the state's bonds: one per analytic kind, one per table type."""
    if state.bonds.shape[0] == 0:
        return []
    bt = model.tabulate_bonds(engine_points)
    forces: dict[str, Any] = {}
    for index, (i, j) in enumerate(state.bonds):
        b = model.bond_types[int(state.bond_types[index])]
        key = b.kind if b.kind != "table" else f"table:{b.name}"
        if key not in forces:
            if b.kind == "table":
                row = int(bt.params[int(state.bond_types[index]), 1])
                r_max = float(bt.params[int(state.bond_types[index]), 0])
                f = bt.force[row, :engine_points]
                u = bt.energy[row, :engine_points]
                spacing = r_max / (engine_points - 1)
                x = (np.arange(engine_points + 2 * TABLE_PADDING) - TABLE_PADDING) * spacing
                values = (
                    x * _segment_force(x, f, spacing)
                    if virial
                    else _segment_energy(x, f, u, spacing)
                )
                # CustomBondForce takes no tabulated functions: a two-particle compound bond
                force = openmm.CustomCompoundBondForce(2, "bond_table(distance(p1, p2))")
                force.addTabulatedFunction(
                    "bond_table", openmm.Continuous1DFunction(values.tolist(), x[0], x[-1])
                )
            else:
                force = openmm.CustomBondForce((_BOND_VIRIAL if virial else _BOND_ENERGY)[b.kind])
                force.addPerBondParameter("k")
                force.addPerBondParameter("r0")
            force.setUsesPeriodicBoundaryConditions(True)
            force.setForceGroup(BOND_GROUP)
            force.setName(f"mzdpd bond {key}")
            forces[key] = force
        if b.kind == "table":
            forces[key].addBond([int(i), int(j)], [])
        else:
            forces[key].addBond(int(i), int(j), [b.k, b.r0])
    return list(forces.values())


def _system(
    openmm: Any, model: CGModel, state: Any, tables: _PairTables, engine_points: int, virial: bool
):
    system = openmm.System()
    box = state.box
    system.setDefaultPeriodicBoxVectors(
        openmm.Vec3(box[0], 0, 0), openmm.Vec3(0, box[1], 0), openmm.Vec3(0, 0, box[2])
    )
    masses = np.asarray(model.masses)[state.types]
    for m in masses:
        system.addParticle(float(m))
    if np.any(tables.energy != 0.0):
        values = tables.virial if virial else tables.energy
        force = _pair_force(openmm, model, tables, values, "virial" if virial else "energy")
        force.setForceGroup(PAIR_GROUP)
        for t in state.types:
            force.addParticle([float(t)])
        system.addForce(force)
    for force in _bond_forces(openmm, model, state, engine_points, virial):
        system.addForce(force)
    return system


# --------------------------------------------------------------------------------------------
# Export


def _initial_state(model: CGModel, state, n_beads, density, box, kT: float, seed: int):
    from mzdpd.dpd.engine import State

    if isinstance(state, str | Path):
        # a CG H5MD trajectory: its last frame (positions, velocities, box, species; no bonds)
        from mzdpd.io.lammps import state_from_h5md

        return state_from_h5md(state, model), False
    if state is not None:
        if not isinstance(state, State):
            raise OpenMMExportError(
                f"state must be an mzdpd.dpd.engine.State or a CG H5MD file, got {type(state)}"
            )
        return state, False
    if n_beads is None:
        raise OpenMMExportError(
            "export --to openmm needs an initial state: give state=, or n_beads with density "
            "(nm^-3) or box (nm)"
        )
    n_types = len(model.bead_types)
    if isinstance(n_beads, int | np.integer):
        n = int(n_beads)
        counts = [n // n_types + (1 if t < n % n_types else 0) for t in range(n_types)]
    else:
        counts = [int(c) for c in n_beads]
        if len(counts) != n_types:
            raise OpenMMExportError(
                f"n_beads gives {len(counts)} counts for {n_types} bead types {model.bead_types}"
            )
    total = sum(counts)
    if total < 2 or min(counts) < 0:
        raise OpenMMExportError(f"n_beads = {n_beads}: need at least 2 beads, none negative")
    if (density is None) == (box is None):
        raise OpenMMExportError("give exactly one of density (beads/nm^3) and box (nm)")
    if density is not None:
        if not (math.isfinite(density) and density > 0.0):
            raise OpenMMExportError(f"density = {density} beads/nm^3 must be > 0")
        box = (total / float(density)) ** (1.0 / 3.0)
    return State.random(model, counts, box, kT, seed), True


def _check(model: CGModel, state, kT: float, dt: float, table_points: int) -> None:
    if not (math.isfinite(kT) and kT > 0.0):
        raise OpenMMExportError(f"kT = {kT} kJ/mol: DPDIntegrator needs a temperature > 0")
    if not (math.isfinite(dt) and dt > 0.0):
        raise OpenMMExportError(f"dt = {dt} ps must be finite and > 0")
    if table_points < 100:
        raise OpenMMExportError(f"table_points = {table_points}: use at least 100")
    if state.types.max() >= len(model.bead_types):
        raise OpenMMExportError(
            f"state has bead type index {state.types.max()}, the model only "
            f"{len(model.bead_types)} types {model.bead_types}"
        )
    if model.max_cutoff >= 0.5 * float(state.box.min()):
        raise OpenMMExportError(
            f"the largest pair cutoff {model.max_cutoff:g} nm must be below half the smallest "
            f"box edge ({0.5 * state.box.min():g} nm): OpenMM's periodic cutoff (and the "
            "engine) need it; use more beads or a larger box"
        )
    if model.bond_types and state.bonds.shape[0] == 0:
        names = [b.name for b in model.bond_types]
        raise OpenMMExportError(
            f"the model has bond types {names} but the state has no bonds: give state= an "
            "engine State with the molecules' bonds (a random start is a fluid of free beads, "
            "and an H5MD frame carries no bonds)"
        )
    if state.bonds.shape[0]:
        if state.bond_types.max() >= len(model.bond_types):
            raise OpenMMExportError(
                f"state bond type index {state.bond_types.max()} is not defined: the model has "
                f"{len(model.bond_types)} bond types"
            )
        d = state.positions[state.bonds[:, 0]] - state.positions[state.bonds[:, 1]]
        d -= state.box * np.round(d / state.box)
        r = np.sqrt((d * d).sum(1))
        for kind_index, b in enumerate(model.bond_types):
            limit = b.r0 if b.kind == "fene" else (b.r[-1] if b.kind == "table" else np.inf)
            bad = (state.bond_types == kind_index) & (r >= limit)
            if np.any(bad):
                k = int(np.flatnonzero(bad)[0])
                i, j = state.bonds[k]
                raise OpenMMExportError(
                    f"bond {k} ({i}-{j}) of type {b.name} is {r[k]:.4g} nm long, at or beyond its "
                    f"maximum extension {limit:.4g} nm: the exported energy would be undefined"
                )


def _frictions(model: CGModel, engine_points: int, strict: bool):
    t = model.tabulate(engine_points)
    exported = []
    lost = []
    for row, p in enumerate(model.pairs):
        a, b = model.type_index(p.type_a), model.type_index(p.type_b)
        ma, mb = model.masses[a], model.masses[b]
        mu = ma * mb / (ma + mb)
        r = np.linspace(0.0, p.cutoff, engine_points)
        if t.friction_parallel is not None and np.any(t.friction_parallel[row, :engine_points]):
            fit = fit_weight_form(
                r,
                t.friction_parallel[row, :engine_points],
                p.cutoff,
                exponent=OPENMM_FRICTION_EXPONENT,
            )
            exported.append(
                PairFrictionExport(
                    pair=p.name,
                    type_a=a,
                    type_b=b,
                    cutoff=p.cutoff,
                    reduced_mass=mu,
                    gamma0=fit.gamma,
                    openmm_friction=fit.gamma / (2.0 * mu),
                    rms_error=fit.rms_error,
                    relative_error=fit.relative_error,
                )
            )
        else:
            exported.append(PairFrictionExport(p.name, a, b, p.cutoff, mu, 0.0, 0.0, 0.0, 0.0))
        perp = t.friction_perpendicular
        if perp is not None and np.any(perp[row, :engine_points] > 0.0):
            g = perp[row, :engine_points]
            fit = fit_weight_form(r, g, p.cutoff)
            lost.append(
                UnexportedFriction(
                    p.name, fit.gamma, fit.exponent, float(np.trapezoid(g, r) / p.cutoff)
                )
            )
    if lost:
        text = "; ".join(
            f"{u.pair}: gamma_perp ~ {u.gamma0:.4g} (1 - r/rc)^{u.exponent:.3g} amu/ps "
            f"(mean {u.mean:.4g})"
            for u in lost
        )
        message = (
            "OpenMM's DPDIntegrator has only a radial friction: the transverse friction "
            f"gamma_perp(r) of {len(lost)} pair(s) is NOT exported ({text}); the OpenMM run "
            "keeps the structure and pressure but its dynamics (diffusion, viscosity) lack "
            "that friction"
        )
        if strict:
            raise OpenMMExportError(message + " (strict=True)")
        warnings.warn(message, OpenMMExportWarning, stacklevel=3)
    return tuple(exported), tuple(lost)


def _openmm_seed(seed: int) -> int:
    # OpenMM takes a C int; 0 would mean "pick a new seed", so map every seed to [1, 2^31 − 1)
    return int(seed) % (2**31 - 2) + 1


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
) -> OpenMMExport:
    """Write ``model`` as an OpenMM System + DPDIntegrator + initial State + run script.

    ``path`` is the System file (``FILE.xml``); the other files go next to it (module
    docstring). ``kT`` (kJ/mol) sets the DPDIntegrator's temperature kT/k_B (K), ``dt`` (ps) its
    step, ``seed`` its random seed (mapped to [1, 2³¹ − 1)) and the random start's.
    ``table_points``: nodes of the OpenMM tables over [0, largest cutoff];
    ``engine_table_points``: the engine's table resolution that is reproduced.
    ``strict``: a γ⊥ that cannot be exported is an error, not a warning.
    ``max_friction_error``: raise when a pair's γ∥ fit has a larger relative L1 error.
    Raises :class:`OpenMMExportError` naming what cannot be exported.
    """
    openmm = _import_openmm()
    path = Path(path)
    if path.suffix != ".xml":
        raise OpenMMExportError(f"{path}: the OpenMM System file must end in .xml")
    state, random_start = _initial_state(model, state, n_beads, density, box, kT, seed)
    _check(model, state, kT, dt, int(table_points))
    friction, lost = _frictions(model, engine_table_points, strict)
    if max_friction_error is not None:
        for f in friction:
            if f.relative_error > max_friction_error:
                raise OpenMMExportError(
                    f"pair {f.pair}: gamma_par(r) is {100 * f.relative_error:.3g} % (L1) away from "
                    f"OpenMM's form gamma0 (1 - r/rc)^2, above max_friction_error = "
                    f"{max_friction_error:g}; the OpenMM friction would be wrong"
                )
    tables = _pair_tables(model, int(table_points), int(engine_table_points))
    temperature = kT_to_kelvin(kT)

    system = _system(openmm, model, state, tables, engine_table_points, virial=False)
    virial_system = _system(openmm, model, state, tables, engine_table_points, virial=True)

    default_cutoff = model.max_cutoff
    integrator = openmm.DPDIntegrator(temperature, 0.0, default_cutoff, dt)
    for i, t in enumerate(state.types):
        integrator.setParticleType(i, int(t))
    for f in friction:
        integrator.addTypePair(f.type_a, f.type_b, f.openmm_friction, f.cutoff)
    integrator.setRandomNumberSeed(_openmm_seed(seed))

    # the initial State, through a throw-away Reference context (serialize needs a Context)
    ctx = openmm.Context(
        system, openmm.VerletIntegrator(dt), openmm.Platform.getPlatformByName("Reference")
    )
    ctx.setPeriodicBoxVectors(*system.getDefaultPeriodicBoxVectors())
    ctx.setPositions(state.positions)
    ctx.setVelocities(state.velocities)
    ctx.setTime(state.time)
    omm_state = ctx.getState(getPositions=True, getVelocities=True)
    del ctx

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
    )
    metadata = {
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
        "kT": float(kT),
        "temperature": temperature,
        "dt": float(dt),
        "seed": int(seed),
        "openmm_seed": _openmm_seed(seed),
        "minimize": bool(random_start),
        "max_cutoff": model.max_cutoff,
        "friction_model": "openmm.DPDIntegrator: gamma_par(r) = 2 mu f (1 - r/rc)^2 per type "
        "pair, f in ps-1, mu the reduced mass; no gamma_perp",
        "units": {
            "length": "nm",
            "time": "ps",
            "mass": "amu",
            "energy": "kJ/mol",
            "pressure": "kJ mol-1 nm-3",
            "friction": "amu ps-1 (openmm: ps-1)",
        },
        "export": result.as_dict(),
        "model_provenance": model.provenance,
    }
    atomic_write_text(files["metadata"], json.dumps(metadata, indent=2, default=str) + "\n")
    atomic_write_text(
        files["script"], _SCRIPT.replace("@SYSTEM@", path.name).replace("@VERSION@", __version__)
    )
    return result


# --------------------------------------------------------------------------------------------
# The run script (standalone: openmm and numpy only)

_SCRIPT = r'''#!/usr/bin/env python
"""Run an mzdpd model exported to OpenMM (written by mzdpd @VERSION@, mzdpd.io.openmm_export).

Loads SYSTEM.xml, SYSTEM.integrator.xml (openmm.DPDIntegrator), SYSTEM.state.xml and
SYSTEM.virial.xml, runs --equilibration then --steps steps and samples every --interval steps:

    time (ps), kT = sum m v^2 / (3N - 3) (kJ/mol; DPD conserves momentum),
    potential energy (kJ/mol),
    pressure P = (sum m v^2 + W) / (3V) (kJ mol-1 nm-3), W = sum_pairs r f(r) + bonds, the virial
        evaluated as the "energy" of the virial System,
    unwrapped positions (nm; with --save-positions),
    RDF g_ab(r) per bead-type pair (ideal-gas normalisation N_a N_b / V, pairs a <= b),
    MSD(t) (multiple time origins) and D = slope / 6 over 20-80 % of the lags (nm^2/ps).

Everything goes to --out (npz) and a JSON summary is printed. Units: nm, ps, amu, kJ/mol, K.
OpenMM's DPD is slow on the CPU platform and fast on GPUs (--platform CUDA|OpenCL|HIP).

    python run_openmm.py --steps 20000 --interval 20 --platform CPU --threads 1
"""

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import openmm

HERE = Path(__file__).resolve().parent
DEFAULT_SYSTEM = "@SYSTEM@"


def rdf_counts(pos, box, types, n_types, r_max, n_bins):
    """Histogram of pair distances (minimum image) per type pair (a <= b), (T, T, n_bins)."""
    counts = np.zeros((n_types, n_types, n_bins))
    n = pos.shape[0]
    for i in range(n - 1):
        d = pos[i + 1 :] - pos[i]
        d -= box * np.round(d / box)
        r = np.sqrt((d * d).sum(1))
        keep = r < r_max
        if not np.any(keep):
            continue
        a = types[i]
        b = types[i + 1 :][keep]
        k = (r[keep] / r_max * n_bins).astype(np.int64)
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        np.add.at(counts, (lo, hi, k), 1.0)
    return counts


class RingMSD:
    """MSD(k) = <|x(t0 + k) - x(t0)|^2> over every origin t0 and particle, lags k < n_lags,
    streamed over a ring buffer of the last n_lags frames (memory n_lags N 3 floats)."""

    def __init__(self, n, n_lags):
        self.ring = np.zeros((n_lags, n, 3))
        self.sums = np.zeros(n_lags)
        self.origins = np.zeros(n_lags)
        self.count = 0

    def add(self, x):
        n_lags = self.ring.shape[0]
        head = self.count % n_lags
        self.ring[head] = x
        valid = min(self.count + 1, n_lags)
        lags = np.arange(valid)
        d = x - self.ring[(head - lags) % n_lags]
        self.sums[:valid] += (d * d).sum(-1).mean(-1)
        self.origins[:valid] += 1
        self.count += 1

    def curve(self):
        valid = self.origins > 0
        return self.sums[valid] / self.origins[valid]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("system", nargs="?", default=str(HERE / DEFAULT_SYSTEM))
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--equilibration", type=int, default=1000)
    parser.add_argument("--interval", type=int, default=10, help="steps between samples")
    parser.add_argument("--platform", default="CPU")
    parser.add_argument("--threads", type=int, default=None, help="CPU platform threads")
    parser.add_argument("--rdf-bins", type=int, default=100)
    parser.add_argument("--rdf-interval", type=int, default=10, help="samples between RDF frames")
    parser.add_argument("--n-lags", type=int, default=200)
    parser.add_argument("--no-minimize", action="store_true")
    parser.add_argument(
        "--save-positions", action="store_true", help="store every sample's positions (N 3 each)"
    )
    parser.add_argument("--out", default=None, help="npz output (default SYSTEM.run.npz)")
    args = parser.parse_args()

    system_path = Path(args.system)
    stem = system_path.with_suffix("")
    meta = json.loads(Path(f"{stem}.json").read_text())
    ser = openmm.XmlSerializer
    system = ser.deserialize(system_path.read_text())
    virial_system = ser.deserialize(Path(f"{stem}.virial.xml").read_text())
    integrator = ser.deserialize(Path(f"{stem}.integrator.xml").read_text())
    state0 = ser.deserialize(Path(f"{stem}.state.xml").read_text())

    platform = openmm.Platform.getPlatformByName(args.platform)
    props = {}
    if args.platform == "CPU":
        threads = args.threads or int(os.environ.get("OPENMM_CPU_THREADS", "0") or 0)
        if threads:
            props["Threads"] = str(threads)
    context = openmm.Context(system, integrator, platform, props)
    context.setState(state0)
    vcontext = openmm.Context(
        virial_system, openmm.VerletIntegrator(integrator.getStepSize()), platform, props
    )

    n = system.getNumParticles()
    masses = np.array([system.getParticleMass(i)._value for i in range(n)])
    types = np.array([integrator.getParticleType(i) for i in range(n)], dtype=np.int64)
    n_types = len(meta["bead_types"])
    box = np.array([state0.getPeriodicBoxVectors()[k][k]._value for k in range(3)])
    volume = float(np.prod(box))
    r_max = min(0.5 * box.min(), 2.5 * meta["max_cutoff"])

    if meta.get("minimize") and not args.no_minimize:
        openmm.LocalEnergyMinimizer.minimize(context, 1.0, 2000)
        context.setVelocities(state0.getVelocities())

    started = time.perf_counter()
    integrator.step(args.equilibration)
    n_samples = args.steps // args.interval
    t = np.zeros(n_samples)
    kT = np.zeros(n_samples)
    pressure = np.zeros(n_samples)
    potential = np.zeros(n_samples)
    frames = np.zeros((n_samples if args.save_positions else 0, n, 3))
    ring = RingMSD(n, args.n_lags)
    counts = np.zeros((n_types, n_types, args.rdf_bins))
    n_rdf = 0
    for s in range(n_samples):
        integrator.step(args.interval)
        st = context.getState(getPositions=True, getVelocities=True, getEnergy=True)
        x = st.getPositions(asNumpy=True)._value
        v = st.getVelocities(asNumpy=True)._value
        mv2 = float((masses[:, None] * v * v).sum())
        vcontext.setPositions(x)
        w = vcontext.getState(getEnergy=True).getPotentialEnergy()._value
        t[s] = st.getTime()._value
        kT[s] = mv2 / (3 * n - 3)
        pressure[s] = (mv2 + w) / (3.0 * volume)
        potential[s] = st.getPotentialEnergy()._value
        ring.add(x)
        if args.save_positions:
            frames[s] = x
        if s % args.rdf_interval == 0:
            counts += rdf_counts(x, box, types, n_types, r_max, args.rdf_bins)
            n_rdf += 1
    wall = time.perf_counter() - started

    edges = np.linspace(0.0, r_max, args.rdf_bins + 1)
    shell = 4.0 * np.pi / 3.0 * (edges[1:] ** 3 - edges[:-1] ** 3)
    n_by_type = np.bincount(types, minlength=n_types).astype(float)
    pairs = np.outer(n_by_type, n_by_type)
    np.fill_diagonal(pairs, n_by_type * (n_by_type - 1) / 2)
    ideal = pairs[:, :, None] * shell / volume * max(n_rdf, 1)
    g = np.divide(counts, ideal, out=np.zeros_like(counts), where=ideal > 0)
    dt_sample = args.interval * integrator.getStepSize()
    msd = ring.curve()
    lag = np.arange(msd.size) * dt_sample
    lo, hi = int(0.2 * (msd.size - 1)), int(0.8 * (msd.size - 1))
    D = float(np.polyfit(lag[lo : hi + 1], msd[lo : hi + 1], 1)[0] / 6.0) if hi - lo >= 2 else None
    out = Path(args.out) if args.out else Path(f"{stem}.run.npz")
    np.savez(
        out, time=t, kT=kT, pressure=pressure, potential_energy=potential, positions=frames,
        box=box, types=types, rdf_r=0.5 * (edges[1:] + edges[:-1]), rdf_g=g, msd_lag=lag,
        msd=msd, wall_time=wall,
    )
    summary = {
        "platform": platform.getName(), "n_particles": n, "steps": args.steps,
        "wall_time_s": wall, "steps_per_s": (args.steps + args.equilibration) / wall,
        "kT": float(kT.mean()), "kT_target": meta["kT"], "pressure": float(pressure.mean()),
        "D": D, "out": str(out),
    }
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
'''
