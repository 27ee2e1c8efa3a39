"""Validation figures (docs/design.md §7), each returned as PNG bytes for the report.

Arrays in, PNG bytes out: each function draws one figure with matplotlib's Agg canvas (no
pyplot, no global state, no display) and returns the encoded PNG. matplotlib is imported on the
first call only, so importing :mod:`mzdpd.validation` stays cheap. The PNGs carry no timestamp:
the same input gives the same bytes.

Curves are :class:`Curve` (label, x, y, optional standard error drawn as a band); plain
``(label, x, y)`` or ``(label, x, y, error)`` tuples are accepted too. NaN points are left out
(gaps). Every figure has labelled axes with units, a legend and a title.

Units: r nm, t ps, U kJ/mol, γ amu/ps, MSD nm², D nm²/ps, wall time s.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "Curve",
    "TimeSeries",
    "engine_sweep_figure",
    "error_vs_runtime_figure",
    "friction_figure",
    "green_kubo_figure",
    "msd_figure",
    "msd_vacf_figure",
    "potentials_figure",
    "rdf_figure",
    "sweep_series",
    "thermo_figure",
    "vacf_figure",
]

_DPI = 110
_PANEL = (5.2, 3.9)  # inches per panel


@dataclass(frozen=True, eq=False)
class Curve:
    """One curve: ``label`` for the legend, ``x`` and ``y`` (n,), optional ``error`` (n,), the
    standard error of ``y`` (drawn as a ±1σ band or error bars), and optional ``point_labels``
    (n,) written next to the points by :func:`error_vs_runtime_figure`."""

    label: str
    x: Any
    y: Any
    error: Any = None
    point_labels: Sequence[str] | None = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        x = np.asarray(self.x, dtype=np.float64).reshape(-1)
        y = np.asarray(self.y, dtype=np.float64).reshape(-1)
        if x.shape != y.shape:
            raise ValueError(f"curve {self.label!r}: x has {x.size} points, y {y.size}")
        err = None
        if self.error is not None:
            err = np.asarray(self.error, dtype=np.float64).reshape(-1)
            if err.shape != y.shape:
                raise ValueError(f"curve {self.label!r}: error has {err.size} points, y {y.size}")
        return x, y, err


def _curve(c: Curve | Sequence[Any]) -> Curve:
    if isinstance(c, Curve):
        return c
    if not 3 <= len(c) <= 4:
        raise ValueError("a curve is Curve(label, x, y, error) or a (label, x, y[, error]) tuple")
    return Curve(*c)


def _curves(curves: Iterable[Curve | Sequence[Any]]) -> list[Curve]:
    return [_curve(c) for c in curves]


def _figure(n_panels: int = 1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(_PANEL[0] * n_panels, _PANEL[1]), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, n_panels, k + 1) for k in range(n_panels)]
    return fig, axes


def _stacked(
    n_columns: int = 1, height_ratios: tuple[float, float] = (2.2, 1.0), widen: float = 1.0
):
    """A figure of two rows (a main panel over a smaller one sharing its x axis) in each of
    ``n_columns`` columns, ``widen`` × the panel width (room for a legend beside it); axes in
    row-major order."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width, height = _PANEL[0] * n_columns * widen, _PANEL[1] * 1.35
    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, n_columns, height_ratios=height_ratios)
    axes = []
    for row in range(2):
        for col in range(n_columns):
            share = axes[col] if row == 1 else None
            axes.append(fig.add_subplot(grid[row, col], sharex=share))
    return fig, axes


def _log_time_axis(ax) -> None:
    """A logarithmic time axis (lag or wall time) with plain tick labels (0.1, 1, 10) and no
    minor labels, which overlap when the axis spans less than two decades."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, metadata={"Software": None})
    return buf.getvalue()


def _plot(ax, curve: Curve, *, style: str = "-", color=None, mask_positive: bool = False) -> None:
    x, y, err = curve.arrays()
    keep = np.isfinite(x) & np.isfinite(y)
    if mask_positive:
        keep &= (x > 0.0) & (y > 0.0)
    x_plot = np.where(keep, x, np.nan)
    y_plot = np.where(keep, y, np.nan)
    (line,) = ax.plot(x_plot, y_plot, style, color=color, label=curve.label, lw=1.4, ms=4)
    if err is not None:
        band = keep & np.isfinite(err)
        lower = np.where(band, y - err, np.nan)
        upper = np.where(band, y + err, np.nan)
        if mask_positive:
            lower = np.where(lower > 0.0, lower, np.nan)
        ax.fill_between(x, lower, upper, color=line.get_color(), alpha=0.25, lw=0)


def _finish(fig, axes, title: str, *, outside: bool = False) -> bytes:
    """Legends (beside the first axes, outside it, with ``outside``: many curves), grids and
    the title; the PNG bytes."""
    for k, ax in enumerate(axes):
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            if outside and k == 0:
                ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1))
            else:
                ax.legend(fontsize=8, frameon=False)
        ax.grid(alpha=0.3, lw=0.5)
    fig.suptitle(title)
    return _png(fig)


# ---------------------------------------------------------------------------------------------


def rdf_figure(
    md: Curve | Sequence[Any],
    cg: Iterable[Curve | Sequence[Any]],
    *,
    cutoff: float | None = None,
    difference: bool = True,
    title: str = "Radial distribution function: MD against CG",
) -> bytes:
    """g(r) of the MD reference (black) and of CG variants, with ±1σ block-error bands; with
    ``difference`` a panel below shows g_CG − g_MD of each CG curve (interpolated onto the MD
    grid) against the MD band ±σ_MD around zero, so a systematic deviation stands out from the
    noise.

    ``md``, ``cg``: curves of r (nm) and g(r) (dimensionless); ``cutoff`` (nm) marks the CG
    cutoff r_c, the upper limit of the RDF error."""
    md_c = _curve(md)
    cg_c = _curves(cg)
    if difference and cg_c:
        fig, (ax, ax_d) = _stacked(widen=1.45 if len(cg_c) > 2 else 1.0)
    else:
        fig, (ax,) = _figure()
        ax_d = None
    _plot(ax, md_c, color="black")
    for k, c in enumerate(cg_c):
        _plot(ax, c, style="--", color=f"C{k}")
    if cutoff is not None:
        ax.axvline(float(cutoff), color="grey", lw=0.8, ls=":", label=f"r_c = {cutoff:g} nm")
    ax.axhline(1.0, color="grey", lw=0.5)
    ax.set_ylabel("g(r) (dimensionless)")
    axes = [ax]
    if ax_d is None:
        ax.set_xlabel("r (nm)")
    else:
        r, g, err = md_c.arrays()
        if err is not None:
            ax_d.fill_between(r, -err, err, color="black", alpha=0.15, lw=0, label="±σ of g_MD")
        for k, c in enumerate(cg_c):
            x, y, _ = c.arrays()
            keep = np.isfinite(x) & np.isfinite(y)
            if keep.sum() < 2:
                continue
            inside = (r >= x[keep][0]) & (r <= x[keep][-1])
            diff = np.where(inside, np.interp(r, x[keep], y[keep]) - g, np.nan)
            ax_d.plot(r, diff, "--", color=f"C{k}", lw=1.2)
        ax_d.axhline(0.0, color="grey", lw=0.5)
        if cutoff is not None:
            ax_d.axvline(float(cutoff), color="grey", lw=0.8, ls=":")
        ax_d.set_xlabel("r (nm)")
        ax_d.set_ylabel("g_CG − g_MD")
        axes.append(ax_d)
    return _finish(fig, axes, title, outside=len(cg_c) > 2)


def _potential_limits(curves: list[Curve]) -> tuple[float, float]:
    """Default U axis: from the lowest value to max(10 kJ/mol, 5 × its depth), so that a steep
    repulsive core does not hide the well."""
    lows, highs = [], []
    for c in curves:
        _, y, _ = c.arrays()
        y = y[np.isfinite(y)]
        if y.size:
            lows.append(float(y.min()))
            highs.append(float(y.max()))
    if not lows:
        return -1.0, 1.0
    low, high = min(lows), max(highs)
    top = min(high, max(10.0, 5.0 * abs(min(low, 0.0))))
    span = max(top - low, 1e-12)
    return low - 0.08 * span, top + 0.08 * span


def _force_limits(
    forces: list[Curve], potentials: list[Curve], u_top: float
) -> tuple[float, float] | None:
    """Default f axis: the range of each force where its potential (same label and grid) is
    below the top of the U axis, so the steep (often extrapolated) core does not flatten the
    well's force; None when no force has a matching potential."""
    by_label = {c.label: c for c in potentials}
    lows, highs = [], []
    for c in forces:
        p = by_label.get(c.label)
        if p is None:
            continue
        x, f, _ = c.arrays()
        xp, u, _ = p.arrays()
        if xp.shape != x.shape:
            continue
        keep = np.isfinite(f) & np.isfinite(u) & (u <= u_top)
        if keep.any():
            lows.append(float(f[keep].min()))
            highs.append(float(f[keep].max()))
    if not lows:
        return None
    low, high = min(min(lows), 0.0), max(highs)
    span = max(high - low, 1e-12)
    return low - 0.08 * span, high + 0.08 * span


def potentials_figure(
    potentials: Iterable[Curve | Sequence[Any]],
    forces: Iterable[Curve | Sequence[Any]] | None = None,
    *,
    title: str = "Pair potentials: Boltzmann inversion, IBI, force matching",
    ylim: tuple[float, float] | None = None,
    force_ylim: tuple[float, float] | None = None,
) -> bytes:
    """Pair potentials U(r) (kJ/mol against r, nm) of several estimators (e.g. BI, IBI, FM)
    overlaid, with error bands where given; with ``forces`` a second panel beside it shows
    f(r) = −dU/dr (kJ mol⁻¹ nm⁻¹). ``ylim`` (kJ/mol) overrides the default U range, which stops
    at max(10 kJ/mol, 5 × the well depth) so the well stays visible under a steep core;
    ``force_ylim`` (kJ mol⁻¹ nm⁻¹) sets the force range (default: the forces where each
    route's potential lies inside the U range)."""
    u_curves = _curves(potentials)
    f_curves = None if forces is None else _curves(forces)
    fig, axes = _figure(1 if f_curves is None else 2)
    ax = axes[0]
    for c in u_curves:
        _plot(ax, c)
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set_ylim(*(ylim if ylim is not None else _potential_limits(u_curves)))
    ax.set_xlabel("r (nm)")
    ax.set_ylabel("U(r) (kJ/mol)")
    ax.set_title("potential", fontsize=10)
    if f_curves is not None:
        ax_f = axes[1]
        for c in f_curves:
            _plot(ax_f, c)
        ax_f.axhline(0.0, color="grey", lw=0.5)
        if force_ylim is None:
            force_ylim = _force_limits(f_curves, u_curves, ax.get_ylim()[1])
        if force_ylim is not None:
            ax_f.set_ylim(*force_ylim)
        ax_f.set_xlabel("r (nm)")
        ax_f.set_ylabel("f(r) = −dU/dr (kJ/mol/nm)")
        ax_f.set_title("force", fontsize=10)
    return _finish(fig, axes, title)


def friction_figure(
    r: Any,
    friction_parallel: Any,
    friction_parallel_error: Any | None,
    friction_perpendicular: Any | None = None,
    friction_perpendicular_error: Any | None = None,
    *,
    fits: Iterable[Curve | Sequence[Any]] = (),
    cutoff: float | None = None,
    title: str = "Green–Kubo pair friction",
) -> bytes:
    """γ∥(r) and γ⊥(r) (amu/ps against r, nm) from Green–Kubo, points with ±1σ bands (NaN bins,
    where no plateau was reached, are left out), and smooth ``fits`` as lines."""
    fig, (ax,) = _figure()
    parallel = Curve(
        "friction_parallel γ∥ (Green–Kubo)", r, friction_parallel, friction_parallel_error
    )
    _plot(ax, parallel, style="o-", color="C0")
    if friction_perpendicular is not None:
        _plot(
            ax,
            Curve(
                "friction_perpendicular γ⊥ (Green–Kubo)",
                r,
                friction_perpendicular,
                friction_perpendicular_error,
            ),
            style="s-",
            color="C1",
        )
    for k, c in enumerate(_curves(fits)):
        _plot(ax, c, style="--", color=f"C{k + 2}")
    if cutoff is not None:
        ax.axvline(float(cutoff), color="grey", lw=0.8, ls=":", label=f"r_c = {cutoff:g} nm")
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set_xlabel("r (nm)")
    ax.set_ylabel("γ(r) (amu/ps)")
    return _finish(fig, [ax], title)


def msd_vacf_figure(
    msd: Iterable[Curve | Sequence[Any]],
    vacf: Iterable[Curve | Sequence[Any]],
    *,
    normalize_vacf: bool = True,
    title: str = "Dynamics: mean squared displacement and velocity autocorrelation",
) -> bytes:
    """Two panels: MSD (nm² against lag time, ps; log–log, lag 0 left out) and the VACF
    (normalised C(t)/C(0) if ``normalize_vacf``, else nm²/ps², against ps), MD and CG curves
    alike, with error bands where given."""
    fig, (ax_m, ax_v) = _figure(2)
    for k, c in enumerate(_curves(msd)):
        _plot(ax_m, c, color=f"C{k}", mask_positive=True)
    ax_m.set_xscale("log")
    ax_m.set_yscale("log")
    ax_m.set_xlabel("t (ps)")
    ax_m.set_ylabel("MSD (nm²)")
    ax_m.set_title("mean squared displacement", fontsize=10)
    for k, c in enumerate(_curves(vacf)):
        if normalize_vacf:
            x, y, err = c.arrays()
            c0 = y[0] if y.size and y[0] != 0.0 else 1.0
            c = Curve(c.label, x, y / c0, None if err is None else err / abs(c0))
        _plot(ax_v, c, color=f"C{k}")
    ax_v.axhline(0.0, color="grey", lw=0.5)
    ax_v.set_xlabel("t (ps)")
    ax_v.set_ylabel("C(t)/C(0) (dimensionless)" if normalize_vacf else "C(t) (nm²/ps²)")
    ax_v.set_title("velocity autocorrelation", fontsize=10)
    return _finish(fig, [ax_m, ax_v], title)


def error_vs_runtime_figure(
    series: Iterable[Curve | Sequence[Any]],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    xlog: bool = True,
    ylog: bool = True,
) -> bytes:
    """An error against its run time: one marker-and-line series per curve with ±1σ error bars
    (e.g. the kT or RDF error of each integrator against wall seconds, or of the model against
    the MD length in ps used to build it, or against IBI iterations). ``xlabel`` and ``ylabel``
    should state the units, e.g. ``"CG wall time (s)"``. On log axes non-positive points are
    left out (a zero error cannot be drawn there)."""
    fig, (ax,) = _figure()
    _runtime_panel(ax, series, xlog=xlog, ylog=ylog)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return _finish(fig, [ax], title)


def _runtime_panel(
    ax, series: Iterable[Curve | Sequence[Any]], *, xlog: bool = True, ylog: bool = True
) -> None:
    for k, c in enumerate(_curves(series)):
        x, y, err = c.arrays()
        keep = np.isfinite(x) & np.isfinite(y)
        if xlog:
            keep &= x > 0.0
        if ylog:
            keep &= y > 0.0
        order = np.argsort(x[keep])
        xs, ys = x[keep][order], y[keep][order]
        yerr = None
        if err is not None:
            e = np.where(np.isfinite(err), err, 0.0)[keep][order]
            # asymmetric on a log axis: the lower bar stops above zero
            yerr = np.vstack([np.minimum(e, ys * (1 - 1e-3)) if ylog else e, e])
        ax.errorbar(xs, ys, yerr=yerr, fmt="o-", color=f"C{k}", label=c.label, ms=4, capsize=2)
        if c.point_labels is not None:
            names = np.asarray(list(c.point_labels), dtype=object)
            if names.size != x.size:
                raise ValueError(f"curve {c.label!r}: {names.size} point labels, {x.size} points")
            for xi, yi, name in zip(xs, ys, names[keep][order], strict=True):
                ax.annotate(
                    str(name),
                    (xi, yi),
                    textcoords="offset points",
                    xytext=(4, 4),
                    fontsize=7,
                    color=f"C{k}",
                )
    if xlog:
        _log_time_axis(ax)
    if ylog:
        ax.set_yscale("log")


def engine_sweep_figure(
    rows: Sequence[Mapping[str, Any]],
    *,
    title: str = "CG engine: errors against run time, per integrator and time step",
) -> bytes:
    """Three panels against the wall time of each engine-sweep run (s, log): the thermostat
    error |⟨k_BT⟩/k_BT − 1|, the RDF error with the runs' mean RDF noise floor (dashed: an error
    at the floor is as good as the run can tell) and |D_CG/D_MD − 1|; one series per
    integrator, each point labelled with its Δt (ps), ±1σ bars."""
    fig, axes = _figure(3)
    for ax, (y, label) in zip(
        axes,
        (
            ("kT_error", "|⟨k_BT⟩/k_BT − 1|"),
            ("rdf_error", "RDF error"),
            ("diffusion_rel_error", "|D_CG/D_MD − 1|"),
        ),
        strict=True,
    ):
        _runtime_panel(ax, sweep_series(rows, "wall_s", y))
        if y == "rdf_error":
            floors = [_number(r.get("rdf_noise_floor")) for r in rows]
            floors = [f for f in floors if math.isfinite(f) and f > 0.0]
            if floors:
                ax.axhline(
                    float(np.mean(floors)), color="grey", ls="--", lw=0.9, label="noise floor"
                )
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel(label)
    return _finish(fig, axes, title)


def sweep_series(
    rows: Iterable[Mapping[str, Any]],
    x: str,
    y: str,
    *,
    group_by: str = "integrator",
    annotate: str | None = "dt",
    annotate_unit: str = "ps",
) -> list[Curve]:
    """Curves of ``rows[y]`` (with ``rows[y + "_err"]`` as error if present) against
    ``rows[x]``, one per value of ``rows[group_by]``, from the stable rows only (``status`` not
    ``"unstable"``), for :func:`error_vs_runtime_figure`; each point labelled
    ``"<annotate>=<value> <annotate_unit>"`` (None: no labels). E.g.
    ``sweep_series(result.rows, "wall_s", "kT_error")`` labels each point with its Δt."""
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        if row.get("status", "ok") == "unstable":
            continue
        groups.setdefault(str(row.get(group_by, "")), []).append(row)
    out = []
    for name, members in groups.items():
        xs = [_number(m.get(x)) for m in members]
        ys = [_number(m.get(y)) for m in members]
        errs = [_number(m.get(f"{y}_err")) for m in members]
        has_err = any(math.isfinite(e) for e in errs)
        labels = None
        if annotate is not None:
            labels = [
                f"{annotate}={_short(m.get(annotate))} {annotate_unit}".rstrip() for m in members
            ]
        out.append(Curve(name, xs, ys, errs if has_err else None, labels))
    return out


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _short(v: Any) -> str:
    return f"{v:g}" if isinstance(v, int | float) else str(v)


# ---------------------------------------------------------------------------------------------
# dynamics on time axes that follow the decay


def _positive_lags(c: Curve) -> Curve:
    """The curve without lag 0 (and negative lags), for a logarithmic time axis."""
    x, y, err = c.arrays()
    keep = x > 0.0
    return Curve(c.label, x[keep], y[keep], None if err is None else err[keep])


def vacf_figure(
    md: Curve | Sequence[Any] | None,
    cg: Iterable[Curve | Sequence[Any]],
    *,
    t_window: float | None = None,
    title: str = "Velocity autocorrelation of the beads: MD against CG",
) -> bytes:
    """The VACF C(t) = ⟨v(t)·v(0)⟩ on a logarithmic lag-time axis (the decay, typically well
    under a picosecond, and the slow tail both visible), in two panels: normalised
    Ĉ(t) = C(t)/C(0) (dimensionless) and unnormalised C(t) (nm²/ps²; C(0) = 3 k_BT/m). The MD
    reference (black, if given) with its ±1σ band; ``t_window`` (ps) shades the lags of the VACF
    error. Lag 0 is left out (log axis)."""
    fig, (ax_n, ax_u) = _figure(2)
    curves = ([] if md is None else [("md", _curve(md))]) + [("cg", c) for c in _curves(cg)]
    k_cg = 0
    for side, c in curves:
        x, y, err = c.arrays()
        if not y.size or y[0] == 0.0:
            continue
        color = "black" if side == "md" else f"C{k_cg}"
        style = "-" if side == "md" else "--"
        k_cg += side == "cg"
        norm = Curve(c.label, x, y / y[0], None if err is None else err / abs(y[0]))
        _plot(ax_n, _positive_lags(norm), style=style, color=color)
        _plot(ax_u, _positive_lags(c), style=style, color=color)
    for ax in (ax_n, ax_u):
        _log_time_axis(ax)
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set_xlabel("lag time t (ps, log scale)")
        if t_window is not None and t_window > 0.0:
            ax.axvspan(
                ax.get_xlim()[0],
                float(t_window),
                color="grey",
                alpha=0.08,
                lw=0,
                label=f"VACF error window (≤ {t_window:.3g} ps)",
            )
    ax_n.axhline(math.exp(-1.0), color="grey", lw=0.6, ls=":", label="1/e")
    ax_n.set_ylabel("C(t)/C(0) (dimensionless)")
    ax_n.set_title("normalised", fontsize=10)
    ax_u.set_ylabel("C(t) = ⟨v(t)·v(0)⟩ (nm²/ps²)")
    ax_u.set_title("unnormalised", fontsize=10)
    return _finish(fig, [ax_n, ax_u], title)


def msd_figure(
    msd: Iterable[Curve | Sequence[Any]],
    fit_windows: Sequence[tuple[float, float] | None] = (),
    *,
    tolerance: float = 0.1,
    title: str = "Mean squared displacement and its local exponent",
) -> bytes:
    """MSD(t) (nm², log–log) of each curve with its Einstein fit window shaded in the curve's
    colour (``fit_windows[k]`` (t₁, t₂) ps for curve k, None: none), and below it the local
    exponent α(t) = d ln MSD / d ln t with the band 1 ± ``tolerance``: the fit measures a
    diffusion coefficient only where α stays in the band (α = 2 ballistic, α < 1 sub-diffusive).
    Lag 0 is left out."""
    from mzdpd.analysis.diffusion import local_msd_exponent

    fig, (ax, ax_a) = _stacked()
    windows = list(fit_windows)
    for k, c in enumerate(_curves(msd)):
        color = "black" if k == 0 else f"C{k - 1}"
        style = "-" if k == 0 else "--"
        c = _positive_lags(c)
        _plot(ax, c, style=style, color=color, mask_positive=True)
        x, y, _ = c.arrays()
        ax_a.plot(x, local_msd_exponent(x, y), style, color=color, lw=1.2, label=c.label)
        window = windows[k] if k < len(windows) else None
        if window is not None and all(np.isfinite(window)):
            for a in (ax, ax_a):
                a.axvspan(
                    float(window[0]),
                    float(window[1]),
                    color=color,
                    alpha=0.10,
                    lw=0,
                    label=f"fit window, {c.label}" if a is ax else None,
                )
    _log_time_axis(ax)
    ax.set_yscale("log")
    ax.set_ylabel("MSD (nm²)")
    ax_a.axhspan(
        1.0 - tolerance,
        1.0 + tolerance,
        color="green",
        alpha=0.12,
        lw=0,
        label=f"diffusive: α = 1 ± {tolerance:g}",
    )
    ax_a.axhline(1.0, color="green", lw=0.6)
    ax_a.axhline(2.0, color="grey", lw=0.5, ls=":")
    ax_a.set_ylim(0.0, 2.2)
    ax_a.set_xlabel("lag time t (ps, log scale)")
    ax_a.set_ylabel("α = d ln MSD / d ln t")
    return _finish(fig, [ax, ax_a], title)


def green_kubo_figure(
    lag_time: Any,
    r: Any,
    running_parallel: Any,
    running_parallel_error: Any | None,
    plateau_time_parallel: Any,
    running_perpendicular: Any | None = None,
    running_perpendicular_error: Any | None = None,
    plateau_time_perpendicular: Any | None = None,
    *,
    bead_force_acf: tuple[Any, Any] | None = None,
    bead_velocity_acf: tuple[Any, Any] | None = None,
    title: str = "Green–Kubo friction: force autocorrelation and running integral per distance",
) -> bytes:
    """Per distance bin (colour: r, nm) the pair-force autocorrelation, normalised,
    K(t)/K(0) with K(t) ∝ dI/dt, and the running Green–Kubo integral I(t) = ∫₀ᵗ ⟨δF(s)δF(0)⟩
    ds / k_BT (amu/ps) of the parallel (solid) and perpendicular (dotted) friction, the chosen
    plateau τ* marked on each (the friction read there is γ(r) = I(τ*)). Arrays: ``lag_time``
    (L,) ps; ``r`` (n_bins,) nm; running integrals and errors (L, n_bins) amu/ps; plateau times
    (n_bins,) ps, NaN where none was reached. ``bead_force_acf``/``bead_velocity_acf``: (t, Ĉ)
    of the single-bead force and velocity ACFs (the time-scale separation τ_F/τ_v), drawn in
    the first panel. Lag 0 is left out (log time axis)."""
    from matplotlib import cm
    from matplotlib.colors import Normalize

    t = np.asarray(lag_time, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    fig, (ax_k, ax_i) = _figure(2)
    finite_r = r[np.isfinite(r)]
    norm = Normalize(float(finite_r.min()), float(finite_r.max())) if finite_r.size else None
    cmap = cm.viridis
    pos = t > 0.0
    components = [(running_parallel, running_parallel_error, plateau_time_parallel, "-", "o")]
    if running_perpendicular is not None:
        components.append(
            (
                running_perpendicular,
                running_perpendicular_error,
                plateau_time_perpendicular,
                ":",
                "s",
            )
        )
    marked = set()
    tops: list[float] = []
    for k in range(r.size):
        color = cmap(norm(r[k])) if norm is not None else "C0"
        for n, (run, run_err, tau, style, marker) in enumerate(components):
            y = np.asarray(run, dtype=np.float64)[:, k]
            if not np.isfinite(y).any():
                continue
            e = None if run_err is None else np.asarray(run_err, dtype=np.float64)[:, k]
            ax_i.plot(t[pos], y[pos], style, color=color, lw=1.1)
            tops.append(float(np.nanmax(np.abs(y[pos]))) if pos.any() else 0.0)
            # a band only where it is informative: a bin with few pairs has errors of the size
            # of the integral and would hide the others
            with np.errstate(divide="ignore", invalid="ignore"):
                relative = np.nanmedian(np.abs(e / y)[pos]) if e is not None else np.inf
            if n == 0 and relative < 0.3:
                ax_i.fill_between(t[pos], (y - e)[pos], (y + e)[pos], color=color, alpha=0.15, lw=0)
            if n == 0:
                acf = np.concatenate([[2.0 * y[0]], np.diff(y)])  # I = Σ c − c₀/2
                if np.isfinite(acf[0]) and acf[0] != 0.0:
                    ax_k.plot(t[pos], (acf / acf[0])[pos], "-", color=color, lw=1.0)
            tau_k = np.asarray(tau, dtype=np.float64)[k] if tau is not None else np.nan
            if np.isfinite(tau_k) and tau_k > 0.0:
                label = None
                if marker not in marked:
                    marked.add(marker)
                    which = "∥" if n == 0 else "⊥"
                    label = f"plateau τ*, γ{which} = I(τ*)"
                ax_i.plot(
                    [tau_k],
                    [np.interp(tau_k, t, y)],
                    marker,
                    color=color,
                    mec="black",
                    mew=0.6,
                    ms=5,
                    label=label,
                )
    ax_i.plot([], [], "-", color="grey", label="γ∥ running integral")
    if len(components) > 1:
        ax_i.plot([], [], ":", color="grey", label="γ⊥ running integral")
    for series, style, label in (
        (bead_force_acf, "--", "single-bead force ACF"),
        (bead_velocity_acf, "-.", "single-bead velocity ACF"),
    ):
        if series is not None:
            ts, cs = (np.asarray(a, dtype=np.float64) for a in series)
            keep = ts > 0.0
            ax_k.plot(ts[keep], cs[keep], style, color="black", lw=1.3, label=label)
    ax_k.plot([], [], "-", color="grey", label="pair-force ACF, per bin")
    ax_k.axhline(0.0, color="grey", lw=0.5)
    ax_k.set_ylabel("K(t)/K(0) (dimensionless)")
    ax_k.set_title("force autocorrelation", fontsize=10)
    ax_i.axhline(0.0, color="grey", lw=0.5)
    finite_tops = [x for x in tops if math.isfinite(x)]
    if finite_tops:
        ax_i.set_ylim(min(0.0, ax_i.get_ylim()[0]), 1.15 * max(finite_tops))
    ax_i.set_ylabel("I(t) (amu/ps)")
    ax_i.set_title("running Green–Kubo integral", fontsize=10)
    for ax in (ax_k, ax_i):
        _log_time_axis(ax)
        ax.set_xlabel("lag time t (ps, log scale)")
    if norm is not None:
        mappable = cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(mappable, ax=[ax_k, ax_i], label="pair distance r (nm)", pad=0.01)
    return _finish(fig, [ax_k, ax_i], title)


@dataclass(frozen=True, eq=False)
class TimeSeries:
    """One thermo quantity against time for :func:`thermo_figure`: ``name`` with its unit,
    ``time`` (ps) and ``values`` (n,), and optionally the production ``mean`` with its standard
    error ``error`` (drawn as a line with a ±1σ band) and a ``target`` (a dashed line, e.g. the
    thermostat's k_BT)."""

    name: str
    unit: str
    time: Any
    values: Any
    mean: float | None = None
    error: float | None = None
    target: float | None = None


def thermo_figure(
    series: Sequence[TimeSeries], *, title: str = "Thermodynamics of the run"
) -> bytes:
    """One panel per quantity, stacked with a shared time axis (ps): the sampled values (thin),
    their running mean over the last ~10 % of samples (thick), the production mean with its ±1σ
    standard error (a line and band) and the target, where given. A drift or a slow relaxation
    shows as a running mean that leaves the band."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    series = list(series)
    if not series:
        raise ValueError("thermo_figure needs at least one series")
    n = len(series)
    fig = Figure(figsize=(_PANEL[0] * 1.6, 1.9 * n + 0.6), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = []
    for k, s in enumerate(series):
        ax = fig.add_subplot(n, 1, k + 1, sharex=axes[0] if axes else None)
        t = np.asarray(s.time, dtype=np.float64).reshape(-1)
        y = np.asarray(s.values, dtype=np.float64).reshape(-1)
        if t.shape != y.shape:
            raise ValueError(f"series {s.name!r}: time has {t.size} points, values {y.size}")
        keep = np.isfinite(t) & np.isfinite(y)
        ax.plot(t[keep], y[keep], color="C0", lw=0.5, alpha=0.6, label="samples")
        width = max(1, keep.sum() // 10)
        if keep.sum() > 2 * width:
            kernel = np.ones(width) / width
            ax.plot(
                t[keep][width - 1 :],
                np.convolve(y[keep], kernel, mode="valid"),
                color="C0",
                lw=1.6,
                label=f"running mean ({width} samples)",
            )
        if s.mean is not None and math.isfinite(s.mean):
            e = float(s.error) if s.error is not None and math.isfinite(s.error) else 0.0
            label = f"mean {s.mean:.5g}" + (f" ± {e:.2g}" if e else "")
            ax.axhline(s.mean, color="black", lw=1.0, label=label)
            if e:
                ax.axhspan(s.mean - e, s.mean + e, color="black", alpha=0.2, lw=0)
        if s.target is not None and math.isfinite(s.target):
            ax.axhline(s.target, color="C3", lw=1.0, ls="--", label=f"target {s.target:.5g}")
        ax.set_ylabel(f"{s.name}\n({s.unit})", fontsize=9)
        ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1))
        ax.grid(alpha=0.3, lw=0.5)
        axes.append(ax)
    axes[-1].set_xlabel("t (ps)")
    fig.suptitle(title)
    return _png(fig)
