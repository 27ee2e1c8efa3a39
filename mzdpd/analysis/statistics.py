"""Averages with honest error bars for correlated time series (docs/design.md §6, §7).

* :func:`block_average` — mean and block-average standard error of one stored series;
* :func:`block_error` — the standard error std(ddof=1)/√n over block estimates that are already
  made (e.g. one running integral per block), NaN-aware;
* :func:`blocking_average` — mean and standard error of a correlated series by the
  Flyvbjerg–Petersen blocking transformation, the block size chosen automatically (Jonsson's
  test of the lag-1 autocorrelation), with the Student-t factor of its number of blocks;
* :func:`student_t_factor` — the factor that turns a standard error from n estimates into a
  one-σ (68.3 %) confidence half-width;
* :class:`ContiguousBlocks` — a streaming accumulator of per-frame arrays that keeps sums over
  contiguous runs of frames in bounded memory, for block errors and block jackknifes of
  quantities accumulated over a run of any length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAX_SUB_BLOCKS",
    "BlockingResult",
    "ContiguousBlocks",
    "block_average",
    "block_error",
    "blocking_average",
    "student_t_factor",
]

#: Most contiguous sub-blocks a :class:`ContiguousBlocks` keeps; ``n_blocks`` may be at most half
#: of it.
MAX_SUB_BLOCKS = 64


def block_average(series: np.ndarray, n_blocks: int = 10) -> tuple[float, float]:
    """Mean of a time series and its standard error from ``n_blocks`` contiguous blocks.

    The error is std(block means, ddof=1)/√n_blocks: correct once a block is longer than the
    correlation time. Returns NaN for the error when there are fewer samples than blocks, and
    (NaN, NaN) for an empty or all-NaN series. NaN samples are ignored.
    """
    x = np.asarray(series, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan
    mean = float(x.mean())
    if x.size < n_blocks or n_blocks < 2:
        return mean, math.nan
    usable = x[: x.size - x.size % n_blocks]
    means = usable.reshape(n_blocks, -1).mean(axis=1)
    return mean, float(means.std(ddof=1) / math.sqrt(n_blocks))


#: Two-sided coverage of one standard deviation of a normal distribution.
ONE_SIGMA = math.erf(1.0 / math.sqrt(2.0))


def student_t_factor(n: int, coverage: float = ONE_SIGMA) -> float:
    """t_{(1+coverage)/2, n−1}: the factor by which the standard error s/√n of the mean of n
    independent estimates must grow to cover the true mean with probability ``coverage``
    (default one σ, 68.3 %) when s is itself estimated from the n values. 1.32 for n = 3, 1.15
    for n = 5, → 1 for large n; NaN for n < 2."""
    # scipy.stats.t.ppf is this function (t_gen._ppf); scipy.stats costs ~1 CPU-s to import
    from scipy.special import stdtrit

    if n < 2:
        return math.nan
    return float(stdtrit(n - 1, 0.5 * (1.0 + coverage)))


@dataclass(frozen=True)
class BlockingResult:
    """Mean of a correlated series and its error by blocking.

    Attributes
    ----------
    mean : the mean of the finite samples (units of the series).
    error : t-factor × √(s_j² / (n_j − 1)) at the chosen level j (units of the series); NaN for
        fewer than 4 samples.
    standard_error : √(s_j² / (n_j − 1)), without the Student-t factor.
    block_size : samples per block at the chosen level (2^j).
    n_blocks : blocks at the chosen level.
    plateau : True when Jonsson's test found a level whose blocks are uncorrelated; False when
        every level is still correlated (the series is too short for its correlation time, and
        the error, taken at the last level with 4 blocks, is a lower bound).
    """

    mean: float
    error: float
    standard_error: float
    block_size: int
    n_blocks: int
    plateau: bool


#: χ² quantile of the blocking test (Jonsson 2018 uses 0.99).
_BLOCKING_QUANTILE = 0.99


def blocking_average(series: np.ndarray) -> BlockingResult:
    """Mean and error of a correlated time series by the Flyvbjerg–Petersen blocking
    transformation (J. Chem. Phys. 91, 461 (1989)), the level chosen automatically.

    Level k holds n_k block means of 2^k consecutive samples (pairs of level k − 1 averaged, an
    odd last sample dropped). The variance of the mean, s_k²/(n_k − 1) with s_k² the (ddof 0)
    variance of the level's block means, rises with k until the blocks are longer than the
    correlation time and then stays on a plateau. The plateau's first level j is the smallest
    with M_j = Σ_{k≥j} n_k (γ_k / s_k²)² < χ²_{0.99}(d − j), γ_k the lag-1 autocovariance of the
    level's block means (M. Jonsson, Phys. Rev. E 98, 043304 (2018)): the blocks from level j on
    show no lag-1 correlation. The error is that level's standard error times the Student-t
    factor of its n_j blocks (:func:`student_t_factor`). NaN samples are ignored.
    """
    # the χ² quantile as scipy.stats.chi2.ppf computes it (chi2_gen._ppf), without importing
    # scipy.stats (~1 CPU-s)
    from scipy.special import gammaincinv

    x = np.asarray(series, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return BlockingResult(math.nan, math.nan, math.nan, 1, 0, False)
    mean = float(x.mean())
    if x.size < 4:
        return BlockingResult(mean, math.nan, math.nan, 1, int(x.size), False)
    levels: list[tuple[int, float, float]] = []  # (n_k, s_k², γ_k)
    while x.size >= 4:
        n = x.size
        mu = x.mean()
        d = x - mu
        levels.append((n, float(d @ d) / n, float(d[:-1] @ d[1:]) / n))
        if n % 2:
            x = x[:-1]
        x = 0.5 * (x[0::2] + x[1::2])
    n_k = np.array([lv[0] for lv in levels], dtype=np.float64)
    s2 = np.array([lv[1] for lv in levels])
    gamma = np.array([lv[2] for lv in levels])
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(s2 > 0, n_k * (gamma / s2) ** 2, 0.0)
    m = np.cumsum(terms[::-1])[::-1]
    depth = len(levels)
    chosen, plateau = depth - 1, False
    for j in range(depth):
        if m[j] < 2.0 * gammaincinv(0.5 * (depth - j), _BLOCKING_QUANTILE):
            chosen, plateau = j, True
            break
    n_j = int(n_k[chosen])
    standard_error = math.sqrt(s2[chosen] / (n_j - 1))
    return BlockingResult(
        mean=mean,
        error=standard_error * student_t_factor(n_j),
        standard_error=standard_error,
        block_size=2**chosen,
        n_blocks=n_j,
        plateau=plateau,
    )


def block_error(blocks: np.ndarray) -> np.ndarray:
    """Standard error of the mean of block estimates, std(ddof=1)/√n over axis 0, counting only
    the finite values of each column; NaN where a column has fewer than 2 (same units as
    ``blocks``)."""
    finite = np.isfinite(blocks)
    n = finite.sum(0)
    x = np.where(finite, blocks, 0.0)
    mean = x.sum(0) / np.maximum(n, 1)
    var = np.where(finite, (x - mean) ** 2, 0.0).sum(0) / np.maximum(n - 1, 1)
    return np.where(n >= 2, np.sqrt(var / np.maximum(n, 1)), np.nan)


class ContiguousBlocks:
    """Running sum of per-frame arrays, kept also as sums over contiguous runs of frames.

    The frames go into sub-blocks of ``sub_len`` consecutive frames. When ``max_sub_blocks``
    sub-blocks are full, neighbours are merged pairwise and ``sub_len`` doubles, so memory stays
    bounded (at most ``max_sub_blocks + 2`` arrays) while the sub-blocks remain contiguous,
    equally long runs of frames. ``shape``: the shape of one frame's array.
    """

    def __init__(self, shape: int | tuple[int, ...], max_sub_blocks: int = MAX_SUB_BLOCKS):
        self._shape = shape
        self._max = max_sub_blocks
        self._sub_sums: list[np.ndarray] = []
        self._sub_len = 1
        self._partial = np.zeros(shape)
        self._partial_n = 0
        #: sum over all frames
        self.total = np.zeros(shape)
        self.n_frames = 0

    def add(self, x: np.ndarray) -> None:
        """Add the next frame's array."""
        self.total += x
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
        """Mean over all frames."""
        return self.total / self.n_frames

    def _units(self) -> list[tuple[np.ndarray, int]]:
        units = [(s, self._sub_len) for s in self._sub_sums]
        if self._partial_n:
            units.append((self._partial, self._partial_n))
        return units

    def block_sums(self, n_blocks: int) -> list[np.ndarray] | None:
        """Sums over ``n_blocks`` contiguous blocks of frames; ``None`` if there are fewer
        frames than blocks. Blocks differ in length by at most one sub-block."""
        if self.n_frames < n_blocks:
            return None
        units = self._units()
        return [
            sum(units[k][0] for k in idx) for idx in np.array_split(np.arange(len(units)), n_blocks)
        ]

    def block_means(self, n_blocks: int) -> np.ndarray | None:
        """Means over ``n_blocks`` contiguous blocks of frames, stacked; ``None`` if there are
        fewer frames than blocks."""
        if self.n_frames < n_blocks:
            return None
        units = self._units()
        means = []
        for idx in np.array_split(np.arange(len(units)), n_blocks):
            total = sum(units[k][0] for k in idx)
            count = sum(units[k][1] for k in idx)
            means.append(total / count)
        return np.stack(means)

    @property
    def nbytes(self) -> int:
        """Bytes held (the sub-block sums, the partial block and the total)."""
        return (len(self._sub_sums) + 2) * self.total.nbytes
