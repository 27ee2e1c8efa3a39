"""Pairwise memory for the DPD engine: auxiliary variables ζ per pair and mode (issue 15).

Configure :class:`MemoryKernelTables` (τ_k and the mode amplitudes a_Xk(r) on the model's r
grid), hold the pair state in :class:`PairMemory`, and advance it with :meth:`PairMemory.step`
around a caller's velocity-Verlet step. The equations, units and exact sub-steps are those of
:mod:`mzdpd.kernels.memory`:

    K_X(r, t) = Σ_k a_Xk(r) e^{−t/τ_k}   (amu ps⁻², X = ∥, ⊥),   Σ_k a_Xk τ_k = γ_X(r),

and one step of Δt is

    [coupling Δt/2, pairs in key order]  velocity Verlet Δt  (new pair list, ζ carried over)
    [coupling Δt/2, reverse key order] [OU Δt].

Consecutive steps compose to the symmetric (Strang) splitting
OU(Δt/2) C(Δt/2) VV(Δt) C(Δt/2) OU(Δt/2): two OU half steps in a row are one OU step of Δt in
law. The OU sub-step of pair p commutes with the coupling of every other pair, so it is fused
into the reverse sweep. :class:`~mzdpd.dpd.engine.DPDEngine` runs a model with memory modes
this way, with its own pair traversal for the pair list (see its module doc).

Pairs entering the list draw ζ fresh from N(0, k_BT). Under exp(−β(H + Σ|ζ|²/2)) each ζ_p is
N(0, k_BT) and independent of everything else, whatever r, so a fresh draw is a Gibbs step on
ζ_p: it keeps the stationary distribution exactly, and no skin is needed for k_BT or ⟨ζ²⟩. What
a fresh draw does change is the dynamics of a quick re-entry (its memory of the last encounter
is lost); a skin, within which a pair keeps its ζ while B = 0, removes that.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mzdpd.errors import EngineError
from mzdpd.kernels.memory import (
    auxiliary_second_moments,
    carry_over,
    memory_pair_forces,
    memory_sweep,
    relax_auxiliary,
)
from mzdpd.kernels.rng import mix64, step_key

# the memory noise stream is kept apart from the engine's pair noise of the same seed
_MEMORY_STREAM = np.uint64(0x6D656D6F72790000)  # "memory"


class PairMemoryError(EngineError):
    """The memory kernel tables or the pair state are inconsistent (an :class:`EngineError`)."""


@dataclass(frozen=True, eq=False)
class MemoryKernelTables:
    """The memory kernel K_X(r, t) = Σ_k a_Xk(r) e^{−t/τ_k} as the kernels take it.

    ``relaxation_times`` τ_k (K,) ps, shared by all r and both directions;
    ``amplitude_parallel`` a∥k and ``amplitude_perpendicular`` a⊥k (amu ps⁻², ≥ 0) of shape
    (n_type_pairs, K, n + 1) on the grid r_n = n Δr, Δr = r_c/(n − 1), with one padding column
    (the convention of :class:`mzdpd.model.cgmodel.ModelTables`); ``None`` for no transverse
    memory. ``pair_table_index`` (n_types, n_types) and ``cutoff`` (n_type_pairs,) nm as in the
    model tables.
    """

    relaxation_times: np.ndarray
    amplitude_parallel: np.ndarray
    amplitude_perpendicular: np.ndarray | None
    pair_table_index: np.ndarray
    cutoff: np.ndarray

    def __post_init__(self) -> None:
        tau = np.asarray(self.relaxation_times, dtype=np.float64)
        par = np.asarray(self.amplitude_parallel, dtype=np.float64)
        cutoff = np.asarray(self.cutoff, dtype=np.float64)
        if tau.ndim != 1 or not np.all(np.isfinite(tau)) or np.any(tau <= 0.0):
            raise PairMemoryError(f"relaxation_times {tau}: need a 1-d array of finite τ_k > 0 ps")
        n_rows = cutoff.shape[0]
        if par.ndim != 3 or par.shape[:2] != (n_rows, tau.shape[0]) or par.shape[2] < 4:
            raise PairMemoryError(
                f"amplitude_parallel has shape {par.shape}: need (n_type_pairs = {n_rows}, "
                f"n_modes = {tau.shape[0]}, n_points + 1 >= 4)"
            )
        tables = {"amplitude_parallel": par}
        if self.amplitude_perpendicular is not None:
            perp = np.asarray(self.amplitude_perpendicular, dtype=np.float64)
            if perp.shape != par.shape:
                raise PairMemoryError(
                    f"amplitude_perpendicular has shape {perp.shape}: need {par.shape}, the "
                    "shape of amplitude_parallel"
                )
            tables["amplitude_perpendicular"] = perp
        for name, table in tables.items():
            if not np.all(np.isfinite(table)) or np.any(table < 0.0):
                raise PairMemoryError(f"{name}: every a_Xk(r) must be finite and >= 0 amu/ps²")
        if np.any(cutoff <= 0.0):
            raise PairMemoryError(f"cutoff {cutoff}: every pair cutoff must be > 0 nm")
        index = np.asarray(self.pair_table_index, dtype=np.int64)
        if index.ndim != 2 or index.min() < 0 or index.max() >= n_rows:
            raise PairMemoryError(
                f"pair_table_index must be (n_types, n_types) with rows below {n_rows}"
            )
        object.__setattr__(self, "relaxation_times", tau)
        object.__setattr__(self, "amplitude_parallel", par)
        object.__setattr__(self, "pair_table_index", index)
        object.__setattr__(self, "cutoff", cutoff)
        if self.amplitude_perpendicular is not None:
            object.__setattr__(self, "amplitude_perpendicular", tables["amplitude_perpendicular"])

    @property
    def n_modes(self) -> int:
        return int(self.relaxation_times.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.amplitude_parallel.shape[2] - 1)

    @property
    def cutoff2(self) -> np.ndarray:
        return self.cutoff**2

    @property
    def inv_dr(self) -> np.ndarray:
        return (self.n_points - 1) / self.cutoff

    def friction(self, amplitude: np.ndarray) -> np.ndarray:
        """The Markovian limit γ_X(r) = ∫₀^∞ K_X dt = Σ_k a_Xk(r) τ_k (amu/ps), (n_type_pairs,
        n + 1), of one of the amplitude tables."""
        return np.einsum("tkn,k->tn", amplitude, self.relaxation_times)


@dataclass(frozen=True)
class PairTurnover:
    """What a new pair list did to the auxiliary variables: pairs that kept their ζ, pairs that
    drew ζ fresh from N(0, k_BT), pairs whose ζ was dropped."""

    kept: int
    fresh: int
    dropped: int


class PairMemory:
    """The auxiliary variables ζ (P, K, 3), √(kJ/mol), of the pair list ``keys`` (sorted int64
    i·N + j, i < j) and the sub-steps that advance them.

    ``kT`` (kJ/mol) is the bath of the OU part, ``dt`` (ps) the step of :meth:`step`, ``seed``
    the counter-based noise stream (the same seed, step and pair list give the same bits).
    """

    def __init__(
        self, tables: MemoryKernelTables, n_particles: int, kT: float, dt: float, seed: int = 0
    ) -> None:
        if n_particles < 1 or n_particles > 3_000_000_000:
            raise PairMemoryError(f"n_particles = {n_particles}: need 1 … 3e9 (i·N + j in int64)")
        if not (math.isfinite(kT) and kT >= 0.0):
            raise PairMemoryError(f"kT = {kT}: need a finite k_BT >= 0 kJ/mol")
        if not (math.isfinite(dt) and dt > 0.0):
            raise PairMemoryError(f"dt = {dt}: need a finite time step > 0 ps")
        if not 0 <= seed < 2**64:
            raise PairMemoryError(f"seed = {seed}: must lie in [0, 2**64)")
        self.tables = tables
        self.n_particles = int(n_particles)
        self.kT = float(kT)
        self.dt = float(dt)
        self.seed = int(seed)
        self._stream = np.uint64(mix64(np.uint64(self.seed) ^ _MEMORY_STREAM))
        self._root_par = np.sqrt(tables.amplitude_parallel)
        self._root_perp = (
            None
            if tables.amplitude_perpendicular is None
            else np.sqrt(tables.amplitude_perpendicular)
        )
        self._cutoff2 = tables.cutoff2
        self._inv_dr = tables.inv_dr
        self.keys = np.empty(0, dtype=np.int64)
        self.zeta = np.empty((0, tables.n_modes, 3))
        # i and j of each key, as the sweeps take them (no integer division per pair and sweep)
        self._first = np.empty(0, dtype=np.int64)
        self._second = np.empty(0, dtype=np.int64)
        self._ou_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def restore(self, keys: np.ndarray, zeta: np.ndarray) -> None:
        """Take over the pair list ``keys`` and its ζ (P, K, 3) of an earlier run (a state's
        ``memory_pairs``, ``memory_auxiliary``), to be carried over by :meth:`set_pairs`."""
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        zeta = np.ascontiguousarray(zeta, dtype=np.float64)
        if keys.ndim != 1 or zeta.shape != (keys.shape[0], self.tables.n_modes, 3):
            raise PairMemoryError(
                f"memory state: {keys.shape} pair keys and ζ of shape {zeta.shape}; need (P,) "
                f"and (P, {self.tables.n_modes}, 3) (the state comes from a model with "
                "another number of memory modes: drop state.memory_pairs/memory_auxiliary)"
            )
        if keys.size and (
            keys[0] < 0 or keys[-1] >= self.n_particles**2 or np.any(np.diff(keys) <= 0)
        ):
            raise PairMemoryError(
                "memory state: memory_pairs must be strictly increasing keys i*N + j of this "
                f"system (N = {self.n_particles})"
            )
        if not np.all(np.isfinite(zeta)):
            raise PairMemoryError("memory state: memory_auxiliary holds NaN or inf")
        self.keys = keys
        self.zeta = zeta
        self._first, self._second = np.divmod(keys, self.n_particles)

    # ---- noise keys: one stream for the OU sub-steps, one for fresh draws ------------------
    def _relax_key(self, step: int) -> np.uint64:
        return np.uint64(step_key(self._stream, np.int64(2 * step)))

    def _fresh_key(self, step: int) -> np.uint64:
        return np.uint64(step_key(self._stream, np.int64(2 * step + 1)))

    def _ou(self, duration: float) -> tuple[np.ndarray, np.ndarray]:
        # the engine asks for the same two durations every step: keep them
        cached = self._ou_cache.get(duration)
        if cached is not None:
            return cached
        decay = np.exp(-duration / self.tables.relaxation_times)
        amplitude = np.sqrt(self.kT * -np.expm1(-2.0 * duration / self.tables.relaxation_times))
        if len(self._ou_cache) < 8:
            self._ou_cache[duration] = (decay, amplitude)
        return decay, amplitude

    # ---- sub-steps -------------------------------------------------------------------------
    def set_pairs(self, keys: np.ndarray, step: int) -> PairTurnover:
        """Replace the pair list by ``keys`` (strictly increasing int64 i·N + j): pairs in both
        lists keep their ζ, new ones draw it fresh (keyed by ``step``), the others drop it."""
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        if keys.ndim != 1 or (keys.size and (keys[0] < 0 or keys[-1] >= self.n_particles**2)):
            raise PairMemoryError(
                f"pair keys must be a 1-d array of i*N + j with 0 <= i < j < N = {self.n_particles}"
            )
        first, second = np.divmod(keys, self.n_particles)
        if np.any(first >= second):
            raise PairMemoryError("pair keys must be i*N + j with i < j (each pair once)")
        zeta, kept = carry_over(
            self.keys, self.zeta, keys, self.n_particles, self._fresh_key(step), self.kT
        )
        if kept < 0:
            raise PairMemoryError("pair keys must be strictly increasing (sorted, no duplicates)")
        turnover = PairTurnover(kept, keys.shape[0] - kept, self.keys.shape[0] - kept)
        self.keys = keys
        self.zeta = zeta
        self._first, self._second = first, second
        return turnover

    def couple(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        masses: np.ndarray,
        types: np.ndarray,
        box: np.ndarray,
        duration: float,
        reverse: bool = False,
        relax_step: int | None = None,
        relax_duration: float | None = None,
    ) -> None:
        """The exact coupling flow over ``duration`` (ps), pair after pair, in place on
        ``velocities`` (nm/ps) and ζ; in reverse pair order with ``reverse``. With
        ``relax_step``, each pair's ζ also takes its OU update over ``relax_duration`` (ps,
        default ``duration``; noise keyed by that step): before its coupling in a forward
        sweep, after it in a reverse one."""
        decay, amplitude = self._ou(duration if relax_duration is None else relax_duration)
        memory_sweep(
            positions,
            velocities,
            masses,
            types,
            np.asarray(box, dtype=np.float64),
            self._first,
            self._second,
            self.zeta,
            self.tables.pair_table_index,
            self._cutoff2,
            self._inv_dr,
            self._root_par,
            self._root_perp,
            float(duration),
            bool(reverse),
            decay,
            amplitude,
            None if relax_step is None else self._relax_key(relax_step),
        )

    def relax(self, duration: float, step: int) -> None:
        """The exact OU update of every ζ over ``duration`` (ps), noise keyed by ``step``."""
        decay, amplitude = self._ou(duration)
        relax_auxiliary(
            self.zeta, self._first, self._second, decay, amplitude, self._relax_key(step)
        )

    def step(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        masses: np.ndarray,
        types: np.ndarray,
        box: np.ndarray,
        step: int,
        advance_conservative: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ) -> PairTurnover:
        """One step of Δt numbered ``step``: coupling Δt/2 in key order, then
        ``advance_conservative(positions, velocities)`` (the caller's velocity-Verlet step, in
        place, returning the new sorted pair keys), the carry-over of ζ to those pairs, then
        coupling Δt/2 in reverse order fused with the OU update of Δt."""
        half = 0.5 * self.dt
        self.couple(positions, velocities, masses, types, box, half)
        keys = advance_conservative(positions, velocities)
        turnover = self.set_pairs(keys, step)
        self.couple(positions, velocities, masses, types, box, half, True, step, self.dt)
        return turnover

    # ---- diagnostics -----------------------------------------------------------------------
    def pair_forces(self, positions: np.ndarray, types: np.ndarray, box: np.ndarray) -> np.ndarray:
        """F_ij = Σ_k B_k ζ_k on i of each listed pair (kJ mol⁻¹ nm⁻¹), (P, 3)."""
        return memory_pair_forces(
            positions,
            types,
            np.asarray(box, dtype=np.float64),
            self._first,
            self._second,
            self.zeta,
            self.tables.pair_table_index,
            self._cutoff2,
            self._inv_dr,
            self._root_par,
            self._root_perp,
        )

    def second_moments(self) -> np.ndarray:
        """⟨ζ_k,α²⟩ over listed pairs and components per mode (kJ/mol): k_BT in equilibrium."""
        return auxiliary_second_moments(self.zeta)

    def auxiliary_energy(self) -> float:
        """Σ_pairs Σ_k |ζ_k|²/2 (kJ/mol): with the kinetic energy, what the coupling keeps."""
        return 0.5 * float(np.sum(self.zeta * self.zeta))
