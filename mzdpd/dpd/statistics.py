"""Averages with honest error bars for correlated time series."""

from __future__ import annotations

import math

import numpy as np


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
