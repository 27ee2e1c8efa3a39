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
    "error_vs_runtime_figure",
    "friction_figure",
    "msd_vacf_figure",
    "potentials_figure",
    "rdf_figure",
    "sweep_series",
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


def _finish(fig, axes, title: str) -> bytes:
    for ax in axes:
        handles, _ = ax.get_legend_handles_labels()
        if handles:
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
    title: str = "Radial distribution function: MD against CG",
) -> bytes:
    """g(r) of the MD reference (black) and of CG variants, with ±1σ block-error bands.

    ``md``, ``cg``: curves of r (nm) and g(r) (dimensionless); ``cutoff`` (nm) marks the CG
    cutoff r_c, the upper limit of the RDF error."""
    fig, (ax,) = _figure()
    _plot(ax, _curve(md), color="black")
    for c in _curves(cg):
        _plot(ax, c, style="--")
    if cutoff is not None:
        ax.axvline(float(cutoff), color="grey", lw=0.8, ls=":", label=f"r_c = {cutoff:g} nm")
    ax.axhline(1.0, color="grey", lw=0.5)
    ax.set_xlabel("r (nm)")
    ax.set_ylabel("g(r) (dimensionless)")
    return _finish(fig, [ax], title)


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
    ``force_ylim`` (kJ mol⁻¹ nm⁻¹) sets the force range (default: automatic)."""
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
        ax.set_xscale("log")
    if ylog:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return _finish(fig, [ax], title)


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
