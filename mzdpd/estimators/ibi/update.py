"""The IBI update rule: U_{k+1} from U_k and the measured g_k (docs/design.md §5).

From U_k^p and the g_k^p and P_k measured with it in iteration k, per pair p::

    ΔU^p(r_j) = α_j k_BT ln(g_k^p(r_j) / g_target^p(r_j))   on the *updated* bins, where both
                                                            g > max(n_sigma σ, g_floor)
    ΔU^p      ← Savitzky–Golay smoothing of ΔU^p over ``smooth_window`` updated bins (optional)
    ΔU^p(r)   = linear interpolation of ΔU^p between updated bins, held constant beyond the first
                and last of them (never log 0; in the core, where g = 0, U_k keeps its shape and
                its force, only shifted so that U stays continuous)
    U_{k+1}^p = U_k^p + ΔU^p + ΔU_P^p,   then shifted so that U_{k+1}^p(r_c^p) = 0
    f_{k+1}^p = −dU_{k+1}^p/dr    (``np.gradient`` on the non-uniform grid, second order)

Damping per bin (issue 17). α_j is the scalar ``alpha`` (default 1, the plain IBI step) except
where the update oscillates: :func:`damp_oscillations` halves α_j in every bin whose update
ln(g_k/g_target) changed sign since the last iteration without shrinking below half its size
(down to ``alpha / 64``) and regrows it by 1.25 (up to ``alpha``) where it kept its sign, so a
bin that overshoots is damped while the rest takes full steps.

Smoothing (``smooth_window`` w, in bins; w <= 3: off), noise-weighted (issue 17). S_j = the
Savitzky–Golay fit of ΔU^p on the sequence of updated bins, a local cubic over 2h + 1 bins,
h = w // 2 (an even w is rounded up to w + 1; near the ends the cubic of the first/last window).
Then per bin (:func:`noise_weighted_blend`)::

    ΔU_j ← w_j ΔU_j + (1 − w_j) S_j,   w_j = max(0, 1 − σ_j² / ΔU_j²),
    σ_j  = α_j k_BT √((σ_k,j / g_k,j)² + (σ_t,j / g_t,j)²)      (the standard error of ΔU_j)

the Wiener shrinkage S²/(S² + σ²) with the signal power estimated as ΔU_j² − σ_j². Why this and
not the smoothed update everywhere: while the first shell is far from its target its update
is many σ, and there it is kept as it is; smoothing it (even a local cubic, which keeps a
quadratic shape) rounds the steep rising edge of the first peak and left the 64-star melt's
first shell stalled at 2.04–2.16 x its noise. Where the update is within its noise (the tail,
the shell near convergence) it is smoothed, so the bins' noise is not fed back into U_{k+1}
(with α = 1 and no smoothing, the residual at the fixed point is the noise of two runs, √2
that of one). ``noise_weighted = False``: S_j everywhere (the rule before); :func:`running_mean`
is the plain centred mean, kept for comparison (it flattens a peak by O(h² ΔU'')).

Pressure correction (optional, ``pressure_target`` in kJ mol⁻¹ nm⁻³; Reith et al. 2003,
Wang et al. 2009 ramp). One amplitude A per iteration, applied to **every** pair, each with its
own cutoff (the usual choice for mixtures; it keeps the relative cross interactions)::

    ΔU_P^p(r) = A (1 − r/r_c^p),
    A = −pressure_alpha · sign(P_k − P_target) · min(k_BT, |P_k − P_target|/ρ)

with ρ = N/V the total number density (|ΔP|/ρ is an energy, kJ/mol), so that |A| never exceeds
``pressure_alpha`` k_BT (0.1 k_BT by default, the usual cap) and shrinks near the target.
A > 0 (too low pressure) adds a repulsive ramp, A < 0 an attractive one.

Units: r nm, U kJ/mol, f kJ mol⁻¹ nm⁻¹, P kJ mol⁻¹ nm⁻³, masses amu, friction amu/ps, k_BT kJ/mol.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "damp_oscillations",
    "force_from_potential",
    "noise_weighted_blend",
    "pair_update",
    "pressure_ramp",
    "running_mean",
    "savitzky_golay",
    "shift_to_cutoff",
    "updated_bins",
]


def running_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Centred running mean over 2h + 1 points, h = ``window`` // 2, the half-width shrinking
    symmetrically at the ends (min(h, j, n − 1 − j) at point j); ``window`` <= 1: a copy."""
    x = np.asarray(x, dtype=np.float64)
    h = int(window) // 2
    if h < 1 or x.size < 3:
        return x.copy()
    j = np.arange(x.size)
    hw = np.minimum(h, np.minimum(j, x.size - 1 - j))
    c = np.concatenate([[0.0], np.cumsum(x)])
    return (c[j + hw + 1] - c[j - hw]) / (2 * hw + 1)


def savitzky_golay(x: np.ndarray, window: int) -> np.ndarray:
    """Local-cubic Savitzky–Golay smoothing over 2h + 1 points, h = ``window`` // 2, at the ends
    the cubic of the first/last window (``scipy.signal.savgol_filter``, mode ``"interp"``); a
    copy when ``window`` <= 3 or the sequence is shorter than the window."""
    from scipy.signal import savgol_filter

    x = np.asarray(x, dtype=np.float64)
    n_window = 2 * (int(window) // 2) + 1
    if n_window <= 3 or x.size < n_window:
        return x.copy()
    return savgol_filter(x, n_window, 3, mode="interp")


def noise_weighted_blend(raw: np.ndarray, smooth: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """w raw + (1 − w) smooth per bin, w = max(0, 1 − σ²/raw²) (σ: the raw value's standard
    error): the shrinkage weight S²/(S² + σ²) of a Wiener filter with the signal power S²
    estimated as raw² − σ². A bin whose update is many σ keeps it (w → 1: the first shell while
    it is far from its target, where any smoothing would bias the peak), a bin within its
    noise takes the smoothed one (w = 0 for |raw| <= σ: the noise is not fed back into U)."""
    raw, smooth, sigma = (np.asarray(x, dtype=np.float64) for x in (raw, smooth, sigma))
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(raw != 0.0, 1.0 - np.square(sigma / raw), 0.0)
    w = np.clip(np.nan_to_num(w, nan=0.0), 0.0, 1.0)
    return w * raw + (1.0 - w) * smooth


def updated_bins(
    g: np.ndarray,
    g_error: np.ndarray,
    g_target: np.ndarray,
    g_target_error: np.ndarray,
    k_end: int,
    *,
    n_sigma: float,
    g_floor: float,
) -> np.ndarray:
    """Mask of the bins ``[:k_end]`` below r_c that are updated, where both
    g > max(n_sigma σ, g_floor)."""
    k = k_end
    gt, st, gk, sk = g_target[:k], g_target_error[:k], g[:k], g_error[:k]
    return (gt > np.maximum(n_sigma * st, g_floor)) & (gk > np.maximum(n_sigma * sk, g_floor))


def damp_oscillations(
    alpha_bins: np.ndarray,
    update_now: np.ndarray,
    update_before: np.ndarray | None,
    *,
    alpha_min: float,
    alpha_max: float | None = None,
    alpha_rest: float | None = None,
) -> np.ndarray:
    """α per bin after one iteration, from the per-bin residual ln(g_k/g_target) of this and
    the previous iteration (0 where not updated or within the noise): halved (not below
    ``alpha_min``) where it changed sign without shrinking below half its size (an oscillation
    that does not die out), regrown by 1.25 (up to ``alpha_max``; default: left) where it kept
    its sign, elsewhere (no residual beyond the noise now or before) unchanged, or, with
    ``alpha_rest``, brought back toward it by the same factor where it is above it."""
    alpha_bins = np.asarray(alpha_bins, dtype=np.float64).copy()
    if update_before is None:
        return alpha_bins
    now, before = np.asarray(update_now), np.asarray(update_before)
    product = now * before
    flip = (product < 0) & (np.abs(now) > 0.5 * np.abs(before))
    alpha_bins[flip] = np.maximum(alpha_min, 0.5 * alpha_bins[flip])
    if alpha_max is not None:
        same = product > 0
        alpha_bins[same] = np.minimum(alpha_max, 1.25 * alpha_bins[same])
    if alpha_rest is not None:
        rest = (product == 0) & (alpha_bins > alpha_rest)
        alpha_bins[rest] = np.maximum(alpha_rest, alpha_bins[rest] / 1.25)
    return alpha_bins


def shift_to_cutoff(grid: np.ndarray, cutoff: float, u: np.ndarray) -> np.ndarray:
    """U(r_c) by linear extrapolation from the last two bins below r_c, then U − U(r_c), on
    ``grid`` = [0, bin centres below r_c, r_c] (kJ/mol)."""
    u = np.array(u, dtype=np.float64)
    ra, rb = grid[-3], grid[-2]
    ua, ub = u[-3], u[-2]
    u[-1] = ub + (ub - ua) * (cutoff - rb) / (rb - ra)
    return u - u[-1]


def force_from_potential(grid: np.ndarray, u: np.ndarray) -> np.ndarray:
    """f = −dU/dr on ``grid`` (``np.gradient``, second order, non-uniform), kJ mol⁻¹ nm⁻¹."""
    return -np.gradient(u, grid, edge_order=2)


def pair_update(
    u: np.ndarray,
    g: np.ndarray,
    g_error: np.ndarray,
    g_target: np.ndarray,
    g_target_error: np.ndarray,
    r: np.ndarray,
    grid: np.ndarray,
    k_end: int,
    *,
    alpha: float | np.ndarray,
    kT: float,
    n_sigma: float,
    g_floor: float,
    smooth_window: int,
    noise_weighted: bool = True,
) -> tuple[np.ndarray, int]:
    """U_k + ΔU of one pair (before the pressure ramp and the shift) on ``grid``, and the number
    of bins updated: the bins ``r[:k_end]`` below r_c where both g > max(n_sigma σ, g_floor).
    ``alpha``: one damping, or one per bin ``r[:k_end]``. ``noise_weighted``: blend the smoothed
    and the raw update per bin by the update's signal to noise (:func:`noise_weighted_blend`);
    False: the smoothed update everywhere."""
    k = k_end
    ok = updated_bins(g, g_error, g_target, g_target_error, k, n_sigma=n_sigma, g_floor=g_floor)
    du = np.zeros(grid.size)
    if np.any(ok):
        r_bins = r[:k][ok]
        a = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (k,))[ok]
        gk, gt = g[:k][ok], g_target[:k][ok]
        du_raw = a * kT * np.log(gk / gt)
        du_bins = savitzky_golay(du_raw, smooth_window)
        if noise_weighted:
            # σ of α k_BT ln(g_k/g_t) from the bins' standard errors (first order)
            du_sigma = a * kT * np.hypot(g_error[:k][ok] / gk, g_target_error[:k][ok] / gt)
            du_bins = noise_weighted_blend(du_raw, du_bins, du_sigma)
        du = np.interp(grid, r_bins, du_bins)  # constant beyond the end bins
    return u + du, int(np.count_nonzero(ok))


def pressure_ramp(
    pressure: float, density: float, *, target: float | None, alpha: float, kT: float
) -> float:
    """Amplitude A (kJ/mol) of the pressure ramp A (1 − r/r_c) for a run at ``pressure``
    (kJ mol⁻¹ nm⁻³) and number density ``density`` (nm⁻³); 0 without a ``target``."""
    if target is None or not math.isfinite(pressure):
        return 0.0
    dp = pressure - target
    return -alpha * math.copysign(1.0, dp) * min(kT, abs(dp) / density)
