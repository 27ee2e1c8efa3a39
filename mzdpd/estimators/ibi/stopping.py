"""When IBI stops and how long each iteration runs (docs/design.md §5; issue 17).

A pure rule over the history of an IBI run: per iteration k and measure p the error ε_k^p, its
noise floor noise_k^p (the ε expected from sampling noise alone, see
:mod:`mzdpd.estimators.ibi.driver`), the standard error σ_k^p of ε_k^p itself and the
production steps n_k of the run. A measure is one pair over one range: the driver gives each
pair [0, r_c) and its first shell [0, :func:`first_shell_end`), so "every pair" below reads
"every pair over each of its ranges". No engine: the driver feeds it its records, the tests feed it
synthetic sequences.

Noise of a step. ε_k^p and ε_{k−1}^p come from independent runs, so the noise of their
difference is σ_diff = √(σ_k² + σ_{k−1}²) (the target's error is common to both and cancels).
Progress of pair p in iteration k: Δ_k^p = ε_{k−1}^p − ε_k^p.

Rule ``"noise_difference"`` (the default). After iteration k, in this order:

* **converged** when every pair has ε_k^p <= ``convergence_factor`` · noise_k^p;
* **diverged** when the aggregate ε grew by more than its σ_diff in 3 iterations in a row;
* **max_iterations** / **max_steps** when the budget of iterations or of total engine steps
  (production + equilibration of every run) is spent;
* **stalled** when the last w = ``stall_window`` (3) runs had the maximum length and every
  pair not yet converged made no progress beyond the noise in either of the last two
  iterations (Δ_k^p <= ``stall_sigmas`` · σ_diff and Δ_{k−1}^p <= ``stall_sigmas`` · σ_diff)
  nor over the last w (ε_{k−w}^p − ε_k^p <= ``stall_sigmas`` · √(σ_{k−w}² + σ_k²)): at the
  longest run allowed, the residual is not moving (often a cutoff inside the structure). Two
  steps alone stopped a 64-star first shell at 2.3 x its noise that was still falling by
  less than σ_diff per step; a fall over three iterations is seen;
* otherwise go on. The next run is twice as long (at most ``max_steps``) when no open pair
  improved by more than ``stall_sigmas`` · σ_diff in the last iteration (the step cannot be
  seen at this run length, σ ∝ 1/√n_k, and the stall test needs to see it), or when the error
  is within reach of the floor (some open pair has ε_k^p <= ``growth_reach`` ·
  ``convergence_factor`` · noise_k^p) and no open pair improved by more than
  ``growth_sigmas`` · σ_diff (near the floor a longer run lowers the floor and shows the last
  small steps); else it keeps its length. Far above the floor the update steers by the large
  residual, which a short run measures well enough: a longer run there costs time and buys
  nothing (the floor is then often the target's own noise, which no CG run lowers). The default
  ``growth_reach`` = inf keeps the 3 σ_diff growth everywhere: with a finite reach a target IBI
  cannot match (far above the floor, steps that wander by 1–3 σ_diff) kept short runs and ran
  to ``max_iterations`` instead of stalling.

Rule ``"target_noise"`` (the rule before issue 17, kept for comparison): fixed run length;
stalled when each of the last two changes of ε^p and their sum are within the target noise
noise_target^p; diverged when the aggregate ε grew 3 times in a row; max_iterations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "IterationErrors",
    "RDFError",
    "StopRule",
    "error_sigma",
    "first_shell_end",
    "rdf_error",
]

StopRuleName = Literal["noise_difference", "target_noise"]


@dataclass(frozen=True)
class IterationErrors:
    """What the rule needs of one finished iteration.

    error, noise, sigma : per pair ε^p, noise^p (floor) and σ^p (standard error of ε^p).
    aggregate, aggregate_sigma : the aggregate ε and its standard error.
    production_steps, total_steps : the run's production steps, and production +
        equilibration steps of this run.
    """

    error: tuple[float, ...]
    noise: tuple[float, ...]
    sigma: tuple[float, ...]
    aggregate: float
    aggregate_sigma: float
    production_steps: int
    total_steps: int


@dataclass(frozen=True)
class StopRule:
    """The stop and run-length rule (module docstring).

    base_steps, max_steps : the first run's production steps and the longest allowed.
    max_iterations : iteration budget. max_total_steps : engine-step budget (None: none).
    growth_sigmas, stall_sigmas, growth_reach : the run-length and stall thresholds (module
        docstring). stall_window : w, the longest runs a stall needs (module docstring).
    target_noise : per pair noise_target^p (rule ``"target_noise"`` only).
    """

    base_steps: int
    max_steps: int
    max_iterations: int
    max_total_steps: int | None = None
    convergence_factor: float = 2.0
    growth_sigmas: float = 3.0
    stall_sigmas: float = 1.0
    growth_reach: float = math.inf
    stall_window: int = 3
    rule: StopRuleName = "noise_difference"
    target_noise: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.rule not in ("noise_difference", "target_noise"):
            raise ValueError(f"IBI: unknown stop rule {self.rule!r}")
        if not 1 <= self.base_steps <= self.max_steps:
            raise ValueError("IBI: need 1 <= production steps <= maximum production steps")

    # ---- pieces ----------------------------------------------------------------------------
    @staticmethod
    def _progress(history: Sequence[IterationErrors], k: int, p: int) -> tuple[float, float]:
        """(Δ_k^p, σ_diff) of pair p between iterations k − 1 and k."""
        a, b = history[k - 1], history[k]
        return a.error[p] - b.error[p], math.hypot(a.sigma[p], b.sigma[p])

    def _open(self, it: IterationErrors) -> list[int]:
        cf = self.convergence_factor
        return [p for p in range(len(it.error)) if not it.error[p] <= cf * it.noise[p]]

    # ---- the rule --------------------------------------------------------------------------
    def status(self, history: Sequence[IterationErrors]) -> str | None:
        """The stop status after the last iteration of ``history``, or None to go on."""
        if not history:
            return None
        last = history[-1]
        k = len(history) - 1
        open_pairs = self._open(last)
        if not open_pairs:
            return "converged"
        if self.rule == "target_noise":
            return self._status_target_noise(history, open_pairs)
        if k >= 3 and all(
            history[j].aggregate - history[j - 1].aggregate
            > math.hypot(history[j].aggregate_sigma, history[j - 1].aggregate_sigma)
            for j in (k, k - 1, k - 2)
        ):
            return "diverged"
        if len(history) >= self.max_iterations:
            return "max_iterations"
        if self.max_total_steps is not None and (
            sum(it.total_steps for it in history) >= self.max_total_steps
        ):
            return "max_steps"
        w = self.stall_window
        if k >= w and all(it.production_steps >= self.max_steps for it in history[-w:]):
            moving = False
            for p in open_pairs:
                for j in (k, k - 1):
                    delta, s = self._progress(history, j, p)
                    if delta > self.stall_sigmas * s:
                        moving = True
                # a slow fall, each step within the noise, shows over the window
                a, b = history[k - w], last
                fall, s = a.error[p] - b.error[p], math.hypot(a.sigma[p], b.sigma[p])
                if fall > self.stall_sigmas * s:
                    moving = True
            if not moving:
                return "stalled"
        return None

    def _status_target_noise(
        self, history: Sequence[IterationErrors], open_pairs: list[int]
    ) -> str | None:
        eps = [it.aggregate for it in history]
        if len(eps) >= 4 and all(eps[-i] > eps[-i - 1] for i in (1, 2, 3)):
            return "diverged"
        if len(history) >= 3:
            stalled = True
            for p in open_pairs:
                e = [it.error[p] for it in history[-3:]]
                steps = (e[2] - e[1], e[1] - e[0], e[2] - e[0])
                if max(abs(x) for x in steps) > self.target_noise[p]:
                    stalled = False
            if stalled:
                return "stalled"
        if len(history) >= self.max_iterations:
            return "max_iterations"
        if self.max_total_steps is not None and (
            sum(it.total_steps for it in history) >= self.max_total_steps
        ):
            return "max_steps"
        return None

    def next_steps(self, history: Sequence[IterationErrors]) -> int:
        """Production steps of the next run (module docstring)."""
        if not history or self.rule == "target_noise":
            return self.base_steps
        last = history[-1]
        if len(history) < 2:
            return last.production_steps
        k = len(history) - 1
        open_pairs = self._open(last) or list(range(len(last.error)))
        reach = self.growth_reach * self.convergence_factor
        near = any(last.error[p] <= reach * last.noise[p] for p in open_pairs)
        sigmas = self.growth_sigmas if near else self.stall_sigmas
        clear = False
        for p in open_pairs:
            delta, s = self._progress(history, k, p)
            if delta > sigmas * s:
                clear = True
        if clear:
            return last.production_steps
        return int(min(self.max_steps, 2 * last.production_steps))


def error_sigma(g_error: np.ndarray, dr: float, norm: float) -> float:
    """σ of ε = ∫|g − g_t| dr / ∫ g_t dr from the block errors σ_j of g (first order, bins
    independent): σ_ε = dr √(Σ_j σ_j²) / ∫ g_t dr (dimensionless)."""
    return float(dr * math.sqrt(float(np.sum(np.square(g_error))))) / norm


@dataclass(frozen=True)
class RDFError:
    """ε of a measured g against its target over a range of bins, with the noise floor and the
    standard error of ε measured the same way (same bins, same normalisation)::

        ε     = ∫ |g − g_t| dr / ∫ g_t dr
        noise = √(2/π) ∫ √(σ² + σ_t²) dr / ∫ g_t dr      (E|X| = √(2/π) s, X ~ N(0, s²))
        σ_ε   = dr √(Σ_j σ_j²) / ∫ g_t dr

    all dimensionless; ∫ over the bins of the range. ``ratio`` = ε / noise.
    """

    error: float
    noise: float
    sigma: float

    @property
    def ratio(self) -> float:
        return self.error / self.noise if self.noise > 0 else math.inf


def rdf_error(
    g: np.ndarray,
    g_error: np.ndarray,
    g_target: np.ndarray,
    g_target_error: np.ndarray,
    dr: float,
    bins: np.ndarray | slice | None = None,
) -> RDFError:
    """:class:`RDFError` of ``g`` (block errors ``g_error``) against ``g_target`` over ``bins``
    (a mask or slice of the target bins; None: all), bin width ``dr`` nm."""
    sel = slice(None) if bins is None else bins
    g, ge = np.asarray(g, dtype=np.float64)[sel], np.asarray(g_error, dtype=np.float64)[sel]
    gt = np.asarray(g_target, dtype=np.float64)[sel]
    gte = np.asarray(g_target_error, dtype=np.float64)[sel]
    norm = float(np.sum(gt) * dr)
    if norm <= 0.0:
        raise ValueError("IBI: the target g is zero over the range of the error")
    eps = float(np.sum(np.abs(g - gt)) * dr) / norm
    noise = math.sqrt(2.0 / math.pi) * float(np.sum(np.hypot(ge, gte)) * dr) / norm
    return RDFError(eps, noise, error_sigma(ge, dr, norm))


def first_shell_end(r: np.ndarray, g: np.ndarray, r_end: float | None = None) -> float | None:
    """The end of the first coordination shell of a target g(r), nm: the upper edge of the bin
    of the first minimum after the first peak (``r``: bin centres of equal bins from 0).

    The peak is the largest value of g below ``r_end`` (default: all bins), the first peak of a
    liquid; the minimum is the smallest value of g on (r_peak, min(1.8 r_peak, r_end)), where a
    liquid's first minimum lies (about 1.4–1.5 r_peak; its second peak near 2 r_peak). g is
    first smoothed by a local cubic over 7 bins so that bin noise on a flat minimum does not
    move it to a spurious dip. None when g has no peak above 1 (no shell structure) or the
    range after the peak is empty.
    """
    from scipy.signal import savgol_filter

    r = np.asarray(r, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    end = r[-1] + 0.5 * (r[1] - r[0]) if r_end is None else float(r_end)
    inside = r < end
    if np.count_nonzero(inside) < 9:
        return None
    gs = savgol_filter(g[inside], 7, 3, mode="interp")
    i_peak = int(np.argmax(gs))
    if gs[i_peak] <= 1.0:
        return None
    window = np.flatnonzero((r[inside] > r[i_peak]) & (r[inside] < min(1.8 * r[i_peak], end)))
    if window.size == 0:
        return None
    i_min = int(window[np.argmin(gs[window])])
    return float(r[i_min] + 0.5 * (r[1] - r[0]))
