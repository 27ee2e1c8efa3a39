"""What an IBI run records: per pair and iteration, per iteration, in all (docs/design.md §5)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mzdpd.dpd.engine import State
from mzdpd.estimators.boltzmann import PotentialTable
from mzdpd.estimators.rdf import EstimatorError
from mzdpd.model.cgmodel import CGModel, PairInteraction

__all__ = ["IBIIteration", "IBIPairRecord", "IBIResult"]


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class IBIPairRecord:
    """One pair (a, b) of one IBI iteration k: the potential U_k^p that was run and its g_k^p.

    r, potential, force : the pair's grid (nm), U_k^p (kJ/mol, U(r_c) = 0) and f = −dU/dr
        (kJ mol⁻¹ nm⁻¹).
    rdf_g, rdf_error : g_k^p and its block error in the target bins.
    error, error_noise : ε_k^p and noise_k^p (:mod:`mzdpd.estimators.ibi.driver`).
    n_updated : bins where the update ln(g_k/g_target) was applied.
    """

    type_a: str
    type_b: str
    r: np.ndarray
    potential: np.ndarray
    force: np.ndarray
    rdf_g: np.ndarray
    rdf_error: np.ndarray
    error: float
    error_noise: float
    n_updated: int

    def __post_init__(self) -> None:
        for name in ("r", "potential", "force", "rdf_g", "rdf_error"):
            object.__setattr__(self, name, _read_only(getattr(self, name)))

    @property
    def name(self) -> str:
        return f"{self.type_a}-{self.type_b}"


@dataclass(frozen=True, eq=False)
class IBIIteration:
    """One IBI iteration k: every pair's record and the run's pressure.

    pairs : one :class:`IBIPairRecord` per unordered type pair (a <= b by type index).
    error, error_noise : the pair-count weighted aggregate ε_k and noise_k
        (:mod:`mzdpd.estimators.ibi.driver`; for one type, those of the one pair).
    pressure, pressure_error : mean conservative pressure P_k and its block error, kJ mol⁻¹ nm⁻³.
    pressure_shift : amplitude A of the pressure ramp applied after this iteration (kJ/mol).
    production_steps, equilibration_steps : the engine steps of this iteration's run (0: not
        recorded, a checkpoint written before issue 17).
    wall_s, cpu_s : wall-clock and CPU (process, all threads) seconds of the iteration (engine
        runs and update; 0: not recorded).

    ``r``, ``potential``, ``force``, ``rdf_g``, ``rdf_error`` and ``n_updated`` are those of the
    one pair of a single-type IBI (an error with several pairs: use :meth:`pair`).
    """

    index: int
    pairs: tuple[IBIPairRecord, ...]
    error: float
    error_noise: float
    pressure: float
    pressure_error: float
    pressure_shift: float
    production_steps: int = 0
    equilibration_steps: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0

    def pair(self, a: str, b: str) -> IBIPairRecord:
        """The record of bead types ``a`` and ``b`` (either order)."""
        for p in self.pairs:
            if {p.type_a, p.type_b} == {a, b}:
                return p
        names = [p.name for p in self.pairs]
        raise EstimatorError(f"IBI iteration {self.index}: no pair {a}-{b} (pairs: {names})")

    @property
    def pair_errors(self) -> dict[str, float]:
        """ε_k^p by pair name ``"a-b"``."""
        return {p.name: p.error for p in self.pairs}

    def _single(self) -> IBIPairRecord:
        if len(self.pairs) != 1:
            raise EstimatorError(
                f"IBI iteration {self.index} has {len(self.pairs)} pairs "
                f"({[p.name for p in self.pairs]}): use iteration.pair(a, b)"
            )
        return self.pairs[0]

    @property
    def r(self) -> np.ndarray:
        return self._single().r

    @property
    def potential(self) -> np.ndarray:
        return self._single().potential

    @property
    def force(self) -> np.ndarray:
        return self._single().force

    @property
    def rdf_g(self) -> np.ndarray:
        return self._single().rdf_g

    @property
    def rdf_error(self) -> np.ndarray:
        return self._single().rdf_error

    @property
    def n_updated(self) -> int:
        return self._single().n_updated


@dataclass(frozen=True, eq=False)
class IBIResult:
    """What :meth:`IterativeBoltzmannInversion.run` returns.

    iterations : every iteration run (including resumed ones), in order.
    best_index : index into ``iterations`` of the smallest aggregate ε.
    converged : True when the convergence criterion was met (by every pair).
    status : ``"converged" | "stalled" | "diverged" | "max_iterations" | "max_steps"``.
    interactions : one :class:`~mzdpd.model.PairInteraction` per type pair, from the best
        iteration (conservative table and the runs' friction).
    tables : their :class:`~mzdpd.estimators.boltzmann.PotentialTable`, in the same order.
    model : the :class:`~mzdpd.model.CGModel` of the best iteration (the runs' friction).
    final_state : the engine state after the last iteration.
    warnings : messages also issued as :class:`EstimatorWarning`.

    ``pair`` and ``table`` are the interaction and table of a single-type IBI.
    """

    iterations: tuple[IBIIteration, ...]
    best_index: int
    converged: bool
    status: str
    interactions: tuple[PairInteraction, ...]
    tables: tuple[PotentialTable, ...]
    model: CGModel
    final_state: State
    warnings: tuple[str, ...]

    @property
    def best(self) -> IBIIteration:
        return self.iterations[self.best_index]

    @property
    def errors(self) -> np.ndarray:
        """Aggregate ε_k of every iteration."""
        return np.array([it.error for it in self.iterations])

    def pair_errors(self, a: str, b: str) -> np.ndarray:
        """ε_k^p of pair (a, b) in every iteration."""
        return np.array([it.pair(a, b).error for it in self.iterations])

    def _index(self, a: str, b: str) -> int:
        for i, p in enumerate(self.interactions):
            if p.key == frozenset((a, b)):
                return i
        raise EstimatorError(f"IBI result: no pair {a}-{b}")

    def interaction(self, a: str, b: str) -> PairInteraction:
        """The best iteration's :class:`PairInteraction` of bead types ``a`` and ``b``."""
        return self.interactions[self._index(a, b)]

    def table_of(self, a: str, b: str) -> PotentialTable:
        """The best iteration's :class:`PotentialTable` of bead types ``a`` and ``b``."""
        return self.tables[self._index(a, b)]

    @property
    def pair(self) -> PairInteraction:
        if len(self.interactions) != 1:
            raise EstimatorError("IBI result with several pairs: use result.interaction(a, b)")
        return self.interactions[0]

    @property
    def table(self) -> PotentialTable:
        if len(self.tables) != 1:
            raise EstimatorError("IBI result with several pairs: use result.table_of(a, b)")
        return self.tables[0]
