"""The OpenMM Systems of an export: the conservative pair forces as one ``CustomNonbondedForce``
over tabulated energies, the bonds as ``CustomBondForce`` terms, and a second System whose
"energy" is the virial W = Σ r f(r) (:mod:`mzdpd.export.openmm` explains the tables)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mzdpd.export.errors import OpenMMExportError
from mzdpd.model.cgmodel import CGModel

__all__ = [
    "BOND_GROUP",
    "PAIR_GROUP",
    "TABLE_PADDING",
    "PairTables",
    "build_system",
    "import_openmm",
    "pair_tables",
]

#: table nodes added beyond each end of a table, so the spline's natural end conditions act far
#: from the range the engine uses (their error falls by 2 − √3 ≈ 0.27 per node)
TABLE_PADDING = 20
#: force group of the conservative pair force and of the bonds in the System
PAIR_GROUP, BOND_GROUP = 0, 1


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
class PairTables:
    """The OpenMM pair tables: nodes x_j = x0 + j h (nm), energy and virial rows per pair and
    the largest force and energy differences of their natural spline from the engine's."""

    x0: float  # first node, nm (negative: padding)
    h: float  # node spacing, nm
    energy: np.ndarray  # (n_pairs, n_nodes) kJ/mol
    virial: np.ndarray  # (n_pairs, n_nodes) r f(r), kJ/mol
    force_error: dict[str, float]
    energy_error: dict[str, float]


def pair_tables(model: CGModel, table_points: int, engine_points: int) -> PairTables:
    """Each pair's engine energy (and virial r f) on ``table_points`` nodes over [0, largest
    cutoff], padded by :data:`TABLE_PADDING` nodes beyond both ends."""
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
    return PairTables(float(x[0]), h, energy, virial, force_error, energy_error)


# --------------------------------------------------------------------------------------------
# OpenMM objects


def import_openmm() -> Any:
    """The openmm module, if it has DPDIntegrator (openmm >= 8.2)."""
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


def _pair_force(openmm: Any, model: CGModel, tables: PairTables, values: np.ndarray, name: str):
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


def build_system(
    openmm: Any, model: CGModel, state: Any, tables: PairTables, engine_points: int, virial: bool
):
    """A System of the state's particles (masses, box) with the pair forces and bonds:
    their energy, or with ``virial`` their virial W as the "energy"."""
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
