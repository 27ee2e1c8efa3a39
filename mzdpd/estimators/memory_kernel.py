"""Time-resolved Mori–Zwanzig pair memory kernels K∥(r, t), K⊥(r, t) and their positive
multi-exponential representation (issue 15, part 1).

For a bead pair (I, J) at distance r, e = R_IJ/r, v = V_I − V_J, the Mori–Zwanzig pair force is

    F_IJ(t) = F^C(r) e − ∫₀ᵗ K(r, t − s)·v(s) ds + δF_IJ(t),   ⟨δF(t) δF(0)ᵀ⟩ = k_BT K(r, t)

with K = K∥ ee + K⊥ (1 − ee). From the fluctuating pair forces δF = F − m(r) e of the mapping
(the same accumulation, bins, projections and error blocks as
:class:`~mzdpd.estimators.friction.GreenKuboFriction`, see its module doc)::

    K∥(r, t_k) = β   ⟨δF∥(t_k) δF∥(0)⟩                     (amu ps⁻² = kJ mol⁻¹ nm⁻²)
    K⊥(r, t_k) = β/2 ⟨δF⊥(t_k)·δF⊥(0)⟩                     (per transverse component)

t_k = k Δt_s. The Green–Kubo running friction is the discrete integral of this kernel,
γ_X(r, K) = Δt_s [K_X(r, 0)/2 + Σ_{k=1}^{K} K_X(r, t_k)] (amu ps⁻¹;
:meth:`PairMemoryKernelResult.running_integral`), equal to GreenKuboFriction's
``running_*`` to rounding. Errors are block errors over time origins (the Green–Kubo blocks).

**Sampling check.** τ_F(r), the decay time of the force correlation, is the first time the
kernel falls to K(r, 0)/e (linear interpolation between lags; white noise sampled at Δt_s
gives Δt_s (1 − 1/e), e^{−t/τ} gives τ). It is the initial decay, which the frames must
resolve; an integral time would be dominated by a slow tail (the star melt's kernel keeps a
tail of ~5 % of K(0) for picoseconds, and its integral time at Δt_s = 0.05 ps, 0.41 ps, hid a
decay over 0.05 ps). The kernel is resolved when Δt_s ≤ τ_F/5 (``COARSE_SAMPLING_RATIO``);
τ_F of the pair-averaged kernel (the smaller of ∥ and ⊥) decides the warning.

**Representation.** K_X(r, t) ≈ Σ_k K_Xk(r, t), each mode exponential, a_Xk(r) e^{−t/τ_k}, or
with ``oscillatory`` also damped-oscillatory, e^{−t/τ_k}[a_Xk(r) cos ω_k t + c_Xk(r) sin(ω_k t)/
(ω_k τ_k)] with |c| ≤ a (the valid kernels of a 2-D Ornstein–Uhlenbeck embedding, see
:mod:`mzdpd.model.memory_modes`; a kernel that overshoots below zero needs them). (τ_k, ω_k)
are shared by every r and both X, amplitudes smooth in r: each profile is a non-negative
combination of cubic B-splines on the occupied range of bin radii, a_Xk(r) = Σ_m c_Xkm B_m(r),
c ≥ 0 (a B-spline sum with non-negative coefficients is non-negative; the number of basis
functions sets the smoothness). An oscillatory mode is two such profiles p, q ≥ 0 on the edge
kernels e^{−t/τ}(cos ωt ± sin ωt/(ωτ)), a = p + q, c = p − q, so |c| ≤ a holds everywhere. For
fixed (τ, ω) the coefficients follow from non-negative least squares (NNLS) weighted by the
kernel's block errors; τ and ω are fitted on top (variable projection: greedy start from a log
grid of τ (and of ω), then a Nelder–Mead polish of log τ, log ω). Errors of τ, ω, a, c and
Σ a τ are jackknife errors over the error blocks (refit leaving one block out, from the full
fit).

**Mode selection.** Candidates: for n = 1 … ``max_modes`` the best n exponential modes and,
with ``oscillatory``, the best n modes of either kind (each added greedily). χ² = Σ ((K −
fit)/σ)² over the fitted lags and bins of both components, dof = N − p, p = (n + n_osc)(1 + 2M)
parameters (a τ and M coefficients per component per mode; an oscillatory mode has an ω and
twice the coefficients), N data points. The chosen candidate has the fewest parameters, then
the fewest oscillatory modes, among those with χ²/dof ≤ s (1 + n_σ √(2/dof)), n_σ =
``selection_sigma`` (3), s = max(1, the smallest χ²/dof of all candidates): the simplest model
consistent with the block errors, the errors first scaled by the Birge ratio √s of the best fit
when even that is above 1 (a kernel that is not exactly a sum of modes). An information
criterion (BIC) picked a spurious third mode on two-mode data: the kernel's noise is
correlated between lags, so an extra mode lowers χ² by far more than the p ln N an
independent-noise criterion charges.

**Markovian limit.** γ_X^fit(r) = ∫₀^∞ K_X dt = Σ_k τ_k (a_Xk + c_Xk)/(1 + ω_k²τ_k²), compared
with the Green–Kubo plateau γ_X(r) where one was reached (a warning names the bins where they
differ by more than 3 combined errors). The trapezoid sum of an exponential mode,
a Δt (1 + q)/(2(1 − q)), q = e^{−Δt/τ}, exceeds a τ by (Δt/τ)²/12 only, so a resolved
kernel (Δt_s ≤ τ_F/5) compares within 0.4 %.
A kernel with a negative tail (real dynamics: the plateau problem, docs/design.md §5) cannot be
represented by positive exponential modes: allow oscillatory ones, or restrict the fit to the
lags before the decay (``fit_max_lag``).

Units: nm, ps, amu, kJ/mol. Kernels amu ps⁻², friction amu ps⁻¹, τ ps.
"""

from __future__ import annotations

import math
import os
import warnings as _warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.analysis import block_error
from mzdpd.estimators.friction import FrictionResult, GreenKuboFriction, GreenKuboWarning
from mzdpd.estimators.friction.common import friction_dataset
from mzdpd.io.atomic import atomic_h5
from mzdpd.io.h5md import read_h5md, read_pair_forces
from mzdpd.model.memory_modes import MemoryModes, PairMemoryModes, mode_kernel

__all__ = [
    "COARSE_SAMPLING_RATIO",
    "MemoryKernelFit",
    "MemoryKernelWarning",
    "PairMemoryKernel",
    "PairMemoryKernelResult",
    "fit_memory_kernel",
    "force_correlation_time",
    "read_memory_kernel",
    "write_memory_kernel",
]

#: The kernel is resolved when Δt_s ≤ τ_F / COARSE_SAMPLING_RATIO.
COARSE_SAMPLING_RATIO = 5.0
#: Log-spaced decay times tried for each new mode (the greedy start of the τ fit).
TAU_GRID_POINTS = 32
#: Log-spaced angular frequencies tried with each τ for a new oscillatory mode.
OMEGA_GRID_POINTS = 10
#: Disagreement (in combined errors) between Σ a τ and the plateau γ that is reported.
MARKOVIAN_SIGMA = 3.0
FILE_FORMAT = "mzdpd-pair-memory-kernel"
COMPONENTS = ("parallel", "perpendicular")


class MemoryKernelWarning(GreenKuboWarning):
    """A memory kernel or its fit is unreliable (coarse sampling, poor fit, Markovian mismatch)."""


def _read_only(a: Any) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


# --------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True, eq=False)
class MemoryKernelFit:
    """K_X(r, t) ≈ Σ_k a_Xk(r) e^{−t/τ_k} (see the module doc).

    ``tau`` (n_modes,) ps ascending, ``tau_error`` (jackknife); ``amplitude_parallel``,
    ``amplitude_perpendicular`` (n_modes, n_bins) amu ps⁻² at the bins' mean radii (NaN in bins
    without data), with ``*_error``; ``markovian_parallel``/``_perpendicular`` (n_bins,)
    Σ_k a_Xk τ_k (amu ps⁻¹) with errors; ``chi2_reduced`` χ²/dof of the chosen fit against the
    block errors, ``residual_rms_parallel``/``_perpendicular`` (n_bins,) rms of (K − fit)/σ over
    the fitted lags; the spline basis ``knots``/``degree`` and coefficients
    ``coefficients_parallel``/``_perpendicular`` (n_modes, n_basis) for :meth:`amplitude` at any
    r; mode selection: ``candidate_modes``, ``candidate_chi2``, ``candidate_chi2_reduced``,
    ``selection_rule``; ``fit_lags`` lags 0 … fit_lags − 1 were fitted, ``tau_bounds`` (ps)
    the range allowed for τ.
    """

    tau: np.ndarray
    tau_error: np.ndarray
    amplitude_parallel: np.ndarray
    amplitude_parallel_error: np.ndarray
    amplitude_perpendicular: np.ndarray
    amplitude_perpendicular_error: np.ndarray
    markovian_parallel: np.ndarray
    markovian_parallel_error: np.ndarray
    markovian_perpendicular: np.ndarray
    markovian_perpendicular_error: np.ndarray
    chi2_reduced: float
    residual_rms_parallel: np.ndarray
    residual_rms_perpendicular: np.ndarray
    knots: np.ndarray
    degree: int
    coefficients_parallel: np.ndarray
    coefficients_perpendicular: np.ndarray
    candidate_modes: np.ndarray
    candidate_chi2: np.ndarray
    candidate_chi2_reduced: np.ndarray
    selection_rule: str
    fit_lags: int
    n_data: int
    tau_bounds: tuple[float, float] = (math.nan, math.nan)
    frequency: np.ndarray | None = None
    frequency_error: np.ndarray | None = None
    sine_amplitude_parallel: np.ndarray | None = None
    sine_amplitude_parallel_error: np.ndarray | None = None
    sine_amplitude_perpendicular: np.ndarray | None = None
    sine_amplitude_perpendicular_error: np.ndarray | None = None
    sine_coefficients_parallel: np.ndarray | None = None
    sine_coefficients_perpendicular: np.ndarray | None = None
    candidate_oscillatory: np.ndarray | None = None
    frequency_bounds: tuple[float, float] = (math.nan, math.nan)

    def __post_init__(self) -> None:
        # a fit without oscillatory modes (or read from a file written before them): ω = 0, c = 0
        zeros = {
            "frequency": np.zeros(self.tau.shape),
            "frequency_error": np.zeros(self.tau.shape),
            "sine_amplitude_parallel": np.zeros(self.amplitude_parallel.shape),
            "sine_amplitude_parallel_error": np.zeros(self.amplitude_parallel.shape),
            "sine_amplitude_perpendicular": np.zeros(self.amplitude_perpendicular.shape),
            "sine_amplitude_perpendicular_error": np.zeros(self.amplitude_perpendicular.shape),
            "sine_coefficients_parallel": np.zeros(self.coefficients_parallel.shape),
            "sine_coefficients_perpendicular": np.zeros(self.coefficients_perpendicular.shape),
            "candidate_oscillatory": np.zeros(self.candidate_modes.shape, dtype=np.int64),
        }
        for name, value in zeros.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, _read_only(value))

    @property
    def n_modes(self) -> int:
        return int(self.tau.size)

    @property
    def n_oscillatory(self) -> int:
        """The number of modes with ω > 0."""
        return int(np.count_nonzero(self.frequency))

    def amplitude(
        self, r: np.ndarray, component: str = "parallel", sine: bool = False
    ) -> np.ndarray:
        """a_Xk(r), or with ``sine`` the sine amplitudes c_Xk(r), (n_modes, len(r)) amu ps⁻² on
        the smooth profiles (held constant outside the fitted range of radii, where there were
        no data)."""
        if component not in COMPONENTS:
            raise ValueError(f"component {component!r}: must be one of {COMPONENTS}")
        c = getattr(self, f"{'sine_' if sine else ''}coefficients_{component}")
        x = np.clip(np.asarray(r, dtype=np.float64), self.knots[0], self.knots[-1])
        return c @ _design(x, self.knots, self.degree).T

    def kernel(self, r: np.ndarray, t: np.ndarray, component: str = "parallel") -> np.ndarray:
        """The fitted K_X(r, t) (len(t), len(r)) amu ps⁻²."""
        a = self.amplitude(r, component)
        c = self.amplitude(r, component, sine=True)
        t = np.asarray(t, dtype=np.float64)
        out = np.zeros((t.size, a.shape[1]))
        for k in range(self.n_modes):
            out += mode_kernel(t, self.tau[k], self.frequency[k], a[k], c[k])
        return out

    def memory_modes(
        self, type_a: str, type_b: str, r: np.ndarray, transverse: bool = True
    ) -> MemoryModes:
        """The fit as the memory of a model (one pair of bead types, profiles on the radii
        ``r`` nm): τ, ω and a, c of both components (|c| ≤ a holds by construction; round-off
        is clipped)."""
        r = np.asarray(r, dtype=np.float64)
        osc = self.n_oscillatory > 0
        fields: dict[str, np.ndarray | None] = {}
        for component in COMPONENTS:
            if component == "perpendicular" and not transverse:
                fields.update(amplitude_perpendicular=None, sine_amplitude_perpendicular=None)
                continue
            a = np.maximum(self.amplitude(r, component), 0.0)
            c = np.clip(self.amplitude(r, component, sine=True), -a, a)
            c[self.frequency == 0.0] = 0.0
            fields[f"amplitude_{component}"] = a
            fields[f"sine_amplitude_{component}"] = c if osc else None
        pair = PairMemoryModes(type_a, type_b, r, **fields)
        return MemoryModes(self.tau.copy(), (pair,), self.frequency.copy())


@dataclass(frozen=True, eq=False)
class PairMemoryKernelResult:
    """Pair memory kernels by distance bin (conventions in the module doc).

    Per bin (n_bins,): ``r`` centres, ``edges``, ``r_mean``, ``n_origins``; per lag and bin
    ((L + 1, n_bins)): ``kernel_parallel``, ``kernel_perpendicular`` (amu ps⁻²) with block
    errors; ``lag_time`` (L + 1,) ps. The Green–Kubo plateau friction of the same data
    ``friction_parallel``/``_perpendicular`` (amu ps⁻¹, NaN where not reached) with errors.
    Sampling check: ``tau_force`` τ_F of the pair-averaged kernel (ps, the smaller of the two
    components), ``tau_force_parallel``/``_perpendicular`` per bin, ``sampling_resolved`` =
    Δt_s ≤ τ_F/5. ``fit`` the multi-exponential representation (None when not fitted);
    ``warnings`` every problem found.
    """

    r: np.ndarray
    edges: np.ndarray
    r_mean: np.ndarray
    n_origins: np.ndarray
    lag_time: np.ndarray
    kernel_parallel: np.ndarray
    kernel_parallel_error: np.ndarray
    kernel_perpendicular: np.ndarray
    kernel_perpendicular_error: np.ndarray
    friction_parallel: np.ndarray
    friction_parallel_error: np.ndarray
    friction_perpendicular: np.ndarray
    friction_perpendicular_error: np.ndarray
    tau_force: float
    tau_force_parallel: np.ndarray
    tau_force_perpendicular: np.ndarray
    sampling_resolved: bool
    fit: MemoryKernelFit | None
    warnings: tuple[str, ...]
    cutoff: float
    kT: float
    sample_dt: float
    n_frames: int
    n_blocks: int

    def running_integral(self, component: str = "parallel") -> np.ndarray:
        """γ_X(r, K) = Δt_s [K_X(0)/2 + Σ_{k=1}^{K} K_X(t_k)] (L + 1, n_bins) amu ps⁻¹: the
        Green–Kubo running friction."""
        if component not in COMPONENTS:
            raise ValueError(f"component {component!r}: must be one of {COMPONENTS}")
        k = self.kernel_parallel if component == "parallel" else self.kernel_perpendicular
        return _running_integral(k, self.sample_dt)


def _running_integral(kernel: np.ndarray, dt: float) -> np.ndarray:
    return dt * (np.cumsum(kernel, axis=0) - 0.5 * kernel[0])


# --------------------------------------------------------------------------------------------
# Kernel from the Green–Kubo accumulation


def _block_kernels(gk: GreenKuboFriction) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per error block g (the Green–Kubo blocks) the lag sums of δF∥δF∥, δF⊥·δF⊥ and the
    origin counts, each (G, L + 1, n_bins), and the sample interval.

    Call after ``gk.compute()``, which finalises the sums when the mean force was estimated
    from the data.
    """
    par, perp, origins = gk.block_lag_sums()
    return par, perp, origins, np.float64(gk.sample_dt)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.full(num.shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def force_correlation_time(kernel: np.ndarray, dt: float) -> np.ndarray:
    """τ_F per column of a kernel (L + 1, …): the first time K(t) = K(0)/e, linear
    interpolation between the lags (ps); NaN where K_0 ≤ 0 or NaN, the last lag time (a lower
    bound) where K stays above K_0/e. White noise sampled at Δt gives Δt (1 − 1/e), e^{−t/τ}
    gives τ (to the interpolation's O((Δt/τ)²))."""
    k = np.asarray(kernel, dtype=np.float64)
    flat = k.reshape(k.shape[0], -1)
    out = np.full(flat.shape[1], np.nan)
    for c in range(flat.shape[1]):
        col = flat[:, c]
        if not (np.isfinite(col[0]) and col[0] > 0.0):
            continue
        target = col[0] / math.e
        below = np.flatnonzero(~(col > target))  # NaN counts as below: no data, stop there
        if below.size == 0:
            out[c] = dt * (col.size - 1)
            continue
        j = int(below[0])
        if not np.isfinite(col[j]):
            out[c] = dt * (j - 1)
            continue
        out[c] = dt * (j - 1 + (col[j - 1] - target) / (col[j - 1] - col[j]))
    return out.reshape(k.shape[1:])


# --------------------------------------------------------------------------------------------
# Multi-exponential fit


def _design(x: np.ndarray, knots: np.ndarray, degree: int) -> np.ndarray:
    """B-spline design matrix (len(x), n_basis); a constant for degree 0 on one point."""
    if degree == 0 and knots.size == 2 and knots[0] == knots[1]:
        return np.ones((x.size, 1))
    from scipy.interpolate import BSpline

    x = np.clip(x, knots[0], np.nextafter(knots[-1], -np.inf) if degree == 0 else knots[-1])
    return BSpline.design_matrix(x, knots, degree).toarray()


def _basis(r_used: np.ndarray, n_basis: int) -> tuple[np.ndarray, int]:
    """Clamped knots on [min r, max r] and the degree for ``n_basis`` functions (cubic when
    n_basis ≥ 4)."""
    lo, hi = float(r_used.min()), float(r_used.max())
    if n_basis <= 1 or hi <= lo:
        return np.array([lo, hi if hi > lo else lo]), 0
    degree = min(3, n_basis - 1)
    n_inner = n_basis - degree - 1
    inner = np.linspace(lo, hi, n_inner + 2)[1:-1]
    return np.concatenate([[lo] * (degree + 1), inner, [hi] * (degree + 1)]), degree


def _mode_columns(t: np.ndarray, tau: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """The non-negative kernel shapes of the modes (L, G): e^{−t/τ} for an exponential mode,
    the two edge kernels e^{−t/τ}(cos ωt ± sin ωt/(ωτ)) for an oscillatory one (their
    non-negative combinations are exactly the valid kernels with those poles)."""
    cols = []
    for tk, wk in zip(tau, omega, strict=True):
        decay = np.exp(-t / tk)
        if wk == 0.0:
            cols.append(decay)
        else:
            cos, sin = np.cos(wk * t), np.sin(wk * t) / (wk * tk)
            cols.extend((decay * (cos + sin), decay * (cos - sin)))
    return np.stack(cols, axis=1) if cols else np.zeros((t.size, 0))


def _amplitude_coefficients(coef: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per mode the coefficients of a (p + q) and c (p − q) from those of the columns."""
    a, c, g = [], [], 0
    for wk in omega:
        if wk == 0.0:
            a.append(coef[g])
            c.append(np.zeros_like(coef[g]))
            g += 1
        else:
            a.append(coef[g] + coef[g + 1])
            c.append(coef[g] - coef[g + 1])
            g += 2
    return np.array(a), np.array(c)


class _Problem:
    """Weighted NNLS of the amplitudes for given τ (and ω), both components, bins ``used``."""

    def __init__(self, t, kernels, errors, design):
        from scipy.optimize import nnls

        self._nnls = nnls
        self.t = t  # (L,)
        self.design = design  # (B, M)
        self.targets = []
        self.weights = []
        for k, e in zip(kernels, errors, strict=True):  # each (L, B)
            ok = np.isfinite(k) & np.isfinite(e) & (e > 0)
            w = np.where(ok, 1.0 / np.where(ok, e, 1.0), 0.0)
            self.targets.append(np.where(ok, k, 0.0))
            self.weights.append(w)
        self.n_data = int(sum(int((w > 0).sum()) for w in self.weights))

    def solve(self, tau: np.ndarray, targets=None, omega=None):
        """χ² and per component the (a, c) coefficients, each (n_modes, M), of the best
        non-negative combination (c = 0 for exponential modes; |c| ≤ a coefficient-wise)."""
        targets = self.targets if targets is None else targets
        omega = np.zeros_like(tau) if omega is None else omega
        if not np.any(omega):
            decay = np.exp(-self.t[:, None] / tau[None, :])  # (L, n)
        else:
            decay = _mode_columns(self.t, tau, omega)
        # column (j, m): decay_j(t) B_m(r_b) over rows (t, b)
        cols = (decay[:, None, :, None] * self.design[None, :, None, :]).reshape(
            self.t.size * self.design.shape[0], -1
        )
        chi2, coefs = 0.0, []
        for y, w in zip(targets, self.weights, strict=True):
            wf = w.reshape(-1)
            a = cols * wf[:, None]
            c, rnorm = self._nnls(a, (y * w).reshape(-1), maxiter=50 * a.shape[1])
            chi2 += rnorm**2
            coefs.append(_amplitude_coefficients(c.reshape(-1, self.design.shape[1]), omega))
        return float(chi2), coefs


def _polish(
    problem: _Problem,
    tau: np.ndarray,
    bounds: tuple[float, float],
    targets=None,
    omega: np.ndarray | None = None,
    omega_bounds: tuple[float, float] | None = None,
):
    """Nelder–Mead on log τ (and log ω of the oscillatory modes) from the given start; returns
    (τ, ω) sorted by τ (ω alone when no mode oscillates: the exponential fit as before)."""
    from scipy.optimize import minimize

    omega = np.zeros_like(tau) if omega is None else np.asarray(omega, dtype=np.float64)
    osc = omega > 0.0
    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    if np.any(osc):
        wlo, whi = (math.log(b) for b in omega_bounds)
    else:
        wlo, whi = 0.0, 0.0
    n = tau.size
    box = [(lo, hi)] * n + [(wlo, whi)] * int(osc.sum())
    low = np.array([b[0] for b in box])
    high = np.array([b[1] for b in box])

    def unpack(x):
        x = np.clip(x, low, high)
        w = omega.copy()
        w[osc] = np.exp(x[n:])
        return np.exp(x[:n]), w

    def objective(x):
        t_, w_ = unpack(x)
        return problem.solve(t_, targets, w_ if np.any(osc) else None)[0]

    x0 = np.concatenate([np.log(tau), np.log(omega[osc])])
    opt = minimize(
        objective,
        x0,
        method="Nelder-Mead",
        bounds=box,
        options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 400 * x0.size},
    )
    x = opt.x if opt.fun <= objective(x0) else x0
    t_, w_ = unpack(x)
    order = np.argsort(t_, kind="stable")
    return t_[order], w_[order]


def _add_mode(problem, tau, omega, bounds, omega_bounds=None, oscillatory=False):
    """One greedy step: the best (τ, ω) with one mode more, exponential (τ grid) or, with
    ``oscillatory``, oscillatory ((τ, ω) grid, ω within ``omega_bounds``), polished; and its
    χ²."""
    grid = np.geomspace(bounds[0], bounds[1], TAU_GRID_POINTS)
    if not oscillatory:
        trials = [(np.append(tau, g), np.append(omega, 0.0)) for g in grid]
    else:
        w_grid = np.geomspace(omega_bounds[0], omega_bounds[1], OMEGA_GRID_POINTS)
        trials = [(np.append(tau, g), np.append(omega, w)) for g in grid for w in w_grid]
    trials = [(tr[o], om[o]) for tr, om in trials for o in [np.argsort(tr, kind="stable")]]
    chi = [problem.solve(tr, None, om if np.any(om) else None)[0] for tr, om in trials]
    start_tau, start_omega = trials[int(np.argmin(chi))]
    tau, omega = _polish(problem, start_tau, bounds, None, start_omega, omega_bounds)
    return tau, omega, problem.solve(tau, None, omega if np.any(omega) else None)[0]


def _fit_n_modes(problem, n_max, bounds, omega_bounds=None, exponential=None):
    """Greedy + polish: the best τ sets of n = 1 … n_max exponential modes and their χ²;
    with ``omega_bounds`` instead the best (τ, ω) set of every composition of n_exp
    exponential and n_osc ≥ 1 oscillatory modes, n = n_exp + n_osc ≤ n_max, each grown by one
    mode from the best of its two parent compositions (n_exp − 1, n_osc) and
    (n_exp, n_osc − 1). A greedy step adding "any" mode would always pick an oscillatory one
    (it has more freedom), so the kinds are kept apart and the selection rule decides.
    ``exponential``: the exponential-only fits already made (the (n, 0) parents)."""
    if omega_bounds is None:
        out, tau, omega = [], np.zeros(0), np.zeros(0)
        for _n in range(n_max):
            tau, omega, chi2 = _add_mode(problem, tau, omega, bounds)
            out.append((tau, omega, chi2))
        return out
    best: dict[tuple[int, int], tuple] = {(0, 0): (np.zeros(0), np.zeros(0), math.inf)}
    for n, fit in enumerate(exponential or (), start=1):
        best[(n, 0)] = fit
    for n in range(1, n_max + 1):
        for n_osc in range(n + 1):
            if (n - n_osc, n_osc) in best:
                continue
            tries = []
            if n_osc < n and (n - n_osc - 1, n_osc) in best:
                tau, omega, _ = best[(n - n_osc - 1, n_osc)]
                tries.append(_add_mode(problem, tau, omega, bounds, omega_bounds))
            if n_osc >= 1 and (n - n_osc, n_osc - 1) in best:
                tau, omega, _ = best[(n - n_osc, n_osc - 1)]
                tries.append(_add_mode(problem, tau, omega, bounds, omega_bounds, True))
            best[(n - n_osc, n_osc)] = min(tries, key=lambda f: f[2])
    return [best[k] for k in sorted(best, key=lambda k: (k[0] + k[1], k[1])) if k[1] >= 1]


def fit_memory_kernel(
    lag_time: np.ndarray,
    kernel_parallel: np.ndarray,
    kernel_parallel_error: np.ndarray,
    kernel_perpendicular: np.ndarray,
    kernel_perpendicular_error: np.ndarray,
    r: np.ndarray,
    *,
    block_kernels: tuple[np.ndarray, np.ndarray] | None = None,
    max_modes: int = 4,
    n_basis: int | None = None,
    fit_max_lag: int | None = None,
    tau_bounds: tuple[float, float] | None = None,
    selection_sigma: float = 3.0,
    oscillatory: bool = False,
    frequency_bounds: tuple[float, float] | None = None,
) -> MemoryKernelFit:
    """Fit K_X(r, t) (L + 1, n_bins) ± block errors by a sum of modes (module doc).

    ``r`` (n_bins,) radii of the bins (their mean distances; NaN for bins without data, which
    are left out). ``block_kernels`` (K∥, K⊥), each (G, L + 1, n_bins) jackknife
    (leave-one-block-out) kernels, give the errors of τ, ω, a, c and Σ a τ (NaN without).
    ``max_modes`` largest n tried; ``n_basis`` B-splines per amplitude profile (default
    min(6, bins with data)); ``fit_max_lag`` last lag fitted (default all); ``tau_bounds``
    (ps) default (Δt/2, 2 t_max): a longer mode is a constant over the fitted lags, its
    a τ undetermined. ``oscillatory`` also tries modes with ω > 0 (e^{−t/τ}(a cos ωt +
    c sin ωt/(ωτ)), |c| ≤ a), ω within ``frequency_bounds`` (rad/ps, default
    (1/(2 t_max), π/Δt): from a quarter period beyond the fitted lags to the Nyquist
    frequency of the frames).
    """
    t_all = np.asarray(lag_time, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    kp, ep = np.asarray(kernel_parallel, float), np.asarray(kernel_parallel_error, float)
    kt, et = np.asarray(kernel_perpendicular, float), np.asarray(kernel_perpendicular_error, float)
    shape = (t_all.size, r.size)
    for name, a in (("kernel_parallel", kp), ("kernel_parallel_error", ep),
                    ("kernel_perpendicular", kt), ("kernel_perpendicular_error", et)):  # fmt: skip
        if a.shape != shape:
            raise ValueError(f"{name} must have shape {shape} (lags, bins), got {a.shape}")
    if int(max_modes) < 1:
        raise ValueError(f"max_modes = {max_modes}: must be >= 1")
    n_lags = t_all.size if fit_max_lag is None else int(fit_max_lag) + 1
    if not 2 <= n_lags <= t_all.size:
        raise ValueError(f"fit_max_lag = {fit_max_lag}: must lie in [1, {t_all.size - 1}]")
    used = np.isfinite(r) & np.isfinite(ep[0]) & (ep[0] > 0) & np.isfinite(et[0]) & (et[0] > 0)
    if not np.any(used):
        raise ValueError("no bin has a kernel with finite block errors: nothing to fit")
    n_used = int(used.sum())
    m_basis = min(6, n_used) if n_basis is None else int(n_basis)
    if not 1 <= m_basis <= n_used:
        raise ValueError(f"n_basis = {n_basis}: must lie in [1, {n_used}] (bins with data)")
    dt = float(t_all[1] - t_all[0])
    t = t_all[:n_lags]
    bounds = (0.5 * dt, 2.0 * float(t[-1])) if tau_bounds is None else tuple(map(float, tau_bounds))
    if not 0.0 < bounds[0] < bounds[1]:
        raise ValueError(f"tau_bounds = {tau_bounds}: need 0 < low < high (ps)")
    omega_bounds = None
    if oscillatory:
        omega_bounds = (
            (0.5 / float(t[-1]), math.pi / dt)
            if frequency_bounds is None
            else tuple(map(float, frequency_bounds))
        )
        if not 0.0 < omega_bounds[0] < omega_bounds[1]:
            raise ValueError(f"frequency_bounds = {frequency_bounds}: need 0 < low < high (rad/ps)")
    knots, degree = _basis(r[used], m_basis)
    design = _design(r[used], knots, degree)
    sel = (slice(0, n_lags), used)
    problem = _Problem(t, (kp[sel], kt[sel]), (ep[sel], et[sel]), design)

    fits = _fit_n_modes(problem, int(max_modes), bounds)
    n_exp = len(fits)
    if omega_bounds is not None:
        fits += _fit_n_modes(problem, int(max_modes), bounds, omega_bounds, list(fits))
    chi2 = np.array([c for _, _, c in fits])
    n_modes_c = np.array([tau_.size for tau_, _, _ in fits])
    n_osc_c = np.array([int(np.count_nonzero(w_)) for _, w_, _ in fits])
    # parameters: per mode τ and M coefficients per component; an oscillatory mode has ω and
    # twice the coefficients
    n_par = (n_modes_c + n_osc_c) * (1 + 2 * m_basis)
    dofs = problem.n_data - n_par
    if np.any(dofs[:n_exp] < 1):
        raise ValueError(
            f"{problem.n_data} kernel points for up to {n_par[n_exp - 1]} parameters: fit more "
            "lags or fewer modes (max_modes) or basis functions (n_basis)"
        )
    keep = dofs >= 1  # oscillatory candidates with more parameters than data are dropped
    fits = [f for f, k in zip(fits, keep, strict=True) if k]
    chi2, n_modes_c, n_osc_c, n_par, dofs = (
        x[keep] for x in (chi2, n_modes_c, n_osc_c, n_par, dofs)
    )
    chi2_red = chi2 / dofs
    # errors scaled by the Birge ratio of the best fit when even that one is above 1
    scale = max(1.0, float(chi2_red.min()))
    limit = scale * (1.0 + selection_sigma * np.sqrt(2.0 / dofs))
    passing = np.flatnonzero(chi2_red <= limit)
    best = int(min(passing, key=lambda c: (n_par[c], n_osc_c[c], chi2[c])))
    tau, omega, _ = fits[best]
    osc_args = omega if np.any(omega) else None
    chi2_best, ((c_par, s_par), (c_perp, s_perp)) = problem.solve(tau, None, osc_args)
    dof = int(dofs[best])
    n_b = r.size

    def per_bin(c):
        full = np.full((tau.size, n_b), np.nan)
        full[:, used] = c @ design.T
        return full

    amp_par, amp_perp = per_bin(c_par), per_bin(c_perp)
    sine_par, sine_perp = per_bin(s_par), per_bin(s_perp)

    def model_kernel(a, c):
        return sum(mode_kernel(t, tau[k], omega[k], a[k], c[k]) for k in range(tau.size))

    residual = []
    for k, e, a, c in ((kp, ep, amp_par, sine_par), (kt, et, amp_perp, sine_perp)):
        model = model_kernel(a, c)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (k[:n_lags] - model) / e[:n_lags]
            finite = np.isfinite(z)
            rms = np.sqrt(np.where(finite, z * z, 0.0).sum(0) / finite.sum(0))
        residual.append(np.where(used, rms, np.nan))

    weight = (tau / (1.0 + (omega * tau) ** 2))[:, None]  # ∫K of a mode is weight·(a + c)

    # jackknife over the error blocks: refit from this solution leaving one block out
    nan_modes = np.full(tau.size, np.nan)
    nan_amp = np.full((tau.size, n_b), np.nan)
    errors = {"tau": nan_modes, "omega": nan_modes, "par": nan_amp, "perp": nan_amp,
              "sine_par": nan_amp, "sine_perp": nan_amp,
              "friction_parallel": np.full(n_b, np.nan),
              "friction_perpendicular": np.full(n_b, np.nan)}  # fmt: skip
    if block_kernels is not None:
        jp, jt = (np.asarray(b, dtype=np.float64) for b in block_kernels)
        g = jp.shape[0]
        if jp.shape != (g, *shape) or jt.shape != jp.shape or g < 2:
            raise ValueError(f"block_kernels must be two (G >= 2, {shape[0]}, {shape[1]}) arrays")
        samples: dict[str, list] = {k: [] for k in errors}
        for b in range(g):
            targets = [np.where(np.isfinite(x), x, 0.0) for x in (jp[b][sel], jt[b][sel])]
            tau_b, omega_b = _polish(problem, tau, bounds, targets, omega, omega_bounds)
            _, ((cp, sp), (ct, st)) = problem.solve(
                tau_b, targets, omega_b if np.any(omega_b) else None
            )
            w_b = (tau_b / (1.0 + (omega_b * tau_b) ** 2))[:, None]
            values = {
                "tau": tau_b,
                "omega": omega_b,
                "par": per_bin(cp),
                "perp": per_bin(ct),
                "sine_par": per_bin(sp),
                "sine_perp": per_bin(st),
                "friction_parallel": (w_b * per_bin(cp + sp)).sum(0),
                "friction_perpendicular": (w_b * per_bin(ct + st)).sum(0),
            }
            for name, value in values.items():
                samples[name].append(value)

        def jack(x):
            x = np.array(x)
            return np.sqrt((g - 1) / g * ((x - x.mean(0)) ** 2).sum(0))

        errors = {name: jack(v) for name, v in samples.items()}
        errors["omega"] = np.where(omega > 0.0, errors["omega"], 0.0)
    return MemoryKernelFit(
        tau=_read_only(tau),
        tau_error=_read_only(errors["tau"]),
        amplitude_parallel=_read_only(amp_par),
        amplitude_parallel_error=_read_only(errors["par"]),
        amplitude_perpendicular=_read_only(amp_perp),
        amplitude_perpendicular_error=_read_only(errors["perp"]),
        markovian_parallel=_read_only((weight * (amp_par + sine_par)).sum(0)),
        markovian_parallel_error=_read_only(errors["friction_parallel"]),
        markovian_perpendicular=_read_only((weight * (amp_perp + sine_perp)).sum(0)),
        markovian_perpendicular_error=_read_only(errors["friction_perpendicular"]),
        chi2_reduced=float(chi2_best / dof) if dof > 0 else math.nan,
        residual_rms_parallel=_read_only(residual[0]),
        residual_rms_perpendicular=_read_only(residual[1]),
        knots=_read_only(knots),
        degree=int(degree),
        coefficients_parallel=_read_only(c_par),
        coefficients_perpendicular=_read_only(c_perp),
        candidate_modes=_read_only(n_modes_c),
        candidate_chi2=_read_only(chi2),
        candidate_chi2_reduced=_read_only(chi2_red),
        selection_rule=(
            f"fewest parameters (then fewest oscillatory modes) with chi2/dof <= "
            f"s (1 + {selection_sigma:g} sqrt(2/dof)), s = max(1, smallest chi2/dof of the "
            f"{chi2.size} candidates) = {scale:.4g}; dof = N - (n + n_osc) (1 + 2 x {m_basis}), "
            f"N = {problem.n_data}"
        ),
        fit_lags=int(n_lags),
        n_data=int(problem.n_data),
        tau_bounds=(float(bounds[0]), float(bounds[1])),
        frequency=_read_only(omega),
        frequency_error=_read_only(errors["omega"]),
        sine_amplitude_parallel=_read_only(sine_par),
        sine_amplitude_parallel_error=_read_only(errors["sine_par"]),
        sine_amplitude_perpendicular=_read_only(sine_perp),
        sine_amplitude_perpendicular_error=_read_only(errors["sine_perp"]),
        sine_coefficients_parallel=_read_only(s_par),
        sine_coefficients_perpendicular=_read_only(s_perp),
        candidate_oscillatory=_read_only(n_osc_c),
        frequency_bounds=(math.nan, math.nan) if omega_bounds is None else omega_bounds,
    )


# --------------------------------------------------------------------------------------------
# The estimator


class PairMemoryKernel:
    """Pair memory kernels K∥(r, t), K⊥(r, t) and their multi-exponential fit (module doc).

    Parameters
    ----------
    cutoff, n_bins, kT, max_lag : as :class:`~mzdpd.estimators.friction.GreenKuboFriction`
        (nm, bins on [0, r_c], kJ/mol, lags in sample intervals).
    max_modes : the most exponential modes tried (0: no fit).
    n_basis : B-splines per amplitude profile (default min(6, bins with data)).
    fit_max_lag : last lag fitted (default ``max_lag``).
    tau_bounds : (low, high) ps for the decay times (default (Δt_s/2, 2 t_fit)).
    selection_sigma : the mode-selection tolerance in σ of χ²/dof (see the module doc).
    oscillatory : also try oscillatory modes (ω > 0; see the module doc).
    frequency_bounds : (low, high) rad/ps for ω (default (1/(2 t_fit), π/Δt_s)).
    **options : the other :class:`GreenKuboFriction` options (``projection``, ``plateau``,
        ``window``, ``n_sigma``, ``n_blocks``, ``mean_force_bins``, ``sample_dt``).
    """

    def __init__(
        self,
        cutoff: float,
        n_bins: int,
        kT: float,
        max_lag: int,
        *,
        max_modes: int = 4,
        n_basis: int | None = None,
        fit_max_lag: int | None = None,
        tau_bounds: tuple[float, float] | None = None,
        selection_sigma: float = 3.0,
        oscillatory: bool = False,
        frequency_bounds: tuple[float, float] | None = None,
        **options: Any,
    ) -> None:
        if int(max_modes) < 0:
            raise ValueError(f"max_modes = {max_modes}: must be >= 0 (0: no fit)")
        if fit_max_lag is not None and not 1 <= int(fit_max_lag) <= int(max_lag):
            raise ValueError(f"fit_max_lag = {fit_max_lag}: must lie in [1, max_lag = {max_lag}]")
        if "mean_force" in options:
            raise ValueError("mean_force: PairMemoryKernel estimates m(r) from the same data")
        GreenKuboFriction(cutoff, n_bins, kT, max_lag, **options)  # validates the options
        self.cutoff, self.n_bins, self.kT, self.max_lag = (
            float(cutoff),
            int(n_bins),
            float(kT),
            int(max_lag),
        )
        self.max_modes = int(max_modes)
        self.n_basis = n_basis
        self.fit_max_lag = fit_max_lag
        self.tau_bounds = tau_bounds
        self.selection_sigma = float(selection_sigma)
        self.oscillatory = bool(oscillatory)
        self.frequency_bounds = frequency_bounds
        self.options = dict(options)

    def accumulator(self, **extra: Any) -> GreenKuboFriction:
        """A Green–Kubo accumulator with this estimator's settings (feed it, then
        :meth:`from_accumulator`)."""
        return GreenKuboFriction(
            self.cutoff, self.n_bins, self.kT, self.max_lag, **self.options, **extra
        )

    def compute(
        self,
        h5md_path: str | os.PathLike[str],
        *,
        group: str = "trajectory",
        frames: Any = None,
        chunk_frames: int = 500,
        warn: bool = True,
    ) -> PairMemoryKernelResult:
        """The kernels from a CG H5MD file with ``pair_forces/`` and the positions of the same
        steps in ``particles/<group>`` (two passes in chunks, as
        :func:`~mzdpd.estimators.friction.friction_from_h5md`: m(r), then the correlations)."""
        import h5py  # the step lists only

        p = Path(h5md_path)
        read_pair_forces(p, frames=slice(0, 0))  # a clear error for a file without pair forces
        with h5py.File(p, "r") as f:
            pf_steps = f["pair_forces/step"][()].astype(np.int64)
            key = f"particles/{group}/position/step"
            if key not in f:
                raise ValueError(f"{p}: no {key}; pass group= the CG particle group")
            pos_steps = f[key][()].astype(np.int64)
        selected = np.atleast_1d(
            np.arange(pf_steps.size)[slice(None) if frames is None else frames]
        )
        if selected.size == 0:
            raise ValueError(f"{p}: no pair-force frames selected")
        where = {int(s): k for k, s in enumerate(pos_steps)}
        missing = [int(pf_steps[t]) for t in selected if int(pf_steps[t]) not in where]
        if missing:
            raise ValueError(
                f"{p}: no positions at {len(missing)} pair-force steps (first {missing[:5]}): "
                f"store particles/{group}/position at every pair-force step"
            )
        chunks = [selected[a : a + chunk_frames] for a in range(0, selected.size, chunk_frames)]

        def read(chunk):
            pf = read_pair_forces(p, frames=chunk)
            traj = read_h5md(p, group=group, frames=[where[int(s)] for s in pf.step])
            return pf, traj.position, traj.box

        probe = self.accumulator()
        for chunk in chunks:
            probe.accumulate_mean_force(*read(chunk))
        gk = self.accumulator(mean_force=probe.mean_force_table())
        for chunk in chunks:
            gk.accumulate(*read(chunk))
        return self.from_accumulator(gk, warn=warn)

    def from_accumulator(
        self, gk: GreenKuboFriction, *, warn: bool = True
    ) -> PairMemoryKernelResult:
        """The kernels from a fed :class:`GreenKuboFriction` (e.g. :meth:`accumulator`)."""
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore", GreenKuboWarning)
            friction = gk.compute(fit=None, warn=False)
        par, perp, origins, dt = _block_kernels(gk)
        return self._result(friction, par, perp, origins, float(dt), warn)

    def _result(self, fr: FrictionResult, par, perp, origins, dt, warn) -> PairMemoryKernelResult:
        beta = 1.0 / self.kT
        total_o = origins.sum(0)
        k_par = beta * _ratio(par.sum(0), total_o)
        k_perp = 0.5 * beta * _ratio(perp.sum(0), total_o)
        e_par = block_error(beta * _ratio(par, origins))
        e_perp = block_error(0.5 * beta * _ratio(perp, origins))
        messages = [m for m in fr.warnings if "no pair samples" in m or "not longer than" in m]

        # sampling check on the pair-averaged kernel (all bins' origins pooled)
        pooled_par = beta * _ratio(par.sum((0, 2)), total_o.sum(1))
        pooled_perp = 0.5 * beta * _ratio(perp.sum((0, 2)), total_o.sum(1))
        tau_pooled = force_correlation_time(np.stack([pooled_par, pooled_perp], axis=1), dt)
        tau_f = float(np.nanmin(tau_pooled)) if np.any(np.isfinite(tau_pooled)) else math.nan
        resolved = bool(math.isfinite(tau_f) and dt <= tau_f / COARSE_SAMPLING_RATIO)
        if math.isfinite(tau_f) and not resolved:
            messages.append(
                f"the frame interval is too coarse: Δt_s = {dt:.3g} ps > τ_F/"
                f"{COARSE_SAMPLING_RATIO:g} (τ_F = {tau_f:.3g} ps, the force correlation time "
                "of the pair kernel), so the kernel's decay is not resolved and its modes are "
                f"not determined; store CG frames at least every "
                f"{tau_f / COARSE_SAMPLING_RATIO:.3g} ps: lower md.cg_interval "
                "(steps between CG frames) or the frame interval of the mapped trajectory"
            )

        fit = None
        if self.max_modes > 0:
            g = par.shape[0]
            jack_o = total_o[None] - origins
            jack = (
                beta * _ratio(par.sum(0)[None] - par, jack_o),
                0.5 * beta * _ratio(perp.sum(0)[None] - perp, jack_o),
            )
            r_fit = np.where(fr.n_origins > 0, fr.r_mean, np.nan)
            try:
                fit = fit_memory_kernel(
                    fr.lag_time,
                    k_par,
                    e_par,
                    k_perp,
                    e_perp,
                    r_fit,
                    block_kernels=jack if g >= 2 else None,
                    max_modes=self.max_modes,
                    n_basis=self.n_basis,
                    fit_max_lag=self.fit_max_lag,
                    tau_bounds=self.tau_bounds,
                    selection_sigma=self.selection_sigma,
                    oscillatory=self.oscillatory,
                    frequency_bounds=self.frequency_bounds,
                )
            except ValueError as exc:
                messages.append(f"no multi-exponential fit: {exc}")
            if fit is not None:
                if fit.n_modes == self.max_modes > 1:
                    messages.append(
                        f"the fit chose the largest number of modes tried ({self.max_modes}): "
                        "more may be needed (raise max_modes) or the kernel is not a sum of "
                        "positive exponentials (a negative tail: allow oscillatory modes, or "
                        "lower fit_max_lag)"
                    )
                lo, hi = fit.tau_bounds
                pinned = [f"{t:.3g}" for t in fit.tau if t >= hi * 0.999 or t <= lo * 1.001]
                if pinned:
                    messages.append(
                        f"decay times {', '.join(pinned)} ps sit at the bounds {lo:.3g}–{hi:.3g} "
                        "ps: such a mode is not resolved by the fitted lags (a tail slower than "
                        "the lags: raise max_lag; faster than the frames: lower md.cg_interval); "
                        "its a τ is not determined"
                    )
                if fit.chi2_reduced > 4.0:
                    messages.append(
                        f"the multi-exponential fit is poor: χ²/dof = {fit.chi2_reduced:.3g} "
                        "against the block errors"
                    )
                for name, gamma, gerr in (
                    ("parallel", fr.friction_parallel, fr.friction_parallel_error),
                    ("perpendicular", fr.friction_perpendicular, fr.friction_perpendicular_error),
                ):
                    mk = getattr(fit, f"markovian_{name}")
                    mk_err = getattr(fit, f"markovian_{name}_error")
                    comb = np.hypot(gerr, np.where(np.isfinite(mk_err), mk_err, 0.0))
                    with np.errstate(invalid="ignore"):
                        off = np.isfinite(gamma) & (np.abs(mk - gamma) > MARKOVIAN_SIGMA * comb)
                    if np.any(off):
                        bins = ", ".join(str(b) for b in np.flatnonzero(off))
                        messages.append(
                            f"Σ a τ of the fit differs from the Green–Kubo plateau γ "
                            f"{'∥' if name == 'parallel' else '⊥'} by more than "
                            f"{MARKOVIAN_SIGMA:g} errors in bins {bins}"
                        )
        if warn:
            for m in messages:
                _warnings.warn(m, MemoryKernelWarning, stacklevel=3)
        tau_bins = force_correlation_time(np.concatenate([k_par, k_perp], axis=1), dt)
        return PairMemoryKernelResult(
            r=fr.r,
            edges=fr.edges,
            r_mean=fr.r_mean,
            n_origins=fr.n_origins,
            lag_time=fr.lag_time,
            kernel_parallel=_read_only(k_par),
            kernel_parallel_error=_read_only(e_par),
            kernel_perpendicular=_read_only(k_perp),
            kernel_perpendicular_error=_read_only(e_perp),
            friction_parallel=fr.friction_parallel,
            friction_parallel_error=fr.friction_parallel_error,
            friction_perpendicular=fr.friction_perpendicular,
            friction_perpendicular_error=fr.friction_perpendicular_error,
            tau_force=tau_f,
            tau_force_parallel=_read_only(tau_bins[: self.n_bins]),
            tau_force_perpendicular=_read_only(tau_bins[self.n_bins :]),
            sampling_resolved=resolved,
            fit=fit,
            warnings=tuple(messages),
            cutoff=self.cutoff,
            kT=self.kT,
            sample_dt=float(dt),
            n_frames=int(fr.n_frames),
            n_blocks=int(par.shape[0]),
        )


# --------------------------------------------------------------------------------------------
# File


_RESULT_UNITS = {
    "r": "nm",
    "edges": "nm",
    "r_mean": "nm",
    "n_origins": "1",
    "lag_time": "ps",
    "kernel_parallel": "amu ps-2",
    "kernel_parallel_error": "amu ps-2",
    "kernel_perpendicular": "amu ps-2",
    "kernel_perpendicular_error": "amu ps-2",
    "friction_parallel": "amu ps-1",
    "friction_parallel_error": "amu ps-1",
    "friction_perpendicular": "amu ps-1",
    "friction_perpendicular_error": "amu ps-1",
    "tau_force_parallel": "ps",
    "tau_force_perpendicular": "ps",
}
_RESULT_ATTRS = {"tau_force": "ps", "cutoff": "nm", "kT": "kJ mol-1", "sample_dt": "ps"}
_FIT_UNITS = {
    "tau": "ps",
    "tau_error": "ps",
    "amplitude_parallel": "amu ps-2",
    "amplitude_parallel_error": "amu ps-2",
    "amplitude_perpendicular": "amu ps-2",
    "amplitude_perpendicular_error": "amu ps-2",
    "markovian_parallel": "amu ps-1",
    "markovian_parallel_error": "amu ps-1",
    "markovian_perpendicular": "amu ps-1",
    "markovian_perpendicular_error": "amu ps-1",
    "residual_rms_parallel": "1",
    "residual_rms_perpendicular": "1",
    "knots": "nm",
    "coefficients_parallel": "amu ps-2",
    "coefficients_perpendicular": "amu ps-2",
    "candidate_modes": "1",
    "candidate_chi2": "1",
    "candidate_chi2_reduced": "1",
    "frequency": "ps-1",
    "frequency_error": "ps-1",
    "sine_amplitude_parallel": "amu ps-2",
    "sine_amplitude_parallel_error": "amu ps-2",
    "sine_amplitude_perpendicular": "amu ps-2",
    "sine_amplitude_perpendicular_error": "amu ps-2",
    "sine_coefficients_parallel": "amu ps-2",
    "sine_coefficients_perpendicular": "amu ps-2",
    "candidate_oscillatory": "1",
}
_FIT_ATTRS = ("chi2_reduced", "degree", "selection_rule", "fit_lags", "n_data")


def write_memory_kernel(result: PairMemoryKernelResult, path: str | os.PathLike[str]) -> Path:
    """Write a :class:`PairMemoryKernelResult` to an HDF5 file (every dataset with a ``unit``
    attribute; the fit in ``fit/``), atomically: a temporary name renamed when complete."""
    import json

    p = Path(path)
    with atomic_h5(p) as f:
        f.attrs["format"] = FILE_FORMAT
        for name, unit in _RESULT_UNITS.items():
            f[name] = np.asarray(getattr(result, name))
            f[name].attrs["unit"] = unit
        for name, unit in _RESULT_ATTRS.items():
            f.attrs[name] = float(getattr(result, name))
            f.attrs[f"{name}_unit"] = unit
        for name in ("sampling_resolved", "n_frames", "n_blocks"):
            f.attrs[name] = getattr(result, name)
        f.attrs["warnings"] = json.dumps(list(result.warnings))
        if result.fit is not None:
            g = f.create_group("fit")
            for name, unit in _FIT_UNITS.items():
                g[name] = np.asarray(getattr(result.fit, name))
                g[name].attrs["unit"] = unit
            for name in _FIT_ATTRS:
                g.attrs[name] = getattr(result.fit, name)
            g.attrs["tau_bounds"] = np.asarray(result.fit.tau_bounds)
            g.attrs["tau_bounds_unit"] = "ps"
            g.attrs["frequency_bounds"] = np.asarray(result.fit.frequency_bounds)
            g.attrs["frequency_bounds_unit"] = "ps-1"
    return p


def read_memory_kernel(path: str | os.PathLike[str]) -> PairMemoryKernelResult:
    """Read a file of :func:`write_memory_kernel`; a clear error for another file."""
    import json

    import h5py

    p = Path(path)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise ValueError(f"{p}: cannot open the memory-kernel file ({exc})") from None
    with f:
        if f.attrs.get("format") != FILE_FORMAT:
            raise ValueError(f"{p}: not a memory-kernel file (write it with write_memory_kernel)")
        fields: dict[str, Any] = {n: _read_only(friction_dataset(f, n)) for n in _RESULT_UNITS}
        fields.update({n: float(f.attrs[n]) for n in _RESULT_ATTRS})
        fields["sampling_resolved"] = bool(f.attrs["sampling_resolved"])
        fields["n_frames"] = int(f.attrs["n_frames"])
        fields["n_blocks"] = int(f.attrs["n_blocks"])
        fields["warnings"] = tuple(json.loads(f.attrs["warnings"]))
        fit = None
        if "fit" in f:
            g = f["fit"]
            # files written before oscillatory modes lack frequency/sine_*: read as ω = 0, c = 0
            fit_fields: dict[str, Any] = {n: _read_only(g[n][()]) for n in _FIT_UNITS if n in g}
            fit_fields["chi2_reduced"] = float(g.attrs["chi2_reduced"])
            fit_fields["degree"] = int(g.attrs["degree"])
            sr = g.attrs["selection_rule"]
            fit_fields["selection_rule"] = sr.decode() if isinstance(sr, bytes) else str(sr)
            fit_fields["fit_lags"] = int(g.attrs["fit_lags"])
            fit_fields["n_data"] = int(g.attrs["n_data"])
            fit_fields["tau_bounds"] = tuple(float(x) for x in g.attrs["tau_bounds"])
            if "frequency_bounds" in g.attrs:
                fit_fields["frequency_bounds"] = tuple(
                    float(x) for x in g.attrs["frequency_bounds"]
                )
            fit = MemoryKernelFit(**fit_fields)
    return PairMemoryKernelResult(fit=fit, **fields)
