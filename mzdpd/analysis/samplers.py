"""Engine samplers that feed the live DPD state to the analysis accumulators.

A sampler is what :meth:`mzdpd.dpd.engine.DPDEngine.run` calls every ``interval`` steps with
the live state (anything with ``positions`` (N, 3) nm, ``velocities`` (N, 3) nm/ps, ``box`` (3,)
nm and ``types`` (N,) int): the accumulators copy what they keep.
"""

from __future__ import annotations

from typing import Any

from mzdpd.analysis.correlation import MeanSquaredDisplacement, VelocityAutocorrelation
from mzdpd.analysis.rdf import RadialDistribution

__all__ = ["CorrelationSampler", "RDFSampler"]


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
