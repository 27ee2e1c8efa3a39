"""Smooth friction γ(r) through the Green–Kubo points, vanishing at r_c (docs/design.md §5).

The γ(r) points that reached their plateau are fitted by weighted least squares to
γ₀ (1 − r/r_c)^s (s free, or fixed with ``exponent``) → :class:`~mzdpd.model.WeightFriction`,
or smoothed by a weighted smoothing spline pinned to 0 at r_c →
:class:`~mzdpd.model.TabulatedFriction`; both vanish at r_c.

Units: r nm, γ amu ps⁻¹.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mzdpd.estimators.friction.common import read_only
from mzdpd.model.cgmodel import TabulatedFriction, WeightFriction
from mzdpd.model.friction_fit import least_squares_weight_form

__all__ = ["FIT_METHODS", "FrictionFit", "fit_friction"]

FIT_METHODS = ("weight", "spline")

#: upper bound of the fitted exponent s: noisy Green–Kubo points are not let run to the
#: steep weights the grid fit of model.friction_fit allows
MAX_EXPONENT = 8.0
#: step of the exponent scan before Brent's method (fine: χ²(s) of few noisy points is shallow)
SCAN_STEP = 0.05


@dataclass(frozen=True, eq=False)
class FrictionFit:
    """A smooth friction γ(r) through the Green–Kubo points, vanishing at r_c.

    ``method`` ``"weight"``: γ₀ (1 − r/r_c)^s by weighted least squares (weights 1/σ²);
    ``gamma0`` (amu/ps) and ``exponent`` s with their standard errors (from the Gauss–Newton
    covariance, scaled by √χ²_red when χ²_red > 1; the exponent error is 0 when s was fixed).
    ``"spline"``: a weighted smoothing spline (``gamma0``, ``exponent`` NaN), tabulated on
    ``term.r``. ``chi2_reduced`` = χ²/(n − n_parameters) of the points used (``r_used``);
    ``term`` is the model term for :class:`~mzdpd.model.PairInteraction`.
    """

    method: str
    term: WeightFriction | TabulatedFriction
    gamma0: float
    gamma0_error: float
    exponent: float
    exponent_error: float
    chi2_reduced: float
    r_used: np.ndarray

    def __call__(self, r: np.ndarray, cutoff: float) -> np.ndarray:
        return self.term.friction(np.asarray(r, dtype=np.float64), cutoff)


def fit_friction(
    r: np.ndarray,
    gamma: np.ndarray,
    error: np.ndarray,
    cutoff: float,
    *,
    method: str = "weight",
    exponent: float | None = None,
    smoothing: float | None = None,
    table_points: int = 201,
    bin_r: np.ndarray | None = None,
    bin_weights: np.ndarray | None = None,
) -> FrictionFit:
    """Fit friction points γ(r) ± σ (amu/ps) by a function that vanishes at r_c.

    ``"weight"``: weighted least squares of γ₀ (1 − r/r_c)^s; s is fitted on [0, 8] unless
    ``exponent`` fixes it (then the fit is linear in γ₀). ``"spline"``: a cubic smoothing spline
    with weights 1/σ² and an anchor γ(r_c) = 0 of 1000× the largest weight, tabulated on
    ``table_points`` radii from 0 to r_c, clipped at 0 and held constant below the first point
    (no data there to say otherwise).

    A point that is a bin average rather than a value at ``r``: give ``bin_r`` (P, M) radii
    and ``bin_weights`` (P, M) their sample counts, and the ``"weight"`` model is averaged the
    same way, Σ_m w γ(r_m)/Σ_m w (the spline is fitted at ``r``, best the bins' mean radii).
    """
    r = np.asarray(r, dtype=np.float64)
    y = np.asarray(gamma, dtype=np.float64)
    sig = np.asarray(error, dtype=np.float64)
    if not (r.shape == y.shape == sig.shape and r.ndim == 1):
        raise ValueError("r, gamma and error must be 1-D arrays of one length")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(sig)) and np.all(sig > 0.0)):
        raise ValueError("gamma must be finite and error finite and > 0")
    if np.any(r < 0.0) or np.any(r >= cutoff):
        raise ValueError(f"r must lie in [0, r_c = {cutoff}) nm")
    w = 1.0 / sig**2
    if method == "weight":
        radii, counts = r, None
        if bin_r is not None:
            radii = np.asarray(bin_r, dtype=np.float64)
            counts = np.asarray(bin_weights, dtype=np.float64)
            if radii.shape != counts.shape or radii.ndim != 2 or radii.shape[0] != r.size:
                raise ValueError("bin_r and bin_weights must be (P, M) alike, P = len(r)")
            if np.any(radii > cutoff) or np.any(counts < 0.0) or np.any(counts.sum(1) <= 0.0):
                raise ValueError("bin_r must lie in [0, r_c] and bin_weights be >= 0, > 0 per bin")
        if exponent is None:
            if r.size < 2:
                raise ValueError("fitting the exponent needs at least 2 points")
            n_par = 2
        else:
            if not (math.isfinite(exponent) and exponent >= 0.0):
                raise ValueError(f"exponent = {exponent}: must be finite and >= 0")
            n_par = 1
        # the one weight-form least squares of the project (model.friction_fit), here with
        # weights 1/σ² and the bin-averaged basis
        ls = least_squares_weight_form(
            radii,
            y,
            cutoff,
            weights=w,
            exponent=exponent,
            max_exponent=MAX_EXPONENT,
            scan_step=SCAN_STEP,
            bin_weights=counts,
        )
        g0, s_best, chi2, basis, basis_log = (
            ls.gamma0,
            ls.exponent,
            ls.chi2,
            ls.basis,
            ls.basis_log,
        )
        dof = r.size - n_par
        chi2_red = chi2 / dof if dof > 0 else math.nan
        scale = max(1.0, chi2_red) if math.isfinite(chi2_red) else 1.0
        if n_par == 2:
            jac = np.stack([basis, g0 * basis_log], axis=1)
            normal = jac.T @ (w[:, None] * jac)
            try:
                cov = np.linalg.inv(normal) * scale
                g0_err, s_err = math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0))
            except np.linalg.LinAlgError:
                g0_err = s_err = math.nan
        else:
            g0_err = math.sqrt(scale / float(np.sum(w * basis * basis)))
            s_err = 0.0
        term = WeightFriction(max(g0, 0.0), s_best)
        return FrictionFit(
            method="weight",
            term=term,
            gamma0=g0,
            gamma0_error=g0_err,
            exponent=s_best,
            exponent_error=s_err,
            chi2_reduced=chi2_red,
            r_used=read_only(r),
        )
    if method == "spline":
        from scipy.interpolate import make_smoothing_spline

        if r.size < 5:
            raise ValueError("the smoothing spline needs at least 5 points")
        order = np.argsort(r)
        xs = np.append(r[order], cutoff)
        ys = np.append(y[order], 0.0)
        ws = np.append(w[order], 1000.0 * w.max())
        spline = make_smoothing_spline(xs, ys, w=ws, lam=smoothing)
        grid = np.linspace(0.0, cutoff, int(table_points))
        values = spline(np.maximum(grid, xs[0]))
        values = np.clip(values, 0.0, None)
        values[-1] = 0.0
        resid = (y - spline(r)) ** 2 * w
        dof = r.size - 1
        chi2_red = float(resid.sum() / dof) if dof > 0 else math.nan
        return FrictionFit(
            method="spline",
            term=TabulatedFriction(grid, values),
            gamma0=math.nan,
            gamma0_error=math.nan,
            exponent=math.nan,
            exponent_error=math.nan,
            chi2_reduced=chi2_red,
            r_used=read_only(r),
        )
    raise ValueError(f"method {method!r}: must be one of {FIT_METHODS}")
