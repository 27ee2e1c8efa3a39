"""Engine samplers that feed the live DPD state to the analysis accumulators.

A sampler is what :meth:`mzdpd.dpd.engine.DPDEngine.run` calls every ``interval`` steps with
the live state (anything with ``positions`` (N, 3) nm, ``velocities`` (N, 3) nm/ps, ``box`` (3,)
nm and ``types`` (N,) int): the accumulators copy what they keep.

A sampler that can run compiled says so with ``compiled_correlators()``: the engine's compiled
step loop then pushes the positions and velocities into its correlators itself, with the
correlators' own kernel on their own state arrays, and never returns to Python for it
(:mod:`mzdpd.kernels.stepper`); after each compiled call the engine calls
``compiled_samples_done()``. The curves are the same to the last bit either way.
"""

from __future__ import annotations

from typing import Any

from mzdpd.analysis.correlation import MeanSquaredDisplacement, VelocityAutocorrelation
from mzdpd.analysis.rdf import RadialDistribution

__all__ = ["CorrelationSampler", "RDFSampler", "idle_correlators"]

#: One correlator as the compiled loop takes it: (push it, squared displacements (MSD) or dot
#: products (VACF), the arrays its push kernel takes after the frame and ``squared``).
KernelCorrelator = tuple[bool, bool, tuple]


def _kernel_state(correlator: MeanSquaredDisplacement | VelocityAutocorrelation) -> tuple:
    """The state arrays of ``correlator`` in the order its push kernel
    (:func:`mzdpd.kernels.correlators.multiple_tau_push_serial`) takes them after the frame and
    ``squared``: the arguments of its :meth:`accumulate`'s kernel call. Arrays, not copies: the
    compiled loop updates the correlator in place."""
    c = correlator
    return (
        c._ring0,
        c._rings,
        c._block_var,
        c._pending,
        c._pending_var,
        c._pending_full,
        c._counts,
        c._first_k,
        c._last_k,
        c._offsets,
        c._groups,
        c._sums,
        c._n_origins,
    )


_IDLE: tuple[KernelCorrelator, KernelCorrelator] | None = None


def idle_correlators() -> tuple[KernelCorrelator, KernelCorrelator]:
    """(MSD, VACF) slots that the compiled loop does not push (a one-particle correlator's
    arrays, of the types a real one has, so that every run uses the same compiled loop)."""
    global _IDLE
    if _IDLE is None:
        state = _kernel_state(MeanSquaredDisplacement(1, 2, 1.0))
        _IDLE = ((False, True, state), (False, False, state))
    return _IDLE


class RDFSampler:
    """Adds the state to ``rdf`` every ``interval`` steps."""

    def __init__(self, rdf: RadialDistribution, interval: int) -> None:
        self.rdf = rdf
        self.interval = int(interval)

    def sample(self, state: Any) -> None:
        self.rdf.accumulate(state.positions, state.box, state.types)


class CorrelationSampler:
    """Adds the positions to ``msd`` and the velocities to ``vacf`` (either may be None) every
    ``interval`` steps. The engine's positions are unwrapped, as the MSD needs."""

    def __init__(
        self,
        msd: MeanSquaredDisplacement | None,
        vacf: VelocityAutocorrelation | None,
        interval: int,
    ) -> None:
        self.msd, self.vacf, self.interval = msd, vacf, int(interval)

    def sample(self, state: Any) -> None:
        if self.msd is not None:
            self.msd.accumulate(state.positions)
        if self.vacf is not None:
            self.vacf.accumulate(state.velocities)

    def compiled_correlators(self) -> tuple[KernelCorrelator, KernelCorrelator]:
        """(MSD, VACF) for the engine's compiled loop: it pushes the positions and velocities
        of every ``interval``-th step into these correlators itself (see the module doc)."""
        slots = list(idle_correlators())
        for k, correlator in enumerate((self.msd, self.vacf)):
            if correlator is not None:
                slots[k] = (True, correlator._squared, _kernel_state(correlator))
        return slots[0], slots[1]

    def compiled_samples_done(self) -> None:
        """Count the frames the compiled loop pushed (each push counts its samples)."""
        for correlator in (self.msd, self.vacf):
            if correlator is not None:
                correlator._n_frames = int(correlator._counts[0])
