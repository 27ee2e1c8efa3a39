"""Multiple-origin time correlations on a multiple-tau correlator (numba kernels).

Arrays in, arrays out; no configuration, no I/O. Units follow the inputs.

The correlator (Ramírez, Sinha, Meyer and Schwarz-Ehrhardt's multiple-tau scheme) keeps the
samples at level 0 and, at each coarser level ``l = 1 .. L``, the means of blocks of ``2^l``
consecutive samples, each the mean of two blocks of level ``l − 1``:

* level 0: a ring of the last ``n_linear`` samples; every incoming sample is correlated with
  itself and the ``n_linear − 1`` before it (lags ``0 .. n_linear − 1``, every sample a time
  origin: the exact multiple-origin estimator, as on a linear correlator);
* level l: a ring of the last ``n_block`` block means; every new block is correlated with the
  blocks ``k = first_k[l] .. last_k[l]`` before it, lag ``k · 2^l`` samples.

A new sample costs O(N n_linear) plus, every 2^l samples, O(N (last_k − first_k + 1)) at level
l: O(N (n_linear + 2 n_block)) per sample on average, however long the longest lag, and the
memory is O(N (n_linear + L n_block)) instead of O(N · longest lag).

What a coarse lag measures: the mean of the two blocks' correlation over all pairs of their
samples, i.e. the correlation averaged over the lags ``k 2^l + d``, ``|d| < 2^l``, with triangle
weights (2^l − |d|)/4^l (a coarse-graining over a window 2/k of the lag, at most 2/first_k):

* dot products (``squared = False``, e.g. the VACF): ā · b̄ = (1/n²) Σ_{j,k} a_j · b_k exactly;
* squared displacements (``squared = True``, the MSD): |ā − b̄|² alone misses the spread of the
  samples within each block, so each block carries its within-block variance
  ``s² = (1/n) Σ_j |x_j − x̄|²`` (combined exactly when two blocks merge:
  ``s² = (s_1² + s_2²)/2 + |x̄_1 − x̄_2|²/4``) and the lag sum takes
  ``|ā − b̄|² + s_a² + s_b² = (1/n²) Σ_{j,k} |a_j − b_k|²``; an MSD linear in the lag (diffusion)
  is then exact at every level.

Time blocks: the lag sums are kept separately for contiguous segments of the run, each pair of
samples counted in the segment of its earlier sample (its time origin): segment
``origin // time_block_frames[0]``, where a coarse block of level l with index j starts at sample
``j 2^l``. The segments' sums add up to the sums over the whole run, and a segment's curve is
that of the origins in it (the later sample of a pair may lie in the next segment), an
independent estimate when the lag is well below the segment length. Their number is fixed
(``sums.shape[0]``, even or 1): when the run reaches the end of the last segment, neighbouring
segments are merged pairwise and ``time_block_frames[0]`` doubles (as in Flyvbjerg–Petersen
blocking), so the state stays the same size however long the run.

Each lag sums its particles sequentially in index order into its own row of ``sums``; no two
threads write the same element and every sum has a fixed order, so the result is bit-identical
for any number of numba threads and for the serial and the parallel compilation.
"""

from __future__ import annotations

import math
import types

import numba as nb
import numpy as np

__all__ = ["multiple_tau_push_parallel", "multiple_tau_push_serial"]


def _multiple_tau_push(
    frame: np.ndarray,
    squared: bool,
    ring0: np.ndarray,
    rings: np.ndarray,
    block_var: np.ndarray,
    pending: np.ndarray,
    pending_var: np.ndarray,
    pending_full: np.ndarray,
    counts: np.ndarray,
    first_k: np.ndarray,
    last_k: np.ndarray,
    offsets: np.ndarray,
    groups: np.ndarray,
    sums: np.ndarray,
    n_origins: np.ndarray,
    time_block_frames: np.ndarray,
) -> bool:
    """Add one sample to a multiple-tau correlator, in place; False (nothing changed) if the
    sample holds a NaN or an infinity.

    Parameters
    ----------
    frame : (N, 3) float64, the new sample (unwrapped positions for the MSD, nm; any vector).
    squared : True: squared displacements |a − b|²; False: dot products a · b.
    ring0 : (n_linear, N, 3) the last samples; slot ``counts[0] mod n_linear`` is next.
    rings : (L, n_block, N, 3) the last block means of levels 1 .. L (index l − 1).
    block_var : (L, n_block, N) their within-block variances (read only if ``squared``).
    pending : (L, N, 3), pending_var : (L, N), pending_full : (L,) bool — the first half of the
        block being formed at each level (index l − 1 holds the input to level l).
    counts : (L + 1,) int64, samples (level 0) and blocks (level l) pushed so far.
    first_k, last_k : (L,) int64, the block lags ``k`` evaluated at each coarse level (none if
        first_k > last_k; at most n_block − 1).
    offsets : (L,) int64, row of ``sums`` of the lag ``first_k`` of each coarse level (rows
        0 .. n_linear − 1 are the linear lags).
    groups : (N,) int64 group of each particle, in [0, n_groups).
    sums : (n_time_blocks, n_rows, n_groups) float64, Σ over the origins of a time block and
        the particles of a group, by lag (``n_time_blocks`` 1 or even).
    n_origins : (n_time_blocks, n_rows) int64, origins behind each row, by time block.
    time_block_frames : (1,) int64, samples per time block (doubled in place when the blocks
        are merged pairwise).
    """
    n = frame.shape[0]
    for i in range(n):
        if not (math.isfinite(frame[i, 0]) and math.isfinite(frame[i, 1])):
            return False
        if not math.isfinite(frame[i, 2]):
            return False
    # the time block of the new sample (the latest origin): past the last one, merge pairwise
    n_time_blocks = sums.shape[0]
    frame_index = counts[0]
    if n_time_blocks > 1 and frame_index // time_block_frames[0] >= n_time_blocks:
        half = n_time_blocks // 2
        for row in nb.prange(sums.shape[1]):
            for b in range(half):
                n_origins[b, row] = n_origins[2 * b, row] + n_origins[2 * b + 1, row]
                for g in range(sums.shape[2]):
                    sums[b, row, g] = sums[2 * b, row, g] + sums[2 * b + 1, row, g]
            for b in range(half, n_time_blocks):
                n_origins[b, row] = 0
                for g in range(sums.shape[2]):
                    sums[b, row, g] = 0.0
        time_block_frames[0] *= 2
    block_frames = time_block_frames[0]
    last_block = n_time_blocks - 1
    n_linear = ring0.shape[0]
    head = counts[0] % n_linear
    for i in nb.prange(n):
        ring0[head, i, 0] = frame[i, 0]
        ring0[head, i, 1] = frame[i, 1]
        ring0[head, i, 2] = frame[i, 2]
    counts[0] += 1
    n_valid = min(counts[0], n_linear)
    for lag in nb.prange(n_valid):
        s = head - lag
        if s < 0:
            s += n_linear
        tb = min((frame_index - lag) // block_frames, last_block)
        for i in range(n):
            if squared:
                dx = ring0[head, i, 0] - ring0[s, i, 0]
                dy = ring0[head, i, 1] - ring0[s, i, 1]
                dz = ring0[head, i, 2] - ring0[s, i, 2]
                sums[tb, lag, groups[i]] += dx * dx + dy * dy + dz * dz
            else:
                sums[tb, lag, groups[i]] += (
                    ring0[head, i, 0] * ring0[s, i, 0]
                    + ring0[head, i, 1] * ring0[s, i, 1]
                    + ring0[head, i, 2] * ring0[s, i, 2]
                )
    for lag in range(n_valid):
        n_origins[min((frame_index - lag) // block_frames, last_block), lag] += 1

    # the cascade: a sample (then a block) completes a block of the next level every second time
    n_levels = rings.shape[0]
    n_block = rings.shape[1]
    prev = head  # slot of the value entering the level: ring0 at level 1, else rings[level - 1]
    for level in range(n_levels):
        if not pending_full[level]:
            for i in nb.prange(n):
                if level == 0:
                    pending[level, i, 0] = ring0[prev, i, 0]
                    pending[level, i, 1] = ring0[prev, i, 1]
                    pending[level, i, 2] = ring0[prev, i, 2]
                else:
                    pending[level, i, 0] = rings[level - 1, prev, i, 0]
                    pending[level, i, 1] = rings[level - 1, prev, i, 1]
                    pending[level, i, 2] = rings[level - 1, prev, i, 2]
                    if squared:
                        pending_var[level, i] = block_var[level - 1, prev, i]
            pending_full[level] = True
            return True
        pending_full[level] = False
        h = counts[level + 1] % n_block
        for i in nb.prange(n):
            ax = pending[level, i, 0]
            ay = pending[level, i, 1]
            az = pending[level, i, 2]
            if level == 0:
                bx = ring0[prev, i, 0]
                by = ring0[prev, i, 1]
                bz = ring0[prev, i, 2]
            else:
                bx = rings[level - 1, prev, i, 0]
                by = rings[level - 1, prev, i, 1]
                bz = rings[level - 1, prev, i, 2]
            rings[level, h, i, 0] = 0.5 * (ax + bx)
            rings[level, h, i, 1] = 0.5 * (ay + by)
            rings[level, h, i, 2] = 0.5 * (az + bz)
            if squared:
                dx = ax - bx
                dy = ay - by
                dz = az - bz
                spread = 0.25 * (dx * dx + dy * dy + dz * dz)
                inner = 0.0
                if level > 0:
                    inner = pending_var[level, i] + block_var[level - 1, prev, i]
                block_var[level, h, i] = 0.5 * inner + spread
        block_index = counts[level + 1]  # of the new block: it holds samples from j 2^(level+1)
        counts[level + 1] += 1
        k_lo = first_k[level]
        k_hi = min(last_k[level], counts[level + 1] - 1)
        for kk in nb.prange(max(k_hi - k_lo + 1, 0)):
            k = k_lo + kk
            s = h - k
            if s < 0:
                s += n_block
            row = offsets[level] + kk
            tb = min(((block_index - k) << (level + 1)) // block_frames, last_block)
            for i in range(n):
                if squared:
                    dx = rings[level, h, i, 0] - rings[level, s, i, 0]
                    dy = rings[level, h, i, 1] - rings[level, s, i, 1]
                    dz = rings[level, h, i, 2] - rings[level, s, i, 2]
                    spread = block_var[level, h, i] + block_var[level, s, i]
                    sums[tb, row, groups[i]] += dx * dx + dy * dy + dz * dz + spread
                else:
                    sums[tb, row, groups[i]] += (
                        rings[level, h, i, 0] * rings[level, s, i, 0]
                        + rings[level, h, i, 1] * rings[level, s, i, 1]
                        + rings[level, h, i, 2] * rings[level, s, i, 2]
                    )
        for kk in range(max(k_hi - k_lo + 1, 0)):
            origin = (block_index - k_lo - kk) << (level + 1)
            n_origins[min(origin // block_frames, last_block), offsets[level] + kk] += 1
        prev = h
    return True


def _compiled(name: str, parallel: bool):
    """``_multiple_tau_push`` compiled under its own name (each variant has its own cache)."""
    code = _multiple_tau_push.__code__.replace(co_name=name, co_qualname=name)
    function = types.FunctionType(code, _multiple_tau_push.__globals__, name)
    function.__qualname__ = name
    function.__doc__ = _multiple_tau_push.__doc__
    return nb.njit(cache=True, parallel=parallel)(function)


#: threaded over particles (block means) and lags (sums): for large N
multiple_tau_push_parallel = _compiled("multiple_tau_push_parallel", True)
#: no thread scheduling at all: for small N, where it costs more than it gives
multiple_tau_push_serial = _compiled("multiple_tau_push_serial", False)
