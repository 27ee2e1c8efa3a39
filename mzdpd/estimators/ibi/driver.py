"""Iterative Boltzmann inversion (IBI) with the built-in DPD engine: the driver (docs/design.md §5).

One potential per unordered bead-type pair (a, b), all updated from one engine run per
iteration. The single-type form (a 1-D target g(r), one pair A–A) is the special case T = 1.

Grid. The potential of pair p = (a, b) lives on ``r = [0, bin centres below r_c^p, r_c^p]`` of
the target RDF (equal bins from 0, the bins :class:`~mzdpd.analysis.RadialDistribution`
makes); each pair may have its own cutoff r_c^p.

Start. U₀^p = :func:`~mzdpd.estimators.boltzmann.boltzmann_inversion` of the target g^p
(−k_BT ln g with its repulsive core where g is not reliably positive).

Iteration k. Run the engine (integrator ``"shardlow"``, friction ``friction``) with the force
tables of every U_k^p: ``equilibration_steps`` steps, then n_k production steps sampling
every g_k^p every ``rdf_interval`` steps in the bins of the target (block errors over
``n_blocks`` blocks) and the mean conservative pressure P_k (thermo every ``rdf_interval``
steps; the virial of the conservative forces, :class:`~mzdpd.dpd.thermo.ThermoSeries`). Then
update every potential by the rule of :mod:`mzdpd.estimators.ibi.update` (damping α per bin,
``smooth_window`` blended by the update's signal to noise, the optional pressure ramp).
n_0 = ``production_steps``; n_k doubles (at most ``max_production_steps``, default 2 n_0) when
the last step's improvement is within the noise of the difference, or, once ε is within
``growth_reach`` x 2 of its floor (default: anywhere), within a few noise units
(:mod:`mzdpd.estimators.ibi.stopping`). The whole IBI has a budget of ``max_total_steps``
engine steps, by default max_iterations x (n_0 + ``equilibration_steps``): the engine time of
max_iterations runs of the first length, so runs that grow cost iterations, not time (64-star
melt, 20 x 22000 steps: about 65 s of one core). With ``checkpoint_dir`` every finished
iteration is saved (:mod:`mzdpd.estimators.ibi.checkpoint`) and a rerun resumes from the last.

Damping. α = ``alpha`` (default 1, the plain IBI step) in every bin, halved in the bins whose
update changed sign since the previous iteration without shrinking below half its size,
counting only bins where g_k − g_target is beyond 2 √(σ_k² + σ_target²) in both
(``damp_oscillations``; a residual within the noise flips sign at random and is not an
oscillation), and regrown by 1.25 where it kept its sign, up to ``overrelaxation`` x ``alpha``
(default 2): a residual that keeps its sign beyond the noise iteration after iteration is one
that the plain step under-corrects (the rising edge of a dense melt's first peak lost only
20–30 % of its residual per α = 1 step), and a longer step there is what a Newton step would
take; where the residual is back within the noise α returns to ``alpha``. The per-bin α is a
function of the recorded g_k, so a resumed run rebuilds it.

Error and its noise. Per pair p, with ∫ over the target bins (r < r_max)::

    ε_k^p     = ∫ |g_k^p − g_target^p| dr / ∫ g_target^p dr
    noise_k^p = √(2/π) ∫ √(σ_k^p² + σ_target^p²) dr / ∫ g_target^p dr

noise_k^p is the expected ε_k^p when g_k^p and g_target^p differ only by their (Gaussian,
independent bin) sampling errors: E|X| = √(2/π) s for X ~ N(0, s²). The iteration's aggregate
error weights the pairs by their pair counts P_p of the run (P_aa = N_a(N_a − 1)/2,
P_ab = N_a N_b), i.e. it is the error of the total pair distribution::

    ε_k = Σ_p P_p ∫ |g_k^p − g_target^p| dr / Σ_p P_p ∫ g_target^p dr      (same for noise_k)

For one type ε_k = ε_k^p.

Its standard error (the run's sampling noise alone, first order, bins independent)::

    σ_k^p = dr √(Σ_j σ_k,j^p²) / ∫ g_target^p dr        (aggregate: the same pair weights)

Measures of convergence. ε^p and noise^p measured the same way over each range of the pair
(:meth:`IterativeBoltzmannInversion.measures`): [0, r_c^p) (beyond r_c the potential is 0 and
IBI does not control g) and the first shell [0, first minimum of g_target^p)
(:func:`~mzdpd.estimators.ibi.stopping.first_shell_end`), or the given ``check_ranges``.

Stopping (exact rules in :mod:`mzdpd.estimators.ibi.stopping`). ``stop_rule =
"noise_difference"`` (default): converged when every pair has ε^p <= ``convergence_factor`` ·
noise^p (default 2) over each of its ranges; stalled only when the last three runs had the
maximum length and no open measure improved by more than σ_diff = √(σ_k² + σ_{k−1}²) (the noise
of the *difference* of two runs) in either of the last two iterations nor over the last three;
diverged when the aggregate ε grew beyond σ_diff 3 iterations in a row, or when the engine run
of an iteration blew up (:class:`~mzdpd.dpd.engine.SimulationBlowUp`, the updated potentials too
steep for ``dt``; if that happens in the first iteration, with nothing to keep, the exception
propagates); else stop after ``max_iterations`` runs or ``max_total_steps`` engine steps.
``stop_rule = "target_noise"``: the rule before issue 17 (fixed run length, stalled when the
error moved by less than the target's noise over two iterations), kept for comparison. A stall
warning gives g(r_c) of every pair whose target is not flat at the cutoff (docs/design.md §5).

The result's ``best_index`` is the iteration of smallest aggregate ε, and the result's pair
interactions are that iteration's potentials (the set that produced its g_k, all pairs together
since they act together), not the untested next update.

Units: r nm, U kJ/mol, f kJ mol⁻¹ nm⁻¹, P kJ mol⁻¹ nm⁻³, masses amu, friction amu/ps, k_BT kJ/mol.
"""

from __future__ import annotations

import math
import os
import time
import warnings as _warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.analysis import RadialDistribution, RDFResult, RDFSampler
from mzdpd.dpd.engine import DPDEngine, SimulationBlowUp, State
from mzdpd.estimators.boltzmann import PotentialTable, boltzmann_inversion, to_pair_interaction
from mzdpd.estimators.ibi.checkpoint import load_iterations, save_iteration
from mzdpd.estimators.ibi.records import IBIIteration, IBIPairRecord, IBIResult
from mzdpd.estimators.ibi.stopping import (
    IterationErrors,
    RDFError,
    StopRule,
    StopRuleName,
    error_sigma,
    first_shell_end,
    rdf_error,
)
from mzdpd.estimators.ibi.update import (
    damp_oscillations,
    force_from_potential,
    pair_update,
    pressure_ramp,
    shift_to_cutoff,
    updated_bins,
)
from mzdpd.estimators.rdf import EstimatorError, EstimatorWarning
from mzdpd.model.cgmodel import (
    CGModel,
    FrictionTerm,
    PairInteraction,
    TabulatedForce,
    TabulatedFriction,
    WeightFriction,
)

__all__ = ["IterativeBoltzmannInversion"]

_SQRT_2_PI = math.sqrt(2.0 / math.pi)
_DEFAULT_FRICTION = WeightFriction(4.5)


@dataclass(eq=False)
class _Pair:
    """Everything fixed about one type pair of an IBI run."""

    a: int
    b: int
    type_a: str
    type_b: str
    cutoff: float
    friction: FrictionTerm | None
    g_target: np.ndarray
    g_target_error: np.ndarray
    bi_table: PotentialTable
    k_end: int  # bins 0 .. k_end − 1 have centres below r_c
    grid: np.ndarray
    initial_potential: np.ndarray
    norm: float  # ∫ g_target dr
    target_noise: float

    @property
    def name(self) -> str:
        return f"{self.type_a}-{self.type_b}"


def _pair_lookup(
    value: Any, a: str, b: str, what: str, allowed: tuple[type, ...]
) -> Any:  # a value given for all pairs, or a mapping {(a, b): value}
    if isinstance(value, Mapping):
        for key, v in value.items():
            if not (isinstance(key, tuple) and len(key) == 2):
                raise EstimatorError(f"IBI: {what} keys must be (type_a, type_b) tuples, got {key}")
            if {key[0], key[1]} == {a, b}:
                return v
        raise EstimatorError(f"IBI: {what} has no entry for pair {a}-{b}")
    if value is not None and not isinstance(value, allowed):
        raise EstimatorError(f"IBI: {what} = {value!r} is not a {what} or a mapping of pairs")
    return value


class IterativeBoltzmannInversion:
    """IBI for one or several bead types; see the module docstring for every rule.

    Parameters
    ----------
    target_r : (n,) target bin centres, equal bins from 0, nm.
    target_g, target_g_error : the target RDF and its standard error: (n,) for one bead type, or
        (T, T, n) for T types (``RDFResult.g`` layout; entry [a, b] for a <= b is used).
    kT : k_BT, kJ/mol.
    cutoff : r_c, nm, within the target range: one value for every pair, or a mapping
        ``{(type_a, type_b): r_c}`` with one entry per unordered pair.
    bead_type : the name of the one type (str), or the T names (sequence) of a (T, T, n) target.
    mass : bead mass, amu: one value for every type or one per type.
    friction : the runs' parallel friction (amu/ps): one term for every pair or a mapping per
        pair (it does not change the static target, only how fast it is sampled).
    alpha : IBI damping α in (0, 1] (halved per bin where the update oscillates unless
        ``damp_oscillations`` is False).
    overrelaxation : the per-bin α regrows (by 1.25 per iteration) up to overrelaxation x
        ``alpha`` in bins whose residual keeps its sign beyond the noise, and falls back to
        ``alpha`` where the residual is within the noise (default 2; 1: never above alpha).
    max_iterations : maximum number of engine runs (iterations), including resumed ones.
    max_production_steps : longest production run of an iteration (default 2 x
        ``production_steps``; equal to it: fixed length).
    max_total_steps : budget of engine steps (production + equilibration) over all iterations
        (None: ``max_iterations`` x (``production_steps`` + ``equilibration_steps``), the
        engine time of max_iterations runs of the first length).
    stop_rule : ``"noise_difference"`` (default) or ``"target_noise"`` (the rule before issue
        17: fixed run length); see :mod:`mzdpd.estimators.ibi.stopping`.
    growth_sigmas, stall_sigmas : the rule's thresholds in units of σ_diff; growth_reach: runs
        grow on steps within growth_sigmas σ_diff only once ε <= growth_reach x
        convergence_factor x noise (else only on steps within stall_sigmas σ_diff; default
        inf: everywhere; :mod:`mzdpd.estimators.ibi.stopping`).
    pressure_target, pressure_alpha : the optional pressure ramp (None: off), one A for all
        pairs.
    smooth_window, noise_weighted_smoothing : Savitzky–Golay window of the update ΔU in bins
        (<= 3: off) and whether it is blended per bin with the raw update by its signal to
        noise (default; see :mod:`mzdpd.estimators.ibi.update`).
    dt : time step, ps. equilibration_steps, production_steps, rdf_interval : per iteration.
    seed : noise seed; iteration k uses ``seed + k``.
    n_blocks, n_sigma, g_floor, convergence_factor : error blocks, reliable-bin rule,
        converged threshold (module docstring).
    check_ranges : the ranges [r_lo, r_hi) nm besides [0, r_c^p) where every pair must also
        have ε <= convergence_factor x noise, both measured over that range alone
        (:meth:`error_in_range`), before the run counts as converged; the stop and run-length
        rules treat each range of each pair as one more measure. None (default): the first
        shell of each pair, [0, first minimum of its target g) (:func:`first_shell_end`;
        none when that is not inside r_c); ``()``: [0, r_c^p) alone.

    Raises
    ------
    EstimatorError
        For inconsistent targets, a cutoff outside the target range, or bad settings.
    """

    def __init__(
        self,
        target_r: np.ndarray,
        target_g: np.ndarray,
        target_g_error: np.ndarray,
        kT: float,
        cutoff: float | Mapping[tuple[str, str], float],
        *,
        bead_type: str | Sequence[str] = "A",
        mass: float | Sequence[float] = 1.0,
        friction: FrictionTerm | Mapping[tuple[str, str], FrictionTerm] = _DEFAULT_FRICTION,
        alpha: float = 1.0,
        max_iterations: int = 20,
        max_production_steps: int | None = None,
        max_total_steps: int | None = None,
        stop_rule: StopRuleName = "noise_difference",
        damp_oscillations: bool = True,
        overrelaxation: float = 2.0,
        growth_sigmas: float = 3.0,
        stall_sigmas: float = 1.0,
        growth_reach: float = math.inf,
        pressure_target: float | None = None,
        pressure_alpha: float = 0.1,
        smooth_window: int = 7,
        noise_weighted_smoothing: bool = True,
        dt: float = 0.02,
        equilibration_steps: int = 500,
        production_steps: int = 2000,
        rdf_interval: int = 10,
        seed: int = 0,
        n_blocks: int = 5,
        n_sigma: float = 3.0,
        g_floor: float = 1e-3,
        convergence_factor: float = 2.0,
        check_ranges: Sequence[tuple[float, float]] | None = None,
    ) -> None:
        self.r = np.asarray(target_r, dtype=np.float64)
        g_all = np.asarray(target_g, dtype=np.float64)
        ge_all = np.asarray(target_g_error, dtype=np.float64)
        n = self.r.size
        if self.r.ndim != 1 or n < 3:
            raise EstimatorError("IBI: target_r must be 1-D of length >= 3")
        if g_all.ndim == 1:
            g_all = g_all[None, None]
            if ge_all.ndim == 1:
                ge_all = ge_all[None, None]
        if g_all.ndim != 3 or g_all.shape[0] != g_all.shape[1] or g_all.shape[2] != n:
            raise EstimatorError(
                f"IBI: target_g must be ({n},) or (T, T, {n}) like target_r, got {g_all.shape}"
            )
        if ge_all.shape != g_all.shape:
            raise EstimatorError("IBI: target_g_error must have the shape of target_g")
        if not (np.all(np.isfinite(g_all)) and np.all(np.isfinite(ge_all))):
            raise EstimatorError("IBI: target_g or target_g_error holds NaN or inf")
        n_types = g_all.shape[0]
        names = (bead_type,) if isinstance(bead_type, str) else tuple(str(t) for t in bead_type)
        if len(names) != n_types or len(set(names)) != n_types:
            raise EstimatorError(
                f"IBI: the target has {n_types} bead types, bead_type gives {names}: give "
                f"{n_types} distinct names"
            )
        self.bead_types = names
        masses = (
            (float(mass),) * n_types
            if isinstance(mass, int | float)
            else tuple(float(m) for m in mass)
        )
        if len(masses) != n_types:
            raise EstimatorError(f"IBI: {len(masses)} masses for {n_types} bead types")
        self.masses = masses
        dr = self.r[1] - self.r[0]
        if not np.allclose(self.r, (np.arange(n) + 0.5) * dr, rtol=1e-9, atol=1e-12 * dr):
            raise EstimatorError("IBI: target_r must be the centres of equal bins from r = 0")
        self.dr = float(dr)
        self.r_max = float(n * dr)
        self.kT = float(kT)
        if not 0.0 < alpha <= 1.0:
            raise EstimatorError(f"IBI: alpha = {alpha} must lie in (0, 1]")
        if max_iterations < 1 or production_steps < rdf_interval or rdf_interval < 1:
            raise EstimatorError("IBI: need max_iterations >= 1, production_steps >= rdf_interval")
        if int(smooth_window) < 0:
            raise EstimatorError(f"IBI: smooth_window = {smooth_window} bins must be >= 0")
        self.alpha = float(alpha)
        self.max_iterations = int(max_iterations)
        self.pressure_target = None if pressure_target is None else float(pressure_target)
        self.pressure_alpha = float(pressure_alpha)
        self.smooth_window = int(smooth_window)
        self.noise_weighted_smoothing = bool(noise_weighted_smoothing)
        self.dt = float(dt)
        self.equilibration_steps = int(equilibration_steps)
        self.production_steps = int(production_steps)
        self.rdf_interval = int(rdf_interval)
        self.seed = int(seed)
        self.n_blocks = int(n_blocks)
        self.n_sigma = float(n_sigma)
        self.g_floor = float(g_floor)
        self.convergence_factor = float(convergence_factor)
        self.check_ranges = (
            None
            if check_ranges is None
            else tuple((float(lo), float(hi)) for lo, hi in check_ranges)
        )
        for lo, hi in self.check_ranges or ():
            if not (0.0 <= lo < hi and np.count_nonzero((self.r >= lo) & (self.r < hi)) > 0):
                raise EstimatorError(
                    f"IBI: check range [{lo:g}, {hi:g}) nm holds no target bin: give "
                    f"0 <= r_lo < r_hi with bins between 0 and {self.r_max:g} nm"
                )
        self.max_production_steps = int(
            2 * self.production_steps if max_production_steps is None else max_production_steps
        )
        if self.max_production_steps < self.production_steps:
            raise EstimatorError(
                f"IBI: max_production_steps = {self.max_production_steps} is below "
                f"production_steps = {self.production_steps}"
            )
        if stop_rule not in ("noise_difference", "target_noise"):
            raise EstimatorError(
                f"IBI: stop_rule = {stop_rule!r} must be noise_difference or target_noise"
            )
        if max_total_steps is not None and max_total_steps < 1:
            raise EstimatorError(f"IBI: max_total_steps = {max_total_steps} must be >= 1")
        # the default budget is that of max_iterations runs of the first length: runs that
        # grow near the floor buy their lower noise with fewer iterations, not more time
        self.max_total_steps = int(
            self.max_iterations * (self.production_steps + self.equilibration_steps)
            if max_total_steps is None
            else max_total_steps
        )
        self.stop_rule_name = stop_rule
        self.damp_oscillating_bins = bool(damp_oscillations)
        if not 1.0 <= overrelaxation <= 4.0:
            raise EstimatorError(f"IBI: overrelaxation = {overrelaxation} must lie in [1, 4]")
        self.overrelaxation = float(overrelaxation)
        self.growth_sigmas = float(growth_sigmas)
        self.stall_sigmas = float(stall_sigmas)
        self.growth_reach = float(growth_reach)

        self.pairs: tuple[_Pair, ...] = tuple(
            self._make_pair(a, b, g_all[a, b], ge_all[a, b], cutoff, friction)
            for a in range(n_types)
            for b in range(a, n_types)
        )
        self.ranges = tuple(self._ranges_of(p) for p in self.pairs)
        self._counts = np.ones(len(self.pairs))  # pair counts P_p, set by run()
        self.stop_rule = StopRule(
            base_steps=self.production_steps,
            max_steps=(
                self.production_steps if stop_rule == "target_noise" else self.max_production_steps
            ),
            max_iterations=self.max_iterations,
            max_total_steps=self.max_total_steps,
            convergence_factor=self.convergence_factor,
            growth_sigmas=self.growth_sigmas,
            stall_sigmas=self.stall_sigmas,
            growth_reach=self.growth_reach,
            rule=stop_rule,
            # the old rule's noise of a range measure: its pair's (the rule is for comparison)
            target_noise=tuple(
                p.target_noise
                for p, ranges in zip(self.pairs, self.ranges, strict=True)
                for _ in ranges
            ),
        )
        self._reset_damping()

    @classmethod
    def from_rdf(
        cls,
        rdf: RDFResult,
        kT: float,
        cutoff: float | Mapping[tuple[str, str], float],
        **options: Any,
    ) -> IterativeBoltzmannInversion:
        """IBI towards every pair of an RDF (an :class:`~mzdpd.estimators.RDFEstimate` names
        its types; for a plain ``RDFResult`` give ``bead_type``). ``options`` as in the
        constructor."""
        if "bead_type" not in options and hasattr(rdf, "type_names"):
            options["bead_type"] = tuple(rdf.type_names)
        return cls(
            np.asarray(rdf.r), np.asarray(rdf.g), np.asarray(rdf.g_error), kT, cutoff, **options
        )

    def _make_pair(
        self, a: int, b: int, g: np.ndarray, ge: np.ndarray, cutoff: Any, friction: Any
    ) -> _Pair:
        ta, tb = self.bead_types[a], self.bead_types[b]
        rc = _pair_lookup(cutoff, ta, tb, "cutoff", (int, float))
        if rc is None:
            raise EstimatorError(f"IBI: no cutoff for pair {ta}-{tb}")
        rc = float(rc)
        fr = _pair_lookup(friction, ta, tb, "friction", (WeightFriction, TabulatedFriction))
        try:
            bi = boltzmann_inversion(
                self.r, g, ge, self.kT, cutoff=rc, g_floor=self.g_floor, n_sigma=self.n_sigma
            )
        except EstimatorError as exc:
            raise EstimatorError(f"IBI pair {ta}-{tb}: {exc}") from None
        k_end = int(np.searchsorted(self.r, rc, side="left"))
        grid = np.concatenate([[0.0], self.r[:k_end], [rc]])
        if grid[1] <= 0.0 or grid[-2] >= rc:
            raise EstimatorError("IBI: degenerate grid")  # pragma: no cover
        norm = float(np.sum(g) * self.dr)
        if norm <= 0.0:
            raise EstimatorError(f"IBI: the target g of pair {ta}-{tb} is zero everywhere")
        pair = _Pair(
            a=a,
            b=b,
            type_a=ta,
            type_b=tb,
            cutoff=rc,
            friction=fr,
            g_target=g.copy(),
            g_target_error=ge.copy(),
            bi_table=bi,
            k_end=k_end,
            grid=grid,
            initial_potential=np.zeros(0),
            norm=norm,
            target_noise=_SQRT_2_PI * float(np.sum(ge) * self.dr) / norm,
        )
        pair.initial_potential = self._shift(pair, np.interp(grid, bi.r, bi.potential))
        return pair

    # ---- single-type conveniences ----------------------------------------------------------
    def _single(self) -> _Pair:
        if len(self.pairs) != 1:
            raise EstimatorError(
                f"IBI with {len(self.pairs)} pairs: this attribute is per pair, see ibi.pairs"
            )
        return self.pairs[0]

    @property
    def cutoff(self) -> float:
        """r_c of the one pair (single type); see ``pairs`` otherwise."""
        return self._single().cutoff

    @property
    def grid(self) -> np.ndarray:
        return self._single().grid

    @property
    def bi_table(self) -> PotentialTable:
        return self._single().bi_table

    @property
    def initial_potential(self) -> np.ndarray:
        return self._single().initial_potential

    @property
    def g_target(self) -> np.ndarray:
        return self._single().g_target

    @property
    def target_noise(self) -> float:
        """noise_target of the one pair; with several pairs the largest of them."""
        return max(p.target_noise for p in self.pairs)

    @property
    def bead_type(self) -> str:
        return self.bead_types[self._single().a]

    # ---- pieces ----------------------------------------------------------------------------
    @staticmethod
    def _shift(pair: _Pair, u: np.ndarray) -> np.ndarray:
        return shift_to_cutoff(pair.grid, pair.cutoff, u)

    @staticmethod
    def _force(pair: _Pair, u: np.ndarray) -> np.ndarray:
        return force_from_potential(pair.grid, u)

    def force_of(self, u: np.ndarray, pair: int = 0) -> np.ndarray:
        """f = −dU/dr on pair ``pair``'s grid (``np.gradient``, second order, non-uniform)."""
        return self._force(self.pairs[pair], u)

    def table_of(self, u: np.ndarray, note: str, pair: int = 0) -> PotentialTable:
        """The :class:`PotentialTable` of potential ``u`` on pair ``pair``'s grid."""
        p = self.pairs[pair]
        first = int(np.searchsorted(p.grid, p.bi_table.valid_from - 1e-12))
        return PotentialTable(
            r=p.grid,
            potential=u,
            force=self._force(p, u),
            valid_from=float(p.grid[min(first, p.grid.size - 1)]),
            cutoff=p.cutoff,
            method="iterative_boltzmann_inversion",
            notes=(note,),
            warnings=(),
        )

    def _model(self, potentials: Sequence[np.ndarray]) -> CGModel:
        pairs = tuple(
            PairInteraction(
                p.type_a,
                p.type_b,
                p.cutoff,
                TabulatedForce(p.grid.copy(), self._force(p, u)),
                p.friction,
            )
            for p, u in zip(self.pairs, potentials, strict=True)
        )
        return CGModel(self.bead_types, self.masses, pairs)

    def pair_error(self, pair: int, g: np.ndarray, g_error: np.ndarray) -> tuple[float, float]:
        """(ε^p, noise^p) of a measured g of pair ``pair`` against its target."""
        e = self.error_in_range(g, g_error, pair=pair)
        return e.error, e.noise

    def error_in_range(
        self,
        g: np.ndarray,
        g_error: np.ndarray,
        r_min: float = 0.0,
        r_max: float | None = None,
        pair: int = 0,
    ) -> RDFError:
        """ε, its noise floor and σ_ε (:func:`~mzdpd.estimators.ibi.stopping.rdf_error`) of a
        measured g of pair ``pair`` over the target bins with centres in [r_min, r_max) nm
        (None: to the end of the target); the same estimator as the stop rule's ε and noise."""
        p = self.pairs[pair]
        if r_min <= 0.0 and r_max is None:
            bins: slice | np.ndarray = slice(None)
        else:
            hi = math.inf if r_max is None else float(r_max)
            bins = (self.r >= r_min) & (self.r < hi)
        return rdf_error(g, g_error, p.g_target, p.g_target_error, self.dr, bins)

    def pair_error_sigma(self, pair: int, g_error: np.ndarray) -> float:
        """σ^p of ε^p from the block errors of a measured g of pair ``pair`` (module docstring)."""
        return error_sigma(np.asarray(g_error), self.dr, self.pairs[pair].norm)

    def _ranges_of(self, p: _Pair) -> tuple[tuple[float, float], ...]:
        """The ranges [r_lo, r_hi) nm over which pair p must be within its noise: [0, r_c^p)
        and the first shell [0, first minimum of g_target^p) (or the given check ranges)."""
        out = [(0.0, p.cutoff)]
        if self.check_ranges is None:
            shell = first_shell_end(self.r, p.g_target, p.cutoff)
            extra = [] if shell is None or shell >= p.cutoff else [(0.0, shell)]
        else:
            extra = list(self.check_ranges)
        out.extend(x for x in extra if x not in out)
        return tuple(out)

    def measures(self, pair: int, g: np.ndarray, g_error: np.ndarray) -> list[RDFError]:
        """ε, noise and σ_ε of a measured g of pair ``pair`` over each of its ranges
        (``ranges[pair]``: [0, r_c) first, then the first shell or the check ranges), each
        measured over its range alone (:meth:`error_in_range`): what the stop rule reads."""
        return [self.error_in_range(g, g_error, lo, hi, pair=pair) for lo, hi in self.ranges[pair]]

    # ---- per-bin damping -------------------------------------------------------------------
    def _reset_damping(self) -> None:
        self._alpha_bins = [np.full(p.k_end, self.alpha) for p in self.pairs]
        self._signs: list[np.ndarray | None] = [None] * len(self.pairs)

    def _damp(self, i: int, g: np.ndarray, g_error: np.ndarray) -> np.ndarray:
        """α per bin of pair ``i`` for the update from this g (and the sign it leaves)."""
        p = self.pairs[i]
        if not self.damp_oscillating_bins:
            return self._alpha_bins[i]
        ok = updated_bins(
            g, g_error, p.g_target, p.g_target_error, p.k_end,
            n_sigma=self.n_sigma, g_floor=self.g_floor,
        )  # fmt: skip
        # the sign of the update where it is beyond the noise (2 σ of g_k − g_target): a bin whose
        # residual is noise flips sign at random, and damping it would only slow the rest
        k = p.k_end
        diff = g[:k] - p.g_target[:k]
        significant = ok & (np.abs(diff) > 2.0 * np.hypot(g_error[:k], p.g_target_error[:k]))
        safe = np.where(significant, g[:k], 1.0) / np.where(significant, p.g_target[:k], 1.0)
        sign = np.where(significant, np.log(safe), 0.0)
        self._alpha_bins[i] = damp_oscillations(
            self._alpha_bins[i], sign, self._signs[i], alpha_min=self.alpha / 64.0,
            alpha_max=self.overrelaxation * self.alpha, alpha_rest=self.alpha,
        )  # fmt: skip
        self._signs[i] = sign
        return self._alpha_bins[i]

    def alpha_bins(self, pair: int = 0) -> np.ndarray:
        """The current α per bin (bins below r_c) of pair ``pair``."""
        return self._alpha_bins[pair].copy()

    def error(self, g: np.ndarray, g_error: np.ndarray) -> tuple[float, float]:
        """(ε, noise) of a measured RDF against the target: for a 1-D g of a single-type IBI
        the pair's; for (T, T, n) arrays the pair-count weighted aggregate (module docstring),
        with the counts of the last :meth:`run` (equal weights before)."""
        g, g_error = np.asarray(g), np.asarray(g_error)
        if g.ndim == 1:
            self._single()
            return self.pair_error(0, g, g_error)
        per = [self.pair_error(i, g[p.a, p.b], g_error[p.a, p.b]) for i, p in enumerate(self.pairs)]
        return self._aggregate(per)

    def _aggregate(self, per: Sequence[tuple[float, float]]) -> tuple[float, float]:
        if len(per) == 1:  # one pair: its own numbers, not a weighted mean rounded off by an ulp
            return per[0]
        w = self._counts * np.array([p.norm for p in self.pairs])
        eps = np.array([e for e, _ in per])
        noise = np.array([s for _, s in per])
        return float(np.sum(w * eps) / np.sum(w)), float(np.sum(w * noise) / np.sum(w))

    def pressure_shift(self, pressure: float, density: float) -> float:
        """Amplitude A (kJ/mol) of the pressure ramp for a run at ``pressure`` and number
        density ``density`` (nm⁻³); 0 without a pressure target."""
        return pressure_ramp(
            pressure, density, target=self.pressure_target, alpha=self.pressure_alpha, kT=self.kT
        )

    def update(
        self,
        u: np.ndarray | Sequence[np.ndarray],
        g: np.ndarray,
        g_error: np.ndarray,
        pressure: float,
        density: float,
        alpha_bins: Sequence[np.ndarray] | None = None,
    ) -> tuple[Any, float, Any]:
        """U_{k+1} from U_k and g_k (and P_k): (U_{k+1}, pressure ramp A, bins updated).

        ``alpha_bins``: α per bin below r_c, one array per pair (the run's per-bin damping);
        None: the scalar ``alpha`` everywhere.

        Single type: ``u`` and ``g`` 1-D, U_{k+1} an array and the bins an int. Several types:
        ``u`` one array per pair, ``g`` (T, T, n); U_{k+1} and the bins are lists per pair.
        """
        a = self.pressure_shift(pressure, density)
        single = np.asarray(g).ndim == 1
        if single:
            self._single()
            us, gs, ges = [u], [np.asarray(g)], [np.asarray(g_error)]
        else:
            us = list(u)
            gs = [np.asarray(g)[p.a, p.b] for p in self.pairs]
            ges = [np.asarray(g_error)[p.a, p.b] for p in self.pairs]
        out, n_up = [], []
        for i, (p, up, gp, gep) in enumerate(zip(self.pairs, us, gs, ges, strict=True)):
            v, n = pair_update(
                np.asarray(up, dtype=np.float64),
                gp,
                gep,
                p.g_target,
                p.g_target_error,
                self.r,
                p.grid,
                p.k_end,
                alpha=self.alpha if alpha_bins is None else alpha_bins[i],
                kT=self.kT,
                n_sigma=self.n_sigma,
                g_floor=self.g_floor,
                smooth_window=self.smooth_window,
                noise_weighted=self.noise_weighted_smoothing,
            )
            if a != 0.0:
                v = v + a * (1.0 - p.grid / p.cutoff)
            out.append(self._shift(p, v))
            n_up.append(n)
        if single:
            return out[0], a, n_up[0]
        return out, a, n_up

    def _iterate(
        self, index: int, potentials: list[np.ndarray], state: State, production_steps: int
    ) -> tuple[IBIIteration, list[np.ndarray], State]:
        t0, c0 = time.perf_counter(), time.process_time()
        engine = DPDEngine(
            self._model(potentials),
            integrator="shardlow",
            dt=self.dt,
            kT=self.kT,
            seed=self.seed + index,
        )
        # the forces a state carries are those of the potentials that made it: under the new
        # ones they are recomputed, as in a run resumed from a checkpoint (which stores none)
        state = state.copy()
        state.forces = None
        if self.equilibration_steps > 0:
            state = engine.run(state, self.equilibration_steps, thermo_interval=100).state
        rdf = RadialDistribution(len(self.bead_types), self.r_max, self.r.size)
        run = engine.run(
            state,
            production_steps,
            thermo_interval=self.rdf_interval,
            samplers=[RDFSampler(rdf, self.rdf_interval)],
        )
        res = rdf.result(self.n_blocks)
        # the conservative virial: the mean of the dissipative and random parts is a Δt artefact
        p = np.asarray(run.thermo.pressure_conservative)[1:]
        pressure = float(np.mean(p))
        blocks = np.array([b.mean() for b in np.array_split(p, self.n_blocks) if b.size])
        p_err = float(np.std(blocks, ddof=1) / math.sqrt(blocks.size)) if blocks.size > 1 else 0.0
        density = run.state.n_particles / run.state.volume
        g_all, ge_all = np.array(res.g), np.array(res.g_error)
        alpha_bins = [
            self._damp(i, g_all[p.a, p.b], ge_all[p.a, p.b]) for i, p in enumerate(self.pairs)
        ]
        u_next, a, n_up = self.update(potentials, g_all, ge_all, pressure, density, alpha_bins)
        records, per = [], []
        for i, pair in enumerate(self.pairs):
            g, ge = g_all[pair.a, pair.b], ge_all[pair.a, pair.b]
            eps, noise = self.pair_error(i, g, ge)
            per.append((eps, noise))
            records.append(
                IBIPairRecord(
                    type_a=pair.type_a,
                    type_b=pair.type_b,
                    r=pair.grid,
                    potential=potentials[i],
                    force=self._force(pair, potentials[i]),
                    rdf_g=g,
                    rdf_error=ge,
                    error=eps,
                    error_noise=noise,
                    n_updated=n_up[i],
                )
            )
        eps, noise = self._aggregate(per)
        record = IBIIteration(
            index=index,
            pairs=tuple(records),
            error=eps,
            error_noise=noise,
            pressure=pressure,
            pressure_error=p_err,
            pressure_shift=a,
            production_steps=int(production_steps),
            equilibration_steps=self.equilibration_steps,
            wall_s=time.perf_counter() - t0,
            cpu_s=time.process_time() - c0,
        )
        return record, u_next, run.state

    # ---- the loop ----------------------------------------------------------------------------
    def _cutoff_note(self) -> str:
        """g(r_c) of every pair (the target near its cutoff): IBI cannot flatten a g that is
        not 1 at r_c with a potential that is 0 there (docs/design.md §5)."""
        parts = []
        for p in self.pairs:
            gc, sc = p.bi_table.g_at_cutoff, p.bi_table.g_at_cutoff_error
            if gc is None:
                continue
            inside = sc is not None and abs(gc - 1.0) > max(3.0 * sc, 0.01)
            parts.append(
                f"g(r_c = {p.cutoff:g} nm) = {gc:.3g}"
                + (f" ± {sc:.2g}" if sc is not None else "")
                + (f" for {p.name}" if len(self.pairs) > 1 else "")
                + (" (the cutoff is inside the structure)" if inside else "")
            )
        # self-contained: the user is told what to do, not sent to a document
        return (", ".join(parts) or "g(r_c) not known") + (
            "; a potential that is 0 at the cutoff cannot flatten a g(r) that is not 1 there: "
            "move estimate.cutoff out to where g(r) = 1 within its noise, or sample the target "
            "longer if its noise is large"
        )

    def history(self, records: Sequence[IBIIteration]) -> list[IterationErrors]:
        """The records as the stop rule reads them (:mod:`mzdpd.estimators.ibi.stopping`)."""
        w = self._counts * np.array([p.norm for p in self.pairs])
        out = []
        for it in records:
            sigma = tuple(self.pair_error_sigma(i, rec.rdf_error) for i, rec in enumerate(it.pairs))
            # the aggregate's σ: pair weights as for ε, independent pairs
            agg_sigma = float(np.sqrt(np.sum((w * np.array(sigma)) ** 2)) / np.sum(w))
            errors, noises, sigmas = [], [], []
            for i, rec in enumerate(it.pairs):  # one measure per pair and range
                for e in self.measures(i, rec.rdf_g, rec.rdf_error):
                    errors.append(e.error)
                    noises.append(e.noise)
                    sigmas.append(e.sigma)
            steps = it.production_steps or self.production_steps
            eq = it.equilibration_steps if it.production_steps else self.equilibration_steps
            out.append(
                IterationErrors(
                    error=tuple(errors),
                    noise=tuple(noises),
                    sigma=tuple(sigmas),
                    aggregate=it.error,
                    aggregate_sigma=agg_sigma,
                    production_steps=steps,
                    total_steps=steps + eq,
                )
            )
        return out

    def _status(self, records: list[IBIIteration]) -> str | None:
        return self.stop_rule.status(self.history(records))

    def run(
        self, initial_state: State, checkpoint_dir: str | os.PathLike[str] | None = None
    ) -> IBIResult:
        """Iterate until a stop rule (module docstring) and return an :class:`IBIResult`.

        ``initial_state`` holds particles of every bead type (at least two of a type for its
        own pair) in a box whose half-edge exceeds every cutoff and r_max.
        """
        types = np.asarray(initial_state.types)
        if types.size and (types.min() < 0 or types.max() >= len(self.bead_types)):
            raise EstimatorError(
                f"IBI: the state has type indices outside [0, {len(self.bead_types)})"
            )
        counts = RadialDistribution(len(self.bead_types), self.r_max, self.r.size)
        pair_counts = counts.reference_pairs(types)
        self._counts = np.array([float(pair_counts[p.a, p.b]) for p in self.pairs])
        empty = [p.name for p, c in zip(self.pairs, self._counts, strict=True) if c <= 0]
        if empty:
            raise EstimatorError(
                f"IBI: the initial state has no particle pairs of {empty}: give it enough beads "
                "of every type"
            )
        messages: list[str] = []
        for p in self.pairs:
            messages.extend(
                m if len(self.pairs) == 1 else f"pair {p.name}: {m}" for m in p.bi_table.warnings
            )
        n_bi = len(messages)
        directory = None if checkpoint_dir is None else Path(checkpoint_dir)
        loaded = (
            None
            if directory is None
            else load_iterations(
                directory, [(p.type_a, p.type_b, p.grid) for p in self.pairs], self.bead_types[0]
            )
        )
        if loaded is None:
            records: list[IBIIteration] = []
            u = [p.initial_potential for p in self.pairs]
            state = initial_state.copy()
        else:
            records, u, state = loaded
        self._reset_damping()
        for it in records:  # rebuild the per-bin damping the recorded g_k left
            for i, rec in enumerate(it.pairs):
                self._damp(i, np.asarray(rec.rdf_g), np.asarray(rec.rdf_error))
        status = self._status(records) if records else None
        blow_up = None
        while status is None:
            index = len(records)
            steps = self.stop_rule.next_steps(self.history(records))
            try:
                record, u, state = self._iterate(index, u, state, steps)
            except SimulationBlowUp as exc:
                if not records:
                    raise SimulationBlowUp(
                        exc.step,
                        exc.quantity,
                        f"IBI iteration {index} (no iteration finished, nothing to keep): "
                        f"{exc.detail}",
                        exc.fix,
                    ) from None
                blow_up = (index, exc)
                status = "diverged"
                break
            records.append(record)
            if directory is not None:
                directory.mkdir(parents=True, exist_ok=True)
                save_iteration(directory / f"iteration_{index:03d}.npz", record, u, state)
            status = self._status(records)
        best = int(np.argmin([it.error for it in records]))
        last = records[-1]
        open_pairs = []
        for i, p in enumerate(last.pairs):
            for (lo, hi), e in zip(
                self.ranges[i], self.measures(i, p.rdf_g, p.rdf_error), strict=True
            ):
                if not e.error <= self.convergence_factor * e.noise:
                    open_pairs.append(
                        f"{p.name} over [{lo:g}, {hi:.3g}) nm ({e.error:.3g} > "
                        f"{self.convergence_factor:g} x {e.noise:.3g})"
                    )
        if blow_up is not None:
            messages.append(
                f"IBI diverged: the DPD run of iteration {blow_up[0]} blew up ({blow_up[1]}); "
                f"the updated potentials are too steep for dt = {self.dt:g} ps; keeping the "
                f"best iteration {best} (error {records[best].error:.3g}); lower alpha, use a "
                "smaller dt or check the target"
            )
        elif status == "diverged":
            messages.append(
                f"IBI diverged: the RDF error grew 3 iterations in a row (now {last.error:.3g}); "
                f"keeping the best iteration {best} (error {records[best].error:.3g}); "
                "lower alpha or sample longer"
            )
        elif status == "stalled":
            moved = (
                f"less than the target noise ({self.target_noise:.3g}) over two iterations"
                if self.stop_rule_name == "target_noise"
                else "no more than the noise of the difference of two runs over three "
                f"iterations at the longest run ({self.max_production_steps} steps)"
            )
            messages.append(
                f"IBI stalled at error {last.error:.3g} > {self.convergence_factor:g} x noise "
                f"{last.error_noise:.3g} (pairs not converged: {', '.join(open_pairs)}): the "
                f"error moved by {moved}; {self._cutoff_note()}"
            )
        elif status in ("max_iterations", "max_steps"):
            budget = (
                f"{self.max_iterations} iterations"
                if status == "max_iterations"
                else f"the budget of {self.max_total_steps} engine steps"
            )
            messages.append(
                f"IBI did not converge in {budget}: error "
                f"{last.error:.3g} > {self.convergence_factor:g} x noise {last.error_noise:.3g}"
                f" (pairs not converged: {', '.join(open_pairs)}); {self._cutoff_note()}"
            )
        for m in messages[n_bi:]:
            _warnings.warn(m, EstimatorWarning, stacklevel=2)
        tables, interactions = [], []
        for i, p in enumerate(self.pairs):
            table = self.table_of(
                records[best].pairs[i].potential, f"IBI iteration {best}, status {status}", i
            )
            tables.append(table)
            interactions.append(
                to_pair_interaction(table, p.type_a, p.type_b, friction_parallel=p.friction)
            )
        model = CGModel(self.bead_types, self.masses, tuple(interactions))
        return IBIResult(
            iterations=tuple(records),
            best_index=best,
            converged=status == "converged",
            status=status,
            interactions=tuple(interactions),
            tables=tuple(tables),
            model=model,
            final_state=state,
            warnings=tuple(messages),
        )
