"""Fit an r-dependent friction γ(r) to the DPD weight form γ(r) = γ₀ (1 − r/r_c)^s.

External engines (LAMMPS ``pair_style dpd/tstat`` and ``dpd/ext/tstat``, OpenMM custom forces
written in closed form) cannot take a tabulated friction; they take the weight form

    γ_fit(r) = γ₀ w(r)^s,   w(r) = max(0, 1 − r/r_c),

with γ₀ in amu ps⁻¹ and a dimensionless exponent s (s = 2 is Groot–Warren's w_D = w_R²).
:func:`fit_weight_form` finds γ₀ (and s unless it is given) by least squares on the grid where
γ(r) is known, and reports how far the fit is from γ(r):

    rms_error      = sqrt( mean_k (γ_fit(r_k) − γ(r_k))² )                 (amu ps⁻¹)
    relative_error = ∫₀^{r_c} |γ_fit − γ| dr / ∫₀^{r_c} |γ| dr              (trapezoid rule)

For a fixed s the least-squares γ₀ is closed form, γ₀ = Σ_k γ_k w_k^s / Σ_k w_k^{2s}. With s
free the fit is variable projection: γ₀(s) is eliminated in closed form and the residual
‖γ₀(s) w^s − γ‖ is minimised over s ≥ 0 by ``scipy.optimize.least_squares`` (started from the
best point of a coarse scan over s, so a local minimum is not taken for the global one); this is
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
from scipy.optimize import least_squares

from mzdpd.model.cgmodel import CGModel, ModelTables, WeightFriction

#: exponents above this are not physical weight forms (γ would vanish almost everywhere)
MAX_EXPONENT = 32.0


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


def _basis(r: np.ndarray, cutoff: float, exponent: float) -> np.ndarray:
    # numpy's 0**0 = 1 keeps s = 0 (a step friction) exact at the last grid point, which
    # CGModel.tabulate fills with the value just below r_c
    return np.power(np.clip(1.0 - r / cutoff, 0.0, None), exponent)


def _gamma0(phi: np.ndarray, gamma: np.ndarray) -> float:
    # least squares of γ ≈ γ0 φ with γ0 >= 0 (γ >= 0 and φ >= 0 make the unconstrained one >= 0)
    den = float(phi @ phi)
    return max(0.0, float(phi @ gamma) / den) if den > 0.0 else 0.0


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

    if exponent is None:

        def residual(s: np.ndarray) -> np.ndarray:
            phi = _basis(r, cutoff, float(s[0]))
            return _gamma0(phi, gamma) * phi - gamma

        scan = np.linspace(0.0, MAX_EXPONENT, 129)
        cost = [float(np.sum(residual(np.array([s])) ** 2)) for s in scan]
        s0 = float(scan[int(np.argmin(cost))])
        sol = least_squares(
            residual, x0=[s0], bounds=([0.0], [MAX_EXPONENT]), xtol=1e-14, ftol=1e-14, gtol=1e-14
        )
        s_fit = float(sol.x[0])
        if float(np.sum(residual(np.array([s0])) ** 2)) < float(np.sum(sol.fun**2)):
            s_fit = s0
    else:
        s_fit = float(exponent)

    phi = _basis(r, cutoff, s_fit)
    g0 = _gamma0(phi, gamma)
    rms, rel = _errors(r, gamma, g0 * phi)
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
