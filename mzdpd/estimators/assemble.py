"""The CG model from the estimators: one conservative potential and one friction per type pair
(docs/design.md §5, §6).

:func:`assemble_model` combines, for every unordered bead-type pair (a, b),

* the conservative force f(r) = −dU/dr of a chosen :class:`~mzdpd.estimators.PotentialTable`
  (route ``"bi"``: :func:`~mzdpd.estimators.boltzmann_inversion`, ``"ibi"``:
  :class:`~mzdpd.estimators.IterativeBoltzmannInversion`, ``"fm"``:
  :class:`~mzdpd.estimators.ForceMatching`), as a :class:`~mzdpd.model.TabulatedForce` that is
  zero beyond the table's cutoff r_c, which becomes the pair cutoff;
* the friction γ∥(r), γ⊥(r) (amu/ps): the Green–Kubo fits of a
  :class:`~mzdpd.estimators.FrictionResult`, terms or tables given by the user
  (:class:`PairFriction`), a constant γ in the Groot–Warren weight form γ (1 − r/r_c)², or none;

with the bead masses (amu) and type names into a :class:`~mzdpd.model.CGModel`, whose
``provenance`` is the caller's dict plus an ``"assembly"`` entry (route, tables, friction,
estimator settings, SHA-256 of the input files).

Friction rules. The model's friction is

    γ∥(r) = s · γ∥_source(r),   γ⊥(r) = s · γ⊥_source(r)   ("radial+transverse")
    γ∥(r) = s · γ∥_source(r),   γ⊥(r) = 0                 ("radial")

with s = ``friction_scale`` >= 0 (used to rescale the friction so that the CG diffusion
coefficient matches the MD one, D ∝ 1/γ at high friction). A tabulated friction (r_k, γ_k) must
be finite, non-negative, reach the pair cutoff (r_last >= r_c) and vanish there
(|γ(r_c)| <= 1e-9 max γ, linear interpolation): the DPD weight of a pair that leaves the
cutoff must go to zero, or the thermostat kicks pairs at r_c. Tables that break a rule are
refused with a :class:`ValueError` naming the pair (fit the Green–Kubo bins with
:func:`~mzdpd.estimators.fit_friction`, ``method="spline"``, which pins γ(r_c) = 0). A
:class:`~mzdpd.estimators.FrictionResult` must come from the pair's cutoff (its weight form
γ₀ (1 − r/r_c)^s is defined on its own r_c).

Memory (issue 15; docs/design.md §11). :func:`memory_modes_from_fit` turns the positive
multi-exponential fit of a :class:`~mzdpd.estimators.memory_kernel.PairMemoryKernel`,
K_X(r, t) ≈ Σ_k a_Xk(r) e^{−t/τ_k}, into the model's :class:`~mzdpd.model.MemoryModes` (the
same τ_k; a_Xk(r) sampled from the fit's smooth profiles, zero at r_c), and
``assemble_model(..., memory=...)`` attaches it. **A memory model carries its whole friction
in the memory**: the kernel is the whole fluctuating-force correlation of the pair, from t = 0
on, and its integral Σ_k a_Xk(r) τ_k is the Green–Kubo friction itself, so a Markovian DPD
friction beside it would count the friction twice. The pipeline therefore assembles a memory
model with no Markovian friction (``friction=None``); its Markovian limit,
:func:`markovian_limit`, is the same potential with γ_X(r) = Σ_k a_Xk(r) τ_k (what the LAMMPS
and OpenMM exporters write, since neither has pairwise memory). A fast mode (τ_k below the
engine's Δt) is integrated exactly by the engine's Ornstein–Uhlenbeck update, so no part of
the kernel needs splitting off as an instantaneous friction.

Units: r nm, f kJ mol⁻¹ nm⁻¹, U kJ/mol, γ amu ps⁻¹, masses amu; memory amplitudes
amu ps⁻², decay times ps.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mzdpd import __version__
from mzdpd.estimators.boltzmann import PotentialTable, to_pair_interaction
from mzdpd.estimators.force_matching import ForceMatchingResult
from mzdpd.estimators.friction import FrictionFit, FrictionResult
from mzdpd.estimators.ibi import IBIResult
from mzdpd.io.atomic import dumps_json, finite_or_none
from mzdpd.model.cgmodel import CGModel, PairInteraction, TabulatedFriction, WeightFriction
from mzdpd.model.memory_modes import MemoryModes, PairMemoryModes

if TYPE_CHECKING:
    from mzdpd.estimators.memory_kernel import MemoryKernelFit

__all__ = [
    "FRICTION_VARIANTS",
    "MEMORY_PROFILE_POINTS",
    "ROUTES",
    "PairFriction",
    "assemble_model",
    "file_sha256",
    "markovian_limit",
    "memory_modes_from_fit",
]

#: Radii per amplitude profile a_Xk(r) sampled from a memory-kernel fit's smooth profiles (the
#: fit's own bin radii are added, so Σ a τ there is kept exactly).
MEMORY_PROFILE_POINTS = 64

#: Friction variants of :func:`assemble_model`.
# the variant names say which frictions a model keeps (both, or friction_parallel only); they
# name variants, not quantities, so they keep their radial/transverse words
FRICTION_VARIANTS = ("radial+transverse", "radial")
#: PotentialTable.method → potential route.
ROUTES = {
    "boltzmann_inversion": "bi",
    "iterative_boltzmann_inversion": "ibi",
    "force_matching": "fm",
}
#: A tabulated friction vanishes at r_c when |γ(r_c)| <= this fraction of its largest value.
VANISH_TOLERANCE = 1e-9

_Term = WeightFriction | TabulatedFriction
FrictionTermLike = (
    WeightFriction | TabulatedFriction | FrictionFit | float | tuple[np.ndarray, np.ndarray] | None
)


@dataclass(frozen=True)
class PairFriction:
    """The friction of one pair as the user gives it.

    ``parallel`` (γ∥) and ``perpendicular`` (γ⊥), each one of: ``None`` (none), a float γ
    (amu/ps, the Groot–Warren weight form γ (1 − r/r_c)²), a
    :class:`~mzdpd.model.WeightFriction`, a :class:`~mzdpd.model.TabulatedFriction`, a
    :class:`~mzdpd.estimators.FrictionFit`, or a table ``(r, gamma)`` of arrays (nm, amu/ps).
    """

    parallel: FrictionTermLike = None
    perpendicular: FrictionTermLike = None


FrictionSource = FrictionResult | PairFriction | FrictionTermLike


def file_sha256(path: str | os.PathLike[str], chunk: int = 8 * 2**20) -> str:
    """SHA-256 hex digest of a file, read in ``chunk``-byte pieces."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# Potentials
# ---------------------------------------------------------------------------------------------


def _key(value: Any, where: str) -> frozenset[str]:
    if not (
        isinstance(value, tuple) and len(value) == 2 and all(isinstance(t, str) for t in value)
    ):
        raise ValueError(f"{where}: keys must be (type_a, type_b) tuples of names, got {value!r}")
    return frozenset(value)


def _name(key: frozenset[str]) -> str:
    names = sorted(key)
    return f"{names[0]}-{names[-1]}"


def _by_pair(mapping: Mapping[Any, Any], where: str) -> dict[frozenset[str], Any]:
    out: dict[frozenset[str], Any] = {}
    for k, v in mapping.items():
        key = _key(k, where)
        if key in out:
            raise ValueError(f"{where}: pair {'-'.join(k)} is given twice")
        out[key] = v
    return out


def _potentials(
    potentials: Any, bead_types: Sequence[str] | str | None
) -> tuple[tuple[str, ...], dict[frozenset[str], PotentialTable], dict[str, Any]]:
    """(bead types, table per pair, route details) from the accepted potential inputs."""
    details: dict[str, Any] = {}
    if isinstance(potentials, IBIResult):
        types = potentials.model.bead_types
        tables = {p.key: t for p, t in zip(potentials.interactions, potentials.tables, strict=True)}
        best = potentials.best
        details = {
            "ibi": {
                "status": potentials.status,
                "converged": potentials.converged,
                "iterations": len(potentials.iterations),
                "best_index": potentials.best_index,
                "errors": [float(e) for e in potentials.errors],
                "best_error": best.error,
                "best_error_noise": best.error_noise,
                "best_pair_errors": {p.name: [p.error, p.error_noise] for p in best.pairs},
                "best_pressure": [best.pressure, best.pressure_error],
                "warnings": list(potentials.warnings),
            }
        }
    elif isinstance(potentials, ForceMatchingResult):
        types = potentials.bead_types
        tables = {frozenset((p.type_a, p.type_b)): p.table for p in potentials.pairs}
        details = {
            "fm": {
                "knots": int(potentials.knots.size - 2 * potentials.degree),
                "degree": potentials.degree,
                "smoothing": potentials.smoothing,
                "cutoff": potentials.cutoff,
                "n_frames": potentials.n_frames,
                "force_rms": potentials.force_rms,
                "residual_rms": potentials.residual_rms,
                "error_method": potentials.error_method,
                "n_blocks": potentials.n_blocks,
                "warnings": list(potentials.warnings),
            }
        }
    elif isinstance(potentials, PotentialTable):
        if bead_types is None:
            raise ValueError("assemble_model: one PotentialTable needs bead_types (one name)")
        types = (bead_types,) if isinstance(bead_types, str) else tuple(bead_types)
        if len(types) != 1:
            raise ValueError(
                f"assemble_model: one PotentialTable for bead types {types}: give a mapping "
                "{(a, b): table} with one table per pair"
            )
        tables = {frozenset(types): potentials}
    elif isinstance(potentials, Mapping):
        if bead_types is None:
            raise ValueError("assemble_model: a mapping of tables needs bead_types (their order)")
        types = (bead_types,) if isinstance(bead_types, str) else tuple(bead_types)
        tables = _by_pair(potentials, "potentials")
    else:
        raise ValueError(
            f"assemble_model: potentials must be a PotentialTable, a mapping (a, b) -> "
            f"PotentialTable, an IBIResult or a ForceMatchingResult, got {type(potentials)}"
        )
    if bead_types is not None:
        given = (bead_types,) if isinstance(bead_types, str) else tuple(bead_types)
        if given != tuple(types):
            raise ValueError(
                f"assemble_model: bead_types {given} differ from those of the potentials {types}"
            )
    types = tuple(str(t) for t in types)
    for key, table in tables.items():
        name = _name(key)
        if not isinstance(table, PotentialTable):
            raise ValueError(f"assemble_model: pair {name}: {table!r} is not a PotentialTable")
        if not key <= set(types):
            raise ValueError(f"assemble_model: pair {name} names a type not in {types}")
        if not table.r[-1] >= table.cutoff * (1 - 1e-12):
            raise ValueError(
                f"assemble_model: pair {name}: the potential table ends at r = "
                f"{table.r[-1]:.6g} nm, short of its cutoff {table.cutoff:.6g} nm"
            )
    missing = [
        f"{a}-{b}"
        for i, a in enumerate(types)
        for b in types[i:]
        if frozenset((a, b)) not in tables
    ]
    if missing:
        raise ValueError(f"assemble_model: no potential for pairs {missing}: give one per pair")
    return types, tables, details


# ---------------------------------------------------------------------------------------------
# Friction
# ---------------------------------------------------------------------------------------------


def _check_table(r: Any, gamma: Any, pair: str, what: str, cutoff: float) -> TabulatedFriction:
    r = np.asarray(r, dtype=np.float64)
    gamma = np.asarray(gamma, dtype=np.float64)
    if r.ndim != 1 or r.shape != gamma.shape or r.size < 2:
        raise ValueError(
            f"pair {pair}: the {what} table must be 1-D r and gamma of one length >= 2, got "
            f"shapes {r.shape} and {gamma.shape}"
        )
    bad = ~(np.isfinite(r) & np.isfinite(gamma))
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(
            f"pair {pair}: the {what} table holds NaN or inf ({int(bad.sum())} points, first at "
            f"index {k}, r = {r[k]:.4g} nm); refit the friction (bins without a plateau are NaN)"
        )
    if r[0] < 0.0 or np.any(np.diff(r) <= 0.0):
        raise ValueError(f"pair {pair}: the {what} table r must start >= 0 and increase strictly")
    if r[-1] < cutoff * (1.0 - 1e-9):
        raise ValueError(
            f"pair {pair}: the {what} table ends at r = {r[-1]:.6g} nm, short of the pair cutoff "
            f"{cutoff:.6g} nm; tabulate the friction up to r_c (fit_friction, method='spline')"
        )
    if np.any(gamma < 0.0):
        k = int(np.argmin(gamma))
        raise ValueError(
            f"pair {pair}: the {what} table is negative ({gamma[k]:.4g} amu/ps at r = {r[k]:.4g} "
            "nm); a friction must be >= 0"
        )
    at_rc = float(np.interp(cutoff, r, gamma))
    if at_rc > VANISH_TOLERANCE * float(gamma.max()):
        raise ValueError(
            f"pair {pair}: the {what} table does not vanish at the cutoff: gamma({cutoff:.6g} nm) "
            f"= {at_rc:.4g} amu/ps; the DPD friction must go to 0 at r_c (fit_friction, "
            "method='spline', pins it)"
        )
    return TabulatedFriction(r, gamma)


def _term(value: Any, pair: str, what: str, cutoff: float) -> _Term:
    """A model friction term from one of the forms of :class:`PairFriction` (not None)."""
    if isinstance(value, FrictionFit):
        if value.r_used.size and float(np.max(value.r_used)) >= cutoff:
            raise ValueError(
                f"pair {pair}: the {what} fit used points up to r = {np.max(value.r_used):.4g} "
                f"nm, beyond the pair cutoff {cutoff:.6g} nm; estimate it with the model's cutoff"
            )
        value = value.term
    if isinstance(value, TabulatedFriction):
        return _check_table(value.r, value.gamma_values, pair, what, cutoff)
    if isinstance(value, WeightFriction):
        return value
    if isinstance(value, bool):
        raise ValueError(f"pair {pair}: {what} = {value!r} is not a friction")
    if isinstance(value, int | float):
        g = float(value)
        if not (math.isfinite(g) and g >= 0.0):
            raise ValueError(f"pair {pair}: {what} = {value} amu/ps must be finite and >= 0")
        return WeightFriction(g)
    if isinstance(value, tuple) and len(value) == 2:
        return _check_table(value[0], value[1], pair, what, cutoff)
    raise ValueError(
        f"pair {pair}: {what} = {value!r}: give None, a float (amu/ps), a WeightFriction, a "
        "TabulatedFriction, a FrictionFit or a table (r, gamma)"
    )


def _scaled(
    term: WeightFriction | TabulatedFriction, s: float
) -> WeightFriction | TabulatedFriction:
    if isinstance(term, WeightFriction):
        return WeightFriction(term.gamma * s, term.exponent)
    return TabulatedFriction(np.array(term.r), np.array(term.gamma_values) * s)


def _describe(term: _Term | None) -> dict[str, Any] | None:
    if term is None:
        return None
    if isinstance(term, WeightFriction):
        return {"kind": "weight", "gamma": term.gamma, "exponent": term.exponent}
    return {
        "kind": "table",
        "n_points": int(term.r.size),
        "r_max": float(term.r[-1]),
        "gamma_max": float(np.max(term.gamma_values)),
        "gamma_at_0": float(term.gamma_values[0]),
    }


def _gk_details(result: FrictionResult) -> dict[str, Any]:
    def fit(f: FrictionFit | None) -> dict[str, Any] | None:
        if f is None:
            return None
        return {
            "method": f.method,
            "gamma0": f.gamma0,
            "gamma0_error": f.gamma0_error,
            "exponent": f.exponent,
            "exponent_error": f.exponent_error,
            "chi2_reduced": f.chi2_reduced,
            "n_points": int(f.r_used.size),
        }

    return {
        "method": "green_kubo",
        "cutoff": result.cutoff,
        "n_bins": int(result.r.size),
        "kT": result.kT,
        "sample_dt": result.sample_dt,
        "n_frames": result.n_frames,
        "n_blocks": result.n_blocks,
        "projection": result.projection,
        "plateau": result.plateau,
        "window": result.window,
        "max_lag_time": float(result.lag_time[-1]),
        "fit_parallel": fit(result.fit_parallel),
        "fit_perpendicular": fit(result.fit_perpendicular),
        "bins_reached_plateau": int(np.count_nonzero(result.reached_plateau)),
        "warnings": list(result.warnings),
    }


def _pair_friction(
    source: Any, pair: str, cutoff: float, variant: str, scale: float
) -> tuple[_Term | None, _Term | None, dict[str, Any]]:
    """(γ∥ term, γ⊥ term, provenance) of one pair."""
    info: dict[str, Any]
    if source is None:
        return None, None, {"source": "none"}
    if isinstance(source, FrictionResult):
        if not math.isclose(source.cutoff, cutoff, rel_tol=1e-9):
            raise ValueError(
                f"pair {pair}: the Green-Kubo friction was estimated with cutoff "
                f"{source.cutoff:.6g} nm, the pair's cutoff is {cutoff:.6g} nm; estimate it with "
                "the model's cutoff (its gamma(r) and weight form are defined on [0, r_c])"
            )
        if source.fit_parallel is None:
            raise ValueError(
                f"pair {pair}: the Green-Kubo result has no friction_parallel fit (too few bins "
                "reached a plateau, see its warnings); sample longer or give the friction"
            )
        par: Any = source.fit_parallel
        perp: Any = source.fit_perpendicular
        if variant == "radial+transverse" and perp is None:
            raise ValueError(
                f"pair {pair}: the Green-Kubo result has no friction_perpendicular fit (too few "
                "bins reached a plateau); use variant='radial' or sample longer"
            )
        info = {"source": "green_kubo", "green_kubo": _gk_details(source)}
    elif isinstance(source, PairFriction):
        par, perp = source.parallel, source.perpendicular
        info = {"source": "given"}
    else:
        par, perp = source, None
        info = {"source": "given"}
    if par is None and perp is None:
        return None, None, {"source": "none"}
    par_term = None if par is None else _term(par, pair, "friction_parallel", cutoff)
    perp_term = None
    if variant == "radial+transverse" and perp is not None:
        perp_term = _term(perp, pair, "friction_perpendicular", cutoff)
    if scale != 1.0:
        par_term = None if par_term is None else _scaled(par_term, scale)
        perp_term = None if perp_term is None else _scaled(perp_term, scale)
    info["parallel"] = _describe(par_term)
    info["perpendicular"] = _describe(perp_term)
    return par_term, perp_term, info


# ---------------------------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------------------------


def _jsonable(obj: Any) -> Any:
    """``obj`` in plain JSON types (lists, not tuples; NaN as None): what a saved model's
    provenance reads back as."""
    return json.loads(dumps_json(finite_or_none(_plain(obj)), indent=None))


def _plain(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):
        return _plain(obj.tolist())
    return obj


def assemble_model(
    potentials: PotentialTable
    | Mapping[tuple[str, str], PotentialTable]
    | IBIResult
    | ForceMatchingResult,
    masses: float | Sequence[float],
    *,
    bead_types: Sequence[str] | str | None = None,
    friction: FrictionSource | Mapping[tuple[str, str], FrictionSource] = None,
    variant: str = "radial+transverse",
    friction_scale: float = 1.0,
    estimator_settings: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
    input_files: Mapping[str, str | os.PathLike[str]] | None = None,
    memory: MemoryModes | None = None,
) -> CGModel:
    """A :class:`~mzdpd.model.CGModel` from a conservative potential and a friction per pair.

    Per pair (a, b): f(r) = −dU/dr of the pair's :class:`PotentialTable` (zero beyond its r_c,
    the pair cutoff), γ∥ = s γ∥_source, γ⊥ = s γ⊥_source (``"radial+transverse"``) or 0
    (``"radial"``), s = ``friction_scale`` (module docstring for the friction rules).

    Parameters
    ----------
    potentials : one :class:`PotentialTable` (one bead type), a mapping ``{(a, b): table}``
        with one table per unordered pair, an :class:`~mzdpd.estimators.IBIResult` (its best
        iteration) or a :class:`~mzdpd.estimators.ForceMatchingResult`.
    masses : bead mass in amu, one for all types or one per type.
    bead_types : type names in type-index order; taken from an IBI or FM result (and then
        checked if given), required for tables.
    friction : for every pair, or a mapping ``{(a, b): source}`` with one entry per pair; a
        source is ``None`` (no friction), a :class:`~mzdpd.estimators.FrictionResult` (its
        Green–Kubo fits), a :class:`PairFriction`, or one γ∥ term (a float γ, a
        ``WeightFriction``, a ``TabulatedFriction``, a ``FrictionFit`` or a table ``(r, γ)``).
    variant : ``"radial+transverse"`` or ``"radial"`` (γ⊥ = 0).
    friction_scale : s >= 0, multiplies γ∥ and γ⊥.
    estimator_settings : the settings of the estimators behind the model (RDF bins, IBI and FM
        options, Green–Kubo lags...), recorded as given.
    provenance : the caller's provenance (config slices, cache keys...); kept, with an
        ``"assembly"`` entry added (it must not have one).
    input_files : ``{name: path}`` of the files the estimates came from (the CG trajectory...);
        their SHA-256 and sizes are recorded.
    memory : pairwise memory modes (:func:`memory_modes_from_fit`), attached to the model; the
        engine adds their friction Σ_k a_k τ_k to the Markovian ``friction``, so a memory that
        carries the whole friction goes with ``friction=None`` (module docstring).

    Returns
    -------
    The model; its ``provenance`` is in plain JSON types (as :meth:`CGModel.load` returns it).

    Raises
    ------
    ValueError
        For a missing pair, inconsistent types, a bad friction table (the message names the
        pair), an unknown variant or a negative scale.
    """
    if variant not in FRICTION_VARIANTS:
        raise ValueError(f"assemble_model: variant {variant!r} must be one of {FRICTION_VARIANTS}")
    scale = float(friction_scale)
    if not (math.isfinite(scale) and scale >= 0.0):
        raise ValueError(f"assemble_model: friction_scale = {friction_scale} must be >= 0")
    types, tables, route_details = _potentials(potentials, bead_types)
    n_types = len(types)
    if isinstance(masses, int | float):
        mass_list = (float(masses),) * n_types
    else:
        mass_list = tuple(float(m) for m in masses)
    if len(mass_list) != n_types:
        raise ValueError(f"assemble_model: {len(mass_list)} masses for bead types {types}")
    frictions = _by_pair(friction, "friction") if isinstance(friction, Mapping) else None
    if frictions is not None:
        extra = [_name(k) for k in frictions if k not in tables]
        if extra:
            raise ValueError(f"assemble_model: friction for unknown pairs {extra}")

    pairs = []
    pair_info: dict[str, Any] = {}
    routes = []
    for i, a in enumerate(types):
        for b in types[i:]:
            key = frozenset((a, b))
            name = f"{a}-{b}"
            table = tables[key]
            if frictions is not None:
                if key not in frictions:
                    raise ValueError(
                        f"assemble_model: the friction mapping has no entry for pair {name} "
                        "(give None for no friction)"
                    )
                source = frictions[key]
            else:
                source = friction
            par, perp, f_info = _pair_friction(source, name, table.cutoff, variant, scale)
            pairs.append(
                to_pair_interaction(table, a, b, friction_parallel=par, friction_perpendicular=perp)
            )
            route = ROUTES.get(table.method, table.method)
            routes.append(route)
            pair_info[name] = {
                "route": route,
                "method": table.method,
                "cutoff": table.cutoff,
                "valid_from": table.valid_from,
                "n_points": int(table.r.size),
                "g_at_cutoff": table.g_at_cutoff,
                "g_at_cutoff_error": table.g_at_cutoff_error,
                "notes": list(table.notes),
                "warnings": list(table.warnings),
                "friction": f_info,
            }
    files: dict[str, Any] = {}
    for label, path in (input_files or {}).items():
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"assemble_model: input file {label} = {p} does not exist")
        files[str(label)] = {
            "path": str(p.resolve()),
            "bytes": p.stat().st_size,
            "sha256": file_sha256(p),
        }
    unique_routes = sorted(set(routes))
    assembly = {
        "mzdpd_version": __version__,
        "potential_route": unique_routes[0] if len(unique_routes) == 1 else "mixed",
        "bead_types": list(types),
        "masses": list(mass_list),
        "pairs": pair_info,
        "route_details": route_details,
        "friction": {
            "variant": variant,
            "scale": scale,
            "sources": sorted({v["friction"]["source"] for v in pair_info.values()}),
        },
        "estimators": dict(estimator_settings or {}),
        "input_files": files,
    }
    base = dict(provenance or {})
    if "assembly" in base:
        raise ValueError(
            "assemble_model: the provenance already has an 'assembly' entry; pass the provenance "
            "of the inputs, not that of an assembled model"
        )
    if memory is not None:
        assembly["memory"] = {
            "n_modes": memory.n_modes,
            "relaxation_times": [float(t) for t in memory.relaxation_times],
            "pairs": [p.name for p in memory.pairs],
            "with_markovian_friction": any(
                p.friction_parallel is not None or p.friction_perpendicular is not None
                for p in pairs
            ),
        }
    base["assembly"] = assembly
    return CGModel(types, mass_list, tuple(pairs), provenance=_jsonable(base), memory=memory)


# ---------------------------------------------------------------------------------------------
# Memory
# ---------------------------------------------------------------------------------------------


def memory_modes_from_fit(
    fit: MemoryKernelFit,
    type_a: str,
    type_b: str,
    cutoff: float,
    *,
    radii: np.ndarray | None = None,
    n_points: int = MEMORY_PROFILE_POINTS,
) -> MemoryModes:
    """The model memory of one pair from a memory-kernel fit (module docstring).

    τ_k are the fit's ``tau``; a∥k(r), a⊥k(r) (amu ps⁻²) are the fit's smooth profiles
    (:meth:`~mzdpd.estimators.memory_kernel.MemoryKernelFit.amplitude`) sampled on
    ``n_points`` radii over the fitted range and at ``radii`` (nm; the kernel's bin radii
    ``r_mean``, so that Σ_k a_k τ_k there equals the fit's ``markovian_*``), held at the first
    value down to r = 0, and going linearly to zero from the last fitted radius to ``cutoff``
    (nm): the memory of a pair, like its DPD friction, vanishes where the pair leaves the
    cutoff.
    """
    rc = float(cutoff)
    if not (math.isfinite(rc) and rc > 0.0):
        raise ValueError(f"memory_modes_from_fit: cutoff = {cutoff} nm must be > 0")
    if fit.n_modes < 1:
        raise ValueError("memory_modes_from_fit: the fit has no modes")
    if fit.n_oscillatory:
        # the profiles below carry a_k only; an oscillatory mode needs ω_k and c_k too
        # (MemoryKernelFit.memory_modes), and its friction tail is not yet pinned by the data
        raise ValueError(
            f"memory_modes_from_fit: the fit has {fit.n_oscillatory} oscillatory mode(s); the "
            "pipeline builds exponential modes only (docs/design.md §11.5)"
        )
    knots = np.asarray(fit.knots, dtype=np.float64)
    lo, hi = float(knots[0]), float(knots[-1])
    if not hi < rc:
        raise ValueError(
            f"memory_modes_from_fit: the fit reaches r = {hi:.6g} nm, not below the cutoff "
            f"{rc:.6g} nm; estimate the kernel with the model's cutoff"
        )
    r_bins = np.zeros(0) if radii is None else np.asarray(radii, dtype=np.float64).ravel()
    inner = np.linspace(lo, hi, max(2, int(n_points))) if hi > lo else np.array([lo])
    r = np.unique(np.concatenate([[0.0], inner, r_bins[np.isfinite(r_bins)]]))
    r = r[(r >= 0.0) & (r < rc)]
    amplitudes = []
    for component in ("parallel", "perpendicular"):
        a = np.maximum(np.asarray(fit.amplitude(r, component), dtype=np.float64), 0.0)
        amplitudes.append(np.concatenate([a, np.zeros((a.shape[0], 1))], axis=1))
    pair = PairMemoryModes(
        type_a=type_a,
        type_b=type_b,
        r=np.append(r, rc),
        amplitude_parallel=amplitudes[0],
        amplitude_perpendicular=amplitudes[1],
    )
    return MemoryModes(relaxation_times=np.asarray(fit.tau, dtype=np.float64), pairs=(pair,))


def _with_memory_friction(
    term: WeightFriction | TabulatedFriction | None,
    gamma_r: np.ndarray,
    gamma: np.ndarray,
    cutoff: float,
) -> TabulatedFriction | WeightFriction | None:
    """``term`` + the memory's Σ a τ, tabulated on the memory's radii (and the term's own)."""
    if not np.any(gamma > 0.0):
        return term
    r = gamma_r
    if isinstance(term, TabulatedFriction):
        r = np.unique(np.concatenate([r, np.asarray(term.r, dtype=np.float64)]))
        r = r[r <= cutoff]
    total = np.interp(r, gamma_r, gamma)
    if term is not None:
        total = total + term.friction(np.minimum(r, np.nextafter(cutoff, 0.0)), cutoff)
        total[r >= cutoff] = 0.0
    return TabulatedFriction(r, total)


def markovian_limit(model: CGModel) -> CGModel:
    """``model`` without its memory, each pair's friction γ_X(r) = Σ_k a_Xk(r) τ_k added to its
    Markovian friction (the memoryless limit, ∫₀^∞ K_X dt); a model without memory is
    returned as it is. The provenance records ``"markovian_limit_of_memory"``."""
    memory = model.memory
    if memory is None:
        return model
    pairs = []
    for p in model.pairs:
        modes = memory.for_pair(p.type_a, p.type_b)
        if modes is None:
            pairs.append(p)
            continue
        r = np.asarray(modes.r, dtype=np.float64)
        rc = float(p.cutoff)
        r = r[r < rc]
        r = np.append(r, rc) if r.size else np.array([0.0, rc])
        tau = np.asarray(memory.relaxation_times, dtype=np.float64)
        friction = []
        for component, term in (
            ("parallel", p.friction_parallel),
            ("perpendicular", p.friction_perpendicular),
        ):
            gamma = tau @ modes.amplitude(r, rc, component)
            friction.append(_with_memory_friction(term, r, gamma, rc))
        pairs.append(
            PairInteraction(
                type_a=p.type_a,
                type_b=p.type_b,
                cutoff=p.cutoff,
                conservative=p.conservative,
                friction_parallel=friction[0],
                friction_perpendicular=friction[1],
            )
        )
    provenance = dict(model.provenance)
    provenance["markovian_limit_of_memory"] = {
        "n_modes": memory.n_modes,
        "relaxation_times": [float(t) for t in memory.relaxation_times],
        "rule": "friction_X(r) = sum_k a_Xk(r) tau_k added to the Markovian friction",
    }
    # the same potential: its volume term Π₀ stays (dataclasses.replace keeps every other field)
    return dataclasses.replace(
        model, pairs=tuple(pairs), memory=None, provenance=_jsonable(provenance)
    )
