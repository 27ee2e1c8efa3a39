"""Validation metrics of a CG model against its MD reference, with errors (docs/design.md §7).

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
* :func:`stepping_speedup` — the honest speed-up: :func:`speedup` of the production stepping
  alone on both sides (plain MD; the CG engine at its Δt without compilation, its compiled
  in-loop observables (MSD, VACF, RDF) included),
  with its parts (per particle, projected to a large melt).

The quantities compared (RDF, MSD, VACF, D) are computed by :mod:`mzdpd.analysis`, by the same
estimators on the MD side (the mapped CG trajectory) and the CG side.

Units (docs/design.md §1): r nm, t ps, MSD nm², VACF nm²/ps², D nm²/ps, pressure kJ mol⁻¹ nm⁻³.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = [
    "DiffusionMetric",
    "Metric",
    "RDFErrorMetric",
    "VACFErrorMetric",
    "pressure_error",
    "rdf_error",
    "relative_error",
    "speedup",
    "stepping_speedup",
    "vacf_error",
]

#: Default level of the normalised MD VACF that ends the VACF comparison window.
VACF_DECAY_LEVEL = 0.05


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
    the whole common range, the MD VACF never decayed that far), and ``noise_floor``, the value
    expected from the curve errors alone if both were the same function (as in
    :class:`RDFErrorMetric`; NaN without curve errors)."""

    t_max: float = math.nan
    t_max_rule: str = ""
    noise_floor: float = math.nan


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
    r_max : upper limit, nm (the CG cutoff r_c by docs/design.md §7). Must lie within ``r`` and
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


#: One line the report prints under the speed-up.
STEPPING_SPEEDUP_DEFINITION = (
    "speed-up = (MD CPU-s per simulated ps, production stepping alone: no mapping, pressure or "
    "writing) / (CG CPU-s per simulated ps, the engine's stepping at the model's time step "
    "with its in-loop MSD, VACF and RDF sampling, without compilation), CPU-s summed over threads"
)


def stepping_speedup(
    md_cpu_seconds_per_ps: float,
    md_wall_seconds_per_ps: float,
    n_atoms: int,
    cg_cpu_seconds_per_ps: float,
    cg_wall_seconds_per_ps: float,
    n_beads: int,
    *,
    n_molecules: int | None = None,
    projected_molecules: float = 1e5,
) -> tuple[Metric, dict[str, Any]]:
    """The honest speed-up of a CG model over its MD and its parts (dimensionless)::

        S = c_MD / c_CG

    with c the CPU seconds per simulated ps of each production's stepping alone (MD: the
    integrator without reporters; CG: the engine's stepping calls at the model's Δt, excluding
    numba compilation and the samplers). Also

    * per particle: c_MD / N_atoms (s per mapped-atom-ps) against c_CG / N_beads (s per
      bead-ps), and their ratio, S_particle = S N_beads / N_atoms;
    * projected to ``projected_molecules`` molecules (stars) of the same composition
      (N_atoms / n_molecules atoms and N_beads / n_molecules beads each), assuming both costs
      linear in N at fixed density: c_MD and c_CG scaled by the molecule count, so the projected
      speed-up is S itself (the small-N overhead of either engine is carried along, not removed);
      without ``n_molecules`` the projection is to ``projected_molecules`` beads.

    Returns ``(Metric(S), parts)``, ``parts`` a JSON-able dict with ``units`` and ``definition``
    (one line). A single timing has no error estimate: the error is NaN.
    """
    values = {
        "md_cpu_seconds_per_ps": md_cpu_seconds_per_ps,
        "cg_cpu_seconds_per_ps": cg_cpu_seconds_per_ps,
        "n_atoms": n_atoms,
        "n_beads": n_beads,
    }
    for name, v in values.items():
        if not (math.isfinite(float(v)) and float(v) > 0.0):
            raise ValueError(f"{name} must be positive and finite, got {v}")
    md_cpu, cg_cpu = float(md_cpu_seconds_per_ps), float(cg_cpu_seconds_per_ps)
    md_wall, cg_wall = float(md_wall_seconds_per_ps), float(cg_wall_seconds_per_ps)
    value = md_cpu / cg_cpu
    md_atom, cg_bead = md_cpu / n_atoms, cg_cpu / n_beads
    scale = projected_molecules / (n_molecules if n_molecules else n_beads)
    parts: dict[str, Any] = {
        "definition": STEPPING_SPEEDUP_DEFINITION,
        "md_cpu_seconds_per_ps": md_cpu,
        "md_wall_seconds_per_ps": md_wall,
        "cg_cpu_seconds_per_ps": cg_cpu,
        "cg_wall_seconds_per_ps": cg_wall,
        "wall_speedup": md_wall / cg_wall if cg_wall > 0 else math.nan,
        "n_atoms": int(n_atoms),
        "n_beads": int(n_beads),
        "md_cpu_seconds_per_atom_ps": md_atom,
        "cg_cpu_seconds_per_bead_ps": cg_bead,
        "per_particle_ratio": md_atom / cg_bead,
        "projection": {
            "molecules": projected_molecules if n_molecules else None,
            "beads": n_beads * scale,
            "atoms": n_atoms * scale,
            "md_cpu_seconds_per_ps": md_cpu * scale,
            "cg_cpu_seconds_per_ps": cg_cpu * scale,
            "speedup": value,
            "assumption": "MD and CG costs both linear in N at fixed density (the measured "
            "per-particle costs times the projected particle counts)",
        },
        "units": {
            "md_cpu_seconds_per_ps": "CPU s / ps",
            "md_wall_seconds_per_ps": "s / ps",
            "cg_cpu_seconds_per_ps": "CPU s / ps",
            "cg_wall_seconds_per_ps": "s / ps",
            "md_cpu_seconds_per_atom_ps": "CPU s / (atom ps)",
            "cg_cpu_seconds_per_bead_ps": "CPU s / (bead ps)",
            "speedup": "1",
            "wall_speedup": "1",
            "per_particle_ratio": "1",
        },
    }
    return Metric(value=value, error=math.nan), parts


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
    value, error, floor = _l1_ratio(t, norm_cg, norm_md, t_max_used, cg_err, md_err, t_cg_arr, True)
    return VACFErrorMetric(
        value=value, error=error, t_max=t_max_used, t_max_rule=rule, noise_floor=floor
    )
