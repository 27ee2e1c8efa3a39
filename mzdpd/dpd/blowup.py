"""Blow-up diagnosis of a DPD run (docs/design.md §6): :class:`SimulationBlowUp` and the
messages that name the step, the quantity and the fix (a shorter time step, an unresolved bond,
an overlapping start)."""

from __future__ import annotations

import math

from mzdpd.errors import MzdpdError


class SimulationBlowUp(MzdpdError, RuntimeError):
    """The run became unphysical; the message names the step, the quantity and the fix."""

    def __init__(self, step: int, quantity: str, detail: str, fix: str) -> None:
        self.step = step
        self.quantity = quantity
        self.detail = detail
        self.fix = fix
        super().__init__(f"DPD run blew up at step {step}: {quantity} — {detail}. Fix: {fix}")


def fix_advice(integrator: str, dt: float, bond_period: tuple[float, str] | None) -> str:
    """What to change when a run with this integrator and time step ``dt`` (ps) blows up;
    ``bond_period`` (period in ps, bond type name) of the stiffest bond, if any."""
    bond = ""
    if bond_period is not None and dt > bond_period[0] / 20.0:
        bond = (
            f"; the stiffest bond (type {bond_period[1]!r}) oscillates with period "
            f"{bond_period[0]:.3g} ps, resolve it with dt <= period/20 = "
            f"{bond_period[0] / 20.0:.3g} ps"
        )
    if integrator == "vv":
        return (
            f"reduce dpd.dt (now {dt:g} ps), or use dpd.integrator = 'shardlow' "
            f"(stable at high friction){bond}"
        )
    return (
        f"reduce dpd.dt (now {dt:g} ps){bond}; check the initial state for overlaps and "
        "the conservative force for a too steep core"
    )


def jump_blow_up(step: int, step2: float, cell_edge: float, fix: str) -> SimulationBlowUp:
    """A particle moved √step2 nm in one step, more than a cell edge (or became non-finite)."""
    if math.isnan(step2):
        return SimulationBlowUp(step, "position", "a coordinate became NaN or infinite", fix)
    return SimulationBlowUp(
        step,
        "displacement",
        f"a particle moved {math.sqrt(step2):.3g} nm in one step, more than a cell "
        f"({cell_edge:.3g} nm)",
        fix,
    )


def overlap_blow_up(
    exc: SimulationBlowUp,
    start_kick: tuple[float, int, int],
    start_energy: float,
    thermal_speed: float,
    kT_reference: float,
    dt: float,
    inv_mass: float,
    fix: str,
) -> SimulationBlowUp | None:
    """The blow-up ``exc`` renamed as an overlapping start, or None when it is not one.

    Within the first 10 steps of a run whose start kicks a particle far beyond the thermal
    speed (``start_kick`` = (largest F Δt/m in nm/ps, its particle, the first step)) while a
    particle's pairs hold much more than k_BT (``start_energy``, kJ/mol): the overlap is the
    cause, not only the time step. ``inv_mass`` is 1/m of that particle (amu⁻¹).
    """
    largest, i, first = start_kick
    overlap = largest > 3.0 * thermal_speed and start_energy > 10.0 * kT_reference
    if not (exc.step - first <= 10 and overlap):
        return None
    f_max = largest / (dt * inv_mass)
    return SimulationBlowUp(
        exc.step,
        exc.quantity,
        f"{exc.detail}, at step {exc.step - first} of the run, where particle "
        f"{i} feels |F| = {f_max:.4g} kJ/mol/nm, a kick F dt/m = {largest:.3g} "
        f"nm/ps per step against a thermal speed of {thermal_speed:.3g} nm/ps, and "
        f"a particle's pairs hold {start_energy:.4g} kJ/mol: the initial state has "
        "overlapping particles",
        "relax the start first (a few steps with a much smaller dpd.dt or a soft "
        "potential, or an energy minimisation) or place the particles apart; " + fix,
    )
