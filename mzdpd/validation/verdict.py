"""The report's verdict (docs/design.md §7): each headline quantity of a CG model against its MD
reference, with its error, uncertainty, the MD noise floor and pass / warn / fail.

:func:`headline` reads the metrics (as the validate stage writes them: a number, or a mapping
with ``value`` and ``error``; errors also from ``metrics["uncertainties"]``) and gives one
:class:`HeadlineRow` per quantity: g(r), D, VACF, pressure, compressibility (when the metrics
have ``compressibility_md``) and speed-up. Absent or unknown keys give a row marked ``"n/a"``,
never an exception.

The rule (:func:`classify`), with the tolerances of ``[validate.tolerances]``
(:class:`~mzdpd.config.schema.ToleranceTable`): an error ε ± σ against its tolerance τ

* **pass** when ε ≤ τ;
* **warn** when τ < ε ≤ warn_factor · τ, or ε − n_sigma · σ ≤ τ (the excess is within the
  uncertainty: this run cannot tell);
* **fail** otherwise.

Where the MD noise floor (the error a perfect model would show, from the MD reference's own
noise) reaches the tolerance, the MD is too short to test the quantity at that tolerance: the
row says so, and a failure no larger than warn_factor × the floor is only a warning. The speed-up
passes at or above ``speedup_min``, warns between 1 and it, and fails below 1. The
compressibility κ_T never fails, it warns: the pressure routes fit P, not κ_T. A D that would
pass is a warning when either MSD is not diffusive over its fit window (local exponent off 1 by
more than the validation's tolerance): the agreement is of apparent, window-dependent values.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from typing import Any

from mzdpd.config.schema import ToleranceTable

__all__ = [
    "DEFAULT_TOLERANCES",
    "STATUSES",
    "HeadlineRow",
    "classify",
    "headline",
    "merge_tolerances",
]

#: The defaults of ``[validate.tolerances]``.
DEFAULT_TOLERANCES: dict[str, float] = dict(ToleranceTable().model_dump())

STATUSES = ("pass", "warn", "fail", "n/a")


@dataclass(frozen=True)
class HeadlineRow:
    """One line of the verdict: ``key`` (``"rdf"``, ``"diffusion"``, ``"vacf"``,
    ``"pressure"``, ``"speedup"``), the quantity and the unit of its MD and CG values (already
    formatted), the error ε and its standard error σ (dimensionless, NaN where not measured),
    the MD noise floor (same scale as ε), the tolerance, the status and a comment."""

    key: str
    quantity: str
    unit: str
    md: str
    cg: str
    metric: str
    error: float
    error_sigma: float
    noise_floor: float
    tolerance: str
    status: str
    comment: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def merge_tolerances(given: Mapping[str, Any] | None = None) -> dict[str, float]:
    """The defaults with ``given`` on top (unknown keys refused, one line)."""
    out = dict(DEFAULT_TOLERANCES)
    for key, value in dict(given or {}).items():
        if key not in out:
            raise ValueError(
                f"validate.tolerances.{key}: no such tolerance; known: {', '.join(sorted(out))}"
            )
        out[key] = float(value)
    return out


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def classify(
    value: float,
    sigma: float,
    tolerance: float,
    *,
    warn_factor: float = DEFAULT_TOLERANCES["warn_factor"],
    n_sigma: float = DEFAULT_TOLERANCES["n_sigma"],
    noise_floor: float = math.nan,
) -> str:
    """``"pass"``, ``"warn"``, ``"fail"`` or ``"n/a"`` (no value) by the module's rule."""
    if not _finite(value):
        return "n/a"
    if value <= tolerance:
        return "pass"
    s = sigma if _finite(sigma) else 0.0
    if value <= warn_factor * tolerance or value - n_sigma * s <= tolerance:
        return "warn"
    if _finite(noise_floor) and noise_floor >= tolerance and value <= warn_factor * noise_floor:
        return "warn"
    return "fail"


# ---------------------------------------------------------------------------------------------
# reading the metrics


def value_error(metrics: Mapping[str, Any], key: str) -> tuple[float, float]:
    """(value, standard error) of a metric; NaN for what is absent or not a number."""
    entry = metrics.get(key)
    error: Any = math.nan
    if isinstance(entry, Mapping):
        error = entry.get("error", math.nan)
        entry = entry.get("value")
    if not _finite(error):
        unc = metrics.get("uncertainties")
        error = unc.get(key, math.nan) if isinstance(unc, Mapping) else math.nan
    value = float(entry) if _finite(entry) else math.nan
    return value, float(error) if _finite(error) else math.nan


def fmt(x: Any, digits: int = 4) -> str:
    """A number in ``digits`` significant figures, "–" for None/NaN."""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if _finite(x):
        return f"{x:.{digits}g}"
    return "–" if x is None or isinstance(x, float) else str(x)


def pm(value: float, error: float, unit: str = "") -> str:
    """``"value ± error unit"``: the error in 2 significant figures and the value rounded to
    the same decimal place (4 significant figures without an error); "–" without a value."""
    if not _finite(value):
        return "–"
    if _finite(error) and error > 0.0:
        decimals = 1 - math.floor(math.log10(error))
        if 0 <= decimals <= 8 and abs(value) < 1e6:
            text = f"{value:.{decimals}f} ± {error:.{decimals}f}"
        else:
            text = f"{value:.4g} ± {error:.2g}"
    else:
        text = f"{value:.4g}"
    return f"{text} {unit}".rstrip()


def _relative_error(metrics: Mapping[str, Any], key: str) -> float:
    v, e = value_error(metrics, key)
    return e / abs(v) if _finite(v) and v != 0.0 and _finite(e) else math.nan


def _sub(metrics: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    v = metrics.get(key)
    return v if isinstance(v, Mapping) else {}


def _row(
    key_: str,
    quantity: str,
    unit: str,
    md: str,
    cg: str,
    metric: str,
    metrics: Mapping[str, Any],
    key: str,
    tol_key: str,
    tol: Mapping[str, float],
    noise_floor: float,
    comment: str = "",
) -> HeadlineRow:
    value, sigma = value_error(metrics, key)
    status = classify(
        value,
        sigma,
        tol[tol_key],
        warn_factor=tol["warn_factor"],
        n_sigma=tol["n_sigma"],
        noise_floor=noise_floor,
    )
    notes = [comment] if comment else []
    if _finite(noise_floor) and noise_floor >= tol[tol_key]:
        notes.append("MD noise floor ≥ tolerance: the MD is too short to test this")
    if status == "n/a":
        notes.append("not measured")
    return HeadlineRow(
        key=key_,
        quantity=quantity,
        unit=unit,
        md=md,
        cg=cg,
        metric=metric,
        error=value,
        error_sigma=sigma,
        noise_floor=noise_floor,
        tolerance=f"≤ {tol[tol_key]:g}",
        status=status,
        comment="; ".join(notes),
    )


def _peak(entry: Any) -> str:
    if isinstance(entry, Mapping) and _finite(entry.get("g")) and _finite(entry.get("r_nm")):
        return f"peak {entry['g']:.3g} at {entry['r_nm']:.3g} nm"
    return "–"


def _decay(t: Any) -> str:
    return f"1/e at {t:.3g} ps" if _finite(t) else "–"


def _cost_per_ps(metrics: Mapping[str, Any], side: str) -> float:
    parts = _sub(metrics, "speedup_parts")
    for key in (f"{side}_cpu_s_per_ps", f"{side}_cpu_seconds_per_ps", f"{side}_s_per_ps"):
        if _finite(parts.get(key)):
            return float(parts[key])
    cg = _sub(metrics, "coarse_graining")
    v = cg.get(f"{side}_cpu_s_per_ps")
    return float(v) if _finite(v) else math.nan


def _diffusion_error_methods(metrics: Mapping[str, Any]) -> list[str]:
    """["errors: MD <method>, CG <method>"] from the D metrics' ``error_method`` (time blocks
    or particle subsets; in ``diffusion_<side>`` or, flattened, ``diffusion_<side>_error_method``),
    [] when neither says."""
    methods = []
    for side in ("md", "cg"):
        entry = metrics.get(f"diffusion_{side}")
        method = entry.get("error_method") if isinstance(entry, Mapping) else None
        method = method or metrics.get(f"diffusion_{side}_error_method")
        if isinstance(method, str) and method:
            methods.append(f"{side.upper()} {method}")
    return [f"errors: {', '.join(methods)}"] if methods else []


def headline(
    metrics: Mapping[str, Any], tolerance: Mapping[str, Any] | None = None
) -> list[HeadlineRow]:
    """The verdict's rows: g(r), D, VACF, pressure, compressibility and speed-up (see the
    module doc)."""
    tol = merge_tolerances(tolerance)
    rows = []
    rows.append(
        _row(
            "rdf",
            "g(r)",
            "",
            _peak(metrics.get("rdf_peak_md")),
            _peak(metrics.get("rdf_peak_cg")),
            "∫|g_CG − g_MD| dr / ∫g_MD dr",
            metrics,
            "rdf_error",
            "rdf_error",
            tol,
            value_error(metrics, "rdf_noise_floor")[0],
        )
    )
    d_md, d_md_err = value_error(metrics, "diffusion_md")
    d_cg, d_cg_err = value_error(metrics, "diffusion_cg")
    windows = _sub(metrics, "diffusive_window")
    not_diffusive = [
        side.upper()
        for side in ("md", "cg")
        if isinstance(windows.get(side), Mapping) and windows[side].get("diffusive") is False
    ]
    rows.append(
        _row(
            "diffusion",
            "D",
            "nm²/ps",
            pm(d_md, d_md_err),
            pm(d_cg, d_cg_err),
            "|D_CG/D_MD − 1|",
            metrics,
            "diffusion_rel_error",
            "diffusion_rel_error",
            tol,
            _relative_error(metrics, "diffusion_md"),
            "; ".join(
                (
                    [f"MSD of {' and '.join(not_diffusive)} not diffusive over the fit window"]
                    if not_diffusive
                    else []
                )
                + _diffusion_error_methods(metrics)
            ),
        )
    )
    if not_diffusive and rows[-1].status == "pass":
        # a D from a window that is not diffusive is an apparent, window-dependent value: the
        # agreement does not carry over to the diffusive regime
        rows[-1] = replace(rows[-1], status="warn")
    rows.append(
        _row(
            "vacf",
            "VACF",
            "",
            _decay(value_error(metrics, "vacf_decay_time_md")[0]),
            _decay(value_error(metrics, "vacf_decay_time_cg")[0]),
            "∫|ĉ_CG − ĉ_MD| dt / ∫|ĉ_MD| dt",
            metrics,
            "vacf_error",
            "vacf_error",
            tol,
            value_error(metrics, "vacf_noise_floor")[0],
            (
                f"over 0–{metrics['vacf_t_max_ps']:.3g} ps"
                if _finite(metrics.get("vacf_t_max_ps"))
                else ""
            ),
        )
    )
    p_md, p_md_err = value_error(metrics, "pressure_md")
    p_cons, p_cons_err = value_error(metrics, "pressure_cg_conservative")
    if _finite(p_cons):
        p_cg, p_cg_err, which = p_cons, p_cons_err, "CG: conservative virial"
    else:
        p_cg, p_cg_err = value_error(metrics, "pressure_cg")
        which = "CG: total virial (incl. dissipative and random forces)"
    route = metrics.get("pressure_route")
    if isinstance(route, Mapping):
        route = route.get("value", route.get("route"))
    if isinstance(route, str) and route not in ("", "none"):
        which += f"; pressure route {route}"
    pressure_metrics = metrics
    if not _finite(value_error(metrics, "pressure_rel_error")[0]) and _finite(p_md) and p_md:
        if _finite(p_cg):
            rel = abs(p_cg / p_md - 1.0)
            err = math.hypot(
                (p_cg_err if _finite(p_cg_err) else 0.0) / p_md,
                p_cg * (p_md_err if _finite(p_md_err) else 0.0) / p_md**2,
            )
            pressure_metrics = {"pressure_rel_error": {"value": rel, "error": err}}
    rows.append(
        _row(
            "pressure",
            "pressure",
            "kJ mol⁻¹ nm⁻³",
            pm(p_md, p_md_err),
            pm(p_cg, p_cg_err),
            "|P_CG/P_MD − 1|",
            pressure_metrics,
            "pressure_rel_error",
            "pressure_rel_error",
            tol,
            _relative_error(metrics, "pressure_md"),
            which,
        )
    )
    if "compressibility_md" in metrics:  # validations from before the estimator have no row
        rows.append(_compressibility_row(metrics, tol))
    s, s_err = value_error(metrics, "speedup")
    if not _finite(s):
        status = "n/a"
    elif s >= tol["speedup_min"]:
        status = "pass"
    elif s >= 1.0:
        status = "warn"
    else:
        status = "fail"
    md_cost, cg_cost = _cost_per_ps(metrics, "md"), _cost_per_ps(metrics, "cg")
    if status == "n/a":  # no MD cost (a trajectory from elsewhere): no ratio, no half of it
        md_cost = cg_cost = math.nan
    rows.append(
        HeadlineRow(
            key="speedup",
            quantity="speed-up",
            unit="CPU s per ps",
            md=fmt(md_cost, 3),
            cg=fmt(cg_cost, 3),
            metric="S = (MD CPU s/ps) / (CG CPU s/ps)",
            error=s,
            error_sigma=s_err,
            noise_floor=math.nan,
            tolerance=f"≥ {tol['speedup_min']:g}",
            status=status,
            comment="not measured" if status == "n/a" else "",
        )
    )
    return rows


def _compressibility_row(metrics: Mapping[str, Any], tol: Mapping[str, float]) -> HeadlineRow:
    """κ_T of the CG model against the MD's: classified as the others, but a failure is only a
    warning, since no pressure route fits κ_T (the volume term fixes P, and adds no curvature)."""
    k_md, k_md_err = value_error(metrics, "compressibility_md")
    k_cg, k_cg_err = value_error(metrics, "compressibility_cg")
    detail = _sub(metrics, "compressibility")
    comment = str(detail.get("compared", ""))
    row = _row(
        "compressibility",
        "κ_T",
        "nm³ mol kJ⁻¹",
        pm(k_md, k_md_err),
        pm(k_cg, k_cg_err),
        "|κ_CG/κ_MD − 1|",
        metrics,
        "compressibility_rel_error",
        "compressibility_rel_error",
        tol,
        _relative_error(metrics, "compressibility_md"),
        comment,
    )
    if row.status == "fail":
        row = replace(
            row,
            status="warn",
            comment="; ".join(
                c
                for c in (row.comment, "warns, never fails: the pressure route fixes P, not κ_T")
                if c
            ),
        )
    return row
