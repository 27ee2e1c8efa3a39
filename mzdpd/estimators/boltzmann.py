"""Boltzmann inversion of a radial distribution function into a pair potential (docs/design.md §5).

    U₀(r) = −k_BT ln g(r)            (kJ/mol; r in nm, k_BT in kJ/mol)
    f(r)  = −dU₀/dr                  (kJ mol⁻¹ nm⁻¹; f > 0 is repulsive)

shifted so that U(r_c) = 0. Where g is not reliably positive (small r, the excluded core) the
logarithm is never taken: the potential is continued by :func:`repulsive_core`.

Reliable bins. Bin k (centre r_k < r_c) is *reliable* when ``g_k > max(n_sigma σ_k, g_floor)``.
The inversion uses the longest run of reliable bins that ends at the last bin below r_c: the
first bin of that run is ``valid_from`` = r₀. Bins below r₀ (empty, noisy or isolated) are
extrapolated even if some of them happen to be positive; when three or more of them are
reliable (data cut off from the cutoff by a gap of empty bins, not the noise of an excluded
core), a warning names the gap and the data discarded.

Repulsive core (:func:`repulsive_core`, also used by force matching). Below r₀ the force is
continued linearly and the potential quadratically::

    f(r) = f₀ + s (r₀ − r),   U(r) = U(r₀) + f₀ (r₀ − r) + ½ s (r₀ − r)²,   0 <= r < r₀

with f₀ = f(r₀) and s = −df/dr at r₀ taken from the first reliable bins (a weighted quadratic
fit of U over the first ``core_fit_points`` bins: U ≈ c₀ + c₁x + c₂x², x = r − r₀, so
f₀ = −c₁ and s_fit = 2c₂), clamped so that the force never decreases towards r = 0:
``s = max(s_fit, 0)``; if the force at r₀ is attractive (f₀ < 0), ``s = max(s_fit, 4|f₀|/r₀)``
so that the core is still repulsive (f(0) >= 3|f₀| > 0, U(0) >= U(r₀) + |f₀| r₀), with a
warning when f₀ < 0 beyond its noise (``n_sigma`` σ_f; a note otherwise). U and f stay finite
(f(0) = f₀ + s r₀), f is continuous at r₀, and U and f are smooth (C¹ in U) there when the
fitted slope was kept. A Groot–Warren force a(1 − r/r_c) is continued exactly.

Cutoff check (docs/design.md §5): the mean ḡ of the ``cutoff_check_bins`` bins nearest to r_c
(either side; σ_ḡ = √(Σσ_k²)/n) must be 1 within its noise,
``|ḡ − 1| <= max(n_sigma σ_ḡ, cutoff_tolerance)``; otherwise the shift
U(r_c) = 0 removes a structured, non-zero potential beyond r_c and IBI started from this table
stalls, so an :class:`EstimatorWarning` says so (and the table's ``warnings`` lists it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mzdpd.estimators.rdf import EstimatorError, _warn
from mzdpd.model.cgmodel import FrictionTerm, PairInteraction, TabulatedForce

__all__ = [
    "PotentialTable",
    "boltzmann_inversion",
    "repulsive_core",
    "to_pair_interaction",
]


def _read_only(a: Any) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PotentialTable:
    """A pair potential and force on a radial grid, zero beyond ``cutoff``.

    Attributes
    ----------
    r : (n,) nm, strictly increasing from 0 to ``cutoff``.
    potential : (n,) U(r), kJ/mol, with U(cutoff) = 0.
    force : (n,) f(r) = −dU/dr, kJ mol⁻¹ nm⁻¹ (f > 0 repulsive).
    valid_from : nm; the data determine U and f on [valid_from, cutoff]; below, they are the
        extrapolated repulsive core (:func:`repulsive_core`).
    cutoff : r_c, nm.
    method : ``"boltzmann_inversion"`` or ``"force_matching"``.
    notes : how the table was made (rules applied, ranges), one line each.
    warnings : messages also issued as :class:`~mzdpd.estimators.EstimatorWarning`.
    potential_error : (n,) kJ/mol standard error of U, or ``None`` without an error estimate.
    force_error : (n,) kJ mol⁻¹ nm⁻¹ standard error of f, or ``None``.
    g_at_cutoff, g_at_cutoff_error : ḡ near r_c and its error (Boltzmann inversion only).
    """

    r: np.ndarray
    potential: np.ndarray
    force: np.ndarray
    valid_from: float
    cutoff: float
    method: str
    notes: tuple[str, ...]
    warnings: tuple[str, ...]
    potential_error: np.ndarray | None = None
    force_error: np.ndarray | None = None
    g_at_cutoff: float | None = None
    g_at_cutoff_error: float | None = None

    def __post_init__(self) -> None:
        for name in ("r", "potential", "force", "potential_error", "force_error"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _read_only(value))
        n = self.r.shape[0]
        for name in ("potential", "force", "potential_error", "force_error"):
            value = getattr(self, name)
            if value is not None and value.shape != (n,):
                raise EstimatorError(f"PotentialTable.{name} has shape {value.shape}, r ({n},)")
            if value is not None and not np.all(np.isfinite(value)):
                raise EstimatorError(f"PotentialTable.{name} holds NaN or inf: a bug, report it")


def repulsive_core(
    r: np.ndarray, r0: float, u0: float, f0: float, slope: float
) -> tuple[np.ndarray, np.ndarray, float, str | None]:
    """The repulsive-core continuation below ``r0`` (see the module docstring).

    Parameters
    ----------
    r : radii below ``r0``, nm.
    r0 : start of the data range (``valid_from``), nm, > 0.
    u0 : U(r₀), kJ/mol.
    f0 : f(r₀), kJ mol⁻¹ nm⁻¹.
    slope : s_fit = −df/dr at r₀ from the data, kJ mol⁻¹ nm⁻².

    Returns
    -------
    (U(r), f(r), s, warning): the slope ``s`` actually used, kJ mol⁻¹ nm⁻², and a warning
    message when the force at r₀ was attractive (else ``None``).
    """
    r = np.asarray(r, dtype=np.float64)
    slope = float(slope) if math.isfinite(slope) else 0.0
    message = None
    if f0 >= 0.0:
        s = max(slope, 0.0)
    else:
        s = max(slope, 4.0 * abs(f0) / r0)
        message = (
            f"the force at the core start r = {r0:.4g} nm is attractive ({f0:.4g} kJ/mol/nm); "
            f"the core was made repulsive with slope {s:.4g} kJ/mol/nm^2"
        )
    x = r0 - r
    return u0 + f0 * x + 0.5 * s * x * x, f0 + s * x, s, message


def _core_fit(x: np.ndarray, u: np.ndarray, sigma: np.ndarray) -> tuple[float, float]:
    """(f₀, s_fit) from a weighted quadratic fit U ≈ c₀ + c₁x + c₂x² at x = r − r₀."""
    if np.any(sigma > 0.0):
        sigma = np.where(sigma > 0.0, sigma, sigma[sigma > 0.0].min())
        w = 1.0 / sigma
    else:
        w = np.ones_like(x)
    c2, c1, _ = np.polyfit(x, u, 2, w=w)
    return -float(c1), 2.0 * float(c2)


def _taper(r: np.ndarray, cutoff: float, width: float) -> np.ndarray:
    """S(r) = 1 below r_c − w, 1 − 3y² + 2y³ with y = (r − r_c + w)/w up to r_c."""
    y = np.clip((r - (cutoff - width)) / width, 0.0, 1.0)
    return 1.0 - y * y * (3.0 - 2.0 * y)


def _integrate_from_cutoff(r: np.ndarray, f: np.ndarray) -> np.ndarray:
    """U_k = ∫_{r_k}^{r_n} f ds by the trapezoid rule (exact for piecewise-linear f)."""
    seg = 0.5 * np.diff(r) * (f[:-1] + f[1:])
    return np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])


def boltzmann_inversion(
    rdf_r: np.ndarray,
    g: np.ndarray,
    g_error: np.ndarray,
    kT: float,
    *,
    cutoff: float,
    g_floor: float = 1e-3,
    n_sigma: float = 3.0,
    core_fit_points: int = 5,
    taper: float = 0.0,
    cutoff_check_bins: int = 4,
    cutoff_tolerance: float = 0.0,
) -> PotentialTable:
    """U(r) = −k_BT ln g(r) shifted to U(r_c) = 0, with a repulsive core where g is unreliable.

    Parameters
    ----------
    rdf_r : (n,) bin centres, nm, increasing (e.g. ``RDFResult.r``).
    g, g_error : (n,) g(r) and its standard error (zeros: no error estimate).
    kT : k_BT, kJ/mol.
    cutoff : r_c, nm; the bins with centres below r_c are used, and r_c must lie within the
        histogram range (at most half a bin beyond the last centre).
    g_floor, n_sigma : bin k is reliable when ``g_k > max(n_sigma σ_k, g_floor)``.
    core_fit_points : first reliable bins fitted for the core's f₀ and slope (>= 3).
    taper : width w (nm) of a smooth switch S(r) that brings the force to zero at r_c
        (f ← S f on [r_c − w, r_c], then U = ∫_r^{r_c} f ds by the trapezoid rule everywhere);
        0: no taper, and f jumps from f(r_c) to 0 at r_c.
    cutoff_check_bins, cutoff_tolerance : the g(r_c) check (module docstring).

    Returns
    -------
    :class:`PotentialTable` on ``[0, core bin centres, reliable bin centres, r_c]``, method
    ``"boltzmann_inversion"``. ``potential_error`` is k_BT σ_g/g per bin (the common offset from
    the shift's own error is not included; in the core it is held at its value at r₀);
    ``force_error`` propagates it through the central differences assuming independent bins.

    Raises
    ------
    EstimatorError
        For inconsistent arrays, a cutoff outside the histogram, or g not reliably positive at
        the cutoff.
    """
    r = np.asarray(rdf_r, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    sg = np.asarray(g_error, dtype=np.float64)
    if r.ndim != 1 or g.shape != r.shape or sg.shape != r.shape or r.size < 3:
        raise EstimatorError(
            f"boltzmann_inversion: r, g and g_error must be 1-D of one length >= 3, got shapes "
            f"{r.shape}, {g.shape}, {sg.shape}"
        )
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(g)) and np.all(np.isfinite(sg))):
        raise EstimatorError("boltzmann_inversion: r, g or g_error holds NaN or inf; fix the RDF")
    if r[0] < 0.0 or np.any(np.diff(r) <= 0.0):
        raise EstimatorError("boltzmann_inversion: r must be >= 0 and strictly increasing")
    if np.any(g < 0.0) or np.any(sg < 0.0):
        raise EstimatorError("boltzmann_inversion: g and g_error must be >= 0")
    kT = float(kT)
    if not (math.isfinite(kT) and kT > 0.0):
        raise EstimatorError(f"boltzmann_inversion: kT = {kT} kJ/mol must be > 0")
    rc = float(cutoff)
    half_bin = 0.5 * (r[-1] - r[-2])
    if not (r[2] < rc <= r[-1] + half_bin * (1.0 + 1e-9)):
        raise EstimatorError(
            f"boltzmann_inversion: cutoff {rc:g} nm must lie in ({r[2]:g}, "
            f"{r[-1] + half_bin:g}] nm, the range of the RDF; compute the RDF to a larger r_max "
            "or lower the cutoff"
        )
    if core_fit_points < 3:
        raise EstimatorError(f"boltzmann_inversion: core_fit_points = {core_fit_points}, need >= 3")
    if not 0.0 <= taper < rc:
        raise EstimatorError(f"boltzmann_inversion: taper = {taper} nm must lie in [0, cutoff)")
    messages: list[str] = []
    notes: list[str] = []
    k_end = int(np.searchsorted(r, rc, side="left"))  # bins 0 .. k_end − 1 have r_k < r_c
    reliable = g > np.maximum(n_sigma * sg, g_floor)
    if not reliable[k_end - 1]:
        raise EstimatorError(
            f"boltzmann_inversion: g({r[k_end - 1]:.4g} nm) = {g[k_end - 1]:.3g} is not reliably "
            f"positive at the cutoff {rc:g} nm (needs g > max({n_sigma:g} sigma, {g_floor:g})); "
            "move the cutoff or sample longer"
        )
    i0 = k_end - 1
    while i0 > 0 and reliable[i0 - 1]:
        i0 -= 1
    n_data = k_end - i0
    if n_data < 3:
        raise EstimatorError(
            f"boltzmann_inversion: only {n_data} reliable bins below the cutoff {rc:g} nm; "
            "use finer bins or more frames"
        )
    notes.append(
        f"reliable bins: g > max({n_sigma:g} g_error, {g_floor:g}), contiguous up to the cutoff; "
        f"U = -kT ln g on [{r[i0]:.4g}, {rc:.4g}] nm"
    )
    discarded = reliable[:i0]
    if np.count_nonzero(discarded) >= 3:
        # data below a gap of empty or unreliable bins: not the noise of an excluded core
        gap = np.flatnonzero(~reliable[:i0])
        gap = gap[gap > np.flatnonzero(discarded)[0]]
        _warn(
            messages,
            f"boltzmann_inversion: {np.count_nonzero(discarded)} reliable bins at r = "
            f"{r[np.flatnonzero(discarded)[0]]:.4g} to {r[np.flatnonzero(discarded)[-1]]:.4g} "
            f"nm are cut off from the cutoff by {gap.size} empty or unreliable bins (bins "
            f"{gap[0]}-{gap[-1]}, r = {r[gap[0]]:.4g} to {r[gap[-1]]:.4g} nm); U = -kT ln g is "
            f"used from {r[i0]:.4g} nm only and the data below are replaced by the repulsive "
            "core; sample longer or use wider bins",
        )
    if not np.any(sg[:k_end] > 0.0):
        notes.append("g_error is zero: reliability used g_floor only and U has no error estimate")

    u_bins = -kT * np.log(g[i0:k_end])
    su_bins = kT * sg[i0:k_end] / g[i0:k_end]
    # U at r_c: linear interpolation between the bins around r_c, else extrapolation
    if k_end < r.size and reliable[k_end]:
        ra, rb = r[k_end - 1], r[k_end]
        ua, ub = u_bins[-1], -kT * math.log(g[k_end])
    else:
        ra, rb = r[k_end - 2], r[k_end - 1]
        ua, ub = u_bins[-2], u_bins[-1]
    u_rc = ua + (ub - ua) * (rc - ra) / (rb - ra)
    u_bins = u_bins - u_rc
    r_data = np.append(r[i0:k_end], rc)  # r_k < r_c for every used bin
    u_data = np.append(u_bins, 0.0)
    su_data = np.append(su_bins, 0.0)
    f_data = -np.gradient(u_data, r_data, edge_order=2)
    sf_data = np.empty_like(su_data)
    sf_data[1:-1] = np.hypot(su_data[2:], su_data[:-2]) / (r_data[2:] - r_data[:-2])
    sf_data[0] = math.hypot(su_data[1], su_data[0]) / (r_data[1] - r_data[0])
    sf_data[-1] = math.hypot(su_data[-1], su_data[-2]) / (r_data[-1] - r_data[-2])

    # repulsive core below r0
    r0 = float(r_data[0])
    m = min(core_fit_points, n_data)
    f0, s_fit = _core_fit(r_data[:m] - r0, u_data[:m], su_data[:m])
    f_data[0] = f0
    r_core = np.concatenate([[0.0], r[:i0]]) if r0 > 0.0 else np.zeros(0)
    r_core = r_core[r_core < r0]
    u_core, f_core, s_used, core_warning = repulsive_core(r_core, r0, float(u_data[0]), f0, s_fit)
    if core_warning is not None:
        if f0 < -n_sigma * sf_data[0]:
            _warn(messages, f"boltzmann_inversion: {core_warning}")
        else:
            notes.append(f"{core_warning} (f0 is zero within its noise)")
    if r0 > 0.0:
        notes.append(
            f"repulsive core on [0, {r0:.4g}) nm: f = f0 + s (r0 - r) with f0 = {f0:.4g} "
            f"kJ/mol/nm, s = {s_used:.4g} kJ/mol/nm^2 (fitted {s_fit:.4g}), "
            f"f(0) = {f0 + s_used * r0:.4g} kJ/mol/nm"
        )
    r_out = np.concatenate([r_core, r_data])
    u_out = np.concatenate([u_core, u_data])
    f_out = np.concatenate([f_core, f_data])
    su_out = np.concatenate([np.full(r_core.size, su_data[0]), su_data])
    sf_out = np.concatenate([np.full(r_core.size, sf_data[0]), sf_data])
    if taper > 0.0:
        f_out = f_out * _taper(r_out, rc, taper)
        u_out = _integrate_from_cutoff(r_out, f_out)
        notes.append(
            f"force tapered to 0 on [{rc - taper:.4g}, {rc:.4g}] nm (smoothstep), "
            "U = integral of f from r to r_c (trapezoid)"
        )
    else:
        notes.append(f"U shifted by {u_rc:.4g} kJ/mol to U(r_c) = 0; f jumps to 0 at r_c")

    # g(r_c) check
    near = np.argsort(np.abs(r - rc), kind="stable")[: max(1, int(cutoff_check_bins))]
    g_c = float(np.mean(g[near]))
    sg_c = float(np.sqrt(np.sum(sg[near] ** 2)) / near.size)
    threshold = max(n_sigma * sg_c, float(cutoff_tolerance))
    if abs(g_c - 1.0) > threshold:
        _warn(
            messages,
            f"boltzmann_inversion: g near the cutoff {rc:g} nm is {g_c:.4f} +- {sg_c:.2g}, not 1 "
            f"within {threshold:.2g}: the structure extends beyond r_c and the shift U(r_c) = 0 "
            "removes it (IBI will stall); choose a cutoff where g(r) has reached 1",
        )
    return PotentialTable(
        r=r_out,
        potential=u_out,
        force=f_out,
        valid_from=r0,
        cutoff=rc,
        method="boltzmann_inversion",
        notes=tuple(notes),
        warnings=tuple(messages),
        potential_error=su_out,
        force_error=sf_out,
        g_at_cutoff=g_c,
        g_at_cutoff_error=sg_c,
    )


def to_pair_interaction(
    table: PotentialTable,
    type_a: str,
    type_b: str,
    *,
    friction_parallel: FrictionTerm | None = None,
    friction_perpendicular: FrictionTerm | None = None,
) -> PairInteraction:
    """A :class:`~mzdpd.model.PairInteraction` whose conservative force is the table's f(r)
    (a :class:`~mzdpd.model.TabulatedForce`, linear in between points, zero beyond
    ``table.cutoff``), with optional frictions."""
    return PairInteraction(
        type_a=type_a,
        type_b=type_b,
        cutoff=table.cutoff,
        conservative=TabulatedForce(np.array(table.r), np.array(table.force)),
        friction_parallel=friction_parallel,
        friction_perpendicular=friction_perpendicular,
    )
