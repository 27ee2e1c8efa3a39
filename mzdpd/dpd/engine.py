"""The built-in DPD engine (docs/design.md §6): configure a :class:`DPDEngine`, then
:meth:`~DPDEngine.run`.

Equations of motion, per pair within its cutoff (e = r_ij/r_ij, v_ij = v_i − v_j):

    F^C = f(r) e
    F^D = −γ∥(r) (e·v_ij) e − γ⊥(r) (1 − ee)·v_ij
    F^R = [√(2k_BTγ∥(r)) ee + √(2k_BTγ⊥(r)) (1 − ee)]·ξ_ij / √Δt

Integrators:

* ``vv`` — Groot–Warren velocity Verlet: the dissipative force sees the predicted velocity
  ṽ = v + λΔt F/m (λ = 0.5 is plain velocity Verlet with a lagged friction).
* ``shardlow`` — the dissipative–random part is advanced exactly, pair by pair, in a fixed
  sweep order (an Ornstein–Uhlenbeck update of each pair's relative velocity), and velocity
  Verlet advances the conservative part. Stable for any γΔt/m. ``sweep_at`` places the sweep:
  ``"start"`` before the velocity-Verlet step (Shardlow's S1 splitting, as LAMMPS's
  ``fix shardlow``), or ``"middle"``, at the midpoint of its drift
  (kick ½, drift ½, sweep, drift ½, kick ½: the B A O A B splitting of Leimkuhler and
  Matthews). On the Groot–Warren fluid at Δt = 0.04 (N = 3000) ``"start"`` gives
  k_BT_kin = 1.0089(12), k_BT_conf = 1.050; ``"middle"`` k_BT_conf = 1.012 and, measured on the
  velocities the sweep leaves (v − ½Δt F/m, which its thermo records use), k_BT_kin =
  0.9976(13); its synchronous end-of-step velocities (the state's) give 0.981. Same cost per
  step (one more cell sort).
* ``nve`` — velocity Verlet with conservative (and bond) forces only.

Random numbers are counter based: ξ_ij at step s is hash(seed, s, min(i, j), max(i, j)), so a
run is bit-identical for any number of numba threads, and a rerun with the same seed is
bit-identical. The whole step runs compiled, many steps per call
(:mod:`mzdpd.kernels.stepper`), with one pair traversal for forces, sweep and observables
(:mod:`mzdpd.kernels.traversal`).

Pairwise memory (a model with :class:`~mzdpd.model.MemoryModes`, issue 15): every pair within
its cutoff carries auxiliary variables ζ_k (:mod:`mzdpd.dpd.memory`), and step s is the
splitting

    C(Δt/2) in sweep order;  [shardlow: pair sweep Δt];  velocity Verlet Δt
    (with ``sweep_at = "middle"`` the sweep sits inside it, at the midpoint of the drift);
    pair list of the new positions (ζ carried over, new pairs drawn from N(0, k_BT));
    C(Δt/2) in sweep order, each pair's ζ then taking the exact OU update over Δt,

C the exact coupling rotation of (v_ij, ζ) (:func:`mzdpd.kernels.memory_pair.couple_pair`), an
evaluator of the engine's one pair traversal (kind ``MEMORY``), so the pairs are swept in
traversal order, race-free phases of cell layers. The pair list comes from the same traversal
(kinds ``PAIR_COUNT``, ``PAIR_KEYS``) over the cells the step has just sorted, ζ carried over by
key (:func:`mzdpd.kernels.memory.memory_pair_rows`). All of it runs inside the compiled loop,
many steps per call, as the Markovian steps do (:mod:`mzdpd.kernels.stepper`); the state
carries the pair list in key order between runs. The thermo of a step is recorded before its
last C(Δt/2), samplers see the state after it. The memory force does not enter the virial
(pressure) yet.

Units: nm, ps, amu, kJ/mol; kT in kJ/mol, pressure in kJ mol⁻¹ nm⁻³.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np
from tqdm.auto import tqdm

from mzdpd.analysis.samplers import idle_correlators, idle_rdf
from mzdpd.kernels.bonds import bond_forces
from mzdpd.kernels.cells import (
    assign_cells,
    cell_grid,
    gather_rows,
    gather_wrapped,
    layered_cell_runs,
    scatter_rows,
)
from mzdpd.kernels.memory import memory_pair_rows_serial
from mzdpd.kernels.pair_list import cell_pair_counts, cell_pair_list
from mzdpd.kernels.rng import step_key
from mzdpd.kernels.stepper import (
    BOND_BROKEN,
    JUMP,
    NON_FINITE,
    OK,
    RECORD_COLUMNS,
    advance_parallel,
    advance_serial,
    sort_cells,
    thermo_record,
)
from mzdpd.kernels.traversal import CONSERVATIVE, FORCES, pair_kernel
from mzdpd.model.cgmodel import CGModel

from .blowup import SimulationBlowUp, fix_advice, jump_blow_up, overlap_blow_up
from .memory import MemoryKernelTables, PairMemory
from .state import EngineError, State
from .thermo import ThermoRecord, ThermoSeries, stack_records

INTEGRATORS = ("vv", "shardlow", "nve")
# the compiled loop's memory argument for a model without memory (arrays of the types of a
# real one, so that both run the same compiled loop)
_IDLE_MEMORY = (
    False,
    np.uint64(0),
    0.0,
    (np.zeros((1, 0, 2)), np.zeros((1, 0, 2)), False, np.ones(1)),
    np.zeros((0, 4)),
    np.zeros(0, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
    np.zeros((0, 0, 3)),
    np.zeros(0, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
)
# where the Shardlow pair sweep sits in a step: before the velocity-Verlet step ("start",
# Shardlow's S1 splitting as in LAMMPS) or at the midpoint of its drift ("middle", B A O A B)
SWEEP_POSITIONS = ("start", "middle")

# below this many particles the serial compiled loop is faster than the threaded one (the
# threads' start and join, a few μs per parallel loop, outweigh the work: measured with
# benchmarks/engine_scaling.py on 2 threads)
PARALLEL_FROM_PARTICLES = 2000
# particle-steps per compiled call by default: a call returns every ~0.1–1 s for the progress
# bar, and its cost from Python (a few tens of μs) is spread over many steps
PARTICLE_STEPS_PER_CALL = 2_000_000

__all__ = [
    "INTEGRATORS",
    "SWEEP_POSITIONS",
    "DPDEngine",
    "EngineError",
    "RunResult",
    "Sampler",
    "SimulationBlowUp",
    "State",
    "ThermoRecord",
    "ThermoSeries",
]


@dataclass(frozen=True, eq=False)
class RunResult:
    """What :meth:`DPDEngine.run` returns: the final state, the thermo series and run figures."""

    state: State
    thermo: ThermoSeries
    steps: int
    wall_time: float  # s
    #: the time of the stepping alone: ``wall_time`` and the process CPU time of the run less
    #: the time spent in the samplers called from Python (s; numba compilation on a first call
    #: is included, and so is the MSD/VACF sampling of the compiled loop)
    stepping_wall_time: float = math.nan
    stepping_cpu_time: float = math.nan

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else math.inf


class Sampler(Protocol):
    """Anything with an ``interval`` (steps) and ``sample(state)``, called after every
    ``interval``-th step with the live state (copy what you keep).

    A sampler that also has ``compiled_correlators()`` (MSD and VACF slots, see
    :mod:`mzdpd.analysis.samplers`) and ``compiled_samples_done()`` is sampled inside the
    compiled step loop instead: the run does not return to Python for it."""

    interval: int

    def sample(self, state: State) -> None: ...


def _compiled_sampler(samplers: Sequence[Sampler], method: str) -> Sampler | None:
    """The first sampler that can run inside the compiled loop by ``method``
    (``compiled_correlators``: an MSD/VACF pair, ``compiled_rdf``: an RDF; the loop has one
    slot of each), or None."""
    for sampler in samplers:
        if callable(getattr(sampler, method, None)):
            return sampler
    return None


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
    error, the whole time-step bias of ``shardlow`` (the pair thermostat is exact), by n²;
    ``sweep_at`` (``"start"`` or ``"middle"``, see above) where a ``shardlow`` step sweeps (with
    ``"middle"``, ``conservative_substeps`` must be 1).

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
        sweep_at: str = "start",
    ) -> None:
        if integrator not in INTEGRATORS:
            raise EngineError(f"integrator {integrator!r}: must be one of {INTEGRATORS}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise EngineError(f"dt = {dt} ps: must be finite and > 0")
        if not (math.isfinite(kT) and kT >= 0.0):
            raise EngineError(f"kT = {kT} kJ/mol: must be finite and >= 0")
        if not 0.0 <= lambda_ <= 1.0:
            raise EngineError(f"lambda = {lambda_}: must lie in [0, 1]")
        if integrator == "nve" and model.memory is not None:
            raise EngineError(
                "integrator 'nve' has no friction: the model has memory modes (model.memory); "
                "use 'shardlow' or 'vv', or drop the memory from the model"
            )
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
        if sweep_at not in SWEEP_POSITIONS:
            raise EngineError(f"sweep_at = {sweep_at!r}: must be one of {SWEEP_POSITIONS}")
        if sweep_at == "middle" and conservative_substeps > 1:
            raise EngineError(
                "sweep_at = 'middle' splits the one velocity-Verlet step of Δt around the pair "
                "sweep: use conservative_substeps = 1 with it"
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
        self.sweep_at = sweep_at
        self.tables = model.tabulate(table_points)
        self.bond_tables = model.tabulate_bonds(table_points) if model.bond_types else None
        self.masses = np.asarray(model.masses, dtype=np.float64)
        t = self.tables
        self.memory_tables = self._memory_kernel_tables(table_points)
        has_friction = integrator != "nve" and model.has_friction
        noise = has_friction and self.kT > 0.0
        has_perp = has_friction and t.friction_perpendicular is not None
        # the friction tables of the pair evaluators; an absent one is a (1, 1) stand-in with
        # its flag off, so that every model runs the same compiled code
        none = np.zeros((1, 1))
        par = t.friction_parallel if has_friction else none
        perp = t.friction_perpendicular if has_perp else none
        self._vv_friction = integrator == "vv" and has_friction
        self._sweep = integrator == "shardlow" and has_friction
        decay_par = decay_perp = reduced_mass = none
        if self._sweep:
            # exact Ornstein–Uhlenbeck decay a(r) = exp(−γ(r) Δt/μ) of each pair over one step
            index = t.pair_table_index
            mu = np.empty(t.cutoff.shape[0])
            for a in range(len(model.bead_types)):
                for b in range(len(model.bead_types)):
                    ma, mb = self.masses[a], self.masses[b]
                    mu[index[a, b]] = ma * mb / (ma + mb)
            reduced_mass = mu[None, :].copy()
            decay_par = np.exp(-par * self.dt / mu[:, None])
            if has_perp:
                decay_perp = np.exp(-perp * self.dt / mu[:, None])
        self._friction_tables = (
            par,
            perp,
            np.sqrt(par) if self._vv_friction else none,
            np.sqrt(perp) if self._vv_friction and has_perp else none,
            decay_par,
            decay_perp,
            reduced_mass,
        )
        # (friction in the pair force, transverse friction, noise)
        self._friction_flags = (self._vv_friction, has_perp, noise)
        self._noise_scale = math.sqrt(2.0 * self.kT / self.dt)
        self._has_conservative = bool(np.any(t.force != 0.0))
        if self.bond_tables is not None:
            b = self.bond_tables
            self._bond_kernel_tables = (b.kind, b.params, b.force, b.energy)
        else:
            self._bond_kernel_tables = (
                np.zeros(1, dtype=np.int64),
                np.zeros((1, 2)),
                np.zeros((1, 2)),
                np.zeros((1, 2)),
            )

    # ---- pairwise memory -------------------------------------------------------------------
    def _memory_kernel_tables(self, table_points: int) -> MemoryKernelTables | None:
        """The model's memory amplitudes on the grid and rows of the pair tables."""
        tables = self.model.tabulate_memory(table_points)
        if tables is None:
            return None
        return MemoryKernelTables(
            tables.relaxation_times,
            tables.amplitude_parallel,
            tables.amplitude_perpendicular,
            self.tables.pair_table_index,
            self.tables.cutoff,
            frequencies=tables.frequencies,
            sine_amplitude_parallel=tables.sine_amplitude_parallel,
            sine_amplitude_perpendicular=tables.sine_amplitude_perpendicular,
        )

    def _start_memory(self, state: State, parallel: bool) -> tuple:
        """The memory argument of the compiled loop (see :func:`mzdpd.kernels.stepper.
        _advance`): the pair list of the cells as last sorted (the state's positions) in
        traversal order, with the state's ζ carried over (pairs it does not have drawn fresh
        from N(0, k_BT), keyed by the state's step); the idle tuple without memory."""
        if self.memory_tables is None:
            return _IDLE_MEMORY
        memory = PairMemory(self.memory_tables, state.n_particles, self.kT, self.dt, self.seed)
        if state.memory_pairs is not None and state.memory_auxiliary is not None:
            memory.restore(state.memory_pairs, state.memory_auxiliary)
        n = state.n_particles
        # the state's sorted keys are grouped by i: particle i owns the rows of its keys
        first = memory.keys // n
        start = np.searchsorted(first, np.arange(n)).astype(np.int64)
        count = np.bincount(first, minlength=n).astype(np.int64)
        t = self.tables
        runs, n_runs, shifts, unique_images, parallel_layers = self._cell_geometry
        # the serial build, as the compiled loop uses (the same rows as the threaded one)
        keys, zeta, start, count, _ = memory_pair_rows_serial(
            self._n_cells[0],
            self._n_cells[1] * self._n_cells[2],
            parallel_layers,
            self._sorted_pos,
            self._sorted_vel,
            self._sorted_types,
            self._cell_buffers[3],
            self._sorted_masses,
            state.box,
            (self._cell_buffers[1], runs, n_runs, shifts, unique_images),
            (t.pair_table_index, t.cutoff2, t.inv_dr, t.force, t.energy),
            memory.keys,
            np.ascontiguousarray(memory.zeta),
            start,
            count,
            memory.fresh_key(state.step),
            self.kT,
        )
        ou, partner = memory.ou_step(self.dt)
        root_par, root_perp, has_perp = memory.root_amplitudes()
        tables = (root_par, root_perp, has_perp, memory.tables.inv_dr)
        return (True, memory.stream, self.kT, tables, ou, partner, keys, zeta, start, count)

    @staticmethod
    def _store_memory(state: State, pair_state: tuple) -> None:
        """The compiled loop's pair list (traversal order) into the state, in key order."""
        keys, zeta = pair_state[0], pair_state[1]
        order = np.argsort(keys, kind="stable")
        state.memory_pairs = keys[order]
        state.memory_auxiliary = zeta[order]

    # ---- cells -----------------------------------------------------------------------------
    def _check_box(self, box: np.ndarray) -> None:
        if self.tables.max_cutoff >= 0.5 * box.min():
            raise EngineError(
                f"the pair cutoff {self.tables.max_cutoff:g} nm must be below half the smallest "
                f"box edge ({0.5 * box.min():g} nm): use a larger box or a shorter cutoff"
            )

    def _check_types(self, state: State) -> None:
        if state.types.max() >= len(self.model.bead_types):
            raise EngineError(
                f"state has bead type index {state.types.max()}, the model only "
                f"{len(self.model.bead_types)} types"
            )

    def _grid(self, box: np.ndarray) -> np.ndarray:
        n_cells = cell_grid(box, self.tables.max_cutoff)
        if n_cells[0] >= 5 and n_cells[0] % 2:
            n_cells[0] -= 1  # an even number of layers lets the two parities run in parallel
        return n_cells

    def _setup(self, state: State) -> None:
        self._check_types(state)
        if state.bonds.shape[0] and (
            self.bond_tables is None or state.bond_types.max() >= len(self.model.bond_types)
        ):
            raise EngineError("state has bonds whose bond type the model does not define")
        self._check_box(state.box)
        n = state.n_particles
        n_cells = self._grid(state.box)
        self._n_cells = n_cells
        runs, n_runs, shifts, unique_images, parallel_layers = layered_cell_runs(n_cells)
        self._cell_geometry = (runs, n_runs, shifts, bool(unique_images), bool(parallel_layers))
        n_total = int(np.prod(n_cells))
        self._cell_buffers = (
            np.empty(n, dtype=np.int64),  # cell of each particle
            np.zeros(n_total + 1, dtype=np.int64),  # cell_start
            np.empty(n_total, dtype=np.int64),  # fill pointers of the counting sort
            np.empty(n, dtype=np.int64),  # order: the particle of each slot
        )
        self._cell_edge = float((state.box / n_cells).min())
        self._sorted_pos = np.empty((n, 3))
        self._sorted_vel = np.zeros((n, 3))
        self._sorted_force = np.empty((n, 3))
        self._sorted_types = np.empty(n, dtype=np.int64)
        self._sorted_masses = np.empty(n)
        self._force = np.zeros((n, 3))
        self._energy = np.zeros(n)
        # column 6: the conservative pair virial of the thermo's CONSERVATIVE pass
        self._virial = np.zeros((n, 7))
        self._sweep_virial = np.zeros((n, 6))
        self._conservative_force = np.zeros((n, 3))
        self._laplacian = np.zeros(n)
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
        """Sort particles into cells and gather positions, types and masses into cell order."""
        sort_cells(
            state.positions,
            state.types,
            self._particle_masses,
            state.box,
            self._n_cells,
            *self._cell_buffers,
            self._sorted_pos,
            self._sorted_types,
            self._sorted_masses,
        )

    # ---- forces ----------------------------------------------------------------------------
    def _noise_key(self, counter: int) -> np.uint64:
        return np.uint64(step_key(np.uint64(self.seed), np.int64(counter)))

    def _pair_pass(
        self,
        kind: int,
        state: State,
        velocities: np.ndarray,
        counter: int,
        observe: bool,
        out3: np.ndarray,
        out1: np.ndarray,
        out6: np.ndarray,
    ) -> None:
        """One pass of the pair traversal over the sorted state (arrays in cell order)."""
        t = self.tables
        runs, n_runs, shifts, unique_images, parallel_layers = self._cell_geometry
        pair_kernel(
            kind,
            self._n_cells[0],
            self._n_cells[1] * self._n_cells[2],
            parallel_layers,
            self._sorted_pos,
            velocities,
            self._sorted_types,
            self._cell_buffers[3],
            self._sorted_masses,
            state.box,
            (self._cell_buffers[1], runs, n_runs, shifts, unique_images),
            (t.pair_table_index, t.cutoff2, t.inv_dr, t.force, t.energy),
            self._friction_tables,
            self._friction_flags,
            (self._noise_key(counter), self._noise_scale, self.kT, self.dt),
            observe,
            (out3, out1, out6, np.zeros(1, dtype=np.int64), np.zeros((1, 2), dtype=np.int64)),
        )

    def _forces(self, state: State, counter: int) -> None:
        """Total force into ``self._force`` (original order) with the pair energies and virials;
        the state is sorted already. The friction of ``vv`` sees the state's velocities."""
        order = self._cell_buffers[3]
        if self._vv_friction:
            gather_rows(state.velocities, order, self._sorted_vel)
        self._pair_pass(
            FORCES,
            state,
            self._sorted_vel,
            counter,
            True,
            self._sorted_force,
            self._energy,
            self._virial,
        )
        scatter_rows(self._sorted_force, order, self._force)
        if state.bonds.shape[0]:
            kind, params, force_table, energy_table = self._bond_kernel_tables
            broken = bond_forces(
                state.positions,
                state.box,
                state.bonds,
                state.bond_types,
                kind,
                params,
                force_table,
                energy_table,
                self._force,
                self._bond_energy,
                self._bond_virial,
            )
            if broken >= 0:
                raise self._bond_blow_up(counter, state, broken)

    def _bond_blow_up(self, step: int, state: State, broken: int) -> SimulationBlowUp:
        i, j = state.bonds[broken]
        return SimulationBlowUp(
            step,
            "bond length",
            f"bond {broken} ({i}-{j}) stretched beyond its maximum extension",
            self._fix_advice(),
        )

    def _fix_advice(self) -> str:
        return fix_advice(self.integrator, self.dt, getattr(self, "_bond_period", None))

    def forces(self, state: State, step: int | None = None) -> np.ndarray:
        """Total force (N, 3) in kJ mol⁻¹ nm⁻¹ on every particle of ``state``, with the noise of
        force evaluation ``step`` (default: the state's step). With ``shardlow`` only the
        conservative and bonded parts act as forces (friction and noise are pair updates)."""
        self._setup(state)
        self._reset_bond_accumulators(state)
        self._forces(state, state.step if step is None else int(step))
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
        self._check_types(state)
        self._check_box(state.box)
        n_cells = self._grid(state.box)  # the engine's grid (see _setup)
        runs, n_runs, shifts, unique_images, parallel_layers = layered_cell_runs(n_cells)
        _, cell_start, order = assign_cells(state.positions, state.box, n_cells)
        sorted_pos = np.empty((n, 3))
        gather_wrapped(state.positions, order, state.box, sorted_pos)
        sorted_types = state.types[order]
        sorted_vel = np.zeros((n, 3))
        if self._vv_friction:
            v = state.velocities if velocities is None else np.asarray(velocities, np.float64)
            if v.shape != (n, 3):
                raise EngineError(f"velocities must have shape ({n}, 3), got {v.shape}")
            gather_rows(np.ascontiguousarray(v), order, sorted_vel)
        t = self.tables
        geometry = (runs, n_runs, shifts, bool(unique_images))
        tables = (t.pair_table_index, t.cutoff2, t.inv_dr, t.force, t.energy)
        counts = cell_pair_counts(
            sorted_pos,
            sorted_types,
            state.box,
            n_cells,
            parallel_layers,
            cell_start,
            geometry,
            tables,
        )
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        counter = state.step if step is None else int(step)
        ids, forces, distances = cell_pair_list(
            sorted_pos,
            sorted_vel,
            sorted_types,
            order,
            state.box,
            n_cells,
            bool(parallel_layers),
            cell_start,
            geometry,
            tables,
            self._friction_tables,
            self._friction_flags,
            self._noise_key(counter),
            self._noise_scale,
            offsets,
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

    def _thermo(self, state: State) -> ThermoRecord:
        """The thermo record of the (sorted) state, from the latest force evaluation."""
        if self._has_conservative:
            self._pair_pass(
                CONSERVATIVE,
                state,
                self._sorted_vel,
                state.step,
                False,
                self._conservative_force,
                self._laplacian,
                self._virial,
            )
        row = np.empty(RECORD_COLUMNS)
        self._reset_bond_accumulators_if_missing(state)
        velocities = state.velocities
        if self._sweep and self.sweep_at == "middle":
            # as the compiled loop: the velocities the last sweep left, v − ½Δt F/m
            velocities = velocities - (0.5 * self.dt / self._particle_masses)[:, None] * self._force
        thermo_record(
            row,
            state.time,
            velocities,
            self._particle_masses,
            state.box,
            self._energy,
            self._virial,
            bool(state.bonds.shape[0]),
            self._bond_energy,
            self._bond_virial,
            self._sweep,
            self._sweep_virial,
            self._conservative_force,
            self._laplacian,
            self._has_conservative,
        )
        record = self._record(state.step, row)
        if state.bonds.shape[0]:
            record = record._replace(kT_configurational=self._bonded_kT_configurational(state))
        return record

    def _reset_bond_accumulators_if_missing(self, state: State) -> None:
        if not hasattr(self, "_bond_energy") or self._bond_energy.shape[0] != state.n_particles:
            self._reset_bond_accumulators(state)

    def _record(self, step: int, row: np.ndarray) -> ThermoRecord:
        # the model's volume term Π₀ = −dU₀/dV: a pressure without a force
        volume_pressure = self.model.volume_pressure
        tensor = row[4:10].copy()
        tensor[:3] += volume_pressure
        return ThermoRecord(
            step=int(step),
            time=float(row[0]),
            kT_kinetic=float(row[1]),
            kT_configurational=float(row[2]),
            pressure=float(row[3]) + volume_pressure,
            pressure_tensor=tensor,
            potential_energy=float(row[10]),
            kinetic_energy=float(row[11]),
            momentum=row[12:15].copy(),
            pressure_conservative=float(row[15]) + volume_pressure,
        )

    def _bonded_kT_configurational(self, state: State) -> float:
        """k_BT_conf = Σ|∇U|² / Σ∇²U of pairs and bonds together: the identity
        <|∇U|²> = k_BT <∇²U> holds for the whole potential. The pair parts are those of the
        latest thermo evaluation (cell order), scattered to particle order."""
        fb, lb = self._bond_configurational(state)
        fc, lap = fb, lb
        if self._has_conservative:
            order = self._cell_buffers[3]
            pair_force = np.empty_like(fb)
            pair_force[order] = self._conservative_force
            pair_lap = np.empty_like(lb)
            pair_lap[order] = self._laplacian
            fc = pair_force + fb
            lap = pair_lap + lb
        denominator = float(lap.sum())
        if denominator == 0.0:
            return math.nan
        return float((fc * fc).sum()) / denominator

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
        steps_per_call: int | None = None,
        parallel: bool | None = None,
    ) -> RunResult:
        """Advance a copy of ``state`` by ``steps`` steps; the input state is not modified.

        Thermo is recorded at the start and after every ``thermo_interval``-th step (by the
        absolute step counter). Raises :class:`SimulationBlowUp` when the run becomes unphysical.

        The steps run in compiled calls of up to ``steps_per_call`` steps each (default: about
        2·10⁶ particle-steps a call), each ending where a sampler is due; ``parallel`` chooses
        the threaded or the serial compiled loop (default: threaded from
        ``PARALLEL_FROM_PARTICLES`` particles on, when numba has more than one thread). Neither
        changes the trajectory by a bit. A sampler that can run compiled (an MSD/VACF
        :class:`~mzdpd.analysis.CorrelationSampler`) is sampled inside the compiled loop and
        does not end calls, nor does an :class:`~mzdpd.analysis.RDFSampler` (whose pair
        histograms the loop buffers); their results are the same to the last bit as when
        sampled from Python, and their cost is part of the stepping time.
        """
        if steps < 0:
            raise EngineError(f"steps = {steps}: must be >= 0")
        if thermo_interval < 1:
            raise EngineError(f"thermo_interval = {thermo_interval}: must be >= 1")
        if steps_per_call is not None and steps_per_call < 1:
            raise EngineError(f"steps_per_call = {steps_per_call}: must be >= 1")
        state = state.copy()
        self._setup(state)
        n = state.n_particles
        inv_mass = 1.0 / self._particle_masses
        dt = self.dt

        self._reset_bond_accumulators(state)
        carried = state.forces
        self._forces(state, state.step)
        if carried is not None and carried.shape == self._force.shape:
            # keep the dissipative and random parts of the step that produced this state
            self._force[:] = carried
        self._sweep_virial.fill(0.0)
        records = [self._thermo(state)]
        kT_start = records[0].kT_kinetic if math.isfinite(records[0].kT_kinetic) else 0.0
        if self.kT > 0.0:
            # a start hotter than the bath (a quench) cools down: that is not a runaway
            kT_reference = max(self.kT, kT_start)
        else:
            # no heat bath: the kinetic energy can at most take up the energy there is at start
            dof = max(3 * n - 3, 1)
            kT_reference = max(kT_start, 2.0 * abs(records[0].potential_energy) / dof, 1e-12)
        kT_limit = self.max_temperature_ratio * kT_reference

        # to name overlaps if the run blows up at once: the largest kick of the starting forces,
        # F Δt/m (nm/ps), and the largest pair energy one particle owns at the start (kJ/mol)
        kicks = np.sqrt((self._force * self._force).sum(1)) * dt * inv_mass
        start_kick = (float(kicks.max()), int(kicks.argmax()), state.step)
        start_energy = float(self._energy.max())
        thermal_speed = math.sqrt(kT_reference * float(inv_mass.max()))

        if parallel is None:
            parallel = n >= PARALLEL_FROM_PARTICLES and numba.get_num_threads() > 1
        advance = advance_parallel if parallel else advance_serial
        per_call = steps_per_call or max(1, PARTICLE_STEPS_PER_CALL // n)
        memory = self._start_memory(state, parallel)
        has_memory = memory[0]
        if has_memory:
            self._store_memory(state, memory[6:])
        # with bonds, the configurational temperature of a record is finished in Python
        stop_at_thermo = bool(state.bonds.shape[0])
        t = self.tables
        integrator_flags = (
            self._vv_friction,
            self._sweep,
            self._has_conservative,
            self._sweep and self.sweep_at == "middle",
        )
        # MSD/VACF sampled in the compiled loop; the other samplers end its calls
        compiled = _compiled_sampler(samplers, "compiled_correlators")
        if compiled is not None:
            samplers = [s for s in samplers if s is not compiled]
            correlators = compiled.compiled_correlators()
            sample_interval = int(compiled.interval)
        else:
            correlators = idle_correlators()
            sample_interval = 1
        compiled_rdf = _compiled_sampler(samplers, "compiled_rdf")
        rdf_sampling = idle_rdf()
        if compiled_rdf is not None:
            samplers = [s for s in samplers if s is not compiled_rdf]
            rdf_sampling = compiled_rdf.compiled_rdf(state)
        record_steps = np.empty(per_call // thermo_interval + 1, dtype=np.int64)
        rows = np.empty((record_steps.shape[0], RECORD_COLUMNS))

        started = _time.perf_counter()
        started_cpu = _time.process_time()
        sampling_wall = sampling_cpu = 0.0
        bar = tqdm(
            total=steps,
            disable=not progress,
            desc=description,
            unit="step",
            mininterval=0.5,
            leave=False,
        )
        remaining = steps
        try:
            while remaining > 0:
                chunk = min(remaining, per_call)
                for sampler in samplers:
                    chunk = min(chunk, sampler.interval - state.step % sampler.interval)
                done, n_records, time, status, index, value, pair_state = advance(
                    chunk,
                    state.step,
                    state.time,
                    thermo_interval,
                    stop_at_thermo,
                    integrator_flags,
                    self.conservative_substeps,
                    dt,
                    self.lambda_,
                    np.uint64(self.seed),
                    self.kT,
                    self._noise_scale,
                    self._cell_edge**2,
                    kT_limit,
                    state.positions,
                    state.velocities,
                    self._force,
                    inv_mass,
                    self._particle_masses,
                    state.types,
                    state.box,
                    self._n_cells,
                    self._cell_geometry,
                    self._cell_buffers,
                    self._sorted_pos,
                    self._sorted_vel,
                    self._sorted_force,
                    self._sorted_types,
                    self._sorted_masses,
                    self._energy,
                    self._virial,
                    self._sweep_virial,
                    self._conservative_force,
                    self._laplacian,
                    t.pair_table_index,
                    t.cutoff2,
                    t.inv_dr,
                    t.force,
                    t.energy,
                    self._friction_tables,
                    self._friction_flags,
                    state.bonds,
                    state.bond_types,
                    self._bond_kernel_tables,
                    self._bond_energy,
                    self._bond_virial,
                    record_steps,
                    rows,
                    sample_interval,
                    correlators,
                    rdf_sampling,
                    memory,
                )
                if has_memory:
                    memory = memory[:6] + pair_state
                if compiled is not None:
                    compiled.compiled_samples_done()
                if compiled_rdf is not None:
                    compiled_rdf.compiled_rdf_done(state)
                for k in range(n_records):
                    records.append(self._record(record_steps[k], rows[k]))
                state.step += done
                state.time = time
                remaining -= done
                if status != OK:
                    raise self._blow_up(status, state, index, value, kT_reference)
                if has_memory and (samplers or remaining == 0):
                    self._store_memory(state, pair_state)
                if stop_at_thermo and n_records and record_steps[n_records - 1] == state.step:
                    kT_conf = self._bonded_kT_configurational(state)
                    records[-1] = records[-1]._replace(kT_configurational=kT_conf)
                if samplers:
                    wall0, cpu0 = _time.perf_counter(), _time.process_time()
                    for sampler in samplers:
                        if state.step % sampler.interval == 0:
                            sampler.sample(state)
                    sampling_wall += _time.perf_counter() - wall0
                    sampling_cpu += _time.process_time() - cpu0
                bar.update(done)
        except SimulationBlowUp as exc:
            renamed = overlap_blow_up(
                exc,
                start_kick,
                start_energy,
                thermal_speed,
                kT_reference,
                dt,
                float(inv_mass[start_kick[1]]),
                self._fix_advice(),
            )
            if renamed is not None:
                raise renamed from None
            raise
        finally:
            bar.close()
        wall = _time.perf_counter() - started
        cpu = _time.process_time() - started_cpu
        state.forces = self._force.copy()
        return RunResult(
            state=state,
            thermo=stack_records(records),
            steps=steps,
            wall_time=wall,
            stepping_wall_time=wall - sampling_wall,
            stepping_cpu_time=cpu - sampling_cpu,
        )

    def _blow_up(
        self, status: int, state: State, index: int, value: float, kT_reference: float
    ) -> SimulationBlowUp:
        """The :class:`SimulationBlowUp` of a compiled loop's status at the step after
        ``state.step`` (the step that blew up)."""
        step = state.step + 1
        if status == JUMP:
            return jump_blow_up(step, value, self._cell_edge, self._fix_advice())
        if status == BOND_BROKEN:
            return self._bond_blow_up(step, state, index)
        if status == NON_FINITE:
            what = "a sampled position or velocity" if index == -2 else "velocities or forces"
            return SimulationBlowUp(
                step,
                "kinetic temperature",
                f"{what} became non-finite",
                self._fix_advice(),
            )
        return SimulationBlowUp(
            step,
            "kinetic temperature",
            f"k_BT = {value:.4g} kJ/mol, above {self.max_temperature_ratio:g}× the reference "
            f"{kT_reference:.4g}",
            self._fix_advice(),
        )
