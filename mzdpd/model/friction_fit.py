"""Fit an r-dependent friction γ(r) to the DPD weight form γ(r) = γ₀ (1 − r/r_c)^s.

External engines (LAMMPS ``pair_style dpd/tstat`` and ``dpd/ext/tstat``, OpenMM custom forces
written in closed form) cannot take a tabulated friction; they take the weight form

    γ_fit(r) = γ₀ w(r)^s,   w(r) = max(0, 1 − r/r_c),

with γ₀ in amu ps⁻¹ and a dimensionless exponent s (s = 2 is Groot–Warren's w_D = w_R²).
:func:`fit_weight_form` finds γ₀ (and s unless it is given) by least squares on the grid where
γ(r) is known, and reports how far the fit is from γ(r):

    rms_error      = sqrt( mean_k (γ_fit(r_k) − γ(r_k))² )                 (amu ps⁻¹)
    relative_error = ∫₀^{r_c} |γ_fit − γ| dr / ∫₀^{r_c} |γ| dr              (trapezoid rule)

The least squares itself is :func:`least_squares_weight_form`, the one weight-form fitter of the
project: the Green–Kubo weight fit (:func:`mzdpd.estimators.fit_friction`, weights 1/σ² and
bin-averaged basis) and :func:`fit_weight_form` (unit weights on a grid) both call it. For a
fixed s the weighted least-squares γ₀ is closed form, γ₀ = Σ_k v_k γ_k φ_k / Σ_k v_k φ_k² with
φ_k = w_k^s (v the weights). With s free the fit is variable projection: γ₀(s) is eliminated in
closed form and χ²(s) = Σ_k v_k (γ_k − γ₀(s) φ_k)² is minimised over s ∈ [0, s_max] by a scan
of step 0.25 (0.05 for the Green–Kubo points) followed by Brent's bounded method between the scan
neighbours of the best scan point (so a local minimum is not taken for the global one); this is
exactly the two-parameter nonlinear least-squares problem in (γ₀, s).

:func:`fit_model_friction` gives the weight form of both frictions (γ∥ and γ⊥) of every pair of
a :class:`~mzdpd.model.cgmodel.CGModel`. A friction the model already holds in the weight form
(:class:`~mzdpd.model.WeightFriction`, e.g. the Green–Kubo weight fit, which the ``friction``
stage passes on as its parameters γ₀, s) is taken as it is, with zero fit error, unless another
exponent is imposed; only a tabulated friction (a Green–Kubo spline, a user table) or an
imposed exponent is fitted, on the model's own tabulation grid (:meth:`CGModel.tabulate`), i.e.
on exactly the γ(r) the built-in engine uses. This is the one place where a friction is turned
into the weight form that LAMMPS and OpenMM take.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from mzdpd.model.cgmodel import CGModel, ModelTables, WeightFriction

#: exponents above this are not physical weight forms (γ would vanish almost everywhere)
MAX_EXPONENT = 32.0

#: default step of the exponent scan that brackets the minimum of χ²(s) before Brent's method
#: refines it (the Green–Kubo fit, on noisy points and s <= 8, scans finer)
EXPONENT_SCAN_STEP = 0.25


@dataclass(frozen=True, eq=False)
class WeightFormLeastSquares:
    """The weighted least-squares γ₀ φ(s) through points γ_k: the raw fit, before any policy.

    ``gamma0`` (amu/ps) is the unconstrained least-squares amplitude (it may be < 0 for noisy
    points), ``exponent`` s the fitted or fixed exponent, ``chi2`` = Σ_k v_k (γ_k − γ₀ φ_k)²,
    ``basis`` φ_k = ⟨x^s⟩_k and ``basis_log`` ⟨x^s ln x⟩_k (x = 1 − r/r_c, averaged over a
    point's bin samples; ∂(γ₀ φ_k)/∂s = γ₀ ``basis_log``), for a Gauss–Newton covariance.
    """

    gamma0: float
    exponent: float
    chi2: float
    basis: np.ndarray
    basis_log: np.ndarray


def least_squares_weight_form(
    r: np.ndarray,
    gamma: np.ndarray,
    cutoff: float,
    *,
    weights: np.ndarray | None = None,
    exponent: float | None = None,
    max_exponent: float = MAX_EXPONENT,
    scan_step: float = EXPONENT_SCAN_STEP,
    bin_weights: np.ndarray | None = None,
) -> WeightFormLeastSquares:
    """Weighted least squares of points γ_k (amu ps⁻¹) by γ₀ ⟨(1 − r/r_c)^s⟩_k.

    ``r`` (P,) radii in nm, or (P, M) radii of the samples averaged into each point with
    ``bin_weights`` (P, M) their counts (the model is then averaged the same way,
    φ_k = Σ_m b_km x_km^s / Σ_m b_km); all radii in [0, r_c]. ``weights`` v_k (default 1).
    s is fitted on [0, ``max_exponent``] (scan of step ``scan_step``, then Brent's method
    between the neighbours of the best scan point) unless ``exponent`` fixes it. No input checks
    beyond what the arithmetic needs: the callers validate their own inputs.
    """
    y = np.asarray(gamma, dtype=np.float64)
    v = np.ones_like(y) if weights is None else np.asarray(weights, dtype=np.float64)
    x = 1.0 - np.asarray(r, dtype=np.float64) / cutoff
    if x.ndim == 1:
        x = x[:, None]
        b = np.ones_like(x)
    else:
        b = np.asarray(bin_weights, dtype=np.float64)
    b = b / b.sum(1, keepdims=True)
    x = np.clip(x, 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_x = np.where(x > 0.0, np.log(np.where(x > 0.0, x, 1.0)), 0.0)

    single = x.shape[1] == 1  # a value at r, not a bin average: b = 1, the same numbers faster

    def basis_at(s: float) -> np.ndarray:
        # numpy's 0**0 = 1 keeps s = 0 (a step friction) exact at x = 0
        xs = x**s
        return xs[:, 0] if single else (b * xs).sum(1)

    def averaged(s: float) -> tuple[np.ndarray, np.ndarray]:
        # x^s ln x -> 0 at x = 0
        xs = x**s
        return basis_at(s), (b * xs * log_x).sum(1)

    def gamma0_at(s: float) -> tuple[float, float]:
        phi = basis_at(s)
        den = float(np.sum(v * phi * phi))
        g0 = float(np.sum(v * phi * y) / den) if den > 0.0 else 0.0
        return g0, float(np.sum(v * (y - g0 * phi) ** 2))

    if exponent is None:
        grid = np.linspace(0.0, max_exponent, round(max_exponent / scan_step) + 1)
        # the scan in one array operation, (scan points, P); Brent below refines by gamma0_at
        powers = x[None, :, :] ** grid[:, None, None]
        phis = powers[:, :, 0] if single else (b[None] * powers).sum(2)
        den = (v * phis * phis).sum(1)
        g0s = np.divide((v * phis * y).sum(1), den, out=np.zeros_like(den), where=den > 0.0)
        chi = (v * (y - g0s[:, None] * phis) ** 2).sum(1)
        k = int(np.argmin(chi))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        s_best = float(grid[k])
        if hi > lo:
            opt = minimize_scalar(
                lambda s: gamma0_at(s)[1],
                bounds=(lo, hi),
                method="bounded",
                options={"xatol": 1e-10},
            )
            # Brent's bounded method never evaluates the bracket ends: keep a scan point at
            # the bound (s = 0, a step friction) when it is the better one
            if float(opt.fun) <= gamma0_at(s_best)[1]:
                s_best = float(opt.x)
    else:
        s_best = float(exponent)
    g0, chi2 = gamma0_at(s_best)
    basis, basis_log = averaged(s_best)
    return WeightFormLeastSquares(g0, s_best, chi2, basis, basis_log)


@dataclass(frozen=True)
class WeightFormFit:
    """γ(r) ≈ γ₀ (1 − r/r_c)^exponent on [0, r_c], with the error of the approximation."""

    gamma: float  # amu/ps, γ0 in γ(r) = γ0 (1 − r/r_c)^exponent
    exponent: float  # the fitted (or fixed) exponent
    rms_error: float  # amu/ps, RMS of γ_fit − γ over the fit grid
    relative_error: float  # ∫|γ_fit−γ| dr / ∫|γ| dr over [0, r_c]

    def evaluate(self, r: np.ndarray, cutoff: float) -> np.ndarray:
        """γ_fit(r) = γ₀ w(r)^s, zero at and beyond r_c (amu ps⁻¹)."""
        r = np.asarray(r, dtype=np.float64)
        w = np.clip(1.0 - r / cutoff, 0.0, None)
        return np.where(r < cutoff, self.gamma * np.power(w, self.exponent), 0.0)


def _validated(r: np.ndarray, gamma: np.ndarray, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(r, dtype=np.float64)
    gamma = np.asarray(gamma, dtype=np.float64)
    if not (math.isfinite(cutoff) and cutoff > 0.0):
        raise ValueError(f"friction fit: cutoff = {cutoff} nm must be finite and > 0")
    if r.ndim != 1 or r.shape != gamma.shape or r.size < 2:
        raise ValueError(
            f"friction fit: r and gamma must be 1-D of the same length >= 2, "
            f"got shapes {r.shape} and {gamma.shape}"
        )
    if not np.all(np.isfinite(r)):
        raise ValueError("friction fit: r holds NaN or inf")
    if not np.all(np.isfinite(gamma)):
        bad = int(np.flatnonzero(~np.isfinite(gamma))[0])
        raise ValueError(f"friction fit: gamma is NaN or inf at r = {r[bad]:.4g} nm")
    if np.any(r < 0.0) or np.any(np.diff(r) <= 0.0):
        raise ValueError("friction fit: r must be >= 0 and increase strictly")
    if np.any(gamma < 0.0):
        k = int(np.argmin(gamma))
        raise ValueError(
            f"friction fit: gamma must be >= 0 (a negative friction heats the system); "
            f"smallest is {gamma[k]:.4g} amu/ps at r = {r[k]:.4g} nm"
        )
    inside = r <= cutoff
    if np.count_nonzero(inside) < 2:
        raise ValueError(f"friction fit: fewer than 2 grid points inside r_c = {cutoff} nm")
    return r[inside], gamma[inside]


def _errors(r: np.ndarray, gamma: np.ndarray, fitted: np.ndarray) -> tuple[float, float]:
    diff = fitted - gamma
    rms = float(np.sqrt(np.mean(diff**2)))
    norm = float(np.trapezoid(np.abs(gamma), r))
    rel = float(np.trapezoid(np.abs(diff), r)) / norm if norm > 0.0 else 0.0
    return rms, rel


def fit_weight_form(
    r: np.ndarray, gamma: np.ndarray, cutoff: float, *, exponent: float | None = None
) -> WeightFormFit:
    """Least-squares fit of γ(r) (amu ps⁻¹ on radii r in nm) by γ₀ (1 − r/r_c)^s.

    ``exponent=None`` fits γ₀ and s ∈ [0, :data:`MAX_EXPONENT`]; a given exponent fits γ₀ only
    (closed form). Points beyond ``cutoff`` are ignored. All-zero friction gives γ₀ = 0 with zero
    error (s = the given exponent, or 2). Raises :class:`ValueError` on negative, NaN or
    inconsistent input.
    """
    if exponent is not None and not (math.isfinite(exponent) and exponent >= 0.0):
        raise ValueError(f"friction fit: exponent = {exponent} must be finite and >= 0")
    r, gamma = _validated(r, gamma, cutoff)
    if not np.any(gamma > 0.0):
        return WeightFormFit(0.0, 2.0 if exponent is None else float(exponent), 0.0, 0.0)

    # γ >= 0 and φ >= 0 make the unconstrained least-squares γ₀ >= 0; max() only guards rounding
    fit = least_squares_weight_form(r, gamma, cutoff, exponent=exponent)
    g0, s_fit = max(0.0, fit.gamma0), fit.exponent
    rms, rel = _errors(r, gamma, g0 * fit.basis)
    return WeightFormFit(gamma=g0, exponent=s_fit, rms_error=rms, relative_error=rel)


@dataclass(frozen=True)
class PairFrictionFit:
    """Weight-form fits of one pair's frictions; ``None`` where the pair has no such friction."""

    pair: str  # "A-B", the PairInteraction's name
    type_a: str
    type_b: str
    cutoff: float  # nm
    parallel: WeightFormFit | None
    perpendicular: WeightFormFit | None


def fit_model_friction(
    model: CGModel,
    *,
    n_points: int = 2001,
    exponent_parallel: float | None = None,
    exponent_perpendicular: float | None = None,
    tables: ModelTables | None = None,
) -> tuple[PairFrictionFit, ...]:
    """The weight form of γ∥(r) and γ⊥(r) of every pair of ``model``.

    A :class:`~mzdpd.model.WeightFriction` term whose exponent is free or equal to the fixed
    one is its own weight form (γ₀ and s as the model holds them, zero error). Any other
    friction is fitted by :func:`fit_weight_form` on the grid r_k = k r_c/(n_points − 1) of
    :meth:`CGModel.tabulate` (``tables``, if given, must be ``model.tabulate(n_points)``).
    A friction a pair does not have, or that is zero everywhere, gives ``None``. Fixed exponents
    (e.g. 2 for LAMMPS ``dpd/tstat`` or OpenMM's DPDIntegrator, whose weight is fixed) fit γ₀
    only.
    """
    if tables is None:
        tables = model.tabulate(n_points)
    fits = []
    for row, p in enumerate(model.pairs):
        r = np.linspace(0.0, p.cutoff, n_points)
        out: list[WeightFormFit | None] = []
        for term, table, s in (
            (p.friction_parallel, tables.friction_parallel, exponent_parallel),
            (p.friction_perpendicular, tables.friction_perpendicular, exponent_perpendicular),
        ):
            if table is None or not np.any(table[row, :n_points] > 0.0):
                out.append(None)
            elif isinstance(term, WeightFriction) and (s is None or s == term.exponent):
                out.append(WeightFormFit(float(term.gamma), float(term.exponent), 0.0, 0.0))
            else:
                out.append(fit_weight_form(r, table[row, :n_points], p.cutoff, exponent=s))
        fits.append(PairFrictionFit(p.name, p.type_a, p.type_b, p.cutoff, out[0], out[1]))
    return tuple(fits)
