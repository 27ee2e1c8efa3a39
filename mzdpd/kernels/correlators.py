"""Multiple-origin time-correlation sums over a ring buffer (numba kernels).

Arrays in, arrays out; no configuration, no I/O. Units follow the inputs.

``ring`` holds the last ``n_slots`` frames, shape ``(n_slots, N, 3)``; the newest frame is at slot
``head`` and the frame ``lag`` samples older is at slot ``(head − lag) mod n_slots``. Each call
correlates the newest frame with the ``n_valid`` most recent frames (itself included, lag 0), so
calling it once per incoming frame visits every (origin, origin + lag) pair exactly once: the
exact multiple-origin estimator with every frame as a time origin.

The loop is parallel over lags; each lag sums its particles sequentially in index order into its
own row of the output. No two threads write the same element and every sum has a fixed order,
so the result is bit-identical for any number of numba threads.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, parallel=True)
def squared_displacement_lag_sums(
    ring: np.ndarray, head: int, n_valid: int, groups: np.ndarray, n_groups: int
) -> np.ndarray:
    """Σ_{i ∈ g} |x_i(t) − x_i(t − lag)|² for the newest frame t, by lag and particle group.

    Parameters
    ----------
    ring : (n_slots, N, 3) float64, unwrapped positions (nm); slot ``head`` is the newest frame.
    head : slot of the newest frame.
    n_valid : number of lags to evaluate, ``1 <= n_valid <= n_slots`` (lags ``0 .. n_valid−1``).
    groups : (N,) int64 group label of each particle, in ``[0, n_groups)``.
    n_groups : number of groups.

    Returns
    -------
    sums : (n_slots, n_groups) float64, nm²; rows ``lag >= n_valid`` are zero.
    """
    n_slots = ring.shape[0]
    n = ring.shape[1]
    out = np.zeros((n_slots, n_groups))
    for lag in nb.prange(n_valid):
        s = head - lag
        if s < 0:
            s += n_slots
        for i in range(n):
            dx = ring[head, i, 0] - ring[s, i, 0]
            dy = ring[head, i, 1] - ring[s, i, 1]
            dz = ring[head, i, 2] - ring[s, i, 2]
            out[lag, groups[i]] += dx * dx + dy * dy + dz * dz
    return out


@nb.njit(cache=True, parallel=True)
def dot_product_lag_sums(
    ring: np.ndarray, head: int, n_valid: int, groups: np.ndarray, n_groups: int
) -> np.ndarray:
    """Σ_{i ∈ g} a_i(t) · a_i(t − lag) for the newest frame t, by lag and particle group.

    Same arguments as :func:`squared_displacement_lag_sums`; ``ring`` holds any per-particle
    vector (velocities, nm/ps, give nm²/ps²).

    Returns
    -------
    sums : (n_slots, n_groups) float64; rows ``lag >= n_valid`` are zero.
    """
    n_slots = ring.shape[0]
    n = ring.shape[1]
    out = np.zeros((n_slots, n_groups))
    for lag in nb.prange(n_valid):
        s = head - lag
        if s < 0:
            s += n_slots
        for i in range(n):
            out[lag, groups[i]] += (
                ring[head, i, 0] * ring[s, i, 0]
                + ring[head, i, 1] * ring[s, i, 1]
                + ring[head, i, 2] * ring[s, i, 2]
            )
    return out
