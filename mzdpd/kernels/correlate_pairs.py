"""Multiple-origin time correlations of pair forces along pair trajectories (numba kernels).

Arrays in, arrays out; no configuration, no I/O. Used by
:mod:`mzdpd.estimators.friction.accumulator` (docs/design.md §5).

The input is a block of frames of pair rows, sorted by pair key and then by frame (stable), so
the rows of one pair are consecutive and in time order. Row ``j`` at frame t and row ``j − k``
belong to one *pair trajectory* spanning lag k exactly when they have the same key and
``frame[j − k] == frame[j] − k``: frames are unique per key, so the k rows in between are then
the frames t − k + 1 … t − 1 and the pair was present (within the cutoff) in every frame from
the origin to t. A pair that leaves the cutoff ends its trajectory; when it comes back it starts
a new one.

Each end row ``j`` (frames ≥ ``first_end_frame`` only: earlier frames overlap a previous block
and were counted then) is correlated with its origins ``j − k`` for every lag
``0 <= k <= max_lag``, so every (origin, origin + lag) pair is visited exactly once over a
sequence of overlapping blocks. The loop is parallel over lags and each lag sums its rows in
row order into its own slice of the outputs: no races, and the sums are bit-identical for any
number of numba threads.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, parallel=True, error_model="numpy")
def pair_force_lag_sums(
    key: np.ndarray,
    frame: np.ndarray,
    bin_index: np.ndarray,
    block_of_frame: np.ndarray,
    e: np.ndarray,
    df: np.ndarray,
    first_end_frame: int,
    max_lag: int,
    instantaneous: bool,
    sum_parallel: np.ndarray,
    sum_perpendicular: np.ndarray,
    n_products: np.ndarray,
) -> None:
    """Add the lag sums of the fluctuating pair force of one block of frames.

    Parameters
    ----------
    key : (R,) int64 pair key (one value per unordered bead pair), rows sorted by key, frame.
    frame : (R,) int64 frame index of each row within the block.
    bin_index : (R,) int64 distance bin of each row, in ``[0, n_bins)``.
    block_of_frame : (F,) int64 error block of each frame (as a time origin).
    e : (R, 3) unit pair vectors e_IJ of each row.
    df : (R, 3) fluctuating pair force δF_IJ of each row (kJ mol⁻¹ nm⁻¹).
    first_end_frame : rows of earlier frames serve as origins only.
    max_lag : largest lag in frames.
    instantaneous : project δF(t) on e(t) (True) or on the origin's e(0) (False).
    sum_parallel, sum_perpendicular : (n_blocks, max_lag + 1, n_bins) float64, accumulated:
        Σ δF∥(t) δF∥(0) and Σ δF⊥(t)·δF⊥(0) by error block and distance bin of the origin.
    n_products : (n_blocks, max_lag + 1, n_bins) int64, accumulated number of products.

    With ``instantaneous = False`` both factors are projected on e(0):
    δF∥(t) = e(0)·δF(t), δF⊥(t) = δF(t) − (e(0)·δF(t)) e(0); with ``True`` each on its own e.
    """
    n_rows = key.shape[0]
    for k in nb.prange(max_lag + 1):
        lag = np.int64(k)
        for j in range(n_rows):
            if frame[j] < first_end_frame:
                continue
            i = j - lag
            if i < 0 or key[i] != key[j] or frame[i] != frame[j] - lag:
                continue
            b = bin_index[i]
            blk = block_of_frame[frame[i]]
            ex, ey, ez = e[i, 0], e[i, 1], e[i, 2]
            ax, ay, az = df[i, 0], df[i, 1], df[i, 2]
            bx, by, bz = df[j, 0], df[j, 1], df[j, 2]
            par0 = ex * ax + ey * ay + ez * az
            px0 = ax - par0 * ex
            py0 = ay - par0 * ey
            pz0 = az - par0 * ez
            if instantaneous:
                fx, fy, fz = e[j, 0], e[j, 1], e[j, 2]
            else:
                fx, fy, fz = ex, ey, ez
            par_t = fx * bx + fy * by + fz * bz
            pxt = bx - par_t * fx
            pyt = by - par_t * fy
            pzt = bz - par_t * fz
            sum_parallel[blk, k, b] += par_t * par0
            sum_perpendicular[blk, k, b] += pxt * px0 + pyt * py0 + pzt * pz0
            n_products[blk, k, b] += 1
