"""Radial distribution functions g_ab(r) by particle-type pair, streamed frame by frame
(docs/design.md §6, §7).

Configure, feed frames, read a frozen result::

    rdf = RadialDistribution(n_types=1, r_max=2.5, n_bins=100)
    for frame in frames:
        rdf.accumulate(frame.positions, frame.box, types)
    g = rdf.result()                     # RDFResult

Units (docs/design.md §1): lengths nm. Result arrays are read-only. Memory is bounded
independently of the run length: at most 64 contiguous sub-block sums are kept for the error bars
(:class:`~mzdpd.analysis.statistics.ContiguousBlocks`). The pair histogram is the numba kernel
:func:`mzdpd.kernels.rdf.pair_distance_histogram`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mzdpd.analysis._arrays import read_only
from mzdpd.analysis.statistics import MAX_SUB_BLOCKS, ContiguousBlocks
from mzdpd.kernels.rdf import pair_distance_histogram

__all__ = ["RDFResult", "RadialDistribution"]


@dataclass(frozen=True)
class RDFResult:
    """Radial distribution functions by type pair, averaged over frames.

    Attributes
    ----------
    r : (n_bins,) bin centres, nm.
    edges : (n_bins + 1,) bin edges ``r_k = k Δr``, nm.
    g : (n_types, n_types, n_bins) g_ab(r), dimensionless, symmetric in ``a, b``.
    g_error : same shape, block-average standard error of ``g``: the frames are split into
        ``n_blocks`` contiguous blocks and ``g_error = std(block means, ddof=1) / √n_blocks``.
        All zeros (not an estimate) when ``n_blocks == 0``.
    coordination : (n_types, n_types, n_bins) running coordination number: the mean number of
        ``b`` particles (of other molecules, if molecules were given) within ``edges[k + 1]``
        of an ``a`` particle, ``n_ab(r) = 4π ρ_b ∫_0^r g_ab(s) s² ds``. Not symmetric:
        ``N_a n_ab = N_b n_ba``.
    n_frames : number of frames accumulated.
    n_blocks : number of blocks behind ``g_error``; 0 when there were fewer frames than the
        requested blocks (then ``g_error`` is zero).
    """

    r: np.ndarray
    edges: np.ndarray
    g: np.ndarray
    g_error: np.ndarray
    coordination: np.ndarray
    n_frames: int
    n_blocks: int


class RadialDistribution:
    """Radial distribution functions g_ab(r) by particle-type pair, accumulated frame by frame.

    Per frame, with ``h_ab(k)`` the number of unordered pairs in bin ``k`` (minimum image,
    :func:`mzdpd.kernels.rdf.pair_distance_histogram`), ``V`` that frame's box volume and
    ``V_k = 4π/3 (r_{k+1}³ − r_k³)`` the shell volume (nm³)::

        g_aa(k) = h_aa(k) / (P_aa V_k / V),   P_aa = N_a (N_a − 1) / 2
        g_ab(k) = h_ab(k) / (P_ab V_k / V),   P_ab = N_a N_b             (a ≠ b)

    i.e. the observed pair count over the ideal-gas shell count; equivalently
    ``g_aa = 2 h_aa / (N_a (N_a − 1)/V · V_k)``. The result is the average over frames of the
    per-frame ``g``, so the box may change from frame to frame (NPT). Where a type pair has no
    pairs (``P_ab = 0``), ``g`` is 0.

    Molecules: with ``molecule`` ids, pairs within one molecule are not counted and ``P_ab`` is
    the number of *intermolecular* pairs, ``P_ab = N_a N_b − Σ_m n_ma n_mb`` and
    ``P_aa = N_a (N_a − 1)/2 − Σ_m n_ma (n_ma − 1)/2`` (``n_ma``: type-``a`` particles of
    molecule ``m``). The approximation taken is that the reference state is an ideal gas of
    molecules, the intermolecular pairs spread uniformly over the (periodic) box, each shell
    expecting ``P_ab V_k / V`` of them; this is exact for uncorrelated molecules and removes the
    bias ``P_ab / (N_a N_b) < 1`` that the conventional reference ``ρ_b = N_b / V`` leaves in
    ``g`` at large ``r``. The usual finite-size (canonical) O(1/N) tail is not corrected.

    Parameters
    ----------
    n_types : number of particle types; ``types`` passed to :meth:`accumulate` lie in
        ``[0, n_types)``.
    r_max : histogram range ``[0, r_max)``, nm; below half the smallest box edge of every frame.
    n_bins : number of equal bins, ``Δr = r_max / n_bins``.
    molecule : (N,) molecule id of each particle (any integers), or ``None`` to count all pairs.
    """

    def __init__(self, n_types: int, r_max: float, n_bins: int, molecule: np.ndarray | None = None):
        self.n_types = int(n_types)
        self.r_max = float(r_max)
        self.n_bins = int(n_bins)
        if self.n_types < 1 or self.n_bins < 1:
            raise ValueError(f"n_types and n_bins must be >= 1, got {n_types}, {n_bins}")
        if not (math.isfinite(self.r_max) and self.r_max > 0.0):
            raise ValueError(f"r_max must be positive and finite, got {r_max} nm")
        self.edges = np.linspace(0.0, self.r_max, self.n_bins + 1)
        self.edges.flags.writeable = False
        self.shell_volume = 4.0 * np.pi / 3.0 * (self.edges[1:] ** 3 - self.edges[:-1] ** 3)
        self.shell_volume.flags.writeable = False
        if molecule is None:
            self.molecule = None
            self._molecule_index = None
            self._n_molecules = 0
        else:
            molecule = np.asarray(molecule)
            if molecule.ndim != 1 or not np.issubdtype(molecule.dtype, np.integer):
                raise ValueError("molecule must be a 1-d array of integer molecule ids")
            self.molecule = np.ascontiguousarray(molecule, dtype=np.int64)
            self.molecule.flags.writeable = False
            unique, index = np.unique(self.molecule, return_inverse=True)
            self._molecule_index = index.astype(np.int64)
            self._n_molecules = unique.size
        # per frame: g and the number of neighbours per a-particle in each shell
        self._blocks = ContiguousBlocks((2, self.n_types, self.n_types, self.n_bins))
        # each unordered a–a pair gives a neighbour to two a-particles
        self._multiplicity = (1.0 + np.eye(self.n_types))[:, :, None]
        # the frame-independent parts of the normalisation, for the types of the last frame
        self._norm_types: np.ndarray | None = None
        self._norm: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def n_frames(self) -> int:
        """Number of frames accumulated so far."""
        return self._blocks.n_frames

    def reset(self) -> None:
        """Forget all accumulated frames."""
        self._blocks = ContiguousBlocks((2, self.n_types, self.n_types, self.n_bins))

    def reference_pairs(self, types: np.ndarray) -> np.ndarray:
        """``P_ab``, the number of (intermolecular, if molecules were given) pairs per type pair:
        unordered pairs for ``a = a``, ``N_a N_b`` for ``a ≠ b``; (n_types, n_types) int64."""
        types = np.asarray(types, dtype=np.int64)
        t = self.n_types
        n = np.bincount(types, minlength=t).astype(np.int64)
        pairs = np.outer(n, n)
        np.fill_diagonal(pairs, n * (n - 1) // 2)
        if self._molecule_index is not None:
            per_molecule = np.bincount(
                self._molecule_index * t + types, minlength=self._n_molecules * t
            ).reshape(self._n_molecules, t)
            intra = per_molecule.T @ per_molecule  # Σ_m n_ma n_mb
            np.fill_diagonal(intra, (np.diag(intra) - n) // 2)  # Σ_m n_ma (n_ma − 1)/2
            pairs -= intra
        return pairs

    def accumulate(self, positions: np.ndarray, box: np.ndarray, types: np.ndarray) -> None:
        """Add one frame.

        Parameters
        ----------
        positions : (N, 3) nm, any periodic image.
        box : (3,) orthorhombic box edges of this frame, nm.
        types : (N,) int type of each particle, in ``[0, n_types)``.
        """
        positions = np.asarray(positions, dtype=np.float64)
        box = np.asarray(box, dtype=np.float64)
        types = np.asarray(types)
        if not np.issubdtype(types.dtype, np.integer):
            raise ValueError(f"types must be integers, got dtype {types.dtype}")
        types = types.astype(np.int64)
        if self.molecule is not None and self.molecule.shape[0] != positions.shape[0]:
            raise ValueError(
                f"molecule has {self.molecule.shape[0]} entries but the frame has "
                f"{positions.shape[0]} particles"
            )
        counts = pair_distance_histogram(
            positions, box, types, self.n_types, self.r_max, self.n_bins, self.molecule
        )  # validates shapes, types and r_max against the box
        self.add_histograms(counts[None], box, types)

    def add_histograms(self, counts: np.ndarray, box: np.ndarray, types: np.ndarray) -> None:
        """Add frames by their pair histograms ``counts`` (F, n_types, n_types, n_bins), as
        :func:`mzdpd.kernels.rdf.pair_distance_histogram` gives them (the engine's compiled
        loop histograms its frames itself), all with the box edges ``box`` (3,) nm and the
        particle types ``types`` (N,): the same as :meth:`accumulate` of each frame."""
        types = np.asarray(types).astype(np.int64)
        if self._norm_types is None or not np.array_equal(types, self._norm_types):
            # P_ab and N_a depend on the types only: computed once for a run of equal frames
            n_by_type = np.bincount(types, minlength=self.n_types)
            pairs = self.reference_pairs(types)[:, :, None]
            per_particle = n_by_type[:, None, None].astype(np.float64)
            self._norm = (pairs, pairs > 0, per_particle, per_particle > 0)
            self._norm_types = types.copy()
        assert self._norm is not None
        pairs, has_pairs, per_particle, has_particles = self._norm
        volume = float(np.prod(np.asarray(box, dtype=np.float64)))
        ideal = pairs * (self.shell_volume / volume)
        for histogram in np.asarray(counts):
            frame = np.zeros((2, self.n_types, self.n_types, self.n_bins))
            # g = h / ideal and the neighbours per a-particle, 0 where there are no pairs or no
            # a-particles (as divide_or_zero; the shell volumes are positive)
            np.divide(histogram, ideal, out=frame[0], where=has_pairs)
            np.divide(
                histogram * self._multiplicity, per_particle, out=frame[1], where=has_particles
            )
            self._blocks.add(frame)

    def result(self, n_blocks: int = 5) -> RDFResult:
        """The frame-averaged g(r) with block-average errors over ``n_blocks`` contiguous blocks
        of frames (``2 <= n_blocks <= 32``)."""
        n_blocks = int(n_blocks)
        if not 2 <= n_blocks <= MAX_SUB_BLOCKS // 2:
            raise ValueError(f"n_blocks must lie in [2, {MAX_SUB_BLOCKS // 2}], got {n_blocks}")
        if self.n_frames == 0:
            raise ValueError("no frames accumulated: call accumulate() first")
        mean = self._blocks.mean()
        block_means = self._blocks.block_means(n_blocks)
        if block_means is None:
            g_error = np.zeros_like(mean[0])
            n_blocks_used = 0
        else:
            g_error = np.std(block_means[:, 0], axis=0, ddof=1) / math.sqrt(n_blocks)
            n_blocks_used = n_blocks
        return RDFResult(
            r=read_only(0.5 * (self.edges[1:] + self.edges[:-1])),
            edges=read_only(self.edges),
            g=read_only(mean[0]),
            g_error=read_only(g_error),
            coordination=read_only(np.cumsum(mean[1], axis=-1)),
            n_frames=self.n_frames,
            n_blocks=n_blocks_used,
        )
