"""Self-diffusion coefficients from the MSD (Einstein) and VACF (Green–Kubo) (docs/design.md §7).

* :func:`diffusion_coefficient` — from an :class:`~mzdpd.analysis.correlation.MSDResult`,
  MSD(t) ≈ 6 D t + c, error from the disjoint particle subsets;
* :func:`diffusion_from_msd` — the same fit for an MSD held as arrays;
* :func:`green_kubo_diffusion` — D = (1/3) ∫ ⟨v(t)·v(0)⟩ dt from a
  :class:`~mzdpd.analysis.correlation.VACFResult`;
* :func:`einstein_fit_mask` — the lags of the Einstein fit (shared with the validation);
* :func:`diffusion_time_blocks` — D in independent time blocks of a trajectory, the error of D
  that covers a second run (time-correlated and collective fluctuations included);
* :func:`diffusion_msd_time_blocks` — the same from the time blocks a streamed
  :class:`~mzdpd.analysis.correlation.MSDResult` keeps (the engine's runs);
* :func:`with_time_block_error`, :func:`diffusion_with_time_blocks` — D with the larger of the
  time-block and particle-subset errors (what the validation states for D_MD and D_CG).
* :func:`local_msd_exponent`, :func:`diffusive_window` — α(t) = d ln MSD / d ln t and whether
  the fit window is diffusive (α within a tolerance of 1).

Units (docs/design.md §1): t ps, MSD nm², VACF nm²/ps², D nm²/ps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mzdpd.analysis._arrays import divide_or_zero
from mzdpd.analysis.correlation import (
    MSDResult,
    VACFResult,
    msd_vacf_from_trajectory,
    unwrap_positions,
)
from mzdpd.analysis.statistics import student_t_factor

__all__ = [
    "DiffusionBlocks",
    "DiffusionResult",
    "DiffusiveWindow",
    "diffusion_coefficient",
    "diffusion_from_msd",
    "diffusion_msd_time_blocks",
    "diffusion_time_blocks",
    "diffusion_with_time_blocks",
    "diffusive_window",
    "einstein_fit_mask",
    "green_kubo_diffusion",
    "local_msd_exponent",
    "with_time_block_error",
]


@dataclass(frozen=True)
class DiffusionResult:
    """A self-diffusion coefficient.

    Attributes
    ----------
    D : diffusion coefficient, nm²/ps.
    D_error : its standard error, nm²/ps (method in ``error_method``; NaN if none available).
    fit_range : (t_first, t_last), the first and last lag times used, ps.
    method : ``"einstein"`` (MSD slope) or ``"green-kubo"`` (VACF integral).
    error_method : ``"particle subsets"``, ``"slope standard error"`` or ``"none"``.
    """

    D: float
    D_error: float
    fit_range: tuple[float, float]
    method: str
    error_method: str


def _select_curves(
    overall: np.ndarray,
    by_type: np.ndarray,
    by_subset: np.ndarray,
    subset_size: np.ndarray,
    type_index: int | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The curve for all particles (or one type) and the curves of its non-empty subsets, the
    subsets pooled over types with particle-number weights."""
    if type_index is None:
        weight = subset_size.sum(axis=0)
        pooled = (subset_size[:, :, None] * by_subset).sum(axis=0)
        subsets = divide_or_zero(pooled, weight[:, None].astype(np.float64))
        return overall, subsets[weight > 0]
    type_index = int(type_index)
    if not 0 <= type_index < by_type.shape[0]:
        raise ValueError(f"type_index must lie in [0, {by_type.shape[0]}), got {type_index}")
    if subset_size[type_index].sum() == 0:
        raise ValueError(f"no particles of type {type_index}")
    return by_type[type_index], by_subset[type_index][subset_size[type_index] > 0]


def _lag_mask(lag_time: np.ndarray, t_min: float, t_max: float) -> np.ndarray:
    tol = 1e-9 * max(float(lag_time[-1]), 1.0)
    return (lag_time >= t_min - tol) & (lag_time <= t_max + tol)


def einstein_fit_mask(
    lag_time: np.ndarray, fit_range: tuple[float, float] | None = None
) -> np.ndarray:
    """The lags of the Einstein fit MSD ≈ 6 D t + c: those within ``fit_range`` (ps,
    inclusive), default 20 % to 80 % of the longest lag. At least 3 lags, else ValueError."""
    t = np.asarray(lag_time, dtype=np.float64)
    if fit_range is None:
        t_min, t_max = 0.2 * t[-1], 0.8 * t[-1]
    else:
        t_min, t_max = (float(x) for x in fit_range)
        if not t_min < t_max:
            raise ValueError(f"fit_range must have t_min < t_max, got {fit_range}")
    mask = _lag_mask(t, t_min, t_max)
    if mask.sum() < 3:
        raise ValueError(
            f"fit_range ({t_min:g}, {t_max:g}) ps covers {mask.sum()} lags (of lag times "
            f"0..{t[-1]:g} ps); need at least 3: widen the range or use more lags"
        )
    return mask


def _slope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares slope of ``y ≈ a + b t`` along the last axis, and its standard error."""
    tc = t - t.mean()
    sxx = float(tc @ tc)
    slope = (y @ tc) / sxx
    intercept = y.mean(axis=-1) - slope * t.mean()
    resid = y - intercept[..., None] - slope[..., None] * t
    dof = t.size - 2
    se = np.sqrt((resid**2).sum(axis=-1) / dof / sxx) if dof > 0 else np.zeros_like(slope)
    return slope, se


def diffusion_coefficient(
    msd: MSDResult,
    fit_range: tuple[float, float] | None = None,
    *,
    type_index: int | None = None,
) -> DiffusionResult:
    """Self-diffusion coefficient from the Einstein relation ``MSD(t) ≈ 6 D t + c`` (nm²/ps).

    ``D`` is one sixth of the least-squares slope of the MSD against the lag time over the lags
    in ``fit_range = (t_min, t_max)`` (ps, inclusive), an intercept ``c`` absorbing the ballistic
    offset. Default range: from 20% to 80% of the longest lag, avoiding the ballistic start and
    the noisy end (few origins). At least 3 lags must fall in the range.

    Error: the same fit is made to the MSD of each of the disjoint particle subsets of ``msd``
    (``subset_msd``); ``D_error = std(D_subset, ddof=1) / √n_subsets``, the standard error of
    their mean (``error_method = "particle subsets"``). It treats the subsets as independent, so
    it captures the finite run and particle number but not collective motion common to all
    particles (e.g. centre-of-mass drift). With a single subset it falls back to the
    least-squares slope standard error over 6 (``"slope standard error"``), which underestimates
    the uncertainty because successive MSD points are strongly correlated.

    ``type_index`` restricts the estimate to one particle type (``msd_by_type``).
    """
    t = np.asarray(msd.lag_time)
    if t.size < 3:
        raise ValueError(f"need at least 3 lags for a slope, the MSD has {t.size}")
    mask = einstein_fit_mask(t, fit_range)
    curve, subsets = _select_curves(
        msd.msd, msd.msd_by_type, msd.subset_msd, msd.subset_size, type_index
    )
    return _einstein_fit(t[mask], np.asarray(curve)[mask], subsets[:, mask])


def diffusion_from_msd(
    t: np.ndarray,
    msd: np.ndarray,
    msd_err: np.ndarray | None = None,
    fit_range: tuple[float, float] | None = None,
    *,
    msd_subsets: np.ndarray | None = None,
) -> DiffusionResult:
    """Self-diffusion coefficient from MSD arrays by the Einstein relation (nm²/ps)::

        MSD(t) ≈ 6 D t + c   (least squares over the lags in ``fit_range``)

    The fit of :func:`diffusion_coefficient`, for an MSD held as arrays (e.g. read back from
    ``observables.h5``). ``t`` lag times (ps), ``msd`` (nm²). Default ``fit_range``: 20% to 80%
    of the longest lag (ps, inclusive; ≥ 3 lags).

    Error, in order of preference:

    * ``msd_subsets`` (n_subsets, n) MSDs of disjoint particle subsets: the standard error of
      the mean of their slopes, std(D_s, ddof=1)/√n_subsets (``"particle subsets"``);
    * ``msd_err`` (n,) standard errors of the MSD: successive MSD points are strongly
      correlated, so the bound δb ≤ Σ_k |∂b/∂y_k| σ_k, valid for any correlation, is used
      (``"msd errors (correlated bound)"``);
    * else the least-squares slope standard error (``"slope standard error"``), which
      underestimates the error for correlated points.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(msd, dtype=np.float64)
    if t.ndim != 1 or y.ndim != 1:
        raise ValueError(f"t and msd must be one-dimensional, got shapes {t.shape}, {y.shape}")
    if t.size < 2:
        raise ValueError(f"t needs at least 2 points, got {t.size}")
    if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0.0):
        raise ValueError("t must be finite and strictly increasing")
    if y.shape != t.shape:
        raise ValueError(f"msd has shape {y.shape}, t {t.shape}")
    mask = einstein_fit_mask(t, fit_range)
    tm = t[mask]
    if msd_subsets is not None:
        subsets = np.asarray(msd_subsets, dtype=np.float64)
        if subsets.ndim != 2 or subsets.shape[1] != t.size:
            raise ValueError(f"msd_subsets must have shape (n_subsets, {t.size})")
        if subsets.shape[0] < 2:
            raise ValueError("msd_subsets needs at least 2 subsets")
        return _einstein_fit(tm, y[mask], subsets[:, mask])
    fit = _einstein_fit(tm, y[mask], None)
    if msd_err is None:
        return fit
    err = np.asarray(msd_err, dtype=np.float64)
    if err.shape != y.shape:
        raise ValueError(f"msd_err has shape {err.shape}, its curve {y.shape}")
    tc = tm - tm.mean()
    coeff = tc / float(tc @ tc)  # the slope is coeff · y
    return replace(
        fit,
        D_error=float(np.abs(coeff) @ err[mask]) / 6.0,
        error_method="msd errors (correlated bound)",
    )


def _einstein_fit(t: np.ndarray, msd: np.ndarray, subsets: np.ndarray | None) -> DiffusionResult:
    """D = slope/6 of the least-squares line through (t, msd), the lags of the fit; the error
    from the subsets' slopes (n_subsets, len(t)) when there are at least 2, else the slope
    standard error over 6."""
    slope, se = _slope(t, msd)
    if subsets is not None and subsets.shape[0] >= 2:
        d_subsets = _slope(t, subsets)[0] / 6.0
        d_error = float(np.std(d_subsets, ddof=1) / math.sqrt(d_subsets.size))
        error_method = "particle subsets"
    else:
        d_error = float(se) / 6.0
        error_method = "slope standard error"
    return DiffusionResult(
        D=float(slope) / 6.0,
        D_error=d_error,
        fit_range=(float(t[0]), float(t[-1])),
        method="einstein",
        error_method=error_method,
    )


def green_kubo_diffusion(
    vacf: VACFResult, t_max: float | None = None, *, type_index: int | None = None
) -> DiffusionResult:
    """Self-diffusion coefficient from the Green–Kubo relation (nm²/ps).

    ``D = (1/3) ∫_0^{t_max} ⟨v(t) · v(0)⟩ dt`` by the trapezoid rule over the lags ``≤ t_max``
    (default: all lags). The upper limit should lie where the VACF has decayed; the noisy tail
    adds variance, not signal. Error: the standard error of the mean over the particle subsets'
    integrals (``"particle subsets"``), NaN with a single subset (``"none"``).
    """
    t = np.asarray(vacf.lag_time)
    t_end = float(t[-1]) if t_max is None else float(t_max)
    mask = _lag_mask(t, 0.0, t_end)
    if mask.sum() < 2:
        raise ValueError(f"need at least 2 lags up to t_max = {t_end:g} ps, have {mask.sum()}")
    curve, subsets = _select_curves(
        vacf.vacf, vacf.vacf_by_type, vacf.subset_vacf, vacf.subset_size, type_index
    )
    tm = t[mask]
    d = float(np.trapezoid(np.asarray(curve)[mask], tm)) / 3.0
    if subsets.shape[0] >= 2:
        d_subsets = np.trapezoid(subsets[:, mask], tm, axis=-1) / 3.0
        d_error = float(np.std(d_subsets, ddof=1) / math.sqrt(d_subsets.size))
        error_method = "particle subsets"
    else:
        d_error = math.nan
        error_method = "none"
    return DiffusionResult(
        D=d,
        D_error=d_error,
        fit_range=(float(tm[0]), float(tm[-1])),
        method="green-kubo",
        error_method=error_method,
    )


@dataclass(frozen=True)
class DiffusionBlocks:
    """D measured separately in contiguous, non-overlapping time blocks of one trajectory.

    Attributes
    ----------
    D_blocks : (n_blocks,) the Einstein D of each block, nm²/ps.
    block_ps : length of a block, ps.
    fit_range : the lags of every block's fit, ps.
    standard_error : std(D_blocks, ddof=1)/√n_blocks, nm²/ps (NaN with fewer than 2 blocks).
    error : the standard error times the Student-t factor of n_blocks (a one-σ interval that
        accounts for the scatter being estimated from few blocks), nm²/ps.
    """

    D_blocks: np.ndarray
    block_ps: float
    fit_range: tuple[float, float]
    standard_error: float
    error: float

    @property
    def n_blocks(self) -> int:
        return int(self.D_blocks.size)


def diffusion_time_blocks(
    positions: np.ndarray,
    dt: float,
    fit_range: tuple[float, float],
    *,
    box: np.ndarray | None = None,
    max_blocks: int = 8,
    block_factor: float = 2.0,
) -> DiffusionBlocks:
    """Self-diffusion coefficients of independent time blocks of a trajectory (nm²/ps).

    The trajectory (positions (T, N, 3) nm, frames ``dt`` ps apart; wrapped into ``box`` or
    unwrapped) is cut into n contiguous, non-overlapping blocks of at least ``block_factor`` ×
    t_max (t_max: the end of ``fit_range``), n = min(``max_blocks``, ⌊T dt / (block_factor
    t_max)⌋). In each block the multiple-origin MSD (origins and ends inside the block) is
    fitted by MSD ≈ 6 D t + c over ``fit_range``. Blocks longer than the fit's largest lag, and
    that lag longer than the velocity decorrelation (the fit window must be diffusive), make the
    block estimates nearly independent, so their scatter holds every fluctuation a second run
    sees: time-correlated, collective (all particles share one time window) and particle
    noise; the error of the particle subsets misses the first two (a second star_melt_small run
    differed by 2.4 of those errors). Error: std(D_b, ddof=1)/√n × t_{0.84, n−1}. Fewer than 2
    blocks fit: ``D_blocks`` holds what there is and the errors are NaN.
    """
    # unwrapped once over the whole trajectory, so each block starts where the last ended
    x = unwrap_positions(np.asarray(positions, dtype=np.float64), box)
    n_frames = x.shape[0]
    t_min, t_max = (float(v) for v in fit_range)
    block_frames = max(math.ceil(block_factor * t_max / dt) + 1, 4)
    n_blocks = min(int(max_blocks), n_frames // block_frames)
    max_lag = min(math.ceil(t_max / dt) + 1, block_frames - 1)
    values = []
    for b in range(n_blocks):
        block = x[b * block_frames : (b + 1) * block_frames]
        msd, _ = msd_vacf_from_trajectory(block, None, dt, max_lag, n_subsets=1)
        values.append(diffusion_coefficient(msd, (t_min, t_max)).D)
    d_blocks = np.asarray(values, dtype=np.float64)
    if d_blocks.size >= 2:
        se = float(np.std(d_blocks, ddof=1) / math.sqrt(d_blocks.size))
        err = se * student_t_factor(d_blocks.size)
    else:
        se = err = math.nan
    return DiffusionBlocks(d_blocks, block_frames * dt, (t_min, t_max), se, err)


def diffusion_msd_time_blocks(
    msd: MSDResult,
    fit_range: tuple[float, float] | None = None,
    *,
    type_index: int | None = None,
) -> DiffusionBlocks:
    """Einstein D of each complete time block of a streamed MSD (nm²/ps).

    The correlator keeps the lag sums of contiguous time blocks of the run apart
    (``msd.time_block_msd``: each pair of frames in the block of its origin); each complete
    block (``time_block_frames`` origins at lag 0; an incomplete last one is left out) is fitted
    by MSD ≈ 6 D t + c over the lags of ``fit_range`` (default, as for
    :func:`diffusion_coefficient`, 20–80 % of the longest lag). The blocks' scatter holds the
    time-correlated and collective fluctuations a second run sees (the particle subsets miss
    them): ``error = std(D_b, ddof=1)/√n × t_{0.84, n−1}``, as :func:`diffusion_time_blocks`
    for the MD. Valid when the blocks are long against the fit's largest lag (the default
    blocks are twice it); NaN errors with fewer than 2 complete blocks.
    """
    t = np.asarray(msd.lag_time)
    mask = einstein_fit_mask(t, fit_range)
    tm = t[mask]
    if type_index is None:
        curves = np.asarray(msd.time_block_msd)
    else:
        curves = np.asarray(msd.time_block_msd_by_type)[int(type_index)]
    origins = np.asarray(msd.time_block_n_origins)
    frames = int(msd.time_block_frames)
    complete = (origins[:, 0] >= frames) & np.all(origins[:, mask] > 0, axis=1)
    d_blocks = _slope(tm, curves[complete][:, mask])[0] / 6.0 if complete.any() else np.zeros(0)
    d_blocks = np.asarray(d_blocks, dtype=np.float64).reshape(-1)
    if d_blocks.size >= 2:
        se = float(np.std(d_blocks, ddof=1) / math.sqrt(d_blocks.size))
        err = se * student_t_factor(d_blocks.size)
    else:
        se = err = math.nan
    dt = float(t[1] - t[0]) if t.size > 1 else math.nan  # the sampling interval (linear lags)
    return DiffusionBlocks(d_blocks, frames * dt, (float(tm[0]), float(tm[-1])), se, err)


def with_time_block_error(fit: DiffusionResult, blocks: DiffusionBlocks) -> DiffusionResult:
    """``fit`` with the larger of its own (particle-subset) error and the time blocks' error
    (``error_method`` says which: ``"time blocks (n of T ps, Student-t)"``); the fit as it is
    when fewer than 2 blocks exist."""
    if math.isfinite(blocks.error) and blocks.error >= fit.D_error:
        method = f"time blocks ({blocks.n_blocks} of {blocks.block_ps:.3g} ps, Student-t)"
        return replace(fit, D_error=float(blocks.error), error_method=method)
    return fit


def diffusion_with_time_blocks(
    msd: MSDResult,
    fit_range: tuple[float, float] | None = None,
    *,
    type_index: int | None = None,
) -> tuple[DiffusionResult, DiffusionBlocks]:
    """:func:`diffusion_coefficient` with the error that covers a second run: the larger of the
    particle-subset and the time-block error (:func:`diffusion_msd_time_blocks`), as the
    validation states D_MD's; also the blocks."""
    fit = diffusion_coefficient(msd, fit_range, type_index=type_index)
    blocks = diffusion_msd_time_blocks(msd, fit.fit_range, type_index=type_index)
    return with_time_block_error(fit, blocks), blocks


def local_msd_exponent(lag_time: np.ndarray, msd: np.ndarray) -> np.ndarray:
    """The local exponent of the MSD, α(t) = d ln MSD / d ln t (dimensionless).

    α = 2 in the ballistic regime, α = 1 where the motion is diffusive (MSD ∝ t), α < 1 where it
    is sub-diffusive (caged, or a polymer's internal modes still relaxing). Central differences
    on the log–log curve (one-sided at the ends); NaN where t ≤ 0 or MSD ≤ 0."""
    t = np.asarray(lag_time, dtype=np.float64)
    y = np.asarray(msd, dtype=np.float64)
    if t.shape != y.shape or t.ndim != 1:
        raise ValueError(f"lag_time and msd must be 1-d of one shape, got {t.shape}, {y.shape}")
    alpha = np.full(t.shape, np.nan)
    keep = np.flatnonzero((t > 0.0) & (y > 0.0) & np.isfinite(y))
    if keep.size >= 2:
        alpha[keep] = np.gradient(np.log(y[keep]), np.log(t[keep]))
    return alpha


@dataclass(frozen=True)
class DiffusiveWindow:
    """Whether the MSD is diffusive over the lags of an Einstein fit.

    ``fit_range`` (ps) the window; ``exponent`` the secant exponent over it,
    ln(MSD(t₂)/MSD(t₁)) / ln(t₂/t₁); ``local_min``/``local_max`` the range of the local exponent
    :func:`local_msd_exponent` inside it; ``diffusive`` is True when all three lie within
    ``tolerance`` of 1 (a fit outside the diffusive regime gives an apparent D that depends on
    the window)."""

    fit_range: tuple[float, float]
    exponent: float
    local_min: float
    local_max: float
    tolerance: float
    diffusive: bool

    def as_dict(self) -> dict[str, object]:
        return {
            "fit_range": list(self.fit_range),
            "exponent": self.exponent,
            "local_min": self.local_min,
            "local_max": self.local_max,
            "tolerance": self.tolerance,
            "diffusive": self.diffusive,
        }


def diffusive_window(
    lag_time: np.ndarray,
    msd: np.ndarray,
    fit_range: tuple[float, float],
    tolerance: float = 0.1,
) -> DiffusiveWindow:
    """Check that the MSD is diffusive over ``fit_range`` (ps): the local exponent
    α(t) = d ln MSD / d ln t within ``tolerance`` of 1 at every lag of the window, and so the
    secant exponent over the window (:class:`DiffusiveWindow`)."""
    t = np.asarray(lag_time, dtype=np.float64)
    y = np.asarray(msd, dtype=np.float64)
    mask = einstein_fit_mask(t, fit_range)
    alpha = local_msd_exponent(t, y)[mask]
    tm, ym = t[mask], y[mask]
    if tm[0] > 0.0 and ym[0] > 0.0 and ym[-1] > 0.0:
        exponent = float(math.log(ym[-1] / ym[0]) / math.log(tm[-1] / tm[0]))
    else:
        exponent = math.nan
    finite = alpha[np.isfinite(alpha)]
    low = float(finite.min()) if finite.size else math.nan
    high = float(finite.max()) if finite.size else math.nan
    diffusive = bool(
        finite.size
        and abs(exponent - 1.0) <= tolerance
        and abs(low - 1.0) <= tolerance
        and abs(high - 1.0) <= tolerance
    )
    return DiffusiveWindow(
        fit_range=(float(tm[0]), float(tm[-1])),
        exponent=exponent,
        local_min=low,
        local_max=high,
        tolerance=float(tolerance),
        diffusive=diffusive,
    )
