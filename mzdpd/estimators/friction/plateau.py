"""Plateau rules of the Green–Kubo running integral (docs/design.md §5, the plateau problem).

The running integral I(K) of :class:`~mzdpd.estimators.friction.GreenKuboFriction` is read
at a plateau lag K*, chosen by one of these rules (σ are block errors, see the accumulator):

``plateau="first_flat"`` (default): the plateau lag K* is the first lag at which
the running integral stops increasing, I(K + w) − I(K) ≤ n_σ σ (σ the block error of that
difference, w = ``window`` lags, n_σ = ``n_sigma``). It covers a flat plateau (the slope is
within its noise) and the unconstrained-MD case in which the integral has a maximum and then
decays over the momentum relaxation time (the plateau problem, docs/design.md §5): the estimate is
taken before the decay. γ is the largest I in the flat window [K*, K* + w] (I(K*) itself on a
decaying integral; on one still rising within its noise a value nearer its end, which reduces
the truncation bias of taking I(K*)), and τ its lag. ``plateau="maximum"``: K* is the lag of
the largest I(K), which must be followed by ``window`` lags with data, γ = I(K*), τ = K* Δt_s;
meant for a clear maximum (unconstrained MD with a resolved rise), since the maximum of a
flat, noisy integral falls anywhere (it is biased up by the noise, and at the last lags it is
reported as not reached). ``plateau="knee"``: for a running integral that rises fast over τ_F
and then keeps growing slowly without a flat part (a slow tail of the force correlation, as
between soft star-polymer centres), K* is the first lag where I(K) − s K stops rising within
its noise (as ``first_flat``), s the slope of the slow tail by least squares over the second
half of the lags, and γ = I(K*): the friction of the fast,
Markovian part; the slow tail is left out and the report's time-scale diagnostic
says how poor the separation is. A plateau is *not reached* (γ = NaN, ``reached_plateau_* =
False``, a warning naming the bins) when no lag up to ``max_lag`` (or the last lag with data)
qualifies, when a bin has samples in fewer than two error blocks, or when the trajectory is too
short for independent blocks: it must hold ``n_blocks × (K* + window)`` frames at least,
and the lags must not run out with the trajectory before a plateau is seen.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PLATEAU_RULES", "plateau_lags"]

PLATEAU_RULES = ("first_flat", "maximum", "knee")


def plateau_lags(
    total: np.ndarray,
    blocks: np.ndarray,
    last_lag: np.ndarray,
    n_frames: int,
    *,
    rule: str,
    window: int,
    n_sigma: float,
    n_blocks: int,
    max_lag: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Plateau lag K* per bin by ``rule`` (one of :data:`PLATEAU_RULES`) from the running
    integrals ``total`` (max_lag + 1, n_bins) and their ``blocks`` (n_blocks, max_lag + 1,
    n_bins), ``last_lag`` (n_bins,) the last lag with data (−1: none) of a run of ``n_frames``
    frames; and a reason code per bin: 0 reached, 1 no plateau within the lags,
    2 trajectory too short (a flat K* found, but fewer than n_blocks × (K* + window)
    frames), 3 too few samples for block errors, 4 trajectory too short (the lags ran out
    with the trajectory before a plateau was seen: the plateau lag is unknown)."""
    w = window
    n_bins = total.shape[1]
    k_star = np.zeros(n_bins, dtype=np.int64)
    reason = np.ones(n_bins, dtype=np.int64)
    for b in range(n_bins):
        k_max = int(last_lag[b])
        if k_max < 0:
            continue
        col = total[: k_max + 1, b]
        bb = blocks[:, :, b]
        if rule == "knee":
            # detrend by the slow tail's slope (least squares over the second half of the
            # lags), then the first flat lag of what is left: the end of the fast rise
            lags = np.arange(k_max + 1, dtype=np.float64)
            tail = slice(k_max // 2, k_max + 1)
            if k_max < 4 or not np.all(np.isfinite(col[tail])):
                reason[b] = 4 if k_max + 1 >= n_frames else 1
                continue
            slope = np.polyfit(lags[tail], col[tail], 1)[0]
            col = col - slope * lags
            bb = bb[:, : k_max + 1] - slope * lags
        if rule == "maximum":
            k = int(np.argmax(col))
            if k + w > k_max:
                # is the data too short to see beyond the maximum, or is it still rising?
                reason[b] = 4 if k_max + 1 >= n_frames else 1
                k_star[b] = k
                continue
            candidates = [k]
        else:
            candidates = range(0, k_max - w + 1)
        for k in candidates:
            diff = bb[:, k + w] - bb[:, k]
            diff = diff[np.isfinite(diff)]
            if diff.size < 2:
                # sparse bin, or blocks at the end of a short run without these lags
                reason[b] = 3 if np.isfinite(bb[:, 0]).sum() < 2 else 4
                k_star[b] = k
                break
            sigma = diff.std(ddof=1) / math.sqrt(diff.size)
            if rule == "maximum" or col[k + w] - col[k] <= n_sigma * sigma:
                k_star[b] = k
                reason[b] = 0 if n_frames >= n_blocks * (k + w) else 2
                break
        else:
            if k_max + 1 >= n_frames and k_max < max_lag:
                reason[b] = 4  # the lags ran out with the trajectory, not with max_lag
                k_star[b] = max(k_max - w, 0)
    return k_star, reason
