"""Iterative memory reconstruction: the memory modes corrected from the CG VACF (issue 15;
docs/design.md §11.6).

The first-principles memory (:mod:`mzdpd.estimators.memory_kernel`) is the pair fluctuating-force
correlation of the MD, fitted by exponential modes with common decay times τ_k. It neglects
cross-pair correlations and takes real-dynamics force correlations for the orthogonal-dynamics
kernel, so the CG model built from it need not reproduce the MD's velocity autocorrelation.
This module corrects the mode amplitudes from the CG model's own dynamics, as iterative
Boltzmann inversion corrects a potential from its g(r): the IOMK update of Klippenstein and
van der Vegt (J. Chem. Phys. 154, 191102, 2021). With the running integral of the VACF

    G(t) = ∫₀ᵗ C_v(s) ds          (nm² ps⁻¹; G(∞) = 3D)

the kernel of iteration i + 1 is, on the kernel's time grid t_n and at every radius r,

    K_{i+1}(r, t_n) = K_i(r, t_n) · G_CG,i(t_n) / G_MD(t_n)

(a CG model that moves too far by time t gets more friction up to t, one that moves too little
gets less). Both G are of the normalised VACFs C/C(0): the runs are at the same k_BT, so this
is the same ratio without the kinetic-temperature noise of finite runs in C(0), and it is 1 at
t = 0. K_{i+1} is then refitted, radius
by radius, to non-negative amplitudes a_Xk(r) ≥ 0 of the same exponential modes (common τ_k,
non-negative least squares on e^{−t_n/τ_k}), so each iterate is again a valid Ornstein–Uhlenbeck
embedding that obeys fluctuation–dissipation (docs/design.md §11.2). The factor G_CG/G_MD is
clipped to [1/``MAX_FACTOR``, ``MAX_FACTOR``] per iteration so that one noisy run cannot
remove or multiply the memory. Oscillatory modes are refused (their refit would need the sine
amplitudes' bound |c| ≤ a as well).

Each iteration runs the CG engine (Shardlow, the same potential, the MD's k_BT, the same seed
and start every time, so that run-to-run differences come from the model change) and measures
D_CG (Einstein fit over the MD's fit range) and the VACF. It stops when |D_CG/D_MD − 1| is within
its combined standard error (the MD's D noise and the CG run's) and the VACF error within twice
its noise floor, or after the given number of updates; the result carries the modes of the
converged iteration, else, among the iterations with D within its noise, of the one with the
smallest VACF error (none: the smallest |D_CG/D_MD − 1|). The reconstruction is a fit to the
MD's dynamics, not a prediction: the pipeline labels it ``"reconstruction"``
(``MemoryModes.origin``).

Arrays in, frozen results out; the VACF error metric of the validation is passed in as a
callable (``vacf_error``), since the validation layer sits above this one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from mzdpd.analysis import (
    CorrelationSampler,
    MeanSquaredDisplacement,
    VelocityAutocorrelation,
    diffusion_coefficient,
)
from mzdpd.dpd import DPDEngine, SimulationBlowUp, State
from mzdpd.errors import EstimatorError
from mzdpd.model import CGModel
from mzdpd.model.memory_modes import MemoryModes

#: the most the IOMK factor G_CG/G_MD may change the kernel in one iteration (and 1/it the least)
MAX_FACTOR = 2.0
#: MemoryModes.origin of a corrected memory
RECONSTRUCTION = "reconstruction"

__all__ = [
    "MAX_FACTOR",
    "RECONSTRUCTION",
    "CorrectionIteration",
    "MemoryCorrection",
    "MemoryCorrectionResult",
    "TargetDynamics",
    "iomk_factor",
    "iomk_update",
    "running_integral",
]


def running_integral(t: np.ndarray, c: np.ndarray) -> np.ndarray:
    """G(t_n) = ∫₀^{t_n} C(s) ds by the trapezoid rule (units of C times ps; G(t_0) = 0)."""
    t = np.asarray(t, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    out = np.zeros_like(t)
    out[1:] = np.cumsum(0.5 * (c[1:] + c[:-1]) * np.diff(t))
    return out


def iomk_factor(
    time_grid: np.ndarray,
    t_cg: np.ndarray,
    vacf_cg: np.ndarray,
    t_md: np.ndarray,
    vacf_md: np.ndarray,
    max_factor: float = MAX_FACTOR,
) -> np.ndarray:
    """G_CG(t)/G_MD(t) on ``time_grid`` (ps), each G the running integral of its VACF
    (nm²/ps²) on its own lags normalised by its C(0) (the same 3k_BT/m in both at equilibrium),
    linearly interpolated; 1 at t = 0.
    Clipped to [1/``max_factor``, ``max_factor``]; a grid beyond either VACF's lags is an error."""
    grid = np.asarray(time_grid, dtype=np.float64)
    if grid[-1] > min(t_cg[-1], t_md[-1]) * (1.0 + 1e-9):
        raise EstimatorError(
            f"memory correction: the kernel's time grid reaches {grid[-1]:.3g} ps, beyond the "
            f"VACF lags (CG {t_cg[-1]:.3g} ps, MD {t_md[-1]:.3g} ps)"
        )
    # G of the normalised VACFs: both runs are at the same k_BT, C(0) = 3k_BT/m, so this is
    # G_CG/G_MD without the finite runs' kinetic-temperature noise in C(0), which would
    # otherwise dominate the ratio at short times
    g_cg = np.interp(grid, t_cg, running_integral(t_cg, vacf_cg / vacf_cg[0]))
    g_md = np.interp(grid, t_md, running_integral(t_md, vacf_md / vacf_md[0]))
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = g_cg / g_md
    factor[grid <= 0.0] = 1.0
    if not np.all(np.isfinite(factor)):
        raise EstimatorError(
            "memory correction: the MD VACF's running integral is zero or not finite on the "
            "kernel's time grid"
        )
    return np.clip(factor, 1.0 / max_factor, max_factor)


def iomk_update(
    memory: MemoryModes, time_grid: np.ndarray, factor: np.ndarray, cutoff: float
) -> MemoryModes:
    """The memory of the next iteration: K_X(r, t_n)·factor(t_n), at every radius of every
    pair's amplitude grid, refitted to a_Xk(r) ≥ 0 of the same τ_k by non-negative least
    squares (relaxation times unchanged; zero stays zero, so the memory still vanishes at r_c)."""
    if np.any(memory.frequencies > 0.0):
        raise EstimatorError(
            "memory correction: the model has oscillatory memory modes; the correction refits "
            "exponential modes only"
        )
    t = np.asarray(time_grid, dtype=np.float64)
    f = np.asarray(factor, dtype=np.float64)
    basis = np.exp(-t[:, None] / memory.relaxation_times[None, :])  # (n_t, K)
    pairs = []
    for pair in memory.pairs:
        new = {}
        for component in ("parallel", "perpendicular"):
            a = getattr(pair, f"amplitude_{component}")
            if a is None:
                new[f"amplitude_{component}"] = None
                continue
            target = (basis @ a) * f[:, None]  # (n_t, n_r)
            out = np.zeros_like(a)
            for j in range(a.shape[1]):
                if np.any(a[:, j] > 0.0):
                    out[:, j] = nnls(basis, target[:, j])[0]
            new[f"amplitude_{component}"] = out
        pairs.append(dataclasses.replace(pair, **new))
    return dataclasses.replace(memory, pairs=tuple(pairs), origin=RECONSTRUCTION)


@dataclass(frozen=True)
class TargetDynamics:
    """The MD's dynamics the correction aims at: the bead VACF ``vacf`` (nm²/ps²) on
    ``lag_time`` (ps), D (nm²/ps) with its standard error, and the Einstein fit range (ps)
    both D come from."""

    lag_time: np.ndarray
    vacf: np.ndarray
    diffusion: float
    diffusion_error: float
    fit_range: tuple[float, float]


@dataclass(frozen=True)
class CorrectionIteration:
    """One iteration: the CG run of the memory ``memory`` (iteration 0: the one given, e.g.
    first principles) measured against the MD (D in nm²/ps, the relative error
    D_CG/D_MD − 1 with its standard error, the VACF error of the validation's metric when one
    was given), ``friction_ratio`` Σ_r Σ_k a∥k τ_k over the same sum of iteration 0, and the
    IOMK ``factor`` G_CG/G_MD on the kernel's time grid that made the next iteration (None for
    the last one run)."""

    iteration: int
    memory: MemoryModes
    diffusion: float
    diffusion_error: float
    diffusion_rel_error: float
    diffusion_rel_error_err: float
    vacf_error: float | None
    vacf_error_err: float | None
    vacf_noise_floor: float | None
    friction_ratio: float
    lag_time: np.ndarray
    vacf: np.ndarray
    factor: np.ndarray | None = None

    @property
    def diffusion_within_noise(self) -> bool:
        """|D_CG/D_MD − 1| within its combined standard error."""
        return abs(self.diffusion_rel_error) <= self.diffusion_rel_error_err

    @property
    def within_noise(self) -> bool:
        """D within its noise and, when measured, the VACF error within twice its noise floor
        (the value the MD's own noise alone gives; issue 15's target)."""
        if not self.diffusion_within_noise:
            return False
        floor = self.vacf_noise_floor
        if self.vacf_error is None or floor is None or not math.isfinite(floor):
            return True
        return self.vacf_error <= 2.0 * floor

    def record(self, cutoff: float) -> dict:
        """A JSON-able row of the history (amplitudes per pair on its radii, amu ps⁻²)."""
        return {
            "iteration": self.iteration,
            "diffusion": self.diffusion,
            "diffusion_err": self.diffusion_error,
            "diffusion_rel_error": self.diffusion_rel_error,
            "diffusion_rel_error_err": self.diffusion_rel_error_err,
            "vacf_error": self.vacf_error,
            "vacf_error_err": self.vacf_error_err,
            "vacf_noise_floor": self.vacf_noise_floor,
            "friction_ratio": self.friction_ratio,
            "within_noise": self.within_noise,
            "factor": None if self.factor is None else [float(x) for x in self.factor],
            "amplitudes": {
                p.name: {
                    "r": p.r.tolist(),
                    "parallel": p.amplitude_parallel.tolist(),
                    "perpendicular": None
                    if p.amplitude_perpendicular is None
                    else p.amplitude_perpendicular.tolist(),
                }
                for p in self.memory.pairs
            },
        }


@dataclass(frozen=True)
class MemoryCorrectionResult:
    """The iterations run (``iterations[0]`` the memory given), the ``chosen`` one's index and
    memory (``memory``, origin ``"reconstruction"`` unless iteration 0 was chosen), ``status``
    (``"converged"``: |D_CG/D_MD − 1| within its error; ``"max_iterations"``: the one with the
    smallest |D_CG/D_MD − 1| was kept), the kernel's ``time_grid`` (ps) and ``baseline``: the
    same measurement of a comparison model (the Markovian limit), or None."""

    iterations: tuple[CorrectionIteration, ...]
    chosen: int
    status: str
    time_grid: np.ndarray
    baseline: dict | None = None

    @property
    def memory(self) -> MemoryModes:
        return self.iterations[self.chosen].memory

    def record(self, cutoff: float) -> dict:
        return {
            "method": "IOMK: K_{i+1}(r, t) = K_i(r, t) G_CG,i(t)/G_MD(t), refitted to a_k(r) >= 0 "
            "of the same tau_k (Klippenstein and van der Vegt, J. Chem. Phys. 154, 191102 (2021))",
            "origin": self.memory.origin,
            "status": self.status,
            "chosen_iteration": self.chosen,
            "relaxation_times_ps": [float(t) for t in self.memory.relaxation_times],
            "time_grid_ps": [float(t) for t in self.time_grid],
            "max_factor": MAX_FACTOR,
            "baseline": self.baseline,
            "iterations": [it.record(cutoff) for it in self.iterations],
        }


#: (t_md, c_md, t_cg, c_cg) -> (VACF error, its standard error, its noise floor)
VacfErrorFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[float, float, float]]


def _best(history: list[CorrectionIteration]) -> int:
    """Without convergence: among the iterations whose D is within its noise, the one of the
    smallest VACF error; if none is, the one of the smallest |D_CG/D_MD − 1|."""
    ok = [k for k, it in enumerate(history) if it.diffusion_within_noise]
    if ok and all(history[k].vacf_error is not None for k in ok):
        return min(ok, key=lambda k: history[k].vacf_error)
    return min(range(len(history)), key=lambda k: abs(history[k].diffusion_rel_error))


def _friction_sum(memory: MemoryModes) -> float:
    """Σ over pairs and radii of Σ_k a∥k(r) τ_k (amu/ps; a scale of the memory's friction)."""
    return float(sum((memory.relaxation_times @ p.amplitude_parallel).sum() for p in memory.pairs))


class MemoryCorrection:
    """Iterative memory reconstruction of a model with exponential memory modes (module doc).

    Parameters: ``target`` the MD's dynamics; ``kT`` (kJ/mol, the MD's measured k_BT);
    ``iterations`` the most IOMK updates (each followed by a CG run); ``time_grid`` the kernel's
    time grid t_n (ps, from 0; the lags the first-principles modes were fitted on); ``dt`` (ps),
    ``production_ps`` and ``equilibration_ps`` of each Shardlow run; ``max_lag_ps`` the longest
    MSD/VACF lag (at least the end of ``target.fit_range``); ``seed`` of the engine noise (the
    same in every iteration); ``vacf_error``: (t_md, c_md, t_cg, c_cg) → (error, its error, its
    noise floor), the validation's VACF metric; ``cutoff`` (nm) of the memory pairs.
    """

    def __init__(
        self,
        target: TargetDynamics,
        kT: float,
        *,
        iterations: int,
        time_grid: np.ndarray,
        cutoff: float,
        dt: float = 0.02,
        production_ps: float = 200.0,
        equilibration_ps: float = 20.0,
        max_lag_ps: float | None = None,
        seed: int = 1,
        vacf_error: VacfErrorFn | None = None,
    ) -> None:
        if iterations < 0:
            raise EstimatorError(f"memory correction: iterations = {iterations}: must be >= 0")
        grid = np.asarray(time_grid, dtype=np.float64)
        if grid.ndim != 1 or grid.size < 2 or grid[0] != 0.0 or np.any(np.diff(grid) <= 0.0):
            raise EstimatorError(
                "memory correction: time_grid must start at 0 ps and increase strictly"
            )
        self.target = target
        self.kT = float(kT)
        self.iterations = int(iterations)
        self.time_grid = grid
        self.cutoff = float(cutoff)
        self.dt = float(dt)
        self.production_steps = max(1, round(production_ps / dt))
        self.equilibration_steps = max(0, round(equilibration_ps / dt))
        lag = max_lag_ps if max_lag_ps is not None else target.fit_range[1] / 0.8
        self.max_lag_ps = max(float(lag), target.fit_range[1], float(grid[-1]))
        self.seed = int(seed)
        self.vacf_error = vacf_error

    def measure(self, model: CGModel, start: State) -> tuple[float, float, np.ndarray, np.ndarray]:
        """One CG run of ``model`` from ``start``: D (nm²/ps) and its error over the MD's fit
        range, and the VACF (lag_time ps, C nm²/ps²), sampled every step."""
        engine = DPDEngine(model, integrator="shardlow", dt=self.dt, kT=self.kT, seed=self.seed)
        state = start.copy()
        state.forces = None  # the forces a state carries belong to the run that made it
        n_lags = max(3, math.floor(self.max_lag_ps / self.dt + 1e-9) + 1)
        msd = MeanSquaredDisplacement(state.n_particles, n_lags, self.dt, types=state.types)
        vacf = VelocityAutocorrelation(state.n_particles, n_lags, self.dt, types=state.types)
        try:
            if self.equilibration_steps:
                state = engine.run(state, self.equilibration_steps, thermo_interval=100).state
                state.step, state.time = 0, 0.0
            engine.run(
                state,
                self.production_steps,
                thermo_interval=100,
                samplers=[CorrelationSampler(msd, vacf, 1)],
            )
        except SimulationBlowUp as exc:
            raise EstimatorError(
                f"memory correction: the CG run blew up ({exc}); lower "
                "estimate.friction.correction_dt or the number of correction iterations"
            ) from None
        d = diffusion_coefficient(msd.result(), self.target.fit_range)
        v = vacf.result()
        return float(d.D), float(d.D_error), np.asarray(v.lag_time), np.asarray(v.vacf)

    def _iteration(self, i: int, model: CGModel, start: State, reference: float):
        t = self.target
        d, d_err, lag, c = self.measure(model, start)
        ratio = d / t.diffusion
        rel_err = abs(ratio) * math.hypot(d_err / d, t.diffusion_error / t.diffusion)
        v_err = v_err_err = v_floor = None
        if self.vacf_error is not None:
            v_err, v_err_err, v_floor = self.vacf_error(t.lag_time, t.vacf, lag, c)
        memory = model.memory
        return CorrectionIteration(
            iteration=i,
            memory=memory,
            diffusion=d,
            diffusion_error=d_err,
            diffusion_rel_error=ratio - 1.0,
            diffusion_rel_error_err=rel_err,
            vacf_error=v_err,
            vacf_error_err=v_err_err,
            vacf_noise_floor=v_floor,
            friction_ratio=math.nan if memory is None else _friction_sum(memory) / reference,
            lag_time=lag,
            vacf=c,
        )

    def run(
        self,
        model: CGModel,
        start: State,
        log: Callable[[str], None] | None = None,
        baseline: CGModel | None = None,
    ) -> MemoryCorrectionResult:
        """Iteration 0 measures ``model`` as given; then up to ``iterations`` IOMK updates,
        each measured, stopping at the first within the noise. ``baseline`` (e.g. the
        Markovian limit) is measured alike once, for comparison."""
        if model.memory is None:
            raise EstimatorError("memory correction: the model has no memory modes")
        reference = _friction_sum(model.memory)
        base = None
        if baseline is not None:
            b = self._iteration(-1, baseline, start, reference)
            base = {
                k: getattr(b, k)
                for k in (
                    "diffusion",
                    "diffusion_error",
                    "diffusion_rel_error",
                    "diffusion_rel_error_err",
                    "vacf_error",
                    "vacf_error_err",
                    "vacf_noise_floor",
                )
            }
            if log is not None:
                log(
                    f"memory correction, baseline: D_CG/D_MD - 1 = {b.diffusion_rel_error:+.3g}"
                    f" ± {b.diffusion_rel_error_err:.2g}"
                )
        history: list[CorrectionIteration] = []
        current = model
        status = "max_iterations"
        for i in range(self.iterations + 1):
            it = self._iteration(i, current, start, reference)
            if log is not None:
                vacf = "" if it.vacf_error is None else f", VACF error {it.vacf_error:.3g}"
                log(
                    f"memory correction {i}: D_CG/D_MD - 1 = {it.diffusion_rel_error:+.3g} ± "
                    f"{it.diffusion_rel_error_err:.2g}{vacf}, sum a tau x{it.friction_ratio:.3g}"
                )
            if it.within_noise or i == self.iterations:
                history.append(it)
                if it.within_noise:
                    status = "converged"
                break
            factor = iomk_factor(
                self.time_grid, it.lag_time, it.vacf, self.target.lag_time, self.target.vacf
            )
            history.append(dataclasses.replace(it, factor=factor))
            memory = iomk_update(current.memory, self.time_grid, factor, self.cutoff)
            current = dataclasses.replace(current, memory=memory)
        if status == "converged":
            chosen = len(history) - 1
        else:
            chosen = _best(history)
        return MemoryCorrectionResult(tuple(history), chosen, status, self.time_grid, base)
