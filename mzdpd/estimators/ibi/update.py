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

Smoothing (``smooth_window`` w, in bins; w <= 3: off). ΔU^p on the sequence of updated bins is
replaced by its Savitzky–Golay fit, a local cubic over 2h + 1 bins, h = w // 2 (an even w is
rounded up to w + 1; near the ends of the sequence the cubic of the first/last window). A local
cubic reproduces a quadratic (or cubic) shape exactly, so the smoothing does not flatten the
first peak of ln(g_k/g_target) the way a running mean does (that bias is O(h² ΔU'')), while it
damps the bin-to-bin noise that otherwise accumulates in U over the iterations.
:func:`running_mean` is the plain centred mean, kept for comparison.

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
) -> np.ndarray:
    """α per bin after one iteration, from the per-bin residual ln(g_k/g_target) of this and
    the previous iteration (0 where not updated or within the noise): halved (not below
    ``alpha_min``) where it changed sign without shrinking below half its size (an oscillation
    that does not die out), regrown by 1.25 (up to ``alpha_max``; default: left) where it kept
    its sign, unchanged elsewhere."""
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
) -> tuple[np.ndarray, int]:
    """U_k + ΔU of one pair (before the pressure ramp and the shift) on ``grid``, and the number
    of bins updated: the bins ``r[:k_end]`` below r_c where both g > max(n_sigma σ, g_floor).
    ``alpha``: one damping, or one per bin ``r[:k_end]``."""
    k = k_end
    ok = updated_bins(g, g_error, g_target, g_target_error, k, n_sigma=n_sigma, g_floor=g_floor)
    du = np.zeros(grid.size)
    if np.any(ok):
        r_bins = r[:k][ok]
        a = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (k,))[ok]
        du_bins = a * kT * np.log(g[:k][ok] / g_target[:k][ok])
        du_bins = savitzky_golay(du_bins, smooth_window)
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
