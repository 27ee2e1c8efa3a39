"""The friction as openmm.DPDIntegrator takes it: per type pair a "friction" f (ps⁻¹) with the
fixed weight (1 − r/r_c)², i.e. γ∥(r) = 2 μ f (1 − r/r_c)² (amu/ps); no transverse friction
(:mod:`mzdpd.export.openmm`, "Friction")."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from mzdpd.export.errors import OpenMMExportError, OpenMMExportWarning
from mzdpd.model.cgmodel import CGModel
from mzdpd.model.friction_fit import fit_model_friction

__all__ = [
    "OPENMM_FRICTION_EXPONENT",
    "PairFrictionExport",
    "UnexportedFriction",
    "dpd_integrator",
    "frictions",
    "openmm_seed",
]

#: the exponent s of OpenMM DPDIntegrator's friction weight ω(r)^s, ω = 1 − r/r_c (fixed)
OPENMM_FRICTION_EXPONENT = 2.0


@dataclass(frozen=True)
class PairFrictionExport:
    """The radial friction of one type pair as DPDIntegrator takes it.

    γ_fit(r) = ``gamma0`` (1 − r/r_c)² (amu/ps) fitted to the model's γ∥(r);
    ``openmm_friction`` f = γ₀/(2μ) (ps⁻¹) with μ the pair's reduced mass (amu);
    ``rms_error`` (amu/ps) and ``relative_error`` (∫|γ_fit − γ| dr / ∫|γ| dr) of the fit.
    """

    pair: str
    type_a: int
    type_b: int
    cutoff: float
    reduced_mass: float
    gamma0: float
    openmm_friction: float
    rms_error: float
    relative_error: float
    exponent: float = OPENMM_FRICTION_EXPONENT


@dataclass(frozen=True)
class UnexportedFriction:
    """A transverse friction γ⊥(r) left out of the export: its weight-form fit (free exponent)
    γ⊥ ≈ ``gamma0`` (1 − r/r_c)^``exponent`` (amu/ps) and its mean over [0, r_c] (amu/ps)."""

    pair: str
    gamma0: float
    exponent: float
    mean: float


def frictions(
    model: CGModel, engine_points: int, strict: bool
) -> tuple[tuple[PairFrictionExport, ...], tuple[UnexportedFriction, ...]]:
    """Each pair's γ∥(r) in OpenMM's form γ₀ (1 − r/r_c)² (the exported frictions; a model
    weight form with s = 2 as it is, anything else fitted on the engine's grid,
    :func:`~mzdpd.model.friction_fit.fit_model_friction`), and the γ⊥(r) that cannot be
    exported (a warning, or with ``strict`` an error)."""
    t = model.tabulate(engine_points)
    radial = fit_model_friction(
        model, n_points=engine_points, exponent_parallel=OPENMM_FRICTION_EXPONENT, tables=t
    )
    free = fit_model_friction(model, n_points=engine_points, tables=t)
    exported = []
    lost = []
    for row, p in enumerate(model.pairs):
        a, b = model.type_index(p.type_a), model.type_index(p.type_b)
        ma, mb = model.masses[a], model.masses[b]
        mu = ma * mb / (ma + mb)
        fit = radial[row].parallel
        if fit is not None:
            exported.append(
                PairFrictionExport(
                    pair=p.name,
                    type_a=a,
                    type_b=b,
                    cutoff=p.cutoff,
                    reduced_mass=mu,
                    gamma0=fit.gamma,
                    openmm_friction=fit.gamma / (2.0 * mu),
                    rms_error=fit.rms_error,
                    relative_error=fit.relative_error,
                )
            )
        else:
            exported.append(PairFrictionExport(p.name, a, b, p.cutoff, mu, 0.0, 0.0, 0.0, 0.0))
        perp = free[row].perpendicular
        if perp is not None:
            r = np.linspace(0.0, p.cutoff, engine_points)
            g = t.friction_perpendicular[row, :engine_points]
            lost.append(
                UnexportedFriction(
                    p.name, perp.gamma, perp.exponent, float(np.trapezoid(g, r) / p.cutoff)
                )
            )
    if lost:
        text = "; ".join(
            f"{u.pair}: friction_perpendicular ~ {u.gamma0:.4g} (1 - r/rc)^{u.exponent:.3g} amu/ps "
            f"(mean {u.mean:.4g})"
            for u in lost
        )
        message = (
            "OpenMM's DPDIntegrator has only a radial friction: the perpendicular friction "
            f"friction_perpendicular(r) of {len(lost)} pair(s) is NOT exported ({text}); the "
            "OpenMM run keeps the structure and pressure but its dynamics (diffusion, "
            "viscosity) lack that friction"
        )
        if strict:
            raise OpenMMExportError(message + " (strict=True)")
        warnings.warn(message, OpenMMExportWarning, stacklevel=3)
    return tuple(exported), tuple(lost)


def openmm_seed(seed: int) -> int:
    # OpenMM takes a C int; 0 would mean "pick a new seed", so map every seed to [1, 2^31 − 1)
    return int(seed) % (2**31 - 2) + 1


def dpd_integrator(
    openmm: Any,
    model: CGModel,
    types: np.ndarray,
    friction: tuple[PairFrictionExport, ...],
    *,
    temperature: float,
    dt: float,
    seed: int,
):
    """openmm.DPDIntegrator at ``temperature`` (K) and step ``dt`` (ps): particle types, each
    type pair's friction f (ps⁻¹) and cutoff (nm), and the seed (:func:`openmm_seed`)."""
    integrator = openmm.DPDIntegrator(temperature, 0.0, model.max_cutoff, dt)
    for i, t in enumerate(types):
        integrator.setParticleType(i, int(t))
    for f in friction:
        integrator.addTypePair(f.type_a, f.type_b, f.openmm_friction, f.cutoff)
    integrator.setRandomNumberSeed(openmm_seed(seed))
    return integrator
