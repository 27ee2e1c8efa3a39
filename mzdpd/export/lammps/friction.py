"""The pair friction as LAMMPS takes it: ``pair_style dpd/tstat`` or ``dpd/ext/tstat`` with
per-pair γ, γ⊥ and weight exponents s = x/2 of the weight form γ(r) = γ₀ (1 − r/r_c)^x
(:mod:`mzdpd.export.lammps`, "Friction")."""

from __future__ import annotations

from dataclasses import dataclass

from mzdpd.export.lammps.units import LammpsUnits
from mzdpd.model.friction_fit import PairFrictionFit

__all__ = ["LammpsFriction", "friction_comment", "friction_style", "lammps_friction"]


@dataclass(frozen=True)
class LammpsFriction:
    """One pair's ``dpd/ext/tstat`` coefficients in LAMMPS units: γ, γ⊥ (energy·time/length²)
    and the weight exponents s, s⊥ (= the weight-form exponent / 2).

    The field names are LAMMPS's own ``pair_coeff`` arguments of ``dpd/ext/tstat`` (gamma,
    gamma_perp, s, s_perp, in LAMMPS units), kept so the deck reads against the LAMMPS manual;
    in mzdpd's own units these are friction_parallel and friction_perpendicular.
    """

    gamma: float
    gamma_perp: float
    s: float
    s_perp: float


def friction_style(fits: tuple[PairFrictionFit, ...]) -> str | None:
    """``dpd/tstat`` when no pair has γ⊥ and every fitted exponent is 2 (to 10⁻⁶),
    ``dpd/ext/tstat`` otherwise, None without friction."""
    if not any(f.parallel is not None or f.perpendicular is not None for f in fits):
        return None
    has_perp = any(f.perpendicular is not None for f in fits)
    all_two = all(abs(f.parallel.exponent - 2.0) < 1e-6 for f in fits if f.parallel is not None)
    return "dpd/tstat" if (not has_perp and all_two) else "dpd/ext/tstat"


def lammps_friction(fit: PairFrictionFit, units: LammpsUnits) -> LammpsFriction:
    """The pair's weight-form fits in LAMMPS units (γ = 0, s = 1 where a friction is absent)."""
    g = gp = 0.0
    s = sp = 1.0
    if fit.parallel is not None:
        g, s = fit.parallel.gamma * units.friction, 0.5 * fit.parallel.exponent
    if fit.perpendicular is not None:
        gp, sp = fit.perpendicular.gamma * units.friction, 0.5 * fit.perpendicular.exponent
    return LammpsFriction(g, gp, s, sp)


def friction_comment(fit: PairFrictionFit) -> str | None:
    """A script comment with the pair's fitted γ(r) (amu/ps) and the fit errors."""
    par, perp = fit.parallel, fit.perpendicular
    if par is None and perp is None:
        return None
    note = []
    if par is not None:
        note.append(
            f"friction_parallel(r) = {par.gamma:.6g} (1-r/rc)^{par.exponent:.6g} amu/ps, "
            f"rms {par.rms_error:.3g} amu/ps, rel {par.relative_error:.3g}"
        )
    if perp is not None:
        note.append(
            f"friction_perpendicular(r) = {perp.gamma:.6g} (1-r/rc)^{perp.exponent:.6g} amu/ps, "
            f"rms {perp.rms_error:.3g} amu/ps, rel {perp.relative_error:.3g}"
        )
    return f"# {fit.pair} friction fit: " + "; ".join(note)
