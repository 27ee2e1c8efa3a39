"""A model with pairwise memory in an engine without it (issue 15; docs/design.md §11).

Neither LAMMPS nor OpenMM integrates the pairwise auxiliary variables of a memory model
(:class:`~mzdpd.model.MemoryModes`), so both exporters write its **Markovian limit**: the same
potential with the friction γ_X(r) = Σ_k a_Xk(r) τ_k (X = ∥, ⊥; amu ps⁻¹), the integral of
the memory kernel K_X(r, t) = Σ_k a_Xk(r) e^{−t/τ_k}
(:func:`~mzdpd.estimators.assemble.markovian_limit`). They say so in their output, in the files
they write (the LAMMPS input script's header, the OpenMM metadata and run script) and in the
result's ``notes``, with the D error of the Markovian model in the validation of the run that
made the model when one is known.
"""

from __future__ import annotations

import math

from mzdpd.estimators.assemble import markovian_limit
from mzdpd.model.cgmodel import CGModel

__all__ = ["memory_export_note", "without_memory"]


def memory_export_note(
    model: CGModel,
    engine: str,
    markovian_diffusion_error: float | None = None,
    memory_diffusion_error: float | None = None,
) -> str | None:
    """The plain statement of what an export to ``engine`` does with ``model``'s memory (None
    for a model without memory). ``markovian_diffusion_error``, ``memory_diffusion_error``:
    |D_CG/D_MD − 1| of the Markovian model (same potential, Green–Kubo friction) and of the
    memory model in the validation of the run that made the model, when known."""
    memory = model.memory
    if memory is None:
        return None
    tau = ", ".join(f"{t:.3g}" for t in memory.relaxation_times)
    note = (
        f"{engine} has no pairwise memory: the model's memory ({memory.n_modes} modes, tau = "
        f"{tau} ps) is exported as its Markovian limit gamma = sum_k a_k tau_k "
        "(friction_X(r) = sum_k a_Xk(r) tau_k), so the exported dynamics are Markovian"
    )
    known = markovian_diffusion_error is not None and math.isfinite(markovian_diffusion_error)
    if known:
        note += (
            f"; the D error |D_CG/D_MD - 1| of the Markovian model in this run's validation "
            f"was {markovian_diffusion_error:.3g}"
        )
        if memory_diffusion_error is not None and math.isfinite(memory_diffusion_error):
            note += f" (the memory model's {memory_diffusion_error:.3g})"
    else:
        note += "; no validation of this model was found, so the D error of that limit is unknown"
    return note


def without_memory(
    model: CGModel,
    engine: str,
    markovian_diffusion_error: float | None = None,
    memory_diffusion_error: float | None = None,
) -> tuple[CGModel, tuple[str, ...]]:
    """(the model an exporter writes, its notes): ``model`` itself and no notes without memory,
    else its Markovian limit and :func:`memory_export_note`."""
    note = memory_export_note(model, engine, markovian_diffusion_error, memory_diffusion_error)
    if note is None:
        return model, ()
    return markovian_limit(model), (note,)
