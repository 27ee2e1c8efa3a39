"""Validation metrics of a CG model against its MD reference (DESIGN §7), each with its error.

Arrays in, numbers out; NumPy only, no configuration, no I/O. Every metric is a frozen
:class:`Metric` ``(value, error)``; ``error`` is one standard error obtained by linear (first
order) propagation of the input errors, NaN where the inputs carry none.

Metrics
-------
* :func:`rdf_error` — ε_g = ∫₀^{r_max} |g_CG − g_MD| dr / ∫₀^{r_max} g_MD dr (dimensionless).
* :func:`relative_error`, :func:`pressure_error` — |x/x_ref − 1|, e.g. |D_CG/D_MD − 1|.
* :func:`vacf_error` — L1 distance of the normalised velocity autocorrelations over the first
  correlation times.
* :func:`speedup` — (MD CPU seconds per simulated ps) / (CG CPU seconds per simulated ps).
* :func:`diffusion_from_msd` — D from the Einstein relation MSD(t) ≈ 6 D t + c, for MSD arrays.
* :func:`msd_vacf_from_trajectory` — MSD and VACF of a stored trajectory by FFT, as the same
  :class:`~mzdpd.dpd.observables.MSDResult` / :class:`~mzdpd.dpd.observables.VACFResult` the
  engine's streaming correlators give, so the MD side (the mapped CG trajectory) and the CG side
  are measured by the same estimator.

Units (DESIGN §1): r nm, t ps, MSD nm², VACF nm²/ps², D nm²/ps, pressure kJ mol⁻¹ nm⁻³.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from mzdpd.dpd.observables import MSDResult, VACFResult, einstein_fit_mask

__all__ = [
    "DiffusionMetric",
    "Metric",
    "RDFErrorMetric",
    "VACFErrorMetric",
    "diffusion_from_msd",
    "msd_vacf_from_trajectory",
    "pressure_error",
    "rdf_error",
    "relative_error",
    "speedup",
    "unwrap_positions",
    "vacf_error",
]

#: Default level of the normalised MD VACF that ends the VACF comparison window.
VACF_DECAY_LEVEL = 0.05

#: :func:`unwrap_positions` warns when a particle moves more than this fraction of a box edge
#: between frames (the minimum image fails beyond one half).
UNWRAP_WARN_FRACTION = 0.4


@dataclass(frozen=True)
class Metric:
    """A validation metric and its standard error (NaN: no estimate). Units as documented by the
    function that made it."""

    value: float
    error: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        """All fields as plain Python values (tuples become lists), for JSON."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@dataclass(frozen=True)
class RDFErrorMetric(Metric):
    """:func:`rdf_error` with its integration limit ``r_max`` (nm) and ``noise_floor``, the value
    expected from the input errors alone if both curves were the same function:
    ``√(2/π) Σ_k w_k √(σ_CG,k² + σ_MD,k²) / ∫ g_MD dr`` (the mean of |N(0, σ²)| is σ√(2/π)).
    A value at or below the floor means the curves agree within their noise."""

    r_max: float = math.nan
    noise_floor: float = math.nan


@dataclass(frozen=True)
class VACFErrorMetric(Metric):
    """:func:`vacf_error` with its integration limit ``t_max`` (ps) and how it was chosen
    (``"given"``, ``"decay"``: where C_MD(t)/C_MD(0) first falls below the level, or ``"all"``:
    the whole common range, the MD VACF never decayed that far)."""

    t_max: float = math.nan
    t_max_rule: str = ""


@dataclass(frozen=True)
class DiffusionMetric(Metric):
    """A self-diffusion coefficient D (nm²/ps) and its error, with the lag range of the fit
    (ps) and the error method (``"particle subsets"``, ``"msd errors (correlated bound)"``,
    ``"slope standard error"``)."""

    fit_range: tuple[float, float] = (math.nan, math.nan)
    error_method: str = ""


# ---------------------------------------------------------------------------------------------
# helpers


def _as_1d(name: str, a: Any) -> np.ndarray:
    x = np.asarray(a, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {x.shape}")
    return x


def _optional_error(name: str, err: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    if err is None:
        return None
    e = np.asarray(err, dtype=np.float64)
    if e.shape != shape:
        raise ValueError(f"{name} has shape {e.shape}, its curve {shape}")
    return e


def _check_grid(name: str, x: np.ndarray) -> None:
    if x.size < 2:
        raise ValueError(f"{name} needs at least 2 points, got {x.size}")
    if not np.all(np.isfinite(x)) or not np.all(np.diff(x) > 0.0):
        raise ValueError(f"{name} must be finite and strictly increasing")


@dataclass(frozen=True)
class _Interpolation:
    """Linear interpolation from ``n_old`` points onto new points, held sparsely: the value at
    new point k is ``(1 − frac_k) y[j_k] + frac_k y[j_k + 1]`` (constant beyond the ends)."""

    j: np.ndarray
    frac: np.ndarray
    n_old: int

    @classmethod
    def between(cls, x_new: np.ndarray, x_old: np.ndarray) -> _Interpolation:
        j = np.clip(np.searchsorted(x_old, x_new, side="right") - 1, 0, x_old.size - 2)
        frac = np.clip((x_new - x_old[j]) / (x_old[j + 1] - x_old[j]), 0.0, 1.0)
        return cls(j, frac, x_old.size)

    def __call__(self, y: np.ndarray) -> np.ndarray:
        return (1.0 - self.frac) * y[self.j] + self.frac * y[self.j + 1]

    def transpose(self, g: np.ndarray) -> np.ndarray:
        """Wᵀ g: a gradient on the new points taken back onto the old points."""
        return np.bincount(self.j, (1.0 - self.frac) * g, self.n_old) + np.bincount(
            self.j + 1, self.frac * g, self.n_old
        )

    def variance(self, err: np.ndarray) -> np.ndarray:
        """Variance at the new points of independent old points with standard errors ``err``."""
        return (1.0 - self.frac) ** 2 * err[self.j] ** 2 + self.frac**2 * err[self.j + 1] ** 2


def _window(x: np.ndarray, upper: float) -> np.ndarray:
    """Grid of the trapezoid rule over ``[x[0], upper]``: the points ``x <= upper`` and, when
    ``upper`` falls between two points, ``upper`` itself."""
    tol = 1e-9 * max(abs(float(x[-1])), 1.0)
    inside = x <= upper + tol
    grid = x[inside]
    if grid.size < x.size and upper - grid[-1] > tol:
        grid = np.append(grid, upper)
    return grid


def _trapezoid_weights(x: np.ndarray) -> np.ndarray:
    """w with ``w @ y = np.trapezoid(y, x)``."""
    w = np.zeros(x.size)
    dx = np.diff(x)
    w[:-1] += 0.5 * dx
    w[1:] += 0.5 * dx
    return w


def _propagate(gradient: np.ndarray, err: np.ndarray | None) -> float:
    """√(Σ_k (∂f/∂y_k σ_k)²) for independent y_k; 0 without errors."""
    if err is None:
        return 0.0
    return float(np.sqrt(np.sum((gradient * err) ** 2)))


def _l1_ratio(
    x: np.ndarray,
    y_cg: np.ndarray,
    y_ref: np.ndarray,
    upper: float,
    err_cg: np.ndarray | None,
    err_ref: np.ndarray | None,
    x_cg: np.ndarray | None,
    ref_abs: bool,
) -> tuple[float, float, float]:
    """ε = ∫|y_cg − y_ref| / ∫ y_ref (or ∫ |y_ref|) over [x[0], upper] on the reference grid,
    its linearly propagated error and its noise floor. ``y_cg`` lives on ``x_cg`` if given."""
    grid = _window(x, upper)
    p_ref = _Interpolation.between(grid, x)
    p_cg = p_ref if x_cg is None else _Interpolation.between(grid, x_cg)
    w = _trapezoid_weights(grid)
    a_ref = p_ref(y_ref)
    a_cg = p_cg(y_cg)
    diff = a_cg - a_ref
    sign = np.sign(diff)
    numerator = float(w @ np.abs(diff))
    ref_sign = np.sign(a_ref) if ref_abs else np.ones_like(a_ref)
    denominator = float(w @ (a_ref * ref_sign))
    if not denominator > 0.0:
        raise ValueError(
            "the reference curve integrates to zero (or less) over the window: "
            "the relative L1 error is undefined"
        )
    value = numerator / denominator
    # ∂ε/∂y: on the window points, then back onto the input points (Wᵀ)
    grad_cg = p_cg.transpose(w * sign / denominator)
    grad_ref = p_ref.transpose(-w * sign / denominator - value * w * ref_sign / denominator)
    if err_cg is None and err_ref is None:
        error = math.nan
        floor = math.nan
    else:
        error = math.hypot(_propagate(grad_cg, err_cg), _propagate(grad_ref, err_ref))
        var_cg = p_cg.variance(err_cg) if err_cg is not None else 0.0
        var_ref = p_ref.variance(err_ref) if err_ref is not None else 0.0
        floor = math.sqrt(2.0 / math.pi) * float(w @ np.sqrt(var_cg + var_ref)) / denominator
    return value, error, floor


# ---------------------------------------------------------------------------------------------
# structure


def rdf_error(
    r: np.ndarray,
    g_cg: np.ndarray,
    g_md: np.ndarray,
    r_max: float,
    g_cg_err: np.ndarray | None = None,
    g_md_err: np.ndarray | None = None,
    *,
    r_cg: np.ndarray | None = None,
) -> RDFErrorMetric:
    """Relative L1 distance of two radial distribution functions (dimensionless).

        ε_g = ∫₀^{r_max} |g_CG(r) − g_MD(r)| dr / ∫₀^{r_max} g_MD(r) dr

    Parameters
    ----------
    r : (n,) the MD grid (bin centres), nm, strictly increasing.
    g_cg : CG g(r) on ``r``, or on ``r_cg`` when given (then linearly interpolated onto ``r``;
        constant below ``r_cg[0]``, where g ≈ 0 in the core).
    g_md : (n,) MD g(r) on ``r``.
    r_max : upper limit, nm (the CG cutoff r_c by DESIGN §7). Must lie within ``r`` and
        ``r_cg``.
    g_cg_err, g_md_err : block-average standard errors of the curves (same shapes), or None.
    r_cg : grid of ``g_cg`` (nm) if it differs from ``r``.

    Quadrature: trapezoid rule on the MD grid points from ``r[0]`` to ``r_max`` (with ``r_max``
    added as a point, by linear interpolation, when it falls between two). Below ``r[0]`` (half a
    bin) nothing is added: g ≈ 0 there for a liquid.

    Error: linear propagation through ∂ε/∂g_k with the bins taken as independent; the sign of
    g_CG − g_MD is held fixed. Where the curves agree within noise, |g_CG − g_MD| is biased
    upwards by the noise: compare ``value`` with ``noise_floor``
    (:class:`RDFErrorMetric`). Both errors None: ``error`` and ``noise_floor`` are NaN.
    """
    r = _as_1d("r", r)
    _check_grid("r", r)
    g_md = _as_1d("g_md", g_md)
    g_cg = _as_1d("g_cg", g_cg)
    if g_md.shape != r.shape:
        raise ValueError(f"g_md has shape {g_md.shape}, r {r.shape}")
    if r_cg is None:
        if g_cg.shape != r.shape:
            raise ValueError(
                f"g_cg has shape {g_cg.shape}, r {r.shape}: pass r_cg when the grids differ"
            )
        r_cg_arr = None
    else:
        r_cg_arr = _as_1d("r_cg", r_cg)
        _check_grid("r_cg", r_cg_arr)
        if g_cg.shape != r_cg_arr.shape:
            raise ValueError(f"g_cg has shape {g_cg.shape}, r_cg {r_cg_arr.shape}")
    r_max = float(r_max)
    tol = 1e-9 * max(abs(float(r[-1])), 1.0)
    if not (math.isfinite(r_max) and r[0] < r_max <= r[-1] + tol):
        raise ValueError(
            f"r_max = {r_max:g} nm must lie in ({r[0]:g}, {r[-1]:g}] nm, the range of the MD grid"
        )
    if r_cg_arr is not None and r_max > r_cg_arr[-1] + tol:
        raise ValueError(
            f"r_max = {r_max:g} nm lies beyond the CG grid (last point {r_cg_arr[-1]:g} nm): "
            "compute the CG g(r) further out or lower r_max"
        )
    cg_err = _optional_error("g_cg_err", g_cg_err, g_cg.shape)
    md_err = _optional_error("g_md_err", g_md_err, g_md.shape)
    value, error, floor = _l1_ratio(r, g_cg, g_md, r_max, cg_err, md_err, r_cg_arr, False)
    return RDFErrorMetric(value=value, error=error, r_max=r_max, noise_floor=floor)


# ---------------------------------------------------------------------------------------------
# scalars


def _error_or_zero(e: float | None) -> float:
    return 0.0 if e is None else float(e)


def relative_error(x: float, dx: float | None, ref: float, dref: float | None) -> Metric:
    """ε = |x / x_ref − 1| (dimensionless), e.g. |D_CG/D_MD − 1|.

    Error by linear propagation with independent x and x_ref (``None``: exact)::

        δε = √((δx / x_ref)² + (x δx_ref / x_ref²)²)

    ``ref`` must be non-zero. A NaN input error gives a NaN error.
    """
    x, ref = float(x), float(ref)
    if ref == 0.0 or not math.isfinite(ref):
        raise ValueError(f"the reference value must be finite and non-zero, got {ref}")
    dx_, dref_ = _error_or_zero(dx), _error_or_zero(dref)
    value = abs(x / ref - 1.0)
    error = math.hypot(dx_ / ref, x * dref_ / ref**2)
    return Metric(value=value, error=error)


def pressure_error(
    p_cg: float,
    dp_cg: float | None,
    p_md: float,
    dp_md: float | None,
    *,
    scale: float | None = None,
) -> Metric:
    """Pressure error (dimensionless), pressures in kJ mol⁻¹ nm⁻³.

    ``scale`` None: ε_P = |P_CG / P_MD − 1| (:func:`relative_error`). A pressure near zero makes
    that ratio meaningless; then give a pressure ``scale`` (e.g. the ideal-gas pressure
    ρ k_BT) and ε_P = |P_CG − P_MD| / scale, δε_P = √(δP_CG² + δP_MD²) / scale.
    """
    if scale is None:
        return relative_error(p_cg, dp_cg, p_md, dp_md)
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0.0):
        raise ValueError(f"scale must be a positive pressure, got {scale} kJ mol-1 nm-3")
    value = abs(float(p_cg) - float(p_md)) / scale
    error = math.hypot(_error_or_zero(dp_cg), _error_or_zero(dp_md)) / scale
    return Metric(value=value, error=error)


def speedup(
    md_cpu_seconds: float,
    md_simulated_ps: float,
    cg_cpu_seconds: float,
    cg_simulated_ps: float,
    *,
    md_cpu_seconds_error: float | None = None,
    cg_cpu_seconds_error: float | None = None,
) -> Metric:
    """Speed-up of the CG model over MD (dimensionless)::

        S = (t_MD / τ_MD) / (t_CG / τ_CG)

    with t the CPU seconds spent and τ the simulated time (ps) of each run. Measure both CPU
    times the same way (process CPU time, or wall time × cores used). Error: from the timing
    errors (s) if given, δS/S = √((δt_MD/t_MD)² + (δt_CG/t_CG)²); NaN if neither is given
    (a single timing has no error estimate).
    """
    values = {
        "md_cpu_seconds": md_cpu_seconds,
        "md_simulated_ps": md_simulated_ps,
        "cg_cpu_seconds": cg_cpu_seconds,
        "cg_simulated_ps": cg_simulated_ps,
    }
    for name, v in values.items():
        if not (math.isfinite(float(v)) and float(v) > 0.0):
            raise ValueError(f"{name} must be positive and finite, got {v}")
    md_rate = float(md_cpu_seconds) / float(md_simulated_ps)
    cg_rate = float(cg_cpu_seconds) / float(cg_simulated_ps)
    value = md_rate / cg_rate
    if md_cpu_seconds_error is None and cg_cpu_seconds_error is None:
        return Metric(value=value, error=math.nan)
    rel = math.hypot(
        _error_or_zero(md_cpu_seconds_error) / float(md_cpu_seconds),
        _error_or_zero(cg_cpu_seconds_error) / float(cg_cpu_seconds),
    )
    return Metric(value=value, error=value * rel)


# ---------------------------------------------------------------------------------------------
# dynamics


def vacf_error(
    t: np.ndarray,
    c_cg: np.ndarray,
    c_md: np.ndarray,
    t_max: float | None = None,
    *,
    t_cg: np.ndarray | None = None,
    c_cg_err: np.ndarray | None = None,
    c_md_err: np.ndarray | None = None,
    level: float = VACF_DECAY_LEVEL,
) -> VACFErrorMetric:
    """L1 distance of the normalised velocity autocorrelations (dimensionless)::

        ĉ(t) = C(t) / C(0),   ε_C = ∫₀^{t_max} |ĉ_CG − ĉ_MD| dt / ∫₀^{t_max} |ĉ_MD| dt

    Parameters
    ----------
    t : (n,) MD lag times, ps, strictly increasing from 0.
    c_cg : CG VACF (any normalisation: nm²/ps² or already C/C(0)) on ``t``, or on ``t_cg``
        (linearly interpolated onto ``t``).
    c_md : (n,) MD VACF on ``t``.
    t_max : upper limit, ps. Default: the first correlation times, up to the first lag where
        ĉ_MD falls below ``level`` (0.05). As ĉ_MD starts at 1, this comes before its first zero,
        so the window holds the initial decay and excludes the noisy tail (a dense liquid's
        negative back-scattering lobe is not compared). If ĉ_MD never falls that low, the whole
        common range is used.
    c_cg_err, c_md_err : standard errors of the curves (same units as the curves), or None; the
        error of C(0) in the normalisation is neglected.

    Error: linear propagation as in :func:`rdf_error` (lags taken as independent); NaN without
    curve errors.
    """
    t = _as_1d("t", t)
    _check_grid("t", t)
    c_md = _as_1d("c_md", c_md)
    c_cg = _as_1d("c_cg", c_cg)
    if c_md.shape != t.shape:
        raise ValueError(f"c_md has shape {c_md.shape}, t {t.shape}")
    if t_cg is None:
        if c_cg.shape != t.shape:
            raise ValueError(
                f"c_cg has shape {c_cg.shape}, t {t.shape}: pass t_cg when the grids differ"
            )
        t_cg_arr = None
        t_end = float(t[-1])
    else:
        t_cg_arr = _as_1d("t_cg", t_cg)
        _check_grid("t_cg", t_cg_arr)
        if c_cg.shape != t_cg_arr.shape:
            raise ValueError(f"c_cg has shape {c_cg.shape}, t_cg {t_cg_arr.shape}")
        t_end = float(min(t[-1], t_cg_arr[-1]))
    if c_md[0] == 0.0 or c_cg[0] == 0.0:
        raise ValueError("C(0) is zero: cannot normalise the VACF")
    cg_err = _optional_error("c_cg_err", c_cg_err, c_cg.shape)
    md_err = _optional_error("c_md_err", c_md_err, c_md.shape)
    norm_md = c_md / c_md[0]
    norm_cg = c_cg / c_cg[0]
    if cg_err is not None:
        cg_err = cg_err / abs(c_cg[0])
    if md_err is not None:
        md_err = md_err / abs(c_md[0])
    if t_max is None:
        below = np.flatnonzero((norm_md < level) & (t <= t_end))
        if below.size:
            t_max_used, rule = float(t[below[0]]), "decay"
        else:
            t_max_used, rule = t_end, "all"
    else:
        t_max_used, rule = float(t_max), "given"
        tol = 1e-9 * max(t_end, 1.0)
        if not (math.isfinite(t_max_used) and t[0] < t_max_used <= t_end + tol):
            raise ValueError(
                f"t_max = {t_max_used:g} ps must lie in ({t[0]:g}, {t_end:g}] ps, the common "
                "range of the curves"
            )
    value, error, _ = _l1_ratio(t, norm_cg, norm_md, t_max_used, cg_err, md_err, t_cg_arr, True)
    return VACFErrorMetric(value=value, error=error, t_max=t_max_used, t_max_rule=rule)


def diffusion_from_msd(
    t: np.ndarray,
    msd: np.ndarray,
    msd_err: np.ndarray | None = None,
    fit_range: tuple[float, float] | None = None,
    *,
    msd_subsets: np.ndarray | None = None,
) -> DiffusionMetric:
    """Self-diffusion coefficient from MSD arrays by the Einstein relation (nm²/ps)::

        MSD(t) ≈ 6 D t + c   (least squares over the lags in ``fit_range``)

    The same fit as :func:`mzdpd.dpd.observables.diffusion_coefficient`, for an MSD held as
    arrays (e.g. read back from ``observables.h5``). ``t`` lag times (ps), ``msd`` (nm²).
    Default ``fit_range``: 20% to 80% of the longest lag (ps, inclusive; ≥ 3 lags).

    Error, in order of preference:

    * ``msd_subsets`` (n_subsets, n) MSDs of disjoint particle subsets: the standard error of
      the mean of their slopes, std(D_s, ddof=1)/√n_subsets (``"particle subsets"``);
    * ``msd_err`` (n,) standard errors of the MSD: successive MSD points are strongly
      correlated, so the bound δb ≤ Σ_k |∂b/∂y_k| σ_k, valid for any correlation, is used
      (``"msd errors (correlated bound)"``);
    * else the least-squares slope standard error (``"slope standard error"``), which
      underestimates the error for correlated points.
    """
    t = _as_1d("t", t)
    _check_grid("t", t)
    y = _as_1d("msd", msd)
    if y.shape != t.shape:
        raise ValueError(f"msd has shape {y.shape}, t {t.shape}")
    mask = einstein_fit_mask(t, fit_range)
    tm = t[mask]
    tc = tm - tm.mean()
    sxx = float(tc @ tc)
    coeff = tc / sxx  # slope b = coeff · y
    slope = float(coeff @ y[mask])
    if msd_subsets is not None:
        subsets = np.asarray(msd_subsets, dtype=np.float64)
        if subsets.ndim != 2 or subsets.shape[1] != t.size:
            raise ValueError(f"msd_subsets must have shape (n_subsets, {t.size})")
        if subsets.shape[0] < 2:
            raise ValueError("msd_subsets needs at least 2 subsets")
        d_sub = subsets[:, mask] @ coeff / 6.0
        error = float(np.std(d_sub, ddof=1) / math.sqrt(d_sub.size))
        method = "particle subsets"
    elif msd_err is not None:
        err = _optional_error("msd_err", msd_err, y.shape)
        error = float(np.abs(coeff) @ err[mask]) / 6.0
        method = "msd errors (correlated bound)"
    else:
        resid = y[mask] - (y[mask].mean() + slope * tc)
        dof = tm.size - 2
        error = math.sqrt(float(resid @ resid) / dof / sxx) / 6.0 if dof > 0 else math.nan
        method = "slope standard error"
    return DiffusionMetric(
        value=slope / 6.0,
        error=error,
        fit_range=(float(tm[0]), float(tm[-1])),
        error_method=method,
    )


def unwrap_positions(positions: np.ndarray, box: np.ndarray | None) -> np.ndarray:
    """Continuous (unwrapped) trajectories from wrapped positions, (T, N, 3) nm.

    x_u(0) = x(0),  x_u(t) = x_u(t − 1) + mic(x(t) − x(t − 1)),  mic(d) = d − L round(d / L)

    i.e. the minimum-image displacements between successive frames are accumulated, so a
    particle that leaves through one face and re-enters through the other keeps moving
    continuously. Valid when no particle moves more than half a box edge between frames (a
    ``UserWarning`` is issued when some particle moves more than 0.4 of one); positions that are
    already unwrapped pass through unchanged, so giving the box is always safe.
    ``box``: (3,) or per-frame (T, 3) edges, nm (for frame t the edges of frame t are used);
    None returns the positions as they are (already unwrapped).
    """
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"positions must have shape (T, N, 3), got {x.shape}")
    if box is None:
        return x.copy()
    edges = np.asarray(box, dtype=np.float64)
    if edges.shape == (3,):
        edges = np.broadcast_to(edges, (x.shape[0], 3))
    if edges.shape != (x.shape[0], 3):
        raise ValueError(f"box must have shape (3,) or ({x.shape[0]}, 3), got {edges.shape}")
    if not (np.all(np.isfinite(edges)) and np.all(edges > 0.0)):
        raise ValueError("box edges must be positive and finite")
    step = np.diff(x, axis=0)
    lengths = edges[1:, None, :]
    step -= lengths * np.round(step / lengths)
    if step.size:
        largest = float(np.max(np.abs(step) / lengths))
        if largest > UNWRAP_WARN_FRACTION:
            warnings.warn(
                f"unwrapping: a particle moved {largest:.2f} box edges between two frames; "
                "beyond 0.5 the minimum image picks the wrong image and the unwrapped path, "
                "hence the MSD, is wrong: use frames closer in time",
                UserWarning,
                stacklevel=2,
            )
    out = np.empty_like(x)
    out[0] = x[0]
    np.cumsum(step, axis=0, out=out[1:])
    out[1:] += x[0]
    return out


def _groups(types: np.ndarray, n_subsets: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Group label types·n_subsets + subset (round-robin within each type, by index), as in the
    engine's streaming correlators; subset sizes (n_types, n_subsets)."""
    n_types = int(types.max()) + 1
    subset = np.empty(types.size, dtype=np.int64)
    for a in range(n_types):
        members = np.flatnonzero(types == a)
        subset[members] = np.arange(members.size) % n_subsets
    groups = types * n_subsets + subset
    sizes = np.bincount(groups, minlength=n_types * n_subsets).reshape(n_types, n_subsets)
    return groups, sizes, n_types, n_types * n_subsets


def _fft_lag_sums(x: np.ndarray, n_lags: int, squared_displacement: bool) -> np.ndarray:
    """Per particle, Σ_{t0=0}^{T−1−k} of x(t0 + k)·x(t0) (or |x(t0 + k) − x(t0)|²), k < n_lags.

    x (T, n, 3); returns (n_lags, n). Autocorrelation by zero-padded FFT (Wiener–Khinchin);
    the squared displacement as Σ|x(t0+k)|² + Σ|x(t0)|² − 2 Σ x(t0+k)·x(t0) with the first two
    sums from prefix sums (the FFT algorithm of Kneller et al., nMOLDYN)."""
    n_t = x.shape[0]
    n_fft = 1 << int(2 * n_t - 1).bit_length()
    spectrum = np.fft.rfft(x, n=n_fft, axis=0)
    acf = np.fft.irfft(spectrum * np.conj(spectrum), n=n_fft, axis=0)[:n_lags].sum(axis=2)
    if not squared_displacement:
        return acf
    d = (x * x).sum(axis=2)  # (T, n)
    prefix = np.zeros((n_t + 1, d.shape[1]))
    np.cumsum(d, axis=0, out=prefix[1:])
    k = np.arange(n_lags)
    later = prefix[n_t] - prefix[k]  # Σ_{t=k}^{T−1} |x(t)|²
    earlier = prefix[n_t - k]  # Σ_{t=0}^{T−1−k} |x(t)|²
    return later + earlier - 2.0 * acf


def _correlate(
    values: np.ndarray,
    n_lags: int,
    groups: np.ndarray,
    n_groups: int,
    squared_displacement: bool,
    chunk_bytes: int,
) -> np.ndarray:
    """Σ over origins and the particles of each group, (n_lags, n_groups), in particle chunks."""
    n_t, n = values.shape[:2]
    n_fft = 1 << int(2 * n_t - 1).bit_length()
    per_particle = n_fft * 3 * 16 * 3  # spectrum, its product and the inverse
    chunk = max(1, int(chunk_bytes // per_particle))
    sums = np.zeros((n_lags, n_groups))
    for start in range(0, n, chunk):
        block = values[:, start : start + chunk]
        if squared_displacement:
            block = block - block.mean(axis=0)  # MSD is shift-invariant; keeps the sums small
        per = _fft_lag_sums(block, n_lags, squared_displacement)
        g = groups[start : start + chunk]
        for j in range(n_groups):
            members = g == j
            if np.any(members):
                sums[:, j] += per[:, members].sum(axis=1)
    return sums


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


def _curves(
    sums: np.ndarray, n_origins: np.ndarray, sizes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overall, by-type and by-subset means from per-group sums (n_lags, n_groups)."""
    n_lags = sums.shape[0]
    n_types, n_subsets = sizes.shape
    s = sums.reshape(n_lags, n_types, n_subsets)
    origins = n_origins.astype(np.float64)
    overall = s.sum(axis=(1, 2)) / (sizes.sum() * origins)
    n_by_type = sizes.sum(axis=1).astype(np.float64)
    by_type = np.zeros((n_types, n_lags))
    num = s.sum(axis=2).T
    den = n_by_type[:, None] * origins
    np.divide(num, den, out=by_type, where=den > 0)
    by_subset = np.zeros((n_types, n_subsets, n_lags))
    den_s = sizes[:, :, None].astype(np.float64) * origins
    np.divide(s.transpose(1, 2, 0), den_s, out=by_subset, where=den_s > 0)
    return overall, by_type, by_subset


def msd_vacf_from_trajectory(
    positions: np.ndarray,
    velocities: np.ndarray | None,
    dt: float,
    max_lag: int,
    *,
    box: np.ndarray | None = None,
    types: np.ndarray | None = None,
    n_subsets: int = 5,
    chunk_bytes: int = 64 * 2**20,
) -> tuple[MSDResult, VACFResult | None]:
    """MSD and VACF of a stored trajectory, by the exact multiple-origin estimator::

        MSD(τ_k) = Σ_{t0} Σ_i |x_i(t0 + k) − x_i(t0)|² / (N (T − k))      (nm²)
        C(τ_k)   = Σ_{t0} Σ_i v_i(t0 + k) · v_i(t0) / (N (T − k))          (nm²/ps²)

    over all T − k origins, τ_k = k · dt, k = 0 .. min(max_lag, T − 1). The sums over origins
    are computed by FFT, O(T log T) per particle. The estimator, the result types and the
    particle subsets (round-robin within each type, by index), hence also ``D`` from
    :func:`~mzdpd.dpd.observables.diffusion_coefficient` and
    :func:`~mzdpd.dpd.observables.green_kubo_diffusion`, are those of the engine's streaming
    :class:`~mzdpd.dpd.observables.MeanSquaredDisplacement` and
    :class:`~mzdpd.dpd.observables.VelocityAutocorrelation` (they agree to rounding with
    ``n_lags = max_lag + 1``), so an MD trajectory mapped to CG beads and a CG trajectory are
    measured the same way.

    Parameters
    ----------
    positions : (T, N, 3) nm, unwrapped, or wrapped into the box if ``box`` is given (then
        unwrapped by :func:`unwrap_positions`: frames must be close enough that no particle
        moves half a box edge between them).
    velocities : (T, N, 3) nm/ps, or None (no VACF).
    dt : time between frames, ps.
    max_lag : largest lag, in frames.
    box : (3,) or (T, 3) box edges, nm, for wrapped positions; None if already unwrapped.
    types : (N,) non-negative integer bead types for per-type curves, or None (one type).
    n_subsets : disjoint particle subsets per type, for the error of D (at most N).
    chunk_bytes : memory budget of the FFT work arrays; particles are processed in chunks.

    Centre-of-mass drift is not removed (the engine's correlators do not remove it either).
    """
    x = unwrap_positions(positions, box)
    n_t, n = x.shape[:2]
    if n_t < 2 or n < 1:
        raise ValueError(f"need at least 2 frames and 1 particle, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("positions contain NaN or inf")
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be positive and finite, got {dt} ps")
    if int(max_lag) < 1:
        raise ValueError(f"max_lag must be >= 1 frame, got {max_lag}")
    v = None
    if velocities is not None:
        v = np.asarray(velocities, dtype=np.float64)
        if v.shape != x.shape:
            raise ValueError(f"velocities have shape {v.shape}, positions {x.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("velocities contain NaN or inf")
    if types is None:
        type_arr = np.zeros(n, dtype=np.int64)
    else:
        type_arr = np.asarray(types)
        if not np.issubdtype(type_arr.dtype, np.integer) or type_arr.shape != (n,):
            raise ValueError(f"types must be ({n},) integers")
        if type_arr.min() < 0:
            raise ValueError("types must be non-negative")
        type_arr = type_arr.astype(np.int64)
    if int(n_subsets) < 1:
        raise ValueError(f"n_subsets must be >= 1, got {n_subsets}")
    n_sub = min(int(n_subsets), n)
    groups, sizes, _, n_groups = _groups(type_arr, n_sub)
    n_lags = min(int(max_lag) + 1, n_t)
    lag_time = np.arange(n_lags) * dt
    n_origins = n_t - np.arange(n_lags, dtype=np.int64)

    sums = _correlate(x, n_lags, groups, n_groups, True, chunk_bytes)
    overall, by_type, by_subset = _curves(sums, n_origins, sizes)
    msd = MSDResult(
        lag_time=_read_only(lag_time),
        msd=_read_only(overall),
        n_origins=_read_only(n_origins),
        msd_by_type=_read_only(by_type),
        subset_msd=_read_only(by_subset),
        subset_size=_read_only(sizes),
    )
    if v is None:
        return msd, None
    sums = _correlate(v, n_lags, groups, n_groups, False, chunk_bytes)
    overall, by_type, by_subset = _curves(sums, n_origins, sizes)
    normalized = overall / overall[0] if overall[0] != 0.0 else np.zeros_like(overall)
    vacf = VACFResult(
        lag_time=_read_only(lag_time),
        vacf=_read_only(overall),
        normalized=_read_only(normalized),
        n_origins=_read_only(n_origins),
        vacf_by_type=_read_only(by_type),
        subset_vacf=_read_only(by_subset),
        subset_size=_read_only(sizes),
    )
    return msd, vacf
