"""Averages with honest error bars for correlated time series (docs/design.md §6, §7).

* :func:`block_average` — mean and block-average standard error of one stored series;
* :func:`block_error` — the standard error std(ddof=1)/√n over block estimates that are already
  made (e.g. one running integral per block), NaN-aware;
* :class:`ContiguousBlocks` — a streaming accumulator of per-frame arrays that keeps sums over
  contiguous runs of frames in bounded memory, for block errors and block jackknifes of
  quantities accumulated over a run of any length.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_SUB_BLOCKS", "ContiguousBlocks", "block_average", "block_error"]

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
