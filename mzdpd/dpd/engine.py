"""The built-in DPD engine (DESIGN §6): configure a :class:`DPDEngine`, then :meth:`~DPDEngine.run`.

Equations of motion, per pair within its cutoff (e = r_ij/r_ij, v_ij = v_i − v_j):

    F^C = f(r) e
    F^D = −γ∥(r) (e·v_ij) e − γ⊥(r) (1 − ee)·v_ij
    F^R = [√(2k_BTγ∥(r)) ee + √(2k_BTγ⊥(r)) (1 − ee)]·ξ_ij / √Δt

Integrators:

* ``vv`` — Groot–Warren velocity Verlet: the dissipative force sees the predicted velocity
  ṽ = v + λΔt F/m (λ = 0.5 is plain velocity Verlet with a lagged friction).
* ``shardlow`` — the dissipative–random part is advanced exactly, pair by pair, in a fixed
  sweep order (an Ornstein–Uhlenbeck update of each pair's relative velocity), then velocity
  Verlet advances the conservative part. Stable for any γΔt/m.
* ``nve`` — velocity Verlet with conservative (and bond) forces only.

Random numbers are counter based: ξ_ij at step s is hash(seed, s, min(i, j), max(i, j)), so a
run is bit-identical for any number of numba threads, and a rerun with the same seed is
bit-identical. Terms a model lacks are compiled out of the kernels.

Units: nm, ps, amu, kJ/mol; kT in kJ/mol, pressure in kJ mol⁻¹ nm⁻³.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from tqdm.auto import tqdm

from mzdpd.errors import EngineError, MzdpdError
from mzdpd.kernels.bonds import bond_forces
from mzdpd.kernels.cells import assign_cells, cell_grid
from mzdpd.kernels.integrate import cell_shardlow_sweep, kick, kick_drift, predict_velocity
from mzdpd.kernels.pair_forces import (
    cell_conservative_observables,
    cell_pair_forces,
    gather_rows,
    gather_wrapped,
    layered_cell_runs,
    scatter_rows,
)
from mzdpd.kernels.pair_list import cell_pair_counts, cell_pair_list
from mzdpd.kernels.rng import step_key
from mzdpd.model.cgmodel import CGModel

INTEGRATORS = ("vv", "shardlow", "nve")


class SimulationBlowUp(MzdpdError, RuntimeError):
    """The run became unphysical; the message names the step, the quantity and the fix."""

    def __init__(self, step: int, quantity: str, detail: str, fix: str) -> None:
        self.step = step
        self.quantity = quantity
        self.detail = detail
        self.fix = fix
        super().__init__(f"DPD run blew up at step {step}: {quantity} — {detail}. Fix: {fix}")


# --------------------------------------------------------------------------------------------
# State


@dataclass
class State:
    """Positions (N, 3) nm, unwrapped (any periodic image); velocities (N, 3) nm/ps; box edges
    (3,) nm; bead type index per particle; bonds (M, 2) with their bond type index (M,); the step
    counter and time (ps). ``forces`` (N, 3), when present, are the total forces of this state,
    carried over so that a continued run is the same as an uninterrupted one."""

    positions: np.ndarray
    velocities: np.ndarray
    box: np.ndarray
    types: np.ndarray
    bonds: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    bond_types: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    step: int = 0
    time: float = 0.0
    forces: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        self.velocities = np.ascontiguousarray(self.velocities, dtype=np.float64)
        self.box = np.ascontiguousarray(np.broadcast_to(self.box, (3,)), dtype=np.float64)
        self.types = np.ascontiguousarray(self.types, dtype=np.int64)
        self.bonds = np.ascontiguousarray(self.bonds, dtype=np.int64).reshape(-1, 2)
        self.bond_types = np.ascontiguousarray(self.bond_types, dtype=np.int64).reshape(-1)
        n = self.positions.shape[0]
        if self.positions.shape != (n, 3) or n == 0:
            raise EngineError(
                f"positions must have shape (N, 3) with N >= 1, got {self.positions.shape}"
            )
        if self.velocities.shape != (n, 3):
            raise EngineError(f"velocities must have shape ({n}, 3), got {self.velocities.shape}")
        if self.types.shape != (n,):
            raise EngineError(f"types must have shape ({n},), got {self.types.shape}")
        if not (np.all(np.isfinite(self.box)) and np.all(self.box > 0.0)):
            raise EngineError(f"box edges must be finite and > 0 nm, got {self.box}")
        if not (np.all(np.isfinite(self.positions)) and np.all(np.isfinite(self.velocities))):
            raise EngineError("positions and velocities must be finite")
        if self.bond_types.shape[0] != self.bonds.shape[0]:
            raise EngineError(
                f"{self.bonds.shape[0]} bonds but {self.bond_types.shape[0]} bond types: one each"
            )
        if self.bonds.size and (self.bonds.min() < 0 or self.bonds.max() >= n):
            raise EngineError(f"bond atom indices must lie in [0, {n})")

    @property
    def n_particles(self) -> int:
        return int(self.positions.shape[0])

    @property
    def volume(self) -> float:
        return float(np.prod(self.box))

    def copy(self) -> State:
        return replace(
            self,
            positions=self.positions.copy(),
            velocities=self.velocities.copy(),
            box=self.box.copy(),
            types=self.types.copy(),
            bonds=self.bonds.copy(),
            bond_types=self.bond_types.copy(),
            forces=None if self.forces is None else self.forces.copy(),
        )

    @classmethod
    def random(
        cls,
        model: CGModel,
        counts: Sequence[int],
        box: Sequence[float] | float,
        kT: float,
        seed: int,
    ) -> State:
        """Ideal-gas start: uniform positions, Maxwell–Boltzmann velocities at ``kT`` (kJ/mol)
        with the centre-of-mass velocity removed; ``counts[t]`` particles of bead type t."""
        counts = [int(c) for c in counts]
        if len(counts) != len(model.bead_types) or min(counts) < 0 or sum(counts) == 0:
            raise EngineError(
                f"counts {counts}: need one non-negative count per bead type "
                f"{model.bead_types}, not all zero"
            )
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x5EED])))
        box_arr = np.broadcast_to(np.asarray(box, dtype=np.float64), (3,)).copy()
        types = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
        n = types.size
        positions = rng.random((n, 3)) * box_arr
        masses = np.asarray(model.masses)[types]
        velocities = rng.standard_normal((n, 3)) * np.sqrt(max(kT, 0.0) / masses)[:, None]
        if n > 1:
            velocities -= (masses[:, None] * velocities).sum(0) / masses.sum()
        return cls(positions, velocities, box_arr, types)


# --------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True, eq=False)
class ThermoSeries:
    """Thermodynamic observables every ``thermo_interval`` steps.

    kT_kinetic = Σ m v² / (3N − 3) (kJ/mol; centre-of-mass degrees of freedom removed; NaN for
    N = 1, which has no internal degree of freedom),
    kT_configurational = Σ|∇U|² / Σ∇²U over pairs and bonds (kJ/mol; NaN without conservative
    forces),
    pressure = (Σ m v² + Σ_pairs r_ij·F_ij) / (3V) with all force parts (kJ mol⁻¹ nm⁻³),
    potential and kinetic energy (kJ/mol), total momentum (amu nm/ps).
    """

    step: np.ndarray
    time: np.ndarray
    kT_kinetic: np.ndarray
    kT_configurational: np.ndarray
    pressure: np.ndarray
    pressure_tensor: np.ndarray  # (T, 6): xx, yy, zz, xy, xz, yz
    potential_energy: np.ndarray
    kinetic_energy: np.ndarray
    momentum: np.ndarray  # (T, 3)

    @property
    def total_energy(self) -> np.ndarray:
        return self.potential_energy + self.kinetic_energy

    def as_dict(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class RunResult:
    """What :meth:`DPDEngine.run` returns: the final state, the thermo series and run figures."""

    state: State
    thermo: ThermoSeries
    steps: int
    wall_time: float  # s

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else math.inf


class Sampler(Protocol):
    """Anything with an ``interval`` (steps) and ``sample(state)``, called after every
    ``interval``-th step with the live state (copy what you keep)."""

    interval: int

    def sample(self, state: State) -> None: ...


# --------------------------------------------------------------------------------------------
# Engine


class DPDEngine:
    """DPD dynamics of a :class:`~mzdpd.model.CGModel`.

    Parameters: ``integrator`` in ``vv | shardlow | nve``; ``dt`` (ps); ``kT`` (kJ/mol);
    ``seed`` of the pair noise; ``lambda_`` of Groot–Warren velocity Verlet; ``table_points`` of
    the pair tables; ``max_temperature_ratio``: a kinetic temperature above this multiple of kT
    or of the starting kinetic temperature, whichever is larger (when kT = 0: of the starting
    kinetic temperature or the equivalent of the starting potential energy), stops the run;
    ``conservative_substeps`` n: with ``shardlow`` or ``nve``, the conservative part is advanced
    by n velocity-Verlet substeps of Δt/n per step (n force evaluations), which cuts its O(Δt²)
    error, the whole time-step bias of ``shardlow`` (the pair thermostat is exact), by n².

    Pairs are found from cell lists rebuilt every step (no Verlet list, so no skin to tune).

    Degenerate geometry: two particles at the same position (r = 0) have no direction e, so
    the pair exerts no force at all (conservative, dissipative, random; the same for a bond at
    r = 0); they separate only through other particles. Positions exactly on a box face (0 or
    L, or any image) are wrapped to [0, L). A system of one particle has no pairs: it moves
    ballistically, and its kinetic temperature is NaN (no internal degree of freedom).
    """

    def __init__(
        self,
        model: CGModel,
        *,
        integrator: str = "shardlow",
        dt: float,
        kT: float,
        seed: int,
        lambda_: float = 0.5,
        table_points: int = 2001,
        max_temperature_ratio: float = 10.0,
        conservative_substeps: int = 1,
    ) -> None:
        if integrator not in INTEGRATORS:
            raise EngineError(f"integrator {integrator!r}: must be one of {INTEGRATORS}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise EngineError(f"dt = {dt} ps: must be finite and > 0")
        if not (math.isfinite(kT) and kT >= 0.0):
            raise EngineError(f"kT = {kT} kJ/mol: must be finite and >= 0")
        if not 0.0 <= lambda_ <= 1.0:
            raise EngineError(f"lambda = {lambda_}: must lie in [0, 1]")
        if integrator == "nve" and model.has_friction:
            raise EngineError(
                "integrator 'nve' has no friction: the model has friction; use 'vv' or "
                "'shardlow', or set the friction to zero"
            )
        if conservative_substeps < 1 or (conservative_substeps > 1 and integrator == "vv"):
            raise EngineError(
                f"conservative_substeps = {conservative_substeps}: must be >= 1, and 1 with "
                "'vv' (its friction acts inside the velocity-Verlet step)"
            )
        if not 0 <= seed < 2**64:
            raise EngineError(f"seed = {seed}: must lie in [0, 2**64)")
        self.model = model
        self.integrator = integrator
        self.dt = float(dt)
        self.kT = float(kT)
        self.seed = int(seed)
        self.lambda_ = float(lambda_)
        self.max_temperature_ratio = float(max_temperature_ratio)
        self.conservative_substeps = int(conservative_substeps)
        self.tables = model.tabulate(table_points)
        self.bond_tables = model.tabulate_bonds(table_points) if model.bond_types else None
        self.masses = np.asarray(model.masses, dtype=np.float64)
        has_friction = integrator != "nve" and model.has_friction
        self._noise = has_friction and self.kT > 0.0
        # friction tables as each integrator hands them to the pair kernel (None: compiled out)
        if integrator == "vv" and has_friction:
            self._pair_par = self.tables.friction_parallel
            self._pair_perp = self.tables.friction_perpendicular
        else:
            self._pair_par = None
            self._pair_perp = None
        self._root_par = None if self._pair_par is None else np.sqrt(self._pair_par)
        self._root_perp = None if self._pair_perp is None else np.sqrt(self._pair_perp)
        self._sweep = integrator == "shardlow" and has_friction
        if self._sweep:
            # exact Ornstein–Uhlenbeck decay a(r) = exp(−γ(r) Δt/μ) of each pair over one step
            t = self.tables
            index = t.pair_table_index
            mu = np.empty(t.cutoff.shape[0])
            for a in range(len(model.bead_types)):
                for b in range(len(model.bead_types)):
                    ma, mb = self.masses[a], self.masses[b]
                    mu[index[a, b]] = ma * mb / (ma + mb)
            self._reduced_mass = mu
            self._decay_par = np.exp(-t.friction_parallel * self.dt / mu[:, None])
            self._decay_perp = (
                None
                if t.friction_perpendicular is None
                else np.exp(-t.friction_perpendicular * self.dt / mu[:, None])
            )
        self._has_conservative = bool(np.any(self.tables.force != 0.0))

    # ---- cells -----------------------------------------------------------------------------
    def _check_box(self, box: np.ndarray) -> None:
        if self.tables.max_cutoff >= 0.5 * box.min():
            raise EngineError(
                f"the pair cutoff {self.tables.max_cutoff:g} nm must be below half the smallest "
                f"box edge ({0.5 * box.min():g} nm): use a larger box or a shorter cutoff"
            )

    def _setup(self, state: State) -> None:
        if state.types.max() >= len(self.model.bead_types):
            raise EngineError(
                f"state has bead type index {state.types.max()}, the model only "
                f"{len(self.model.bead_types)} types"
            )
        if state.bonds.shape[0] and (
            self.bond_tables is None or state.bond_types.max() >= len(self.model.bond_types)
        ):
            raise EngineError("state has bonds whose bond type the model does not define")
        self._check_box(state.box)
        n = state.n_particles
        n_cells = cell_grid(state.box, self.tables.max_cutoff)
        if n_cells[0] >= 5 and n_cells[0] % 2:
            n_cells[0] -= 1  # an even number of layers lets the two parities run in parallel
        self._n_cells = n_cells
        (
            self._runs,
            self._n_runs,
            shifts,
            unique_images,
            self._parallel_layers,
        ) = layered_cell_runs(n_cells)
        self._image_shifts = shifts if unique_images else None
        self._cell_edge = float((state.box / n_cells).min())
        self._sorted_pos = np.empty((n, 3))
        self._sorted_vel = np.empty((n, 3))
        self._sorted_force = np.empty((n, 3))
        self._force = np.zeros((n, 3))
        self._energy = np.zeros(n)
        self._virial = np.zeros((n, 6))
        self._sweep_virial = np.zeros((n, 6)) if self._sweep else None
        self._particle_masses = self.masses[state.types]
        self._bond_period = self._shortest_bond_period(state)
        self._sort(state)

    def _shortest_bond_period(self, state: State) -> tuple[float, str] | None:
        """(period 2π √(μ/k) in ps, bond type name) of the stiffest harmonic or FENE bond of
        the state (FENE: its stiffness at r = 0), or None without such bonds."""
        if not state.bonds.shape[0]:
            return None
        best = None
        m = self._particle_masses
        mi, mj = m[state.bonds[:, 0]], m[state.bonds[:, 1]]
        mu = mi * mj / (mi + mj)
        for index, bond_type in enumerate(self.model.bond_types):
            if bond_type.kind == "table" or bond_type.k <= 0.0:
                continue
            sel = state.bond_types == index
            if not np.any(sel):
                continue
            period = 2.0 * math.pi * math.sqrt(float(mu[sel].min()) / bond_type.k)
            if best is None or period < best[0]:
                best = (period, bond_type.name)
        return best

    def _sort(self, state: State) -> None:
        """Sort particles into cells and gather positions (and types) into cell order."""
        _, self._cell_start, self._order = assign_cells(state.positions, state.box, self._n_cells)
        gather_wrapped(state.positions, self._order, state.box, self._sorted_pos)
        self._sorted_types = state.types[self._order]
        if self._sweep:
            self._sorted_masses = self._particle_masses[self._order]

    # ---- forces ----------------------------------------------------------------------------
    def _noise_key(self, counter: int) -> np.uint64 | None:
        if not self._noise:
            return None
        return np.uint64(step_key(np.uint64(self.seed), np.int64(counter)))

    def _forces(
        self, state: State, dissipation_velocities: np.ndarray, counter: int, observe: bool = True
    ) -> None:
        """Total force into ``self._force`` (original order); the state is sorted already.
        With ``observe``, also the pair energies and virials of this step."""
        t = self.tables
        if self._pair_par is not None:
            gather_rows(dissipation_velocities, self._order, self._sorted_vel)
        cell_pair_forces(
            self._sorted_pos,
            self._sorted_vel,
            self._sorted_types,
            self._order,
            state.box,
            self._n_cells[0],
            self._n_cells[1] * self._n_cells[2],
            self._parallel_layers,
            self._cell_start,
            self._runs,
            self._n_runs,
            self._image_shifts,
            t.pair_table_index,
            t.cutoff2,
            t.inv_dr,
            t.force,
            t.energy,
            self._pair_par,
            self._pair_perp,
            self._root_par,
            self._root_perp,
            self._noise_key(counter) if self._pair_par is not None else None,
            math.sqrt(2.0 * self.kT / self.dt),
            self._sorted_force,
            self._energy if observe else None,
            self._virial if observe else None,
        )
        scatter_rows(self._sorted_force, self._order, self._force)
        if state.bonds.shape[0]:
            b = self.bond_tables
            broken = bond_forces(
                state.positions,
                state.box,
                state.bonds,
                state.bond_types,
                b.kind,
                b.params,
                b.force,
                b.energy,
                self._force,
                self._bond_energy,
                self._bond_virial,
            )
            if broken >= 0:
                i, j = state.bonds[broken]
                raise SimulationBlowUp(
                    counter,
                    "bond length",
                    f"bond {broken} ({i}-{j}) stretched beyond its maximum extension",
                    self._fix_advice(),
                )

    def _shardlow(self, state: State, counter: int, observe: bool = True) -> None:
        """Exact dissipative–random pair update over Δt (the state is sorted already)."""
        t = self.tables
        gather_rows(state.velocities, self._order, self._sorted_vel)
        cell_shardlow_sweep(
            self._sorted_pos,
            self._sorted_vel,
            self._sorted_types,
            self._order,
            self._sorted_masses,
            state.box,
            self._n_cells[0],
            self._n_cells[1] * self._n_cells[2],
            self._parallel_layers,
            self._cell_start,
            self._runs,
            self._n_runs,
            self._image_shifts,
            t.pair_table_index,
            t.cutoff2,
            t.inv_dr,
            self._decay_par,
            self._decay_perp,
            self._reduced_mass,
            self._noise_key(counter),
            self.kT,
            self.dt,
            self._sweep_virial if observe else None,
        )
        scatter_rows(self._sorted_vel, self._order, state.velocities)

    def _fix_advice(self) -> str:
        bond = ""
        period = getattr(self, "_bond_period", None)
        if period is not None and self.dt > period[0] / 20.0:
            bond = (
                f"; the stiffest bond (type {period[1]!r}) oscillates with period "
                f"{period[0]:.3g} ps, resolve it with dt <= period/20 = {period[0] / 20.0:.3g} ps"
            )
        if self.integrator == "vv":
            return (
                f"reduce dpd.dt (now {self.dt:g} ps), or use dpd.integrator = 'shardlow' "
                f"(stable at high friction){bond}"
            )
        return (
            f"reduce dpd.dt (now {self.dt:g} ps){bond}; check the initial state for overlaps and "
            "the conservative force for a too steep core"
        )

    def forces(self, state: State, step: int | None = None) -> np.ndarray:
        """Total force (N, 3) in kJ mol⁻¹ nm⁻¹ on every particle of ``state``, with the noise of
        force evaluation ``step`` (default: the state's step). With ``shardlow`` only the
        conservative and bonded parts act as forces (friction and noise are pair updates)."""
        self._setup(state)
        self._reset_bond_accumulators(state)
        self._forces(state, state.velocities, state.step if step is None else int(step))
        return self._force.copy()

    def current_forces(self) -> np.ndarray:
        """The forces (N, 3) of the latest step of the running (or last) run, kJ mol⁻¹ nm⁻¹:
        all parts for ``vv``, the conservative and bonded parts for ``shardlow``."""
        return self._force.copy()

    def pair_forces(
        self, state: State, step: int | None = None, velocities: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The DPD force of every pair within its cutoff, for Green–Kubo friction estimates.

        Returns ``pairs`` (P, 2) int64 of original particle indices I < J, sorted by (I, J),
        ``forces`` (P, 3) the total pair force on I from J (conservative, dissipative and
        random parts, kJ mol⁻¹ nm⁻¹; the force on J from I is its negative) and ``distances``
        (P,) |r_I − r_J| (minimum image, nm). The noise is that of force evaluation ``step``
        (default: the state's step) and the friction sees ``velocities`` (default: the state's),
        so Σ_J F_IJ is :meth:`forces` without the bond forces. With ``shardlow`` (and ``nve``) the
        pair force is the conservative one only, as in :meth:`forces`.

        With ``vv`` the force the engine applies at step s sees the predicted velocities
        ṽ = v(s − ½) + (λ − ½) Δt F(s − 1)/m: from a sampler called after step s (λ = ½) pass
        ``velocities = state.velocities − ½ Δt current_forces() / m``. Safe to call during a
        run (from a sampler): it uses buffers of its own, not those of the run.
        """
        n = state.n_particles
        if state.types.max() >= len(self.model.bead_types):
            raise EngineError(
                f"state has bead type index {state.types.max()}, the model only "
                f"{len(self.model.bead_types)} types"
            )
        self._check_box(state.box)
        n_cells = cell_grid(state.box, self.tables.max_cutoff)
        if n_cells[0] >= 5 and n_cells[0] % 2:
            n_cells[0] -= 1  # the engine's grid (see _setup)
        runs, n_runs, shifts, unique_images, _ = layered_cell_runs(n_cells)
        _, cell_start, order = assign_cells(state.positions, state.box, n_cells)
        sorted_pos = np.empty((n, 3))
        gather_wrapped(state.positions, order, state.box, sorted_pos)
        sorted_types = state.types[order]
        sorted_vel = np.zeros((n, 3))
        if self._pair_par is not None:
            v = state.velocities if velocities is None else np.asarray(velocities, np.float64)
            if v.shape != (n, 3):
                raise EngineError(f"velocities must have shape ({n}, 3), got {v.shape}")
            gather_rows(np.ascontiguousarray(v), order, sorted_vel)
        cell_of_slot = np.repeat(np.arange(cell_start.shape[0] - 1), np.diff(cell_start))
        t = self.tables
        image_shifts = shifts if unique_images else None
        counts = cell_pair_counts(
            sorted_pos,
            sorted_types,
            state.box,
            cell_of_slot,
            cell_start,
            runs,
            n_runs,
            image_shifts,
            t.pair_table_index,
            t.cutoff2,
        )
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        n_pairs = int(offsets[-1])
        ids = np.empty((n_pairs, 2), dtype=np.int64)
        forces = np.empty((n_pairs, 3))
        distances = np.empty(n_pairs)
        counter = state.step if step is None else int(step)
        cell_pair_list(
            sorted_pos,
            sorted_vel,
            sorted_types,
            order,
            state.box,
            cell_of_slot,
            cell_start,
            runs,
            n_runs,
            image_shifts,
            t.pair_table_index,
            t.cutoff2,
            t.inv_dr,
            t.force,
            self._pair_par,
            self._pair_perp,
            self._root_par,
            self._root_perp,
            self._noise_key(counter) if self._pair_par is not None else None,
            math.sqrt(2.0 * self.kT / self.dt),
            offsets,
            ids,
            forces,
            distances,
        )
        swap = ids[:, 0] > ids[:, 1]
        ids[swap] = ids[swap][:, ::-1]
        forces[swap] = -forces[swap]
        rank = np.lexsort((ids[:, 1], ids[:, 0]))
        return ids[rank], forces[rank], distances[rank]

    def _reset_bond_accumulators(self, state: State) -> None:
        n = state.n_particles
        if not hasattr(self, "_bond_energy") or self._bond_energy.shape[0] != n:
            self._bond_energy = np.zeros(n)
            self._bond_virial = np.zeros((n, 6))
        else:
            self._bond_energy.fill(0.0)
            self._bond_virial.fill(0.0)

    # ---- observables -----------------------------------------------------------------------
    def _bond_configurational(self, state: State) -> tuple[np.ndarray, np.ndarray]:
        """Bond forces −∇U_b (N, 3) and Laplacians ∇²U_b (N,) per particle, for the
        configurational temperature. For a bond u(r): ∇_i² u = ∇_j² u = u''(r) + 2 u'(r)/r;
        harmonic u' = k (r − r0), u'' = k; FENE (x = r/R0) u' = k r/(1 − x²),
        u'' = k (1 + x²)/(1 − x²)²; table u' = −f(r), u'' = −f'(r) (slope of the table)."""
        i, j = state.bonds[:, 0], state.bonds[:, 1]
        d = state.positions[i] - state.positions[j]
        d -= state.box * np.rint(d / state.box)
        r = np.sqrt((d * d).sum(axis=1))
        du = np.zeros_like(r)
        d2u = np.zeros_like(r)
        for index, bond_type in enumerate(self.model.bond_types):
            sel = state.bond_types == index
            if not sel.any():
                continue
            rs = r[sel]
            if bond_type.kind == "harmonic":
                du[sel] = bond_type.k * (rs - bond_type.r0)
                d2u[sel] = bond_type.k
            elif bond_type.kind == "fene":
                x2 = np.minimum((rs / bond_type.r0) ** 2, 1.0 - 1e-12)
                du[sel] = bond_type.k * rs / (1.0 - x2)
                d2u[sel] = bond_type.k * (1.0 + x2) / (1.0 - x2) ** 2
            else:
                table_r, table_f = bond_type.r, bond_type.force_values
                du[sel] = -np.interp(rs, table_r, table_f)
                d2u[sel] = -np.interp(rs, table_r, np.gradient(table_f, table_r))
        safe = np.where(r > 0.0, r, 1.0)
        # force on i from the bond: −u'(r) e, e = d / r (none for coincident particles)
        pull = np.where(r > 0.0, -du / safe, 0.0)[:, None] * d
        forces = np.zeros_like(state.positions)
        np.add.at(forces, i, pull)
        np.add.at(forces, j, -pull)
        per_bond = d2u + np.where(r > 0.0, 2.0 * du / safe, 0.0)
        laplacian = np.zeros(state.n_particles)
        np.add.at(laplacian, i, per_bond)
        np.add.at(laplacian, j, per_bond)
        return forces, laplacian

    def _thermo(self, state: State) -> tuple:
        m = self._particle_masses
        v = state.velocities
        mv2 = (m[:, None] * v * v).sum(0)
        kinetic = 0.5 * float(mv2.sum())
        dof = 3 * state.n_particles - 3
        # one particle has no internal degree of freedom: its kinetic temperature is undefined
        kT_kin = float(mv2.sum()) / dof if dof > 0 else math.nan
        virial = self._virial.sum(0)
        potential = float(self._energy.sum())
        if state.bonds.shape[0]:
            virial = virial + self._bond_virial.sum(0)
            potential += float(self._bond_energy.sum())
        if self._sweep_virial is not None:
            virial = virial + self._sweep_virial.sum(0)
        tensor = virial.copy()
        tensor[:3] += mv2
        tensor /= state.volume
        pressure = float(tensor[:3].sum() / 3.0)
        kT_conf = math.nan
        fc = lap = None
        if self._has_conservative:
            t = self.tables
            lap = np.empty(state.n_particles)
            fc = np.empty_like(state.positions)
            cell_conservative_observables(
                self._sorted_pos,
                self._sorted_types,
                state.box,
                self._n_cells[0],
                self._n_cells[1] * self._n_cells[2],
                self._parallel_layers,
                self._cell_start,
                self._runs,
                self._n_runs,
                self._image_shifts,
                t.pair_table_index,
                t.cutoff2,
                t.inv_dr,
                t.force,
                fc,
                lap,
            )
        if state.bonds.shape[0]:
            # the identity <|∇U|²> = k_BT <∇²U> holds for the whole potential: bonds included
            fb, lb = self._bond_configurational(state)
            fc = fb if fc is None else fc + fb
            lap = lb if lap is None else lap + lb
        if fc is not None:
            denominator = float(lap.sum())
            if denominator != 0.0:
                kT_conf = float((fc * fc).sum()) / denominator
        momentum = (m[:, None] * v).sum(0)
        return (
            state.step,
            state.time,
            kT_kin,
            kT_conf,
            pressure,
            tensor,
            potential,
            kinetic,
            momentum,
        )

    # ---- run -------------------------------------------------------------------------------
    def run(
        self,
        state: State,
        steps: int,
        *,
        thermo_interval: int = 10,
        samplers: Sequence[Sampler] = (),
        progress: bool = False,
        description: str = "dpd",
    ) -> RunResult:
        """Advance a copy of ``state`` by ``steps`` steps; the input state is not modified.

        Thermo is recorded at the start and after every ``thermo_interval``-th step (by the
        absolute step counter). Raises :class:`SimulationBlowUp` when the run becomes unphysical.
        """
        if steps < 0:
            raise EngineError(f"steps = {steps}: must be >= 0")
        if thermo_interval < 1:
            raise EngineError(f"thermo_interval = {thermo_interval}: must be >= 1")
        state = state.copy()
        self._setup(state)
        n = state.n_particles
        inv_mass = 1.0 / self._particle_masses
        dt = self.dt
        predicted = np.empty_like(state.velocities) if self._pair_par is not None else None

        self._reset_bond_accumulators(state)
        carried = state.forces
        self._forces(state, state.velocities, state.step)
        if carried is not None and carried.shape == self._force.shape:
            # keep the dissipative and random parts of the step that produced this state
            self._force[:] = carried
        if self._sweep_virial is not None:
            self._sweep_virial.fill(0.0)
        records = [self._thermo(state)]
        kT_start = records[0][2] if math.isfinite(records[0][2]) else 0.0
        if self.kT > 0.0:
            # a start hotter than the bath (a quench) cools down: that is not a runaway
            kT_reference = max(self.kT, kT_start)
        else:
            # no heat bath: the kinetic energy can at most take up the energy there is at start
            dof = max(3 * n - 3, 1)
            kT_reference = max(kT_start, 2.0 * abs(records[0][6]) / dof, 1e-12)
        kT_limit = self.max_temperature_ratio * kT_reference
        max_step2 = self._cell_edge**2
        # conservative substeps h = Δt/n inside each step (shardlow and nve only)
        n_sub = self.conservative_substeps
        h = dt / n_sub
        half_h = 0.5 * h

        # to name overlaps if the run blows up at once: the largest kick of the starting forces,
        # F Δt/m (nm/ps), and the largest pair energy one particle owns at the start (kJ/mol)
        kicks = np.sqrt((self._force * self._force).sum(1)) * dt * inv_mass
        start_kick = (float(kicks.max()), int(kicks.argmax()), state.step)
        start_energy = float(self._energy.max())
        thermal_speed = math.sqrt(kT_reference * float(inv_mass.max()))

        started = _time.perf_counter()
        bar = tqdm(
            total=steps,
            disable=not progress,
            desc=description,
            unit="step",
            mininterval=0.5,
            leave=False,
        )
        try:
            for _ in range(steps):
                step = state.step + 1
                observe = step % thermo_interval == 0
                if self._sweep:
                    self._shardlow(state, step, observe)
                for sub in range(n_sub):
                    step2 = kick_drift(
                        state.positions, state.velocities, self._force, inv_mass, half_h, h
                    )
                    if not step2 < max_step2:
                        self._raise_jump(step, step2)
                    self._sort(state)
                    if state.bonds.shape[0]:
                        self._reset_bond_accumulators(state)
                    last = sub == n_sub - 1
                    if predicted is not None:
                        predict_velocity(
                            state.velocities,
                            self._force,
                            inv_mass,
                            (self.lambda_ - 0.5) * dt,
                            predicted,
                        )
                        self._forces(state, predicted, step, observe)
                    else:
                        self._forces(state, state.velocities, step, observe and last)
                    kick(state.velocities, self._force, inv_mass, half_h)
                state.step = step
                state.time += dt
                if observe:
                    rec = self._thermo(state)
                    if not math.isfinite(rec[7]) or not math.isfinite(rec[4]):
                        raise SimulationBlowUp(
                            step,
                            "kinetic temperature",
                            "velocities or forces became non-finite",
                            self._fix_advice(),
                        )
                    if rec[2] > kT_limit:
                        raise SimulationBlowUp(
                            step,
                            "kinetic temperature",
                            f"k_BT = {rec[2]:.4g} kJ/mol, above {self.max_temperature_ratio:g}× "
                            f"the reference {kT_reference:.4g}",
                            self._fix_advice(),
                        )
                    records.append(rec)
                for sampler in samplers:
                    if step % sampler.interval == 0:
                        sampler.sample(state)
                bar.update(1)
        except SimulationBlowUp as exc:
            # within the first steps, from a start whose forces kick particles far beyond the
            # thermal speed: name the overlap rather than only the time step
            largest, i, first = start_kick
            overlap = largest > 3.0 * thermal_speed and start_energy > 10.0 * kT_reference
            if exc.step - first <= 10 and overlap:
                f_max = largest / (dt * inv_mass[i])
                raise SimulationBlowUp(
                    exc.step,
                    exc.quantity,
                    f"{exc.detail}, at step {exc.step - first} of the run, where particle "
                    f"{i} feels |F| = {f_max:.4g} kJ/mol/nm, a kick F dt/m = {largest:.3g} "
                    f"nm/ps per step against a thermal speed of {thermal_speed:.3g} nm/ps, and "
                    f"a particle's pairs hold {start_energy:.4g} kJ/mol: the initial state has "
                    "overlapping particles",
                    "relax the start first (a few steps with a much smaller dpd.dt or a soft "
                    "potential, or an energy minimisation) or place the particles apart; "
                    + self._fix_advice(),
                ) from None
            raise
        finally:
            bar.close()
        wall = _time.perf_counter() - started
        state.forces = self._force.copy()
        return RunResult(
            state=state,
            thermo=_stack(records),
            steps=steps,
            wall_time=wall,
        )

    def _raise_jump(self, step: int, step2: float) -> None:
        if math.isnan(step2):
            raise SimulationBlowUp(
                step, "position", "a coordinate became NaN or infinite", self._fix_advice()
            )
        raise SimulationBlowUp(
            step,
            "displacement",
            f"a particle moved {math.sqrt(step2):.3g} nm in one step, more than a cell "
            f"({self._cell_edge:.3g} nm)",
            self._fix_advice(),
        )


def _stack(records: list[tuple]) -> ThermoSeries:
    cols = list(zip(*records, strict=True))
    return ThermoSeries(
        step=np.array(cols[0], dtype=np.int64),
        time=np.array(cols[1]),
        kT_kinetic=np.array(cols[2]),
        kT_configurational=np.array(cols[3]),
        pressure=np.array(cols[4]),
        pressure_tensor=np.array(cols[5]).reshape(-1, 6),
        potential_energy=np.array(cols[6]),
        kinetic_energy=np.array(cols[7]),
        momentum=np.array(cols[8]).reshape(-1, 3),
    )
