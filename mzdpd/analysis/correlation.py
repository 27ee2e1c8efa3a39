"""Time correlations: mean squared displacement, velocity autocorrelation (docs/design.md §6, §7).

Two estimators of the same multiple-origin quantities, giving the same result types
(:class:`MSDResult`, :class:`VACFResult`) with the same particle subsets (round-robin within each
type, by index), so a CG run and an MD trajectory mapped to CG beads are measured alike:

* streaming, frame by frame: :class:`MeanSquaredDisplacement`, :class:`VelocityAutocorrelation`
  on a multiple-tau correlator (the first ``linear_lags`` lags exactly, then about
  ``block_length / 2`` lags per doubling of the lag on block averages, at a cost per frame and a
  memory independent of the longest lag; the kernels are :mod:`mzdpd.kernels.correlators`)::

      msd = MeanSquaredDisplacement(n_particles=n, n_lags=400, sample_dt=0.1)
      for frame in frames:
          msd.accumulate(frame.unwrapped_positions)
      result = msd.result()            # MSDResult

* from a stored trajectory by FFT, every lag exactly: :func:`msd_vacf_from_trajectory`
  (wrapped positions are unwrapped by :func:`unwrap_positions`);

and :func:`summed_autocorrelation`, the multiple-origin autocorrelation of a whole series summed
over particles and components (the time-scale diagnostic of the Green–Kubo friction).

Units (docs/design.md §1): lengths nm, times ps, velocities nm/ps. Result arrays are read-only.
Everything is deterministic and independent of the number of numba threads.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numba
import numpy as np

from mzdpd.analysis._arrays import divide_or_zero, read_only
from mzdpd.kernels.correlators import multiple_tau_push_parallel, multiple_tau_push_serial

__all__ = [
    "BLOCK_LENGTH",
    "DEFAULT_LINEAR_LAGS",
    "DEFAULT_TIME_BLOCKS",
    "TIME_BLOCK_FACTOR",
    "UNWRAP_WARN_FRACTION",
    "MSDResult",
    "MeanSquaredDisplacement",
    "VACFResult",
    "VelocityAutocorrelation",
    "msd_vacf_from_trajectory",
    "multiple_tau_lags",
    "summed_autocorrelation",
    "unwrap_positions",
]

#: :func:`unwrap_positions` warns when a particle moves more than this fraction of a box edge
#: between frames (the minimum image fails beyond one half).
UNWRAP_WARN_FRACTION = 0.4

#: Lags at the sampling resolution of the streaming correlators, by default.
DEFAULT_LINEAR_LAGS = 32

#: Block means kept per coarse level (Ramírez et al.'s p, with m = 2): lags k·2^l with
#: p/2 <= k < p, a spacing of 2^(1/8) = 9 % and a coarse-graining window of at most 2/k = 1/4 of
#: the lag.
BLOCK_LENGTH = 16

#: Time blocks the streaming correlators keep by default (neighbours merge pairwise when the run
#: outgrows them, so a finished run has between half this and this many complete blocks).
DEFAULT_TIME_BLOCKS = 16

#: The first time block is this many times the default Einstein fit's largest lag (80 % of the
#: longest lag) long, as :func:`mzdpd.analysis.diffusion.diffusion_time_blocks` cuts the MD.
TIME_BLOCK_FACTOR = 2.0

#: From this many particles on (and with more than one numba thread), the correlator's kernel
#: runs threaded; below, thread scheduling costs more than it gives.
PARALLEL_FROM_PARTICLES = 2000


@dataclass(frozen=True)
class MSDResult:
    """Mean squared displacement by the multiple-origin estimator.

    ``msd(τ_k) = Σ_{t0} Σ_i |x_i(t0 + τ_k) − x_i(t0)|² / (N n_origins[k])`` over the time
    origins ``t0`` of lag ``τ_k``. On the linear lags (``block_samples == 1``) every accumulated
    frame with ``t0 + τ_k`` also accumulated is an origin; on the coarse lags of a multiple-tau
    correlator the origins are blocks of ``block_samples[k]`` consecutive frames and the value is
    the mean over all pairs of frames of the two blocks (see :class:`MeanSquaredDisplacement`).

    Attributes
    ----------
    lag_time : (L,) τ_k, increasing from 0, ps.
    msd : (L,) over all particles, nm².
    n_origins : (L,) int, number of time origins (frames, or blocks) behind each lag.
    msd_by_type : (n_types, L) over the particles of each type, nm² (0 for an absent type).
    subset_msd : (n_types, n_subsets, L) over each disjoint particle subset (the particles of
        each type dealt round-robin, by index, into ``n_subsets`` subsets), nm²; 0 where a subset
        is empty. These independent estimates give the error bars of the diffusion coefficient.
    subset_size : (n_types, n_subsets) int, number of particles in each subset.
    block_samples : (L,) int, frames averaged into each origin of a lag: 1 on the linear lags,
        2^l on level l of a multiple-tau correlator (its coarse-graining window is
        ``block_samples · sample_dt`` either side of the lag).
    time_block_msd : (n_time_blocks, L) over all particles, from the origins in each contiguous
        time block of the run (0 where a block has no origin), nm²: independent estimates
        while the lag is well below the block length, whose scatter holds the time-correlated
        and collective fluctuations the subsets miss
        (:func:`~mzdpd.analysis.diffusion.diffusion_msd_time_blocks`). One block (the whole
        run) for :func:`msd_vacf_from_trajectory`.
    time_block_msd_by_type : (n_types, n_time_blocks, L) the same per particle type, nm².
    time_block_n_origins : (n_time_blocks, L) int, origins of each block behind each lag (they
        add up to ``n_origins``).
    time_block_frames : frames per time block (the last block may be incomplete: its lag-0
        origins fall short of this).
    """

    lag_time: np.ndarray
    msd: np.ndarray
    n_origins: np.ndarray
    msd_by_type: np.ndarray
    subset_msd: np.ndarray
    subset_size: np.ndarray
    block_samples: np.ndarray
    time_block_msd: np.ndarray
    time_block_msd_by_type: np.ndarray
    time_block_n_origins: np.ndarray
    time_block_frames: int


@dataclass(frozen=True)
class VACFResult:
    """Velocity autocorrelation by the multiple-origin estimator.

    ``vacf(τ_k) = ⟨v(t0 + τ_k) · v(t0)⟩ = Σ_{t0} Σ_i v_i(t0 + τ_k) · v_i(t0) / (N n_origins[k])``
    over the time origins of each lag, as in :class:`MSDResult` (on the coarse lags, the product
    of the two blocks' mean velocities: the mean over all their pairs of frames).

    Attributes
    ----------
    lag_time : (L,) τ_k, increasing from 0, ps.
    vacf : (L,) over all particles, nm²/ps² (``vacf[0] = ⟨|v|²⟩ = 3 k_B T / m`` at equilibrium).
    normalized : (L,) ``vacf / vacf[0]`` (zeros if ``vacf[0] == 0``).
    n_origins : (L,) int, number of time origins (frames, or blocks) behind each lag.
    vacf_by_type : (n_types, L) over the particles of each type, nm²/ps².
    subset_vacf : (n_types, n_subsets, L) over each disjoint particle subset (as in
        :class:`MSDResult`), nm²/ps²; 0 where a subset is empty.
    subset_size : (n_types, n_subsets) int, number of particles in each subset.
    block_samples : (L,) int, frames averaged into each origin of a lag (as in
        :class:`MSDResult`).
    time_block_vacf : (n_time_blocks, L) from the origins in each contiguous time block
        (as in :class:`MSDResult`), nm²/ps².
    time_block_vacf_by_type : (n_types, n_time_blocks, L) the same per particle type.
    time_block_n_origins : (n_time_blocks, L) int, origins of each block behind each lag.
    time_block_frames : frames per time block.
    """

    lag_time: np.ndarray
    vacf: np.ndarray
    normalized: np.ndarray
    n_origins: np.ndarray
    vacf_by_type: np.ndarray
    subset_vacf: np.ndarray
    subset_size: np.ndarray
    block_samples: np.ndarray
    time_block_vacf: np.ndarray
    time_block_vacf_by_type: np.ndarray
    time_block_n_origins: np.ndarray
    time_block_frames: int


def multiple_tau_lags(
    n_lags: int, linear_lags: int | None = DEFAULT_LINEAR_LAGS, block_length: int = BLOCK_LENGTH
) -> tuple[np.ndarray, np.ndarray]:
    """The lags (in samples) of a multiple-tau correlator and the samples averaged at each.

    Lags ``0 .. p0 − 1`` (``p0 = min(linear_lags, n_lags)``; all ``n_lags`` if ``linear_lags``
    is None) at the sampling resolution, then at each level l = 1, 2, … the lags ``k · 2^l``,
    ``k < block_length``, beyond those of the levels below, up to the longest lag
    ``n_lags − 1``. Returns ``(lags, block_samples)``, int64 arrays of the same length.
    """
    levels = _levels(int(n_lags), linear_lags, int(block_length))
    lags = [np.arange(levels.n_linear, dtype=np.int64)]
    block = [np.ones(levels.n_linear, dtype=np.int64)]
    for level, (k_lo, k_hi) in enumerate(zip(levels.first_k, levels.last_k, strict=True), 1):
        k = np.arange(k_lo, k_hi + 1, dtype=np.int64)
        lags.append(k << level)
        block.append(np.full(k.size, 1 << level, dtype=np.int64))
    return np.concatenate(lags), np.concatenate(block)


@dataclass(frozen=True)
class _Levels:
    n_linear: int
    first_k: np.ndarray  # (L,) block lags evaluated at each coarse level
    last_k: np.ndarray


def _levels(n_lags: int, linear_lags: int | None, block_length: int) -> _Levels:
    """Level 0 and the coarse levels needed to reach the lag ``n_lags − 1`` (see
    :func:`multiple_tau_lags`)."""
    if n_lags < 1:
        raise ValueError(f"n_lags must be >= 1, got {n_lags}")
    if block_length < 4 or block_length % 2:
        raise ValueError(f"block_length must be even and >= 4, got {block_length}")
    if linear_lags is None or int(linear_lags) >= n_lags:
        return _Levels(n_lags, np.zeros(0, np.int64), np.zeros(0, np.int64))
    n_linear = int(linear_lags)
    if n_linear < block_length:
        raise ValueError(
            f"linear_lags = {n_linear} is below block_length = {block_length}: the first "
            "coarse lags would average over more than a quarter of the lag; give at least "
            f"{block_length} linear lags (or all n_lags = {n_lags})"
        )
    longest = n_lags - 1
    covered = n_linear - 1
    first, last = [], []
    level = 0
    while covered < longest:
        level += 1
        k_lo = (covered >> level) + 1
        k_hi = min(block_length - 1, longest >> level)
        if (longest >> level) < k_lo:
            break  # no lag k 2^l <= longest beyond those covered: the grid ends here
        first.append(k_lo)
        last.append(k_hi)
        if k_hi >= k_lo:
            covered = k_hi << level
    return _Levels(n_linear, np.array(first, np.int64), np.array(last, np.int64))


class _MultipleTauCorrelator:
    """Multiple-origin correlator over the lags of :func:`multiple_tau_lags`: the linear lags
    exactly, the longer ones on block averages (:mod:`mzdpd.kernels.correlators`)."""

    _squared = True

    def __init__(
        self,
        n_particles: int,
        n_lags: int,
        sample_dt: float,
        *,
        types: np.ndarray | None = None,
        n_subsets: int = 5,
        linear_lags: int | None = DEFAULT_LINEAR_LAGS,
        block_length: int = BLOCK_LENGTH,
        n_time_blocks: int = DEFAULT_TIME_BLOCKS,
        time_block_frames: int | None = None,
    ):
        self.n_particles = int(n_particles)
        self.n_lags = int(n_lags)
        self.sample_dt = float(sample_dt)
        if self.n_particles < 1 or self.n_lags < 1:
            raise ValueError(f"n_particles and n_lags must be >= 1, got {n_particles}, {n_lags}")
        if not (math.isfinite(self.sample_dt) and self.sample_dt > 0.0):
            raise ValueError(f"sample_dt must be positive and finite, got {sample_dt} ps")
        if linear_lags is not None and int(linear_lags) < 1:
            raise ValueError(f"linear_lags must be >= 1 or None, got {linear_lags}")
        types = _particle_types(types, self.n_particles)
        if int(n_subsets) < 1:
            raise ValueError(f"n_subsets must be >= 1, got {n_subsets}")
        self.n_subsets = min(int(n_subsets), self.n_particles)
        self._groups, self._subset_size, self.n_types, self._n_groups = _subset_groups(
            types, self.n_subsets
        )
        self.types = types
        self.types.flags.writeable = False
        levels = _levels(self.n_lags, linear_lags, int(block_length))
        self.linear_lags = levels.n_linear
        self.block_length = int(block_length)
        self._lags, self._block_samples = multiple_tau_lags(
            self.n_lags, linear_lags, self.block_length
        )
        n, n_levels = self.n_particles, levels.first_k.size
        per_var = n if self._squared else 1  # the within-block spread only the MSD needs
        self._first_k, self._last_k = levels.first_k, levels.last_k
        sizes = np.maximum(levels.last_k - levels.first_k + 1, 0)
        self._offsets = (self.linear_lags + np.concatenate([[0], np.cumsum(sizes)[:-1]])).astype(
            np.int64
        )
        self._ring0 = np.zeros((self.linear_lags, n, 3))
        self._rings = np.zeros((n_levels, self.block_length, n, 3))
        self._block_var = np.zeros((max(n_levels, 1), self.block_length, per_var))
        self._pending = np.zeros((n_levels, n, 3))
        self._pending_var = np.zeros((max(n_levels, 1), per_var))
        self._pending_full = np.zeros(n_levels, dtype=np.bool_)
        self._counts = np.zeros(n_levels + 1, dtype=np.int64)
        self.n_time_blocks = int(n_time_blocks)
        if self.n_time_blocks < 1 or (self.n_time_blocks > 1 and self.n_time_blocks % 2):
            raise ValueError(f"n_time_blocks must be 1 or even, got {n_time_blocks}")
        if time_block_frames is None:
            # twice the default Einstein fit's largest lag (80 % of the longest), as for the MD
            time_block_frames = math.ceil(TIME_BLOCK_FACTOR * 0.8 * (self.n_lags - 1)) + 1
        if int(time_block_frames) < 1:
            raise ValueError(f"time_block_frames must be >= 1, got {time_block_frames}")
        self._initial_block_frames = int(time_block_frames)
        self._time_block_frames = np.array([self._initial_block_frames], dtype=np.int64)
        self._sums = np.zeros((self.n_time_blocks, self._lags.size, self._n_groups))
        self._n_origins = np.zeros((self.n_time_blocks, self._lags.size), dtype=np.int64)

    @property
    def n_frames(self) -> int:
        """Number of frames accumulated so far (the kernel's count, however they were pushed)."""
        return int(self._counts[0])

    @property
    def lags(self) -> np.ndarray:
        """(n,) int, every lag evaluated, in samples (a copy)."""
        return self._lags.copy()

    @property
    def state_nbytes(self) -> int:
        """Bytes held by the accumulator state (fixed at construction)."""
        arrays = (
            self._ring0,
            self._rings,
            self._block_var,
            self._pending,
            self._pending_var,
            self._sums,
            self._n_origins,
            self._groups,
            self._time_block_frames,
        )
        return sum(a.nbytes for a in arrays)

    def reset(self) -> None:
        """Forget all accumulated frames."""
        for a in (self._ring0, self._rings, self._block_var, self._pending, self._pending_var):
            a[:] = 0.0
        self._pending_full[:] = False
        self._counts[:] = 0
        self._sums[:] = 0.0
        self._n_origins[:] = 0
        self._time_block_frames[0] = self._initial_block_frames

    @property
    def time_block_frames(self) -> int:
        """Frames per time block now (the initial length, doubled at each pairwise merge)."""
        return int(self._time_block_frames[0])

    def push_arguments(self) -> tuple[np.ndarray, ...]:
        """The state arrays, in the order the push kernel
        (:func:`mzdpd.kernels.correlators.multiple_tau_push_serial`) takes them after
        ``(frame, squared)``: what a compiled loop that pushes the frames itself passes (the
        kernel updates them in place, :attr:`n_frames` included)."""
        return (
            self._ring0,
            self._rings,
            self._block_var,
            self._pending,
            self._pending_var,
            self._pending_full,
            self._counts,
            self._first_k,
            self._last_k,
            self._offsets,
            self._groups,
            self._sums,
            self._n_origins,
            self._time_block_frames,
        )

    def accumulate(self, values: np.ndarray) -> None:
        """Add the next frame, ``sample_dt`` after the previous one: (N, 3) array."""
        values = np.ascontiguousarray(values, dtype=np.float64)
        if values.shape != (self.n_particles, 3):
            raise ValueError(f"expected shape ({self.n_particles}, 3), got {values.shape}")
        parallel = self.n_particles >= PARALLEL_FROM_PARTICLES and numba.get_num_threads() > 1
        push = multiple_tau_push_parallel if parallel else multiple_tau_push_serial
        finite = push(values, self._squared, *self.push_arguments())
        if not finite:
            raise ValueError(f"frame {self.n_frames} contains NaN or inf")

    def _curves(self) -> tuple:
        """lag_time, overall, by type, by subset, n_origins, block_samples over the lags that
        have data, and the time blocks' curves (:class:`_TimeBlocks`)."""
        if self.n_frames == 0:
            raise ValueError("no frames accumulated: call accumulate() first")
        total_origins = self._n_origins.sum(axis=0)
        have = total_origins > 0  # a prefix: a longer lag needs more frames
        n_origins = total_origins[have]
        sums = self._sums[:, have]
        # the blocks' sums in block order: the sums over the run, to rounding
        overall, by_type, by_subset = _mean_curves(sums.sum(axis=0), n_origins, self._subset_size)
        lag_time = self._lags[have] * self.sample_dt
        blocks = _time_block_curves(sums, self._n_origins[:, have], self._subset_size)
        blocks = _TimeBlocks(*blocks, self.time_block_frames)
        return lag_time, overall, by_type, by_subset, n_origins, self._block_samples[have], blocks


class MeanSquaredDisplacement(_MultipleTauCorrelator):
    """Mean squared displacement ``⟨|x(t0 + τ) − x(t0)|²⟩`` (nm²), streamed frame by frame.

    Multiple-origin estimator on a multiple-tau correlator (Ramírez et al., J. Chem. Phys. 133,
    154103 (2010)) over the lags of :func:`multiple_tau_lags`, up to ``(n_lags − 1) ·
    sample_dt``:

    * the first ``linear_lags`` lags ``k · sample_dt`` exactly, every frame a time origin (the
      estimator of :func:`msd_vacf_from_trajectory`, to rounding);
    * beyond, lags ``k 2^l · sample_dt`` (``block_length / 2 <= k < block_length`` at level l,
      about ``block_length / 2`` lags per doubling of the lag) between blocks of ``2^l``
      consecutive frames: the mean of |x_a − x_b|² over all pairs of frames of the two blocks,
      i.e. the MSD averaged with triangle weights over the lags within ``2^l`` frames of
      ``τ`` (a window of at most 2/k = 4/block_length of the lag either side). An MSD linear in
      the lag (normal diffusion) is exact; a curved one is off by ½ MSD''(τ) σ², σ² = (4^l − 1)
      sample_dt²/6 the window's variance, at most (τ MSD''/MSD') / (3 k²) relative.

    Cost per frame O(N (linear_lags + block_length)), memory O(N (linear_lags + levels ·
    block_length)), whatever the longest lag. ``linear_lags = None`` (or ≥ n_lags) gives the
    linear correlator over all lags (cost and memory O(N n_lags)).

    Parameters
    ----------
    n_particles : N.
    n_lags : the longest lag is ``n_lags − 1`` frames.
    sample_dt : time between accumulated frames, ps.
    types : optional (N,) non-negative integer type of each particle, for per-type results.
    n_subsets : the particles of each type are dealt round-robin into this many disjoint subsets
        (at most N) whose separate MSDs give the error of :func:`diffusion_coefficient`.
    linear_lags : lags at the sampling resolution (at least ``block_length``), or None for all.
    block_length : block means kept per coarse level (even, >= 4).
    n_time_blocks : contiguous time blocks whose lag sums are kept apart (1, or even): each
        pair of frames counts in the block of its earlier frame (its origin), so the blocks'
        curves add up to the run's; when the run outgrows the last block, neighbouring blocks
        merge pairwise and the block length doubles (the state keeps its size).
    time_block_frames : frames per time block at the start; default twice the default Einstein
        fit's largest lag, ⌈1.6 (n_lags − 1)⌉ + 1 (the MD's blocks,
        :func:`~mzdpd.analysis.diffusion.diffusion_time_blocks`). A block's curve is an
        independent estimate only at lags well below its length.

    :meth:`accumulate` takes **unwrapped** positions (N, 3), nm; wrapped positions would make
    the displacements jump by a box length. Centre-of-mass drift is not removed.
    """

    _squared = True

    def result(self) -> MSDResult:
        """The MSD over the lags that have at least one origin."""
        return _msd_result(*self._curves(), self._subset_size)


class VelocityAutocorrelation(_MultipleTauCorrelator):
    """Velocity autocorrelation ``⟨v(t0 + τ) · v(t0)⟩`` (nm²/ps²), streamed frame by frame.

    Same correlator, lags, parameters, cost and memory as :class:`MeanSquaredDisplacement`;
    :meth:`accumulate` takes velocities (N, 3), nm/ps. On the coarse lags the value is the
    product of the blocks' mean velocities, i.e. the VACF averaged with triangle weights over
    the lags within ``2^l`` frames of τ: its integral (the Green–Kubo D) is kept, its fast
    features are smoothed, so ``linear_lags`` should cover the initial decay.
    """

    _squared = False

    def result(self) -> VACFResult:
        """The VACF over the lags that have at least one origin."""
        return _vacf_result(*self._curves(), self._subset_size)


# ---------------------------------------------------------------------------------------------
# Shared by both estimators: particle subsets, per-group sums to curves, results
# ---------------------------------------------------------------------------------------------


def _particle_types(types: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) int64 non-negative particle types (all 0 for None)."""
    if types is None:
        return np.zeros(n, dtype=np.int64)
    types = np.asarray(types)
    if not np.issubdtype(types.dtype, np.integer) or types.shape != (n,):
        raise ValueError(f"types must be ({n},) integers")
    if types.min() < 0:
        raise ValueError("types must be non-negative")
    return types.astype(np.int64)


def _subset_groups(types: np.ndarray, n_subsets: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Group label types·n_subsets + subset of each particle (the particles of each type dealt
    round-robin, by index, into ``n_subsets`` subsets), the subset sizes (n_types, n_subsets),
    n_types and the number of groups."""
    n_types = int(types.max()) + 1
    subset = np.empty(types.size, dtype=np.int64)
    for a in range(n_types):
        members = np.flatnonzero(types == a)
        subset[members] = np.arange(members.size) % n_subsets
    groups = types * n_subsets + subset
    n_groups = n_types * n_subsets
    sizes = np.bincount(groups, minlength=n_groups).reshape(n_types, n_subsets)
    return groups, sizes, n_types, n_groups


@dataclass(frozen=True)
class _TimeBlocks:
    overall: np.ndarray  # (n_blocks, L)
    by_type: np.ndarray  # (n_types, n_blocks, L)
    n_origins: np.ndarray  # (n_blocks, L)
    frames: int


def _time_block_curves(
    sums: np.ndarray, n_origins: np.ndarray, sizes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per time block, the mean over all particles (n_blocks, L) and per type (n_types,
    n_blocks, L) from the blocks' per-group sums (n_blocks, L, n_groups); 0 where a block has no
    origin. Returns (overall, by_type, n_origins)."""
    n_blocks, n_lags = n_origins.shape
    n_types, n_subsets = sizes.shape
    s = sums.reshape(n_blocks, n_lags, n_types, n_subsets).sum(axis=3)  # (n_blocks, L, types)
    origins = n_origins.astype(np.float64)
    overall = divide_or_zero(s.sum(axis=2), sizes.sum() * origins)
    n_by_type = sizes.sum(axis=1).astype(np.float64)
    by_type = divide_or_zero(s.transpose(2, 0, 1), n_by_type[:, None, None] * origins[None])
    return overall, by_type, n_origins.copy()


def _single_block(overall: np.ndarray, by_type: np.ndarray, n_origins: np.ndarray) -> _TimeBlocks:
    """The whole run as one time block."""
    return _TimeBlocks(overall[None], by_type[:, None], n_origins[None], int(n_origins[0]))


def _mean_curves(
    sums: np.ndarray, n_origins: np.ndarray, sizes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overall, by-type and by-subset means from per-group sums over origins (n_lags, n_groups):
    a sum divided by the particles of its group(s) and the origins of its lag (0 where empty)."""
    n_lags = sums.shape[0]
    n_types, n_subsets = sizes.shape
    s = sums.reshape(n_lags, n_types, n_subsets)
    origins = n_origins.astype(np.float64)
    overall = s.sum(axis=(1, 2)) / (sizes.sum() * origins)
    n_by_type = sizes.sum(axis=1)
    by_type = divide_or_zero(s.sum(axis=2).T, n_by_type[:, None] * origins)
    by_subset = divide_or_zero(s.transpose(1, 2, 0), sizes[:, :, None] * origins)
    return overall, by_type, by_subset


def _msd_result(
    lag_time: np.ndarray,
    overall: np.ndarray,
    by_type: np.ndarray,
    by_subset: np.ndarray,
    n_origins: np.ndarray,
    block_samples: np.ndarray,
    blocks: _TimeBlocks,
    sizes: np.ndarray,
) -> MSDResult:
    return MSDResult(
        lag_time=read_only(lag_time),
        msd=read_only(overall),
        n_origins=read_only(n_origins),
        msd_by_type=read_only(by_type),
        subset_msd=read_only(by_subset),
        subset_size=read_only(sizes),
        block_samples=read_only(block_samples),
        time_block_msd=read_only(blocks.overall),
        time_block_msd_by_type=read_only(blocks.by_type),
        time_block_n_origins=read_only(blocks.n_origins),
        time_block_frames=int(blocks.frames),
    )


def _vacf_result(
    lag_time: np.ndarray,
    overall: np.ndarray,
    by_type: np.ndarray,
    by_subset: np.ndarray,
    n_origins: np.ndarray,
    block_samples: np.ndarray,
    blocks: _TimeBlocks,
    sizes: np.ndarray,
) -> VACFResult:
    normalized = overall / overall[0] if overall[0] != 0.0 else np.zeros_like(overall)
    return VACFResult(
        lag_time=read_only(lag_time),
        vacf=read_only(overall),
        normalized=read_only(normalized),
        n_origins=read_only(n_origins),
        vacf_by_type=read_only(by_type),
        subset_vacf=read_only(by_subset),
        subset_size=read_only(sizes),
        block_samples=read_only(block_samples),
        time_block_vacf=read_only(blocks.overall),
        time_block_vacf_by_type=read_only(blocks.by_type),
        time_block_n_origins=read_only(blocks.n_origins),
        time_block_frames=int(blocks.frames),
    )


# ---------------------------------------------------------------------------------------------
# Stored trajectories, by FFT
# ---------------------------------------------------------------------------------------------


def unwrap_positions(positions: np.ndarray, box: np.ndarray | None) -> np.ndarray:
    """Continuous (unwrapped) trajectories from wrapped positions, (T, N, 3) nm.

    x_u(0) = x(0),  x_u(t) = x_u(t − 1) + mic(x(t) − x(t − 1)),  mic(d) = d − L round(d / L)

    i.e. the minimum-image displacements between successive frames are accumulated, so a
    particle that leaves through one face and re-enters through the other keeps moving
    continuously. Valid when no particle moves more than half a box edge between frames (a
    ``UserWarning`` is issued when some particle moves more than 0.4 of one); positions that are
    already unwrapped pass through unchanged, so giving the box is always safe.
    ``box``: (3,) or per-frame (T, 3) edges, nm (for frame t the edges of frame t are used);
    None returns the positions as they are (already unwrapped).
    """
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"positions must have shape (T, N, 3), got {x.shape}")
    if box is None:
        return x.copy()
    edges = np.asarray(box, dtype=np.float64)
    if edges.shape == (3,):
        edges = np.broadcast_to(edges, (x.shape[0], 3))
    if edges.shape != (x.shape[0], 3):
        raise ValueError(f"box must have shape (3,) or ({x.shape[0]}, 3), got {edges.shape}")
    if not (np.all(np.isfinite(edges)) and np.all(edges > 0.0)):
        raise ValueError("box edges must be positive and finite")
    step = np.diff(x, axis=0)
    lengths = edges[1:, None, :]
    step -= lengths * np.round(step / lengths)
    if step.size:
        largest = float(np.max(np.abs(step) / lengths))
        if largest > UNWRAP_WARN_FRACTION:
            warnings.warn(
                f"unwrapping: a particle moved {largest:.2f} box edges between two frames; "
                "beyond 0.5 the minimum image picks the wrong image and the unwrapped path, "
                "hence the MSD, is wrong: use frames closer in time",
                UserWarning,
                stacklevel=2,
            )
    out = np.empty_like(x)
    out[0] = x[0]
    np.cumsum(step, axis=0, out=out[1:])
    out[1:] += x[0]
    return out


def _lag_products(x: np.ndarray, n_lags: int) -> np.ndarray:
    """Σ_{t0=0}^{T−1−k} x(t0 + k) x(t0) for k < n_lags, per column of x (T, ...): the
    multiple-origin autocorrelation sums along axis 0 by zero-padded FFT (Wiener–Khinchin),
    O(T log T) per column; (n_lags, ...)."""
    n_fft = 1 << int(2 * x.shape[0] - 1).bit_length()
    spectrum = np.fft.rfft(x, n=n_fft, axis=0)
    return np.fft.irfft(spectrum * np.conj(spectrum), n=n_fft, axis=0)[:n_lags]


def _fft_lag_sums(x: np.ndarray, n_lags: int, squared_displacement: bool) -> np.ndarray:
    """Per particle, Σ_{t0=0}^{T−1−k} of x(t0 + k)·x(t0) (or |x(t0 + k) − x(t0)|²), k < n_lags.

    x (T, n, 3); returns (n_lags, n). Autocorrelation by zero-padded FFT (Wiener–Khinchin);
    the squared displacement as Σ|x(t0+k)|² + Σ|x(t0)|² − 2 Σ x(t0+k)·x(t0) with the first two
    sums from prefix sums (the FFT algorithm of Kneller et al., nMOLDYN)."""
    n_t = x.shape[0]
    acf = _lag_products(x, n_lags).sum(axis=2)
    if not squared_displacement:
        return acf
    d = (x * x).sum(axis=2)  # (T, n)
    prefix = np.zeros((n_t + 1, d.shape[1]))
    np.cumsum(d, axis=0, out=prefix[1:])
    k = np.arange(n_lags)
    later = prefix[n_t] - prefix[k]  # Σ_{t=k}^{T−1} |x(t)|²
    earlier = prefix[n_t - k]  # Σ_{t=0}^{T−1−k} |x(t)|²
    return later + earlier - 2.0 * acf


def _correlate(
    values: np.ndarray,
    n_lags: int,
    groups: np.ndarray,
    n_groups: int,
    squared_displacement: bool,
    chunk_bytes: int,
) -> np.ndarray:
    """Σ over origins and the particles of each group, (n_lags, n_groups), in particle chunks."""
    n_t, n = values.shape[:2]
    n_fft = 1 << int(2 * n_t - 1).bit_length()
    per_particle = n_fft * 3 * 16 * 3  # spectrum, its product and the inverse
    chunk = max(1, int(chunk_bytes // per_particle))
    sums = np.zeros((n_lags, n_groups))
    for start in range(0, n, chunk):
        block = values[:, start : start + chunk]
        if squared_displacement:
            block = block - block.mean(axis=0)  # MSD is shift-invariant; keeps the sums small
        per = _fft_lag_sums(block, n_lags, squared_displacement)
        g = groups[start : start + chunk]
        for j in range(n_groups):
            members = g == j
            if np.any(members):
                sums[:, j] += per[:, members].sum(axis=1)
    return sums


def msd_vacf_from_trajectory(
    positions: np.ndarray,
    velocities: np.ndarray | None,
    dt: float,
    max_lag: int,
    *,
    box: np.ndarray | None = None,
    types: np.ndarray | None = None,
    n_subsets: int = 5,
    chunk_bytes: int = 64 * 2**20,
) -> tuple[MSDResult, VACFResult | None]:
    """MSD and VACF of a stored trajectory, by the exact multiple-origin estimator::

        MSD(τ_k) = Σ_{t0} Σ_i |x_i(t0 + k) − x_i(t0)|² / (N (T − k))      (nm²)
        C(τ_k)   = Σ_{t0} Σ_i v_i(t0 + k) · v_i(t0) / (N (T − k))          (nm²/ps²)

    over all T − k origins, τ_k = k · dt, k = 0 .. min(max_lag, T − 1). The sums over origins
    are computed by FFT, O(T log T) per particle. The estimator, the result types and the
    particle subsets (round-robin within each type, by index), hence also ``D`` from
    :func:`~mzdpd.analysis.diffusion.diffusion_coefficient` and
    :func:`~mzdpd.analysis.diffusion.green_kubo_diffusion`, are those of the engine's streaming
    :class:`MeanSquaredDisplacement` and :class:`VelocityAutocorrelation` (they agree to
    rounding on the streaming correlators' linear lags, and at every lag with
    ``linear_lags = None, n_lags = max_lag + 1``), so an MD trajectory mapped to CG beads and a
    CG trajectory are measured the same way.

    Parameters
    ----------
    positions : (T, N, 3) nm, unwrapped, or wrapped into the box if ``box`` is given (then
        unwrapped by :func:`unwrap_positions`: frames must be close enough that no particle
        moves half a box edge between them).
    velocities : (T, N, 3) nm/ps, or None (no VACF).
    dt : time between frames, ps.
    max_lag : largest lag, in frames.
    box : (3,) or (T, 3) box edges, nm, for wrapped positions; None if already unwrapped.
    types : (N,) non-negative integer bead types for per-type curves, or None (one type).
    n_subsets : disjoint particle subsets per type, for the error of D (at most N).
    chunk_bytes : memory budget of the FFT work arrays; particles are processed in chunks.

    Centre-of-mass drift is not removed (the engine's correlators do not remove it either).
    """
    x = unwrap_positions(positions, box)
    n_t, n = x.shape[:2]
    if n_t < 2 or n < 1:
        raise ValueError(f"need at least 2 frames and 1 particle, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("positions contain NaN or inf")
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be positive and finite, got {dt} ps")
    if int(max_lag) < 1:
        raise ValueError(f"max_lag must be >= 1 frame, got {max_lag}")
    v = None
    if velocities is not None:
        v = np.asarray(velocities, dtype=np.float64)
        if v.shape != x.shape:
            raise ValueError(f"velocities have shape {v.shape}, positions {x.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("velocities contain NaN or inf")
    type_arr = _particle_types(types, n)
    if int(n_subsets) < 1:
        raise ValueError(f"n_subsets must be >= 1, got {n_subsets}")
    n_sub = min(int(n_subsets), n)
    groups, sizes, _, n_groups = _subset_groups(type_arr, n_sub)
    n_lags = min(int(max_lag) + 1, n_t)
    lag_time = np.arange(n_lags) * dt
    n_origins = n_t - np.arange(n_lags, dtype=np.int64)

    sums = _correlate(x, n_lags, groups, n_groups, True, chunk_bytes)
    ones = np.ones(n_lags, dtype=np.int64)
    curves = _mean_curves(sums, n_origins, sizes)
    whole = _single_block(curves[0], curves[1], n_origins)
    msd = _msd_result(lag_time, *curves, n_origins, ones, whole, sizes)
    if v is None:
        return msd, None
    sums = _correlate(v, n_lags, groups, n_groups, False, chunk_bytes)
    curves = _mean_curves(sums, n_origins, sizes)
    whole = _single_block(curves[0], curves[1], n_origins)
    vacf = _vacf_result(lag_time, *curves, n_origins, ones, whole, sizes)
    return msd, vacf


def summed_autocorrelation(series: np.ndarray, max_lag: int, chunk: int = 64) -> np.ndarray:
    """Multiple-origin autocorrelation of a (T, N, 3) series summed over particles and
    components, Σ_{t0} Σ_i x_i(t0 + k)·x_i(t0) / (T − k) for k = 0 .. max_lag: (max_lag + 1,)
    in the series' units squared. By FFT, ``chunk`` columns at a time."""
    n_t = series.shape[0]
    total = np.zeros(max_lag + 1)
    flat = series.reshape(n_t, -1)
    for a in range(0, flat.shape[1], chunk):
        total += _lag_products(flat[:, a : a + chunk], max_lag + 1).sum(axis=1)
    return total / (n_t - np.arange(max_lag + 1))
