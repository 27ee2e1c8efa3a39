"""The CG models several test files build (one definition each, imported by the tests)."""

from __future__ import annotations

from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

#: Groot–Warren's fluid: a = 25 kJ/mol/nm (k_BT = 1 units), r_c = 1 nm, m = 1 amu, γ = 4.5
A, RC, MASS, GAMMA = 25.0, 1.0, 1.0, 4.5


def gw_model(
    gamma: float = GAMMA, gamma_perp: float = 0.0, a: float = A, bonds: tuple = ()
) -> CGModel:
    """One bead type with the Groot–Warren conservative force F = a (1 − r/r_c) (none if
    ``a`` = 0) and weight-function frictions γ∥ = ``gamma``, γ⊥ = ``gamma_perp``
    (kJ ps mol⁻¹ nm⁻², none where 0), bond types ``bonds``."""
    return CGModel(
        ("A",),
        (MASS,),
        (
            PairInteraction(
                "A",
                "A",
                RC,
                GrootWarrenForce(a) if a > 0 else None,
                WeightFriction(gamma) if gamma > 0 else None,
                WeightFriction(gamma_perp) if gamma_perp > 0 else None,
            ),
        ),
        bonds,
    )
