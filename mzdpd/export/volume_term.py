"""A model's volume term in an engine that has none (issue 17; docs/design.md §5.8).

The volume route (`[estimate.pressure] route = "volume"`) gives the model a term U₀(V) of the
Hamiltonian that depends on the volume alone (Das & Andersen 2010): it exerts no force, so the
structure and dynamics are those of the pair model, and adds Π₀ = −dU₀/dV (kJ mol⁻¹ nm⁻³) to
the pressure (``CGModel.volume_pressure``). Neither LAMMPS's ``press`` nor OpenMM knows of it:
both exports write the pair model, add Π₀ to the pressure their output reports where they can
(the LAMMPS script's thermo column ``v_p_model``, the OpenMM run script's ``pressure``) and say
so in their notes.
"""

from __future__ import annotations

from mzdpd.model.cgmodel import CGModel

__all__ = ["volume_term_note"]


def volume_term_note(model: CGModel, engine: str, where: str) -> str | None:
    """The statement of what an export to ``engine`` does with ``model``'s volume term, where
    ``where`` says which output carries the model's pressure; None without one."""
    pi0 = float(model.volume_pressure)
    if pi0 == 0.0:
        return None
    return (
        f"the model's volume term Pi0 = -dU0/dV = {pi0:.6g} kJ mol-1 nm-3 (Das-Andersen) adds to "
        f"the pressure and to no force; {engine}'s own pressure leaves it out, so {where} is the "
        "model's pressure (the pair virial plus Pi0)"
    )
