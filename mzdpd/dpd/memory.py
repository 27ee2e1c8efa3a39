"""Pairwise memory for the DPD engine: auxiliary variables ζ per pair and mode (issue 15).

Configure :class:`MemoryKernelTables` (τ_k and the mode amplitudes a_Xk(r) on the model's r
grid), hold the pair state in :class:`PairMemory`, and advance it with :meth:`PairMemory.step`
around a caller's velocity-Verlet step. The equations, units and exact sub-steps are those of
:mod:`mzdpd.kernels.memory`:

    K_X(r, t) = Σ_k a_Xk(r) e^{−t/τ_k}   (amu ps⁻², X = ∥, ⊥),   Σ_k a_Xk τ_k = γ_X(r),

for exponential modes; an oscillatory mode (ω_k > 0) contributes
e^{−t/τ_k}[a_Xk cos ω_k t + c_Xk sin(ω_k t)/(ω_k τ_k)] and τ_k(a + c)/(1 + ω_k²τ_k²) to γ, and
takes two auxiliary slots (y, z) with couplings b_y = √((a + c)/2), b_z = √((a − c)/2) and the
exact OU block update of its drift [[0, Ω], [−Ω, −2/τ]] (docs/design.md §11.5). ζ then has one
row per slot: an exponential mode's slot, or an oscillatory mode's two, in mode order.

and one step of Δt is

    [coupling Δt/2, pairs in key order]  velocity Verlet Δt  (new pair list, ζ carried over)
    [coupling Δt/2, reverse key order] [OU Δt].

Consecutive steps compose to the symmetric (Strang) splitting
OU(Δt/2) C(Δt/2) VV(Δt) C(Δt/2) OU(Δt/2): two OU half steps in a row are one OU step of Δt in
law. The OU sub-step of pair p commutes with the coupling of every other pair, so it is fused
into the reverse sweep. :class:`~mzdpd.dpd.engine.DPDEngine` runs a model with memory modes
the same way inside its compiled loop, its pair list and coupling sweeps from its one pair
traversal (in traversal order rather than key order; see its module doc); it uses this class
for the tables, the noise keys and the OU coefficients.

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
from mzdpd.model.memory_modes import oscillator_drift, slot_amplitudes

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
    model tables. ``frequencies`` ω_k (K,) rad/ps (None: all 0, every mode exponential) and
    the sine amplitudes c_Xk of oscillatory modes ``sine_amplitude_parallel``/``_perpendicular``
    (the shapes of the amplitudes, |c| ≤ a, 0 where ω_k = 0; None: zero).
    """

    relaxation_times: np.ndarray
    amplitude_parallel: np.ndarray
    amplitude_perpendicular: np.ndarray | None
    pair_table_index: np.ndarray
    cutoff: np.ndarray
    frequencies: np.ndarray | None = None
    sine_amplitude_parallel: np.ndarray | None = None
    sine_amplitude_perpendicular: np.ndarray | None = None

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
        omega = (
            np.zeros_like(tau)
            if self.frequencies is None
            else np.asarray(self.frequencies, dtype=np.float64)
        )
        if omega.shape != tau.shape or not np.all(np.isfinite(omega)) or np.any(omega < 0.0):
            raise PairMemoryError(
                f"frequencies {omega}: need one finite ω_k >= 0 rad/ps per relaxation time"
            )
        for component in ("parallel", "perpendicular"):
            name = f"sine_amplitude_{component}"
            if getattr(self, name) is None:
                continue
            a = tables.get(f"amplitude_{component}")
            c = np.asarray(getattr(self, name), dtype=np.float64)
            if a is None or c.shape != a.shape or not np.all(np.isfinite(c)):
                raise PairMemoryError(
                    f"{name}: need finite values of the shape of amplitude_{component}"
                )
            if np.any(np.abs(c) > a * (1.0 + 1e-12)) or np.any(c[:, omega == 0.0] != 0.0):
                raise PairMemoryError(
                    f"{name}: need |c_k(r)| <= a_k(r), and c = 0 for exponential modes (ω = 0)"
                )
            object.__setattr__(self, name, c)
        object.__setattr__(self, "relaxation_times", tau)
        object.__setattr__(self, "frequencies", omega)
        object.__setattr__(self, "amplitude_parallel", par)
        object.__setattr__(self, "pair_table_index", index)
        object.__setattr__(self, "cutoff", cutoff)
        if self.amplitude_perpendicular is not None:
            object.__setattr__(self, "amplitude_perpendicular", tables["amplitude_perpendicular"])

    @property
    def n_modes(self) -> int:
        return int(self.relaxation_times.shape[0])

    @property
    def slot_mode(self) -> np.ndarray:
        """The mode of each auxiliary slot (S,): one slot per exponential mode, two per
        oscillatory one, in mode order."""
        return np.repeat(np.arange(self.n_modes), np.where(self.frequencies > 0.0, 2, 1))

    @property
    def n_slots(self) -> int:
        return int(self.slot_mode.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.amplitude_parallel.shape[2] - 1)

    @property
    def cutoff2(self) -> np.ndarray:
        return self.cutoff**2

    @property
    def inv_dr(self) -> np.ndarray:
        return (self.n_points - 1) / self.cutoff

    def friction(
        self, amplitude: np.ndarray, sine_amplitude: np.ndarray | None = None
    ) -> np.ndarray:
        """The Markovian limit γ_X(r) = ∫₀^∞ K_X dt = Σ_k τ_k (a_Xk + c_Xk)/(1 + ω_k²τ_k²)
        (amu/ps), (n_type_pairs, n + 1), of one of the amplitude tables (and its sine table)."""
        if sine_amplitude is None and not np.any(self.frequencies):
            return np.einsum("tkn,k->tn", amplitude, self.relaxation_times)
        total = amplitude if sine_amplitude is None else amplitude + sine_amplitude
        tau = self.relaxation_times
        return np.einsum("tkn,k->tn", total, tau / (1.0 + (self.frequencies * tau) ** 2))

    def root_slot_amplitudes(self, component: str = "parallel") -> np.ndarray | None:
        """The couplings b_Xk(r) of the slots (n_type_pairs, S, n + 1), √(amu) ps⁻¹: √a for an
        exponential mode, √((a + c)/2) and √((a − c)/2) for an oscillatory one (None for
        no transverse memory)."""
        a = getattr(self, f"amplitude_{component}")
        if a is None:
            return None
        if not np.any(self.frequencies):
            return np.sqrt(a)
        c = getattr(self, f"sine_amplitude_{component}")
        c = np.zeros_like(a) if c is None else c
        rows = []
        for k in range(self.n_modes):
            if self.frequencies[k] == 0.0:
                rows.append(np.sqrt(a[:, k]))
            else:
                y, z = slot_amplitudes(a[:, k], c[:, k])
                rows.extend((np.sqrt(y), np.sqrt(z)))
        return np.stack(rows, axis=1)


@dataclass(frozen=True)
class PairTurnover:
    """What a new pair list did to the auxiliary variables: pairs that kept their ζ, pairs that
    drew ζ fresh from N(0, k_BT), pairs whose ζ was dropped."""

    kept: int
    fresh: int
    dropped: int


class PairMemory:
    """The auxiliary variables ζ (P, S, 3), √(kJ/mol), of the pair list ``keys`` (sorted int64
    i·N + j, i < j; S slots, :attr:`MemoryKernelTables.slot_mode`) and the sub-steps that
    advance them.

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
        self._root_par = tables.root_slot_amplitudes("parallel")
        self._root_perp = tables.root_slot_amplitudes("perpendicular")
        self._cutoff2 = tables.cutoff2
        self._inv_dr = tables.inv_dr
        self.n_slots = tables.n_slots
        self.keys = np.empty(0, dtype=np.int64)
        self.zeta = np.empty((0, self.n_slots, 3))
        # i and j of each key, as the sweeps take them (no integer division per pair and sweep)
        self._first = np.empty(0, dtype=np.int64)
        self._second = np.empty(0, dtype=np.int64)
        self._ou_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        slot_mode = tables.slot_mode
        self._partner = np.arange(self.n_slots, dtype=np.int64)
        for s in range(1, self.n_slots):
            if slot_mode[s] == slot_mode[s - 1]:  # the z slot of an oscillatory mode
                self._partner[s - 1], self._partner[s] = s, s - 1

    def restore(self, keys: np.ndarray, zeta: np.ndarray) -> None:
        """Take over the pair list ``keys`` and its ζ (P, K, 3) of an earlier run (a state's
        ``memory_pairs``, ``memory_auxiliary``), to be carried over by :meth:`set_pairs`."""
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        zeta = np.ascontiguousarray(zeta, dtype=np.float64)
        if keys.ndim != 1 or zeta.shape != (keys.shape[0], self.n_slots, 3):
            raise PairMemoryError(
                f"memory state: {keys.shape} pair keys and ζ of shape {zeta.shape}; need (P,) "
                f"and (P, {self.n_slots}, 3) (the state comes from a model with "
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
    @property
    def stream(self) -> np.uint64:
        """The memory's noise stream: the OU noise of step s is keyed by
        step_key(stream, 2s), the fresh draws of step s by step_key(stream, 2s + 1)."""
        return self._stream

    def _relax_key(self, step: int) -> np.uint64:
        return np.uint64(step_key(self._stream, np.int64(2 * step)))

    def fresh_key(self, step: int) -> np.uint64:
        """The noise key of the fresh draws of step ``step``."""
        return np.uint64(step_key(self._stream, np.int64(2 * step + 1)))

    def root_amplitudes(self) -> tuple[np.ndarray, np.ndarray, bool]:
        """(b∥, b⊥, has b⊥) as the kernels take them: the slot couplings (n_type_pairs, S,
        n + 1), √(amu) ps⁻¹, b⊥ zero (and unused) without transverse memory."""
        par = np.ascontiguousarray(self._root_par, dtype=np.float64)
        if self._root_perp is None:
            return par, np.zeros_like(par), False
        return par, np.ascontiguousarray(self._root_perp, dtype=np.float64), True

    def ou_step(self, duration: float) -> tuple[np.ndarray, np.ndarray]:
        """The exact OU step over ``duration`` per slot, ``ou`` (S, 4) = (M_kk, M_kq, L_kk,
        L_kq) and ``partner`` (S,) as :func:`~mzdpd.kernels.memory.ou_update` takes them."""
        # the engine asks for the same two durations every step: keep them
        cached = self._ou_cache.get(duration)
        if cached is not None:
            return cached
        tau = self.tables.relaxation_times
        decay = np.exp(-duration / tau)
        amplitude = np.sqrt(self.kT * -np.expm1(-2.0 * duration / tau))
        ou = np.zeros((self.n_slots, 4))
        s = 0
        for k in range(self.tables.n_modes):
            omega = self.tables.frequencies[k]
            if omega == 0.0:
                ou[s, 0], ou[s, 2] = decay[k], amplitude[k]
                s += 1
                continue
            # M = e^{Ah} = e^{−h/τ}[cos ωh 1 + (sin ωh/ω)(A + 1/τ)], L = √(k_BT(1 − M Mᵀ))
            drift, _ = oscillator_drift(tau[k], omega)
            shifted = drift + np.eye(2) / tau[k]
            m = decay[k] * (
                math.cos(omega * duration) * np.eye(2)
                + (math.sin(omega * duration) / omega) * shifted
            )
            w, v = np.linalg.eigh(self.kT * (np.eye(2) - m @ m.T))
            root = (v * np.sqrt(np.maximum(w, 0.0))) @ v.T  # symmetric square root
            ou[s] = (m[0, 0], m[0, 1], root[0, 0], root[0, 1])
            ou[s + 1] = (m[1, 1], m[1, 0], root[1, 1], root[1, 0])
            s += 2
        result = (ou, self._partner)
        if len(self._ou_cache) < 8:
            self._ou_cache[duration] = result
        return result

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
            self.keys, self.zeta, keys, self.n_particles, self.fresh_key(step), self.kT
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
        ou, partner = self.ou_step(duration if relax_duration is None else relax_duration)
        root_par, root_perp, has_perp = self.root_amplitudes()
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
            root_par,
            root_perp,
            has_perp,
            float(duration),
            bool(reverse),
            ou,
            partner,
            relax_step is not None,
            np.uint64(0) if relax_step is None else self._relax_key(relax_step),
        )

    def relax(self, duration: float, step: int) -> None:
        """The exact OU update of every ζ over ``duration`` (ps), noise keyed by ``step``."""
        ou, partner = self.ou_step(duration)
        relax_auxiliary(self.zeta, self._first, self._second, ou, partner, self._relax_key(step))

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
        root_par, root_perp, has_perp = self.root_amplitudes()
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
            root_par,
            root_perp,
            has_perp,
        )

    def second_moments(self) -> np.ndarray:
        """⟨ζ_k,α²⟩ over listed pairs and components per slot (kJ/mol): k_BT in equilibrium."""
        return auxiliary_second_moments(self.zeta)

    def auxiliary_energy(self) -> float:
        """Σ_pairs Σ_k |ζ_k|²/2 (kJ/mol): with the kinetic energy, what the coupling keeps."""
        return 0.5 * float(np.sum(self.zeta * self.zeta))
