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

from types import SimpleNamespace
from typing import Any

import numpy as np

from mzdpd.analysis.correlation import MeanSquaredDisplacement, VelocityAutocorrelation
from mzdpd.analysis.rdf import RadialDistribution
from mzdpd.kernels.cells import cell_grid, cell_neighbor_table
from mzdpd.kernels.rdf import MAX_CHUNKS

__all__ = ["CorrelationSampler", "RDFSampler", "idle_correlators", "idle_rdf"]

#: One correlator as the compiled loop takes it: (push it, squared displacements (MSD) or dot
#: products (VACF), the arrays its push kernel takes after the frame and ``squared``).
KernelCorrelator = tuple[bool, bool, tuple]


#: The RDF as the compiled loop takes it: (sample it, interval, histogram geometry, frames,
#: frames filled); see :meth:`RDFSampler.compiled_rdf`.
RDFSlot = tuple[bool, int, tuple, np.ndarray, np.ndarray]

_IDLE: tuple[KernelCorrelator, KernelCorrelator] | None = None
_IDLE_RDF: RDFSlot | None = None


def idle_rdf() -> RDFSlot:
    """An RDF slot the compiled loop does not sample (of the types a real one has)."""
    global _IDLE_RDF
    if _IDLE_RDF is None:
        frame = SimpleNamespace(box=np.full(3, 3.0), types=np.zeros(2, np.int64))
        slot = RDFSampler(RadialDistribution(1, 1.0, 1), 1).compiled_rdf(frame)
        _IDLE_RDF = (False, *slot[1:])
    return _IDLE_RDF


def idle_correlators() -> tuple[KernelCorrelator, KernelCorrelator]:
    """(MSD, VACF) slots that the compiled loop does not push (a one-particle correlator's
    arrays, of the types a real one has, so that every run uses the same compiled loop)."""
    global _IDLE
    if _IDLE is None:
        state = MeanSquaredDisplacement(1, 2, 1.0).push_arguments()
        _IDLE = ((False, True, state), (False, False, state))
    return _IDLE


#: Pair histograms the compiled loop buffers before it returns them (at most this many bytes)
RDF_BUFFER_BYTES = 2**22
RDF_BUFFER_FRAMES = 256


class RDFSampler:
    """Adds the state to ``rdf`` every ``interval`` steps. In the engine's compiled loop
    (``compiled_rdf``) the loop histograms the frames itself into a buffer, which
    ``compiled_rdf_done`` adds to ``rdf`` (:meth:`RadialDistribution.add_histograms`)."""

    def __init__(self, rdf: RadialDistribution, interval: int) -> None:
        self.rdf = rdf
        self.interval = int(interval)
        self._frames = np.zeros((0, 0, 0, 0), dtype=np.int64)
        self._fill = np.zeros(1, dtype=np.int64)

    def sample(self, state: Any) -> None:
        self.rdf.accumulate(state.positions, state.box, state.types)

    def compiled_rdf(self, state: Any) -> RDFSlot:
        """(on, interval, geometry, frames, fill) for the compiled loop, for the box and types
        of ``state`` (fixed during a run); see :func:`mzdpd.kernels.stepper.rdf_histogram_into`."""
        rdf, box = self.rdf, np.asarray(state.box, dtype=np.float64)
        types = np.asarray(state.types, dtype=np.int64)
        n = types.shape[0]
        if not 0.0 < rdf.r_max < 0.5 * box.min():
            raise ValueError(
                f"r_max = {rdf.r_max} nm must be positive and below half the smallest box edge "
                f"({0.5 * box.min()} nm) for the minimum image to be unique"
            )
        if n and (types.min() < 0 or types.max() >= rdf.n_types):
            raise ValueError(f"types must lie in [0, {rdf.n_types}), got [{types.min()}, ...]")
        if rdf.molecule is not None and rdf.molecule.shape[0] != n:
            raise ValueError(
                f"molecule has {rdf.molecule.shape[0]} entries but the frame has {n} particles"
            )
        n_cells = cell_grid(box, rdf.r_max)
        neighbors, n_neighbors = cell_neighbor_table(n_cells)
        n_chunks = int(min(int(np.prod(n_cells)), MAX_CHUNKS))
        # all ids different: no pair excluded (the same counts as no molecules)
        molecule = np.arange(n, dtype=np.int64) if rdf.molecule is None else rdf.molecule
        geometry = (n_cells, neighbors, n_neighbors, n_chunks, rdf.n_types, rdf.r_max)
        geometry += (rdf.n_bins, molecule)
        frame_bytes = 8 * rdf.n_types**2 * rdf.n_bins
        capacity = max(1, min(RDF_BUFFER_FRAMES, RDF_BUFFER_BYTES // frame_bytes))
        shape = (capacity, rdf.n_types, rdf.n_types, rdf.n_bins)
        if self._frames.shape != shape:
            self._frames = np.zeros(shape, dtype=np.int64)
        self._fill[0] = 0
        return True, self.interval, geometry, self._frames, self._fill

    def compiled_rdf_done(self, state: Any) -> None:
        """Add the frames the compiled loop histogrammed since the last call to ``rdf``."""
        n = int(self._fill[0])
        if n:
            self.rdf.add_histograms(self._frames[:n], state.box, state.types)
        self._fill[0] = 0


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
                slots[k] = (True, correlator._squared, correlator.push_arguments())
        return slots[0], slots[1]

    def compiled_samples_done(self) -> None:
        """Count the frames the compiled loop pushed (each push counts its samples)."""
        # nothing to do: a correlator's n_frames is its push kernel's own count
