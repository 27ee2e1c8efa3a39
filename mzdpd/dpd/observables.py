"""Structural and dynamical observables: RDF, MSD, VACF and diffusion coefficients (DESIGN §6, §7).

Configure an object, feed it frames, read a frozen result::

    rdf = RadialDistribution(n_types=1, r_max=2.5, n_bins=100)
    msd = MeanSquaredDisplacement(n_particles=n, n_lags=200, sample_dt=0.1)
    for frame in frames:
        rdf.accumulate(frame.positions, frame.box, types)
        msd.accumulate(frame.unwrapped_positions)
    g = rdf.result()                     # RDFResult
    d = diffusion_coefficient(msd.result())  # DiffusionResult

Units (DESIGN §1): lengths nm, times ps, velocities nm/ps. Result arrays are read-only.

Memory is bounded independently of the run length: the RDF keeps at most 64 contiguous sub-block
sums for its error bars; the time correlators keep a ring buffer of the last ``n_lags`` frames.
Everything is deterministic and independent of the number of numba threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mzdpd.kernels.correlators import dot_product_lag_sums, squared_displacement_lag_sums
from mzdpd.kernels.rdf import pair_distance_histogram

__all__ = [
    "DiffusionResult",
    "MSDResult",
    "MeanSquaredDisplacement",
    "RDFResult",
    "RadialDistribution",
    "VACFResult",
    "VelocityAutocorrelation",
    "diffusion_coefficient",
    "green_kubo_diffusion",
]

#: Most contiguous sub-blocks the RDF keeps for its block-average errors; ``n_blocks`` may be at
#: most half of it.
MAX_SUB_BLOCKS = 64


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a)  # a private copy
    a.flags.writeable = False
    return a


def _divide_or_zero(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``num / den`` where ``den > 0``, else 0 (broadcasting)."""
    num, den = np.broadcast_arrays(np.asarray(num, dtype=np.float64), den)
    out = np.zeros(num.shape)
    np.divide(num, den, out=out, where=den > 0)
    return out


# ---------------------------------------------------------------------------------------------
# Radial distribution function
# ---------------------------------------------------------------------------------------------


class _ContiguousBlocks:
    """Running sum of per-frame arrays, kept also as sums over contiguous runs of frames.

    The frames go into sub-blocks of ``sub_len`` consecutive frames. When ``max_sub_blocks``
    sub-blocks are full, neighbours are merged pairwise and ``sub_len`` doubles, so memory stays
    bounded while the sub-blocks remain contiguous, equally long runs of frames.
    """

    def __init__(self, shape: tuple[int, ...], max_sub_blocks: int = MAX_SUB_BLOCKS):
        self._shape = shape
        self._max = max_sub_blocks
        self._sub_sums: list[np.ndarray] = []
        self._sub_len = 1
        self._partial = np.zeros(shape)
        self._partial_n = 0
        self._total = np.zeros(shape)
        self.n_frames = 0

    def add(self, x: np.ndarray) -> None:
        self._total += x
        self.n_frames += 1
        self._partial += x
        self._partial_n += 1
        if self._partial_n == self._sub_len:
            self._sub_sums.append(self._partial)
            self._partial = np.zeros(self._shape)
            self._partial_n = 0
            if len(self._sub_sums) == self._max:
                pairs = zip(self._sub_sums[::2], self._sub_sums[1::2], strict=True)
                self._sub_sums = [a + b for a, b in pairs]
                self._sub_len *= 2

    def mean(self) -> np.ndarray:
        return self._total / self.n_frames

    def block_means(self, n_blocks: int) -> np.ndarray | None:
        """Means over ``n_blocks`` contiguous blocks of frames, stacked; ``None`` if there are
        fewer frames than blocks. Blocks differ in length by at most one sub-block."""
        if self.n_frames < n_blocks:
            return None
        units = [(s, self._sub_len) for s in self._sub_sums]
        if self._partial_n:
            units.append((self._partial, self._partial_n))
        means = []
        for idx in np.array_split(np.arange(len(units)), n_blocks):
            total = sum(units[k][0] for k in idx)
            count = sum(units[k][1] for k in idx)
            means.append(total / count)
        return np.stack(means)

    @property
    def nbytes(self) -> int:
        return (len(self._sub_sums) + 2) * self._total.nbytes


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
        self._blocks = _ContiguousBlocks((2, self.n_types, self.n_types, self.n_bins))

    @property
    def n_frames(self) -> int:
        """Number of frames accumulated so far."""
        return self._blocks.n_frames

    def reset(self) -> None:
        """Forget all accumulated frames."""
        self._blocks = _ContiguousBlocks((2, self.n_types, self.n_types, self.n_bins))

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
        n_by_type = np.bincount(types, minlength=self.n_types)
        volume = float(np.prod(box))
        ideal = self.reference_pairs(types)[:, :, None] * (self.shell_volume / volume)
        g = _divide_or_zero(counts, ideal)
        # each unordered a–a pair gives a neighbour to two a-particles
        multiplicity = 1.0 + np.eye(self.n_types)
        neighbours = _divide_or_zero(
            counts * multiplicity[:, :, None], n_by_type[:, None, None].astype(np.float64)
        )
        self._blocks.add(np.stack([g, neighbours]))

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
            r=_read_only(0.5 * (self.edges[1:] + self.edges[:-1])),
            edges=_read_only(self.edges),
            g=_read_only(mean[0]),
            g_error=_read_only(g_error),
            coordination=_read_only(np.cumsum(mean[1], axis=-1)),
            n_frames=self.n_frames,
            n_blocks=n_blocks_used,
        )


# ---------------------------------------------------------------------------------------------
# Time correlations: MSD and VACF
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MSDResult:
    """Mean squared displacement by the multiple-origin estimator.

    ``msd(τ_k) = Σ_{t0} Σ_i |x_i(t0 + τ_k) − x_i(t0)|² / (N n_origins[k])`` over every accumulated
    frame ``t0`` with ``t0 + τ_k`` also accumulated. Arrays cover the lags ``0 .. L − 1``,
    ``L = min(n_frames, n_lags)``.

    Attributes
    ----------
    lag_time : (L,) τ_k = k · sample_dt, ps.
    msd : (L,) over all particles, nm².
    n_origins : (L,) int, number of time origins behind each lag, ``n_frames − k``.
    msd_by_type : (n_types, L) over the particles of each type, nm² (0 for an absent type).
    subset_msd : (n_types, n_subsets, L) over each disjoint particle subset (the particles of
        each type dealt round-robin, by index, into ``n_subsets`` subsets), nm²; 0 where a subset
        is empty. These independent estimates give the error bars of the diffusion coefficient.
    subset_size : (n_types, n_subsets) int, number of particles in each subset.
    """

    lag_time: np.ndarray
    msd: np.ndarray
    n_origins: np.ndarray
    msd_by_type: np.ndarray
    subset_msd: np.ndarray
    subset_size: np.ndarray


@dataclass(frozen=True)
class VACFResult:
    """Velocity autocorrelation by the multiple-origin estimator.

    ``vacf(τ_k) = ⟨v(t0 + τ_k) · v(t0)⟩ = Σ_{t0} Σ_i v_i(t0 + τ_k) · v_i(t0) / (N n_origins[k])``.
    Arrays cover the lags ``0 .. L − 1``, ``L = min(n_frames, n_lags)``.

    Attributes
    ----------
    lag_time : (L,) τ_k = k · sample_dt, ps.
    vacf : (L,) over all particles, nm²/ps² (``vacf[0] = ⟨|v|²⟩ = 3 k_B T / m`` at equilibrium).
    normalized : (L,) ``vacf / vacf[0]`` (zeros if ``vacf[0] == 0``).
    n_origins : (L,) int, number of time origins behind each lag, ``n_frames − k``.
    vacf_by_type : (n_types, L) over the particles of each type, nm²/ps².
    subset_vacf : (n_types, n_subsets, L) over each disjoint particle subset (as in
        :class:`MSDResult`), nm²/ps²; 0 where a subset is empty.
    subset_size : (n_types, n_subsets) int, number of particles in each subset.
    """

    lag_time: np.ndarray
    vacf: np.ndarray
    normalized: np.ndarray
    n_origins: np.ndarray
    vacf_by_type: np.ndarray
    subset_vacf: np.ndarray
    subset_size: np.ndarray


class _RingCorrelator:
    """Exact multiple-origin correlator over a ring buffer of the last ``n_lags`` frames.

    Each incoming frame is correlated with itself and the ``n_lags − 1`` frames before it, so
    every frame serves as a time origin and each (origin, lag) pair is counted once. Memory:
    ``n_lags × N × 3`` floats, whatever the run length; cost O(N · n_lags) per frame.
    """

    _kernel = staticmethod(squared_displacement_lag_sums)

    def __init__(
        self,
        n_particles: int,
        n_lags: int,
        sample_dt: float,
        *,
        types: np.ndarray | None = None,
        n_subsets: int = 5,
    ):
        self.n_particles = int(n_particles)
        self.n_lags = int(n_lags)
        self.sample_dt = float(sample_dt)
        if self.n_particles < 1 or self.n_lags < 1:
            raise ValueError(f"n_particles and n_lags must be >= 1, got {n_particles}, {n_lags}")
        if not (math.isfinite(self.sample_dt) and self.sample_dt > 0.0):
            raise ValueError(f"sample_dt must be positive and finite, got {sample_dt} ps")
        if types is None:
            types = np.zeros(self.n_particles, dtype=np.int64)
        else:
            types = np.asarray(types)
            if not np.issubdtype(types.dtype, np.integer) or types.shape != (self.n_particles,):
                raise ValueError(f"types must be ({self.n_particles},) integers")
            if types.min() < 0:
                raise ValueError("types must be non-negative")
            types = types.astype(np.int64)
        if int(n_subsets) < 1:
            raise ValueError(f"n_subsets must be >= 1, got {n_subsets}")
        self.n_types = int(types.max()) + 1
        self.n_subsets = min(int(n_subsets), self.n_particles)
        self.types = types
        self.types.flags.writeable = False
        subset = np.empty(self.n_particles, dtype=np.int64)
        for t in range(self.n_types):
            members = np.flatnonzero(types == t)
            subset[members] = np.arange(members.size) % self.n_subsets
        self._groups = types * self.n_subsets + subset
        self._n_groups = self.n_types * self.n_subsets
        self._subset_size = np.bincount(self._groups, minlength=self._n_groups).reshape(
            self.n_types, self.n_subsets
        )
        self._ring = np.zeros((self.n_lags, self.n_particles, 3))
        self._sums = np.zeros((self.n_lags, self._n_groups))
        self._n_origins = np.zeros(self.n_lags, dtype=np.int64)
        self._n_frames = 0

    @property
    def n_frames(self) -> int:
        """Number of frames accumulated so far."""
        return self._n_frames

    @property
    def state_nbytes(self) -> int:
        """Bytes held by the accumulator state (fixed at construction)."""
        return self._ring.nbytes + self._sums.nbytes + self._n_origins.nbytes + self._groups.nbytes

    def reset(self) -> None:
        """Forget all accumulated frames."""
        self._ring[:] = 0.0
        self._sums[:] = 0.0
        self._n_origins[:] = 0
        self._n_frames = 0

    def accumulate(self, values: np.ndarray) -> None:
        """Add the next frame, ``sample_dt`` after the previous one: (N, 3) array."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (self.n_particles, 3):
            raise ValueError(f"expected shape ({self.n_particles}, 3), got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"frame {self._n_frames} contains NaN or inf")
        head = self._n_frames % self.n_lags
        self._ring[head] = values
        n_valid = min(self._n_frames + 1, self.n_lags)
        self._sums += self._kernel(self._ring, head, n_valid, self._groups, self._n_groups)
        self._n_origins[:n_valid] += 1
        self._n_frames += 1

    def _curves(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """lag_time, overall, by type, by subset, n_origins over the lags that have data."""
        if self._n_frames == 0:
            raise ValueError("no frames accumulated: call accumulate() first")
        n_lags = min(self._n_frames, self.n_lags)
        sums = self._sums[:n_lags].reshape(n_lags, self.n_types, self.n_subsets)
        origins = self._n_origins[:n_lags].astype(np.float64)
        overall = sums.sum(axis=(1, 2)) / (self.n_particles * origins)
        n_by_type = self._subset_size.sum(axis=1)
        by_type = _divide_or_zero(sums.sum(axis=2).T, n_by_type[:, None] * origins)
        by_subset = _divide_or_zero(
            sums.transpose(1, 2, 0), self._subset_size[:, :, None] * origins
        )
        lag_time = np.arange(n_lags) * self.sample_dt
        return lag_time, overall, by_type, by_subset, self._n_origins[:n_lags]


class MeanSquaredDisplacement(_RingCorrelator):
    """Mean squared displacement ``⟨|x(t0 + τ) − x(t0)|²⟩`` (nm²), streamed frame by frame.

    Exact multiple-origin estimator over lags ``τ_k = k · sample_dt``, ``k = 0 .. n_lags − 1``:
    every frame is a time origin; a ring buffer of the last ``n_lags`` frames bounds the memory.

    Parameters
    ----------
    n_particles : N.
    n_lags : number of lags (lag 0 included), the ring-buffer length.
    sample_dt : time between accumulated frames, ps.
    types : optional (N,) non-negative integer type of each particle, for per-type results.
    n_subsets : the particles of each type are dealt round-robin into this many disjoint subsets
        (at most N) whose separate MSDs give the error of :func:`diffusion_coefficient`.

    :meth:`accumulate` takes **unwrapped** positions (N, 3), nm; wrapped positions would make
    the displacements jump by a box length. Centre-of-mass drift is not removed.
    """

    _kernel = staticmethod(squared_displacement_lag_sums)

    def result(self) -> MSDResult:
        """The MSD over the lags that have at least one origin."""
        lag_time, overall, by_type, by_subset, n_origins = self._curves()
        return MSDResult(
            lag_time=_read_only(lag_time),
            msd=_read_only(overall),
            n_origins=_read_only(n_origins),
            msd_by_type=_read_only(by_type),
            subset_msd=_read_only(by_subset),
            subset_size=_read_only(self._subset_size),
        )


class VelocityAutocorrelation(_RingCorrelator):
    """Velocity autocorrelation ``⟨v(t0 + τ) · v(t0)⟩`` (nm²/ps²), streamed frame by frame.

    Same estimator, parameters and memory bound as :class:`MeanSquaredDisplacement`;
    :meth:`accumulate` takes velocities (N, 3), nm/ps.
    """

    _kernel = staticmethod(dot_product_lag_sums)

    def result(self) -> VACFResult:
        """The VACF over the lags that have at least one origin."""
        lag_time, overall, by_type, by_subset, n_origins = self._curves()
        normalized = overall / overall[0] if overall[0] != 0.0 else np.zeros_like(overall)
        return VACFResult(
            lag_time=_read_only(lag_time),
            vacf=_read_only(overall),
            normalized=_read_only(normalized),
            n_origins=_read_only(n_origins),
            vacf_by_type=_read_only(by_type),
            subset_vacf=_read_only(by_subset),
            subset_size=_read_only(self._subset_size),
        )


# ---------------------------------------------------------------------------------------------
# Diffusion coefficients
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DiffusionResult:
    """A self-diffusion coefficient.

    Attributes
    ----------
    D : diffusion coefficient, nm²/ps.
    D_error : its standard error, nm²/ps (method in ``error_method``; NaN if none available).
    fit_range : (t_first, t_last), the first and last lag times used, ps.
    method : ``"einstein"`` (MSD slope) or ``"green-kubo"`` (VACF integral).
    error_method : ``"particle subsets"``, ``"slope standard error"`` or ``"none"``.
    """

    D: float
    D_error: float
    fit_range: tuple[float, float]
    method: str
    error_method: str


def _select_curves(
    overall: np.ndarray,
    by_type: np.ndarray,
    by_subset: np.ndarray,
    subset_size: np.ndarray,
    type_index: int | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The curve for all particles (or one type) and the curves of its non-empty subsets, the
    subsets pooled over types with particle-number weights."""
    if type_index is None:
        weight = subset_size.sum(axis=0)
        pooled = (subset_size[:, :, None] * by_subset).sum(axis=0)
        subsets = _divide_or_zero(pooled, weight[:, None].astype(np.float64))
        return overall, subsets[weight > 0]
    type_index = int(type_index)
    if not 0 <= type_index < by_type.shape[0]:
        raise ValueError(f"type_index must lie in [0, {by_type.shape[0]}), got {type_index}")
    if subset_size[type_index].sum() == 0:
        raise ValueError(f"no particles of type {type_index}")
    return by_type[type_index], by_subset[type_index][subset_size[type_index] > 0]


def _lag_mask(lag_time: np.ndarray, t_min: float, t_max: float) -> np.ndarray:
    tol = 1e-9 * max(float(lag_time[-1]), 1.0)
    return (lag_time >= t_min - tol) & (lag_time <= t_max + tol)


def einstein_fit_mask(
    lag_time: np.ndarray, fit_range: tuple[float, float] | None = None
) -> np.ndarray:
    """The lags of the Einstein fit MSD ≈ 6 D t + c: those within ``fit_range`` (ps,
    inclusive), default 20 % to 80 % of the longest lag. At least 3 lags, else ValueError."""
    t = np.asarray(lag_time, dtype=np.float64)
    if fit_range is None:
        t_min, t_max = 0.2 * t[-1], 0.8 * t[-1]
    else:
        t_min, t_max = (float(x) for x in fit_range)
        if not t_min < t_max:
            raise ValueError(f"fit_range must have t_min < t_max, got {fit_range}")
    mask = _lag_mask(t, t_min, t_max)
    if mask.sum() < 3:
        raise ValueError(
            f"fit_range ({t_min:g}, {t_max:g}) ps covers {mask.sum()} lags (of lag times "
            f"0..{t[-1]:g} ps); need at least 3: widen the range or use more lags"
        )
    return mask


def _slope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares slope of ``y ≈ a + b t`` along the last axis, and its standard error."""
    tc = t - t.mean()
    sxx = float(tc @ tc)
    slope = (y @ tc) / sxx
    intercept = y.mean(axis=-1) - slope * t.mean()
    resid = y - intercept[..., None] - slope[..., None] * t
    dof = t.size - 2
    se = np.sqrt((resid**2).sum(axis=-1) / dof / sxx) if dof > 0 else np.zeros_like(slope)
    return slope, se


def diffusion_coefficient(
    msd: MSDResult,
    fit_range: tuple[float, float] | None = None,
    *,
    type_index: int | None = None,
) -> DiffusionResult:
    """Self-diffusion coefficient from the Einstein relation ``MSD(t) ≈ 6 D t + c`` (nm²/ps).

    ``D`` is one sixth of the least-squares slope of the MSD against the lag time over the lags
    in ``fit_range = (t_min, t_max)`` (ps, inclusive), an intercept ``c`` absorbing the ballistic
    offset. Default range: from 20% to 80% of the longest lag, avoiding the ballistic start and
    the noisy end (few origins). At least 3 lags must fall in the range.

    Error: the same fit is made to the MSD of each of the disjoint particle subsets of ``msd``
    (``subset_msd``); ``D_error = std(D_subset, ddof=1) / √n_subsets``, the standard error of
    their mean (``error_method = "particle subsets"``). It treats the subsets as independent, so
    it captures the finite run and particle number but not collective motion common to all
    particles (e.g. centre-of-mass drift). With a single subset it falls back to the
    least-squares slope standard error over 6 (``"slope standard error"``), which underestimates
    the uncertainty because successive MSD points are strongly correlated.

    ``type_index`` restricts the estimate to one particle type (``msd_by_type``).
    """
    t = np.asarray(msd.lag_time)
    if t.size < 3:
        raise ValueError(f"need at least 3 lags for a slope, the MSD has {t.size}")
    mask = einstein_fit_mask(t, fit_range)
    curve, subsets = _select_curves(
        msd.msd, msd.msd_by_type, msd.subset_msd, msd.subset_size, type_index
    )
    tm = t[mask]
    slope, se = _slope(tm, np.asarray(curve)[mask])
    if subsets.shape[0] >= 2:
        d_subsets = _slope(tm, subsets[:, mask])[0] / 6.0
        d_error = float(np.std(d_subsets, ddof=1) / math.sqrt(d_subsets.size))
        error_method = "particle subsets"
    else:
        d_error = float(se) / 6.0
        error_method = "slope standard error"
    return DiffusionResult(
        D=float(slope) / 6.0,
        D_error=d_error,
        fit_range=(float(tm[0]), float(tm[-1])),
        method="einstein",
        error_method=error_method,
    )


def green_kubo_diffusion(
    vacf: VACFResult, t_max: float | None = None, *, type_index: int | None = None
) -> DiffusionResult:
    """Self-diffusion coefficient from the Green–Kubo relation (nm²/ps).

    ``D = (1/3) ∫_0^{t_max} ⟨v(t) · v(0)⟩ dt`` by the trapezoid rule over the lags ``≤ t_max``
    (default: all lags). The upper limit should lie where the VACF has decayed; the noisy tail
    adds variance, not signal. Error: the standard error of the mean over the particle subsets'
    integrals (``"particle subsets"``), NaN with a single subset (``"none"``).
    """
    t = np.asarray(vacf.lag_time)
    t_end = float(t[-1]) if t_max is None else float(t_max)
    mask = _lag_mask(t, 0.0, t_end)
    if mask.sum() < 2:
        raise ValueError(f"need at least 2 lags up to t_max = {t_end:g} ps, have {mask.sum()}")
    curve, subsets = _select_curves(
        vacf.vacf, vacf.vacf_by_type, vacf.subset_vacf, vacf.subset_size, type_index
    )
    tm = t[mask]
    d = float(np.trapezoid(np.asarray(curve)[mask], tm)) / 3.0
    if subsets.shape[0] >= 2:
        d_subsets = np.trapezoid(subsets[:, mask], tm, axis=-1) / 3.0
        d_error = float(np.std(d_subsets, ddof=1) / math.sqrt(d_subsets.size))
        error_method = "particle subsets"
    else:
        d_error = math.nan
        error_method = "none"
    return DiffusionResult(
        D=d,
        D_error=d_error,
        fit_range=(float(tm[0]), float(tm[-1])),
        method="green-kubo",
        error_method=error_method,
    )
